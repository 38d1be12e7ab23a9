"""What the G-code parser yields: blocks, their arcs, and the parser's error.

A :class:`Block` is one line of a part program that moves or dwells, with its
start and end points in the *program frame*: the workpiece frame with Z up,
in mm, the active work offset (G54-G59) already added, before any table
turn. The table angles A, C are in degrees as programmed. Geometry on a
block is parametrised by ``t`` in [0, 1]: straight for G0/G1 (and each leg of
G28), circular or helical for G2/G3, and the table angles linear in ``t``.

This module knows nothing of the machine.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from verne_mb.exceptions import InputError

NAN3 = (math.nan, math.nan, math.nan)

# The plane's axes (u, v) and its normal w as indices into (X, Y, Z), with u x v = w:
# G17 (X, Y) about Z, G18 (Z, X) about Y, G19 (Y, Z) about X (RS274/NGC).
PLANE_AXES = {"G17": (0, 1, 2), "G18": (2, 0, 1), "G19": (1, 2, 0)}


class GCodeError(InputError):
    """A part program line the dialect refuses (exit status 2 on the command line).

    Its message reads ``line N: WORD reason`` (or ``line N: reason`` when no
    single word is to blame), e.g. ``line 12: G81 is not supported (canned
    cycle)``.

    Args:
        line: the 1-based line number in the file.
        word: the offending word as written (``"G81"``, ``"X1.2.3"``), or ``""``.
        reason: what is wrong with it, a sentence fragment.

    Attributes:
        line: as given.
        word: as given.
        reason: as given.
    """

    def __init__(self, line: int, word: str, reason: str):
        self.line = line
        self.word = word
        self.reason = reason
        shown = word if len(word) <= 40 else f"{word[:24]}...{word[-8:]}"  # one readable line
        said = f"{shown} {reason}" if word else reason
        super().__init__(f"line {line}: {said}", parameter=None, value=word or None)


class WordError(Exception):
    """A word the dialect refuses, before the parser knows its line (it re-raises as :class:`GCodeError`).

    Args:
        word: the offending word as written, or ``""``.
        reason: what is wrong with it.
    """

    def __init__(self, word: str, reason: str):
        self.word = word
        self.reason = reason
        super().__init__(f"{word} {reason}" if word else reason)


@dataclass(frozen=True)
class Arc:
    """The circle of a G2/G3 block, in the program frame (mm, radians).

    Attributes:
        centre: the arc's centre (x, y, z) mm; its normal-axis coordinate is the block's start one.
        plane: ``"G17"`` (XY, normal Z), ``"G18"`` (ZX, normal Y) or ``"G19"`` (YZ, normal X).
        clockwise: True for G2: clockwise seen from the positive end of the plane's normal axis.
        radius_mm: the distance of the start point from the centre, in the plane.
        end_radius_mm: the same for the end point (equal to ``radius_mm`` within 0.002 mm; the
            path's radius goes linearly from one to the other).
        sweep_rad: the signed angle swept about the normal axis by the right-hand rule (negative
            for G2), full turns included.
        axial_mm: the travel along the normal axis (non-zero for a helix).
    """

    centre: tuple[float, float, float]
    plane: str
    clockwise: bool
    radius_mm: float
    end_radius_mm: float
    sweep_rad: float
    axial_mm: float

    def start_angle_rad(self, start) -> float:
        """The angle of ``start`` about the centre in the plane's (u, v) axes, radians."""
        u, v, _ = PLANE_AXES[self.plane]
        return math.atan2(start[v] - self.centre[v], start[u] - self.centre[u])


@dataclass(frozen=True)
class Block:
    """One line of a part program that moves or dwells.

    Attributes:
        line: the 1-based line number in the file.
        n: the line's N number as an integer (leading zeros dropped), or None.
        text: the source line, without its newline.
        motion: ``"G0"``, ``"G1"``, ``"G2"``, ``"G3"``, ``"G4"`` (dwell) or ``"G28"``.
        start: the tool tip's position at the block's start, program frame, mm.
        end: the programmed end point, program frame, mm. On a G53 block
            (``machine_coordinates``) the given axis words in the *machine* frame, mm, and NaN
            for the axes not given; on a G28 block NaNs meaning "the home tool tip".
        start_ac: the table's (A, C) at the start, degrees.
        end_ac: the table's (A, C) at the end, degrees (on G28: (0, 0), the table's home).
        feed_mm_min: the programmed feed of a G1/G2/G3 in mm/min (converted from inches when
            written under G20); for a block that moves only the table, the F number in degrees
            per minute of sqrt(dA^2 + dC^2). None for G0, G28 and G4.
        arc: the circle of a G2/G3, else None.
        dwell_s: the dwell of a G4 in seconds, else None.
        machine_coordinates: True when G53 is on the line (see ``end``).
        via: G28's intermediate point (program frame, mm), or None when G28 names no axis.
        via_ac: G28's intermediate table angles (A, C), degrees, or None.
    """

    line: int
    n: int | None
    text: str
    motion: str
    start: tuple[float, float, float]
    end: tuple[float, float, float]
    start_ac: tuple[float, float] = (0.0, 0.0)
    end_ac: tuple[float, float] = (0.0, 0.0)
    feed_mm_min: float | None = None
    arc: Arc | None = None
    dwell_s: float | None = None
    machine_coordinates: bool = False
    via: tuple[float, float, float] | None = None
    via_ac: tuple[float, float] | None = None

    def point(self, t):
        """The tool tip's programmed position at ``t`` in [0, 1], program frame, mm.

        Straight lines are linear in ``t``; arcs turn at a constant rate about their centre with
        the normal axis linear in ``t``; G28 runs its first leg (start to ``via``) for t in
        [0, 1/2] and its second (to ``end``) for t in [1/2, 1]. ``t`` may be a scalar (answer
        shape (3,)) or an array (answer shape t.shape + (3,)).
        """
        t = np.asarray(t, dtype=float)
        if self.arc is not None:
            return _arc_point(self.arc, np.asarray(self.start), np.asarray(self.end), t)
        if self.motion == "G28" and self.via is not None:
            return _two_legs(np.asarray(self.start), np.asarray(self.via), np.asarray(self.end), t)
        return _lerp(np.asarray(self.start), np.asarray(self.end), t)

    def ac(self, t):
        """The table's (A, C) at ``t`` in [0, 1], degrees, linear in ``t`` (per leg on G28)."""
        t = np.asarray(t, dtype=float)
        if self.motion == "G28" and self.via_ac is not None:
            return _two_legs(np.asarray(self.start_ac), np.asarray(self.via_ac), np.asarray(self.end_ac), t)
        return _lerp(np.asarray(self.start_ac), np.asarray(self.end_ac), t)

    def length_mm(self) -> float:
        """The programmed path's length in the program frame, mm (NaN while ``end`` has NaNs).

        A helix counts its axial travel; an arc whose end radius differs slightly from its start
        radius is measured at their mean.
        """
        start, end = np.asarray(self.start), np.asarray(self.end)
        if self.arc is not None:
            a = self.arc
            r = 0.5 * (a.radius_mm + a.end_radius_mm)
            return math.hypot(r * a.sweep_rad, a.axial_mm)
        if self.motion == "G28" and self.via is not None:
            via = np.asarray(self.via)
            return float(np.linalg.norm(via - start) + np.linalg.norm(end - via))
        return float(np.linalg.norm(end - start))

    def chord_params(self, chord_mm: float) -> np.ndarray:
        """Values of ``t`` (from 0 to 1, increasing) whose polyline stays within ``chord_mm`` of the path.

        Straight blocks give [0, 1], G28 [0, 1/2, 1] (its corner), G4 [0]. On an arc each
        step's angle keeps the sagitta r (1 - cos(dtheta / 2)) <= ``chord_mm`` at the larger of
        the two radii, and at most a quarter turn; a helix deviates no more than its
        projection, since its axial motion is linear in the angle.
        """
        if self.motion == "G4":
            return np.zeros(1)
        if self.arc is None:
            return (
                np.array([0.0, 0.5, 1.0]) if (self.motion == "G28" and self.via is not None) else np.array([0.0, 1.0])
            )
        return np.linspace(0.0, 1.0, self.chord_count(chord_mm) + 1)

    def chord_count(self, chord_mm: float) -> int:
        """The number of polyline segments :meth:`chord_params` gives (1 off an arc, 0 for G4)."""
        if self.motion == "G4":
            return 0
        if self.arc is None:
            return 2 if (self.motion == "G28" and self.via is not None) else 1
        if not chord_mm > 0:
            raise InputError("must be a positive length (mm)", parameter="chord_mm", value=chord_mm)
        r = max(self.arc.radius_mm, self.arc.end_radius_mm)
        x = chord_mm / r if r > 0 else 2.0
        half = math.acos(max(-1.0, 1.0 - x))
        if half == 0.0:  # 1 - x rounds to 1: acos(1 - x) = sqrt(2 x) to first order, never 0 for a positive x
            half = math.sqrt(2.0 * x)
        step = 2.0 * half
        step = min(step, 0.5 * math.pi)
        return max(1, math.ceil(abs(self.arc.sweep_rad) / step - 1e-12))


def _lerp(a: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The point a + t (b - a), exact at both ends, broadcast over t's shape."""
    t = t[..., None]
    return np.where(t == 1.0, b, a + t * (b - a))


def _two_legs(a: np.ndarray, via: np.ndarray, b: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The polyline a -> via -> b at t in [0, 1], the corner at t = 1/2."""
    first = _lerp(a, via, np.clip(2.0 * t, 0.0, 1.0))
    second = _lerp(via, b, np.clip(2.0 * t - 1.0, 0.0, 1.0))
    return np.where((t <= 0.5)[..., None], first, second)


def _arc_point(arc: Arc, start: np.ndarray, end: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The arc's point at t: angle and radius linear in t about the centre, normal axis linear."""
    u, v, w = PLANE_AXES[arc.plane]
    angle = arc.start_angle_rad(start) + t * arc.sweep_rad
    radius = arc.radius_mm + t * (arc.end_radius_mm - arc.radius_mm)
    out = np.empty(t.shape + (3,))
    out[..., u] = arc.centre[u] + radius * np.cos(angle)
    out[..., v] = arc.centre[v] + radius * np.sin(angle)
    out[..., w] = start[w] + t * arc.axial_mm
    out = np.where((t == 0.0)[..., None], start, out)
    return np.where((t == 1.0)[..., None], end, out)

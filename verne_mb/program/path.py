"""The tool tip's path of one block, interpolated in the machine frame.

A block (:class:`verne_mb.program.gcode.Block`) gives its path in the program
frame as a function of a parameter t in [0, 1] (``point(t)``, and the table's
``ac(t)``, linear in t). Its points here are taken along the tool tip's path
*in the machine frame* (where the table turns, that path is not the
program's): at the path lengths s = 0, step, 2 step, ... from the block's
start, and its end, together with the parameters at which an arc's polyline
stays within the chord tolerance (``chord_params``). Path lengths s are
measured in the machine frame, on a polyline fine enough that s is exact on
straight moves without a table turn and accurate to far below the step
elsewhere.

Each point also carries a neighbour a move of about :data:`DIFF_MM` further
along the block (before it at the block's end), from which the checker takes
the sliders' speeds by a finite difference: t is proportional to time at a
constant feed (a block's program-frame path is uniform in t).

Units: mm, degrees; t has no unit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from verne_mb.program import frames

#: The machine-frame move (mm) of the finite difference of each point's derivatives.
DIFF_MM = 1e-3
#: Fine polyline segments per step of the s measurement (only where the machine path is not straight).
_FINE_PER_STEP = 16
#: Most fine polyline points of one block's s measurement.
_MAX_FINE = 2_000_000


@dataclass
class Frame:
    """Where the program frame stands: the setup and the table's pivot (mm, machine frame)."""

    setup: frames.Setup
    pivot_mm: np.ndarray

    def machine(self, points_mm, ac_deg) -> np.ndarray:
        """Program-frame points (N, 3) at table angles (N, 2) -> machine frame (N, 3), mm."""
        return frames.to_machine(points_mm, ac_deg, self.setup, self.pivot_mm)


@dataclass
class BlockPath:
    """The interpolated points of one block (n points).

    Attributes:
        block: the block.
        t: (n,) block parameters. s_mm: (n,) machine-frame path length from the block's start, mm.
        program_mm: (n, 3) tool tip, program frame. ac_deg: (n, 2) table A, C.
        machine_mm: (n, 3) tool tip, machine frame.
        t_next: (n,) the parameter of each point's neighbour for the finite difference (t + dt, or t - dt at
            the end). machine_next_mm: (n, 3) the machine-frame tool tip there.
        length_mm: the block's program-frame path length, mm.
        turn_deg: sqrt(dA^2 + dC^2) of the block, degrees.
        dac_dt_deg: (2,) dA/dt, dC/dt, degrees per unit t.
    """

    block: object
    t: np.ndarray
    s_mm: np.ndarray
    program_mm: np.ndarray
    ac_deg: np.ndarray
    machine_mm: np.ndarray
    t_next: np.ndarray
    machine_next_mm: np.ndarray
    length_mm: float
    turn_deg: float
    dac_dt_deg: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


def points_of(block, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The block's program-frame points (n, 3) and table angles (n, 2) at parameters ``t`` (n,)."""
    t = np.asarray(t, dtype=float)
    P = np.asarray(block.point(t), dtype=float)
    AC = np.asarray(block.ac(t), dtype=float)
    if P.shape != (len(t), 3):  # a scalar geometry: one point at a time
        P = np.array([np.asarray(block.point(float(x)), dtype=float) for x in t]).reshape(-1, 3)
    if AC.shape != (len(t), 2):
        AC = np.array([np.asarray(block.ac(float(x)), dtype=float) for x in t]).reshape(-1, 2)
    return P, AC


def origin_reach_mm(frame: Frame) -> float:
    """The distance of the program frame's origin (table at A = C = 0) from the table's pivot, mm."""
    return float(np.linalg.norm(frame.machine(np.zeros((1, 3)), np.zeros((1, 2)))[0] - frame.pivot_mm))


def point_bound(block, reach_mm: float, step_mm: float, chord_mm: float) -> float:
    """An upper bound of the number of points :func:`interpolate` gives ``block``, no array built.

    The machine-frame path is at most the program-frame length plus the table's turn (radians,
    |dA| + |dC| per leg) times the largest distance of the path from the pivot, which is at most
    ``reach_mm`` (:func:`origin_reach_mm`) plus the block's start's distance from the program
    origin plus its length.
    """
    straight = getattr(block, "arc", None) is None and getattr(block, "via", None) is None
    length = math.dist(block.start, block.end) if straight else float(block.length_mm())  # the former: faster
    legs = [block.start_ac, block.end_ac] if getattr(block, "via_ac", None) is None else [
        block.start_ac, block.via_ac, block.end_ac
    ]  # fmt: skip
    turn = math.radians(sum(abs(b[0] - a[0]) + abs(b[1] - a[1]) for a, b in zip(legs, legs[1:])))
    machine = length + (turn * (reach_mm + math.hypot(*block.start) + length) if turn else 0.0)
    return machine / step_mm + 2.0 + block.chord_count(chord_mm)


def _turns(block) -> bool:
    """The table turns during the block."""
    return bool(np.any(np.asarray(block.start_ac, dtype=float) != np.asarray(block.end_ac, dtype=float)))


def _fine_length(block, frame: Frame, step_mm: float, length_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """(t, s) on a fine polyline of the machine-frame path: s (mm) as a function of t, increasing."""
    turn = math.radians(_turn_deg(block))
    reach = float(np.abs(frame.machine(np.zeros((1, 3)), np.zeros((1, 2)))[0] - frame.pivot_mm).max())
    estimate = length_mm + turn * (reach + np.abs(np.asarray(block.end, dtype=float)).max() + length_mm)
    n = int(min(_MAX_FINE, max(8, math.ceil(estimate / step_mm * _FINE_PER_STEP))))
    t = np.linspace(0.0, 1.0, n + 1)
    if getattr(block, "arc", None) is not None:
        t = np.union1d(t, _chord_params(block, step_mm / _FINE_PER_STEP))
    U = frame.machine(*points_of(block, t))
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(U, axis=0), axis=1))]
    return t, s


def _turn_deg(block) -> float:
    d = np.asarray(block.end_ac, dtype=float) - np.asarray(block.start_ac, dtype=float)
    return float(math.hypot(d[0], d[1]))


def _chord_params(block, chord_mm: float) -> np.ndarray:
    """The parameters at which an arc's polyline deviates at most ``chord_mm`` (the parser's, with both ends)."""
    return np.union1d(np.asarray(block.chord_params(chord_mm), dtype=float), [0.0, 1.0])


def parameters(block, frame: Frame, step_mm: float, chord_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """The parameters t (n,) of a block's points and their machine-frame path lengths s (n,), mm.

    s = 0, step, 2 step, ... and the end; an arc's chord parameters added.
    Straight moves without a table turn are straight in the machine frame
    too (s = t L); otherwise s is measured on a fine polyline.
    """
    length = float(block.length_mm())
    arc = getattr(block, "arc", None) is not None
    if not arc and not _turns(block) and getattr(block, "via", None) is None:
        if length == 0.0:
            return np.array([0.0, 1.0]), np.zeros(2)
        k = np.arange(math.ceil(length / step_mm - 1e-9)) * step_mm
        s = np.r_[k[k < length], length]
        return s / length, s
    tf, sf = _fine_length(block, frame, step_mm, length)
    total = sf[-1]
    if total == 0.0:
        return np.array([0.0, 1.0]), np.zeros(2)
    k = np.arange(math.ceil(total / step_mm - 1e-9)) * step_mm
    s = np.r_[k[k < total], total]
    t = np.interp(s, sf, tf)
    t[0], t[-1] = 0.0, 1.0
    if arc:
        tc = _chord_params(block, chord_mm)
        t = np.union1d(t, tc)
        s = np.interp(t, tf, sf)
    return t, s


def interpolate(block, frame: Frame, step_mm: float, chord_mm: float) -> BlockPath:
    """The points of ``block`` every ``step_mm`` along its machine-frame path (arcs to ``chord_mm``)."""
    t, s = parameters(block, frame, step_mm, chord_mm)
    P, AC = points_of(block, t)
    U = frame.machine(P, AC)
    total = max(float(s[-1]), 1e-300)
    dt = min(0.25, DIFF_MM / total) if s[-1] > 0.0 else 1e-6
    tn = np.where(t + dt <= 1.0, t + dt, t - dt)
    Un = frame.machine(*points_of(block, tn))
    dac = np.asarray(block.end_ac, dtype=float) - np.asarray(block.start_ac, dtype=float)
    return BlockPath(block, t, s, P, AC, U, tn, Un, float(block.length_mm()), _turn_deg(block), dac)


def dwell_path(block, frame: Frame) -> BlockPath:
    """The one point of a dwell (G4): where the tool tip stands."""
    t = np.zeros(1)
    P = np.asarray(block.start, dtype=float).reshape(1, 3)
    AC = np.asarray(block.start_ac, dtype=float).reshape(1, 2)
    U = frame.machine(P, AC)
    return BlockPath(block, t, np.zeros(1), P, AC, U, t, U, 0.0, 0.0, np.zeros(2))

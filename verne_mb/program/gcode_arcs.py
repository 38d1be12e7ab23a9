"""The circle of a G2/G3 block in its plane.

An arc lies in the plane of G17 (X, Y), G18 (Z, X) or G19 (Y, Z), written here
as (u, v) with normal w and u x v = w. G2 turns clockwise and G3 counter-
clockwise seen from the positive end of w (RS274/NGC): G3 turns from +u towards
+v. Its centre comes from I/J/K (the words of u and v: G17 I, J; G18 K, I; G19
J, K), incremental from the start point (G91.1, the default) or absolute in the
work coordinates (G90.1), or from R: on the chord's perpendicular bisector,
on the side that makes the arc at most half a turn for R > 0 and more than half
a turn for R < 0. The end point must lie on the circle of the start point
within 0.002 mm (``END_TOLERANCE_MM``, in mm under G20 too), as common controllers require; an R
smaller than half the chord by more than that is refused, and one smaller by
less is taken as half the chord (the centre at the chord's middle). A move
along w makes a helix. Lengths in mm, angles in radians.
"""

from __future__ import annotations

import math

from verne_mb.program.gcode_blocks import PLANE_AXES, Arc, WordError

END_TOLERANCE_MM = 0.002
FULL_CIRCLE_CHORD_MM = 1e-9  # an I/J/K arc whose end is its start within this is a full circle

OFFSET_LETTER = "IJK"  # the centre offset's letter of X, Y, Z


def centre_from_radius(start, end, plane: str, radius_mm: float, clockwise: bool, word: str):
    """The centre (u, v) of the arc of signed radius ``radius_mm`` from ``start`` to ``end``.

    Args:
        start: (x, y, z) program frame, mm.
        end: (x, y, z) program frame, mm.
        plane: ``"G17"``, ``"G18"`` or ``"G19"``.
        radius_mm: R in mm; negative for an arc of more than half a turn.
        clockwise: True for G2.
        word: the R word as written, for messages.

    Raises:
        WordError: the end point is the start point in the plane, or R is smaller than half
            the chord by more than ``END_TOLERANCE_MM``.
    """
    u, v, _ = PLANE_AXES[plane]
    du, dv = end[u] - start[u], end[v] - start[v]
    chord = math.hypot(du, dv)
    if chord < FULL_CIRCLE_CHORD_MM:
        raise WordError(word, "makes no arc: the end point is the start point in the plane (use I/J/K)")
    half = 0.5 * chord
    if abs(radius_mm) < half - END_TOLERANCE_MM:
        raise WordError(word, f"is smaller than half the chord ({half:.4f} mm)")
    height = math.sqrt(max(radius_mm * radius_mm - half * half, 0.0))
    # the centre lies left of the chord (seen from +w) for a short G3 or a long G2
    side = 1.0 if (clockwise == (radius_mm < 0)) else -1.0
    left_u, left_v = -dv / chord, du / chord
    return (
        start[u] + 0.5 * du + side * height * left_u,
        start[v] + 0.5 * dv + side * height * left_v,
    )


def arc_from_centre(start, end, plane: str, centre_uv, clockwise: bool, turns: int, word: str) -> Arc:
    """The arc about ``centre_uv`` from ``start`` to ``end``, ``turns`` times round at most.

    Args:
        start: (x, y, z) program frame, mm.
        end: (x, y, z) program frame, mm; on the start point's circle within ``END_TOLERANCE_MM``.
        plane: ``"G17"``, ``"G18"`` or ``"G19"``.
        centre_uv: the centre's (u, v) coordinates, mm.
        clockwise: True for G2.
        turns: the number of times the arc passes its end angle (1: the shortest sweep in the
            arc's direction; an end point equal to the start point makes a full turn).
        word: the motion word as written, for messages.

    Raises:
        WordError: the start point is the centre, or the end point is off the start point's
            circle by more than ``END_TOLERANCE_MM``.
    """
    u, v, w = PLANE_AXES[plane]
    cu, cv = centre_uv
    r0 = math.hypot(start[u] - cu, start[v] - cv)
    r1 = math.hypot(end[u] - cu, end[v] - cv)
    if r0 <= END_TOLERANCE_MM:
        raise WordError(word, "has its start point at its centre (zero radius)")
    if abs(r1 - r0) > END_TOLERANCE_MM:
        raise WordError(word, f"end point is {abs(r1 - r0):.4f} mm off the arc's circle (more than 0.002 mm)")
    a0 = math.atan2(start[v] - cv, start[u] - cu)
    a1 = math.atan2(end[v] - cv, end[u] - cu)
    sweep = ((a0 - a1) if clockwise else (a1 - a0)) % (2.0 * math.pi)
    if math.hypot(end[u] - start[u], end[v] - start[v]) < FULL_CIRCLE_CHORD_MM:
        sweep = 2.0 * math.pi
    sweep += 2.0 * math.pi * (turns - 1)
    centre = [0.0, 0.0, 0.0]
    centre[u], centre[v], centre[w] = cu, cv, start[w]
    return Arc(
        centre=tuple(centre),
        plane=plane,
        clockwise=clockwise,
        radius_mm=r0,
        end_radius_mm=r1,
        sweep_rad=-sweep if clockwise else sweep,
        axial_mm=end[w] - start[w],
    )

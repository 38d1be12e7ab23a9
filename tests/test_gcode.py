"""The G-code dialect parser against hand-computed programs (issue 23, items 3, 7 and 8).

Every expected value here is worked out by hand (in the comments) or by an
independent construction (a rotation about the plane's normal axis by the
right-hand rule, Rodrigues' formula), never read off the parser. Lengths in
mm, angles in degrees or radians as named.
"""

import io
import math
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from verne_mb.exceptions import InputError
from verne_mb.program.gcode import Block, GCodeError, parse

PROGRAMS = Path(__file__).parent / "fixtures" / "programs"
S = math.sqrt(0.5)  # cos 45 deg = sin 45 deg


def blocks(text, **kwargs):
    return list(parse(text.splitlines(), **kwargs))


def ends(text, **kwargs):
    return [b.end for b in blocks(text, **kwargs)]


def rotate(vector, axis, angle):
    """Rodrigues: ``vector`` turned by ``angle`` (rad) about the unit ``axis``, right-hand rule."""
    v, k = np.asarray(vector, float), np.asarray(axis, float)
    return v * math.cos(angle) + np.cross(k, v) * math.sin(angle) + k * k.dot(v) * (1 - math.cos(angle))


def refusal(text, **kwargs):
    with pytest.raises(GCodeError) as caught:
        blocks(text, **kwargs)
    return caught.value


# --- words as controllers read them -------------------------------------------------------------


def test_words_without_spaces_or_in_lower_case_are_the_same_line():
    start = "G0 X0 Y0 Z0\n"
    assert ends(start + "N80G0X53.Y-56.128")[-1] == (53.0, -56.128, 0.0)
    assert ends(start + "n80 g0 x53. y-56.128")[-1] == (53.0, -56.128, 0.0)
    assert ends(start + "G0 X 5 3 . Y-56.128")[-1] == (53.0, -56.128, 0.0)  # spaces anywhere (RS274/NGC)


def test_numbers_with_a_trailing_point_a_leading_point_a_sign_or_minus_zero():
    # X53. = 53, Y.5 = 0.5, Z+3 = 3, then X-0. = 0 (and -0. is zero, not an error)
    assert ends("G0 X53. Y.5 Z+3\nX-0.") == [(53.0, 0.5, 3.0), (0.0, 0.5, 3.0)]


def test_n_numbers_with_leading_zeros_are_integers():
    got = blocks("N0010 G0 X1\nN20 X2\nX3")
    assert [b.n for b in got] == [10, 20, None]
    assert [b.line for b in got] == [1, 2, 3]
    assert got[0].text == "N0010 G0 X1"


def test_comments_and_percent_lines_are_not_words():
    text = "%\n(setup sheet: X99 G81 #1)\nG0 X1 (move) Y2 ; X9 G81 [1]\n%"
    assert ends(text) == [(1.0, 2.0, 0.0)]
    assert [b.line for b in blocks(text)] == [3]


def test_bytes_and_crlf_lines_read_as_text():
    got = list(parse([b"G0 X1\r\n", b"G1 Y2 F100\r\n"]))
    assert [b.end for b in got] == [(1.0, 0.0, 0.0), (1.0, 2.0, 0.0)]
    assert got[0].text == "G0 X1"
    assert [b.end for b in parse(["\ufeffG0 X4\n"])] == [(4.0, 0.0, 0.0)]  # a UTF-8 byte-order mark


# --- modal state: units, distance, offsets, feed ------------------------------------------------


def test_g20_words_are_inches():
    # 1 in = 25.4 mm: X1 Y2 Z0.5 -> (25.4, 50.8, 12.7)
    assert ends("G20 G0 X1 Y2 Z0.5") == [(25.4, 50.8, 12.7)]


def test_feed_read_in_the_unit_of_its_line_and_kept_physical_across_g20_g21():
    got = blocks("G20 G1 X1 F10\nG21 X60\nF254 X61\nG20 X3")
    assert got[0].feed_mm_min == pytest.approx(254.0)  # 10 in/min on a G20 line
    assert got[1].feed_mm_min == pytest.approx(254.0)  # still 254 mm/min after G21
    assert got[1].end == (60.0, 0.0, 0.0)
    assert got[2].feed_mm_min == 254.0  # F254 under G21: mm/min
    assert got[3].feed_mm_min == 254.0 and got[3].end[0] == pytest.approx(76.2)  # G20 changes no feed


def test_g91_moves_are_increments_and_g90_returns_to_absolute():
    # (0,0,0) +(10,5,0) = (10,5,0); +(-3,0,2) = (7,5,2); G90 X1 -> (1,5,2)
    assert ends("G91 G0 X10 Y5\nX-3 Z2\nG90 X1") == [(10.0, 5.0, 0.0), (7.0, 5.0, 2.0), (1.0, 5.0, 2.0)]


def test_g91_in_inches():
    # 0.5 in twice = 25.4 mm
    assert ends("G20 G91 G0 X.5\nX.5")[-1] == pytest.approx((25.4, 0.0, 0.0))


def test_work_offsets_add_to_absolute_words_not_to_increments():
    offsets = {"G55": (100.0, 50.0, -20.0)}
    text = "G55 G0 X1 Y2 Z3\nG91 X1\nG90 G54 X0\nG56 Y0"
    # G55: (1+100, 2+50, 3-20) = (101, 52, -17); G91 X1 -> (102, 52, -17);
    # G54 (zero) X0 -> (0, 52, -17); G56 (not given: zero) Y0 -> (0, 0, -17)
    assert ends(text, offsets=offsets) == [
        (101.0, 52.0, -17.0),
        (102.0, 52.0, -17.0),
        (0.0, 52.0, -17.0),
        (0.0, 0.0, -17.0),
    ]


def test_work_offsets_other_than_g54_to_g59_are_refused_naming_the_argument():
    with pytest.raises(InputError) as caught:
        blocks("G0 X1", offsets={"G60": (0, 0, 0)})
    assert caught.value.parameter == "offsets"
    with pytest.raises(InputError):
        blocks("G0 X1", offsets={"G55": (0, 0)})


def test_the_program_starts_where_it_is_told_and_g28_returns_there_standalone():
    got = blocks("G91 G0 X1 A5\nG28\nX1", start=(10.0, 20.0, 30.0), start_ac=(0.0, 90.0))
    assert got[0].start == (10.0, 20.0, 30.0) and got[0].start_ac == (0.0, 90.0)
    assert got[0].end == (11.0, 20.0, 30.0) and got[0].end_ac == (5.0, 90.0)
    assert got[2].start == (10.0, 20.0, 30.0) and got[2].start_ac == (0.0, 0.0)
    with pytest.raises(InputError) as caught:
        parse(["G0 X1"], start=(0.0, math.nan, 0.0))  # refused at the call, before any line
    assert caught.value.parameter == "start"


def test_a_line_of_axis_words_repeats_the_last_motion():
    got = blocks("G1 X1 F100\nY2\nZ3\nG0 X0\nY0")
    assert [b.motion for b in got] == ["G1", "G1", "G1", "G0", "G0"]
    assert [b.end for b in got] == [(1, 0, 0), (1, 2, 0), (1, 2, 3), (0, 2, 3), (0, 0, 3)]
    assert [b.start for b in got[1:]] == [b.end for b in got[:-1]]  # each block starts where the last ended


def test_lines_without_motion_yield_no_block():
    text = "G17 G40 G49 G80 G90 G94 G61\nG64 P0.01 Q0.01\nT1 M6\nS8000 M3\nM8\nG43 H1\nG1 F100\nM9 M5\nM0\nM1"
    assert blocks(text) == []


def test_the_post_header_codes_change_no_position():
    got = blocks("G0 X1 Y2 Z3\nG40 G49 G80 G94 G61\nG64\nG43 H2 Z4\nX5")
    assert [b.end for b in got] == [(1, 2, 3), (1, 2, 4), (5, 2, 4)]


def test_table_words_a_and_c_are_degrees_linear_with_the_tool_tip():
    got = blocks("G20 G1 X1 A30 C-90 F10")[0]
    assert got.end == (25.4, 0.0, 0.0) and got.end_ac == (30.0, -90.0)  # A, C not scaled by G20
    np.testing.assert_allclose(got.point(0.5), (12.7, 0.0, 0.0))
    np.testing.assert_allclose(got.ac(0.5), (15.0, -45.0))
    assert got.feed_mm_min == pytest.approx(254.0)


def test_a_table_only_move_takes_f_in_degrees_per_minute():
    got = blocks("G20 G1 X1 F10\nA30\nG91 C5")
    assert got[1].feed_mm_min == 10.0  # the F number, degrees per minute, not 254
    assert got[2].feed_mm_min == 10.0 and got[2].end_ac == (30.0, 5.0)


def test_program_end_stops_reading():
    text = "G0 X1\nM30\nG81 this line is not read"
    assert ends(text) == [(1.0, 0.0, 0.0)]
    assert ends("G0 X1 M2\nX2") == [(1.0, 0.0, 0.0)]  # the motion of the M2 line itself runs


# --- dwell, home, machine coordinates -----------------------------------------------------------


def test_g4_dwells_p_seconds_or_x_seconds_where_the_tool_is():
    got = blocks("G0 X1 Y2\nG4 P1.5\nG4 X0.25\nX3")
    assert [b.motion for b in got] == ["G0", "G4", "G4", "G0"]
    assert got[1].dwell_s == 1.5 and got[2].dwell_s == 0.25
    assert got[1].start == got[1].end == (1.0, 2.0, 0.0)
    assert got[3].end == (3.0, 2.0, 0.0)  # the X of a G4 is no axis word; G0 stays modal


def test_g28_goes_through_its_point_to_home_standalone_at_the_program_origin():
    got = blocks("G0 X1 Y2 Z3 A10\nG91 G28 Z5\nG90 G0 X7")
    home = got[1]
    assert home.motion == "G28" and home.via == (1.0, 2.0, 8.0)  # G91: Z 3 + 5
    assert all(math.isnan(c) for c in home.end) and home.end_ac == (0.0, 0.0)
    assert home.via_ac == (10.0, 0.0)
    assert got[2].start == (0.0, 0.0, 0.0) and got[2].end == (7.0, 0.0, 0.0)
    assert blocks("G28")[0].via is None  # no axis word: straight home


def test_g28_and_g53_positions_come_from_the_resolve_hook_when_given():
    calls = []

    def resolve(kind, block):
        calls.append((kind, block.line))
        return (7.0, 8.0, 9.0) if kind == "G28" else (1.0, 1.0, 1.0)

    got = blocks("G0 X1\nG28\nX2\nG53 G0 Z-10\nG91 X1", resolve=resolve)
    assert calls == [("G28", 2), ("G53", 4)]
    assert got[2].start == (7.0, 8.0, 9.0) and got[2].end == (2.0, 8.0, 9.0)
    assert got[4].start == (1.0, 1.0, 1.0) and got[4].end == (2.0, 1.0, 1.0)


def test_g53_words_are_machine_coordinates_for_that_block_only():
    got = blocks("G0 X1 Y2 Z3\nG53 G0 Z-10\nX5")
    g53 = got[1]
    assert g53.machine_coordinates and g53.end[2] == -10.0
    assert math.isnan(g53.end[0]) and math.isnan(g53.end[1])
    assert not got[2].machine_coordinates
    assert got[2].start == (1.0, 2.0, -10.0)  # standalone: the word taken as a program coordinate


# --- arcs ---------------------------------------------------------------------------------------

# The plane's axes (u, v) and its normal n, as RS274/NGC names them (G18: Z then X).
PLANES = {"G17": ("XY", "IJ", (0, 0, 1)), "G18": ("ZX", "KI", (0, 1, 0)), "G19": ("YZ", "JK", (1, 0, 0))}


def _vec(plane, u, v):
    (a, b), _, _ = PLANES[plane]
    out = {"X": 0.0, "Y": 0.0, "Z": 0.0}
    out[a], out[b] = u, v
    return np.array([out["X"], out["Y"], out["Z"]])


def _words(plane, u, v, letters=None):
    a, b = letters or PLANES[plane][0]
    return f"{a}{u:.9f} {b}{v:.9f}"


@pytest.mark.parametrize("plane", ["G17", "G18", "G19"])
@pytest.mark.parametrize("code", ["G2", "G3"])
def test_quarter_arc_turns_clockwise_for_g2_seen_from_the_normal_axis(plane, code):
    """From (u, v) = (10, 0) to (0, 10) about the origin: G3 a quarter turn, G2 three quarters.

    The expected middle point is the start turned about the plane's normal by half the sweep,
    positive (right-hand rule, counter-clockwise seen from +n) for G3, negative for G2.
    """
    centre = _words(plane, -10, 0, PLANES[plane][1])
    text = f"{plane} G0 {_words(plane, 10, 0)}\n{code} {_words(plane, 0, 10)} {centre} F100"
    arc = blocks(text)[1]
    sweep = math.pi / 2 if code == "G3" else -3 * math.pi / 2
    assert arc.arc.sweep_rad == pytest.approx(sweep)
    assert arc.arc.clockwise == (code == "G2")
    start = _vec(plane, 10, 0)
    np.testing.assert_allclose(arc.point(0.5), rotate(start, PLANES[plane][2], sweep / 2), atol=1e-12)
    np.testing.assert_allclose(arc.point(1.0), _vec(plane, 0, 10), atol=1e-12)
    np.testing.assert_allclose(arc.arc.centre, (0, 0, 0), atol=1e-12)


def test_arc_directions_by_hand_in_each_plane():
    # G17 G2 from (10,0) to (0,10): clockwise from above goes by -Y: middle (-7.07, -7.07, 0).
    # G18 G3 from X0 Z10 to X10 Z0: seen from +Y (X right, Z down) the start is at the bottom,
    # the end at the right: a quarter counter-clockwise; middle X 7.07, Z 7.07.
    # G19 G2 from Y0 Z10 to Y10 Z0: seen from +X (Y right, Z up), top to right: clockwise quarter.
    cases = [
        ("G17 G0 X10 Y0\nG2 X0 Y10 I-10 J0 F1", (-10 * S, -10 * S, 0.0)),
        ("G18 G0 X0 Z10\nG3 X10 Z0 I0 K-10 F1", (10 * S, 0.0, 10 * S)),
        ("G19 G0 Y0 Z10\nG2 Y10 Z0 J0 K-10 F1", (0.0, 10 * S, 10 * S)),
    ]
    for text, middle in cases:
        np.testing.assert_allclose(blocks(text)[1].point(0.5), middle, atol=1e-12)


@pytest.mark.parametrize("plane", ["G17", "G18", "G19"])
def test_r_arcs_short_and_long_in_each_plane(plane):
    """From (u, v) = (10, 0) to (0, 10), R 10 (centres at the origin or at (10, 10)).

    G3 R10: the origin, a quarter, middle (7.07, 7.07). G3 R-10: (10, 10), three quarters,
    middle (10 + 7.07, 10 + 7.07). G2 R10: (10, 10), a quarter, middle (10 - 7.07, 10 - 7.07).
    G2 R-10: the origin, three quarters, middle (-7.07, -7.07).
    """
    expected = {
        "G3 R10": ((0, 0), math.pi / 2, (7.0710678, 7.0710678)),
        "G3 R-10": ((10, 10), 3 * math.pi / 2, (17.0710678, 17.0710678)),
        "G2 R10": ((10, 10), -math.pi / 2, (2.9289322, 2.9289322)),
        "G2 R-10": ((0, 0), -3 * math.pi / 2, (-7.0710678, -7.0710678)),
    }
    for words, (centre, sweep, middle) in expected.items():
        code, radius = words.split()
        text = f"{plane} G0 {_words(plane, 10, 0)}\n{code} {_words(plane, 0, 10)} {radius} F100"
        arc = blocks(text)[1]
        np.testing.assert_allclose(arc.arc.centre, _vec(plane, *centre), atol=1e-9)
        assert arc.arc.sweep_rad == pytest.approx(sweep)
        np.testing.assert_allclose(arc.point(0.5), _vec(plane, *middle), atol=1e-6)


def test_half_circle_r_arc_bulges_to_the_side_of_its_direction():
    # (0,0) to (10,0), R5: centre (5,0); G2 clockwise from above passes over the top (5, 5)
    np.testing.assert_allclose(blocks("G0 X0 Y0\nG2 X10 Y0 R5 F1")[1].point(0.5), (5, 5, 0), atol=1e-12)
    np.testing.assert_allclose(blocks("G0 X0 Y0\nG3 X10 Y0 R5 F1")[1].point(0.5), (5, -5, 0), atol=1e-12)


def test_ijk_are_incremental_by_default_and_absolute_under_g90_1():
    incremental = blocks("G0 X10 Y0\nG3 X0 Y10 I-10 J0 F1")[1]
    absolute = blocks("G90.1 G0 X10 Y0\nG3 X0 Y10 I0 J0 F1")[1]
    assert incremental.arc.centre == absolute.arc.centre == (0.0, 0.0, 0.0)
    # under G55 (5, 5, 0) an absolute centre I0 J0 is the work origin, (5, 5)
    shifted = blocks("G55 G90.1 G0 X10 Y0\nG3 X0 Y10 I0 J0 F1", offsets={"G55": (5.0, 5.0, 0.0)})[1]
    assert shifted.arc.centre == (5.0, 5.0, 0.0)
    assert blocks("G90.1 G0 X10 Y0\nG91.1 G3 X0 Y10 I-10 J0 F1")[1].arc.centre == (0.0, 0.0, 0.0)


def test_a_helix_moves_along_the_normal_linearly_in_the_angle():
    # (10,0,0) G3 to (0,10,5) about the origin: a quarter turn rising 5; middle (7.07, 7.07, 2.5)
    helix = blocks("G0 X10 Y0 Z0\nG3 X0 Y10 Z5 I-10 J0 F100")[1]
    np.testing.assert_allclose(helix.point(0.5), (10 * S, 10 * S, 2.5), atol=1e-12)
    assert helix.arc.axial_mm == 5.0
    assert helix.length_mm() == pytest.approx(math.hypot(10 * math.pi / 2, 5))


@pytest.mark.parametrize("plane", ["G17", "G18", "G19"])
def test_a_helix_in_each_plane_rises_along_its_normal(plane):
    """G3 from (u, v) = (10, 0) to (0, 10) about the origin, 5 along +n: middle = start turned by
    45 deg about n, plus 2.5 n."""
    (a, b), (i, j), normal = PLANES[plane]
    letter = "XYZ"[normal.index(1)]
    text = f"{plane} G0 {a}10\nG3 {a}0 {b}10 {letter}5 {i}-10 {j}0 F100"
    helix = blocks(text)[1]
    expected = rotate(_vec(plane, 10, 0), normal, math.pi / 4) + 2.5 * np.asarray(normal)
    np.testing.assert_allclose(helix.point(0.5), expected, atol=1e-12)
    np.testing.assert_allclose(helix.point(1.0), _vec(plane, 0, 10) + 5 * np.asarray(normal), atol=1e-12)


def test_r_in_inches():
    # (0,0) to (1,0) in, R.5 in: a half circle of 12.7 mm about (12.7, 0); G2 passes over the top
    arc = blocks("G20 G0 X0 Y0\nG2 X1 Y0 R.5 F1")[1]
    np.testing.assert_allclose(arc.arc.centre, (12.7, 0, 0), atol=1e-12)
    np.testing.assert_allclose(arc.point(0.5), (12.7, 12.7, 0), atol=1e-12)


def test_a_full_circle_and_its_turns():
    # end = start: a full turn; with P2 two. G2 from (10,0,0) about the origin descending 4:
    # at t = 1/4 a quarter of a turn (P1: clockwise to (0,-10)) or half a turn (P2: to (-10,0)).
    one = blocks("G0 X10 Y0 Z0\nG2 X10 Y0 Z-4 I-10 J0 F100")[1]
    two = blocks("G0 X10 Y0 Z0\nG2 X10 Y0 Z-4 I-10 J0 P2 F100")[1]
    assert one.arc.sweep_rad == pytest.approx(-2 * math.pi)
    assert two.arc.sweep_rad == pytest.approx(-4 * math.pi)
    np.testing.assert_allclose(one.point(0.25), (0, -10, -1), atol=1e-12)
    np.testing.assert_allclose(two.point(0.25), (-10, 0, -1), atol=1e-12)
    assert two.length_mm() == pytest.approx(math.hypot(40 * math.pi, 4))


def test_an_end_point_off_the_circle_within_0_002_mm_is_accepted_beyond_refused():
    # start (0,0), centre (5,0): r = 5. End (10, 0.12): r1 = sqrt(25.0144) = 5.00144 (off 0.0014)
    assert blocks("G0 X0 Y0\nG2 X10 Y0.12 I5 J0 F1")[1].arc.end_radius_mm == pytest.approx(5.00144, abs=1e-5)
    # End (10, 0.15): r1 = sqrt(25.0225) = 5.00225, off by 0.00225 > 0.002
    error = refusal("G0 X0 Y0\nG2 X10 Y0.15 I5 J0 F1")
    assert error.line == 2 and error.word == "G2" and "off the arc's circle" in str(error)


def test_chord_params_keep_the_polyline_within_the_chord_tolerance():
    arc = blocks("G0 X10 Y0\nG3 X-10 Y0 I-10 J0 F1")[1]
    for chord in (1.0, 0.01, 0.001):
        t = arc.chord_params(chord)
        assert t[0] == 0.0 and t[-1] == 1.0 and np.all(np.diff(t) > 0)
        points = arc.point(t)
        midpoints = 0.5 * (points[1:] + points[:-1])
        sagitta = 10.0 - np.linalg.norm(midpoints[:, :2], axis=1)  # the circle is about the origin
        assert sagitta.max() <= chord + 1e-12
        # not wastefully fine: one step fewer would exceed the tolerance
        n = len(t) - 1
        assert n == 1 or 10 * (1 - math.cos(math.pi / (n - 1) / 2)) > chord or math.pi / (n - 1) > math.pi / 2
    assert blocks("G0 X1")[0].chord_params(0.001).tolist() == [0.0, 1.0]


def test_reversed_arc_traverses_the_same_points():
    forward = blocks("G0 X10 Y0\nG2 X0 Y10 R-10 F1")[1]
    backward = blocks("G0 X0 Y10\nG3 X10 Y0 R-10 F1")[1]
    t = np.linspace(0, 1, 9)
    np.testing.assert_allclose(forward.point(t), backward.point(1 - t), atol=1e-9)


def test_the_issue_example_g2_r1_99():
    """``g2 r1.99 x1.6 y-1.1`` from the origin, worked by hand.

    Chord 1.94165 (sqrt(1.6^2 + 1.1^2)), half 0.970824; the centre stands 1.737124
    (sqrt(1.99^2 - 0.970824^2)) off the chord's middle (0.8, -0.55), to the right of the chord
    for a short clockwise arc: (0.8, -0.55) - 1.737124 (0.566529, 0.824041) = (-0.18413, -1.98146).
    """
    arc = blocks("g0 x0 y0\ng2 r1.99 x1.6 y-1.1 f100")[1]
    np.testing.assert_allclose(arc.arc.centre[:2], (-0.18413, -1.98146), atol=2e-5)
    assert arc.arc.radius_mm == pytest.approx(1.99) and arc.arc.end_radius_mm == pytest.approx(1.99)
    assert -math.pi < arc.arc.sweep_rad < 0


# --- the fixture programs, each checked by hand -------------------------------------------------


def _read(name):
    with open(PROGRAMS / name) as lines:
        return list(parse(lines))


def test_cam_post_program_with_header_and_tool_change():
    got = _read("cam_post_pocket.nc")
    # lines with motion: N20 (G53), N45, N50, N55, N60, N65, N70, N75, N80, N85, N90, N95, N105 (G53), N115 (G28)
    assert len(got) == 14
    assert [b.n for b in got] == [20, 45, 50, 55, 60, 65, 70, 75, 80, 85, 90, 95, 105, 115]
    assert got[0].machine_coordinates and got[12].machine_coordinates
    assert got[2].end == (15.0, 0.0, 15.0)  # N50 G43 Z15. H1: a G0
    assert got[11].end == (15.0, -20.0, 15.0)  # N95: the last programmed end point
    assert got[13].motion == "G28" and got[13].via == (15.0, -20.0, 0.0)  # G91 X0 Y0 from (15,-20,0)
    # the cut: Z 7 down (5 to -2), X 5, two quarter circles of R20 (each 10 pi), Y 10, a quarter of
    # R10 (5 pi), X 25: 47 + 25 pi mm at 300 and 800 mm/min
    cutting = [b for b in got if b.motion in ("G1", "G2", "G3")]
    assert sum(b.length_mm() for b in cutting) == pytest.approx(47 + 25 * math.pi)
    assert {b.feed_mm_min for b in cutting} == {300.0, 800.0}
    np.testing.assert_allclose(got[8].point(0.5), (-20.0, -5.0, -2.0))
    np.testing.assert_allclose(got[9].point(0.5), (-10 - 10 * S, -10 - 10 * S, -2.0), atol=1e-12)


def test_program_without_spaces_in_inches():
    got = _read("no_spaces_inch.nc")
    assert len(got) == 9 and [b.n for b in got] == [20, 30, 40, 50, 60, 70, 80, 90, 100]
    assert got[-1].end == pytest.approx((0.0, 0.0, 12.7))  # Z.5 in
    assert got[1].feed_mm_min == pytest.approx(508.0) and got[2].feed_mm_min == pytest.approx(1016.0)
    # N0050 G3 X3. Y1. I0. J1. from (2, 0) in: centre (2, 1) in, a quarter counter-clockwise,
    # middle at -45 deg: (2 + 0.70711, 1 - 0.70711) in
    np.testing.assert_allclose(got[3].point(0.5), (25.4 * (2 + S), 25.4 * (1 - S), -1.27), atol=1e-9)
    assert got[3].end == pytest.approx((76.2, 25.4, -1.27))


def test_lower_case_program_with_modal_r_arcs():
    got = _read("lower_case_modal_r.nc")
    assert len(got) == 9
    assert [b.motion for b in got] == ["G0", "G1", "G2", "G1", "G2", "G2", "G3", "G3", "G0"]
    assert got[-1].end == (30.0, 10.0, 2.0)
    # g2 x20 y0 r5 from (10,0): centre (15,0), over the top (15,5); modal x30 r5: (25,5)
    np.testing.assert_allclose(got[4].point(0.5), (15, 5, -1), atol=1e-12)
    np.testing.assert_allclose(got[5].point(0.5), (25, 5, -1), atol=1e-12)
    # g3 x35 y5 r5 from (30,0): centre (30,5), a quarter; middle (30 + 3.5355, 5 - 3.5355)
    np.testing.assert_allclose(got[6].point(0.5), (30 + 5 * S, 5 - 5 * S, -1), atol=1e-12)
    # modal g3 x30 y10 r-5 from (35,5): centre (35,10), three quarters, middle at 45 deg
    np.testing.assert_allclose(got[7].arc.centre, (35, 10, -1), atol=1e-12)
    np.testing.assert_allclose(got[7].point(0.5), (35 + 5 * S, 10 + 5 * S, -1), atol=1e-12)


def test_five_axis_program_with_table_moves_and_arcs_in_g18_g19():
    got = _read("five_axis_planes.nc")
    assert len(got) == 9
    assert got[1].end_ac == (30.0, 90.0) and got[1].feed_mm_min is None  # G0 of the table alone
    assert got[2].feed_mm_min == 600.0 and got[2].end_ac == (45.0, 90.0)  # deg/min
    assert got[3].feed_mm_min == 1200.0 and got[3].end_ac == (30.0, 45.0)
    # G18 G3 X20 Z10 I0 K-10 from (10,5,20): centre X10 Z10, a quarter from +Z towards +X
    np.testing.assert_allclose(got[4].point(0.5), (10 + 10 * S, 5, 10 + 10 * S), atol=1e-12)
    # G19 G2 Y15 Z0 J0 K-10 from (20,5,10): centre Y5 Z0, clockwise from +X: from +Z to +Y
    np.testing.assert_allclose(got[5].point(0.5), (20, 5 + 10 * S, 10 * S), atol=1e-12)
    assert got[6].end == (20.0, 15.0, 5.0) and got[7].dwell_s == 0.5
    assert got[-1].end == (20.0, 15.0, 50.0) and got[-1].end_ac == (0.0, 0.0)


# --- refusals: exit 2 with the line and the word ------------------------------------------------

REFUSED = [
    ("G81 X0 Y0 Z-5 R1 F100", "G81", "not supported"),
    ("G83 X0 Y0 Z-5 R1 Q1 F100", "G83", "not supported"),
    ("G41 D1 X5", "G41", "not supported"),
    ("G42 X5", "G42", "not supported"),
    ("G5.1 X5 Y5 I1 J1", "G5.1", "not supported"),
    ("G5 X5 Y5 I1 J1 P1 Q1", "G5", "not supported"),
    ("o100 sub", "o100", "not supported"),
    ("#1 = 5", "#1=5", "not supported"),
    ("G0 X#1", "X#1", "not supported"),
    ("G0 X[1+2]", "X[1+2]", "not supported"),
    ("G0 B5", "B5", "not supported"),
    ("G7 X1", "G7", "not supported"),
    ("M7", "M7", "not supported"),
    ("G0 X1.2.3", "X1.2.3", "not a number"),
    ("G1 X5", "G1", "before any feed"),
    ("X5", "X5", "no motion mode"),
    ("G2 X5 Y5 F100", "G2", "neither I/J/K nor R"),
    ("G2 X10 Y0 R4 F100", "R4", "smaller than half the chord"),
    ("G0 X1 X2", "X2", "second X word"),
    ("G0 G1 X5 F100", "G1", "second motion code"),
    ("G90 G91 X5", "G91", "second distance code"),
    ("G2 X10 I5 R5 F100", "R5", "cannot be given with I/J/K"),
    ("G17 G2 X10 I5 K1 F100", "K1", "not an offset of a G17 arc"),
    ("G4", "G4", "no dwell time"),
    ("G4 P1 X1", "X1", "cannot be given with P"),
    ("G0 X1 H1", "H1", "no meaning"),
    ("G1 X1 P2 F100", "P2", "no meaning"),
    ("G0 X1 (unclosed", "(", "not closed"),
    ("N10.5 G0 X1", "N10.5", "not a line number"),
    ("G1 X1 F0", "F0", "not a positive feed"),
    ("G91 G53 G0 Z0", "G53", "not supported under G91"),
    ("G2 X1 Y1 R1 F1\nG53 X0", "G53", "not supported with G2"),
    ("/G0 X1", "/", "not supported"),
    ("G0 G28 X1", "G0", "cannot share a line with G28"),
    ("G2 I5 F100", "G2", "no end point"),
]


@pytest.mark.parametrize(("line", "word", "reason"), REFUSED)
def test_each_refusal_names_its_line_and_word(line, word, reason):
    error = refusal("(a first line)\nG21\n" + line)
    expected_line = 3 + line.count("\n")
    assert error.line == expected_line and error.word == word
    assert str(error).startswith(f"line {expected_line}: {word} ")
    assert reason in str(error)


def test_binary_content_is_refused_naming_its_line(tmp_path):
    assert refusal("G0 X1\nG0\x00X2").line == 2
    error = refusal_of(parse([b"G0 X1\n", b"\xff\xfe\x00G\n"]))
    assert error.line == 2 and str(error).startswith("line 2: ")
    path = tmp_path / "binary.nc"
    path.write_bytes(b"G0 X1\n" + bytes(range(128, 256)) * 4)
    with open(path, encoding="utf-8") as text_file:  # the decoder fails
        assert str(refusal_of(parse(text_file))).startswith("line ")
    with open(path, "rb") as binary_file:
        assert refusal_of(parse(binary_file)).line == 2


def test_a_line_without_end_is_refused_without_reading_the_file_whole(tmp_path):
    path = tmp_path / "no_newlines.nc"
    path.write_bytes(b"G0 X1\n" + b"G1" * 1_000_000)  # 2 MB on one line
    for mode in ("rb", "r"):
        with open(path, mode) as lines:
            error = refusal_of(parse(lines))
            assert error.line == 2 and "longer than" in str(error)
            assert lines.tell() < 300_000  # the reader stopped after one bounded piece of the 2 MB (4 x 65537)


def test_a_long_line_of_wide_characters_is_one_line_in_either_mode(tmp_path):
    """A line's length is counted in characters: a comment of 40,000 two-byte characters (80 kB) is one line
    read whole, the next line numbered 3, in text and in binary mode; one of 70,000 is refused on its line,
    never cut in the middle of a character."""
    path = tmp_path / "wide.nc"
    path.write_text("G0 X1\n(" + "\u00e9" * 40_000 + ")\nG0 X2 Y3\n", encoding="utf-8")
    for mode in ("rb", "r"):
        with open(path, mode) as lines:
            blocks = list(parse(lines))
        assert [b.line for b in blocks] == [1, 3] and tuple(blocks[-1].end[:2]) == (2.0, 3.0)
    path.write_text("G0 X1\n(" + "\u00e9" * 70_000 + ")\n", encoding="utf-8")
    for mode in ("rb", "r"):
        with open(path, mode) as lines:
            error = refusal_of(parse(lines))
        assert error.line == 2 and "longer than" in str(error)


def refusal_of(iterator):
    with pytest.raises(GCodeError) as caught:
        list(iterator)
    return caught.value


def test_gcode_error_is_an_input_error_whose_message_starts_with_the_line():
    error = refusal("G0 X1\n\n\nG81 Z-1")
    assert isinstance(error, InputError) and error.line == 4 and error.word == "G81"
    assert str(error) == "line 4: G81 is not supported (canned cycles)"


# --- streaming ----------------------------------------------------------------------------------


def _generated(n):
    """A program of ``n`` motion lines, produced on the fly (never held)."""
    yield "G21 G90 G17 F1000"
    for i in range(n):
        if i % 3 == 2:
            yield f"N{i} G2 X{(i % 100) * 0.5:.3f} Y{(i % 7) * 1.0:.3f} R200."
        else:
            yield f"N{i} G1 X{(i % 100) * 0.5:.3f} Y{(i % 7) * 1.0:.3f} Z{-(i % 5) * 0.1:.2f}"


def _peak_bytes(n):
    """Peak traced memory (bytes) of parsing ``n`` generated lines, blocks dropped as they come."""
    tracemalloc.start()
    try:
        count = sum(1 for _ in parse(_generated(n)))
        return count, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_parse_is_lazy_it_yields_before_reading_the_rest():
    def endless():
        while True:
            yield "G0 X1"

    stream = parse(endless())
    assert next(stream).end == (1.0, 0.0, 0.0) and next(stream).line == 2


def test_memory_does_not_grow_with_the_program():
    """5,000 lines parse in the same peak memory as 500: held blocks (about 1 kB each) would add MBs."""
    small_count, small = _peak_bytes(500)
    count, peak = _peak_bytes(5_000)
    assert (small_count, count) == (500, 5_000)
    assert peak < small + 64 * 1024


@pytest.mark.slow
def test_a_200k_line_program_streams_in_bounded_memory():
    small_count, small = _peak_bytes(2_000)
    count, peak = _peak_bytes(200_000)
    assert count == 200_000
    assert peak < small + 64 * 1024  # holding the blocks would take some 200 MB


# --- properties ---------------------------------------------------------------------------------

coordinate = st.integers(-99999, 99999).map(lambda k: k / 1000)  # mm to the micrometre


def _spell(value, draw):
    """``value`` written as a post or a person might: 3 decimals, trailing zeros dropped, '+'."""
    text = f"{value:.3f}".rstrip("0")  # "53." for 53, "-0.5" for -0.5
    if text.startswith("-0.") and len(text) > 3 and draw(st.booleans()):
        text = "-" + text[2:]  # "-.5"
    elif text.startswith("0.") and len(text) > 2 and draw(st.booleans()):
        text = text[1:]  # ".5"
    if not text.startswith("-") and draw(st.booleans()):
        text = "+" + text
    return text


@st.composite
def polyline_programs(draw):
    points = draw(st.lists(st.tuples(coordinate, coordinate, coordinate), min_size=1, max_size=12))
    lines = ["G21 G90 F500"]
    for i, point in enumerate(points):
        words = [("G" + draw(st.sampled_from(["1", "01"]))) if i == 0 or draw(st.booleans()) else ""]
        words += [letter + _spell(value, draw) for letter, value in zip("XYZ", point)]
        order = draw(st.permutations(words))
        gap = draw(st.sampled_from(["", " ", "  ", "\t"]))
        text = gap.join(w for w in order if w)
        lines.append(text.lower() if draw(st.booleans()) else text)
    return points, lines


@settings(max_examples=60, deadline=None)
@given(polyline_programs())
def test_a_polyline_parses_to_its_points_however_it_is_spelt(program):
    points, lines = program
    got = list(parse(lines))
    assert [b.end for b in got] == [tuple(p) for p in points]
    assert all(b.motion == "G1" and b.feed_mm_min == 500.0 for b in got)


@settings(max_examples=60, deadline=None)
@given(
    st.floats(0.5, 50),
    st.floats(-math.pi, math.pi),
    st.floats(0.05, math.pi - 0.05) | st.floats(math.pi + 0.05, 2 * math.pi - 0.05),  # R is ill-posed at pi
    st.sampled_from(["G17", "G18", "G19"]),
    st.booleans(),
)
def test_an_arc_given_by_r_equals_the_same_arc_given_by_its_centre(radius, a0, sweep, plane, clockwise):
    """The same circle written both ways: start and end on it, centre at the origin."""
    a1 = a0 - sweep if clockwise else a0 + sweep
    start = (radius * math.cos(a0), radius * math.sin(a0))
    end = (radius * math.cos(a1), radius * math.sin(a1))
    code = "G2" if clockwise else "G3"
    r_word = f"R{radius if sweep <= math.pi else -radius:.9f}"
    lead = f"{plane} G0 {_words(plane, *start)}\n"
    target = _words(plane, *end)
    centre = _words(plane, -start[0], -start[1], PLANES[plane][1])
    by_r = blocks(lead + f"{code} {target} {r_word} F1")[1]
    by_centre = blocks(lead + f"{code} {target} {centre} F1")[1]
    np.testing.assert_allclose(by_r.arc.centre, (0, 0, 0), atol=1e-5)
    assert by_r.arc.sweep_rad == pytest.approx(by_centre.arc.sweep_rad, abs=1e-6)
    assert by_centre.arc.sweep_rad == pytest.approx(-sweep if clockwise else sweep, abs=1e-6)
    np.testing.assert_allclose(by_r.point(0.5), by_centre.point(0.5), atol=1e-5)


def test_block_is_frozen():
    block = blocks("G0 X1")[0]
    assert isinstance(block, Block)
    with pytest.raises(AttributeError):
        block.line = 2


# --- hostile inputs: every line answered by blocks or by one `line N:` refusal --------------------


@pytest.mark.parametrize(
    "text, word, reason",
    [
        ("G0 X1e308", "X1e308", "exponent notation"),  # no controller reads exponents: not a huge X
        ("G0 x1E3", "x1E3", "exponent notation"),
        ("G0 X1000001", "X1000001", "beyond 1000000"),
        ("G0 X" + "9" * 400, "X999", "beyond 1000000"),  # float('9' * 400) is inf: refused, never infinite
        ("G1 F100 X0\nG2 X0 I5 P1000000000", "P1000000000", "beyond 1000000"),
        ("N" + "1" * 5000 + " G0 X1", "N111", "more than 12 digits"),
    ],
)
def test_numbers_no_part_program_holds_are_refused_naming_the_word(text, word, reason):
    caught = refusal(text)
    assert caught.word.startswith(word) and reason in caught.reason
    assert len(str(caught)) < 200  # one readable line, even for a 5000-digit word


def test_an_o_program_number_alone_at_the_top_is_refused_saying_o_words_are_not_supported():
    caught = refusal("O1234\nG0 X1")
    assert caught.line == 1 and caught.word == "O1234"
    assert "O program numbers" in caught.reason and "not supported" in caught.reason


@pytest.mark.parametrize(
    "text, count",
    [
        ("", 0),
        ("(only a comment)\n; and another\n%\n", 0),
        ("M30\n", 0),
        ("\ufeffG0 X1 Y2\n", 1),  # a UTF-8 byte-order mark before the first word
        ("G0\tX1\tY2\n", 1),
        ("G0 X1\r\nG0 Y2\r\n", 2),
        ("g21 g90\ng0 x1 y2 z3\ng1 x2 f100\nm30\n", 2),
    ],
)
def test_empty_commented_bom_tab_crlf_and_lower_case_programs_parse(text, count):
    got = list(parse(io.BytesIO(text.encode("utf-8"))))
    assert len(got) == count
    if count:
        assert got[0].end[:2] == (1.0, 2.0) or got[0].end[0] == 1.0


_SOUP_WORDS = st.sampled_from(list("GMXYZACIJKRFPNSTHOEQ#[(;% .-+\t")) | st.sampled_from(
    ["G0", "G1", "G2", "G3", "G4", "G17", "G18", "G19", "G20", "G21", "G28", "G53", "G90", "G91", "M30", "G91.1"]
)
_SOUP_NUMBERS = st.floats(-1e7, 1e7, allow_nan=False).map(lambda x: f"{x:.4f}") | st.sampled_from(
    ["0", "1.", ".5", "-0.", "1.2.3", "1e3", "", "5"]
)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.lists(st.tuples(_SOUP_WORDS, _SOUP_NUMBERS), max_size=6), max_size=6))
def test_a_soup_of_words_parses_to_finite_blocks_or_is_refused_on_its_line(soup):
    """Random words, numbers and symbols: blocks of finite numbers, or a GCodeError naming a line of the file."""
    lines = ["".join(w + n for w, n in line) for line in soup]
    try:
        got = list(parse(lines, start=(1.0, 2.0, 3.0)))
    except GCodeError as refused:
        assert 1 <= refused.line <= len(lines) and str(refused).startswith(f"line {refused.line}: ")
        assert "\n" not in str(refused)
        return
    for b in got:
        assert 1 <= b.line <= len(lines)
        unresolved = b.motion == "G28" or b.machine_coordinates  # NaN ends: the machine's to resolve
        finite = [*b.start, *b.start_ac, *b.end_ac] + ([] if unresolved else list(b.end))
        assert all(math.isfinite(v) for v in finite)
        assert unresolved or math.isfinite(b.length_mm())


@pytest.mark.parametrize(
    "text, reader", [("G1 X1 I5 F100", "G2/G3"), ("G0 X1 R5", "G2/G3"), ("G0 H1", "G43"), ("G0 X1 Q1", "G64")]
)
def test_a_word_nothing_on_its_line_reads_is_refused_saying_what_reads_it(text, reader):
    caught = refusal(text)
    assert "no meaning on this line" in caught.reason and reader in caught.reason

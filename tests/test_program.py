"""The part-program check (``verne-mb program``) against paths that share no code with it.

Each test names the physical property it checks: the first failing point of
a line into an obstacle where a scan of the one-pose check finds it; an arc
that leaves the workspace while its chord stays inside; slider speeds equal
to finite differences of the closed-form inverse kinematics at the feed; the
table's turn equal to a hand-built rotation; the error of a machine as built
at block ends equal to an independent solve; the command's exit statuses,
messages, streaming and interruption.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from verne_mb import cli
from verne_mb.kinematics import closure, inverse
from verne_mb.model import params
from verne_mb.program import frames
from verne_mb.program.check import ProgramChecker
from verne_mb.program.run import Program, Summary
from verne_mb.verdict.checker import Checker

REPO = Path(__file__).resolve().parents[1]
AS_BUILT = REPO / "models" / "examples" / "verne_as_built.toml"
TOOL = 50.0


@pytest.fixture(scope="module")
def program(nominal):
    """The nominal machine driven by its own model, default setup, 1 mm step."""
    return Program(ProgramChecker(nominal, None, TOOL, "coal"), frames.load_setup(None, nominal.z_table), 1.0, 0.001)


def check(program, text: str):
    """The records of a program text and its summary."""
    recs = list(program.records(program.blocks(text.splitlines())))
    s = Summary()
    for r in recs:
        s.add(r)
    return recs, s


def machine_of(p, X):
    """Program-frame points (N, 3) on the untilted table in the machine frame, by hand: origin + (X, -Y, -Z)."""
    X = np.atleast_2d(np.asarray(X, dtype=float))
    return np.array([0.0, 0.0, p.z_table]) + X * np.array([1.0, -1.0, -1.0])


def feasible_by_check(p, checker, U, machine):
    """The one-pose verdict at tool tip U (machine frame): multibody IK of the tool tip, then ``Checker.check``."""
    ik = inverse.solve(machine, U, d_pu_mm=p.l_p1 + TOOL)
    if not ik.solved:
        return False
    return checker.check(ik.rho_mm, TOOL, "coal", margins=False).feasible


def test_first_failure_of_a_line_into_the_table_is_where_a_scan_of_check_finds_it(program, nominal, machine):
    """A plunge from 5 mm above the table's face to 5 mm below it: the first failing point lies within one step
    after the first infeasible point of a fine scan (0.01 mm) of the one-pose check along the same line."""
    recs, s = check(program, "G90 G0 X20 Y-10 Z5\nG1 Z-5 F600\n")
    assert recs[0].status == "ok"
    plunge = recs[1]
    assert plunge.status in ("table", "collision") and s.status == "fails"
    s_fail = plunge.failure_dict()["s_mm"]
    checker = Checker(machine)
    Z = 5.0 - np.arange(0.0, 10.0 + 1e-9, 0.01)
    U = machine_of(nominal, np.c_[np.full_like(Z, 20.0), np.full_like(Z, -10.0), Z])
    lo, hi = 0, len(Z) - 1  # feasible at the top, not at the bottom: bisect the scan's first infeasible point
    assert feasible_by_check(nominal, checker, U[lo], machine) and not feasible_by_check(
        nominal, checker, U[hi], machine
    )
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if feasible_by_check(nominal, checker, U[mid], machine) else (lo, mid)
    s_scan = 5.0 - Z[hi]
    assert s_scan - 0.01 <= s_fail < s_scan + 1.0  # the checker's points are 1 mm apart
    assert plunge.path.program_mm[plunge.first_failure][2] <= 1e-9 + 0.0 + 0.01  # at (or just below) the face


def test_an_arc_that_bulges_below_the_table_fails_while_its_chord_passes(program):
    """In the ZX plane, a half circle of radius 20 mm from 2 mm above the face dips 18 mm below it: it fails; the
    straight chord between the same ends stays 2 mm above the face and passes."""
    chord, _ = check(program, "G90 G0 X-20 Y0 Z2\nG1 X20 F1200\n")
    assert [r.status for r in chord] == ["ok", "ok"]
    for arc_code in ("G2", "G3"):
        recs, _ = check(program, f"G90 G18 G0 X-20 Y0 Z2\n{arc_code} X20 Z2 R20 F1200\n")
        arc = recs[1]
        low = arc.path.program_mm[:, 2].min()
        if low < 0.0:  # the half circle that goes down
            assert arc.status in ("table", "collision")
            assert arc.path.program_mm[arc.first_failure][2] <= 0.01
        else:  # the one that goes up stays in the workspace
            assert arc.status == "ok" and low >= 2.0 - 1e-9


def test_slider_speeds_equal_finite_differences_of_the_closed_form_ik(program, nominal):
    """Along a diagonal G1 at 3000 mm/min, each slider's speed at each point is |d rho_i / ds| times the feed,
    d rho / ds by central differences (h = 0.01 mm) of the closed-form IK of the tool tip, taken by hand: equal
    to 1e-5 of the speed limit (the checker's own difference, over 1e-3 mm, is good to about 1e-6 of it)."""
    from verne_mb.kinematics import analytic

    recs, _ = check(program, "G90 G0 X-40 Y-30 Z40\nG1 X40 Y30 Z10 F3000\n")
    line = recs[1]
    a, b = machine_of(nominal, [-40.0, -30.0, 40.0])[0], machine_of(nominal, [40.0, 30.0, 10.0])[0]
    u = (b - a) / np.linalg.norm(b - a)
    h = 0.01
    U = a + line.path.s_mm[:, None] * u
    rp = analytic.ik_of_tool_tip(U + h * u, nominal.l_p1 + TOOL, nominal)[0]
    rm = analytic.ik_of_tool_tip(U - h * u, nominal.l_p1 + TOOL, nominal)[0]
    expected = np.abs(rp - rm) / (2 * h) * 3000.0 / 60.0
    assert expected.max() > 40.0  # a real speed, a fair fraction of the limit
    assert np.abs(line.result.slider_speed_mm_s - expected).max() <= 1e-5 * nominal.slider_speed_max
    assert line.as_dict()["max_slider_speed_mm_s"] == pytest.approx(line.result.slider_speed_mm_s.max())
    # the feed limit is the feed at which the fastest slider just reaches the limit
    limit = nominal.slider_speed_max
    assert line.result.feed_limit == pytest.approx(3000.0 * limit / expected.max(), rel=1e-4)


def test_a_feed_over_the_slider_limit_fails_as_slider_speed_and_its_feed_limit_passes(program, nominal):
    """A G1 programmed five times faster than its feed limit fails as slider_speed; at 0.99 times its feed
    limit the same line passes."""
    recs, _ = check(program, "G90 G0 X-40 Y0 Z20\nG1 X40 F1000\n")
    limit = recs[1].result.feed_limit
    fast, _ = check(program, f"G90 G0 X-40 Y0 Z20\nG1 X40 F{5 * limit:.3f}\n")
    assert fast[1].status == "slider_speed"
    slow, _ = check(program, f"G90 G0 X-40 Y0 Z20\nG1 X40 F{0.99 * limit:.3f}\n")
    assert slow[1].status == "ok"
    assert slow[1].result.slider_speed_mm_s.max() <= nominal.slider_speed_max


def test_a_rapid_is_slowed_to_the_slider_limit_and_never_fails_on_speed(program, nominal):
    """A long G0 moves at rapid_feed unless a slider would exceed its limit: its fastest slider is at most at
    the limit, and its duration at least its length over rapid_feed."""
    recs, _ = check(program, "G90 G0 X-100 Y-100 Z150\nG0 X100 Y100 Z5\n")
    g0 = recs[1]
    assert g0.status == "ok"
    assert g0.result.slider_speed_mm_s.max() <= nominal.slider_speed_max  # not an ulp above it
    length = math.dist((-100, -100, 150), (100, 100, 5))
    assert g0.result.duration_s >= length / (nominal.rapid_feed / 60.0) * (1 - 1e-12)


def test_a_rapid_is_slowed_only_where_a_slider_would_exceed_its_limit(nominal):
    """With the slider limit lowered to 150 mm/s (a stand-in limit), a diagonal G0 runs where it can at
    rapid_feed and elsewhere just at the limit: each point's slider speeds are those of the same line at
    F = rapid_feed (a G1, unslowed) scaled by min(1, limit / its fastest); the rapid takes longer than at the
    rapid feed throughout, and the G1 fails as slider_speed."""
    pc = ProgramChecker(nominal, None, TOOL, "coal")
    pc.limits = dataclasses.replace(pc.limits, slider_speed_max=150.0)
    prog = Program(pc, frames.load_setup(None, nominal.z_table), 1.0, 0.001)
    rapid = nominal.rapid_feed
    g0, _ = check(prog, "G90 G0 X-100 Y-60 Z20\nG0 X100 Y60 Z20\n")
    g1, _ = check(prog, f"G90 G0 X-100 Y-60 Z20\nG1 X100 Y60 Z20 F{rapid:g}\n")
    fast = g1[1].result.slider_speed_mm_s
    assert g1[1].status == "slider_speed" and fast.max() > 150.0 > fast.max(axis=1).min()
    expected = fast * np.minimum(1.0, 150.0 / fast.max(axis=1))[:, None]
    assert np.allclose(g0[1].result.slider_speed_mm_s, expected, rtol=1e-9, atol=1e-9) and g0[1].status == "ok"
    assert (
        g0[1].result.duration_s
        > g1[1].result.duration_s
        == pytest.approx(math.dist((-100, -60), (100, 60)) / (rapid / 60))
    )


def hand_rotation(a_deg: float, c_deg: float) -> np.ndarray:
    a, c = math.radians(a_deg), math.radians(c_deg)
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
    return rx @ rz


def test_the_table_turn_is_the_hand_built_rotation_about_the_pivot():
    """pivot + Rx(A) Rz(C) (origin + (X, -Y, -Z) - pivot) for random points and angles; and one case by hand:
    at A = 90 deg the point 10 mm above an origin 50 mm above the pivot (z down) swings to y = +60 mm."""
    setup = frames.setup_of({"workpiece": {"origin": [3.0, -4.0, 1500.0]}}, 1500.0)
    pivot = np.array([1.0, 2.0, 1550.0])
    rng = np.random.default_rng(5)
    X = rng.uniform(-100, 100, (20, 3))
    ac = rng.uniform(-180, 180, (20, 2))
    got = frames.to_machine(X, ac, setup, pivot)
    for k in range(20):
        p = np.array([3.0, -4.0, 1500.0]) + X[k] * [1, -1, -1]
        assert np.allclose(got[k], pivot + hand_rotation(*ac[k]) @ (p - pivot), atol=1e-9)
    assert np.allclose(frames.to_program(got, ac, setup, pivot), X, atol=1e-9)
    s0 = frames.setup_of({}, 1500.0)
    assert np.allclose(frames.to_machine([[0, 0, 10]], [[90, 0]], s0, [0, 0, 1550]), [[0, 60, 1550]], atol=1e-12)


def test_a_block_that_tilts_the_table_ends_where_the_hand_built_rotation_puts_it(program, nominal):
    """A G1 to X10 Y0 Z30 with A = 20, C = 30: its end in the machine frame is the hand-built turn of the
    program point about the model's pivot; and its points are at most one step apart in the machine frame."""
    recs, _ = check(program, "G90 G0 X0 Y0 Z30\nG1 X10 A20 C30 F2000\n")
    end = recs[1].as_dict()["end_machine_mm"]
    pivot = np.asarray(nominal.table.pivot_mm)
    p = machine_of(nominal, [10.0, 0.0, 30.0])[0]
    assert np.allclose(end, pivot + hand_rotation(20.0, 30.0) @ (p - pivot), atol=1e-9)
    moves = np.linalg.norm(np.diff(recs[1].path.machine_mm, axis=0), axis=1)
    assert moves.max() <= 1.0 + 1e-6 and recs[1].as_dict()["table_deg"] == [20.0, 30.0]


@pytest.mark.parametrize("a_deg", [20.0, -20.0])
def test_on_a_tilted_table_the_vertical_tool_meets_the_face_at_its_rim(program, nominal, a_deg):
    """With the table at A, the program's Z is the height above the turned face; the tool, vertical, of radius r,
    meets the face first with the lowest point of its rim, at Z = r sin|A| (2.7 mm for r = 8, A = 20 deg): the
    first failure of a plunge lies within one 1 mm step above that."""
    recs, _ = check(program, f"G90 G0 X10 Y5 Z20 A{a_deg:g}\nG1 Z-3 F600\n")
    f = recs[1].failure_dict()
    rim = nominal.shapes["tool_radius"] * math.sin(math.radians(abs(a_deg)))
    assert f["constraint"] in ("collision", "table") and rim - 1.0 < f["program_mm"][2] <= rim
    assert recs[1].as_dict()["table_deg"] == [a_deg, 0.0]


def test_table_range_and_table_speed_and_their_precedence(program, nominal):
    """A beyond a_range fails as table_range, named before a plunge below the face at the same point; a table-only
    move at F deg/min turns at F / 60 deg/s: over speed_max it fails as table_speed, below it passes, and its feed
    limit is 60 speed_max unless a slider binds first."""
    a_max = nominal.table.a_range_deg[1]
    recs, _ = check(program, f"G90 G0 X0 Y0 Z-5 A{a_max + 5:g}\nG1 X1 F500\n")
    assert recs[1].status == "table_range" and recs[1].first_failure == 0
    # the verdict at that point, table turned, by the multibody IK and check_batch: it fails there too
    U = recs[1].path.machine_mm[0]
    ik = inverse.solve(program.checker.machine, U, d_pu_mm=nominal.l_p1 + TOOL)
    assert ik.solved
    bv = program.checker.checker.check_batch([ik.rho_mm], TOOL, "coal", table_deg=(a_max + 5, 0.0))
    assert set(bv.violations(0)) & {"table", "collision"}
    vmax = nominal.table.speed_max_deg_s
    fast, _ = check(program, f"G90 G0 X0 Y0 Z20\nG1 A10 F{60 * vmax * 1.5:g}\n")
    slow, _ = check(program, f"G90 G0 X0 Y0 Z20\nG1 A10 F{60 * vmax * 0.5:g}\n")
    assert fast[1].status == "table_speed" and slow[1].status == "ok"
    assert slow[1].result.duration_s == pytest.approx(10.0 / (0.5 * vmax))
    assert slow[1].result.feed_limit <= 60 * vmax * (1 + 1e-9)


def test_as_built_errors_at_block_ends_equal_an_independent_solve(nominal):
    """The machine as built driven by the nominal controller: at each block end the tool tip's error equals that
    of an independent path (the nominal multibody IK, then the as-built machine's cold forward solve); with the
    as-built model as its own controller its strokes are the as-built multibody IK's, whose cold forward solve puts
    the tool tip on the path (what compensation leaves)."""
    built = params.load(AS_BUILT)
    prog = Program(ProgramChecker(built, nominal, TOOL, "paper"), frames.load_setup(None, built.z_table), 5.0, 0.01)
    recs, s = check(prog, "G90 G0 X-30 Y20 Z40\nG1 X30 F2000\nG1 Y-20 Z20\n")
    ideal, real = closure.build(nominal), closure.build(built)
    for r in recs:
        U = r.path.machine_mm[-1]
        ik = inverse.solve(ideal, U, d_pu_mm=nominal.l_p1 + TOOL)
        fk = closure.solve(real, ik.rho_mm)
        P = np.array([fk.pose.x_mm, fk.pose.y_mm, fk.pose.z_mm])
        R = closure.matrices_from_rpy_deg([fk.pose.alpha_deg, fk.pose.rot_y_deg, fk.pose.rot_z_deg])
        expected = np.linalg.norm(P + R[:, 2] * (built.l_p1 + TOOL) - U)
        assert expected > 1e-3  # the as-built machine really is off
        assert r.as_dict()["end_position_error_mm"] == pytest.approx(expected, abs=1e-7)
    same = Program(ProgramChecker(built, built, TOOL, "paper"), frames.load_setup(None, built.z_table), 5.0, 0.01)
    recs, _ = check(same, "G90 G0 X-30 Y20 Z40\nG1 X30 F2000\n")
    for r in recs:  # the controller's strokes are the machine's own inverse kinematics: the tip lands on the path
        U = r.path.machine_mm[-1]
        ik = inverse.solve(real, U, d_pu_mm=built.l_p1 + TOOL)
        assert np.allclose(r.result.rho_mm[-1], ik.rho_mm, atol=1e-6)
        fk = closure.solve(real, ik.rho_mm)
        P = np.array([fk.pose.x_mm, fk.pose.y_mm, fk.pose.z_mm])
        R = closure.matrices_from_rpy_deg([fk.pose.alpha_deg, fk.pose.rot_y_deg, fk.pose.rot_z_deg])
        assert np.linalg.norm(P + R[:, 2] * (built.l_p1 + TOOL) - U) < 1e-6
        assert r.as_dict()["max_position_error_mm"] == 0.0
    diff = Program(ProgramChecker(built, params.load(AS_BUILT), TOOL, "paper"), same.setup, 5.0, 0.01)
    assert diff.checker.same_model  # the same file: one model


@pytest.mark.parametrize("tool", [5.0, 20.0])
def test_the_stock_stops_the_spindle_not_the_tool(nominal, tool):
    """A plunge into a stock whose top is 60 mm above the table, above its centre (the platform level there):
    the tool may enter it, the spindle's nose (l_u above the tool tip) may not: the first failure is a collision
    where the tip is l_u below the top, to within the 1 mm step; without the stock the plunge passes."""
    setup = frames.setup_of({"workpiece": {"stock_min": [-40, -40, 0], "stock_max": [40, 40, 60]}}, nominal.z_table)
    prog = Program(ProgramChecker(nominal, None, tool, "coal"), setup, 1.0, 0.001)
    recs, _ = check(prog, "G90 G0 X0 Y0 Z100\nG1 Z30 F1000\n")
    f = recs[1].failure_dict()
    assert f["constraint"] == "collision"
    assert 60.0 - tool - 1.0 < f["program_mm"][2] <= 60.0 - tool + 1e-9
    bare = Program(ProgramChecker(nominal, None, tool, "coal"), frames.load_setup(None, nominal.z_table), 1.0, 0.001)
    assert [r.status for r in check(bare, "G90 G0 X0 Y0 Z100\nG1 Z30 F1000\n")[0]] == ["ok", "ok"]


def test_g28_returns_to_the_home_strokes_and_g53_words_are_machine_coordinates(program, nominal):
    """G28 ends where the sliders stand at the model's home strokes (the program's start); a G53 block ends at its
    words in the machine frame, an axis not given keeping its machine coordinate."""
    recs, _ = check(program, "G90 G0 X10 Y10 Z30\nG28 Z50\nG53 G0 X10 Z1300\n")
    assert recs[1].block.motion == "G28"
    assert np.allclose(recs[1].result.rho_mm[-1], nominal.home_rho, atol=1e-6)
    via = np.linalg.norm(recs[1].path.program_mm - [10.0, 10.0, 50.0], axis=1).min()
    assert via <= 0.5 + 1e-9  # through its intermediate point, within half a step
    home_y = recs[1].path.machine_mm[-1, 1]
    assert np.allclose(recs[2].as_dict()["end_machine_mm"], [10.0, home_y, 1300.0], atol=1e-9)


def test_the_shipped_example_program_runs_on_the_nominal_machine(capsys):
    """docs/programs.md's example: models/examples/part.nc with its setup passes on the nominal machine (16 blocks,
    the pocket's plunge into the stock allowed to the tool), its last block back at the level table."""
    ex = REPO / "models" / "examples"
    code, out, err = run_cli(
        capsys, "program", str(ex / "part.nc"), "--setup", str(ex / "part_setup.toml"), "--tool", "50", "--json"
    )
    data = json.loads(out)
    assert code == 0, err
    assert data["summary"]["blocks"] == 16 and data["blocks"][-1]["table_deg"] == [0.0, 0.0]
    assert min(b["end_program_mm"][2] for b in data["blocks"]) == -2.0  # into the stock


def test_forked_workers_give_the_same_records_in_program_order(program):
    """The same program checked in chunks of about 40 points on two forked workers and in this process: the same
    blocks in the same order, the same statuses, speeds and strokes."""
    text = "G90 G0 X-30 Y0 Z10\nG1 F2000\n" + "".join(
        f"X{(-1) ** k * 30} Y{k}\nG1 Z{-1 if k == 5 else 10}\n" for k in range(8)
    )
    one = list(program.records(program.blocks(text.splitlines()), chunk_points=40))
    two = list(program.records(program.blocks(text.splitlines()), chunk_points=40, workers=2))
    assert [r.block.line for r in two] == [r.block.line for r in one] == [1] + list(range(3, 19))  # line 2: no motion
    assert [r.status for r in two] == [r.status for r in one] and "ok" in [r.status for r in one]
    assert any(r.status != "ok" for r in one)
    for a, b in zip(one, two):
        assert np.array_equal(a.result.slider_speed_mm_s, b.result.slider_speed_mm_s)
        assert np.array_equal(a.result.rho_mm, b.result.rho_mm, equal_nan=True)


def test_the_setup_places_the_start_the_origin_and_the_work_offsets(nominal):
    """[start] program is the first block's start; G55's offset is added to the words under G55 (program frame);
    an origin 10 mm above the table's face puts the program's Z = 0 there (machine z = z_table - 10)."""
    raw = {
        "workpiece": {"origin": [5.0, 0.0, nominal.z_table - 10.0]},
        "offsets": {"G55": [20.0, -10.0, 0.0]},
        "start": {"program": [0.0, 0.0, 50.0]},
    }
    prog = Program(ProgramChecker(nominal, None, TOOL, "coal"), frames.setup_of(raw, nominal.z_table), 1.0, 0.001)
    recs, _ = check(prog, "G90 G0 X0 Y0 Z5\nG55 G0 X0 Y0 Z5\n")
    assert recs[0].block.start == (0.0, 0.0, 50.0)
    assert recs[0].as_dict()["end_machine_mm"] == pytest.approx([5.0, 0.0, nominal.z_table - 15.0])
    assert recs[1].as_dict()["end_program_mm"] == pytest.approx([20.0, -10.0, 5.0])
    assert recs[1].as_dict()["end_machine_mm"] == pytest.approx([25.0, 10.0, nominal.z_table - 15.0])


def test_a_setup_key_unknown_or_misshapen_is_refused_naming_it(nominal):
    for raw, key in (
        ({"workpiece": {"orign": [0, 0, 0]}}, "workpiece.orign"),
        ({"offset": {}}, "offset"),
        ({"offsets": {"G54": [1, 2]}}, "offsets.G54"),
        ({"workpiece": {"stock_min": [0, 0, 0]}}, "workpiece.stock_max"),
    ):
        with pytest.raises(Exception) as exc:
            frames.setup_of(raw, nominal.z_table)
        assert f"'{key}'" in str(exc.value)
    with pytest.raises(Exception) as exc:  # corners the wrong way round: named in plain numbers
        frames.setup_of({"workpiece": {"stock_min": [10, 0, 0], "stock_max": [0, 5, 5]}}, nominal.z_table)
    assert "[10.0, 0.0, 0.0] and [0.0, 5.0, 5.0]" in str(exc.value)


# -- the command --------------------------------------------------------------------------------------------------


def run_cli(capsys, *argv):
    code = cli.main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture
def files(tmp_path):
    good = tmp_path / "good.nc"
    good.write_text("%\n(header)\nN10 G21 G90 G17\nN20 G0 X-20 Y-20 Z20\nN30 G1 Z5 F800\nN40 G1 X20\nM30\n%\n")
    bad = tmp_path / "fails.nc"
    bad.write_text("G21 G90\nN5 G0 X0 Y0 Z5\nN6 G1 Z-5 F600\nG1 Z5\n")
    return tmp_path, good, bad


def test_exit_0_when_every_block_passes_and_json_keys(capsys, files):
    tmp, good, _ = files
    code, out, err = run_cli(capsys, "program", str(good), "--tool", "50", "--json", "--out", str(tmp / "o"))
    assert code == 0, err
    data = json.loads(out)
    assert set(data) == {"status", "first_failure", "blocks", "summary"}
    assert data["status"] == "ok" and data["first_failure"] is None
    assert [b["n"] for b in data["blocks"]] == [20, 30, 40] and [b["line"] for b in data["blocks"]] == [4, 5, 6]
    keys = {"line", "n", "motion", "end_program_mm", "end_machine_mm", "table_deg", "points", "status"}
    keys |= {"max_slider_speed_mm_s", "end_position_error_mm", "max_position_error_mm", "feed_limit_mm_min"}
    assert set(data["blocks"][0]) == keys
    assert set(data["summary"]) == {"blocks", "points", "max_slider_speed_mm_s", "max_position_error_mm"} | {
        "machining_time_s"
    }
    assert data["blocks"][-1]["end_program_mm"] == [20.0, -20.0, 5.0]
    assert json.loads((tmp / "o" / "program.json").read_text()) == data
    rows = (tmp / "o" / "path.csv").read_text().splitlines()
    assert len(rows) == 1 + data["summary"]["points"] == 1 + sum(b["points"] for b in data["blocks"])
    assert_offline_page(tmp / "o" / "index.html", failure=False)


def page_paths(html: str) -> set[str]:
    """The scene paths the page's commands draw (decoded as the page's script decodes them)."""
    import base64
    import re

    import umsgpack

    block = re.search(r"var verne_commands = \[(.*?)\];", html, re.S).group(1)
    return {umsgpack.unpackb(base64.b64decode(b))["path"] for b in re.findall(r'"([A-Za-z0-9+/=]+)"', block)}


def assert_offline_page(path: Path, failure: bool) -> None:
    """The page loads nothing from outside, draws the machine, the path and (if it fails) the first failure."""
    import re

    html = path.read_text()
    assert not re.search(r"<script[^>]+src=", html, re.I) and not re.search(r"<link[^>]+href=", html, re.I)
    assert set(re.findall(r"https?://[^\s\"'<>)]+", html)) <= {"http://www.w3.org/1999/xhtml"}
    drawn = page_paths(html)
    assert "/meshcat/verne/program/path" in drawn and any(p.startswith("/meshcat/verne/machine/") for p in drawn)
    assert ("/meshcat/verne/program/first_failure" in drawn) == failure
    assert html.count('src="data:image/png;base64,') == 2  # the speed and error figures, inlined


def test_the_page_of_a_failing_program_marks_its_first_failure(capsys, files):
    tmp, _, bad = files
    code, _, _ = run_cli(capsys, "program", str(bad), "--tool", "50", "--out", str(tmp / "f"))
    assert code == 1
    assert_offline_page(tmp / "f" / "index.html", failure=True)


def test_exit_1_names_the_first_failing_block(capsys, files):
    _, _, bad = files
    code, out, _ = run_cli(capsys, "program", str(bad), "--tool", "50", "--json")
    assert code == 1
    data = json.loads(out)
    f = data["first_failure"]
    assert data["status"] == "fails" and f["line"] == 3 and f["n"] == 6 and f["constraint"] in ("table", "collision")
    assert f["program_mm"][2] <= 0.01 and f["s_mm"] == pytest.approx(5.0 - f["program_mm"][2])
    code, out, _ = run_cli(capsys, "program", str(bad), "--tool", "50")
    assert code == 1 and "line 3 (N6): N6 G1 Z-5 F600" in out


def test_exit_2_on_a_bad_line_wins_over_a_failing_block_before_it(capsys, files):
    """A failing block on line 3 and a bad word on line 5: exit 2, one line `line 5: ...`, nothing printed."""
    tmp, _, bad = files
    worse = tmp / "worse.nc"
    worse.write_text(bad.read_text() + "G81 X1 Y1 Z-1 R2\n")
    code, out, err = run_cli(capsys, "program", str(worse), "--tool", "50", "--json")
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and "line 5: " in err and "G81" in err


@pytest.mark.parametrize(
    "text, line",
    [("G0 X1\nG1 X2\n", 2), ("G0 X1.2.3\n", 1), ("G0 X0 Y0\nG2 X10 Y0\n", 2), ("G0 X1 X2\n", 1)],
)
def test_exit_2_on_bad_programs_names_the_line(capsys, tmp_path, text, line):
    f = tmp_path / "p.nc"
    f.write_text(text)
    code, out, err = run_cli(capsys, "program", str(f))
    assert code == 2 and out == "" and f"line {line}: " in err and err.count("\n") == 1


def test_exit_2_on_a_binary_file_a_setup_key_and_a_model_without_the_program_keys(capsys, tmp_path, files):
    _, good, _ = files
    binary = tmp_path / "b.nc"
    binary.write_bytes(b"G0 X1\n\x89PNG\xff\xfe\x00\n")
    code, _, err = run_cli(capsys, "program", str(binary))
    assert code == 2 and "line 2: " in err
    setup = tmp_path / "s.toml"
    setup.write_text("[workpiece]\norigin = [0, 0, 1500]\nstok_min = [0, 0, 0]\n")
    code, _, err = run_cli(capsys, "program", str(good), "--setup", str(setup))
    assert code == 2 and "--setup" in err and "workpiece.stok_min" in err
    text = (REPO / "models" / "verne.toml").read_text()
    model = tmp_path / "m.toml"
    model.write_text("\n".join(x for x in text.splitlines() if not x.startswith("slider_speed_max")))
    code, _, err = run_cli(capsys, "program", str(good), "--model", str(model))
    assert code == 2 and "--model" in err and "slider_speed_max" in err
    for flag in ("--step", "--chord"):
        code, _, err = run_cli(capsys, "program", str(good), flag, "0")
        assert code == 2 and flag in err


def test_blocks_stream_before_the_end_and_ctrl_c_exits_130_with_one_line(tmp_path):
    """A long program: the JSON's blocks appear on stdout while it runs; SIGINT then ends it with status 130 and
    one line on stderr, and no half-written file in --out."""
    f = tmp_path / "long.nc"
    f.write_text(
        "G90 G0 X-50 Y0 Z20\nG1 F2000\n" + "".join(f"X{(-1) ** k * 50} Y{k * 0.01:.2f}\n" for k in range(20000))
    )
    env = dict(os.environ, PYTHONPATH=str(REPO))
    cmd = [sys.executable, "-m", "verne_mb", "program", str(f), "--json", "--out", str(tmp_path / "o")]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=str(REPO))
    head = proc.stdout.read(len('{"blocks": [{'))
    assert head == b'{"blocks": [{'  # a block written before the program ends
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130
    assert err.decode().strip().count("\n") == 0 and "interrupted" in err.decode()
    assert not (tmp_path / "o" / "path.csv").exists() and not list((tmp_path / "o").glob(".*.tmp"))


def test_a_ctrl_c_whose_exception_is_lost_still_stops_the_block_loop():
    """Inside the command line's Ctrl-C counting, a SIGINT whose KeyboardInterrupt something swallows is still
    seen between two steps of a loop (the program's blocks check it); outside it, Python's own handler is back,
    and an ignored SIGINT stays ignored."""
    from verne_mb import workers

    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the test session's (tests/conftest.py)
    with workers.counted_sigint():
        workers.raise_if_interrupted()  # nothing pressed yet
        try:
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1.0)  # the handler runs here
        except KeyboardInterrupt:
            pass  # lost on its way up
        with pytest.raises(KeyboardInterrupt):
            workers.raise_if_interrupted()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with workers.counted_sigint():
            assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)


def _peak_rss_kb(tmp_path: Path, name: str, lines) -> int:
    """The peak resident memory (kB) of ``verne-mb program --json --out`` on a file of ``lines``, in its own process."""
    f = tmp_path / f"{name}.nc"
    with open(f, "w") as out:
        out.writelines(lines)
    code = (
        "import resource, sys\nfrom verne_mb import cli\n"
        f"code = cli.main(['program', {str(f)!r}, '--json', '--out', {str(tmp_path / name)!r}])\n"
        "sys.stderr.write(f'{code} {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}')\n"
    )
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, cwd=str(REPO))
    status, rss = proc.stderr.strip().split()[-2:]
    assert status == "0", proc.stderr
    assert json.loads(proc.stdout)["summary"]["blocks"] == 1001
    return int(rss)


@pytest.mark.slow
def test_a_million_lines_are_streamed_in_bounded_memory(tmp_path):
    """A program of a million lines (a thousand moves among comment lines) peaks at the memory of the same thousand
    moves alone, to within 20 MB: neither the file, nor its blocks, nor its points are held whole."""
    head = ["G21 G90\n", "G0 X-20 Y0 Z20\n", "G1 F2000\n"]
    moves = [f"X{(-1) ** k * 20} Y{k * 0.02:.2f}\n" for k in range(1000)]
    small = _peak_rss_kb(tmp_path, "small", head + moves)
    big = _peak_rss_kb(tmp_path, "big", head + [m + "(nothing moves here)\n" * 999 for m in moves])
    assert big - small <= 20_000, (small, big)


# --- hostile inputs to the command --------------------------------------------------------------------------------


def test_a_block_too_long_for_the_step_is_refused_with_its_line_before_any_output(capsys, tmp_path):
    """At a 2 um step a 500 mm line would take 250,000 points, more than a block may hold (200,000): exit 2 with
    its `line N:`, before any block is checked or printed; the 315 mm rapid from home (157,500) is not refused."""
    f = tmp_path / "p.nc"
    f.write_text("G90 G0 X-20 Y0 Z20\nG0 X0\nG1 X500 F600\nG0 X0\n")
    code, out, err = run_cli(capsys, "program", str(f), "--step", "0.002", "--json")
    assert code == 2 and out == "" and err.count("\n") == 1
    assert "line 3: " in err and "points" in err


def test_the_point_bound_holds_for_lines_turns_arcs_and_g28(program):
    """No block takes more points than ``point_bound`` says: the bound the command refuses long blocks by."""
    from verne_mb.program.path import origin_reach_mm, point_bound

    text = "G90 G0 X0 Y0 Z20\nG1 X40 Y10 F500\nG1 A30 C45 F900\nX-20 A-10 C200\nG2 X-20 Y10 I0 J5 P3\nG28 X10 Y10 Z30\n"
    for block in program.blocks(text.splitlines()):
        got = len(program.path_of(block))
        assert got <= point_bound(
            program._resolved(block), origin_reach_mm(program.frame), program.step_mm, program.chord_mm
        ), block


def test_a_batch_cut_in_pieces_judges_every_point_as_in_one_piece(nominal, monkeypatch):
    """The verdict judged 7 points at a time gives the same records as in one batch: the points are independent."""
    from verne_mb.program import check as check_module

    setup = frames.Setup(
        origin_mm=np.array([0.0, 0.0, nominal.z_table]), stock_min_mm=np.array([-5.0, -5.0, -10.0]),
        stock_max_mm=np.array([5.0, 5.0, 0.0]),
    )  # fmt: skip
    text = "G90 G0 X-20 Y0 Z10\nG1 Z-1 F600\nX20\nG0 Z20\nG1 A20 F900\nG3 X0 Y-20 R20\n"

    def records(batch):
        monkeypatch.setattr(check_module, "BATCH_POINTS", batch)
        prog = Program(ProgramChecker(nominal, None, TOOL, "coal"), setup, 2.0, 0.01)
        return [r.as_dict() for r in prog.records(prog.blocks(text.splitlines()))]

    whole = records(100_000)
    assert any(b["status"] != "ok" for b in whole)  # the stock is hit: a failure to find in pieces too
    assert records(7) == whole


def test_the_text_counts_the_failing_blocks_after_the_first_by_constraint(capsys, tmp_path):
    f = tmp_path / "p.nc"
    f.write_text("G90 G0 X0 Y0 Z5\nG1 Z-5 F600\n")
    code, out, _ = run_cli(capsys, "program", str(f), "--tool", "50")
    assert code == 1 and "0 more failing blocks\n" in out and "by constraint" not in out
    f.write_text("G90 G0 X0 Y0 Z5\nG1 Z-5 F600\nG1 Z5\nG1 Z-5\n")
    code, out, _ = run_cli(capsys, "program", str(f), "--tool", "50")
    first = json.loads(run_cli(capsys, "program", str(f), "--tool", "50", "--json")[1])
    statuses = [b["status"] for b in first["blocks"] if b["status"] != "ok"]
    rest = {k: statuses[1:].count(k) for k in sorted(set(statuses[1:]))}
    counted = ", ".join(f"{k} {v}" for k, v in rest.items())
    assert f"{len(statuses) - 1} more failing blocks (by constraint: {counted})" in out


def test_a_second_run_on_an_out_directory_in_use_is_refused(capsys, files):
    """While a run holds --out, another on the same directory answers exit 2 naming --out, writing nothing."""
    import fcntl

    tmp, good, _ = files
    out_dir = tmp / "busy"
    out_dir.mkdir()
    fd = os.open(out_dir, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # as the first run holds it
        code, out, err = run_cli(capsys, "program", str(good), "--tool", "50", "--json", "--out", str(out_dir))
    finally:
        os.close(fd)
    assert code == 2 and out == "" and "--out" in err and "another run" in err and err.count("\n") == 1
    assert list(out_dir.iterdir()) == []


def _no_nonfinite(text: str) -> dict:
    def refuse(name):
        raise AssertionError(f"{name} in the JSON")

    return json.loads(text, parse_constant=refuse)


@pytest.mark.parametrize(
    "text, status",
    [
        ("", 0),
        ("(only comments)\n;\n%\n", 0),
        ("M30\n", 0),
        ("\ufeffG0 X0 Y0 Z20\r\nG0\tX1\r\n", 0),
        ("G90 G0 X5000 Y5000 Z-5000\n", 1),  # a rapid far out of any workspace: the point where it leaves
        ("G0 A-31\n", 1),  # A beyond a_range
    ],
)
def test_empty_comment_only_single_m30_and_far_programs_give_a_result_with_finite_json(capsys, tmp_path, text, status):
    f = tmp_path / "p.nc"
    f.write_bytes(text.encode("utf-8"))
    code, out, err = run_cli(capsys, "program", str(f), "--json", "--step", "20")
    assert code == status, err
    data = _no_nonfinite(out)
    assert data["summary"]["blocks"] == len(data["blocks"])
    if status == 1:
        assert set(data["first_failure"]) == {"line", "n", "constraint", "program_mm", "point_mm", "s_mm"}


def test_a_far_rapid_fails_where_it_leaves_and_a_beyond_range_fails_as_table_range(capsys, tmp_path):
    f = tmp_path / "p.nc"
    f.write_text("G0 A-31\n")
    data = json.loads(run_cli(capsys, "program", str(f), "--json")[1])
    assert data["first_failure"]["constraint"] == "table_range"
    assert data["blocks"][0]["table_deg"] == [-31.0, 0.0]


@pytest.mark.parametrize(
    "argv, named",
    [
        (["--step", "-1"], "--step"),
        (["--step", "nan"], "--step"),
        (["--chord", "0"], "--chord"),
        (["--tool", "-1"], "--tool"),
        (["--tool", "1e9"], "--tool"),
        (["--collisions", "both"], "--collisions"),
        (["--setup", "/nonexistent/setup.toml"], "--setup"),
        (["--controller", "/nonexistent/m.toml"], "--controller"),
    ],
)
def test_a_wrong_option_is_one_line_naming_it(capsys, files, argv, named):
    _, good, _ = files
    code, out, err = run_cli(capsys, "program", str(good), *argv)
    assert code == 2 and out == "" and named in err and err.strip().count("\n") == 0


def test_a_directory_or_a_missing_file_as_the_program_is_one_line(capsys, tmp_path):
    for path in (tmp_path, tmp_path / "missing.nc"):
        code, out, err = run_cli(capsys, "program", str(path))
        assert code == 2 and out == "" and "FILE" in err and err.strip().count("\n") == 0
    program = tmp_path / "p.nc"
    program.write_text("G0 X1\n")
    code, out, err = run_cli(capsys, "program", str(program), "--controller", str(tmp_path))
    assert code == 2 and "--controller" in err and "is a directory" in err


def test_setup_files_bad_toml_unknown_keys_or_words_are_one_line_naming_the_key(capsys, files):
    tmp, good, _ = files
    for body, named in [
        ("[workpiece\n", "TOML"),
        ("[workpiece]\norigin = [0, 0, 1500]\ncolour = 1\n", "workpiece.colour"),
        ("[workpiece]\norigin = ['a', 0, 1500]\n", "workpiece.origin"),
        ("[fixture]\n", "fixture"),
    ]:
        s = tmp / "s.toml"
        s.write_text(body)
        code, out, err = run_cli(capsys, "program", str(good), "--setup", str(s))
        assert code == 2 and out == "" and named in err and "--setup" in err and err.strip().count("\n") == 0


_FUZZ_WORDS = st.sampled_from(["G0", "G1", "G2", "G3", "G4", "G91", "G90", "G28", "M30", "F", "X", "Y", "Z", "A"])
_FUZZ_LINE = st.lists(
    st.tuples(_FUZZ_WORDS, st.sampled_from(["", "0", "5", "-5", "20", "600", "1.2.3", ".5"])), max_size=4
).map(lambda ws: " ".join(w + n if len(w) == 1 else w for w, n in ws))


@settings(max_examples=12, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.lists(_FUZZ_LINE, max_size=5))
def test_the_command_answers_any_word_soup_with_0_1_or_2_and_no_traceback(capsys, tmp_path_factory, lines):
    """Random short programs through the whole command: a result (0 or 1, finite JSON) or one line (2)."""
    f = tmp_path_factory.mktemp("soup") / "p.nc"
    f.write_text("G90 G0 X0 Y0 Z20\n" + "\n".join(lines) + "\n")
    code, out, err = run_cli(capsys, "program", str(f), "--json", "--step", "10", "--tool", "50")
    assert code in (0, 1, 2)
    if code == 2:
        assert out == "" and err.strip().count("\n") == 0 and err.startswith("verne-mb")
    else:
        assert _no_nonfinite(out)["status"] == ("ok" if code == 0 else "fails")


def test_the_text_gives_long_machining_times_in_hours_and_minutes():
    from verne_mb.program.run import duration_text

    assert duration_text(13.74) == "13.7 s"
    assert duration_text(61.4) == "1 min 01 s"
    assert duration_text(3600 + 2 * 60 + 3) == "1 h 02 min 03 s"


def test_a_reader_that_leaves_the_json_stream_ends_the_run_quietly_with_141(tmp_path):
    """``verne-mb program --json | head -c 13``: the run stops at its next block with 128 + SIGPIPE and nothing
    on stderr (no traceback), and leaves no file in --out (the run did not finish)."""
    f = tmp_path / "long.nc"
    f.write_text("G90 G0 X-50 Y0 Z20\nG1 F2000\n" + "".join(f"X{(-1) ** k * 50} Y{k * 0.01:.2f}\n" for k in range(60)))
    env = dict(os.environ, PYTHONPATH=str(REPO))
    cmd = [sys.executable, "-m", "verne_mb", "program", str(f), "--json", "--step", "5", "--out", str(tmp_path / "o")]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, cwd=str(REPO))
    assert proc.stdout.read(13) == b'{"blocks": [{'
    proc.stdout.close()  # as head does once it has its bytes
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 141 and err == b""
    assert not (tmp_path / "o" / "program.json").exists() and not list((tmp_path / "o").glob(".*.tmp"))


@pytest.mark.parametrize("chord", ["1e-300", "1e-17"])
def test_a_chord_tolerance_too_fine_for_any_arc_is_refused_naming_the_arc(capsys, tmp_path, chord):
    """1 - chord / r rounds to 1 there (acos gave 0 and the count divided by it): the arc's line is refused."""
    f = tmp_path / "p.nc"
    f.write_text("G90 G0 X0 Y0 Z20\nG2 X0 Y0 I5 J0 F500\n")
    code, out, err = run_cli(capsys, "program", str(f), "--chord", chord)
    assert code == 2 and out == "" and "line 2: " in err and "chord tolerance" in err and err.count("\n") == 1


def test_a_program_from_a_pipe_is_refused_not_passed_empty(tmp_path):
    """FILE is read twice (parsed whole before checking): a pipe would give nothing the second time and pass an
    empty program; it is refused with exit 2, one line naming FILE."""
    text = "G21 G90\nG0 X0 Y0 Z20\n"
    proc = subprocess.run(
        [sys.executable, "-m", "verne_mb", "program", "/dev/stdin"],
        input=text,
        capture_output=True,
        text=True,
        timeout=120,
        env=dict(os.environ, PYTHONPATH=str(REPO)),
        cwd=str(REPO),
    )
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert (
        proc.stderr.strip() == "verne-mb: error: FILE: /dev/stdin is not a regular file (a pipe cannot be read twice)"
    )


def test_the_page_summarises_the_whole_program_at_one_resolution_and_keeps_every_peak():
    """The page's bounded summary of a long program: every kept point stands for the same number of points of
    the program (its start as finely as its end), at most twice the bound are kept, and no peak speed, no
    largest error and no failure is lost in the merging."""
    from types import SimpleNamespace

    from verne_mb.program.page import Recorder

    rng = np.random.default_rng(7)
    lengths = rng.integers(1, 400, 60)
    rec, speeds, statuses = Recorder(max_points=50), [], []
    for k, n in enumerate(lengths):
        speed, error = rng.uniform(0, 10, (n, 3)), rng.uniform(0, 1e-3, n)
        status = ["ok"] * n
        if k == 1:
            speed[0, 1], error[0], status[-1] = 99.0, 5e-3, "collision"  # early: a peak, an error, a failure
        path = SimpleNamespace(s_mm=np.arange(1.0, n + 1), machine_mm=np.zeros((n, 3)), ac_deg=np.zeros((n, 2)))
        rec.add(SimpleNamespace(path=path, result=SimpleNamespace(rho_mm=np.zeros((n, 3)), slider_speed_mm_s=speed,
                                                                   error_mm=error, status=status)))  # fmt: skip
        speeds.append(speed)
        statuses += status
    a = rec.arrays()
    assert len(a["s"]) <= 2 * 50 and rec.stride > 1
    gaps = np.diff(a["s"])  # the program's points lie 1 mm apart along its path
    assert np.all(gaps == rec.stride), np.unique(gaps)
    assert a["s"][0] == 1.0 and a["s"][-1] <= lengths.sum()
    assert a["speed"].max() == np.vstack(speeds).max() == 99.0 and a["error"].max() == 5e-3
    assert list(a["status"]).count("collision") == 1
    failing_at = statuses.index("collision") + 1.0  # its s, mm
    (kept,) = np.flatnonzero(a["status"] == "collision")
    assert a["s"][kept] <= failing_at < a["s"][kept] + rec.stride

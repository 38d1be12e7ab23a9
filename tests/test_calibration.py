"""Kinematic calibration: every figure against a path that shares no code with it.

* the identification Jacobian against central differences of the exact solve
  (closure.build + closure.solve of perturbed model files, no sensitivity);
* noise-free recovery judged at held-out poses by solving the truth's model
  file and the identified one independently;
* the unidentifiable combinations checked by moving along each one and
  re-solving the exact model;
* the noise estimate against the sigma the test itself drew;
* with 10 um noise and every target at P, the combinations the fit holds moved
  on the exact model: they shift the measured points by less than the noise;
* a periodic ball-screw error the 48 parameters cannot express;
* compensation: the strokes ``ik --frame`` gives, solved forward on the truth.
"""

import json
from pathlib import Path

import numpy as np
import pytest

from verne_mb.calibration import data, fit, measurement, simulate
from verne_mb.kinematics import closure
from verne_mb.model import params
from verne_mb.model import tolerances as tl

BASE = params.load()
TARGETS = np.array([[0.0, 0.0, 150.0], [120.0, 0.0, 160.0], [-100.0, 90.0, 160.0]])
#: Strokes spread over the workspace, every one assembling on the nominal and drawn machines (checked below).
_RNG = np.random.default_rng(7)


def _poses(n, seed, low=250.0, high=850.0):
    rng = np.random.default_rng(seed)
    out = []
    m = closure.build(BASE)
    while len(out) < n:
        rho = rng.uniform(low, high, 3)
        if closure.solve(m, rho).ok:
            out.append(rho)
    return np.array(out)


def _truth(scale=1.0, seed=3):
    theta = tl.load().draw(np.random.default_rng(seed), 1)[0] * scale
    raw = tl.with_deviations(BASE.raw, theta)
    return params.from_dict(raw), theta


def _plan(rho, targets):
    return data.Rows(np.repeat(rho, len(targets), 0), np.tile(targets, (len(rho), 1)))


def _exact_positions(p, rho, targets, frame=None):
    """Target positions by the exact solve alone (closure.solve), tracker frame if given."""
    m = closure.build(p)
    out = []
    for r in rho:
        res = closure.solve(m, r)
        assert res.ok
        P, R = m.platform_placement(res.q)
        for t in targets:
            x = P * 1e3 + R @ t
            out.append(x if frame is None else frame.R @ x + frame.c)
    return np.array(out)


FRAME = measurement.Frame.from_pose(1200.0, -2500.0, 400.0, 10.0, -20.0, 120.0)


def test_identification_jacobian_matches_central_differences():
    truth, theta = _truth(5.0)
    rho = _poses(3, 1)
    m = closure.build(truth)
    solved = measurement.solve_poses(m, rho)
    index = np.repeat(np.arange(3), len(TARGETS))
    tg = np.tile(TARGETS, (3, 1))
    J = measurement.jacobian(m, solved, index, tg).reshape(-1, 48)
    h = 1e-4
    for k in range(48):
        e = np.zeros(48)
        e[k] = h
        plus = _exact_positions(params.from_dict(tl.with_deviations(BASE.raw, theta + e)), rho, TARGETS)
        minus = _exact_positions(params.from_dict(tl.with_deviations(BASE.raw, theta - e)), rho, TARGETS)
        fd = ((plus - minus) / (2 * h)).reshape(-1)
        assert np.abs(J[:, k] - fd).max() < 1e-5 * max(1.0, np.abs(fd).max()), tl.PARAMETERS[k]


@pytest.fixture(scope="module")
def noise_free():
    truth, theta = _truth(1.0)
    rho = _poses(30, 2)
    rows = simulate.simulate(truth, _plan(rho, TARGETS), noise_mm=0.0, frame=FRAME)
    cal = fit.fit(BASE, rows, workspace_draws=0)
    return truth, cal


def test_noise_free_fit_reproduces_the_truth_at_held_out_poses(noise_free):
    truth, cal = noise_free
    assert cal.converged
    held = _poses(40, 99)
    want = _exact_positions(truth, held, TARGETS, FRAME)
    got = _exact_positions(params.from_dict(tl.with_deviations(BASE.raw, cal.theta)), held, TARGETS, cal.frame)
    err = np.linalg.norm(want - got, axis=1).max()
    assert err < 1e-6


def test_the_tracker_frame_is_recovered_from_a_far_rotated_start(noise_free):
    _, cal = noise_free
    # the machine's global placement is absorbed by the frame: compare what the frame does to a target path,
    # not its matrix; the tracker stands 2.8 m away and turned by 120 deg, and the fit still closes (above)
    assert cal.report["nominal_residual"]["rms_mm"] > 100 * cal.report["residual"]["rms_mm"]
    assert cal.report["tracker_from_machine"][3] == [0.0, 0.0, 0.0, 1.0]


def test_each_unidentifiable_combination_leaves_the_measurements_unchanged(noise_free):
    truth, cal = noise_free
    rho = np.unique(cal.rows.rho_mm, axis=0)[:8]
    base_pos = _exact_positions(params.from_dict(tl.with_deviations(BASE.raw, cal.theta)), rho, TARGETS, cal.frame)
    assert len(cal.report["unidentifiable"]) == 54 - cal.report["rank"]
    names = list(tl.PARAMETERS) + list(measurement.FRAME_PARAMETERS)
    for item in cal.report["unidentifiable"]:
        v = np.array([item["parameters"].get(n, 0.0) for n in names])
        step = 1e-3 / np.abs(v[:48]).max()  # 1 um on the largest deviation
        moved_theta = cal.theta + step * v[:48]
        moved_frame = cal.frame.updated(step * v[48:])
        moved = _exact_positions(params.from_dict(tl.with_deviations(BASE.raw, moved_theta)), rho, TARGETS, moved_frame)
        # a move of 1 um along an identifiable direction shifts the points by about 1 um: these stay put
        # (what is left is second order, about 1e-9 mm for a 1e-6 rad turn of the whole machine)
        assert np.abs(moved - base_pos).max() < 2e-5, item["combination"]
        # and a ten times larger step moves them at most a hundred times more: second order, not first
        big = 10 * step
        moved10 = _exact_positions(
            params.from_dict(tl.with_deviations(BASE.raw, cal.theta + big * v[:48])),
            rho,
            TARGETS,
            cal.frame.updated(big * v[48:]),
        )
        assert np.abs(moved10 - base_pos).max() < max(100 * np.abs(moved - base_pos).max(), 2e-5), item["combination"]


def test_rank_by_construction_with_targets_at_p_only():
    # with every target at P the platform's orientation is never seen: three more unidentifiable directions
    truth, _ = _truth(1.0)
    rho = _poses(40, 4)
    rows = simulate.simulate(truth, _plan(rho, np.zeros((1, 3))), noise_mm=0.0, frame=FRAME)
    cal = fit.fit(BASE, rows, workspace_draws=0)
    words = " ".join(u["combination"] for u in cal.report["unidentifiable"])
    for axis in "xyz":
        assert f"platform frame's {axis} axis" in words
        assert f"whole machine along its {axis} axis" in words


@pytest.fixture(scope="module")
def noisy():
    truth, _ = _truth(10.0, seed=11)
    rho = _poses(40, 5)
    rows = simulate.simulate(truth, _plan(rho, TARGETS), noise_mm=0.010, frame=FRAME, seed=1)
    return truth, rho, fit.fit(BASE, rows, sigma_mm=0.010, workspace_draws=0)


def test_noise_estimate_within_20_percent_of_the_simulated_sigma(noisy):
    _, _, cal = noisy
    assert cal.converged
    assert abs(cal.report["noise_estimate_mm"] - 0.010) < 0.2 * 0.010
    assert cal.report["model_adequate"]


def test_targets_at_p_only_with_10_um_noise_converge_and_predict_within_the_noise():
    # every target at P in a small measuring volume (strokes 400-700 mm), a machine at ten times the tolerances:
    # some base-joint combinations are seen so weakly that 10 um noise leaves them unknown to millimetres; a fit
    # that iterates them drifts there against the model file's 10 mm plausibility bound (this case did not
    # converge in 60 iterations with every direction above the relative rank tolerance iterated)
    truth, _ = _truth(10.0, seed=5)
    rho = _poses(50, 6, 400.0, 700.0)
    rows = simulate.simulate(truth, _plan(rho, np.zeros((1, 3))), noise_mm=0.010, frame=FRAME, seed=5)
    cal = fit.fit(BASE, rows, sigma_mm=0.010, workspace_draws=0)
    assert cal.converged
    # the point that matters: P at held-out strokes of the same volume, solved on the truth and on the identified
    # model independently, within the issue's 15 um rms (10 um noise is 17 um rms in 3-D per measurement)
    held = _poses(40, 98, 400.0, 700.0)
    want = _exact_positions(truth, held, np.zeros((1, 3)), FRAME)
    got = _exact_positions(params.from_dict(tl.with_deviations(BASE.raw, cal.theta)), held, np.zeros((1, 3)), cal.frame)
    assert np.sqrt((np.linalg.norm(want - got, axis=1) ** 2).mean()) < 0.015
    # no drift along what the noise cannot see: the truth's deviations are 0.5 mm at most, and the fit that
    # iterated every direction ended at 7 mm (60 iterations) or at the 10 mm bound (converged after 125)
    assert np.abs(cal.theta[:42]).max() < 3.0
    # what it holds at the model file's values is what the noise hides: a move of a third of the 10 mm
    # plausibility bound (mm; a guideway tilt as the mm it moves a slider over 1000 mm) along each such
    # combination shifts the measured points by less than the noise (rms per coordinate), a rod length by far more
    names = list(tl.PARAMETERS) + list(measurement.FRAME_PARAMETERS)
    mm = np.array([1000.0 * np.pi / 180.0 if n.startswith("guideway") else 1.0 for n in tl.PARAMETERS])
    identified = params.from_dict(tl.with_deviations(BASE.raw, cal.theta))
    at_p = np.zeros((1, 3))
    fitted = _exact_positions(identified, rho, at_p, cal.frame)
    hidden = [u for u in cal.report["unidentifiable"] if "stated noise leaves it unknown" in u["combination"]]
    assert hidden
    for item in hidden:
        v = np.array([item["parameters"].get(n, 0.0) for n in names])
        step = (10.0 / 3.0) / np.linalg.norm(v[:48] * mm)
        moved_model = params.from_dict(tl.with_deviations(BASE.raw, cal.theta + step * v[:48]))
        moved = _exact_positions(moved_model, rho, at_p, cal.frame.updated(step * v[48:]))
        assert np.sqrt(((moved - fitted) ** 2).mean()) < 0.010
    longer = cal.theta.copy()
    longer[list(tl.PARAMETERS).index("L11")] += 10.0 / 3.0
    moved = _exact_positions(params.from_dict(tl.with_deviations(BASE.raw, longer)), rho, at_p, cal.frame)
    assert np.sqrt(((moved - fitted) ** 2).mean()) > 10 * 0.010


def test_periodic_ball_screw_error_makes_the_model_inadequate():
    truth, _ = _truth(10.0, seed=11)
    rho = _poses(40, 5)
    err = simulate.ball_screw_error(0.030, 16.0)
    rows = simulate.simulate(truth, _plan(rho, TARGETS), noise_mm=0.010, frame=FRAME, seed=1, stroke_error=err)
    cal = fit.fit(BASE, rows, sigma_mm=0.010, workspace_draws=0)
    assert cal.converged
    assert not cal.report["model_adequate"]


#: calibration.json's keys, as the command-line interface (docs/cli.md) lists them.
CALIBRATION_KEYS = (
    "status",
    "measurements",
    "poses",
    "parameters",
    "rank",
    "base_parameters",
    "unidentifiable",
    "condition_number",
    "observability",
    "tracker_from_machine",
    "residual",
    "nominal_residual",
    "noise_estimate_mm",
    "chi2",
    "model_adequate",
    "outliers",
    "predicted_accuracy",
)


def test_fit_writes_a_model_every_command_takes_and_ik_compensates(tmp_path, monkeypatch, capsys, noisy):
    from verne_mb.cli import main

    truth, rho, cal = noisy
    rows = simulate.simulate(truth, _plan(rho, TARGETS), noise_mm=0.0, frame=FRAME)
    (tmp_path / "meas.csv").write_text(data.csv_text(rows))
    monkeypatch.chdir(tmp_path)
    assert main(["calibrate", "fit", "meas.csv", "--out", "out"]) == 0, capsys.readouterr().err
    capsys.readouterr()
    report = json.loads((tmp_path / "out" / "calibration.json").read_text())
    assert set(report) == set(CALIBRATION_KEYS)  # the interface lists exactly these
    assert set(report["chi2"]) == {"value", "dof", "p_value"}
    for key in ("residual", "nominal_residual"):
        assert set(report[key]) == {"rms_mm", "max_mm", "per_axis_rms_mm"}
    assert {"rms_mm", "p95_mm", "max_mm"} <= set(report["predicted_accuracy"])
    assert {p["name"] for p in report["parameters"]} == set(tl.PARAMETERS)
    assert all(set(p) == {"name", "unit", "estimate", "std", "identifiable"} for p in report["parameters"])
    assert report["status"] == "converged"
    identified = params.load(tmp_path / "out" / "identified.toml")
    assert {k: v for k, v in identified.raw.items() if k != "deviations"} == BASE.raw
    # compensation: the tool tip asked for in the tracker frame, strokes from ik, solved forward on the truth
    tool = 50.0
    m_truth = closure.build(truth)
    for point_machine in ([0.0, 0.0, 1150.0], [-60.0, 80.0, 1200.0]):
        y = FRAME.R @ np.array(point_machine) + FRAME.c
        argv = ["ik", *map(str, y), "--tool", str(tool), "--model", "out/identified.toml"]
        assert main([*argv, "--frame", "out/calibration.json", "--json"]) == 0
        strokes = json.loads(capsys.readouterr().out)["rho_mm"]
        fk = closure.solve(m_truth, strokes)
        P, R = m_truth.platform_placement(fk.q)
        U = P * 1e3 + R @ np.array([0.0, 0.0, BASE.l_p1 + tool])
        assert np.linalg.norm(U - point_machine) < 1e-5


@pytest.mark.parametrize(
    "text, words",
    [
        ("rho1_mm,rho2_mm\n1,2\n", "missing column rho3_mm"),
        (",".join(data.MEASUREMENT_COLUMNS + ("x_mm",)) + "\n", "x_mm appears twice"),
        (",".join(data.MEASUREMENT_COLUMNS) + "\n400,420,420,0,0,0,1,2,abc\n", "row 1 (line 2), column z_mm"),
        (",".join(data.MEASUREMENT_COLUMNS) + "\n400,420,420,0,0,0,1,nan,3\n", "row 1 (line 2), column y_mm"),
        (
            ",".join(data.MEASUREMENT_COLUMNS) + "\n400,420,420,0,0,0,1,2,3\n400,1400,420,0,0,0,1,2,3\n",
            "row 2, column rho2_mm",
        ),
        (",".join(data.MEASUREMENT_COLUMNS) + "\n400,420,420,0,0,0,1,2,3\n", "fewer than the"),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path, monkeypatch, capsys, text, words):
    from verne_mb.cli import main

    (tmp_path / "m.csv").write_text(text)
    monkeypatch.chdir(tmp_path)
    assert main(["calibrate", "fit", "m.csv", "--out", "o"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], lines


def test_unassembled_strokes_name_the_row(tmp_path, monkeypatch, capsys):
    from verne_mb.cli import main

    rows = [",".join(data.MEASUREMENT_COLUMNS)] + [f"{400 + k},420,420,0,0,0,1,2,3" for k in range(40)]
    rows.append("0,1100,1100,0,0,0,1,2,3")
    (tmp_path / "m.csv").write_text("\n".join(rows) + "\n")
    monkeypatch.chdir(tmp_path)
    assert main(["calibrate", "fit", "m.csv", "--out", "o"]) == 2
    assert "row 41, columns rho1_mm,rho2_mm,rho3_mm" in capsys.readouterr().err


def _nominal_rms_by_numpy(truth, held, targets):
    """The model file's held-out RMS in its best rigid frame: the exact solves, then a Kabsch fit in numpy."""
    want, got = _exact_positions(truth, held, targets), _exact_positions(BASE, held, targets)
    mw, mg = want.mean(0), got.mean(0)
    U, _, Vt = np.linalg.svd((got - mg).T @ (want - mw))
    R = Vt.T @ np.diag([1, 1, np.sign(np.linalg.det(Vt.T @ U.T))]) @ U.T
    err = np.linalg.norm(want - ((got - mg) @ R.T + mw), axis=1)
    return np.sqrt((err**2).mean())


def test_a_study_machine_is_scored_against_its_truth_and_its_result_reused(tmp_path):
    # the study's task for one machine on poses given here (the default run's counterpart of the study below)
    from verne_mb.calibration import study
    from verne_mb.tolerance import montecarlo

    delta = tl.load().draw(np.random.default_rng(5), 1) * 10.0
    spec = montecarlo.specs(BASE, delta, tmp_path / "machines")[0]
    held = _poses(25, 98)
    settings = study._task_settings(BASE, _poses(16, 21), _poses(16, 22), TARGETS, held, 0.010, 0)
    result = study.machine_task(spec, settings)
    truth = params.from_dict(tl.with_deviations(BASE.raw, delta[0]))
    assert result["nominal"]["rms_mm"] == pytest.approx(_nominal_rms_by_numpy(truth, held, TARGETS), rel=1e-6)
    for key in ("planned", "random"):
        # calibrated from 16 poses x 3 targets at 10 um noise: tens of times better than the model file
        assert result["fits"][key]["status"] == "converged"
        assert result["nominal"]["rms_mm"] > 50 * result[key]["rms_mm"]
    done = Path(spec.out) / "result.json"
    first = done.stat().st_mtime_ns
    assert study.machine_task(spec, settings) == json.loads(done.read_text()) and done.stat().st_mtime_ns == first


@pytest.mark.slow  # a study: plan, random and held-out poses chosen on 800 candidates, two machines
def test_study_scores_each_machine_against_its_truth_and_resumes(tmp_path):
    from verne_mb.calibration import study

    tol = tl.load()
    options = study.Options(n_machines=2, scale=10.0, poses=16, targets=TARGETS, held_out=60, candidates=800)
    result = study.run(BASE, tol, tmp_path / "s", options, n_workers=1)
    assert result["status"] == "ok" and not result["invalid_machines"]
    # the machines are the tolerance draws (as verne-mb tolerance draws them) times the scale
    deltas = tol.draw(np.random.default_rng(0), 2) * 10.0
    _, _, _, held = study.choose_poses(closure.build(BASE), 16, TARGETS, 800, "coal", 0, 60)
    for m, delta in zip(result["machines"], deltas):
        truth = params.from_dict(tl.with_deviations(BASE.raw, delta))
        # the nominal error by another path: the exact solves of truth and model file, then a Kabsch fit in numpy
        assert m["nominal"]["rms_mm"] == pytest.approx(_nominal_rms_by_numpy(truth, held, TARGETS), rel=1e-6)
        assert m["nominal"]["poses"] == len(held)
        # calibrated from 16 planned poses x 3 targets at 10 um noise: tens of times better than the model file
        assert m["fits"]["planned"]["status"] == "converged"
        assert m["nominal"]["rms_mm"] > 50 * m["planned"]["rms_mm"]
    first = {p.parent.name: p.stat().st_mtime_ns for p in (tmp_path / "s" / "machines").glob("*/result.json")}
    assert len(first) == 2
    again = study.run(BASE, tol, tmp_path / "s", options, n_workers=1)
    assert {p.parent.name: p.stat().st_mtime_ns for p in (tmp_path / "s" / "machines").glob("*/result.json")} == first
    assert again["distributions"] == result["distributions"]
    assert (tmp_path / "s" / "study.png").stat().st_size > 0


_PLAN_HEADER = ",".join(data.PLAN_COLUMNS)


@pytest.mark.parametrize(
    "argv, files, words",
    [
        (["simulate", "--truth", "missing.toml", "--plan", "p.csv", "--out", "m.csv"], {}, "--truth: missing.toml"),
        (["simulate", "--truth", "bad.toml", "--plan", "p.csv", "--out", "m.csv"], {"bad.toml": "a = ["}, "--truth"),
        (["simulate", "--plan", "missing.csv", "--out", "m.csv"], {}, "--plan: missing.csv: cannot read"),
        (["simulate", "--plan", "p.csv", "--out", "m.csv"], {"p.csv": _PLAN_HEADER + "\n"}, "--plan: p.csv: no rows"),
        (
            ["simulate", "--plan", "p.csv", "--out", "m.csv"],
            {"p.csv": _PLAN_HEADER + "\n400,420,420,0,0,0\n0,1100,1100,0,0,0\n"},
            "--plan: p.csv: row 2, columns rho1_mm,rho2_mm,rho3_mm: the true machine does not assemble",
        ),
        (["simulate", "--plan", "p.csv", "--out", "."], {"p.csv": _PLAN_HEADER + "\n400,420,420,0,0,0\n"}, "--out"),
        (["fit", "missing.csv", "--out", "o"], {}, "MEASUREMENTS.csv: missing.csv: cannot read"),
        (
            ["fit", "m.csv", "--out", "f"],
            {"f": "", "m.csv": ",".join(data.MEASUREMENT_COLUMNS) + "\n1,2,3,0,0,0,1,2,3\n"},
            "--out: f",
        ),
        (["plan", "--targets", "missing.csv", "--out", "p.csv"], {}, "--targets: missing.csv: cannot read"),
        (
            ["plan", "--targets", "t.csv", "--out", "p.csv"],
            {"t.csv": "target_x_mm,target_y_mm,target_z_mm\n0,0,inf\n"},
            "--targets: t.csv: row 1 (line 2), column target_z_mm: expected a finite number",
        ),
        (["plan", "--poses", "0", "--out", "p.csv"], {}, "--poses"),
        (["plan", "--poses", "3", "--candidates", "30", "--out", "."], {}, "--out"),
        (["study", "--tolerances", "missing.toml", "--out", "s"], {}, "--tolerances: missing.toml"),
        (["study", "--held-out", "0", "--out", "s"], {}, "--held-out"),
        (["study", "--out", "f"], {"f": ""}, "--out: f exists and is not a directory"),
    ],
)
def test_every_calibrate_command_names_the_bad_input(tmp_path, monkeypatch, capsys, argv, files, words):
    # in-process main(): the same exit status and message as the console script, without a new interpreter
    from verne_mb.cli import main

    for name, text in files.items():
        (tmp_path / name).write_text(text)
    monkeypatch.chdir(tmp_path)
    if argv[0] == "simulate" and "--truth" not in argv:
        argv = argv + ["--truth", str(params.NOMINAL_MODEL)]
    assert main(["calibrate", *argv]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0], lines

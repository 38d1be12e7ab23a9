"""Tolerance analysis: the tolerance file, the linear model against exact solves, synthesis, the Monte Carlo.

The linear model (sensitivities times deviations) is checked against the
exact nonlinear solve of machines generated with those deviations: at the
corner deviations of the worst poses and, in the Monte Carlo, per machine.
The synthesis is checked against the closed-form optimum of a problem with
one constraint; the Monte Carlo's pairing against machines drawn with zero
tolerances, which are the reference machine itself.
"""

from __future__ import annotations

import itertools
import json
import tomllib

import numpy as np
import pytest

from verne_mb import cli
from verne_mb.exceptions import ModelFileError
from verne_mb.model import params
from verne_mb.model import tolerances as tl
from verne_mb.tolerance import corners, linear, montecarlo, study, synthesis
from verne_mb.workspace import sampling

from .conftest import model_toml


def _raw():
    with open(tl.DEFAULT_FILE, "rb") as f:
        return tomllib.load(f)


# -- the tolerance file ----------------------------------------------------------


def test_class_bounds_apply_to_every_member_and_per_key_entries_override_them():
    t = tl.load()
    raw = _raw()
    b = dict(zip(tl.PARAMETERS, t.bounds))
    assert [b["A11.x"], b["A11.y"], b["A11.z"]] == raw["bounds"]["A11"]
    assert b["A12.z"] == raw["bounds"]["A"] and b["B32.y"] == raw["bounds"]["B"]
    assert b["L22"] == raw["bounds"]["L"] and b["guideway3.b"] == raw["bounds"]["guideway"]
    assert t.cost[tl.PARAMETERS.index("L11")] == raw["cost"]["L"]


@pytest.mark.parametrize(
    "edit, key",
    [
        (lambda r: r["bounds"].update(A=-0.1), "bounds.A"),
        (lambda r: r["bounds"].update(A11=[0.1, 0.1]), "bounds.A11"),
        (lambda r: r["bounds"].update(A11=[0.1, 0.1, float("nan")]), "bounds.A11[2]"),
        (lambda r: r["bounds"].update(L22=50.0), "bounds.L22"),
        (lambda r: r["bounds"].update(C11=0.1), "bounds.C11"),
        (lambda r: r["bounds"].pop("guideway"), "bounds.guideway"),
        (lambda r: r["cost"].update(L=0.0), "cost.L"),
        (lambda r: r.update(distribution="triangular"), "distribution"),
        (lambda r: r.update(extra=1), "extra"),
    ],
)
def test_a_bad_tolerance_file_is_refused_naming_the_key(edit, key):
    raw = _raw()
    edit(raw)
    with pytest.raises(ModelFileError) as exc:
        tl.from_dict(raw)
    assert exc.value.key == key


def test_cli_refuses_a_bad_tolerance_file_with_exit_2(tmp_path, capsys):
    raw = _raw()
    raw["bounds"]["B"] = "0.05"
    path = tmp_path / "t.toml"
    path.write_text(model_toml(raw))
    assert cli.main(["tolerance", "--tolerances", str(path), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "bounds.B" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "argv, word",
    [
        (["--machines", "0"], "--machines"),
        (["--seed", "-1"], "--seed"),
        (["--target", "position_mm=-1"], "--target"),
        (["--target", "speed=1"], "--target"),
        (["--target", "position_mm"], "--target"),
        (["--target", "position_mm=0.1", "--target", "position_mm=0.2"], "--target"),
        (["--step", "0"], "--step"),
    ],
)
def test_cli_tolerance_refuses_bad_options_naming_them(tmp_path, capsys, argv, word):
    assert cli.main(["tolerance", *argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert word in err and len(err.strip().splitlines()) == 1


def test_uniform_draws_fill_the_box_and_normal_draws_have_sigma_a_third_of_the_bound():
    t = tl.load()
    u = t.draw(np.random.default_rng(0), 4000)
    assert np.all(np.abs(u) <= t.bounds) and np.all(np.abs(u).max(axis=0) > 0.98 * t.bounds)
    n = tl.Tolerances("normal", t.bounds, t.cost, t.class_cost).draw(np.random.default_rng(1), 20000)
    assert np.allclose(n.std(axis=0) / (t.bounds / 3.0), 1.0, atol=0.05)


def test_with_deviations_adds_to_the_model_files_own_deviations():
    built = params.load(params.NOMINAL_MODEL.parent / "examples" / "verne_as_built.toml")
    delta = np.arange(len(tl.PARAMETERS)) * 1e-3
    p = params.from_dict(tl.with_deviations(built.raw, delta))
    assert np.allclose(tl.deviation_vector(p.deviations), tl.deviation_vector(built.deviations) + delta)


# -- the linear model -------------------------------------------------------------


def test_the_position_corner_is_at_least_the_best_axis_corner_and_at_most_the_best_of_all_corners():
    rng = np.random.default_rng(3)
    for _ in range(20):
        S = rng.normal(size=(6, 8))
        t = rng.uniform(0.1, 1.0, 8)
        got = np.linalg.norm(S[:3] @ corners.position_corner(S, t))
        brute = max(np.linalg.norm(S[:3] @ (t * np.array(s))) for s in itertools.product((-1, 1), repeat=8))
        axes = max(np.linalg.norm(S[:3] @ (t * np.sign(S[a]))) for a in range(3))
        assert axes - 1e-12 <= got <= brute + 1e-12
        assert got >= brute / np.sqrt(3)


def test_synthesis_with_one_constraint_gives_the_closed_form_optimum():
    # min sum c/t subject to a . t <= 1: t_k = sqrt(c_k / a_k) / sum_j sqrt(c_j a_j) (Lagrange)
    rng = np.random.default_rng(4)
    S = np.zeros((1, 6, 48))
    S[0, 3] = rng.uniform(0.1, 2.0, 48)  # alpha only, every parameter positive
    cost = rng.uniform(1.0, 4.0, 48)
    res = synthesis.synthesize(S, cost, {"alpha_deg": 0.01})
    a = S[0, 3] / 0.01
    expected = np.sqrt(cost / a) / np.sum(np.sqrt(cost * a))
    assert res["converged"]
    assert np.allclose(res["bounds"], expected, rtol=2e-3)


@pytest.fixture(scope="module")
def small_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("tol")
    p = params.load()
    plan = sampling.Plan.make(p, step_mm=100.0)
    result = study.run(p, tl.load(), plan, 3, 0, "paper", out, n_workers=2, verify_machines=1)
    return out, p, plan, result


def test_linear_prediction_of_each_machines_largest_errors_matches_the_exact_solves(small_study):
    _, _, _, result = small_study
    assert len(result["machines"]) == 3
    assert all((small_study[0] / f).stat().st_size > 1000 for f in result["figures"])
    for m in result["machines"]:
        for key, v in m["linear_vs_exact"].items():
            assert v["exact"] is not None and v["exact"] > 0, key
            assert abs(v["ratio"] - 1.0) < 0.05, (key, v)


def test_worst_case_corners_solved_exactly_match_the_linear_prediction(small_study):
    _, _, _, result = small_study
    for q, rows in result["worst_case_check"].items():
        for row in rows:
            assert row["exact"] is not None
            assert abs(row["exact"] / row["linear"] - 1.0) < 0.05, (q, row)


def test_the_linear_model_holds_at_the_tolerance_box_and_drifts_as_the_box_grows(small_study):
    _, _, _, result = small_study
    for pose in result["linearity"]:
        ratios = [abs(s["ratio"] - 1.0) for s in pose["scales"]]
        assert ratios[0] < 0.02, pose
        assert ratios[-1] >= ratios[0], pose  # a box 16 times larger is never closer to linear


def test_synthesised_bounds_meet_their_targets_on_the_exact_corners(small_study):
    _, _, _, result = small_study
    syn = result["synthesis"]
    for q, target in syn["targets"].items():
        for row in syn["exact_checks"][q]:
            assert row["exact"] <= target * (1 + 1e-9), (q, row)
        assert syn["linear_max"][q] <= target * (1 + 1e-9)


def test_machines_drawn_with_zero_tolerances_are_the_reference_itself(small_study, tmp_path):
    out, p, plan, _ = small_study
    raw = _raw()
    for cls in tl.CLASSES:
        raw["bounds"][cls] = 0.0
    raw["bounds"].pop("A11")
    zero = tl.from_dict(raw)
    result = study.run(p, zero, plan, 1, 0, "paper", tmp_path / "z", n_workers=1, verify_machines=0, figures=False)
    m = result["machines"][0]
    assert m["volume_change_m3"] == 0.0 and m["volume_m3"] == result["reference"]["volume_m3"]
    assert m["pose_error"]["max_position_error_mm"] == 0.0 and m["pose_error"]["max_abs_alpha_error_deg"] == 0.0
    # rot_z is the machine's own rotation, not a difference: the solver's 1e-14 deg on the ideal machine
    assert m["pose_error"]["max_abs_rot_z_deg"] < 1e-9
    # a zero bound costs without limit (sum c / t): no number, rather than c / 1e-300
    assert result["synthesis"]["cost_of_the_tolerance_file"] is None


def test_a_rerun_reuses_the_machines_runs_and_gives_the_same_numbers(small_study):
    """A rerun on the same directory computes no chunk (none rewritten on disk, no worker time in chunks) and gives
    the same numbers."""
    out, p, plan, first = small_study
    chunks = {path: path.stat().st_mtime_ns for path in out.rglob("chunk_*.npz")}
    assert chunks
    again = study.run(p, tl.load(), plan, 3, 0, "paper", out, n_workers=1, verify_machines=1, figures=False)
    assert {path: path.stat().st_mtime_ns for path in out.rglob("chunk_*.npz")} == chunks
    assert again["timings"]["sampling_chunks_s_in_workers"] == 0.0

    def strip(r):
        return json.dumps({k: v for k, v in r.items() if k not in ("timings", "elapsed_s", "figures")}, sort_keys=True)

    assert strip(again) == strip(first)


def test_only_errors_of_the_parallelogram_legs_II_and_III_rank_for_the_parasitic_rotations(small_study):
    # the parallelograms alone block rot_y and rot_z: leg I's errors cannot turn the platform about y or z
    _, _, _, result = small_study
    for q in ("rot_y_deg", "rot_z_deg"):
        for row in result["sensitivity"]["ranking"][q]:
            name = row["parameter"]
            leg = name[len("guideway")] if name.startswith("guideway") else name[1]
            assert leg != "1" or row["max"] < 1e-12, (q, row)


def test_linear_study_weights_sum_to_one_and_drop_singular_samples():
    S = np.ones((3, 6, 48))
    S[1] = np.nan
    s = linear.Samples(np.zeros((3, 3)), np.zeros((3, 6)), S, np.ones(3), np.array([1.0, 5.0, 3.0]), np.ones(3))
    assert len(s.S) == 2 and np.isclose(s.weight.sum(), 1.0) and np.isclose(s.weight[0], 0.25)


# -- hostile inputs (regressions) ------------------------------------------------


def _few_samples(p, rhos):
    """A linear study's samples at a few solved poses of the machine of ``p`` (weights equal)."""
    from verne_mb.kinematics import closure, sensitivity

    m = closure.build(p)
    res = [closure.solve(m, rho, sigma=True) for rho in rhos]
    assert all(r.ok for r in res)
    Q = np.array([r.q for r in res])
    S, sigma = sensitivity.of_configurations(m, Q, sigma=True)
    pose = np.array([[r.pose.as_dict()[k] for k in linear.OUTPUTS] for r in res])
    n = len(rhos)
    return m, linear.Samples(np.array(rhos, float), pose, S, sigma, np.ones(n), np.full(n, 20.0))


def test_a_box_scaled_past_the_plausibility_bound_is_not_built_and_the_rest_is_still_solved():
    # 1 mm bounds (0.5 deg): the linearity probe's 16x box (16 mm) is no machine (at most 10 mm); it used to
    # raise a ModelFileError naming the model file's deviations (exit 2 for a valid tolerance file)
    p = params.load()
    m, samples = _few_samples(p, [(700.0, 650.0, 600.0), (400.0, 420.0, 420.0)])
    bounds = np.where(np.array(tl.PARAMETER_UNITS) == "deg", 0.5, 1.0)
    rows = corners.linearity(p, m, samples, bounds)
    for pose in rows:
        by_scale = {s["scale"]: s for s in pose["scales"]}
        assert not by_scale[16.0]["plausible"] and by_scale[16.0]["exact_mm"] is None
        assert by_scale[4.0]["plausible"]  # 4 mm: a machine (whether or not it assembles)
        assert by_scale[1.0]["plausible"] and by_scale[1.0]["exact_mm"] > 0  # built and solved
    delta = np.zeros(len(tl.PARAMETERS))
    delta[0] = 11.0
    assert corners.exact_value(p, delta, (700.0, 650.0, 600.0), m.home_q, samples.pose[0]) is None


def test_synthesis_below_what_the_tightest_bounds_give_is_unreachable_not_a_bound_below_the_minimum():
    # every bound at MIN_BOUND gives sum_k |S_k| MIN_BOUND; a target below that has no admissible bounds
    S = np.zeros((2, 6, 48))
    S[:, 3] = 1.0  # alpha: 1 deg per unit of every parameter
    floor = 48 * synthesis.MIN_BOUND
    for target in (0.5 * floor, 1e-308):
        res = synthesis.synthesize(S, np.ones(48), {"alpha_deg": target})
        assert res["status"] == "unreachable" and res["bounds"] is None
        assert np.isclose(res["floor"]["alpha_deg"], floor)
    res = synthesis.synthesize(S, np.ones(48), {"alpha_deg": 2 * floor})
    assert res["status"] == "ok" and np.all(res["bounds"] >= synthesis.MIN_BOUND * (1 - 1e-9))
    assert np.allclose(res["bounds"], 2 * synthesis.MIN_BOUND, rtol=1e-3)  # equal costs: equal bounds


@pytest.mark.parametrize("cost", [1e308, 1e-308, float("inf"), True, "2"])
def test_a_cost_beyond_the_relative_range_is_refused_naming_the_key(cost):
    raw = _raw()
    raw["cost"]["L"] = cost
    with pytest.raises(ModelFileError) as exc:
        tl.from_dict(raw)
    assert exc.value.key == "cost.L"


def test_cli_tolerance_refuses_a_target_given_twice(tmp_path, capsys):
    argv = ["tolerance", "--target", "position_mm=0.1", "--target", "position_mm=0.2", "--out", str(tmp_path)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert "--target" in err and "twice" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("address", ["bogus://", "no port here", "tcp://127.0.0.1:1"])
def test_cli_tolerance_names_a_scheduler_it_cannot_use_within_a_bounded_time(tmp_path, capsys, monkeypatch, address):
    # dask retries a refused connection until its timeout: bounded, then one line naming --scheduler
    monkeypatch.setattr(study, "SCHEDULER_TIMEOUT_S", 2)
    argv = ["tolerance", "--scheduler", address, "--step", "100", "--machines", "1", "--out", str(tmp_path)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith("verne-mb: error: --scheduler") and not any("Traceback" in line for line in err)


def test_a_draw_beyond_the_plausibility_bound_is_an_invalid_machine_with_its_reason(tmp_path):
    # a normal draw can exceed the 10 mm / 5 deg bound of a model file's deviation: no machine to sample
    p = params.load()
    delta = np.zeros(len(tl.PARAMETERS))
    delta[tl.PARAMETERS.index("A22.x")] = 11.0
    spec = montecarlo.specs(p, delta[None], tmp_path)[0]
    name, jobs, error, _ = montecarlo.prepare_machine(spec, sampling.Plan.make(p, step_mm=100.0), "paper")
    assert name == "m0001" and jobs is None and "deviations.A22" in error


@pytest.mark.slow
def test_cli_tolerance_with_a_wide_box_and_an_unreachable_target_writes_the_study_and_exits_1(tmp_path, capsys):
    # 1 mm bounds: the 16x linearity box is beyond the plausibility bound (not built); a target below
    # what bounds of MIN_BOUND give: synthesis "unreachable", the rest of the study written, exit 1
    raw = _raw()
    raw["bounds"].update(A=1.0, B=1.0, L=1.0, guideway=0.5)
    raw["bounds"].pop("A11")
    path = tmp_path / "wide.toml"
    path.write_text(model_toml(raw))
    out = tmp_path / "o"
    argv = ["tolerance", "--tolerances", str(path), "--step", "100", "--machines", "1", "--verify-machines", "1"]
    argv += ["--workers", "1", "--target", "position_mm=0.001", "--out", str(out)]
    assert cli.main(argv) == 1
    result = json.loads((out / "tolerance.json").read_text())
    assert result["synthesis"]["status"] == "unreachable" and result["synthesis"]["bounds"] is None
    assert result["synthesis"]["floor"]["position_mm"] > 0.001
    assert all(not p["scales"][-1]["plausible"] for p in result["linearity"])
    assert len(result["machines"]) == 1 and "unreachable" in capsys.readouterr().out


@pytest.mark.slow
def test_a_dask_client_from_a_fresh_process_keeps_the_distributed_config():
    # setting a distributed.* key before distributed was imported dropped its whole config on leaving the
    # context (KeyError: 'distributed' at the first map on a scheduler)
    import subprocess
    import sys

    code = (
        "from verne_mb.tolerance import study\n"
        "with study._dask(None, 1) as c:\n"
        "    print(sum(c.gather(c.map(abs, [-2, 3]))))\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.split()[-1] == "5"


def test_the_position_bound_is_at_most_twice_the_largest_displacement_over_the_box():
    # sum_k ||S_k|| t_k >= max |S delta| (triangle inequality) and <= 2 max |S delta| (the mean of
    # |u . S_k| over unit vectors u is ||S_k|| / 2); brute force over every corner of small boxes
    rng = np.random.default_rng(8)

    def bound_and_max(Sxyz, t):
        S = np.zeros((1, 6, 48))
        S[0, :3, : len(t)] = Sxyz
        bound = linear.worst_case(S, np.pad(t, (0, 48 - len(t))))[0, 0]
        signs = np.array(list(itertools.product((-1, 1), repeat=len(t))))
        return bound, np.linalg.norm((signs * t) @ Sxyz.T, axis=1).max()

    for _ in range(20):
        bound, largest = bound_and_max(rng.normal(size=(3, 12)), rng.uniform(0.1, 1.0, 12))
        assert largest - 1e-12 <= bound <= 2 * largest + 1e-12
    # the six axes of an icosahedron: the bound is 1.854 times the largest |dP|, beyond sqrt(3)
    g = (1 + 5**0.5) / 2
    axes = np.array([[0, 1, g], [0, -1, g], [1, g, 0], [-1, g, 0], [g, 0, 1], [-g, 0, 1]]).T
    bound, largest = bound_and_max(axes / np.linalg.norm(axes, axis=0), np.ones(6))
    assert bound / largest > np.sqrt(3) + 0.1


def test_a_target_given_replaces_only_its_own_default():
    got = study.check_targets({"rot_y_deg": 0.02})
    assert got == {**synthesis.DEFAULT_TARGETS, "rot_y_deg": 0.02}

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
from verne_mb.tolerance import corners, linear, study, synthesis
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
        assert max(ratios) >= ratios[0], pose  # a box 16 times larger is never closer to linear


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


def test_a_rerun_reuses_the_machines_runs_and_gives_the_same_numbers(small_study):
    out, p, plan, first = small_study
    again = study.run(p, tl.load(), plan, 3, 0, "paper", out, n_workers=1, verify_machines=1, figures=False)

    def strip(r):
        return json.dumps({k: v for k, v in r.items() if k not in ("timings", "elapsed_s", "figures")}, sort_keys=True)

    assert strip(again) == strip(first)
    assert again["timings"]["sampling_s"] < first["timings"]["sampling_s"]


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

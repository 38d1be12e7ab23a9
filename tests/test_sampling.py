"""Forward sampling: volumes by change of variables against independent
estimates, and the run machinery (resume, seeds, workers)."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from verne_mb.kinematics import analytic, closure
from verne_mb.verdict.checker import Checker, solve_batch
from verne_mb.workspace import sampling

ONLY_STROKE = ("glk_base", "glk_platform", "slider_leg", "hood", "table")


def test_stroke_only_volume_matches_task_space_monte_carlo(nominal, tmp_path):
    """With only the stroke (and assembly in the working mode, |alpha| < alpha1)
    active, the reachable set of P is {P : IK(P) in the stroke}: a task-space
    Monte Carlo through the closed-form IK measures it independently."""
    plan = sampling.Plan.make(nominal, step_mm=40.0, chunk_size=4096)
    s = sampling.run(nominal, plan, [0.0], "paper", tmp_path / "run", workers=2, ignore=ONLY_STROKE)
    res = next(r for r in s["results"] if r["point"] == "P")
    lo = np.array([res["bounds_mm"][a][0] for a in "xyz"]) - 60.0
    hi = np.array([res["bounds_mm"][a][1] for a in "xyz"]) + 60.0
    rng = np.random.default_rng(8)
    n = 1_500_000
    pts = rng.uniform(lo, hi, (n, 3))
    rho, _, ok = analytic.ik(pts[:, 0], pts[:, 1], pts[:, 2], nominal)
    with np.errstate(invalid="ignore"):
        ok &= np.all((rho >= nominal.rho_min) & (rho <= nominal.rho_max), axis=1)
    box = np.prod((hi - lo) * 1e-3)
    f = ok.mean()
    v_mc, se_mc = box * f, box * math.sqrt(f * (1 - f) / n)
    assert abs(res["volume_m3"] - v_mc) <= 3 * math.hypot(res["volume_stderr_m3"], se_mc)
    assert abs(res["volume_m3"] - v_mc) <= 0.01 * v_mc


@pytest.fixture(scope="module")
def paper_run(nominal, tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    plan = sampling.Plan.make(nominal, step_mm=30.0, chunk_size=4096)
    summary = sampling.run(nominal, plan, [0.0, 200.0], "paper", out, workers=2)
    return plan, out, summary


def test_change_of_variables_agrees_with_voxels(paper_run):
    _, _, summary = paper_run
    for r in summary["results"]:
        assert abs(r["volume_m3"] - r["volume_voxel_m3"]) <= 0.01 * r["volume_m3"], r


def test_workspace_shrinks_with_the_tool_and_the_tool_tip_lies_below(paper_run):
    _, _, s = paper_run
    vol = {(r["tool_mm"], r["point"]): r for r in s["results"]}
    assert vol[(200.0, "P")]["volume_m3"] < vol[(0.0, "P")]["volume_m3"]
    # Eq. 9a, pointwise: z_P + d_pu cos(alpha) < z_table, so z_P stays below
    # z_table - d_pu cos(alpha_max) and the tool tip above the table
    a_max = math.radians(max(abs(a) for a in vol[(200.0, "P")]["alpha_deg"]))
    assert vol[(200.0, "P")]["bounds_mm"]["z"][1] < 1500.0 - 350.0 * math.cos(a_max)
    assert vol[(200.0, "U")]["bounds_mm"]["z"][1] < 1500.0


def test_feasible_file_loads_with_numpy(paper_run):
    _, out, s = paper_run
    z = np.load(out / "feasible_tool200mm.npz")
    n = next(r["feasible_samples"] for r in s["results"] if r["tool_mm"] == 200.0)
    assert z["rho_mm"].shape == (n, 3) and z["pose"].shape == (n, 6) and z["tool_tip_mm"].shape == (n, 3)
    assert z["joint_margins_deg"].shape == (n, 12) and (z["joint_margins_deg"] >= 0).all()
    assert (z["violation_bits"] == 0).all()
    a = np.radians(z["pose"][:, 3])
    assert np.abs(z["tool_tip_mm"][:, 2] - (z["pose"][:, 2] + 350.0 * np.cos(a))).max() <= 1e-6


def test_jacobian_determinant_matches_finite_differences(machine):
    """|det dP/drho| and |det dU/drho| from the implicit-function theorem
    against central differences of the multibody forward kinematics."""
    rho0 = np.array([420.0, 450.0, 380.0])
    base = closure.solve(machine, rho0)
    T = closure.platform_tangent(machine, base.q)[None]
    h = 1e-3  # mm
    for point, d_pu in (("P", 0.0), ("U", 350.0)):
        cols = []
        for k in range(3):
            ends = []
            for s in (1, -1):
                r = closure.solve(machine, rho0 + s * h * np.eye(3)[k], base.q)
                P = np.array([r.pose.x_mm, r.pose.y_mm, r.pose.z_mm])
                a = math.radians(r.pose.alpha_deg)
                ends.append(P + (d_pu * np.array([0.0, -math.sin(a), math.cos(a)]) if point == "U" else 0))
            cols.append((ends[0] - ends[1]) / (2 * h))
        fd = abs(np.linalg.det(np.array(cols).T))
        assert sampling.jacobian_det(T, point, d_pu)[0] == pytest.approx(fd, rel=1e-6)


def test_the_capped_solve_misses_no_assembly(nominal, machine):
    """Where the closed-form predictor finds no working-mode pose, sampling
    gives the multibody model a capped Newton attempt: on such triples the
    full solve (walking from home) finds no working-mode assembly either."""
    rng = np.random.default_rng(12)
    rho = rng.uniform(nominal.rho_min, nominal.rho_max, (600, 3))
    _, ok = analytic.fk(rho, nominal)
    failed = rho[~ok][:120]
    assert len(failed) >= 100
    state = solve_batch(Checker(machine), failed, budget_iter=sampling.BUDGET_ITER)
    for r, closed in zip(failed, state.closed):
        full = closure.solve(machine, r)
        assert bool(closed) == full.ok, (r, full.status)


def test_one_and_two_workers_give_identical_results(nominal, tmp_path):
    plan = sampling.Plan.make(nominal, samples=6000, seed=3, chunk_size=1000)
    a = sampling.run(nominal, plan, [50.0], "coal", tmp_path / "one", workers=1)
    b = sampling.run(nominal, plan, [50.0], "coal", tmp_path / "two", workers=2)
    assert a["results"] == b["results"]
    da, db = sampling.load(tmp_path / "one"), sampling.load(tmp_path / "two")
    for k in ("rho_mm", "bits", "closed", "status"):
        assert np.array_equal(da[k], db[k])
    assert np.array_equal(da["pose"], db["pose"], equal_nan=True)


def test_seeds_reproduce_and_differ(nominal):
    plan = sampling.Plan.make(nominal, samples=5000, seed=7, chunk_size=1000)
    again = sampling.Plan.make(nominal, samples=5000, seed=7, chunk_size=1000)
    other = sampling.Plan.make(nominal, samples=5000, seed=8, chunk_size=1000)
    assert np.array_equal(plan.chunk(3)[1], again.chunk(3)[1])
    assert not np.array_equal(plan.chunk(3)[1], other.chunk(3)[1])
    assert not np.array_equal(plan.chunk(3)[1], plan.chunk(4)[1])


def test_a_killed_run_resumes_to_identical_results(nominal, tmp_path):
    args = [sys.executable, "-m", "verne_mb", "sample", "--samples", "24000", "--seed", "5",
            "--chunk-size", "1000", "--tool", "0", "--tool", "100", "--collisions", "paper",
            "--workers", "2", "--json"]
    killed = tmp_path / "killed"
    proc = subprocess.Popen(args + ["--out", str(killed)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    chunks = killed / "chunks"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(chunks.glob("chunk_*.npz"))) < 4:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    finished = sorted(chunks.glob("chunk_*.npz"))
    assert 4 <= len(finished) < 24, "the run should be killed midway"
    for f in finished:  # no corrupt file: every chunk on disk loads
        with np.load(f) as z:
            assert z["bits"].shape[1] == len(z["index"])
    resumed = subprocess.run(args + ["--out", str(killed)], capture_output=True, text=True, check=True)
    fresh = subprocess.run(args + ["--out", str(tmp_path / "fresh")], capture_output=True, text=True,
                           check=True)
    a, b = json.loads(resumed.stdout), json.loads(fresh.stdout)
    assert a["reused_chunks"] >= 4 and b["reused_chunks"] == 0
    assert a["results"] == b["results"]
    assert not list(chunks.glob(".*tmp*"))


def test_rerun_with_other_arguments_is_refused(nominal, tmp_path, capsys):
    from verne_mb import cli

    out = str(tmp_path / "r")
    assert cli.main(["sample", "--samples", "500", "--tool", "0", "--out", out, "--workers", "1"]) == 0
    assert cli.main(["sample", "--samples", "600", "--tool", "0", "--out", out, "--workers", "1"]) == 2
    assert "--out" in capsys.readouterr().err


@pytest.mark.parametrize("argv,name", [(["--tool", "-1"], "--tool"), (["--step", "0"], "--step"),
                                       (["--samples", "0"], "--samples"), (["--workers", "0"], "--workers"),
                                       (["--ignore", "bogus"], "--ignore")])
def test_bad_sample_arguments_exit_2(tmp_path, capsys, argv, name):
    from verne_mb import cli

    assert cli.main(["sample", "--out", str(tmp_path / "x"), *argv]) == 2
    assert name in capsys.readouterr().err


def test_forward_sampling_and_the_geometric_method_agree_on_the_volumes(paper_run, nominal):
    """The two independent witnesses: the multibody forward sampling (paper
    interference model) and the paper's geometric method (no multibody model
    at all) measure the same workspace volumes, for P and the tool tip."""
    from verne_mb.geometric import method as geometric

    _, _, s = paper_run
    ws = geometric.scan(geometric.GeometricModel(nominal), (0.0, 200.0), dz=10.0, dalpha_deg=0.25, dt_mm=1.0)
    for r in s["results"]:
        g = ws.volume[(r["tool_mm"], r["point"])]
        assert abs(r["volume_m3"] - g) <= max(3 * r["volume_stderr_m3"], 0.005 * g), (r, g)

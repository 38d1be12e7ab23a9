"""Forward sampling: volumes by change of variables against independent
estimates, and the run machinery (resume, seeds, workers, chunk sizes,
damaged files, concurrent runs, Ctrl-C, hostile options)."""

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

from verne_mb import cli
from verne_mb.kinematics import analytic, closure
from verne_mb.verdict.checker import Checker, solve_batch
from verne_mb.workspace import sampling, volumes


def _cli(argv: list[str]) -> int:
    """The exit status of ``verne-mb argv`` (argparse's own refusals exit from inside)."""
    try:
        return cli.main(argv)
    except SystemExit as exc:
        return exc.code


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
        assert volumes.jacobian_det(T, point, d_pu)[0] == pytest.approx(fd, rel=1e-6)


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


def test_results_do_not_depend_on_the_workers_or_the_chunk_size(nominal, tmp_path):
    """The same random samples, cut into chunks of 1000 in one process and of
    1500 over two processes, give the same samples, verdicts and volumes."""
    a_plan = sampling.Plan.make(nominal, samples=6000, seed=3, chunk_size=1000)
    b_plan = sampling.Plan.make(nominal, samples=6000, seed=3, chunk_size=1500)
    a = sampling.run(nominal, a_plan, [50.0], "coal", tmp_path / "one", workers=1, meshes=False)
    b = sampling.run(nominal, b_plan, [50.0], "coal", tmp_path / "two", workers=2, meshes=False)
    assert a["results"] == b["results"]
    da, db = sampling.load(tmp_path / "one"), sampling.load(tmp_path / "two")
    for k in ("index", "rho_mm", "bits", "closed", "status"):
        assert np.array_equal(da[k], db[k])
    assert np.array_equal(da["pose"], db["pose"], equal_nan=True)


def _all_samples(plan):
    return np.concatenate([plan.chunk(c)[1] for c in range(plan.n_chunks)])


@pytest.mark.parametrize("mode", ["grid", "random"])
def test_a_sample_depends_on_its_index_not_on_the_chunk_size(nominal, mode):
    """Cutting a plan into chunks of 4096 (the default), 1000 or 777 samples
    yields the same slider triples in the same order."""
    kw = {"step_mm": 60.0} if mode == "grid" else {"samples": 10_000, "seed": 7}
    ref = _all_samples(sampling.Plan.make(nominal, chunk_size=4096, **kw))
    for size in (1000, 777):
        assert np.array_equal(_all_samples(sampling.Plan.make(nominal, chunk_size=size, **kw)), ref)


def test_seeds_reproduce_and_differ(nominal):
    """A seed gives the same random samples every time; another seed other
    samples; every sample lies in the stroke box."""

    def samples(seed):
        return _all_samples(sampling.Plan.make(nominal, samples=5000, seed=seed, chunk_size=1000))

    a = samples(7)
    assert np.array_equal(a, samples(7))
    assert not np.isin(a, samples(8)).any()
    assert len(np.unique(a, axis=0)) == len(a)
    assert (a >= nominal.rho_min).all() and (a <= nominal.rho_max).all()


def test_a_killed_run_resumes_to_identical_results(nominal, tmp_path):
    args = [
        sys.executable,
        "-m",
        "verne_mb",
        "sample",
        "--samples",
        "24000",
        "--seed",
        "5",
        "--chunk-size",
        "1000",
        "--tool",
        "0",
        "--tool",
        "100",
        "--collisions",
        "paper",
        "--workers",
        "2",
        "--json",
    ]
    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        args + ["--out", str(killed)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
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
    fresh = subprocess.run(args + ["--out", str(tmp_path / "fresh")], capture_output=True, text=True, check=True)
    a, b = json.loads(resumed.stdout), json.loads(fresh.stdout)
    assert a["reused_chunks"] >= 4 and b["reused_chunks"] == 0
    assert a["results"] == b["results"]
    assert not list(chunks.glob(".*tmp*"))


def test_rerun_with_other_arguments_is_refused(nominal, tmp_path, capsys):
    out = str(tmp_path / "r")
    assert _cli(["sample", "--samples", "500", "--tool", "0", "--out", out, "--workers", "1"]) == 0
    assert _cli(["sample", "--samples", "600", "--tool", "0", "--out", out, "--workers", "1"]) == 2
    assert "--out" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv,name",
    [
        (["--tool", "-1"], "--tool"),
        (["--step", "0"], "--step"),
        (["--samples", "0"], "--samples"),
        (["--workers", "0"], "--workers"),
        (["--ignore", "bogus"], "--ignore"),
    ],
)
def test_bad_sample_arguments_exit_2(tmp_path, capsys, argv, name):
    assert _cli(["sample", "--out", str(tmp_path / "x"), *argv]) == 2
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


# -- damaged files, concurrent runs, Ctrl-C, hostile options -------------------

_SMALL = [
    "--samples",
    "3000",
    "--seed",
    "2",
    "--chunk-size",
    "500",
    "--tool",
    "0",
    "--collisions",
    "paper",
    "--workers",
    "1",
    "--json",
]


def _sample(*argv, **kw):
    return subprocess.run(
        [sys.executable, "-m", "verne_mb", "sample", *argv], capture_output=True, text=True, timeout=300, **kw
    )


def test_damaged_chunks_are_recomputed_on_resume(tmp_path):
    """A chunk cut short (a partial write), one with bytes overwritten in the
    middle (the zip's CRC no longer matches) and one emptied are detected on
    rerun and computed again: the summary equals a clean run's."""
    out = tmp_path / "run"
    clean = json.loads(_sample(*_SMALL, "--out", str(tmp_path / "clean"), check=True).stdout)
    _sample(*_SMALL, "--out", str(out), check=True)
    chunks = sorted((out / "chunks").glob("chunk_*.npz"))
    assert len(chunks) == 6
    data = chunks[1].read_bytes()
    chunks[1].write_bytes(data[: len(data) // 2])
    data = bytearray(chunks[3].read_bytes())
    data[len(data) // 2 : len(data) // 2 + 64] = bytes(64)
    chunks[3].write_bytes(bytes(data))
    chunks[4].write_bytes(b"")
    resumed = _sample(*_SMALL, "--out", str(out))
    assert resumed.returncode == 0, resumed.stderr
    again = json.loads(resumed.stdout)
    assert again["reused_chunks"] == 3 and again["computed_samples"] == 1500
    assert again["results"] == clean["results"] and again["status_counts"] == clean["status_counts"]


def test_loading_a_damaged_chunk_names_the_file(tmp_path):
    from verne_mb.exceptions import InputError

    out = tmp_path / "run"
    _sample(*_SMALL, "--out", str(out), check=True)
    victim = out / "chunks" / "chunk_000002.npz"
    victim.write_bytes(victim.read_bytes()[:1000])
    with pytest.raises(InputError, match="chunk_000002.npz"):
        sampling.load(out)


def test_a_second_run_on_the_same_directory_is_refused_while_the_first_lives(tmp_path):
    """Two ``sample`` processes on one --out: the second is refused with one
    line naming --out; the first is not disturbed and completes."""
    out = tmp_path / "shared"
    first = subprocess.Popen(
        [sys.executable, "-m", "verne_mb", "sample", *_SMALL[:1], "12000", *_SMALL[2:], "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.time() + 120
    while time.time() < deadline and not list((out / "chunks").glob("chunk_*.npz")):
        time.sleep(0.05)
    second = _sample(*_SMALL[:1], "12000", *_SMALL[2:], "--out", str(out))
    stdout, stderr = first.communicate(timeout=300)
    assert first.returncode == 0, stderr
    assert second.returncode == 2
    lines = second.stderr.strip().splitlines()
    assert len(lines) == 1 and "--out" in lines[0] and "in use" in lines[0], second.stderr
    assert json.loads(stdout)["samples"] == 12000


def test_start_up_clean_up_spares_a_live_writers_temporaries(nominal, tmp_path):
    """Temporary files of a writer that still runs survive a run's start-up;
    those of a writer that has died are removed."""
    plan = sampling.Plan.make(nominal, samples=500, seed=1, chunk_size=500)
    chunks = tmp_path / "run" / "chunks"
    chunks.mkdir(parents=True)
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    try:
        alive_tmp = chunks / f".chunk_000000.npz.{live.pid}.0123abcd.tmp"
        dead_tmp = chunks / f".chunk_000000.npz.{dead.pid}.4567cdef.tmp"
        alive_tmp.write_bytes(b"partial")
        dead_tmp.write_bytes(b"partial")
        sampling.prepare(nominal, plan, [0.0], "paper", tmp_path / "run")
        assert alive_tmp.exists() and not dead_tmp.exists()
    finally:
        live.kill()
        live.wait()


def test_ctrl_c_stops_the_workers_quietly_and_the_run_resumes(tmp_path):
    """SIGINT to the whole process group (what Ctrl-C in a terminal does)
    mid-run: exit 130 with one line on stderr and no worker traceback; a
    rerun reuses the finished chunks and completes."""
    out = tmp_path / "run"
    args = [
        sys.executable,
        "-m",
        "verne_mb",
        "sample",
        "--samples",
        "24000",
        "--seed",
        "5",
        "--chunk-size",
        "500",
        "--tool",
        "0",
        "--collisions",
        "paper",
        "--workers",
        "2",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and len(list((out / "chunks").glob("chunk_*.npz"))) < 3:
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    finished = len(list((out / "chunks").glob("chunk_*.npz")))
    assert 3 <= finished < 48, "the run should be interrupted midway"
    assert proc.returncode == 130, stderr
    assert stderr.strip().splitlines() == [stderr.strip()] and "interrupted" in stderr, stderr
    assert "Traceback" not in stderr and "ForkPoolWorker" not in stderr
    resumed = subprocess.run(args + ["--json"], capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert json.loads(resumed.stdout)["reused_chunks"] >= finished


@pytest.mark.parametrize(
    "argv,name",
    [
        (["--step", "1e-320"], "--step"),
        (["--step", "0.5"], "--step"),
        (["--samples", "1000000000"], "--samples"),
        (["--samples", "-3"], "--samples"),
        (["--samples", "1"], "--samples"),
        (["--chunk-size", "0"], "--chunk-size"),
        (["--workers", "100000"], "--workers"),
        (["--voxel", "0"], "--voxel"),
        (["--voxel", "1e-300"], "--voxel"),
        (["--voxel", "1e300"], "--voxel"),
        (["--seed", "-1", "--samples", "100"], "--seed"),
        (["--seed", "-1"], "--seed"),
    ],
)
def test_absurd_sample_options_are_refused_up_front(tmp_path, capsys, argv, name):
    """Options that would make an absurd run (too many samples, processes or
    voxels, a non-finite volume) are refused naming the option, before the
    output directory is touched."""
    assert _cli(["sample", "--out", str(tmp_path / "x"), *argv]) == 2
    err = capsys.readouterr().err
    assert name in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_a_negative_seed_is_refused_even_on_an_existing_run(tmp_path, capsys):
    out = str(tmp_path / "r")
    assert _cli(["sample", "--samples", "300", "--tool", "0", "--out", out, "--workers", "1"]) == 0
    capsys.readouterr()
    assert _cli(["sample", "--samples", "300", "--seed", "-1", "--tool", "0", "--out", out]) == 2
    assert "--seed" in capsys.readouterr().err


@pytest.mark.parametrize("where", ["regular file", "under a regular file", "empty"])
def test_an_unusable_out_is_refused_and_nothing_is_written(tmp_path, monkeypatch, capsys, where):
    """--out naming a regular file, a place under one (cannot be created),
    or '' (which must not mean the current directory)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "FILE").write_text("keep me")
    out = {"regular file": "FILE", "under a regular file": "FILE/sub", "empty": ""}[where]
    assert _cli(["sample", "--samples", "300", "--tool", "0", "--out", out, "--workers", "1"]) == 2
    err = capsys.readouterr().err
    assert "--out" in err and len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["FILE"] and (tmp_path / "FILE").read_text() == "keep me"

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
from verne_mb.model import params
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


# -- the multibody model decides: statuses against independent walks from home --

#: Slider travel (mm) of one step of the independent walk, and the shortest
#: step it halves down to before it calls the assembly lost.
WALK_STEP_MM, WALK_MIN_STEP_MM = 5.0, 0.3
#: Triples whose walk status may differ from sampling's: within this slider
#: travel (mm) of where the walk leaves the working mode or loses the
#: assembly, or (assembled) with a rod within SERIAL_BAND_DEG of horizontal
#: or the platform within ROTATION_BAND_DEG of the 30 deg limit.
BOUNDARY_BAND_MM, SERIAL_BAND_DEG, ROTATION_BAND_DEG = 60.0, 1.0, 0.5


def _own_newton(machine, rho_mm, q, iters=12):
    """Gauss-Newton on the closure residual alone (least squares on the passive
    columns, no code of the project's solvers); returns (q, closed)."""
    q = np.array(q, dtype=float)
    q[machine.rho_q] = np.asarray(rho_mm) * 1e-3
    for _ in range(iters):
        r, J = machine.residual_and_jacobian(q)
        if np.sqrt(r @ r) < 1e-12:
            return q, True
        step = np.linalg.lstsq(J[:, machine.passive_v], -r, rcond=None)[0]
        if not np.isfinite(step).all() or np.abs(step).max() > 0.2:
            return q, False
        v = np.zeros(machine.model.nv)
        v[machine.passive_v] = step
        q = machine.integrate(q, v)
    r = machine.residual(q)
    return q, bool(np.sqrt(r @ r) < 1e-10)


def _mode_of(machine, q):
    """The working-mode rule read directly: every rod tip below its slider's
    joint (z down) and the platform quaternion within 30 deg of home."""
    machine.residual(q)
    drops = machine.rod_drops()
    w = abs(q[machine.platform_q + 6]) / np.linalg.norm(q[machine.platform_q + 3 : machine.platform_q + 7])
    turned = 2.0 * math.degrees(math.acos(min(1.0, w)))
    serial = math.degrees(math.asin(np.clip((drops / np.linalg.norm(machine.rod_vectors(), axis=1)).min(), -1, 1)))
    return bool((drops > 0).all() and turned < 30.0), serial, turned


def _walk_status(machine, rho_mm):
    """The status of a triple by a careful walk from home: straight in slider
    space, steps of WALK_STEP_MM halved down to WALK_MIN_STEP_MM where one
    fails. Returns (status, travel left when lost in mm, in the band)."""
    home = machine.home_q
    start, target = machine.rho(home) * 1e3, np.asarray(rho_mm, dtype=float)
    length = float(np.linalg.norm(target - start))
    q, t, h = home, 0.0, WALK_STEP_MM / max(length, 1e-9)
    while t < 1.0:
        h = min(h, 1.0 - t)
        q_new, closed = _own_newton(machine, start + (t + h) * (target - start), q)
        in_mode = closed and _mode_of(machine, q_new)[0]
        if not in_mode:
            if h * length > WALK_MIN_STEP_MM:
                h /= 2.0
                continue
            left = (1.0 - t) * length
            return "unassemblable", left, left <= BOUNDARY_BAND_MM
        q, t, h = q_new, t + h, min(2.0 * h, WALK_STEP_MM / max(length, 1e-9))
    _, serial, turned = _mode_of(machine, q)
    return "ok", 0.0, serial < SERIAL_BAND_DEG or turned > 30.0 - ROTATION_BAND_DEG


def _compare_with_walks(machine, n, seed):
    rng = np.random.default_rng(seed)
    rho = rng.uniform(machine.params.rho_min, machine.params.rho_max, (n, 3))
    checker = Checker(machine)
    state = solve_batch(checker, rho, seeds=sampling.assembly_map(checker))
    differ, band, outside_band = 0, 0, []
    for r, status in zip(rho, state.status):
        walk, _, in_band = _walk_status(machine, r)
        band += in_band
        if walk != status:
            differ += 1
            if not in_band:
                outside_band.append((r.round(1).tolist(), status, walk))
    return state, differ, band, outside_band


@pytest.mark.parametrize("n", [pytest.param(300, id="300"), pytest.param(2000, id="2000", marks=pytest.mark.slow)])
def test_sampling_statuses_equal_independent_walks_from_home(machine, n):
    """The statuses of sampling (map, closed-form seeds, continuation) equal
    those of independent walks from home in small steps; triples in the
    stated band of the working mode's boundary may differ, and fewer than 1%
    do. Every status of a triple in the stroke box is ok or unassemblable on
    the nominal machine: no not_converged."""
    state, differ, band, outside_band = _compare_with_walks(machine, n, seed=2024 + n)
    assert not outside_band, outside_band[:5]
    assert differ < 0.01 * n, (differ, band)
    assert set(state.status) <= {"ok", "unassemblable"}
    assert 0.5 * n < (state.status == "ok").sum() < 0.85 * n  # both sides are sampled


@pytest.mark.parametrize("n", [pytest.param(200, id="200"), pytest.param(2000, id="2000", marks=pytest.mark.slow)])
def test_sampling_statuses_of_a_machine_as_built_equal_independent_walks(n):
    """On a machine as built (joint centres, rod lengths and guideways off by
    tenths of a mm), where no closed form holds, sampling's statuses still
    equal those of independent walks from home, outside the stated band."""
    machine = closure.build(params.load(params.NOMINAL_MODEL.parent / "examples" / "verne_as_built.toml"))
    state, differ, band, outside_band = _compare_with_walks(machine, n, seed=4048 + n)
    assert not outside_band, outside_band[:5]
    assert differ < 0.01 * n, (differ, band)
    assert "not_converged" not in set(state.status)
    assert 0.5 * n < (state.status == "ok").sum() < 0.85 * n


def test_the_closed_form_decides_nothing(machine, monkeypatch):
    """With the closed form made useless (it finds no pose anywhere), the
    multibody model alone, by continuation from home, gives the same
    statuses and poses: the closed form only seeds."""
    from verne_mb.kinematics import analytic

    rng = np.random.default_rng(31)
    rho = rng.uniform(machine.params.rho_min, machine.params.rho_max, (200, 3))
    checker = Checker(machine)
    ref = solve_batch(checker, rho, seeds=sampling.assembly_map(checker))

    def no_pose(r, p, *a, **k):
        X, ok = analytic_fk(r, p, *a, **k)
        return X, np.zeros_like(ok)

    analytic_fk = analytic.fk
    monkeypatch.setattr(analytic, "fk", no_pose)
    blind = solve_batch(checker, rho, seeds=sampling.assembly_map(checker))
    assert np.array_equal(ref.status, blind.status)
    assert np.array_equal(ref.closed, blind.closed) and ref.closed.sum() > 100
    assert np.abs(ref.pose[ref.closed] - blind.pose[ref.closed]).max() <= 1e-6


@pytest.fixture(scope="module")
def grid_runs(nominal, tmp_path_factory):
    """A 40 mm grid sampled in one process, in two, and resumed after chunks were lost."""
    base = tmp_path_factory.mktemp("grid")
    plan = sampling.Plan.make(nominal, step_mm=40.0, chunk_size=3000)
    one = sampling.run(nominal, plan, [0.0], "paper", base / "one", workers=1, meshes=False)
    two = sampling.run(nominal, plan, [0.0], "paper", base / "two", workers=2, meshes=False)
    for c in (1, 4, 6):
        (base / "two" / "chunks" / f"chunk_{c:06d}.npz").unlink()
    (base / "two" / sampling.MAP_FILE).unlink()
    resumed = sampling.run(nominal, plan, [0.0], "paper", base / "two", workers=2, meshes=False)
    return plan, base, one, two, resumed


def test_grid_statuses_do_not_depend_on_workers_or_resume(grid_runs):
    """One worker, two workers, and a resumed run (three chunks and the map
    recomputed) give identical statuses, reasons, poses and summaries."""
    plan, base, one, two, resumed = grid_runs
    assert resumed["reused_chunks"] == plan.n_chunks - 3
    for s in (two, resumed):
        assert s["results"] == one["results"] and s["statuses"] == one["statuses"]
    a, b = sampling.load(base / "one"), sampling.load(base / "two")
    for k in ("status", "reason", "closed", "bits"):
        assert np.array_equal(a[k], b[k]), k
    assert np.array_equal(a["pose"], b["pose"], equal_nan=True)


def test_the_assembled_grid_is_connected_to_home_and_its_outside_costs_no_solve(grid_runs, nominal):
    """The assembled cells form one 6-connected set holding the cell of home;
    deep in the unassemblable region (no assembled cell within two cells) the
    status is unassemblable, never not_converged, and nothing was attempted
    there (reason not_reached); every status is counted in summary.json."""
    from scipy import ndimage

    plan, base, one, _, _ = grid_runs
    data = sampling.load(base / "one")
    n = plan.n_per_axis
    closed = data["closed"].reshape((n,) * 3)
    labels, count = ndimage.label(closed)
    home = np.floor((np.array(nominal.home_rho) - plan.rho_min) / plan.step_mm).astype(int)
    assert count == 1 and labels[tuple(home)] == 1
    near = ndimage.binary_dilation(closed, iterations=2).ravel()
    deep = ~near
    assert deep.sum() > 1000
    reasons = np.array(closure.UNASSEMBLABLE_REASONS)[data["reason"]]
    statuses = np.array(closure.STATUSES)[data["status"]]
    assert set(statuses[deep]) == {"unassemblable"} and set(reasons[deep]) == {"not_reached"}
    assert "not_converged" not in set(statuses)
    counted = one["statuses"]
    assert sum(v for k, v in counted.items() if k in closure.STATUSES) == plan.samples
    assert sum(counted["unassemblable_by_reason"].values()) == counted["unassemblable"]
    assert counted["unassemblable_by_reason"]["rods_up"] > 0  # the boundary is met by continuation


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
        "12000",
        "--seed",
        "5",
        "--chunk-size",
        "500",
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


def _run_files(out) -> dict:
    """Every file of a run folder (lock aside): per relative path its arrays (.npz), object (.json) or bytes."""
    found = {}
    for f in sorted(out.rglob("*")):
        rel = str(f.relative_to(out))
        if not f.is_file() or f.name == ".lock":
            continue
        if f.suffix == ".npz":
            with np.load(f) as z:
                found[rel] = {k: z[k] for k in z.files if k != "compute_s"}
        elif f.suffix == ".json":
            found[rel] = json.loads(f.read_text())
        else:
            found[rel] = f.read_bytes()
    return found


_TIMES = ("sampling_s", "samples_per_s", "elapsed_s", "compute_s")


def _assert_same_run(a, b, bookkeeping=()) -> None:
    """Two run folders hold the same files, arrays bit for bit (NaN included), summaries times aside
    (and the keys of ``bookkeeping``: what a resumed run did)."""
    fa, fb = _run_files(a), _run_files(b)
    assert sorted(fa) == sorted(fb)
    for rel, x in fa.items():
        y = fb[rel]
        if rel.endswith(".npz"):
            assert sorted(x) == sorted(y), rel
            for k, u in x.items():
                v = y[k]
                assert u.dtype == v.dtype and np.array_equal(u, v, equal_nan=u.dtype.kind == "f"), (rel, k)
                assert u.tobytes() == v.tobytes(), (rel, k)  # bit for bit, NaN payloads and -0.0 included
        elif rel == "summary.json":
            skip = (*_TIMES, *bookkeeping)
            assert {k: v for k, v in x.items() if k not in skip} == {k: v for k, v in y.items() if k not in skip}
        else:
            assert x == y, rel


def test_both_models_in_one_pass_write_what_each_run_alone_writes(nominal, tmp_path):
    """The multibody solve of a slider triple does not depend on the interference model: sampling both models
    in one pass (each chunk solved once, judged per model) leaves each model's folder as its own run does
    (chunks array for array, the tangents only where that model is feasible, summary, feasible files,
    surfaces, map); with chunks lost in one folder only, a rerun computes those and no other."""
    plan = sampling.Plan.make(nominal, step_mm=110.0, chunk_size=300)
    tools = [0.0, 200.0]
    models = ("paper", "coal")
    kw = {"voxel_mm": 20.0}  # coarse voxels: small surfaces, a fast test
    for m in models:
        sampling.run(nominal, plan, tools, m, tmp_path / "one" / m, workers=2, **kw)
    dirs = {m: tmp_path / "both" / m for m in models}
    both = sampling.run_models(nominal, plan, tools, dirs, workers=2, **kw)
    assert list(both) == list(models)
    for m in models:
        _assert_same_run(tmp_path / "one" / m, dirs[m])
    # the models disagree on some sample, so each folder's tangents are masked by its own verdict
    paper, coal = sampling.load(dirs["paper"]), sampling.load(dirs["coal"])
    names = {m: both[m]["constraints"] for m in models}
    fp, fc = (volumes.feasible_mask(d, 0, names[m], ()) for d, m in ((paper, "paper"), (coal, "coal")))
    assert (fp & ~fc).any() and np.isnan(coal["tangent"][fp & ~fc]).all()
    assert np.isfinite(paper["tangent"][fp]).all()
    # resumed per folder: chunk 1 lost in paper, chunk 2 in coal, chunk 3 in both
    lost = {"paper": (1, 3), "coal": (2, 3)}
    for m, chunks in lost.items():
        for c in chunks:
            (dirs[m] / "chunks" / f"chunk_{c:06d}.npz").unlink()
    again = sampling.run_models(nominal, plan, tools, dirs, workers=1, **kw)
    for m in models:
        assert again[m]["reused_chunks"] == plan.n_chunks - 2
        assert again[m]["computed_samples"] == sum(len(plan.chunk_indices(c)) for c in lost[m])
        _assert_same_run(tmp_path / "one" / m, dirs[m], ("reused_chunks", "computed_samples", "workers"))


def test_one_pass_refuses_two_models_in_one_folder_before_writing(nominal, tmp_path):
    """Two interference models cannot share a folder, nor can a constraint unknown to one of them be ignored:
    refused naming the argument, and no folder is claimed."""
    from verne_mb.exceptions import InputError

    plan = sampling.Plan.make(nominal, step_mm=80.0)
    with pytest.raises(InputError) as err:
        sampling.run_models(nominal, plan, [0.0], {"paper": tmp_path / "x", "coal": tmp_path / "x"})
    assert err.value.parameter == "out_dirs"
    only_coal = next(n for n in sampling.constraint_names("coal") if n not in sampling.constraint_names("paper"))
    dirs = {"coal": tmp_path / "c", "paper": tmp_path / "p"}
    with pytest.raises(InputError) as err:
        sampling.run_models(nominal, plan, [0.0], dirs, ignore=(only_coal,))
    assert err.value.parameter == "ignore"
    assert not (tmp_path / "c").exists() and not (tmp_path / "p").exists()

"""Forward sampling of the slider strokes: runs, plans, chunks and their files.

The stroke box ``[rho_min, rho_max]^3`` (mm) is sampled on a regular grid of
cell centres (``step_mm``) or by seeded uniform random samples. Every
sample is solved on the multibody model (closed-form predictor, then the
closure residual judged and, where needed, solved by Newton) and judged
by the full verdict, once per tool length. The volumes of the reachable
sets of P and of the tool tip U are estimated from the judged samples in
:mod:`verne_mb.workspace.volumes`.

Work is split into chunks written atomically to ``<out>/chunks`` as they
finish; rerunning with the same arguments reuses the chunks that are
complete and recomputes any that are missing or damaged. Results are the
same for any number of worker processes and, for both kinds of plan, any
chunk size: a sample depends only on its index in the plan. One run at a
time writes an output directory (a lock held for the whole run).
:func:`run_models` samples several interference models in one pass, each
chunk solved once and judged per model, each model into its own directory.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import json
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from verne_mb import files
from verne_mb.exceptions import InputError
from verne_mb.kinematics import closure
from verne_mb.kinematics.status import Reason, Status
from verne_mb.model import params as model_params
from verne_mb.model.params import Params
from verne_mb.verdict.checker import Checker, constraint_names, judge_batch, solve_batch
from verne_mb.workers import pool as worker_pool
from verne_mb.workspace import boundary, pose_error, volumes
from verne_mb.workspace.plan import MAX_PER_AXIS, MAX_SAMPLES, RANDOM_BLOCK, Plan  # noqa: F401 (re-exported)

_MM = 1e-3
FORMAT = 4  # bump when chunk contents change: older runs are then refused, not mixed
#: The run's assembly map (:class:`verne_mb.kinematics.closure.AssemblyMap`), in the output directory.
MAP_FILE = "assembly_map.npz"

#: Most worker processes (each holds its own multibody model).
MAX_WORKERS = 256
#: Arrays of a chunk file (see :func:`load`).
CHUNK_KEYS = (
    "rho_mm",
    "status",
    "reason",
    "closed",
    "pose",
    "joints_deg",
    "margins_deg",
    "serial_margin_deg",
    "residual_m",
    "bits",
    "tangent",
    "index",
    "compute_s",
)


def assembly_map(checker: Checker, plan: Plan | None = None) -> closure.AssemblyMap:
    """The assembly map of a run: the plan's own grid when it is no finer than the map's step, else the map's grid.

    A grid plan of cells of :data:`closure.MAP_STEP_MM` or more is decided
    node by node as the map itself (a flood fill over the sampling grid);
    finer grids and random plans are seeded from a map of cubes of about
    :data:`closure.MAP_STEP_MM`.
    """
    n = None
    if plan is not None and plan.mode == "grid" and plan.step_mm >= closure.MAP_STEP_MM - 1e-9:
        n = plan.n_per_axis
    return closure.AssemblyMap.build(checker.machine, n)


def evaluate_chunk(
    checker: Checker,
    rho: np.ndarray,
    tools: tuple[float, ...],
    collisions: str,
    ignore: tuple[str, ...] = (),
    seeds: closure.AssemblyMap | None = None,
) -> dict[str, np.ndarray]:
    """Solve and judge one chunk of slider triples for every tool length.

    Args:
        checker: the model's checker.
        rho: (n, 3) slider triples, mm.
        tools: tool lengths l_u, mm.
        collisions: ``"coal"`` or ``"paper"``.
        ignore: constraints left out of feasibility (the tangents are
            computed where a sample is feasible without them).
        seeds: the run's assembly map (default: built here, see :func:`assembly_map`).

    Returns:
        The arrays stored in a chunk file (see :func:`load`).
    """
    return evaluate_judged(checker, rho, tools, ((collisions, ignore),), seeds)[0]


def evaluate_judged(
    checker: Checker,
    rho: np.ndarray,
    tools: tuple[float, ...],
    judged: Sequence[tuple[str, tuple[str, ...]]],
    seeds: closure.AssemblyMap | None = None,
) -> list[dict[str, np.ndarray]]:
    """Solve one chunk of slider triples once and judge it by several verdicts, for every tool length.

    The multibody solve does not depend on the interference model: each
    verdict's arrays are those :func:`evaluate_chunk` gives for it alone. The
    tangents are computed once, at the samples feasible for some verdict.

    Args:
        checker: the model's checker.
        rho: (n, 3) slider triples, mm.
        tools: tool lengths l_u, mm.
        judged: per verdict, ``(collisions, ignore)``: the interference model (``"coal"`` or
            ``"paper"``) and the constraints left out of feasibility.
        seeds: the run's assembly map (default: built here, see :func:`assembly_map`).

    Returns:
        Per verdict, in order, the arrays stored in a chunk file (see :func:`load`).
    """
    if seeds is None:
        seeds = assembly_map(checker)
    state = solve_batch(checker, rho, seeds=seeds)
    verdicts = [_judge(checker, state, tools, collisions, ignore) for collisions, ignore in judged]
    tangent = np.full((len(rho), 6, 3), np.nan)
    m = checker.machine
    for n in np.flatnonzero(np.logical_or.reduce([feasible for _, feasible in verdicts])):
        tangent[n] = closure.platform_tangent(m, state.q[n])
    solved = {
        "rho_mm": rho,
        "status": np.array([Status(s).code for s in state.status], dtype=np.uint8),
        "reason": state.reason.astype(np.uint8),
        "closed": state.closed,
        "pose": state.pose,
        "joints_deg": state.joints.astype(np.float32),
        "margins_deg": state.margins.astype(np.float32),
        "serial_margin_deg": state.serial_margin.astype(np.float32),
        "residual_m": state.residual,
    }
    return [
        {**solved, "bits": bits, "tangent": np.where(feasible[:, None, None], tangent, np.nan)}
        for bits, feasible in verdicts
    ]


def _judge(checker: Checker, state, tools, collisions: str, ignore) -> tuple[np.ndarray, np.ndarray]:
    """The violation bits of a solved batch and its samples feasible for some tool length.

    Returns:
        ``(bits, feasible_any)``: (tools, n), bit k set where constraint k of ``collisions``
        fails; (n,), closed and no constraint outside ``ignore`` failing for some tool length.
    """
    names = constraint_names(collisions)
    keep = np.array([n not in ignore for n in names])
    bits = np.zeros((len(tools), len(state.closed)), dtype=np.uint16)
    feasible_any = np.zeros(len(state.closed), dtype=bool)
    weights = (1 << np.arange(len(names))).astype(np.uint16)
    for t, tool in enumerate(tools):
        v = judge_batch(checker, state, tool, collisions)
        bits[t] = (v.violated * weights).sum(axis=1).astype(np.uint16)
        feasible_any |= state.closed & ~v.violated[:, keep].any(axis=1)
    return bits, feasible_any


# -- running -----------------------------------------------------------------


@dataclass(frozen=True)
class RunSpec:
    """What a run samples and how it judges each sample (checked by :meth:`make`).

    Attributes:
        plan: which samples.
        tools: tool lengths l_u, mm (each judged).
        collisions: ``"coal"`` or ``"paper"``.
        ignore: constraints left out of feasibility (still counted), sorted, each once.
    """

    plan: Plan
    tools: tuple[float, ...]
    collisions: str
    ignore: tuple[str, ...]

    @classmethod
    def make(cls, plan: Plan, tools, collisions: str, ignore=()) -> RunSpec:
        """Check the tool lengths and constraint names.

        Raises:
            InputError: a negative or NaN tool length (``tools``), an unknown
                constraint (``ignore``) or interference model (``collisions``).
        """
        names = constraint_names(collisions)
        tools = tuple(float(t) for t in tools)
        for t in tools:
            if not t >= 0:
                raise InputError(f"a tool length cannot be negative, got {t:g} mm", parameter="tools", value=t)
        for name in ignore:
            if name not in names:
                raise InputError(
                    f"unknown constraint {name!r} (known: {', '.join(names)})", parameter="ignore", value=name
                )
        return cls(plan, tools, collisions, tuple(sorted(set(ignore))))


@dataclass(frozen=True)
class ChunkJob:
    """One chunk to compute: everything a worker process needs, picklable.

    Attributes:
        source: the model file's path (for messages), or None.
        raw: the model file's contents, as a dict.
        chunk: the chunk number in ``spec.plan``.
        spec: what the run samples and how it judges.
        chunk_dir: the directory of the chunk files.
        map_path: the run's assembly map file.
    """

    source: str | None
    raw: dict
    chunk: int
    spec: RunSpec
    chunk_dir: str
    map_path: str

    @property
    def samples(self) -> int:
        """Number of samples in this chunk."""
        plan = self.spec.plan
        return min(plan.chunk_size, plan.samples - self.chunk * plan.chunk_size)


_CHECKERS: dict = {}
_MAPS: dict = {}


def _checker_for(source: str | None, raw: dict) -> Checker:
    """The Checker of a model, built once per worker process and model."""
    key = hashlib.sha256(json.dumps(raw, sort_keys=True).encode()).hexdigest()
    if key not in _CHECKERS:
        if len(_CHECKERS) > 8:
            _CHECKERS.clear()
        _CHECKERS[key] = Checker(closure.build(model_params.from_dict(raw, source=source)))
    return _CHECKERS[key]


def compute_chunk(job: ChunkJob) -> tuple[int, float]:
    """Evaluate one chunk and write its file atomically.

    The same function runs in multiprocessing and dask workers.

    Returns:
        (chunk number, compute time in s).
    """
    return compute_together((job,))


def compute_together(jobs: tuple[ChunkJob, ...]) -> tuple[int, float]:
    """Evaluate one chunk for several runs that differ only in their verdict; write each run's file atomically.

    The runs share the model, plan, tool lengths and assembly map (that of
    ``jobs[0]``): the chunk is solved once and judged per run
    (:func:`evaluate_judged`). Each file's ``compute_s`` is the time of the
    whole evaluation.

    Returns:
        (chunk number, compute time in s).

    Raises:
        ValueError: the jobs are not one chunk of one model, plan and tool lengths.
    """
    t0 = time.perf_counter()
    first = jobs[0]
    spec = first.spec
    if any(
        (j.raw, j.chunk, j.spec.plan, j.spec.tools) != (first.raw, first.chunk, spec.plan, spec.tools) for j in jobs
    ):
        raise ValueError("jobs computed together must be one chunk of one model, plan and tool lengths")
    idx, rho = spec.plan.chunk(first.chunk)
    stat = os.stat(first.map_path)
    key = (first.map_path, stat.st_mtime_ns, stat.st_size)
    if key not in _MAPS:
        if len(_MAPS) > 8:
            _MAPS.clear()
        _MAPS[key] = closure.AssemblyMap.from_arrays(_read_chunk(Path(first.map_path)))
    checker = _checker_for(first.source, first.raw)
    judged = [(j.spec.collisions, j.spec.ignore) for j in jobs]
    results = evaluate_judged(checker, rho, spec.tools, judged, _MAPS[key])
    compute_s = np.array(time.perf_counter() - t0)
    for job, arrays in zip(jobs, results, strict=True):
        arrays["index"] = idx
        arrays["compute_s"] = compute_s
        files.write_npz(Path(job.chunk_dir) / _chunk_name(job.chunk), arrays)
    return first.chunk, float(compute_s)


def _chunk_name(c: int) -> str:
    return f"chunk_{c:06d}.npz"


def _read_chunk(path: Path) -> dict[str, np.ndarray]:
    """Every array of a chunk file (reading each in full checks its CRC)."""
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def _chunk_ok(path: Path, plan: Plan, c: int, n_tools: int) -> bool:
    """Whether ``path`` is a complete chunk ``c`` of ``plan`` for ``n_tools`` tools."""
    if not path.is_file():
        return False
    try:
        arrays = _read_chunk(path)
    except Exception:  # noqa: BLE001 - any unreadable file (truncated, bad zip, bad CRC) is recomputed
        return False
    if set(arrays) != set(CHUNK_KEYS):
        return False
    idx = plan.chunk_indices(c)
    n = len(idx)
    return (
        np.array_equal(arrays["index"], idx)
        and arrays["bits"].shape == (n_tools, n)
        and all(len(arrays[k]) == n for k in CHUNK_KEYS if k not in ("bits", "compute_s"))
    )


def _map_ok(path: Path) -> bool:
    """Whether ``path`` is a complete assembly map file."""
    if not path.is_file():
        return False
    try:
        closure.AssemblyMap.from_arrays(_read_chunk(path))
    except Exception:  # noqa: BLE001 - any unreadable file is recomputed
        return False
    return True


def run_signature(p: Params, spec: RunSpec) -> dict:
    """What identifies a run: reusing chunks is allowed only when it matches."""
    model = hashlib.sha256(json.dumps(p.raw, sort_keys=True).encode()).hexdigest()
    plan = spec.plan
    signature = {
        "format": FORMAT,
        "model_sha256": model,
        "plan": plan.describe(),
        "tools_mm": [float(t) for t in spec.tools],
        "collisions": spec.collisions,
        "ignore": sorted(spec.ignore),
    }
    if plan.mode == "random":  # random streams per block (older random runs drew one per chunk)
        signature["random_block"] = RANDOM_BLOCK
    return signature


@dataclass(frozen=True)
class PreparedRun:
    """A run directory checked and ready: the chunks still to compute.

    Attributes:
        p: the model.
        spec: what the run samples and how it judges.
        out: the output directory.
        jobs: one :func:`compute_chunk` job per chunk still missing (or damaged).
        reused: chunks found complete on disk.
    """

    p: Params
    spec: RunSpec
    out: Path
    jobs: list[ChunkJob]
    reused: int

    @property
    def computed_samples(self) -> int:
        """Samples of the chunks computed by this run."""
        return sum(job.samples for job in self.jobs)


def prepare(
    p: Params,
    plan: Plan,
    tools,
    collisions: str,
    out_dir,
    ignore=(),
    map_arrays: Callable[[], dict[str, np.ndarray]] | None = None,
) -> PreparedRun:
    """Check the arguments and ``out_dir``, and list the chunks to compute.

    A new directory is claimed (``run.json`` written); an existing one must
    hold the same run. Chunk files that are missing, truncated or damaged
    are listed for computing, and the assembly map is written if it is
    missing or damaged while chunks remain: ``map_arrays()`` gives its
    arrays (default: :func:`assembly_map` of the model and plan, built here).
    Temporary files of writers no longer running are removed (never those
    of a live run). The caller should hold the directory's lock (:func:`run`
    does).

    Raises:
        InputError: a bad tool length (``tools``), constraint name
            (``ignore``) or output directory (``out_dir``).
    """
    spec = RunSpec.make(plan, tools, collisions, ignore)
    out = files.prepare_directory(out_dir, "out_dir")
    chunk_dir = files.prepare_directory(out / "chunks", "out_dir")
    signature = run_signature(p, spec)
    sig_path = out / "run.json"
    if sig_path.exists():
        try:
            old = json.loads(sig_path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            old = None
        if old != signature:
            raise InputError(
                f"{out} holds a run with other arguments or another model; use another directory (or delete it)",
                parameter="out_dir",
                value=str(out_dir),
            )
    else:
        files.write_json(sig_path, signature)
    for directory in (out, chunk_dir, out / "meshes"):
        files.remove_stale_temporaries(directory)
    todo = [c for c in range(plan.n_chunks) if not _chunk_ok(chunk_dir / _chunk_name(c), plan, c, len(spec.tools))]
    map_path = out / MAP_FILE
    if todo and not _map_ok(map_path):
        # deterministic: a map recomputed after a crash is the one the finished chunks used
        arrays = map_arrays() if map_arrays else assembly_map(_checker_for(p.source, p.raw), plan).arrays()
        files.write_npz(map_path, arrays)
    jobs = [ChunkJob(p.source, p.raw, c, spec, str(chunk_dir), str(map_path)) for c in todo]
    return PreparedRun(p, spec, out, jobs, plan.n_chunks - len(todo))


def finish(
    run: PreparedRun,
    elapsed: float,
    workers: int,
    voxel_mm: float = 8.0,
    meshes: bool = True,
    stage: Callable[[str], None] | None = None,
    located: tuple | None = None,
) -> dict:
    """Summarize a run whose chunks are all on disk.

    Writes ``summary.json``, the feasible files and (``meshes``) the STL
    surfaces (mm); returns the summary. Its ``elapsed_s`` is the whole wall
    time, ``elapsed`` plus this summary (the boundary correction, the voxel
    volumes, the surfaces and pose errors); ``sampling_s`` is ``elapsed``
    alone, and ``samples_per_s`` the sampling's throughput over it.

    Args:
        run: the prepared run.
        elapsed: wall time of the sampling (the assembly map and the chunks), s.
        workers: worker processes used (recorded; the boundary correction's).
        voxel_mm: voxel size of the second volume estimate, mm.
        meshes: also write the surfaces.
        stage: called with the name of each summary stage as it starts (for a terminal's progress).
        located: ``(data, crossings, seconds)`` when the run's data are loaded and its boundary
            crossings (:func:`boundary_crossings`) located already, in that many seconds of
            this summary (:func:`run_models`); default: both done here.
    """
    t_summary = time.perf_counter()
    stage = stage or (lambda name: None)
    p, spec, out = run.p, run.spec, run.out
    if located is None:
        stage("the boundary correction")
        data = load(out)
        crossings = boundary_crossings(run, data, workers)
        spent = 0.0
    else:
        data, crossings, spent = located
    grids: dict = {}
    stage("the volumes")
    summary = summarize(p, spec.plan, data, spec.tools, spec.collisions, spec.ignore, voxel_mm, grids, crossings)
    if meshes:
        stage("the surfaces")
        _write_surfaces(grids, summary["results"], out)
    computed = run.computed_samples
    summary.update(
        {
            "sampling_s": elapsed,
            "samples_per_s": computed / elapsed if computed and elapsed > 0 else None,
            "computed_samples": computed,
            "reused_chunks": run.reused,
            "workers": workers,
            "compute_s": float(data["compute_s"].sum()),
        }
    )
    errors = None
    if p.deviated:
        stage("the pose errors")
        errors = pose_errors_of_run(p, data, spec.tools, spec.collisions, spec.ignore)
        summary["pose_error"] = _pose_error_entry(run, data, errors)
    stage("the feasible files")
    write_feasible(out, p, data, spec.tools, spec.collisions, spec.ignore, spec.plan, errors)
    summary["elapsed_s"] = elapsed + spent + (time.perf_counter() - t_summary)
    files.write_json(out / "summary.json", summary)
    return summary


#: What a forked worker of :func:`_finish_all` reads: per model the arguments of its :func:`finish`.
_FINISHING: dict = {}


def _finish_one(model: str) -> tuple[str, dict]:
    return model, finish(**_FINISHING[model])


def _finish_all(prepared: dict, elapsed: float, workers: int, voxel_mm: float, meshes: bool, stage_of) -> dict:
    """:func:`finish` of every run of :func:`run_models`, per model in the order of ``prepared``.

    The boundary crossings of each run are located first, one run after the
    other, each over ``workers`` processes; then the rest of each summary
    (volumes, surfaces, feasible files: one process each) runs for the
    models side by side in forked workers, when there are several models and
    workers and no stage callback (``stage_of(m)`` None: with one, every
    summary runs here, so that the callback sees each stage in order).
    Every file and summary is what :func:`finish` alone gives; the loaded
    data of every model are held at once. Workers stopped midway (Ctrl-C,
    an error) leave no temporary file. One call at a time per process: the
    workers read a module-level table (:data:`_FINISHING`).
    """
    if len(prepared) == 1 or workers == 1 or any(stage_of(m) is not None for m in prepared):
        return {m: finish(run, elapsed, workers, voxel_mm, meshes, stage_of(m)) for m, run in prepared.items()}
    _FINISHING.clear()
    for m, run in prepared.items():
        t0 = time.perf_counter()
        data = load(run.out)
        located = (data, boundary_crossings(run, data, workers), time.perf_counter() - t0)
        _FINISHING[m] = {
            "run": run,
            "elapsed": elapsed,
            "workers": workers,
            "voxel_mm": voxel_mm,
            "meshes": meshes,
            "located": located,
        }
    try:
        with worker_pool(min(workers, len(prepared))) as pool:
            done = dict(pool.imap_unordered(_finish_one, list(prepared)))
    finally:
        _FINISHING.clear()
        for run in prepared.values():  # of workers stopped mid-write
            for directory in (run.out, run.out / "meshes"):
                files.remove_stale_temporaries(directory)
    return {m: done[m] for m in prepared}


def _write_surfaces(grids: dict, results: list[dict], out: Path) -> None:
    """Write the STL surface (mm) of each occupancy grid and record it (volume in m^3) in its result.

    Args:
        grids: per (tool length l_u in mm, point) its occupancy.
        results: the summary's results; each gets its ``mesh``.
        out: the run's folder (the surfaces go to ``meshes/``).
    """
    # lazy: meshes loads trimesh and scikit-image (about 1 s), needed only by runs writing surfaces
    from verne_mb.workspace import meshes as mesh_io

    for (tool, point), occ in grids.items():
        mesh = mesh_io.surface(occ)
        path = mesh_io.write_stl(mesh, out / "meshes" / f"{point}_tool{tool:g}mm.stl")
        res = next(r for r in results if r["tool_mm"] == tool and r["point"] == point)
        res["mesh"] = {
            "stl": str(path.relative_to(out)),
            "volume_m3": float(abs(mesh.volume)) * 1e-9,
            "watertight": bool(mesh.is_watertight),
        }


def _pose_error_entry(run: PreparedRun, data, errors) -> dict:
    """The summary's ``pose_error``: the pose errors over the feasible samples of the shortest tool (mm, deg)."""
    spec = run.spec
    t_min = int(np.argmin(spec.tools))
    feas = volumes.feasible_mask(data, t_min, constraint_names(spec.collisions), spec.ignore)
    return {"tool_mm": float(spec.tools[t_min]), **pose_error.summary(errors, feas)}


def boundary_crossings(run: PreparedRun, data, workers: int) -> list[boundary.Crossings] | None:
    """For a grid plan, where the feasibility boundary crosses the grid's edges, per tool length.

    Located on the run's own model and assembly map (:func:`boundary.locate`,
    ``workers`` processes); None for a random plan, whose volumes keep the
    uncorrected estimate.
    """
    spec = run.spec
    plan = spec.plan
    if plan.mode != "grid":
        return None
    checker = _checker_for(run.p.source, run.p.raw)
    path = run.out / MAP_FILE
    seeds = closure.AssemblyMap.from_arrays(_read_chunk(path)) if _map_ok(path) else assembly_map(checker, plan)
    names = constraint_names(spec.collisions)
    n = plan.n_per_axis
    F = np.stack([volumes.feasible_mask(data, t, names, spec.ignore).reshape(n, n, n) for t in range(len(spec.tools))])
    return boundary.locate(
        checker, seeds, plan.rho_min, plan.step_mm, F, spec.tools, spec.collisions, spec.ignore, workers=max(1, workers)
    )


def pose_errors_of_run(p: Params, data, tools, collisions, ignore) -> pose_error.PoseErrors:
    """Pose errors against the ideal machine of every sample feasible for some tool length.

    The ideal machine is solved at those samples' strokes only (NaN rows elsewhere).
    """
    names = constraint_names(collisions)
    any_feasible = np.zeros(len(data["rho_mm"]), dtype=bool)
    for t in range(len(tools)):
        any_feasible |= volumes.feasible_mask(data, t, names, ignore)
    N = len(any_feasible)
    idx = np.flatnonzero(any_feasible)
    sub = pose_error.IdealReference(p).errors(data["rho_mm"][idx], data["pose"][idx])
    full = pose_error.PoseErrors(
        np.full((N, 3), np.nan),
        np.full((N, 3), np.nan),
        np.full(N, np.nan),
        np.full(N, np.nan),
        np.full(N, np.nan),
        np.zeros(N, dtype=bool),
    )
    for name in ("position_mm", "homed_mm", "alpha_error_deg", "rot_y_deg", "rot_z_deg", "ideal_assembled"):
        getattr(full, name)[idx] = getattr(sub, name)
    return full


def check_workers(workers: int | None) -> int:
    """The number of worker processes to use (default: the cores).

    Raises:
        InputError: fewer than 1 or more than :data:`MAX_WORKERS` (names ``workers``).
    """
    if workers is None:
        return max(1, os.cpu_count() or 1)
    if not 1 <= workers <= MAX_WORKERS:
        raise InputError(f"expected a count from 1 to {MAX_WORKERS}, got {workers}", parameter="workers", value=workers)
    return int(workers)


def _compute_in_pool(
    groups: list[tuple[ChunkJob, ...]], workers: int, chunk_dirs: list[Path], on_done: Callable[[int], None]
) -> None:
    """Compute the groups of jobs (:func:`compute_together`) in a pool; ``on_done(chunk)`` as each ends."""
    try:
        with worker_pool(min(workers, len(groups))) as pool:
            for chunk, _ in pool.imap_unordered(compute_together, groups):
                on_done(chunk)
    finally:
        for chunk_dir in chunk_dirs:
            files.remove_stale_temporaries(chunk_dir)  # of workers stopped mid-write


def run(
    p: Params,
    plan: Plan,
    tools,
    collisions: str,
    out_dir: str | Path,
    *,
    workers: int | None = None,
    ignore=(),
    voxel_mm: float = 8.0,
    meshes: bool = True,
    progress: Callable[[int, int], None] | None = None,
    stage: Callable[[str], None] | None = None,
) -> dict:
    """Sample, judge, write ``out_dir``; returns the summary (also ``summary.json``).

    The output directory is locked for the whole run: a second run on it
    is refused while this one lives. On Ctrl-C the workers are stopped and
    KeyboardInterrupt propagates; the finished chunks are kept for a rerun.

    Args:
        p: the model.
        plan: which samples.
        tools: tool lengths l_u, mm.
        collisions: ``"coal"`` or ``"paper"``.
        out_dir: output directory (chunks, summary.json, feasible files).
        workers: worker processes (default: the number of cores).
        ignore: constraint names left out of feasibility (still counted).
        voxel_mm: voxel size of the independent volume estimate, mm.
        meshes: also write the workspace surfaces (marching cubes over the
            voxels) as ``meshes/<P|U>_tool<L>mm.stl``, in mm.
        progress: called with (finished chunks, total chunks) as chunks finish.
        stage: called with the name of each stage after the chunks (:func:`finish`) as it starts.

    Raises:
        InputError: a bad argument or output directory, or a directory in
            use by another live run; the message names the option.
    """
    options = dict(workers=workers, ignore=ignore, voxel_mm=voxel_mm, meshes=meshes, progress=progress, stage=stage)
    return run_models(p, plan, tools, {collisions: out_dir}, **options)[collisions]


def run_models(
    p: Params,
    plan: Plan,
    tools,
    out_dirs: Mapping[str, str | Path],
    *,
    workers: int | None = None,
    ignore=(),
    voxel_mm: float = 8.0,
    meshes: bool = True,
    progress: Callable[[int, int], None] | None = None,
    stage: Callable[[str], None] | None = None,
) -> dict[str, dict]:
    """:func:`run` for several interference models in one pass: each chunk solved once, judged per model.

    Each output directory ends as :func:`run` with its model alone writes
    it (chunks, ``run.json``, ``summary.json``, feasible files, surfaces,
    assembly map; only the times differ), is locked for the whole run and
    resumed on its own: a chunk complete in a directory is not computed for
    its model again; a chunk missing in some directories is solved and
    judged for those only. The assembly map is built once for the
    directories that need it; each chunk is solved with the map of its
    directory (chunks of directories whose maps on disk differ are solved
    apart). Ctrl-C and the workers as in :func:`run`; each model's summary
    has the whole sampling's time as its ``sampling_s`` (and its ``samples_per_s`` counts its own
    samples over that time), and its ``elapsed_s`` adds its own finishing only. The folders are
    prepared in turn: when a later one is refused (it holds another run), the earlier ones already
    hold this run's ``run.json`` and map, which a rerun resumes.

    Args:
        p: the model.
        plan: which samples.
        tools: tool lengths l_u, mm.
        out_dirs: per interference model (``"coal"``, ``"paper"``) its output
            directory, each a different one.
        workers: worker processes (default: the number of cores).
        ignore: constraint names left out of feasibility (still counted), for every model.
        voxel_mm: voxel size of the independent volume estimate, mm.
        meshes: also write the workspace surfaces (see :func:`run`).
        progress: called with (chunks finished in every directory, total chunks) as chunks finish.
        stage: called with the name of each stage after the chunks as it starts; with several
            models the name ends with its model in parentheses. Without it, the summaries of
            several models run side by side (:func:`_finish_all`).

    Returns:
        Per interference model, in the order of ``out_dirs``, its summary.

    Raises:
        InputError: no model, two models writing one directory (``out_dirs``), or an error of :func:`run`.
    """
    workers = check_workers(workers)
    volumes.check_voxel(voxel_mm)
    _check_distinct(out_dirs)
    for m in out_dirs:  # every argument checked before any directory is claimed
        RunSpec.make(plan, tools, m, ignore)
    with contextlib.ExitStack() as locks:
        outs = {m: locks.enter_context(files.locked_directory(d, "out_dir")) for m, d in out_dirs.items()}
        t0 = time.perf_counter()  # the assembly map (built in prepare) counts in the run's time
        built = functools.cache(lambda: assembly_map(_checker_for(p.source, p.raw), plan).arrays())
        prepared = {m: prepare(p, plan, tools, m, out, ignore, map_arrays=built) for m, out in outs.items()}
        groups = _groups(list(prepared.values()))
        left = {}  # per chunk still missing somewhere: its groups not yet computed
        for group in groups:
            left[group[0].chunk] = left.get(group[0].chunk, 0) + 1
        done = plan.n_chunks - len(left)

        def one_done(chunk: int) -> None:
            nonlocal done
            left[chunk] -= 1
            if left[chunk] == 0:
                done += 1
                if progress:
                    progress(done, plan.n_chunks)

        if progress:
            progress(done, plan.n_chunks)
        if workers == 1 or len(groups) <= 1:
            for group in groups:
                one_done(compute_together(group)[0])
        else:
            _compute_in_pool(groups, workers, [out / "chunks" for out in outs.values()], one_done)
        elapsed = time.perf_counter() - t0

        def stage_of(m: str) -> Callable[[str], None] | None:
            if stage is None or len(outs) == 1:
                return stage
            return lambda name: stage(f"{name} ({m})")

        return _finish_all(prepared, elapsed, workers, voxel_mm, meshes, stage_of)


def _check_distinct(out_dirs: Mapping[str, str | Path]) -> None:
    """Raise InputError (``out_dirs``) unless there is a model and no two models share a directory."""
    if not out_dirs:
        raise InputError("expected at least one interference model and its directory", parameter="out_dirs")
    seen: dict[Path, str] = {}
    for m, d in out_dirs.items():
        key = Path(d).resolve()
        if key in seen:
            raise InputError(
                f"the models {seen[key]!r} and {m!r} cannot both write {d}", parameter="out_dirs", value=str(d)
            )
        seen[key] = m


def _groups(runs: list[PreparedRun]) -> list[tuple[ChunkJob, ...]]:
    """The jobs of the runs grouped by chunk, in chunk order, each group computed together (:func:`compute_together`).

    A run whose assembly map differs from that of a group's first job is computed apart.
    """
    by_chunk: dict[int, list[ChunkJob]] = {}
    for prepared in runs:
        for job in prepared.jobs:
            by_chunk.setdefault(job.chunk, []).append(job)
    maps: dict[str, dict] = {}

    def same_map(a: ChunkJob, b: ChunkJob) -> bool:
        if a.map_path == b.map_path:
            return True
        for path in (a.map_path, b.map_path):
            if path not in maps:
                maps[path] = _read_chunk(Path(path))
        x, y = maps[a.map_path], maps[b.map_path]
        return set(x) == set(y) and all(
            (x[k].dtype, x[k].shape, x[k].tobytes()) == (y[k].dtype, y[k].shape, y[k].tobytes()) for k in x
        )  # bit for bit (NaN included)

    groups = []
    for chunk in sorted(by_chunk):
        parts: list[list[ChunkJob]] = []
        for job in by_chunk[chunk]:
            part = next((g for g in parts if same_map(g[0], job)), None)
            if part is None:
                parts.append([job])
            else:
                part.append(job)
        groups += [tuple(g) for g in parts]
    return groups


def load(out_dir: str | Path) -> dict[str, np.ndarray]:
    """All chunks of a run directory, concatenated in sample order.

    Keys: ``index``, ``rho_mm`` (N, 3), ``status`` (codes of :class:`verne_mb.kinematics.status.Status`),
    ``closed``, ``pose`` (N, 6: mm, deg), ``joints_deg`` (N, 12, 2),
    ``margins_deg`` (N, 12), ``serial_margin_deg``, ``residual_m``,
    ``bits`` (tools, N: bit k set when constraint k of the run's model fails),
    ``tangent`` (N, 6, 3: platform v, omega per rho, NaN if infeasible),
    ``compute_s`` (per chunk).

    Raises:
        InputError: no chunk files, or a damaged one (rerunning the sample
            command on the directory recomputes it).
    """
    chunk_files = sorted((Path(out_dir) / "chunks").glob("chunk_*.npz"))
    parts: dict[str, list] = {}
    for f in chunk_files:
        try:
            arrays = _read_chunk(f)
        except Exception:  # noqa: BLE001 - any unreadable file is reported the same way
            raise InputError(
                f"{f}: a damaged chunk file; rerun the sample command on {out_dir} to recompute it"
            ) from None
        for k, v in arrays.items():
            parts.setdefault(k, []).append(v)
    if not parts:
        raise InputError(f"{out_dir}: no sampling chunks found")
    out = {}
    for k, v in parts.items():
        if k == "bits":
            out[k] = np.concatenate(v, axis=1)
        elif k == "compute_s":
            out[k] = np.array([float(x) for x in v])
        else:
            out[k] = np.concatenate(v, axis=0)
    order = np.argsort(out["index"], kind="stable")
    for k in out:
        if k == "bits":
            out[k] = out[k][:, order]
        elif k != "compute_s":
            out[k] = out[k][order]
    return out


# -- results -----------------------------------------------------------------


def summarize(
    p: Params, plan: Plan, data, tools, collisions, ignore, voxel_mm, grids: dict | None = None, crossings=None
) -> dict:
    """The ``summary.json`` of a run, from its loaded chunks.

    Per tool length (mm) and point (P, U): both volume estimates (m^3, see
    :mod:`verne_mb.workspace.volumes`), the feasible count, the violation
    counts per constraint, the bounds (mm) and the range of alpha (deg).
    ``grids``, if given, receives the voxel occupancy per (tool, point).
    ``crossings`` (grid plans, :func:`boundary_crossings`): per tool length,
    the boundary crossings that correct the volume.
    """
    names = constraint_names(collisions)
    N = len(data["index"])
    if N != plan.samples:
        raise InputError(f"the run has {N} samples on disk, the plan {plan.samples}")
    status_counts = {s.value: int((data["status"] == s.code).sum()) for s in Status}
    unassemblable = data["status"] == Status.UNASSEMBLABLE.code
    statuses = dict(status_counts)
    statuses["unassemblable_by_reason"] = {
        r.value: int((unassemblable & (data["reason"] == r.code)).sum()) for r in Reason if r is not Reason.NONE
    }
    results = []
    for t, tool in enumerate(tools):
        feas = volumes.feasible_mask(data, t, names, ignore)
        counts = {n: int(((data["bits"][t] >> k) & 1).sum()) for k, n in enumerate(names)}
        d_pu = p.l_p1 + tool
        correction = None if crossings is None else volumes.BoundaryCorrection(plan, feas, crossings[t])
        for point in ("P", "U"):
            estimates, occ = volumes.estimate(p, plan, data, feas, point, d_pu, voxel_mm, correction)
            if grids is not None:
                grids[(tool, point)] = occ
            pts = volumes.points_of(data, point, d_pu)[feas]
            res = {
                "tool_mm": tool,
                "point": point,
                **estimates,
                "voxel_mm": voxel_mm,
                "feasible_samples": int(feas.sum()),
                "violations": counts,
            }
            if len(pts):
                res["bounds_mm"] = {ax: [float(pts[:, i].min()), float(pts[:, i].max())] for i, ax in enumerate("xyz")}
                a = data["pose"][feas, 3]
                res["alpha_deg"] = [float(a.min()), float(a.max())]
            results.append(res)
    return {
        "collisions": collisions,
        "samples": int(N),
        "plan": plan.describe(),
        "ignore": list(ignore),
        "constraints": list(names),
        "status_counts": status_counts,
        "statuses": statuses,
        "results": results,
    }


def write_feasible(
    out: Path, p: Params, data, tools, collisions, ignore, plan: Plan, errors: pose_error.PoseErrors | None = None
) -> None:
    """Per tool length, ``feasible_tool<L>mm.npz``: the feasible samples.

    Arrays: slider triples (mm), poses (mm, deg), tool tips (mm, machine
    frame), violation bits, joint margins (deg), |det dX/drho| of P and U
    and each sample's weight (m^3); on a machine as built also the pose
    errors against the ideal machine (:data:`verne_mb.workspace.pose_error.COLUMNS`,
    NaN where the ideal machine does not assemble).
    """
    names = constraint_names(collisions)
    for t, tool in enumerate(tools):
        feas = volumes.feasible_mask(data, t, names, ignore)
        d_pu = p.l_p1 + tool
        tan = data["tangent"][feas]
        files.write_npz(
            out / f"feasible_tool{tool:g}mm.npz",
            {
                "constraint_names": np.array(names),
                "rho_mm": data["rho_mm"][feas],
                "pose": data["pose"][feas],
                "pose_columns": np.array(["x_mm", "y_mm", "z_mm", "alpha_deg", "rot_y_deg", "rot_z_deg"]),
                "tool_tip_mm": volumes.points_of(data, "U", d_pu)[feas],
                "violation_bits": data["bits"][t][feas],
                "joint_margins_deg": data["margins_deg"][feas],
                "serial_margin_deg": data["serial_margin_deg"][feas],
                "jac_det_P": volumes.jacobian_det(tan, "P", d_pu),
                "jac_det_U": volumes.jacobian_det(tan, "U", d_pu),
                "weight_m3": np.full(int(feas.sum()), plan.weight_m3),
                **({} if errors is None else {k: v[feas] for k, v in errors.columns().items()}),
            },
        )

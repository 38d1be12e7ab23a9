"""Forward sampling of the slider strokes: the reachable set of P and of the tool tip.

The stroke box ``[rho_min, rho_max]^3`` is sampled on a regular grid of
cell centres (``step_mm``) or by seeded uniform random samples. Every
sample is solved on the multibody model (closed-form predictor, then the
closure residual judged and, where needed, solved by Newton) and judged
by the full verdict, once per tool length.

Volumes (m^3), by the change of variables rho -> X (X = P or U):
``V = sum over feasible samples of |det dX/drho| * w``, w the sample's share
of the stroke box, ``dX/drho`` from the closure Jacobian by the
implicit-function theorem (for U with the rotation's contribution:
``dU = R (v + omega x d_pu e_z)`` in the platform frame). A second,
independent estimate counts task-space voxels whose centre maps (by the
closed-form inverse kinematics) to a feasible sample's cell.

Work is split into chunks written atomically to ``<out>/chunks`` as they
finish; rerunning with the same arguments reuses them. Results are the same
for any number of worker processes (each chunk depends only on the plan).
"""

from __future__ import annotations

import hashlib
import json
import math
import multiprocessing
import os
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from verne_mb.exceptions import InputError
from verne_mb.kinematics.closure import STATUSES
from verne_mb.model.params import Params
from verne_mb.verdict.checker import constraint_names

_MM = 1e-3
#: Newton/LM steps given to the multibody model where the closed-form
#: predictor found no working-mode pose (see verdict.solve_batch).
BUDGET_ITER = 1
FORMAT = 3  # bump when chunk contents change: older runs are then refused, not mixed


@dataclass(frozen=True)
class Plan:
    """Which slider triples to sample.

    Attributes:
        mode: ``"grid"`` (cell centres, ``n_per_axis`` per slider) or ``"random"``.
        samples: total number of samples.
        step_mm: grid cell size actually used (the stroke divided evenly).
        seed: random seed (random mode).
        chunk_size: samples per chunk.
        rho_min, rho_max: the stroke, mm.
    """

    mode: str
    samples: int
    n_per_axis: int
    step_mm: float
    seed: int
    chunk_size: int
    rho_min: float
    rho_max: float

    @classmethod
    def make(cls, p: Params, step_mm: float | None = None, samples: int | None = None,
             seed: int = 0, chunk_size: int = 4096) -> Plan:
        """A grid plan (``step_mm``, rounded down so the cells tile the stroke)
        or a random one (``samples``); exactly one of the two."""
        span = p.rho_max - p.rho_min
        if (step_mm is None) == (samples is None):
            raise InputError("--step / --samples: give exactly one")
        if chunk_size < 1:
            raise InputError(f"chunk size must be positive, got {chunk_size}")
        if step_mm is not None:
            if not step_mm > 0:
                raise InputError(f"--step: expected a positive length in mm, got {step_mm:g}")
            n = max(1, math.ceil(span / step_mm - 1e-9))
            return cls("grid", n**3, n, span / n, 0, chunk_size, p.rho_min, p.rho_max)
        if not samples >= 1:
            raise InputError(f"--samples: expected a positive count, got {samples}")
        return cls("random", int(samples), 0, math.nan, int(seed), chunk_size, p.rho_min, p.rho_max)

    @property
    def n_chunks(self) -> int:
        return -(-self.samples // self.chunk_size)

    @property
    def weight_m3(self) -> float:
        """Each sample's share of the stroke box, m^3 of slider space."""
        return ((self.rho_max - self.rho_min) * _MM) ** 3 / self.samples

    def chunk(self, c: int) -> tuple[np.ndarray, np.ndarray]:
        """Global sample indices (n,) and slider triples (n, 3), mm, of chunk ``c``."""
        lo = c * self.chunk_size
        idx = np.arange(lo, min(lo + self.chunk_size, self.samples))
        if self.mode == "grid":
            ijk = np.stack(np.unravel_index(idx, (self.n_per_axis,) * 3), axis=1)
            return idx, self.rho_min + (ijk + 0.5) * self.step_mm
        rng = np.random.default_rng([self.seed, c])
        return idx, rng.uniform(self.rho_min, self.rho_max, (len(idx), 3))

    def describe(self) -> dict:
        d = asdict(self)
        if self.mode == "random":
            d.pop("step_mm")
            d.pop("n_per_axis")
        return d


def evaluate_chunk(checker, rho: np.ndarray, tools: tuple[float, ...], collisions: str,
                   ignore: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Solve and judge one chunk of slider triples for every tool length.

    Returns the arrays stored in a chunk file (see :func:`load`)."""
    from verne_mb.kinematics import closure
    from verne_mb.verdict.checker import judge_batch, solve_batch

    names = constraint_names(collisions)
    keep = np.array([n not in ignore for n in names])
    state = solve_batch(checker, rho, budget_iter=BUDGET_ITER)
    bits = np.zeros((len(tools), len(rho)), dtype=np.uint16)
    feasible_any = np.zeros(len(rho), dtype=bool)
    weights = (1 << np.arange(len(names))).astype(np.uint16)
    for t, tool in enumerate(tools):
        v = judge_batch(checker, state, tool, collisions)
        bits[t] = (v.violated * weights).sum(axis=1).astype(np.uint16)
        feasible_any |= state.closed & ~v.violated[:, keep].any(axis=1)
    tangent = np.full((len(rho), 6, 3), np.nan)
    m = checker.machine
    for n in np.flatnonzero(feasible_any):
        tangent[n] = closure.platform_tangent(m, state.q[n])
    code = {s: i for i, s in enumerate(STATUSES)}
    return {
        "rho_mm": rho,
        "status": np.array([code[s] for s in state.status], dtype=np.uint8),
        "closed": state.closed,
        "pose": state.pose,
        "joints_deg": state.joints.astype(np.float32),
        "margins_deg": state.margins.astype(np.float32),
        "serial_margin_deg": state.serial_margin.astype(np.float32),
        "residual_m": state.residual,
        "bits": bits,
        "tangent": tangent,
    }


# -- running -----------------------------------------------------------------

_CHECKERS: dict = {}


def _checker_for(source: str | None, raw: dict):
    """The Checker of a model, built once per worker process and model."""
    from verne_mb.kinematics import closure
    from verne_mb.model import params
    from verne_mb.verdict.checker import Checker

    key = hashlib.sha256(json.dumps(raw, sort_keys=True).encode()).hexdigest()
    if key not in _CHECKERS:
        if len(_CHECKERS) > 8:
            _CHECKERS.clear()
        _CHECKERS[key] = Checker(closure.build(params.from_dict(raw, source=source)))
    return _CHECKERS[key]


def compute_chunk(job) -> tuple[int, float]:
    """Evaluate one chunk and write it atomically. ``job`` is a tuple
    (source, raw model, chunk, plan, tools, collisions, ignore, chunk dir),
    all picklable: multiprocessing and dask workers run the same function."""
    source, raw, c, plan, tools, collisions, ignore, chunk_dir = job
    t0 = time.perf_counter()
    idx, rho = plan.chunk(c)
    arrays = evaluate_chunk(_checker_for(source, raw), rho, tools, collisions, ignore)
    arrays["index"] = idx
    arrays["compute_s"] = np.array(time.perf_counter() - t0)
    _atomic_savez(Path(chunk_dir) / _chunk_name(c), arrays)
    return c, float(arrays["compute_s"])


def _chunk_name(c: int) -> str:
    return f"chunk_{c:06d}.npz"


def _atomic_savez(path: Path, arrays: dict) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def _atomic_write_text(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def _chunk_ok(path: Path) -> bool:
    try:
        with np.load(path) as z:
            return "bits" in z.files and "index" in z.files
    except (OSError, ValueError, EOFError, KeyError):
        return False


def run_signature(p: Params, plan: Plan, tools, collisions, ignore) -> dict:
    """What identifies a run: reusing chunks is allowed only when it matches."""
    model = hashlib.sha256(json.dumps(p.raw, sort_keys=True).encode()).hexdigest()
    return {"format": FORMAT, "model_sha256": model, "plan": plan.describe(),
            "tools_mm": [float(t) for t in tools], "collisions": collisions, "ignore": sorted(ignore)}


@dataclass
class PreparedRun:
    """A run directory checked and ready: the chunks still to compute.

    Attributes:
        jobs: one :func:`compute_chunk` job per chunk still missing.
        reused: chunks found finished on disk.
    """

    p: Params
    plan: Plan
    tools: tuple[float, ...]
    collisions: str
    ignore: tuple[str, ...]
    out: Path
    jobs: list
    reused: int

    @property
    def computed_samples(self) -> int:
        return sum(min(self.plan.chunk_size, self.plan.samples - job[2] * self.plan.chunk_size)
                   for job in self.jobs)


def prepare(p: Params, plan: Plan, tools, collisions: str, out_dir, ignore=()) -> PreparedRun:
    """Validate the arguments, claim ``out_dir`` (or check that it holds the
    same run) and list the chunks to compute."""
    names = constraint_names(collisions)
    tools = tuple(float(t) for t in tools)
    for t in tools:
        if not t >= 0:
            raise InputError(f"--tool: a tool length cannot be negative, got {t:g} mm")
    for name in ignore:
        if name not in names:
            raise InputError(f"--ignore: unknown constraint {name!r} (known: {', '.join(names)})")
    ignore = tuple(sorted(set(ignore)))
    out = Path(out_dir)
    chunk_dir = out / "chunks"
    chunk_dir.mkdir(parents=True, exist_ok=True)
    signature = run_signature(p, plan, tools, collisions, ignore)
    sig_path = out / "run.json"
    if sig_path.exists():
        try:
            old = json.loads(sig_path.read_text())
        except json.JSONDecodeError:
            old = None
        if old != signature:
            raise InputError(f"--out: {out} holds a run with other arguments or another model; "
                             "use another --out (or delete it)")
    else:
        _atomic_write_text(sig_path, json.dumps(signature, indent=1))
    for stale in chunk_dir.glob(".*.tmp.npz"):  # left by an interrupted run
        stale.unlink(missing_ok=True)
    todo = [c for c in range(plan.n_chunks) if not _chunk_ok(chunk_dir / _chunk_name(c))]
    jobs = [(p.source, p.raw, c, plan, tools, collisions, ignore, str(chunk_dir)) for c in todo]
    return PreparedRun(p, plan, tools, collisions, ignore, out, jobs, plan.n_chunks - len(todo))


def finish(run: PreparedRun, elapsed: float, workers: int, voxel_mm: float = 8.0,
           meshes: bool = True) -> dict:
    """Summarize a run whose chunks are all on disk; write summary.json, the
    feasible files and (``meshes``) the STL surfaces."""
    p, plan, out = run.p, run.plan, run.out
    data = load(out)
    grids: dict = {}
    summary = summarize(p, plan, data, run.tools, run.collisions, run.ignore, voxel_mm, grids)
    if meshes:
        from verne_mb.workspace import meshes as mesh_io

        for (tool, point), occ in grids.items():
            mesh = mesh_io.surface(occ)
            path = mesh_io.write_stl(mesh, out / "meshes" / f"{point}_tool{tool:g}mm.stl")
            res = next(r for r in summary["results"] if r["tool_mm"] == tool and r["point"] == point)
            res["mesh"] = {"stl": str(path.relative_to(out)), "volume_m3": float(abs(mesh.volume)) * 1e-9,
                           "watertight": bool(mesh.is_watertight)}
    computed = run.computed_samples
    summary.update({
        "elapsed_s": elapsed,
        "samples_per_s": computed / elapsed if computed and elapsed > 0 else None,
        "computed_samples": computed,
        "reused_chunks": run.reused,
        "workers": workers,
        "compute_s": float(data["compute_s"].sum()),
    })
    write_feasible(out, p, data, run.tools, run.collisions, run.ignore, plan)
    _atomic_write_text(out / "summary.json", json.dumps(summary, indent=1, allow_nan=False))
    return summary


def run(p: Params, plan: Plan, tools, collisions: str, out_dir: str | Path, *,
        workers: int | None = None, ignore=(), voxel_mm: float = 8.0, meshes: bool = True,
        progress: Callable[[int, int], None] | None = None) -> dict:
    """Sample, judge, write ``out_dir``; returns the summary (also ``summary.json``).

    Args:
        p: the model.
        plan: which samples.
        tools: tool lengths l_u, mm.
        collisions: ``"coal"`` or ``"paper"``.
        out_dir: output directory (chunks, summary.json, feasible files).
        workers: worker processes (default: the number of cores).
        ignore: constraint names left out of feasibility (still counted).
        voxel_mm: voxel size of the independent volume estimate.
        meshes: also write the workspace surfaces (marching cubes over the
            voxels) as ``meshes/<P|U>_tool<L>mm.stl``, in mm.
        progress: called with (finished chunks, total chunks) as chunks finish.
    """
    prepared = prepare(p, plan, tools, collisions, out_dir, ignore)
    t0 = time.perf_counter()
    workers = max(1, workers or os.cpu_count() or 1)
    done = prepared.reused
    if progress:
        progress(done, plan.n_chunks)
    if workers == 1 or len(prepared.jobs) <= 1:
        for job in prepared.jobs:
            compute_chunk(job)
            done += 1
            if progress:
                progress(done, plan.n_chunks)
    else:
        ctx = multiprocessing.get_context("fork" if os.name == "posix" else "spawn")
        with ctx.Pool(min(workers, len(prepared.jobs))) as pool:
            try:
                for _ in pool.imap_unordered(compute_chunk, prepared.jobs):
                    done += 1
                    if progress:
                        progress(done, plan.n_chunks)
            except BaseException:
                pool.terminate()
                raise
    return finish(prepared, time.perf_counter() - t0, workers, voxel_mm, meshes)


def load(out_dir: str | Path) -> dict[str, np.ndarray]:
    """All chunks of a run directory, concatenated in sample order.

    Keys: ``index``, ``rho_mm`` (N, 3), ``status`` (index into closure.STATUSES),
    ``closed``, ``pose`` (N, 6: mm, deg), ``joints_deg`` (N, 12, 2),
    ``margins_deg`` (N, 12), ``serial_margin_deg``, ``residual_m``,
    ``bits`` (tools, N: bit k set when constraint k of the run's model fails),
    ``tangent`` (N, 6, 3: platform v, omega per rho, NaN if infeasible),
    ``compute_s`` (per chunk)."""
    files = sorted((Path(out_dir) / "chunks").glob("chunk_*.npz"))
    parts: dict[str, list] = {}
    for f in files:
        with np.load(f) as z:
            for k in z.files:
                parts.setdefault(k, []).append(z[k])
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

def jacobian_det(tangent: np.ndarray, point: str, d_pu_mm: float) -> np.ndarray:
    """|det dX/drho| (N,) from the platform tangents (N, 6, 3); X = P or U.

    The free flyer's velocity is (v, omega) in the platform frame; the world
    velocity of P is R v and that of U = P + R d_pu e_z is
    R (v + omega x d_pu e_z): a rotation does not change the determinant."""
    lin, ang = tangent[:, :3, :], tangent[:, 3:, :]
    if point == "U":
        d = d_pu_mm * _MM
        lin = lin.copy()
        lin[:, 0, :] += d * ang[:, 1, :]   # (omega x e_z)_x = omega_y
        lin[:, 1, :] -= d * ang[:, 0, :]   # (omega x e_z)_y = -omega_x
    return np.abs(np.linalg.det(lin))


def feasible_mask(data, t: int, names, ignore) -> np.ndarray:
    """Feasible samples for tool number ``t``: closed, no violation outside ``ignore``."""
    keep_bits = sum(1 << k for k, n in enumerate(names) if n not in ignore)
    return data["closed"] & ((data["bits"][t] & keep_bits) == 0)


def points_of(data, point: str, d_pu_mm: float) -> np.ndarray:
    """P or tool tip U (N, 3), mm, of every sample (NaN where not closed)."""
    pose = data["pose"]
    P = pose[:, :3]
    if point == "P":
        return P
    from verne_mb.kinematics.rotations import z_axes_from_rpy

    a = np.radians(pose[:, 3:])
    return P + z_axes_from_rpy(a[:, 0], a[:, 1], a[:, 2]) * d_pu_mm


def _stderr(plan: Plan, f: np.ndarray, rho: np.ndarray) -> float:
    """Standard error of sum(w f): classical for random samples; for the grid,
    the spread of the 8 interleaved half-resolution sub-grids."""
    w = plan.weight_m3
    if plan.mode == "random":
        return float(w * math.sqrt(len(f)) * f.std(ddof=1)) if len(f) > 1 else math.nan
    ijk = np.rint((rho - plan.rho_min) / plan.step_mm - 0.5).astype(int)
    cls = (ijk[:, 0] % 2) * 4 + (ijk[:, 1] % 2) * 2 + (ijk[:, 2] % 2)
    parts = np.array([8 * w * f[cls == c].sum() for c in range(8)])
    return float(parts.std(ddof=1) / math.sqrt(8))


@dataclass
class Occupancy:
    """Task-space voxels classified feasible (see :func:`occupancy`).

    Attributes:
        origin_mm: centre of voxel (0, 0, 0), mm. voxel_mm: voxel size.
        grid: (nx, ny, nz) bool, True where the voxel centre is feasible.
    """

    origin_mm: np.ndarray
    voxel_mm: float
    grid: np.ndarray

    @property
    def volume_m3(self) -> float:
        return float(self.grid.sum()) * (self.voxel_mm * _MM) ** 3


def occupancy(p: Params, plan: Plan, data, feasible: np.ndarray, point: str, d_pu_mm: float,
              voxel_mm: float, z_face: float | None = None) -> Occupancy:
    """Task-space voxels of ``voxel_mm`` whose centre maps, by the closed-form
    inverse kinematics (for U through Eq. 17 solved for P), to slider
    positions whose sample cell (grid) or nearest sample (random) is feasible.
    The grid spans the feasible points plus three voxels on every side; with
    ``z_face`` (mm) a voxel face lies on that plane."""
    from verne_mb.kinematics import analytic

    pts = points_of(data, point, d_pu_mm)[feasible]
    if len(pts) == 0:
        return Occupancy(np.zeros(3), voxel_mm, np.zeros((1, 1, 1), dtype=bool))
    lo = pts.min(axis=0) - 3 * voxel_mm
    hi = pts.max(axis=0) + 3 * voxel_mm
    if z_face is not None:
        lo[2] = z_face - math.ceil((z_face - lo[2]) / voxel_mm) * voxel_mm
    axes = [np.arange(a + voxel_mm / 2, b, voxel_mm) for a, b in zip(lo, hi)]
    grid = np.zeros(tuple(len(a) for a in axes), dtype=bool)
    if plan.mode == "random":
        from scipy.spatial import cKDTree

        tree = cKDTree(data["rho_mm"])
    X, Y = np.meshgrid(axes[0], axes[1], indexing="ij")
    X, Y = X.ravel(), Y.ravel()
    # alpha depends on (x, y) of P only (Eq. 5); for U, P_y = U_y + d_pu sin(alpha)
    # is a fixed point in the same column, so each column is inverted once
    Py = Y.copy()
    alpha, ok_col = analytic.alpha_of_xy(X, Py, p)
    if point == "U":
        for _ in range(8):
            Py = Y + d_pu_mm * np.sin(alpha)
            alpha, ok_col = analytic.alpha_of_xy(X, Py, p)
    lift = d_pu_mm * np.cos(alpha) if point == "U" else 0.0
    for iz, z in enumerate(axes[2]):
        rho = analytic.rho_of_pose(X, Py, z - lift, alpha, p)
        with np.errstate(invalid="ignore"):
            ok = ok_col & np.all((rho >= plan.rho_min) & (rho <= plan.rho_max), axis=1)
        if not ok.any():
            continue
        r = rho[ok]
        if plan.mode == "grid":
            ijk = np.clip(((r - plan.rho_min) / plan.step_mm).astype(int), 0, plan.n_per_axis - 1)
            hit = feasible[np.ravel_multi_index(ijk.T, (plan.n_per_axis,) * 3)]
        else:
            hit = feasible[tree.query(r)[1]]
        column = np.zeros(len(X), dtype=bool)
        column[np.flatnonzero(ok)[hit]] = True
        grid[:, :, iz] = column.reshape(len(axes[0]), len(axes[1]))
    return Occupancy(np.array([a[0] for a in axes]), voxel_mm, grid)


def voxel_volume(p: Params, plan: Plan, data, feasible: np.ndarray, point: str, d_pu_mm: float,
                 voxel_mm: float) -> float:
    """Independent volume estimate (m^3): the feasible voxels of :func:`occupancy`."""
    return occupancy(p, plan, data, feasible, point, d_pu_mm, voxel_mm).volume_m3


def _occupancy_into(grids, key, *args) -> Occupancy:
    occ = occupancy(*args)
    if grids is not None:
        grids[key] = occ
    return occ


def summarize(p: Params, plan: Plan, data, tools, collisions, ignore, voxel_mm,
              grids: dict | None = None) -> dict:
    """The ``summary.json`` of a run (interfaces.md), from its loaded chunks.
    ``grids``, if given, receives the voxel occupancy per (tool, point)."""
    names = constraint_names(collisions)
    N = len(data["index"])
    if N != plan.samples:
        raise InputError(f"the run has {N} samples on disk, the plan {plan.samples}")
    status_counts = {s: int((data["status"] == i).sum()) for i, s in enumerate(STATUSES)}
    results = []
    for t, tool in enumerate(tools):
        feas = feasible_mask(data, t, names, ignore)
        counts = {n: int(((data["bits"][t] >> k) & 1).sum()) for k, n in enumerate(names)}
        d_pu = p.l_p1 + tool
        for point in ("P", "U"):
            det = np.zeros(N)
            det[feas] = jacobian_det(data["tangent"][feas], point, d_pu)
            pts = points_of(data, point, d_pu)[feas]
            res = {
                "tool_mm": tool,
                "point": point,
                "volume_m3": float(plan.weight_m3 * det.sum()),
                "volume_stderr_m3": _stderr(plan, det, data["rho_mm"]),
                "volume_voxel_m3": _occupancy_into(grids, (tool, point), p, plan, data, feas, point,
                                                   d_pu, voxel_mm).volume_m3,
                "voxel_mm": voxel_mm,
                "feasible_samples": int(feas.sum()),
                "violations": counts,
            }
            if len(pts):
                res["bounds_mm"] = {ax: [float(pts[:, i].min()), float(pts[:, i].max())]
                                    for i, ax in enumerate("xyz")}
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
        "results": results,
    }


def write_feasible(out: Path, p: Params, data, tools, collisions, ignore, plan: Plan) -> None:
    """Per tool length, ``feasible_tool<L>mm.npz``: the feasible samples."""
    names = constraint_names(collisions)
    for t, tool in enumerate(tools):
        feas = feasible_mask(data, t, names, ignore)
        d_pu = p.l_p1 + tool
        tan = data["tangent"][feas]
        _atomic_savez(out / f"feasible_tool{tool:g}mm.npz", {
            "constraint_names": np.array(names),
            "rho_mm": data["rho_mm"][feas],
            "pose": data["pose"][feas],
            "pose_columns": np.array(["x_mm", "y_mm", "z_mm", "alpha_deg", "rot_y_deg", "rot_z_deg"]),
            "tool_tip_mm": points_of(data, "U", d_pu)[feas],
            "violation_bits": data["bits"][t][feas],
            "joint_margins_deg": data["margins_deg"][feas],
            "serial_margin_deg": data["serial_margin_deg"][feas],
            "jac_det_P": jacobian_det(tan, "P", d_pu),
            "jac_det_U": jacobian_det(tan, "U", d_pu),
            "weight_m3": np.full(int(feas.sum()), plan.weight_m3),
        })

"""Forward sampling of the multibody model against the paper's geometric method.

Per tool length and point (P, tool tip U):

* every feasible forward sample is classified by the geometric method, and
  every point of a uniform sample of the geometric workspace is checked by
  the multibody model (closed-form inverse kinematics to rho, then the full
  verdict): counts of agreement and of points in one set only;
* both volumes; intersection over union on a common voxel grid of
  :data:`VOXEL_MM` (one grid for every interference model, voxel faces on the
  table plane and on x = d2 - D2; the forward set decided by the multibody
  verdict along its whole boundary, :func:`refine_occupancies`); the
  Hausdorff distance between the two boundaries (mm), where it is reached
  and what the multibody verdict fails there;
* every disagreeing point attributed to a cause (:data:`CAUSES`): a
  constraint that one side applies and the other does not, or applies in
  another form; ``discretisation`` when the point lies within ``tol_mm``
  of the other side's boundary; anything else is counted as
  ``unexplained: ...``, never dropped.

Several interference models are compared in one pass (:func:`compare_runs`):
each multibody solve is judged in every model. Lengths in mm, volumes in m^3.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import shapely
from scipy import ndimage
from scipy.spatial import cKDTree

from verne_mb import ties
from verne_mb.exceptions import InputError
from verne_mb.geometric import method as geometric
from verne_mb.kinematics import analytic, closure, inverse
from verne_mb.model.params import Params
from verne_mb.verdict.checker import Checker, feasible_batch, judge_batch, solve_batch
from verne_mb.workers import pool as worker_pool
from verne_mb.workspace import sampling, volumes

#: The named causes of disagreement, with what they mean.
CAUSES = {
    "hood_alpha0_form": "the geometric method's box uses Eq. 9b at alpha = 0 (z_P > z_hood + l_p2); "
    "the multibody verdict, the pointwise z_P > z_hood + l_p2 cos(alpha)",
    "table_alpha0_form": "the geometric method's box uses Eq. 9a at alpha = 0 (z_P < z_table - d_pu); "
    "the multibody verdict, the pointwise z_P + d_pu cos(alpha) < z_table",
    "box_y_eq8": "the geometric box's y interval (Eq. 8 at alpha = 0), which the multibody model has not",
    "collision": "coal's real shapes collide where the paper's inequalities (7, 9) hold",
    "coal_allows": "the paper's inequalities (7, 9) fail where coal's real shapes do not touch",
    "discretisation": "within the tolerance of the other side's boundary (polygon chords, alpha bins)",
}


def require_feasible(sampled: dict, collisions: str, step_mm: float) -> None:
    """Refuse a comparison with nothing to compare: a tool length whose sampling found no feasible pose.

    Args:
        sampled: the summary of the forward sampling (:func:`verne_mb.workspace.sampling.run`).
        collisions: its interference model (for the message).
        step_mm: its grid step, mm (for the message).

    Raises:
        InputError: naming ``tools`` and the tool lengths l_u (mm) with no feasible sample.
    """
    empty = sorted({r["tool_mm"] for r in sampled["results"] if r["feasible_samples"] == 0})
    if empty:
        raise InputError(
            f"no feasible pose was sampled with l_u = {', '.join(f'{t:g}' for t in empty)} "
            f"mm ({collisions} model, step {step_mm:g} mm); nothing to compare",
            parameter="tools",
            value=empty,
        )


def explain_geometric(gm: geometric.GeometricModel, x, y, z, tool_mm: float) -> list[list[str]]:
    """Every geometric-method component that rejects each point P = (x, y, z), mm.

    The components: ``alpha`` (no half ellipse through it), ``box_x``,
    ``box_y``, ``z_hood``, ``z_table`` (the box's z range, alpha = 0),
    ``z_tip``, ``rod<ij>_length`` (disk), ``rod<ij>_stroke`` (annulus),
    ``rod<ij>_base``, ``rod<ij>_platform`` (joint-limit regions).
    """
    p = gm.p
    x, y, z = (np.atleast_1d(np.asarray(v, float)) for v in (x, y, z))
    alpha = gm.alpha_of(x, y)
    a = np.where(np.isfinite(alpha), alpha, 0.0)
    fails: list[list[str]] = [[] for _ in x]

    def mark(mask, name):
        for i in np.flatnonzero(mask):
            fails[i].append(name)

    mark(~np.isfinite(alpha), "alpha")
    mark(~((x > p.d2 - p.D2) & (x < p.d1 - p.D1)), "box_x")
    mark(~((y > p.r4 - p.R2 - p.L3) & (y < p.L2 + p.R2 - p.r4)), "box_y")
    z_lo, z_hi = gm.z_range(tool_mm)
    mark(~(z > z_lo), "z_hood")
    mark(~(z < z_hi), "z_table")
    mark(~(z + (p.l_p1 + tool_mm) * np.cos(a) <= p.z_table), "z_tip")
    for rod in geometric.STUDIED:
        c = gm.centre(rod, a)
        hx, hy = x - c[..., 0], y - c[..., 1]
        L = p.rod_length(rod)
        mark(~(hx * hx + hy * hy <= L * L), f"rod{rod}_length")
        r_in, r_out = gm.annulus_radii(rod, a, z)
        d2 = hx * hx + hy * hy
        mark(~((d2 >= r_in**2) & (d2 <= r_out**2)), f"rod{rod}_stroke")
        mark(~shapely.contains_xy(gm.base_shapes[rod], hx, hy), f"rod{rod}_base")
        regions = np.array([gm.platform_shape(rod, ai) for ai in a], dtype=object)
        mark(~shapely.contains_xy(regions, hx, hy), f"rod{rod}_platform")
    return fails


def _near_boundary_geometric(gm, x, y, z, tool_mm, inside, tol_mm) -> np.ndarray:
    """True where a move of ``tol_mm`` along some axis flips the geometric verdict."""
    near = np.zeros(len(x), dtype=bool)
    for d in np.eye(3) * tol_mm:
        for s in (1, -1):
            moved, _ = geometric.classify(gm, x + s * d[0], y + s * d[1], z + s * d[2], tool_mm)
            near |= moved != inside
    return near


def _cause_only_sampled(fails: list[str], near: bool, collisions: str) -> str:
    """Why a feasible forward sample lies outside the geometric workspace."""
    fails = set(fails)
    if fails and fails <= {"z_hood", "z_table", "box_y"}:
        if "z_hood" in fails:
            return "hood_alpha0_form"
        if "z_table" in fails:
            return "table_alpha0_form"
        return "box_y_eq8"
    if near:
        return "discretisation"
    if collisions == "coal" and fails & {"box_x", "z_hood", "z_table", "z_tip"}:
        return "coal_allows"
    return "unexplained: " + ", ".join(sorted(fails))


def _cause_only_geometric(violations: list[str], near: bool, collisions: str) -> str:
    """Why a geometric-workspace point fails the multibody verdict."""
    v = set(violations)
    if collisions == "coal" and "collision" in v:
        return "collision"
    if near:
        return "discretisation"
    return "unexplained: " + ", ".join(sorted(v)) if v else "unexplained: none"


def geometric_sample(gm, bounds_lo, bounds_hi, tool_mm: float, n: int, seed: int = 0):
    """Points uniform in the geometric workspace of P (rejection from the box [lo, hi], mm)."""
    rng = np.random.default_rng(seed)
    pts = rng.uniform(bounds_lo, bounds_hi, (n, 3))
    inside, _ = geometric.classify(gm, pts[:, 0], pts[:, 1], pts[:, 2], tool_mm)
    return pts[inside]


#: Points per batch of multibody verdicts: numpy's temporaries of a batch stay in the cache (a batch of
#: 100 000 points took three times as long per point as batches of 4096).
CHUNK = 4096


def _strokes(machine, P: np.ndarray, d_pu_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The machine's strokes (N, 3), mm, of points P (or tool tips, ``d_pu_mm`` > 0), starts, and where reached.

    :func:`verne_mb.kinematics.inverse.strokes_and_starts`; for tool tips of the
    ideal machine the tool tip is first taken back to P once per vertical column
    (alpha, and so P_y and P_z - U_z, depend on the column only: Eq. 5, 17).
    """
    p = machine.params
    if not d_pu_mm or p.deviated or len(P) == 0:
        return inverse.strokes_and_starts(machine, P, d_pu_mm)
    cols, inv = np.unique(P[:, :2], axis=0, return_inverse=True)
    inv = inv.ravel()
    Pc, _, valid = analytic.platform_of_tool_tip(np.c_[cols, np.zeros(len(cols))], d_pu_mm, p)
    rho, q0, ok = inverse.strokes_and_starts(machine, np.c_[P[:, 0], Pc[inv, 1], P[:, 2] + Pc[inv, 2]], 0.0)
    ok &= valid[inv]
    return np.where(ok[:, None], rho, np.nan), q0, ok


def multibody_verdicts(
    checker: Checker, P, tool_mm: float, models, ignore=(), d_pu_mm: float = 0.0, violations: bool = False
) -> dict:
    """The multibody verdict at task-space points (N, 3), mm, in several interference models at once.

    The machine's strokes of the points (:func:`_strokes`), one solve on the
    multibody model from the pose the strokes were found at
    (:func:`verne_mb.verdict.checker.solve_batch`) judged in
    each model of ``models`` (:func:`verne_mb.verdict.checker.judge_batch`),
    in batches of :data:`CHUNK`. The points are P, or with ``d_pu_mm`` > 0 the
    tool tip ``d_pu_mm`` below P.

    Returns:
        Per model, (feasible (N,), the violated constraints of each point or
        None when not asked for); a point with no working-mode sliders is
        ``unreachable``.
    """
    P = np.asarray(P, dtype=float).reshape(-1, 3)
    feasible = {m: np.zeros(len(P), dtype=bool) for m in models}
    viol = {m: [["unreachable"] for _ in range(len(P))] if violations else None for m in models}
    for start in range(0, len(P), CHUNK):
        rho, q0, ok = _strokes(checker.machine, P[start : start + CHUNK], d_pu_mm)
        idx = np.flatnonzero(ok)
        if not len(idx):
            continue
        state = solve_batch(checker, rho[idx], q0[idx])
        for m in models:
            if not violations:  # feasibility alone: the costly constraints only where the others hold
                feasible[m][start + idx] = feasible_batch(checker, state, tool_mm, m, ignore)
                continue
            bv = judge_batch(checker, state, tool_mm, m)
            keep = [k for k, n in enumerate(bv.names) if n not in ignore]
            feasible[m][start + idx] = state.closed & ~bv.violated[:, keep].any(axis=1)
            for j, i in enumerate(idx):
                viol[m][start + i] = bv.violations(j)
    return {m: (feasible[m], viol[m]) for m in models}


def _boundary_points(occ: volumes.Occupancy) -> np.ndarray:
    g = np.pad(occ.grid, 1)
    inner = g[1:-1, 1:-1, 1:-1]
    neighbours_all = np.ones_like(inner)
    for axis in range(3):
        for s in (1, -1):
            neighbours_all &= np.roll(g, s, axis=axis)[1:-1, 1:-1, 1:-1]
    edge = inner & ~neighbours_all
    return occ.origin_mm + np.argwhere(edge) * occ.voxel_mm


def hausdorff(a: volumes.Occupancy, b: volumes.Occupancy) -> tuple[float, np.ndarray | None, np.ndarray | None]:
    """Hausdorff distance (mm) between the boundary voxels of two occupancies, and where it is reached.

    Returns:
        (distance, the boundary voxel centre (mm) farthest from the other
        boundary, the nearest voxel centre of the other boundary); (inf,
        None, None) if one is empty. The first point is on ``a`` when ``a``'s
        boundary holds it, else on ``b``; of several voxels at the largest
        distance (within :data:`verne_mb.ties.DISTANCE_TIE_MM`) the first by
        coordinates (x, then y, then z).
    """
    pa, pb = _boundary_points(a), _boundary_points(b)
    if len(pa) == 0 or len(pb) == 0:
        return math.inf, None, None
    da, ia = cKDTree(pb).query(pa)
    db, ib = cKDTree(pa).query(pb)
    # many voxels lie at the largest distance: the first by coordinates (x, then y, then z) is named, on a if a's
    # distance ties b's
    if da.max() >= db.max() - ties.DISTANCE_TIE_MM:
        k = ties.argbest(da, largest=True, atol=ties.DISTANCE_TIE_MM, key=lambda k: tuple(pa[k]))
        return float(da[k]), pa[k], pb[ia[k]]
    k = ties.argbest(db, largest=True, atol=ties.DISTANCE_TIE_MM, key=lambda k: tuple(pb[k]))
    return float(db[k]), pb[k], pa[ib[k]]


def hausdorff_mm(a: volumes.Occupancy, b: volumes.Occupancy) -> float:
    """Hausdorff distance (mm) between the boundary voxels of two occupancies (inf if one is empty)."""
    return hausdorff(a, b)[0]


def tool_tip_columns(p: Params, origin_mm, voxel_mm: float, shape, tool_mm: float) -> np.ndarray:
    """P of each vertical column of tool tips of a voxel grid (nx * ny, 3), mm, ideal machine.

    Eq. 17 solved for P at U = (x, y, 0) (:func:`verne_mb.kinematics.analytic.platform_of_tool_tip`):
    alpha depends on the column only, so (x, P_y, P_z - U_z) holds for every height; NaN where leg I
    does not close.
    """
    X, Y = np.meshgrid(
        origin_mm[0] + np.arange(shape[0]) * voxel_mm, origin_mm[1] + np.arange(shape[1]) * voxel_mm, indexing="ij"
    )
    return analytic.platform_of_tool_tip(np.c_[X.ravel(), Y.ravel(), np.zeros(X.size)], p.l_p1 + tool_mm, p)[0]


def geometric_occupancy(gm, like: volumes.Occupancy, point: str, tool_mm: float, columns=None) -> volumes.Occupancy:
    """The geometric workspace on the voxel grid of ``like``.

    Voxel centres are classified column by column; for U the column's P
    follows from Eq. 17 (:func:`tool_tip_columns`, or ``columns`` if given).
    """
    nx, ny, nz = like.grid.shape
    ax = [like.origin_mm[i] + np.arange(n) * like.voxel_mm for i, n in enumerate((nx, ny, nz))]
    X, Y = np.meshgrid(ax[0], ax[1], indexing="ij")
    x, y = X.ravel(), Y.ravel()
    Z = np.broadcast_to(ax[2], (len(x), nz))
    if point == "U":  # alpha, and so P_y, depend on the column only
        P = columns if columns is not None else tool_tip_columns(gm.p, like.origin_mm, like.voxel_mm, (nx, ny), tool_mm)
        y_p = P[:, 1]
        lift = -P[:, 2]  # = d_pu cos(alpha) of the column
        Z = ax[2][None, :] - lift[:, None]
        bad = ~np.isfinite(y_p)
        y = np.where(bad, 1e9, y_p)  # far outside: classified out
    inside = geometric.classify_columns(gm, x, y, Z, tool_mm)
    return volumes.Occupancy(like.origin_mm, like.voxel_mm, inside.reshape(nx, ny, nz))


def _edges(grid: np.ndarray) -> np.ndarray:
    """Voxels with a face neighbour of the other verdict (the grid's faces count as empty beyond)."""
    g = np.pad(grid, 1)
    edge = np.zeros(g.shape, dtype=bool)
    for axis in range(3):
        for s in (1, -1):
            edge |= g != np.roll(g, s, axis=axis)
    return edge[1:-1, 1:-1, 1:-1]


def _face_neighbours(mask: np.ndarray) -> np.ndarray:
    """Voxels sharing a face with a voxel of ``mask`` (not the voxels of ``mask`` themselves)."""
    return ndimage.binary_dilation(mask, ndimage.generate_binary_structure(mask.ndim, 1)) & ~mask


def refine_occupancies(
    checker: Checker, origin_mm, voxel_mm: float, grids: dict, point: str, tool_mm: float, ignore=(), columns=None
) -> tuple[dict, int]:
    """The forward sets on one voxel grid, decided by the multibody verdict at every boundary voxel.

    A grid from the forward samples (each voxel takes the verdict of the
    sample cell its strokes fall in) can be up to a sample cell off near its
    boundary. Every voxel on the boundary of some model's grid (a face
    neighbour of the other verdict) is judged by the multibody verdict at
    its centre, in every model of ``grids`` from one solve; wherever a
    model's verdict changes a voxel, its face neighbours are judged too, and
    so on until no judged voxel changes. Every voxel on the boundary of each
    result has then been judged on the multibody model, however far the
    true boundary lies from the sampled one.

    Args:
        checker: the multibody checker.
        origin_mm: centre of voxel (0, 0, 0) of the grids, mm.
        voxel_mm: voxel size, mm.
        grids: per interference model, the (nx, ny, nz) bool grid from the samples.
        point: ``"P"`` or ``"U"``.
        tool_mm: tool length l_u, mm.
        ignore: constraints left out of feasibility.
        columns: for U on the ideal machine, :func:`tool_tip_columns` of the grid (computed if not given).

    Returns:
        (per model the refined grid, the number of voxels judged).
    """
    models = tuple(grids)
    grids = {m: g.copy() for m, g in grids.items()}
    shape = next(iter(grids.values())).shape
    judged = np.zeros(shape, dtype=bool)
    todo = np.zeros(shape, dtype=bool)
    for g in grids.values():
        todo |= _edges(g)
    p = checker.machine.params
    to_P = None
    if point == "U" and not p.deviated:  # each column's tool tips back to P once (alpha depends on the column)
        if columns is None:
            columns = tool_tip_columns(p, origin_mm, voxel_mm, shape, tool_mm)
        to_P = columns.reshape(*shape[:2], 3)  # (x, P_y, P_z - U_z) per column; NaN where leg I does not close
    d_pu = p.l_p1 + tool_mm if point == "U" and to_P is None else 0.0
    while todo.any():
        idx = np.argwhere(todo)
        sel = tuple(idx.T)
        pts = origin_mm + idx * voxel_mm
        if to_P is not None:
            col = to_P[idx[:, 0], idx[:, 1]]
            pts = np.c_[pts[:, 0], col[:, 1], pts[:, 2] + col[:, 2]]
        verdicts = multibody_verdicts(checker, pts, tool_mm, models, ignore, d_pu)
        judged |= todo
        changed = np.zeros(shape, dtype=bool)
        for m in models:
            inside = verdicts[m][0]
            flip = inside != grids[m][sel]
            changed[tuple(idx[flip].T)] = True
            grids[m][sel] = inside
        todo = _face_neighbours(changed) & ~judged
    return grids, int(judged.sum())


def _common_lattice(occs) -> tuple[np.ndarray, tuple[int, ...]]:
    """The origin (mm) and shape of a grid of the first occupancy's voxel centres covering all of ``occs``."""
    v, o0 = occs[0].voxel_mm, occs[0].origin_mm
    lo = np.min([o.origin_mm for o in occs], axis=0)
    hi = np.max([o.origin_mm + (np.array(o.grid.shape) - 1) * v for o in occs], axis=0)
    origin = o0 + np.floor((lo - o0) / v + 1e-6) * v
    shape = tuple(int(n) for n in np.ceil((hi - origin) / v - 1e-6).astype(int) + 1)
    return origin, shape


def _on_lattice(occ: volumes.Occupancy, origin, shape) -> np.ndarray:
    """``occ``'s verdict at the voxel centres of another grid (its nearest voxel; empty outside it)."""
    index, valid = [], []
    for axis in range(3):
        c = origin[axis] + np.arange(shape[axis]) * occ.voxel_mm
        i = np.rint((c - occ.origin_mm[axis]) / occ.voxel_mm).astype(int)
        valid.append((i >= 0) & (i < occ.grid.shape[axis]))
        index.append(np.clip(i, 0, occ.grid.shape[axis] - 1))
    out = occ.grid[np.ix_(*index)]
    return out & valid[0][:, None, None] & valid[1][None, :, None] & valid[2][None, None, :]


def _finite_or_none(v: float) -> float | None:
    return v if math.isfinite(v) else None


class _KeptCache(dict):
    """A cache of geometric shapes that is never emptied (for one comparison's lifetime)."""

    def clear(self) -> None:
        """Keep everything."""


#: The alpha bin of the geometric classifier (deg; :func:`verne_mb.geometric.method.classify`'s default).
ALPHA_BIN_DEG = 0.005


def shared_geometric_model(p: Params, points_mm: np.ndarray, margin: float = 0.1) -> geometric.GeometricModel:
    """A geometric model whose platform joint regions are built, once, for the tilts of the points' workspace.

    Every alpha bin (of :data:`ALPHA_BIN_DEG`) between the smallest and the
    largest tilt of the points P (N, 3+), mm, widened by ``margin`` of that
    range on each side, gets its regions, kept for the model's lifetime.
    Worker processes forked from this one inherit them, where each would
    build them again (the regions of one bin are the same whoever builds
    them: this changes no answer, only who pays).
    """
    gm = geometric.GeometricModel(p)
    gm._platform_cache = _KeptCache()
    alpha = gm.alpha_of(points_mm[:, 0], points_mm[:, 1])
    alpha = alpha[np.isfinite(alpha)]
    if len(alpha):
        step = math.radians(ALPHA_BIN_DEG)
        lo, hi = np.round(np.array([alpha.min(), alpha.max()]) / step).astype(np.int64)
        wide = int(np.ceil(margin * (hi - lo)))
        for b in np.arange(lo - wide, hi + wide + 1, dtype=np.int64):
            for rod in geometric.STUDIED:
                gm.platform_shape(rod, b * step)  # the key the classifier's bins look up
    return gm


#: What a forked worker of :func:`compare_runs` reads (inherited from the parent at the fork).
_CONTEXT: dict = {}


def _points_job(t: int) -> dict:
    """Pose-level comparison for tool number ``t``, every model: see :func:`compare_runs` (a), (b)."""
    c = _CONTEXT
    gm, checker, tool, tol_mm = c["gm"], c["checker"], c["tools"][t], c["tol_mm"]
    models, ignore = tuple(c["runs"]), c["ignore"]
    out: dict = {}
    feasible_P = {}
    masks = {m: volumes.feasible_mask(run["data"], t, run["names"], ignore) for m, run in c["runs"].items()}
    # runs of one plan hold the same poses: classify the samples feasible in some model once
    poses = [run["data"]["pose"] for run in c["runs"].values()]
    shared = all(q.shape == poses[0].shape and np.array_equal(q, poses[0], equal_nan=True) for q in poses)
    if shared:
        union = np.logical_or.reduce(list(masks.values()))
        U = poses[0][union, :3]
        in_union = np.zeros(len(union), dtype=bool)
        in_union[union] = geometric.classify(gm, U[:, 0], U[:, 1], U[:, 2], tool)[0]
    for m, run in c["runs"].items():
        feas = masks[m]
        P = run["data"]["pose"][feas, :3]
        feasible_P[m] = P
        # (a) every feasible forward sample, classified by the geometric method
        g_in = in_union[feas] if shared else geometric.classify(gm, P[:, 0], P[:, 1], P[:, 2], tool)[0]
        only_s = np.flatnonzero(~g_in)
        near_s = _near_boundary_geometric(gm, *P[only_s].T, tool, g_in[only_s], tol_mm)
        fails = explain_geometric(gm, *P[only_s].T, tool) if len(only_s) else []
        out[m] = {
            "sampled": len(P),
            "agree_sampled": int(g_in.sum()),
            "only_s": P[only_s],
            "causes_s": [_cause_only_sampled(f, nr, m) for f, nr in zip(fails, near_s)],
        }
    # (b) one uniform sample of the geometric workspace, checked by the multibody model in every model
    lo = np.min([P.min(axis=0) for P in feasible_P.values()], axis=0) - 20.0
    hi = np.max([P.max(axis=0) for P in feasible_P.values()], axis=0) + 20.0
    G = geometric_sample(gm, lo, hi, tool, c["n_geometric"], seed=t)
    verdicts = multibody_verdicts(checker, G, tool, models, ignore, violations=True)
    outside = np.zeros(len(G), dtype=bool)
    for m in models:
        outside |= ~verdicts[m][0]
    # does a move of tol_mm along some axis make the multibody verdict feasible?
    moves = np.vstack([np.eye(3), -np.eye(3)]) * tol_mm
    cand = np.flatnonzero(outside)
    moved = multibody_verdicts(checker, (G[cand][None] + moves[:, None]).reshape(-1, 3), tool, models, ignore)
    for m in models:
        m_in, viol = verdicts[m]
        near = np.zeros(len(G), dtype=bool)
        near[cand] = moved[m][0].reshape(len(moves), len(cand)).any(axis=0)
        only_g = np.flatnonzero(~m_in)
        out[m].update(
            {
                "geometric": len(G),
                "agree_geometric": int(m_in.sum()),
                "only_g": G[only_g],
                "causes_g": [_cause_only_geometric(viol[i], near[i], m) for i in only_g],
            }
        )
    return out


def _grid_job(t: int, point: str) -> dict:
    """Voxel-level comparison for tool number ``t`` and point P or U, every model, on one grid."""
    c = _CONTEXT
    p, gm, checker, tool = c["p"], c["gm"], c["checker"], c["tools"][t]
    d_pu = p.l_p1 + tool
    # the grid has a voxel face on the table plane both methods bound the set with
    # (z_P = z_table - d_pu at alpha = 0; z_U = z_table), so that no voxel straddles it
    z_face = p.z_table - (d_pu if point == "P" else 0.0)
    sampled = {}
    for m, run in c["runs"].items():
        feas = volumes.feasible_mask(run["data"], t, run["names"], c["ignore"])
        sampled[m] = volumes.occupancy(p, run["plan"], run["data"], feas, point, d_pu, VOXEL_MM, z_face)
    origin, shape = _common_lattice(list(sampled.values()))
    # a voxel face on the plane x = d2 - D2 too (Eq. 7, the geometric box's face that bounds the workspace at
    # small x): no voxel centre a hair from it, where the 8 mm grid would count a layer more or less
    x_face = p.d2 - p.D2 + VOXEL_MM / 2
    shift = (origin[0] - x_face) - np.floor((origin[0] - x_face) / VOXEL_MM) * VOXEL_MM
    origin = origin - np.array([shift, 0.0, 0.0])
    shape = (shape[0] + (1 if shift > 1e-9 else 0),) + tuple(shape[1:])
    grids = {m: _on_lattice(o, origin, shape) for m, o in sampled.items()}
    columns = tool_tip_columns(p, origin, VOXEL_MM, shape, tool) if point == "U" else None
    like = volumes.Occupancy(origin, VOXEL_MM, np.zeros(shape, dtype=bool))
    occ_g = geometric_occupancy(gm, like, point, tool, columns)
    if p.deviated:  # the machine as built's tool tips are taken back to its own P by the multibody side
        columns = None
    refined, judged = refine_occupancies(checker, origin, VOXEL_MM, grids, point, tool, c["ignore"], columns)
    out = {}
    for m, grid in refined.items():
        occ_s = volumes.Occupancy(origin, VOXEL_MM, grid)
        both = int((grid & occ_g.grid).sum())
        n_s, n_g = int(grid.sum()), int(occ_g.grid.sum())
        union = n_s + n_g - both
        dist, far, near = hausdorff(occ_s, occ_g)
        out[m] = {
            "iou": both / union if union else 1.0,
            "voxels_sampled": n_s,
            "voxels_geometric": n_g,
            "voxels_both": both,
            "voxels_only_sampled": n_s - both,
            "voxels_only_geometric": n_g - both,
            "voxels_judged": judged,
            "hausdorff_mm": _finite_or_none(dist),
            "hausdorff_at_mm": None if far is None else [float(v) for v in far],
            "hausdorff_to_mm": None if near is None else [float(v) for v in near],
            "hausdorff_on": None if far is None else ("sampled" if bool(_contains(occ_s, far)) else "geometric"),
            "hausdorff_violations": _violations_between(checker, far, near, point, tool, m),
            "occupancy": occ_s,
            "geometric_occupancy": occ_g,
        }
    return out


def _violations_between(checker: Checker, a, b, point: str, tool_mm: float, collisions: str) -> list[str]:
    """What the multibody verdict fails midway between a and b (points P or U, mm).

    The constraints, then the colliding pairs as ``body-body``; empty when
    it is feasible there (or ``a`` is None).
    """
    if a is None:
        return []
    mid = 0.5 * (np.asarray(a) + np.asarray(b))
    d_pu = checker.machine.params.l_p1 + tool_mm if point == "U" else 0.0
    rho, _, ok = _strokes(checker.machine, mid[None], d_pu)
    if not ok[0]:
        return ["unreachable"]
    v = checker.check(rho[0], tool_mm, collisions, margins=False)
    return list(v.violations) + [f"{x}-{y}" for x, y in (v.collisions or [])]


def _contains(occ: volumes.Occupancy, point_mm) -> bool:
    i = np.rint((np.asarray(point_mm) - occ.origin_mm) / occ.voxel_mm).astype(int)
    return bool(np.all((i >= 0) & (i < occ.grid.shape)) and occ.grid[tuple(i)])


def _run_job(job):
    t0 = time.perf_counter()
    result = _points_job(job[1]) if job[0] == "points" else _grid_job(job[1], job[2])
    return job, result, time.perf_counter() - t0


#: Voxel size of the comparison's grids (IoU, Hausdorff distance), mm.
VOXEL_MM = 8.0
#: Random points of the geometric workspace judged one by one on the multibody model.
N_GEOMETRIC = 20000
#: Width of the boundary band (mm) within which a disagreement counts as discretisation.
TOL_MM = 0.5


def compare_runs(
    p: Params,
    run_dirs: dict,
    geo_summary: dict,
    *,
    n_geometric: int = N_GEOMETRIC,
    tol_mm: float = TOL_MM,
    workers: int = 1,
    progress=None,
    gm: geometric.GeometricModel | None = None,
) -> dict:
    """Compare ``verne-mb sample`` outputs (one per interference model) with the geometric method.

    The runs must share their plan, tools and ignored constraints. Per tool
    length:

    (a) every feasible forward sample is classified by the geometric method;
    (b) a uniform sample of the geometric workspace of P (``n_geometric``
        draws in the box of the feasible samples, plus 20 mm) is checked by
        the multibody model in every interference model (one solve each);
    (c) per point P and U, both sets on one voxel grid of :data:`VOXEL_MM`
        shared by the models, with voxel faces on the table plane and on
        x = d2 - D2 (the forward one refined on the multibody model,
        :func:`refine_occupancies`), their IoU, voxel counts and Hausdorff
        distance with its place.

    The jobs (one per tool for (a) and (b), one per tool and point for (c)) run over ``workers``
    forked processes; ``gm``: the geometric model to classify with (default one of ``p``).

    Returns:
        Per model, (the ``compare.json`` object (docs/cli.md), the
        disagreeing points per tool with their causes and the grids).
    """
    runs, first = _load_runs(run_dirs)
    tools = first["tools_mm"]
    _set_context(p, runs, first, tol_mm, n_geometric, gm)
    jobs = [("grid", t, point) for t in range(len(tools)) for point in ("P", "U")]
    jobs += [("points", t) for t in range(len(tools))]
    try:
        done = _run_jobs(jobs, workers, progress)
    finally:
        _CONTEXT.clear()
    geo_vol = {(r["tool_mm"], r["point"]): r["volume_m3"] for r in geo_summary["results"]}
    deviated = bool(getattr(p, "deviated", False))
    out = {}
    for m, run in runs.items():
        results, disagreements = [], {}
        for t, tool in enumerate(tools):
            pts = done[("points", t)][m]
            causes: dict[str, int] = {}
            for cause in pts["causes_s"] + pts["causes_g"]:
                causes[cause] = causes.get(cause, 0) + 1
            disagreements[tool] = _disagreements(pts)
            for point in ("P", "U"):
                g = done[("grid", t, point)][m]
                disagreements[tool]["grids"][point] = (g.pop("occupancy"), g.pop("geometric_occupancy"))
                res_s = next(r for r in run["summary"]["results"] if r["tool_mm"] == tool and r["point"] == point)
                results.append(_result_row(tool, point, res_s["volume_m3"], geo_vol.get((tool, point)), g, pts, causes))
        out[m] = (_compare_json(m, tol_mm, deviated, results), disagreements)
    return out


def _load_runs(run_dirs: dict) -> tuple[dict, dict]:
    """Read the sampling runs to compare: per model its signature, summary, constraint names, plan and data.

    Returns:
        ``(runs, first)``: per interference model its run, and the first run's signature (``run.json``).

    Raises:
        ValueError: the runs differ in their tools or ignored constraints.
    """
    runs = {}
    for m, run_dir in run_dirs.items():
        run_dir = Path(run_dir)
        sig = json.loads((run_dir / "run.json").read_text())
        summary = json.loads((run_dir / "summary.json").read_text())
        plan = sampling.Plan(**{**{"step_mm": math.nan, "n_per_axis": 0}, **sig["plan"]})
        runs[m] = {
            "sig": sig,
            "summary": summary,
            "names": summary["constraints"],
            "plan": plan,
            "data": sampling.load(run_dir),
        }
    first = next(iter(runs.values()))["sig"]
    for m, run in runs.items():
        if run["sig"]["tools_mm"] != first["tools_mm"] or run["sig"]["ignore"] != first["ignore"]:
            raise ValueError(f"the {m} run has other tools or ignored constraints than the first run")
    return runs, first


def _set_context(p: Params, runs: dict, first: dict, tol_mm: float, n_geometric: int, gm=None) -> None:
    """Set what the comparison's jobs read (:data:`_CONTEXT`, inherited by the forked workers).

    Args:
        p: the model.
        runs: per interference model its loaded run (:func:`_load_runs`).
        first: the first run's signature (its tools, mm, and ignored constraints).
        tol_mm: width of the boundary band, mm.
        n_geometric: random points of the geometric workspace to judge.
        gm: the geometric model (default a new one).
    """
    if gm is None:
        gm = geometric.GeometricModel(p)
        # every job of a worker classifies the same range of tilts: keep all their joint regions (the model's own
        # cache empties itself past 20 000 regions, and a voxel grid needs about 24 000)
        gm._platform_cache = _KeptCache()
    _CONTEXT.clear()
    _CONTEXT.update(
        {
            "p": p,
            "gm": gm,
            "checker": Checker(closure.build(p)),
            "runs": runs,
            "tools": first["tools_mm"],
            "ignore": tuple(first["ignore"]),
            "tol_mm": tol_mm,
            "n_geometric": n_geometric,
        }
    )


def _run_jobs(jobs: list, workers: int, progress) -> dict:
    """Run the comparison's jobs (:func:`_run_job`) in this process or over ``workers`` forked processes.

    Returns:
        per job its result.
    """
    done: dict = {}
    if workers <= 1:
        for k, job in enumerate(jobs):
            done[job] = _run_job(job)[1]
            if progress:
                progress(k + 1, len(jobs))
    else:
        with worker_pool(min(workers, len(jobs))) as pool:
            for k, (job, result, _) in enumerate(pool.imap_unordered(_run_job, jobs)):
                done[job] = result
                if progress:
                    progress(k + 1, len(jobs))
    return done


def _disagreements(pts: dict) -> dict:
    """One tool's points in one set only (mm) with their causes; its ``grids`` are filled per point afterwards."""
    return {
        "only_sampled": pts["only_s"],
        "only_sampled_causes": np.array(pts["causes_s"]),
        "only_geometric": pts["only_g"],
        "only_geometric_causes": np.array(pts["causes_g"]),
        "grids": {},
    }


def _result_row(tool: float, point: str, volume_sampled, volume_geometric, g: dict, pts: dict, causes: dict) -> dict:
    """One result of ``compare.json``: one tool length (mm) and point, volumes (m^3), IoU, Hausdorff (mm), counts.

    Args:
        tool: tool length l_u, mm.
        point: ``"P"`` or ``"U"``.
        volume_sampled: the sampled volume, m^3.
        volume_geometric: the geometric method's volume, m^3 (None: not computed).
        g: the grid job's result for this tool, point and model (its occupancies taken out).
        pts: the points job's result for this tool and model.
        causes: per cause its count.
    """
    return {
        "tool_mm": tool,
        "point": point,
        "volume_sampled_m3": volume_sampled,
        "volume_geometric_m3": volume_geometric,
        "iou": g["iou"],
        "hausdorff_mm": g["hausdorff_mm"],
        "agree": pts["agree_sampled"] + pts["agree_geometric"],
        "agree_sampled": pts["agree_sampled"],
        "agree_geometric": pts["agree_geometric"],
        "only_sampled": len(pts["only_s"]),
        "only_geometric": len(pts["only_g"]),
        "sampled_poses": pts["sampled"],
        "geometric_points": pts["geometric"],
        "causes": dict(sorted(causes.items(), key=lambda kv: (-kv[1], kv[0]))),
        "voxel_mm": VOXEL_MM,
        **{k: v for k, v in g.items() if k not in ("iou", "hausdorff_mm")},
    }


def _compare_json(collisions: str, tol_mm: float, deviated: bool, results: list[dict]) -> dict:
    """The ``compare.json`` object of one interference model (docs/cli.md); ``tol_mm`` the boundary band, mm."""
    return {
        "collisions": collisions,
        "tolerance_mm": tol_mm,
        "machine": "as built" if deviated else "ideal",
        "geometric_method": "ideal geometry (the paper's method has no per-element errors)",
        "note": (
            "the multibody side is the machine as built, the geometric method the ideal machine: the "
            "difference between the two includes the effect of the manufacturing errors"
            if deviated
            else "both methods describe the same ideal machine"
        ),
        "cause_meanings": CAUSES,
        "results": results,
    }


def compare_run(p: Params, run_dir, geo_summary: dict, collisions: str, **options) -> tuple[dict, dict]:
    """Compare one ``verne-mb sample`` output with the geometric method (:func:`compare_runs` for one run).

    ``options`` are :func:`compare_runs`'s (``n_geometric``, ``tol_mm``,
    ``workers``, ``progress``). Returns the ``compare.json`` object
    (docs/cli.md) with, per result, the counts, volumes, IoU, Hausdorff
    distance (``None`` when a set is empty) and causes, and the disagreeing
    points.
    """
    return compare_runs(p, {collisions: run_dir}, geo_summary, **options)[collisions]

"""Forward sampling of the multibody model against the paper's geometric method.

Per tool length and point (P, tool tip U):

* every feasible forward sample is classified by the geometric method, and
  every point of a uniform sample of the geometric workspace is checked by
  the multibody model (closed-form inverse kinematics to rho, then the full
  verdict): counts of agreement and of points in one set only;
* both volumes; intersection over union on a common voxel grid; the
  Hausdorff distance between the two boundaries (mm);
* every disagreeing point attributed to a cause (:data:`CAUSES`): a
  constraint that one side applies and the other does not, or applies in
  another form; ``discretisation`` when the point lies within ``tol_mm``
  of the other side's boundary; anything else is counted as
  ``unexplained: ...``, never dropped.

Lengths in mm, volumes in m^3.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import shapely
from scipy.ndimage import binary_dilation
from scipy.spatial import cKDTree

from verne_mb.geometric import method as geometric
from verne_mb.kinematics import analytic, closure, inverse
from verne_mb.model.params import Params
from verne_mb.verdict.checker import Checker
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
        plat = np.array(
            [bool(shapely.contains_xy(gm.platform_shape(rod, ai), hxi, hyi)) for ai, hxi, hyi in zip(a, hx, hy)]
        )
        mark(~plat, f"rod{rod}_platform")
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


def multibody_inside(checker, P: np.ndarray, tool_mm: float, collisions: str, ignore=(), d_pu_mm: float = 0.0):
    """The multibody verdict at task-space points (N, 3), mm.

    The machine's strokes of the points
    (:func:`verne_mb.kinematics.inverse.strokes_of_many_points`: the closed
    form on the ideal machine, the as-built geometry otherwise), then
    :meth:`verne_mb.verdict.checker.Checker.check_batch`. The points are P,
    or with ``d_pu_mm`` > 0 the tool tip ``d_pu_mm`` below P. Returns
    (feasible, violations); a point with no working-mode sliders is
    ``unreachable``.
    """
    p = checker.machine.params
    rho, ok = inverse.strokes_of_many_points(p, P, d_pu_mm)
    feasible = np.zeros(len(P), dtype=bool)
    violations = [["unreachable"] for _ in range(len(P))]
    idx = np.flatnonzero(ok)
    if len(idx):
        bv = checker.check_batch(rho[idx], tool_mm, collisions)
        keep = [k for k, n in enumerate(bv.names) if n not in ignore]
        feasible[idx] = bv.state.closed & ~bv.violated[:, keep].any(axis=1)
        for j, i in enumerate(idx):
            violations[i] = bv.violations(j)
    return feasible, violations


def _boundary_points(occ: volumes.Occupancy) -> np.ndarray:
    g = np.pad(occ.grid, 1)
    inner = g[1:-1, 1:-1, 1:-1]
    neighbours_all = np.ones_like(inner)
    for axis in range(3):
        for s in (1, -1):
            neighbours_all &= np.roll(g, s, axis=axis)[1:-1, 1:-1, 1:-1]
    edge = inner & ~neighbours_all
    return occ.origin_mm + np.argwhere(edge) * occ.voxel_mm


def hausdorff_mm(a: volumes.Occupancy, b: volumes.Occupancy) -> float:
    """Hausdorff distance (mm) between the boundary voxels of two occupancies (inf if one is empty)."""
    pa, pb = _boundary_points(a), _boundary_points(b)
    if len(pa) == 0 or len(pb) == 0:
        return math.inf
    return float(max(cKDTree(pb).query(pa)[0].max(), cKDTree(pa).query(pb)[0].max()))


def geometric_occupancy(gm, like: volumes.Occupancy, point: str, tool_mm: float) -> volumes.Occupancy:
    """The geometric workspace on the voxel grid of ``like``.

    Voxel centres are classified column by column; for U the column's P
    follows from Eq. 17 (:func:`verne_mb.kinematics.analytic.platform_of_tool_tip`).
    """
    nx, ny, nz = like.grid.shape
    ax = [like.origin_mm[i] + np.arange(n) * like.voxel_mm for i, n in enumerate((nx, ny, nz))]
    X, Y = np.meshgrid(ax[0], ax[1], indexing="ij")
    x, y = X.ravel(), Y.ravel()
    Z = np.broadcast_to(ax[2], (len(x), nz))
    if point == "U":  # alpha, and so P_y, depend on the column only
        d_pu = gm.p.l_p1 + tool_mm
        P, _, _ = analytic.platform_of_tool_tip(np.c_[x, y, np.zeros_like(x)], d_pu, gm.p)
        y_p = P[:, 1]
        lift = -P[:, 2]  # = d_pu cos(alpha) of the column
        Z = ax[2][None, :] - lift[:, None]
        bad = ~np.isfinite(y_p)
        y = np.where(bad, 1e9, y_p)  # far outside: classified out
    inside = geometric.classify_columns(gm, x, y, Z, tool_mm)
    return volumes.Occupancy(like.origin_mm, like.voxel_mm, inside.reshape(nx, ny, nz))


def refine_occupancy(
    checker, occ: volumes.Occupancy, point: str, tool_mm: float, collisions: str, ignore=(), width: int = 1
) -> volumes.Occupancy:
    """The forward set on the voxel grid, exact where it matters.

    Voxels within ``width`` voxels of its boundary (where the nearest
    forward sample's verdict may be up to a sample cell off) are classified
    by the multibody verdict at their centre; the others keep the nearest
    forward sample's verdict.
    """
    edge = np.zeros(occ.grid.shape, dtype=bool)
    for axis in range(3):
        for s in (1, -1):
            edge |= occ.grid != np.roll(occ.grid, s, axis=axis)
    band = binary_dilation(edge, iterations=max(0, width - 1)) if width > 1 else edge
    idx = np.argwhere(band)
    pts = occ.origin_mm + idx * occ.voxel_mm
    d_pu = checker.machine.params.l_p1 + tool_mm if point == "U" else 0.0
    inside, _ = multibody_inside(checker, pts, tool_mm, collisions, ignore, d_pu)
    grid = occ.grid.copy()
    grid[tuple(idx.T)] = inside
    return volumes.Occupancy(occ.origin_mm, occ.voxel_mm, grid)


def _finite_or_none(v: float) -> float | None:
    return v if math.isfinite(v) else None


def compare_run(
    p: Params,
    run_dir,
    geo_summary: dict,
    collisions: str,
    *,
    n_geometric: int = 20000,
    tol_mm: float = 0.5,
    progress=None,
) -> dict:
    """Compare a ``verne-mb sample`` output with the geometric method.

    Returns the ``compare.json`` object (docs/cli.md) with, per result,
    the counts, volumes, IoU, Hausdorff distance (``None`` when a set is
    empty) and causes.
    """
    run_dir = Path(run_dir)
    sig = json.loads((run_dir / "run.json").read_text())
    summary = json.loads((run_dir / "summary.json").read_text())
    names, ignore, tools = summary["constraints"], tuple(sig["ignore"]), sig["tools_mm"]
    plan = sampling.Plan(**{**{"step_mm": math.nan, "n_per_axis": 0}, **sig["plan"]})
    data = sampling.load(run_dir)
    gm = geometric.GeometricModel(p)
    checker = Checker(closure.build(p))
    geo_vol = {(r["tool_mm"], r["point"]): r["volume_m3"] for r in geo_summary["results"]}
    results = []
    disagreements: dict = {}
    for t, tool in enumerate(tools):
        feas = volumes.feasible_mask(data, t, names, ignore)
        P = data["pose"][feas, :3]
        # (a) every feasible forward sample, classified by the geometric method
        g_in, _ = geometric.classify(gm, P[:, 0], P[:, 1], P[:, 2], tool)
        only_s = np.flatnonzero(~g_in)
        near_s = _near_boundary_geometric(gm, *P[only_s].T, tool, g_in[only_s], tol_mm)
        fails = explain_geometric(gm, *P[only_s].T, tool) if len(only_s) else []
        causes_s = [_cause_only_sampled(f, nr, collisions) for f, nr in zip(fails, near_s)]
        # (b) a uniform sample of the geometric workspace, checked by the multibody model
        lo, hi = P.min(axis=0) - 20.0, P.max(axis=0) + 20.0
        G = geometric_sample(gm, lo, hi, tool, n_geometric, seed=t)
        m_in, viol = multibody_inside(checker, G, tool, collisions, ignore)
        only_g = np.flatnonzero(~m_in)
        near_g = np.zeros(len(only_g), dtype=bool)
        for d in np.eye(3) * tol_mm:  # does a small move make the multibody verdict feasible?
            for s in (1, -1):
                moved, _ = multibody_inside(checker, G[only_g] + s * d, tool, collisions, ignore)
                near_g |= moved
        causes_g = [_cause_only_geometric(viol[i], nr, collisions) for i, nr in zip(only_g, near_g)]
        causes: dict[str, int] = {}
        for c in causes_s + causes_g:
            causes[c] = causes.get(c, 0) + 1
        disagreements[tool] = {
            "only_sampled": P[only_s],
            "only_sampled_causes": np.array(causes_s),
            "only_geometric": G[only_g],
            "only_geometric_causes": np.array(causes_g),
        }
        grids: dict = {}
        for point in ("P", "U"):
            d_pu = p.l_p1 + tool
            # the common grid has a voxel face on the table plane both methods
            # bound the set with (z_P = z_table - d_pu at alpha = 0; z_U = z_table),
            # so that no voxel straddles it
            z_face = p.z_table - (d_pu if point == "P" else 0.0)
            occ_s = volumes.occupancy(p, plan, data, feas, point, d_pu, 8.0, z_face)
            occ_g = geometric_occupancy(gm, occ_s, point, tool)
            # a sample cell (plan step) maps to about as much task space: cover it
            width = max(1, math.ceil(0.6 * (plan.step_mm if plan.mode == "grid" else 10.0) / 8.0))
            occ_s = refine_occupancy(checker, occ_s, point, tool, collisions, ignore, width)
            grids[point] = (occ_s, occ_g)
            inter = (occ_s.grid & occ_g.grid).sum()
            union = (occ_s.grid | occ_g.grid).sum()
            res_s = next(r for r in summary["results"] if r["tool_mm"] == tool and r["point"] == point)
            results.append(
                {
                    "tool_mm": tool,
                    "point": point,
                    "volume_sampled_m3": res_s["volume_m3"],
                    "volume_geometric_m3": geo_vol.get((tool, point)),
                    "iou": float(inter / union) if union else 1.0,
                    "hausdorff_mm": _finite_or_none(hausdorff_mm(occ_s, occ_g)),
                    "agree": int(g_in.sum()) + int(m_in.sum()),
                    "agree_sampled": int(g_in.sum()),
                    "agree_geometric": int(m_in.sum()),
                    "only_sampled": int(len(only_s)),
                    "only_geometric": int(len(only_g)),
                    "causes": dict(causes),
                    "voxel_mm": 8.0,
                }
            )
        disagreements[tool]["grids"] = grids
        if progress:
            progress(t + 1, len(tools))
    deviated = bool(getattr(p, "deviated", False))
    return {
        "collisions": collisions,
        "tolerance_mm": tol_mm,
        "machine": "as built" if deviated else "ideal",
        "geometric_method": "ideal geometry (the paper's method has no per-element errors)",
        "note": (
            "the multibody side is the machine as built, the geometric method the ideal machine: the difference "
            "between the two includes the effect of the manufacturing errors"
            if deviated
            else "both methods describe the same ideal machine"
        ),
        "cause_meanings": CAUSES,
        "results": results,
    }, disagreements

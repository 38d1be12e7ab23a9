"""Workspace volumes of a sampled run: two independent estimators and the voxel grids.

Lengths in mm and angles in degrees in the arrays, volumes in m^3; points are
in the machine frame of the paper (z down).

1. Change of variables rho -> X (X = P, the platform centre, or U, the tool
   tip): ``V = sum over feasible samples of |det dX/drho| * w``, with w the
   sample's share of the stroke box and ``dX/drho`` from the closure Jacobian
   (implicit-function theorem, the platform tangents of a chunk file). Its
   standard error comes from the samples' spread (random plans) or from the
   eight interleaved half-resolution sub-grids (grid plans). On a grid plan
   the cells the feasibility boundary cuts are corrected
   (:class:`BoundaryCorrection`, from the crossings that
   :mod:`verne_mb.workspace.boundary` locates on the multibody model): the
   plain estimate's error is of first order in the grid step, the
   corrected one's of second order, with an uncertainty that bounds it.
2. Task-space voxels: a voxel counts when its centre maps, by the closed-form
   inverse kinematics, to slider positions whose sample is feasible. The same
   grid (:class:`Occupancy`) is what the surfaces and the comparison with the
   geometric method are built from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.ndimage import maximum_filter, uniform_filter
from scipy.spatial import cKDTree

from verne_mb.exceptions import InputError
from verne_mb.kinematics import analytic, inverse
from verne_mb.model.params import Params
from verne_mb.rotations import z_axes_from_rpy
from verne_mb.workspace.plan import Plan

_MM = 1e-3

#: Voxel sizes accepted, mm. Below the minimum the grids of one run (one per
#: tool length and point, kept for the surfaces) over a workspace some
#: 0.7 m across take gigabytes; above the maximum fewer than about six
#: voxels span the workspace and the estimate says nothing.
MIN_VOXEL_MM, MAX_VOXEL_MM = 2.0, 100.0


def check_voxel(voxel_mm: float) -> float:
    """Return ``voxel_mm`` if it is a usable voxel size, else raise.

    Raises:
        InputError: not within [MIN_VOXEL_MM, MAX_VOXEL_MM] (the message names ``voxel_mm``).
    """
    if not MIN_VOXEL_MM <= voxel_mm <= MAX_VOXEL_MM:
        raise InputError(
            f"expected a voxel size from {MIN_VOXEL_MM:g} to {MAX_VOXEL_MM:g} mm, got {voxel_mm:g}",
            parameter="voxel_mm",
            value=voxel_mm,
        )
    return float(voxel_mm)


def jacobian_det(tangent: np.ndarray, point: str, d_pu_mm: float) -> np.ndarray:
    """|det dX/drho| (N,) from the platform tangents (N, 6, 3); X = P or U.

    Args:
        tangent: per sample, the free flyer's velocity (v in m, omega in rad,
            platform frame) per unit slider velocity (m).
        point: ``"P"`` or ``"U"``.
        d_pu_mm: distance from P to the tool tip U along the platform z axis, mm.

    The world velocity of P is R v and that of U = P + R d_pu e_z is
    R (v + omega x d_pu e_z): the rotation R does not change the determinant.
    """
    lin, ang = tangent[:, :3, :], tangent[:, 3:, :]
    if point == "U":
        d = d_pu_mm * _MM
        lin = lin.copy()
        lin[:, 0, :] += d * ang[:, 1, :]  # (omega x e_z)_x = omega_y
        lin[:, 1, :] -= d * ang[:, 0, :]  # (omega x e_z)_y = -omega_x
    return np.abs(np.linalg.det(lin))


def feasible_mask(data, t: int, names, ignore) -> np.ndarray:
    """Feasible samples for tool number ``t``: closed, no violation outside ``ignore``.

    Args:
        data: the loaded chunks of a run (``sampling.load``).
        t: index of the tool length in the run's tools.
        names: the run's constraint names, in bit order.
        ignore: constraint names left out of feasibility.
    """
    keep_bits = sum(1 << k for k, n in enumerate(names) if n not in ignore)
    return data["closed"] & ((data["bits"][t] & keep_bits) == 0)


def points_of(data, point: str, d_pu_mm: float) -> np.ndarray:
    """P or the tool tip U (N, 3), mm, machine frame, of every sample (NaN where not closed).

    Args:
        data: the loaded chunks of a run; ``pose`` is (x, y, z mm, roll-pitch-yaw deg).
        point: ``"P"`` or ``"U"``.
        d_pu_mm: distance from P to U along the platform z axis, mm.
    """
    pose = data["pose"]
    P = pose[:, :3]
    if point == "P":
        return P
    a = np.radians(pose[:, 3:])
    return P + z_axes_from_rpy(a[:, 0], a[:, 1], a[:, 2]) * d_pu_mm


def standard_error(plan: Plan, f: np.ndarray, rho: np.ndarray) -> float:
    """Standard error (m^3) of the change-of-variables volume ``sum(w f)``.

    Args:
        plan: the run's plan (weights, grid).
        f: per sample, |det dX/drho| where feasible, else 0.
        rho: per sample, the slider triple, mm.

    Classical for random samples; for the grid, the spread of the 8
    interleaved half-resolution sub-grids. NaN for a single random sample.
    """
    w = plan.weight_m3
    if plan.mode == "random":
        return float(w * math.sqrt(len(f)) * f.std(ddof=1)) if len(f) > 1 else math.nan
    ijk = np.rint((rho - plan.rho_min) / plan.step_mm - 0.5).astype(int)
    cls = (ijk[:, 0] % 2) * 4 + (ijk[:, 1] % 2) * 2 + (ijk[:, 2] % 2)
    parts = np.array([8 * w * f[cls == c].sum() for c in range(8)])
    return float(parts.std(ddof=1) / math.sqrt(8))


@dataclass(frozen=True)
class Occupancy:
    """Task-space voxels classified feasible (see :func:`occupancy`).

    Attributes:
        origin_mm: centre of voxel (0, 0, 0), mm, machine frame.
        voxel_mm: voxel size, mm.
        grid: (nx, ny, nz) bool, True where the voxel centre is feasible.
    """

    origin_mm: np.ndarray
    voxel_mm: float
    grid: np.ndarray

    @property
    def volume_m3(self) -> float:
        """The occupied voxels' volume, m^3."""
        return float(self.grid.sum()) * (self.voxel_mm * _MM) ** 3


#: Spacing (mm) of the lattice on which a machine as built's strokes are solved exactly for the voxel
#: map; in between, its offset from the ideal closed form is interpolated (smooth: under 0.5 mm error
#: measured on the example machine, for offsets up to 12 mm).
_LATTICE_MM = 32.0
#: Voxels whose interpolated strokes lie within this (mm) of a change of verdict are solved exactly.
_EXACT_BAND_MM = 2.0
#: Most voxel centres solved exactly in one batch (the batch Newton holds about 2 kB per point: some 100 MB).
_EXACT_BATCH = 50_000


def _verdict_of_strokes(plan: Plan, feasible: np.ndarray, tree, rho: np.ndarray, distances: bool = False):
    """The feasibility of the sample cell (grid) or nearest sample (random) of strokes (M, 3), mm.

    With ``distances``, also the distance (M,), mm, to that nearest sample
    and its index (random plans; inf and -1 outside the stroke box and for grid plans).
    """
    with np.errstate(invalid="ignore"):
        inside = np.all((rho >= plan.rho_min) & (rho <= plan.rho_max), axis=1)
    out = np.zeros(len(rho), dtype=bool)
    nearest, index = np.full(len(rho), np.inf), np.full(len(rho), -1)
    r = rho[inside]
    if len(r) and plan.mode == "grid":
        ijk = np.clip(((r - plan.rho_min) / plan.step_mm).astype(int), 0, plan.n_per_axis - 1)
        out[inside] = feasible[np.ravel_multi_index(ijk.T, (plan.n_per_axis,) * 3)]
    elif len(r):
        nearest[inside], k = tree.query(r)
        out[inside], index[inside] = feasible[k], k
    return (out, nearest, index) if distances else out


class _Sides:
    """The feasible and the infeasible samples of a random plan, each in its own k-d tree (strokes, mm)."""

    def __init__(self, plan: Plan, feasible: np.ndarray, rho: np.ndarray):
        self.trees = {v: cKDTree(rho[feasible == v]) if np.any(feasible == v) else None for v in (True, False)}
        #: per sample, the distance (mm) to the nearest sample of the other verdict (inf: none)
        self.gap = np.full(len(rho), np.inf)
        for v in (True, False):
            self.gap[feasible == v] = self.distance(rho[feasible == v], not v)

    def distance(self, rho: np.ndarray, verdict: bool, bound=np.inf) -> np.ndarray:
        """Distance (M,), mm, from strokes (M, 3) to the nearest sample of ``verdict`` (inf: none within ``bound``)."""
        tree = self.trees[verdict]
        if tree is None or not len(rho):
            return np.full(len(rho), np.inf)
        return tree.query(rho, distance_upper_bound=bound)[0]


def _may_change(plan: Plan, sides: _Sides | None, rho: np.ndarray, column: np.ndarray, nearest: np.ndarray, index=None):
    """A superset of the strokes (M, 3) whose verdict a shift of :data:`_EXACT_BAND_MM` can change.

    Grid plans: every voxel (their verdict is a look-up). Random plans: a
    shift by b moves the nearest sample of either verdict by at most b, so
    the verdict (that of the nearest sample, or not feasible outside the
    stroke box) can change only where the nearest sample of the other
    verdict is within 2 b of the nearest one, or within b of a face of the box.
    ``nearest``: the distance (M,), mm, to the nearest sample (whose verdict is ``column``);
    ``index``, if given, that sample's index: where its own distance to the
    other verdict exceeds ``2 nearest + 2 b``, the triangle inequality puts
    the other verdict farther than ``nearest + 2 b`` without a search.
    """
    if sides is None:
        return np.ones(len(rho), dtype=bool)
    b = _EXACT_BAND_MM
    with np.errstate(invalid="ignore"):
        face = np.any((np.abs(rho - plan.rho_min) <= b) | (np.abs(rho - plan.rho_max) <= b), axis=1)
        inside = np.all((rho >= plan.rho_min) & (rho <= plan.rho_max), axis=1)
    out = face.copy()
    probe = np.flatnonzero(inside & ~face & np.all(np.isfinite(rho), axis=1))
    for verdict in (True, False):
        at = probe[column[probe] == verdict]
        if index is not None:
            at = at[sides.gap[index[at]] <= 2.0 * nearest[at] + 2.0 * b + 1e-6]
        if len(at):
            d_same = nearest[at]
            d_other = np.full(len(at), np.inf)
            lower = 0.0
            for upper in (4.0, 8.0, 16.0, 32.0, 64.0, np.inf):  # the bound prunes the search: one per bin
                k = np.flatnonzero((d_same >= lower) & (d_same < upper))
                lower = upper
                if len(k):
                    d_other[k] = sides.distance(rho[at[k]], not verdict, float(d_same[k].max()) + 2.0 * b + 1e-6)
            out[at] = d_other - d_same <= 2.0 * b + 1e-9
    return out


def _ideal_columns(p: Params, X, Y, point: str, d_pu_mm: float):
    """What the ideal closed form needs per voxel column (x, y): (P_y, alpha rad, valid, lift mm).

    alpha depends on (x, y) of P only (Eq. 5); for U, ``P_y = U_y + d_pu sin(alpha)``
    is a fixed point in the same column, and ``P_z = U_z - d_pu cos(alpha)``.
    """
    Py = np.array(Y, dtype=float)
    alpha, ok = analytic.alpha_rad_of_xy(X, Py, p)
    if point == "U":
        for _ in range(8):
            Py = Y + d_pu_mm * np.sin(alpha)
            alpha, ok = analytic.alpha_rad_of_xy(X, Py, p)
    lift = d_pu_mm * np.cos(alpha) if point == "U" else 0.0
    return Py, alpha, ok, lift


def _ideal_strokes(p: Params, X, columns, Z) -> np.ndarray:
    """Strokes (M, 3), mm, of voxel centres at heights Z on the ideal machine (NaN where out of reach)."""
    Py, alpha, ok, lift = columns
    rho = analytic.rho_of_pose(X, Py, Z - lift, alpha, p)
    return np.where(ok[:, None], rho, np.nan)


class _LayerField:
    """A field on a lattice (offsets (Lx, Ly, Lz, 3), mm), trilinear at the voxel centres of one layer.

    The voxel columns (x, y) are the same in every layer: their lattice
    cells and weights are found once, and a layer costs one interpolation
    in z of the lattice's planes and a bilinear one in x and y. NaN where
    any corner of the cell is NaN.
    """

    def __init__(self, lattice, values: np.ndarray, axes):
        self.z, self.values = lattice[2], values
        self.cells = [self._cell(lattice[a], axes[a]) for a in range(2)]

    @staticmethod
    def _cell(nodes: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The lower node index of each of ``x`` and its weight toward the upper node."""
        i = np.clip(np.searchsorted(nodes, x, side="right") - 1, 0, len(nodes) - 2)
        return i, (x - nodes[i]) / (nodes[i + 1] - nodes[i])

    def layer(self, z: float) -> np.ndarray:
        """The field (nx * ny, 3) at the voxel centres of the layer at height ``z``, mm, x-major."""
        (k,), (wz,) = self._cell(self.z, np.array([z]))
        plane = (1.0 - wz) * self.values[:, :, k] + wz * self.values[:, :, k + 1]
        (i, wx), (j, wy) = self.cells
        wx, wy = wx[:, None, None], wy[None, :, None]
        low = (1.0 - wy) * plane[i][:, j] + wy * plane[i][:, j + 1]
        high = (1.0 - wy) * plane[i + 1][:, j] + wy * plane[i + 1][:, j + 1]
        return ((1.0 - wx) * low + wx * high).reshape(-1, 3)


def _as_built_strokes(p: Params, axes, point: str, d_pu_mm: float):
    """A map voxel centres -> strokes of the machine as built, on the voxel grid ``axes``.

    The strokes are solved exactly (the six distance equations) on a lattice
    of :data:`_LATTICE_MM`; at a voxel the ideal closed form plus the lattice
    offset, trilinearly interpolated. Returns ``(approx, exact)``:
    ``approx(X, Y, columns, Z)`` the interpolated strokes of the voxel
    centres of one layer (X, Y every column of the grid, x-major; Z their
    height) and ``exact(X, Y, Z)`` the exact strokes of any centres.
    """
    d = d_pu_mm if point == "U" else 0.0
    ideal = p.ideal()
    lattice = [np.arange(a[0] - _LATTICE_MM, a[-1] + 2 * _LATTICE_MM, _LATTICE_MM) for a in axes]
    L = np.stack(np.meshgrid(*lattice, indexing="ij"), -1).reshape(-1, 3)
    built, ok = inverse.strokes_of_many_points(p, L, d)
    ideal_L = _ideal_strokes(ideal, L[:, 0], _ideal_columns(ideal, L[:, 0], L[:, 1], point, d), L[:, 2])
    offset = np.where(ok[:, None], built - ideal_L, np.nan)
    field = _LayerField(lattice, offset.reshape(*[len(a) for a in lattice], 3), axes)

    def approx(X, Y, columns, Z):
        return _ideal_strokes(ideal, X, columns, Z) + field.layer(float(Z[0]))

    def exact(X, Y, Z):
        return inverse.strokes_of_many_points(p, np.c_[X, Y, Z], d)[0]

    return approx, exact


def occupancy(
    p: Params,
    plan: Plan,
    data,
    feasible: np.ndarray,
    point: str,
    d_pu_mm: float,
    voxel_mm: float,
    z_face: float | None = None,
) -> Occupancy:
    """Task-space voxels whose centre is reachable by a feasible sample.

    A voxel of ``voxel_mm`` counts when its centre maps, by the machine's
    inverse kinematics, to slider positions whose sample cell (grid plan) or
    nearest sample (random plan) is feasible. On the ideal machine that map
    is the closed form (for U through Eq. 17 solved for P). On a machine as
    built it is the six distance equations of its per-element geometry
    (:func:`verne_mb.kinematics.inverse.strokes_of_many_points`), solved
    exactly on a 32 mm lattice and interpolated between (as an offset from
    the ideal closed form); every voxel whose interpolated strokes lie within
    2 mm of a change of verdict is solved exactly, all of them together (in
    batches of at most 50,000 points: one batch Newton per batch, whatever
    the number of z layers). The grid spans the feasible points plus three
    voxels on every side.

    Args:
        p: the model.
        plan: the run's plan.
        data: the run's loaded chunks.
        feasible: (N,) bool, the feasible samples.
        point: ``"P"`` or ``"U"``.
        d_pu_mm: distance from P to U, mm.
        voxel_mm: voxel size, mm.
        z_face: if given, a voxel face lies on this plane z = z_face, mm.
    """
    pts = points_of(data, point, d_pu_mm)[feasible]
    if len(pts) == 0:
        return Occupancy(np.zeros(3), voxel_mm, np.zeros((1, 1, 1), dtype=bool))
    lo = pts.min(axis=0) - 3 * voxel_mm
    hi = pts.max(axis=0) + 3 * voxel_mm
    if z_face is not None:
        lo[2] = z_face - math.ceil((z_face - lo[2]) / voxel_mm) * voxel_mm
    axes = [np.arange(a + voxel_mm / 2, b, voxel_mm) for a, b in zip(lo, hi)]
    tree = cKDTree(data["rho_mm"]) if plan.mode == "random" else None
    X, Y = np.meshgrid(axes[0], axes[1], indexing="ij")
    X, Y = X.ravel(), Y.ravel()
    columns = _ideal_columns(p.ideal(), X, Y, point, d_pu_mm)
    if not p.deviated:
        grid = np.zeros(tuple(len(a) for a in axes), dtype=bool)
        for iz, z in enumerate(axes[2]):
            rho = _ideal_strokes(p, X, columns, np.full(len(X), z))
            grid[:, :, iz] = _verdict_of_strokes(plan, feasible, tree, rho).reshape(len(axes[0]), len(axes[1]))
    else:
        grid = _as_built_occupancy(p, plan, data, feasible, tree, axes, X, Y, columns, point, d_pu_mm)
    return Occupancy(np.array([a[0] for a in axes]), voxel_mm, grid)


def _as_built_occupancy(p: Params, plan: Plan, data, feasible, tree, axes, X, Y, columns, point: str, d_pu_mm: float):
    """The occupancy grid of a machine as built (:func:`occupancy`): interpolated strokes, exact near a change."""
    grid = np.zeros(tuple(len(a) for a in axes), dtype=bool)
    approx, exact = _as_built_strokes(p, axes, point, d_pu_mm)
    shifts = _EXACT_BAND_MM * np.vstack([np.eye(3), -np.eye(3)])
    sides = _Sides(plan, feasible, data["rho_mm"]) if plan.mode == "random" else None
    unsure_cols, unsure_z = [], []
    for iz, z in enumerate(axes[2]):
        rho = approx(X, Y, columns, np.full(len(X), z))
        column, nearest, index = _verdict_of_strokes(plan, feasible, tree, rho, distances=True)
        # near a change of verdict (or where the lattice does not cover the voxel): solved exactly below
        unsure = ~np.all(np.isfinite(rho), axis=1)
        near = np.flatnonzero(_may_change(plan, sides, rho, column, nearest, index) & ~unsure)
        if len(near):  # the six shifts of every near voxel in one query
            moved = (rho[near][None] + shifts[:, None]).reshape(-1, 3)
            changed = _verdict_of_strokes(plan, feasible, tree, moved).reshape(len(shifts), -1) != column[near]
            unsure[near] |= changed.any(axis=0)
        idx = np.flatnonzero(unsure)
        unsure_cols.append(idx)
        unsure_z.append(np.full(len(idx), iz))
        grid[:, :, iz] = column.reshape(len(axes[0]), len(axes[1]))
    if unsure_cols:
        cols, izs = np.concatenate(unsure_cols), np.concatenate(unsure_z)
        # every voxel that needs an exact solve, together, in batches of at most _EXACT_BATCH points
        for start in range(0, len(cols), _EXACT_BATCH):
            c, k = cols[start : start + _EXACT_BATCH], izs[start : start + _EXACT_BATCH]
            verdict = _verdict_of_strokes(plan, feasible, tree, exact(X[c], Y[c], axes[2][k]))
            i, j = np.unravel_index(c, (len(axes[0]), len(axes[1])))
            grid[i, j, k] = verdict
    return grid


#: Cells (per side of a cube) of the neighbourhood whose crossings give the boundary's normal.
NORMAL_WINDOW = 5


def _window_sums(arrays: np.ndarray, size: int) -> np.ndarray:
    """Sums of each of ``arrays`` (k, n, n, n) over the cube of ``size`` cells centred on each cell (0 outside)."""
    return uniform_filter(arrays, (1, size, size, size), mode="constant") * size**3


def _boundary_normals(F: np.ndarray, T: np.ndarray, edges: list, x: list) -> list[np.ndarray]:
    """Per axis, the unit normal (E, 3) of the feasibility boundary at each crossing, pointing out of the set.

    Args:
        F: (n, n, n) bool, the verdicts of the cell centres.
        T: (3, n, n, n), the crossing on the edge from cell i to i + e_a, as a
            fraction of the edge; NaN where the two ends agree.
        edges: per axis, the lower cells of the crossings (``np.nonzero``).
        x: per axis, the positions of the grid's points (in any unit of length).

    The crossings whose lower cell lies in the cube of :data:`NORMAL_WINDOW`
    cells around a crossing's are fitted by a plane (least squares: the
    eigenvector of the smallest eigenvalue of their scatter). Its sign, and
    the normal itself where the fit is degenerate (fewer than four
    crossings, or all near one line), come from the sum of their outward
    edge directions, which on a plane is proportional to the normal (edges
    along axis a cross a plane of unit normal n once per h^2 / |n_a| of its
    area).
    """
    win = min(NORMAL_WINDOW, 2 * ((F.shape[0] - 1) // 2) + 1)
    grids = np.stack(np.meshgrid(*x, indexing="ij"))
    # per cell: count, sum of positions, sum of their products (upper triangle), sum of outward directions
    moments = np.zeros((13,) + F.shape)
    pairs = [(i, j) for i in range(3) for j in range(i, 3)]
    for a in range(3):
        cut = np.isfinite(T[a])
        pos = grids.copy()
        if len(x[a]) > 1:
            spacing = np.diff(x[a], append=x[a][-1]).reshape([-1 if b == a else 1 for b in range(3)])
            pos[a] += np.where(cut, T[a], 0.0) * spacing
        moments[0] += cut
        moments[1:4] += cut * pos
        for k, (i, j) in enumerate(pairs):
            moments[4 + k] += cut * pos[i] * pos[j]
        moments[10 + a] = np.where(cut, np.where(F, 1.0, -1.0), 0.0)  # +1: feasible at the lower end
    sums = _window_sums(moments, win)
    normals = []
    for a in range(3):
        at = sums[(slice(None),) + edges[a]].T  # (E, 13)
        k = np.maximum(at[:, 0], 1.0)
        mean = at[:, 1:4] / k[:, None]
        scatter = np.empty((len(k), 3, 3))
        for m, (i, j) in enumerate(pairs):
            scatter[:, i, j] = scatter[:, j, i] = at[:, 4 + m] / k - mean[:, i] * mean[:, j]
        lam, vec = np.linalg.eigh(scatter)
        fit = vec[:, :, 0]
        crude = at[:, 10:13]
        size = np.linalg.norm(crude, axis=1)
        good = (at[:, 0] >= 4) & (lam[:, 1] > 2.0 * np.maximum(lam[:, 0], 0.0))
        sign = np.where(np.einsum("ei,ei->e", fit, crude) < 0, -1.0, 1.0)
        nrm = np.full((len(k), 3), 1.0 / math.sqrt(3.0))  # no direction at all: the three axes weigh the same
        nrm[good] = fit[good] * sign[good, None]
        rough = ~good & (size > 0)
        nrm[rough] = crude[rough] / size[rough, None]
        normals.append(nrm)
    return normals


def _lines(n: int, parity: int | None) -> tuple[np.ndarray, np.ndarray]:
    """The points of one axis of a grid level, as fine cell indices, and the length (fine cells) each stands for.

    ``parity`` None: the fine grid (every cell, 1 each). 0 or 1: every other
    cell from that one (cells of 2), plus the first and last fine cells if
    the stride misses them, so that each level sees the stroke's ends as the
    fine grid does. Each point stands for the stroke up to half way to its
    neighbours (from the stroke's ends for the first and last).
    """
    if parity is None:
        sel = np.arange(n)
    else:
        sel = np.unique(np.r_[0, np.arange(parity, n, 2), n - 1])
    x = sel + 0.5
    bounds = np.r_[0.0, 0.5 * (x[1:] + x[:-1]), float(n)]
    return sel, bounds


@dataclass(frozen=True)
class _Cuts:
    """The crossings of one grid level, ready to weigh any integrand (see :func:`_cuts`).

    Lengths in fine cells. Attributes:
        points: per axis, the fine cell indices of the level's points.
        weight: the level's cells' shares of the stroke box (in fine cells), as a grid.
        end: per axis, flat index (in the level) of the feasible end of each crossing's edge.
        behind: per axis, flat index of the point behind that end (-1: none, or not feasible).
        gap: per axis, the distance to that point.
        d: per axis, the distance from the feasible end to the crossing.
        ahead: per axis, the end's cell's extent toward the crossing; back: away from it.
        factor: per axis, the weight n_a^2 times the line's cross-section.
        crossings: the number of crossings.
    """

    points: list
    weight: np.ndarray
    end: list
    behind: list
    gap: list
    d: list
    ahead: list
    back: list
    factor: list
    crossings: int


def _sub_grid_crossings(T: np.ndarray, points: list, a: int) -> np.ndarray:
    """Crossings along axis ``a`` of the sub-grid of fine cells ``points`` (3 index arrays), from the fine ones ``T``.

    A sub-grid edge of one fine edge keeps its crossing; of two, the one
    crossing of either half (``0.5 t`` or ``0.5 (1 + t)``), NaN when both or
    neither cross. Fractions of the sub-grid edge from its lower cell.
    """
    n = T.shape[1]
    Ts = np.full(tuple(len(sel) for sel in points), np.nan)
    sel = points[a]
    if len(sel) < 2:
        return Ts
    step = np.diff(sel)  # 1 or 2 fine edges
    shape = [1, 1, 1]
    shape[a] = len(step)
    step = step.reshape(shape)
    first = T[a][np.ix_(*[sel[:-1] if b == a else points[b] for b in range(3)])]
    second = T[a][np.ix_(*[np.minimum(sel[:-1] + 1, n - 1) if b == a else points[b] for b in range(3)])]
    one, two = np.isfinite(first), np.isfinite(second)
    with np.errstate(invalid="ignore"):
        ts = np.where(
            step == 1, first, np.where(one & ~two, 0.5 * first, np.where(two & ~one, 0.5 * (1.0 + second), np.nan))
        )
    Ts[tuple(slice(0, len(sel) - 1) if b == a else slice(None) for b in range(3))] = ts
    return Ts


def _cuts(F: np.ndarray, T: np.ndarray, parity=None) -> _Cuts:
    """The geometry of the boundary correction on the fine grid (``parity`` None) or one of its 8 sub-grids.

    Args:
        F: (n, n, n) bool, the fine grid's verdicts.
        T: (3, n, n, n), its crossings (fractions of an edge from the lower cell, NaN where the ends agree).
        parity: offsets (3 ints, 0 or 1) of the sub-grid of every other cell (cells of 2h, :func:`_lines`).

    A sub-grid edge of two fine edges has, when its ends differ, exactly one
    fine crossing, which is its own; two crossings inside it (ends alike)
    are not seen, as a grid of 2h would not see them.
    """
    n = F.shape[0]
    lines = [_lines(n, None if parity is None else parity[a]) for a in range(3)]
    points = [sel for sel, _ in lines]
    Fs = F[np.ix_(*points)]
    length = [np.diff(bounds) for _, bounds in lines]
    weight = length[0][:, None, None] * length[1][None, :, None] * length[2][None, None, :]
    Ts = np.stack([_sub_grid_crossings(T, points, a) for a in range(3)])
    edges = [np.nonzero(np.isfinite(Ts[a])) for a in range(3)]
    normals = _boundary_normals(Fs, Ts, edges, [sel + 0.5 for sel in points])
    end, behind, gap, d, ahead, back, factor = [], [], [], [], [], [], []
    for a in range(3):
        x, bounds = points[a] + 0.5, lines[a][1]
        lower = np.stack(edges[a], axis=1)
        k = lower[:, a]
        span = x[np.minimum(k + 1, len(x) - 1)] - x[k]
        t = Ts[a][edges[a]]
        low = Fs[edges[a]]  # the feasible end is the lower one
        c = np.where(low, k, k + 1)
        b = np.where(low, c - 1, c + 1)
        has = (b >= 0) & (b < len(x))
        bc = np.clip(b, 0, len(x) - 1)
        at_c, at_b = lower.copy(), lower.copy()
        at_c[:, a], at_b[:, a] = c, bc
        has &= Fs[tuple(at_b.T)]
        end.append(np.ravel_multi_index(tuple(at_c.T), Fs.shape))
        behind.append(np.where(has, np.ravel_multi_index(tuple(at_b.T), Fs.shape), -1))
        gap.append(np.abs(x[bc] - x[c]))
        d.append(np.where(low, t, 1.0 - t) * span)
        ahead.append(np.where(low, bounds[c + 1] - x[c], x[c] - bounds[c]))
        back.append(np.where(low, x[c] - bounds[c], bounds[np.minimum(c + 1, len(x))] - x[c]))
        section = np.prod([length[o][lower[:, o]] for o in range(3) if o != a], axis=0)
        factor.append(normals[a][:, a] ** 2 * section)
    return _Cuts(points, weight, end, behind, gap, d, ahead, back, factor, sum(len(e[0]) for e in edges))


def _corrected(cuts: _Cuts, f: np.ndarray, w_m3: float, tol: float) -> tuple[float, float]:
    """The boundary-corrected change-of-variables volume on one grid level, and the bisection's share of its error.

    Args:
        cuts: the level's crossings (:func:`_cuts`).
        f: (n, n, n) on the fine grid, |det dX/drho| where feasible, else 0.
        w_m3: the volume of a fine cell, m^3 of slider space.
        tol: half the bisection bracket, in fine cells.

    Returns:
        (volume, standard deviation from the bisection), m^3.

    The midpoint rule ``w sum f`` counts a cell whole or not at all. Along a
    line of cells parallel to axis a, the integral of f over the feasible
    part is known much better: the feasible cell whose centre lies at a
    distance D from a crossing, and whose cell reaches s toward it and s'
    away from it, stands for ``f (s' + D) + g (D^2 - s'^2) / 2`` instead of
    ``f (s' + s)``, with f linear along the line (slope g from the point
    behind when that one is feasible, never below 0 at the crossing). Summed
    over the lines of one axis this is a midpoint rule over the other two
    axes of exact integrals along the lines: exact on any planar piece of
    boundary whose normal n has n_a != 0, but of first order where the
    boundary runs along the lines (n_a -> 0: the length jumps from line to
    line). Each crossing's correction is therefore weighted by n_a^2 (n the
    local normal, :func:`_boundary_normals`), which sums to 1 over the three
    axes: exact on planes, the boundary's curvature and edges left at second
    order in h. The crossing lies within ``+-tol`` of the bracket's
    midpoint, taken as uniform (variance ``tol^2 / 3`` per crossing, independent).
    """
    fs = f[np.ix_(*cuts.points)]
    flat = fs.ravel()
    total = float((cuts.weight * fs).sum())
    var = 0.0
    for a in range(3):
        if not len(cuts.end[a]):
            continue
        fc = flat[cuts.end[a]]
        has = cuts.behind[a] >= 0
        g = np.zeros(len(fc))
        g[has] = (fc[has] - flat[cuts.behind[a][has]]) / cuts.gap[a][has]
        D, s, s_back = cuts.d[a], cuts.ahead[a], cuts.back[a]
        g = np.maximum(g, -fc / D)  # f stays >= 0 up to the crossing
        total += float((cuts.factor[a] * (fc * (D - s) + 0.5 * g * (D * D - s_back * s_back))).sum())
        var += float(((cuts.factor[a] * (fc + g * D) * tol) ** 2).sum()) / 3.0
    return w_m3 * total, w_m3 * math.sqrt(var)


class BoundaryCorrection:
    """The boundary correction of one tool length on a grid plan, for any point's volume (P or U).

    Args:
        plan: the run's grid plan.
        feasible: (N,) bool, the feasible samples of this tool length.
        crossings: this tool length's crossings (:func:`verne_mb.workspace.boundary.locate`).
    """

    def __init__(self, plan: Plan, feasible: np.ndarray, crossings):
        n = plan.n_per_axis
        F, T = feasible.reshape(n, n, n), crossings.dense(n)
        self.plan, self.tol = plan, crossings.tol
        self.fine = _cuts(F, T)
        self.subgrids = [_cuts(F, T, (i, j, k)) for i in (0, 1) for j in (0, 1) for k in (0, 1)]
        self.faces = _face_border(F)

    def estimate(self, det: np.ndarray) -> dict:
        """The corrected volume and its uncertainty, m^3, for ``det`` (N,): |det dX/drho| where feasible, else 0.

        The uncertainty adds in quadrature: the spread of the same estimate
        on the 8 interleaved sub-grids of cells 2h (the standard error of
        their mean); the difference between that mean (the estimate at 2h)
        and the estimate at h (the whole error at h if the estimate were of
        first order; it is of second order, so this bounds it with room);
        the bisection tolerance; the half cells between the outermost centres
        and the stroke's ends, which no level sees into (:func:`_face_border`).

        Returns:
            ``volume_m3``, ``volume_stderr_m3`` and, under ``boundary``, the parts.
        """
        plan = self.plan
        n, w = plan.n_per_axis, plan.weight_m3
        f = det.reshape(n, n, n)
        fine, bisection = _corrected(self.fine, f, w, self.tol)
        parts = np.array([_corrected(c, f, w, self.tol)[0] for c in self.subgrids])
        coarse = float(parts.mean())
        subgrids = float(parts.std(ddof=1) / math.sqrt(8))
        resolution = abs(coarse - fine)
        near = 0.5 * maximum_filter(f, size=3, mode="nearest")  # half a cell of the largest f around
        faces = w * math.sqrt(sum(float((near[m] ** 2).sum()) for m in self.faces) / 3.0)
        parts_m3 = {"subgrids": subgrids, "resolution": resolution, "bisection": bisection, "faces": faces}
        return {
            "volume_m3": fine,
            "volume_stderr_m3": math.sqrt(sum(v * v for v in parts_m3.values())),
            "boundary": {
                "crossings": self.fine.crossings,
                "bisection_tolerance_mm": self.tol * plan.step_mm,
                "volume_half_resolution_m3": coarse,
                "uncertainty_m3": parts_m3,
            },
        }


def _face_border(F: np.ndarray) -> list[np.ndarray]:
    """Cells on the faces of the stroke box where the boundary meets the face, as masks (n, n, n), one per face.

    Between the outermost cell centre and the stroke's end lies half a cell
    that every grid level judges by that centre: a boundary crossing it is
    not seen. It can only be where the boundary meets the face, i.e. at face
    cells whose verdict differs from a neighbour's on the face or from the
    next cell inward. Each such half cell may be wrong by up to its whole
    volume times the largest f nearby; taken as uniform and independent
    (variance (f / 2)^2 / 3 in cells), this is the ``faces`` part of the uncertainty.
    """
    n = F.shape[0]
    masks = []
    for a in range(3):
        for end, inward in ((0, 1), (n - 1, n - 2)):
            if n < 2:
                continue
            layer = np.take(F, end, axis=a)
            differs = layer != np.take(F, inward, axis=a)
            for b in (0, 1):
                step = np.diff(layer, axis=b)
                lo = [slice(None)] * 2
                hi = [slice(None)] * 2
                lo[b], hi[b] = slice(0, -1), slice(1, None)
                differs[tuple(lo)] |= step
                differs[tuple(hi)] |= step
            mask = np.zeros_like(F)
            index = [slice(None)] * 3
            index[a] = end
            mask[tuple(index)] = differs
            masks.append(mask)
    return masks


def estimate(
    p: Params, plan: Plan, data, feasible: np.ndarray, point: str, d_pu_mm: float, voxel_mm: float,
    correction: BoundaryCorrection | None = None,
) -> tuple[dict, Occupancy]:  # fmt: skip
    """Both volume estimates of one point for one tool length.

    Args:
        p: the model.
        plan: the run's plan.
        data: the run's loaded chunks.
        feasible: (N,) bool, the feasible samples for this tool length.
        point: ``"P"`` or ``"U"``.
        d_pu_mm: distance from P to U, mm.
        voxel_mm: voxel size of the second estimate, mm.
        correction: for a grid plan, this tool length's
            :class:`BoundaryCorrection`: the volume is then the corrected one.

    Returns:
        ``({"volume_m3", "volume_stderr_m3", "volume_uncorrected_m3",
        "volume_uncorrected_stderr_m3", "volume_voxel_m3"[, "boundary"]},
        the voxel grid)``, volumes in m^3. Without crossings (random plans)
        the volume is the uncorrected one.
    """
    det = np.zeros(len(feasible))
    det[feasible] = jacobian_det(data["tangent"][feasible], point, d_pu_mm)
    occ = occupancy(p, plan, data, feasible, point, d_pu_mm, voxel_mm)
    plain = float(plan.weight_m3 * det.sum())
    plain_se = standard_error(plan, det, data["rho_mm"])
    out = {"volume_m3": plain, "volume_stderr_m3": plain_se}
    if correction is not None:
        out = correction.estimate(det)
    return {
        "volume_m3": out["volume_m3"],
        "volume_stderr_m3": out["volume_stderr_m3"],
        "volume_uncorrected_m3": plain,
        "volume_uncorrected_stderr_m3": plain_se,
        "volume_voxel_m3": occ.volume_m3,
        **({"boundary": out["boundary"]} if "boundary" in out else {}),
    }, occ

"""Workspace volumes of a sampled run: two independent estimators and the voxel grids.

Lengths in mm and angles in degrees in the arrays, volumes in m^3; points are
in the machine frame of the paper (z down).

1. Change of variables rho -> X (X = P, the platform centre, or U, the tool
   tip): ``V = sum over feasible samples of |det dX/drho| * w``, with w the
   sample's share of the stroke box and ``dX/drho`` from the closure Jacobian
   (implicit-function theorem, the platform tangents of a chunk file). Its
   standard error comes from the samples' spread (random plans) or from the
   eight interleaved half-resolution sub-grids (grid plans).
2. Task-space voxels: a voxel counts when its centre maps, by the closed-form
   inverse kinematics, to slider positions whose sample is feasible. The same
   grid (:class:`Occupancy`) is what the surfaces and the comparison with the
   geometric method are built from.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.interpolate import RegularGridInterpolator
from scipy.spatial import cKDTree

from verne_mb.exceptions import InputError
from verne_mb.kinematics import analytic, inverse
from verne_mb.kinematics.rotations import z_axes_from_rpy
from verne_mb.model.params import Params

if TYPE_CHECKING:  # sampling imports this module; the plan is only read here
    from verne_mb.workspace.sampling import Plan

_MM = 1e-3

#: Voxel sizes accepted, mm. Below the minimum the grids of one run (one per
#: tool length and point, kept for the surfaces) over a workspace some
#: 0.7 m across take gigabytes; above the maximum fewer than about six
#: voxels span the workspace and the estimate says nothing.
MIN_VOXEL_MM, MAX_VOXEL_MM = 2.0, 100.0


def check_voxel(voxel_mm: float) -> float:
    """Return ``voxel_mm`` if it is a usable voxel size, else raise.

    Raises:
        InputError: not within [MIN_VOXEL_MM, MAX_VOXEL_MM] (the message names ``--voxel``).
    """
    if not MIN_VOXEL_MM <= voxel_mm <= MAX_VOXEL_MM:
        raise InputError(
            f"--voxel: expected a voxel size from {MIN_VOXEL_MM:g} to {MAX_VOXEL_MM:g} mm, got {voxel_mm:g}"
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


@dataclass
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


def _verdict_of_strokes(plan: Plan, feasible: np.ndarray, tree, rho: np.ndarray) -> np.ndarray:
    """The feasibility of the sample cell (grid) or nearest sample (random) of strokes (M, 3), mm."""
    with np.errstate(invalid="ignore"):
        inside = np.all((rho >= plan.rho_min) & (rho <= plan.rho_max), axis=1)
    out = np.zeros(len(rho), dtype=bool)
    r = rho[inside]
    if len(r) == 0:
        return out
    if plan.mode == "grid":
        ijk = np.clip(((r - plan.rho_min) / plan.step_mm).astype(int), 0, plan.n_per_axis - 1)
        out[inside] = feasible[np.ravel_multi_index(ijk.T, (plan.n_per_axis,) * 3)]
    else:
        out[inside] = feasible[tree.query(r)[1]]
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


def _as_built_strokes(p: Params, axes, point: str, d_pu_mm: float):
    """A map voxel centres -> strokes of the machine as built, on the voxel grid ``axes``.

    The strokes are solved exactly (the six distance equations) on a lattice
    of :data:`_LATTICE_MM`; at a voxel the ideal closed form plus the lattice
    offset, trilinearly interpolated. Returns ``(approx, exact)``: the
    interpolated strokes of given centres and a function giving the exact ones.
    """
    d = d_pu_mm if point == "U" else 0.0
    ideal = p.ideal()
    lattice = [np.arange(a[0] - _LATTICE_MM, a[-1] + 2 * _LATTICE_MM, _LATTICE_MM) for a in axes]
    L = np.stack(np.meshgrid(*lattice, indexing="ij"), -1).reshape(-1, 3)
    built, ok = inverse.strokes_of_many_points(p, L, d)
    ideal_L = _ideal_strokes(ideal, L[:, 0], _ideal_columns(ideal, L[:, 0], L[:, 1], point, d), L[:, 2])
    offset = np.where(ok[:, None], built - ideal_L, np.nan)
    field = RegularGridInterpolator(lattice, offset.reshape(*[len(a) for a in lattice], 3), bounds_error=False)

    def approx(X, Y, columns, Z):
        return _ideal_strokes(ideal, X, columns, Z) + field(np.c_[X, Y, Z])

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
    2 mm of a change of verdict is solved exactly. The grid spans the feasible
    points plus three voxels on every side.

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
    grid = np.zeros(tuple(len(a) for a in axes), dtype=bool)
    tree = cKDTree(data["rho_mm"]) if plan.mode == "random" else None
    X, Y = np.meshgrid(axes[0], axes[1], indexing="ij")
    X, Y = X.ravel(), Y.ravel()
    columns = _ideal_columns(p.ideal(), X, Y, point, d_pu_mm)
    if p.deviated:
        approx, exact = _as_built_strokes(p, axes, point, d_pu_mm)
        shifts = _EXACT_BAND_MM * np.vstack([np.eye(3), -np.eye(3)])
    for iz, z in enumerate(axes[2]):
        Z = np.full(len(X), z)
        if not p.deviated:
            column = _verdict_of_strokes(plan, feasible, tree, _ideal_strokes(p, X, columns, Z))
        else:
            rho = approx(X, Y, columns, Z)
            column = _verdict_of_strokes(plan, feasible, tree, rho)
            # near a change of verdict (or where the lattice does not cover the voxel), solve exactly
            unsure = ~np.all(np.isfinite(rho), axis=1)
            for s in shifts:
                unsure |= _verdict_of_strokes(plan, feasible, tree, rho + s) != column
            idx = np.flatnonzero(unsure)
            if len(idx):
                column[idx] = _verdict_of_strokes(plan, feasible, tree, exact(X[idx], Y[idx], Z[idx]))
        grid[:, :, iz] = column.reshape(len(axes[0]), len(axes[1]))
    return Occupancy(np.array([a[0] for a in axes]), voxel_mm, grid)


def estimate(
    p: Params, plan: Plan, data, feasible: np.ndarray, point: str, d_pu_mm: float, voxel_mm: float
) -> tuple[dict, Occupancy]:
    """Both volume estimates of one point for one tool length.

    Args:
        p: the model.
        plan: the run's plan.
        data: the run's loaded chunks.
        feasible: (N,) bool, the feasible samples for this tool length.
        point: ``"P"`` or ``"U"``.
        d_pu_mm: distance from P to U, mm.
        voxel_mm: voxel size of the second estimate, mm.

    Returns:
        ``({"volume_m3", "volume_stderr_m3", "volume_voxel_m3"}, the voxel grid)``,
        volumes in m^3.
    """
    det = np.zeros(len(feasible))
    det[feasible] = jacobian_det(data["tangent"][feasible], point, d_pu_mm)
    occ = occupancy(p, plan, data, feasible, point, d_pu_mm, voxel_mm)
    return {
        "volume_m3": float(plan.weight_m3 * det.sum()),
        "volume_stderr_m3": standard_error(plan, det, data["rho_mm"]),
        "volume_voxel_m3": occ.volume_m3,
    }, occ

"""The six rod-length equations of the machine as built, solved for many samples at once.

For every rod ij, with the per-element geometry of the model file
(:meth:`Params.base_joint_built`, :meth:`Params.platform_joint_built`,
:meth:`Params.rod_length_built`, :meth:`Params.guideway_axis`)::

    f_ij = |P + R b_ij - A_ij(0) - rho_i u_i|^2 - L_ij^2 = 0,
    R = Rz(rot_z) Ry(rot_y) Rx(alpha).

Six equations in nine numbers (P, the three angles, the three strokes):
:func:`solve_pose` finds the pose for given strokes (forward kinematics),
:func:`solve_strokes` the strokes and the rotation for a given P or tool tip
(inverse kinematics). Both are Newton's method vectorised over N samples in
numpy, started from the paper's closed form of the ideal machine.

These are fast predictors and task-space maps, not a decision: every pose
that counts is accepted by the multibody model's closure residual. Lengths
in mm, angles in degrees in and out (radians inside), world frame z down.
"""

from __future__ import annotations

import numpy as np

from verne_mb.kinematics import analytic
from verne_mb.kinematics.working_mode import working_mode
from verne_mb.model.params import RODS, Params

#: Accepted largest |f_ij| / (2 L_ij): a rod-length error in mm.
TOL_MM = 1e-9
_SLIDER = np.array([int(r[0]) - 1 for r in RODS])


class Geometry:
    """The per-element geometry of a model as arrays (mm).

    Attributes:
        A0: (6, 3) base joint centres at rho = 0. u: (6, 3) the axis of each rod's slider.
        b: (6, 3) platform joint centres, platform frame. L: (6,) rod lengths.
    """

    def __init__(self, p: Params):
        self.params = p
        self.A0 = np.array([p.base_joint_built(r) for r in RODS])
        self.u = np.array([p.guideway_axis(int(r[0])) for r in RODS])
        self.b = np.array([p.platform_joint_built(r) for r in RODS])
        self.L = np.array([p.rod_length_built(r) for r in RODS])


def _rotation(angles):
    """R = Rz(c) Ry(b) Rx(a) (N, 3, 3) and its derivatives by a, b, c (3, N, 3, 3); angles (N, 3) rad."""
    a, b, c = angles[:, 0], angles[:, 1], angles[:, 2]
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    N = len(a)
    o, z = np.ones(N), np.zeros(N)

    def mat(rows):
        return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2)

    Rx = mat([[o, z, z], [z, ca, -sa], [z, sa, ca]])
    Ry = mat([[cb, z, sb], [z, o, z], [-sb, z, cb]])
    Rz = mat([[cc, -sc, z], [sc, cc, z], [z, z, o]])
    dRx = mat([[z, z, z], [z, -sa, -ca], [z, ca, -sa]])
    dRy = mat([[-sb, z, cb], [z, z, z], [-cb, z, -sb]])
    dRz = mat([[-sc, -cc, z], [cc, -sc, z], [z, z, z]])
    R = Rz @ Ry @ Rx
    return R, np.stack([Rz @ Ry @ dRx, Rz @ dRy @ Rx, dRz @ Ry @ Rx])


def _residual(g: Geometry, P, angles, rho, d_pu):
    """D (N, 6, 3) = B - A of every rod, f (N, 6), R and dR, for P the point at distance d_pu below the platform."""
    R, dR = _rotation(angles)
    Pp = P - d_pu * R[:, :, 2]  # the platform origin of a point d_pu along the platform z axis
    B = Pp[:, None, :] + np.einsum("nij,kj->nki", R, g.b)
    A = g.A0[None] + rho[:, _SLIDER, None] * g.u[None]
    d = B - A
    f = np.einsum("nki,nki->nk", d, d) - g.L**2
    return d, f, R, dR


def _newton(g: Geometry, P, angles, rho, d_pu, unknowns: str, iterations: int):
    """Vectorised Newton on the six equations; ``unknowns`` "pose" (P, angles) or "strokes" (rho, angles)."""
    P, angles, rho = P.copy(), angles.copy(), rho.copy()
    active = np.all(np.isfinite(np.c_[P, angles, rho]), axis=1)
    for _ in range(iterations):
        if not active.any():
            break
        n = np.flatnonzero(active)
        d, f, R, dR = _residual(g, P[n], angles[n], rho[n], d_pu)
        J = np.empty((len(n), 6, 6))
        # angles: d f / d theta = 2 d . (dR b - d_pu dR e_z)
        lever = np.einsum("tnij,kj->tnki", dR, g.b) - d_pu * dR[:, :, None, :, 2]
        J[:, :, 3:] = 2.0 * np.einsum("nki,tnki->nkt", d, lever)
        if unknowns == "pose":
            J[:, :, :3] = 2.0 * d
        else:
            J[:, :, :3] = 0.0
            cols = -2.0 * np.einsum("nki,ki->nk", d, g.u)
            J[:, np.arange(6), _SLIDER] = cols
        with np.errstate(all="ignore"):
            try:
                step = np.linalg.solve(J, -f[..., None])[..., 0]
            except np.linalg.LinAlgError:
                step = np.full((len(n), 6), np.nan)
        bad = ~np.all(np.isfinite(step), axis=1)
        step[bad] = 0.0
        if unknowns == "pose":
            P[n] += step[:, :3]
        else:
            rho[n] += step[:, :3]
        angles[n] += step[:, 3:]
        small = np.abs(step).max(axis=1) < 1e-12 * (1.0 + np.abs(np.c_[P[n], rho[n]]).max(axis=1))
        active[n[small | bad]] = False
    d, f, R, _ = _residual(g, P, angles, rho, d_pu)
    with np.errstate(invalid="ignore"):
        error_mm = np.abs(f / (2.0 * g.L)).max(axis=1)
        ok = (error_mm <= TOL_MM) & working_mode(d, R)
    return P, angles, rho, ok


def solve_pose(rho_mm, p: Params, iterations: int = 30):
    """Forward kinematics of the machine as built, vectorised: strokes -> pose.

    Args:
        rho_mm: (N, 3) strokes, mm.
        p: the model (with or without ``[deviations]``).
        iterations: Newton steps at most.

    Returns:
        (pose, ok): pose (N, 6) x, y, z (mm), alpha, rot_y, rot_z (deg) and a
        mask of the samples where the six equations hold to 1e-9 mm in the
        working mode. Seeded by the ideal closed form; where it finds no pose
        the sample is not ok (a predictor: the multibody model decides).
    """
    rho = np.asarray(rho_mm, dtype=float).reshape(-1, 3)
    X, _ = analytic.fk(rho, p.ideal())
    angles = np.c_[np.radians(X[:, 3]), np.zeros((len(rho), 2))]
    P, angles, _, ok = _newton(Geometry(p), X[:, :3], angles, rho, 0.0, "pose", iterations)
    return np.c_[P, np.degrees(angles)], ok


def solve_strokes(points_mm, p: Params, d_pu_mm: float = 0.0, iterations: int = 30):
    """Inverse kinematics of the machine as built, vectorised: P (or a tool tip) -> strokes.

    Args:
        points_mm: (N, 3) target points, mm, world frame: the platform origin
            P (``d_pu_mm = 0``) or the point ``d_pu_mm`` along the platform z
            axis from it (the tool tip, ``d_pu = l_p1 + l_u``).
        p: the model.
        d_pu_mm: distance of the target point below P along the platform z axis, mm.
        iterations: Newton steps at most.

    Returns:
        (rho, angles_deg, ok): strokes (N, 3) mm, (alpha, rot_y, rot_z) (N, 3)
        degrees, and the mask of the points solved in the working mode
        (strokes not checked against the stroke range). NaN where not ok.
    """
    X = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    ideal = p.ideal()
    P0 = analytic.platform_of_tool_tip(X, d_pu_mm, ideal)[0] if d_pu_mm else X
    rho0, alpha_deg, _ = analytic.ik(P0[:, 0], P0[:, 1], P0[:, 2], ideal)
    angles = np.c_[np.radians(alpha_deg), np.zeros((len(X), 2))]
    _, angles, rho, ok = _newton(Geometry(p), X, angles, rho0, d_pu_mm, "strokes", iterations)
    rho = np.where(ok[:, None], rho, np.nan)
    return rho, np.where(ok[:, None], np.degrees(angles), np.nan), ok

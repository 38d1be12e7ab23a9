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
numpy (the batch Newton of :mod:`verne_mb.kinematics.newton`: each sample
leaves the batch once converged), started from the paper's closed form of
the ideal machine.

These are fast predictors and task-space maps, not a decision: every pose
that counts is accepted by the multibody model's closure residual. Lengths
in mm, angles in degrees in and out (radians inside), world frame z down.
"""

from __future__ import annotations

import numpy as np

from verne_mb.kinematics import analytic, newton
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


#: Per model (by identity): the model, its per-element geometry and its ideal machine, built once.
_GEOMETRIES: dict[int, tuple[Params, Geometry, Params]] = {}


def _geometry(p: Params) -> tuple[Geometry, Params]:
    """The :class:`Geometry` and the ideal machine of ``p``, cached (models are immutable)."""
    hit = _GEOMETRIES.get(id(p))
    if hit is None or hit[0] is not p:
        if len(_GEOMETRIES) >= 16:
            _GEOMETRIES.clear()
        hit = _GEOMETRIES[id(p)] = (p, Geometry(p), p.ideal())
    return hit[1], hit[2]


def _rotation(angles):
    """R = Rz(c) Ry(b) Rx(a) (N, 3, 3) and the world axes (N, 3, 3) of its three angles; angles (N, 3) rad.

    ``dR / d theta_t = [w_t]x R`` with ``w_a = R e_x``, ``w_b = Rz e_y``,
    ``w_c = e_z`` (row t of the second array).
    """
    ca, cb, cc = np.cos(angles).T
    sa, sb, sc = np.sin(angles).T
    N = len(angles)
    R = np.empty((N, 3, 3))
    R[:, 0, 0], R[:, 0, 1], R[:, 0, 2] = cc * cb, cc * sb * sa - sc * ca, cc * sb * ca + sc * sa
    R[:, 1, 0], R[:, 1, 1], R[:, 1, 2] = sc * cb, sc * sb * sa + cc * ca, sc * sb * ca - cc * sa
    R[:, 2, 0], R[:, 2, 1], R[:, 2, 2] = -sb, cb * sa, cb * ca
    W = np.zeros((N, 3, 3))
    W[:, 0] = R[:, :, 0]
    W[:, 1, 0], W[:, 1, 1] = -sc, cc
    W[:, 2, 2] = 1.0
    return R, W


def _residual(g: Geometry, P, angles, rho, d_pu):
    """Rod vectors D = B - A (N, 3, 6) (components first), f (N, 6) mm^2, R, the angles' axes W and the levers.

    P is the point at distance d_pu below the platform origin along its z
    axis, mm; the levers (N, 3, 6) are ``B_ij - P = R (b_ij - d_pu e_z)``, mm.
    """
    R, W = _rotation(angles)
    lever = R @ (g.b.T - np.array([[0.0], [0.0], [d_pu]]))
    d = lever + (P[:, :, None] - g.A0.T[None])
    d -= rho[:, _SLIDER][:, None, :] * g.u.T[None]
    f = np.einsum("nik,nik->nk", d, d) - g.L**2
    return d, f, R, W, lever


#: Newton stops a sample once its largest rod-length error is below this, mm (the floating-point floor is ~1e-13).
STOP_MM = 1e-12
#: Rod-length error (mm) from which one more Newton step is the last, taken without a new evaluation: Newton
#: converges quadratically here (an error e becomes about 4e-3 e^2 per mm, a few times that at worst), so after
#: it the error is about 1e-14 mm, below STOP_MM; every end point is checked against TOL_MM.
FINAL_MM = 1e-6


class _StrokesProblem:
    """The six equations with the strokes and the angles unknown, P (or a tool tip) fixed: the Newton callback.

    Residuals scaled to rod-length errors (mm): ``f_ij / (2 L_ij)``.
    """

    def __init__(self, g: Geometry, P: np.ndarray, d_pu: float):
        self.P = P
        self.lever0 = g.b.T - np.array([[0.0], [0.0], [d_pu]])  # (3, 6), platform frame
        self.A0, self.u, self.L2 = g.A0.T[None], g.u.T[None], g.L**2
        self.scale = 1.0 / (2.0 * g.L)
        self.scale2 = 2.0 * self.scale
        self.slider_columns = -2.0 * self.scale[:, None] * (_SLIDER[:, None] == np.arange(3))  # (6, 3)

    def __call__(self, x, i):
        """The residuals f (M, 6) and J (M, 6, 6) at unknowns x = (rho, angles) (M, 6) of the points ``i``."""
        R, W = _rotation(x[:, 3:])
        lever = R @ self.lever0
        d = lever + (self.P[i][:, :, None] - self.A0) - x[:, _SLIDER][:, None, :] * self.u
        f = np.einsum("nik,nik->nk", d, d) - self.L2
        # angles: d f / d theta_t = 2 d . (w_t x lever) = 2 w_t . (lever x d); strokes: -2 d . u in the slider's column
        m = np.empty_like(d)  # lever x d, per rod
        m[:, 0] = lever[:, 1] * d[:, 2] - lever[:, 2] * d[:, 1]
        m[:, 1] = lever[:, 2] * d[:, 0] - lever[:, 0] * d[:, 2]
        m[:, 2] = lever[:, 0] * d[:, 1] - lever[:, 1] * d[:, 0]
        J_angles = np.swapaxes(W @ m, 1, 2) * self.scale2[:, None]
        J_strokes = np.einsum("nik,nik->nk", d, self.u)[:, :, None] * self.slider_columns
        return f * self.scale, np.concatenate([J_strokes, J_angles], axis=2)


def _newton(g: Geometry, P, angles, rho, d_pu, iterations: int):
    """Batch Newton (:func:`verne_mb.kinematics.newton.solve`) on the six equations, strokes and angles unknown.

    Each sample stops once its rod-length errors are below :data:`STOP_MM`,
    its step is below 1e-12 of its size, or one step after its errors are
    below :data:`FINAL_MM` (taken without a new evaluation); every end point is
    then checked: rod lengths to :data:`TOL_MM`, the working mode.
    """
    x0 = np.c_[rho, angles]
    active = np.all(np.isfinite(np.c_[P, angles, rho]), axis=1)
    res = newton.solve(
        _StrokesProblem(g, P, d_pu), x0, ftol=STOP_MM, xtol=1e-12, accept=TOL_MM, max_steps=iterations,
        active=active, final_ftol=FINAL_MM,
    )  # fmt: skip
    rho, angles = res.x[:, :3], res.x[:, 3:]
    d, f, R, _, _ = _residual(g, P, angles, rho, d_pu)
    with np.errstate(invalid="ignore"):
        error_mm = np.abs(f / (2.0 * g.L)).max(axis=1)
        ok = (error_mm <= TOL_MM) & working_mode(d.transpose(0, 2, 1), R)
    return P, angles, rho, ok


def _rotation_and_derivatives(angles):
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


def _residual_with_derivatives(g: Geometry, P, angles, rho, d_pu):
    """D (N, 6, 3) = B - A of every rod, f (N, 6), R and dR, for P the point at distance d_pu below the platform."""
    R, dR = _rotation_and_derivatives(angles)
    Pp = P - d_pu * R[:, :, 2]  # the platform origin of a point d_pu along the platform z axis
    B = Pp[:, None, :] + np.einsum("nij,kj->nki", R, g.b)
    A = g.A0[None] + rho[:, _SLIDER, None] * g.u[None]
    d = B - A
    f = np.einsum("nki,nki->nk", d, d) - g.L**2
    return d, f, R, dR


def _newton_pose(g: Geometry, P, angles, rho, d_pu, unknowns: str, iterations: int):
    """The forward solve's own vectorised Newton (pose or strokes unknown), kept apart from the batch Newton.

    Why it is not :func:`verne_mb.kinematics.newton.solve`: it has no
    residual test (each sample steps until its step is below 1e-12 of its
    position and strokes, the angles left out of that scale), its residual
    is unscaled (mm^2), and a singular sample stops without a step. The
    multibody forward kinematics starts from its answers, and ties at
    symmetric poses (the closest of two mirror rods, a y that is zero)
    follow their last bits, which the batch Newton's rules would move.
    """
    P, angles, rho = P.copy(), angles.copy(), rho.copy()
    active = np.all(np.isfinite(np.c_[P, angles, rho]), axis=1)
    for _ in range(iterations):
        if not active.any():
            break
        n = np.flatnonzero(active)
        d, f, R, dR = _residual_with_derivatives(g, P[n], angles[n], rho[n], d_pu)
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
    d, f, R, _ = _residual_with_derivatives(g, P, angles, rho, d_pu)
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
    g, ideal = _geometry(p)
    X, _ = analytic.fk(rho, ideal)
    angles = np.c_[np.radians(X[:, 3]), np.zeros((len(rho), 2))]
    P, angles, _, ok = _newton_pose(g, X[:, :3], angles, rho, 0.0, "pose", iterations)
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
    g, ideal = _geometry(p)
    rho0, alpha_deg, _, _ = analytic.ik_of_tool_tip(X, d_pu_mm, ideal)
    angles = np.c_[np.radians(alpha_deg), np.zeros((len(X), 2))]
    _, angles, rho, ok = _newton(g, X, angles, rho0, d_pu_mm, iterations)
    rho = np.where(ok[:, None], rho, np.nan)
    return rho, np.where(ok[:, None], np.degrees(angles), np.nan), ok

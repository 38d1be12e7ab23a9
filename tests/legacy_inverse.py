"""A frozen copy of the tool-tip and as-built inverse kinematics before issue 21 (commit b657c25).

Provenance: ``verne_mb/kinematics/analytic.py`` (``alpha_rad_of_xy`` and
its bisection, ``platform_joints``, ``rho_of_pose``, ``ik``,
``platform_of_tool_tip``), ``verne_mb/kinematics/distance_equations.py``
(``TOL_MM``, ``Geometry``, ``_rotation``, ``_residual``, ``_newton``, ``solve_strokes``)
and ``verne_mb/kinematics/inverse.py`` (``strokes_of_many_points``) as they
were at commit b657c25, copied verbatim but for the imports and the
working-mode test (imported: unchanged since). The new batch-Newton solvers
must give the same answers (tests/test_inverse_batch.py); this copy is
not used by the package.
"""

from __future__ import annotations

import numpy as np

from verne_mb.kinematics.closure import working_mode
from verne_mb.model.params import RODS, Params

FIXED_POINT_TOL_MM = 1e-10


def alpha_rad_of_xy(x, y, p: Params, iterations: int = 45):
    """Platform tilt alpha, in radians, of a P position by the closure of leg I.

    Solves rods 11 and 12 for a common rho1 in the working mode (Eqs. 2a,
    2b; equivalently Eq. 5 with the sign rule of Eq. 15): the root of
    ``h(a) = 2 R1 sin a - sqrt(Q - (y + k)^2) + sqrt(Q - (y - k)^2)``,
    ``k = R1 cos a - r1``, ``Q = L1^2 - (x + D1 - d1)^2``, taken between 0 and
    ``-sign(y) alpha1`` (Eq. 16), by bisection, then polished by Newton.
    Near the reach of leg I there can be two such roots (the paper's
    uniqueness holds inside the workspace); this returns the one of
    smallest |alpha|.

    Returns:
        (alpha, valid): alpha in rad (exactly 0 where y = 0) and a mask of
        the positions where such a root exists.
    """
    with np.errstate(over="ignore", invalid="ignore"):  # huge x, y: no root, not a warning
        return _alpha_rad_of_xy(x, y, p, iterations)


def _alpha_rad_of_xy(x, y, p: Params, iterations: int):
    x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
    X = x + p.D1 - p.d1
    Q = p.L1**2 - X**2
    ay = np.abs(y)
    alpha1 = np.arccos(p.r1 / p.R1)
    # Work with y >= 0 (alpha <= 0) and mirror: the equations are symmetric
    # under (y, alpha) -> (-y, -alpha).
    # Domain: both square roots real for |a| in [a_lo, alpha1]; the binding
    # one is rod 11 (y + k largest), real once k <= sqrt(Q) - |y|.
    with np.errstate(invalid="ignore"):
        sq = np.sqrt(np.maximum(Q, 0.0))
        k_max = sq - ay
        cos_lo = np.clip((k_max + p.r1) / p.R1, -1.0, 1.0)
        a_lo = np.where(k_max >= p.R1 - p.r1, 0.0, np.arccos(cos_lo))
        valid = (Q > 0) & (k_max > 0) & (a_lo < alpha1)

    def h(a):  # a = |alpha| >= 0, for y >= 0 (alpha = -a)
        c, s = np.cos(a), np.sin(a)
        k = p.R1 * c - p.r1
        s1 = np.sqrt(np.maximum(Q - (ay + k) ** 2, 0.0))
        s2 = np.sqrt(np.maximum(Q - (ay - k) ** 2, 0.0))
        return -2.0 * p.R1 * s - s1 + s2, (c, s, k, s1, s2)

    lo = np.where(valid, a_lo, 0.0)
    h_lo, _ = h(lo)
    valid &= (h_lo >= 0.0) | (ay == 0.0)
    # Near the reach of leg I, h can have two roots: bracket the one of
    # smallest |alpha| (continuous with alpha = 0 at y = 0) by a coarse scan.
    hi = np.full_like(lo, alpha1)
    found = np.zeros(lo.shape, dtype=bool)
    previous = lo
    for f in np.linspace(0.0, 1.0, 33)[1:]:
        a_f = lo + (alpha1 - lo) * f
        h_f, _ = h(a_f)
        first = ~found & (h_f <= 0.0)
        hi = np.where(first, a_f, hi)
        lo_new = np.where(first, previous, lo)
        found |= first
        previous = np.where(found, previous, a_f)
        lo = np.where(first, lo_new, lo)
    for _ in range(iterations):
        mid = 0.5 * (lo + hi)
        hm, _ = h(mid)
        up = hm > 0.0
        lo = np.where(up, mid, lo)
        hi = np.where(up, hi, mid)
    a = 0.5 * (lo + hi)
    for _ in range(2):  # Newton polish; the root is simple
        ha, (c, s, k, s1, s2) = h(a)
        dk = -p.R1 * s
        with np.errstate(divide="ignore", invalid="ignore"):
            dh = -2.0 * p.R1 * c + (ay + k) * dk / s1 + (ay - k) * dk / s2
            step = np.where(np.isfinite(ha / dh), ha / dh, 0.0)
        a_new = a - step
        a = np.where((a_new >= lo - 1e-12) & (a_new <= hi + 1e-12), a_new, a)
    alpha = np.where(y > 0, -a, a)
    alpha = np.where(y == 0, 0.0, alpha)
    return alpha, valid


def platform_joints(x, y, z, alpha_rad, p: Params):
    """Platform joint centres B_ij (..., 6, 3), mm, world frame: ``P + Rx(alpha) b_ij``.

    P = (x, y, z) in mm, the tilt ``alpha_rad`` in radians.
    """
    x, y, z, alpha = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (x, y, z, alpha_rad)))
    c, s = np.cos(alpha), np.sin(alpha)
    out = np.empty(x.shape + (6, 3))
    for n, rod in enumerate(RODS):
        bx, by, _ = p.platform_joint(rod)
        out[..., n, 0] = x + bx
        out[..., n, 1] = y + c * by
        out[..., n, 2] = z + s * by
    return out


def base_joints(rho, p: Params):
    """Base joint centres A_ij (..., 6, 3), mm, world frame, from rho (..., 3)."""
    rho = np.asarray(rho, dtype=float)
    out = np.empty(rho.shape[:-1] + (6, 3))
    for n, rod in enumerate(RODS):
        ax, ay = p.base_joint_xy(rod)
        out[..., n, 0] = ax
        out[..., n, 1] = ay
        out[..., n, 2] = rho[..., int(rod[0]) - 1]
    return out


def rho_of_pose(x, y, z, alpha_rad, p: Params):
    """Slider positions (..., 3), mm, of the platform at P with tilt ``alpha_rad``.

    P = (x, y, z) in mm, ``alpha_rad`` in radians; from rods 11, 21, 31 in the
    working mode (``rho_i = z_B - sqrt(L^2 - horizontal^2)``); NaN where a rod
    cannot reach. Rods 12, 22, 32 agree only on the closure of leg I (Eq. 5).
    """
    B = platform_joints(x, y, z, alpha_rad, p)
    rho = np.empty(B.shape[:-2] + (3,))
    with np.errstate(over="ignore", invalid="ignore"):  # huge P: out of reach, not a warning
        for i, n in ((0, 0), (1, 2), (2, 4)):
            ax, ay = p.base_joint_xy(RODS[n])
            vert2 = p.rod_length(RODS[n]) ** 2 - (B[..., n, 0] - ax) ** 2 - (B[..., n, 1] - ay) ** 2
            rho[..., i] = np.where(vert2 > 0.0, B[..., n, 2] - np.sqrt(vert2), np.nan)
    return rho


def ik(x, y, z, p: Params):
    """Inverse kinematics of P in the working mode (paper Eqs. 5, 15, then 2-4).

    Args:
        x: P x in mm (x, y, z broadcast together).
        y: P y in mm.
        z: P z in mm (down).
        p: the model.

    Returns:
        (rho, alpha_deg, valid): rho (..., 3) in mm, alpha in degrees, and a
        mask of the positions reachable in the working mode with
        cos(alpha) > r1/R1 (rods pointing down: ``z_B - rho_i > 0`` for every
        rod). The stroke is not checked here.
    """
    x, y, z = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (x, y, z)))
    alpha, valid = alpha_rad_of_xy(x, y, p)
    rho = rho_of_pose(x, y, z, alpha, p)
    valid &= np.all(np.isfinite(rho), axis=-1)
    rho = np.where(valid[..., None], rho, np.nan)
    alpha = np.where(valid, np.degrees(alpha), np.nan)
    return rho, alpha, valid


def platform_of_tool_tip(U_mm, d_pu_mm: float, p: Params, iterations: int = 60):
    """The platform centre P of tool-tip points U: Eq. 17 solved for P.

    alpha depends on P's x and y only (Eq. 5) and P_x = U_x, so
    ``P_y = U_y + d_pu sin(alpha(P_x, P_y))`` is a fixed point in P_y (a
    contraction: d_pu |d alpha / d y| is far below 1 on this machine), then
    ``P_z = U_z - d_pu cos(alpha)``. This is the one place that maps a tool
    tip back to P.

    Args:
        U_mm: tool-tip points (N, 3), mm, world frame.
        d_pu_mm: distance P to tool tip along the platform z axis,
            ``l_p1 + l_u``, mm.
        p: the model.
        iterations: fixed-point iterations at most; they stop once no P_y
            moves by more than :data:`FIXED_POINT_TOL_MM`.

    Returns:
        (P, alpha_deg, valid): P (N, 3) in mm, the tilt in degrees, and a mask
        of the points where leg I closes (NaN elsewhere).
    """
    U = np.asarray(U_mm, dtype=float).reshape(-1, 3)
    Py = U[:, 1].copy()
    for _ in range(iterations):
        alpha, _ = alpha_rad_of_xy(U[:, 0], Py, p)
        Py, before = U[:, 1] + d_pu_mm * np.sin(alpha), Py
        if not np.any(np.abs(Py - before) > FIXED_POINT_TOL_MM):  # converged (NaN rows aside)
            break
    alpha, valid = alpha_rad_of_xy(U[:, 0], Py, p)
    P = np.c_[U[:, 0], Py, U[:, 2] - d_pu_mm * np.cos(alpha)]
    P[~valid] = np.nan
    return P, np.where(valid, np.degrees(alpha), np.nan), valid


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
    P0 = platform_of_tool_tip(X, d_pu_mm, ideal)[0] if d_pu_mm else X
    rho0, alpha_deg, _ = ik(P0[:, 0], P0[:, 1], P0[:, 2], ideal)
    angles = np.c_[np.radians(alpha_deg), np.zeros((len(X), 2))]
    _, angles, rho, ok = _newton(Geometry(p), X, angles, rho0, d_pu_mm, "strokes", iterations)
    rho = np.where(ok[:, None], rho, np.nan)
    return rho, np.where(ok[:, None], np.degrees(angles), np.nan), ok


def strokes_of_many_points(p: Params, points_mm, d_pu_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Strokes of many points at once, on the machine the model file describes.

    For task-space grids (occupancy voxels, the comparison's points), where a
    Newton solve per point on the multibody model would cost too much. On
    the ideal machine: the paper's closed form, exact there (Eq. 17 solved
    for P first when ``d_pu_mm`` > 0). On a machine as built: the six
    distance equations of its per-element geometry, vectorised
    (:func:`verne_mb.kinematics.solve_strokes`), which
    agree with the multibody inverse kinematics to about 1e-9 mm. Either
    way the strokes are then judged on the multibody model by the caller.

    Args:
        p: the model.
        points_mm: (N, 3) points, mm, world frame: P, or the point ``d_pu_mm``
            below it along the platform z axis.
        d_pu_mm: 0 for P, ``l_p1 + l_u`` for the tool tip, mm.

    Returns:
        (rho, ok): strokes (N, 3) in mm (NaN where not reached) and the mask
        of points reached in the working mode (strokes not checked).
    """
    pts = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    if p.deviated:
        rho, _, ok = solve_strokes(pts, p, d_pu_mm)
        return rho, ok
    valid = np.ones(len(pts), dtype=bool)
    if d_pu_mm:
        pts, _, valid = platform_of_tool_tip(pts, d_pu_mm, p)
    rho, _, ok = ik(pts[:, 0], pts[:, 1], pts[:, 2], p)
    ok &= valid
    return np.where(ok[:, None], rho, np.nan), ok

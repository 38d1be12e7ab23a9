"""The paper's closed forms, vectorised over numpy arrays.

Ground truth for tests and a fast predictor; never a silent substitute for
the multibody solve (:mod:`verne_mb.kinematics.closure`). Lengths in mm, the
paper's fixed frame (z down). The platform rotation is ``Rx(alpha)`` (legs II
and III block the others). Angles are in degrees, like the command line,
except in the vectorised kernels used in inner loops, whose names say
radians (:func:`alpha_rad_of_xy`, the ``alpha_rad`` arguments of
:func:`rho_of_pose` and :func:`platform_joints`).

Equations (Kanaan, Wenger, Chablat):

* rod lengths (2a), (2b), (3), (4): ``|B_ij - A_ij| = L_i``;
* leg-I coupling (5), (6): for a given alpha, P lies on the ellipse
  ``(x + D1 - d1)^2 / a^2 + y^2 / b^2 = 1``;
* sign rule (15): ``y (R1 cos a - r1) = R1 sin a (rho1 - z)``, so in the working
  mode (``rho1 < z``) and before the leg-I singularity (``R1 cos a > r1``)
  ``sign(y) = -sign(alpha)``;
* tool tip (17): ``U = (x, y - d_pu sin a, z + d_pu cos a)``.
"""

from __future__ import annotations

import numpy as np

from verne_mb.kinematics import newton
from verne_mb.model.params import RODS, Params


def alpha_rad_of_xy(x, y, p: Params, iterations: int = 45):
    """Platform tilt alpha, in radians, of a P position by the closure of leg I.

    Solves rods 11 and 12 for a common rho1 in the working mode (Eqs. 2a,
    2b; equivalently Eq. 5 with the sign rule of Eq. 15): the root of
    ``h(a) = 2 R1 sin a - sqrt(Q - (y + k)^2) + sqrt(Q - (y - k)^2)``,
    ``k = R1 cos a - r1``, ``Q = L1^2 - (x + D1 - d1)^2``, taken between 0 and
    ``-sign(y) alpha1`` (Eq. 16). Near the reach of leg I there can be two
    such roots (the paper's uniqueness holds inside the workspace); this
    returns the one of smallest |alpha|.

    The root is found by batch Newton steps on ``h`` (:mod:`verne_mb.kinematics.newton`)
    from the small-angle seed of Eq. 6, and is certified the only one in
    the bracket: every root of ``h`` is a root of the cubic in ``cos a`` of
    Eq. 6 (``(y^2 + R1^2 sin^2 a) m = Q R1^2 sin^2 a``,
    ``m = R1^2 + r1^2 - 2 R1 r1 cos a``), whose two other roots follow by
    deflation. Positions where Newton does not converge or the cubic has
    another root in the bracket, and those without a root (whose alpha is
    the end of the bracket the search reaches, as before), are solved by a scan of 32 steps, a
    bisection of ``iterations`` steps and a Newton polish
    (:func:`_alpha_rad_bracketed`): the same root either way, the cost that
    of the few positions that need it.

    Args:
        x: P x, mm (broadcast with y).
        y: P y, mm.
        p: the model (its nominal geometry).
        iterations: bisection steps of the bracketed fallback.

    Returns:
        (alpha, valid): alpha in rad (exactly 0 where y = 0) and a mask of
        the positions where such a root exists.
    """
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):  # huge x, y: no root, not a warning
        x, y = np.broadcast_arrays(np.asarray(x, dtype=float), np.asarray(y, dtype=float))
        shape = x.shape
        x, y = x.ravel(), y.ravel()
        a, valid, sure = _alpha_rad_newton(x, np.abs(y), p)
        # not valid: the bracketed solve's alpha too (its limit of the bracket, as before), which finite
        # differences over a grid that leaves the workspace read
        rest = np.flatnonzero(~sure | ~valid)
        if len(rest):
            a_rest, valid_rest = _alpha_rad_bracketed(x[rest], y[rest], p, iterations)
            a[rest], valid[rest] = np.abs(a_rest), valid_rest
        alpha = np.where(y > 0, -a, a)
        alpha = np.where(y == 0, 0.0, alpha)
        return alpha.reshape(shape), valid.reshape(shape)


def _leg_one(p: Params, x, ay):
    """Q (mm^2), the lower end a_lo of the bracket (rad) and the mask of positions where leg I can close."""
    X = x + p.D1 - p.d1
    Q = p.L1**2 - X**2
    alpha1 = np.arccos(p.r1 / p.R1)
    sq = np.sqrt(np.maximum(Q, 0.0))
    k_max = sq - ay
    cos_lo = np.clip((k_max + p.r1) / p.R1, -1.0, 1.0)
    a_lo = np.where(k_max >= p.R1 - p.r1, 0.0, np.arccos(cos_lo))
    valid = (Q > 0) & (k_max > 0) & (a_lo < alpha1)
    return Q, np.where(valid, a_lo, 0.0), valid


def _h(p: Params, a, ay, Q):
    """h(a) of :func:`alpha_rad_of_xy` (mm) for |y| = ay >= 0, with dh/da (mm/rad) and dh/dy (1)."""
    c, s = np.cos(a), np.sin(a)
    k = p.R1 * c - p.r1
    s1 = np.sqrt(np.maximum(Q - (ay + k) ** 2, 0.0))
    s2 = np.sqrt(np.maximum(Q - (ay - k) ** 2, 0.0))
    dk = -p.R1 * s
    h = -2.0 * p.R1 * s - s1 + s2
    dh_da = -2.0 * p.R1 * c + (ay + k) * dk / s1 + (ay - k) * dk / s2
    dh_dy = (ay + k) / s1 - (ay - k) / s2
    return h, dh_da, dh_dy


def _seed(p: Params, ay, Q):
    """Small-angle seed of |alpha| (rad): Eq. 6 with m at alpha = 0, ``sin^2 a = y^2 m / (R1^2 (Q - m))``."""
    m0 = (p.R1 - p.r1) ** 2
    s2 = ay**2 * m0 / (p.R1**2 * np.maximum(Q - m0, 1e-300))
    return np.arcsin(np.sqrt(np.clip(s2, 0.0, 1.0)))


def _only_root(p: Params, a, ay, Q, a_lo):
    """True where ``a`` is the only root of h in [a_lo, alpha1] (see :func:`alpha_rad_of_xy`).

    Every root of h is a root of the cubic of Eq. 6 in ``cos a``; deflated
    by ``cos a``, its other two roots come from a quadratic. One of them in
    the bracket is another root of h unless h is clearly not zero there
    (a root of the other branch, ``z - rho1 < R1 sin a``, which h does not have).
    """
    A, B = p.R1**2 + p.r1**2, 2.0 * p.R1 * p.r1
    c3, c2, c1 = -(p.R1**2) * B, -(p.R1**2) * (Q - A), B * (p.R1**2 + ay**2)
    c = np.cos(a)
    q2 = np.full_like(c, c3)
    q1 = c2 + c * q2
    q0 = c1 + c * q1
    disc = q1**2 - 4.0 * q2 * q0
    root = np.sqrt(np.maximum(disc, 0.0))
    lo_c, hi_c = p.r1 / p.R1, np.cos(a_lo)
    eps = 1e-9
    clear = np.ones_like(c, dtype=bool)
    for r in ((-q1 + root) / (2.0 * q2), (-q1 - root) / (2.0 * q2)):
        inside = (disc >= 0.0) & (r >= lo_c - eps) & (r <= hi_c + eps)
        if inside.any():
            a_r = np.arccos(np.clip(r[inside], lo_c, 1.0))
            h_r = _h(p, a_r, ay[inside], Q[inside])[0]
            other = np.zeros_like(clear)
            other[inside] = ~(np.abs(h_r) > 1e-6)  # NaN counts as another root: not certified
            clear &= ~other
    return clear


def _alpha_rad_newton(x, ay, p: Params):
    """|alpha| (rad) by batch Newton on h, its validity, and where it is certified (see alpha_rad_of_xy)."""
    Q, a_lo, valid = _leg_one(p, x, ay)
    alpha1 = np.arccos(p.r1 / p.R1)
    h_lo = _h(p, a_lo, ay, Q)[0]
    valid &= (h_lo >= 0.0) | (ay == 0.0)
    a = np.zeros_like(x)
    sure = ~valid | (ay == 0.0)
    go = np.flatnonzero(~sure)
    if len(go):
        Qg, ayg, log = Q[go], ay[go], a_lo[go]

        def residual(v, i):
            h, dh, _ = _h(p, v[:, 0], ayg[i], Qg[i])
            return h[:, None], dh[:, None, None]

        def project(v, i):
            return np.clip(v, log[i, None], alpha1)

        seed = np.clip(_seed(p, ayg, Qg), log, alpha1)
        res = newton.solve(residual, seed[:, None], ftol=1e-12, accept=1e-9, xtol=1e-15, project=project)
        ag = res.x[:, 0]
        ok = res.converged & (ag > log) & (ag < alpha1) & _only_root(p, ag, ayg, Qg, log)
        a[go] = ag
        sure[go] = ok
    return a, valid, sure


def _alpha_rad_bracketed(x, y, p: Params, iterations: int):
    """Alpha (rad) and validity by a scan, bisection and Newton polish: the bracketed fallback of alpha_rad_of_xy."""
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


def random_poses(p: Params, n: int, seed: int, lo, hi, cos_margin: float = 0.0):
    """``n`` random working-mode P positions, uniform in the box [lo, hi] (mm).

    Kept are the positions whose sliders lie within the stroke and with
    cos(alpha) > r1/R1 + ``cos_margin``. Returns x, y, z (mm), alpha (deg)
    and rho (n, 3) in mm, from :func:`ik`.
    """
    rng = np.random.default_rng(seed)
    out = []
    while sum(len(o[0]) for o in out) < n:
        x = rng.uniform(lo[0], hi[0], 4 * n)
        y = rng.uniform(lo[1], hi[1], 4 * n)
        z = rng.uniform(lo[2], hi[2], 4 * n)
        rho, alpha, ok = ik(x, y, z, p)
        with np.errstate(invalid="ignore"):
            ok &= np.all((rho >= p.rho_min) & (rho <= p.rho_max), axis=1)
            ok &= np.cos(np.radians(alpha)) > p.r1 / p.R1 + cos_margin
        out.append((x[ok], y[ok], z[ok], alpha[ok], rho[ok]))
    return tuple(np.concatenate([o[i] for o in out])[:n] for i in range(5))


def _closure_equations(X, rho, p: Params):
    """Residuals of Eqs. 2a, 2b, 3, 4 (mm^2) for X = (x, y, z, alpha) (..., 4), mm and rad."""
    x, y, z, a = (X[..., i] for i in range(4))
    c, s = np.cos(a), np.sin(a)
    r1, r2, r3 = rho[..., 0], rho[..., 1], rho[..., 2]
    f = np.empty(X.shape)
    f[..., 0] = (x + p.D1 - p.d1) ** 2 + (y + p.R1 * c - p.r1) ** 2 + (z + p.R1 * s - r1) ** 2 - p.L1**2
    f[..., 1] = (x + p.D1 - p.d1) ** 2 + (y - p.R1 * c + p.r1) ** 2 + (z - p.R1 * s - r1) ** 2 - p.L1**2
    f[..., 2] = (x + p.D2 - p.d2) ** 2 + (y - p.R2 * c + p.r4) ** 2 + (z - p.R2 * s - r2) ** 2 - p.L2**2
    f[..., 3] = (x + p.D2 - p.d2) ** 2 + (y + p.R2 * c - p.r4) ** 2 + (z + p.R2 * s - r3) ** 2 - p.L3**2
    return f


def _closure_jacobian(X, rho, p: Params):
    x, y, z, a = (X[..., i] for i in range(4))
    c, s = np.cos(a), np.sin(a)
    r1, r2, r3 = rho[..., 0], rho[..., 1], rho[..., 2]
    J = np.empty(X.shape + (4,))
    rows = (
        (x + p.D1 - p.d1, y + p.R1 * c - p.r1, z + p.R1 * s - r1, p.R1),
        (x + p.D1 - p.d1, y - p.R1 * c + p.r1, z - p.R1 * s - r1, -p.R1),
        (x + p.D2 - p.d2, y - p.R2 * c + p.r4, z - p.R2 * s - r2, -p.R2),
        (x + p.D2 - p.d2, y + p.R2 * c - p.r4, z + p.R2 * s - r3, p.R2),
    )
    for i, (dx, dy, dz, R) in enumerate(rows):
        J[..., i, 0] = 2 * dx
        J[..., i, 1] = 2 * dy
        J[..., i, 2] = 2 * dz
        J[..., i, 3] = 2 * dy * (-R * s) + 2 * dz * (R * c)
    return J


def fk(rho, p: Params, X0=None, iterations: int = 30, tol: float = 1e-9):
    """Reduced forward kinematics (Eqs. 2a, 2b, 3, 4) by vectorised Newton.

    Args:
        rho: slider positions (..., 3), mm.
        p: the model.
        iterations: Newton steps at most; a sample stops once its step is
            below 1e-13 of its size, or once it is clearly lost (its
            residual grows past the rods' length squared).
        X0: starting (x, y, z, alpha) (..., 4), mm and degrees; default
            x = y = alpha = 0, z = max(rho) + 0.85 L.
        tol: accepted residual of the rod-length equations, expressed as a
            length error in mm.

    Returns:
        (X, ok): (x, y, z, alpha) (..., 4) in mm and degrees, and a mask of
        the solutions that converged in the working mode (every ``z_B > rho_i``,
        cos(alpha) > r1/R1).
    """
    with np.errstate(over="ignore", invalid="ignore"):  # huge rho: not ok, not a warning
        X, ok = _fk_rad(rho, p, X0, iterations, tol)
    X[..., 3] = np.degrees(X[..., 3])
    return X, ok


def _fk_rad(rho, p: Params, X0, iterations: int, tol: float):
    rho = np.asarray(rho, dtype=float)
    if X0 is None:
        X = np.zeros(rho.shape[:-1] + (4,))
        X[..., 2] = rho.max(axis=-1) + 0.85 * min(p.L1, p.L2, p.L3)
    else:
        X = np.array(np.broadcast_to(X0, rho.shape[:-1] + (4,)), dtype=float)
        X[..., 3] = np.radians(X[..., 3])
    shape = X.shape
    X, rho = X.reshape(-1, 4), np.broadcast_to(rho, shape[:-1] + (3,)).reshape(-1, 3)
    active = np.arange(len(X))  # samples still iterating
    lost = 4.0 * max(p.L1, p.L2, p.L3) ** 2
    for _ in range(iterations):
        if len(active) == 0:
            break
        Xa, ra = X[active], rho[active]
        f = _closure_equations(Xa, ra, p)
        J = _closure_jacobian(Xa, ra, p)
        # a singular system takes no step (and ends up not ok)
        singular = ~(np.abs(np.linalg.det(J)) > 1e-300)
        J[singular] = np.eye(4)
        f[singular] = 0.0
        dX = np.linalg.solve(J, -f[..., None])[..., 0]
        dX[:, 3] = np.clip(dX[:, 3], -0.2, 0.2)
        dX = np.nan_to_num(dX)
        X[active] = Xa + dX
        going = (np.abs(dX).max(axis=1) > 1e-13 * (1.0 + np.abs(Xa).max(axis=1))) & ~singular
        going &= np.abs(f).max(axis=1) < lost
        active = active[going]
    X, rho = X.reshape(shape), rho.reshape(shape[:-1] + (3,))
    f = _closure_equations(X, rho, p)
    # |B-A|^2 - L^2 = f  ->  length error ~ f / (2 L)
    ok = np.all(np.abs(f) / (2 * p.L1) <= tol, axis=-1)
    B = platform_joints(X[..., 0], X[..., 1], X[..., 2], X[..., 3], p)
    A = base_joints(rho, p)
    ok &= np.all(B[..., 2] - A[..., 2] > 0.0, axis=-1)
    ok &= np.cos(X[..., 3]) > p.r1 / p.R1
    return X, ok


def ellipse_axes(alpha_deg, p: Params):
    """Semi-axes (a, b), mm, of the leg-I ellipse of Eq. 6 at tilt ``alpha_deg`` (degrees).

    The ellipse is centred at ``(d1 - D1, 0)``; ``a`` along x, ``b`` along y.
    NaN where ``a^2 <= 0`` (leg I too short).
    """
    alpha = np.radians(np.asarray(alpha_deg, dtype=float))
    m = p.R1**2 + p.r1**2 - 2 * p.R1 * p.r1 * np.cos(alpha)
    a2 = p.L1**2 - m
    with np.errstate(invalid="ignore"):
        a = np.where(a2 > 0, np.sqrt(np.maximum(a2, 0.0)), np.nan)
        b = np.where(a2 > 0, np.sqrt(np.maximum(p.R1**2 * np.sin(alpha) ** 2 * a2 / m, 0.0)), np.nan)
    return a, b


def half_ellipse(alpha_deg: float, p: Params, n: int = 721):
    """Points (x, y), mm, of the working half of the Eq. 6 ellipse at tilt ``alpha_deg`` (degrees).

    The half with ``sign(y) = -sign(alpha)`` (Eq. 15); at alpha = 0 the
    segment ``y = 0``, ``|x + D1 - d1| <= a``.

    Returns arrays x, y of ``n`` points from one end of the half to the other.
    """
    a, b = ellipse_axes(alpha_deg, p)
    t = np.linspace(0.0, np.pi, n)
    x = p.d1 - p.D1 + a * np.cos(t)
    y = -np.sign(alpha_deg) * b * np.sin(t)
    return x, y


def tool_tip(x, y, z, alpha_deg, d_pu):
    """Paper Eq. 17: tool tip U (mm) of P = (x, y, z) (mm) at tilt ``alpha_deg`` (degrees).

    ``d_pu = l_p1 + l_u`` in mm: ``U = (x, y - d_pu sin a, z + d_pu cos a)``.
    """
    x, y, z, alpha = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (x, y, z, alpha_deg)))
    alpha = np.radians(alpha)
    return x.copy(), y - d_pu * np.sin(alpha), z + d_pu * np.cos(alpha)


#: Convergence of the tool-tip fixed point of :func:`platform_of_tool_tip`, mm.
FIXED_POINT_TOL_MM = 1e-10


def platform_of_tool_tip(U_mm, d_pu_mm: float, p: Params, iterations: int = 60):
    """The platform centre P of tool-tip points U: Eq. 17 solved for P.

    alpha depends on P's x and y only (Eq. 5) and P_x = U_x, P_y = U_y + d_pu
    sin(alpha), so with ``a = |alpha|`` (``sign(P_y) = sign(U_y) = -sign(alpha)``,
    Eq. 15) ``|P_y| = |U_y| - d_pu sin a`` and the closure of leg I
    (``h`` of :func:`alpha_rad_of_xy`) is one equation in ``a``, solved by
    batch Newton steps (:mod:`verne_mb.kinematics.newton`) from the
    small-angle seed at ``|P_y| = |U_y|``; then ``P_z = U_z - d_pu cos(alpha)``.
    Each root is certified as :func:`alpha_rad_of_xy` certifies its own (the
    only root of the bracket at the P found); the points where it is not
    are solved by the fixed point ``P_y = U_y + d_pu sin(alpha(P_x, P_y))``
    (a contraction: d_pu |d alpha / d y| is far below 1 on this machine) of
    :func:`_platform_of_tool_tip_fixed_point`. This is the one place that
    maps a tool tip back to P.

    Args:
        U_mm: tool-tip points (N, 3), mm, world frame.
        d_pu_mm: distance P to tool tip along the platform z axis,
            ``l_p1 + l_u``, mm.
        p: the model (its nominal geometry).
        iterations: fixed-point iterations at most of the fallback; they
            stop once no P_y moves by more than :data:`FIXED_POINT_TOL_MM`.

    Returns:
        (P, alpha_deg, valid): P (N, 3) in mm, the tilt in degrees, and a mask
        of the points where leg I closes (NaN elsewhere).
    """
    U = np.asarray(U_mm, dtype=float).reshape(-1, 3)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        P, alpha, valid, sure = _platform_of_tool_tip_newton(U, float(d_pu_mm), p)
        rest = np.flatnonzero(~sure)
        if len(rest):
            P[rest], alpha[rest], valid[rest] = _platform_of_tool_tip_fixed_point(U[rest], d_pu_mm, p, iterations)
    P[~valid] = np.nan
    return P, np.where(valid, np.degrees(alpha), np.nan), valid


def _platform_of_tool_tip_newton(U, d: float, p: Params):
    """P (N, 3) mm, alpha (rad), validity, and where certified: the Newton path of platform_of_tool_tip."""
    N = len(U)
    x, sy = U[:, 0], np.sign(U[:, 1])
    uy = np.abs(U[:, 1])
    P = np.full((N, 3), np.nan)
    alpha = np.full(N, np.nan)
    valid = np.zeros(N, dtype=bool)
    sure = np.zeros(N, dtype=bool)
    finite = np.all(np.isfinite(U), axis=1)
    flat = finite & (uy == 0.0)  # alpha = 0, P_y = 0: decided by the validity at y = 0 alone
    if flat.any():
        valid[flat] = _leg_one(p, x[flat], 0.0 * x[flat])[2]
        alpha[flat] = 0.0
        P[flat] = np.c_[x[flat], 0.0 * x[flat], U[flat, 2] - d]
        sure[flat] = True
    go = np.flatnonzero(finite & (uy > 0.0))
    if not len(go):
        return P, alpha, valid, sure
    eq = _ToolTipEquation(p, x[go], uy[go], d)
    a, ok = eq.roots_by_newton()
    rest = np.flatnonzero(~ok)
    if len(rest):
        eq.roots_by_scan(rest, a, ok)
    v = eq.uy - d * np.sin(a)
    sure[go], valid[go] = ok, ok
    # leg I closes at no P_y between |U_y| - d_pu and |U_y| (x beyond its reach, or y too far): not valid, no fallback
    sure[go] |= (eq.Q <= 0.0) | (np.sqrt(np.maximum(eq.Q, 0.0)) <= eq.uy - abs(d))
    alpha[go] = -sy[go] * a
    P[go] = np.c_[eq.x, sy[go] * v, U[go, 2] - d * np.cos(a)]
    return P, alpha, valid, sure


class _ToolTipEquation:
    """Eq. 17 with the leg-I closure as one equation ``H(a) = 0`` in ``a = |alpha|`` (rad), for points with U_y != 0.

    ``|P_y| = |U_y| - d_pu sin a``; ``H(a) = h(a, |P_y|)`` of :func:`_h`.
    Attributes: x, uy (M,) the points' U_x and |U_y|, mm; Q their leg-I
    quantity at |P_y| = |U_y|; d the distance d_pu, mm.
    """

    def __init__(self, p: Params, x, uy, d: float):
        self.p, self.x, self.uy, self.d = p, x, uy, d
        self.Q = _leg_one(p, x, uy)[0]
        self.alpha1 = np.arccos(p.r1 / p.R1)

    def residual(self, v, i):
        """H (M, 1) and dH/da (M, 1, 1) at a = v[:, 0] for the points ``i``."""
        a = v[:, 0]
        h, dh_da, dh_dy = _h(self.p, a, self.uy[i] - self.d * np.sin(a), self.Q[i])
        return h[:, None], (dh_da - dh_dy * self.d * np.cos(a))[:, None, None]

    def certified(self, i, at, converged):
        """Where the roots ``at`` of points ``i`` are the only root of the bracket at the P they give."""
        v = self.uy[i] - self.d * np.sin(at)
        Q, a_lo, good = _leg_one(self.p, self.x[i], v)
        good &= _h(self.p, a_lo, v, Q)[0] >= 0.0
        return good & converged & (v > 0.0) & (at > a_lo) & (at < self.alpha1) & _only_root(self.p, at, v, Q, a_lo)

    def roots_by_newton(self):
        """Roots a (M,) and where certified: batch Newton from the small-angle seed, then from eighths of alpha1.

        Eq. 17 can have two solutions near the reach of leg I: where the
        small-angle seed's root is not the certified one, Newton starts again
        (only the points not yet certified).
        """
        M, alpha1 = len(self.x), self.alpha1
        ok, a = np.zeros(M, dtype=bool), np.full(M, np.nan)
        seeds = [np.clip(_seed(self.p, self.uy, self.Q), 0.0, alpha1)]
        seeds += [np.full(M, f * alpha1) for f in np.arange(1, 8) / 8.0]
        for seed in seeds:
            todo = np.flatnonzero(~ok)
            if not len(todo):
                break
            res = newton.solve(
                lambda v, i, todo=todo: self.residual(v, todo[i]),
                seed[todo, None],
                ftol=1e-12,
                accept=1e-9,
                xtol=1e-15,
                project=lambda v, i: np.clip(v, 0.0, alpha1),
            )
            at = res.x[:, 0]
            good = self.certified(todo, at, res.converged)
            first = np.isnan(a[todo])
            a[todo[good | first]] = at[good | first]
            ok[todo[good]] = True
        return a, ok

    def roots_by_scan(self, rest, a, ok) -> None:
        """A scan of H over [0, alpha1] and a bisection in each change of sign, first certified root kept (in place)."""
        grid = np.linspace(0.0, self.alpha1, 65)
        H = np.stack([self.residual(np.full((len(rest), 1), g), rest)[0][:, 0] for g in grid], axis=1)
        for j in range(64):
            todo = rest[~ok[rest] & (H[:, j] > 0.0) & (H[:, j + 1] <= 0.0)]
            if not len(todo):
                continue
            lo, hi = np.full(len(todo), grid[j]), np.full(len(todo), grid[j + 1])
            for _ in range(52):
                mid = 0.5 * (lo + hi)
                up = self.residual(mid[:, None], todo)[0][:, 0] > 0.0
                lo, hi = np.where(up, mid, lo), np.where(up, hi, mid)
            at = 0.5 * (lo + hi)
            closed = np.abs(self.residual(at[:, None], todo)[0][:, 0]) <= 1e-9
            good = self.certified(todo, at, closed)
            a[todo[good]] = at[good]
            ok[todo[good]] = True


def ik_of_tool_tip(U_mm, d_pu_mm: float, p: Params):
    """Inverse kinematics of tool-tip points on the ideal machine: Eq. 17 solved for P, then the closed form.

    :func:`platform_of_tool_tip` then :func:`rho_of_pose` at its alpha (which
    is :func:`ik`'s alpha at that P: the same certified root), so the leg-I
    closure is solved once.

    Args:
        U_mm: tool-tip points (N, 3), mm, world frame.
        d_pu_mm: distance P to tool tip along the platform z axis, mm (0: U is P).
        p: the model (its nominal geometry).

    Returns:
        (rho, alpha_deg, P, valid): strokes (N, 3) mm, tilt (N,) degrees,
        P (N, 3) mm (NaN where not valid) and the mask of points reachable in
        the working mode, as :func:`ik` (strokes not checked).
    """
    U = np.asarray(U_mm, dtype=float).reshape(-1, 3)
    if d_pu_mm:
        P, alpha_deg, valid = platform_of_tool_tip(U, d_pu_mm, p)
        rho = rho_of_pose(P[:, 0], P[:, 1], P[:, 2], np.radians(alpha_deg), p)
        valid &= np.all(np.isfinite(rho), axis=-1)
        rho = np.where(valid[:, None], rho, np.nan)
        alpha_deg = np.where(valid, alpha_deg, np.nan)
    else:
        P = U.copy()
        rho, alpha_deg, valid = ik(U[:, 0], U[:, 1], U[:, 2], p)
    P[~valid] = np.nan
    return rho, alpha_deg, P, valid


#: Largest miss of Eq. 17 (mm) of a fallback fixed point still counted a solution: where the fixed point does not
#: contract (near the reach of leg I) its last iterate can be far from any P of the tool tip.
FIXED_POINT_MISS_MM = 1e-9


def _platform_of_tool_tip_fixed_point(U, d_pu_mm: float, p: Params, iterations: int):
    """P (N, 3) mm, alpha (rad) and validity by the fixed point in P_y: the fallback of platform_of_tool_tip.

    The bracketed alpha (:func:`_alpha_rad_bracketed`) at every step; an end
    point that misses Eq. 17 by more than :data:`FIXED_POINT_MISS_MM` is not valid.
    """
    Py = U[:, 1].copy()
    for _ in range(iterations):
        alpha, _ = _alpha_rad_bracketed(U[:, 0], Py, p, 45)
        Py, before = U[:, 1] + d_pu_mm * np.sin(alpha), Py
        if not np.any(np.abs(Py - before) > FIXED_POINT_TOL_MM):  # converged (NaN rows aside)
            break
    alpha, valid = _alpha_rad_bracketed(U[:, 0], Py, p, 45)
    valid &= np.abs(U[:, 1] + d_pu_mm * np.sin(alpha) - Py) <= FIXED_POINT_MISS_MM
    return np.c_[U[:, 0], Py, U[:, 2] - d_pu_mm * np.cos(alpha)], alpha, valid

"""The paper's geometric method (section III, Steps 1-15), an independent path.

Nothing here touches the multibody side (no Pinocchio, no closure solver):
the method starts from the model file alone. Lengths in mm, angles in
radians unless a name ends in ``_deg``; the paper's frame (z down).

Per platform tilt alpha, leg I virtually cut (Step 1), each studied rod
(11, 12, 21, 31: rods 22 and 32 translate 21 and 31) bounds the horizontal
position of P:

* leg length and stroke (2V): in the plane z = z_P, the annulus
  ``r_in <= |h| <= r_out`` about the imaginary base centre ``A' = A - b(alpha)``
  (its projection, used for S1, is the disk ``|h| <= L``);
* base joint limit (3V): the interior of the curve ``A' + L (u_x, u_y)``,
  ``u = H_base Ry(delta) Rx(beta) e_z`` along the GLK boundary;
* platform joint limit (4V): the same with ``u = -Rx(alpha) H_plat Ry(d) Rx(b) e_z``;
* the box of section C (1V), alpha = 0 forms of Eqs. 7-9.

``S1(alpha)`` intersects the box and the projections; ``S2(alpha, z)`` adds
the annuli; the slice ``W(z)`` keeps the part of the half ellipse of leg I's
closure (Eq. 6, sign rule of Eq. 15) inside S2; z and alpha are scanned
with constant steps. 2-D regions are shapely polygons whose curves are
sampled finely enough for a chord error below ``CHORD_MM``.

Volume: each slice's area by the change of variables (x, alpha) -> (x, y)
along the ellipse, ``|dy/dalpha| dx``; for the tool tip U (Eq. 17) the
Jacobian of (x, alpha, z_P) -> U, ``|dy/dalpha - d_pu cos alpha| dx``.
"""

from __future__ import annotations

import functools
import io
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely
from shapely.geometry import Polygon, box

from verne_mb import files
from verne_mb.exceptions import InputError
from verne_mb.model.params import Params
from verne_mb.rotations import housing_rotation, rot_x

#: The rods the method studies (paper section III-A).
STUDIED = ("11", "12", "21", "31")
#: Largest chord error of a sampled circle or curve, mm.
CHORD_MM = 0.05


def _circle(radius: float, centre=(0.0, 0.0)) -> Polygon:
    """A circle as a polygon with chord error below CHORD_MM / 2."""
    step = 2.0 * math.acos(max(-1.0, 1.0 - 0.5 * CHORD_MM / radius)) if radius > 0 else math.pi
    n = max(16, math.ceil(2 * math.pi / step))
    t = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    return Polygon(np.c_[centre[0] + radius * np.cos(t), centre[1] + radius * np.sin(t)])


def glk_boundary(p: Params, step_deg: float = 0.25) -> np.ndarray:
    """The INA GLK 3 limit boundary (K, 2) in the (delta, beta) plane, radians.

    The upper branch beta = +beta_max(delta) from -delta_max to +delta_max,
    then the lower branch back (every tabulated point included). With 0.25
    deg steps in delta a rod direction turns by under 0.75 deg between
    points: a chord error below 0.015 mm on a 700 mm rod.
    """
    d_tab, b_tab = np.asarray(p.glk_delta_deg), np.asarray(p.glk_beta_max_deg)
    dmax = d_tab[-1]
    d = np.union1d(np.arange(-dmax, dmax + 1e-9, step_deg), np.r_[-d_tab, d_tab])
    b = np.interp(np.abs(d), d_tab, b_tab)
    upper = np.c_[d, b]
    lower = np.c_[d[::-1], -b[::-1]]
    if b_tab[-1] == 0.0:
        lower = lower[1:-1]  # the branches meet at (+-delta_max, 0)
    return np.radians(np.vstack([upper, lower]))


def _housing_directions(boundary: np.ndarray) -> np.ndarray:
    """Unit directions (K, 3) ``Ry(delta) Rx(beta) e_z`` along a boundary, in the housing's frame (Eq. 10-11)."""
    d, b = boundary[:, 0], boundary[:, 1]
    return np.c_[np.sin(d) * np.cos(b), -np.sin(b), np.cos(d) * np.cos(b)]


def _directions(H: np.ndarray, local: np.ndarray) -> np.ndarray:
    """The directions ``local`` (K, 3) of :func:`_housing_directions` in the frame the housing rotation H maps to."""
    return local @ H.T


@functools.cache
def _disk(radius: float) -> Polygon:
    """:func:`_circle` about the origin, built once per radius (a region is clipped to its rod's disk)."""
    return _circle(radius)


def _region(points_xy: np.ndarray, L: float) -> Polygon:
    """The interior of a traced curve, kept inside the disk |h| <= L."""
    poly = shapely.make_valid(Polygon(points_xy))
    return poly.intersection(_disk(float(L))) if not poly.is_empty else poly


@dataclass
class GeometricModel:
    """The regions of the geometric method for one model file.

    Attributes:
        p: the model (mm, degrees).
        boundary: the GLK boundary (K, 2), radians.
        base_shapes: per studied rod, the base joint region (3V) relative to
            A' (it does not depend on alpha: the base housing is fixed).
    """

    p: Params
    boundary: np.ndarray = field(init=False)
    _local: np.ndarray = field(init=False, repr=False)  # the boundary's directions in a housing's frame
    base_shapes: dict = field(init=False)
    _s1_cache: dict = field(init=False, default_factory=dict)
    _platform_cache: dict = field(init=False, default_factory=dict)

    def __post_init__(self):
        p = self.p
        self.boundary = glk_boundary(p)
        self._local = _housing_directions(self.boundary)
        self.base_shapes = {}
        for rod in STUDIED:
            u = _directions(housing_rotation(*p.housings["A" + rod]), self._local)
            self.base_shapes[rod] = _region(p.rod_length(rod) * u[:, :2], p.rod_length(rod))
            shapely.prepare(self.base_shapes[rod])
        self.alpha1 = math.acos(p.r1 / p.R1)  # Eq. 16
        self._box = self.box_xy()
        shapely.prepare(self._box)

    @property
    def studied(self) -> tuple[str, ...]:
        """The rods whose regions the method intersects (:data:`STUDIED`)."""
        return STUDIED

    # -- per rod ---------------------------------------------------------------
    def offset(self, rod: str, alpha: float) -> np.ndarray:
        """b_ij(alpha) = Rx(alpha) b_ij, mm."""
        return rot_x(alpha) @ self.p.platform_joint(rod)

    def centre(self, rod: str, alpha):
        """The imaginary base centre A'_ij (x, y), mm, at tilt alpha (rad; arrays broadcast).

        It is A_xy minus the (x, y) of Rx(alpha) b_ij.
        """
        ax, ay = self.p.base_joint_xy(rod)
        bx, by, _ = self.p.platform_joint(rod)  # b_z = 0 for every joint
        return np.stack(np.broadcast_arrays(ax - bx + 0.0 * np.asarray(alpha), ay - by * np.cos(alpha)), axis=-1)

    def platform_shape(self, rod: str, alpha: float) -> Polygon:
        """The platform joint region (4V) relative to A', at tilt alpha (prepared, cached)."""
        key = (rod, round(float(alpha), 12))
        if key not in self._platform_cache:
            H = rot_x(alpha) @ housing_rotation(*self.p.housings["B" + rod])
            u = -_directions(H, self._local)
            shape = _region(self.p.rod_length(rod) * u[:, :2], self.p.rod_length(rod))
            shapely.prepare(shape)
            if len(self._platform_cache) > 20000:
                self._platform_cache.clear()
            self._platform_cache[key] = shape
        return self._platform_cache[key]

    def in_S1(self, alpha: float, x, y) -> np.ndarray:
        """Membership of points (x, y), mm, in S1(alpha), alpha in rad.

        A point is in S1 when it is in the box and, for every studied rod,
        in its disk and both joint regions (tested in each rod's own frame
        about A'). The same set as the polygon :meth:`S1`, without building
        the intersection.
        """
        x = np.asarray(x, float)
        return _in_S1_points(self, x, np.asarray(y, float), np.full(x.shape, float(alpha)), None)

    def box_xy(self) -> Polygon:
        """Section C: x in (d2 - D2, d1 - D1) (Eq. 7), y in (r4 - R2 - L3, L2 + R2 - r4) (Eq. 8)."""
        p = self.p
        return box(p.d2 - p.D2, p.r4 - p.R2 - p.L3, p.d1 - p.D1, p.L2 + p.R2 - p.r4)

    def z_range(self, tool_mm: float) -> tuple[float, float]:
        """Eq. 9 at alpha = 0: z_P in (z_hood + l_p2, z_table - d_pu)."""
        p = self.p
        return p.z_hood + p.l_p2, p.z_table - (p.l_p1 + tool_mm)

    def rod_regions(self, rod: str, alpha: float) -> dict[str, Polygon]:
        """The three projected regions of one rod, placed about A'(alpha)."""
        c = self.centre(rod, alpha)
        L = self.p.rod_length(rod)
        move = lambda g: shapely.transform(g, lambda xy: xy + c)  # noqa: E731
        return {
            "disk": _circle(L, c),
            "base": move(self.base_shapes[rod]),
            "platform": move(self.platform_shape(rod, alpha)),
        }

    def S1(self, alpha: float) -> Polygon:
        """Step 3: box, leg lengths (projected) and joint limits intersected."""
        key = round(alpha, 12)
        if key not in self._s1_cache:
            region = self.box_xy()
            for rod in STUDIED:
                for g in self.rod_regions(rod, alpha).values():
                    region = region.intersection(g)
            shapely.prepare(region)
            if len(self._s1_cache) > 4096:
                self._s1_cache.clear()
            self._s1_cache[key] = region
        return self._s1_cache[key]

    def annulus_radii(self, rod: str, alpha, z):
        """(r_in, r_out), mm, of the stroke annulus of a rod in the plane z (mm).

        Arrays broadcast; r_in > r_out where the annulus is empty.
        """
        p = self.p
        L = p.rod_length(rod)
        b_z = np.sin(alpha) * p.platform_joint(rod)[1]  # z of Rx(alpha) b_ij
        zeta_lo = z + b_z - p.rho_max
        zeta_hi = z + b_z - p.rho_min
        r_in = np.sqrt(np.maximum(L**2 - np.minimum(zeta_hi, L) ** 2, 0.0))
        r_out = np.sqrt(np.maximum(L**2 - np.maximum(zeta_lo, 0.0) ** 2, 0.0))
        empty = (zeta_hi <= 0) | (zeta_lo >= L)
        return np.where(empty, np.inf, r_in), np.where(empty, -np.inf, r_out)

    def S2(self, alpha: float, z: float) -> Polygon:
        """Step 8, in general: S1 intersected with every rod's annulus at z."""
        region = self.S1(alpha)
        for rod in STUDIED:
            r_in, r_out = self.annulus_radii(rod, alpha, z)
            if not r_in <= r_out:
                return Polygon()
            c = self.centre(rod, alpha)
            ring = _circle(float(r_out), c)
            if r_in > 0:
                ring = ring.difference(_circle(float(r_in), c))
            region = region.intersection(ring)
        return region

    def I2(self, alpha: float) -> tuple[float, float]:
        """The z interval (mm) where every annulus is the full disk (r_in = 0, r_out = L).

        S2 = S1 there (the paper's I2, with the b_z shifts).
        """
        lo, hi = -math.inf, math.inf
        for rod in STUDIED:
            L = self.p.rod_length(rod)
            b_z = self.offset(rod, alpha)[2]
            lo = max(lo, self.p.rho_min + L - b_z)  # zeta_hi >= L
            hi = min(hi, self.p.rho_max - b_z)  # zeta_lo <= 0
        return lo, hi

    # -- leg I closure ------------------------------------------------------------
    def ellipse(self, alpha):
        """Eq. 6 at tilt alpha (rad): centre x, semi-axis a (along x), signed y coefficient beta, mm.

        The half ellipse is y = beta * sin(t), x = c + a cos(t), t in
        [0, pi]; beta = -R1 sin(alpha) a / sqrt(m), so sign(y) =
        -sign(alpha) (Eq. 15).
        """
        p = self.p
        m = p.R1**2 + p.r1**2 - 2 * p.R1 * p.r1 * np.cos(alpha)
        a = np.sqrt(np.maximum(p.L1**2 - m, 0.0))
        beta = -p.R1 * np.sin(alpha) * a / np.sqrt(m)
        return p.d1 - p.D1, a, beta

    def alpha_of(self, x, y, iterations: int = 60):
        """Tilt alpha (rad) of P = (x, y), mm, by Eq. 5 with the sign rule of Eq. 15.

        The root of (x - c)^2 / a^2 + y^2 / b^2 = 1 in (0, alpha1) with
        sign(alpha) = -sign(y), by bisection (|y| grows with |alpha| at
        fixed x). NaN where there is none.
        """
        x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
        c, _, _ = self.ellipse(0.0)

        def g(a_abs):
            _, a, beta = self.ellipse(a_abs)
            with np.errstate(divide="ignore", invalid="ignore"):
                return (x - c) ** 2 / a**2 + y**2 / beta**2 - 1.0

        lo = np.full(x.shape, 1e-12)
        hi = np.full(x.shape, self.alpha1)
        ok = (g(hi) < 0.0) & (np.abs(y) > 0)
        for _ in range(iterations):
            mid = 0.5 * (lo + hi)
            above = g(mid) > 0.0
            lo = np.where(above, mid, lo)
            hi = np.where(above, hi, mid)
        a_abs = 0.5 * (lo + hi)
        alpha = np.where(y > 0, -a_abs, a_abs)
        on_segment = (y == 0) & (np.abs(x - c) <= self.ellipse(0.0)[1])
        return np.where(ok, alpha, np.where(on_segment, 0.0, np.nan))


@dataclass(frozen=True)
class Workspace:
    """The result of a scan (Steps 5-15) for several tool lengths.

    Attributes:
        tools: tool lengths l_u, mm.
        z: the scan's z midpoints, mm.
        alpha: the scan's alpha midpoints, rad.
        dz: the z step, mm.
        dalpha: the alpha step, rad.
        volume: {(tool, "P" | "U"): m^3}.
        f1: per tool, rows (z, alpha_deg, x_start, y_start, x_end, y_end) of the kept arcs (mm, deg).
    """

    tools: tuple[float, ...]
    z: np.ndarray
    alpha: np.ndarray
    dz: float
    dalpha: float
    volume: dict
    f1: dict


def scan(
    gm: GeometricModel,
    tools=(0.0, 50.0, 100.0, 150.0, 200.0),
    dz: float = 5.0,
    dalpha_deg: float = 0.1,
    dt_mm: float = 0.5,
    shortcut: bool = True,
) -> Workspace:
    """The complete workspace (Steps 5-15) of P and of the tool tip.

    Args:
        gm: the geometric model.
        tools: tool lengths l_u, mm.
        dz: z step, mm (midpoint rule over the box's z range).
        dalpha_deg: alpha step, degrees (midpoints over (-alpha1, alpha1)).
        dt_mm: arc-length step along the half ellipse, mm.
        shortcut: inside I2 use S1 for S2 (Step 7); False computes the
            annuli everywhere.
    """
    p = gm.p
    tools = tuple(float(t) for t in tools)
    z, dz = _z_midpoints(gm, tools, dz)
    alpha, dal = _alpha_midpoints(gm, dalpha_deg)
    z_cut = {t: gm.z_range(t)[1] for t in tools}
    vol = {(t, pt): 0.0 for t in tools for pt in ("P", "U")}
    f1 = {t: [] for t in tools}
    for a in alpha:
        c, a_x, beta = gm.ellipse(a)
        if not a_x > 0:
            continue
        n_t = max(8, math.ceil(math.pi * max(a_x, abs(beta)) / dt_mm))
        t = (np.arange(n_t) + 0.5) * math.pi / n_t
        x, y = c + a_x * np.cos(t), beta * np.sin(t)
        in1 = gm.in_S1(a, x, y)
        if not in1.any():
            continue
        idx1 = np.flatnonzero(in1)
        x_all, y_all = x, y
        x, y, t = x[in1], y[in1], t[in1]
        dy_dalpha_dx = _dy_dalpha_dx(gm, a, a_x, beta, t)
        w_P = np.abs(dy_dalpha_dx) * (math.pi / n_t)
        dx_dt = a_x * np.sin(t)
        keep = _in_S2(gm, a, x, y, z, shortcut)
        for tool in tools:
            d_pu = p.l_p1 + tool
            in_box = z < z_cut[tool]
            kz = keep & in_box[:, None]
            kz &= (z[:, None] + d_pu * math.cos(a)) <= p.z_table  # Step 13: z_U <= z_table
            w_U = np.abs(dy_dalpha_dx - d_pu * math.cos(a) * dx_dt) * (math.pi / n_t)
            sP = kz @ w_P
            vol[(tool, "P")] += float(sP.sum()) * dal * dz
            vol[(tool, "U")] += float((kz @ w_U).sum()) * dal * dz
            f1[tool] += _kept_arcs(kz, idx1, z, a, x_all, y_all)
    volume = {k: v * 1e-9 for k, v in vol.items()}
    return Workspace(tools, z, alpha, dz, dal, volume, {t: np.array(rows).reshape(-1, 6) for t, rows in f1.items()})


def _z_midpoints(gm: GeometricModel, tools: tuple, dz: float) -> tuple[np.ndarray, float]:
    """The z midpoints (mm) over the box's z range for every tool, at most ``dz`` mm apart, and their step (mm)."""
    p = gm.p
    z_lo = p.z_hood + p.l_p2
    z_hi = max(gm.z_range(t)[1] for t in tools)
    nz = max(1, math.ceil((z_hi - z_lo) / dz - 1e-9))
    z = z_lo + (np.arange(nz) + 0.5) * (z_hi - z_lo) / nz
    return z, (z_hi - z_lo) / nz


def _alpha_midpoints(gm: GeometricModel, dalpha_deg: float) -> tuple[np.ndarray, float]:
    """The tilt midpoints over (-alpha1, alpha1), rad, at most ``dalpha_deg`` degrees apart, and their step (rad)."""
    na = max(2, math.ceil(2 * gm.alpha1 / math.radians(dalpha_deg) - 1e-9))
    dal = 2 * gm.alpha1 / na
    return -gm.alpha1 + (np.arange(na) + 0.5) * dal, dal


def _dy_dalpha_dx(gm: GeometricModel, a: float, a_x: float, beta: float, t: np.ndarray) -> np.ndarray:
    """(dy/dalpha)|x dx/dt along the half ellipse of tilt ``a`` (rad) at parameters ``t`` (rad), mm^2 per rad.

    The derivatives of the semi-axes in alpha (smooth) by central differences (1e-6 rad), for the Jacobians.
    """
    h = 1e-6
    _, a_p, b_p = gm.ellipse(a + h)
    _, a_m, b_m = gm.ellipse(a - h)
    da, db = (a_p - a_m) / (2 * h), (b_p - b_m) / (2 * h)
    return db * a_x * np.sin(t) ** 2 + beta * da * np.cos(t) ** 2


def _in_S2(gm: GeometricModel, a: float, x: np.ndarray, y: np.ndarray, z: np.ndarray, shortcut: bool) -> np.ndarray:
    """(nz, n) bool: the points (x, y) (mm) of tilt ``a`` (rad) in S2 at each height z (mm).

    S2 is the annuli of the studied rods, except inside I2 where they are full disks (with ``shortcut``).
    """
    nz = len(z)
    keep = np.ones((nz, len(x)), dtype=bool)
    lo2, hi2 = gm.I2(a)
    outside = ~((z >= lo2) & (z <= hi2)) if shortcut else np.ones(nz, dtype=bool)
    if outside.any():
        zo = z[outside]
        k = np.ones((len(zo), len(x)), dtype=bool)
        for rod in STUDIED:
            cx, cy = gm.centre(rod, a)
            d2 = (x - cx) ** 2 + (y - cy) ** 2
            r_in, r_out = gm.annulus_radii(rod, a, zo)
            k &= (d2[None, :] >= (r_in**2)[:, None]) & (d2[None, :] <= (r_out**2)[:, None])
        keep[outside] = k
    return keep


def _kept_arcs(kz: np.ndarray, idx1: np.ndarray, z: np.ndarray, a: float, x_all, y_all) -> list[tuple]:
    """The f1 rows of one tilt: per height, each run of kept points along the whole arc (gaps included).

    Args:
        kz: (nz, n) bool, the points of S1 kept at each height.
        idx1: the indices of the points of S1 along the whole arc.
        z: the heights, mm.
        a: the tilt, rad.
        x_all: the whole arc's points, x, mm.
        y_all: the whole arc's points, y, mm.

    Returns:
        ``(z_mm, alpha_deg, x_start_mm, y_start_mm, x_end_mm, y_end_mm)`` per run.
    """
    rows = []
    full = np.zeros(len(x_all), dtype=bool)
    for iz in np.flatnonzero(kz.any(axis=1)):
        full[:] = False
        full[idx1[kz[iz]]] = True
        for s, e in _runs(full):  # runs along the whole arc, gaps included
            rows.append((z[iz], math.degrees(a), x_all[s], y_all[s], x_all[e], y_all[e]))
    return rows


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) index of each run of True values."""
    padded = np.zeros(len(mask) + 2, dtype=np.int8)
    padded[1:-1] = mask
    d = padded[1:] - padded[:-1]
    starts = np.flatnonzero(d == 1)
    ends = np.flatnonzero(d == -1) - 1
    return list(zip(starts, ends))


def f2_points(gm: GeometricModel, f1_rows: np.ndarray, dx_mm: float = 10.0) -> np.ndarray:
    """Step 10: points (x, y, z, alpha_deg), mm and deg, along the kept arcs of ``f1``.

    x is stepped by ``dx_mm`` and y follows from Eq. 6 on the arc's half.
    """
    out = []
    for z, a_deg, x0, _y0, x1, _y1 in f1_rows:
        a = math.radians(a_deg)
        c, a_x, beta = gm.ellipse(a)
        lo, hi = min(x0, x1), max(x0, x1)
        xs = np.arange(math.ceil(lo / dx_mm) * dx_mm, hi + 1e-9, dx_mm)
        if len(xs) == 0:
            continue
        s = np.sqrt(np.clip(1 - ((xs - c) / a_x) ** 2, 0.0, 1.0))
        # which branch of the arc (t < pi/2: x > c) the run lies on is kept by sign(x - c)
        out.append(np.column_stack((xs, beta * s, np.full(len(xs), z), np.full(len(xs), a_deg))))
    return np.vstack(out) if out else np.zeros((0, 4))


def _in_S1_points(gm: GeometricModel, x, y, alpha, alpha_bin_deg: float | None) -> np.ndarray:
    """Membership of points in S1 at their own alpha.

    The box, the disks about A'(alpha) exactly, the base joint regions
    (fixed shapes about A'), the platform joint regions from polygons built
    per alpha bin (per distinct alpha when ``alpha_bin_deg`` is None).
    """
    p = gm.p
    if alpha_bin_deg is None:
        levels, bins = np.unique(alpha, return_inverse=True)
        step = None
    else:
        step = math.radians(alpha_bin_deg)
        bins = np.round(alpha / step).astype(np.int64)
    inside = shapely.contains_xy(gm._box, x, y)
    for rod in STUDIED:
        c = gm.centre(rod, alpha)
        hx, hy = x - c[..., 0], y - c[..., 1]
        L = p.rod_length(rod)
        inside &= hx * hx + hy * hy <= L * L
        inside[inside] = shapely.contains_xy(gm.base_shapes[rod], hx[inside], hy[inside])
        # each point against the region of its own bin, in one call (the points sorted by bin)
        idx = np.flatnonzero(inside)
        if not len(idx):
            break
        order = np.argsort(bins[idx], kind="stable")
        idx = idx[order]
        b_sorted = bins[idx]
        first = np.flatnonzero(np.r_[True, b_sorted[1:] != b_sorted[:-1]])
        shapes = [gm.platform_shape(rod, levels[b] if step is None else b * step) for b in b_sorted[first]]
        regions = np.repeat(np.array(shapes, dtype=object), np.diff(np.r_[first, len(idx)]))
        inside[idx] = shapely.contains_xy(regions, hx[idx], hy[idx])
    return inside


def _in_annuli(gm: GeometricModel, x, y, z, alpha) -> np.ndarray:
    """Every studied rod's stroke annulus holds P = (x, y, z) at tilt alpha (arrays broadcast)."""
    inside = np.ones(np.broadcast(x, y, z, alpha).shape, dtype=bool)
    for rod in STUDIED:
        c = gm.centre(rod, alpha)
        d2 = (x - c[..., 0]) ** 2 + (y - c[..., 1]) ** 2
        r_in, r_out = gm.annulus_radii(rod, alpha, z)
        inside &= (d2 >= r_in**2) & (d2 <= r_out**2)
    return inside


def classify(gm: GeometricModel, x, y, z, tool_mm: float = 0.0, alpha_bin_deg: float = 0.005):
    """Whether P = (x, y, z), mm, is in the workspace by the same regions (section G).

    alpha from Eq. 5 with the sign rule, then (x, y) against S2(alpha, z):
    the box, the disks and annuli exactly about A'(alpha), the base joint
    regions (fixed shapes about A'), the platform joint regions from their
    polygons built per alpha bin of ``alpha_bin_deg`` (a region turns with
    alpha: within a bin its boundary moves by under 0.03 mm), the box's z
    range and z_U <= z_table.

    Returns:
        (inside, alpha): a mask, and the tilt in rad (NaN where leg I does
        not close).
    """
    x, y, z = np.broadcast_arrays(*(np.asarray(v, float) for v in (x, y, z)))
    x, y, z = x.ravel(), y.ravel(), z.ravel()
    p = gm.p
    alpha = gm.alpha_of(x, y)
    z_lo, z_hi = gm.z_range(tool_mm)
    inside = np.isfinite(alpha) & (z > z_lo) & (z < z_hi)
    a = np.where(np.isfinite(alpha), alpha, 0.0)
    inside &= z + (p.l_p1 + tool_mm) * np.cos(a) <= p.z_table
    inside &= _in_annuli(gm, x, y, z, a)
    inside[inside] = _in_S1_points(gm, x[inside], y[inside], a[inside], alpha_bin_deg)
    return inside, alpha


def classify_columns(
    gm: GeometricModel, x, y, z_of_column, tool_mm: float = 0.0, alpha_bin_deg: float = 0.005
) -> np.ndarray:
    """:func:`classify` for vertical columns: points (x[i], y[i], z) for every z of ``z_of_column`` (i, k).

    Lengths in mm. alpha and S1 depend on (x, y) alone, so they are found
    once per column. Returns (len(x), K) bool.
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    Z = np.asarray(z_of_column, float)
    p = gm.p
    alpha = gm.alpha_of(x, y)
    ok = np.isfinite(alpha)
    a = np.where(ok, alpha, 0.0)
    col = ok.copy()
    col[ok] = _in_S1_points(gm, x[ok], y[ok], a[ok], alpha_bin_deg)
    z_lo, z_hi = gm.z_range(tool_mm)
    inside = col[:, None] & (Z > z_lo) & (Z < z_hi)
    inside &= Z + (p.l_p1 + tool_mm) * np.cos(a)[:, None] <= p.z_table
    inside &= _in_annuli(gm, x[:, None], y[:, None], Z, a[:, None])
    return inside


# -- files and the command -----------------------------------------------------


def run(
    p: Params,
    tools,
    out_dir,
    dz: float = 5.0,
    dalpha_deg: float = 0.1,
    dt_mm: float = 0.5,
    f2_dx_mm: float = 10.0,
    figures: bool = True,
) -> dict:
    """The geometric method for ``tools`` (mm), written to ``out_dir``.

    The files: ``summary.json`` (the ``results`` shape of ``verne-mb
    sample``), ``f1_tool<L>mm.csv`` (kept arc bounds per z and alpha),
    ``f2_tool<L>mm.npz`` (points along them, Step 10) and, if ``figures``,
    the PNG figures; every one written atomically.

    Raises:
        InputError: a step that is not positive or a negative tool length,
            naming the argument.
    """
    tools = _checked_steps_and_tools(tools, dz=dz, dalpha_deg=dalpha_deg, dt_mm=dt_mm, f2_dx_mm=f2_dx_mm)
    out = files.prepare_directory(out_dir, "out_dir")
    t0 = time.perf_counter()
    gm = GeometricModel(p)
    ws = scan(gm, tools, dz, dalpha_deg, dt_mm)
    elapsed = time.perf_counter() - t0
    results = []
    for tool in tools:
        _write_f1_f2(gm, ws.f1[tool], tool, f2_dx_mm, out)
        for point in ("P", "U"):
            results.append({"tool_mm": tool, "point": point, "volume_m3": ws.volume[(tool, point)]})
    summary = {
        "method": "geometric (paper section III, Steps 1-15)",
        "steps": {
            "dz_mm": ws.dz,
            "dalpha_deg": math.degrees(ws.dalpha),
            "dt_mm": dt_mm,
            "f2_dx_mm": f2_dx_mm,
            "chord_mm": CHORD_MM,
        },
        "alpha1_deg": math.degrees(gm.alpha1),
        "elapsed_s": elapsed,
        "results": results,
    }
    if figures:
        # the plots import matplotlib, heavy: only when figures are asked for
        from verne_mb.geometric import plots as geometric_plots

        summary["figures"] = [str(f.name) for f in geometric_plots.all_figures(gm, ws, out)]
    files.write_json(out / "summary.json", summary)
    return summary


def _checked_steps_and_tools(tools, **steps: float) -> tuple[float, ...]:
    """The tool lengths (mm) as floats, after checking them (>= 0) and the ``steps`` (mm or deg, > 0).

    Raises:
        InputError: a step that is not positive or a negative tool length, naming the argument.
    """
    for name, v in steps.items():
        if not v > 0:
            raise InputError(f"expected a positive step, got {v:g}", parameter=name, value=v)
    tools = tuple(float(t) for t in tools)
    for t in tools:
        if not t >= 0:
            raise InputError(f"a tool length cannot be negative, got {t:g} mm", parameter="tools", value=t)
    return tools


def _write_f1_f2(gm: GeometricModel, f1: np.ndarray, tool: float, f2_dx_mm: float, out: Path) -> None:
    """Write one tool length's kept arc bounds (``f1_tool<L>mm.csv``) and points along them (``f2_tool<L>mm.npz``).

    Args:
        gm: the geometric model.
        f1: the kept arc bounds (n, 6): z, alpha, x, y of both ends (mm, deg).
        tool: the tool length l_u, mm.
        f2_dx_mm: x step of the f2 points, mm.
        out: the output directory.
    """
    csv = io.StringIO()
    np.savetxt(csv, f1, delimiter=",", header=_F1_HEADER, comments="", fmt="%.6f")
    files.write_text(out / f"f1_tool{tool:g}mm.csv", csv.getvalue())
    pts = f2_points(gm, f1, f2_dx_mm)
    files.write_npz(
        out / f"f2_tool{tool:g}mm.npz",
        {"points": pts.astype(np.float32), "columns": np.array(["x_mm", "y_mm", "z_mm", "alpha_deg"])},
        compressed=True,
    )


#: The columns of the f1 files.
_F1_HEADER = "z_mm,alpha_deg,x_start_mm,y_start_mm,x_end_mm,y_end_mm"

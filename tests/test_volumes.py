"""Boundary-corrected volumes of a grid plan: against closed forms and against much finer grids.

The change-of-variables volume counts each cell of the stroke grid whole or
not at all; the corrected estimate locates where the feasibility boundary
crosses the grid's edges (bisection on the multibody verdict) and integrates
along the grid lines through them (``volumes.BoundaryCorrection``).
"""

from __future__ import annotations

import math
import shutil
import tempfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from verne_mb.exceptions import InputError
from verne_mb.kinematics import analytic, closure
from verne_mb.verdict.checker import Checker, constraint_names
from verne_mb.workspace import sampling, volumes
from verne_mb.workspace.boundary import Crossings, edges, locate

# -- the estimator alone, on sets given by a formula ---------------------------


def _estimate_on_formula(n: int, phi, f=None) -> tuple[float, dict]:
    """Midpoint and corrected estimates of the integral of ``f`` over {phi < 0} in the unit cube, n cells a side.

    The crossings are found by bisection on ``phi`` itself to 1e-12 of an
    edge, so only the estimator's discretisation is measured.
    """
    x = (np.arange(n) + 0.5) / n
    X = np.stack(np.meshgrid(x, x, x, indexing="ij"), -1).reshape(-1, 3)
    F = phi(X) < 0
    axis, lower = edges(F.reshape(n, n, n))
    lo, hi = np.zeros(len(lower)), np.ones(len(lower))
    start = X[lower]
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        pts = start.copy()
        pts[np.arange(len(lower)), axis] += mid / n
        same = (phi(pts) < 0) == F[lower]
        lo, hi = np.where(same, mid, lo), np.where(same, hi, mid)
    plan = SimpleNamespace(n_per_axis=n, weight_m3=1.0 / n**3, step_mm=1.0 / n)
    det = np.where(F, 1.0 if f is None else f(X), 0.0)
    corr = volumes.BoundaryCorrection(plan, F, Crossings(axis, lower, 0.5 * (lo + hi), 1e-12)).estimate(det)
    return float(det.sum()) / n**3, corr


def test_a_tilted_plane_cuts_an_exact_volume():
    """A half-space x + 0.3 y + 0.2 z < 0.61 cuts the unit cube in exactly 0.61 - 0.15 - 0.1: the
    correction integrates the cut cells exactly, all but the half cells between the outermost centres
    and the cube's faces (at least 100 times closer than the midpoint rule), and within its uncertainty."""
    exact = 0.61 - 0.15 - 0.10
    plain, corr = _estimate_on_formula(23, lambda X: X @ np.array([1.0, 0.3, 0.2]) - 0.61)
    assert abs(corr["volume_m3"] - exact) < abs(plain - exact) / 100
    assert abs(corr["volume_m3"] - exact) <= corr["volume_stderr_m3"]


@pytest.mark.parametrize("centre_x", [0.5, 0.0])  # a ball inside the cube, a half ball on a face of the box
def test_a_ball_is_measured_to_second_order_and_within_its_uncertainty(centre_x):
    """A ball of radius 0.35 (whole, or cut in half by a face of the box), integrand 1 + x: the
    corrected error falls by about 4 when the cells halve (second order), is much smaller than the
    midpoint rule's, and lies within the printed uncertainty."""
    r, c = 0.35, np.array([centre_x, 0.5, 0.5])
    share = 1.0 if centre_x == 0.5 else 0.5
    # integral of 1 + x over the (half) ball: volume (1 + x of its centroid)
    centroid_x = centre_x if centre_x == 0.5 else 3 * r / 8
    exact = share * 4 / 3 * math.pi * r**3 * (1 + centroid_x)

    def run(n):
        return _estimate_on_formula(n, lambda X: ((X - c) ** 2).sum(axis=1) - r * r, lambda X: 1 + X[:, 0])

    plain, coarse = run(20)
    _, fine = run(40)
    e_coarse = abs(coarse["volume_m3"] - exact)
    e_fine = abs(fine["volume_m3"] - exact)
    assert e_coarse < 0.5 * abs(plain - exact)
    assert e_fine < e_coarse / 2.5
    for est in (coarse, fine):
        assert abs(est["volume_m3"] - exact) <= est["volume_stderr_m3"]


# -- on the multibody model: a boundary known in closed form --------------------

#: Left out: every constraint whose boundary has no closed form, so that the feasible set is the
#: working mode within the stroke, below the hood and above the table (paper Eqs. 9a, 9b, 14).
NO_CLOSED_FORM = ("glk_base", "glk_platform", "slider_leg")


def _closed_form_volumes(p, tool_mm: float, lo, hi, cell_mm: float = 2.0) -> dict:
    """Volumes (m^3) of the reachable sets of P and U below the hood and above the table, by columns.

    On the ideal machine alpha depends on (x, y) of P only (Eq. 5) and every
    rho_i = z + k_i(x, y), so over a column (x, y) the feasible z form one
    interval: the stroke, then z > z_hood + l_p2 cos(alpha) (hood) and
    z + d_pu cos(alpha) < z_table (table). V_P integrates its length over
    (x, y) on cells of ``cell_mm``. U = P + d_pu R_x(alpha) e_z shifts a
    column as a whole (x_U = x, y_U = y - d_pu sin(alpha)), so V_U weighs
    each column by |d y_U / d y| (alpha's derivative by central differences).
    """
    d_pu = p.l_p1 + tool_mm
    xs = np.arange(lo[0] + cell_mm / 2, hi[0], cell_mm)
    ys = np.arange(lo[1] + cell_mm / 2, hi[1], cell_mm)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    alpha, valid = analytic.alpha_rad_of_xy(X.ravel(), Y.ravel(), p)
    k = analytic.rho_of_pose(X.ravel(), Y.ravel(), np.zeros(X.size), alpha, p)  # rho at z = 0: k_i
    with np.errstate(invalid="ignore"):
        z_lo = np.maximum((p.rho_min - k).max(axis=1), p.z_hood + p.l_p2 * np.cos(alpha))
        z_hi = np.minimum((p.rho_max - k).min(axis=1), p.z_table - d_pu * np.cos(alpha))
        length = np.where(valid & np.all(np.isfinite(k), axis=1), np.clip(z_hi - z_lo, 0.0, None), 0.0)
    dalpha_dy = np.gradient(alpha.reshape(X.shape), cell_mm, axis=1).ravel()
    jac = np.abs(1.0 - d_pu * np.cos(alpha) * dalpha_dy)
    area = (cell_mm * 1e-3) ** 2
    return {"P": float(length.sum() * area * 1e-3), "U": float((length * jac).sum() * area * 1e-3)}


@pytest.fixture(scope="module")
def hood_and_table(nominal, tmp_path_factory):
    """A 40 mm grid of the paper model with a 100 mm tool, the limits without a closed form left out."""
    out = tmp_path_factory.mktemp("hood_and_table")
    plan = sampling.Plan.make(nominal, step_mm=40.0)
    tool = 100.0
    s = sampling.run(nominal, plan, [tool], "paper", out, workers=2, ignore=NO_CLOSED_FORM, meshes=False)
    return plan, tool, out, s


def test_crossings_on_the_hood_and_the_table_lie_on_their_closed_form_planes(nominal, hood_and_table):
    """Where a grid edge leaves the feasible set through the hood or the table alone, the crossing the
    multibody bisection returns lies on the closed-form surface z_P = z_hood + l_p2 cos(alpha) or
    z_P + d_pu cos(alpha) = z_table, to within the bisection's tolerance (dz_P / drho_a <= 1)."""
    plan, tool, out, _ = hood_and_table
    data = sampling.load(out)
    names = constraint_names("paper")
    n = plan.n_per_axis
    F = volumes.feasible_mask(data, 0, names, NO_CLOSED_FORM)
    checker = Checker(closure.build(nominal))
    seeds = closure.AssemblyMap.from_arrays(dict(np.load(out / sampling.MAP_FILE)))
    (cr,) = locate(checker, seeds, plan.rho_min, plan.step_mm, F.reshape(1, n, n, n), (tool,), "paper", NO_CLOSED_FORM)
    upper = cr.lower + np.array([n * n, n, 1])[cr.axis]
    bad = np.where(F[cr.lower], upper, cr.lower)  # the infeasible end
    bits = data["bits"][0][bad]
    d_pu = nominal.l_p1 + tool
    checked = 0
    for name, margin in (
        ("hood", lambda z, a: z - nominal.z_hood - nominal.l_p2 * np.cos(a)),
        ("table", lambda z, a: nominal.z_table - z - d_pu * np.cos(a)),
    ):
        only = (bits == 1 << names.index(name)) & data["closed"][bad]
        ijk = np.stack(np.unravel_index(cr.lower[only], (n,) * 3), axis=1)
        rho = plan.rho_min + (ijk + 0.5) * plan.step_mm
        rho[np.arange(len(rho)), cr.axis[only]] += cr.t[only] * plan.step_mm
        x, ok = analytic.fk(rho, nominal)
        assert ok.all()
        m = margin(x[:, 2], np.radians(x[:, 3]))
        assert np.abs(m).max() <= 1.05 * cr.tol * plan.step_mm, name
        checked += len(m)
    assert checked > 100


def test_volumes_below_the_hood_and_above_the_table_match_the_closed_form(nominal, hood_and_table):
    """With the joint and slider-leg limits left out, the feasible set is bounded by the stroke, the
    working mode, the hood and the table, all in closed form over task-space columns: the corrected
    volumes of P and U on the 40 mm grid lie within twice their printed uncertainty of it, and within 0.5%."""
    _, tool, _, s = hood_and_table
    bounds = s["results"][0]["bounds_mm"]
    lo = np.array([bounds["x"][0], bounds["y"][0]]) - 80.0
    hi = np.array([bounds["x"][1], bounds["y"][1]]) + 80.0
    exact = _closed_form_volumes(nominal, tool, lo, hi)
    for r in s["results"]:
        ref = exact[r["point"]]
        err = abs(r["volume_m3"] - ref)
        assert r["boundary"]["crossings"] > 1000
        assert err <= 2 * r["volume_stderr_m3"], (r, ref)
        assert err <= 0.005 * ref, (r, ref)


def test_a_random_plan_keeps_the_plain_estimate(nominal, tmp_path):
    """Random samples have no grid edges to bisect: their volume is the classic change of variables."""
    plan = sampling.Plan.make(nominal, samples=300, seed=3)
    s = sampling.run(nominal, plan, [0.0], "paper", tmp_path / "run", workers=1, meshes=False)
    for r in s["results"]:
        assert "boundary" not in r
        assert r["volume_m3"] == r["volume_uncorrected_m3"]
        assert r["volume_stderr_m3"] == r["volume_uncorrected_stderr_m3"]


# -- against much finer grids (slow) --------------------------------------------


#: Runs of the slow study, kept between sessions: a rerun reuses their chunks (the sampling's own
#: resume) and recomputes only the summaries, with the code under test.
CACHE = Path(tempfile.gettempdir()) / "verne_mb_test_volumes"


def _cached_run(p, step: float, tool: float, collisions: str) -> dict:
    """``sampling.run`` of a grid of ``step`` in the cache; a run of another model or format is replaced."""
    out = CACHE / f"{collisions}_{step:g}mm_tool{tool:g}"
    plan = sampling.Plan.make(p, step_mm=step)
    try:
        return sampling.run(p, plan, [tool], collisions, out, meshes=False)
    except InputError:  # the directory holds another run (model or chunk format changed)
        shutil.rmtree(out)
        return sampling.run(p, plan, [tool], collisions, out, meshes=False)


@pytest.mark.slow
@pytest.mark.parametrize(
    ("collisions", "tool", "fine_step"),
    [("paper", 0.0, 5.0), ("coal", 100.0, 6.875)],
)
def test_volumes_at_three_resolutions_are_within_twice_their_uncertainty_of_a_much_finer_run(
    nominal, collisions, tool, fine_step
):
    """P and U volumes on grids of 39.3, 20 and 13.75 mm lie within twice their printed uncertainty of
    the same volume on a grid of 5 mm (paper) or 6.875 mm (coal), and within 0.1% of it at the
    report's 20 mm (where the plain midpoint rule is some 0.4% off)."""
    fine = _cached_run(nominal, fine_step, tool, collisions)
    converged = {r["point"]: r for r in fine["results"]}
    for step in (40.0, 20.0, 13.75):
        s = _cached_run(nominal, step, tool, collisions)
        for r in s["results"]:
            ref = converged[r["point"]]
            v_conv = ref["volume_m3"]
            # the reference itself must be markedly more precise than what it judges
            assert ref["volume_stderr_m3"] <= 0.5 * r["volume_stderr_m3"], (step, r, ref)
            err = abs(r["volume_m3"] - v_conv)
            print(
                f"{collisions} tool {tool:g} {r['point']} {step:g} mm: V = {r['volume_m3']:.6f} "
                f"+- {r['volume_stderr_m3']:.6f}, uncorrected {r['volume_uncorrected_m3']:.6f}, "
                f"converged {v_conv:.6f} +- {ref['volume_stderr_m3']:.6f}: "
                f"{100 * (r['volume_m3'] / v_conv - 1):+.3f}% (uncorrected "
                f"{100 * (r['volume_uncorrected_m3'] / v_conv - 1):+.3f}%), "
                f"|dV| / sigma = {err / r['volume_stderr_m3']:.2f}"
            )
            assert err <= 2 * r["volume_stderr_m3"], (step, r, v_conv)
            if step == 20.0:
                assert err <= 1e-3 * v_conv, (r, v_conv)

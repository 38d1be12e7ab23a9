"""The batch Newton and the inverse kinematics on it: the answers of the old solvers and of the multibody model.

The solvers before issue 21 are frozen in ``tests/legacy_inverse.py`` (with
their provenance). Their tool-tip fixed point stopped once no point moved by
1e-10 mm, which leaves points with a slow contraction up to some 1e-8 mm
from their fixed point; it is run here to 1e-13 mm (its own algorithm,
iterated longer) so that the comparison measures the new solver, not the
old one's stopping rule.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from tests import legacy_inverse as legacy
from verne_mb.kinematics import analytic, closure, inverse, newton
from verne_mb.model import params
from verne_mb.workspace import volumes

AS_BUILT = Path(__file__).resolve().parent.parent / "models" / "examples" / "verne_as_built.toml"


@pytest.fixture(scope="module")
def built() -> params.Params:
    return params.load(AS_BUILT)


@pytest.fixture
def converged_legacy(monkeypatch):
    """The frozen solvers with their fixed point run to 1e-13 mm (see the module docstring)."""
    monkeypatch.setattr(legacy, "FIXED_POINT_TOL_MM", 1e-13)
    return legacy


def _tool_tips(p: params.Params, n: int, seed: int, d_pu: float) -> np.ndarray:
    x, y, z, alpha, _ = analytic.random_poses(p.ideal(), n, seed, (-320, -300, 650), (280, 300, 1400))
    return np.c_[analytic.tool_tip(x, y, z, alpha, d_pu)]


def test_batch_newton_finds_each_root_and_stops_each_point_on_its_own():
    c = np.array([4.0, 2.0, 1e6, 0.25, -1.0])

    def residual(x, i):
        return x**2 - c[i, None], 2.0 * x[:, :, None]

    res = newton.solve(residual, np.ones((5, 1)), ftol=1e-12, max_steps=60)
    ok = c > 0
    assert np.array_equal(res.converged, ok)
    np.testing.assert_allclose(res.x[ok, 0], np.sqrt(c[ok]), rtol=1e-14)
    assert res.status[~ok][0] != newton.CONVERGED
    assert res.steps[3] < res.steps[2]  # the far root takes more steps, the near one is not held back
    assert res.evaluations == res.steps.max() + 1


def test_damping_and_step_cap_converge_where_plain_newton_overshoots():
    # arctan: plain Newton diverges from |x0| > 1.39; damped, or capped steps, reach 0
    def residual(x, i):
        return np.arctan(x), (1.0 / (1.0 + x**2))[:, :, None]

    x0 = np.array([[0.5], [3.0], [-10.0]])
    plain = newton.solve(residual, x0, ftol=1e-12)
    assert plain.converged[0] and not plain.converged[1:].any()
    for kwargs in ({"damping": True}, {"step_cap": 0.5}):
        res = newton.solve(residual, x0, ftol=1e-12, max_steps=200, **kwargs)
        assert res.converged.all(), kwargs
        np.testing.assert_allclose(res.x[:, 0], 0.0, atol=1e-12)


def test_batch_newton_least_squares_and_skipped_points():
    # two equations, one unknown: x = 3 and 2 x = 6 (consistent); a NaN start is skipped
    def residual(x, i):
        return np.c_[x[:, 0] - 3.0, 2.0 * x[:, 0] - 6.0], np.tile([[[1.0], [2.0]]], (len(x), 1, 1))

    res = newton.solve(residual, np.array([[0.0], [np.nan]]), ftol=1e-12, damping=True)
    assert res.converged.tolist() == [True, False]
    assert res.status[1] == newton.SKIPPED
    assert res.x[0, 0] == pytest.approx(3.0, abs=1e-10)


def test_a_batch_result_cannot_be_changed_by_its_caller_and_leaves_the_start_alone():
    """newton.Result's arrays are read-only (a write raises) and its own: the caller's start is not
    moved by the solve, and the solutions stay what was returned."""
    c = np.array([4.0, 9.0])

    def residual(x, i):
        return x**2 - c[i, None], 2.0 * x[:, :, None]

    x0 = np.ones((2, 1))
    res = newton.solve(residual, x0, ftol=1e-12)
    assert np.array_equal(x0, np.ones((2, 1)))  # the start is the caller's
    assert not np.shares_memory(res.x, x0)
    for name in ("x", "f", "converged", "status", "steps"):
        a = getattr(res, name)
        with pytest.raises(ValueError, match="read-only"):
            a[0] = a[1]
        with pytest.raises(ValueError, match="read-only"):
            a[...] += 1
    view = res.x[:, 0]  # a view of the result's x is read-only as well
    with pytest.raises(ValueError, match="read-only"):
        view[0] = 0.0
    np.testing.assert_allclose(res.x[:, 0], [2.0, 3.0], rtol=0, atol=1e-12)
    x = res.x.copy()  # a copy is the caller's to change
    x[0] = 0.0
    assert res.x[0, 0] == pytest.approx(2.0)


def test_alpha_equals_the_bracketed_root_of_the_old_solver(nominal):
    rng = np.random.default_rng(7)
    x, y = rng.uniform(-600, 600, 40_000), rng.uniform(-600, 600, 40_000)
    y[:50] = 0.0
    a_old, v_old = legacy.alpha_rad_of_xy(x, y, nominal)
    a_new, v_new = analytic.alpha_rad_of_xy(x, y, nominal)
    assert np.array_equal(v_old, v_new)
    assert v_new.sum() > 20_000
    np.testing.assert_allclose(a_new[v_new], a_old[v_new], rtol=0, atol=1e-12)
    assert np.all(a_new[:50] == 0.0)


#: the longer tools (about 30 s each against the frozen solver) run with the slow studies
@pytest.mark.parametrize(
    "tool", [0.0, pytest.param(100.0, marks=pytest.mark.slow), pytest.param(200.0, marks=pytest.mark.slow)]
)
def test_tool_tip_to_platform_equals_the_pose_and_the_old_fixed_point(nominal, converged_legacy, tool):
    d_pu = nominal.l_p1 + tool
    x, y, z, alpha, _ = analytic.random_poses(nominal, 3000, 11, (-320, -300, 650), (280, 300, 1400))
    U = np.c_[analytic.tool_tip(x, y, z, alpha, d_pu)]
    P, a, v = analytic.platform_of_tool_tip(U, d_pu, nominal)
    # the pose the tool tip was made from (unique in the working mode)
    assert v.all()
    np.testing.assert_allclose(P, np.c_[x, y, z], rtol=0, atol=1e-9)
    np.testing.assert_allclose(a, alpha, rtol=0, atol=1e-9)
    # the old fixed point, wherever it converged to a solution of Eq. 17 (near the reach of leg I it does not
    # contract: there it found no P, or an end point off Eq. 17)
    P_old, a_old, v_old = converged_legacy.platform_of_tool_tip(U, d_pu, nominal, iterations=3000)
    back = np.c_[analytic.tool_tip(P_old[:, 0], P_old[:, 1], P_old[:, 2], a_old, d_pu)]
    solved = v_old & np.all(np.abs(back - U) <= 1e-9, axis=1)
    assert solved.mean() > 0.97
    np.testing.assert_allclose(P[solved], P_old[solved], rtol=0, atol=1e-9)


def test_tool_tip_to_platform_is_a_solution_wherever_it_is_valid(nominal):
    # a wide box, with the reach of leg I in it: every valid answer satisfies Eq. 17 (the old fixed
    # point did not contract there and returned, as valid, end points up to 220 mm off it)
    rng = np.random.default_rng(3)
    U = np.c_[rng.uniform(-600, 600, 20_000), rng.uniform(-600, 600, 20_000), rng.uniform(600, 1700, 20_000)]
    for d_pu in (210.0, 350.0):
        P, a, v = analytic.platform_of_tool_tip(U, d_pu, nominal)
        assert v.sum() > 10_000
        back = np.c_[analytic.tool_tip(P[v, 0], P[v, 1], P[v, 2], a[v], d_pu)]
        np.testing.assert_allclose(back, U[v], rtol=0, atol=1e-9)
        alpha_P, ok = analytic.alpha_rad_of_xy(P[v, 0], P[v, 1], nominal)
        assert ok.all()
        np.testing.assert_allclose(np.radians(a[v]), alpha_P, rtol=0, atol=1e-12)


@pytest.mark.parametrize("tool", [0.0, 200.0])
def test_as_built_strokes_equal_the_old_solver(built, converged_legacy, tool):
    d_pu = built.l_p1 + tool if tool else 0.0
    U = _tool_tips(built, 3000, 5, d_pu)
    rho_old, ok_old = converged_legacy.strokes_of_many_points(built, U, d_pu)
    rho, ok = inverse.strokes_of_many_points(built, U, d_pu)
    assert ok.mean() > 0.99 and not np.any(ok_old & ~ok)
    np.testing.assert_allclose(rho[ok_old], rho_old[ok_old], rtol=0, atol=1e-9)
    assert np.all(np.isnan(rho[~ok]))


@pytest.mark.parametrize("model", ["nominal", "as_built"])
def test_batch_strokes_equal_the_multibody_inverse_kinematics(nominal, built, model):
    p = nominal if model == "nominal" else built
    machine = closure.build(p)
    d_pu = p.l_p1 + 100.0
    U = _tool_tips(p, 12, 17, d_pu)
    rho, ok = inverse.strokes_of_many_points(p, U, d_pu)
    assert ok.all()
    for u, r in zip(U, rho):
        res = inverse.solve(machine, u, d_pu_mm=d_pu, walk=False)
        assert res.solved, res.message
        np.testing.assert_allclose(r, res.rho_mm, rtol=0, atol=1e-8)


@pytest.mark.parametrize("model", ["nominal", "as_built"])
@pytest.mark.parametrize("tool", [0.0, 150.0])
def test_starts_at_the_inverse_kinematics_pose_close_the_loops_and_put_the_point_there(nominal, built, model, tool):
    """The starts the inverse kinematics hands the multibody solve: on the
    ideal machine the loops already close there (to the solver's stopping
    residual); on the machine as built they close to its distance
    equations' precision; on both
    the multibody solve from them puts the tool tip on the point (1e-9 mm)."""
    p = nominal if model == "nominal" else built
    machine = closure.build(p)
    d_pu = p.l_p1 + tool
    U = _tool_tips(p, 200, 23, d_pu)
    rho, q0, ok = inverse.strokes_and_starts(machine, U, d_pu)
    assert ok.all()
    np.testing.assert_array_equal(rho, inverse.strokes_of_many_points(p, U, d_pu)[0])
    np.testing.assert_array_equal(q0[:, machine.rho_q], rho * 1e-3)
    r = machine.residuals(q0)
    closure_m = np.sqrt(np.einsum("ij,ij->i", r, r))
    # as built: the distance equations stop at 1e-9 mm; measured 7e-13 m
    assert closure_m.max() <= (closure.TOL_STOP if model == "nominal" else 1e-11)
    for n in range(0, 200, 20):
        fk = closure.solve(machine, rho[n], q0[n], check_stroke=False, sigma=False)
        assert fk.status == "ok", fk.message
        P, R = machine.platform_placement(fk.q)
        np.testing.assert_allclose((P + R[:, 2] * d_pu * 1e-3) * 1e3, U[n], rtol=0, atol=1e-9)


def test_shifted_verdicts_change_only_where_flagged(nominal):
    # _may_change must flag every stroke triple whose verdict a shift of the exact band changes
    rng = np.random.default_rng(2)
    samples = rng.uniform(0.0, 1100.0, (800, 3))
    feasible = rng.uniform(size=800) < 0.6

    class Plan:  # the fields of a random plan that the verdict reads
        mode, rho_min, rho_max = "random", 0.0, 1100.0

    from scipy.spatial import cKDTree

    tree = cKDTree(samples)
    rho = rng.uniform(-20.0, 1120.0, (20_000, 3))
    column, nearest, index = volumes._verdict_of_strokes(Plan, feasible, tree, rho, distances=True)
    sides = volumes._Sides(Plan, feasible, samples)
    inside = np.isfinite(nearest)
    for verdict in (True, False):  # the nearest sample is the nearest of its own verdict: the same distance
        at = inside & (column == verdict)
        np.testing.assert_array_equal(nearest[at], sides.distance(rho[at], verdict))
    changed = np.zeros(len(rho), dtype=bool)
    b = volumes._EXACT_BAND_MM
    for s in b * np.vstack([np.eye(3), -np.eye(3)]):
        changed |= volumes._verdict_of_strokes(Plan, feasible, tree, rho + s) != column
    flagged = volumes._may_change(Plan, sides, rho, column, nearest)
    assert changed.any()
    assert not np.any(changed & ~flagged)
    assert flagged.mean() < 0.5  # a filter, not everything
    # the triangle inequality through the nearest sample skips searches, never changes a flag
    np.testing.assert_array_equal(volumes._may_change(Plan, sides, rho, column, nearest, index), flagged)
    inside = index >= 0
    np.testing.assert_array_equal(feasible[index[inside]], column[inside])
    np.testing.assert_allclose(np.linalg.norm(samples[index[inside]] - rho[inside], axis=1), nearest[inside])


def test_layer_interpolation_equals_scipy_trilinear():
    # the offsets of a machine as built, interpolated layer by layer, are the trilinear interpolation of the lattice
    from scipy.interpolate import RegularGridInterpolator

    rng = np.random.default_rng(5)
    lattice = [np.arange(-40.0, 100.0, 32.0), np.arange(10.0, 150.0, 32.0), np.arange(500.0, 640.0, 32.0)]
    values = rng.normal(size=tuple(len(a) for a in lattice) + (3,))
    values[1, 2, 3, 0] = np.nan  # a lattice node out of reach: NaN in every cell around it
    axes = [np.arange(-8.0, 60.0, 8.0), np.arange(42.0, 118.0, 8.0), np.arange(532.0, 600.0, 8.0)]
    field = volumes._LayerField(lattice, values, axes)
    reference = RegularGridInterpolator(lattice, values, bounds_error=False)
    X, Y = (a.ravel() for a in np.meshgrid(axes[0], axes[1], indexing="ij"))
    for z in axes[2]:
        expected = reference(np.c_[X, Y, np.full(len(X), z)])
        got = field.layer(float(z))
        np.testing.assert_array_equal(np.isnan(got), np.isnan(expected))
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)


def test_an_exactly_singular_system_stops_only_its_own_point():
    # x_k^2 = c_k componentwise (2 unknowns, one LAPACK stack); the second point starts on x = 0, where J = 0
    c = np.array([[4.0, 9.0], [1.0, 1.0], [0.25, 16.0]])

    def residual(x, i):
        J = np.zeros((len(x), 2, 2))
        J[:, 0, 0], J[:, 1, 1] = 2.0 * x[:, 0], 2.0 * x[:, 1]
        return x**2 - c[i], J

    res = newton.solve(residual, np.array([[1.0, 1.0], [0.0, 0.0], [1.0, 1.0]]), ftol=1e-12, max_steps=60)
    assert res.status.tolist() == [newton.CONVERGED, newton.SINGULAR, newton.CONVERGED]
    np.testing.assert_allclose(res.x[[0, 2]], np.sqrt(c[[0, 2]]), rtol=0, atol=1e-12)  # |x^2 - c| <= ftol


def test_the_last_step_taken_without_evaluation_lands_on_the_same_root():
    c = np.linspace(1.0, 50.0, 40)
    evaluated = []

    def residual(x, i):
        evaluated.append(len(x))
        return x**2 - c[i, None], 2.0 * x[:, :, None]

    full = newton.solve(residual, np.ones((40, 1)), ftol=1e-13, max_steps=60)
    n_full, evaluated[:] = sum(evaluated), []
    short = newton.solve(residual, np.ones((40, 1)), ftol=1e-13, max_steps=60, final_ftol=1e-6)
    assert full.converged.all() and short.converged.all()
    # one Newton step from |x^2 - c| <= 1e-6 leaves about (1e-6)^2 / (2 x): rounding
    np.testing.assert_allclose(short.x[:, 0], np.sqrt(c), rtol=0, atol=1e-13)
    assert sum(evaluated) < n_full  # points whose residual reached 1e-6 spare their last evaluation


def test_solve_point_on_a_circle_and_its_stops():
    # the point of the unit circle with x = 0.3, the angle as unknown (a retraction that wraps it)
    def evaluate(theta, jacobian):
        f = np.array([np.cos(theta[0]) - 0.3])
        return f, np.array([[-np.sin(theta[0])]]) if jacobian else None

    def retract(theta, d):
        return np.array([(theta[0] + d[0]) % (2 * np.pi)])

    end = newton.solve_point(evaluate, np.array([1.0]), retract=retract, stop=1e-14, max_steps=20)
    assert end.converged and end.x[0] == pytest.approx(np.arccos(0.3), abs=1e-13)
    # plain Newton from theta = 0, where the Jacobian vanishes: stopped singular, not damped
    end = newton.solve_point(evaluate, np.array([0.0]), retract=retract, stop=1e-14, max_steps=20, damping=False)
    assert end.status == newton.SINGULAR and end.steps == 0
    # damped from there: theta = 0 is a minimum of |f| (zero gradient), every damped step is refused: stalled
    end = newton.solve_point(evaluate, np.array([0.0]), retract=retract, stop=1e-14, max_steps=200)
    assert end.status == newton.STALLED and end.x[0] == 0.0 and end.refused_last
    # plain Newton stops at its first refused step (from 3 rad it overshoots to where |f| grows)
    end = newton.solve_point(evaluate, np.array([3.0]), retract=retract, stop=1e-14, max_steps=20, damping=False)
    assert end.status in (newton.CONVERGED, newton.STALLED)
    assert end.status == newton.CONVERGED or end.refused_last


def test_the_step_controller_halves_doubles_ends_on_one_and_gives_up():
    path = newton.StepController(h_min=0.25, max_halvings=2, max_tries=64)
    seen = []
    for ok in (False, True, True, True):  # 1 fails; 0.5 passes; then 0.5 (capped by the rest of the path) ends it
        f, last = path.propose()
        seen.append((f, last))
        if ok:
            path.advance()
        else:
            assert path.retreat()
        if last and ok:
            break
    assert seen == [(1.0, True), (0.5, False), (1.0, True)]
    assert path.t == 1.0
    # every step failing: 1, 0.5, 0.25 tried, then given up (the failed step was h_min)
    stuck = newton.StepController(h_min=0.25, max_halvings=5, max_tries=64)
    tried, going = [], True
    while going:
        tried.append(stuck.propose()[0])
        going = stuck.retreat()
    assert tried == [1.0, 0.5, 0.25]
    # the halving budget: with max_halvings = 1, 1 and 0.5 are tried
    short = newton.StepController(h_min=0.0, max_halvings=1)
    tried, going = [], True
    while going:
        tried.append(short.propose()[0])
        going = short.retreat()
    assert tried == [1.0, 0.5]


@pytest.mark.parametrize("length", [0.0, 30.0, 200.0, 201.0, 999.9, 5000.0])
def test_a_walk_covers_its_path_in_the_fewest_sub_steps_no_longer_than_its_step(length):
    """A walk's sub-steps, fixed or adaptive, are never longer than its step (in the path's unit), and
    the fixed schedule is the shortest that respects it unless its budget caps it."""
    walk = newton.Walk(step=200.0, max_steps=20, min_step=1.0)
    n = walk.substeps(length)
    assert 1 <= n <= walk.max_steps
    assert length / n <= walk.step or n == walk.max_steps
    assert n == 1 or length / (n - 1) > walk.step
    # every adaptive step succeeding: the fractions reached move by at most one step's length, and end on 1
    path, reached = walk.controller(length), [0.0]
    while path.t < 1.0:
        f, _ = path.propose()
        path.advance()
        reached.append(f)
    assert reached[-1] == 1.0
    assert max(np.diff(reached)) * length <= walk.step * (1 + 1e-12)
    # every step failing: halved until a failed step is no longer than min_step (a path shorter than it: none)
    stuck, tried = walk.controller(length), []
    while True:
        tried.append(stuck.propose()[0] * length)
        if not stuck.retreat():
            break
    assert tried[-1] <= walk.min_step or length <= walk.min_step or len(tried) == walk.max_steps
    assert len(tried) == 1 or tried[-2] > walk.min_step  # not given up before
    assert all(b == a / 2 for a, b in zip(tried, tried[1:]))

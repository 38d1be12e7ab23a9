"""Constrained forward kinematics on the multibody model, checked against
the paper's closed forms (an independent path) and against itself."""

from __future__ import annotations

import math

import numpy as np
import pytest

from verne_mb.kinematics import analytic, closure
from verne_mb.model import params
from verne_mb.rotations import rot_x

from .conftest import random_working_poses


@pytest.fixture(scope="module")
def round_trip(machine, nominal):
    """2000 random working-mode poses: analytic IK -> rho -> multibody FK from home."""
    x, y, z, alpha, rho = random_working_poses(nominal, 2000, seed=2026)
    results = [closure.solve(machine, r) for r in rho]
    return x, y, z, alpha, rho, results


def test_a_continuation_toward_a_fold_ends_in_a_status_closed_when_ok(tmp_path):
    """On a machine at the plausibility bound of every deviation (10 mm, 5 deg)
    the home branch folds inside the stroke box; a continuation that creeps
    toward the fold used to halve its step after every success without end.
    Every continuation from home across the box now ends within its step cap."""
    import copy

    from .conftest import write_model

    raw = copy.deepcopy(params.load().raw)
    rods = ("11", "12", "21", "22", "31", "32")
    raw["deviations"] = {
        **{f"A{r}": [10.0, -10.0, 10.0] for r in rods},
        **{f"L{r}": -10.0 if r[1] == "1" else 10.0 for r in rods},
        "guideway1": [5.0, -5.0],
    }
    machine = closure.build(params.load(write_model(tmp_path, raw)))
    home = machine.home_q
    _, J = machine.residual_and_jacobian(home)
    T = np.linalg.solve(J[:, machine.passive_v], -J[:, machine.rho_v])
    rng = np.random.default_rng(7)
    for rho in rng.uniform(0.0, 1100.0, (40, 3)):
        end = closure.continue_to(machine, home, T, rho)
        assert end.status in closure.STATUSES and end.status != "out_of_stroke"
        if end.status == "ok":  # an accepted end closes the loops at the strokes asked
            r, _ = machine.residual_and_jacobian(end.q)
            assert machine.closure_errors(r).max() <= closure.TOL
            assert np.abs(machine.rho(end.q) / 1e-3 - rho).max() <= 1e-9


def test_multibody_fk_inverts_the_paper_ik(round_trip):
    x, y, z, alpha, _, results = round_trip
    assert [r.status for r in results] == ["ok"] * len(results)
    pos = np.array([[r.pose.x_mm, r.pose.y_mm, r.pose.z_mm] for r in results])
    ang = np.radians([r.pose.alpha_deg for r in results])
    assert np.abs(pos - np.c_[x, y, z]).max() <= 1e-6  # mm
    assert np.abs(ang - np.radians(alpha)).max() <= 1e-9  # rad
    assert max(r.residual_m for r in results) <= 1e-10
    assert all(r.working_mode for r in results)


def test_legs_II_and_III_block_rotation_about_y_and_z(round_trip):
    results = round_trip[-1]
    rot = np.radians([[r.pose.rot_y_deg, r.pose.rot_z_deg] for r in results])
    assert np.abs(rot).max() <= 1e-9


def test_sign_rule_of_eq_15(round_trip, nominal):
    p = nominal
    _, _, _, _, rho, results = round_trip
    y = np.array([r.pose.y_mm for r in results])
    z = np.array([r.pose.z_mm for r in results])
    a = np.radians([r.pose.alpha_deg for r in results])
    # Eq. 15 holds on the multibody solutions ...
    lhs = y * (p.R1 * np.cos(a) - p.r1)
    rhs = p.R1 * np.sin(a) * (rho[:, 0] - z)
    assert np.abs(lhs - rhs).max() <= 1e-6  # mm^2
    # ... so in the working mode (rho1 < z) sign(alpha) = -sign(y)
    big = np.abs(y) > 1e-6
    assert np.all(np.sign(a[big]) == -np.sign(y[big]))


def test_alpha_is_zero_where_y_is_zero(machine, nominal):
    xs = np.linspace(-280, 240, 14)
    rho, alpha, ok = analytic.ik(xs, 0.0, 1000.0, nominal)
    assert ok.all() and np.all(alpha == 0.0)  # exactly, in the closed form
    for r in rho:
        res = closure.solve(machine, r)
        assert res.ok
        assert abs(math.radians(res.pose.alpha_deg)) <= 1e-12
        assert abs(res.pose.y_mm) <= 1e-9


def _pose_near_leg1_singularity(p, alpha, y_target=-150.0, z=1000.0):
    """A pose on the Eq. 6 half ellipse at tilt alpha (> 0, so y < 0) with y
    near y_target, x on the side of legs II and III."""
    a, b = analytic.ellipse_axes(math.degrees(alpha), p)
    t = math.pi - math.asin(min(1.0, abs(y_target) / b))
    return p.d1 - p.D1 + a * math.cos(t), -b * math.sin(t), z


def _leg1_closure_pose(machine, p, alpha, y_target, z=1000.0):
    """A pose on the Eq. 6 half ellipse at tilt alpha (> 0, so y < 0) with y
    near ``y_target``, x on the side of legs II and III; rho1 from Eq. 15
    (z - rho1 = -y k / (R1 sin a), k = R1 cos a - r1), rho2, rho3 from rods
    21, 31. Returns the pose X = (x, y, z, alpha), rho and the multibody
    configuration with every rod aimed at its platform joint."""
    a, b = analytic.ellipse_axes(math.degrees(alpha), p)
    t = math.pi - math.asin(min(1.0, abs(y_target) / b))
    x, y = p.d1 - p.D1 + a * math.cos(t), -b * math.sin(t)
    k = p.R1 * math.cos(alpha) - p.r1
    rho = analytic.rho_of_pose(x, y, z, alpha, p)
    rho[0] = z + y * k / (p.R1 * math.sin(alpha))
    q = machine.aim_rods(rho * 1e-3, np.array([x, y, z]) * 1e-3, rot_x(alpha))
    return np.array([x, y, z, alpha]), rho, q


@pytest.mark.xfail(
    strict=True,
    reason=(
        "Measured: approaching R1 cos(alpha) = r1 along the leg-I closure at y = -150 mm, "
        "sigma_min of the passive closure Jacobian stays near 4.6e-3 (8 deg away: 5.2e-3; "
        "0.125 deg: 4.6e-3), and the paper's reduced 4x4 Jacobian stays regular too. Eq. 14 "
        "is where Eq. 15 forces z = rho1, so one rod of leg I points up there (at fixed y), "
        "not a parallel singularity of this model. See "
        "test_multibody_and_closed_form_share_a_parallel_singularity for the one they do have."
    ),
)
def test_sigma_min_vanishes_at_the_leg_I_singularity(machine, nominal):
    """Issue 2 asks: sigma_min -> 0 as cos(alpha) -> r1/R1 (paper Eq. 14)."""
    p = nominal
    alpha1 = math.acos(p.r1 / p.R1)
    sigmas = []
    for gap_deg in (8.0, 4.0, 2.0, 1.0, 0.5, 0.25, 0.125):
        _, _, q = _leg1_closure_pose(machine, p, alpha1 - math.radians(gap_deg), -150.0)
        r, J = machine.residual_and_jacobian(q)
        assert machine.closure_errors(r).max() <= 1e-12  # the pose is a true closure
        sigmas.append(closure.passive_sigma_min(machine, J))
    assert sigmas[-1] < 0.02 * sigmas[0]


def test_eq15_forces_a_leg_I_rod_up_before_the_eq14_singularity(machine, nominal):
    """On the closure of leg I the rods drop by (z - rho1) +- R1 sin(alpha);
    z - rho1 = -y k / (R1 sin a) tends to 0 with k = R1 cos a - r1, so on a
    path at fixed y the working mode (both drops > 0) ends before
    cos(alpha) = r1/R1 is reached."""
    p = nominal
    alpha1 = math.acos(p.r1 / p.R1)
    drops = []
    for gap_deg in (8.0, 2.0, 0.5):
        X, rho, q = _leg1_closure_pose(machine, p, alpha1 - math.radians(gap_deg), -150.0)
        machine.residual(q)
        drops.append(machine.rod_drops()[:2] * 1e3)
    drops = np.array(drops)
    assert np.all(drops[:, 0] > 0) and np.all(drops[:, 1] < 0)  # rod 12 points up
    assert np.all(np.diff(np.abs(drops[:, 0] + drops[:, 1])) < 0)  # 2 (z - rho1) -> 0


def test_multibody_and_closed_form_share_a_parallel_singularity(machine, nominal):
    """Along the leg-I closure at alpha1 - 1 deg, y from -40 to -12 mm, the
    determinant of the paper's reduced Jacobian d(2a, 2b, 3, 4)/d(x, y, z, alpha)
    changes sign once (a parallel singularity). The multibody passive closure
    Jacobian, an independent model, must change sign in the same place and
    lose rank there."""
    p = nominal
    alpha = math.acos(p.r1 / p.R1) - math.radians(1.0)

    def dets(y_target):
        X, rho, q = _leg1_closure_pose(machine, p, alpha, y_target)
        r, J = machine.residual_and_jacobian(q)
        assert machine.closure_errors(r).max() <= 1e-12
        Ja = analytic._closure_jacobian(X, rho, p)
        return np.linalg.det(Ja), np.linalg.det(J[:, machine.passive_v]), J

    lo, hi = -40.0, -12.0
    d_lo, m_lo, _ = dets(lo)
    d_hi, m_hi, _ = dets(hi)
    assert np.sign(d_lo) != np.sign(d_hi) and np.sign(m_lo) != np.sign(m_hi)
    for _ in range(50):  # bisect the closed-form determinant
        mid = 0.5 * (lo + hi)
        d_mid, _, _ = dets(mid)
        lo, hi = (mid, hi) if np.sign(d_mid) == np.sign(d_lo) else (lo, mid)
    _, m_a, _ = dets(lo - 1e-6)
    _, m_b, J = dets(hi + 1e-6)
    assert np.sign(m_a) != np.sign(m_b)  # the multibody determinant flips there too
    _, _, J_far = dets(-40.0)
    assert closure.passive_sigma_min(machine, J) < 1e-6 * closure.passive_sigma_min(machine, J_far)


def test_jacobian_matches_finite_differences_of_the_residual(machine):
    rng = np.random.default_rng(3)
    q = machine.integrate(machine.home_q, rng.normal(0, 0.05, machine.model.nv))
    r0, J = machine.residual_and_jacobian(q)
    h = 1e-7
    fd = np.empty_like(J)
    for k in range(machine.model.nv):
        dv = np.zeros(machine.model.nv)
        dv[k] = h
        fd[:, k] = (machine.residual(machine.integrate(q, dv)) - machine.residual(machine.integrate(q, -dv))) / (2 * h)
    assert np.abs(fd - J).max() <= 1e-6


def test_batched_residuals_are_the_one_pose_residuals_bit_for_bit(machine):
    """The closure residual of many configurations at once (one array) is,
    row by row, the residual of each evaluated alone, to the last bit; and
    the model's data are not taken to hold any one of them afterwards."""
    rng = np.random.default_rng(11)
    Q = np.array([machine.integrate(machine.home_q, rng.normal(0, 0.1, machine.model.nv)) for _ in range(200)])
    R = machine.residuals(Q)
    assert R.shape == (200, 18) and np.abs(R).max() > 1e-3  # far from closed: the rows carry real numbers
    assert machine.evaluated_q is None
    for q, r in zip(Q, R):
        assert np.array_equal(machine.residual(q), r)
    assert machine.residuals(Q[:0]).shape == (0, 18)


def test_stroke_outside_the_limits_is_out_of_stroke(machine, nominal):
    for rho in ((-0.001, 500, 500), (500, 1100.5, 500), (500, 500, 5000)):
        res = closure.solve(machine, rho)
        assert res.status == "out_of_stroke" and res.pose is None and "rho" in res.message


def test_sliders_far_apart_are_unassemblable_not_a_crash(machine):
    for rho in ((0, 1100, 1100), (1100, 0, 0), (0, 0, 1100), (1100, 1100, 0)):
        res = closure.solve(machine, rho)
        assert res.status == "unassemblable", (rho, res.status, res.message)
        assert res.message


def test_warm_starts_reach_the_same_solution_as_cold(machine, nominal):
    _, _, _, _, rho = random_working_poses(nominal, 60, seed=5)
    previous = closure.solve(machine, rho[0])
    for r in rho[1:]:
        cold = closure.solve(machine, r)
        warm = closure.solve(machine, r, previous.q)
        assert cold.ok and warm.ok
        assert np.abs(machine.difference(cold.q, warm.q)).max() <= 1e-9
        previous = warm


def test_continuation_along_a_grid_line_matches_cold_solves(machine):
    start = closure.solve(machine, (300, 400, 420), sigma=True)
    walk = closure.Continuation(machine, start)
    for k in range(1, 80):
        rho = (300 + 5 * k, 400, 420)
        res = walk.solve(rho)
        cold = closure.solve(machine, rho)
        assert res.ok and cold.ok
        assert res.residual_m <= 1e-10
        assert np.abs(machine.difference(cold.q, res.q)).max() <= 1e-9


def test_analytic_seed_closes_the_multibody_loops(machine, nominal):
    _, _, _, _, rho = random_working_poses(nominal, 50, seed=9)
    seeds = closure.analytic_seed(machine, rho)
    assert seeds.shape == (len(rho), machine.model.nq)
    for r, q in zip(rho, seeds):
        assert np.array_equal(machine.rho(q), r * 1e-3)
        assert machine.closure_errors(machine.residual(q)).max() <= 1e-11
        single = closure.analytic_seed(machine, r)
        assert np.abs(machine.difference(single, q)).max() <= 1e-12


def _other_closures(p, rho, seeds):
    """Closures of the six rod-length equations |P + R b_ij - A_ij| = L_i at
    the sliders ``rho`` (mm), solved by scipy from each (P, rotation vector)
    seed, independently of the multibody model. Returns (P mm, R) pairs
    whose rod lengths hold to 1e-9 mm."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    from verne_mb.model.params import RODS

    A = analytic.base_joints(np.asarray(rho, dtype=float), p)
    b = np.array([p.platform_joint(r) for r in RODS])
    L = np.array([p.rod_length(r) for r in RODS])

    def lengths(u):
        return np.linalg.norm(u[:3] + b @ Rotation.from_rotvec(u[3:]).as_matrix().T - A, axis=1) - L

    out = []
    for seed in seeds:
        sol = least_squares(lengths, seed, xtol=1e-15, ftol=1e-15, gtol=1e-15)
        if np.abs(sol.fun).max() <= 1e-9:
            out.append((sol.x[:3], Rotation.from_rotvec(sol.x[3:]).as_matrix()))
    return out, A, b


def test_closures_with_every_rod_down_but_the_platform_pitched_are_not_the_working_mode(machine, nominal):
    """At the home sliders the rod lengths also close with the platform
    pitched by about 53 deg about y, and turned over (180 deg about x), every
    rod still pointing down. Those are other assembly modes: the working-mode
    rule (platform within 30 deg of its home orientation) refuses them, and a
    solve started there reports ``unassemblable``; the working mode at the
    same sliders is accepted."""
    p = nominal
    rho = np.array([400.0, 420.0, 420.0])
    pitched_seed = np.r_[0.0, 0.0, 1000.0, 0.0, -math.radians(60.0), 0.0]
    flipped_seed = np.r_[0.0, 0.0, 1000.0, math.radians(140.0), 0.0, 0.0]
    found, A, b = _other_closures(p, rho, [pitched_seed, flipped_seed])
    assert len(found) == 2
    angles = []
    for P, R in found:
        B = P + b @ R.T
        assert np.all(B[:, 2] - A[:, 2] > 0.0)  # every rod points down
        angle = float(closure.platform_rotation_deg(R))
        angles.append(angle)
        assert angle > closure.MAX_PLATFORM_ROTATION_DEG
        assert not closure.working_mode((B - A)[None], R[None])[0]
        # the same configuration closes the multibody loops too ...
        q = machine.aim_rods(rho * 1e-3, P * 1e-3, R)
        assert machine.closure_errors(machine.residual(q)).max() <= 1e-11
        # ... and a solve from it does not take it for the working mode
        res = closure.solve(machine, rho, q, retry_home=False)
        assert res.status == "unassemblable" and not res.working_mode and "turned" in res.message
        assert res.as_dict()["pose"] is None
        # with the retry from home, the solve lands on the working mode instead
        again = closure.solve(machine, rho, q)
        assert again.ok and again.working_mode and abs(again.pose.rot_y_deg) <= 1e-9
    assert angles[0] == pytest.approx(53.0, abs=1.0) and angles[1] == pytest.approx(180.0, abs=1e-6)
    home = closure.solve(machine, rho)
    assert home.ok and home.working_mode
    P, R = machine.platform_placement(home.q)
    assert float(closure.platform_rotation_deg(R)) < 1.0


def test_working_mode_rule_on_constructed_rods_and_rotations():
    """The rule by itself: all six rods down and a rotation under 30 deg,
    about any axis; a rod level or up, or 30 deg or more, is refused."""
    from verne_mb.rotations import rot_x

    down = np.tile([0.1, -0.2, 0.5], (6, 1))
    up = down.copy()
    up[3, 2] = -1e-9
    level = down.copy()
    level[5, 2] = 0.0
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])

    def rot(deg):  # Rodrigues, about a skew axis
        a = math.radians(deg)
        return np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K

    cases = [
        (down, rot(29.9), True),
        (down, rot(30.1), False),
        (down, rot_x(math.radians(-29.0)), True),
        (up, np.eye(3), False),
        (level, np.eye(3), False),
        (down, rot(180.0), False),
    ]
    rods = np.array([c[0] for c in cases])
    R = np.array([c[1] for c in cases])
    assert list(closure.working_mode(rods, R)) == [c[2] for c in cases]
    assert closure.platform_rotation_deg(rot(29.9)) == pytest.approx(29.9, abs=1e-9)


@pytest.mark.parametrize(
    "rho",
    [
        (1e7, 400.0, 400.0),
        (1e20, 1e20, 1e20),
        (1e308, 1e308, 1e308),
        (-1e308, 0.0, 0.0),
        (400.0, 420.0, 1100.0 + 111.0),
    ],
)
def test_far_outside_the_stroke_is_answered_without_solving(machine, rho):
    """Beyond 10 % of the stroke outside it, even a solve asked to ignore the
    stroke answers out_of_stroke at once (no walk of 200 mm steps to 1e308)."""
    res = closure.solve(machine, rho, check_stroke=False)
    assert res.status == "out_of_stroke" and res.iterations == 0 and res.q is None


def test_just_outside_the_stroke_is_still_solved_when_asked(machine, nominal):
    """Within the margin (here 50 mm below rho_min) the pose is solved, so
    that a verdict can show it."""
    rho = (nominal.rho_min - 50.0, 400.0, 400.0)
    res = closure.solve(machine, rho, check_stroke=False)
    assert res.residual_m <= closure.TOL and res.iterations > 0
    r, _ = machine.residual_and_jacobian(res.q)  # the loops close at the strokes asked, outside the stroke
    assert machine.closure_errors(r).max() <= closure.TOL
    assert np.abs(machine.rho(res.q) / 1e-3 - np.array(rho)).max() <= 1e-9


def test_continuation_from_home_follows_the_branch_of_the_cold_solve(machine):
    """closure.continue_to from the home configuration, step halving on
    failure, ends where the cold solve (walking from home) ends: the same
    pose to 1e-9 mm where it assembles, and for triples where the rods of
    leg II or III would point up, unassemblable with the reason rods_up, as
    the cold solve's message says."""
    rng = np.random.default_rng(77)
    home = machine.home_q
    _, J = machine.residual_and_jacobian(home)
    T = np.linalg.solve(J[:, machine.passive_v], -J[:, machine.rho_v])
    seen = {"ok": 0, "rods_up": 0}
    for r in rng.uniform(0.0, 1100.0, (60, 3)):
        cold = closure.solve(machine, r)
        end = closure.continue_to(machine, home, T, r)
        if cold.ok:
            assert end.status == "ok", (r, end.status, end.reason)
            pose = closure.pose_of(machine, end.q)
            assert abs(pose.x_mm - cold.pose.x_mm) + abs(pose.z_mm - cold.pose.z_mm) <= 1e-9
            assert abs(pose.alpha_deg - cold.pose.alpha_deg) <= 1e-9
            seen["ok"] += 1
        elif "point up" in cold.message:
            assert (end.status, end.reason) == ("unassemblable", "rods_up"), (r, end.status, end.reason)
            seen["rods_up"] += 1
    assert seen["ok"] > 20 and seen["rods_up"] > 5, seen


def test_a_configuration_reads_its_own_rod_vectors_after_another_evaluation(machine, nominal):
    """The rod vectors of a Configuration are those of its q, whatever the Machine evaluated since;
    rod_endpoints(q) evaluates at the q it is given."""
    _, _, _, _, rho = random_working_poses(nominal, 2, seed=5)
    a, b = (closure.solve(machine, r).q for r in rho)
    at_a = machine.evaluate(a)
    machine.residual(b)  # the data now hold b
    rods_b = machine.rod_vectors()
    A_b, tips_b = machine.rod_endpoints(b)
    rods_a = at_a.rod_vectors()
    machine.residual(a.copy())
    np.testing.assert_array_equal(rods_a, machine.rod_vectors())
    assert np.abs(rods_a - rods_b).max() > 1e-3  # two poses apart: the check can fail
    machine.residual(b)
    A_a, tips_a = machine.rod_endpoints(a)  # the data held b
    machine.residual(a.copy())
    np.testing.assert_array_equal(tips_a, np.array([cd.oMc1.translation for cd in machine.constraint_datas]))
    np.testing.assert_allclose(tips_b - A_b, rods_b, rtol=0, atol=1e-12)  # two ways to the rod vectors, m


def test_a_forward_solve_carries_the_configuration_it_ends_on(machine, nominal):
    """An FKResult's configuration is its end point: its residual gives the reported residual_m, its
    rod vectors give the working mode, its Jacobian (when carried) is the closure Jacobian at q, each
    the same as a fresh evaluation at a copy of q after the Machine evaluated another pose."""
    _, _, _, _, rho = random_working_poses(nominal, 3, seed=11)
    cold = closure.solve(machine, rho[0])
    warm = closure.solve(machine, rho[1], machine.home_q)
    far = closure.solve(machine, rho[2], sigma=True)
    outside = closure.solve(machine, (2000.0, 420.0, 420.0))
    assert outside.configuration is None and outside.q is None and outside.jacobian is None
    for res in (cold, warm, far):
        at = res.configuration
        assert res.ok
        machine.residual(machine.home_q.copy())  # the data hold another pose
        fresh = machine.evaluate(res.q.copy(), jacobian=True)
        np.testing.assert_array_equal(machine.closure_errors(at.residual), machine.closure_errors(fresh.residual))
        assert machine.closure_errors(fresh.residual).max() == res.residual_m
        rods = at.rod_vectors()
        np.testing.assert_array_equal(rods, machine.evaluate(res.q.copy()).hold().rod_vectors())
        assert res.working_mode == bool(closure.working_mode(rods, at.platform_rotation()))
        if res.jacobian is not None:
            np.testing.assert_array_equal(res.jacobian, fresh.jacobian)
    assert far.jacobian is not None  # sigma asked for: the Jacobian was evaluated, and is carried

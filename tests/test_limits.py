"""Joint angles read off the multibody model against the paper's Eq. 10-13
(rod directions from the closed-form pose); the INA GLK 3 limit and margin."""

from __future__ import annotations

import math

import numpy as np
import pytest

from verne_mb.kinematics import analytic, closure
from verne_mb.verdict.limits import GLKLimit, joint_angles

from .conftest import random_working_poses


def _Ry(a):
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def _Rx(a):
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def _Rz(a):
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


def _housing(angles_deg):
    psi, theta, phi = np.radians(angles_deg)
    return _Ry(psi) @ _Rx(theta) @ _Rz(phi)  # paper Eq. 12


def test_joint_angles_match_eq_10_to_13(machine, nominal):
    p = nominal
    x, y, z, alpha_deg, rho = random_working_poses(p, 300, seed=21)
    alpha = np.radians(alpha_deg)
    worst = 0.0
    for xi, yi, zi, ai, ri in zip(x, y, z, alpha, rho):
        res = closure.solve(machine, ri)
        assert res.ok
        read = joint_angles(machine, res.q)
        A = analytic.base_joints(ri, p)
        B = analytic.platform_joints(xi, yi, zi, ai, p)
        expected = []
        for k, rod in enumerate(("11", "12", "21", "22", "31", "32")):  # base: A -> B
            u = _housing(p.housings["A" + rod]).T @ (B[k] - A[k]) / p.rod_length(rod)
            expected.append((math.degrees(math.atan2(u[0], u[2])), -math.degrees(math.asin(u[1]))))
        for k, rod in enumerate(("11", "12", "21", "22", "31", "32")):  # platform: B -> A
            w = (_Rx(ai) @ _housing(p.housings["B" + rod])).T @ (A[k] - B[k]) / p.rod_length(rod)
            expected.append((math.degrees(math.atan2(w[0], w[2])), -math.degrees(math.asin(w[1]))))
        worst = max(worst, np.abs(read - np.array(expected)).max())
    assert worst <= 1e-9


def test_housings_point_along_the_rods_as_docs_model_says(machine, nominal):
    # base housings along the rods at P = (0, 0, z), platform ones at P = (-100, 0, z)
    for x_p, joints in ((0.0, slice(0, 6)), (-100.0, slice(6, 12))):
        rho, _, ok = analytic.ik(x_p, 0.0, 1000.0, nominal)
        res = closure.solve(machine, rho)
        assert ok and res.ok
        assert np.abs(joint_angles(machine, res.q)[joints]).max() < 0.3  # the table's 0.1 deg rounding


@pytest.fixture(scope="module")
def glk(nominal):
    return GLKLimit.from_params(nominal)


def _boundary(glk, n=200_001):
    """The limit boundary sampled densely, written from the definition in docs/model.md."""
    d = np.linspace(-40.0, 40.0, n)
    b = np.interp(np.abs(d), [0, 10, 20, 30, 35, 40], [30.0, 29.0, 26.0, 19.8, 14.5, 0.0])
    return np.r_[np.c_[d, b], np.c_[d, -b]]


def test_points_just_inside_and_outside_classify_correctly(glk):
    poly = glk.polygon
    for a, b in zip(poly, np.roll(poly, -1, axis=0)):
        mid = (a + b) / 2
        t = (b - a) / np.linalg.norm(b - a)
        normal = np.array([-t[1], t[0]])  # the polygon runs clockwise: the left-hand normal points out
        for eps in (1e-3, 1e-7):
            inner, outer = mid - eps * normal, mid + eps * normal
            assert glk.inside(*inner) and not glk.inside(*outer)
            assert glk.margin(*inner) == pytest.approx(eps, rel=1e-3)
            assert glk.margin(*outer) == pytest.approx(-eps, rel=1e-3)


def test_margin_is_the_distance_to_the_boundary(glk):
    rng = np.random.default_rng(4)
    pts = np.c_[rng.uniform(-50, 50, 400), rng.uniform(-40, 40, 400)]
    bnd = _boundary(glk)
    brute = np.array([np.sqrt(((bnd - q) ** 2).sum(axis=1)).min() for q in pts])
    inside = (np.abs(pts[:, 0]) <= 40) & (
        np.abs(pts[:, 1]) <= np.interp(np.abs(pts[:, 0]), [0, 10, 20, 30, 35, 40], [30.0, 29.0, 26.0, 19.8, 14.5, 0.0])
    )
    m = glk.margin(pts[:, 0], pts[:, 1])
    assert np.all((m >= 0) == inside)
    assert np.abs(np.abs(m) - brute).max() <= 1e-3  # the dense sampling's resolution


def test_margin_is_continuous_across_the_boundary(glk):
    # along lines crossing the boundary the margin is 1-Lipschitz: no jump
    for start, end in (((0, 0), (0, 40)), ((0, 0), (50, 0)), ((20, -35), (10, 0)), ((-45, 5), (-25, 5))):
        s = np.linspace(0, 1, 20_001)
        pts = np.outer(1 - s, start) + np.outer(s, end)
        m = glk.margin(pts[:, 0], pts[:, 1])
        step = np.linalg.norm(np.subtract(end, start)) / 20_000
        assert np.abs(np.diff(m)).max() <= step * (1 + 1e-9)
        assert m[0] * m[-1] < 0  # each line does cross the boundary


@pytest.mark.parametrize("turned_tips", [False, True])
def test_batched_frame_rotations_are_those_pinocchio_places(nominal, turned_tips):
    """The rod-tip and platform-housing frame rotations read off many
    configurations at once (housing times universal joint, platform times
    housing) are the frames Pinocchio places at each configuration, also
    with every tip frame turned from its rod's joint frame (the batched
    formula then applies the tip's own rotation)."""
    import pinocchio as pin

    from verne_mb.verdict.limits import closure_frame_rotations, closure_frame_rotations_of

    machine = closure.build(nominal)
    if turned_tips:
        R = pin.utils.rpyToMatrix(0.3, -0.2, 0.5)
        for c in machine.constraints:
            c.joint1_placement = pin.SE3(R, c.joint1_placement.translation)
    rng = np.random.default_rng(5)
    Q = np.array([machine.integrate(machine.home_q, rng.normal(0, 0.2, machine.model.nv)) for _ in range(50)])
    R_rod, R_housing = closure_frame_rotations_of(machine, Q)
    for q, rod, housing in zip(Q, R_rod, R_housing):
        machine.residual(q)
        placed_rod, placed_housing = closure_frame_rotations(machine)
        assert np.abs(rod - placed_rod).max() <= 1e-14
        assert np.abs(housing - placed_housing).max() <= 1e-14

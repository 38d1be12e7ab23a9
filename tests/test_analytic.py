"""The paper's closed forms agree with one another: IK, reduced FK, the
Eq. 5 / Eq. 6 ellipse and the tool tip of Eq. 17."""

from __future__ import annotations

import math

import numpy as np

from verne_mb.kinematics import analytic

from .conftest import random_working_poses


def test_ik_then_reduced_fk_returns_the_pose(nominal):
    x, y, z, alpha, rho = random_working_poses(nominal, 5000, seed=11)
    X, ok = analytic.fk(rho, nominal)
    assert ok.all()
    assert np.abs(X[:, :3] - np.c_[x, y, z]).max() <= 1e-8
    assert np.abs(np.radians(X[:, 3]) - np.radians(alpha)).max() <= 1e-12  # rad


def test_ik_satisfies_all_six_rod_lengths(nominal):
    x, y, z, alpha, rho = random_working_poses(nominal, 2000, seed=12)
    A = analytic.base_joints(rho, nominal)
    B = analytic.platform_joints(x, y, z, np.radians(alpha), nominal)
    L = np.array([nominal.rod_length(r) for r in ("11", "12", "21", "22", "31", "32")])
    assert np.abs(np.linalg.norm(B - A, axis=-1) - L).max() <= 1e-9
    assert np.all(B[..., 2] > A[..., 2])  # every rod points down (working mode)


def test_alpha_satisfies_eq5_with_the_sign_of_eq15(nominal):
    p = nominal
    x, y, _, alpha_deg, _ = random_working_poses(p, 2000, seed=13)
    alpha = np.radians(alpha_deg)
    s2 = np.sin(alpha) ** 2
    m = p.r1**2 - 2 * p.R1 * p.r1 * np.cos(alpha) + p.R1**2
    eq5 = p.R1**2 * s2 * (x + p.D1 - p.d1) ** 2 + m * y**2 - p.R1**2 * s2 * (p.L1**2 - m)
    assert np.abs(eq5).max() <= 1e-6 * p.L1**4 / p.L1**2
    nz = np.abs(y) > 1e-9
    assert np.all(np.sign(alpha[nz]) == -np.sign(y[nz]))


def test_half_ellipse_is_the_locus_of_one_alpha(nominal):
    p = nominal
    for alpha in (-9.0, -3.0, 2.0, 8.0):  # deg
        x, y = analytic.half_ellipse(alpha, p, 101)
        a, b = analytic.ellipse_axes(alpha, p)
        assert np.abs((x + p.D1 - p.d1) ** 2 / a**2 + y**2 / b**2 - 1).max() <= 1e-12
        assert np.all(np.sign(y[1:-1]) == -np.sign(alpha))
        inner = slice(5, -5)  # the ends of the half ellipse sit at y = 0, where alpha is 0
        a_back, ok = analytic.alpha_rad_of_xy(x[inner], y[inner], p)
        reach = ok & np.all(np.isfinite(analytic.ik(x[inner], y[inner], 1000.0, p)[0]), axis=-1)
        assert np.abs(a_back[reach] - np.radians(alpha)).max() <= 1e-9  # rad


def test_alpha_zero_gives_the_segment(nominal):
    x, y = analytic.half_ellipse(0.0, nominal, 11)
    a, b = analytic.ellipse_axes(0.0, nominal)
    assert b == 0.0 and np.all(y == 0.0)
    assert math.isclose(x.max() - x.min(), 2 * a)


def test_tool_tip_of_eq17_lies_on_the_platform_axis(nominal):
    rng = np.random.default_rng(1)
    alpha_deg = rng.uniform(-11.0, 11.0, 100)
    alpha = np.radians(alpha_deg)
    d_pu = nominal.l_p1 + 200.0
    U = np.array(analytic.tool_tip(0.0, 10.0, 900.0, alpha_deg, d_pu)).T
    axis = np.c_[np.zeros_like(alpha), -np.sin(alpha), np.cos(alpha)]  # Rx(alpha) e_z
    assert np.abs(U - (np.array([0.0, 10.0, 900.0]) + d_pu * axis)).max() <= 1e-12

"""The batch Newton's bookkeeping: every point of a batch ends as it would alone, by the rules it states."""

from __future__ import annotations

import numpy as np
import pytest

from verne_mb.kinematics import newton


def _circle_and_cubic(x, i, c):
    """Two equations in two unknowns per point: the circle |x|^2 = c_0 and the cubic x_1 = x_0^3 - c_1 x_0.

    Seeds far out, on a fold of the cubic or with no real root (c_0 < 0) make
    points converge, stall, hit a singular Jacobian or run out of steps.
    """
    c0, c1 = c[i, 0], c[i, 1]
    a, b = x[:, 0], x[:, 1]
    f = np.c_[a**2 + b**2 - c0, b - a**3 + c1 * a]
    J = np.empty((len(x), 2, 2))
    J[:, 0, 0], J[:, 0, 1] = 2 * a, 2 * b
    J[:, 1, 0], J[:, 1, 1] = -3 * a**2 + c1, 1.0
    return f, J


OPTIONS = [
    {},
    {"damping": True},
    {"final_ftol": 1e-5},
    {"damping": True, "step_cap": 0.5, "max_steps": 12},
    {"project": lambda x, i: np.clip(x, -3.0, 3.0), "final_ftol": 1e-4},
]


@pytest.mark.parametrize("options", OPTIONS, ids=["plain", "damped", "final", "capped", "projected"])
def test_each_point_of_a_batch_ends_exactly_as_when_solved_alone(options):
    """Points leave the batch at different steps with different statuses: each one's end (unknowns, residual,
    status, steps) is the same bits as a batch of that point alone, whatever the others do."""
    rng = np.random.default_rng(3)
    N = 300
    c = np.c_[rng.uniform(-0.5, 4.0, N), rng.uniform(-2.0, 2.0, N)]
    x0 = rng.uniform(-3.0, 3.0, (N, 2))
    x0[::37] = 0.0  # the circle's Jacobian is singular at the origin
    x0[5] = np.nan  # not active
    res = newton.solve(lambda x, i: _circle_and_cubic(x, i, c), x0, ftol=1e-12, **options)
    statuses = set(res.status.tolist())
    assert {newton.CONVERGED, newton.SKIPPED} <= statuses and len(statuses) >= 3, statuses
    for k in range(N):
        one = newton.solve(lambda x, i, k=k: _circle_and_cubic(x, i + k, c), x0[k : k + 1], ftol=1e-12, **options)
        assert np.array_equal(one.x[0], res.x[k], equal_nan=True), k
        if k != 5:  # a batch of one skipped point evaluates nothing, so has no residual columns
            assert np.array_equal(one.f[0], res.f[k], equal_nan=True), k
        assert (one.status[0], one.steps[0], one.converged[0]) == (res.status[k], res.steps[k], res.converged[k]), k


def test_a_converged_point_solves_its_equations_and_the_status_says_why_the_others_stopped():
    """Converged: the residual is within ftol (or the step stalled within accept). Singular: the Jacobian at the
    end cannot be solved. Max steps: as many steps as allowed."""
    rng = np.random.default_rng(4)
    N = 400
    c = np.c_[rng.uniform(-0.5, 4.0, N), rng.uniform(-2.0, 2.0, N)]
    x0 = rng.uniform(-3.0, 3.0, (N, 2))
    x0[::41] = 0.0
    res = newton.solve(lambda x, i: _circle_and_cubic(x, i, c), x0, ftol=1e-12, accept=1e-9, max_steps=25)
    f, J = _circle_and_cubic(res.x, np.arange(N), c)
    conv = res.status == newton.CONVERGED
    assert np.array_equal(conv, res.converged) and conv.sum() > N // 2
    assert np.abs(f[conv]).max() <= 1e-9
    assert np.all(res.steps[res.status == newton.MAX_STEPS] == 25)
    sing = res.status == newton.SINGULAR
    assert sing.any() and np.all(np.abs(np.linalg.det(J[sing])) < 1e-12)
    assert np.all(c[conv, 0] > 0)  # no real point on a circle of negative squared radius

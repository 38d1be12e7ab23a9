"""Tolerance synthesis: the bounds that meet target pose errors at least cost, on the linear model.

Given targets for the largest position error (mm) and for each rotation
(deg) over the workspace, find bounds t (48,) that minimise the total cost
``sum_k c_k / t_k`` (c_k the cost of the parameter's class: tightening a
bound costs more the tighter it gets) subject to, at every feasible sample
n,

    sum_k ||S_n,xyz,k|| t_k <= target_position          (the position bound)
    sum_k |S_n,ok| t_k      <= target_o,  o = alpha, rot_y, rot_z

A convex problem (a convex objective, linear constraints, ``t > 0``),
solved through its dual (:func:`_solve`, L-BFGS-B) on the constraints of
the samples that matter, found by cutting planes: solve with a few rows, add the most violated rows
of all samples, repeat until none is violated. Then verified exactly
(:mod:`verne_mb.tolerance.corners`): at the worst poses of the result the
predicted corner machines are built and solved; where one exceeds its
target, every bound is scaled down by the excess and the check repeated.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import minimize

from verne_mb import ties
from verne_mb.model.tolerances import PARAMETER_LIMITS
from verne_mb.tolerance import corners
from verne_mb.tolerance.linear import QUANTITIES, contributions

#: Default targets: the largest position error (mm) and rotation errors (deg) over the workspace.
DEFAULT_TARGETS = {"position_mm": 0.05, "alpha_deg": 0.01, "rot_y_deg": 0.01, "rot_z_deg": 0.01}
#: Tightest bound the synthesis may ask for: 1e-4 mm (0.1 micrometre) or 1e-4 deg.
MIN_BOUND = 1e-4


def _constraint_rows(S: np.ndarray, targets: dict) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Rows G (N, m, 48) and right-hand sides b (m,) of the constraints ``G_n t <= b`` per sample."""
    C = contributions(S, np.ones(S.shape[2]))  # per unit bound
    idx = [QUANTITIES.index(q) for q in targets]
    return C[:, idx, :], np.array([float(v) for v in targets.values()]), list(targets)


def _solve(A: np.ndarray, cost: np.ndarray, lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """Minimise sum c / t subject to A t <= 1 and lower <= t <= upper, through its dual.

    For multipliers lam >= 0 the Lagrangian's minimiser is separable,
    ``t_k(lam) = clip(sqrt(c_k / (A^T lam)_k), lower_k, upper_k)``, and the
    dual ``g(lam) = sum c / t + lam . (A t - 1)`` is concave with gradient
    ``A t(lam) - 1``: a smooth problem in as many variables as rows, solved
    by L-BFGS-B. The result is scaled onto the feasible set if the solver
    ends a hair outside it.
    """

    def t_of(lam):
        w = A.T @ lam
        with np.errstate(divide="ignore"):
            t = np.sqrt(cost / np.maximum(w, 1e-300))
        return np.clip(t, lower, upper)

    def negative_dual(lam):
        t = t_of(lam)
        slack = A @ t - 1.0
        return -(float(np.sum(cost / t)) + float(lam @ slack)), -slack

    lam0 = np.full(len(A), float(np.sum(cost)) / len(A))
    res = minimize(
        negative_dual,
        lam0,
        jac=True,
        method="L-BFGS-B",
        bounds=[(0.0, None)] * len(A),
        options={"maxiter": 5000, "ftol": 1e-15, "gtol": 1e-12},
    )
    t = t_of(res.x)
    worst = float((A @ t).max())
    return t / worst if worst > 1.0 else t


def _unreachable(names, floor: np.ndarray) -> dict:
    """:func:`synthesize`'s result when a target is below ``floor`` (per quantity, every bound at :data:`MIN_BOUND`)."""
    return {
        "status": "unreachable",
        "bounds": None,
        "cost": None,
        "rows": 0,
        "rounds": 0,
        "converged": False,
        "linear_max": None,
        "floor": {q: float(f) for q, f in zip(names, floor)},
    }


def _add_violated_rows(rows: set, excess: np.ndarray) -> int:
    """Add to ``rows`` the (sample, quantity) pairs among each quantity's 8 worst that exceed their target.

    Args:
        rows: the cutting planes kept, ``(sample, quantity)`` pairs; grown in place.
        excess: (N, m) linearised error over target, minus 1 (> 0: exceeded).

    Returns:
        the number of rows added.
    """
    added = 0
    for j in range(excess.shape[1]):
        for n in ties.ranked(excess[:, j], largest=True)[:8]:  # tied samples (a z shift): by index
            if excess[n, j] > 1e-9 and (n, j) not in rows:
                rows.add((int(n), j))
                added += 1
    return added


def synthesize(S: np.ndarray, cost: np.ndarray, targets: dict | None = None, max_rounds: int = 30) -> dict:
    """The least-cost bounds meeting the targets on the linear model at every sample.

    Args:
        S: sensitivity matrices (N, 6, 48) of the feasible samples.
        cost: relative cost per parameter (48,), > 0.
        targets: quantity -> largest error allowed (``position_mm``, ``alpha_deg``, ...; see
            :data:`DEFAULT_TARGETS`).
        max_rounds: cutting-plane rounds.

    Returns:
        ``{"status"``: ``"ok"``, or ``"unreachable"`` when a target cannot be met even with every bound
        at :data:`MIN_BOUND` (then ``"bounds"`` and ``"cost"`` are None and ``"floor"`` gives, per
        quantity, the linearised worst case with every bound at :data:`MIN_BOUND`); ``"bounds"`` (48,),
        ``"cost"`` (sum c / t), ``"rows"`` (constraints kept), ``"rounds"``, ``"converged"`` (no sample
        violates a target on the linear model), ``"linear_max"`` (the largest linearised worst case of
        each quantity with these bounds)``}``.
    """
    targets = dict(DEFAULT_TARGETS if targets is None else targets)
    G, b, names = _constraint_rows(S, targets)
    N, m, K = G.shape
    upper = np.array(PARAMETER_LIMITS)
    lower = np.full(K, MIN_BOUND)
    # the rows are >= 0: the smallest bounds give the smallest errors; beyond that no bound meets a target
    floor = (G @ lower).max(axis=0)
    if np.any(floor > b):
        return _unreachable(names, floor)
    # start: the largest uniform scaling of the upper bounds that meets every row
    t = upper * min(1.0, float(np.min(b / np.maximum((G @ upper).max(axis=0), 1e-300))))
    rows: set[tuple[int, int]] = set()
    converged = False
    for rounds in range(1, max_rounds + 1):
        lhs = G @ t  # (N, m)
        added = _add_violated_rows(rows, lhs / b - 1.0)
        if rounds > 1 and added == 0:
            converged = True
            break
        if not rows:  # the start meets every row: add the tightest of each quantity
            rows = {(int(np.argmax(lhs[:, j])), j) for j in range(m)}
        A = np.array([G[n, j] / b[j] for n, j in sorted(rows)])
        t = _solve(A, cost, lower, upper)
    converged = converged and bool(np.all(G @ t <= b * (1 + 1e-9)))
    if not converged:  # out of rounds: the bounds scaled onto every row (feasible, perhaps not least-cost)
        t = t / max(1.0, float((G @ t / b).max()))
    lhs = G @ t
    return {
        "status": "ok",
        "bounds": t,
        "cost": float(np.sum(cost / t)),
        "rows": len(rows),
        "rounds": rounds,
        "converged": converged,
        "linear_max": {q: float(lhs[:, j].max()) for j, q in enumerate(names)},
    }


def verify(base, machine, samples, bounds: np.ndarray, targets: dict, n_poses: int = 3, max_rounds: int = 5):
    """Exact corner solves at the worst poses of ``bounds``; tighten until every one is within its target.

    Returns:
        ``(bounds, checks, tightened, passed)``: the bounds last checked
        (48,), their exact checks (:func:`verne_mb.tolerance.corners.check`),
        the factor applied to the synthesised bounds (1.0: none needed), and
        whether every checked corner met its target (False when
        ``max_rounds`` tightenings did not get there).
    """
    factor = 1.0
    idx = [QUANTITIES.index(q) for q in targets]
    for _ in range(max_rounds):
        t = bounds * factor
        wc = contributions(samples.S, t).sum(axis=2)
        checks = corners.check(base, machine, samples, t, wc, n_poses)
        worst = 1.0
        for q, i in zip(targets, idx):
            for row in checks[QUANTITIES[i]]:
                if row["exact"] is None:
                    worst = max(worst, 2.0)  # a corner machine that does not assemble: tighten
                else:
                    worst = max(worst, row["exact"] / targets[q])
        if worst <= 1.0:
            return t, checks, factor, True
        if _ == max_rounds - 1:
            break
        factor /= worst * 1.001
    return t, checks, factor, False


def per_class(bounds: np.ndarray, classes) -> dict:
    """The tightest synthesised bound of each class (mm or deg), for a summary line."""
    out: dict[str, float] = {}
    for t, cls in zip(bounds, classes):
        out[cls] = min(out.get(cls, math.inf), float(t))
    return out

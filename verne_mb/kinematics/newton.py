"""One damped Newton over a batch of independent problems, with per-point convergence masks.

Many small non-linear systems of the same shape, one per point (a tool tip,
a voxel centre, a slider triple), are solved together: every step evaluates
the residuals and Jacobians of the points still iterating in one call, solves
their linear systems in one batched call, and drops each point from the
batch as soon as it has converged, stalled or failed. The cost of a batch is
then proportional to the number of points and the steps each needs, with no
fixed number of steps paid by all.

The problem is given by a callback, so the same loop serves any system:

    f, J = residual(x, index)

with ``x`` (M, n) the current unknowns of the M points still active,
``index`` (M,) their positions in the batch (to pick per-point data such as
the targets), ``f`` (M, m) the residuals and ``J`` (M, m, n) their Jacobian
``d f / d x``. Square systems (m == n) take plain Newton steps; others (m > n)
Gauss-Newton least-squares steps. Residuals are judged by their largest
component, so the callback should scale them to one unit (for instance a
rod-length error in mm).

Options:

* **damping** (Levenberg-Marquardt): with ``damping=True`` a step that does
  not reduce ``|f|`` is refused and the point's damping ``lam`` grows by 10
  (from ``lam0``); an accepted step divides it by 10. The damped step solves
  ``(J^T J + lam I) dx = -J^T f``. Without damping every step is taken (the
  classical Newton of a good seed: one evaluation per step).
* **step cap**: ``step_cap`` (scalar or (n,)) bounds each component of a
  step; a longer step is scaled down as a whole, keeping its direction.
* **stall rule**: a point stops, not converged, when its damping exceeds
  ``lam_max``, or its Jacobian is singular or gives a non-finite step.
* **structured steps**: ``step(f, J)`` replaces the batched LAPACK solve of
  undamped steps where the Jacobian has a structure (sparse columns, blocks).
* **projection**: ``project(x, index)`` maps a trial point back into its
  domain (a bracket, an angle range) before it is evaluated.

A point has **converged** once ``max |f| <= ftol``, or once an accepted step
is below ``xtol (1 + max |x|)`` with ``max |f| <= accept`` (the residual
cannot get smaller in floating point). Units are the caller's: this module
knows no frame and no unit.

This is the one batch Newton of the package, meant to carry the scalar
solvers of :mod:`verne_mb.kinematics.closure` and
:mod:`verne_mb.kinematics.inverse` too (a single point is a batch of one).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: Why each point stopped (:attr:`Result.status`).
CONVERGED, MAX_STEPS, STALLED, SINGULAR, SKIPPED = 0, 1, 2, 3, 4
STATUS_NAMES = {
    CONVERGED: "converged",
    MAX_STEPS: "max_steps",
    STALLED: "stalled",
    SINGULAR: "singular",
    SKIPPED: "skipped",
}


@dataclass
class Result:
    """Outcome of :func:`solve` for a batch of N points.

    Attributes:
        x: (N, n) the unknowns at the end (the last accepted step), caller's units.
        f: (N, m) the residuals there (NaN for points never evaluated).
        converged: (N,) bool, the points that met the convergence rule.
        status: (N,) int, :data:`CONVERGED`, :data:`MAX_STEPS`, :data:`STALLED`, :data:`SINGULAR`
            or :data:`SKIPPED` (not active: never iterated).
        steps: (N,) int, the steps each point took (refused damped steps included).
        evaluations: callback calls made for the whole batch.
    """

    x: np.ndarray
    f: np.ndarray
    converged: np.ndarray
    status: np.ndarray
    steps: np.ndarray
    evaluations: int


def _inf_norm(a: np.ndarray) -> np.ndarray:
    return np.abs(a).max(axis=1) if a.shape[1] else np.zeros(len(a))


def _steps(f: np.ndarray, J: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """Newton (lam = 0, square J) or damped Gauss-Newton steps (M, n); NaN rows where singular."""
    M, m, n = J.shape
    out = np.full((M, n), np.nan)
    plain = (lam == 0.0) if m == n else np.zeros(M, dtype=bool)
    with np.errstate(all="ignore"):
        if n == 1 and m == 1:  # scalar problems: no LAPACK call
            denom = J[:, 0, 0] + lam / np.where(J[:, 0, 0] == 0.0, 1.0, J[:, 0, 0])
            return (-f[:, 0] / denom)[:, None]
        for rows, normal in ((np.flatnonzero(plain), False), (np.flatnonzero(~plain), True)):
            if not len(rows):
                continue
            A, b = J[rows], -f[rows][..., None]
            if normal:
                At = np.swapaxes(A, 1, 2)
                A = At @ A + lam[rows, None, None] * np.eye(n)
                b = At @ b
            det_ok = np.isfinite(A).all(axis=(1, 2)) & np.isfinite(b).all(axis=(1, 2))
            ok = rows[det_ok]
            if not len(ok):
                continue
            try:
                out[ok] = np.linalg.solve(A[det_ok], b[det_ok])[..., 0]
            except np.linalg.LinAlgError:  # one singular system: solve them one by one
                for k, r in zip(np.flatnonzero(det_ok), ok):
                    try:
                        out[r] = np.linalg.solve(A[k], b[k])[:, 0]
                    except np.linalg.LinAlgError:
                        pass
    return out


def solve(
    residual: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
    x0,
    *,
    ftol: float,
    xtol: float = 1e-13,
    accept: float | None = None,
    max_steps: int = 30,
    damping: bool = False,
    lam0: float = 1e-9,
    lam_max: float = 1e6,
    step_cap=None,
    project: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
    active=None,
    step: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> Result:
    """Solve N independent systems ``f(x) = 0`` together by (damped) Newton steps.

    Args:
        residual: the callback ``(x (M, n), index (M,)) -> (f (M, m), J (M, m, n))``.
        x0: (N, n) starting points (a good seed: Newton converges locally).
        ftol: a point has converged once ``max |f| <= ftol`` (the residual's unit).
        xtol: relative step below which a point stops: ``max |dx| <= xtol (1 + max |x|)``.
        accept: after such a small step, the largest ``max |f|`` still counted
            as converged (default ``ftol``).
        max_steps: steps allowed per point.
        damping: Levenberg-Marquardt: refuse a step that does not reduce ``|f|``.
        lam0: the damping after the first refused step.
        lam_max: a point whose damping exceeds this has stalled.
        step_cap: largest ``|dx_k|`` of a step (scalar or (n,)); longer steps are scaled down.
        project: maps trial points ``(x (M, n), index) -> (M, n)`` into their domain.
        active: (N,) bool, the points to solve (default: those with a finite ``x0``);
            the others keep ``x0`` and are not converged.
        step: the undamped Newton step ``(f (M, m), J (M, m, n)) -> dx (M, n)``
            (NaN rows where singular), for a Jacobian with a structure to
            exploit; default a batched LAPACK solve. Damped steps always use the default.

    Returns:
        a :class:`Result`.
    """
    x = np.array(x0, dtype=float)
    if x.ndim != 2:
        raise ValueError(f"x0 must be (N, n), got shape {x.shape}")
    N = len(x)
    accept = ftol if accept is None else accept
    if active is None:
        active = np.all(np.isfinite(x), axis=1)
    idx = np.flatnonzero(active)
    status = np.where(active, MAX_STEPS, SKIPPED)
    steps = np.zeros(N, dtype=int)
    converged = np.zeros(N, dtype=bool)
    cap = None if step_cap is None else np.broadcast_to(np.asarray(step_cap, dtype=float), (x.shape[1],))
    f_out = None
    evaluations = 0
    if len(idx):
        with np.errstate(all="ignore"):
            f, J = residual(x[idx], idx)
        evaluations += 1
        f_out = np.full((N, f.shape[1]), np.nan)
        f_out[idx] = f
        norm = _inf_norm(f)
        lam = np.zeros(len(idx))
    else:
        f_out = np.full((N, 0), np.nan)
    while len(idx):
        done = norm <= ftol
        converged[idx[done]] = True
        status[idx[done]] = CONVERGED
        out = done | (steps[idx] >= max_steps)
        if out.all():
            break
        keep = ~out
        idx, f, J, norm, lam = idx[keep], f[keep], J[keep], norm[keep], lam[keep]
        if step is None:
            dx = _steps(f, J, lam)
        else:
            dx = np.empty((len(idx), J.shape[2]))
            plain = lam == 0.0
            with np.errstate(all="ignore"):
                dx[plain] = step(f[plain], J[plain])
            if not plain.all():
                dx[~plain] = _steps(f[~plain], J[~plain], lam[~plain])
        bad = ~np.all(np.isfinite(dx), axis=1)
        if bad.any():
            status[idx[bad]] = SINGULAR
            keep = ~bad
            idx, f, J, norm, lam, dx = idx[keep], f[keep], J[keep], norm[keep], lam[keep], dx[keep]
            if not len(idx):
                break
        if cap is not None:
            scale = np.max(np.abs(dx) / cap, axis=1)
            dx = dx / np.maximum(scale, 1.0)[:, None]
        x_old = x[idx]
        trial = x_old + dx
        if project is not None:
            trial = project(trial, idx)
        with np.errstate(all="ignore"):
            f_t, J_t = residual(trial, idx)
        evaluations += 1
        steps[idx] += 1
        norm_t = _inf_norm(f_t)
        finite = np.all(np.isfinite(f_t), axis=1)
        if damping:
            take = finite & (norm_t < norm)
            lam = np.where(take, np.where(lam < 1e-10, 0.0, lam * 0.1), np.maximum(lam * 10.0, lam0))
        else:
            take = finite
        x[idx[take]] = trial[take]
        f[take], J[take], norm[take] = f_t[take], J_t[take], norm_t[take]
        f_out[idx[take]] = f_t[take]
        small = take & (np.abs(trial - x_old).max(axis=1) <= xtol * (1.0 + np.abs(x_old).max(axis=1)))
        small_ok = small & (norm <= accept)
        converged[idx[small_ok]] = True
        status[idx[small_ok]] = CONVERGED
        status[idx[small & ~small_ok]] = STALLED
        lost = (lam > lam_max) if damping else ~finite
        status[idx[lost & ~small]] = STALLED if damping else SINGULAR
        keep = ~(small | lost)
        idx, f, J, norm, lam = idx[keep], f[keep], J[keep], norm[keep], lam[keep]
    return Result(x, f_out, converged, status, steps, evaluations)

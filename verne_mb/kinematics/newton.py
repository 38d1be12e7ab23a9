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

The same rules serve one point at a time in :func:`solve_point`, for the
solves on the multibody model (:mod:`verne_mb.kinematics.forward`,
:mod:`verne_mb.kinematics.continuation`, :mod:`verne_mb.kinematics.inverse`).
It differs from a batch of one where that model requires: Pinocchio
evaluates one configuration per call (no batch to gain), the unknowns live
on a manifold (a configuration with quaternions: a tangent step ``dx`` is
applied by the caller's ``retract(x, dx)``), the residual is judged by its
Euclidean norm ``|f|`` (a stack of closure distances and point errors, m),
undamped steps use LAPACK's dgesv, and the step cap (``max |dx| <= 1``)
applies only while ``|f|^2`` exceeds a threshold. Without damping, its
first refused step ends the solve (a caller with a better start halves its
step instead). :class:`StepController` is the one step controller of the
continuations that carry a solution along a path; :class:`Walk` holds the
settings of a walk, a continuation over a path with a length.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dgesv as _dgesv

#: Why each point stopped (:attr:`Result.status`).
CONVERGED, MAX_STEPS, STALLED, SINGULAR, SKIPPED = 0, 1, 2, 3, 4
STATUS_NAMES = {
    CONVERGED: "converged",
    MAX_STEPS: "max_steps",
    STALLED: "stalled",
    SINGULAR: "singular",
    SKIPPED: "skipped",
}


@dataclass(frozen=True)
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

    The arrays are the result's own (:func:`solve` hands over its working
    arrays) and read-only: a caller that needs to change them copies them.
    """

    x: np.ndarray
    f: np.ndarray
    converged: np.ndarray
    status: np.ndarray
    steps: np.ndarray
    evaluations: int

    def __post_init__(self):
        """Make the arrays read-only (those given are frozen in place: :func:`solve` gives its own)."""
        for a in (self.x, self.f, self.converged, self.status, self.steps):
            a.flags.writeable = False


def _capped(dx: np.ndarray, cap) -> np.ndarray:
    """Steps (M, n) scaled down as a whole where some ``|dx_k|`` exceeds ``cap`` (scalar or (n,))."""
    scale = np.max(np.abs(dx) / cap, axis=1)
    return dx / np.maximum(scale, 1.0)[:, None]


def _damping_after(lam, taken, lam0: float):
    """The Levenberg-Marquardt damping after a step: divided by 10 when ``taken``, else times 10 (at least lam0)."""
    return np.where(taken, np.where(lam < 1e-10, 0.0, lam * 0.1), np.maximum(lam * 10.0, lam0))


def _inf_norm(a: np.ndarray) -> np.ndarray:
    return np.abs(a).max(axis=1) if a.shape[1] else np.zeros(len(a))


def _steps(f: np.ndarray, J: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """Newton (lam = 0, square J) or damped Gauss-Newton steps (M, n); NaN rows where singular."""
    M, m, n = J.shape
    with np.errstate(all="ignore"):
        if n == 1 and m == 1:  # scalar problems: no LAPACK call
            denom = J[:, 0, 0] + lam / np.where(J[:, 0, 0] == 0.0, 1.0, J[:, 0, 0])
            return (-f[:, 0] / denom)[:, None]
        if m == n and not lam.any():  # one LAPACK call for the whole stack (non-finite rows come out NaN)
            try:
                return np.linalg.solve(J, -f[..., None])[..., 0]
            except np.linalg.LinAlgError:  # an exactly singular system: the careful path below
                pass
        out = np.full((M, n), np.nan)
        plain = (lam == 0.0) if m == n else np.zeros(M, dtype=bool)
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


def _directions(f: np.ndarray, J: np.ndarray, lam: np.ndarray, step) -> np.ndarray:
    """The steps (M, n) of :func:`solve`: ``step`` for the undamped rows when given, else :func:`_steps`."""
    if step is None:
        return _steps(f, J, lam)
    if not lam.any():
        return step(f, J)
    dx = np.empty((len(f), J.shape[2]))
    plain = lam == 0.0
    with np.errstate(all="ignore"):
        dx[plain] = step(f[plain], J[plain])
    if not plain.all():
        dx[~plain] = _steps(f[~plain], J[~plain], lam[~plain])
    return dx


class _Batch:
    """The points of one :func:`solve` still iterating and everyone's outcome.

    The active points' unknowns ``xa``, residuals ``f``, Jacobians ``J``,
    ``|f|`` and damping are kept apart from the batch's arrays and written
    back when a point leaves (:meth:`leave`) or the solve ends
    (:meth:`finish`). Every active point has taken ``it`` steps: all take
    one step per iteration.
    """

    def __init__(self, x: np.ndarray, active: np.ndarray, residual, final_ftol: float | None = None):
        N = len(x)
        self.x, self.residual, self.evaluations, self.final_ftol, self.it = x, residual, 0, final_ftol, 0
        self.idx = np.flatnonzero(active)
        self.status = np.where(active, MAX_STEPS, SKIPPED)
        self.steps = np.zeros(N, dtype=int)
        self.converged = np.zeros(N, dtype=bool)
        self.f_out = np.full((N, 0), np.nan)
        if len(self.idx):
            self.xa = x[self.idx]
            self.f, self.J = self.evaluate(self.xa)
            self.f_out = np.full((N, self.f.shape[1]), np.nan)
            self.norm, self.lam = _inf_norm(self.f), np.zeros(len(self.idx))

    def evaluate(self, x: np.ndarray):
        """The callback at ``x`` (M, n) of the active points (floating-point warnings are off in :func:`solve`)."""
        self.evaluations += 1
        return self.residual(x, self.idx)

    def keep(self, rows: np.ndarray) -> None:
        """Keep only the active points of mask ``rows``."""
        self.idx, self.xa, self.f, self.J, self.norm, self.lam = (
            a[rows] for a in (self.idx, self.xa, self.f, self.J, self.norm, self.lam)
        )

    def leave(self, rows: np.ndarray, status, steps: int) -> None:
        """The active points of mask ``rows`` stop with ``status`` (one, or one per row) after ``steps`` steps.

        They are written back and dropped from the active points.
        """
        i = self.idx[rows]
        self.x[i], self.f_out[i], self.status[i], self.steps[i] = self.xa[rows], self.f[rows], status, steps
        self.converged[i] = np.equal(status, CONVERGED)
        self.keep(~rows)

    def finish(self) -> None:
        """Write back the points still active when the solve ends (out of steps)."""
        if len(self.idx):
            self.x[self.idx], self.f_out[self.idx], self.steps[self.idx] = self.xa, self.f, self.it

    def settle(self, ftol: float, max_steps: int) -> bool:
        """Drop the converged points; False when none is left or the others are out of steps."""
        done = self.norm <= ftol
        if done.any():
            self.leave(done, CONVERGED, self.it)
        return len(self.idx) > 0 and self.it < max_steps

    def directions(self, step) -> np.ndarray:
        """The steps (M, n) of the active points; those with a singular system are marked and dropped."""
        dx = _directions(self.f, self.J, self.lam, step)
        bad = ~np.isfinite(dx).all(axis=1)
        if bad.any():
            self.leave(bad, SINGULAR, self.it)
            dx = dx[~bad]
        return dx

    def take_final(self, trial: np.ndarray) -> np.ndarray:
        """The points within ``final_ftol`` take their ``trial`` step unevaluated and stop; the other trials."""
        final = self.norm <= self.final_ftol
        if final.any():  # taken without evaluating again (quadratic convergence), then stopped
            self.xa[final] = trial[final]
            self.leave(final, CONVERGED, self.it + 1)
            trial = trial[~final]
        return trial

    def take_steps(self, dx, project, damping: bool, lam0: float, lam_max: float, xtol: float, accept: float) -> None:
        """Try the steps ``dx`` of the active points, keep those taken, and drop the points that stop."""
        trial = self.xa + dx
        if project is not None:
            trial = project(trial, self.idx)
        if self.final_ftol is not None:
            trial = self.take_final(trial)
            if not len(self.idx):
                return
        x_old = self.xa
        f_t, J_t = self.evaluate(trial)
        self.it += 1
        norm_t = _inf_norm(f_t)
        finite = np.isfinite(norm_t)  # max |f| is finite exactly where every component is
        if damping:
            take = finite & (norm_t < self.norm)
            self.lam = _damping_after(self.lam, take, lam0)
        else:
            take = finite
        every = take.all()
        if every:
            self.xa, self.f, self.J, self.norm = trial, f_t, J_t, norm_t
        else:
            self.xa = x_old.copy()
            self.xa[take], self.f[take], self.J[take], self.norm[take] = trial[take], f_t[take], J_t[take], norm_t[take]
        small = np.abs(trial - x_old).max(axis=1) <= xtol * (1.0 + np.abs(x_old).max(axis=1))
        if not every:
            small &= take
        lost = (self.lam > lam_max) if damping else ~finite
        stop = small | lost
        if stop.any():
            converged = small & (self.norm <= accept)
            status = np.where(converged, CONVERGED, np.where(small, STALLED, STALLED if damping else SINGULAR))
            self.leave(stop, status[stop], self.it)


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
    final_ftol: float | None = None,
) -> Result:
    """Solve N independent systems ``f(x) = 0`` together by (damped) Newton steps.

    Args:
        residual: the callback ``(x (M, n), index (M,)) -> (f (M, m), J (M, m, n))``.
        x0: (N, n) starting points (a good seed: Newton converges locally).
        ftol: a point has converged once ``max |f| <= ftol`` (the residual's unit).
        xtol: a point whose accepted step is below ``xtol (1 + max |x|)`` stops.
        accept: ... converged then if ``max |f| <= accept`` (default ``ftol``).
        max_steps: steps allowed per point.
        damping: Levenberg-Marquardt (module docstring); False: every finite step is taken.
        lam0: the damping after the first refused step.
        lam_max: a point whose damping exceeds this has stalled.
        step_cap: largest ``|dx_k|`` of a step (scalar or (n,)); longer steps are scaled down.
        project: maps trial points ``(x (M, n), index) -> (M, n)`` into their domain.
        active: (N,) bool, the points to solve (default: those with a finite ``x0``);
            the others keep ``x0`` and are not converged.
        step: the undamped Newton step ``(f (M, m), J (M, m, n)) -> dx (M, n)``
            (NaN rows where singular), for a Jacobian with a structure to
            exploit; default a batched LAPACK solve. Damped steps always use the default.
        final_ftol: a point whose ``max |f|`` is at most this takes its next step and stops,
            converged, without a new evaluation (its ``f`` is then the one before that step):
            for a caller that checks every end point itself, where Newton converges
            quadratically (``|f|`` after that step about ``C final_ftol^2``, below ``ftol``).

    Returns:
        a :class:`Result`.
    """
    x = np.array(x0, dtype=float)
    if x.ndim != 2:
        raise ValueError(f"x0 must be (N, n), got shape {x.shape}")
    accept = ftol if accept is None else accept
    if active is None:
        active = np.all(np.isfinite(x), axis=1)
    cap = None if step_cap is None else np.broadcast_to(np.asarray(step_cap, dtype=float), (x.shape[1],))
    with np.errstate(all="ignore"):
        b = _Batch(x, active, residual, final_ftol)
        while len(b.idx) and b.settle(ftol, max_steps):
            dx = b.directions(step)
            if not len(b.idx):
                break
            b.take_steps(dx if cap is None else _capped(dx, cap), project, damping, lam0, lam_max, xtol, accept)
        b.finish()
    return Result(b.x, b.f_out, b.converged, b.status, b.steps, b.evaluations)


@dataclass(frozen=True)
class PointResult:
    """Outcome of :func:`solve_point` (one point).

    Attributes:
        x: the unknowns at the end (the last accepted step), caller's representation.
        f: the residual there; J: its Jacobian (None when ``x`` met the stop
            rule before a Jacobian was needed).
        norm2: ``|f|^2``.
        steps: the steps taken (refused ones included).
        status: :data:`CONVERGED`, :data:`MAX_STEPS`, :data:`STALLED` or :data:`SINGULAR`.
        refused_last: the last evaluation was of a refused trial point, not
            of ``x`` (a caller whose callback leaves a state behind must
            evaluate ``x`` again).
    """

    x: np.ndarray
    f: np.ndarray
    J: np.ndarray | None
    norm2: float
    steps: int
    status: int
    refused_last: bool

    @property
    def converged(self) -> bool:
        """The point met the stop rule."""
        return self.status == CONVERGED


def _point_step(f: np.ndarray, Jc: np.ndarray, lam: float) -> np.ndarray | None:
    """Newton step of a square ``Jc`` (LAPACK dgesv) at lam = 0, else the damped normal equations; None: singular."""
    if lam == 0.0:
        _, _, dx, info = _dgesv(Jc, -f)
        return dx if info == 0 else None
    return np.linalg.solve(Jc.T @ Jc + lam * np.eye(Jc.shape[1]), -(Jc.T @ f))


def _point_direction(f: np.ndarray, Jc: np.ndarray, lam: float, damping: bool, lam0: float):
    """The step of :func:`solve_point` and the damping it used; (None, lam) when singular and undamped."""
    dx = _point_step(f, Jc, lam)
    if dx is None and damping:
        lam = lam0
        dx = _point_step(f, Jc, lam)
    return dx, lam


def solve_point(
    evaluate: Callable[[np.ndarray, bool], tuple[np.ndarray, np.ndarray | None]],
    x0: np.ndarray,
    *,
    retract: Callable[[np.ndarray, np.ndarray], np.ndarray],
    stop: float,
    max_steps: int,
    damping: bool = True,
    columns: np.ndarray | None = None,
    cap_above: float = 0.0,
    jacobian_first: bool = True,
    lam0: float = 1e-9,
    lam_max: float = 1e6,
) -> PointResult:
    """Solve one square system ``f(x) = 0`` by (damped) Newton steps on a manifold (module docstring).

    Args:
        evaluate: ``(x, jacobian) -> (f (m,), J (m, nv) or None)`` (J only asked for when ``jacobian``).
        x0: the start.
        retract: ``(x, dx) -> x'``, ``x`` moved by the tangent step ``dx``.
        stop: converged once ``|f| <= stop``.
        max_steps: steps allowed.
        damping: Levenberg-Marquardt (a singular Jacobian then switches to damped steps), or plain
            Newton stopping at the first refused step or singular Jacobian.
        lam0: the damping after the first refused step.
        lam_max: a point whose damping exceeds this has stalled.
        columns: the Jacobian's columns that are unknowns (default all; the caller may keep J whole).
        cap_above: steps scaled down to ``max |dx| <= 1`` (a radian, a metre) while ``|f|^2 > cap_above``.
        jacobian_first: the Jacobian at ``x0`` at once; False: the residual first (a closed start costs none).

    Returns:
        a :class:`PointResult`.
    """
    stop2 = stop**2
    f, J = evaluate(x0, jacobian_first)
    x, norm2 = x0, float(f @ f)
    if norm2 <= stop2:
        return PointResult(x, f, J, norm2, 0, CONVERGED, False)
    if J is None:
        f, J = evaluate(x, True)
    lam, steps, status, refused = 0.0, 0, MAX_STEPS, False
    while steps < max_steps:
        dx, lam = _point_direction(f, J if columns is None else J[:, columns], lam, damping, lam0)
        if dx is None:
            status = SINGULAR
            break
        trial = retract(x, _capped(dx[None], 1.0)[0] if norm2 > cap_above else dx)
        f_t, J_t = evaluate(trial, True)
        steps += 1
        norm_t = float(f_t @ f_t)
        refused = not norm_t < norm2
        if not refused:
            x, f, J, norm2 = trial, f_t, J_t, norm_t
        lam = float(_damping_after(lam, not refused, lam0)) if damping else lam
        status = STALLED if (refused and not damping) or lam > lam_max else CONVERGED if norm2 <= stop2 else status
        if status != MAX_STEPS:
            break
    return PointResult(x, f, J, norm2, steps, status, refused)


class StepController:
    """The one step controller of a continuation: fractions of a path from 0 to 1.

    A step of length ``h`` (a fraction of the path) is proposed; when the
    caller's solve there succeeds the path advances and the next step doubles
    (at most ``h_max``); when it fails the step is halved (never below
    ``h_floor``). The path is given up after a failure once ``max_halvings``
    halvings have failed in a row, or the failed step was ``h_min`` or
    shorter, or ``max_tries`` steps (successes and failures) have been
    taken; a success that spends the last try ends it too.

    Attributes:
        t: the fraction reached. h: the next step. tries: steps taken.
    """

    def __init__(
        self,
        *,
        h_max: float = 1.0,
        h_min: float = 0.0,
        h_floor: float | None = None,
        max_halvings: int | None = None,
        max_tries: int = 64,
    ):
        self.t, self.h = 0.0, h_max
        self.h_max, self.h_min = h_max, h_min
        self.h_floor = h_min if h_floor is None else h_floor
        self.max_halvings, self.max_tries = max_halvings, max_tries
        self.halvings, self.tries = 0, 0
        self._proposed = 0.0

    def propose(self) -> tuple[float, bool]:
        """The fraction to try next and whether it is the end of the path (then exactly 1)."""
        self.h = min(self.h, 1.0 - self.t)
        last = self.t + self.h >= 1.0
        self._proposed = 1.0 if last else self.t + self.h
        return self._proposed, last

    def advance(self) -> bool:
        """The proposed step succeeded: move on; False when the budget of tries is spent."""
        self.t = self._proposed
        self.h, self.halvings = min(2.0 * self.h, self.h_max), 0
        self.tries += 1
        return self.tries < self.max_tries

    def retreat(self) -> bool:
        """The proposed step failed: halve it; False when the path is given up."""
        self.tries += 1
        if self.halvings == self.max_halvings or self.h <= self.h_min or self.tries >= self.max_tries:
            return False
        self.h, self.halvings = max(0.5 * self.h, self.h_floor), self.halvings + 1
        return True


@dataclass(frozen=True)
class Walk:
    """The settings of a walk: a solution carried along a straight path of known length by sub-steps.

    Lengths are in the unit of the path's length (the caller's: mm of
    slider travel or of a point's move in this project).

    Attributes:
        step: longest sub-step.
        max_steps: most sub-steps of one walk (failed ones included).
        newton_steps: Newton steps allowed in one sub-step (None: the solve's own budget).
        min_step: where a sub-step this short fails, the walk ends (0: only ``max_steps`` ends it).
    """

    step: float
    max_steps: int
    newton_steps: int | None = None
    min_step: float = 0.0

    def substeps(self, length: float) -> int:
        """How many equal sub-steps of at most :attr:`step` cover ``length`` (1 to :attr:`max_steps`)."""
        return min(self.max_steps, max(1, math.ceil(length / self.step)))

    def controller(self, length: float) -> StepController:
        """The adaptive :class:`StepController` of a path of ``length``.

        Steps of at most :attr:`step`, halved without a floor where one
        fails; given up once a failed step was :attr:`min_step` or shorter,
        or after :attr:`max_steps` tries.
        """
        length = max(length, 1e-300)
        return StepController(
            h_max=min(1.0, self.step / length), h_min=self.min_step / length, h_floor=0.0, max_tries=self.max_steps
        )

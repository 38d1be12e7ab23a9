"""Following an assembly branch along a path of slider triples.

Two ways, both from a solved configuration and its tangent
``d q_passive / d rho = -J_p^-1 J_a`` (implicit-function theorem on the
closures):

* :class:`Continuation`: warm forward solves along a path (a grid line, a
  trajectory), chord-Newton steps on a factored Jacobian, the full forward
  solve (:func:`verne_mb.kinematics.forward.solve`) as fallback;
* :func:`continue_to`: the straight slider segment from a solved point to a
  target, by tangent predictions corrected by plain Newton
  (:func:`newton_at`), steps halved and doubled by the one step controller
  (:class:`verne_mb.kinematics.newton.StepController`). Sampling and the
  assembly map decide the home branch with it.

Units: mm for the sliders asked for, Pinocchio's m and rad in ``q``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dgesv as _dgesv

from verne_mb.kinematics import newton
from verne_mb.kinematics.forward import (
    _MM,
    SIGMA_TOL,
    TOL,
    TOL_STOP,
    FKResult,
    classify_end,
    outside_stroke,
    passive_sigma_min,
    solve,
    solve_closures,
)
from verne_mb.kinematics.working_mode import mode_reason
from verne_mb.model.machine import Machine


@dataclass(frozen=True)
class Linearization:
    """The closure Jacobian at a solved configuration, factored for reuse.

    Attributes:
        q: the configuration (m, rad); rho_m its sliders (m).
        Jp_inv: inverse of the passive Jacobian (18, 18).
        tangent: d q_passive / d rho = -Jp^-1 J_a (18, 3), implicit-function theorem.
    """

    q: np.ndarray
    rho_m: np.ndarray
    Jp_inv: np.ndarray
    tangent: np.ndarray


def linearize(machine: Machine, result: FKResult) -> Linearization:
    """Factor the closure Jacobian of a solved ``result`` (evaluated at its configuration if it carries none)."""
    J = result.configuration.with_jacobian().jacobian
    Jp_inv = np.linalg.inv(J[:, machine.passive_v])
    return Linearization(result.q, machine.rho(result.q).copy(), Jp_inv, -Jp_inv @ J[:, machine.rho_v])


class Continuation:
    """Warm solves along a path of slider triples (a grid line, a trajectory).

    Each call predicts the configuration from the previous solution with
    the tangent d q_passive / d rho of a stored :class:`Linearization`, then
    runs chord-Newton steps that reuse its factored Jacobian (one residual
    evaluation each, no new Jacobian). When the chord steps contract by less
    than a factor 10, or need more than ``refresh_after`` steps, the solve
    falls back to full Newton (:func:`solve`) and the linearization is
    refreshed at the new solution. Statuses and acceptance are those of
    :func:`solve`.

    Its chord steps are not :func:`verne_mb.kinematics.newton.solve_point`:
    they keep one factored Jacobian for many steps and evaluate no new one
    (cheaper along a finely sampled path), and they give up after one step
    that contracts too little instead of damping it; the fallback is the
    one Newton.
    """

    def __init__(self, machine: Machine, start: FKResult, *, refresh_after: int = 3, max_chord: int = 8):
        if start.q is None or not start.ok:
            raise ValueError(f"a continuation starts from a solved pose, not {start.status}")
        self.machine = machine
        self.lin = linearize(machine, start)
        self.q = start.q
        self.rho_m = machine.rho(start.q).copy()
        self.refresh_after = refresh_after
        self.max_chord = max_chord
        # the last steps (tangent vectors between successive solutions) and
        # their slider increments, for second-order extrapolation
        self._last_step: tuple[np.ndarray, np.ndarray] | None = None
        self._step_before: tuple[np.ndarray, np.ndarray] | None = None

    def solve(self, rho_mm, *, tol: float = TOL, check_stroke: bool = True, sigma: bool | None = None) -> FKResult:
        """Solve at ``rho_mm`` (mm) starting from the previous solution."""
        machine = self.machine
        rho_mm = tuple(float(r) for r in rho_mm)
        refused = outside_stroke(machine.params, rho_mm, check_stroke)
        if refused is not None:
            return refused
        rho_m = np.asarray(rho_mm) * _MM
        nv = machine.model.nv
        passive = machine.passive_v
        lin = self.lin
        drho = rho_m - self.rho_m
        last, before = self._last_step, self._step_before
        if (
            last is not None
            and before is not None
            and np.array_equal(drho, last[0])
            and np.array_equal(drho, before[0])
        ):
            # equal steps along a line: quadratic extrapolation of q
            v = 2.0 * last[1] - before[1]
        else:
            v = np.zeros(nv)
            v[machine.rho_v] = drho
            v[passive] = lin.tangent @ drho
        q = machine.integrate(self.q, v)
        previous = math.inf
        result = None
        for steps in range(self.max_chord + 1):
            at = machine.evaluate(q)
            r = at.residual
            norm2 = float(r @ r)
            if norm2 <= TOL_STOP**2:
                result = classify_end(machine, rho_mm, at, steps, tol, sigma)
                break
            if steps == self.max_chord or norm2 > 0.01 * previous:
                break
            previous = norm2
            v = np.zeros(nv)
            v[passive] = -(lin.Jp_inv @ r)
            q = machine.integrate(q, v)
        if result is None:
            result = solve(machine, rho_mm, q, tol=tol, check_stroke=False, sigma=sigma)
            result = dataclasses.replace(result, iterations=result.iterations + steps)
        if result.ok:
            if result.iterations > self.refresh_after or result.jacobian is not None:
                self.lin = linearize(machine, result)
            self._step_before = self._last_step
            self._last_step = (drho, machine.difference(self.q, result.q))
            self.q, self.rho_m = result.q, rho_m
        else:
            self._last_step = self._step_before = None
        return result


#: Newton steps of one continuation step (plain Newton, no damping): from a
#: tangent prediction inside the working mode it converges in two to four.
STEP_NEWTON_ITER = 8
#: A continuation step is halved at most this many times (the shortest step
#: is 1/2**STEP_HALVINGS of the segment) before the target is given up.
STEP_HALVINGS = 4
_H_MIN = 0.5**STEP_HALVINGS
#: Most continuation steps (successful or not) along one segment.
MAX_CONTINUATION_STEPS = 64
#: Closure residual (m) above which a failed last step means the rods cannot
#: reach (``no_closure``); below it, a failure is ``not_converged``.
NO_CLOSURE_RESIDUAL = 1e-6


@dataclass(frozen=True)
class Reached:
    """The end of a solve at one slider triple (:func:`newton_at`, :func:`continue_to`).

    Attributes:
        status: one of :data:`STATUSES` (never ``out_of_stroke``).
        reason: for ``unassemblable``, one of :data:`UNASSEMBLABLE_REASONS`, else ``""``.
        q: the configuration (m, rad) at the end (closed when ``status`` is
            ``ok``; the last point reached otherwise); the Machine's data hold it.
        tangent: d q_passive / d rho (18, 3) at ``q`` when ``ok``, else None.
        residual_m: largest closure distance at ``q``, m.
        steps: Newton steps taken.
    """

    status: str
    reason: str
    q: np.ndarray
    tangent: np.ndarray | None
    residual_m: float
    steps: int


def newton_at(
    machine: Machine, rho_mm, q_start: np.ndarray, max_iter: int = STEP_NEWTON_ITER, judge: bool = True
) -> Reached:
    """Plain Newton on the closures with the sliders at ``rho_mm`` (mm), from ``q_start``.

    A step that does not reduce the residual ends the solve (no damping,
    no walk: a caller that has a better start halves its step instead).
    Classified as: ``ok`` (closed to :data:`TOL_STOP`, working mode, regular),
    ``unassemblable`` with ``rods_up`` / ``platform_turned`` (closed outside
    the working mode) or ``no_closure`` (stopped above
    :data:`NO_CLOSURE_RESIDUAL`), ``singular`` (closed, sigma_min below
    :data:`SIGMA_TOL`; checked where Newton was slow), else ``not_converged``.
    With ``judge`` False, a closed end is ``ok`` without the working-mode
    test and the tangent (the caller judges the batch at once).
    """
    passive = machine.passive_v
    q = machine.with_rho(q_start, np.asarray(rho_mm, dtype=float) * _MM)
    # judged, a closed end needs its Jacobian (the tangent): evaluate both at once
    end, at = solve_closures(machine, q, max_iter, damping=False, judge=judge)
    at.hold()  # the Machine's data hold the end point (see Reached.q)
    q, J, steps = at.q, at.jacobian, end.steps
    err = at.closure_error_m()
    if not end.converged:
        status, reason = ("unassemblable", "no_closure") if err > NO_CLOSURE_RESIDUAL else ("not_converged", "")
        return Reached(status, reason, q, None, err, steps)
    if not judge:
        return Reached("ok", "", q, None, err, steps)
    reason = mode_reason(at.rod_vectors(), at.platform_rotation())
    if reason:
        return Reached("unassemblable", reason, q, None, err, steps)
    if J is None:
        J = at.with_jacobian().jacobian
    Jp = J[:, passive]
    if steps > STEP_NEWTON_ITER // 2 and passive_sigma_min(machine, J) < SIGMA_TOL:
        return Reached("singular", "", q, None, err, steps)
    _, _, T, info = _dgesv(Jp, -J[:, machine.rho_v])
    if info != 0:
        return Reached("singular", "", q, None, err, steps)
    return Reached("ok", "", q, T, err, steps)


def tangent_step(machine: Machine, q: np.ndarray, tangent: np.ndarray, rho_mm) -> np.ndarray:
    """The first-order prediction at sliders ``rho_mm`` (mm) from a solved ``q`` and its tangent (18, 3)."""
    v = np.zeros(machine.model.nv)
    drho = np.asarray(rho_mm, dtype=float) * _MM - machine.rho(q)
    v[machine.rho_v] = drho
    v[machine.passive_v] = tangent @ drho
    return machine.integrate(q, v)


def continue_to(machine: Machine, q_from: np.ndarray, tangent: np.ndarray, rho_mm) -> Reached:
    """Follow the assembly branch of a solved ``q_from`` along the straight slider segment to ``rho_mm`` (mm).

    Each step predicts with the tangent (18, 3) of the last solved point and
    corrects by :func:`newton_at`. A step that fails is halved, at most
    :data:`STEP_HALVINGS` times in a row; a step that succeeds doubles the
    next one (never beyond the rest of the segment). No step is shorter than
    1 / 2**STEP_HALVINGS of the segment and at most :data:`MAX_CONTINUATION_STEPS`
    steps are taken, so a branch creeping toward a fold ends in bounded
    time. The answer is that of the last step: ``ok`` at the target;
    ``unassemblable`` with ``rods_up`` / ``platform_turned`` where the branch
    closes outside the working mode (the branch is not followed beyond); after the shortest
    step fails, its classification (``no_closure``: the rods cannot reach,
    ``singular``, or ``not_converged``).
    """
    target = np.asarray(rho_mm, dtype=float)
    start = machine.rho(q_from) / _MM
    q, T = q_from, tangent
    path = newton.StepController(h_min=_H_MIN, max_halvings=STEP_HALVINGS, max_tries=MAX_CONTINUATION_STEPS)
    steps = 0
    while True:
        f, last = path.propose()
        rho_h = target if last else start + f * (target - start)
        end = newton_at(machine, rho_h, tangent_step(machine, q, T, rho_h))
        steps += end.steps
        if end.status == "ok" or end.reason in ("rods_up", "platform_turned"):
            if end.status != "ok" or last:
                return dataclasses.replace(end, steps=steps)
            q, T = end.q, end.tangent
            if not path.advance():
                return dataclasses.replace(end, status="not_converged", reason="", steps=steps)
            continue
        if not path.retreat():
            return dataclasses.replace(end, steps=steps)

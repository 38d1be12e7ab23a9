"""The machine's own inverse kinematics: a point of the platform -> slider strokes.

On the ideal machine the paper's closed form (:func:`verne_mb.kinematics.analytic.ik`)
answers exactly. On a machine as built (a ``[deviations]`` table: every joint
centre, rod length and guideway its own) no closed form holds: the platform
also turns about y and z, and only the multibody model knows where it goes.
This module solves the inverse problem on that model:

* **seed**: the ideal closed form (vectorised), the platform placed at the
  point with ``Rx(alpha)``, the sliders at the closed-form strokes and every
  rod aimed at its platform joint (:meth:`verne_mb.model.machine.Machine.aim_rods`);
* **Newton** on the multibody model with the point fixed. Unknowns: all 21
  coordinates of a step ``v`` (the three strokes, the twelve universal-joint
  angles, the platform's six: its orientation is free). Equations: the 18
  closure residuals (m) and the 3 components of ``P + R (0, 0, d_pu) - U``
  (m), U the point asked for and ``d_pu`` its distance below P along the
  platform z axis (0 for P itself, ``l_p1 + l_u`` for the tool tip). The
  Jacobian of the point rows is ``[R, -R [t]x]`` on the platform's
  (linear, angular) velocity, ``t = (0, 0, d_pu)``; Levenberg-Marquardt
  damping takes over when a full step does not reduce the residual;
* where the closed form finds no pose (the deviated machine may reach a
  little beyond the ideal one), the point is **walked** from the home pose in
  sub-steps of at most 50 mm (:data:`WALK`), solving at each, so the answer
  lies on the home pose's assembly branch.

Statuses (:data:`STATUSES`):

* ``ok``: the closures hold to :data:`verne_mb.kinematics.closure.TOL`
  (1e-10 m), the point is reached to :data:`POINT_TOL_MM` (1e-9 mm), in the
  working mode (:func:`verne_mb.kinematics.closure.working_mode`), with every
  stroke within [rho_min, rho_max];
* ``out_of_stroke``: the same, but some stroke outside [rho_min, rho_max]
  (the strokes it would need are given);
* ``unreachable``: no working-mode assembly puts the point there: the solve
  stalls at a non-zero least-squares minimum, or closes only outside the
  working mode;
* ``not_converged``: none of the above within the iteration budget.

Cost: one solve from the closed-form seed takes 3 to 5 Newton steps (one
multibody residual and Jacobian each); a walk costs a few solves more.
Units: mm and degrees in and out; Pinocchio's m and rad inside.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from verne_mb.kinematics import analytic, closure, distance_equations, newton
from verne_mb.kinematics.closure import Pose
from verne_mb.model.machine import Configuration, Machine
from verne_mb.model.params import Params
from verne_mb.rotations import matrices_from_rpy_deg

STATUSES = ("ok", "out_of_stroke", "unreachable", "not_converged")
#: Largest distance between the point asked for and the point reached, mm,
#: for a solve to count as converged.
POINT_TOL_MM = 1e-9
#: Residual (stacked closures and point, m) at which Newton stops iterating.
STOP_M = 1e-13
#: The walk of the point from home: sub-steps of at most 50 mm, halved where
#: one fails down to 0.01 mm (where even that fails, the home branch ends), at
#: most 64 sub-steps, 12 Newton steps each (a sub-step starts next to its solution).
WALK = newton.Walk(step=50.0, max_steps=64, newton_steps=12, min_step=0.01)
_MM = 1e-3


@dataclass(frozen=True)
class IKResult:
    """Outcome of one inverse-kinematics solve on the multibody model.

    Attributes:
        status: one of :data:`STATUSES`.
        point_mm: the point asked for, mm, world frame.
        d_pu_mm: its distance below P along the platform z axis, mm.
        rho_mm: the strokes found, mm (None unless ``ok`` or ``out_of_stroke``).
        pose: the platform pose there (mm, degrees; None likewise).
        residual_m: largest closure distance at ``q``, m.
        point_error_mm: distance from the point reached to the point asked for, mm.
        iterations: Newton / LM steps taken (walk included).
        q: Pinocchio configuration at the end.
        seed: ``"closed_form"`` or ``"walk"``: where the solve started.
        message: a sentence for the user when the status is not ``ok``.
    """

    status: str
    point_mm: tuple[float, float, float]
    d_pu_mm: float = 0.0
    rho_mm: tuple[float, float, float] | None = None
    pose: Pose | None = None
    residual_m: float = math.nan
    point_error_mm: float = math.nan
    iterations: int = 0
    q: np.ndarray | None = None
    seed: str = "closed_form"
    message: str = ""

    @property
    def ok(self) -> bool:
        """The status is ``ok``."""
        return self.status == "ok"

    @property
    def solved(self) -> bool:
        """A working-mode assembly reaches the point (``ok`` or ``out_of_stroke``)."""
        return self.status in ("ok", "out_of_stroke")


def seeds(machine: Machine, points_mm, d_pu_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Starting configurations from the ideal closed form, vectorised.

    Args:
        machine: the multibody model.
        points_mm: points U (N, 3), mm, world frame.
        d_pu_mm: distance of U below P along the platform z axis, mm (0: U is P).

    Returns:
        (q, valid): configurations (N, nq) with the platform at the ideal
        machine's pose for U and the rods aimed at it; a mask of the points
        where the closed form has a working-mode pose (elsewhere q is
        meaningless).
    """
    p = machine.params
    U = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    if d_pu_mm == 0.0:
        P, valid = U.copy(), np.ones(len(U), dtype=bool)
    else:
        P, _, valid = analytic.platform_of_tool_tip(U, d_pu_mm, p)
    rho, alpha_deg, ok = analytic.ik(P[:, 0], P[:, 1], P[:, 2], p)
    valid &= ok
    a = np.radians(np.where(valid, alpha_deg, 0.0))
    R = np.zeros((len(U), 3, 3))
    R[:, 0, 0] = 1.0
    R[:, 1, 1], R[:, 1, 2], R[:, 2, 1], R[:, 2, 2] = np.cos(a), -np.sin(a), np.sin(a), np.cos(a)
    return _aimed(machine, rho, P, R, valid), valid


def _aimed(machine: Machine, rho_mm: np.ndarray, P_mm: np.ndarray, R: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Configurations (N, nq): sliders at ``rho_mm``, platform at ``P_mm`` and ``R``, rods aimed (0 where not valid)."""
    rho = np.where(valid[:, None], rho_mm, 0.0)
    P = np.where(valid[:, None], P_mm, 0.0)
    return machine.aim_rods(rho * _MM, P * _MM, R)


def solve(
    machine: Machine,
    point_mm,
    *,
    d_pu_mm: float = 0.0,
    q0: np.ndarray | None = None,
    max_iter: int = 50,
    walk: bool = True,
) -> IKResult:
    """Strokes that put a point of the platform at ``point_mm``, on the multibody model.

    Args:
        machine: the multibody model (with its home configuration attached,
            :func:`verne_mb.kinematics.closure.build`).
        point_mm: the point U (x, y, z), mm, world frame.
        d_pu_mm: distance of U below P along the platform z axis, mm: 0 for
            the platform centre P, ``l_p1 + l_u`` for the tool tip.
        q0: a starting configuration (default: the closed-form seed of
            :func:`seeds`).
        max_iter: Newton / LM steps allowed per solve.
        walk: where the seed fails (or its solve does not end in the working
            mode), walk the point from the home pose.

    Returns:
        an :class:`IKResult`; an unreachable point is a status, never an exception.
    """
    target = tuple(float(v) for v in point_mm)
    if not all(math.isfinite(v) for v in target):
        return IKResult("unreachable", target, d_pu_mm, message="the point is not finite")
    if q0 is None:
        q_seed, valid = seeds(machine, [target], d_pu_mm)
        q0 = q_seed[0] if valid[0] else None
    return _solve_from(machine, target, d_pu_mm, q0, max_iter, walk)


def _solve_from(machine: Machine, target, d_pu_mm: float, q0, max_iter: int, walk: bool) -> IKResult:
    """:func:`solve` from a start ``q0`` (None: the closed form has no pose, only a walk can start)."""
    result = None
    if q0 is not None:
        raw = _newton(machine, np.asarray(target) * _MM, d_pu_mm, q0, max_iter)
        result = _classify(machine, raw, target, d_pu_mm, "closed_form")
        if result.solved or not walk:
            return result
    if not walk:
        return IKResult(
            "unreachable", target, d_pu_mm, message="the ideal closed form has no working-mode pose there (no walk)"
        )
    walked = _walk_from_home(machine, target, d_pu_mm, max_iter)
    if result is not None:
        walked = dataclasses.replace(walked, iterations=walked.iterations + result.iterations)
        if not walked.solved and result.status == "not_converged":
            return result
    return walked


def strokes_of_points(
    machine: Machine, points_mm, *, d_pu_mm: float = 0.0, walk: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """The model's own inverse kinematics of many points: strokes and a mask.

    The seed is vectorised (:func:`seeds`), the Newton solves run one by one
    (:func:`solve`), so this costs a few multibody evaluations a point from a
    good seed (more where a walk from home is needed; ``walk=False`` skips it and treats
    the points the ideal closed form cannot reach as unreachable).

    Args:
        machine: the multibody model.
        points_mm: points U (N, 3), mm, world frame.
        d_pu_mm: distance of U below P along the platform z axis, mm (0 for P,
            ``l_p1 + l_u`` for the tool tip).
        walk: see :func:`solve`.

    Returns:
        (rho, ok): strokes (N, 3), mm, NaN where no working-mode assembly
        reaches the point, and (N,) bool, True where the status is ``ok``
        (reached, strokes within [rho_min, rho_max]). Rows that are reached
        out of stroke keep their strokes with ``ok`` False.
    """
    U = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    q_seed, valid = seeds(machine, U, d_pu_mm)
    rho = np.full((len(U), 3), np.nan)
    ok = np.zeros(len(U), dtype=bool)
    for n in range(len(U)):
        if not np.all(np.isfinite(U[n])):
            continue
        target = tuple(float(v) for v in U[n])
        res = _solve_from(machine, target, d_pu_mm, q_seed[n] if valid[n] else None, 50, walk)
        if res.solved:
            rho[n] = res.rho_mm
            ok[n] = res.ok
    return rho, ok


@dataclass(frozen=True)
class _Raw:
    """A Newton end point before classification: its configuration, closure and point errors (m)."""

    at: Configuration
    closure_m: float
    point_m: float
    iterations: int
    stalled: bool
    gradient_cos: float


def _point_rows(machine: Machine, q: np.ndarray, target_m: np.ndarray, d_pu_m: float):
    """Point residual ``P + R t - U`` (3,), m, and its Jacobian (3, nv) at ``q``."""
    P, R = machine.platform_placement(q)
    t = np.array([0.0, 0.0, d_pu_m])
    e = P + R @ t - target_m
    Je = np.zeros((3, machine.model.nv))
    i = machine.model.idx_vs[machine.platform_joint]
    Je[:, i : i + 3] = R  # free flyer: linear velocity in the platform frame
    # angular velocity w (platform frame): d(R t) = R (w x t) = -R [t]x w
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    Je[:, i + 3 : i + 6] = -R @ tx
    return e, Je


def _system(machine: Machine, q, target_m, d_pu_m):
    r, J = machine.residual_and_jacobian(q)
    e, Je = _point_rows(machine, q, target_m, d_pu_m)
    return np.concatenate([r, e]), np.vstack([J, Je])


def _newton(machine: Machine, target_m: np.ndarray, d_pu_mm: float, q0: np.ndarray, max_iter: int) -> _Raw:
    """Damped Newton (:func:`verne_mb.kinematics.newton.solve_point`) on closures + point: 21 equations, 21 unknowns."""
    d_pu_m = d_pu_mm * _MM

    def evaluate(q, jacobian):
        return _system(machine, q, target_m, d_pu_m)

    # far from a solution (|F|^2 > 1e-6 m^2): at most one radian / one metre a step
    end = newton.solve_point(
        evaluate, np.array(q0, dtype=float), retract=machine.integrate, stop=STOP_M, max_steps=max_iter, cap_above=1e-6
    )
    F, JF = end.f, end.J
    at = Configuration(machine, end.x, F[:-3], JF[:-3])
    g = float(np.linalg.norm(JF.T @ F) / max(np.linalg.norm(JF) * np.linalg.norm(F), 1e-300))
    return _Raw(at, at.closure_error_m(), float(np.linalg.norm(F[-3:])), end.steps, end.status == newton.STALLED, g)


def _classify(machine: Machine, raw: _Raw, target, d_pu_mm: float, seed: str) -> IKResult:
    """Status of a Newton end point."""
    p, q = machine.params, raw.at.q
    point_error_mm = raw.point_m / _MM
    status, message, rho_mm, pose = "ok", "", None, None
    if raw.closure_m <= closure.TOL and point_error_mm <= POINT_TOL_MM:
        if not bool(closure.working_mode(raw.at.rod_vectors(), raw.at.platform_rotation())):
            status, message = "unreachable", "the point is reached only outside the working mode"
        else:
            rho_mm = tuple(float(r) for r in machine.rho(q) / _MM)
            pose = closure.pose_of(machine, q)
            bad = [f"rho{i + 1} = {r:g}" for i, r in enumerate(rho_mm) if not p.rho_min <= r <= p.rho_max]
            if bad:
                status = "out_of_stroke"
                message = f"the point needs {', '.join(bad)} mm, outside the stroke [{p.rho_min:g}, {p.rho_max:g}] mm"
    elif max(raw.closure_m, raw.point_m) > 1e-6 and (raw.stalled or raw.gradient_cos < 1e-6):
        worst = max(raw.closure_m, raw.point_m)
        status, message = "unreachable", f"no assembly reaches the point: least-squares residual {worst / _MM:.3g} mm"
    else:
        status = "not_converged"
        message = (
            f"closure residual {raw.closure_m:.3g} m, point {point_error_mm:.3g} mm off after {raw.iterations} steps"
        )
    return IKResult(
        status, target, d_pu_mm, rho_mm, pose, raw.closure_m, point_error_mm, raw.iterations, q, seed, message
    )


def _walk_from_home(machine: Machine, target, d_pu_mm: float, max_iter: int) -> IKResult:
    """Move the point from the home pose to ``target`` in sub-steps, solving at each.

    The sub-steps of :data:`WALK`: a failed one is halved; where one of
    ``WALK.min_step`` still fails, the home pose's branch ends before the
    target (``unreachable``). ``not_converged`` only when the budget of
    ``WALK.max_steps`` sub-steps runs out while the walk still advances.
    """
    home = machine.home_q if machine.home_q is not None else machine.neutral()
    P, R = machine.platform_placement(home)
    start = (P + R @ np.array([0.0, 0.0, d_pu_mm * _MM])) / _MM
    goal = np.asarray(target, dtype=float)
    path = WALK.controller(float(np.linalg.norm(goal - start)))
    q, spent, last, lost = home, 0, None, False
    while path.t < 1.0 and path.tries < path.max_tries:
        f_next, _ = path.propose()
        point = start + (goal - start) * f_next
        raw = _newton(machine, point * _MM, d_pu_mm, q, min(max_iter, WALK.newton_steps))
        spent += raw.iterations
        last = _classify(machine, raw, tuple(float(v) for v in point), d_pu_mm, "walk")
        if last.solved:
            q = raw.at.q
            path.advance()
        elif path.h <= path.h_min:  # even the shortest sub-step fails: the home branch ends here
            lost = True
            break
        else:
            path.retreat()
    f, steps = path.t, path.tries
    if f >= 1.0 and last is not None:
        return dataclasses.replace(last, iterations=spent)
    reached = start + (goal - start) * f
    why = (
        "no working-mode assembly reaches the point: walking it from the home pose, the assembly was lost"
        if lost
        else f"the walk from the home pose stopped after {steps} sub-steps"
    )
    return IKResult(
        "unreachable" if lost else "not_converged",
        tuple(float(v) for v in goal),
        d_pu_mm,
        iterations=spent,
        seed="walk",
        message=f"{why} near ({', '.join(f'{v:.1f}' for v in reached)}) mm",
    )


def strokes_and_starts(machine: Machine, points_mm, d_pu_mm: float = 0.0):
    """The strokes of many points (:func:`strokes_of_many_points`) and configurations at the poses they were found at.

    The inverse kinematics that gives the strokes also gives the platform's
    pose: on the ideal machine P and ``Rx(alpha)`` (Eq. 5, 17), on a machine
    as built the rotation its distance equations solved for, P then
    ``d_pu_mm`` above the point along the platform z axis. A start is that
    pose with the sliders at the strokes and every rod aimed at its
    platform joint (:meth:`verne_mb.model.machine.Machine.aim_rods`): a
    seed of the multibody solve, which decides (as the forward closed form's
    pose would be; this one costs no forward solve).

    Args:
        machine: the multibody model.
        points_mm: (N, 3) points, mm, world frame: P, or the point ``d_pu_mm`` below it.
        d_pu_mm: 0 for P, ``l_p1 + l_u`` for the tool tip, mm.

    Returns:
        (rho, q0, ok): strokes (N, 3) mm (NaN where not reached), starts
        (N, nq) (meaningless where not ok) and the mask of the points reached
        in the working mode (strokes not checked).
    """
    p = machine.params
    pts = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    if p.deviated:
        rho, angles_deg, ok = distance_equations.solve_strokes(pts, p, d_pu_mm)
        R = matrices_from_rpy_deg(np.where(ok[:, None], angles_deg, 0.0))
        P = pts - d_pu_mm * R[:, :, 2]
    else:
        rho, alpha_deg, P, ok = analytic.ik_of_tool_tip(pts, d_pu_mm, p)
        R = matrices_from_rpy_deg(np.c_[np.where(ok, alpha_deg, 0.0), np.zeros((len(pts), 2))])
    return rho, _aimed(machine, rho, P, R, ok), ok


def strokes_of_many_points(p: Params, points_mm, d_pu_mm: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Strokes of many points at once, on the machine the model file describes.

    For task-space grids (occupancy voxels, the comparison's points), where a
    Newton solve per point on the multibody model would cost too much. On
    the ideal machine: the paper's closed form, exact there (Eq. 17 solved
    for P first when ``d_pu_mm`` > 0). On a machine as built: the six
    distance equations of its per-element geometry, vectorised
    (:func:`verne_mb.kinematics.distance_equations.solve_strokes`), which
    agree with the multibody inverse kinematics to about 1e-9 mm. Either
    way the strokes are then judged on the multibody model by the caller.

    Args:
        p: the model.
        points_mm: (N, 3) points, mm, world frame: P, or the point ``d_pu_mm``
            below it along the platform z axis.
        d_pu_mm: 0 for P, ``l_p1 + l_u`` for the tool tip, mm.

    Returns:
        (rho, ok): strokes (N, 3) in mm (NaN where not reached) and the mask
        of points reached in the working mode (strokes not checked).
    """
    pts = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    if p.deviated:
        rho, _, ok = distance_equations.solve_strokes(pts, p, d_pu_mm)
        return rho, ok
    rho, _, _, ok = analytic.ik_of_tool_tip(pts, d_pu_mm, p)
    return rho, ok

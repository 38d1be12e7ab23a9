"""The forward solve on the multibody model: sliders rho1..rho3 -> platform pose.

With the sliders fixed, the 18 passive coordinates (12 universal-joint
angles, the platform's 6) are solved so that the six ball closures hold:
Newton's method on Pinocchio's closure residual, steps taken with
``pin.integrate``, falling back to Levenberg-Marquardt damping when a step
does not reduce the residual.

Inputs and outputs at this level are in mm and degrees (the user's units);
``q`` is Pinocchio's configuration (m, rad). The pose is that of the
platform frame in the paper's fixed frame (z down): P = (x, y, z) and the
rotation ``R = Rz(rot_z) Ry(rot_y) Rx(alpha)``.

Statuses:

* ``ok``: residual <= ``tol`` (1e-10 m) in the working mode (:func:`working_mode`:
  every rod points down from its slider, ``z_B - z_A > 0``, and the platform
  is turned by less than :data:`MAX_PLATFORM_ROTATION_DEG` from its home
  orientation), Jacobian regular;
* ``out_of_stroke``: some rho_i outside [rho_min, rho_max] (not solved), or
  further than :data:`STROKE_MARGIN` of the stroke outside it even when the
  caller asks to solve outside the stroke;
* ``unassemblable``: no closure in the working mode: either the solver
  stalls at a non-zero least-squares minimum, or it assembles only outside
  the working mode (``working_mode`` is then False and ``message`` says why:
  the rods pointing up, or the platform's rotation);
* ``singular``: the passive closure Jacobian is (nearly) singular there;
* ``not_converged``: none of the above within ``max_iter`` steps.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg.lapack import dgesv as _dgesv

from verne_mb.kinematics import newton
from verne_mb.kinematics.working_mode import outside_mode_message as _outside_mode
from verne_mb.kinematics.working_mode import working_mode
from verne_mb.model.machine import Configuration, Machine
from verne_mb.model.params import Params
from verne_mb.rotations import rpy_from_matrix

#: Closure residual accepted as assembled (m).
TOL = 1e-10
#: Residual at which Newton stops iterating (m): well below TOL so that the
#: pose error (about cond(J) times the residual) stays below 1e-9 m.
TOL_STOP = 1e-12
#: Smallest singular value of the passive closure Jacobian (m per unit step)
#: below which a configuration is reported ``singular``.
SIGMA_TOL = 1e-6
#: How far outside the stroke, as a fraction of rho_max - rho_min, a solve
#: with ``check_stroke=False`` still runs (to show the pose a verdict judges);
#: beyond it the answer is ``out_of_stroke`` without solving.
STROKE_MARGIN = 0.1
#: The walk of a cold solve from home: equal sub-steps of at most 200 mm of
#: slider travel, at most 20 of them (the stroke margin keeps far fewer needed).
WALK = newton.Walk(step=200.0, max_steps=20)
_MM = 1e-3


@dataclass(frozen=True)
class Pose:
    """Platform pose: P in mm (world frame, z down), rotations in degrees."""

    x_mm: float
    y_mm: float
    z_mm: float
    alpha_deg: float
    rot_y_deg: float
    rot_z_deg: float

    def as_dict(self) -> dict[str, float]:
        """The pose as the JSON object of ``docs/cli.md``."""
        return {k: float(getattr(self, k)) for k in ("x_mm", "y_mm", "z_mm", "alpha_deg", "rot_y_deg", "rot_z_deg")}


@dataclass(frozen=True)
class FKResult:
    """Outcome of one constrained forward-kinematics solve.

    Attributes:
        status: one of :data:`STATUSES`.
        rho_mm: the slider positions asked for, mm.
        pose: platform pose (None when not solved).
        residual_m: largest closure distance at the returned ``q``, m.
        iterations: Newton / LM steps taken.
        configuration: the end point, its closure residual and (when
            evaluated) Jacobian (:class:`verne_mb.model.machine.Configuration`;
            None when not solved). :attr:`q` and :attr:`jacobian` are its.
        working_mode: every rod points down from its slider at ``q``.
        sigma_min: smallest singular value of the passive closure Jacobian
            at ``q`` (NaN when not computed).
        message: a sentence for the user when the status is not ``ok``.
    """

    status: str
    rho_mm: tuple[float, float, float]
    pose: Pose | None = None
    residual_m: float = math.nan
    iterations: int = 0
    configuration: Configuration | None = None
    working_mode: bool = False
    sigma_min: float = math.nan
    message: str = ""

    @property
    def ok(self) -> bool:
        """The status is ``ok``."""
        return self.status == "ok"

    @property
    def q(self) -> np.ndarray | None:
        """Pinocchio configuration at the end (m, rad; None when not solved)."""
        return None if self.configuration is None else self.configuration.q

    @property
    def jacobian(self) -> np.ndarray | None:
        """Closure Jacobian d r / d v at ``q`` (18, nv), for predictors (None when not evaluated)."""
        return None if self.configuration is None else self.configuration.jacobian

    def as_dict(self) -> dict:
        """JSON object of ``verne-mb fk`` (mm, degrees)."""
        closed = self.pose is not None and self.residual_m <= TOL
        out = {
            "status": self.status,
            "pose": self.pose.as_dict() if closed and self.working_mode else None,
            "residual_m": None if math.isnan(self.residual_m) else float(self.residual_m),
            "iterations": int(self.iterations),
            "rho_mm": [float(r) for r in self.rho_mm],
            "working_mode": bool(self.working_mode),
        }
        if closed and not self.working_mode:
            out["other_mode_pose"] = self.pose.as_dict()
        if not math.isnan(self.sigma_min):
            out["sigma_min"] = float(self.sigma_min)
        if self.message:
            out["message"] = self.message
        return out


def pose_of(machine: Machine, q: np.ndarray) -> Pose:
    """Platform pose (mm, degrees) of configuration ``q``."""
    P, R = machine.platform_placement(q)
    alpha, rot_y, rot_z = rpy_from_matrix(R)
    return Pose(P[0] / _MM, P[1] / _MM, P[2] / _MM, math.degrees(alpha), math.degrees(rot_y), math.degrees(rot_z))


def passive_sigma_min(machine: Machine, J: np.ndarray) -> float:
    """Smallest singular value of the passive part of a closure Jacobian."""
    return float(np.linalg.svd(J[:, machine.passive_v], compute_uv=False)[-1])


def solve(
    machine: Machine,
    rho_mm,
    q0: np.ndarray | None = None,
    *,
    tol: float = TOL,
    max_iter: int = 50,
    check_stroke: bool = True,
    sigma: bool | None = None,
    retry_home: bool = True,
) -> FKResult:
    """Solve the closures with the sliders at ``rho_mm`` (mm).

    Args:
        machine: the multibody model (with its home configuration attached).
        rho_mm: rho1, rho2, rho3 in mm.
        q0: warm start (any configuration; its sliders are replaced by
            ``rho_mm``). Without one (a cold solve) the sliders are walked
            from the home pose in sub-steps of at most 200 mm (:data:`WALK`),
            solving at each, so the answer lies on the home pose's branch.
        tol: closure residual accepted, m.
        max_iter: Newton / LM steps allowed.
        check_stroke: report ``out_of_stroke`` without solving when some
            rho_i is outside the stroke (False: solve anyway within
            :data:`STROKE_MARGIN` of the stroke, so that the verdict can show
            the pose and report the ``stroke`` constraint itself).
        sigma: compute the smallest singular value of the passive Jacobian
            at the end (an 18x18 SVD). ``None``: only when convergence was
            slow, which is what a singular Jacobian causes; a status
            ``singular`` is always backed by that value.
        retry_home: when a warm solve does not end ``ok`` (another assembly
            mode, a stall), walk from the home pose as a cold solve does and
            keep that answer if it is ``ok``.

    Returns:
        an :class:`FKResult`; a pose that does not assemble is a status,
        never an exception.
    """
    rho_mm = tuple(float(r) for r in rho_mm)
    refused = outside_stroke(machine.params, rho_mm, check_stroke)
    if refused is not None:
        return refused
    home = machine.home_q if machine.home_q is not None else machine.neutral()
    if q0 is None:
        # Cold: walk the sliders from the home pose in sub-steps, so that the
        # iterate follows the assembly branch of the home pose (a long Newton
        # path can jump to another branch: all rods down, platform flipped).
        return _walk_from_home(machine, rho_mm, home, tol, max_iter, sigma)
    result = _newton(machine, rho_mm, q0, tol, max_iter, sigma)
    if retry_home and result.status in ("unassemblable", "not_converged"):
        again = _walk_from_home(machine, rho_mm, home, tol, max_iter, sigma)
        again = dataclasses.replace(again, iterations=again.iterations + result.iterations)
        if again.status == "ok" or result.status == "not_converged":
            result = again
    return result


def outside_stroke(p: Params, rho_mm: tuple[float, float, float], check_stroke: bool) -> FKResult | None:
    """The ``out_of_stroke`` answer for sliders not to be solved, else None."""
    margin = 0.0 if check_stroke else STROKE_MARGIN * (p.rho_max - p.rho_min)
    lo, hi = p.rho_min - margin, p.rho_max + margin
    if all(lo <= r <= hi for r in rho_mm):  # False for NaN too
        return None
    bad = [f"rho{i + 1} = {r:g}" for i, r in enumerate(rho_mm) if not p.rho_min <= r <= p.rho_max]
    beyond = f" (solved only within {margin:g} mm of it)" if margin else ""
    return FKResult(
        "out_of_stroke",
        rho_mm,
        message=(f"{', '.join(bad)} mm outside the stroke [{p.rho_min:g}, {p.rho_max:g}] mm{beyond}"),
    )


def _walk_from_home(machine: Machine, rho_mm, home, tol, max_iter, sigma):
    """Solve at ``rho_mm`` (mm) by the sub-steps of :data:`WALK` from the home pose.

    A fixed schedule of equal sub-steps, not the adaptive
    :class:`verne_mb.kinematics.newton.StepController`: a cold solve has no
    tangent to predict with, each sub-step is a damped solve from the last,
    and where one fails the target itself is solved from the last point
    reached (the message says where the assembly was lost).
    """
    rho_home = machine.rho(home) / _MM
    target = np.asarray(rho_mm, dtype=float)
    substeps = WALK.substeps(np.abs(target - rho_home).max())
    q, steps = home, 0
    for k in range(1, substeps + 1):
        rho_k = target if k == substeps else rho_home + (target - rho_home) * (k / substeps)
        res = _newton(machine, tuple(rho_k), q, tol, max_iter, sigma if k == substeps else False)
        steps += res.iterations
        if not res.ok:
            break
        q = res.q
    if k < substeps:
        # the home branch ends before the target: report the target itself,
        # solved from the last point of the walk
        stop = rho_k
        res = _newton(machine, tuple(target), q, tol, max_iter, sigma)
        steps += res.iterations
        if not res.ok:
            near = ", ".join(f"{r:.1f}" for r in stop)
            lost = f"walking the sliders from home, the assembly was lost near rho = {near} mm"
            res = dataclasses.replace(res, message=f"{res.message} ({lost})")
    return dataclasses.replace(res, iterations=steps)


def solve_closures(machine: Machine, q: np.ndarray, max_steps: int, *, damping: bool, judge: bool = False):
    """Newton on the closures from ``q`` with its sliders fixed (:func:`verne_mb.kinematics.newton.solve_point`).

    The unknowns are the 18 passive coordinates, moved by ``pin.integrate``;
    the stop rule is :data:`TOL_STOP`. With ``damping``, Levenberg-Marquardt
    and, far from a solution (``|r|^2 > 1e-6`` m^2), steps kept within one
    radian / one metre (beyond, the linearisation says nothing and the
    iterate may jump to another assembly mode); without, plain Newton with
    that cap on every step, stopping at the first step that does not reduce
    the residual. ``judge``: the Jacobian is evaluated at the start (a
    closed start then has it).

    Returns:
        (end, configuration): the :class:`verne_mb.kinematics.newton.PointResult`
        and the :class:`verne_mb.model.machine.Configuration` of its end point
        (its residual (18,), m, and the whole closure Jacobian (18, nv), or None).
    """
    passive, nv = machine.passive_v, machine.model.nv

    def evaluate(q, jacobian):
        return machine.residual_and_jacobian(q) if jacobian else (machine.residual(q), None)

    def retract(q, dvp):
        v = np.zeros(nv)
        v[passive] = dvp
        return machine.integrate(q, v)

    cap_above = 1e-6 if damping else 0.0
    end = newton.solve_point(
        evaluate, q, retract=retract, stop=TOL_STOP, max_steps=max_steps, damping=damping, columns=passive,
        cap_above=cap_above, jacobian_first=judge,
    )  # fmt: skip
    return end, Configuration(machine, end.x, end.f, end.J)


def _newton(machine: Machine, rho_mm, q0, tol, max_iter, sigma) -> FKResult:
    """Damped Newton on the closures from ``q0`` with the sliders at ``rho_mm`` (mm), then classified."""
    q = machine.with_rho(q0, np.asarray(rho_mm) * _MM)
    end, at = solve_closures(machine, q, max_iter, damping=True)
    return classify_end(machine, rho_mm, at, end.steps, tol, sigma, end.status == newton.STALLED)


def classify_end(machine: Machine, rho_mm, at: Configuration, steps: int, tol, sigma, stalled=False) -> FKResult:
    """Classify the end point ``at`` of a solve after ``steps`` steps (``stalled``: the damping ran out)."""
    q, err = at.q, at.closure_error_m()
    rod_vec, R = at.rod_vectors(), at.platform_rotation()
    in_mode = bool(working_mode(rod_vec, R))
    converged = err <= tol
    want_sigma = sigma if sigma is not None else (not converged or steps > 8)
    if want_sigma:
        at = at.with_jacobian()
    J = at.jacobian
    smin = passive_sigma_min(machine, J) if want_sigma else math.nan
    status, message = "ok", ""
    if converged:
        if smin < SIGMA_TOL:
            status, message = "singular", f"passive closure Jacobian singular (sigma_min = {smin:.3g})"
        elif not in_mode:
            status, message = "unassemblable", "assembles only outside the working mode: " + _outside_mode(rod_vec, R)
    else:
        r, Jp = at.residual, J[:, machine.passive_v]
        gradient_cos = float(np.linalg.norm(Jp.T @ r) / max(np.linalg.norm(Jp) * np.linalg.norm(r), 1e-300))
        if err > 1e-6 and (stalled or gradient_cos < 1e-6):
            status, message = "unassemblable", f"the closures cannot be met: least-squares residual {err * 1e3:.3g} mm"
        elif smin < SIGMA_TOL:
            status, message = "singular", f"passive closure Jacobian singular (sigma_min = {smin:.3g})"
        else:
            status, message = "not_converged", f"residual {err:.3g} m after {steps} steps"
    return FKResult(status, tuple(rho_mm), pose_of(machine, q), err, steps, at, in_mode, smin, message)


def platform_tangent(machine: Machine, q: np.ndarray) -> np.ndarray:
    """d(v, omega)/d rho (6, 3) of the platform at a solved ``q``.

    Its linear and angular velocity, in the platform frame, per unit slider
    velocity (m/m and rad/m), by the implicit-function theorem on the
    closures, ``d q_passive / d rho = -J_p^-1 J_a``.
    """
    _, J = machine.residual_and_jacobian(q)
    _, _, T, info = _dgesv(J[:, machine.passive_v], -J[:, machine.rho_v])
    if info != 0:
        return np.full((6, 3), np.nan)
    return T[machine.platform_rows]

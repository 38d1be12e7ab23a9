"""Constrained forward kinematics: sliders rho1..rho3 -> platform pose.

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

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg.lapack import dgesv as _dgesv

from verne_mb.exceptions import ModelFileError
from verne_mb.kinematics import newton
from verne_mb.kinematics.status import STATUSES, UNASSEMBLABLE_REASONS, Reason, Status  # noqa: F401 (re-exported)
from verne_mb.kinematics.working_mode import (  # noqa: F401 (re-exported)
    MAX_PLATFORM_ROTATION_DEG,
    mode_reason,
    platform_rotation_deg,
    working_mode,
)
from verne_mb.kinematics.working_mode import outside_mode_message as _outside_mode
from verne_mb.model.machine import Machine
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
#: Largest slider move (mm) of one sub-step of a cold solve from home.
WALK_STEP_MM = 200.0
#: Most sub-steps of one walk from home (the margin keeps far fewer needed).
MAX_WALK_STEPS = 20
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


@dataclass
class FKResult:
    """Outcome of one constrained forward-kinematics solve.

    Attributes:
        status: one of :data:`STATUSES`.
        rho_mm: the slider positions asked for, mm.
        pose: platform pose (None when not solved).
        residual_m: largest closure distance at the returned ``q``, m.
        iterations: Newton / LM steps taken.
        q: Pinocchio configuration at the end (None when not solved).
        working_mode: every rod points down from its slider at ``q``.
        sigma_min: smallest singular value of the passive closure Jacobian
            at ``q`` (NaN when not computed).
        message: a sentence for the user when the status is not ``ok``.
        jacobian: closure Jacobian d r / d v at ``q`` (18, nv), for predictors.
    """

    status: str
    rho_mm: tuple[float, float, float]
    pose: Pose | None = None
    residual_m: float = math.nan
    iterations: int = 0
    q: np.ndarray | None = None
    working_mode: bool = False
    sigma_min: float = math.nan
    message: str = ""
    jacobian: np.ndarray | None = field(default=None, repr=False)

    @property
    def ok(self) -> bool:
        """The status is ``ok``."""
        return self.status == "ok"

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
            from the home pose in sub-steps of at most ``WALK_STEP_MM``,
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
    refused = _outside_stroke(machine.params, rho_mm, check_stroke)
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
        again.iterations += result.iterations
        if again.status == "ok" or result.status == "not_converged":
            result = again
    return result


def _outside_stroke(p: Params, rho_mm: tuple[float, float, float], check_stroke: bool) -> FKResult | None:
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
    """Solve at ``rho_mm`` (mm) by sub-steps of at most :data:`WALK_STEP_MM` from the home pose.

    A fixed schedule of equal sub-steps, not the adaptive
    :class:`verne_mb.kinematics.newton.StepController`: a cold solve has no
    tangent to predict with, each sub-step is a damped solve from the last,
    and where one fails the target itself is solved from the last point
    reached (the message says where the assembly was lost).
    """
    rho_home = machine.rho(home) / _MM
    target = np.asarray(rho_mm, dtype=float)
    substeps = min(MAX_WALK_STEPS, max(1, math.ceil(np.abs(target - rho_home).max() / WALK_STEP_MM)))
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
            res.message += (
                f" (walking the sliders from home, the assembly was lost near rho = "
                f"{', '.join(f'{r:.1f}' for r in stop)} mm)"
            )
    res.iterations = steps
    return res


def _closure_evaluator(machine: Machine):
    """The callbacks of :func:`verne_mb.kinematics.newton.solve_point` on the closures, sliders fixed.

    ``evaluate(q, jacobian)`` gives the residual (18,), m, and the whole
    closure Jacobian (18, nv); ``retract(q, dv)`` moves the 18 passive
    coordinates by ``dv`` (``pin.integrate``).
    """
    passive, nv = machine.passive_v, machine.model.nv

    def evaluate(q, jacobian):
        return machine.residual_and_jacobian(q) if jacobian else (machine.residual(q), None)

    def retract(q, dvp):
        v = np.zeros(nv)
        v[passive] = dvp
        return machine.integrate(q, v)

    return evaluate, retract


def _newton(machine: Machine, rho_mm, q0, tol, max_iter, sigma) -> FKResult:
    """Damped Newton on the closures from ``q0`` with the sliders at ``rho_mm`` (mm), then classified."""
    evaluate, retract = _closure_evaluator(machine)
    q = machine.with_rho(q0, np.asarray(rho_mm) * _MM)
    # far from a solution (|r|^2 > 1e-6 m^2), a step is kept within one radian / one metre: beyond that the
    # linearisation says nothing and the iterate may jump to another assembly mode
    end = newton.solve_point(
        evaluate,
        q,
        retract=retract,
        stop=TOL_STOP,
        max_steps=max_iter,
        columns=machine.passive_v,
        cap_above=1e-6,
        jacobian_first=False,
    )
    r, J = end.f, end.J
    if end.refused_last:  # the Machine's data hold the refused point; make them q's again
        r, J = machine.residual_and_jacobian(end.x)
    return _finish(machine, rho_mm, end.x, r, J, end.steps, tol, sigma, end.status == newton.STALLED)


def _finish(machine: Machine, rho_mm, q, r, J, steps, tol, sigma, stalled=False) -> FKResult:
    """Classify the end point of a solve (the Machine's data must be at ``q``)."""
    err = float(machine.closure_errors(r).max())
    rod_vec = machine.rod_vectors()
    _, R = machine.platform_placement(q)
    in_mode = bool(working_mode(rod_vec, R))
    converged = err <= tol
    want_sigma = sigma if sigma is not None else (not converged or steps > 8)
    if want_sigma and J is None:
        r, J = machine.residual_and_jacobian(q)
    smin = passive_sigma_min(machine, J) if want_sigma else math.nan
    result = FKResult("ok", tuple(rho_mm), pose_of(machine, q), err, steps, q, in_mode, smin, "", J)
    if converged:
        if smin < SIGMA_TOL:
            result.status = "singular"
            result.message = f"passive closure Jacobian singular (sigma_min = {smin:.3g})"
        elif not in_mode:
            result.status = "unassemblable"
            result.message = "assembles only outside the working mode: " + _outside_mode(rod_vec, R)
        return result
    Jp = J[:, machine.passive_v]
    gradient_cos = float(np.linalg.norm(Jp.T @ r) / max(np.linalg.norm(Jp) * np.linalg.norm(r), 1e-300))
    if err > 1e-6 and (stalled or gradient_cos < 1e-6):
        result.status = "unassemblable"
        result.message = f"the closures cannot be met: least-squares residual {err * 1e3:.3g} mm"
    elif smin < SIGMA_TOL:
        result.status = "singular"
        result.message = f"passive closure Jacobian singular (sigma_min = {smin:.3g})"
    else:
        result.status = "not_converged"
        result.message = f"residual {err:.3g} m after {steps} steps"
    return result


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


def _jacobian(machine: Machine, result: FKResult) -> np.ndarray:
    """The closure Jacobian at ``result.q``, computed and kept if missing."""
    if result.jacobian is None:
        _, result.jacobian = machine.residual_and_jacobian(result.q)
    return result.jacobian


def linearize(machine: Machine, result: FKResult) -> Linearization:
    """Factor the closure Jacobian of a solved ``result``."""
    J = _jacobian(machine, result)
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
        refused = _outside_stroke(machine.params, rho_mm, check_stroke)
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
            r = machine.residual(q)
            norm2 = float(r @ r)
            if norm2 <= TOL_STOP**2:
                result = _finish(machine, rho_mm, q, r, None, steps, tol, sigma)
                break
            if steps == self.max_chord or norm2 > 0.01 * previous:
                break
            previous = norm2
            v = np.zeros(nv)
            v[passive] = -(lin.Jp_inv @ r)
            q = machine.integrate(q, v)
        if result is None:
            result = solve(machine, rho_mm, q, tol=tol, check_stroke=False, sigma=sigma)
            result.iterations += steps
        if result.ok:
            if result.iterations > self.refresh_after or result.jacobian is not None:
                self.lin = linearize(machine, result)
            self._step_before = self._last_step
            self._last_step = (drho, machine.difference(self.q, result.q))
            self.q, self.rho_m = result.q, rho_m
        else:
            self._last_step = self._step_before = None
        return result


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


def home_seed(machine: Machine) -> np.ndarray:
    """A starting configuration built from the model alone (no closed form).

    Sliders at the home rho, the platform unrotated at the mean of
    (rod tip - b_ij) with every universal joint at zero (rods along their
    base housings), then the rods aimed at their platform joints.
    """
    rho_m = np.asarray(machine.params.home_rho) * _MM
    q = machine.with_rho(machine.neutral(), rho_m)
    tips = machine.frame_positions(q, machine.tip_frames)
    P = (tips - machine.b_local).mean(axis=0)
    return machine.aim_rods(rho_m, P, np.eye(3))


def matrices_from_rpy_deg(angles_deg) -> np.ndarray:
    """R = Rz(rot_z) Ry(rot_y) Rx(alpha) (..., 3, 3) of angles (..., 3): alpha, rot_y, rot_z in degrees."""
    a, b, c = (np.radians(np.asarray(angles_deg, dtype=float)[..., k]) for k in range(3))
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    R = np.empty(a.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 0, 2] = cc * cb, cc * sb * sa - sc * ca, cc * sb * ca + sc * sa
    R[..., 1, 0], R[..., 1, 1], R[..., 1, 2] = sc * cb, sc * sb * sa + cc * ca, sc * sb * ca - cc * sa
    R[..., 2, 0], R[..., 2, 1], R[..., 2, 2] = -sb, cb * sa, cb * ca
    return R


def closed_form_seed(machine: Machine, rho_mm) -> tuple[np.ndarray, np.ndarray]:
    """Starting configurations from the paper's reduced forward kinematics, and where it found a pose.

    By :func:`verne_mb.kinematics.analytic.fk`, vectorised: the platform at the
    closed-form pose, the rods aimed at it. ``rho_mm`` (..., 3) in mm gives
    q (..., nq) and a mask (...) of the triples where the closed form found a
    working-mode pose; elsewhere q is the home configuration with the sliders
    at ``rho_mm``. The closed form is that of the ideal machine: a seed only,
    never a decision (:func:`solve`, :func:`newton_at` close the loops on the
    multibody model and judge the result). On a machine as built the seed is
    the six distance equations of its per-element geometry solved from the
    closed form (:func:`verne_mb.kinematics.distance_equations.solve_pose`,
    vectorised), so that the multibody model mostly only checks its residual.
    """
    # imported here: both modules import this one
    from verne_mb.kinematics import analytic, distance_equations

    rho_mm = np.asarray(rho_mm, dtype=float)
    shape = rho_mm.shape[:-1]
    if machine.params.deviated:
        pose, ok = distance_equations.solve_pose(rho_mm.reshape(-1, 3), machine.params)
        pose, ok = pose.reshape(shape + (6,)), ok.reshape(shape)
        X, R = pose[..., :3], matrices_from_rpy_deg(pose[..., 3:])
    else:
        X4, ok = analytic.fk(rho_mm, machine.params)
        X, R = X4[..., :3], matrices_from_rpy_deg(np.stack([X4[..., 3], 0 * X4[..., 3], 0 * X4[..., 3]], -1))
    q = machine.aim_rods(rho_mm * _MM, X * _MM, R)
    home = machine.home_q if machine.home_q is not None else machine.neutral()
    q = np.where(ok[..., None], q, home)
    q[..., machine.rho_q] = rho_mm * _MM  # where the closed form failed: home, at these sliders
    return q, ok


def analytic_seed(machine: Machine, rho_mm) -> np.ndarray:
    """Starting configurations (..., nq) from the closed form at ``rho_mm`` (..., 3), mm (:func:`closed_form_seed`)."""
    return closed_form_seed(machine, rho_mm)[0]


#: The model-file keys that place the joints and size the rods.
_GEOMETRY_KEYS = ("d1", "D1", "r1", "R1", "L1", "d2", "D2", "r4", "R2", "L2", "L3", "e")


def build(params: Params) -> Machine:
    """The machine of a model file, assembled at its home pose.

    Raises:
        ModelFileError: key ``home.rho`` when the home pose does not assemble
            in the working mode.
    """
    machine = Machine.from_params(params)
    res = solve(machine, params.home_rho, home_seed(machine), max_iter=100, sigma=True, retry_home=False)
    if not res.ok:
        raise ModelFileError(
            "home.rho",
            f"the model does not assemble at the home pose "
            f"{list(params.home_rho)} mm: {res.status} ({res.message}); "
            f"move the home pose or check the geometry keys "
            f"{', '.join(_GEOMETRY_KEYS)}",
            params.source,
        )
    machine.home_q = res.q
    return machine


# -- continuation across the stroke box ---------------------------------------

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
#: Node spacing of the assembly map (mm): the stroke box is cut into cubes of
#: about this size, whose centres are decided first (:class:`AssemblyMap`).
MAP_STEP_MM = 40.0
#: A sample is attempted only when an assembled map node lies within this
#: many map steps of it; beyond, it is ``unassemblable`` (``not_reached``)
#: at no cost.
REACH_STEPS = 1.5
#: The closed-form-seeded solution of a sample is taken as the continuation's
#: when it lies within this distance of the tangent prediction from the
#: nearest assembled node: (m, rad) per m of slider travel, plus
#: :data:`BRANCH_TOL_ABS`. Other assembly branches at the same strokes lie
#: hundreds of mm or tens of degrees away; elsewhere the continuation is run.
BRANCH_TOL_PER_M = 0.5
BRANCH_TOL_ABS = 1e-4


@dataclass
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
    evaluate, retract = _closure_evaluator(machine)
    q = machine.with_rho(q_start, np.asarray(rho_mm, dtype=float) * _MM)
    # judged, a closed end needs its Jacobian (the tangent): evaluate both at once
    end = newton.solve_point(
        evaluate,
        q,
        retract=retract,
        stop=TOL_STOP,
        max_steps=max_iter,
        damping=False,
        columns=passive,
        jacobian_first=judge,
    )
    q, r, J, steps = end.x, end.f, end.J, end.steps
    if end.refused_last:
        machine.residual_and_jacobian(q)  # the data hold q again
    err = float(machine.closure_errors(r).max())
    if not end.converged:
        status, reason = ("unassemblable", "no_closure") if err > NO_CLOSURE_RESIDUAL else ("not_converged", "")
        return Reached(status, reason, q, None, err, steps)
    if not judge:
        return Reached("ok", "", q, None, err, steps)
    reason = mode_reason(machine.rod_vectors(), machine.platform_placement(q)[1])
    if reason:
        return Reached("unassemblable", reason, q, None, err, steps)
    if J is None:
        _, J = machine.residual_and_jacobian(q)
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
    time (it did not, before: halving after each success let the steps
    shrink without end). The answer is that of
    the last step: ``ok`` at the target; ``unassemblable`` with
    ``rods_up`` / ``platform_turned`` where the branch closes outside the
    working mode (the branch is not followed beyond); after the shortest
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
                end.steps = steps
                return end
            q, T = end.q, end.tangent
            if not path.advance():
                end.status, end.reason, end.steps = "not_converged", "", steps
                return end
            continue
        if not path.retreat():
            end.steps = steps
            return end


@dataclass
class AssemblyMap:
    """The home branch decided on a coarse grid of the stroke box, for seeding every sample.

    Nodes are the centres of ``n`` cubes per slider over [rho_min, rho_max]
    (mm), in C order. A node is assembled (``status`` ``ok``) when

    1. Newton from the closed-form seed closes it in the working mode and it
       belongs to the 6-connected component of such nodes that holds the
       node nearest home (reached itself by continuation from the home
       configuration), or
    2. the continuation (:func:`continue_to`) from an assembled 6-neighbour
       reaches it, repeated until no node is added (neighbours in a fixed
       order, each pass using the nodes assembled before it: deterministic).

    Every other node keeps the status of its last failed continuation, or
    ``unassemblable`` / ``not_reached`` when no assembled neighbour was tried.

    Attributes:
        n: nodes per slider. rho_min, step_mm: the grid (mm).
        status: (n**3,) codes into :data:`STATUSES`. reason: (n**3,) codes
            into :data:`UNASSEMBLABLE_REASONS`.
        nodes: (M,) indices of the assembled nodes; q (M, nq) their
            configurations (m, rad); tangent (M, 18, 3) their d q_passive / d rho.
    """

    n: int
    rho_min: float
    step_mm: float
    status: np.ndarray
    reason: np.ndarray
    nodes: np.ndarray
    q: np.ndarray
    tangent: np.ndarray
    _tree: object = field(default=None, repr=False, compare=False)

    ARRAYS = ("status", "reason", "nodes", "q", "tangent")

    def rho_of(self, idx) -> np.ndarray:
        """Slider triples (k, 3), mm, of node indices ``idx`` (k,)."""
        ijk = np.stack(np.unravel_index(np.asarray(idx, dtype=np.int64), (self.n,) * 3), axis=-1)
        return self.rho_min + (ijk + 0.5) * self.step_mm

    @property
    def reach_mm(self) -> float:
        """Largest distance (mm) from an assembled node at which a sample is attempted."""
        return REACH_STEPS * self.step_mm

    def nearest(self, rho_mm) -> tuple[np.ndarray, np.ndarray]:
        """Distance (mm) to the nearest assembled node and its row in ``nodes``, for (k, 3) triples (mm).

        Ties are broken by the lower row (the k-d tree is built from the
        node rows in order), so the answer depends on the triple only.
        """
        from scipy.spatial import cKDTree

        if len(self.nodes) == 0:
            k = len(rho_mm)
            return np.full(k, np.inf), np.zeros(k, dtype=np.int64)
        if self._tree is None:
            self._tree = cKDTree(self.rho_of(self.nodes))
        d, row = self._tree.query(np.asarray(rho_mm, dtype=float))
        return d, row.astype(np.int64)

    def node_at(self, rho_mm) -> np.ndarray:
        """Node index (k,) of triples (k, 3) that lie on a node (within 1e-9 mm), else -1."""
        rho = np.asarray(rho_mm, dtype=float)
        f = (rho - self.rho_min) / self.step_mm - 0.5
        ijk = np.rint(f)
        on = np.all((np.abs(f - ijk) * self.step_mm <= 1e-9) & (ijk >= 0) & (ijk < self.n), axis=1)
        idx = np.full(len(rho), -1, dtype=np.int64)
        if on.any():
            idx[on] = np.ravel_multi_index(ijk[on].astype(np.int64).T, (self.n,) * 3)
        return idx

    def arrays(self) -> dict[str, np.ndarray]:
        """The map as the arrays of an npz file (with ``grid`` = n, rho_min, step_mm)."""
        out = {k: getattr(self, k) for k in self.ARRAYS}
        out["grid"] = np.array([self.n, self.rho_min, self.step_mm])
        return out

    @classmethod
    def from_arrays(cls, a) -> AssemblyMap:
        """The map of :meth:`arrays`."""
        n, rho_min, step = (float(x) for x in a["grid"])
        return cls(int(n), rho_min, step, *(np.asarray(a[k]) for k in cls.ARRAYS))

    @classmethod
    def build(cls, machine: Machine, n: int | None = None) -> AssemblyMap:
        """Decide the nodes of an ``n``-per-slider grid (default: cubes of about :data:`MAP_STEP_MM`).

        Deterministic: the same machine and ``n`` give the same map.
        """
        from scipy import ndimage

        p = machine.params
        span = p.rho_max - p.rho_min
        if n is None:
            n = max(1, math.ceil(span / MAP_STEP_MM - 1e-9))
        grid = cls(int(n), p.rho_min, span / n, *(np.zeros(0) for _ in cls.ARRAYS))
        total = n**3
        rho = grid.rho_of(np.arange(total))
        status = np.full(total, STATUSES.index("unassemblable"), dtype=np.uint8)
        reason = np.full(total, UNASSEMBLABLE_REASONS.index("not_reached"), dtype=np.uint8)
        q_all: dict[int, np.ndarray] = {}
        t_all: dict[int, np.ndarray] = {}
        # 1. closed-form seeds, closed by Newton on the multibody model
        seeds, predicted = closed_form_seed(machine, rho)
        candidate = np.zeros(total, dtype=bool)
        for k in np.flatnonzero(predicted):
            end = newton_at(machine, rho[k], seeds[k])
            if end.status == "ok":
                candidate[k] = True
                q_all[k], t_all[k] = end.q, end.tangent
        # the node nearest home, reached from the home configuration
        home_rho = np.asarray(p.home_rho, dtype=float)
        k_home = int(np.argmin(np.linalg.norm(rho - home_rho, axis=1)))
        home = machine.home_q if machine.home_q is not None else machine.neutral()
        _, J = machine.residual_and_jacobian(home)
        T_home = np.linalg.solve(J[:, machine.passive_v], -J[:, machine.rho_v])
        end = continue_to(machine, home, T_home, rho[k_home])
        _record(end, k_home, status, reason, q_all, t_all)
        if end.status == "ok":
            candidate[k_home] = True
        # 2. the component of home
        accepted = np.zeros(total, dtype=bool)
        if candidate[k_home]:
            labels, _ = ndimage.label(candidate.reshape((n,) * 3))
            accepted = labels.ravel() == labels.ravel()[k_home]
        for k in np.flatnonzero(candidate & ~accepted):  # assembled, but not (yet) known connected to home
            q_all.pop(k), t_all.pop(k)
        status[accepted] = STATUSES.index("ok")
        reason[accepted] = 0
        # 3. grow by continuation into the neighbours, pass after pass
        shape = (n,) * 3
        tried = np.zeros((total, 6), dtype=bool)  # (node, direction of the neighbour tried from)
        offsets = ((-1, 0, 0), (1, 0, 0), (0, -1, 0), (0, 1, 0), (0, 0, -1), (0, 0, 1))
        while True:
            sources = accepted.copy()
            added = False
            ijk = np.stack(np.unravel_index(np.arange(total), shape), axis=1)
            for k in np.flatnonzero(~accepted & _has_accepted_neighbour(sources.reshape(shape)).ravel()):
                for d, off in enumerate(offsets):
                    nb = ijk[k] + off
                    if tried[k, d] or np.any(nb < 0) or np.any(nb >= n):
                        continue
                    j = int(np.ravel_multi_index(tuple(nb), shape))
                    if not sources[j]:
                        continue
                    tried[k, d] = True
                    end = continue_to(machine, q_all[j], t_all[j], rho[k])
                    _record(end, k, status, reason, q_all, t_all)
                    if end.status == "ok":
                        accepted[k] = added = True
                        break
            if not added:
                break
        nodes = np.flatnonzero(accepted)
        nq = machine.model.nq
        q = np.array([q_all[k] for k in nodes]).reshape(-1, nq)
        tangent = np.array([t_all[k] for k in nodes]).reshape(-1, len(machine.passive_v), 3)
        return cls(int(n), p.rho_min, span / n, status, reason, nodes, q, tangent)


def _record(end: Reached, k: int, status, reason, q_all: dict, t_all: dict) -> None:
    """Store the outcome ``end`` of node ``k`` in the map under construction."""
    status[k] = STATUSES.index(end.status)
    reason[k] = UNASSEMBLABLE_REASONS.index(end.reason)
    if end.status == "ok":
        q_all[k], t_all[k] = end.q, end.tangent


def _has_accepted_neighbour(accepted: np.ndarray) -> np.ndarray:
    """(n, n, n) bool: some 6-neighbour of the node is accepted."""
    out = np.zeros_like(accepted)
    out[1:] |= accepted[:-1]
    out[:-1] |= accepted[1:]
    out[:, 1:] |= accepted[:, :-1]
    out[:, :-1] |= accepted[:, 1:]
    out[:, :, 1:] |= accepted[:, :, :-1]
    out[:, :, :-1] |= accepted[:, :, 1:]
    return out

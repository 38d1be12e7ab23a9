"""The strokes of a point P, checked by forward kinematics on the multibody model (what ``verne-mb ik`` answers).

On the ideal machine the paper's closed form (:func:`verne_mb.kinematics.analytic.ik`)
gives the strokes; on a machine as built (a non-zero ``[deviations]``
table) the model's own inverse kinematics does
(:func:`verne_mb.kinematics.inverse.solve`). Either way the strokes are then
handed to the multibody forward kinematics, walked from home, which must put
P back at the point within :data:`IK_MATCH_TOL_MM`. Points in mm, the
machine's frame (z down); angles in degrees.

Statuses: ``ok``; ``unreachable`` (no working-mode pose); ``out_of_stroke``
(a pose, but strokes outside [rho_min, rho_max]); ``multibody_mismatch``
(forward kinematics at those strokes does not put P at the point, or does
not assemble in the working mode); ``not_converged`` (as built only: the
inverse solve failed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verne_mb.kinematics import analytic, closure, inverse
from verne_mb.model.machine import Machine

#: Largest distance (mm) between the point asked for and the multibody pose at
#: the strokes found, for the answer to be ``ok``.
IK_MATCH_TOL_MM = 1e-6


@dataclass(frozen=True)
class ForwardCheck:
    """Forward kinematics of the strokes found, walked from home.

    Attributes:
        fk: the forward solve (with ``check_stroke=False``: within the solver's
            margin of the stroke it is solved anyway).
        error_mm: |P - point| (mm); None where the strokes do not assemble in
            the working mode.
    """

    fk: closure.FKResult
    error_mm: float | None

    @property
    def status(self) -> str:
        """The forward solve's status."""
        return self.fk.status


def forward_check(machine: Machine, rho_mm, point_mm) -> ForwardCheck:
    """Forward kinematics of ``rho_mm`` (mm) on the multibody model, walked from home: is P at ``point_mm`` (mm)?"""
    fk = closure.solve(machine, rho_mm, check_stroke=False)
    err = None
    if fk.pose is not None and fk.residual_m <= closure.TOL and fk.working_mode:
        P = fk.pose
        err = float(np.linalg.norm(np.array([P.x_mm, P.y_mm, P.z_mm]) - np.asarray(point_mm, dtype=float)))
    return ForwardCheck(fk, err)


@dataclass(frozen=True)
class StrokesOfPoint:
    """The answer for one point.

    Attributes:
        status: see the module docstring.
        rho_mm: the strokes (mm; None when no pose was found).
        alpha_deg: the platform's tilt about x (deg; None when no pose was found).
        in_stroke: every stroke inside [rho_min, rho_max] (None when no pose was found).
        message: why the status is not ``ok`` (None when there is nothing to say).
        check: the forward check of the strokes (None when no pose was found).
        ik: on a machine as built, the inverse solve (None on the ideal machine).
    """

    status: str
    rho_mm: tuple[float, float, float] | None
    alpha_deg: float | None
    in_stroke: bool | None
    message: str | None
    check: ForwardCheck | None = None
    ik: inverse.IKResult | None = None


def _mismatch(check: ForwardCheck, lead: str) -> str | None:
    """The ``multibody_mismatch`` message, or None when the forward check puts P at the point."""
    if check.error_mm is not None and check.error_mm <= IK_MATCH_TOL_MM:
        return None
    where = (
        f"{check.error_mm:.3g} mm away"
        if check.error_mm is not None
        else f"nowhere in the working mode ({check.status}: {check.fk.message})"
    )
    return lead + where


def of_point(machine: Machine, point_mm) -> StrokesOfPoint:
    """The strokes that put P at ``point_mm`` (x, y, z in mm), checked by forward kinematics.

    Args:
        machine: the multibody model (ideal or as built).
        point_mm: the point of P, mm, machine frame (z down).

    Returns:
        A :class:`StrokesOfPoint`.
    """
    p = machine.params
    if p.deviated:
        return _of_point_as_built(machine, point_mm)
    x, y, z = (float(c) for c in point_mm)
    rho, alpha_deg, valid = analytic.ik(x, y, z, p)
    if not bool(valid):
        message = "no working-mode solution (rods pointing down, cos(alpha) > r1/R1)"
        return StrokesOfPoint("unreachable", None, None, None, message)
    rho = tuple(float(r) for r in rho)
    in_stroke = all(p.rho_min <= r <= p.rho_max for r in rho)
    check = forward_check(machine, rho, (x, y, z))
    status, message = "ok", None
    if not in_stroke:
        bad = [f"rho{i + 1} = {r:g}" for i, r in enumerate(rho) if not p.rho_min <= r <= p.rho_max]
        status = "out_of_stroke"
        message = f"the pose needs {', '.join(bad)} mm, outside the stroke [{p.rho_min:g}, {p.rho_max:g}] mm"
    else:
        message = _mismatch(check, "the multibody model at these strokes puts P ")
        status = "ok" if message is None else "multibody_mismatch"
    return StrokesOfPoint(status, rho, float(alpha_deg), in_stroke, message, check)


def _of_point_as_built(machine: Machine, point_mm) -> StrokesOfPoint:
    """:func:`of_point` on a machine as built: the model's own inverse kinematics, then the forward check."""
    res = inverse.solve(machine, tuple(point_mm))
    if not res.solved:
        return StrokesOfPoint(res.status, None, None, None, res.message, None, res)
    rho = tuple(res.rho_mm)
    # the multibody forward kinematics at these strokes, walked from home,
    # must give the point back (it assembles on the home pose's branch)
    check = forward_check(machine, rho, point_mm)
    status, message = res.status, None
    if res.status != "ok":
        message = res.message
    else:
        message = _mismatch(check, "forward kinematics from home at these strokes puts P ")
        status = "ok" if message is None else "multibody_mismatch"
    return StrokesOfPoint(status, rho, res.pose.alpha_deg, res.status == "ok", message, check, res)


@dataclass(frozen=True)
class StrokesOfTip:
    """The strokes that put a point below P (the tool tip) at a point, checked by forward kinematics.

    Attributes:
        status: as :class:`StrokesOfPoint` (``ok``, ``unreachable``, ``out_of_stroke``,
            ``multibody_mismatch``, ``not_converged``).
        rho_mm: the strokes (mm; None when no pose was found).
        error_mm: |U - point| of forward kinematics from home at those strokes (None when not assembled).
        message: why the status is not ``ok``.
        ik: the inverse solve.
    """

    status: str
    rho_mm: tuple[float, float, float] | None
    error_mm: float | None
    message: str | None
    ik: inverse.IKResult


def of_tool_tip(machine: Machine, point_mm, d_pu_mm: float) -> StrokesOfTip:
    """The strokes that put ``U = P + R (0, 0, d_pu_mm)`` at ``point_mm`` (mm, machine frame), on the multibody model.

    The model's own inverse kinematics (:func:`verne_mb.kinematics.inverse.solve`),
    then forward kinematics walked from home at the strokes found must put U
    at the point within :data:`IK_MATCH_TOL_MM`.
    """
    res = inverse.solve(machine, tuple(float(v) for v in point_mm), d_pu_mm=d_pu_mm)
    if not res.solved:
        return StrokesOfTip(res.status, None, None, res.message, res)
    rho = tuple(float(r) for r in res.rho_mm)
    fk = closure.solve(machine, rho, check_stroke=False)
    err = None
    if fk.ok:
        P, R = machine.platform_placement(fk.q)
        U = P * 1e3 + R @ np.array([0.0, 0.0, d_pu_mm])
        err = float(np.linalg.norm(U - np.asarray(point_mm, dtype=float)))
    if res.status != "ok":
        return StrokesOfTip(res.status, rho, err, res.message, res)
    if err is None or err > IK_MATCH_TOL_MM:
        where = f"{err:.3g} mm away" if err is not None else f"nowhere in the working mode ({fk.status})"
        return StrokesOfTip("multibody_mismatch", rho, err, "forward kinematics at these strokes puts U " + where, res)
    return StrokesOfTip("ok", rho, err, None, res)

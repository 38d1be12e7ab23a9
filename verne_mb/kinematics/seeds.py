"""Starting configurations of the multibody solves: from the model alone, or from the closed forms.

A seed is never a decision: the solves of :mod:`verne_mb.kinematics.forward`
and :mod:`verne_mb.kinematics.continuation` close the loops on the multibody
model and judge the result. Units: mm for the sliders asked for, Pinocchio's
m and rad in ``q``.
"""

from __future__ import annotations

import numpy as np

from verne_mb.kinematics import analytic, distance_equations
from verne_mb.model.machine import Machine
from verne_mb.rotations import matrices_from_rpy_deg

_MM = 1e-3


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

"""First-order sensitivity of the platform pose to the machine's geometric parameters.

At fixed slider strokes the platform pose is an implicit function of the 48
geometric parameters of the machine as built (:data:`PARAMETERS`): the
closure residual ``r(q_passive, p) = 0`` holds, so (implicit-function
theorem)

    d q_passive / d p = -J_p^-1 (d r / d p)

with ``J_p`` the passive closure Jacobian from Pinocchio's constraint
Jacobians (:meth:`verne_mb.model.machine.Machine.residual_and_jacobian`) and
``d r / d p`` what each parameter does to the closure residual of its rod,
in the world frame, where the residual of rod ij is ``B_ij - tip_ij`` (m):

* ``A_ij`` (base joint centre at rho = 0, world frame, mm): the rod moves
  with it, ``d r = -dA``;
* ``B_ij`` (platform joint centre, platform frame, mm): ``d r = R dB``;
* ``L_ij`` (rod length, mm): the tip moves along the rod, ``d r = -u_ij dL``
  (``u_ij`` the unit rod vector A -> B);
* ``guideway_i`` (a, b), degrees: ``A_ij(rho) = A_ij(0) + rho_i u_i(a, b)``,
  ``d r = -rho_i (d u_i / d a) da`` for both rods of slider i.

The orientation of a base housing may also change with these parameters;
it does not move the platform (a universal joint absorbs it), so it is left
out. The platform's tangent (v, omega, platform frame) is converted to the
pose outputs :data:`OUTPUTS`: P in the world frame (mm) and the angles of
``R = Rz(rot_z) Ry(rot_y) Rx(alpha)`` (degrees). Units of the matrix:
output unit per parameter unit (mm/mm, deg/mm, mm/deg, deg/deg).

Exact for an infinitesimal deviation; the linear model's error grows with
the deviation and near a singularity (where ``J_p`` is ill-conditioned).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from verne_mb.kinematics import closure
from verne_mb.model.machine import Machine
from verne_mb.model.params import RODS
from verne_mb.rotations import matrices_from_quaternions, matrices_from_rpy_deg, rpy_from_matrices

_MM = 1e-3
_DEG = math.pi / 180.0

#: The pose outputs, in the order of the matrix rows (columns: verne_mb.model.tolerances.PARAMETERS).
OUTPUTS: tuple[str, ...] = ("x_mm", "y_mm", "z_mm", "alpha_deg", "rot_y_deg", "rot_z_deg")
_N_A, _N_B, _N_L = 18, 18, 6


def parameter_jacobian(Rp: np.ndarray, rod_units: np.ndarray, rho_m: np.ndarray, guideway_deg: np.ndarray):
    """The derivative d r / d p (N, 18, 48) of the world-frame closure residuals, m/mm and m/deg.

    Args:
        Rp: platform rotations (N, 3, 3), platform to world.
        rod_units: unit rod vectors A_ij -> B_ij (N, 6, 3), world frame.
        rho_m: slider strokes (N, 3), m.
        guideway_deg: the machine's guideway tilts (3, 2), degrees (a, b).
    """
    N = len(Rp)
    F = np.zeros((N, 18, 48))
    eye = np.eye(3) * _MM
    for k in range(6):
        rows = slice(3 * k, 3 * k + 3)
        F[:, rows, 3 * k : 3 * k + 3] = -eye
        F[:, rows, _N_A + 3 * k : _N_A + 3 * k + 3] = Rp * _MM
        F[:, rows, _N_A + _N_B + k] = -rod_units[:, k] * _MM
    for i in range(3):
        a, b = np.radians(guideway_deg[i])
        du_da = np.array([0.0, -math.cos(a) * math.cos(b), -math.sin(a) * math.cos(b)]) * _DEG
        du_db = np.array([math.cos(b), math.sin(a) * math.sin(b), -math.cos(a) * math.sin(b)]) * _DEG
        col = _N_A + _N_B + _N_L + 2 * i
        for k, rod in enumerate(RODS):
            if int(rod[0]) != i + 1:
                continue
            rows = slice(3 * k, 3 * k + 3)
            F[:, rows, col] = -rho_m[:, i, None] * du_da
            F[:, rows, col + 1] = -rho_m[:, i, None] * du_db
    return F


def rpy_rate_matrix(alpha, rot_y, rot_z) -> np.ndarray:
    """E (N, 3, 3) with omega_world = E (d alpha, d rot_y, d rot_z), radians.

    For ``R = Rz(rot_z) Ry(rot_y) Rx(alpha)`` the columns are
    ``Rz Ry e_x``, ``Rz e_y`` and ``e_z``.
    """
    cy, sy, cz, sz = np.cos(rot_y), np.sin(rot_y), np.cos(rot_z), np.sin(rot_z)
    E = np.zeros(np.shape(alpha) + (3, 3))
    E[..., 0, 0], E[..., 1, 0], E[..., 2, 0] = cz * cy, sz * cy, -sy
    E[..., 0, 1], E[..., 1, 1] = -sz, cz
    E[..., 2, 2] = 1.0
    return E


def _guideways(machine: Machine) -> np.ndarray:
    """The machine's guideway tilts (3, 2), degrees."""
    table = machine.params.deviations.guideway
    return np.array([table.get(f"guideway{i}", (0.0, 0.0)) for i in (1, 2, 3)], dtype=float)


def of_configurations(machine: Machine, Q: np.ndarray, *, sigma: bool = False):
    """Sensitivity matrices (N, 6, 48) at N closed configurations Q (N, nq).

    Row order :data:`OUTPUTS`, column order :data:`PARAMETERS`; output unit per
    parameter unit. NaN matrices where the passive closure Jacobian is singular.

    Args:
        machine: the multibody model.
        Q: closed configurations (N, nq), m and rad.
        sigma: also return the smallest singular value (N,) of the passive
            closure Jacobian at each configuration (m per unit step, as
            :func:`verne_mb.kinematics.closure.passive_sigma_min`): how close
            each pose is to a singularity, where the linear model fails.
    """
    Q = np.atleast_2d(np.asarray(Q, dtype=float))
    N = len(Q)
    passive = machine.passive_v
    Jw = np.empty((N, 18, 18))
    units = np.empty((N, 6, 3))
    for n, q in enumerate(Q):
        _, J = machine.residual_and_jacobian(q)
        Rc = machine.tip_rotations()
        Jw[n] = np.einsum("kij,kjv->kiv", Rc, J[:, passive].reshape(6, 3, -1)).reshape(18, -1)
        A, tips = machine.rod_endpoints(q)
        d = tips - A
        units[n] = d / np.linalg.norm(d, axis=1)[:, None]
    x = Q[:, machine.platform_q : machine.platform_q + 7]
    Rp = matrices_from_quaternions(x[:, 3:])
    F = parameter_jacobian(Rp, units, Q[:, machine.rho_q], _guideways(machine))
    dq = np.full((N, 18, 48), np.nan)
    try:
        dq[:] = -np.linalg.solve(Jw, F)
    except np.linalg.LinAlgError:
        for n in range(N):
            try:
                dq[n] = -np.linalg.solve(Jw[n], F[n])
            except np.linalg.LinAlgError:
                pass
    S = _pose_rates(dq[:, machine.platform_rows], Rp)
    if sigma:
        # the rows' rotation to the world frame leaves the singular values unchanged
        return S, np.linalg.svd(Jw, compute_uv=False)[:, -1]
    return S


def _pose_rates(tangent: np.ndarray, Rp: np.ndarray) -> np.ndarray:
    """Pose outputs (N, 6, 48) from the platform tangents (N, 6, 48): v, omega in the platform frame (m, rad)."""
    alpha, rot_y, rot_z = rpy_from_matrices(Rp)
    E = rpy_rate_matrix(alpha, rot_y, rot_z)
    dP = np.einsum("nij,njp->nip", Rp, tangent[:, :3]) / _MM
    omega_world = np.einsum("nij,njp->nip", Rp, tangent[:, 3:])
    dangles = np.linalg.solve(E, omega_world) / _DEG
    return np.concatenate([dP, dangles], axis=1)


def of_poses(machine: Machine, rho_mm, pose, *, sigma: bool = False):
    """Sensitivity matrices (N, 6, 48) at solved poses.

    Args:
        machine: the multibody model the poses were solved on.
        rho_mm: slider strokes (N, 3), mm.
        pose: the closed poses there (N, 6): x, y, z (mm), alpha, rot_y, rot_z (deg).
        sigma: also return the smallest singular values (see :func:`of_configurations`).
    """
    rho = np.atleast_2d(np.asarray(rho_mm, dtype=float))
    pose = np.atleast_2d(np.asarray(pose, dtype=float))
    Q = machine.aim_rods(rho * _MM, pose[:, :3] * _MM, matrices_from_rpy_deg(pose[:, 3:]))
    return of_configurations(machine, Q, sigma=sigma)


@dataclass(frozen=True)
class AtStrokes:
    """The sensitivity of the pose at one slider triple (what ``verne-mb sensitivity`` answers).

    Attributes:
        status: the forward solve's status, or ``singular`` when it closed but
            the sensitivity is not finite (the passive closure Jacobian is
            singular there).
        fk: the forward solve (:class:`verne_mb.kinematics.closure.FKResult`).
        matrix: (6, 48) sensitivity (:func:`of_configurations`), None unless ``status`` is ``ok``.
    """

    status: str
    fk: closure.FKResult
    matrix: np.ndarray | None


def at_strokes(machine: Machine, rho_mm) -> AtStrokes:
    """Solve the pose at strokes ``rho_mm`` (3,), mm, and its sensitivity to the 48 parameters there."""
    res = closure.solve(machine, rho_mm, sigma=True)
    S = of_configurations(machine, res.q[None])[0] if res.ok else None
    if S is not None and not np.all(np.isfinite(S)):
        S = None
    status = "singular" if res.ok and S is None else res.status
    return AtStrokes(status, res, S)

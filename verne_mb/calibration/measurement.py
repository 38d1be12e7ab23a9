"""The measurement model: where a target fixed to the platform is, on the exact multibody model, and its derivatives.

A target ``t`` (mm, platform frame) on the platform at commanded strokes
``rho`` is, in the machine frame (z down, mm),

    p(rho, t; theta) = P(rho; theta) + R(rho; theta) t

with ``(P, R)`` the platform pose that the closures of the machine with
deviations ``theta`` (the 48 parameters of :data:`PARAMETERS`, mm and deg,
the order of :mod:`verne_mb.kinematics.sensitivity`) give at ``rho``
(:func:`verne_mb.kinematics.closure.solve`). A laser tracker reports it in its
own frame, ``y = T p = R_T p + c_T`` (:class:`Frame`).

The identification Jacobian ``d p / d theta = dP/dtheta + d(R t)/dtheta``
comes from the sensitivity analysis (the implicit-function theorem on the
closure Jacobian): ``d(R t) = omega x (R t)`` with ``omega = E d(alpha,
rot_y, rot_z)`` the platform's angular change in the world frame
(:func:`verne_mb.kinematics.sensitivity.rpy_rate_matrix`). The frame's columns
are those of a small rotation ``delta`` about the tracker's origin applied on
the left, ``y = exp([delta]) R_T p + c_T + dc``: ``dy/d delta = -[y - c_T]x``,
``dy/d dc = I``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from threadpoolctl import threadpool_limits

from verne_mb.exceptions import InputError, ModelFileError
from verne_mb.kinematics import closure, sensitivity
from verne_mb.model import params
from verne_mb.model import tolerances as tl
from verne_mb.model.machine import Machine
from verne_mb.rotations import rot_x, rot_y, rot_z, rpy_from_matrices
from verne_mb.verdict.checker import Checker

#: The 48 machine parameters, in the order of the sensitivity columns.
PARAMETERS = tl.PARAMETERS
PARAMETER_UNITS = tl.PARAMETER_UNITS
#: The six frame parameters (a rotation increment about the tracker's axes, rad; a translation, mm).
FRAME_PARAMETERS = ("tracker.rx", "tracker.ry", "tracker.rz", "tracker.x", "tracker.y", "tracker.z")
FRAME_UNITS = ("rad", "rad", "rad", "mm", "mm", "mm")
_MM = 1e-3
_DEG = math.pi / 180.0


def one_blas_thread(func):
    """Run ``func`` with BLAS and LAPACK on one thread.

    The calibration's matrices are small (hundreds of rows, 54 columns): on
    two shared cores a threaded LAPACK spends its time waiting for the other
    thread (measured: one SVD of 150 x 54 took 90 ms on two threads, 1.7 ms on
    one), so a fit spent 20 of its 25 s in ten dozen SVDs.
    """

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with threadpool_limits(limits=1, user_api="blas"):
            return func(*args, **kwargs)

    return wrapper


def skew(v: np.ndarray) -> np.ndarray:
    """[v]x (..., 3, 3) of vectors (..., 3): ``[v]x w = v x w``."""
    v = np.asarray(v, dtype=float)
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def exp_so3(w: np.ndarray) -> np.ndarray:
    """The rotation matrix of a rotation vector ``w`` (3,), rad (Rodrigues)."""
    w = np.asarray(w, dtype=float)
    a = float(np.linalg.norm(w))
    K = skew(w)
    if a < 1e-12:
        return np.eye(3) + K
    return np.eye(3) + math.sin(a) / a * K + (1.0 - math.cos(a)) / a**2 * (K @ K)


@dataclass(frozen=True)
class Frame:
    """The tracker's frame: ``p_tracker = R p_machine + c`` (mm).

    Attributes:
        R: rotation (3, 3), machine to tracker.
        c: translation (3,), mm: the machine origin in the tracker frame.
    """

    R: np.ndarray
    c: np.ndarray

    @classmethod
    def identity(cls) -> Frame:
        """The tracker frame is the machine frame."""
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_pose(cls, x_mm, y_mm, z_mm, rx_deg, ry_deg, rz_deg) -> Frame:
        """``p_tracker = Rz(rz) Ry(ry) Rx(rx) p_machine + (x, y, z)``, mm and degrees (``simulate --tracker``)."""
        R = rot_z(math.radians(rz_deg)) @ rot_y(math.radians(ry_deg)) @ rot_x(math.radians(rx_deg))
        return cls(R, np.array([x_mm, y_mm, z_mm], dtype=float))

    @classmethod
    def from_matrix(cls, T) -> Frame:
        """The frame of a 4x4 homogeneous matrix (mm), row-major nested lists or an array.

        Raises:
            InputError: ``frame`` when ``T`` is not a finite rigid transform.
        """
        try:
            T = np.asarray(T, dtype=float)
        except (TypeError, ValueError):
            raise InputError("expected a 4x4 matrix of numbers", parameter="frame") from None
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise InputError("expected a finite 4x4 matrix", parameter="frame", value=T.shape)
        R = T[:3, :3]
        if np.abs(R.T @ R - np.eye(3)).max() > 1e-6 or np.linalg.det(R) < 0 or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-9:
            raise InputError("the 4x4 matrix is not a rigid transform (rotation and translation)", parameter="frame")
        return cls(R.copy(), T[:3, 3].copy())

    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous matrix (mm), ``p_tracker = T p_machine``."""
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R, self.c
        return T

    def apply(self, p_mm: np.ndarray) -> np.ndarray:
        """Points (N, 3) of the machine frame in the tracker frame, mm."""
        return np.asarray(p_mm, dtype=float) @ self.R.T + self.c

    def inverse_apply(self, y_mm: np.ndarray) -> np.ndarray:
        """Points (N, 3) of the tracker frame in the machine frame, mm."""
        return (np.asarray(y_mm, dtype=float) - self.c) @ self.R

    def updated(self, delta: np.ndarray) -> Frame:
        """The frame after a step of the frame parameters (:data:`FRAME_PARAMETERS`: rad, mm)."""
        E = exp_so3(delta[:3])
        return Frame(E @ self.R, self.c + np.asarray(delta[3:], dtype=float))

    def angles_deg(self) -> tuple[float, float, float]:
        """(rx, ry, rz) in degrees with ``R = Rz(rz) Ry(ry) Rx(rx)``."""
        a, b, c = rpy_from_matrices(self.R[None])
        return float(np.degrees(a[0])), float(np.degrees(b[0])), float(np.degrees(c[0]))


def registration(p_mm: np.ndarray, y_mm: np.ndarray) -> Frame:
    """The rigid transform that best maps points ``p_mm`` (N, 3) onto ``y_mm`` (N, 3), least squares (Kabsch).

    Args:
        p_mm: points in the machine frame, mm.
        y_mm: the same points measured in the tracker frame, mm.
    """
    mp, my = p_mm.mean(axis=0), y_mm.mean(axis=0)
    H = (p_mm - mp).T @ (y_mm - my)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return Frame(R, my - R @ mp)


def ideal_raw(base: params.Params) -> dict:
    """The model file's contents without its ``[deviations]`` table."""
    return base.ideal().raw


def params_of(base: params.Params, theta) -> params.Params:
    """The model ``base`` with its ``[deviations]`` replaced by ``theta`` (48,), mm and deg.

    Raises:
        ModelFileError: a deviation beyond the plausibility bound (naming its key).
    """
    return params.from_dict(tl.with_deviations(ideal_raw(base), theta), source=base.source)


def build(base: params.Params, theta) -> Machine:
    """The machine of ``base`` with deviations ``theta`` (48,), assembled at home.

    Raises:
        ModelFileError: an implausible deviation, or a machine that does not assemble at home.
    """
    return closure.build(params_of(base, theta))


@dataclass(frozen=True)
class Solved:
    """The poses of a machine at distinct stroke triples.

    Attributes:
        rho_mm: the strokes (M, 3), mm.
        Q: closed configurations (M, nq), m and rad (the home configuration where not ``ok``).
        status: the solver status per pose (M,).
        P_mm: platform centres (M, 3), mm, machine frame.
        R: platform rotations (M, 3, 3), platform to machine frame.
    """

    rho_mm: np.ndarray
    Q: np.ndarray
    status: list[str]
    P_mm: np.ndarray
    R: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        """(M,) the closures hold in the working mode."""
        return np.array([s == "ok" for s in self.status], dtype=bool)


def solve_poses(machine: Machine, rho_mm, Q0: np.ndarray | None = None) -> Solved:
    """Forward kinematics at stroke triples (M, 3), mm, warm-started from ``Q0`` (M, nq) when given."""
    rho = np.atleast_2d(np.asarray(rho_mm, dtype=float))
    M = len(rho)
    home = machine.home_q
    Q = np.tile(home, (M, 1))
    P = np.full((M, 3), np.nan)
    R = np.full((M, 3, 3), np.nan)
    status = []
    for n in range(M):
        res = closure.solve(machine, rho[n], None if Q0 is None else Q0[n])
        status.append(res.status)
        if res.ok:
            Q[n] = res.q
            Pm, Rn = machine.platform_placement(res.q)
            P[n], R[n] = Pm / _MM, Rn
    return Solved(rho, Q, status, P, R)


def positions(solved: Solved, pose_index: np.ndarray, target_mm: np.ndarray) -> np.ndarray:
    """Target positions (N, 3), mm, machine frame: ``P + R t`` at each row's pose."""
    return solved.P_mm[pose_index] + np.einsum("nij,nj->ni", solved.R[pose_index], target_mm)


def jacobian(machine: Machine, solved: Solved, pose_index: np.ndarray, target_mm: np.ndarray) -> np.ndarray:
    """D p / d theta (N, 3, 48) of the target positions (machine frame), mm per mm or per deg.

    From the sensitivity at each pose (implicit-function theorem on the
    closure Jacobian): ``dP/dtheta + omega x (R t)``.
    """
    S = sensitivity.of_configurations(machine, solved.Q)
    Rp = solved.R
    alpha, ry, rz = rpy_from_matrices(Rp)
    E = sensitivity.rpy_rate_matrix(alpha, ry, rz)
    omega = np.einsum("mij,mjp->mip", E, S[:, 3:]) * _DEG  # rad per unit
    Rt = np.einsum("nij,nj->ni", Rp[pose_index], target_mm)
    return S[pose_index, :3] - np.einsum("nij,njp->nip", skew(Rt), omega[pose_index])


def frame_jacobian(frame: Frame, y_mm: np.ndarray) -> np.ndarray:
    """D y / d (frame parameters) (N, 3, 6) at predicted tracker positions ``y_mm`` (N, 3): mm/rad, mm/mm."""
    J = np.zeros((len(y_mm), 3, 6))
    J[:, :, :3] = -skew(np.asarray(y_mm) - frame.c)
    J[:, :, 3:] = np.eye(3)
    return J


def assembly_failures(solved: Solved) -> list[int]:
    """The poses (indices) where the closures do not hold in the working mode."""
    return [n for n, s in enumerate(solved.status) if s != "ok"]


def try_build(base: params.Params, theta) -> Machine | None:
    """:func:`build`, or None when the deviations are implausible or the machine does not assemble at home."""
    try:
        return build(base, theta)
    except ModelFileError:
        return None


#: Random stroke triples judged per batch.
_BATCH = 2000


def feasible_strokes(machine, draws: int, *, tool_mm: float = 0.0, collisions: str = "coal", seed: int = 0):
    """Feasible stroke triples among ``draws`` drawn uniformly in the stroke box.

    Returns:
        (rho (K, 3) mm, Q (K, nq)): the feasible triples and their closed configurations.
    """
    p = machine.params
    rng = np.random.default_rng(seed)
    rho = rng.uniform(p.rho_min, p.rho_max, size=(int(draws), 3))
    checker = Checker(machine)
    keep_rho, keep_q = [], []
    for lo in range(0, len(rho), _BATCH):
        bv = checker.check_batch(rho[lo : lo + _BATCH], tool_mm, collisions)
        ok = bv.feasible
        keep_rho.append(rho[lo : lo + _BATCH][ok])
        keep_q.append(bv.state.q[ok])
    if not keep_rho:
        return np.zeros((0, 3)), np.zeros((0, machine.model.nq))
    return np.concatenate(keep_rho), np.concatenate(keep_q)

"""Elementary rotations and the housing orientation of paper Eq. 12 (numpy only).

Angles in radians unless a name ends in ``_deg``. Matrices act on column
vectors: ``v_world = R @ v_local``.
"""

from __future__ import annotations

import math

import numpy as np


def rot_x(a: float) -> np.ndarray:
    """Rotation about x by ``a`` (rad); the spec's ``Rx``."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Rotation about y by ``a`` (rad)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """Rotation about z by ``a`` (rad)."""
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def housing_rotation(psi_deg: float, theta_deg: float, phi_deg: float) -> np.ndarray:
    """Paper Eq. 12: ``Ry(psi) Rx(theta) Rz(phi)``, angles in degrees."""
    return rot_y(math.radians(psi_deg)) @ rot_x(math.radians(theta_deg)) @ rot_z(math.radians(phi_deg))


def rpy_from_matrix(R: np.ndarray) -> tuple[float, float, float]:
    """URDF roll, pitch, yaw (rad) of ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

    Pitch is taken in [-pi/2, pi/2]; at |pitch| = pi/2 the roll is set to 0.
    """
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    if math.hypot(R[0, 0], R[1, 0]) < 1e-12:
        return 0.0, pitch, math.atan2(-R[0, 1], R[1, 1])
    roll = math.atan2(R[2, 1], R[2, 2])
    yaw = math.atan2(R[1, 0], R[0, 0])
    return roll, pitch, yaw


def quaternion_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(x, y, z, w)`` (..., 4) of rotation matrices (..., 3, 3), with w >= 0.

    Shepperd's method, vectorised.
    """
    R = np.asarray(R, dtype=float)
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    cands = np.stack([1 + m00 + m11 + m22, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22], axis=-1)
    k = np.argmax(cands, axis=-1)
    t = np.sqrt(np.take_along_axis(cands, k[..., None], axis=-1)[..., 0]) * 2.0  # 4 |q_k|
    q = np.empty(R.shape[:-2] + (4,))
    d21, d02, d10 = R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]
    s21, s02, s10 = R[..., 2, 1] + R[..., 1, 2], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 0] + R[..., 0, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        w = np.select([k == 0, k == 1, k == 2, k == 3], [t / 4, d21 / t, d02 / t, d10 / t])
        x = np.select([k == 0, k == 1, k == 2, k == 3], [d21 / t, t / 4, s10 / t, s02 / t])
        y = np.select([k == 0, k == 1, k == 2, k == 3], [d02 / t, s10 / t, t / 4, s21 / t])
        z = np.select([k == 0, k == 1, k == 2, k == 3], [d10 / t, s02 / t, s21 / t, t / 4])
    q[..., 0], q[..., 1], q[..., 2], q[..., 3] = x, y, z, w
    q *= np.where(q[..., 3:4] < 0, -1.0, 1.0)
    return q


def rpy_from_matrices(R: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vectorised :func:`rpy_from_matrix` over (..., 3, 3): roll, pitch, yaw (rad)."""
    R = np.asarray(R, dtype=float)
    c = np.hypot(R[..., 0, 0], R[..., 1, 0])
    pitch = np.arctan2(-R[..., 2, 0], c)
    gimbal = c < 1e-12
    roll = np.where(gimbal, 0.0, np.arctan2(R[..., 2, 1], R[..., 2, 2]))
    yaw = np.where(gimbal, np.arctan2(-R[..., 0, 1], R[..., 1, 1]), np.arctan2(R[..., 1, 0], R[..., 0, 0]))
    return roll, pitch, yaw


def matrices_from_quaternions(quat: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of quaternions (..., 4) stored (x, y, z, w)."""
    q = np.asarray(quat, dtype=float)
    q = q / np.linalg.norm(q, axis=-1)[..., None]
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    R = np.empty(q.shape[:-1] + (3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - z * w)
    R[..., 0, 2] = 2 * (x * z + y * w)
    R[..., 1, 0] = 2 * (x * y + z * w)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - x * w)
    R[..., 2, 0] = 2 * (x * z - y * w)
    R[..., 2, 1] = 2 * (y * z + x * w)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def z_axes_from_rpy(roll, pitch, yaw) -> np.ndarray:
    """Third columns (..., 3) of ``Rz(yaw) Ry(pitch) Rx(roll)`` (angles in rad)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.stack([cy * sp * cr + sy * sr, sy * sp * cr - cy * sr, cp * cr], axis=-1)


def matrices_from_rpy_deg(angles_deg) -> np.ndarray:
    """R = Rz(rot_z) Ry(rot_y) Rx(alpha) (..., 3, 3) of angles (..., 3): alpha, rot_y, rot_z in degrees."""
    a, b, c = (np.radians(np.asarray(angles_deg, dtype=float)[..., k]) for k in range(3))
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    R = np.empty(a.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 0, 2] = cc * cb, cc * sb * sa - sc * ca, cc * sb * ca + sc * sa
    R[..., 1, 0], R[..., 1, 1], R[..., 1, 2] = sc * cb, sc * sb * sa + cc * ca, sc * sb * ca - cc * sa
    R[..., 2, 0], R[..., 2, 1], R[..., 2, 2] = -sb, cb * sa, cb * ca
    return R

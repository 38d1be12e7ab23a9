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
    return (rot_y(math.radians(psi_deg)) @ rot_x(math.radians(theta_deg))
            @ rot_z(math.radians(phi_deg)))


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


def matrix_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Inverse of :func:`rpy_from_matrix`: ``Rz(yaw) Ry(pitch) Rx(roll)``."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)

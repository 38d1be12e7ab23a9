"""The INA GLK 3 joint limit and the joint angles read off the solved model.

Angles (paper Eq. 10-11): the unit rod direction expressed in a joint's
housing frame is ``Ry(delta) Rx(beta) e_z = (sin d cos b, -sin b, cos d cos b)``;
for a base joint A_ij the direction from A to B, for a platform joint B_ij
from B to A. Degrees throughout this module's outputs.

The limit (``[glk]`` of the model file) is the region
``|delta| <= delta_max``, ``|beta| <= beta_max(delta)``, beta_max linear
between the tabulated points and symmetric in delta: a polygon in the
(delta, beta) plane. A joint's *margin* is its Euclidean distance in that
plane to the polygon's boundary, in degrees, positive inside and negative
outside (continuous across the boundary).
"""

from __future__ import annotations

import numpy as np

from verne_mb.model.machine import Machine
from verne_mb.model.params import BASE_JOINTS, PLATFORM_JOINTS, Params
from verne_mb.rotations import matrices_from_quaternions

#: The 12 joint names in the order of :func:`joint_angles`: A11 ... A32, B11 ... B32.
JOINTS: tuple[str, ...] = BASE_JOINTS + PLATFORM_JOINTS


class GLKLimit:
    """The limit curve of a ball joint, from the model file (degrees)."""

    def __init__(self, delta_deg, beta_max_deg):
        self.delta = np.asarray(delta_deg, dtype=float)
        self.beta_max = np.asarray(beta_max_deg, dtype=float)
        upper = np.c_[np.r_[-self.delta[:0:-1], self.delta], np.r_[self.beta_max[:0:-1], self.beta_max]]
        lower = upper[::-1] * [1.0, -1.0]
        # closed polygon: upper branch left to right, lower branch back
        # (a curve ending at beta_max = 0 meets itself at (+-delta_max, 0))
        self.polygon = np.vstack([upper, lower[1:-1] if self.beta_max[-1] == 0.0 else lower])
        self._a = self.polygon
        ab = np.roll(self.polygon, -1, axis=0) - self.polygon
        self._ab = ab
        self._ab2 = np.einsum("ek,ek->e", ab, ab)

    @classmethod
    def from_params(cls, p: Params) -> GLKLimit:
        """The limit curve of the model file's ``[glk]`` table."""
        return cls(p.glk_delta_deg, p.glk_beta_max_deg)

    def beta_limit(self, delta_deg):
        """beta_max(delta), degrees; negative outside |delta| <= delta_max."""
        d = np.abs(np.asarray(delta_deg, dtype=float))
        return np.where(d <= self.delta[-1], np.interp(d, self.delta, self.beta_max), -1.0)

    def inside(self, delta_deg, beta_deg):
        """True where (delta, beta) lies within the limit (boundary included)."""
        delta_deg, beta_deg = np.asarray(delta_deg, dtype=float), np.asarray(beta_deg, dtype=float)
        return (np.abs(delta_deg) <= self.delta[-1]) & (np.abs(beta_deg) <= self.beta_limit(delta_deg))

    def margin(self, delta_deg, beta_deg):
        """Signed distance (degrees) of (delta, beta) to the limit boundary.

        Positive inside, negative outside; arrays broadcast.
        """
        d_, b_ = np.broadcast_arrays(np.asarray(delta_deg, float), np.asarray(beta_deg, float))
        ax = d_[..., None] - self._a[:, 0]  # point minus edge start, per edge
        ay = b_[..., None] - self._a[:, 1]
        t = np.clip((ax * self._ab[:, 0] + ay * self._ab[:, 1]) / self._ab2, 0.0, 1.0)
        ex, ey = ax - t * self._ab[:, 0], ay - t * self._ab[:, 1]
        d = np.sqrt((ex * ex + ey * ey).min(axis=-1))
        return np.where(self.inside(d_, b_), d, -d)


def angles_of_direction(u_housing: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(delta, beta) in degrees of unit directions (..., 3) in housing coordinates."""
    u = np.asarray(u_housing, dtype=float)
    delta = np.degrees(np.arctan2(u[..., 0], u[..., 2]))
    beta = -np.degrees(np.arcsin(np.clip(u[..., 1], -1.0, 1.0)))
    return delta, beta


def joint_angles_of_frames(universal_rad: np.ndarray, R_housing: np.ndarray, R_rod: np.ndarray) -> np.ndarray:
    """(delta, beta) of the 12 joints (N, 12, 2), degrees, for N solved configurations.

    Base joints: their joint coordinates ``A{ij}_delta``, ``A{ij}_beta``
    (wrapped to [-180, 180)). Platform joints: the relative rotation of the
    rod frame (its z axis is the rod, from A to B) and the platform housing
    frame ``B{ij}``; the direction from B to A in housing coordinates is
    minus the third column of ``R_housing^T R_rod``.

    Args:
        universal_rad: (N, 6, 2) the universal-joint coordinates (delta,
            beta) of rods 11 ... 32, radians.
        R_housing: (N, 6, 3, 3) world rotation of each platform housing frame.
        R_rod: (N, 6, 3, 3) world rotation of each rod's tip frame.
    """
    universal_rad = np.asarray(universal_rad, dtype=float)
    N = len(universal_rad)
    out = np.empty((N, 12, 2))
    base = np.degrees(universal_rad.reshape(N, 6, 2))
    out[:, :6] = (base + 180.0) % 360.0 - 180.0  # a revolute coordinate may wind past 180
    w = -np.einsum("nkji,nkj->nki", R_housing, R_rod[..., :, 2])
    out[:, 6:, 0], out[:, 6:, 1] = angles_of_direction(w)
    return out


def closure_frame_rotations(machine: Machine) -> tuple[np.ndarray, np.ndarray]:
    """World rotations (6, 3, 3) of the rod tip frames and of the platform housing frames.

    Read from the closure data of the last residual evaluation.
    """
    cds = machine.constraint_datas
    return np.array([cd.oMc1.rotation for cd in cds]), np.array([cd.oMc2.rotation for cd in cds])


def closure_frame_rotations_of(machine: Machine, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The same rotations (N, 6, 3, 3) for N configurations ``Q`` (N, nq), vectorised.

    The sliders translate only, so a rod's tip frame turns as its base
    housing times the universal joint, ``H_ij Ry(delta) Rx(beta)`` (then the
    tip frame's fixed placement, skipped where it does not turn: the same
    bits), and a platform housing frame as the platform, ``R P_ij``. Equal
    to :func:`closure_frame_rotations` after a residual evaluation at each
    configuration (a test checks it, also with turned tip frames).
    """
    Q = np.asarray(Q, dtype=float)
    u = Q[:, machine.universal_q]  # (N, 6, 2): delta, beta
    cd, sd, cb, sb = np.cos(u[..., 0]), np.sin(u[..., 0]), np.cos(u[..., 1]), np.sin(u[..., 1])
    # Ry(delta) Rx(beta)
    J = np.empty(u.shape[:2] + (3, 3))
    J[..., 0, 0], J[..., 0, 1], J[..., 0, 2] = cd, sd * sb, sd * cb
    J[..., 1, 0], J[..., 1, 1], J[..., 1, 2] = 0.0, cb, -sb
    J[..., 2, 0], J[..., 2, 1], J[..., 2, 2] = -sd, cd * sb, cd * cb
    tip = np.array([c.joint1_placement.rotation for c in machine.constraints])
    housing = np.array([c.joint2_placement.rotation for c in machine.constraints])
    R_rod = np.einsum("kij,nkjl->nkil", machine.base_housing, J)
    if np.any(tip != np.eye(3)):  # a tip frame turned from its rod's joint frame (none in the URDFs written here)
        R_rod = np.einsum("nkil,klm->nkim", R_rod, tip)
    pq = machine.platform_q
    R = matrices_from_quaternions(Q[:, pq + 3 : pq + 7])
    R_housing = np.einsum("nij,kjl->nkil", R, housing)
    return R_rod, R_housing


def joint_angles(machine: Machine, q: np.ndarray, evaluated: bool = False) -> np.ndarray:
    """(delta, beta) of the 12 joints (12, 2), degrees, at one configuration.

    The one-configuration case of :func:`joint_angles_of_frames`.

    Args:
        machine: the multibody model.
        q: a configuration (normally a solved one).
        evaluated: True when the closure residual was just evaluated at ``q``
            (the solver's last evaluation), so that the frames are current.
    """
    if not evaluated:
        machine.ensure_evaluated(q)
    R_rod, R_housing = closure_frame_rotations(machine)
    universal = np.asarray(q)[machine.universal_q].reshape(1, 6, 2)
    return joint_angles_of_frames(universal, R_housing[None], R_rod[None])[0]

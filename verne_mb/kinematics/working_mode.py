"""The working mode of the machine: which closed configurations count as assembled.

A closed configuration is in the working mode when every rod points down
from its slider (``z_B - z_A > 0``, z down: no serial singularity, the
paper's inverse-kinematic choice) and the platform is turned by less than
:data:`MAX_PLATFORM_ROTATION_DEG` from its home orientation. The rule is
written once here and read by the forward solve, the batch verdict, the
closed-form seeds and the inverse kinematics.
"""

from __future__ import annotations

import math

import numpy as np

from verne_mb.exceptions import InputError
from verne_mb.model.params import RODS

#: Largest rotation of the platform from its home orientation (the angle of
#: R about whatever axis), degrees, in the working mode. Other closures with
#: every rod down exist with the platform pitched by 45 deg or more or turned
#: over; the machine is never meant to reach them.
MAX_PLATFORM_ROTATION_DEG = 30.0
_COS_MAX_ROTATION = math.cos(math.radians(MAX_PLATFORM_ROTATION_DEG))


def platform_rotation_deg(R) -> np.ndarray:
    """Angle, degrees, of the platform rotation R (..., 3, 3) from its home orientation.

    The home orientation is the identity; the angle is that of R about
    whatever axis, ``arccos((trace R - 1) / 2)``.
    """
    c = (np.trace(np.asarray(R, dtype=float), axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def working_mode(rod_vectors, R) -> np.ndarray:
    """The working-mode rule of the machine, for N configurations at once.

    A configuration is in the working mode when every rod points down from
    its slider (``z_B - z_A > 0``, z down: no serial singularity, the
    paper's inverse-kinematic choice) and the platform is turned by less than
    :data:`MAX_PLATFORM_ROTATION_DEG` from its home orientation.

    Args:
        rod_vectors: A_ij -> B_ij (N, 6, 3), any length unit, world frame.
        R: platform rotations (N, 3, 3), platform to world.

    Returns:
        (N,) bool.
    """
    rod_vectors, R = np.asarray(rod_vectors, dtype=float), np.asarray(R, dtype=float)
    down = np.all(rod_vectors[..., 2] > 0.0, axis=-1)
    cos_angle = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return down & (cos_angle > _COS_MAX_ROTATION)


def mode_reason(rod_vectors, R) -> str:
    """Why one closed configuration is outside the working mode: a reason of :class:`verne_mb.kinematics.status.Reason`.

    Args:
        rod_vectors: A_ij -> B_ij (6, 3), any length unit, world frame.
        R: the platform rotation (3, 3), platform to world.

    Returns:
        ``""`` in the working mode, else ``"rods_up"`` (a rod points up from
        its slider) or ``"platform_turned"`` (turned by
        :data:`MAX_PLATFORM_ROTATION_DEG` or more).
    """
    if not np.all(np.asarray(rod_vectors)[:, 2] > 0.0):
        return "rods_up"
    if not (np.trace(R) - 1.0) / 2.0 > _COS_MAX_ROTATION:
        return "platform_turned"
    return ""


def outside_mode_message(rod_vec: np.ndarray, R: np.ndarray) -> str:
    """Why a closed configuration is not in the working mode, for the user."""
    up = [rod for rod, dz in zip(RODS, rod_vec[:, 2]) if not dz > 0.0]
    why = []
    if up:
        why.append("rod(s) " + ", ".join(up) + " point up from the slider")
    turned = float(platform_rotation_deg(R))
    if not turned < MAX_PLATFORM_ROTATION_DEG:
        why.append(
            f"the platform is turned by {turned:.1f} deg from its home orientation "
            f"(at most {MAX_PLATFORM_ROTATION_DEG:g} deg)"
        )
    return "; ".join(why)


def longest_tool_mm(p) -> float:
    """The longest tool (mm) that fits between the hood and the table in some working-mode pose.

    The paper's interference bounds (Eqs. 9a, 9b) need
    ``(l_p2 + l_p1 + l_u) cos(alpha) < z_table - z_hood``, and the working mode
    keeps ``|alpha|`` below :data:`MAX_PLATFORM_ROTATION_DEG`: with a longer
    tool the workspace is empty.

    Args:
        p: the model (:class:`verne_mb.model.params.Params`, mm).
    """
    gap = p.z_table - p.z_hood
    return gap / math.cos(math.radians(MAX_PLATFORM_ROTATION_DEG)) - p.l_p2 - p.l_p1


def check_tool_fits(p, tool_mm: float) -> None:
    """Refuse a tool that fits between the hood and the table in no working-mode pose (:func:`longest_tool_mm`).

    Raises:
        InputError: naming ``tool_mm``.
    """
    longest = longest_tool_mm(p)
    if not tool_mm < longest:
        raise InputError(
            f"{tool_mm:g} mm does not fit between the hood and the table in any "
            f"working-mode pose (the workspace is empty beyond {longest:.0f} mm)",
            parameter="tool_mm",
            value=tool_mm,
        )

"""The rotation helpers, re-exported from :mod:`verne_mb.rotations` where they live.

They sit below both :mod:`verne_mb.model` and :mod:`verne_mb.kinematics`, which
read them; this name stays importable for code written against it.
"""

from verne_mb.rotations import (  # noqa: F401
    housing_rotation,
    matrices_from_quaternions,
    quaternion_from_matrix,
    rot_x,
    rot_y,
    rot_z,
    rpy_from_matrices,
    rpy_from_matrix,
    z_axes_from_rpy,
)

"""The tilting table's pose: where a point of the table stands when the table stands at A, C.

The VERNE's table turns the workpiece about two axes: C about the table's
own normal, then A about the x axis through the pivot. A point ``p`` of the
table as it stands at A = C = 0 (machine frame, mm, z down) stands at::

    pivot + Rx(A) Rz(C) (p - pivot)

when the table stands at A, C (degrees), with ``Rx`` and ``Rz`` the
elementary rotations of :mod:`verne_mb.rotations` and ``pivot`` the model
file's ``table.pivot``. This is the one place the rule is written: the
verdict's ``table`` constraint and the table's collision body
(:mod:`verne_mb.verdict`), the viewer and the part-program check use it; the
URDF and MJCF joints of the table (``table_A`` about x at the pivot, then
``table_C`` about the turned z axis) spell the same rotation. At A = C = 0
the pose is exactly the identity (``R = I``, ``t = 0``).
"""

from __future__ import annotations

import numpy as np

from verne_mb.exceptions import InputError
from verne_mb.model.params import Params


def table_rotation(a_deg, c_deg) -> np.ndarray:
    """``Rx(A) Rz(C)`` (..., 3, 3) for angles A, C (degrees, broadcast against each other)."""
    a, c = np.broadcast_arrays(np.radians(np.asarray(a_deg, dtype=float)), np.radians(np.asarray(c_deg, dtype=float)))
    ca, sa, cc, sc = np.cos(a), np.sin(a), np.cos(c), np.sin(c)
    zero, one = np.zeros_like(a), np.ones_like(a)
    # Rx(a) Rz(c) = [[cc, -sc, 0], [ca sc, ca cc, -sa], [sa sc, sa cc, ca]]
    rows = ((cc, -sc, zero), (ca * sc, ca * cc, -sa), (sa * sc, sa * cc, ca))
    return np.stack([np.stack(r, axis=-1) for r in rows], axis=-2) * one[..., None, None]


def table_pose(p: Params, a_deg, c_deg) -> tuple[np.ndarray, np.ndarray]:
    """The table's placement at A, C (degrees): ``machine = R @ point + t`` for a point of the level table.

    Args:
        p: the model; its ``[table]`` gives the pivot (a model without one
            has no table axes: only A = C = 0 is allowed).
        a_deg: the angle A about x, degrees (a scalar or an array).
        c_deg: the angle C about the table's normal, degrees (broadcast against ``a_deg``).

    Returns:
        (R, t): ``R = Rx(A) Rz(C)`` (..., 3, 3) and ``t = pivot - R pivot``
        (..., 3), mm, machine frame.

    Raises:
        InputError: a non-zero angle on a model without ``[table]`` (parameter ``table_deg``).
    """
    R = table_rotation(a_deg, c_deg)
    if p.table is None:
        if np.any(np.asarray(a_deg) != 0.0) or np.any(np.asarray(c_deg) != 0.0):
            raise InputError(
                "the model has no [table]: the table cannot turn (give the model file a [table] table)",
                parameter="table_deg",
                value=(a_deg, c_deg),
            )
        return R, np.zeros(R.shape[:-1])
    pivot = np.asarray(p.table.pivot_mm, dtype=float)
    return R, pivot - np.einsum("...ij,j->...i", R, pivot)


def table_angles(p: Params, table_deg, n: int) -> np.ndarray:
    """The table's (A, C) for ``n`` points, degrees, (n, 2): one pair for all, or one per point.

    Args:
        p: the model (a non-zero angle needs its ``[table]``).
        table_deg: None (the level table, A = C = 0), a pair (A, C) or an
            (n, 2) array.
        n: the number of points.

    Raises:
        InputError: naming ``table_deg``: not a pair or (n, 2), not finite,
            or turned on a model without ``[table]``.
    """
    if table_deg is None:
        return np.zeros((n, 2))
    try:
        ac = np.array(table_deg, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"expected (A, C) in degrees, got {table_deg!r}", parameter="table_deg") from None
    if ac.shape == (2,):
        ac = np.broadcast_to(ac, (n, 2)).copy()
    if ac.shape != (n, 2):
        raise InputError(
            f"expected (A, C) or one (A, C) per point ({n}, 2), got shape {ac.shape}", parameter="table_deg"
        )
    if not np.all(np.isfinite(ac)):
        raise InputError("the table's angles must be finite", parameter="table_deg")
    if p.table is None and np.any(ac != 0.0):
        table_pose(p, ac[:, 0], ac[:, 1])  # raises, naming table_deg
    return ac

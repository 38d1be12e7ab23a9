"""Picking the best of several candidates by a rule, not by floating-point noise.

Symmetric machines produce exact ties (rods 11 and 12 at the same distance
from guideway 1), and floating point breaks them differently on different
machines. Wherever the tool names one candidate (the closest collision pair,
where a Hausdorff distance is reached, the row with the largest figure, where
a worst case peaks), the candidates within a tolerance of the best one are
all "best", and the one named is the first of them by a documented key
(the pair's names, the point's coordinates, the row's order).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

#: Distances (mm) that differ by less than this are a tie: above coal's noise (below 1e-9 mm between shapes
#: apart; penetration depths, by EPA, agree to about 4e-6 mm between coal's two entry points), far below the
#: clearances the verdict prints (0.01 mm).
DISTANCE_TIE_MM = 1e-4
#: Relative tie tolerance of other figures (errors, sensitivities, volumes).
RELATIVE_TIE = 1e-9


def argbest(
    values: Sequence[float] | np.ndarray,
    *,
    largest: bool = False,
    atol: float = 0.0,
    rtol: float = RELATIVE_TIE,
    key: Callable[[int], Any] | None = None,
) -> int:
    """Index of the best value, ties broken by ``key``.

    Args:
        values: the candidates' figures (NaN is never best).
        largest: pick the largest value (default: the smallest).
        atol: absolute tie tolerance, in the values' unit.
        rtol: relative tie tolerance (times the best value's magnitude).
        key: the order among tied candidates, from a candidate's index (default: the index itself).

    Returns:
        The index of the first candidate by ``key`` among those within
        ``atol + rtol * |best|`` of the best value.

    Raises:
        ValueError: when there is no candidate, or every value is NaN.
    """
    v = np.asarray(values, dtype=float)
    finite = ~np.isnan(v)
    if not finite.any():
        raise ValueError("argbest: no candidate")
    best = np.nanmax(v) if largest else np.nanmin(v)
    gap = (best - v) if largest else (v - best)
    with np.errstate(invalid="ignore"):  # inf - inf at an infinite best
        tied = np.flatnonzero(finite & ((v == best) | (gap <= atol + rtol * abs(best))))
    return int(min(tied, key=key)) if key is not None else int(tied[0])


def ranked(values: Sequence[float] | np.ndarray, *, largest: bool = False, rtol: float = RELATIVE_TIE) -> np.ndarray:
    """Indices that order ``values`` (smallest first, or ``largest`` first), ties broken by index.

    Values that differ by less than ``rtol`` times the largest magnitude tie
    (the machine's symmetries make many figures equal but for their last
    bits); among tied values the lower index comes first, on every machine.

    Returns:
        The permutation (N,) of indices, as :func:`numpy.argsort` would give
        without noise.
    """
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return np.zeros(0, dtype=int)
    scale = float(np.nanmax(np.abs(v))) if np.isfinite(v).any() else 0.0
    quantum = rtol * scale if scale > 0 else 1.0
    with np.errstate(invalid="ignore"):
        level = np.round(v / quantum)
    level = np.where(np.isnan(level), np.inf, -level if largest else level)
    return np.lexsort((np.arange(v.size), level))


def sign(values: np.ndarray, *, rtol: float = RELATIVE_TIE) -> np.ndarray:
    """``np.sign`` with noise read as zero: entries below ``rtol`` times the largest magnitude give 0.

    A sensitivity that is zero by symmetry comes out as +-1e-17 and would
    pick either sign by noise; a corner deviation then leaves that
    parameter at its nominal value, as it does for an exact zero.
    """
    v = np.asarray(values, dtype=float)
    floor = rtol * float(np.max(np.abs(v))) if v.size else 0.0
    return np.where(np.abs(v) <= floor, 0.0, np.sign(v))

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

"""Where the feasibility boundary crosses the edges of a sampling grid, located on the multibody model.

A grid plan judges the centres of cells of size h (mm of slider travel).
Between two neighbouring centres (an edge of the grid along axis a) whose
verdicts differ, for one tool length and with the run's ignored constraints
left out, the boundary of the feasible set crosses the edge at least once.
:func:`locate` finds a crossing by bisection on the full verdict: each step
solves the midpoints of every bracket at once on the multibody model
(:func:`verne_mb.verdict.checker.solve_batch`, seeded by the run's assembly
map exactly as the chunks are, so a point's verdict does not depend on
where it is computed) and judges them for their tool length
(:func:`verne_mb.verdict.checker.judge_batch`). The tool lengths share the
solves: a midpoint asked for by several tool lengths (all of them until a
tool-dependent constraint separates their brackets) is solved once.

After ``steps`` halvings a crossing is known to within ``h / 2**(steps + 1)``
of the bracket's midpoint, which is what is returned.
:class:`verne_mb.workspace.volumes.BoundaryCorrection` turns the crossings into
the boundary correction of the volume.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from verne_mb.kinematics import closure
from verne_mb.verdict.checker import BatchState, Checker, constraint_names, judge_batch, solve_batch
from verne_mb.workers import pool as worker_pool

#: Halvings of each bracket: a crossing within h / 2**(STEPS + 1) (0.3 mm on a 20 mm grid).
STEPS = 5
#: Below this many (edge, tool) brackets the bisection runs in the calling process.
_POOL_MIN = 2000


@dataclasses.dataclass(frozen=True)
class Crossings:
    """The crossings of one tool length on a grid of ``n`` cells per slider.

    Attributes:
        axis: (E,) the edge's axis (0, 1, 2 for rho1, rho2, rho3).
        lower: (E,) flat index (C order) of the edge's lower cell; the other end is the next cell along ``axis``.
        t: (E,) the crossing, as a fraction of the edge from the lower cell's centre.
        tol: half the final bracket, as a fraction of the edge.
    """

    axis: np.ndarray
    lower: np.ndarray
    t: np.ndarray
    tol: float

    def dense(self, n: int) -> np.ndarray:
        """The crossings as a grid (3, n, n, n): ``[a, i, j, k]`` on the edge from cell (i, j, k) along a, else NaN."""
        T = np.full((3, n * n * n), np.nan)
        T[self.axis, self.lower] = self.t
        return T.reshape(3, n, n, n)


def edges(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The edges of a grid of verdicts ``F`` (n, n, n) whose two ends differ: (axis (E,), lower flat index (E,))."""
    n = F.shape[0]
    flat = np.arange(n**3).reshape(F.shape)
    axes, lowers = [], []
    for a in range(3):
        lo = [slice(None)] * 3
        hi = [slice(None)] * 3
        lo[a], hi[a] = slice(0, n - 1), slice(1, n)
        lower = flat[tuple(lo)][F[tuple(lo)] != F[tuple(hi)]]
        axes.append(np.full(len(lower), a))
        lowers.append(lower)
    return np.concatenate(axes), np.concatenate(lowers)


@dataclasses.dataclass(frozen=True)
class _Work:
    """What the bisection needs besides the brackets (inherited by forked workers)."""

    checker: Checker
    seeds: closure.AssemblyMap
    tools: tuple[float, ...]
    collisions: str
    keep: np.ndarray
    h_mm: float
    steps: int


_WORK: _Work | None = None


def _bisect(work: _Work, start: np.ndarray, axis: np.ndarray, tool: np.ndarray, feasible_start: np.ndarray):
    """Bisect brackets: the crossing (P,), as a fraction of the edge from ``start``.

    Args:
        work: the model, map and run settings.
        start: (P, 3) the lower cell centre of each bracket's edge, mm.
        axis: (P,) the edge's axis.
        tool: (P,) index of the bracket's tool length.
        feasible_start: (P,) the verdict at ``start`` (the other end has the other one).
    """
    P = len(start)
    lo, hi = np.zeros(P), np.ones(P)
    rows = np.arange(P)
    for _ in range(work.steps):
        mid = 0.5 * (lo + hi)
        pts = start.copy()
        pts[rows, axis] += mid * work.h_mm
        unique, where = np.unique(pts, axis=0, return_inverse=True)
        where = where.ravel()
        state = solve_batch(work.checker, unique, seeds=work.seeds)
        if work.collisions == "coal":  # the tool-free bodies once for every tool length
            work.checker.collision_hits(state, 0.0)
        feasible = np.zeros(P, dtype=bool)
        for t in np.unique(tool):
            mine = tool == t
            need = np.unique(where[mine])  # only the midpoints this tool length asks for
            sub = _take(state, need)
            v = judge_batch(work.checker, sub, work.tools[t], work.collisions)
            ok = sub.closed & ~v.violated[:, work.keep].any(axis=1)
            feasible[mine] = ok[np.searchsorted(need, where[mine])]
        same = feasible == feasible_start
        lo = np.where(same, mid, lo)
        hi = np.where(same, hi, mid)
    return 0.5 * (lo + hi)


def _take(state: BatchState, idx: np.ndarray) -> BatchState:
    """The samples ``idx`` of a solved batch, with the coal hits of its tool-free bodies if they are computed."""
    return state.take(idx)


def _bisect_block(block: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]) -> np.ndarray:
    """:func:`_bisect` in a forked worker, with the inherited :data:`_WORK`."""
    return _bisect(_WORK, *block)


def locate(
    checker: Checker,
    seeds: closure.AssemblyMap,
    rho_min: float,
    h_mm: float,
    F: np.ndarray,
    tools: tuple[float, ...],
    collisions: str,
    ignore: tuple[str, ...] = (),
    steps: int = STEPS,
    workers: int = 1,
) -> list[Crossings]:
    """The crossings of every tool length on a grid of cell centres.

    Args:
        checker: the model's checker.
        seeds: the run's assembly map.
        rho_min: the lower end of the stroke, mm (cell (0, 0, 0) is centred h/2 above it).
        h_mm: the cell size, mm.
        F: (tools, n, n, n) bool, the verdict of every cell centre per tool length.
        tools: tool lengths l_u, mm.
        collisions: ``"coal"`` or ``"paper"``.
        ignore: constraints left out of feasibility (as in the run).
        steps: halvings per bracket.
        workers: processes to bisect in (forked; each bracket's result does not depend on them).

    Returns:
        One :class:`Crossings` per tool length.
    """
    global _WORK
    n = F.shape[1]
    names = constraint_names(collisions)
    keep = np.array([name not in ignore for name in names])
    found = [edges(F[t]) for t in range(len(tools))]
    axis = np.concatenate([a for a, _ in found])
    lower = np.concatenate([lo for _, lo in found])
    tool = np.concatenate([np.full(len(a), t) for t, (a, _) in enumerate(found)])
    # brackets of the same edge together: a block's tool lengths share their solves
    order = np.lexsort((tool, lower, axis))
    axis, lower, tool = axis[order], lower[order], tool[order]
    ijk = np.stack(np.unravel_index(lower, (n, n, n)), axis=1)
    start = rho_min + (ijk + 0.5) * h_mm
    feasible_start = F.reshape(len(tools), -1)[tool, lower]
    work = _Work(checker, seeds, tuple(float(t) for t in tools), collisions, keep, float(h_mm), int(steps))
    P = len(lower)
    if workers <= 1 or P < _POOL_MIN:
        t = _bisect(work, start, axis, tool, feasible_start) if P else np.zeros(0)
    else:
        edge_id = axis * n**3 + lower
        cuts = np.searchsorted(edge_id, edge_id[np.linspace(0, P, 4 * workers + 1, dtype=int)[1:-1]])
        pieces = np.split(np.arange(P), np.unique(cuts))
        blocks = [(start[s], axis[s], tool[s], feasible_start[s]) for s in pieces if len(s)]
        _WORK = work
        try:
            with worker_pool(min(workers, len(blocks))) as pool:
                t = np.concatenate(pool.map(_bisect_block, blocks))
        finally:
            _WORK = None
    tol = 2.0 ** -(steps + 1)
    return [Crossings(axis[tool == k], lower[tool == k], t[tool == k], tol) for k in range(len(tools))]

"""The usable machining volume: the largest axis-aligned box and cube inside the tool-tip workspace.

Machine-tool makers quote a working volume as a box (x by y by z travel):
here, per tool length, the axis-aligned box of largest volume and the cube
of largest edge that fit inside the reachable set of the tool tip U, in the
machine frame of the paper (z down), lengths in mm, volumes in m^3.

How they are found (:func:`largest_true_box`, :func:`largest_true_cube`):

* the workspace is a task-space voxel grid (:class:`verne_mb.workspace.volumes.Occupancy`,
  a voxel counts when its centre maps to a feasible sample);
* a box spans voxel centres: its corners are voxel centres and its faces are
  tiled by them, so n voxels along an axis make an edge of (n - 1) voxels;
* the box: for each pair of layers along the grid's shortest axis, the
  layers' intersection (a 2-D mask) and its largest rectangle by the
  histogram method (column heights, nearest lower column on either side by
  pointer jumping, vectorised over every row and layer pair at once); exact.
  Layer pairs are pruned by an upper bound (the pair's height times the
  smallest single-layer rectangle between them) against the best box so far,
  which starts from the same search on the grid coarsened by two (a voxel of
  the coarse grid counts when its eight children do), grown face by face;
* the cube: the largest n for which some n x n x n block of voxels is all
  feasible (a bisection on n; a block's test is a window sum along each axis).

How they are verified (:func:`verify`, :func:`usable_volume`): the tool-tip
points of a lattice over the box (every :data:`FACE_STEP_MM` or finer on the
six faces, every :data:`INTERIOR_STEP_MM` inside) are mapped to slider strokes
by the machine's own inverse kinematics
(:func:`verne_mb.kinematics.inverse.strokes_and_starts`), solved on the
multibody model from the pose that inverse kinematics found and judged by
the full verdict (every constraint of the interference model, the tool
length's collision bodies), and the tool tip of the solved pose must be the
point asked for (a solve that drifted from its start to another pose of the
same strokes would fail it). Where some point fails, its
voxel is removed from the grid and the search runs again; the points already
judged are not judged again. A box that passes is then grown: one voxel layer
at a time on one face (a cube: on three faces, one per axis), kept when the
verdict accepts the layer's lattice points, since the occupancy, built from
the sample cells, may call feasible voxels infeasible near the boundary. The
result is a box (cube) of the corrected grid, at least as large as the
largest one there, whose every verification point is feasible.
"""

from __future__ import annotations

import itertools
import json
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from verne_mb.kinematics import inverse
from verne_mb.verdict.checker import Checker, judge_batch, solve_batch
from verne_mb.verdict.constraints import constraint_names
from verne_mb.workspace import volumes

_MM = 1e-3
#: Largest spacing of the verification points on a face of the box, mm.
FACE_STEP_MM = 5.0
#: Largest spacing of the verification points inside the box, mm.
INTERIOR_STEP_MM = 25.0
#: Largest distance (mm) between the tool tip of the solved pose and the point asked for.
TIP_TOL_MM = 1e-6
#: The causes of :func:`verdict_at_tool_tips` that are not constraints, with what they mean.
TIP_CAUSES = {
    "unreachable": "no strokes of the working mode place the tool tip there",
    "tip_mismatch": f"the pose solved at the strokes puts the tool tip more than {TIP_TOL_MM:g} mm from the point",
}
#: Most searches after a failed verification before giving up (the result is then marked unverified).
MAX_ROUNDS = 60
#: Points judged per batch.
_BATCH = 4096
#: Points judged per batch while trying to grow a box by a layer (stops at the first batch with a failure).
_PROBE = 512
#: Grids of more voxels than this start the box search from the grid coarsened by two.
_COARSE_ABOVE = 20_000


# -- the searches on a boolean grid ------------------------------------------------


def _nearest_lower(Hp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per cell of each row of ``Hp`` (R, n + 2), the column of the nearest strictly lower cell on each side.

    ``Hp`` holds column heights >= 0 with a sentinel -1 at both ends of every
    row. Pointer jumping: a cell's pointer starts at its neighbour and jumps to
    its pointer's pointer while that cell is not lower (everything in between
    is then at least as high). Cells of height 0 are left at their neighbour.
    """
    R, n2 = Hp.shape
    flat = Hp.ravel()
    base = np.arange(R, dtype=np.int64)[:, None] * n2
    cols = np.arange(n2, dtype=np.int64)[None, :]
    out = []
    for step in (-1, 1):
        ptr = (np.clip(cols + step, 0, n2 - 1) + base).ravel()
        idx = np.flatnonzero(flat > 0)
        while len(idx):
            idx = idx[flat[ptr[idx]] >= flat[idx]]
            ptr[idx] = ptr[ptr[idx]]
        out.append(ptr.reshape(R, n2) - base)
    return out[0], out[1]


def _rectangles(M: np.ndarray, off: int):
    """The largest rectangle of every layer of M (nx, ny, L) bool: (measure (L,), per layer its cell data).

    The measure of a rectangle of h x w cells is ``(h - off) (w - off)``
    (clipped at 0). Returns the measure per layer and the arrays to recover
    the rectangle: heights H (L * nx, ny) and the columns of the nearest
    lower cells (left, right), padded by one column.
    """
    nx, ny, L = M.shape
    i = np.arange(nx, dtype=np.int32)[:, None, None]
    last_empty = np.maximum.accumulate(np.where(M, np.int32(-1), i), axis=0)
    H = np.transpose(i - last_empty, (2, 0, 1)).reshape(L * nx, ny)
    Hp = np.full((L * nx, ny + 2), -1, dtype=np.int32)
    Hp[:, 1:-1] = H
    left, right = _nearest_lower(Hp)
    width = (right - left - 1)[:, 1:-1]
    measure = np.maximum(H - off, 0).astype(np.int64) * np.maximum(width - off, 0)
    return measure.reshape(L, nx * ny), H, left, right


def _coarsened(G: np.ndarray) -> np.ndarray:
    """The grid coarsened by two: a coarse voxel is True when its eight children are (outside counts False)."""
    shape = [-(-n // 2) * 2 for n in G.shape]
    padded = np.zeros(shape, dtype=bool)
    padded[: G.shape[0], : G.shape[1], : G.shape[2]] = G
    return padded.reshape(shape[0] // 2, 2, shape[1] // 2, 2, shape[2] // 2, 2).all(axis=(1, 3, 5))


def _grown(G: np.ndarray, lo: list[int], hi: list[int]) -> tuple[list[int], list[int]]:
    """The all-True box ``lo..hi`` (inclusive indices) moved outward face by face while it stays all True."""
    lo, hi = list(lo), list(hi)
    grew = True
    while grew:
        grew = False
        for a in range(3):
            for end, bound in ((lo, 0), (hi, G.shape[a] - 1)):
                if end[a] == bound:
                    continue
                new = end[a] + (1 if end is hi else -1)
                sl = [slice(lo[b], hi[b] + 1) for b in range(3)]
                sl[a] = slice(new, new + 1)
                if G[tuple(sl)].all():
                    end[a] = new
                    grew = True
    return lo, hi


def _measure(lo, hi, off: int) -> int:
    return int(np.prod([max(h - l_ + 1 - off, 0) for l_, h in zip(lo, hi)]))


def largest_true_box(grid, offset: int = 1, coarse_above: int = _COARSE_ABOVE):
    """The all-True axis-aligned box of ``grid`` of largest measure: ``(lo, hi)`` inclusive indices, or None.

    Args:
        grid: (nx, ny, nz) bool.
        offset: a box of n voxels along an axis measures ``n - offset`` there:
            1 (the default) for the box spanning the voxel centres (what this
            module reports), 0 for the union of the voxels.
        coarse_above: grids of more voxels start from a lower bound found on
            the grid coarsened by two (only speeds up the search).

    Returns:
        None when no box has a positive measure. Ties: one of the largest.
    """
    G = np.asarray(grid, dtype=bool)
    best, found = 0, None
    if G.size > coarse_above and max(G.shape) > 1:
        coarse = largest_true_box(_coarsened(G), offset, coarse_above)
        if coarse is not None:
            lo, hi = _grown(G, [2 * v for v in coarse[0]], [2 * v + 1 for v in coarse[1]])
            best = _measure(lo, hi, offset)
            found = (tuple(lo), tuple(hi)) if best > 0 else None
    # layer pairs along the shortest axis (called z below); x, y the other two
    z_axis = int(np.argmin(G.shape))
    perm = [a for a in range(3) if a != z_axis] + [z_axis]
    A = np.transpose(G, perm)
    nz = A.shape[2]
    height = np.maximum(np.arange(1, nz + 1) - offset, 0)
    single = _rectangles(A, offset)[0].max(axis=1) if nz else np.zeros(0, dtype=np.int64)
    for z1 in np.argsort(-single, kind="stable"):
        if single[z1] == 0:
            continue
        # the rectangle of layers z1..z2 is at most the smallest single-layer one between them
        bound = height[: nz - z1] * np.minimum.accumulate(single[z1:])
        chosen = np.flatnonzero(bound > best)
        if len(chosen) == 0:
            continue
        M = np.logical_and.accumulate(A[:, :, z1 : z1 + chosen[-1] + 1], axis=2)[:, :, chosen]
        xs, ys = np.flatnonzero(M.any(axis=(1, 2))), np.flatnonzero(M.any(axis=(0, 2)))
        if len(xs) == 0:
            continue
        M = M[xs[0] : xs[-1] + 1, ys[0] : ys[-1] + 1]
        mx, my, _ = M.shape
        measure, H, left, right = _rectangles(M, offset)
        total = measure * height[chosen][:, None]
        k = int(np.argmax(total))
        if total.flat[k] <= best:
            continue
        best = int(total.flat[k])
        layer, cell = divmod(k, mx * my)
        xi, yi = divmod(cell, my)
        row = layer * mx + xi
        h = int(H[row, yi])
        lo = (xs[0] + xi - h + 1, ys[0] + int(left[row, yi + 1]), z1)
        hi = (xs[0] + xi, ys[0] + int(right[row, yi + 1]) - 2, z1 + int(chosen[layer]))
        back = np.argsort(perm)
        found = (tuple(int(lo[a]) for a in back), tuple(int(hi[a]) for a in back))
    return found


def _cube_corners(G: np.ndarray, n: int) -> np.ndarray:
    """(nx - n + 1, ny - n + 1, nz - n + 1) bool: the n x n x n block from this corner is all True."""
    W = G
    for a in range(3):
        if W.shape[a] < n:
            return np.zeros((0, 0, 0), dtype=bool)
        S = np.concatenate(
            [np.zeros_like(np.take(W, [0], axis=a), dtype=np.int32), np.cumsum(W, axis=a, dtype=np.int32)], a
        )
        W = (np.take(S, np.arange(n, S.shape[a]), axis=a) - np.take(S, np.arange(S.shape[a] - n), axis=a)) == n
    return W


def largest_true_cube(grid):
    """The largest all-True cube of voxels of ``grid``: ``(lo, n)`` (first voxel index, voxels per edge), or None.

    Among the positions of the largest cube, the one nearest their mean.
    None when the grid has no True voxel.
    """
    G = np.asarray(grid, dtype=bool)
    if not G.any():
        return None
    lo_n, hi_n = 1, min(G.shape)  # a cube of lo_n fits; find the largest
    while lo_n < hi_n:
        mid = (lo_n + hi_n + 1) // 2
        if _cube_corners(G, mid).any():
            lo_n = mid
        else:
            hi_n = mid - 1
    corners = np.argwhere(_cube_corners(G, lo_n))
    pick = corners[np.argmin(((corners - corners.mean(axis=0)) ** 2).sum(axis=1))]
    return tuple(int(v) for v in pick), int(lo_n)


# -- boxes in the machine frame ---------------------------------------------------


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in the machine frame (z down), mm.

    Attributes:
        min_mm: the corner of smallest x, y, z.
        max_mm: the corner of largest x, y, z.
    """

    min_mm: tuple[float, float, float]
    max_mm: tuple[float, float, float]

    @property
    def size_mm(self) -> tuple[float, float, float]:
        """Edge lengths along x, y, z, mm."""
        return tuple(float(b - a) for a, b in zip(self.min_mm, self.max_mm))

    @property
    def centre_mm(self) -> tuple[float, float, float]:
        """The centre, mm."""
        return tuple(float((a + b) / 2) for a, b in zip(self.min_mm, self.max_mm))

    @property
    def volume_m3(self) -> float:
        """The volume, m^3."""
        return float(np.prod(self.size_mm)) * _MM**3

    def as_dict(self) -> dict:
        """Corners, centre, size (mm) and volume (m^3), for JSON."""
        return {
            "min_mm": [float(v) for v in self.min_mm],
            "max_mm": [float(v) for v in self.max_mm],
            "centre_mm": list(self.centre_mm),
            "size_mm": list(self.size_mm),
            "volume_m3": self.volume_m3,
        }


def _box_of_indices(occ: volumes.Occupancy, lo, hi) -> Box:
    o, v = np.asarray(occ.origin_mm, dtype=float), float(occ.voxel_mm)
    return Box(tuple(float(x) for x in o + np.array(lo) * v), tuple(float(x) for x in o + np.array(hi) * v))


def largest_box(occ: volumes.Occupancy) -> Box | None:
    """The box of largest volume spanning feasible voxel centres of ``occ`` (unverified), or None."""
    found = largest_true_box(occ.grid)
    return None if found is None else _box_of_indices(occ, *found)


def largest_cube(occ: volumes.Occupancy) -> Box | None:
    """The cube of largest edge spanning feasible voxel centres of ``occ`` (unverified), or None (edge 0 included)."""
    found = largest_true_cube(occ.grid)
    if found is None:
        return None
    lo, n = found
    return _box_of_indices(occ, lo, [c + n - 1 for c in lo])


# -- the multibody verdict at tool-tip points ------------------------------------------


def verdict_at_tool_tips(
    checker: Checker, tips_mm, tool_mm: float, collisions: str = "coal", ignore=()
) -> tuple[np.ndarray, dict[str, int]]:
    """The full multibody verdict at tool-tip points (N, 3), mm, machine frame.

    Each point is mapped to slider strokes by the machine's inverse kinematics
    (:func:`verne_mb.kinematics.inverse.strokes_and_starts`, tool tip at
    ``l_p1 + l_u`` below P), the strokes are solved on the multibody model
    from the pose they were found at (:func:`verne_mb.verdict.checker.solve_batch`) and judged
    (:func:`verne_mb.verdict.checker.judge_batch`) with the tool of ``tool_mm``;
    the tool tip of the solved pose must lie within :data:`TIP_TOL_MM` of the
    point (the solve starts at the pose the inverse kinematics found: this
    catches a solve that drifts to another pose of the same strokes).

    Returns:
        (feasible (N,), counts): counts of the failing points per cause:
        ``unreachable`` (no working-mode strokes), ``tip_mismatch``, and each
        violated constraint's name (a point may count under several).
    """
    tips = np.asarray(tips_mm, dtype=float).reshape(-1, 3)
    names = constraint_names(collisions)
    keep = np.array([n not in ignore for n in names])
    rho, q0, ok = inverse.strokes_and_starts(checker.machine, tips, checker.machine.params.l_p1 + tool_mm)
    feasible = np.zeros(len(tips), dtype=bool)
    counts: dict[str, int] = {"unreachable": int((~ok).sum()), "tip_mismatch": 0}
    idx = np.flatnonzero(ok)
    for s in range(0, len(idx), _BATCH):
        part = idx[s : s + _BATCH]
        bv = judge_batch(checker, solve_batch(checker, rho[part], q0[part]), tool_mm, collisions)
        with np.errstate(invalid="ignore"):
            reached = np.linalg.norm(bv.tool_tip - tips[part], axis=1) <= TIP_TOL_MM
        closed = bv.state.closed
        good = closed & ~bv.violated[:, keep].any(axis=1)
        counts["tip_mismatch"] += int((good & ~reached).sum())
        counts["unreachable"] += int((~closed).sum())
        for k in np.flatnonzero(keep):
            counts[names[k]] = counts.get(names[k], 0) + int((closed & bv.violated[:, k]).sum())
        feasible[part] = good & reached
    return feasible, {k: v for k, v in counts.items() if v}


@dataclass(frozen=True)
class TipVerdict:
    """The multibody verdict at tool-tip points of one tool length, interference model and ignored constraints.

    Calling it on points (N, 3), mm, machine frame, gives
    :func:`verdict_at_tool_tips` there: ``(feasible (N,), counts per cause)``.

    Attributes:
        checker: the multibody checker.
        tool_mm: the tool length l_u, mm.
        collisions: the interference model (``coal`` or ``paper``).
        ignore: constraints left out of feasibility.
    """

    checker: Checker
    tool_mm: float
    collisions: str = "coal"
    ignore: tuple[str, ...] = ()

    def __call__(self, tips_mm) -> tuple[np.ndarray, dict[str, int]]:
        """The verdict at tool-tip points (N, 3), mm."""
        return verdict_at_tool_tips(self.checker, tips_mm, self.tool_mm, self.collisions, self.ignore)


def _spaced(lo: float, hi: float, step: float) -> np.ndarray:
    """Evenly spaced coordinates from ``lo`` to ``hi`` (both included, at least two), at most ``step`` apart, mm."""
    return np.linspace(lo, hi, max(2, math.ceil((hi - lo) / step - 1e-9) + 1))


def _axis_indices(lo: int, hi: int, step: int) -> np.ndarray:
    """lo, hi and the multiples of ``step`` between: at most ``step`` apart, the same for every box.

    Anchored on the grid rather than on the box, so boxes that differ by a
    layer share most of their points (judged once).
    """
    return np.unique(np.r_[lo, np.arange(-(-lo // step) * step, hi + 1, step), hi])


def _lattice(face_axes, inner_axes) -> tuple[np.ndarray, np.ndarray]:
    """Points (M, 3) of a box: its faces on the fine coordinates, its inside on the coarse ones; face mask (M,).

    ``face_axes`` and ``inner_axes`` hold per axis the sorted coordinates
    (both from the box's lower end to its upper end, ends included).
    """
    faces = []
    for a in range(3):
        for end in (face_axes[a][0], face_axes[a][-1]):
            axes = [face_axes[b] if b != a else np.array([end]) for b in range(3)]
            faces.append(np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3))
    face = np.unique(np.concatenate(faces), axis=0)
    inner_axes = [c[(c > f[0]) & (c < f[-1])] for c, f in zip(inner_axes, face_axes)]
    inside = np.stack(np.meshgrid(*inner_axes, indexing="ij"), -1).reshape(-1, 3)
    return np.concatenate([face, inside]), np.r_[np.ones(len(face), bool), np.zeros(len(inside), bool)]


#: The keys of a verification's JSON (``docs/usable.md``), in their order: attributes of :class:`Verification`.
VERIFICATION_KEYS = (
    "ok",
    "face_points",
    "interior_points",
    "failed_face",
    "failed_interior",
    "causes",
    "face_step_mm",
    "interior_step_mm",
)


@dataclass(frozen=True)
class Verification:
    """The multibody verdict on a lattice of tool-tip points over a box.

    Attributes:
        face_points: points on the six faces (spacing at most ``face_step_mm``).
        interior_points: points strictly inside (spacing at most ``interior_step_mm``).
        failed_face: face points that fail the verdict.
        failed_interior: interior points that fail.
        causes: failing points per cause (see :func:`verdict_at_tool_tips`).
        face_step_mm: largest spacing on the faces, mm.
        interior_step_mm: largest spacing inside, mm.
        failed_mm: the failing points (K, 3), mm (not in :meth:`as_dict`).
    """

    face_points: int
    interior_points: int
    failed_face: int
    failed_interior: int
    causes: dict[str, int]
    face_step_mm: float
    interior_step_mm: float
    failed_mm: np.ndarray = field(repr=False, default_factory=lambda: np.zeros((0, 3)))

    @property
    def ok(self) -> bool:
        """Every verification point is feasible."""
        return self.failed_face == 0 and self.failed_interior == 0

    def as_dict(self) -> dict:
        """Counts and steps, for JSON: the attributes named in :data:`VERIFICATION_KEYS` (``causes`` a copy)."""
        out = {k: getattr(self, k) for k in VERIFICATION_KEYS}
        out["causes"] = dict(self.causes)
        return out


def verify(
    verdict: TipVerdict, box: Box, face_step_mm: float = FACE_STEP_MM, interior_step_mm: float = INTERIOR_STEP_MM
) -> Verification:
    """Judge a lattice of tool-tip points over ``box`` on the multibody model (any box, mm).

    Per axis the points are evenly spaced from one face to the other, at most
    ``face_step_mm`` apart on the faces and ``interior_step_mm`` inside, and
    judged by ``verdict``.
    """
    pts, on_face = _lattice(
        [_spaced(box.min_mm[a], box.max_mm[a], face_step_mm) for a in range(3)],
        [_spaced(box.min_mm[a], box.max_mm[a], interior_step_mm) for a in range(3)],
    )
    feasible, causes = verdict(pts)
    return Verification(
        int(on_face.sum()),
        int((~on_face).sum()),
        int((on_face & ~feasible).sum()),
        int((~on_face & ~feasible).sum()),
        causes,
        float(face_step_mm),
        float(interior_step_mm),
        pts[~feasible],
    )


# -- search and verification together ---------------------------------------------


@dataclass(frozen=True)
class Usable:
    """A verified largest box or cube of one tool length.

    Attributes:
        kind: ``"box"`` or ``"cube"``.
        tool_mm: the tool length l_u, mm.
        voxel_mm: the voxel size of the search, mm.
        box: the result (None when the workspace holds no box of positive volume).
        verification: the multibody verdict on its lattice (None with ``box``).
        first: the box the occupancy alone gave, before any correction.
        rounds: searches run after a failed verification.
        grown_layers: voxel layers added to the box found, each accepted whole by the multibody verdict.
        rejected_points: points the occupancy had feasible and the multibody verdict did not.
        rejected_causes: those points per cause (see :func:`verdict_at_tool_tips`).
        judged_points: points judged on the multibody model in all.
        verified: the final box passed (False if :data:`MAX_ROUNDS` was reached).
        search_s: time in the searches, s.
        verify_s: time in the multibody verdicts, s.
        beyond_faces: what bounds the box: per face (``x-`` ... ``z+``) the verdict one voxel beyond it
            (:func:`beyond_faces`); None for the cube or without a box.
    """

    kind: str
    tool_mm: float
    voxel_mm: float
    box: Box | None
    verification: Verification | None
    first: Box | None
    rounds: int
    grown_layers: int
    rejected_points: int
    rejected_causes: dict[str, int]
    judged_points: int
    verified: bool
    search_s: float
    verify_s: float
    beyond_faces: dict[str, dict] | None = None

    @property
    def edge_mm(self) -> float | None:
        """The cube's edge (the smallest edge of a box), mm."""
        return None if self.box is None else float(min(self.box.size_mm))

    def as_dict(self) -> dict:
        """The ``largest_box`` / ``largest_cube`` object of report.json (mm, m^3, s)."""
        out: dict = {"kind": self.kind, "tool_mm": self.tool_mm, "voxel_mm": self.voxel_mm}
        out.update(self.box.as_dict() if self.box is not None else {"volume_m3": 0.0})
        if self.kind == "cube":
            out["edge_mm"] = self.edge_mm if self.box is not None else 0.0
        out.update(
            {
                "verified": self.verified,
                "verification": None if self.verification is None else self.verification.as_dict(),
                "occupancy_only": None if self.first is None else self.first.as_dict(),
                "rounds": self.rounds,
                "grown_layers": self.grown_layers,
                "rejected_points": self.rejected_points,
                "rejected_causes": dict(self.rejected_causes),
                "judged_points": self.judged_points,
                "search_s": self.search_s,
                "verify_s": self.verify_s,
            }
        )
        if self.beyond_faces is not None:
            out["beyond_faces"] = self.beyond_faces
        return out


def _search(grid: np.ndarray, kind: str):
    if kind == "box":
        return largest_true_box(grid)
    found = largest_true_cube(grid)
    if found is None or found[1] < 2:
        return None
    lo, n = found
    return lo, tuple(c + n - 1 for c in lo)


class _Judged:
    """The verdicts known per voxel centre of an occupancy (0 unknown, 1 feasible, -1 not)."""

    def __init__(self, verdict: TipVerdict, occ: volumes.Occupancy):
        self.verdict, self.occ, self.tool_mm = verdict, occ, float(verdict.tool_mm)
        self.state = np.zeros(occ.grid.shape, dtype=np.int8)
        self.grid = occ.grid.copy()
        self.causes: dict[str, int] = {}
        self.judged = 0
        self.rejected = 0
        self.seconds = 0.0

    def all_feasible(self, ijk: np.ndarray) -> bool:
        """Every voxel centre of ``ijk`` (M, 3) is feasible: the unknown ones judged in batches up to a failure."""
        state = self.state[tuple(ijk.T)]
        if (state < 0).any():
            return False
        todo = ijk[state == 0]
        todo = todo[np.random.default_rng(len(todo)).permutation(len(todo))]  # a failure shows early
        for s in range(0, len(todo), _PROBE):
            if not self.judge(todo[s : s + _PROBE]).all():
                return False
        return True

    def judge(self, ijk: np.ndarray) -> np.ndarray:
        """Feasible (M,) of voxel centres ``ijk`` (M, 3), judging only the unknown ones."""
        key = tuple(ijk.T)
        todo = np.flatnonzero(self.state[key] == 0)
        if len(todo):
            t0 = time.perf_counter()
            pts = self.occ.origin_mm + ijk[todo] * self.occ.voxel_mm
            feasible, causes = self.verdict(pts)
            self.state[tuple(ijk[todo].T)] = np.where(feasible, 1, -1)
            self.judged += len(todo)
            self.rejected += int((~feasible).sum())
            for k, v in causes.items():
                self.causes[k] = self.causes.get(k, 0) + v
            self.seconds += time.perf_counter() - t0
        return self.state[key] == 1


def _grown_candidates(lo, hi, kind: str, shape) -> list[tuple[tuple, tuple]]:
    """Boxes one voxel larger than ``lo..hi`` within a grid of ``shape``, largest gain first.

    A box grows by one layer on one of its six faces; a cube by one layer on
    three faces, one per axis (eight ways), so that it stays a cube.
    """
    out = []
    if kind == "box":
        sides = [(a, s) for a in range(3) for s in (-1, 1)]
        moves = [[(a, s)] for a, s in sides]
    else:
        moves = [list(zip(range(3), signs)) for signs in itertools.product((-1, 1), repeat=3)]
    for move in moves:
        lo2, hi2 = list(lo), list(hi)
        for a, s in move:
            if s < 0:
                lo2[a] -= 1
            else:
                hi2[a] += 1
        if min(lo2) >= 0 and all(h < n for h, n in zip(hi2, shape)):
            out.append((tuple(lo2), tuple(hi2)))
    return sorted(out, key=lambda b: -_measure(*b, 1))


def _new_voxels(lo, hi, lo2, hi2) -> np.ndarray:
    """Indices (M, 3) of the voxels of box ``lo2..hi2`` outside box ``lo..hi`` (inclusive bounds), in C order."""
    axes = [np.arange(a, b + 1) for a, b in zip(lo2, hi2)]
    within = [(ax >= l) & (ax <= h) for ax, l, h in zip(axes, lo, hi)]
    inside = within[0][:, None, None] & within[1][None, :, None] & within[2][None, None, :]
    outside = np.flatnonzero(~inside.ravel())
    return np.stack(np.unravel_index(outside, inside.shape), -1) + np.array(lo2)


def _verification_lattice(lo, hi, k_face: int, k_inner: int) -> tuple[np.ndarray, np.ndarray]:
    """The voxels (M, 3) verifying box ``lo..hi`` (indices): every ``k_face``-th on its faces, ``k_inner``-th inside.

    Returns:
        ``(ijk, on_face)``: the voxel indices and whether each lies on a face.
    """
    return _lattice(
        [_axis_indices(lo[a], hi[a], k_face) for a in range(3)],
        [_axis_indices(lo[a], hi[a], k_inner) for a in range(3)],
    )


def _grow_by_verified_layers(judged: _Judged, lo, hi, kind: str, k_face: int) -> tuple:
    """Grow box ``lo..hi`` (voxel indices) one layer at a time while the verdict accepts the whole layer.

    A new layer is judged on the grown box's face lattice (every ``k_face``-th voxel), as a face of it
    would be; an accepted layer is marked inside ``judged.grid``.

    Returns:
        ``(lo, hi, layers)``: the grown box and the number of layers added.
    """
    layers = 0
    grew = True
    while grew:
        grew = False
        for lo2, hi2 in _grown_candidates(lo, hi, kind, judged.grid.shape):
            layer = _new_voxels(lo, hi, lo2, hi2)
            on_lattice = np.ones(len(layer), dtype=bool)
            for a in range(3):
                on_lattice &= np.isin(layer[:, a], _axis_indices(lo2[a], hi2[a], k_face))
            if judged.all_feasible(layer[on_lattice]):
                judged.grid[tuple(layer.T)] = True
                lo, hi, grew = lo2, hi2, True
                layers += 1
                break
    return lo, hi, layers


def _verification_of(occ, ijk: np.ndarray, on_face: np.ndarray, feasible: np.ndarray, k_face: int, k_inner: int):
    """The :class:`Verification` of a box from its lattice ``ijk`` (voxel indices) and the verdict there.

    The spacings are ``k_face`` and ``k_inner`` voxels of ``occ`` (mm in the result), the failing points in mm.
    """
    v = float(occ.voxel_mm)
    bad = ~feasible
    return Verification(
        int(on_face.sum()),
        int((~on_face).sum()),
        int((on_face & bad).sum()),
        int((~on_face & bad).sum()),
        {},
        k_face * v,
        k_inner * v,
        occ.origin_mm + ijk[bad] * v,
    )


def _verified_search(judged: _Judged, kind: str, face_step_mm: float, interior_step_mm: float) -> Usable:
    """Search, verify, drop what fails, grow by verified layers; see :func:`usable_volume`."""
    occ = judged.occ
    v = float(occ.voxel_mm)
    k_face = max(1, int(math.floor(face_step_mm / v + 1e-9)))
    k_inner = max(1, int(math.floor(interior_step_mm / v + 1e-9)))
    search_s, verify_s0, judged0, rejected0 = 0.0, judged.seconds, judged.judged, judged.rejected
    causes0 = dict(judged.causes)
    first, rounds, grown = None, 0, 0
    while True:
        t0 = time.perf_counter()
        found = _search(judged.grid, kind)
        search_s += time.perf_counter() - t0
        if found is None:
            box, verification, ok = None, None, True
            break
        lo, hi = found
        first = first or _box_of_indices(occ, lo, hi)
        for attempt in ("found", "grown"):
            ijk, on_face = _verification_lattice(lo, hi, k_face, k_inner)
            feasible = judged.judge(ijk)
            ok = bool(feasible.all())
            if not ok or attempt == "grown":
                break
            # the occupancy may be pessimistic near the boundary: add every layer the verdict accepts whole
            lo, hi, layers = _grow_by_verified_layers(judged, lo, hi, kind, k_face)
            grown += layers
        box = _box_of_indices(occ, lo, hi)
        if ok or rounds >= MAX_ROUNDS:
            verification = _verification_of(occ, ijk, on_face, feasible, k_face, k_inner)
            break
        judged.grid[tuple(ijk[~feasible].T)] = False
        rounds += 1
    causes = {k: n - causes0.get(k, 0) for k, n in judged.causes.items() if n > causes0.get(k, 0)}
    return Usable(
        kind,
        judged.tool_mm,
        v,
        box,
        verification,
        first,
        rounds,
        grown,
        judged.rejected - rejected0,
        causes,
        judged.judged - judged0,
        ok,
        search_s,
        judged.seconds - verify_s0,
    )


def usable_volume(
    checker: Checker,
    occ: volumes.Occupancy,
    tool_mm: float,
    collisions: str = "coal",
    ignore=(),
    face_step_mm: float = FACE_STEP_MM,
    interior_step_mm: float = INTERIOR_STEP_MM,
) -> dict[str, Usable]:
    """The verified largest box and cube in the tool-tip occupancy ``occ`` of one tool length.

    Search the grid, verify the box, drop the voxels that fail and search
    again until a box passes; then grow it by the layers the verdict accepts
    (greedy: the layer of largest gain first) and verify the grown box. The
    box and the cube share the verdicts and the corrected grid: a voxel
    found infeasible (or feasible) while verifying the box is so for the
    cube's search too. Verification points are voxel centres, on the faces
    at most ``floor(face_step_mm / voxel)`` voxels apart (at least every
    voxel) and inside at most ``floor(interior_step_mm / voxel)``, on a
    lattice anchored on the grid, so that boxes a layer apart share their
    points. The causes of the points rejected on the way are in
    ``rejected_causes`` (the final verification's ``causes`` stay empty).

    Returns:
        ``{"largest_box": Usable, "largest_cube": Usable}``.
    """
    verdict = TipVerdict(checker, float(tool_mm), collisions, tuple(ignore))
    judged = _Judged(verdict, occ)
    box = _verified_search(judged, "box", face_step_mm, interior_step_mm)
    if box.box is not None:
        box = replace(box, beyond_faces=beyond_faces(verdict, box.box, float(occ.voxel_mm)))
    cube = _verified_search(judged, "cube", face_step_mm, interior_step_mm)
    return {"largest_box": box, "largest_cube": cube}


#: Largest spacing (mm) of the points judged one voxel beyond each face of the usable box (what binds it).
BEYOND_STEP_MM = 20.0
#: The faces of a box: the lower (-) and upper (+) face along each machine axis (z down: z+ is the lower face).
FACES = ("x-", "x+", "y-", "y+", "z-", "z+")


def beyond_faces(verdict: TipVerdict, box: Box, voxel_mm: float, step_mm: float = BEYOND_STEP_MM) -> dict[str, dict]:
    """What bounds a box: the full multibody verdict on a lattice one voxel beyond each of its six faces.

    Args:
        verdict: the verdict at tool-tip points (tool length, interference model, ignored constraints).
        box: the box (corners in mm, machine frame).
        voxel_mm: how far beyond each face the lattice lies, mm.
        step_mm: largest spacing of the lattice on each face, mm.

    Returns:
        ``{face: {"points", "infeasible", "causes"}}`` per face of :data:`FACES`:
        the points judged, those infeasible, and those per cause
        (:func:`verdict_at_tool_tips`).
    """
    lo, hi = np.asarray(box.min_mm, dtype=float), np.asarray(box.max_mm, dtype=float)
    out = {}
    for face in FACES:
        a, upper = "xyz".index(face[0]), face[1] == "+"
        axes = [np.linspace(lo[b], hi[b], max(2, math.ceil((hi[b] - lo[b]) / step_mm) + 1)) for b in range(3)]
        axes[a] = np.array([hi[a] + voxel_mm if upper else lo[a] - voxel_mm])
        points = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        feasible, counts = verdict(points)
        out[face] = {"points": len(points), "infeasible": int((~feasible).sum()), "causes": counts}
    return out


def of_run(
    p,
    run_dir,
    voxel_mm: float = 5.0,
    tools=None,
    checker: Checker | None = None,
    face_step_mm: float = FACE_STEP_MM,
    interior_step_mm: float = INTERIOR_STEP_MM,
) -> dict[float, dict[str, Usable]]:
    """The verified largest box and cube per tool length of a ``verne-mb sample`` run directory.

    The tool-tip occupancy of each tool length is built at ``voxel_mm``
    (:func:`verne_mb.workspace.volumes.occupancy`, at most 5 mm for the
    usable volume's figures), with the run's interference model and ignored
    constraints; see :func:`usable_volume`.

    Args:
        p: the model the run was made with.
        run_dir: the run's output directory.
        voxel_mm: voxel size, mm.
        tools: tool lengths (mm) to do, among the run's (default: all).
        checker: the multibody checker of ``p`` (built if not given).
        face_step_mm: largest spacing of the face points, mm.
        interior_step_mm: largest spacing of the interior points, mm.

    Returns:
        ``{tool_mm: {"largest_box": Usable, "largest_cube": Usable}}``.
    """
    from verne_mb.kinematics import closure
    from verne_mb.workspace import sampling

    volumes.check_voxel(voxel_mm)
    run_dir = Path(run_dir)
    sig = json.loads((run_dir / "run.json").read_text(encoding="utf-8"))
    plan = sampling.Plan(**{**{"step_mm": math.nan, "n_per_axis": 0}, **sig["plan"]})
    collisions, ignore, run_tools = sig["collisions"], tuple(sig["ignore"]), [float(t) for t in sig["tools_mm"]]
    names = constraint_names(collisions)
    data = sampling.load(run_dir)
    checker = checker or Checker(closure.build(p))
    out = {}
    for t, tool in enumerate(run_tools):
        if tools is not None and tool not in [float(x) for x in tools]:
            continue
        feasible = volumes.feasible_mask(data, t, names, ignore)
        occ = volumes.occupancy(p, plan, data, feasible, "U", p.l_p1 + tool, voxel_mm)
        out[tool] = usable_volume(checker, occ, tool, collisions, ignore, face_step_mm, interior_step_mm)
    return out

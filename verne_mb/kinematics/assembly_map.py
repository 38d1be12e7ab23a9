"""The assembly map: the home branch decided on a coarse grid of the stroke box, for seeding every sample.

Sampling (:mod:`verne_mb.workspace.sampling`) builds it once per run and
the checker (:mod:`verne_mb.verdict.checker`) seeds each sample from its
nearest assembled node. Sliders in mm, configurations in Pinocchio's m and rad.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from verne_mb.kinematics.continuation import Reached, continue_to, newton_at
from verne_mb.kinematics.seeds import closed_form_seed
from verne_mb.kinematics.status import STATUSES, UNASSEMBLABLE_REASONS
from verne_mb.model.machine import Machine

#: Node spacing of the assembly map (mm): the stroke box is cut into cubes of
#: about this size, whose centres are decided first (:class:`AssemblyMap`).
MAP_STEP_MM = 40.0
#: A sample is attempted only when an assembled map node lies within this
#: many map steps of it; beyond, it is ``unassemblable`` (``not_reached``)
#: at no cost.
REACH_STEPS = 1.5
#: The closed-form-seeded solution of a sample is taken as the continuation's
#: when it lies within this distance of the tangent prediction from the
#: nearest assembled node: (m, rad) per m of slider travel, plus
#: :data:`BRANCH_TOL_ABS`. Other assembly branches at the same strokes lie
#: hundreds of mm or tens of degrees away; elsewhere the continuation is run.
BRANCH_TOL_PER_M = 0.5
BRANCH_TOL_ABS = 1e-4


@dataclass(frozen=True)
class AssemblyMap:
    """The home branch decided on a coarse grid of the stroke box, for seeding every sample.

    Nodes are the centres of ``n`` cubes per slider over [rho_min, rho_max]
    (mm), in C order. A node is assembled (``status`` ``ok``) when

    1. Newton from the closed-form seed closes it in the working mode and it
       belongs to the 6-connected component of such nodes that holds the
       node nearest home (reached itself by continuation from the home
       configuration), or
    2. the continuation (:func:`continue_to`) from an assembled 6-neighbour
       reaches it, repeated until no node is added (neighbours in a fixed
       order, each pass using the nodes assembled before it: deterministic).

    Every other node keeps the status of its last failed continuation, or
    ``unassemblable`` / ``not_reached`` when no assembled neighbour was tried.

    Attributes:
        n: nodes per slider. rho_min, step_mm: the grid (mm).
        status: (n**3,) codes into :data:`STATUSES`. reason: (n**3,) codes
            into :data:`UNASSEMBLABLE_REASONS`.
        nodes: (M,) indices of the assembled nodes; q (M, nq) their
            configurations (m, rad); tangent (M, 18, 3) their d q_passive / d rho.
    """

    n: int
    rho_min: float
    step_mm: float
    status: np.ndarray
    reason: np.ndarray
    nodes: np.ndarray
    q: np.ndarray
    tangent: np.ndarray

    ARRAYS = ("status", "reason", "nodes", "q", "tangent")

    def rho_of(self, idx) -> np.ndarray:
        """Slider triples (k, 3), mm, of node indices ``idx`` (k,)."""
        ijk = np.stack(np.unravel_index(np.asarray(idx, dtype=np.int64), (self.n,) * 3), axis=-1)
        return self.rho_min + (ijk + 0.5) * self.step_mm

    @property
    def reach_mm(self) -> float:
        """Largest distance (mm) from an assembled node at which a sample is attempted."""
        return REACH_STEPS * self.step_mm

    def nearest(self, rho_mm) -> tuple[np.ndarray, np.ndarray]:
        """Distance (mm) to the nearest assembled node and its row in ``nodes``, for (k, 3) triples (mm).

        Ties are broken by the lower row (the k-d tree is built from the
        node rows in order), so the answer depends on the triple only.
        """
        if len(self.nodes) == 0:
            k = len(rho_mm)
            return np.full(k, np.inf), np.zeros(k, dtype=np.int64)
        d, row = self._tree.query(np.asarray(rho_mm, dtype=float))
        return d, row.astype(np.int64)

    @functools.cached_property
    def _tree(self):
        """The k-d tree of the assembled nodes' triples (built on first use)."""
        from scipy.spatial import cKDTree

        return cKDTree(self.rho_of(self.nodes))

    def node_at(self, rho_mm) -> np.ndarray:
        """Node index (k,) of triples (k, 3) that lie on a node (within 1e-9 mm), else -1."""
        rho = np.asarray(rho_mm, dtype=float)
        f = (rho - self.rho_min) / self.step_mm - 0.5
        ijk = np.rint(f)
        on = np.all((np.abs(f - ijk) * self.step_mm <= 1e-9) & (ijk >= 0) & (ijk < self.n), axis=1)
        idx = np.full(len(rho), -1, dtype=np.int64)
        if on.any():
            idx[on] = np.ravel_multi_index(ijk[on].astype(np.int64).T, (self.n,) * 3)
        return idx

    def arrays(self) -> dict[str, np.ndarray]:
        """The map as the arrays of an npz file (with ``grid`` = n, rho_min, step_mm)."""
        out = {k: getattr(self, k) for k in self.ARRAYS}
        out["grid"] = np.array([self.n, self.rho_min, self.step_mm])
        return out

    @classmethod
    def from_arrays(cls, a) -> AssemblyMap:
        """The map of :meth:`arrays`."""
        n, rho_min, step = (float(x) for x in a["grid"])
        return cls(int(n), rho_min, step, *(np.asarray(a[k]) for k in cls.ARRAYS))

    @classmethod
    def build(cls, machine: Machine, n: int | None = None) -> AssemblyMap:
        """Decide the nodes of an ``n``-per-slider grid (default: cubes of about :data:`MAP_STEP_MM`).

        Deterministic: the same machine and ``n`` give the same map.
        """
        p = machine.params
        span = p.rho_max - p.rho_min
        if n is None:
            n = max(1, math.ceil(span / MAP_STEP_MM - 1e-9))
        grid = cls(int(n), p.rho_min, span / n, *(np.zeros(0) for _ in cls.ARRAYS))
        work = _MapWork(machine, grid.rho_of(np.arange(n**3)), int(n))
        accepted = work.home_component()
        work.grow(accepted)
        nodes = np.flatnonzero(accepted)
        q = np.array([work.q_all[k] for k in nodes]).reshape(-1, machine.model.nq)
        tangent = np.array([work.t_all[k] for k in nodes]).reshape(-1, len(machine.passive_v), 3)
        return cls(int(n), p.rho_min, span / n, work.status, work.reason, nodes, q, tangent)


#: The six neighbours of a node, in the order they are tried.
_OFFSETS = ((-1, 0, 0), (1, 0, 0), (0, -1, 0), (0, 1, 0), (0, 0, -1), (0, 0, 1))


class _MapWork:
    """An :class:`AssemblyMap` under construction: the nodes' statuses, reasons, and solved q and tangents."""

    def __init__(self, machine: Machine, rho: np.ndarray, n: int):
        self.machine, self.rho, self.n = machine, rho, n
        total = n**3
        self.status = np.full(total, STATUSES.index("unassemblable"), dtype=np.uint8)
        self.reason = np.full(total, UNASSEMBLABLE_REASONS.index("not_reached"), dtype=np.uint8)
        self.q_all: dict[int, np.ndarray] = {}
        self.t_all: dict[int, np.ndarray] = {}

    def record(self, end: Reached, k: int) -> None:
        """Store the outcome ``end`` of node ``k``."""
        _record(end, k, self.status, self.reason, self.q_all, self.t_all)

    def home_component(self) -> np.ndarray:
        """Rule 1: the nodes closed from the closed-form seed, connected to the node nearest home (mask)."""
        from scipy import ndimage

        machine, rho, n = self.machine, self.rho, self.n
        total = n**3
        seeds, predicted = closed_form_seed(machine, rho)
        candidate = np.zeros(total, dtype=bool)
        for k in np.flatnonzero(predicted):
            end = newton_at(machine, rho[k], seeds[k])
            if end.status == "ok":
                candidate[k] = True
                self.q_all[k], self.t_all[k] = end.q, end.tangent
        # the node nearest home, reached from the home configuration
        home_rho = np.asarray(machine.params.home_rho, dtype=float)
        k_home = int(np.argmin(np.linalg.norm(rho - home_rho, axis=1)))
        home = machine.home_q if machine.home_q is not None else machine.neutral()
        _, J = machine.residual_and_jacobian(home)
        T_home = np.linalg.solve(J[:, machine.passive_v], -J[:, machine.rho_v])
        end = continue_to(machine, home, T_home, rho[k_home])
        self.record(end, k_home)
        if end.status == "ok":
            candidate[k_home] = True
        accepted = np.zeros(total, dtype=bool)
        if candidate[k_home]:
            labels, _ = ndimage.label(candidate.reshape((n,) * 3))
            accepted = labels.ravel() == labels.ravel()[k_home]
        for k in np.flatnonzero(candidate & ~accepted):  # assembled, but not (yet) known connected to home
            self.q_all.pop(k), self.t_all.pop(k)
        self.status[accepted] = STATUSES.index("ok")
        self.reason[accepted] = 0
        return accepted

    def grow(self, accepted: np.ndarray) -> None:
        """Rule 2: continuation into the neighbours, pass after pass, until no node is added (``accepted`` in place)."""
        n, total = self.n, self.n**3
        shape = (n,) * 3
        tried = np.zeros((total, 6), dtype=bool)  # (node, direction of the neighbour tried from)
        ijk = np.stack(np.unravel_index(np.arange(total), shape), axis=1)
        added = True
        while added:
            sources = accepted.copy()
            added = False
            for k in np.flatnonzero(~accepted & _has_accepted_neighbour(sources.reshape(shape)).ravel()):
                for d, off in enumerate(_OFFSETS):
                    nb = ijk[k] + off
                    if tried[k, d] or np.any(nb < 0) or np.any(nb >= n):
                        continue
                    j = int(np.ravel_multi_index(tuple(nb), shape))
                    if not sources[j]:
                        continue
                    tried[k, d] = True
                    end = continue_to(self.machine, self.q_all[j], self.t_all[j], self.rho[k])
                    self.record(end, k)
                    if end.status == "ok":
                        accepted[k] = added = True
                        break


def _record(end: Reached, k: int, status, reason, q_all: dict, t_all: dict) -> None:
    """Store the outcome ``end`` of node ``k`` in the map under construction."""
    status[k] = STATUSES.index(end.status)
    reason[k] = UNASSEMBLABLE_REASONS.index(end.reason)
    if end.status == "ok":
        q_all[k], t_all[k] = end.q, end.tangent


def _has_accepted_neighbour(accepted: np.ndarray) -> np.ndarray:
    """(n, n, n) bool: some 6-neighbour of the node is accepted."""
    out = np.zeros_like(accepted)
    out[1:] |= accepted[:-1]
    out[:-1] |= accepted[1:]
    out[:, 1:] |= accepted[:, :-1]
    out[:, :-1] |= accepted[:, 1:]
    out[:, :, 1:] |= accepted[:, :, :-1]
    out[:, :, :-1] |= accepted[:, :, 1:]
    return out

"""The verdict of slider triples: every constraint of the registry, one pose or a batch.

The constraints themselves live in :mod:`verne_mb.verdict.constraints`; this
module solves the closures, reads off the solved multibody configurations
what the constraints look at (:class:`BatchState`) and applies the registry
to it (:func:`judge_batch`). The one-pose check (:meth:`Checker.check`) is
the batch of one, solved with the full cold solve, plus the margins of every
constraint and the singularity margins.

Everything is read off the solved multibody configuration: rod end points,
platform rotation, joint angles. Outputs in mm and degrees.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, fields

import numpy as np

from verne_mb.exceptions import InputError
from verne_mb.kinematics import closure
from verne_mb.kinematics.status import Reason, Status
from verne_mb.kinematics.working_mode import mode_reason, working_mode
from verne_mb.model.machine import Machine
from verne_mb.model.table import table_angles
from verne_mb.rotations import matrices_from_quaternions, rpy_from_matrices
from verne_mb.verdict import collision
from verne_mb.verdict.constraints import Situation, constraint_names, constraints_of
from verne_mb.verdict.limits import (
    JOINTS,
    GLKLimit,
    closure_frame_rotations,
    closure_frame_rotations_of,
    joint_angles_of_frames,
)

_MM = 1e-3


def _check_tool(tool_mm: float) -> None:
    if not tool_mm >= 0.0:
        raise InputError(f"a tool length cannot be negative, got {tool_mm:g} mm", parameter="tool_mm", value=tool_mm)


@dataclass(frozen=True)
class BatchState:
    """Many slider triples solved on the multibody model, with what every verdict reads off them (tool independent).

    Arrays over N samples.

    Attributes:
        rho: (N, 3) sliders, mm. q: (N, nq) configurations (seeds where not closed).
        closed: (N,) the closures hold (residual <= 1e-10 m) in the working mode.
        status: (N,) the solve's status. residual: (N,) largest closure distance, m.
        P_m: (N, 3) platform origin, m; R: (N, 3, 3) platform rotation.
        pose: (N, 6) x, y, z (mm), alpha, rot_y, rot_z (deg); NaN where not closed.
        rod_vec: (N, 6, 3) A_ij -> B_ij, m, world.
        joints: (N, 12, 2) delta, beta (deg); margins: (N, 12) GLK margins (deg),
            read off ``joints`` when first asked for (:attr:`margins`);
        inside: (N, 12) within the GLK limit; serial_margin: (N,) degrees.
        reason: (N,) why a sample is ``unassemblable``: codes of
            :class:`verne_mb.kinematics.status.Reason` (0 otherwise).
        glk: the ball joints' limit curve the margins are measured to.
        memo: a cache of what the verdicts derive from the batch and reuse,
            filled on first use, not part of the result: the coal hits of the
            tool-free bodies, (N,), keyed ``("base_hits", None)`` on the
            level table and ``("base_hits", bytes of the (N, 2) angles)``
            on a turned one; those of every pair with one tool length,
            ``("hits", l_u in mm, the same angles key)``.
    """

    rho: np.ndarray
    q: np.ndarray
    closed: np.ndarray
    status: np.ndarray
    residual: np.ndarray
    P_m: np.ndarray
    R: np.ndarray
    pose: np.ndarray
    rod_vec: np.ndarray
    joints: np.ndarray
    inside: np.ndarray
    serial_margin: np.ndarray
    reason: np.ndarray
    glk: GLKLimit = field(repr=False, compare=False)
    memo: dict = field(default_factory=dict, repr=False, compare=False)

    @functools.cached_property
    def margins(self) -> np.ndarray:
        """(N, 12) signed distance (deg) of each joint's (delta, beta) to the GLK limit curve; NaN where not closed.

        Positive inside. Computed on first use (a verdict reads only
        :attr:`inside`; sampling and the one-pose check read the margins).
        """
        margins = np.full(self.joints.shape[:2], np.nan)  # the limit is read where the pose exists
        closed = self.joints[self.closed]
        margins[self.closed] = self.glk.margin(closed[..., 0], closed[..., 1])
        return margins

    def take(self, idx: np.ndarray) -> BatchState:
        """The samples ``idx`` (indices or a mask) of the batch, with what the memo holds of them on the level table.

        The entries of a turned table are keyed by the whole batch's angles
        (the last element of their key), which the samples taken no longer
        match: they are left out.
        """
        arrays = {f.name: getattr(self, f.name)[idx] for f in fields(self) if f.name not in ("glk", "memo")}
        return BatchState(**arrays, glk=self.glk, memo={k: v[idx] for k, v in self.memo.items() if k[-1] is None})


@dataclass(frozen=True)
class BatchVerdict:
    """Verdicts of N slider triples.

    Attributes:
        state: the solved batch and its readings (:class:`BatchState`).
        tool_mm: the tool length l_u, mm.
        names: the constraint names, in the order of the columns of ``violated``.
        violated: (N, len(names)) bool, True where that constraint fails.
        tool_tip: (N, 3) U (mm), Eq. 17 with the solved rotation; NaN where not assembled.
        table_deg: (N, 2) the table's angles (A, C) each sample was judged at, degrees.
    """

    state: BatchState
    tool_mm: float
    names: tuple[str, ...]
    violated: np.ndarray
    tool_tip: np.ndarray
    table_deg: np.ndarray

    @property
    def feasible(self) -> np.ndarray:
        """(N,) bool: assembled and no constraint violated."""
        return self.state.closed & ~self.violated.any(axis=1)

    def violations(self, n: int) -> list[str]:
        """Names of the constraints sample ``n`` fails."""
        return [name for name, bad in zip(self.names, self.violated[n]) if bad]


@dataclass(frozen=True)
class Verdict:
    """Every constraint for one slider triple (mm, degrees).

    Attributes:
        fk: the multibody solve.
        tool_mm: tool length l_u, mm.
        collisions_model: ``"coal"`` or ``"paper"``.
        violations: names of the failing constraints, in registry order
            (all of them, not the first).
        margins: per constraint that has one, its signed margin and unit
            (positive inside), in registry order; empty when not assembled
            except for the stroke.
        tool_tip_mm: U = P + R (0, 0, l_p1 + l_u) (paper Eq. 17), world frame.
        joints: (12, 3) delta, beta, margin per joint, in the order of
            :data:`verne_mb.verdict.limits.JOINTS`.
        collisions: colliding body pairs (coal model only).
        min_distance_mm: smallest signed distance over the collision pairs (coal).
        closest_pair: the pair at ``min_distance_mm``.
        sigma_min: smallest singular value of the passive closure Jacobian
            (parallel-singularity margin; m per unit step).
        serial_margin_deg: smallest angle of a rod to the plane normal to
            its guideway (the horizontal); 0 is a serial singularity.
        table_deg: the table's angles (A, C) the pose was judged at, degrees
            (not in :meth:`as_dict`: the check's JSON is the level table's).
    """

    fk: closure.FKResult
    tool_mm: float
    collisions_model: str
    violations: list[str] = field(default_factory=list)
    margins: dict[str, tuple[float, str]] = field(default_factory=dict)
    tool_tip_mm: np.ndarray | None = None
    joints: np.ndarray | None = None
    collisions: list[tuple[str, str]] = field(default_factory=list)
    min_distance_mm: float = math.nan
    closest_pair: tuple[str, str] | None = None
    sigma_min: float = math.nan
    serial_margin_deg: float = math.nan
    table_deg: tuple[float, float] = (0.0, 0.0)

    @property
    def computed(self) -> bool:
        """The pose was computed (the closures hold in the working mode)."""
        return self.joints is not None

    @property
    def feasible(self) -> bool:
        """Computed and no constraint violated."""
        return self.computed and not self.violations

    def as_dict(self) -> dict:
        """The JSON object of ``verne-mb check`` (no non-finite number: None instead)."""

        def finite(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        out = {
            "status": self.fk.status,
            "feasible": self.feasible,
            "violations": list(self.violations),
            "pose": self.fk.pose.as_dict() if self.computed else None,
            "tool_tip_mm": None if self.tool_tip_mm is None else [float(v) for v in self.tool_tip_mm],
            "joints": None
            if self.joints is None
            else {
                name: {"delta_deg": float(d), "beta_deg": float(b), "margin_deg": float(mg)}
                for name, (d, b, mg) in zip(JOINTS, self.joints)
            },
            "collisions": [list(p) for p in self.collisions],
            "min_distance_mm": finite(self.min_distance_mm),
            "closest_pair": None if self.closest_pair is None else list(self.closest_pair),
            "margins": {name: {"value": finite(v), "unit": unit} for name, (v, unit) in self.margins.items()},
            "tool_mm": self.tool_mm,
            "collision_model": self.collisions_model,
            "rho_mm": [float(r) for r in self.fk.rho_mm],
            "sigma_min": finite(self.sigma_min),
            "serial_margin_deg": finite(self.serial_margin_deg),
        }
        if self.fk.message:
            out["message"] = self.fk.message
        return out


class Checker:
    """Judges slider triples on one machine; keeps a coal model per tool length."""

    def __init__(self, machine: Machine):
        self.machine = machine
        self.glk = GLKLimit.from_params(machine.params)
        self._coal: dict[tuple[float, str], collision.CollisionModel] = {}

    def collision_model(self, tool_mm: float) -> collision.CollisionModel:
        """The coal model with every body and pair, for a tool of ``tool_mm``."""
        key = (float(tool_mm), "all")
        if key not in self._coal:
            self._coal[key] = collision.build(self.machine, key[0])
        return self._coal[key]

    def tool_collision_model(self, tool_mm: float) -> collision.CollisionModel:
        """Only the pairs that involve the tool (the rest does not depend on it)."""
        key = (float(tool_mm), "tool")
        if key not in self._coal:
            self._coal[key] = collision.build(self.machine, key[0], only_with="tool")
        return self._coal[key]

    def collision_hits(self, state: BatchState, tool_mm: float, table_deg=None) -> np.ndarray:
        """(N,) True where some pair of the coal model collides (assembled samples only).

        ``table_deg``: the table's (A, C), degrees, one pair or (N, 2); None:
        level. The tool-free bodies are checked once per batch and table
        angles (kept in ``state.memo``), the tool's pairs once per tool length
        where no tool-free pair collides. A batch judged with a tool before
        any tool-free verdict was asked for is checked in one pass over every
        pair with that tool (kept too): a batch judged for one tool length
        pays one pass, not two, and one judged for several no more than a
        pass per tool length and one for the tool-free bodies.
        """
        ok = state.closed
        ac = table_angles(self.machine.params, table_deg, len(ok))
        angles = ac.tobytes() if np.any(ac) else None
        key, every = ("base_hits", angles), ("hits", float(tool_mm), angles)
        if tool_mm > 0.0 and (every in state.memo or key not in state.memo):
            if every not in state.memo:
                hits = np.zeros(len(ok), dtype=bool)
                hits[ok] = self.collision_model(tool_mm).any_collision_batch(self.machine, state.q[ok], ac[ok])
                state.memo[every] = hits
            return state.memo[every].copy()
        if key not in state.memo:
            hits = np.zeros(len(ok), dtype=bool)
            hits[ok] = self.collision_model(0.0).any_collision_batch(self.machine, state.q[ok], ac[ok])
            state.memo[key] = hits
        hit = state.memo[key].copy()
        if tool_mm > 0.0:  # the tool's pairs where no tool-free pair collides already
            free = ok & ~hit
            hit[free] = self.tool_collision_model(tool_mm).any_collision_batch(self.machine, state.q[free], ac[free])
        return hit

    def min_distances(self, state: BatchState, tool_mm: float, table_deg=None) -> np.ndarray:
        """(N,) smallest signed distance (mm) over the coal pairs, table at ``table_deg``; NaN where not assembled."""
        cm = self.collision_model(tool_mm)
        ac = table_angles(self.machine.params, table_deg, len(state.closed))
        out = np.full(len(state.closed), np.nan)
        for n in np.flatnonzero(state.closed):
            out[n] = cm.closest_pair(self.machine, state.q[n], ac[n])[0]
        return out

    def check_batch(
        self,
        rho_mm,
        tool_mm: float = 0.0,
        collisions: str = "coal",
        q0: np.ndarray | None = None,
        table_deg=None,
    ) -> BatchVerdict:
        """The verdicts of many slider triples (N, 3), mm, at once.

        Each sample starts from the closed-form predictor (or ``q0`` (N, nq)),
        its closure residual is evaluated on the multibody model and, where it
        exceeds the solver's stopping residual, solved by :func:`closure.solve`
        (see :func:`solve_batch`); then the registry judges them
        (:func:`judge_batch`), the table at ``table_deg`` ((A, C) degrees for
        all, or (N, 2); None: level). No margins beyond the joints' and the
        serial one.
        """
        constraint_names(collisions)
        _check_tool(tool_mm)
        ac = table_angles(self.machine.params, table_deg, len(np.asarray(rho_mm, dtype=float).reshape(-1, 3)))
        return judge_batch(self, solve_batch(self, rho_mm, q0), tool_mm, collisions, ac)

    def check(
        self,
        rho_mm,
        tool_mm: float = 0.0,
        collisions: str = "coal",
        q0: np.ndarray | None = None,
        margins: bool = True,
        table_deg=None,
    ) -> Verdict:
        """Every constraint at sliders ``rho_mm`` (mm) with a tool of ``tool_mm``.

        The batch of one, solved by the full cold solve (:func:`closure.solve`,
        walking from home where needed), then judged by the same registry as
        sampling.

        Args:
            rho_mm: rho1, rho2, rho3 in mm (outside the stroke is judged, not refused).
            tool_mm: tool length l_u, mm (>= 0).
            collisions: ``"coal"`` or ``"paper"``.
            q0: warm start for the closure solve.
            margins: also compute every constraint's margin, the singularity
                margin sigma_min and the coal minimum distance (costlier).
            table_deg: the table's angles (A, C), degrees; None: level
                (a model without ``[table]`` allows only the level table).
        """
        constraints_of(collisions)
        _check_tool(tool_mm)
        ac = table_angles(self.machine.params, table_deg, 1)
        fk = closure.solve(self.machine, rho_mm, q0, check_stroke=False, sigma=margins)
        rho = np.asarray(fk.rho_mm, dtype=float).reshape(1, 3)
        if fk.configuration is not None:
            at = fk.configuration
            Q = at.q.reshape(1, -1).copy()
            residual = np.array([at.closure_error_m()])
            R_rod, R_housing = closure_frame_rotations(at.hold())
        else:
            Q = self.machine.neutral().reshape(1, -1)
            residual = np.array([np.inf])
            R_rod = R_housing = np.full((6, 3, 3), np.nan)
        state = read_batch(self, rho, Q, np.array([fk.status], dtype="<U16"), residual, R_rod[None], R_housing[None])
        return _verdict_of_one(self, fk, judge_batch(self, state, tool_mm, collisions, ac), collisions, margins)


def _verdict_of_one(
    checker: Checker, fk: closure.FKResult, bv: BatchVerdict, collisions: str, margins: bool
) -> Verdict:
    """The :class:`Verdict` of a batch of one pose, judged (``bv``): its margins and collisions added."""
    state, tool_mm, ac = bv.state, bv.tool_mm, bv.table_deg
    table_deg = (float(ac[0, 0]), float(ac[0, 1]))
    closed = bool(state.closed[0])
    found: dict[str, tuple[float, str]] = {}
    if margins:
        situation = Situation(state, checker.machine.params, tool_mm, checker, ac)
        for c in constraints_of(collisions):
            if c.margin_unit is not None and (closed or not c.on_assembled):
                found[c.name] = (float(c.margin(situation)[0]), c.margin_unit)
    base = dict(violations=bv.violations(0), margins=found, table_deg=table_deg)
    if not closed:
        return Verdict(fk, tool_mm, collisions, **base)
    pairs, d_min, closest = [], math.nan, None
    if collisions == "coal":
        cm = checker.collision_model(tool_mm)
        pairs = cm.colliding_pairs(checker.machine, state.q[0], table_deg)
        if margins:
            d_min, closest = cm.closest_pair(checker.machine, state.q[0], table_deg)
    return Verdict(
        fk,
        tool_mm,
        collisions,
        **base,
        tool_tip_mm=bv.tool_tip[0],
        joints=np.c_[state.joints[0], state.margins[0]],
        collisions=pairs,
        min_distance_mm=d_min,
        closest_pair=closest,
        sigma_min=fk.sigma_min if margins else math.nan,
        serial_margin_deg=float(state.serial_margin[0]),
    )


def solve_batch(
    checker: Checker,
    rho_mm,
    q0: np.ndarray | None = None,
    *,
    max_iter: int = 50,
    seeds: closure.AssemblyMap | None = None,
) -> BatchState:
    """Solve and read N slider triples (N, 3), mm.

    Without ``seeds`` (the check of a few triples): each sample starts from the
    closed-form predictor (or ``q0``); its closure residual is evaluated on
    the multibody model and, where it exceeds the solver's stopping residual,
    solved by :func:`closure.solve` (up to ``max_iter`` steps, walking from
    home when that fails).

    With ``seeds`` (sampling), the home branch is followed from the nearest
    assembled node of the map (:meth:`closure.AssemblyMap.nearest`):

    * a triple on a node takes the node's decision;
    * a triple farther than ``seeds.reach_mm`` from every assembled node is
      ``unassemblable`` (``not_reached``) without any solve;
    * otherwise Newton from the closed-form seed, where the closed form has a
      pose, is kept when it closes in the working mode within the branch
      tolerance of the node's tangent prediction (the same branch); if not,
      and wherever the closed form has no pose, the continuation along the
      segment from the node (:func:`closure.continue_to`) decides.

    The closed form thus only seeds: no triple is rejected because it found
    no pose. Triples further outside the stroke than ``closure.STROKE_MARGIN``
    of it are ``out_of_stroke`` and not solved, as in the one-pose check.
    """
    m, p = checker.machine, checker.machine.params
    rho = np.asarray(rho_mm, dtype=float).reshape(-1, 3)
    N = len(rho)
    Q, predicted = _starts(m, rho, q0)
    status = np.full(N, "ok", dtype="<U16")
    reason = np.zeros(N, dtype=np.uint8)
    residual = np.full(N, np.inf)
    band = closure.STROKE_MARGIN * (p.rho_max - p.rho_min)  # beyond it, not solved (as closure.solve)
    far = ~np.all((rho >= p.rho_min - band) & (rho <= p.rho_max + band), axis=1)
    status[far] = "out_of_stroke"

    def keep(n: int, q: np.ndarray, err: float | None = None) -> None:
        """Keep sample ``n``, closed at ``q``; ``err``: its closure error (m) with the Machine's data at ``q``."""
        if err is None:
            err = float(m.closure_errors(m.residual(q)).max())
        Q[n] = q
        residual[n] = err

    if seeds is None:
        _solve_each(m, rho, Q, far, status, residual, max_iter, keep)
    else:
        dropped = _follow_branch(m, seeds, rho, Q, predicted, far, status, reason, keep)
        residual[dropped] = np.inf  # kept by the shortcut, then not reached by the continuation
    solved = np.isfinite(residual)
    R_rod = np.full((N, 6, 3, 3), np.nan)
    R_housing = np.full((N, 6, 3, 3), np.nan)
    R_rod[solved], R_housing[solved] = closure_frame_rotations_of(m, Q[solved])
    return read_batch(checker, rho, Q, status, residual, R_rod, R_housing, reason)


def _starts(m: Machine, rho: np.ndarray, q0: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Where each solve of ``rho`` (N, 3), mm, starts: (Q (N, nq), predicted (N,)), the sliders set.

    The closed-form predictor (``predicted``: it found a pose), or ``q0``.
    """
    if q0 is None:
        Q, predicted = closure.closed_form_seed(m, rho)
    else:
        predicted = np.ones(len(rho), dtype=bool)
        Q = np.array(q0, dtype=float)
    Q[:, m.rho_q] = rho * _MM
    return Q, predicted


def _solve_each(m: Machine, rho, Q, far, status, residual, max_iter, keep) -> None:
    """The full solve of every triple from its start in ``Q``; ``keep`` the closed ones.

    A start whose closure residual on the model is already within the
    solver's stopping residual is closed as it stands (its closure error,
    m, written to ``residual``); every other is solved by :func:`closure.solve`.
    """
    todo = np.flatnonzero(~far)
    closed, err = _closed_as_they_stand(m, Q[todo])
    residual[todo[closed]] = err
    for n in todo[~closed]:  # the predictor is not close enough: solve on the model
        res = closure.solve(m, rho[n], Q[n], check_stroke=False, sigma=False, max_iter=max_iter)
        status[n] = res.status
        if res.residual_m <= closure.TOL:
            keep(n, res.q)


def _closed_as_they_stand(m: Machine, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Which configurations ``Q`` (k, nq) close within the solver's stopping residual, and their closure errors.

    The residual of each on the model (:meth:`Machine.residuals`), tested as
    Newton's first test (:data:`closure.TOL_STOP`): ``r @ r <= TOL_STOP**2``,
    decided for all rows at once and, for the rows within a relative 1e-12
    of the bound (where the batched sum of squares could round the other
    way), by ``r @ r`` itself. Returns (closed (k,), the largest closure
    distance (m) of each closed one).
    """
    r = m.residuals(Q)
    stop2 = closure.TOL_STOP**2
    norm2 = np.einsum("ij,ij->i", r, r)
    for n in np.flatnonzero(np.abs(norm2 - stop2) <= 1e-12 * stop2):
        norm2[n] = r[n] @ r[n]
    closed = norm2 <= stop2
    return closed, m.closure_errors(r[closed]).reshape(-1, len(m.constraints)).max(axis=1)


def _follow_branch(m: Machine, seeds: closure.AssemblyMap, rho, Q, predicted, far, status, reason, keep) -> np.ndarray:
    """Decide every triple from the assembly map ``seeds`` (see :func:`solve_batch`); ``keep`` the closed ones.

    Returns the (N,) samples kept by the closed-form shortcut and then
    handed to the continuation (the caller clears what they kept if the
    continuation fails).
    """
    dist, row = seeds.nearest(rho)
    on_node = seeds.node_at(rho)
    node_row = np.full(seeds.n**3, -1, dtype=np.int64)
    node_row[seeds.nodes] = np.arange(len(seeds.nodes))
    todo = ~far & (on_node < 0)
    for n in np.flatnonzero(~far & (on_node >= 0)):  # a node of the map: its decision
        k = on_node[n]
        status[n], reason[n] = Status.of_code(seeds.status[k]), seeds.reason[k]
        if node_row[k] >= 0:
            keep(n, m.with_rho(seeds.q[node_row[k]], rho[n] * _MM))
    lost = todo & ~(dist <= seeds.reach_mm)
    status[lost], reason[lost] = "unassemblable", Reason.NOT_REACHED.code
    todo &= ~lost
    # the closed-form seed, closed on the model, kept when on the node's branch: the seeds already closed
    # (residual within the stopping one) as they stand, the others by Newton (read_batch judges the mode)
    shortcut = np.zeros(len(rho), dtype=bool)
    seeded = np.flatnonzero(todo & predicted)
    closed, err = _closed_as_they_stand(m, Q[seeded])
    for n, e in zip(seeded[closed], err):
        keep(n, Q[n], float(e))
    shortcut[seeded[closed]] = True
    for n in seeded[~closed]:
        end = closure.newton_at(m, rho[n], Q[n], judge=False)
        if end.status == "ok":
            keep(n, end.q, end.residual_m)
            shortcut[n] = True
    same = _on_branch(m, seeds, row[shortcut], rho[shortcut], Q[shortcut], dist[shortcut])
    tried, kept = np.flatnonzero(shortcut)[~same], np.flatnonzero(shortcut)[same]
    todo &= ~shortcut
    todo[tried] = True
    for n in np.flatnonzero(todo):  # the continuation from the nearest assembled node
        end = closure.continue_to(m, seeds.q[row[n]], seeds.tangent[row[n]], rho[n])
        status[n], reason[n] = end.status, Reason(end.reason).code
        if end.status == "ok":
            keep(n, end.q, end.residual_m)
            shortcut[n] = False
    shortcut[kept] = False
    return shortcut


def _on_branch(m: Machine, seeds: closure.AssemblyMap, rows, rho, Q, dist) -> np.ndarray:
    """(k,) bool: the solved configurations ``Q`` (k, nq) lie on the branch of their nodes ``rows``.

    True where every passive coordinate is within ``closure.BRANCH_TOL_ABS
    + closure.BRANCH_TOL_PER_M * travel`` (m or rad) of the node's tangent
    prediction at ``rho`` (k, 3), mm; ``dist`` (k,) the travel, mm. First
    order, vectorised: the universal joints as angles, the platform as the
    offset of P and the rotation vector of R, both in the node's platform frame.
    """
    if len(rows) == 0:
        return np.zeros(0, dtype=bool)
    qn, T = seeds.q[rows], seeds.tangent[rows]
    drho = rho * _MM - qn[:, m.rho_q]
    step = np.einsum("kij,kj->ki", T, drho)  # predicted passive step (k, 18)
    uq = m.universal_q.ravel()
    uv = np.searchsorted(m.passive_v, [m.model.idx_vs[j] for j in _joint_ids(m, uq)])
    du = Q[:, uq] - qn[:, uq] - step[:, uv]
    gap = np.abs((du + np.pi) % (2 * np.pi) - np.pi).max(axis=1)
    pq = m.platform_q
    Rn = matrices_from_quaternions(qn[:, pq + 3 : pq + 7])
    R = matrices_from_quaternions(Q[:, pq + 3 : pq + 7])
    dP = np.einsum("kji,kj->ki", Rn, Q[:, pq : pq + 3] - qn[:, pq : pq + 3]) - step[:, m.platform_rows[:3]]
    Rrel = np.einsum("kji,kjl->kil", Rn, R)  # node frame to the solved one
    w = 0.5 * np.stack([Rrel[:, 2, 1] - Rrel[:, 1, 2], Rrel[:, 0, 2] - Rrel[:, 2, 0], Rrel[:, 1, 0] - Rrel[:, 0, 1]], 1)
    dw = w - step[:, m.platform_rows[3:]]
    gap = np.maximum(gap, np.maximum(np.abs(dP).max(axis=1), np.abs(dw).max(axis=1)))
    return gap <= closure.BRANCH_TOL_ABS + closure.BRANCH_TOL_PER_M * dist * _MM


def _joint_ids(m: Machine, q_indices) -> list[int]:
    """The joint ids owning configuration indices ``q_indices`` (one-coordinate joints)."""
    idx_qs = list(m.model.idx_qs)
    return [idx_qs.index(int(i)) for i in q_indices]


def read_batch(checker: Checker, rho, Q, status, residual, R_rod, R_housing, reason=None) -> BatchState:
    """What every constraint reads, off N solved configurations.

    Args:
        checker: the checker (machine and GLK limit).
        rho: (N, 3) sliders, mm.
        Q: (N, nq) configurations.
        status: (N,) solver statuses; ``ok`` rows that turn out not to be in
            the working mode become ``unassemblable``.
        residual: (N,) largest closure distance, m (inf where not solved).
        R_rod: (N, 6, 3, 3) world rotations of the rod tip frames at Q (NaN where not solved).
        R_housing: (N, 6, 3, 3) world rotations of the platform housing frames at Q.
        reason: (N,) the solver's own reasons of ``unassemblable`` samples
            (codes of :class:`verne_mb.kinematics.status.Reason`); where
            non-zero they replace the working-mode reason.
    """
    m = checker.machine
    # rods: A -> tip = R_rod @ l_k (the rod vector in tip-frame coordinates)
    rod_vec = np.einsum("nkij,kj->nki", R_rod, np.array(m._rod_local))
    P_m = Q[:, m.platform_q : m.platform_q + 3]
    R = matrices_from_quaternions(Q[:, m.platform_q + 3 : m.platform_q + 7])
    with np.errstate(invalid="ignore"):
        closed = (residual <= closure.TOL) & working_mode(rod_vec, R)
    status = status.copy()
    out_of_mode = (status == "ok") & ~closed
    status[out_of_mode] = "unassemblable"
    why = np.zeros(len(status), dtype=np.uint8)
    for n in np.flatnonzero(out_of_mode & (residual <= closure.TOL)):
        why[n] = Reason(mode_reason(rod_vec[n], R[n])).code
    if reason is not None:
        mine = (status == "unassemblable") & (reason > 0)
        why[mine] = reason[mine]
    nan = np.where(closed, 1.0, np.nan)
    alpha, rot_y, rot_z = rpy_from_matrices(R)
    pose = np.c_[P_m / _MM, np.degrees(alpha), np.degrees(rot_y), np.degrees(rot_z)] * nan[:, None]
    joints = joint_angles_of_frames(Q[:, m.universal_q], R_housing, R_rod) * nan[:, None, None]
    inside = np.zeros(joints.shape[:2], dtype=bool)
    inside[closed] = checker.glk.inside(joints[closed][..., 0], joints[closed][..., 1])
    with np.errstate(invalid="ignore"):
        u = rod_vec / np.linalg.norm(rod_vec, axis=-1)[..., None]
        serial = np.degrees(np.arcsin(np.clip(u[..., 2], -1.0, 1.0))).min(axis=1) * nan
    return BatchState(rho, Q, closed, status, residual, P_m, R, pose, rod_vec, joints, inside, serial, why, checker.glk)


def feasible_batch(
    checker: Checker, state: BatchState, tool_mm: float, collisions: str, ignore=(), table_deg=None
) -> np.ndarray:
    """(N,) where a solved batch is feasible with a tool of ``tool_mm`` (mm): closed, no constraint violated.

    The feasibility :func:`judge_batch` gives (closed and no constraint of
    ``collisions`` outside ``ignore`` violated), without the list of what
    fails: the costly constraints (:attr:`Constraint.costly`: coal) are
    judged last, on the samples every other constraint accepts only.
    ``table_deg`` as in :func:`judge_batch`.
    """
    constraints = [c for c in constraints_of(collisions) if c.name not in ignore]
    s = _situation(checker, state, tool_mm, table_deg)
    ok = state.closed.copy()
    for c in constraints:
        if not c.costly:
            ok &= ~c.violated(s)
    rows = np.flatnonzero(ok)
    costly = [c for c in constraints if c.costly]
    if costly and len(rows):
        sub = Situation(state.take(rows), s.params, s.tool_mm, checker, s.table_deg[rows])
        for c in costly:
            ok[rows] &= ~c.violated(sub)
    return ok


def judge_batch(checker: Checker, state: BatchState, tool_mm: float, collisions: str, table_deg=None) -> BatchVerdict:
    """Every constraint of the registry for a solved batch with a tool of ``tool_mm`` (mm).

    ``table_deg``: the table's angles (A, C), degrees, one pair for all or
    (N, 2); None: the level table (A = C = 0).
    """
    constraints = constraints_of(collisions)
    s = _situation(checker, state, tool_mm, table_deg)
    violated = np.column_stack([c.violated(s) for c in constraints])
    tool_tip = (state.P_m / _MM + state.R[:, :, 2] * s.d_pu_mm) * np.where(state.closed, 1.0, np.nan)[:, None]
    return BatchVerdict(state, float(tool_mm), tuple(c.name for c in constraints), violated, tool_tip, s.table_deg)


def _situation(checker: Checker, state: BatchState, tool_mm: float, table_deg) -> Situation:
    """What the constraints read of a solved batch: the tool ``tool_mm`` (mm, checked), the table at ``table_deg``."""
    _check_tool(tool_mm)
    ac = table_angles(checker.machine.params, table_deg, len(state.closed))
    return Situation(state, checker.machine.params, float(tool_mm), checker, ac)

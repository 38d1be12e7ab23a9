"""The per-pose verdict: every constraint of the spec for one slider triple.

Constraints (names fixed by ``shared/spec/verne-model.md``):

* ``stroke``: rho_min <= rho_i <= rho_max;
* ``assembly``: the closures solve (residual <= 1e-10 m) in the working mode;
* ``leg1_singularity``: cos(alpha) > r1 / R1 (paper Eq. 14);
* ``glk_base``, ``glk_platform``: the 12 joints within the INA GLK 3 limit;
* interference, one of two models:
  ``paper`` (section C as written): ``slider_leg`` (Eq. 7: x_B - x_A < 0 for
  rods 11, 12, > 0 for rods 21, 22, 31, 32), ``hood`` (9b:
  z_P > z_hood + l_p2 cos alpha), ``table`` (9a: z_P + d_pu cos alpha < z_table);
  ``coal``: ``collision``, the real shapes checked by coal.

Everything is read off the solved multibody configuration: rod end points,
platform rotation, joint angles. Outputs in mm and degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from verne_mb.exceptions import InputError
from verne_mb.kinematics import closure
from verne_mb.model.machine import Machine
from verne_mb.verdict import collision
from verne_mb.verdict.limits import JOINTS, GLKLimit, angles_of_direction, joint_angles

COMMON = ("stroke", "assembly", "leg1_singularity", "glk_base", "glk_platform")
INTERFERENCE = {"paper": ("slider_leg", "hood", "table"), "coal": ("collision",)}
_MM = 1e-3


def constraint_names(collisions: str) -> tuple[str, ...]:
    """All constraint names of an interference model, in report order."""
    if collisions not in INTERFERENCE:
        raise InputError(f"--collisions: expected 'coal' or 'paper', got {collisions!r}")
    return COMMON + INTERFERENCE[collisions]


@dataclass
class Verdict:
    """Every constraint for one slider triple (mm, degrees).

    Attributes:
        fk: the multibody solve.
        violations: names of the failing constraints, in the order of
            :func:`constraint_names` (all of them, not the first).
        tool_tip_mm: U = P + R (0, 0, l_p1 + l_u) (paper Eq. 17), world frame.
        joints: (12, 3) delta, beta, margin per joint, in the order of
            :data:`verne_mb.verdict.limits.JOINTS`.
        collisions: colliding body pairs (coal model only).
        min_distance_mm: smallest distance over the collision pairs (coal).
        sigma_min: smallest singular value of the passive closure Jacobian
            (parallel-singularity margin; m per unit step).
        serial_margin_deg: smallest angle of a rod to the plane normal to
            its guideway (the horizontal); 0 is a serial singularity.
    """

    fk: closure.FKResult
    tool_mm: float
    collisions_model: str
    violations: list[str] = field(default_factory=list)
    tool_tip_mm: np.ndarray | None = None
    joints: np.ndarray | None = None
    collisions: list[tuple[str, str]] = field(default_factory=list)
    min_distance_mm: float = math.nan
    sigma_min: float = math.nan
    serial_margin_deg: float = math.nan

    @property
    def computed(self) -> bool:
        """The pose was computed (the closures hold in the working mode)."""
        return self.joints is not None

    @property
    def feasible(self) -> bool:
        return self.computed and not self.violations

    def as_dict(self) -> dict:
        """The JSON object of ``verne-mb check``."""
        out = {
            "status": self.fk.status,
            "feasible": self.feasible,
            "violations": list(self.violations),
            "pose": self.fk.pose.as_dict() if self.computed else None,
            "tool_tip_mm": None if self.tool_tip_mm is None else [float(v) for v in self.tool_tip_mm],
            "joints": None if self.joints is None else {
                name: {"delta_deg": float(d), "beta_deg": float(b), "margin_deg": float(mg)}
                for name, (d, b, mg) in zip(JOINTS, self.joints)},
            "collisions": [list(p) for p in self.collisions],
            "min_distance_mm": None if math.isnan(self.min_distance_mm) else float(self.min_distance_mm),
            "tool_mm": self.tool_mm,
            "collision_model": self.collisions_model,
            "rho_mm": [float(r) for r in self.fk.rho_mm],
            "sigma_min": None if math.isnan(self.sigma_min) else float(self.sigma_min),
            "serial_margin_deg": (None if math.isnan(self.serial_margin_deg)
                                  else float(self.serial_margin_deg)),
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

    def check_batch(self, rho_mm, tool_mm: float = 0.0, collisions: str = "coal",
                    q0: np.ndarray | None = None) -> BatchVerdict:
        """The verdicts of many slider triples (N, 3), mm, at once.

        The same constraints as :meth:`check`, read off the same solved
        configurations, vectorised after the per-sample closure solves: each
        sample starts from the closed-form predictor (or ``q0`` (N, nq)),
        its closure residual is evaluated on the multibody model and, where
        it exceeds the solver's stopping residual, solved by :func:`closure.solve`.
        Collisions go through Pinocchio's batched coal check. No margins
        beyond the joints' and the serial one (see :meth:`check`)."""
        constraint_names(collisions)
        if not tool_mm >= 0.0:
            raise InputError(f"--tool: a tool length cannot be negative, got {tool_mm:g} mm")
        return judge_batch(self, solve_batch(self, rho_mm, q0), tool_mm, collisions)

    def check(self, rho_mm, tool_mm: float = 0.0, collisions: str = "coal",
              q0: np.ndarray | None = None, margins: bool = True) -> Verdict:
        """Every constraint at sliders ``rho_mm`` (mm) with a tool of ``tool_mm``.

        Args:
            rho_mm: rho1, rho2, rho3 in mm (outside the stroke is judged, not refused).
            tool_mm: tool length l_u, mm (>= 0).
            collisions: ``"coal"`` or ``"paper"``.
            q0: warm start for the closure solve.
            margins: also compute the singularity margins and the coal
                minimum distance (costlier).
        """
        names = constraint_names(collisions)
        if not tool_mm >= 0.0:
            raise InputError(f"--tool: a tool length cannot be negative, got {tool_mm:g} mm")
        m, p = self.machine, self.machine.params
        fk = closure.solve(m, rho_mm, q0, check_stroke=False, sigma=margins)
        v = Verdict(fk, float(tool_mm), collisions)
        failed: set[str] = set()
        if not all(p.rho_min <= r <= p.rho_max for r in fk.rho_mm):
            failed.add("stroke")
        closed = fk.q is not None and fk.residual_m <= closure.TOL and fk.working_mode
        if not closed:
            failed.add("assembly")
            v.violations = [n for n in names if n in failed]
            return v
        q = fk.q
        m.ensure_evaluated(q)  # frames current at q for the readings below
        P, R = m.platform_placement(q)
        alpha = math.radians(fk.pose.alpha_deg)
        d_pu = p.l_p1 + tool_mm
        v.tool_tip_mm = (P + R[:, 2] * d_pu * _MM) / _MM
        if not math.cos(alpha) > p.r1 / p.R1:
            failed.add("leg1_singularity")
        ang = joint_angles(m, q, evaluated=True)
        margin = self.glk.margin(ang[:, 0], ang[:, 1])
        v.joints = np.c_[ang, margin]
        inside = self.glk.inside(ang[:, 0], ang[:, 1])
        if not inside[:6].all():
            failed.add("glk_base")
        if not inside[6:].all():
            failed.add("glk_platform")
        A, B = m.rod_endpoints(q)
        u = (B - A) / np.linalg.norm(B - A, axis=1)[:, None]
        v.serial_margin_deg = float(np.degrees(np.arcsin(np.clip(u[:, 2], -1, 1))).min())
        if margins:
            v.sigma_min = fk.sigma_min
        if collisions == "paper":
            dx = (B[:, 0] - A[:, 0]) / _MM
            if not (np.all(dx[:2] < 0.0) and np.all(dx[2:] > 0.0)):
                failed.add("slider_leg")
            z = P[2] / _MM
            if not z > p.z_hood + p.l_p2 * math.cos(alpha):
                failed.add("hood")
            if not z + d_pu * math.cos(alpha) < p.z_table:
                failed.add("table")
        else:
            cm = self.collision_model(tool_mm)
            v.collisions, v.min_distance_mm = cm.check(m, q, distances=margins)
            if v.collisions:
                failed.add("collision")
        v.violations = [n for n in names if n in failed]
        return v


@dataclass
class BatchState:
    """Many slider triples solved on the multibody model, with what every
    verdict reads off them (tool independent). Arrays over N samples.

    Attributes:
        rho: (N, 3) sliders, mm. q: (N, nq) configurations (seeds where not closed).
        closed: (N,) the closures hold (residual <= 1e-10 m) in the working mode.
        status: (N,) the solve's status. residual: (N,) largest closure distance, m.
        P_m: (N, 3) platform origin, m; R: (N, 3, 3) platform rotation.
        pose: (N, 6) x, y, z (mm), alpha, rot_y, rot_z (deg); NaN where not closed.
        rod_vec: (N, 6, 3) A_ij -> B_ij, m, world.
        joints: (N, 12, 2) delta, beta (deg); margins: (N, 12) GLK margins (deg);
        inside: (N, 12) within the GLK limit; serial_margin: (N,) degrees.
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
    margins: np.ndarray
    inside: np.ndarray
    serial_margin: np.ndarray
    #: coal hits of the tool-free bodies, computed once for all tool lengths
    base_hits: np.ndarray | None = None


@dataclass
class BatchVerdict:
    """Verdicts of N slider triples (see :class:`BatchState` for the readings).

    Attributes:
        names: the constraint names, in the order of the columns of ``violated``.
        violated: (N, len(names)) bool, True where that constraint fails.
        tool_tip: (N, 3) U (mm), Eq. 17 with the solved rotation.
    """

    state: BatchState
    tool_mm: float
    names: tuple[str, ...]
    violated: np.ndarray
    tool_tip: np.ndarray

    def __getattr__(self, name):  # the readings: pose, joints, margins, closed, ...
        if name == "state":
            raise AttributeError(name)
        return getattr(self.state, name)

    @property
    def feasible(self) -> np.ndarray:
        return self.state.closed & ~self.violated.any(axis=1)

    def violations(self, n: int) -> list[str]:
        """Names of the constraints sample ``n`` fails."""
        return [name for name, bad in zip(self.names, self.violated[n]) if bad]


def solve_batch(checker: Checker, rho_mm, q0: np.ndarray | None = None, *,
                max_iter: int = 50, budget_iter: int | None = None) -> BatchState:
    """Solve and read N slider triples (N, 3), mm.

    Each sample starts from the closed-form predictor (or ``q0``); its closure
    residual is evaluated on the multibody model and, where it exceeds the
    solver's stopping residual, solved by :func:`closure.solve` (up to
    ``max_iter`` steps, walking from home when that fails). Where the
    predictor itself found no working-mode pose, ``budget_iter`` (if given)
    caps the multibody attempt instead (:func:`closure.capped_attempt`, that
    many Newton steps, no walk; status ``not_converged`` when it fails).
    Sampling uses it: over the stroke box a third of the triples cannot
    assemble, and the full fallback would dominate the run; a test checks
    that the full solve finds no assembly where the capped attempt fails.
    """
    from verne_mb.kinematics import analytic
    from verne_mb.kinematics.rotations import matrices_from_quaternions, rpy_from_matrices

    m, p = checker.machine, checker.machine.params
    rho = np.asarray(rho_mm, dtype=float).reshape(-1, 3)
    N = len(rho)
    if q0 is None:
        predicted = analytic.fk(rho, p)[1]
        Q = closure.analytic_seed(m, rho)
    else:
        predicted = np.ones(N, dtype=bool)
        Q = np.array(q0, dtype=float)
    Q[:, m.rho_q] = rho * _MM
    status = np.full(N, "ok", dtype="<U16")
    residual = np.full(N, np.inf)
    R_rod = np.full((N, 6, 3, 3), np.nan)
    R_housing = np.full((N, 6, 3, 3), np.nan)
    stop2 = closure.TOL_STOP**2
    cds = m.constraint_datas
    for n in range(N):
        q = Q[n]
        capped = budget_iter is not None and not predicted[n]
        r = None if capped else m.residual(q)
        if capped:
            status[n], q_end = closure.capped_attempt(m, rho[n], q, budget_iter)
            if status[n] != "ok":
                continue
            Q[n] = q_end
            r = m.residual(q_end)
        elif r @ r > stop2:  # the predictor is not close enough: solve on the model
            res = closure.solve(m, rho[n], q, check_stroke=False, sigma=False, max_iter=max_iter)
            status[n] = res.status
            if not (res.residual_m <= closure.TOL):
                continue
            Q[n] = res.q
            r = m.residual(res.q)
        residual[n] = np.sqrt((r.reshape(6, 3) ** 2).sum(axis=1)).max()
        for k, cd in enumerate(cds):
            R_rod[n, k] = cd.oMc1.rotation
            R_housing[n, k] = cd.oMc2.rotation
    closed = residual <= closure.TOL
    # rods: A -> tip = R_rod @ l_k (the rod vector in tip-frame coordinates)
    rod_vec = np.einsum("nkij,kj->nki", R_rod, np.array(m._rod_local))
    with np.errstate(invalid="ignore"):
        closed &= np.all(rod_vec[..., 2] > 0.0, axis=1)
    status[(status == "ok") & ~closed] = "unassemblable"
    nan = np.where(closed, 1.0, np.nan)
    P_m = Q[:, m.platform_q:m.platform_q + 3]
    R = matrices_from_quaternions(Q[:, m.platform_q + 3:m.platform_q + 7])
    alpha, rot_y, rot_z = rpy_from_matrices(R)
    pose = np.c_[P_m / _MM, np.degrees(alpha), np.degrees(rot_y), np.degrees(rot_z)] * nan[:, None]
    joints = np.empty((N, 12, 2))
    base = np.degrees(Q[:, m.universal_q])
    joints[:, :6] = (base + 180.0) % 360.0 - 180.0
    w = -np.einsum("nkji,nkj->nki", R_housing, R_rod[..., :, 2])
    joints[:, 6:, 0], joints[:, 6:, 1] = angles_of_direction(w)
    joints *= nan[:, None, None]
    glk = checker.glk
    margins = glk.margin(joints[..., 0], joints[..., 1])
    inside = glk.inside(joints[..., 0], joints[..., 1])
    with np.errstate(invalid="ignore"):
        u = rod_vec / np.linalg.norm(rod_vec, axis=-1)[..., None]
        serial = np.degrees(np.arcsin(np.clip(u[..., 2], -1.0, 1.0))).min(axis=1) * nan
    return BatchState(rho, Q, closed, status, residual, P_m, R, pose, rod_vec, joints, margins,
                      inside, serial)


def judge_batch(checker: Checker, state: BatchState, tool_mm: float, collisions: str) -> BatchVerdict:
    """Every constraint for a solved batch with a tool of ``tool_mm`` (mm)."""
    names = constraint_names(collisions)
    if not tool_mm >= 0.0:
        raise InputError(f"--tool: a tool length cannot be negative, got {tool_mm:g} mm")
    p = checker.machine.params
    s = state
    N = len(s.rho)
    d_pu = p.l_p1 + tool_mm
    tool_tip = (s.P_m / _MM + s.R[:, :, 2] * d_pu) * np.where(s.closed, 1.0, np.nan)[:, None]
    alpha = np.radians(s.pose[:, 3])
    col = {name: i for i, name in enumerate(names)}
    violated = np.zeros((N, len(names)), dtype=bool)
    ok = s.closed
    violated[:, col["stroke"]] = ~np.all((s.rho >= p.rho_min) & (s.rho <= p.rho_max), axis=1)
    violated[:, col["assembly"]] = ~ok
    with np.errstate(invalid="ignore"):
        violated[:, col["leg1_singularity"]] = ok & ~(np.cos(alpha) > p.r1 / p.R1)
        violated[:, col["glk_base"]] = ok & ~s.inside[:, :6].all(axis=1)
        violated[:, col["glk_platform"]] = ok & ~s.inside[:, 6:].all(axis=1)
        if collisions == "paper":
            dx = s.rod_vec[..., 0] / _MM
            eq7 = np.all(dx[:, :2] < 0.0, axis=1) & np.all(dx[:, 2:] > 0.0, axis=1)
            violated[:, col["slider_leg"]] = ok & ~eq7
            z = s.pose[:, 2]
            violated[:, col["hood"]] = ok & ~(z > p.z_hood + p.l_p2 * np.cos(alpha))
            violated[:, col["table"]] = ok & ~(z + d_pu * np.cos(alpha) < p.z_table)
        else:
            hit = np.zeros(N, dtype=bool)
            Q = s.q[ok]
            if s.base_hits is None:
                s.base_hits = checker.collision_model(0.0).any_collision_batch(checker.machine, Q)
            hit_ok = s.base_hits.copy()
            if tool_mm > 0.0:
                hit_ok |= checker.tool_collision_model(tool_mm).any_collision_batch(checker.machine, Q)
            hit[ok] = hit_ok
            violated[:, col["collision"]] = hit
    return BatchVerdict(s, float(tool_mm), names, violated, tool_tip)

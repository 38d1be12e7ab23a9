"""The constraints of a pose, each defined once, in one registry.

A constraint is a small object: its name (the one reports, JSON files and
sampling's ``ignore`` list use), what it means, the interference model it belongs to
(``"all"`` for the ones every verdict checks, ``"paper"`` or ``"coal"``), how
it reads a solved batch (:meth:`Constraint.violated`) and, where it has one,
its margin (:meth:`Constraint.margin`: positive inside, negative when
violated, zero on the boundary, in :attr:`Constraint.margin_unit`).

:data:`REGISTRY` fixes the order of every report. The one-pose check and the
batched verdict of sampling both loop over it (``verdict.checker``); adding a
constraint means adding one class here and its entry in :data:`REGISTRY`.

A constraint reads a :class:`Situation`: the solved batch (the readings of
``verdict.checker.BatchState``: sliders, assembly mask, pose, rod vectors,
joint angles and GLK margins), the model, the tool length and, for the coal
model, the checker's collision queries and the table's angles (A, C): the
``table`` constraint and the table's collision body follow the table as it
stands (:mod:`verne_mb.model.table`). Lengths in mm and angles in degrees
unless a name says otherwise; the machine's frame (z down).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from verne_mb.exceptions import InputError
from verne_mb.model.params import Params
from verne_mb.model.table import table_pose

_MM = 1e-3

#: The interference models a verdict can use.
INTERFERENCE_MODELS = ("paper", "coal")


@dataclass(frozen=True)
class Situation:
    """What every constraint reads for a batch of N solved slider triples.

    Attributes:
        state: the solved batch (``verdict.checker.BatchState``).
        params: the model.
        tool_mm: tool length l_u, mm.
        checker: the ``verdict.checker.Checker`` (collision queries of the
            coal model).
        table_deg: (N, 2) the table's angles (A, C) at each sample, degrees
            (:mod:`verne_mb.model.table`); None: the level table, A = C = 0.
    """

    state: Any
    params: Params
    tool_mm: float
    checker: Any = None
    table_deg: np.ndarray | None = None

    @property
    def d_pu_mm(self) -> float:
        """Distance from P to the tool tip along the platform z axis, l_p1 + l_u (mm)."""
        return self.params.l_p1 + self.tool_mm

    @property
    def alpha_rad(self) -> np.ndarray:
        """(N,) platform tilt alpha about x, radians (NaN where not assembled)."""
        return np.radians(self.state.pose[:, 3])

    @property
    def z_mm(self) -> np.ndarray:
        """(N,) height of P, mm (z down)."""
        return self.state.pose[:, 2]

    @property
    def rod_dx_mm(self) -> np.ndarray:
        """(N, 6) x_B - x_A of every rod, mm."""
        return self.state.rod_vec[..., 0] / _MM

    @property
    def face_shift_mm(self) -> np.ndarray:
        """(N,) how far the table's upper face, turned to (A, C), has come down toward the tool tip, mm.

        The face at A, C passes through ``pivot + M (f0 - pivot)``, ``f0`` a
        point of the level face (z = z_table), with downward normal
        ``n = M e_z``, ``M = Rx(A) Rz(C)`` (:func:`verne_mb.model.table.table_pose`).
        The tool tip U (paper Eq. 17 with R = Rx(alpha)) lies above it by
        ``n . (f - U) = z_table - z_U - (n - e_z) . (U - pivot)``; this is
        the last term, ``(n - e_z) . (U - pivot)``: exactly 0 on the level
        table, so that the paper's Eq. 9a is read unchanged there.
        """
        n = len(self.state.pose)
        if self.table_deg is None or self.params.table is None or not np.any(self.table_deg):
            return np.zeros(n)
        R, _ = table_pose(self.params, self.table_deg[:, 0], self.table_deg[:, 1])
        d = R[:, :, 2] - np.array([0.0, 0.0, 1.0])
        a, pose = self.alpha_rad, self.state.pose
        U = np.c_[pose[:, 0], pose[:, 1] - self.d_pu_mm * np.sin(a), pose[:, 2] + self.d_pu_mm * np.cos(a)]
        return np.einsum("ni,ni->n", d, U - np.asarray(self.params.table.pivot_mm))


class Constraint(ABC):
    """One rule a feasible pose satisfies.

    Class attributes:
        name: the constraint's name in reports and files.
        meaning: one sentence, for the docs and the report.
        model: ``"all"``, ``"paper"`` or ``"coal"``.
        margin_unit: unit of :meth:`margin` (``None``: no margin).
        on_assembled: judged only where the closures hold in the working
            mode (False for the two that are judged everywhere).
        costly: far dearer to judge than the others (the coal shapes): where
            only feasibility is asked, judged last and only on the samples
            every other constraint accepts.
    """

    name: ClassVar[str]
    meaning: ClassVar[str]
    model: ClassVar[str] = "all"
    margin_unit: ClassVar[str | None] = None
    on_assembled: ClassVar[bool] = True
    costly: ClassVar[bool] = False

    @abstractmethod
    def _fails(self, s: Situation) -> np.ndarray:
        """(N,) True where the rule does not hold (any value where not assembled)."""

    def violated(self, s: Situation) -> np.ndarray:
        """(N,) bool: True where this constraint fails."""
        with np.errstate(invalid="ignore"):
            bad = np.asarray(self._fails(s), dtype=bool)
        return s.state.closed & bad if self.on_assembled else bad

    def margin(self, s: Situation) -> np.ndarray | None:
        """(N,) signed distance to the constraint's boundary (None: no margin)."""
        return None


class Stroke(Constraint):
    """Every slider within its stroke."""

    name = "stroke"
    meaning = "every slider within its stroke: rho_min <= rho_i <= rho_max"
    margin_unit = "mm"
    on_assembled = False

    def _fails(self, s):
        p = s.params
        return ~np.all((s.state.rho >= p.rho_min) & (s.state.rho <= p.rho_max), axis=1)

    def margin(self, s):
        """Distance (mm) of the nearest slider to the nearer end of its stroke."""
        p = s.params
        return np.minimum(s.state.rho - p.rho_min, p.rho_max - s.state.rho).min(axis=1)


class Assembly(Constraint):
    """The six loop closures hold in the working mode."""

    name = "assembly"
    meaning = (
        "the six ball-joint closures hold (residual <= 1e-10 m) in the working mode: every rod points "
        "down from its slider and the platform is turned less than 30 deg from its home orientation"
    )
    on_assembled = False

    def _fails(self, s):
        return ~s.state.closed


class Leg1Singularity(Constraint):
    """Leg I before its singularity, cos(alpha) > r1 / R1 (paper Eq. 14)."""

    name = "leg1_singularity"
    meaning = "leg I before its singularity: cos(alpha) > r1 / R1 (paper Eq. 14)"
    margin_unit = "deg"

    def _fails(self, s):
        return ~(np.cos(s.alpha_rad) > s.params.r1 / s.params.R1)

    def margin(self, s):
        """How far |alpha| is from the singular tilt arccos(r1 / R1), degrees."""
        return math.degrees(math.acos(s.params.r1 / s.params.R1)) - np.abs(s.state.pose[:, 3])


class _GLK(Constraint):
    """Ball joints within the INA GLK 3 limit; ``joints`` selects base or platform."""

    joints: ClassVar[slice]
    margin_unit = "deg"

    def _fails(self, s):
        return ~s.state.inside[:, self.joints].all(axis=1)

    def margin(self, s):
        """The smallest GLK margin (deg) of the selected joints: distance to the limit curve."""
        return s.state.margins[:, self.joints].min(axis=1)


class GLKBase(_GLK):
    """The six base joints A_ij within the INA GLK 3 limit."""

    name = "glk_base"
    meaning = "the six base ball joints A11 ... A32 within the INA GLK 3 limit curve"
    joints = slice(0, 6)


class GLKPlatform(_GLK):
    """The six platform joints B_ij within the INA GLK 3 limit."""

    name = "glk_platform"
    meaning = "the six platform ball joints B11 ... B32 within the INA GLK 3 limit curve"
    joints = slice(6, 12)


class _Clearance(Constraint):
    """A rule of the paper's interference model (its section C): a length below a bound, ``low < high`` (mm)."""

    model = "paper"
    margin_unit = "mm"

    @abstractmethod
    def _sides(self, s: Situation) -> tuple[np.ndarray, np.ndarray]:
        """(low, high), (N,) each, mm: the rule holds where ``low < high``."""

    def _fails(self, s):
        low, high = self._sides(s)
        return ~(low < high)


class SliderLeg(_Clearance):
    """Paper Eq. 7: rods of leg I lean toward -x, rods of legs II, III toward +x."""

    name = "slider_leg"
    meaning = "no rod crosses its slider (paper Eq. 7): x_B - x_A < 0 for rods 11, 12, > 0 for 21 ... 32"

    def _sides(self, s):
        return 0.0, self.margin(s)

    def margin(self, s):
        """The smallest lean (mm) of a rod toward its allowed side: -dx for rods 11, 12, dx for the others."""
        dx = s.rod_dx_mm
        return np.minimum((-dx[:, :2]).min(axis=1), dx[:, 2:].min(axis=1))


class Hood(_Clearance):
    """Paper Eq. 9b: the platform's top below the hood."""

    name = "hood"
    meaning = "the platform's top below the hood's lower face (paper Eq. 9b): z_P > z_hood + l_p2 cos(alpha)"

    def _sides(self, s):
        return s.params.z_hood + s.params.l_p2 * np.cos(s.alpha_rad), s.z_mm

    def margin(self, s):
        """Height (mm) of the platform's top centre below the hood: z_P - z_hood - l_p2 cos(alpha)."""
        return s.z_mm - s.params.z_hood - s.params.l_p2 * np.cos(s.alpha_rad)


class Table(_Clearance):
    """Paper Eq. 9a: the tool tip above the table's upper face, as the table stands at A, C."""

    name = "table"
    meaning = (
        "the tool tip above the table's upper face as the table stands at A, C (paper Eq. 9a; level: "
        "z_P + d_pu cos(alpha) < z_table)"
    )

    def _sides(self, s):
        return s.z_mm + s.d_pu_mm * np.cos(s.alpha_rad) + s.face_shift_mm, s.params.z_table

    def margin(self, s):
        """Height (mm) of the tool tip above the face along its normal: z_table - z_P - d_pu cos(alpha), level."""
        return s.params.z_table - s.z_mm - s.d_pu_mm * np.cos(s.alpha_rad) - s.face_shift_mm


class Collision(Constraint):
    """No pair of the model file's collision shapes intersects (coal)."""

    name = "collision"
    meaning = "no two bodies of the collision model intersect (coal, the pairs of the model file)"
    model = "coal"
    margin_unit = "mm"
    costly = True

    def _fails(self, s):
        return s.checker.collision_hits(s.state, s.tool_mm, s.table_deg)

    def margin(self, s):
        """Smallest signed coal distance (mm) over the collision pairs; negative for penetration."""
        return s.checker.min_distances(s.state, s.tool_mm, s.table_deg)


#: Every constraint, in the order of every report.
REGISTRY: tuple[Constraint, ...] = (
    Stroke(),
    Assembly(),
    Leg1Singularity(),
    GLKBase(),
    GLKPlatform(),
    SliderLeg(),
    Hood(),
    Table(),
    Collision(),
)


def constraints_of(collisions: str) -> tuple[Constraint, ...]:
    """The constraints of one interference model, in report order.

    Raises:
        InputError: ``collisions`` is neither ``"coal"`` nor ``"paper"``.
    """
    if collisions not in INTERFERENCE_MODELS:
        raise InputError(f"expected 'coal' or 'paper', got {collisions!r}", parameter="collisions", value=collisions)
    return tuple(c for c in REGISTRY if c.model in ("all", collisions))


def constraint_names(collisions: str) -> tuple[str, ...]:
    """The constraint names of one interference model, in report order."""
    return tuple(c.name for c in constraints_of(collisions))


def by_name(name: str) -> Constraint:
    """The registered constraint called ``name``.

    Raises:
        InputError: no constraint has that name.
    """
    for c in REGISTRY:
        if c.name == name:
            return c
    raise InputError(f"unknown constraint {name!r}; expected one of {', '.join(c.name for c in REGISTRY)}")

"""The machine as data: load and validate a VERNE model file (``verne.toml``).

Every length is in millimetres and every angle in degrees, in the paper's
fixed frame (origin O, z pointing down). Nothing here imports Pinocchio:
both the multibody model and the geometric method start from
:class:`Params`.

The symbols are the paper's (Kanaan, Wenger, Chablat), made precise in
``docs/model.md``:

* base joints (world frame): ``A11 = (d1, r1, rho1)``, ``A12 = (d1, -r1, rho1)``,
  ``A21 = (d2, -r4, rho2)``, ``A22 = (d2 + e, -r4, rho2)``,
  ``A31 = (d2, r4, rho3)``, ``A32 = (d2 + e, r4, rho3)``;
* platform joints (platform frame): ``b11 = (D1, R1, 0)``, ``b12 = (D1, -R1, 0)``,
  ``b21 = (D2, -R2, 0)``, ``b22 = (D2 + e, -R2, 0)``, ``b31 = (D2, R2, 0)``,
  ``b32 = (D2 + e, R2, 0)``.

Those are the *ideal* (symmetric) positions, the ones the paper's closed
forms and the geometric method use. A model file may add an optional
``[deviations]`` table (the machine as built, see :class:`Deviations`):
per-element offsets of the base joint centres, the platform joint centres,
the rod lengths and the guideway directions. The as-built geometry is read
through the ``*_built`` accessors and :meth:`Params.guideway_axis`::

    A_ij(rho) = A_ij(0) + rho_i u_i,     B_ij = P + R b_ij,     |B_ij - A_ij| = L_ij.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from verne_mb.exceptions import FILE_KEY, ModelFileError

#: The six rods, named ij: leg i (= slider i), rod j.
RODS: tuple[str, ...] = ("11", "12", "21", "22", "31", "32")
#: Base joint names, in the order of :data:`RODS`.
BASE_JOINTS: tuple[str, ...] = tuple("A" + r for r in RODS)
#: Platform joint names, in the order of :data:`RODS`.
PLATFORM_JOINTS: tuple[str, ...] = tuple("B" + r for r in RODS)
#: Collision bodies that the ``[collision] pairs`` list may name.
BODIES: tuple[str, ...] = (
    tuple("rod" + r for r in RODS)
    + ("platform", "spindle", "tool", "hood", "table")
    + tuple(f"guideway{i}" for i in (1, 2, 3))
    + tuple(f"carriage{i}" for i in (1, 2, 3))
)

_POSITIVE = ("r1", "R1", "L1", "r4", "R2", "L2", "L3", "e", "l_p1", "l_p2")
_SIGNED = ("d1", "D1", "d2", "D2", "rho_min", "rho_max", "z_hood", "z_table")
_SCALARS = _POSITIVE + _SIGNED
#: The optional top-level speeds (the part-program check reads them): key -> (unit, upper bound).
_SPEEDS = {"slider_speed_max": ("mm/s", 1e5), "rapid_feed": ("mm/min", 1e7)}
_TOP_KEYS = (
    _SCALARS
    + tuple(_SPEEDS)
    + ("provenance", "tool_lengths", "home", "housings", "glk", "shapes", "collision", "deviations", "table")
)
#: The keys of the optional ``[table]`` table (the tilting table).
TABLE_KEYS: tuple[str, ...] = ("pivot", "a_range", "c_range", "speed_max")
#: Largest table speed a model file may give, deg/s.
MAX_TABLE_SPEED_DEG_S = 1e4
_SHAPE_POSITIVE = (
    "rod_radius",
    "spindle_radius",
    "tool_radius",
    "hood_thickness",
    "table_thickness",
    "guideway_gap",
    "guideway_depth",
    "guideway_margin_y",
    "carriage_height",
)
_SHAPE_INTERVALS = (
    "platform_x",
    "platform_y",
    "hood_x",
    "hood_y",
    "table_x",
    "table_y",
    "guideway_z",
)

#: Slider of each rod (1, 2, 3), in the order of :data:`RODS`.
SLIDER_OF_ROD: tuple[int, ...] = tuple(int(r[0]) for r in RODS)
#: Rod-length deviation keys of ``[deviations]``, in the order of :data:`RODS`.
ROD_LENGTH_KEYS: tuple[str, ...] = tuple("L" + r for r in RODS)
#: Guideway deviation keys of ``[deviations]``, sliders 1, 2, 3.
GUIDEWAY_KEYS: tuple[str, ...] = ("guideway1", "guideway2", "guideway3")
#: Every key a ``[deviations]`` table may hold.
DEVIATION_KEYS: tuple[str, ...] = BASE_JOINTS + PLATFORM_JOINTS + ROD_LENGTH_KEYS + GUIDEWAY_KEYS
#: Largest plausible magnitude of a joint-centre or rod-length deviation, mm
#: (a machine off by more is another design, not a tolerance).
MAX_DEVIATION_MM = 10.0
#: Largest plausible magnitude of a guideway tilt angle, degrees.
MAX_DEVIATION_DEG = 5.0

#: Location of the nominal model that ships with the package.
NOMINAL_MODEL = Path(__file__).resolve().parents[2] / "models" / "verne.toml"


def shown_path(path) -> str | None:
    """A model file's path as outputs write it (None stays None).

    Relative to the project's root when inside it, so the same text wherever
    the project is checked out; else as given.
    """
    if path is None:
        return None
    root = NOMINAL_MODEL.parents[1]
    try:
        return str(Path(path).resolve().relative_to(root))
    except ValueError:
        return str(path)


def deviation_bound(key: str) -> tuple[float, str, int]:
    """The plausibility bound of a ``[deviations]`` key.

    Args:
        key: a key of :data:`DEVIATION_KEYS` (``A11``, ``B32``, ``L22``, ``guideway1`` ...).

    Returns:
        (bound, unit, components): the largest magnitude of each component
        (:data:`MAX_DEVIATION_MM` in mm or :data:`MAX_DEVIATION_DEG` in deg),
        its unit, and how many components the value has (3 for a joint
        centre, 1 for a rod length, 2 for a guideway).

    Raises:
        KeyError: for a key that is not a deviation key.
    """
    if key in BASE_JOINTS or key in PLATFORM_JOINTS:
        return MAX_DEVIATION_MM, "mm", 3
    if key in ROD_LENGTH_KEYS:
        return MAX_DEVIATION_MM, "mm", 1
    if key in GUIDEWAY_KEYS:
        return MAX_DEVIATION_DEG, "deg", 2
    raise KeyError(key)


@dataclass(frozen=True)
class Deviations:
    """The ``[deviations]`` table: offsets of the machine as built from the symmetric geometry.

    Every entry is keyed like the model file; an absent key is zero.

    Attributes:
        base_joint: ``A11`` ... ``A32`` -> offset (dx, dy, dz) of the base
            joint centre A_ij at rho_i = 0, mm, world frame.
        platform_joint: ``B11`` ... ``B32`` -> offset (dx, dy, dz) of b_ij,
            the platform joint centre in the platform frame, mm.
        rod_length: ``L11`` ... ``L32`` -> rod length offset dL_ij, mm
            (``L_ij = L_i + dL_ij``).
        guideway: ``guideway1`` ... ``guideway3`` -> (a, b), degrees: the
            slider axis is ``u_i = Rx(a) Ry(b) (0, 0, 1)``.
        declared: the model file has a ``[deviations]`` table (perhaps empty
            or all zero).
    """

    base_joint: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    platform_joint: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    rod_length: dict[str, float] = field(default_factory=dict)
    guideway: dict[str, tuple[float, float]] = field(default_factory=dict)
    declared: bool = False

    @property
    def is_zero(self) -> bool:
        """No component differs from zero: the machine is the ideal one."""
        values = [
            *(c for v in self.base_joint.values() for c in v),
            *(c for v in self.platform_joint.values() for c in v),
            *self.rod_length.values(),
            *(c for v in self.guideway.values() for c in v),
        ]
        return all(v == 0.0 for v in values)

    def as_dict(self) -> dict[str, float | list[float]]:
        """The non-zero entries, keyed and shaped as in the model file (mm, deg), for JSON."""
        out: dict[str, float | list[float]] = {}
        for table in (self.base_joint, self.platform_joint, self.guideway):
            out.update({k: [float(c) for c in v] for k, v in table.items() if any(c != 0.0 for c in v)})
        out.update({k: float(v) for k, v in self.rod_length.items() if v != 0.0})
        return {k: out[k] for k in DEVIATION_KEYS if k in out}


@dataclass(frozen=True)
class Table:
    """The ``[table]`` table: the tilting table's axes A (about x) and C (about z).

    The table turns about its pivot: a point ``p`` of the table at A = C = 0
    stands at ``pivot + Rx(A) Rz(C) (p - pivot)`` in the machine frame
    (:func:`verne_mb.model.table.table_pose`).

    Attributes:
        pivot_mm: the pivot (x, y, z), mm, machine frame (z down): the point
            where the A axis (along x) meets the C axis (the table's normal at
            A = 0).
        a_range_deg: (min, max) of A, degrees; contains 0.
        c_range_deg: (min, max) of C, degrees, containing 0; None: C turns
            without limit.
        speed_max_deg_s: the largest speed of either axis, deg/s.
    """

    pivot_mm: tuple[float, float, float]
    a_range_deg: tuple[float, float]
    c_range_deg: tuple[float, float] | None
    speed_max_deg_s: float


@dataclass(frozen=True)
class Params:
    """A validated VERNE model (mm, degrees, paper frame with z down).

    Attributes are the paper's symbols; ``housings`` maps a joint name
    (``A11`` ... ``B32``) to its mounting angles ``(psi, theta, phi)`` in
    degrees (paper Eq. 12); ``glk_delta_deg`` / ``glk_beta_max_deg`` are the
    INA GLK 3 limit curve; ``shapes`` the collision sizes;
    ``collision_pairs`` the body pairs checked by coal; ``deviations`` the
    ``[deviations]`` table (:class:`Deviations`, all zero when absent).
    ``slider_speed_max`` (mm/s, every slider's limit), ``rapid_feed``
    (mm/min, the tool tip's G0 speed) and ``table`` (:class:`Table`) are
    optional: None when the model file does not give them.

    Two views of the geometry:

    * the *ideal* machine, the paper's symmetric one: :meth:`rod_length`,
      :meth:`base_joint_xy`, :meth:`platform_joint`. The closed forms
      (:mod:`verne_mb.kinematics.analytic`) and the geometric method use
      these, and they ignore the deviations;
    * the machine *as built*, every element its own: :meth:`base_joint_built`,
      :meth:`platform_joint_built`, :meth:`rod_length_built`,
      :meth:`guideway_axis`. The URDF, hence the multibody model, the joint
      readings and the collision shapes, is generated from these.

    Without deviations the two coincide exactly.
    """

    d1: float
    D1: float
    r1: float
    R1: float
    L1: float
    d2: float
    D2: float
    r4: float
    R2: float
    L2: float
    L3: float
    e: float
    rho_min: float
    rho_max: float
    z_hood: float
    l_p1: float
    l_p2: float
    z_table: float
    tool_lengths: tuple[float, ...]
    home_rho: tuple[float, float, float]
    housings: dict[str, tuple[float, float, float]]
    glk_name: str
    glk_delta_deg: tuple[float, ...]
    glk_beta_max_deg: tuple[float, ...]
    shapes: dict[str, Any]
    collision_pairs: tuple[tuple[str, str], ...]
    provenance: str
    source: str | None = None
    raw: dict = field(default_factory=dict, repr=False, compare=False)
    deviations: Deviations = field(default_factory=Deviations)
    slider_speed_max: float | None = None
    rapid_feed: float | None = None
    table: Table | None = None

    # -- the ideal machine (the paper's closed forms, the geometric method) --
    def rod_length(self, rod: str) -> float:
        """Ideal length L_i of rod ``ij`` in mm (L1, L2 or L3; deviations ignored)."""
        return {"1": self.L1, "2": self.L2, "3": self.L3}[rod[0]]

    def base_joint_xy(self, rod: str) -> tuple[float, float]:
        """Ideal (x, y) of the base joint A_ij in the world frame, mm (its z is rho_i; deviations ignored)."""
        return {
            "11": (self.d1, self.r1),
            "12": (self.d1, -self.r1),
            "21": (self.d2, -self.r4),
            "22": (self.d2 + self.e, -self.r4),
            "31": (self.d2, self.r4),
            "32": (self.d2 + self.e, self.r4),
        }[rod]

    def platform_joint(self, rod: str) -> np.ndarray:
        """Ideal b_ij, the platform joint B_ij in the platform frame, mm (3-vector; deviations ignored)."""
        return np.array(
            {
                "11": (self.D1, self.R1, 0.0),
                "12": (self.D1, -self.R1, 0.0),
                "21": (self.D2, -self.R2, 0.0),
                "22": (self.D2 + self.e, -self.R2, 0.0),
                "31": (self.D2, self.R2, 0.0),
                "32": (self.D2 + self.e, self.R2, 0.0),
            }[rod]
        )

    # -- the machine as built (the multibody model) ---------------------------
    @property
    def deviated(self) -> bool:
        """Some deviation is non-zero: the machine as built differs from the ideal one."""
        return not self.deviations.is_zero

    def guideway_axis(self, slider: int) -> np.ndarray:
        """Unit axis u_i of slider ``i`` (1, 2, 3), world frame: ``Rx(a) Ry(b) (0, 0, 1)``.

        ``(a, b)`` (degrees) is ``deviations.guideway{i}``; ``(0, 0, 1)``
        (z down: rho grows downward) without it, exactly.
        """
        a, b = (math.radians(v) for v in self.deviations.guideway.get(f"guideway{slider}", (0.0, 0.0)))
        # Rx(a) Ry(b) e_z = Rx(a) (sin b, 0, cos b)
        return np.array([math.sin(b), -math.sin(a) * math.cos(b), math.cos(a) * math.cos(b)])

    def base_joint_built(self, rod: str, rho_mm: float = 0.0) -> np.ndarray:
        """Base joint centre A_ij as built, world frame, mm (3-vector), with slider i at ``rho_mm``.

        ``A_ij(rho) = A_ij(0) + rho u_i``, ``A_ij(0) = (x_ij, y_ij, 0) +
        deviations.A{ij}``, (x_ij, y_ij) the ideal :meth:`base_joint_xy`, u_i
        the :meth:`guideway_axis`.
        """
        x, y = self.base_joint_xy(rod)
        A0 = np.array([x, y, 0.0]) + np.array(self.deviations.base_joint.get("A" + rod, (0.0, 0.0, 0.0)))
        return A0 + float(rho_mm) * self.guideway_axis(int(rod[0]))

    def platform_joint_built(self, rod: str) -> np.ndarray:
        """b_ij as built: the platform joint centre in the platform frame, mm (3-vector).

        The ideal :meth:`platform_joint` plus ``deviations.B{ij}``; in the
        world frame ``B_ij = P + R b_ij``.
        """
        return self.platform_joint(rod) + np.array(self.deviations.platform_joint.get("B" + rod, (0.0, 0.0, 0.0)))

    def rod_length_built(self, rod: str) -> float:
        """L_ij, the length of rod ``ij`` as built, mm: the ideal L_i plus ``deviations.L{ij}``."""
        return self.rod_length(rod) + self.deviations.rod_length.get("L" + rod, 0.0)

    def ideal(self) -> Params:
        """The same model without its ``[deviations]`` table: the ideal machine."""
        if not self.deviations.declared:
            return self
        raw = {k: v for k, v in self.raw.items() if k != "deviations"}
        return dataclasses.replace(self, deviations=Deviations(), raw=copy.deepcopy(raw))


#: Largest magnitude of any length or height in a model file, mm (100 m: far
#: beyond any machine tool; keeps every square and product finite).
MAX_LENGTH_MM = 1e5
#: Longest tool the machine could hold, mm: a tool longer than the whole
#: stroke and the table gap together cannot be mounted on the spindle.
MAX_TOOL_LENGTH_MM = 2000.0
#: Largest magnitude of a housing mounting angle, degrees.
MAX_ANGLE_DEG = 360.0


def load(path: str | Path | None = None) -> Params:
    """Load and validate a model file; ``None`` means the nominal model.

    Raises:
        ModelFileError: naming the offending key (``<file>`` for a file that
            cannot be read as TOML text), for any invalid content.
    """
    path = Path(path) if path is not None else NOMINAL_MODEL
    if path.is_dir():
        raise ModelFileError(FILE_KEY, "is a directory, not a model file", str(path))
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise ModelFileError(FILE_KEY, f"cannot read: {exc.strerror}", str(path)) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ModelFileError(
            "<file>", f"is not UTF-8 text (byte 0x{data[exc.start]:02x} at offset {exc.start})", str(path)
        ) from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelFileError(FILE_KEY, f"not valid TOML: {exc}", str(path)) from None
    if not raw:
        raise ModelFileError(FILE_KEY, "is not a model file (empty)", str(path))
    return from_dict(raw, source=str(path))


class _Reader:
    """Reads the values of one model file; every failure names its dotted key."""

    def __init__(self, source: str | None):
        self.source = source

    def fail(self, key: str, message: str) -> NoReturn:
        raise ModelFileError(key, message, self.source)

    def number(self, value: Any, key: str, limit: float = MAX_LENGTH_MM, unit: str = "mm") -> float:
        """A finite number of magnitude at most ``limit``."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(key, f"expected a number, got {type(value).__name__} {value!r}")
        if not math.isfinite(value):
            self.fail(key, f"expected a finite number, got {value!r}")
        if abs(value) > limit:
            self.fail(key, f"{value:g} {unit} is out of range (at most {limit:g} {unit} in magnitude)")
        return float(value)

    def positive(self, value: Any, key: str, what: str = "length") -> float:
        x = self.number(value, key)
        if x <= 0.0:
            self.fail(key, f"must be a positive {what} in mm, got {x:g}")
        return x

    def table(self, parent: dict, key: str, path: str, allowed: tuple[str, ...] | None = None) -> dict:
        """``parent[key]`` as a table; with ``allowed``, refuse any other key in it."""
        if key not in parent:
            self.fail(path, "missing")
        value = parent[key]
        if not isinstance(value, dict):
            self.fail(path, f"expected a table, got {type(value).__name__}")
        if allowed is not None:
            self.only(value, allowed, path)
        return value

    def only(self, table: dict, allowed, path: str) -> None:
        for k in table:
            if k not in allowed:
                self.fail(
                    f"{path}.{k}" if path else k,
                    f"unknown key (expected {', '.join(allowed)})" if len(allowed) <= 8 else "unknown key",
                )

    def require(self, table: dict, key: str, path: str) -> Any:
        if key not in table:
            self.fail(path, "missing")
        return table[key]

    def numbers(self, value: Any, key: str, length: int | None = None, **limits) -> tuple[float, ...]:
        if not isinstance(value, list):
            self.fail(key, f"expected a list of numbers, got {type(value).__name__} {value!r}")
        if length is not None and len(value) != length:
            self.fail(key, f"expected {length} numbers, got {len(value)}")
        return tuple(self.number(v, f"{key}[{i}]", **limits) for i, v in enumerate(value))

    def interval(self, value: Any, key: str) -> tuple[float, float]:
        lo, hi = self.numbers(value, key, 2)
        if not lo < hi:
            self.fail(key, f"expected [low, high] with low < high, got [{lo:g}, {hi:g}]")
        return lo, hi


def _read_scalars(rd: _Reader, raw: dict) -> dict[str, float]:
    """The top-level lengths and heights (mm), each finite and bounded."""
    scalars = {k: rd.number(rd.require(raw, k, k), k) for k in _SCALARS}
    for k in _POSITIVE:
        rd.positive(scalars[k], k)
    return scalars


def _check_geometry(rd: _Reader, s: dict[str, float]) -> None:
    """The inequalities every VERNE geometry must satisfy, each blamed on a key.

    Beyond the paper's ``R1 > r1``, the rods must be able to span their joints
    at all: by the triangle inequality around the loops A11 A12 B12 B11 and
    A21 A31 B31 B21 (platform rigid, base joints of legs II, III at least
    2 r4 apart), and between leg I and leg II (horizontal distance of A11 to
    A21 against L1 + |b11 - b21| + L2). A geometry that fails these cannot
    assemble anywhere; one that passes them may still miss the home pose,
    which :func:`verne_mb.kinematics.closure.build` reports.
    """
    if s["r1"] >= s["R1"]:
        rd.fail(
            "r1", f"must be smaller than R1 (leg I is a trapezoid with R1 > r1), got r1 = {s['r1']:g}, R1 = {s['R1']:g}"
        )
    if s["rho_min"] >= s["rho_max"]:
        rd.fail("rho_min", f"must be smaller than rho_max, got rho_min = {s['rho_min']:g}, rho_max = {s['rho_max']:g}")
    if s["z_table"] <= s["z_hood"]:
        rd.fail("z_table", f"must lie below the hood (z down): z_table = {s['z_table']:g} <= z_hood = {s['z_hood']:g}")
    if s["L1"] < s["R1"] - s["r1"]:
        rd.fail(
            "L1",
            f"rods 11, 12 of {s['L1']:g} mm cannot join base joints 2 r1 = {2 * s['r1']:g} mm "
            f"apart to platform joints 2 R1 = {2 * s['R1']:g} mm apart (need L1 >= R1 - r1)",
        )
    if s["L2"] + s["L3"] < 2.0 * (s["r4"] - s["R2"]):
        key = "L2" if s["L2"] <= s["L3"] else "L3"
        rd.fail(
            key,
            f"rods 21 and 31 (L2 + L3 = {s['L2'] + s['L3']:g} mm) cannot join base joints "
            f"2 r4 = {2 * s['r4']:g} mm apart to platform joints 2 R2 = {2 * s['R2']:g} mm apart "
            f"(need L2 + L3 >= 2 (r4 - R2))",
        )
    base = math.hypot(s["d1"] - s["d2"], s["r1"] + s["r4"])
    platform = math.hypot(s["D1"] - s["D2"], s["R1"] + s["R2"])
    if base > s["L1"] + platform + s["L2"]:
        rd.fail(
            "d1",
            f"leg I and leg II cannot reach one platform: their base joints A11, A21 lie "
            f"{base:g} mm apart, more than L1 + |b11 - b21| + L2 = "
            f"{s['L1'] + platform + s['L2']:g} mm (keys d1, d2, r1, r4, D1, D2, R1, R2, L1, L2)",
        )


def _read_provenance(rd: _Reader, raw: dict) -> str:
    provenance = rd.require(raw, "provenance", "provenance")
    if not isinstance(provenance, str) or not provenance.strip():
        rd.fail("provenance", "expected a non-empty string saying where the numbers come from")
    return provenance.strip()


def _read_tool_lengths(rd: _Reader, raw: dict) -> tuple[float, ...]:
    tools = rd.numbers(rd.require(raw, "tool_lengths", "tool_lengths"), "tool_lengths", limit=math.inf)
    if not tools:
        rd.fail("tool_lengths", "expected at least one tool length l_u in mm")
    for i, t in enumerate(tools):
        if t < 0:
            rd.fail(f"tool_lengths[{i}]", f"a tool length cannot be negative, got {t:g}")
        if t > MAX_TOOL_LENGTH_MM:
            rd.fail(
                f"tool_lengths[{i}]",
                f"{t:g} mm is longer than any tool the machine could hold (at most {MAX_TOOL_LENGTH_MM:g} mm)",
            )
        if t in tools[:i]:
            rd.fail(f"tool_lengths[{i}]", f"duplicate tool length {t:g}")
    return tools


def _read_home(rd: _Reader, raw: dict, s: dict[str, float]) -> tuple[float, float, float]:
    home = rd.table(raw, "home", "home", allowed=("rho",))
    home_rho = rd.numbers(rd.require(home, "rho", "home.rho"), "home.rho", 3)
    for i, rho in enumerate(home_rho):
        if not s["rho_min"] <= rho <= s["rho_max"]:
            rd.fail(f"home.rho[{i}]", f"{rho:g} is outside the stroke [{s['rho_min']:g}, {s['rho_max']:g}]")
    return home_rho  # type: ignore[return-value]


def _read_housings(rd: _Reader, raw: dict) -> dict[str, tuple[float, float, float]]:
    names = BASE_JOINTS + PLATFORM_JOINTS
    housings_raw = rd.table(raw, "housings", "housings")
    for name in housings_raw:
        if name not in names:
            rd.fail(f"housings.{name}", "unknown joint (expected A11 ... A32, B11 ... B32)")
    housings: dict[str, tuple[float, float, float]] = {}
    for name in names:
        h = rd.table(housings_raw, name, f"housings.{name}", allowed=("psi", "theta", "phi"))
        housings[name] = tuple(  # type: ignore[assignment]
            rd.number(rd.require(h, k, f"housings.{name}.{k}"), f"housings.{name}.{k}", limit=MAX_ANGLE_DEG, unit="deg")
            for k in ("psi", "theta", "phi")
        )
    return housings


def _read_glk(rd: _Reader, raw: dict) -> tuple[str, tuple[float, ...], tuple[float, ...]]:
    glk = rd.table(raw, "glk", "glk", allowed=("name", "delta_deg", "beta_max_deg"))
    delta = rd.numbers(rd.require(glk, "delta_deg", "glk.delta_deg"), "glk.delta_deg", limit=MAX_ANGLE_DEG, unit="deg")
    beta = rd.numbers(
        rd.require(glk, "beta_max_deg", "glk.beta_max_deg"),
        "glk.beta_max_deg",
        len(delta),
        limit=MAX_ANGLE_DEG,
        unit="deg",
    )
    if len(delta) < 2 or delta[0] != 0.0:
        rd.fail("glk.delta_deg", "expected at least two points, starting at 0")
    if any(b <= a for a, b in zip(delta, delta[1:])) or delta[-1] >= 90.0:
        rd.fail("glk.delta_deg", "must increase strictly and stay below 90")
    if any(b < 0.0 or b >= 90.0 for b in beta):
        rd.fail("glk.beta_max_deg", "every beta_max must lie in [0, 90)")
    name = glk.get("name", "INA GLK 3")
    if not isinstance(name, str):
        rd.fail("glk.name", "expected a string")
    return name, delta, beta


def _read_shapes(rd: _Reader, raw: dict) -> dict[str, Any]:
    shapes_raw = rd.table(raw, "shapes", "shapes")
    rd.only(shapes_raw, _SHAPE_POSITIVE + _SHAPE_INTERVALS + ("density",), "shapes")
    shapes: dict[str, Any] = {}
    # nominal density of every body (kg/m^3), for the inertias of the generated URDF and MJCF only
    density = rd.number(rd.require(shapes_raw, "density", "shapes.density"), "shapes.density", 1e5, "kg/m^3")
    if density <= 0.0:
        rd.fail("shapes.density", f"must be a positive density in kg/m^3, got {density:g}")
    shapes["density"] = density
    for k in _SHAPE_POSITIVE:
        shapes[k] = rd.positive(rd.require(shapes_raw, k, f"shapes.{k}"), f"shapes.{k}", "size")
    for k in _SHAPE_INTERVALS:
        shapes[k] = rd.interval(rd.require(shapes_raw, k, f"shapes.{k}"), f"shapes.{k}")
    return shapes


def _read_collision(rd: _Reader, raw: dict) -> tuple[tuple[str, str], ...]:
    collision = rd.table(raw, "collision", "collision", allowed=("pairs",))
    listed = collision.get("pairs")
    if not isinstance(listed, list) or not listed:
        rd.fail("collision.pairs", "expected a non-empty list of [body, body] pairs")
    pairs: list[tuple[str, str]] = []
    seen: set[tuple[str, ...]] = set()
    for i, pair in enumerate(listed):
        key = f"collision.pairs[{i}]"
        if not (isinstance(pair, list) and len(pair) == 2 and all(isinstance(b, str) for b in pair)):
            rd.fail(key, f"expected [body, body], got {pair!r}")
        for name in pair:
            if name not in BODIES:
                rd.fail(key, f"unknown body '{name}' (known: {', '.join(BODIES)})")
        if pair[0] == pair[1]:
            rd.fail(key, f"a body cannot collide with itself: {pair!r}")
        if _joined(*pair):
            rd.fail(key, f"{pair[0]} and {pair[1]} are joined directly; such a pair always touches")
        canon = tuple(sorted(pair))
        if canon in seen:
            rd.fail(key, f"duplicate pair {pair!r}")
        seen.add(canon)
        pairs.append((pair[0], pair[1]))
    return tuple(pairs)


def _read_deviations(rd: _Reader, raw: dict, s: dict[str, float]) -> Deviations:
    """The optional ``[deviations]`` table: each key known, each component finite and plausible."""
    if "deviations" not in raw:
        return Deviations()
    table = rd.table(raw, "deviations", "deviations")
    for key in table:
        if key not in DEVIATION_KEYS:
            rd.fail(
                f"deviations.{key}", "unknown key (expected A11 ... A32, B11 ... B32, L11 ... L32, guideway1 ... 3)"
            )
    read: dict[str, tuple[float, ...]] = {}
    for key in DEVIATION_KEYS:
        if key not in table:
            continue
        bound, unit, n = deviation_bound(key)
        path = f"deviations.{key}"
        value = table[key]
        if n == 1:
            comps = ((rd.number(value, path, unit=unit), path),)
        else:
            comps = tuple(zip(rd.numbers(value, path, n, unit=unit), (f"{path}[{i}]" for i in range(n))))
        for c, where in comps:
            if abs(c) > bound:
                rd.fail(where, f"{c:g} {unit} is implausible for a manufacturing error (at most {bound:g} {unit})")
        read[key] = tuple(c for c, _ in comps)
    for rod, key in zip(RODS, ROD_LENGTH_KEYS):
        L = s["L" + rod[0]] + read.get(key, (0.0,))[0]
        if L <= 0.0:
            rd.fail(f"deviations.{key}", f"leaves rod {rod} with a length of {L:g} mm (must stay positive)")
    return Deviations(
        base_joint={k: read[k] for k in BASE_JOINTS if k in read},  # type: ignore[misc]
        platform_joint={k: read[k] for k in PLATFORM_JOINTS if k in read},  # type: ignore[misc]
        rod_length={k: read[k][0] for k in ROD_LENGTH_KEYS if k in read},
        guideway={k: read[k] for k in GUIDEWAY_KEYS if k in read},  # type: ignore[misc]
        declared=True,
    )


def _read_speeds(rd: _Reader, raw: dict) -> dict[str, float | None]:
    """The optional ``slider_speed_max`` (mm/s) and ``rapid_feed`` (mm/min): positive, bounded; None when absent."""
    out: dict[str, float | None] = {}
    for key, (unit, limit) in _SPEEDS.items():
        out[key] = None
        if key in raw:
            out[key] = rd.number(raw[key], key, limit=limit, unit=unit)
            if out[key] <= 0.0:
                rd.fail(key, f"must be a positive speed in {unit}, got {out[key]:g}")
    return out


def _read_axis_range(rd: _Reader, table: dict, key: str) -> tuple[float, float]:
    """``[min, max]`` of one table axis, degrees: min < max, 0 within (the level table where programs start)."""
    lo, hi = rd.numbers(table[key], f"table.{key}", 2, limit=MAX_ANGLE_DEG, unit="deg")
    if not lo < hi:
        rd.fail(f"table.{key}", f"expected [min, max] with min < max, got [{lo:g}, {hi:g}]")
    if not lo <= 0.0 <= hi:
        rd.fail(f"table.{key}", f"must contain 0 (the level table), got [{lo:g}, {hi:g}]")
    return lo, hi


def _read_table(rd: _Reader, raw: dict) -> Table | None:
    """The optional ``[table]`` table (:class:`Table`); None when absent."""
    if "table" not in raw:
        return None
    table = rd.table(raw, "table", "table", allowed=TABLE_KEYS)
    pivot = rd.numbers(rd.require(table, "pivot", "table.pivot"), "table.pivot", 3)
    a_range = _read_axis_range(rd, {"a_range": rd.require(table, "a_range", "table.a_range")}, "a_range")
    c_range = _read_axis_range(rd, table, "c_range") if "c_range" in table else None
    speed = rd.number(
        rd.require(table, "speed_max", "table.speed_max"), "table.speed_max", MAX_TABLE_SPEED_DEG_S, "deg/s"
    )
    if speed <= 0.0:
        rd.fail("table.speed_max", f"must be a positive speed in deg/s, got {speed:g}")
    return Table(pivot, a_range, c_range, speed)  # type: ignore[arg-type]


def from_dict(raw: dict, source: str | None = None) -> Params:
    """Validate a parsed model file (see :func:`load`), one table at a time.

    Raises:
        ModelFileError: naming the first offending key.
    """
    rd = _Reader(source)
    if not isinstance(raw, dict):
        rd.fail(FILE_KEY, "expected a table at the top level")
    rd.only(raw, _TOP_KEYS, "")
    scalars = _read_scalars(rd, raw)
    _check_geometry(rd, scalars)
    provenance = _read_provenance(rd, raw)
    tools = _read_tool_lengths(rd, raw)
    home_rho = _read_home(rd, raw, scalars)
    housings = _read_housings(rd, raw)
    glk_name, delta, beta = _read_glk(rd, raw)
    shapes = _read_shapes(rd, raw)
    pairs = _read_collision(rd, raw)
    deviations = _read_deviations(rd, raw, scalars)
    speeds = _read_speeds(rd, raw)
    table = _read_table(rd, raw)
    return Params(
        **scalars,
        tool_lengths=tools,
        home_rho=home_rho,
        housings=housings,
        glk_name=glk_name,
        glk_delta_deg=delta,
        glk_beta_max_deg=beta,
        shapes=shapes,
        collision_pairs=pairs,
        provenance=provenance,
        source=source,
        raw=copy.deepcopy(raw),
        deviations=deviations,
        table=table,
        **speeds,
    )


def _joined(a: str, b: str) -> bool:
    """True for bodies joined directly by a joint or parts of one rigid body."""
    rigid = {"platform", "spindle", "tool"}
    if a in rigid and b in rigid:
        return True
    for rod_body, other in ((a, b), (b, a)):
        if rod_body.startswith("rod"):
            rod = rod_body[3:]
            if other in ("platform", f"carriage{rod[0]}"):
                return True
    return False

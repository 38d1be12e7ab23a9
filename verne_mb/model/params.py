"""The machine as data: load and validate a VERNE model file (``verne.toml``).

Every length is in millimetres and every angle in degrees, in the paper's
fixed frame (origin O, z pointing down). Nothing here imports Pinocchio:
both the multibody model and the geometric method start from
:class:`Params`.

The symbols are the paper's (Kanaan, Wenger, Chablat), made precise by
``shared/spec/verne-model.md``:

* base joints (world frame): ``A11 = (d1, r1, rho1)``, ``A12 = (d1, -r1, rho1)``,
  ``A21 = (d2, -r4, rho2)``, ``A22 = (d2 + e, -r4, rho2)``,
  ``A31 = (d2, r4, rho3)``, ``A32 = (d2 + e, r4, rho3)``;
* platform joints (platform frame): ``b11 = (D1, R1, 0)``, ``b12 = (D1, -R1, 0)``,
  ``b21 = (D2, -R2, 0)``, ``b22 = (D2 + e, -R2, 0)``, ``b31 = (D2, R2, 0)``,
  ``b32 = (D2 + e, R2, 0)``.
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from verne_mb.exceptions import ModelFileError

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
_TOP_KEYS = set(_SCALARS) | {
    "provenance", "tool_lengths", "home", "housings", "glk", "shapes", "collision",
}
_SHAPE_POSITIVE = (
    "rod_radius", "spindle_radius", "tool_radius", "hood_thickness",
    "table_thickness", "guideway_gap", "guideway_depth", "guideway_margin_y",
    "carriage_height",
)
_SHAPE_INTERVALS = (
    "platform_x", "platform_y", "hood_x", "hood_y", "table_x", "table_y", "guideway_z",
)

#: Location of the nominal model that ships with the package.
NOMINAL_MODEL = Path(__file__).resolve().parents[2] / "models" / "verne.toml"


@dataclass(frozen=True)
class Params:
    """A validated VERNE model (mm, degrees, paper frame with z down).

    Attributes are the paper's symbols; ``housings`` maps a joint name
    (``A11`` ... ``B32``) to its mounting angles ``(psi, theta, phi)`` in
    degrees (paper Eq. 12); ``glk_delta_deg`` / ``glk_beta_max_deg`` are the
    INA GLK 3 limit curve; ``shapes`` the collision sizes;
    ``collision_pairs`` the body pairs checked by coal.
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

    def rod_length(self, rod: str) -> float:
        """Length L_i of rod ``ij`` in mm."""
        return {"1": self.L1, "2": self.L2, "3": self.L3}[rod[0]]

    def base_joint_xy(self, rod: str) -> tuple[float, float]:
        """(x, y) of the base joint A_ij in the world frame, mm (its z is rho_i)."""
        return {
            "11": (self.d1, self.r1),
            "12": (self.d1, -self.r1),
            "21": (self.d2, -self.r4),
            "22": (self.d2 + self.e, -self.r4),
            "31": (self.d2, self.r4),
            "32": (self.d2 + self.e, self.r4),
        }[rod]

    def platform_joint(self, rod: str) -> np.ndarray:
        """b_ij, the platform joint B_ij in the platform frame, mm (3-vector)."""
        return np.array({
            "11": (self.D1, self.R1, 0.0),
            "12": (self.D1, -self.R1, 0.0),
            "21": (self.D2, -self.R2, 0.0),
            "22": (self.D2 + self.e, -self.R2, 0.0),
            "31": (self.D2, self.R2, 0.0),
            "32": (self.D2 + self.e, self.R2, 0.0),
        }[rod])

    @property
    def alpha1_deg(self) -> float:
        """Paper Eq. 16: alpha_1 = arccos(r1 / R1), the leg-I singularity, degrees."""
        return math.degrees(math.acos(self.r1 / self.R1))

    def with_values(self, **values: Any) -> Params:
        """A validated copy with some top-level keys replaced (same units)."""
        raw = copy.deepcopy(self.raw)
        raw.update(values)
        return from_dict(raw, source=self.source)


def load(path: str | Path | None = None) -> Params:
    """Load and validate a model file; ``None`` means the nominal model.

    Raises:
        ModelFileError: naming the offending key, for any invalid content.
    """
    path = Path(path) if path is not None else NOMINAL_MODEL
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ModelFileError("<file>", f"cannot read: {exc.strerror}", str(path)) from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelFileError("<file>", f"not valid TOML: {exc}", str(path)) from None
    return from_dict(raw, source=str(path))


def from_dict(raw: dict, source: str | None = None) -> Params:
    """Validate a parsed model file (see :func:`load`)."""

    def fail(key: str, message: str) -> None:
        raise ModelFileError(key, message, source)

    def number(value: Any, key: str) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            fail(key, f"expected a number, got {type(value).__name__} {value!r}")
        if not math.isfinite(value):
            fail(key, f"expected a finite number, got {value!r}")
        return float(value)

    def table(parent: dict, key: str, path: str) -> dict:
        if key not in parent:
            fail(path, "missing")
        if not isinstance(parent[key], dict):
            fail(path, f"expected a table, got {type(parent[key]).__name__}")
        return parent[key]

    def numbers(value: Any, key: str, length: int | None = None) -> tuple[float, ...]:
        if not isinstance(value, list):
            fail(key, f"expected a list of numbers, got {type(value).__name__} {value!r}")
        if length is not None and len(value) != length:
            fail(key, f"expected {length} numbers, got {len(value)}")
        return tuple(number(v, f"{key}[{i}]") for i, v in enumerate(value))

    def interval(value: Any, key: str) -> tuple[float, float]:
        lo, hi = numbers(value, key, 2)
        if not lo < hi:
            fail(key, f"expected [low, high] with low < high, got [{lo:g}, {hi:g}]")
        return lo, hi

    if not isinstance(raw, dict):
        fail("<file>", "expected a table at the top level")
    for key in raw:
        if key not in _TOP_KEYS:
            fail(key, "unknown key")
    scalars: dict[str, float] = {}
    for key in _SCALARS:
        if key not in raw:
            fail(key, "missing")
        scalars[key] = number(raw[key], key)
    for key in _POSITIVE:
        if scalars[key] <= 0.0:
            fail(key, f"must be a positive length in mm, got {scalars[key]:g}")
    if scalars["r1"] >= scalars["R1"]:
        fail("r1", f"must be smaller than R1 (leg I is a trapezoid with R1 > r1), "
                   f"got r1 = {scalars['r1']:g}, R1 = {scalars['R1']:g}")
    if scalars["rho_min"] >= scalars["rho_max"]:
        fail("rho_min", f"must be smaller than rho_max, got rho_min = "
                        f"{scalars['rho_min']:g}, rho_max = {scalars['rho_max']:g}")
    if scalars["z_table"] <= scalars["z_hood"]:
        fail("z_table", f"must lie below the hood (z down): z_table = "
                        f"{scalars['z_table']:g} <= z_hood = {scalars['z_hood']:g}")

    provenance = raw.get("provenance", "")
    if not isinstance(provenance, str) or not provenance.strip():
        fail("provenance", "expected a non-empty string saying where the numbers come from")

    if "tool_lengths" not in raw:
        fail("tool_lengths", "missing")
    tools = numbers(raw["tool_lengths"], "tool_lengths")
    for i, t in enumerate(tools):
        if t < 0:
            fail(f"tool_lengths[{i}]", f"a tool length cannot be negative, got {t:g}")

    home = table(raw, "home", "home")
    if "rho" not in home:
        fail("home.rho", "missing")
    home_rho = numbers(home["rho"], "home.rho", 3)
    for i, rho in enumerate(home_rho):
        if not scalars["rho_min"] <= rho <= scalars["rho_max"]:
            fail(f"home.rho[{i}]", f"{rho:g} is outside the stroke "
                                   f"[{scalars['rho_min']:g}, {scalars['rho_max']:g}]")

    housings_raw = table(raw, "housings", "housings")
    housings: dict[str, tuple[float, float, float]] = {}
    for name in BASE_JOINTS + PLATFORM_JOINTS:
        h = table(housings_raw, name, f"housings.{name}")
        for k in h:
            if k not in ("psi", "theta", "phi"):
                fail(f"housings.{name}.{k}", "unknown key (expected psi, theta, phi)")
        angles = []
        for k in ("psi", "theta", "phi"):
            if k not in h:
                fail(f"housings.{name}.{k}", "missing")
            angles.append(number(h[k], f"housings.{name}.{k}"))
        housings[name] = tuple(angles)
    for name in housings_raw:
        if name not in housings:
            fail(f"housings.{name}", "unknown joint (expected A11 ... A32, B11 ... B32)")

    glk = table(raw, "glk", "glk")
    for k in ("delta_deg", "beta_max_deg"):
        if k not in glk:
            fail(f"glk.{k}", "missing")
    delta = numbers(glk["delta_deg"], "glk.delta_deg")
    beta = numbers(glk["beta_max_deg"], "glk.beta_max_deg", len(delta))
    if len(delta) < 2 or delta[0] != 0.0:
        fail("glk.delta_deg", "expected at least two points, starting at 0")
    if any(b <= a for a, b in zip(delta, delta[1:])) or delta[-1] >= 90.0:
        fail("glk.delta_deg", "must increase strictly and stay below 90")
    if any(b < 0.0 or b >= 90.0 for b in beta):
        fail("glk.beta_max_deg", "every beta_max must lie in [0, 90)")
    glk_name = glk.get("name", "INA GLK 3")
    if not isinstance(glk_name, str):
        fail("glk.name", "expected a string")

    shapes_raw = table(raw, "shapes", "shapes")
    shapes: dict[str, Any] = {}
    for k in _SHAPE_POSITIVE:
        if k not in shapes_raw:
            fail(f"shapes.{k}", "missing")
        shapes[k] = number(shapes_raw[k], f"shapes.{k}")
        if shapes[k] <= 0:
            fail(f"shapes.{k}", f"must be a positive size in mm, got {shapes[k]:g}")
    for k in _SHAPE_INTERVALS:
        if k not in shapes_raw:
            fail(f"shapes.{k}", "missing")
        shapes[k] = interval(shapes_raw[k], f"shapes.{k}")
    for k in shapes_raw:
        if k not in shapes:
            fail(f"shapes.{k}", "unknown key")

    collision = table(raw, "collision", "collision")
    if "pairs" not in collision or not isinstance(collision["pairs"], list):
        fail("collision.pairs", "expected a list of [body, body] pairs")
    pairs: list[tuple[str, str]] = []
    for i, pair in enumerate(collision["pairs"]):
        key = f"collision.pairs[{i}]"
        if not (isinstance(pair, list) and len(pair) == 2 and all(isinstance(p, str) for p in pair)):
            fail(key, f"expected [body, body], got {pair!r}")
        for name in pair:
            if name not in BODIES:
                fail(key, f"unknown body '{name}' (known: {', '.join(BODIES)})")
        if pair[0] == pair[1]:
            fail(key, f"a body cannot collide with itself: {pair!r}")
        if _joined(*pair):
            fail(key, f"{pair[0]} and {pair[1]} are joined directly; such a pair always touches")
        canon = tuple(sorted(pair))
        if canon in {tuple(sorted(p)) for p in pairs}:
            fail(key, f"duplicate pair {pair!r}")
        pairs.append((pair[0], pair[1]))

    return Params(
        **scalars,
        tool_lengths=tools,
        home_rho=home_rho,  # type: ignore[arg-type]
        housings=housings,
        glk_name=glk_name,
        glk_delta_deg=delta,
        glk_beta_max_deg=beta,
        shapes=shapes,
        collision_pairs=tuple(pairs),
        provenance=provenance.strip(),
        source=source,
        raw=copy.deepcopy(raw),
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

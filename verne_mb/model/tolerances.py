"""The 48 geometric parameters of the machine as built, and the tolerance file that bounds them.

Parameters (:data:`PARAMETERS`, the order of every sensitivity matrix and
tolerance vector): the components of the ``[deviations]`` keys of a model
file: ``A11.x A11.y A11.z ... A32.z`` (base joint centres at rho = 0, world
frame, mm), ``B11.x ... B32.z`` (platform joint centres, platform frame, mm),
``L11 ... L32`` (rod lengths, mm), ``guideway1.a guideway1.b ... guideway3.b``
(guideway tilts, degrees: ``u_i = Rx(a) Ry(b) (0, 0, 1)``).

The tolerance file (``models/tolerances.toml``)::

    distribution = "uniform"   # or "normal": the bound is 3 sigma
    [bounds]                   # mm, or deg for guideways
    A = 0.05                   # every component of every A_ij
    B = 0.05
    L = 0.02
    guideway = 0.01
    A11 = [0.05, 0.05, 0.02]   # per-key override, one bound per component
    [cost]                     # relative cost of tightening a class, for synthesis
    A = 1.0
    B = 1.0
    L = 2.0
    guideway = 4.0

Bounds are symmetric: parameter k lies in ``[-t_k, t_k]`` around the model
file's own deviation. A class key (``A``, ``B``, ``L``, ``guideway``) sets
every member; a per-key entry (``A11``, ``L22``, ``guideway3`` ...) overrides
it, with as many components as the deviation key has.
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from verne_mb.exceptions import FILE_KEY, ModelFileError
from verne_mb.model.params import (
    BASE_JOINTS,
    GUIDEWAY_KEYS,
    PLATFORM_JOINTS,
    ROD_LENGTH_KEYS,
    RODS,
    deviation_bound,
)

#: The 48 geometric parameters, in the order of the sensitivity columns.
PARAMETERS: tuple[str, ...] = (
    tuple(f"A{rod}.{c}" for rod in RODS for c in "xyz")
    + tuple(f"B{rod}.{c}" for rod in RODS for c in "xyz")
    + tuple(f"L{rod}" for rod in RODS)
    + tuple(f"guideway{i}.{c}" for i in (1, 2, 3) for c in "ab")
)
#: Unit of each parameter.
PARAMETER_UNITS: tuple[str, ...] = tuple("deg" if name.startswith("guideway") else "mm" for name in PARAMETERS)
#: Plausibility bound of each parameter (mm or deg): the largest magnitude a model file's deviation may have.
PARAMETER_LIMITS: np.ndarray = np.array([deviation_bound(name.partition(".")[0])[0] for name in PARAMETERS])
PARAMETER_LIMITS.setflags(write=False)
#: The tolerance classes and the deviation keys each covers.
CLASSES: dict[str, tuple[str, ...]] = {
    "A": BASE_JOINTS,
    "B": PLATFORM_JOINTS,
    "L": ROD_LENGTH_KEYS,
    "guideway": GUIDEWAY_KEYS,
}
DISTRIBUTIONS = ("uniform", "normal")
#: The range of a class's relative cost (only ratios matter; beyond this the synthesis loses precision).
COST_RANGE = (1e-6, 1e6)
#: The tolerance file that ships with the package.
DEFAULT_FILE = Path(__file__).resolve().parents[2] / "models" / "tolerances.toml"


def key_of(parameter: str) -> tuple[str, int]:
    """The ``[deviations]`` key of a parameter and the component index (``A11.y`` -> ``("A11", 1)``)."""
    key, _, comp = parameter.partition(".")
    return key, ("xyz".index(comp) if key[0] in "AB" else "ab".index(comp)) if comp else 0


def class_of(parameter: str) -> str:
    """The tolerance class (``A``, ``B``, ``L``, ``guideway``) of a parameter."""
    return "guideway" if parameter.startswith("guideway") else parameter[0]


#: Class of each parameter, in :data:`PARAMETERS` order.
PARAMETER_CLASSES: tuple[str, ...] = tuple(class_of(name) for name in PARAMETERS)


def deviation_vector(deviations) -> np.ndarray:
    """A model file's ``[deviations]`` (:class:`verne_mb.model.params.Deviations`) as a 48-vector (mm, deg)."""
    tables = {**deviations.base_joint, **deviations.platform_joint, **deviations.guideway}
    out = np.zeros(len(PARAMETERS))
    for k, name in enumerate(PARAMETERS):
        key, comp = key_of(name)
        if key in deviations.rod_length:
            out[k] = deviations.rod_length[key]
        elif key in tables:
            out[k] = tables[key][comp]
    return out


def with_deviations(raw: dict, delta) -> dict:
    """A copy of a model file's contents with ``delta`` (48-vector, mm and deg) added to its ``[deviations]``.

    The sum is written in full (every key), so that the result does not
    depend on which keys the file had.
    """
    delta = np.asarray(delta, dtype=float)
    out = copy.deepcopy(raw)
    table = out.setdefault("deviations", {})
    values: dict[str, list[float]] = {}
    for name, d in zip(PARAMETERS, delta):
        key, comp = key_of(name)
        n = deviation_bound(key)[2]
        if key not in values:
            old = table.get(key, 0.0 if n == 1 else [0.0] * n)
            values[key] = [float(old)] if n == 1 else [float(c) for c in old]
        values[key][comp] += float(d)
    for key, v in values.items():
        table[key] = v[0] if len(v) == 1 else v
    return out


@dataclass(frozen=True)
class Tolerances:
    """A validated tolerance file.

    Attributes:
        distribution: ``"uniform"`` (on [-t, t]) or ``"normal"`` (sigma = t / 3).
        bounds: t_k (48,), mm or deg, in :data:`PARAMETERS` order.
        cost: relative cost of tightening each parameter's class (48,).
        class_cost: the ``[cost]`` table by class.
        source: the file read (None for a dict).
    """

    distribution: str
    bounds: np.ndarray
    cost: np.ndarray
    class_cost: dict[str, float]
    source: str | None = None

    def draw(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """``n`` deviation vectors (n, 48) drawn from the distribution (mm, deg)."""
        if self.distribution == "uniform":
            return rng.uniform(-1.0, 1.0, size=(n, len(PARAMETERS))) * self.bounds
        return rng.standard_normal(size=(n, len(PARAMETERS))) * (self.bounds / 3.0)

    def as_dict(self) -> dict:
        """The tolerances for JSON: distribution, bounds and cost per parameter."""
        return {
            "distribution": self.distribution,
            "bounds": {name: float(t) for name, t in zip(PARAMETERS, self.bounds)},
            "cost": dict(self.class_cost),
            "source": None if self.source is None else Path(self.source).name,
        }


def _fail(source: str | None, key: str, message: str) -> NoReturn:
    raise ModelFileError(key, message, source)


def _bound(value: Any, key: str, source: str | None, limit: float, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        _fail(source, key, f"expected a number ({unit}), got {value!r}")
    v = float(value)
    if not math.isfinite(v) or v < 0.0:
        _fail(source, key, f"expected a finite bound >= 0 {unit}, got {value!r}")
    if v > limit:
        _fail(source, key, f"{v:g} {unit} is implausible for a manufacturing tolerance (at most {limit:g} {unit})")
    return v


def _per_key_bounds(bounds_raw: dict, source: str | None) -> dict[str, tuple[float, ...]]:
    """The bounds of the ``[bounds]`` table given per key (``A11``, ``L22`` ...; mm or deg), not per class.

    Raises:
        ModelFileError: naming the first unknown key or out-of-range bound.
    """
    per_key: dict[str, tuple[float, ...]] = {}
    for key, value in bounds_raw.items():
        if key in CLASSES:
            continue
        try:
            limit, unit, n = deviation_bound(key)
        except KeyError:
            _fail(source, f"bounds.{key}", "unknown key (expected A, B, L, guideway or a key such as A11, L22)")
        if n == 1:
            per_key[key] = (_bound(value, f"bounds.{key}", source, limit, unit),)
        else:
            if not isinstance(value, list) or len(value) != n:
                _fail(source, f"bounds.{key}", f"expected a list of {n} bounds ({unit})")
            per_key[key] = tuple(_bound(c, f"bounds.{key}[{i}]", source, limit, unit) for i, c in enumerate(value))
    return per_key


def _class_costs(cost_raw: dict, source: str | None) -> dict[str, float]:
    """The relative cost of each class of the ``[cost]`` table (within :data:`COST_RANGE`).

    Raises:
        ModelFileError: naming the first unknown key, missing class or out-of-range cost.
    """
    class_cost: dict[str, float] = {}
    for key in cost_raw:
        if key not in CLASSES:
            _fail(source, f"cost.{key}", "unknown key (expected A, B, L, guideway)")
    for cls in CLASSES:
        if cls not in cost_raw:
            _fail(source, f"cost.{cls}", "missing class cost")
        c = cost_raw[cls]
        if isinstance(c, bool) or not isinstance(c, int | float) or not COST_RANGE[0] <= c <= COST_RANGE[1]:
            _fail(
                source,
                f"cost.{cls}",
                f"expected a relative cost from {COST_RANGE[0]:g} to {COST_RANGE[1]:g}, got {c!r}",
            )
        class_cost[cls] = float(c)
    return class_cost


def from_dict(raw: Any, source: str | None = None) -> Tolerances:
    """Validate a parsed tolerance file.

    Raises:
        ModelFileError: naming the first offending key (``bounds.A11[2]``, ``cost.L`` ...).
    """
    if not isinstance(raw, dict):
        _fail(source, FILE_KEY, "expected a table at the top level")
    for key in raw:
        if key not in ("distribution", "bounds", "cost"):
            _fail(source, key, "unknown key (expected distribution, [bounds], [cost])")
    distribution = raw.get("distribution", "uniform")
    if distribution not in DISTRIBUTIONS:
        _fail(source, "distribution", f"expected one of {', '.join(DISTRIBUTIONS)}, got {distribution!r}")
    for table in ("bounds", "cost"):
        if table not in raw:
            _fail(source, table, "missing table")
        if not isinstance(raw[table], dict):
            _fail(source, table, "expected a table")
    bounds_raw, cost_raw = raw["bounds"], raw["cost"]
    per_key = _per_key_bounds(bounds_raw, source)
    class_bound: dict[str, float] = {}
    for cls, keys in CLASSES.items():
        limit, unit, _ = deviation_bound(keys[0])
        if cls not in bounds_raw:
            _fail(source, f"bounds.{cls}", "missing class bound")
        class_bound[cls] = _bound(bounds_raw[cls], f"bounds.{cls}", source, limit, unit)
    class_cost = _class_costs(cost_raw, source)
    bounds = np.empty(len(PARAMETERS))
    for k, name in enumerate(PARAMETERS):
        key, comp = key_of(name)
        bounds[k] = per_key[key][comp] if key in per_key else class_bound[class_of(name)]
    cost = np.array([class_cost[cls] for cls in PARAMETER_CLASSES])
    return Tolerances(distribution, bounds, cost, class_cost, source)


def load(path: str | Path | None = None) -> Tolerances:
    """Read and validate a tolerance file (default: :data:`DEFAULT_FILE`).

    Raises:
        ModelFileError: unreadable, not TOML, or a key out of range (naming it).
    """
    path = Path(path) if path is not None else DEFAULT_FILE
    source = str(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        _fail(source, FILE_KEY, f"cannot read it: {exc.strerror if isinstance(exc, OSError) else exc}")
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        _fail(source, FILE_KEY, f"not valid TOML: {exc}")
    return from_dict(raw, source)

"""The frames of a part program: the setup file, and the program frame placed in the machine frame at A, C.

A part program speaks of the workpiece: its points (X, Y, Z) are the tool
tip's position in the *program frame*, with Z up. The setup file (TOML,
optional) places that frame on the table:

``[workpiece]``
    ``origin = [x, y, z]``: the program frame's origin in the machine frame
    (mm) with the table at A = C = 0; default the centre of the table's
    upper face, ``[0, 0, z_table]``.
    ``stock_min``, ``stock_max``: the stock's corners in the program frame
    (mm, both or neither): an obstacle to every body but the tool.
``[offsets]``
    ``G54`` ... ``G59 = [x, y, z]``: the work offsets (mm, program frame); an
    offset not given is zero; G54 is in force at the start.
``[start]``
    ``program = [X, Y, Z]``: where the program starts (mm, program frame);
    default: the tool tip at the model's home strokes. ``table = [A, C]``:
    the table's angles at the start (degrees, default 0, 0).

The machine frame is z down; on the untilted table the program point lies at
``p = origin + (X, -Y, -Z)``, and with the table at A, C (degrees) at
``pivot + Rx(A) Rz(C) (p - pivot)``, ``pivot`` the table's pivot (mm,
machine frame): the table's own turn (:mod:`verne_mb.model.table`).
Every function is vectorised over points (N, 3) and angles (N, 2).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from verne_mb.exceptions import InputError
from verne_mb.model.table import table_rotation

#: The program frame's axes in the machine frame: x along x, y and z reversed (Z up, machine z down).
FLIP = np.array([1.0, -1.0, -1.0])
#: The work offsets a setup file may give.
OFFSETS = ("G54", "G55", "G56", "G57", "G58", "G59")
_KEYS = {
    "workpiece": ("origin", "stock_min", "stock_max"),
    "offsets": OFFSETS,
    "start": ("program", "table"),
}
#: Largest coordinate of a setup file (mm): beyond it no point is on this machine.
_MAX_MM = 1e5


@dataclass(frozen=True)
class Setup:
    """The workpiece on the table (mm, degrees).

    Attributes:
        origin_mm: (3,) the program frame's origin, machine frame, table at A = C = 0.
        stock_min_mm, stock_max_mm: (3,) the stock's corners, program frame (None: no stock).
        offsets: "G54".."G59" -> (x, y, z) mm, those given (the rest are zero).
        start_mm: (3,) the start point, program frame (None: the home tool tip).
        start_table_deg: (A, C) at the start.
        source: the setup file, or None.
    """

    origin_mm: np.ndarray
    stock_min_mm: np.ndarray | None = None
    stock_max_mm: np.ndarray | None = None
    offsets: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    start_mm: np.ndarray | None = None
    start_table_deg: tuple[float, float] = (0.0, 0.0)
    source: str | None = None


def _fail(key: str, message: str) -> InputError:
    return InputError(f"key '{key}': {message}", parameter="setup", value=key)


def _vector(value: Any, key: str, n: int = 3) -> np.ndarray:
    """``value`` as ``n`` finite numbers of at most :data:`_MAX_MM`."""
    if not isinstance(value, list) or len(value) != n:
        raise _fail(key, f"expected a list of {n} numbers, got {value!r}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or abs(v) > _MAX_MM:
            raise _fail(key, f"expected finite numbers of magnitude at most {_MAX_MM:g}, got {v!r}")
    return np.array(value, dtype=float)


def _tables(raw: dict) -> dict[str, dict]:
    """The known tables of a parsed setup file, every key checked to be known."""
    out = {}
    for name, value in raw.items():
        if name not in _KEYS:
            raise _fail(name, f"unknown key (expected {', '.join(_KEYS)})")
        if not isinstance(value, dict):
            raise _fail(name, f"expected a table, got {type(value).__name__}")
        for k in value:
            if k not in _KEYS[name]:
                raise _fail(f"{name}.{k}", f"unknown key (expected {', '.join(_KEYS[name])})")
        out[name] = value
    return out


def _read_toml(path: str | Path) -> dict:
    """The parsed setup file, or an error naming the file."""
    try:
        return tomllib.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror}", parameter="setup", value=str(path)) from None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise InputError(f"{path} is not a TOML file: {exc}", parameter="setup", value=str(path)) from None


def setup_of(raw: dict, z_table_mm: float, source: str | None = None) -> Setup:
    """A parsed setup file (a dict, as TOML reads it) validated into a :class:`Setup`.

    Args:
        raw: the file's tables.
        z_table_mm: the model's table height (mm, machine frame, z down): the default origin.
        source: the file, for messages.

    Raises:
        InputError: an unknown key, a value of the wrong shape, one stock corner without the other, or a
            stock corner not below the other; the message names the key.
    """
    t = _tables(raw)
    wp, off, st = t.get("workpiece", {}), t.get("offsets", {}), t.get("start", {})
    origin = _vector(wp["origin"], "workpiece.origin") if "origin" in wp else np.array([0.0, 0.0, z_table_mm])
    if ("stock_min" in wp) != ("stock_max" in wp):
        missing = "stock_max" if "stock_min" in wp else "stock_min"
        raise _fail(f"workpiece.{missing}", "missing (the stock needs both corners)")
    lo = hi = None
    if "stock_min" in wp:
        lo, hi = _vector(wp["stock_min"], "workpiece.stock_min"), _vector(wp["stock_max"], "workpiece.stock_max")
        if not np.all(lo < hi):
            raise _fail(
                "workpiece.stock_max", f"must exceed stock_min on every axis, got {lo.tolist()} and {hi.tolist()}"
            )
    offsets = {k: tuple(float(v) for v in _vector(off[k], f"offsets.{k}")) for k in OFFSETS if k in off}
    start = _vector(st["program"], "start.program") if "program" in st else None
    table = tuple(float(v) for v in _vector(st["table"], "start.table", 2)) if "table" in st else (0.0, 0.0)
    return Setup(origin, lo, hi, offsets, start, table, source)  # type: ignore[arg-type]


def load_setup(path: str | Path | None, z_table_mm: float) -> Setup:
    """The setup file at ``path`` (None: every default), validated (see :func:`setup_of`)."""
    if path is None:
        return setup_of({}, z_table_mm)
    return setup_of(_read_toml(path), z_table_mm, str(path))


def table_rotations(ac_deg) -> np.ndarray:
    """``Rx(A) Rz(C)`` (N, 3, 3) of table angles (N, 2), degrees (:func:`verne_mb.model.table.table_rotation`)."""
    ac = np.asarray(ac_deg, dtype=float).reshape(-1, 2)
    return table_rotation(ac[:, 0], ac[:, 1])


def to_machine(points_mm, ac_deg, setup: Setup, pivot_mm) -> np.ndarray:
    """Program-frame points (N, 3), mm, with the table at (N, 2) A, C (deg) -> machine-frame points (N, 3), mm."""
    x = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    pivot = np.asarray(pivot_mm, dtype=float)
    p = setup.origin_mm + x * FLIP
    return pivot + np.einsum("nij,nj->ni", table_rotations(ac_deg), p - pivot)


def to_program(points_mm, ac_deg, setup: Setup, pivot_mm) -> np.ndarray:
    """Machine-frame points (N, 3), mm, with the table at A, C (N, 2), deg -> program-frame points (N, 3), mm."""
    u = np.asarray(points_mm, dtype=float).reshape(-1, 3)
    pivot = np.asarray(pivot_mm, dtype=float)
    p = pivot + np.einsum("nji,nj->ni", table_rotations(ac_deg), u - pivot)
    return (p - setup.origin_mm) * FLIP

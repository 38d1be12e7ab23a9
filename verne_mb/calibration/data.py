"""The calibration's CSV files: plans, targets and measurements, read and checked, and written.

Every file has one header row with the units in the names and one row per
pose and target:

* a plan: :data:`PLAN_COLUMNS`, the commanded strokes (mm) and the target
  (mm, platform frame);
* measurements: :data:`MEASUREMENT_COLUMNS`, the same plus the target's
  measured position (mm, tracker frame or machine frame);
* targets: :data:`TARGET_COLUMNS`, points fixed to the platform (mm, platform frame).

A bad file raises :class:`verne_mb.exceptions.InputError` with one line
naming the file, the row (1 is the first row after the header; the file's
line number is given beside) and the column.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from verne_mb.exceptions import InputError

STROKE_COLUMNS = ("rho1_mm", "rho2_mm", "rho3_mm")
TARGET_COLUMNS = ("target_x_mm", "target_y_mm", "target_z_mm")
POSITION_COLUMNS = ("x_mm", "y_mm", "z_mm")
PLAN_COLUMNS = STROKE_COLUMNS + TARGET_COLUMNS
MEASUREMENT_COLUMNS = PLAN_COLUMNS + POSITION_COLUMNS
#: Digits written for every number (17 significant digits: a float read back is the same float).
_FORMAT = "{:.17g}"


@dataclass(frozen=True)
class Rows:
    """Rows of a plan or a measurement file.

    Attributes:
        rho_mm: commanded strokes (N, 3), mm.
        target_mm: the targets (N, 3), mm, platform frame.
        position_mm: measured positions (N, 3), mm (None for a plan).
        source: the file read (None when built in memory).
    """

    rho_mm: np.ndarray
    target_mm: np.ndarray
    position_mm: np.ndarray | None = None
    source: str | None = None

    def __len__(self) -> int:
        return len(self.rho_mm)

    def poses(self) -> tuple[np.ndarray, np.ndarray]:
        """The distinct stroke triples (M, 3), mm, in order of first appearance, and each row's pose index (N,)."""
        _, first, inverse = np.unique(self.rho_mm, axis=0, return_index=True, return_inverse=True)
        order = np.argsort(first)
        rank = np.empty_like(order)
        rank[order] = np.arange(len(order))
        return self.rho_mm[np.sort(first)], rank[inverse.reshape(-1)]


def _fail(parameter: str, source: str, detail: str, value=None):
    raise InputError(f"{source}: {detail}", parameter=parameter, value=value)


def read_table(path: str | Path, columns: tuple[str, ...], parameter: str) -> np.ndarray:
    """The numbers of a CSV file with exactly ``columns`` (any order), as (N, len(columns)) in that order.

    Args:
        path: the file.
        columns: the header it must have.
        parameter: the argument that named the file (for the error).

    Raises:
        InputError: unreadable, no header, a duplicate, missing or unknown
            column, a row of the wrong length, a value that is not a finite
            number: one line naming the row and column.
    """
    source = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        _fail(parameter, source, f"cannot read: {getattr(exc, 'strerror', None) or exc}", source)
    reader = csv.reader(io.StringIO(text))
    names = _header(reader, columns, parameter, source)
    index = [names.index(c) for c in columns]
    rows = []
    for fields in reader:
        if not fields or not any(f.strip() for f in fields):
            continue
        row = len(rows) + 1
        where = f"row {row} (line {reader.line_num})"
        if len(fields) != len(names):
            _fail(parameter, source, f"{where}: expected {len(names)} values, got {len(fields)}", fields)
        rows.append([_number(fields[k], f"{where}, column {c}", parameter, source) for c, k in zip(columns, index)])
    return np.array(rows, dtype=float).reshape(-1, len(columns))


def _header(reader, columns: tuple[str, ...], parameter: str, source: str) -> list[str]:
    """The names of the header row (the first row that is not blank), checked against ``columns``."""
    header = None
    for header in reader:
        if header and any(h.strip() for h in header):
            break
    else:
        header = None
    if not header:
        _fail(parameter, source, f"no header row (expected {','.join(columns)})", source)
    names = [h.strip() for h in header]
    line_of_header = reader.line_num
    seen: set[str] = set()
    for name in names:
        if name in seen:
            _fail(parameter, source, f"line {line_of_header}: column {name} appears twice in the header", name)
        seen.add(name)
    for name in names:
        if name not in columns:
            _fail(parameter, source, f"line {line_of_header}: unknown column {name!r} (expected {','.join(columns)})")
    for name in columns:
        if name not in seen:
            _fail(parameter, source, f"line {line_of_header}: missing column {name} (expected {','.join(columns)})")
    return names


def _number(field: str, where: str, parameter: str, source: str) -> float:
    """The finite number a CSV field holds; ``where`` names its row and column for the error."""
    text_value = field.strip()
    try:
        v = float(text_value)
    except ValueError:
        _fail(parameter, source, f"{where}: expected a number, got {text_value!r}", text_value)
    if not math.isfinite(v):
        _fail(parameter, source, f"{where}: expected a finite number, got {text_value!r}", v)
    return v


def read_plan(path: str | Path, parameter: str = "plan_csv") -> Rows:
    """A plan file (:data:`PLAN_COLUMNS`); see :func:`read_table`."""
    a = read_table(path, PLAN_COLUMNS, parameter)
    if not len(a):
        _fail(parameter, str(path), "no rows after the header")
    return Rows(a[:, :3], a[:, 3:6], None, str(path))


def read_measurements(path: str | Path, parameter: str = "measurements") -> Rows:
    """A measurement file (:data:`MEASUREMENT_COLUMNS`); see :func:`read_table`."""
    a = read_table(path, MEASUREMENT_COLUMNS, parameter)
    if not len(a):
        _fail(parameter, str(path), "no rows after the header")
    return Rows(a[:, :3], a[:, 3:6], a[:, 6:9], str(path))


def read_targets(path: str | Path, parameter: str = "targets_csv") -> np.ndarray:
    """Targets (T, 3), mm, platform frame, from a file of :data:`TARGET_COLUMNS`; see :func:`read_table`."""
    a = read_table(path, TARGET_COLUMNS, parameter)
    if not len(a):
        _fail(parameter, str(path), "no rows after the header")
    return a


def check_strokes(rows: Rows, rho_min: float, rho_max: float, parameter: str) -> None:
    """Refuse a stroke outside [rho_min, rho_max] (mm), naming its row and column.

    Raises:
        InputError: the first such stroke.
    """
    bad = np.argwhere((rows.rho_mm < rho_min) | (rows.rho_mm > rho_max))
    if len(bad):
        n, i = bad[0]
        v = rows.rho_mm[n, i]
        _fail(
            parameter,
            rows.source or "<rows>",
            f"row {n + 1}, column {STROKE_COLUMNS[i]}: {v:g} mm is outside the stroke [{rho_min:g}, {rho_max:g}] mm",
            float(v),
        )


def csv_text(rows: Rows) -> str:
    """The CSV text of ``rows``: a plan, or measurements when ``rows.position_mm`` is set."""
    columns = MEASUREMENT_COLUMNS if rows.position_mm is not None else PLAN_COLUMNS
    parts = [rows.rho_mm, rows.target_mm] + ([rows.position_mm] if rows.position_mm is not None else [])
    table = np.concatenate(parts, axis=1)
    lines = [",".join(columns)] + [",".join(_FORMAT.format(float(v)) for v in row) for row in table]
    return "\n".join(lines) + "\n"

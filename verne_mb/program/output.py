"""What a checked program writes, as it is checked: the JSON object with its blocks streamed, ``path.csv``.

The JSON object of ``verne-mb program`` holds ``blocks`` (one object per
block, written as each block is checked), then ``status``, ``first_failure``
and ``summary`` (known at the end); it goes to a stream (stdout with
``--json``) and to ``program.json``. ``path.csv`` gets one row per
interpolated point (:data:`CSV_COLUMNS`: the machine's actual tool tip
last), appended block by block. Files are
written under a temporary name and moved onto theirs when complete
(:func:`verne_mb.files.streamed_text`): an interrupted run leaves none.

Units: mm, degrees, mm/s.
"""

from __future__ import annotations

import json
import math

import numpy as np

from verne_mb import files
from verne_mb.program.run import BlockRecord, Summary

#: The columns of ``path.csv``.
CSV_COLUMNS = (
    "line",
    "n",
    "s_mm",
    "X_mm",
    "Y_mm",
    "Z_mm",
    "A_deg",
    "C_deg",
    "x_mm",
    "y_mm",
    "z_mm",
    "rho1_mm",
    "rho2_mm",
    "rho3_mm",
    "status",
    "v1_mm_s",
    "v2_mm_s",
    "v3_mm_s",
    "error_mm",
    "tip_x_mm",
    "tip_y_mm",
    "tip_z_mm",
)


def dumps(obj) -> str:
    """Strict JSON of ``obj`` (no NaN)."""
    return json.dumps(files.json_safe(obj), allow_nan=False)


class JsonStream:
    """The program's JSON object written to text streams as it is computed: blocks first, the verdict last."""

    def __init__(self, streams):
        self.streams = [s for s in streams if s is not None]
        self.count = 0
        self._write('{"blocks": [')

    def _write(self, text: str) -> None:
        for s in self.streams:
            s.write(text)

    def block(self, rec: BlockRecord) -> None:
        """Append one block's object."""
        self._write(("" if self.count == 0 else ", ") + dumps(rec.as_dict()))
        self.count += 1
        for s in self.streams:
            s.flush()

    def close(self, summary: Summary) -> None:
        """Write ``status``, ``first_failure`` and ``summary`` and close the object."""
        first = None if summary.first is None else summary.first.failure_dict()
        tail = {"status": summary.status, "first_failure": first, "summary": summary.as_dict()}
        self._write("], " + dumps(tail)[1:] + "\n")
        for s in self.streams:
            s.flush()


def _cell(x) -> str:
    if isinstance(x, str):
        return x
    x = float(x)
    return repr(x) if math.isfinite(x) else ""


def csv_header() -> str:
    """The first line of ``path.csv``."""
    return ",".join(CSV_COLUMNS) + "\n"


def csv_rows(rec: BlockRecord) -> str:
    """The rows of ``path.csv`` of one block (empty cells where a value does not exist)."""
    p, r, b = rec.path, rec.result, rec.block
    n = "" if b.n is None else str(int(b.n))
    cols = np.column_stack([p.s_mm, p.program_mm, p.ac_deg, p.machine_mm, r.rho_mm])
    tail = np.column_stack([r.slider_speed_mm_s, r.error_mm, r.tool_tip_mm])
    lines = []
    for k in range(len(p)):
        row = [str(int(b.line)), n] + [_cell(v) for v in cols[k]] + [str(r.status[k])] + [_cell(v) for v in tail[k]]
        lines.append(",".join(row))
    return "\n".join(lines) + "\n"

"""``verne-mb snapshot``: a meshcat scene saved as one HTML file: a pose, a workspace, an animated path."""

from __future__ import annotations

import math
import sys
from pathlib import Path

from verne_mb.cli.options import add_tool, finite
from verne_mb.cli.output import EXIT_NOT_COMPUTED, EXIT_OK, emit, load_params
from verne_mb.exceptions import InputError


def add_arguments(parser) -> None:
    """The pose (strokes and tool), the workspace to show, a path, the HTML file."""
    parser.add_argument(
        "--rho",
        metavar=("R1", "R2", "R3"),
        nargs=3,
        type=finite("--rho"),
        help="slider positions, mm (default: the home pose)",
    )
    add_tool(parser, help="tool length, mm")
    parser.add_argument("--workspace", metavar="DIR", help="a verne-mb sample output to show")
    parser.add_argument("--infeasible", action="store_true", help="also show infeasible sampled poses")
    parser.add_argument("--path", metavar="FILE", help="animate a path: rows of RHO1 RHO2 RHO3 (mm)")
    parser.add_argument("--tip-path", metavar="FILE", help="animate a path of tool-tip points: rows of X Y Z (mm)")
    parser.add_argument("--out", metavar="FILE.html", required=True, help="the HTML file to write")


def run(args) -> int:
    """Run ``verne-mb snapshot``; returns the exit status."""
    from verne_mb.kinematics import closure
    from verne_mb.report import analysis, viewer
    from verne_mb.verdict.checker import Checker

    if args.workspace and not (Path(args.workspace) / "summary.json").is_file():
        raise InputError(f"--workspace: {args.workspace} holds no verne-mb sample output (summary.json)")
    p = load_params(args)
    checker = Checker(closure.build(p))
    path = None
    if args.path:
        path = _read_rows(args.path, "--path", "RHO1 RHO2 RHO3 (mm)")
    elif args.tip_path:
        path = analysis.strokes_along_tool_tips(
            checker.machine, _read_rows(args.tip_path, "--tip-path", "X Y Z (mm)"), p.l_p1 + args.tool
        )
    try:
        snap = viewer.snapshot(checker, args.rho, args.tool, args.workspace, path, args.out, infeasible=args.infeasible)
    except ValueError as exc:
        sys.stderr.write(f"verne-mb: {exc}\n")
        return EXIT_NOT_COMPUTED
    v = snap.verdict
    payload = {
        "status": v.fk.status,
        "out": args.out,
        "feasible": v.feasible,
        "violations": v.violations,
        "collisions": [list(c) for c in v.collisions],
    }
    emit(
        args,
        payload,
        f"wrote {args.out}  (pose {v.fk.status}, "
        f"{'feasible' if v.feasible else 'violations: ' + ', '.join(v.violations)})",
    )
    return EXIT_OK


def _read_rows(path: str, option: str, columns: str):
    """Rows of three numbers from a text file (separated by commas or spaces; blank and ``#`` lines skipped).

    ``columns`` names the three numbers in messages (``"RHO1 RHO2 RHO3 (mm)"``).
    """
    import numpy as np

    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        reason = "not a text file" if isinstance(exc, UnicodeDecodeError) else (exc.strerror or str(exc))
        raise InputError(f"{option}: cannot read {path}: {reason}") from None
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        words = line.split("#", 1)[0].replace(",", " ").split()
        if not words:
            continue
        try:
            row = [float(w) for w in words]
        except ValueError:
            row = []
        if len(row) != 3 or not all(math.isfinite(v) for v in row):
            shown = line.strip() if len(line.strip()) <= 40 else line.strip()[:40] + "..."
            raise InputError(f"{option}: line {n} of {path} is not three finite numbers {columns}: {shown!r}")
        rows.append(row)
    if len(rows) < 2:
        raise InputError(f"{option}: {path} holds {len(rows)} row(s); a path needs at least two rows of {columns}")
    return np.array(rows)

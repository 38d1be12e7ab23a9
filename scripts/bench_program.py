"""Benchmark: checked points per second of a part program (``verne-mb program``), with the CPU unit.

A raster of G1 lines over 200 x 100 mm of the table, 20 mm above it (about
100,000 points at a 1 mm step by default), coal collisions, tool 50 mm, on
three machines:

* ideal: the nominal model, its own controller (closed-form IK);
* as built, nominal controller: ``models/examples/verne_as_built.toml``
  driven by the nominal model's closed form (the errors a user sees uncompensated);
* as-built controller: the same machine driven by its own model (the
  vectorised as-built IK; compensation).

Each figure is the whole check (interpolation, the controller's IK, the
machine's verdict, the speeds) over ``--workers`` processes, records built,
nothing written; beside the points per second of wall time, the points per
CPU second of every process (the parent and its workers), which a loaded
machine changes less. The CPU unit (seconds of ``python -c "sum(range(10**8))"``)
is measured before and after, and ``uptime``'s load printed.

    python scripts/bench_program.py [--points 100000] [--workers 2] [--only ideal]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

from verne_mb.model import params
from verne_mb.program import frames
from verne_mb.program.check import ProgramChecker
from verne_mb.program.run import Program

REPO = Path(__file__).resolve().parents[1]
AS_BUILT = REPO / "models" / "examples" / "verne_as_built.toml"


def cpu_unit() -> float:
    """Seconds of ``python -c "sum(range(10**8))"``."""
    t = time.perf_counter()
    subprocess.run([sys.executable, "-c", "sum(range(10**8))"], check=True)
    return time.perf_counter() - t


def raster(points: int, width: float = 200.0, depth: float = 100.0, z: float = 20.0) -> list[str]:
    """G-code of a raster over ``width`` x ``depth`` mm of the table, ``z`` mm above it.

    G1 lines along X, as many as ``points`` take at a 1 mm step, evenly spaced in Y.
    """
    rows = max(1, round(points / width))
    pitch = depth / rows
    y0 = -0.5 * depth
    lines = ["G21 G90 G17", f"G0 X{-width / 2:.3f} Y{y0:.3f} Z{z:.3f}", "G1 F3000"]
    for k in range(rows):
        x = width / 2 if k % 2 == 0 else -width / 2
        lines += [f"X{x:.3f}", f"Y{y0 + (k + 1) * pitch:.4f}"]
    return lines


def _cpu_s() -> float:
    """CPU seconds of this process and of its finished children (the pool's workers, once joined)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def one(label: str, machine, controller, lines, workers: int) -> None:
    """Check the raster once and print its points per second (wall) and per CPU second (every process)."""
    checker = ProgramChecker(machine, controller, 50.0, "coal")
    prog = Program(checker, frames.load_setup(None, machine.z_table), 1.0, 0.001)
    checker.checker.collision_model(0.0), checker.checker.tool_collision_model(50.0)  # built outside the timing
    t, cpu = time.perf_counter(), _cpu_s()
    n = fails = 0
    for rec in prog.records(prog.blocks(lines), workers=workers):
        n += len(rec.path)
        fails += rec.status != "ok"
    dt, dcpu = time.perf_counter() - t, _cpu_s() - cpu
    print(
        f"{label:<32} {n:7d} points in {dt:6.2f} s: {n / dt:8.0f} points/s, {n / dcpu:8.0f} points per CPU second "
        f"({fails} failing blocks)",
        flush=True,
    )


def main() -> None:
    """Run the benchmark and print its figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", choices=("ideal", "nominal-controller", "as-built-controller"), default=None)
    args = ap.parse_args()
    nominal, built = params.load(), params.load(AS_BUILT)
    lines = raster(args.points)
    before = cpu_unit()
    print(f"CPU unit before: {before:.2f} s; {os.popen('uptime').read().strip()}")
    print(f"raster of {len(lines)} lines, step 1 mm, tool 50 mm, coal collisions, {args.workers} workers")
    runs = (
        ("ideal", "ideal machine", nominal, None),
        ("nominal-controller", "as built, nominal controller", built, nominal),
        ("as-built-controller", "as built, as-built controller", built, built),
    )
    for key, label, machine, controller in runs:
        if args.only in (None, key):
            one(label, machine, controller, lines, args.workers)
    print(f"CPU unit after: {cpu_unit():.2f} s; {os.popen('uptime').read().strip()}")


if __name__ == "__main__":
    main()

"""Seconds of ``verne-mb report`` at its defaults, per stage, cold and rerun; sizes of what it hands a reader.

Prints the critical path (the longest stage: they run beside each other)
and the CPU unit. For where the time goes inside a stage, profile the
command: ``verne-mb report --profile report.prof`` then ``python -m pstats
report.prof`` (forked stages are not in that file; profile a stage's function
in one process for those).

Runs the report twice on a fresh output folder (the second run must reuse
every stage from the cache), prints each stage's time, the machine's load
(the CPU may be shared), the size of ``index.html`` and of everything the
report hands a reader (the output folder without its ``.cache``).

    python scripts/bench_report.py [--out DIR] [--step MM] [--tool MM ...]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from verne_mb.model import params
from verne_mb.report import page


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} cores"


def _cpu_unit() -> float:
    """Seconds of ``python -c "sum(range(10**8))"`` in a fresh interpreter (the CPU unit)."""
    t = time.perf_counter()
    subprocess.run([sys.executable, "-c", "sum(range(10**8))"], check=True)
    return time.perf_counter() - t


def _size_mb(folder: Path, skip: str = ".cache") -> float:
    total = 0
    for f in folder.rglob("*"):
        if f.is_file() and skip not in f.relative_to(folder).parts:
            total += f.stat().st_size
    return total / 1e6


def main() -> None:
    """Run the benchmark and print its figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="output folder (default: a new temporary one, removed after)")
    ap.add_argument("--step", type=float, default=20.0)
    ap.add_argument("--tool", type=float, action="append", default=None)
    args = ap.parse_args()
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_report_"))
    p = params.load()
    try:
        for label in ("cold", "rerun"):
            print(f"{label}: {_load()}")
            t0 = time.perf_counter()
            rep = page.build(p, out, step_mm=args.step, tools=args.tool)
            wall = time.perf_counter() - t0
            for name, s in rep["stages"].items():
                how = "reused" if s["from_cache"] else "computed"
                print(f"  {name:14s} {s['seconds']:7.1f} s wall {s['cpu_s']:7.1f} s CPU  {how}")
            cpu = sum(s["cpu_s"] for s in rep["stages"].values())
            print(f"  {'total':14s} {wall:7.1f} s wall {cpu:7.1f} s CPU  ({_load()})")
            # the stages run beside each other: the longest one is the critical path of the command
            longest = max(rep["stages"].items(), key=lambda kv: kv[1]["seconds"])
            print(f"  critical path: {longest[0]} ({longest[1]['seconds']:.1f} s of {wall:.1f} s)")
            print(f"  CPU unit now: {_cpu_unit():.2f} s; the command took {wall / _cpu_unit():.1f} units")
        page_mb = (out / "index.html").stat().st_size / 1e6
        print(f"index.html {page_mb:.2f} MB; handed to a reader {_size_mb(out):.1f} MB")
        print(f"cache {_size_mb(out / '.cache', skip='//'):.1f} MB")
    finally:
        if not args.out:
            shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()

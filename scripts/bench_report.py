"""Seconds of ``verne-mb report`` at its defaults, cold and rerun: each stage's wall and CPU time, the critical path.

Runs the command twice on a fresh output folder (the second run must reuse
every stage from the cache), each in a process of its own as a user would,
and prints per stage when it started (s after the report's start), its own
wall time, its CPU seconds (user + sys of the processes that did its work:
on a shared machine the wall time says less), whether it was computed or
reused, and ``*`` on the critical path: the chain of stages the run waited
for (the stages run beside each other; see
:meth:`verne_mb.report.stages.Runner.critical_path`). Then the command's
whole wall time and CPU seconds (every process it started), the machine's
load and the CPU unit (seconds of ``python -c "sum(range(10**8))"``),
measured before and after each run, and the sizes of what the report hands
a reader.

``--profile FILE`` instead runs the report once, cold, with every stage in
this one process (``one_process``, one worker), under cProfile: ``FILE``
then holds all the work (``python -m pstats FILE``), and the 25 functions of
most cumulative CPU time are printed. ``verne-mb report --profile FILE`` does
the same from the command line.

    python scripts/bench_report.py [--out DIR] [--step MM] [--tool MM ...] [--profile FILE]
"""

from __future__ import annotations

import argparse
import cProfile
import json
import os
import pstats
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

_REPO = Path(__file__).resolve().parents[1]


def _load() -> str:
    one, five, fifteen = os.getloadavg()
    return f"load {one:.2f} {five:.2f} {fifteen:.2f} on {os.cpu_count()} cores"


def _cpu_unit() -> float:
    """Seconds of ``python -c "sum(range(10**8))"`` in a fresh interpreter (the CPU unit)."""
    t = time.perf_counter()
    subprocess.run([sys.executable, "-c", "sum(range(10**8))"], check=True)
    return time.perf_counter() - t


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _size_mb(folder: Path, skip: str = ".cache") -> float:
    total = 0
    for f in folder.rglob("*"):
        if f.is_file() and skip not in f.relative_to(folder).parts:
            total += f.stat().st_size
    return total / 1e6


def _options(args) -> list[str]:
    return ["--step", str(args.step)] + [a for t in args.tool or [] for a in ("--tool", str(t))]


def _run(label: str, out: Path, args) -> None:
    """One ``verne-mb report`` in its own process; prints its stages, critical path and times."""
    unit_before = _cpu_unit()
    print(f"{label}: {_load()}; CPU unit before {unit_before:.2f} s")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(_REPO), os.environ.get("PYTHONPATH")]))}
    c0, t0 = _children_cpu(), time.perf_counter()
    cmd = [sys.executable, "-m", "verne_mb", "report", "--out", str(out), "--json", *_options(args)]
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall, cpu = time.perf_counter() - t0, _children_cpu() - c0
    stages = json.loads((out / "report.json").read_text())["stages"]
    print(f"  {'stage':14s} {'start s':>8s} {'wall s':>8s} {'CPU s':>8s}")
    for name, s in sorted(stages.items(), key=lambda kv: kv[1]["start_s"]):
        how = "reused" if s["from_cache"] else "computed"
        mark = "*" if s["critical"] else " "
        print(f"{mark} {name:14s} {s['start_s']:8.1f} {s['seconds']:8.1f} {s['cpu_s']:8.1f}  {how}")
    path = [(k, s) for k, s in sorted(stages.items(), key=lambda kv: kv[1]["start_s"]) if s["critical"]]
    chain = " -> ".join(f"{k} {s['seconds']:.1f} s" for k, s in path)
    print(f"  critical path: {chain} (= {sum(s['seconds'] for _, s in path):.1f} s)")
    unit_after = _cpu_unit()
    unit = 0.5 * (unit_before + unit_after)
    print(
        f"  the command: {wall:.1f} s wall, {cpu:.1f} s CPU (user + sys, all its processes); "
        f"CPU unit after {unit_after:.2f} s: {wall / unit:.1f} units wall, {cpu / unit:.1f} units CPU ({_load()})"
    )


def _profile(out: Path, args, file: str) -> None:
    """The report once, cold, every stage in this process, under cProfile (CPU time) written to ``file``."""
    from verne_mb.model import params
    from verne_mb.report import page

    p = params.load()
    prof = cProfile.Profile(time.process_time)
    t0 = time.perf_counter()
    prof.runcall(page.build, p, out, step_mm=args.step, tools=args.tool, workers=1, one_process=True)
    prof.dump_stats(file)
    print(f"profile of the whole report in one process ({time.perf_counter() - t0:.1f} s wall): {file}")
    pstats.Stats(file).sort_stats("cumulative").print_stats(25)


def main() -> None:
    """Run the benchmark and print its figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=None, help="output folder (default: a new temporary one, removed after)")
    ap.add_argument("--step", type=float, default=20.0)
    ap.add_argument("--tool", type=float, action="append", default=None)
    ap.add_argument("--profile", metavar="FILE", default=None, help="profile one cold run in one process instead")
    args = ap.parse_args()
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_report_"))
    try:
        if args.profile:
            _profile(out, args, args.profile)
            return
        for label in ("cold", "rerun"):
            _run(label, out, args)
        page_mb = (out / "index.html").stat().st_size / 1e6
        print(f"index.html {page_mb:.2f} MB; handed to a reader {_size_mb(out):.1f} MB")
        print(f"cache {_size_mb(out / '.cache', skip='//'):.1f} MB")
    finally:
        if not args.out:
            shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()

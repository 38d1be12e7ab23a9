"""Benchmark: fully checked samples per second of ``verne-mb sample``, nominal and deviated machines.

For each machine (the nominal model file, and every deviated one: the
``models/examples/*.toml`` files with a ``[deviations]`` table, or those
given with ``--model``) and each interference model (``paper``, ``coal``),
samples ``--samples`` random slider triples over the whole stroke box with
all the model's tool lengths on every core, the multibody model deciding
every sample (assembly map, closed-form seeds, continuation: see
docs/sampling.md), and prints samples/s and the statuses. Then profiles one
chunk per machine in this process to show where the time goes. The load
average of the machine is printed before and after: other processes share
the cores.

    python scripts/bench_sampling.py [--samples 1000000] [--workers N] [--model FILE ...] [--out DIR]

With ``--commands``, instead: the whole command ``python -m verne_mb sample
--samples N`` on the ideal machine and with ``--model`` of each deviated
machine, side by side in one run (volumes, meshes and figures included),
their wall times and CPU seconds (user + system of the command and its
workers), the ratios as built / ideal (goal: at most 2 in CPU seconds,
which other processes on the machine move less than wall time) and the CPU
unit (seconds of ``python -c "sum(range(10**8))"``) before and after.

    python scripts/bench_sampling.py --commands --samples 1000
"""

from __future__ import annotations

import argparse
import cProfile
import io
import os
import pstats
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from verne_mb.kinematics import closure
from verne_mb.model import params
from verne_mb.verdict.checker import Checker
from verne_mb.workspace import sampling

EXAMPLES = Path(__file__).resolve().parent.parent / "models" / "examples"
#: Goals on a 2-core machine, fully checked samples per second (paper model).
GOALS = {"nominal": 30_000, "deviated": 15_000}


def _machines(models: list[str]) -> list[tuple[str, params.Params]]:
    """(label, model) of the nominal machine and of every deviated one."""
    out = [("nominal", params.load())]
    paths = [Path(m) for m in models] or [f for f in sorted(EXAMPLES.glob("*.toml")) if ".closures." not in f.name]
    for path in paths:
        p = params.load(path)
        if p.raw.get("deviations"):
            out.append((f"deviated ({path.name})", p))
    return out


def _profile_chunk(p: params.Params, plan: sampling.Plan) -> str:
    """Profile of one chunk (paper model) in this process, the top functions by own time."""
    checker = Checker(closure.build(p))
    t = time.perf_counter()
    seeds = sampling.assembly_map(checker)
    t_map = time.perf_counter() - t
    _, rho = plan.chunk(1)
    sampling.evaluate_chunk(checker, rho[:200], p.tool_lengths, "paper", seeds=seeds)  # warm up
    prof = cProfile.Profile()
    t = time.perf_counter()
    prof.enable()
    sampling.evaluate_chunk(checker, rho, p.tool_lengths, "paper", seeds=seeds)
    prof.disable()
    dt = time.perf_counter() - t
    text = io.StringIO()
    stats = pstats.Stats(prof, stream=text)
    stats.sort_stats("cumulative").print_stats("checker.py:.*(solve_batch|_follow_branch|judge_batch|read_batch)")
    stats.sort_stats("cumulative").print_stats("(closure.py:.*(continue_to|newton_at))|platform_tangent")
    stats.sort_stats("tottime").print_stats(12)
    return (
        f"assembly map: {t_map:.2f} s (once per run); one chunk of {len(rho)} samples, paper, one process, "
        f"under the profiler: {len(rho) / dt:.0f} samples/s\n{text.getvalue()}"
    )


def _cpu_unit() -> float:
    """Seconds of ``python -c "sum(range(10**8))"`` in a fresh interpreter."""
    t = time.perf_counter()
    subprocess.run([sys.executable, "-c", "sum(range(10**8))"], check=True)
    return time.perf_counter() - t


def _commands(args, base: Path) -> None:
    """Whole ``sample`` commands, ideal against each machine as built, side by side."""
    paths = [Path(m) for m in args.model] or [EXAMPLES / "verne_as_built.toml"]
    print(f"CPU unit before: {_cpu_unit():.2f} s; load {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    times, cpus = {}, {}
    for label, model in [("ideal", None)] + [(f"as built ({m.name})", m) for m in paths]:
        cmd = [sys.executable, "-m", "verne_mb", "sample", "--samples", str(args.samples), "--out", str(base / label)]
        cmd += ["--workers", str(args.workers)] + (["--model", str(model)] if model else [])
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t = time.perf_counter()
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
        times[label] = time.perf_counter() - t
        after = resource.getrusage(resource.RUSAGE_CHILDREN)  # the command and its workers, once they ended
        cpus[label] = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
        print(f"  {label:40s} wall {times[label]:7.1f} s, CPU {cpus[label]:7.1f} s  ({' '.join(cmd[2:])})")
    for label in times:
        if label != "ideal":
            print(
                f"  {label}: {cpus[label] / cpus['ideal']:.2f} x the ideal machine in CPU seconds (goal <= 2), "
                f"{times[label] / times['ideal']:.2f} x in wall time"
            )
    print(f"CPU unit after: {_cpu_unit():.2f} s; load {' '.join(f'{x:.2f}' for x in os.getloadavg())}")


def main():
    """Run the benchmark and print samples/s, statuses and profiles."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    ap.add_argument("--model", action="append", default=[], help="a deviated model file (default: models/examples)")
    ap.add_argument("--collisions", action="append", choices=("paper", "coal"), default=None)
    ap.add_argument("--no-profile", action="store_true")
    ap.add_argument("--commands", action="store_true", help="whole sample commands, ideal beside as built")
    ap.add_argument("--out", default=None, help="keep the runs here (default: a temporary directory)")
    args = ap.parse_args()
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_sampling_"))
    if args.commands:
        _commands(args, base)
        if not args.out:
            shutil.rmtree(base, ignore_errors=True)
        return
    models = args.collisions or ["paper", "coal"]
    machines = _machines(args.model)
    t_all = time.perf_counter()
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())} ({os.cpu_count()} cores)")
    print(f"{args.samples} random samples over the stroke box, {args.workers} workers\n")
    for label, p in machines:
        plan = sampling.Plan.make(p, samples=args.samples, seed=1)
        print(f"{label}: tools {list(p.tool_lengths)} mm")
        for model in models:
            out = base / f"{label.split()[0]}_{model}"
            shutil.rmtree(out, ignore_errors=True)
            t = time.perf_counter()
            s = sampling.run(p, plan, p.tool_lengths, model, out, workers=args.workers, meshes=False)
            wall = time.perf_counter() - t
            goal = GOALS["nominal" if label == "nominal" else "deviated"]
            verdict = "" if model != "paper" else (" (goal met)" if s["samples_per_s"] >= goal else " (goal MISSED)")
            print(
                f"  {model:>5}: {s['samples_per_s']:8.0f} samples/s{verdict}, goal {goal} in the paper model "
                f"(sampling {s['sampling_s']:.1f} s incl. the map, with summary {wall:.1f} s)"
            )
            print(f"         statuses {s['statuses']}")
            r0 = next(r for r in s["results"] if r["point"] == "P")
            print(f"         tool {r0['tool_mm']:g} mm, P: {r0['volume_m3']:.5f} m3 (+- {r0['volume_stderr_m3']:.5f})")
        print()
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"load average after: {load}; total {time.perf_counter() - t_all:.0f} s")
    if not args.out:
        shutil.rmtree(base, ignore_errors=True)
    if not args.no_profile:
        for label, p in machines:
            print(f"\n== where the time goes: {label} ==")
            print(_profile_chunk(p, sampling.Plan.make(p, samples=args.samples, seed=1)))


if __name__ == "__main__":
    main()

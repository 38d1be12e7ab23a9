"""Benchmark: fully checked samples per second of ``verne-mb sample``.

Runs the sampling of at least 1e6 random slider triples over the whole
stroke box in each interference model (all worker processes of this
machine, the nominal tool lengths), prints samples/s, then profiles one
chunk in this process to show where the time goes.

    python scripts/bench_sampling.py [--samples 1000000] [--workers N] [--out DIR]
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import shutil
import tempfile
import time
from pathlib import Path

from verne_mb.kinematics import closure
from verne_mb.model import params
from verne_mb.verdict.checker import Checker
from verne_mb.workspace import sampling


def main():
    """Run the benchmark and print samples/s and a profile of one chunk."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--workers", type=int, default=os.cpu_count())
    ap.add_argument("--out", default=None, help="keep the runs here (default: a temporary directory)")
    args = ap.parse_args()
    p = params.load()
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_sampling_"))
    plan = sampling.Plan.make(p, samples=args.samples, seed=1)
    print(
        f"{args.samples} random samples over the stroke box, tools {list(p.tool_lengths)} mm, {args.workers} workers\n"
    )
    for model in ("paper", "coal"):
        out = base / model
        shutil.rmtree(out, ignore_errors=True)
        t = time.perf_counter()
        s = sampling.run(p, plan, p.tool_lengths, model, out, workers=args.workers)
        wall = time.perf_counter() - t
        st = s["status_counts"]
        print(
            f"{model:>5}: {s['samples_per_s']:8.0f} samples/s  (sampling {s['elapsed_s']:.1f} s, "
            f"with summary {wall:.1f} s; statuses {st})"
        )
        for r in s["results"]:
            if r["tool_mm"] in (0.0, 200.0):
                print(
                    f"        tool {r['tool_mm']:5g} {r['point']}: {r['volume_m3']:.5f} m3 "
                    f"(+- {r['volume_stderr_m3']:.5f}, voxels {r['volume_voxel_m3']:.5f})"
                )
    if not args.out:
        shutil.rmtree(base, ignore_errors=True)
    print("\ntarget: 30000 fully checked samples per second or more\n")
    checker = Checker(closure.build(p))
    _, rho = plan.chunk(0)
    sampling.evaluate_chunk(checker, rho[:200], p.tool_lengths, "coal")  # warm up the pools
    prof = cProfile.Profile()
    prof.enable()
    t = time.perf_counter()
    sampling.evaluate_chunk(checker, rho, p.tool_lengths, "coal")
    dt = time.perf_counter() - t
    prof.disable()
    print(f"one chunk of {len(rho)} samples, coal, one process: {len(rho) / dt:.0f} samples/s; profile:")
    pstats.Stats(prof).sort_stats("tottime").print_stats(14)


if __name__ == "__main__":
    main()

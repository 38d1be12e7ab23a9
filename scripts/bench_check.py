"""Benchmark: microseconds per fully checked sample.

Microseconds per fully checked sample (closure solve, the 12 joint readings against the GLK limit, interference) on warm
starts, next to the solve alone.

Warm start: the vectorised closed-form predictor (closure.analytic_seed),
then the multibody solve. "verdict" is Checker.check, one sample at a time,
every constraint evaluated; "with margins" adds the parallel-singularity
margin (an SVD) and coal's minimum distance over all pairs, as
``verne-mb check`` prints them; "batched" is Checker.check_batch, the same
verdicts computed for all samples at once (what sampling uses).

    python scripts/bench_check.py [--n 2000] [--tool 100] [--profile]
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

from verne_mb.kinematics import analytic, closure
from verne_mb.model import params
from verne_mb.verdict.checker import Checker


def samples(p, n, seed=3):
    """Slider triples in the stroke whose pose lies in the nominal workspace's box."""
    return analytic.random_poses(p, n, seed, (-300, -290, 660), (260, 290, 1350))[4]


def main():
    """Run the benchmark and print its figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000)
    ap.add_argument("--tool", type=float, default=100.0)
    ap.add_argument("--profile", action="store_true", help="print where the time of a coal verdict goes")
    args = ap.parse_args()
    p = params.load()
    m = closure.build(p)
    checker = Checker(m)
    rho = samples(p, args.n)
    t0 = time.perf_counter()
    seeds = closure.analytic_seed(m, rho)
    seed_us = (time.perf_counter() - t0) / len(rho) * 1e6
    checker.collision_model(args.tool)  # built once, outside the timing

    def run(label, fn):
        t = time.perf_counter()
        out = [fn(r, q) for r, q in zip(rho, seeds)]
        us = (time.perf_counter() - t) / len(rho) * 1e6
        print(f"{label:<44} {us:8.1f} us/sample  (+ {seed_us:.1f} us seed = {us + seed_us:.1f})")
        return out

    print(f"{len(rho)} samples in the stroke, tool {args.tool:g} mm\n")
    solves = run("solve alone", lambda r, q: closure.solve(m, r, q))
    assert all(s.ok for s in solves)
    for model in ("paper", "coal"):
        run(f"verdict, {model} model", lambda r, q, model=model: checker.check(r, args.tool, model, q, margins=False))
    for model in ("paper", "coal"):
        run(f"verdict with margins, {model} model", lambda r, q, model=model: checker.check(r, args.tool, model, q))
    for model in ("paper", "coal"):
        t = time.perf_counter()
        bv = checker.check_batch(rho, args.tool, model)  # seeds included
        us = (time.perf_counter() - t) / len(rho) * 1e6
        print(
            f"{'batched verdict, ' + model + ' model':<44} {us:8.1f} us/sample"
            f"  (seed included; {int(bv.feasible.sum())} feasible)"
        )
    print("\ntarget: 60 us or less per fully checked sample")
    if args.profile:
        prof = cProfile.Profile()
        prof.enable()
        checker.check_batch(rho, args.tool, "coal")
        prof.disable()
        pstats.Stats(prof).sort_stats("tottime").print_stats(12)


if __name__ == "__main__":
    main()

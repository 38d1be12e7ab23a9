"""Benchmark: sensitivity matrices per second, and the wall time of an exact tolerance Monte Carlo.

1. Sensitivity matrices (6 x 48, implicit-function theorem on the closure
   Jacobian) at ``--poses`` closed configurations of the nominal machine,
   in this process (goal: 1e5 poses in under 60 s on 2 cores).
2. ``verne-mb tolerance`` with ``--machines`` machines x ``--samples`` random
   samples, paper model, tool 0 (goal: 100 x 1e5 in under 15 minutes on 2
   cores), with where the time goes (the study's ``timings``: sampling, of
   which preparing the machines' runs and assembly maps and computing their
   chunks, summed over workers; the reference's sensitivities; the linear
   study and corners; the synthesis; its verification; the results; the
   figures).

The load average is printed before and after: other processes share the cores.

    python scripts/bench_tolerance.py [--poses 100000] [--machines 100] [--samples 100000] [--workers N] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from verne_mb.kinematics import closure, sensitivity
from verne_mb.model import params
from verne_mb.model import tolerances as tl
from verne_mb.tolerance import study
from verne_mb.workspace import sampling


def _configurations(machine, n: int, seed: int = 0) -> np.ndarray:
    """``n`` closed configurations: a few hundred solved triples, repeated (the cost does not depend on the pose)."""
    rng = np.random.default_rng(seed)
    Q = []
    while len(Q) < min(n, 500):
        res = closure.solve(machine, rng.uniform(machine.params.rho_min, machine.params.rho_max, 3))
        if res.ok:
            Q.append(res.q)
    return np.array(Q)[np.arange(n) % len(Q)]


def main() -> None:
    """Run both measurements and print them."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--poses", type=int, default=100_000)
    ap.add_argument("--machines", type=int, default=100)
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--verify-machines", type=int, default=20)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--out", default=None, help="keep the study here (default: a temporary directory)")
    args = ap.parse_args()
    print(f"load average before: {os.getloadavg()}")
    p = params.load()
    machine = closure.build(p)
    Q = _configurations(machine, args.poses)
    t = time.perf_counter()
    for part in np.array_split(Q, max(1, len(Q) // 4096)):
        sensitivity.of_configurations(machine, part, sigma=True)
    dt = time.perf_counter() - t
    print(f"sensitivity matrices: {args.poses} poses in {dt:.1f} s, {args.poses / dt:,.0f} per s (one process)")

    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_tol_"))
    plan = sampling.Plan.make(p, samples=args.samples, seed=0)
    t = time.perf_counter()
    result = study.run(
        p,
        tl.load(),
        plan,
        args.machines,
        0,
        "paper",
        out,
        n_workers=args.workers,
        verify_machines=args.verify_machines,
    )
    wall = time.perf_counter() - t
    print(
        f"Monte Carlo: {args.machines} machines (+ {args.verify_machines} verifying the synthesis, + the reference) "
        f"x {args.samples} samples, paper model, tool 0: {wall:.0f} s wall ({wall / 60:.1f} min)"
    )
    print("where the time goes (s):")
    for key, value in result["timings"].items():
        print(f"  {key:<40} {value:9.1f}")
    print("distributions:", json.dumps(result["distributions"], indent=1))
    print(f"load average after: {os.getloadavg()}")
    if not args.out:
        shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()

"""Benchmark: what the boundary correction of the volumes costs, and the volumes it gives.

For each interference model (``paper``, ``coal``) and each grid step
(``--step``, default 20 and 10 mm; the report samples at 20 mm), samples the
nominal machine with all the model's tool lengths on ``--workers`` cores
(untimed here: ``scripts/bench_sampling.py`` measures sampling), then times
what the correction adds to the run's summary: the bisection of every grid
edge whose ends differ in feasibility on the multibody model
(``sampling.boundary_crossings``) and the corrected estimates with their
uncertainty (``volumes.BoundaryCorrection``). Prints those times and, per
tool length and point, the corrected volume with its uncertainty and the
plain midpoint rule. Wall and CPU times are printed (the CPU time does not
depend on other processes: on an idle machine the bisection's wall time is
its CPU time over the workers). The load average is printed before and after: other
processes share the cores.

    python scripts/bench_volumes.py [--step 20 --step 10] [--workers N] [--out DIR]
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from verne_mb.model import params
from verne_mb.verdict.checker import constraint_names
from verne_mb.workspace import sampling, volumes


def _cpu_s() -> float:
    """CPU seconds of this process and its finished children (the bisection's workers)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def _bench(p: params.Params, step: float, collisions: str, workers: int, out: Path) -> float:
    """Sample one grid, time its boundary correction, print the volumes; returns the correction's time (s)."""
    plan = sampling.Plan.make(p, step_mm=step)
    tools = tuple(p.tool_lengths)
    sampling.run(p, plan, tools, collisions, out, workers=workers, meshes=False)
    run = sampling.prepare(p, plan, tools, collisions, out)
    data = sampling.load(out)
    names = constraint_names(collisions)
    t0, c0 = time.perf_counter(), _cpu_s()
    crossings = sampling.boundary_crossings(run, data, workers)
    t_bisect, c_bisect = time.perf_counter() - t0, _cpu_s() - c0
    rows = []
    t0, c0 = time.perf_counter(), _cpu_s()
    for t, tool in enumerate(tools):
        feas = volumes.feasible_mask(data, t, names, ())
        correction = volumes.BoundaryCorrection(plan, feas, crossings[t])
        for point in ("P", "U"):
            det = np.zeros(len(feas))
            det[feas] = volumes.jacobian_det(data["tangent"][feas], point, p.l_p1 + tool)
            est = correction.estimate(det)
            rows.append((tool, point, est, plan.weight_m3 * det.sum(), est["boundary"]["crossings"]))
    t_estimate, c_estimate = time.perf_counter() - t0, _cpu_s() - c0
    edges = sum(len(c.t) for c in crossings)
    print(
        f"\n{collisions}, {plan.step_mm:g} mm ({plan.n_per_axis}^3 = {plan.samples:,} samples, {len(tools)} tools): "
        f"bisection {t_bisect:.1f} s wall, {c_bisect:.1f} s CPU ({edges:,} edges x tools, {workers} workers); "
        f"estimates {t_estimate:.1f} s wall, {c_estimate:.1f} s CPU"
    )
    print("  tool mm  point  corrected m3            uncorrected m3   change    crossings")
    for tool, point, est, plain, count in rows:
        v, se = est["volume_m3"], est["volume_stderr_m3"]
        print(
            f"  {tool:7g}  {point:>5}  {v:.6f} +- {se:.6f}    {plain:.6f}         "
            f"{100 * (v / plain - 1):+.3f}%   {count:,}"
        )
    return t_bisect + t_estimate


def main() -> None:
    """Run the benchmark (see the module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--step", type=float, action="append", help="grid step, mm (repeat; default 20 and 10)")
    ap.add_argument("--workers", type=int, default=None, help="worker processes (default: the cores)")
    ap.add_argument("--out", default=None, help="directory for the runs (default: a temporary one, removed)")
    args = ap.parse_args()
    steps = args.step or [20.0, 10.0]
    workers = sampling.check_workers(args.workers)
    p = params.load()
    print(f"load average before: {os.getloadavg()}")
    base = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_volumes_"))
    try:
        for step in steps:
            total = 0.0
            for collisions in ("paper", "coal"):
                total += _bench(p, step, collisions, workers, base / f"{collisions}_{step:g}")
            print(f"\nboundary correction at {step:g} mm, both interference models: {total:.1f} s")
    finally:
        if not args.out:
            shutil.rmtree(base, ignore_errors=True)
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()

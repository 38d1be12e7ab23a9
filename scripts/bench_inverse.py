"""Benchmark: tool-tip inverse kinematics per batch size, ideal closed form and machine as built.

Prints, for batches of 10 and 10,000 random tool-tip points of the workspace
(the largest tool length of the model file), the time per batch and the
points per second of:

* ``analytic.platform_of_tool_tip`` (Eq. 17 solved for P, ideal machine);
* ``inverse.strokes_of_many_points`` on the ideal machine (the closed form);
* ``inverse.strokes_of_many_points`` on the machine as built
  (``--model``, default ``models/examples/verne_as_built.toml``: the six
  distance equations of its per-element geometry).

Each figure is the best of ``--repeat`` runs in this one process (one core).
The CPU unit, the seconds of ``python -c "sum(range(10**8))"``, is measured
before and after, beside the figures: on a shared machine it moves.

    python scripts/bench_inverse.py [--model FILE] [--repeat 7]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from verne_mb.kinematics import analytic, inverse
from verne_mb.model import params

AS_BUILT = Path(__file__).resolve().parent.parent / "models" / "examples" / "verne_as_built.toml"
#: Goals of issue 21 (one core): seconds for 10 points as built, points/s in batches of 10,000.
GOALS = {"as built, 10 points": 2e-3, "as built /s": 100_000, "ideal /s": 500_000}


def cpu_unit() -> float:
    """Seconds of ``python -c "sum(range(10**8))"`` in a fresh interpreter."""
    t = time.perf_counter()
    subprocess.run([sys.executable, "-c", "sum(range(10**8))"], check=True)
    return time.perf_counter() - t


def tool_tips(p: params.Params, n: int, seed: int) -> tuple[np.ndarray, float]:
    """``n`` tool-tip points (n, 3), mm, of random working-mode poses of the ideal machine, and d_pu, mm."""
    d_pu = p.l_p1 + max(p.tool_lengths)
    x, y, z, alpha, _ = analytic.random_poses(p.ideal(), n, seed, (-300, -280, 700), (260, 280, 1350))
    return np.c_[analytic.tool_tip(x, y, z, alpha, d_pu)], d_pu


def best(f, repeat: int) -> tuple[float, float]:
    """Least wall time and least process (CPU) time of ``repeat`` calls of ``f``, s.

    On a shared machine the process time leaves out the waits for a core.
    """
    walls, cpus = [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        f()
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    return min(walls), min(cpus)


def main() -> None:
    """Run the benchmark and print its figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=str(AS_BUILT), help="a model file with a [deviations] table")
    ap.add_argument("--repeat", type=int, default=7)
    args = ap.parse_args()
    built = params.load(args.model)
    ideal = built.ideal()
    unit_before = cpu_unit()
    print(f"CPU unit before: {unit_before:.2f} s; load {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    U, d_pu = tool_tips(ideal, 10_000, seed=21)
    print(f"{len(U)} tool-tip points, d_pu = {d_pu:g} mm, model as built: {args.model}")
    cases = [
        ("platform_of_tool_tip (ideal)", lambda pts: analytic.platform_of_tool_tip(pts, d_pu, ideal)),
        ("strokes_of_many_points, ideal", lambda pts: inverse.strokes_of_many_points(ideal, pts, d_pu)),
        ("strokes_of_many_points, as built", lambda pts: inverse.strokes_of_many_points(built, pts, d_pu)),
    ]
    figures = {}
    for name, f in cases:
        f(U[:10])  # warm up
        for n in (10, 1000, 10_000):
            pts = U[:n]
            t, cpu = best(lambda pts=pts, f=f: f(pts), args.repeat if n < 10_000 else max(3, args.repeat // 2))
            figures[name, n] = t
            print(
                f"  {name:34s} {n:6d} points: {t * 1e3:8.2f} ms  {n / t:10.0f} points/s"
                f"  (process time {cpu * 1e3:8.2f} ms, {n / max(cpu, 1e-9):10.0f} points/s)"
            )
    unit_after = cpu_unit()
    unit = 0.5 * (unit_before + unit_after)
    print(f"CPU unit after: {unit_after:.2f} s; load {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    checks = [
        ("as built, 10 points", figures["strokes_of_many_points, as built", 10], "<=", GOALS["as built, 10 points"]),
        ("as built /s", 10_000 / figures["strokes_of_many_points, as built", 10_000], ">=", GOALS["as built /s"]),
        ("ideal /s", 10_000 / figures["strokes_of_many_points, ideal", 10_000], ">=", GOALS["ideal /s"]),
    ]
    for label, value, op, goal in checks:
        met = value <= goal if op == "<=" else value >= goal
        shown = f"{value * 1e3:.2f} ms" if label.endswith("points") else f"{value:.0f}/s"
        goal_s = f"{goal * 1e3:g} ms" if label.endswith("points") else f"{goal:.0f}/s"
        print(f"goal {label}: {shown} {op} {goal_s}: {'met' if met else 'MISSED'} (CPU unit {unit:.2f} s)")


if __name__ == "__main__":
    main()

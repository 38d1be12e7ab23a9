"""Benchmark: microseconds per constrained forward-kinematics solve.

Cold (from the home configuration), warm (from the solution 10 mm away in
rho), warm along a grid line (closure.Continuation, steps of 10 mm and
2 mm), the analytic predictor followed by the multibody check, and a naive
baseline in the same run: scipy.optimize.least_squares on the same
Pinocchio residual, per sample. Every solve must end ``ok`` with a residual
of 1e-10 m or better; the script says so.

    python scripts/bench_fk.py [--n 2000]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from scipy.optimize import least_squares

from verne_mb.kinematics import analytic, closure
from verne_mb.model import params


def random_rho(p, n, seed=1):
    """Slider triples in the stroke whose pose lies in the nominal workspace's box."""
    return analytic.random_poses(p, n, seed, (-300, -290, 660), (260, 290, 1350))[4]


def timed(label, fn, items, n_solves=None):
    """Run ``fn`` on every item; print and return the microseconds per solve."""
    t0 = time.perf_counter()
    results = [fn(x) for x in items]
    dt = time.perf_counter() - t0
    n = n_solves or len(items)
    ok = all(r is True or (getattr(r, "ok", False) and r.residual_m <= 1e-10) for r in results)
    us = dt / n * 1e6
    print(f"{label:<48} {us:9.1f} us/solve   ({n} solves, all ok: {ok})")
    return us


def main():
    """Run every case and print the timings."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="samples per case")
    args = ap.parse_args()
    p = params.load()
    m = closure.build(p)
    rho = random_rho(p, args.n)
    print(f"pin {__import__('pinocchio').__version__}, {args.n} random working-mode samples\n")

    cold = timed("cold (from home)", lambda r: closure.solve(m, r), rho)

    # warm: from the solution at rho + 10 mm along a random direction
    rng = np.random.default_rng(2)
    dirs = rng.normal(size=rho.shape)
    dirs *= 10.0 / np.linalg.norm(dirs, axis=1)[:, None]
    neighbours = [closure.solve(m, np.clip(r + d, p.rho_min, p.rho_max)) for r, d in zip(rho, dirs)]
    pairs = [(r, nb.q) for r, nb in zip(rho, neighbours) if nb.ok]
    warm = timed("warm (Newton from a solution 10 mm away)", lambda rq: closure.solve(m, rq[0], rq[1]), pairs)

    line_us = {}
    for step in (10.0, 2.0):
        # grid lines along rho1 through random starts
        starts = rho[: max(10, args.n // 200)]
        lines = []
        for s in starts:
            k = np.arange(1, 1 + int(200 / step))
            line = np.c_[s[0] + step * k, np.full(len(k), s[1]), np.full(len(k), s[2])]
            line = line[line[:, 0] <= p.rho_max]
            lines.append((s, line))
        total = sum(len(line) for _, line in lines)

        def walk(item):
            s, line = item
            walker = closure.Continuation(m, closure.solve(m, s, sigma=True))
            return all(walker.solve(r).ok for r in line)

        # time only the walks (the start solves are included but few)
        line_us[step] = timed(f"warm along a grid line, step {step:g} mm (Continuation)", walk, lines, total)

    t0 = time.perf_counter()
    seeds = closure.analytic_seed(m, rho)  # vectorised over all samples
    seed_us = (time.perf_counter() - t0) / len(rho) * 1e6
    seeded = timed(
        "analytic seed, then multibody Newton", lambda rs: closure.solve(m, rs[0], rs[1]), list(zip(rho, seeds))
    )
    print(
        f"{'  + the vectorised analytic seed itself':<48} {seed_us:9.1f} us/solve   (total {seeded + seed_us:.1f} us)"
    )

    # naive baseline: scipy least_squares on the same residual, passive coordinates
    def lsq(r, q0):
        q_start = m.with_rho(q0, np.asarray(r) * 1e-3)

        def fun(dv):
            v = np.zeros(m.model.nv)
            v[m.passive_v] = dv
            return m.residual(m.integrate(q_start, v))

        def jac(dv):
            v = np.zeros(m.model.nv)
            v[m.passive_v] = dv
            return m.residual_and_jacobian(m.integrate(q_start, v))[1][:, m.passive_v]

        sol = least_squares(fun, np.zeros(len(m.passive_v)), jac=jac, xtol=1e-15, ftol=1e-15, gtol=1e-15)
        return bool(np.linalg.norm(sol.fun.reshape(-1, 3), axis=1).max() <= 1e-10)

    sub = max(50, args.n // 10)
    base_cold = timed("baseline: scipy least_squares, cold (from home)", lambda r: lsq(r, m.home_q), rho[:sub])
    base_warm = timed("baseline: scipy least_squares, warm (10 mm away)", lambda rq: lsq(rq[0], rq[1]), pairs[:sub])
    print()
    print(f"ratio baseline / verne_mb, cold: {base_cold / cold:5.1f}x")
    print(f"ratio baseline / verne_mb, warm: {base_warm / warm:5.1f}x")
    print(f"ratio baseline (warm) / grid-line continuation (10 mm): {base_warm / line_us[10.0]:5.1f}x")
    print("target: 40 us or less per warm solve")


if __name__ == "__main__":
    main()

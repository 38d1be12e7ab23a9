"""Benchmark of the calibration (issue 22): every figure printed, none asserted.

Prints, beside the CPU unit (the seconds of ``python -c "sum(range(10**8))"``
on this machine, measured here):

* the fit time of 50 random poses x 1 target (at P), the fit alone and with the
  predicted accuracy over the workspace as ``calibrate fit`` computes it;
* the plan time of 30 poses x 3 targets from 5000 candidates;
* the accuracy at 10 um noise over N machines drawn at 10x models/tolerances.toml
  (held-out RMS and p95 of the targets at held-out feasible poses, against the
  truth; ``verne_mb.calibration.study.score``) for 30 planned poses x 3 targets
  and 50 random poses x 1 target, and the model file's error for comparison;
* the fewest planned poses (x 3 targets) whose median held-out RMS reaches that
  of 50 random poses x 3 targets.

Usage: ``python scripts/bench_calibration.py [--machines 20] [--held-out 1000]``
(``--machines 200`` for the issue's full figure: hours on two cores).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import numpy as np

from verne_mb.calibration import data, fit, measurement, plan, simulate, study
from verne_mb.calibration.measurement import Frame
from verne_mb.kinematics import closure
from verne_mb.model import params
from verne_mb.model import tolerances as tl

TARGETS3 = np.array([[0.0, 0.0, 150.0], [120.0, 0.0, 160.0], [-100.0, 90.0, 160.0]])
AT_P = np.zeros((1, 3))
FEWEST = (15, 18, 20, 25, 30, 35, 40, 50)


def cpu_unit() -> float:
    """Seconds of ``python -c "sum(range(10**8))"`` (best of two)."""
    best = float("inf")
    for _ in range(2):
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", "sum(range(10**8))"], check=True)
        best = min(best, time.perf_counter() - t)
    return best


def rows_of(rho, targets):
    """Plan rows: every target at every stroke triple."""
    return data.Rows(np.repeat(rho, len(targets), axis=0), np.tile(targets, (len(rho), 1)))


def fitted_score(base, truth, truth_machine, rho, targets, held, seed):
    """Simulate at ``rho`` x ``targets`` (10 um, far tracker), fit, score at ``held``; the score or None."""
    frame = Frame.from_pose(*study.TRACKER)
    meas = simulate.simulate(
        truth, rows_of(rho, targets), noise_mm=0.010, frame=frame, seed=seed, machine=truth_machine
    )
    cal = fit.fit(base, meas, sigma_mm=0.010, workspace_draws=0)
    if not cal.converged:
        return None
    return study.score(cal, truth_machine, frame, held, targets)


def main() -> None:
    """Run the benchmark and print its figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--machines", type=int, default=20)
    ap.add_argument("--held-out", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    unit = cpu_unit()
    print(f"cpu unit                 {unit:.2f} s  (python -c 'sum(range(10**8))')")
    base = params.load()
    nominal = closure.build(base)
    tol = tl.load()
    deltas = tol.draw(np.random.default_rng(args.seed), args.machines) * 10.0

    # fit time: 50 random feasible poses x 1 target, on the first drawn machine
    feasible, _ = measurement.feasible_strokes(nominal, 20000, collisions="coal", seed=args.seed + 7)
    order = np.random.default_rng(args.seed + 2).permutation(len(feasible))
    random50 = feasible[order[:50]]
    held = feasible[order[50 : 50 + args.held_out]]
    truth0 = params.from_dict(tl.with_deviations(base.raw, deltas[0]))
    frame = Frame.from_pose(*study.TRACKER)
    meas = simulate.simulate(truth0, rows_of(random50, AT_P), noise_mm=0.010, frame=frame, seed=1)
    t = time.perf_counter()
    cal = fit.fit(base, meas, sigma_mm=0.010, workspace_draws=0)
    t_fit = time.perf_counter() - t
    t = time.perf_counter()
    fit.fit(base, meas, sigma_mm=0.010)
    t_fit_full = time.perf_counter() - t
    print(
        f"fit 50 x 1                {t_fit:.2f} s = {t_fit / unit:.2f} units ({cal.report['iterations']} iterations, "
        f"rank {cal.report['rank']}); with the predicted accuracy (calibrate fit) {t_fit_full:.2f} s = "
        f"{t_fit_full / unit:.2f} units"
    )

    # plan time: 30 poses x 3 targets from 5000 candidates
    t = time.perf_counter()
    _, summary = plan.make_plan(nominal, poses=30, targets=TARGETS3, candidates=5000, seed=args.seed)
    t_plan = time.perf_counter() - t
    print(
        f"plan 30 x 3 of 5000       {t_plan:.2f} s = {t_plan / unit:.2f} units "
        f"({summary['candidates_feasible']} feasible candidates)"
    )

    # the planned poses for every count, from one candidate set
    cand, _ = measurement.feasible_strokes(nominal, 5000, collisions="coal", seed=args.seed)
    blocks, ok = plan.candidate_blocks(nominal, cand, TARGETS3)
    cand, blocks = cand[ok], blocks[ok]
    planned = {n: cand[plan.d_optimal(blocks, n, args.seed)[0]] for n in sorted(set(FEWEST) | {30})}

    results = {"planned 30 x 3": [], "random 50 x 1": [], "random 50 x 3": [], "nominal": []}
    fewest = {n: [] for n in FEWEST}
    t0 = time.perf_counter()
    for k, delta in enumerate(deltas):
        truth = params.from_dict(tl.with_deviations(base.raw, delta))
        try:
            tm = closure.build(truth)
        except Exception as exc:  # noqa: BLE001 - a drawn machine that does not assemble is counted, not fatal
            print(f"machine {k + 1}: does not assemble ({exc})", file=sys.stderr)
            continue
        seed = args.seed + 100 + k
        results["planned 30 x 3"].append(fitted_score(base, truth, tm, planned[30], TARGETS3, held, seed))
        results["random 50 x 1"].append(fitted_score(base, truth, tm, random50, AT_P, held, seed))
        results["random 50 x 3"].append(fitted_score(base, truth, tm, random50, TARGETS3, held, seed))
        results["nominal"].append(study.nominal_score(nominal, tm, held, TARGETS3))
        for n in FEWEST:
            fewest[n].append(fitted_score(base, truth, tm, planned[n], TARGETS3, held, seed))
        print(f"machine {k + 1}/{len(deltas)} done ({time.perf_counter() - t0:.0f} s)", file=sys.stderr)

    n_m = len(results["nominal"])
    print(f"accuracy at 10 um noise, {n_m} machines at 10x tolerances, {len(held)} held-out poses (targets' error):")
    for key, scores in results.items():
        good = [s for s in scores if s is not None]
        rms = np.array([s["rms_mm"] for s in good]) * 1e3
        p95 = np.array([s["p95_mm"] for s in good]) * 1e3
        within = sum(s["rms_mm"] <= 0.015 and s["p95_mm"] <= 0.030 for s in good)
        print(
            f"  {key:<15} rms median {np.median(rms):8.2f} um  max {rms.max():8.2f} um   p95 median "
            f"{np.median(p95):8.2f} um  max {p95.max():8.2f} um   within 15/30 um: {within}/{len(scores)} "
            f"({len(scores) - len(good)} not converged)"
        )
    ref = np.median([s["rms_mm"] for s in results["random 50 x 3"] if s is not None])
    reach = None
    for n in FEWEST:
        med = np.median([s["rms_mm"] for s in fewest[n] if s is not None])
        print(f"  planned {n:>2} x 3     rms median {med * 1e3:8.2f} um")
        if reach is None and med <= ref:
            reach = n
    print(
        f"fewest planned poses reaching 50 random poses' median rms ({ref * 1e3:.2f} um), 3 targets each: "
        + (f"{reach} ({100 * (1 - reach / 50):.0f}% fewer)" if reach else f"none of {FEWEST}")
    )
    print(f"total {time.perf_counter() - t0:.0f} s for the machines")


if __name__ == "__main__":
    main()

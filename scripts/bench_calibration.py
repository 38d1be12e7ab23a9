"""Benchmark of the calibration (issue 22): every figure printed, none asserted.

Prints, beside the CPU unit (the seconds of ``python -c "sum(range(10**8))"``
on this machine, measured at the start and at the end) and the load:

* the fit time of 50 random poses x 1 target (at P), the fit alone and with the
  predicted accuracy over the workspace as ``calibrate fit`` computes it;
* the plan time of 30 poses x 3 targets from 5000 candidates;
* the accuracy at 10 um noise over N machines drawn at 10x models/tolerances.toml
  (held-out RMS and p95 of the targets at held-out feasible poses, against the
  truth; ``verne_mb.calibration.study.score``) for 30 planned poses x 3 targets,
  50 random poses x 1 target (at P) and x 3 targets, and the model file's error;
  the fraction of machines within 15 um RMS and 30 um p95;
* the planned poses (x 3 targets) for each count of :data:`FEWEST` against 50
  random poses x 3 targets (and x 1): the fewest whose median held-out RMS
  reaches that of the random ones, and how many fewer poses that is;
* compensation: tool tips (tool ``--tool`` mm) asked for in the tracker frame at
  ``--points`` feasible poses, the strokes from the machine identified from 30
  planned poses x 3 targets, solved forward on the truth: the RMS distance
  between where the tips land and where they were asked for.

Each machine's figures are written to ``--out``/mNNNN.json with a digest of the
settings; a rerun with the same settings reuses them (resumable: run
``--machines 20``, then ``--machines 200`` later adds the other 180).

Usage: ``python scripts/bench_calibration.py [--machines 20] [--held-out 1000] [--out DIR]``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from verne_mb import files
from verne_mb.calibration import data, fit, measurement, plan, simulate, study
from verne_mb.calibration.measurement import Frame
from verne_mb.kinematics import closure, strokes
from verne_mb.model import params
from verne_mb.model import tolerances as tl

TARGETS3 = np.array([[0.0, 0.0, 150.0], [120.0, 0.0, 160.0], [-100.0, 90.0, 160.0]])
AT_P = np.zeros((1, 3))
#: Planned pose counts compared with 50 random poses (14 x 3 rows is the least the fit takes: 42 identifiable).
FEWEST = (14, 20, 30)
RANDOM_POSES = 50
NOISE_MM = 0.010
SCALE = 10.0


def cpu_unit() -> float:
    """Seconds of ``python -c "sum(range(10**8))"`` (best of two)."""
    best = float("inf")
    for _ in range(2):
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", "sum(range(10**8))"], check=True)
        best = min(best, time.perf_counter() - t)
    return best


def load() -> str:
    """The 1, 5 and 15 minute load averages."""
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def rows_of(rho, targets):
    """Plan rows: every target at every stroke triple."""
    return data.Rows(np.repeat(rho, len(targets), axis=0), np.tile(targets, (len(rho), 1)))


def identify(base, truth, truth_machine, rho, targets, seed):
    """Simulate at ``rho`` x ``targets`` (10 um, the study's far tracker) and fit: the calibration or None."""
    frame = Frame.from_pose(*study.TRACKER)
    meas = simulate.simulate(
        truth, rows_of(rho, targets), noise_mm=NOISE_MM, frame=frame, seed=seed, machine=truth_machine
    )
    cal = fit.fit(base, meas, sigma_mm=NOISE_MM, workspace_draws=0)
    return cal if cal.converged else None


def compensation(cal, truth_machine, rho, tool_mm: float) -> dict:
    """Tool tips asked for in the tracker frame where the truth puts them at ``rho``; strokes from ``cal``.

    Returns:
        ``rms_mm`` and ``max_mm`` of the distance between where the tips land on the
        truth and where they were asked for, ``points`` compensated (reachable on both).
    """
    frame = Frame.from_pose(*study.TRACKER)
    d_pu = truth_machine.params.l_p1 + tool_mm
    errors = []
    for r in rho:
        true_fk = closure.solve(truth_machine, r)
        if not true_fk.ok:
            continue
        P, R = truth_machine.platform_placement(true_fk.q)
        asked = frame.apply((P * 1e3 + R @ [0.0, 0.0, d_pu])[None])[0]  # tracker frame, mm
        answer = strokes.of_tool_tip(cal.machine, cal.frame.inverse_apply(asked[None])[0], d_pu)
        if answer.rho_mm is None:
            continue
        fk = closure.solve(truth_machine, answer.rho_mm)
        if not fk.ok:
            continue
        P, R = truth_machine.platform_placement(fk.q)
        landed = frame.apply((P * 1e3 + R @ [0.0, 0.0, d_pu])[None])[0]
        errors.append(float(np.linalg.norm(landed - asked)))
    e = np.array(errors)
    if not len(e):
        return {"rms_mm": None, "max_mm": None, "points": 0}
    return {"rms_mm": float(np.sqrt((e**2).mean())), "max_mm": float(e.max()), "points": int(len(e))}


def machine_figures(base, nominal, delta, k, poses: dict, held, args) -> dict:
    """One drawn machine: every scheme fitted and scored at the held-out poses, the nominal error, compensation."""
    truth = params.from_dict(tl.with_deviations(base.raw, delta))
    try:
        tm = closure.build(truth)
    except Exception as exc:  # noqa: BLE001 - a drawn machine that does not assemble is counted, not fatal
        return {"error": str(exc)}
    seed = args.seed + 100 + k
    frame = Frame.from_pose(*study.TRACKER)
    out = {"fits": {}}
    p, ok, Q = study.truth_at(tm, held, np.vstack([AT_P, TARGETS3]))  # one solve for both target sets
    truth1, truth3 = (p[:, :1], ok, Q), (p[:, 1:], ok, Q)
    for name, (rho, targets) in poses.items():
        t = time.perf_counter()
        try:
            cal = identify(base, truth, tm, rho, targets, seed)
        except Exception as exc:  # noqa: BLE001 - the truth fails to assemble at a pose: counted, not fatal
            cal, why = None, str(exc)
        else:
            why = None if cal is not None else "not converged"
        entry = {"fit_s": time.perf_counter() - t}
        if cal is not None:
            at = truth3 if len(targets) == 3 else truth1
            entry |= study.score(cal, tm, frame, held, targets, at) | {
                "rank": cal.report["rank"],
                "iterations": cal.iterations,
            }
            if name == "planned 30 x 3":
                out["compensation"] = compensation(cal, tm, held[: args.points], args.tool)
        else:
            entry["why"] = why
        out["fits"][name] = entry
    out["nominal"] = study.nominal_score(nominal, tm, held, TARGETS3, truth3)
    return out


def within(s) -> bool:
    """Held-out RMS <= 15 um and p95 <= 30 um."""
    return "rms_mm" in s and s["rms_mm"] <= study.TARGET_RMS_MM and s["p95_mm"] <= study.TARGET_P95_MM


def summarise(results: list[dict], names: list[str]) -> None:
    """Print the accuracy figures over the machines."""
    ok = [r for r in results if "error" not in r]
    print(f"  machines: {len(results)} drawn, {len(results) - len(ok)} not assembling")
    for name in names + ["nominal"]:
        scored = [r["nominal"] if name == "nominal" else r["fits"][name] for r in ok]
        good = [s for s in scored if "rms_mm" in s]
        if not good:
            continue
        rms = np.array([s["rms_mm"] for s in good]) * 1e3
        p95 = np.array([s["p95_mm"] for s in good]) * 1e3
        n_in = sum(within(s) for s in scored)
        its = [s["iterations"] for s in good if "iterations" in s]
        its_text = f", iterations max {max(its)}" if its else ""
        print(
            f"  {name:<16} rms median {np.median(rms):8.2f} um  max {rms.max():8.2f}   p95 median "
            f"{np.median(p95):8.2f} um  max {p95.max():8.2f}   within 15/30 um: {n_in}/{len(scored)} "
            f"= {100 * n_in / len(scored):.1f}%  ({len(scored) - len(good)} not fitted{its_text})"
        )
    for ref in (f"random {RANDOM_POSES} x 3", f"random {RANDOM_POSES} x 1"):
        ref_med = np.median([r["fits"][ref]["rms_mm"] for r in ok if "rms_mm" in r["fits"][ref]])
        reach = None
        for n in FEWEST:
            med = np.median([r["fits"][f"planned {n} x 3"].get("rms_mm", np.inf) for r in ok])
            if reach is None and med <= ref_med:
                reach = n
        print(
            f"  fewest planned poses x 3 whose median rms reaches {ref} ({ref_med * 1e3:.2f} um): "
            + (f"{reach} ({100 * (1 - reach / RANDOM_POSES):.0f}% fewer poses)" if reach else f"none of {FEWEST}")
        )
    comp = [r["compensation"] for r in ok if r.get("compensation", {}).get("rms_mm") is not None]
    if comp:
        rms = np.array([c["rms_mm"] for c in comp]) * 1e3
        print(
            f"  compensation (planned 30 x 3, tool tips at {comp[0]['points']} poses): rms median {np.median(rms):.2f} "
            f"um, max {rms.max():.2f} um; within 15 um rms: {int((rms <= 15).sum())}/{len(comp)}"
        )


def timings(base, nominal, args, unit: float) -> None:
    """The fit and plan times."""
    tol = tl.load()
    delta = tol.draw(np.random.default_rng(args.seed), 1)[0] * SCALE
    feasible, _ = measurement.feasible_strokes(nominal, 2000, collisions="coal", seed=args.seed + 7)
    truth0 = params.from_dict(tl.with_deviations(base.raw, delta))
    frame = Frame.from_pose(*study.TRACKER)
    meas = simulate.simulate(truth0, rows_of(feasible[:RANDOM_POSES], AT_P), noise_mm=NOISE_MM, frame=frame, seed=1)
    t = time.perf_counter()
    cal = fit.fit(base, meas, sigma_mm=NOISE_MM, workspace_draws=0)
    t_fit = time.perf_counter() - t
    t = time.perf_counter()
    fit.fit(base, meas, sigma_mm=NOISE_MM)
    t_full = time.perf_counter() - t
    print(
        f"fit 50 x 1                {t_fit:.2f} s = {t_fit / unit:.2f} units ({cal.report['iterations']} iterations, "
        f"rank {cal.report['rank']}); with the predicted accuracy (calibrate fit) {t_full:.2f} s = "
        f"{t_full / unit:.2f} units   [load {load()}]"
    )
    t = time.perf_counter()
    _, summary = plan.make_plan(nominal, poses=30, targets=TARGETS3, candidates=5000, seed=args.seed)
    t_plan = time.perf_counter() - t
    print(
        f"plan 30 x 3 of 5000       {t_plan:.2f} s = {t_plan / unit:.2f} units "
        f"({summary['candidates_feasible']} feasible candidates)   [load {load()}]"
    )


def scheme_poses(nominal, args) -> tuple[dict, np.ndarray]:
    """The fitted schemes' (strokes, targets) by name, and the held-out strokes."""
    with threadpool_limits(limits=1, user_api="blas"):
        cand, _ = measurement.feasible_strokes(nominal, 5000, collisions="coal", seed=args.seed)
        blocks, ok = plan.candidate_blocks(nominal, cand, TARGETS3)
        cand, blocks = cand[ok], blocks[ok]
        planned = {n: cand[plan.d_optimal(blocks, n, args.seed)[0]] for n in FEWEST}
    feasible, _ = measurement.feasible_strokes(
        nominal, 8 * (args.held_out + RANDOM_POSES), collisions="coal", seed=args.seed + 7
    )
    order = np.random.default_rng(args.seed + 2).permutation(len(feasible))
    random50 = feasible[order[:RANDOM_POSES]]
    held = feasible[order[RANDOM_POSES : RANDOM_POSES + args.held_out]]
    poses = {f"planned {n} x 3": (planned[n], TARGETS3) for n in FEWEST}
    poses |= {f"random {RANDOM_POSES} x 1": (random50, AT_P), f"random {RANDOM_POSES} x 3": (random50, TARGETS3)}
    return poses, held


def main() -> None:
    """Run the benchmark and print its figures."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--machines", type=int, default=20)
    ap.add_argument("--held-out", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tool", type=float, default=50.0, help="tool length of the compensation check, mm")
    ap.add_argument("--points", type=int, default=50, help="tool tips of the compensation check")
    ap.add_argument(
        "--out",
        default=str(Path(tempfile.gettempdir()) / "verne_mb_bench_calibration"),
        help="per-machine results (resumable; default in the temporary directory)",
    )
    ap.add_argument("--no-timings", action="store_true", help="skip the fit and plan times")
    args = ap.parse_args()
    unit = cpu_unit()
    print(f"cpu unit                 {unit:.2f} s  (python -c 'sum(range(10**8))')   [load {load()}]")
    base = params.load()
    nominal = closure.build(base)
    if not args.no_timings:
        timings(base, nominal, args, unit)

    poses, held = scheme_poses(nominal, args)
    settings = {k: [v[0].tolist(), v[1].tolist()] for k, v in poses.items()}
    settings |= {"held": held.tolist(), "seed": args.seed, "tool": args.tool, "points": args.points}
    digest = hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:12]

    deltas = tl.load().draw(np.random.default_rng(args.seed), args.machines) * SCALE
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results, t0, computed = [], time.perf_counter(), 0
    for k, delta in enumerate(deltas):
        path = out / f"m{k + 1:04d}.json"
        old = json.loads(path.read_text()) if path.exists() else {}
        if old.get("digest") == digest:
            results.append(old)
            continue
        t = time.perf_counter()
        with threadpool_limits(limits=1, user_api="blas"):
            r = machine_figures(base, nominal, delta, k, poses, held, args)
        r |= {"digest": digest, "seconds": time.perf_counter() - t}
        files.write_json(path, r)
        results.append(r)
        computed += 1
        print(f"machine {k + 1}/{len(deltas)}: {r['seconds']:.0f} s   [load {load()}]", file=sys.stderr)
    spent = time.perf_counter() - t0
    per = [r["seconds"] for r in results if "seconds" in r]
    print(
        f"accuracy at {NOISE_MM * 1e3:g} um noise, {len(results)} machines at {SCALE:g}x tolerances, {len(held)} "
        f"held-out poses ({computed} computed now in {spent:.0f} s; {np.mean(per):.1f} s per machine on average)"
    )
    summarise(results, list(poses))
    unit_after = cpu_unit()
    print(f"cpu unit after           {unit_after:.2f} s   [load {load()}]")


if __name__ == "__main__":
    main()

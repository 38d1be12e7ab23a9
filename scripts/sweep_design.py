"""A worked design study: workspace volumes against the leg-I rod length L1 and half spacing r1.

Volumes of P and of the tool tip for tools of 0 and 200 mm, on a dask
cluster (a LocalCluster unless --scheduler is given).

    python scripts/sweep_design.py [--samples 60000] [--out out/sweep_design] [--scheduler ADDR]

Copy and edit: the keys are those of models/verne.toml (mm, degrees).
"""

from __future__ import annotations

import argparse
import sys

from verne_mb.model import params
from verne_mb.workspace import sampling, sweep


def main():
    """Run the sweep and print the volumes and sensitivities."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=60000)
    ap.add_argument("--collisions", default="coal", choices=("coal", "paper"))
    ap.add_argument("--out", default="out/sweep_design")
    ap.add_argument("--scheduler", default=None)
    args = ap.parse_args()
    p = params.load()
    swept = [("L1", [680.0, 690.0, 700.0, 710.0, 720.0]), ("r1", [130.0, 150.0, 170.0])]
    plan = sampling.Plan.make(p, samples=args.samples, seed=11)

    def progress(done, total):
        sys.stderr.write(f"\r{done}/{total} chunks")

    result = sweep.run(
        p, swept, plan, (0.0, 200.0), args.collisions, args.out, scheduler=args.scheduler, progress=progress
    )
    sys.stderr.write("\n")
    print(f"{'L1':>6} {'r1':>6}  " + "  ".join(f"{pt}@{t:g}mm m3" for t in (0, 200) for pt in ("P", "U")))
    for v in result["variants"]:
        if not v["valid"]:
            print(f"{v['params']['L1']:6g} {v['params']['r1']:6g}  invalid: {v['error']}")
            continue
        vols = {(r["tool_mm"], r["point"]): r["volume_m3"] for r in v["results"]}
        print(
            f"{v['params']['L1']:6g} {v['params']['r1']:6g}  "
            + "  ".join(f"{vols[(t, pt)]:10.5f}" for t in (0.0, 200.0) for pt in ("P", "U"))
        )
    for key, s in result["sensitivity"].items():
        print(
            f"dV/d{key} at {s['at']}: "
            + ", ".join(f"{x['point']}@{x['tool_mm']:g} {x['dV_dkey_m3_per_unit']:+.3e} m3/mm" for x in s["slopes"])
        )
    print(f"plot: {sweep.plot_sensitivity(result, f'{args.out}/sensitivity.png')}")


if __name__ == "__main__":
    main()

"""The paper's study (Figs. 16 and 17): workspaces of P and the tool tip by forward sampling.

Tool lengths 0, 50, 100, 150, 200 mm, on the multibody model, in both
interference models. Prints a table and saves it (``workspace_table.csv``
and ``workspace_table.json``) with the runs.

    python scripts/sample_workspace.py [--step 10] [--out out/workspace] [--workers N]

Copy and edit: change the tools, the resolution or the model (--model).
"""

from __future__ import annotations

import argparse
import csv
import io
import sys
from pathlib import Path

from verne_mb import files
from verne_mb.model import params
from verne_mb.workspace import sampling


def main():
    """Run the study and write the table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None)
    ap.add_argument("--step", type=float, default=10.0, help="grid step of the strokes, mm")
    ap.add_argument("--out", default="out/workspace")
    ap.add_argument("--workers", type=int, default=None)
    args = ap.parse_args()
    p = params.load(args.model)
    plan = sampling.Plan.make(p, step_mm=args.step)
    tools = (0.0, 50.0, 100.0, 150.0, 200.0)
    out = Path(args.out)
    rows = []
    models = ("paper", "coal")

    def progress(done, total):
        sys.stderr.write(f"\r{' and '.join(models)}: {done}/{total} chunks")
        sys.stderr.flush()

    # one pass over the chunks: each solved once, judged in both interference models
    summaries = sampling.run_models(
        p, plan, tools, {m: out / m for m in models}, workers=args.workers, progress=progress
    )
    sys.stderr.write("\n")
    for model, s in summaries.items():
        for r in s["results"]:
            rows.append(
                {
                    "collisions": model,
                    "tool_mm": r["tool_mm"],
                    "point": r["point"],
                    "volume_m3": r["volume_m3"],
                    "volume_stderr_m3": r["volume_stderr_m3"],
                    "volume_voxel_m3": r["volume_voxel_m3"],
                    "feasible_samples": r["feasible_samples"],
                    **{f"{a}_range_mm": r.get("bounds_mm", {}).get(a) for a in "xyz"},
                    "alpha_range_deg": r.get("alpha_deg"),
                }
            )
    print(f"{plan.samples} samples per model (grid step {plan.step_mm:.3f} mm)\n")
    print(
        f"{'model':<6} {'tool':>5} {'pt':>3} {'volume m3':>10} {'stderr':>8} {'voxels':>8}  "
        f"{'x range mm':>18} {'y range mm':>18} {'z range mm':>18}"
    )
    for r in rows:
        rng = "  ".join(
            f"[{v[0]:7.1f},{v[1]:7.1f}]" if v else " " * 17 for v in (r["x_range_mm"], r["y_range_mm"], r["z_range_mm"])
        )
        print(
            f"{r['collisions']:<6} {r['tool_mm']:5g} {r['point']:>3} {r['volume_m3']:10.5f} "
            f"{r['volume_stderr_m3']:8.5f} {r['volume_voxel_m3']:8.5f}  {rng}"
        )
    out = files.prepare_directory(out, "--out")
    files.write_json(out / "workspace_table.json", rows)
    table = io.StringIO(newline="")
    w = csv.writer(table)
    w.writerow(
        [
            "collisions",
            "tool_mm",
            "point",
            "volume_m3",
            "volume_stderr_m3",
            "volume_voxel_m3",
            "feasible_samples",
            "x_min_mm",
            "x_max_mm",
            "y_min_mm",
            "y_max_mm",
            "z_min_mm",
            "z_max_mm",
        ]
    )
    for r in rows:
        ranges = [v for a in "xyz" for v in (r[f"{a}_range_mm"] or [None, None])]
        w.writerow(
            [
                r["collisions"],
                r["tool_mm"],
                r["point"],
                r["volume_m3"],
                r["volume_stderr_m3"],
                r["volume_voxel_m3"],
                r["feasible_samples"],
                *ranges,
            ]
        )
    files.write_text(out / "workspace_table.csv", table.getvalue())
    print(f"\nsaved {out / 'workspace_table.csv'} and .json")


if __name__ == "__main__":
    main()

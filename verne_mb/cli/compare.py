"""``verne-mb compare``: forward sampling against the geometric method: IoU, Hausdorff distance, causes."""

from __future__ import annotations

from pathlib import Path

from verne_mb.cli.options import add_collisions, add_number, add_tools, step_and_tools
from verne_mb.cli.output import EXIT_OK, emit, load_params, progress_bar


def add_arguments(parser) -> None:
    """The tools, the interference model, the sampling step, workers and output."""
    add_tools(parser)
    add_collisions(parser, help="interference model of the forward sampling (default coal)")
    add_number(parser, "--step", 20.0, "grid step of the forward sampling, mm (default 20)")
    parser.add_argument(
        "--workers", metavar="N", type=int, default=None, help="worker processes of the sampling and the comparison"
    )
    parser.add_argument("--out", metavar="DIR", default="out/compare", help="output directory")


def run(args) -> int:
    """Run ``verne-mb compare``; returns the exit status."""
    from verne_mb import files
    from verne_mb.geometric import method as geometric
    from verne_mb.report import compare
    from verne_mb.workspace import sampling

    p = load_params(args)
    tools = step_and_tools(args, p)
    out = Path(args.out)
    plan = sampling.Plan.make(p, step_mm=args.step)
    sampled = sampling.run(
        p, plan, tools, args.collisions, out / "sample", workers=args.workers, progress=progress_bar("sampling")
    )
    compare.require_feasible(sampled, args.collisions, args.step)
    geo = geometric.run(p, tools, out / "geometric")
    result, _ = compare.compare_run(
        p,
        out / "sample",
        geo,
        args.collisions,
        workers=sampling.check_workers(args.workers),
        progress=progress_bar("comparing"),
    )
    files.write_json(out / "compare.json", result)
    lines = ["tool mm  point  sampled m3  geometric m3   IoU     Hausdorff mm  only sampled  only geometric"]
    for r in result["results"]:
        lines.append(
            f"{r['tool_mm']:7g}  {r['point']:>5}  {r['volume_sampled_m3']:.5f}     "
            f"{r['volume_geometric_m3']:.5f}      {r['iou']:.4f}  {r['hausdorff_mm']:8.1f}      "
            f"{r['only_sampled']:8d}      "
            f"{r['only_geometric']:8d}   {r['causes']}"
        )
    if result.get("machine") == "as built":
        lines.append(f"note: {result['note']}")
    lines.append(f"written to {out / 'compare.json'}")
    emit(args, result, "\n".join(lines))
    return EXIT_OK

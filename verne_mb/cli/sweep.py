"""``verne-mb sweep``: design and tool-length sweeps over model-file keys on dask.distributed."""

from __future__ import annotations

from pathlib import Path

from verne_mb.cli.options import add_cluster, add_collisions, add_tools, finite, tools_of
from verne_mb.cli.output import EXIT_OK, emit, load_params, progress_bar


def add_arguments(parser) -> None:
    """The swept keys and values, the tools, the plan, the dask cluster and the output."""
    parser.add_argument(
        "--param",
        metavar="KEY=V1,V2,...",
        action="append",
        required=True,
        help="a model-file key and its values (mm, deg); repeat for a cartesian product",
    )
    add_tools(parser)
    sw_grid = parser.add_mutually_exclusive_group()
    sw_grid.add_argument("--step", metavar="MM", type=finite("--step"), help="grid of cell centres, mm")
    sw_grid.add_argument("--samples", metavar="N", type=int, help="seeded random samples (default 100000)")
    parser.add_argument("--seed", metavar="S", type=int, default=0)
    add_collisions(parser)
    add_cluster(parser)
    parser.add_argument("--chunk-size", metavar="N", type=int, default=4096)
    parser.add_argument("--out", metavar="DIR", required=True, help="output directory (resumable)")


def run(args) -> int:
    """Run ``verne-mb sweep``; returns the exit status."""
    from verne_mb.workspace import sampling, sweep

    p = load_params(args)
    swept = [sweep.parse_param(t) for t in args.param]
    tools = tools_of(args, p)
    samples = args.samples if args.samples is not None or args.step is not None else 100_000
    plan = sampling.Plan.make(p, step_mm=args.step, samples=samples, seed=args.seed, chunk_size=args.chunk_size)
    result = sweep.run(
        p,
        swept,
        plan,
        tools,
        args.collisions,
        args.out,
        scheduler=args.scheduler,
        n_workers=args.workers,
        progress=progress_bar("sweep"),
    )
    plot = sweep.plot_sensitivity(result, Path(args.out) / "sensitivity.png") if result["sensitivity"] else None
    lines = []
    for v in result["variants"]:
        tag = ", ".join(f"{k} = {x:g}" for k, x in v["params"].items())
        if not v["valid"]:
            lines.append(f"{tag}: invalid ({v['error']})")
            continue
        vols = "  ".join(f"{r['point']}@{r['tool_mm']:g}: {r['volume_m3']:.5f}" for r in v["results"])
        lines.append(f"{tag}: {vols}")
    for k, s in result["sensitivity"].items():
        lines.append(
            f"d V / d {k}: "
            + "  ".join(f"{x['point']}@{x['tool_mm']:g}: {x['dV_dkey_m3_per_unit']:.3e}" for x in s["slopes"])
        )
    lines.append(f"written to {Path(args.out) / 'sweep.json'}" + (f" and {plot}" if plot else ""))
    emit(args, result, "\n".join(lines))
    return EXIT_OK

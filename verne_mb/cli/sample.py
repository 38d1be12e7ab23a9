"""``verne-mb sample``: forward sampling of the stroke box: volumes, meshes, resumable runs."""

from __future__ import annotations

import sys
from pathlib import Path

from verne_mb.cli.options import add_collisions, add_number, add_tools, finite, tools_of
from verne_mb.cli.output import EXIT_OK, emit, load_params, num, progress_bar, stage_notice


def add_arguments(parser) -> None:
    """The tools, the plan (grid or random), the interference model, workers, output and voxel size."""
    add_tools(parser)
    grid = parser.add_mutually_exclusive_group()
    grid.add_argument(
        "--step",
        metavar="MM",
        type=finite("--step"),
        help="regular grid of cell centres, cell size in mm (default 10)",
    )
    grid.add_argument("--samples", metavar="N", type=int, help="seeded uniform random samples")
    parser.add_argument("--seed", metavar="S", type=int, default=0, help="random seed (default 0)")
    add_collisions(parser)
    parser.add_argument(
        "--workers", metavar="N", type=int, default=None, help="worker processes (default: the number of cores)"
    )
    parser.add_argument(
        "--out",
        metavar="DIR",
        default="out/sample",
        help="output directory; rerunning on it resumes (default out/sample)",
    )
    parser.add_argument(
        "--ignore",
        metavar="NAME",
        action="append",
        default=[],
        help="leave a constraint out of feasibility (still counted); repeatable",
    )
    parser.add_argument("--chunk-size", metavar="N", type=int, default=4096, help="samples per chunk")
    add_number(parser, "--voxel", 8.0, "voxel size of the check volume estimate (default 8)")


def run(args) -> int:
    """Run ``verne-mb sample``; returns the exit status."""
    from verne_mb.workspace import sampling

    p = load_params(args)
    tools = tools_of(args, p)
    step = args.step if args.step is not None or args.samples is not None else 10.0
    plan = sampling.Plan.make(p, step_mm=step, samples=args.samples, seed=args.seed, chunk_size=args.chunk_size)
    progress = progress_bar("sampling")
    try:
        summary = sampling.run(
            p,
            plan,
            tools,
            args.collisions,
            args.out,
            workers=args.workers,
            ignore=tuple(args.ignore),
            voxel_mm=args.voxel,
            progress=progress,
            stage=stage_notice("sample"),
        )
    except KeyboardInterrupt:
        progress.close()
        sys.stderr.write(
            f"verne-mb: interrupted; the finished chunks are kept in {args.out}: rerun the same command to resume\n"
        )
        return 130
    lines = [
        f"{summary['samples']} samples ({plan.mode}), {args.collisions} interference model, "
        f"{summary['elapsed_s']:.1f} s in all (sampling {summary['sampling_s']:.1f} s"
        + (f", {summary['samples_per_s']:.0f} samples/s" if summary["samples_per_s"] else "")
        + "; the rest: volumes, boundary correction, files)",
        "tool mm  point  volume m3   stderr m3   voxel m3   feasible",
    ]
    for r in summary["results"]:
        lines.append(
            f"{num(r['tool_mm'], '7g')}  {r['point']:>5}  {num(r['volume_m3'], '.5f')}   "
            f"{num(r['volume_stderr_m3'], '.5f')}     {num(r['volume_voxel_m3'], '.5f')}    {r['feasible_samples']}"
        )
    st = summary["statuses"]
    why = ", ".join(f"{k} {v}" for k, v in st["unassemblable_by_reason"].items() if v)
    lines.append(
        "statuses: " + ", ".join(f"{k} {v}" for k, v in st.items() if isinstance(v, int)) + (f" ({why})" if why else "")
    )
    if "pose_error" in summary:
        lines += _pose_error_summary(summary, args.out)
    lines.append(f"written to {args.out}/summary.json")
    emit(args, summary, "\n".join(lines))
    return EXIT_OK


def _pose_error_summary(summary: dict, out: str) -> list[str]:
    """On a machine as built: the pose-error lines of ``sample`` and its map figure (``pose_error.png``)."""
    import numpy as np

    from verne_mb.report import figures
    from verne_mb.workspace import pose_error

    e = summary["pose_error"]
    t = f"{e['tool_mm']:g}"
    data = np.load(Path(out) / f"feasible_tool{t}mm.npz")
    figures.pose_error_figure(data["pose"], {k: data[k] for k in pose_error.COLUMNS}, Path(out) / "pose_error.png")

    def fmt(key: str, unit: str) -> str:
        return "-" if e[key] is None else f"{e[key]:.4g} {unit}"

    return [
        f"pose error (machine as built against the ideal machine, tool {t} mm, {e['samples']} samples): "
        f"max |dP| {fmt('max_position_error_mm', 'mm')} (p95 {fmt('p95_position_error_mm', 'mm')}, "
        f"after homing {fmt('max_position_error_homed_mm', 'mm')}), max |rot_y| {fmt('max_abs_rot_y_deg', 'deg')}, "
        f"max |rot_z| {fmt('max_abs_rot_z_deg', 'deg')}, max |d alpha| {fmt('max_abs_alpha_error_deg', 'deg')}; "
        f"{e['ideal_unassemblable']} feasible samples where the ideal machine does not assemble",
        f"map of the pose errors: {out}/pose_error.png",
    ]

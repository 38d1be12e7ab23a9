"""``verne-mb geometric``: the paper's geometric method: volumes, the f1/f2 files, Figs. 13-15."""

from __future__ import annotations

import math

from verne_mb.cli.options import add_number, add_tools, tools_of
from verne_mb.cli.output import EXIT_OK, emit, load_params, num


def add_arguments(parser) -> None:
    """The tools and the steps of the scan (z, alpha, along the ellipses, f2)."""
    add_tools(parser)
    add_number(parser, "--dz", 5.0, "z step, mm (default 5)")
    add_number(parser, "--dalpha", 0.1, "alpha step, degrees (default 0.1)", metavar="DEG", unit="deg")
    add_number(parser, "--dt", 0.5, "step along each half ellipse, mm (default 0.5)")
    add_number(parser, "--f2-step", 10.0, "x step of the f2 points, mm (default 10)")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    parser.add_argument("--out", metavar="DIR", default="out/geometric", help="output directory")


def run(args) -> int:
    """Run ``verne-mb geometric``; returns the exit status."""
    from verne_mb.geometric import method as geometric

    p = load_params(args)
    tools = tools_of(args, p)
    summary = geometric.run(
        p,
        tools,
        args.out,
        dz=args.dz,
        dalpha_deg=args.dalpha,
        dt_mm=args.dt,
        f2_dx_mm=args.f2_step,
        figures=not args.no_figures,
    )
    steps = summary["steps"]
    # the scan divides each range into equal cells (midpoint rule), so a step is rounded down to tile it
    dz_note = f" ({args.dz:g} mm asked, rounded down to tile the z range)"
    dz_note = "" if math.isclose(steps["dz_mm"], args.dz) else dz_note
    n_alpha = round(2 * summary["alpha1_deg"] / steps["dalpha_deg"])
    dalpha_note = (
        ""
        if math.isclose(steps["dalpha_deg"], args.dalpha)
        else f" ({args.dalpha:g} deg asked, rounded down so that {n_alpha} equal cells tile "
        f"(-alpha1, alpha1), alpha1 = {num(summary['alpha1_deg'], '.4f')} deg)"
    )
    lines = [
        f"geometric method: dz = {num(steps['dz_mm'], '.6g')} mm{dz_note}, "
        f"dalpha = {num(steps['dalpha_deg'], '.6g')} deg{dalpha_note}, {num(summary['elapsed_s'], '.1f')} s",
        "tool mm  point  volume m3",
    ]
    lines += [f"{num(r['tool_mm'], '7g')}  {r['point']:>5}  {num(r['volume_m3'], '.5f')}" for r in summary["results"]]
    beside = "f1, f2 files beside it" if args.no_figures else "f1, f2 files and figures beside it"
    lines.append(f"written to {args.out}/summary.json ({beside})")
    emit(args, summary, "\n".join(lines))
    return EXIT_OK

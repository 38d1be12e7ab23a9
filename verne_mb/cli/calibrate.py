"""``verne-mb calibrate plan|fit|simulate|study``: kinematic calibration from laser-tracker measurements."""

from __future__ import annotations

from verne_mb.cli.options import add_cluster, add_collisions, add_number, add_tool, common, finite
from verne_mb.cli.output import EXIT_NOT_COMPUTED, EXIT_OK, emit, load_params, progress_bar, read_file


def add_arguments(parser) -> None:
    """The sub-commands and their options (``docs/cli.md``)."""
    sub = parser.add_subparsers(dest="action", metavar="ACTION", parser_class=type(parser))
    sub.required = True
    parent = common()  # --model and --json after the action too
    plan = sub.add_parser("plan", parents=[parent], help="D-optimal measurement poses among feasible candidates")
    plan.add_argument("--poses", type=int, default=30, help="distinct stroke triples (default 30)")
    plan.add_argument("--targets", metavar="FILE", help="CSV target_x_mm,target_y_mm,target_z_mm (default one at P)")
    plan.add_argument("--candidates", type=int, default=5000, help="stroke triples drawn (default 5000)")
    add_tool(plan, "target holder length, judged as a tool, mm (default 0)")
    add_collisions(plan)
    plan.add_argument("--seed", type=int, default=0)
    plan.add_argument("--out", required=True, metavar="plan.csv")
    fit = sub.add_parser(
        "fit", parents=[parent], help="identify the deviations and the tracker frame from measurements"
    )
    fit.add_argument("measurements", metavar="MEASUREMENTS.csv")
    fit.add_argument("--positions-in", choices=("tracker", "machine"), default="tracker")
    add_number(fit, "--sigma", 0.010, "measurement noise, sigma of one coordinate, mm (default 0.010)")
    fit.add_argument("--out", required=True, metavar="DIR")
    sim = sub.add_parser("simulate", parents=[parent], help="measurements of a known machine")
    sim.add_argument("--truth", required=True, metavar="MODEL")
    sim.add_argument("--plan", required=True, metavar="plan.csv")
    add_number(sim, "--noise", 0.010, "sigma of each coordinate, mm (default 0.010)")
    sim.add_argument(
        "--tracker",
        nargs=6,
        type=finite("--tracker"),
        metavar=("X", "Y", "Z", "RX", "RY", "RZ"),
        help="p_tracker = Rz(RZ) Ry(RY) Rx(RX) p_machine + (X, Y, Z), mm and degrees (default identity)",
    )
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--out", required=True, metavar="meas.csv")
    study = sub.add_parser(
        "study", parents=[parent], help="machines drawn from the tolerances, each planned, measured, fitted, scored"
    )
    study.add_argument("--machines", type=int, default=20, metavar="N", help="machines drawn (default 20)")
    study.add_argument("--tolerances", metavar="FILE", help="tolerance file (default: models/tolerances.toml)")
    add_number(study, "--scale", 10.0, "factor on the tolerance bounds (default 10)")
    study.add_argument("--poses", type=int, default=30, metavar="N", help="planned poses, and as many random (30)")
    add_number(study, "--noise", 0.010, "tracker noise, sigma of one coordinate, mm (default 0.010)")
    study.add_argument("--targets", metavar="FILE", help="CSV target_x_mm,target_y_mm,target_z_mm (default one at P)")
    study.add_argument("--held-out", type=int, default=1000, metavar="N", help="held-out feasible poses (1000)")
    study.add_argument("--candidates", type=int, default=5000, metavar="N", help="stroke triples for the plan (5000)")
    add_collisions(study)
    study.add_argument("--seed", type=int, default=0)
    add_cluster(study)
    study.add_argument("--out", required=True, metavar="DIR", help="output directory (resumable)")


def run(args) -> int:
    """Run the sub-command asked for."""
    return {"plan": _plan, "fit": _fit, "simulate": _simulate, "study": _study}[args.action](args)


def _plan_options(args) -> dict:
    """What ``plan`` and ``study`` plan the poses with: the poses, targets, candidates, interference model, seed."""
    from verne_mb.calibration import data

    return {
        "poses": args.poses,
        "targets": data.read_targets(args.targets) if args.targets else None,
        "candidates": args.candidates,
        "collisions": args.collisions,
        "seed": args.seed,
    }


def _out_file(path: str):
    """The output file of ``--out``, its directory created; refused (naming ``--out``) before any work."""
    from pathlib import Path

    from verne_mb import files
    from verne_mb.exceptions import InputError

    out = Path(path)
    if str(path).strip() == "" or out.is_dir():
        raise InputError(f"expected a file name, got the directory {str(path)!r}", parameter="out_dir", value=path)
    files.prepare_directory(out.parent, "out_dir")
    return out


def _plan(args) -> int:
    from verne_mb import files
    from verne_mb.calibration import data, plan
    from verne_mb.kinematics import closure

    p = load_params(args)
    options = _plan_options(args)
    out = _out_file(args.out)
    rows, summary = plan.make_plan(closure.build(p), tool_mm=args.tool, **options)
    files.write_text(out, data.csv_text(rows))
    summary["out"] = str(out)
    lines = [f"plan       {summary['poses']} poses x {len(summary['targets'])} targets -> {out}"]
    lines.append(f"candidates {summary['candidates_feasible']} feasible of {summary['candidates_drawn']} drawn")
    for key in ("plan", "random"):
        s = summary[key]
        o = s["observability"]
        lines.append(
            f"{key:<10} rank {s['rank']}  condition {s['condition_number']:.4g}  "
            + "  ".join(f"{k} {v:.4g}" for k, v in o.items())
        )
    emit(args, summary, "\n".join(lines))
    return EXIT_OK


def _fit(args) -> int:
    from pathlib import Path

    from verne_mb import files
    from verne_mb.calibration import data, fit, page

    p = load_params(args)
    rows = data.read_measurements(args.measurements)
    out = files.prepare_directory(args.out, "out_dir")
    cal = fit.fit(p, rows, positions_in=args.positions_in, sigma_mm=args.sigma)
    r = cal.report
    files.write_json(out / "calibration.json", r)
    if cal.converged:
        note = (
            f"Identified by verne-mb calibrate fit from {Path(args.measurements).name} ({r['measurements']} rows, "
            f"rank {r['rank']}): every value of the 48 parameters; the unidentifiable directions set by the "
            "least-norm rule (docs/calibration.md)."
        )
        files.write_text(out / "identified.toml", fit.model_text(p, cal.theta, note))
    files.write_text(out / "index.html", page.html(cal))
    lines = [
        f"status     {r['status']}  ({cal.iterations} iterations, rank {r['rank']})",
        f"residual   rms {r['residual']['rms_mm'] * 1e3:.2f} um  max {r['residual']['max_mm'] * 1e3:.2f} um   "
        f"(nominal {r['nominal_residual']['rms_mm']:.4g} mm rms)",
        f"noise      estimate {r['noise_estimate_mm'] * 1e3:.2f} um   "
        f"chi2 {r['chi2']['value']:.1f} / {r['chi2']['dof']}"
        f"  p = {r['chi2']['p_value']:.3g}   model_adequate {str(r['model_adequate']).lower()}",
        f"written    {out}/calibration.json, identified.toml, index.html",
    ]
    emit(args, r, "\n".join(lines))
    return EXIT_OK if cal.converged else EXIT_NOT_COMPUTED


def _simulate(args) -> int:

    from verne_mb import files
    from verne_mb.calibration import data, simulate
    from verne_mb.calibration.measurement import Frame
    from verne_mb.model import params

    truth = read_file(params.load, args.truth, "truth")
    plan = data.read_plan(args.plan)
    out = _out_file(args.out)
    frame = Frame.from_pose(*args.tracker) if args.tracker else Frame.identity()
    rows = simulate.simulate(truth, plan, noise_mm=args.noise, frame=frame, seed=args.seed)
    files.write_text(out, data.csv_text(rows))
    emit(args, {"status": "ok", "rows": len(rows), "out": str(out)}, f"simulated  {len(rows)} rows -> {out}")
    return EXIT_OK


def _study(args) -> int:
    from verne_mb.calibration import study
    from verne_mb.model import tolerances

    p = load_params(args)
    tol = read_file(tolerances.load, args.tolerances, "tolerances")
    options = study.Options(
        n_machines=args.machines, scale=args.scale, noise_mm=args.noise, held_out=args.held_out, **_plan_options(args)
    )
    bar = progress_bar("calibrating the machines")
    try:
        result = study.run(p, tol, args.out, options, scheduler=args.scheduler, n_workers=args.workers, progress=bar)
    finally:
        bar.close()
    emit(args, result, "\n".join(study.text_summary(result, args.out)))
    return EXIT_OK if result["status"] == "ok" else EXIT_NOT_COMPUTED

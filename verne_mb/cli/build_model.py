"""``verne-mb build-model``: regenerate the URDF, the closures and the MuJoCo model, or check that they are current."""

from __future__ import annotations

from verne_mb.cli.output import EXIT_NOT_COMPUTED, EXIT_OK, emit, load_params


def add_arguments(parser) -> None:
    """Where to write, or only check the files on disk."""
    parser.add_argument(
        "--out",
        metavar="DIR",
        default=None,
        help="directory for <model>.urdf, <model>.closures.toml and <model>.xml (default: beside the model file)",
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="only compare the files on disk with what would be generated, numbers at the files' resolution"
        " (1e-12 m, 1e-12 rad, 12 significant digits; exit 1 if stale)",
    )


def run(args) -> int:
    """Run ``verne-mb build-model``; returns the exit status."""
    from verne_mb.kinematics import closure
    from verne_mb.model import mjcf, numbers, urdf

    p = load_params(args)
    machine = closure.build(p)  # the MJCF opens at the home pose it solves
    if args.check:
        urdf_path, closures_path = urdf.output_paths(p.source, args.out)
        mjcf_path = mjcf.output_path(p.source, args.out)
        stale = [
            str(path)
            for path, text in (
                (urdf_path, urdf.urdf_text(p, urdf_path.stem)),
                (closures_path, urdf.closures_text(p, urdf_path.name)),
                (mjcf_path, mjcf.mjcf_text(machine, mjcf_path.stem)),
            )
            if not path.exists() or not numbers.same_text(path.read_text(encoding="utf-8"), text)
        ]
        payload = {"status": "stale" if stale else "ok", "stale": stale}
        emit(args, payload, "up to date" if not stale else "stale: " + ", ".join(stale))
        return EXIT_NOT_COMPUTED if stale else EXIT_OK
    paths = urdf.write(p, args.out)
    mjcf_path = mjcf.write(machine, args.out)
    payload = {"status": "ok", "urdf": str(paths[0]), "closures": str(paths[1]), "mjcf": str(mjcf_path)}
    emit(args, payload, f"wrote {paths[0]}\nwrote {paths[1]}\nwrote {mjcf_path}")
    return EXIT_OK

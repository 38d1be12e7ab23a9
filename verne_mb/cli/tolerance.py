"""``verne-mb tolerance``: the manufacturing-tolerance study: linear model, worst case, synthesis, exact Monte Carlo."""

from __future__ import annotations

import sys

from verne_mb.cli.options import add_cluster, add_collisions, finite
from verne_mb.cli.output import EXIT_NOT_COMPUTED, EXIT_OK, emit, load_params, progress_bar, read_file
from verne_mb.exceptions import InputError


def add_arguments(parser) -> None:
    """The tolerance file, the machines, the plan, targets, the dask cluster and the output."""
    parser.add_argument("--tolerances", metavar="FILE", help="tolerance file (default: models/tolerances.toml)")
    parser.add_argument("--machines", metavar="N", type=int, default=100, help="machines drawn (default 100)")
    tol_grid = parser.add_mutually_exclusive_group()
    tol_grid.add_argument("--step", metavar="MM", type=finite("--step"), help="grid of cell centres, mm")
    tol_grid.add_argument("--samples", metavar="M", type=int, help="seeded random samples (default 100000)")
    parser.add_argument("--seed", metavar="S", type=int, default=0, help="seed of the draws and the samples")
    # paper, not coal: a study samples hundreds of machines, and the paper's inequalities are far cheaper
    add_collisions(
        parser,
        default="paper",
        help="interference model (default paper, unlike the other commands: a study samples hundreds of machines "
        "and the paper's inequalities are far cheaper to check than the coal shapes)",
    )
    parser.add_argument(
        "--target",
        metavar="QUANTITY=VALUE",
        action="append",
        help="synthesis target (position_mm, alpha_deg, rot_y_deg, rot_z_deg); default 0.05 mm, 0.01 deg",
    )
    parser.add_argument(
        "--verify-machines", metavar="N", type=int, default=20, help="machines drawn from the synthesised bounds"
    )
    add_cluster(parser)
    parser.add_argument("--chunk-size", metavar="N", type=int, default=4096)
    parser.add_argument("--out", metavar="DIR", default="out/tolerance", help="output directory (resumable)")


def run(args) -> int:
    """``verne-mb tolerance``: the tolerance study, written to ``--out``."""
    from verne_mb.model import tolerances
    from verne_mb.tolerance import study
    from verne_mb.workspace import sampling

    p = load_params(args)
    tol = read_file(tolerances.load, args.tolerances, "tolerances")
    samples = args.samples if args.samples is not None or args.step is not None else 100_000
    plan = sampling.Plan.make(p, step_mm=args.step, samples=samples, seed=args.seed, chunk_size=args.chunk_size)
    bars: dict = {}

    def progress(label, done, total):
        if label not in bars:
            for bar in bars.values():
                bar.close()
            bars[label] = progress_bar(label)
        bars[label](done, total)

    try:
        result = study.run(
            p,
            tol,
            plan,
            args.machines,
            args.seed,
            args.collisions,
            args.out,
            scheduler=args.scheduler,
            n_workers=args.workers,
            targets=_parse_targets(args.target),
            verify_machines=args.verify_machines,
            progress=progress,
        )
    except KeyboardInterrupt:
        for bar in bars.values():
            bar.close()
        sys.stderr.write(
            f"verne-mb: interrupted; the finished chunks are kept in {args.out}: rerun the same command to resume\n"
        )
        return 130
    finally:
        for bar in bars.values():
            bar.close()
    emit(args, result, "\n".join(study.text_summary(result, args.out)))
    # the study is written; bounds meeting the targets were not found: a status (synthesis.status)
    return EXIT_OK if result["synthesis"]["status"] == "ok" else EXIT_NOT_COMPUTED


def _parse_targets(texts) -> dict | None:
    """``--target QUANTITY=VALUE`` options as a dict (None: the defaults)."""
    if not texts:
        return None
    out = {}
    for text in texts:
        key, sep, value = text.partition("=")
        key = key.strip()
        if key in out:
            raise InputError(f"{key} is given twice", parameter="targets", value=text)
        try:
            out[key] = float(value) if sep else None
        except ValueError:
            out[key] = None
        if out[key] is None:
            raise InputError(f"expected QUANTITY=VALUE, got {text!r}", parameter="targets", value=text)
    return out

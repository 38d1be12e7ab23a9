"""``verne-mb report``: the main job: every stage, cached, and one HTML page."""

from __future__ import annotations

import sys
from pathlib import Path

from verne_mb.cli.options import add_number, add_tools, step_and_tools
from verne_mb.cli.output import EXIT_OK, emit, load_params, read_file


def add_arguments(parser) -> None:
    """The output, the sampling step, the tools, workers, the cache and the tolerance file."""
    parser.add_argument("--out", metavar="DIR", default="out/report", help="report directory (default out/report)")
    add_number(parser, "--step", 20.0, "grid step of the forward sampling, mm (default 20; finer is slower)")
    add_tools(parser)
    parser.add_argument("--workers", metavar="N", type=int, default=None, help="worker processes (default: the cores)")
    parser.add_argument(
        "--cache",
        metavar="DIR",
        default=None,
        help="folder of the stages' results, reused by a rerun with the same inputs (default <out>/.cache)",
    )
    parser.add_argument(
        "--tolerances",
        metavar="FILE",
        default=None,
        help="tolerance file of the manufacturing-tolerances section (default models/tolerances.toml)",
    )


def run(args) -> int:
    """Run ``verne-mb report``; returns the exit status."""
    from verne_mb.model import tolerances
    from verne_mb.report import page as report

    p = load_params(args)
    tools = step_and_tools(args, p)
    read_file(tolerances.load, args.tolerances, "tolerances")  # a bad tolerance file is refused before anything runs
    progress = _StageProgress(sys.stderr.isatty())
    # with --profile every stage runs in this process (one worker unless --workers), so the profile holds it all
    profiled = getattr(args, "profile", None) is not None
    try:
        rep = report.build(
            p,
            args.out,
            step_mm=args.step,
            tools=tools,
            workers=args.workers if args.workers is not None or not profiled else 1,
            progress=progress,
            cache_dir=args.cache,
            tolerances=read_file(tolerances.load, args.tolerances, "tolerances"),
            one_process=profiled,
        )
    except KeyboardInterrupt:
        sys.stderr.write(f"verne-mb: interrupted; rerun the same command to resume the sampling in {args.out}\n")
        return 130
    finally:
        progress.close()
    emit(
        args,
        {
            "status": "ok",
            "index": str(Path(args.out) / "index.html"),
            "headline": rep.get("headline", ""),
            "findings": rep["findings"],
            "elapsed_s": rep["elapsed_s"],
            "stages": rep["stages"],
        },
        (f"{rep['headline']}\n\n" if rep.get("headline") else "")
        + f"{rep['findings']}\n\nwrote {Path(args.out) / 'index.html'} ({rep['elapsed_s']:.0f} s)",
    )
    return EXIT_OK


class _StageProgress:
    """The report's progress on stderr: a bar per stage on a terminal, a log line per finished stage (s) always."""

    def __init__(self, terminal: bool):
        self.terminal = terminal
        self.bar = None

    def __call__(self, event) -> None:
        """Show one :class:`verne_mb.report.stages.Event`."""
        from tqdm import tqdm

        bar = self.bar
        if event.kind == "start" and self.terminal:
            if bar is not None:
                bar.close()
            self.bar = tqdm(desc=event.stage, file=sys.stderr, leave=False, bar_format="{desc} {elapsed}")
        elif event.kind == "progress" and bar is not None and bar.desc == event.stage:
            if bar.total != event.total:
                bar.reset(total=event.total)
                bar.bar_format = None
            bar.update(event.done - bar.n)
        elif event.kind == "end":
            if bar is not None and bar.desc == event.stage:
                bar.close()
                self.bar = None
            how = "reused from the cache" if event.from_cache else "computed"
            sys.stderr.write(f"report: {event.stage} {how} in {event.seconds:.1f} s\n")

    def close(self) -> None:
        """Close the bar of the stage running, if any."""
        if self.bar is not None:
            self.bar.close()

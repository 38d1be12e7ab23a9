"""``verne-mb program``: will this part program run on this machine, where does it first fail, how accurately.

The file is parsed whole first (streamed: bounded memory), so that a wrong
line anywhere answers exit 2 before any block is checked or printed; then
it is read again and every block checked, its result written out as it
comes (``--json``'s ``blocks``, ``program.json``, ``path.csv``).
"""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path

from verne_mb.cli.options import add_collisions, add_number, add_tool
from verne_mb.cli.output import EXIT_NOT_COMPUTED, EXIT_OK, load_params, num, read_file
from verne_mb.exceptions import InputError


def add_arguments(parser) -> None:
    """The program file, the controller's model, the setup, the tool, the interference model, step, chord, output."""
    parser.add_argument("file", metavar="FILE", help="the part program (G-code)")
    parser.add_argument(
        "--controller",
        metavar="PATH",
        default=None,
        help="the controller's model file: its inverse kinematics gives the strokes (default: the --model)",
    )
    parser.add_argument("--setup", metavar="FILE", default=None, help="setup file: workpiece origin, stock, offsets")
    add_tool(parser)
    add_collisions(parser, help="interference model: coal shapes (default) or the paper's inequalities")
    add_number(parser, "--step", 1.0, "interpolation step along the tool tip's machine-frame path, mm (default 1)")
    add_number(parser, "--chord", 0.001, "chord tolerance of arcs, mm (default 0.001)")
    parser.add_argument("--out", metavar="DIR", default=None, help="write program.json, path.csv, index.html there")


def _positive(value: float, parameter: str) -> None:
    if not value > 0.0:
        raise InputError(f"expected a positive length in mm, got {value:g}", parameter=parameter, value=value)


def _lines(path: str):
    """The program's lines (bytes, the parser decodes them), or an error naming FILE.

    FILE must be a regular file: it is read twice (parsed whole before the first block is checked), which a
    pipe or a terminal cannot give.
    """
    import os
    import stat

    try:
        if not stat.S_ISREG(os.stat(path).st_mode):
            why = "is a directory" if os.path.isdir(path) else "is not a regular file (a pipe cannot be read twice)"
            raise InputError(f"{path} {why}", parameter="program_file", value=path)
        return open(path, "rb")  # noqa: SIM115 - closed by the caller's with
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror}", parameter="program_file", value=path) from None


def _program(args):
    """The program's checker and frames, every option checked (exit 2 on any)."""
    from verne_mb.kinematics.working_mode import check_tool_fits
    from verne_mb.model import params
    from verne_mb.program import frames
    from verne_mb.program.check import ProgramChecker, limits_of
    from verne_mb.program.run import Program

    p = load_params(args)
    limits_of(p)
    controller = None
    if args.controller is not None:
        if not Path(args.controller).is_file():
            why = "is a directory, not a model file" if Path(args.controller).is_dir() else "no such file"
            raise InputError(f"{args.controller}: {why}", parameter="controller", value=args.controller)
        controller = read_file(params.load, args.controller, "controller")
    _positive(args.step, "step_mm")
    _positive(args.chord, "chord_mm")
    check_tool_fits(p, args.tool)
    setup = frames.load_setup(args.setup, p.z_table)
    return Program(ProgramChecker(p, controller, args.tool, args.collisions), setup, args.step, args.chord)


def _blocks(program, path: str):
    """The blocks of the file, parsed from the program's start (its offsets, G28 and G53 resolved)."""
    with _lines(path) as f:
        yield from program.blocks(f)


def run(args) -> int:
    """Run ``verne-mb program``; returns the exit status."""
    program = _program(args)
    total = sum(1 for _ in program.sized(_blocks(program, args.file)))  # all parsed: exit 2 before any output
    with contextlib.ExitStack() as stack:  # a broken pipe (``| head``) unwinds it: --out's files discarded
        summary = _check(program, args, total, stack)
    if not getattr(args, "json", False):
        sys.stdout.write("\n".join(_text(summary, args, program)) + "\n")
        sys.stdout.flush()
    return EXIT_OK if summary.status == "ok" else EXIT_NOT_COMPUTED


#: Blocks from which a program is checked on one forked worker per core (below, in this process).
PARALLEL_BLOCKS = 100


def _workers(blocks: int) -> int:
    """The worker processes for a program of ``blocks`` blocks: one per core for a long program, else none."""
    import os

    return max(1, len(os.sched_getaffinity(0))) if blocks >= PARALLEL_BLOCKS else 1


@contextlib.contextmanager
def _exclusive(directory: Path):
    """Hold ``directory`` for this run (an advisory lock on it): a second run on it at once is refused."""
    import fcntl
    import os

    fd = os.open(directory, os.O_RDONLY)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise InputError(
                f"{directory} is being written by another run (wait for it, or choose another directory)",
                parameter="out_dir",
                value=str(directory),
            ) from None
        yield
    finally:
        os.close(fd)


def _check(program, args, total: int, stack: contextlib.ExitStack):
    """Check every block, writing each out as it comes; the summary."""
    from verne_mb import files
    from verne_mb.cli.output import progress_bar
    from verne_mb.program import output, page
    from verne_mb.program.run import Summary
    from verne_mb.workers import raise_if_interrupted

    streams, csv, recorder = [sys.stdout if getattr(args, "json", False) else None], None, None
    if args.out is not None:
        out = files.prepare_directory(args.out)
        stack.enter_context(_exclusive(out))
        streams.append(stack.enter_context(files.streamed_text(out / "program.json")))
        csv = stack.enter_context(files.streamed_text(out / "path.csv"))
        csv.write(output.csv_header())
        recorder = page.Recorder()
    stream = output.JsonStream(streams)
    summary = Summary()
    bar = progress_bar("checking blocks") if sys.stderr.isatty() else None
    for rec in program.records(_blocks(program, args.file), workers=_workers(total)):
        raise_if_interrupted()  # a Ctrl-C whose KeyboardInterrupt got lost stops here
        summary.add(rec)
        stream.block(rec)
        if csv is not None:
            csv.write(output.csv_rows(rec))
            recorder.add(rec)
        if bar is not None:
            bar(summary.blocks, total)
    stream.close(summary)
    if bar is not None:
        bar.close()
    if recorder is not None:
        recorder.write(Path(args.out) / "index.html", program, summary, args)
    return summary


def _meaning(name: str) -> str:
    """`` (what the constraint means)`` for the constraints a program adds, else nothing (the verdict's are known)."""
    from verne_mb.program.check import MEANINGS

    return f" ({MEANINGS[name]})" if name in MEANINGS else ""


def _text(summary, args, program) -> list[str]:
    """The text answer: the verdict, the first failing block, the others counted, the totals."""
    from verne_mb.program.run import duration_text

    s = summary
    lines = [
        f"program     {args.file}: {s.blocks} block{'s' if s.blocks != 1 else ''}, {s.points} points "
        f"(step {num(args.step, 'g')} mm, "
        f"tool {num(args.tool, 'g')} mm, {args.collisions} interference model)",
        f"status      {s.status}",
    ]
    if s.first is not None:
        f, b = s.first.failure_dict(), s.first.block
        n = "" if f["n"] is None else f" (N{f['n']})"
        X, x = f["program_mm"], f["point_mm"]
        lines += [
            f"first fail  line {f['line']}{n}: {b.text.strip()}",
            f"            {f['constraint']}{_meaning(f['constraint'])}",
            f"            at s = {num(f['s_mm'], '.3f')} mm into the block, program "
            f"({', '.join(num(v, '.3f') for v in X)}) mm, machine ({', '.join(num(v, '.3f') for v in x)}) mm",
        ]
        rest = s.failing_blocks - 1
        others = dict(s.counts, **{f["constraint"]: s.counts[f["constraint"]] - 1})
        counts = ", ".join(f"{k} {v}" for k, v in sorted(others.items()) if v)
        more = f"{rest} more failing block{'s' if rest != 1 else ''}"
        lines.append(f"            {more} (by constraint: {counts})" if rest else f"            {more}")
    lim = program.checker.limits
    lines += [
        f"sliders     max speed {num(s.max_slider_speed_mm_s, '.1f')} mm/s (limit {num(lim.slider_speed_max, 'g')})",
        f"accuracy    max |tool tip - programmed| {num(s.max_position_error_mm, '.4g')} mm",
        f"time        {duration_text(s.machining_time_s)}",
    ]
    if args.out is not None:
        lines.append(f"written to  {args.out}/program.json, path.csv, index.html")
    return lines

"""The ``verne-mb`` command line (its contract: ``docs/cli.md``).

One module per command, named as the command (``build-model`` in
:mod:`verne_mb.cli.build_model`), holding its parser (``add_arguments``) and
its run (``run``); :data:`COMMANDS` lists them, and only the module of the
command asked for is imported. Adding a command is one module and one line of
:data:`COMMANDS`. The options every command shares are built in
:mod:`verne_mb.cli.options`, the output in :mod:`verne_mb.cli.output`.

Millimetres and degrees at the command line and in every JSON output.
Exit status: 0 when the command did what it was asked, 1 when the pose could
not be computed (the JSON ``status`` says why), 2 for bad input, with a
one-line message naming the argument or key and no traceback.
"""

from __future__ import annotations

import importlib
import os
import sys
from pathlib import Path

from verne_mb import workers
from verne_mb.cli.options import Parser, common
from verne_mb.cli.output import (  # noqa: F401 (re-exported)
    EXIT_BAD_INPUT,
    EXIT_BROKEN_PIPE,
    EXIT_INTERRUPTED,
    EXIT_NOT_COMPUTED,
    EXIT_OK,
)
from verne_mb.exceptions import InputError, VerneError

#: Every command, with the line ``verne-mb --help`` lists it by; its module is
#: ``verne_mb.cli.<name with - as _>``.
COMMANDS = (
    ("fk", "multibody forward kinematics: sliders -> pose"),
    ("ik", "inverse kinematics of P in the working mode"),
    ("check", "every constraint for one slider triple: stroke, assembly, joints, interference"),
    ("sample", "forward sampling of the strokes: reachable set of P and the tool tip"),
    ("geometric", "the paper's geometric method (Steps 1-15): workspace volumes, f1/f2 files"),
    ("snapshot", "a meshcat scene of the machine (and workspace) saved as one HTML file"),
    ("sweep", "design and tool-length sweeps on dask.distributed"),
    ("compare", "forward sampling against the geometric method: counts, IoU, causes"),
    ("report", "the main job: sampling, geometric method, comparison, one HTML report"),
    ("sensitivity", "first-order sensitivity of the pose to the 48 geometric parameters at fixed strokes"),
    (
        "tolerance",
        "manufacturing tolerances: linear study over the workspace, worst case, synthesis, exact Monte Carlo",
    ),
    ("calibrate", "kinematic calibration: plan, fit, simulate (laser-tracker measurements)"),
    ("program", "a part program (G-code) checked on the machine: first failure, slider speeds, tool-tip error"),
    ("build-model", "generate the URDF, closures and MuJoCo model from the model file"),
)

#: The option of each library argument an :class:`InputError` may name: the
#: one place where Python names become flags.
FLAGS = {
    "model": "--model",
    "tool_mm": "--tool",
    "tools": "--tool",
    "tip_path": "--tip-path",
    "collisions": "--collisions",
    "ignore": "--ignore",
    "out_dir": "--out",
    "cache": "--cache",
    "workers": "--workers",
    "voxel_mm": "--voxel",
    "chunk_size": "--chunk-size",
    "seed": "--seed",
    "step_mm": "--step",
    "samples": "--samples",
    "plan": "--samples",
    "swept": "--param",
    "p": "--model",
    "base": "--model",
    "targets": "--target",
    "scheduler": "--scheduler",
    "n_machines": "--machines",
    "verify_machines": "--verify-machines",
    "dz": "--dz",
    "dalpha_deg": "--dalpha",
    "dt_mm": "--dt",
    "f2_dx_mm": "--f2-step",
    "measurements": "MEASUREMENTS.csv",
    "plan_csv": "--plan",
    "targets_csv": "--targets",
    "positions_in": "--positions-in",
    "sigma_mm": "--sigma",
    "noise_mm": "--noise",
    "poses": "--poses",
    "candidates": "--candidates",
    "frame": "--frame",
    "scale": "--scale",
    "setup": "--setup",
    "controller": "--controller",
    "chord_mm": "--chord",
    "program_file": "FILE",
    "truth": "--truth",
    "tolerances": "--tolerances",
    "held_out": "--held-out",
}


def command_module(name: str):
    """The module of command ``name`` (imported now)."""
    return importlib.import_module(f"verne_mb.cli.{name.replace('-', '_')}")


def _asked_command(argv: list[str]) -> str | None:
    """The command named in ``argv``: the first word that is not an option or the value of ``--model``/``--profile``."""
    names = {name for name, _ in COMMANDS}
    i = 0
    while i < len(argv):
        word = argv[i]
        if word in ("--model", "--profile"):
            i += 2
            continue
        if not word.startswith("-"):
            return word if word in names else None
        i += 1
    return None


def build_parser(argv: list[str] | None = None) -> Parser:
    """The parser of ``verne-mb``: every command listed, the arguments of the one ``argv`` names.

    Args:
        argv: the words to parse; None: every command's arguments (imports every command module).
    """
    parent = common()
    parser = Parser(
        prog="verne-mb",
        parents=[parent],
        description="Workspace verification of the VERNE parallel module on a Pinocchio multibody model (mm, degrees).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    asked = _asked_command(argv) if argv is not None else None
    for name, help in COMMANDS:
        command = sub.add_parser(name, parents=[parent], help=help)
        if argv is None or name == asked:
            command_module(name).add_arguments(command)
    return parser


def input_error_message(exc: InputError) -> str:
    """The one-line message of a library error, its arguments named by their options (:data:`FLAGS`)."""
    return exc.render(lambda name: FLAGS.get(name, name))


def main(argv: list[str] | None = None) -> int:
    """Run ``verne-mb``; returns the exit status."""
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv)
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # a bad argument (status 2) or --help (status 0): already printed
        return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT
    model = getattr(args, "model", None)
    if model is not None and not Path(model).exists():
        sys.stderr.write(f"verne-mb: error: --model: no such file: {model}\n")
        return EXIT_BAD_INPUT
    if model is not None and Path(model).is_dir():
        sys.stderr.write(f"verne-mb: error: --model: {model} is a directory, not a model file\n")
        return EXIT_BAD_INPUT
    try:
        with workers.counted_sigint():
            status = _run(args)
        sys.stdout.flush()  # a reader gone (``| head``) is found here, not in the interpreter's exit
        return status
    except InputError as exc:
        sys.stderr.write(f"verne-mb: error: {input_error_message(exc)}\n")
        return EXIT_BAD_INPUT
    except VerneError as exc:
        sys.stderr.write(f"verne-mb: error: {exc}\n")
        return EXIT_NOT_COMPUTED
    except KeyboardInterrupt:
        sys.stderr.write("verne-mb: interrupted\n")
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # the reader left (``| head``): stop quietly, as a pipe's writer does
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error at exit's flush
        return EXIT_BROKEN_PIPE


def _run(args) -> int:
    """The command's run, under cProfile when ``--profile FILE`` was given (the stats written atomically)."""
    profile = getattr(args, "profile", None)
    if profile is None:
        return command_module(args.command).run(args)
    import cProfile
    import marshal

    from verne_mb import files

    prof = cProfile.Profile()
    try:
        return prof.runcall(command_module(args.command).run, args)
    finally:
        prof.create_stats()  # what Profile.dump_stats writes, written atomically
        files.write_bytes(profile, marshal.dumps(prof.stats))


def entry_point() -> None:
    """Console-script entry point."""
    sys.exit(main())

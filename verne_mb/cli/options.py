"""The options every command builds from: one definition each, so they cannot drift.

``--model`` and ``--json`` (every command), ``--tool`` (one length or
several), ``--collisions`` (``coal`` by default; ``tolerance`` alone keeps
``paper`` and says why), the three strokes, and argparse with a one-line
error and negative numbers as values.
"""

from __future__ import annotations

import argparse
import math
import re

from verne_mb.cli.output import EXIT_BAD_INPUT
from verne_mb.exceptions import InputError

#: What argparse must take for a negative number, not an option: -5, -.5,
#: -1e308, -inf, -nan (the last two are then refused as not finite).
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*(e[+-]?\d+)?|\.\d+(e[+-]?\d+)?|inf(inity)?|nan)$", re.IGNORECASE)


class Parser(argparse.ArgumentParser):
    """argparse with a one-line error, exit status 2, and negative numbers as values."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message: str):  # noqa: D401 - argparse API
        """Print a one-line message naming the argument and exit with status 2."""
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def finite(name: str, unit: str = "mm"):
    """An argparse type: a finite number (argparse names the argument itself).

    A tool length (``name == "--tool"``) is also held to
    [0, :data:`verne_mb.model.params.MAX_TOOL_LENGTH_MM`], so that every
    command taking ``--tool`` refuses the same lengths.
    """

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number in {unit}, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"expected a finite number in {unit}, got {text!r}")
        if name == "--tool":
            check_tool_length(value)
        return value

    return parse


def check_tool_length(value: float) -> None:
    """Refuse a negative tool length or one longer than any the machine could hold (argparse's error)."""
    from verne_mb.model.params import MAX_TOOL_LENGTH_MM

    if value < 0:
        raise argparse.ArgumentTypeError(f"a tool length cannot be negative, got {value:g} mm")
    if value > MAX_TOOL_LENGTH_MM:
        raise argparse.ArgumentTypeError(
            f"{value:g} mm is longer than any tool the machine could hold (at most {MAX_TOOL_LENGTH_MM:g} mm)"
        )


def add_tools(parser: argparse.ArgumentParser) -> None:
    """The repeatable ``--tool MM`` of the commands that take several tool lengths."""
    parser.add_argument(
        "--tool",
        metavar="MM",
        type=finite("--tool"),
        action="append",
        help="tool length l_u, mm; repeat for several (default: the model's tool_lengths)",
    )


def common() -> argparse.ArgumentParser:
    """The parent parser of ``--model PATH`` and ``--json``, accepted before and after the command name."""
    parent = argparse.ArgumentParser(add_help=False)
    parent.add_argument(
        "--model",
        metavar="PATH",
        default=argparse.SUPPRESS,
        help="model file (default: the nominal VERNE model shipped with verne_mb)",
    )
    parent.add_argument(
        "--json", action="store_true", default=argparse.SUPPRESS, help="print one JSON object on stdout"
    )
    parent.add_argument(
        "--profile",
        metavar="FILE",
        default=argparse.SUPPRESS,
        help="write a cProfile of this process to FILE (python -m pstats FILE; forked sampling workers not "
        "included; report runs all its stages in this process then)",
    )
    return parent


def add_tool(parser: argparse.ArgumentParser, help: str = "tool length l_u, mm (default 0)") -> None:
    """The single ``--tool MM`` (default 0) of the commands that judge one pose."""
    parser.add_argument("--tool", metavar="MM", type=finite("--tool"), default=0.0, help=help)


def add_collisions(
    parser: argparse.ArgumentParser, default: str = "coal", help: str = "interference model (default coal)"
) -> None:
    """``--collisions coal|paper``: the coal shapes (the default) or the paper's inequalities."""
    parser.add_argument("--collisions", choices=("coal", "paper"), default=default, help=help)


def add_strokes(parser: argparse.ArgumentParser) -> None:
    """The three slider strokes RHO1 RHO2 RHO3, mm."""
    for i in (1, 2, 3):
        parser.add_argument(f"rho{i}", metavar=f"RHO{i}", type=finite(f"RHO{i}"), help=f"slider {i}, mm")


def tools_of(args, p) -> tuple[float, ...]:
    """The tool lengths asked for with ``--tool`` (default: the model's ``tool_lengths``), mm."""
    return tuple(args.tool) if args.tool else p.tool_lengths


def step_and_tools(args, p) -> tuple[float, ...]:
    """Check ``--step`` and ``--tool`` of ``compare`` and ``report``; the tool lengths asked for (default the model's).

    Raises:
        InputError: a step that is not positive, or a tool that fits in no
            working-mode pose (:func:`verne_mb.kinematics.working_mode.check_tool_fits`).
    """
    from verne_mb.kinematics.working_mode import check_tool_fits

    if args.step <= 0:
        raise InputError(f"expected a positive length in mm, got {args.step:g}", parameter="step_mm", value=args.step)
    tools = tools_of(args, p)
    for t in tools:
        check_tool_fits(p, t)
    return tools


def add_number(parser, flag: str, default, help: str, metavar: str = "MM", unit: str = "mm") -> None:
    """A finite-number option ``flag`` (a length in mm unless ``unit`` says otherwise), e.g. ``--step MM``."""
    parser.add_argument(flag, metavar=metavar, type=finite(flag, unit), default=default, help=help)


def add_cluster(parser: argparse.ArgumentParser) -> None:
    """``--scheduler ADDRESS`` and ``--workers N`` of the commands that run on dask (a LocalCluster by default)."""
    parser.add_argument("--scheduler", metavar="ADDRESS", help="an existing dask scheduler (default: a LocalCluster)")
    parser.add_argument("--workers", metavar="N", type=int, default=None, help="LocalCluster workers (default: cores)")

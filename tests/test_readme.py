"""The README gives exactly two set-up-and-run commands, and CI runs the
second one verbatim; the code passes the project's linter."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

#: Compares text, files or README examples: CI runs these again under another OPENBLAS_CORETYPE.
pytestmark = pytest.mark.crossmachine

ROOT = Path(__file__).resolve().parent.parent


def _commands():
    text = (ROOT / "README.md").read_text()
    section = text.split("## The two commands", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```sh\n(.*?)\n```", section, re.S)


def test_readme_has_two_commands_and_ci_runs_the_test_one():
    commands = _commands()
    assert len(commands) == 2
    install_run, install_test = commands
    assert "pip install" in install_run and "verne-mb" in install_run
    assert "pip install" in install_test and "pytest" in install_test
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert install_test in ci


def test_ruff_passes():
    ruff = shutil.which("ruff") or str(Path(sys.executable).parent / "ruff")
    proc = subprocess.run(
        [ruff, "check", str(ROOT / "verne_mb"), str(ROOT / "tests"), str(ROOT / "scripts")],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


# -- the README's examples, re-run ------------------------------------------------

_NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


def _console_examples():
    """(command, expected output lines) of every ``$ verne-mb fk|ik|check ...`` in the README's console blocks."""
    text = (ROOT / "README.md").read_text()
    out = []
    for block in re.findall(r"```console\n(.*?)\n```", text, re.S):
        current = None
        for line in block.splitlines():
            if line.startswith("$ "):
                current = None
                command = line[2:]
                words = command.split()
                if len(words) > 1 and words[0] == "verne-mb" and words[1] in ("fk", "ik", "check"):
                    current = (command, [])
                    out.append(current)
            elif current is not None:
                current[1].append(line)
    return out


#: JSON prints every number at full precision, whose last digits differ between machines: its examples are
#: compared to 1e-9 (relative, or absolute below 1), the solver's precision; text at the digits it prints.
JSON_TOLERANCE = 1e-9


def _same_numbers(expected: str, got: str) -> bool:
    """Equal text apart from the numbers; a number of text output equal at the digits it prints (half a unit of
    its last digit, the rounding of print), one of a JSON line to :data:`JSON_TOLERANCE`."""
    if _NUMBER.sub("#", expected).split() != _NUMBER.sub("#", got).split():
        return False
    json_line = expected.lstrip().startswith("{")
    for a, b in zip(_NUMBER.findall(expected), _NUMBER.findall(got)):
        x, y = float(a), float(b)
        if json_line:
            tol = JSON_TOLERANCE * max(1.0, abs(x))
        else:
            tol = 0.5 * 10.0 ** _last_digit(a) * (1 + 1e-9)
        if not abs(x - y) <= tol:
            return False
    return True


def _last_digit(text: str) -> int:
    """The exponent of the last printed digit of a number ('1015.401' -> -3), for rounding in print."""
    mantissa, _, exponent = text.lower().partition("e")
    decimals = len(mantissa.split(".")[1]) if "." in mantissa else 0
    return (int(exponent) if exponent else 0) - decimals


def _run(command: str) -> tuple[str, int]:
    import contextlib
    import io
    import json
    import shlex

    from verne_mb import cli

    words = shlex.split(command.split(";")[0])[1:]
    words = [str(ROOT / w) if w.startswith("models/") else w for w in words]
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        status = cli.main(words)
    text = buffer.getvalue()
    if "--json" in words:
        text = json.dumps(json.loads(text))
    return text, status


def test_the_readme_console_examples_print_what_the_readme_shows():
    examples = _console_examples()
    assert len(examples) >= 4
    for command, expected in examples:
        got, status = _run(command)
        lines = got.rstrip("\n").splitlines()
        shown = [line for line in expected if not line.startswith("exit ")]
        while shown and not shown[-1].strip():
            shown.pop()
        if "..." in shown:  # an elided block: the lines before and after it
            cut = shown.index("...")
            head, tail = shown[:cut], shown[cut + 1 :]
            lines = lines[: len(head)] + (lines[len(lines) - len(tail) :] if tail else [])
            shown = head + tail
        assert len(lines) == len(shown), (command, got)
        for e, g in zip(shown, lines):
            assert _same_numbers(e, g), (command, e, g)
        for line in expected:
            if line.startswith("exit "):
                assert status == int(line.split()[1]), (command, status)


def test_the_readme_python_example_runs_and_agrees_with_the_closed_form():
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)\n```", text, re.S)
    assert blocks
    import contextlib
    import io

    for block in blocks:
        scope: dict = {}
        with contextlib.redirect_stdout(io.StringIO()):
            exec(compile(block, "README.md", "exec"), scope)  # noqa: S102 - the README's own example
        if "res" in scope and "rho" in scope:  # the multibody pose's strokes back through the paper's IK
            assert all(abs(a - b) < 1e-6 for a, b in zip(scope["rho"], scope["res"].rho_mm))

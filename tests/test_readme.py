"""The README gives exactly two set-up-and-run commands, and CI runs the
second one verbatim; the code passes the project's linter."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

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

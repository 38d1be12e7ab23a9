"""Shared fixtures: the nominal model, its multibody machine, seeded poses; Ctrl-C reaching the children."""

from __future__ import annotations

import json
import math
import signal

import pytest

from verne_mb.kinematics import analytic, closure
from verne_mb.model import params


@pytest.fixture(autouse=True, scope="session")
def _children_take_ctrl_c():
    """The commands the tests start see SIGINT as in a terminal, however the test run was started.

    A run started in the background of a non-interactive shell ignores
    SIGINT, and so would every command it starts (an ignored signal is
    inherited): the tests of what Ctrl-C does would then watch a command
    that cannot hear it. A handled signal is reset to its default in a new
    program, so handling it here gives the commands Python's own; the
    ignored signal is put back when the session ends.
    """
    ignored = signal.getsignal(signal.SIGINT) == signal.SIG_IGN
    if ignored:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    if ignored:
        signal.signal(signal.SIGINT, signal.SIG_IGN)


@pytest.fixture(scope="session")
def nominal() -> params.Params:
    return params.load()


@pytest.fixture(scope="session")
def machine(nominal):
    return closure.build(nominal)


def random_working_poses(p: params.Params, n: int, seed: int):
    """``n`` random P positions (mm) of the working mode whose sliders lie
    within the stroke, drawn in the box that holds the nominal workspace;
    returns x, y, z (mm), alpha (deg) and rho (mm) from the analytic IK. Kept
    away from the leg-I singularity, where the pose is ill-conditioned."""
    return analytic.random_poses(p, n, seed, (-320, -300, 650), (280, 300, 1400), cos_margin=0.05)


def model_toml(raw: dict) -> str:
    """A small TOML writer for the shapes of the model file (NaN and inf included)."""

    def value(v):
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{ " + ", ".join(f"{k} = {value(x)}" for k, x in v.items()) + " }"
        return repr(v)

    lines = [f"{k} = {value(v)}" for k, v in raw.items() if not isinstance(v, dict)]
    for k, v in raw.items():
        if isinstance(v, dict):
            lines.append(f"[{k}]")
            lines += [f"{kk} = {value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


def write_model(tmp_path, raw: dict, name: str = "m.toml"):
    """Write ``raw`` as a model file in ``tmp_path``; returns its path."""
    path = tmp_path / name
    path.write_text(model_toml(raw))
    return path


def pytest_collection_modifyitems(config, items):
    """The tests of a module that use one of its module-scoped fixtures run on one worker of ``pytest -n``.

    A module fixture (a sampling run, a whole report) is built once per
    worker that needs it: grouped (``--dist loadgroup``), it is built once.
    The module's other tests are spread over the workers.
    """
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        defs = info.name2fixturedefs.values() if info else ()
        if any(d and d[-1].scope == "module" for d in defs):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))

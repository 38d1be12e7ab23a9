"""Pose errors of a machine as built against the ideal machine at the same strokes:
sampling's figures against cold solves of each machine, the homing rule, and
the CLI's summary keys."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from verne_mb import cli
from verne_mb.kinematics import closure
from verne_mb.model import params
from verne_mb.workspace import pose_error

EXAMPLE = params.NOMINAL_MODEL.parent / "examples" / "verne_as_built.toml"
KEYS = (
    "max_position_error_mm",
    "p95_position_error_mm",
    "max_position_error_homed_mm",
    "max_abs_rot_y_deg",
    "max_abs_rot_z_deg",
    "max_abs_alpha_error_deg",
)


@pytest.fixture(scope="module")
def as_built():
    return params.load(EXAMPLE)


@pytest.fixture(scope="module")
def sampled(tmp_path_factory):
    out = tmp_path_factory.mktemp("as_built") / "run"
    argv = ["sample", "--step", "110", "--collisions", "paper", "--tool", "0", "--tool", "100", "--workers", "1"]
    assert cli.main([*argv, "--model", str(EXAMPLE), "--out", str(out), "--json"]) == 0
    return out


def _pose(res):
    P = res.pose
    return np.array([P.x_mm, P.y_mm, P.z_mm, P.alpha_deg, P.rot_y_deg, P.rot_z_deg])


def test_sampled_pose_errors_equal_cold_solves_of_both_machines(sampled, as_built):
    """Each feasible sample's error is |P - P_ideal| of two independent cold solves (walks from home)."""
    data = np.load(sampled / "feasible_tool0mm.npz")
    built, ideal = closure.build(as_built), closure.build(as_built.ideal())
    home_b, home_i = closure.solve(built, as_built.home_rho), closure.solve(ideal, as_built.home_rho)
    offset = _pose(home_b)[:3] - _pose(home_i)[:3]
    rng = np.random.default_rng(3)
    for n in rng.choice(len(data["rho_mm"]), 25, replace=False):
        rho = data["rho_mm"][n]
        b, i = closure.solve(built, rho), closure.solve(ideal, rho)
        assert b.ok and i.ok
        d = _pose(b) - _pose(i)
        assert data["position_error_mm"][n] == pytest.approx(np.linalg.norm(d[:3]), abs=1e-7)
        assert data["position_error_homed_mm"][n] == pytest.approx(np.linalg.norm(d[:3] - offset), abs=1e-7)
        assert data["alpha_error_deg"][n] == pytest.approx(d[3], abs=1e-8)
        assert data["rot_y_deg"][n] == pytest.approx(_pose(b)[4], abs=1e-8)
        assert data["rot_z_deg"][n] == pytest.approx(_pose(b)[5], abs=1e-8)


def test_summary_pose_error_is_the_smallest_tools_feasible_set(sampled):
    summary = json.loads((sampled / "summary.json").read_text())
    e = summary["pose_error"]
    assert e["tool_mm"] == 0.0 and set(KEYS) <= set(e)
    data = np.load(sampled / "feasible_tool0mm.npz")
    ok = np.isfinite(data["position_error_mm"])
    assert e["samples"] == int(ok.sum()) and e["ideal_unassemblable"] == int((~ok).sum())
    assert e["max_position_error_mm"] == pytest.approx(data["position_error_mm"][ok].max())
    assert e["max_abs_rot_z_deg"] == pytest.approx(np.abs(data["rot_z_deg"][ok]).max())
    # the ideal parallelograms block rot_y and rot_z; the machine as built turns a little
    assert 1e-3 < e["max_abs_rot_z_deg"] < 5.0
    assert (sampled / "pose_error.png").stat().st_size > 10_000


def test_homing_removes_the_error_at_the_home_strokes(as_built):
    ref = pose_error.IdealReference(as_built)
    built = closure.build(as_built)
    res = closure.solve(built, as_built.home_rho)
    e = ref.error_of_pose(as_built.home_rho, _pose(res))
    assert e["position_error_homed_mm"] == pytest.approx(0.0, abs=1e-9)
    assert e["position_error_mm"] > 0.01  # an error homing removes


def test_fk_and_check_show_the_pose_error_on_a_machine_as_built(capsys):
    assert cli.main(["fk", "400", "420", "420", "--model", str(EXAMPLE), "--json"]) == 0
    fk = json.loads(capsys.readouterr().out)
    assert math.isfinite(fk["pose_error"]["position_error_mm"])
    assert cli.main(["check", "400", "420", "420", "--model", str(EXAMPLE), "--json"]) == 0
    check = json.loads(capsys.readouterr().out)
    assert check["pose_error"] == pytest.approx(fk["pose_error"])
    assert cli.main(["fk", "400", "420", "420", "--json"]) == 0
    assert "pose_error" not in json.loads(capsys.readouterr().out)  # the ideal machine has none

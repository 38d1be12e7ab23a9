"""The command line keeps the contract of interfaces.md: JSON shapes,
units (mm, degrees) and exit statuses 0 / 1 / 2."""

from __future__ import annotations

import json
import math

import pytest

from verne_mb import cli
from verne_mb.kinematics import analytic


def run(capsys, *argv):
    code = cli.main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_fk_json_shape_and_units(capsys, nominal):
    code, out, err = run(capsys, "fk", "400", "420", "420", "--json")
    assert code == 0 and err == ""
    data = json.loads(out)
    assert data["status"] == "ok" and data["iterations"] >= 0 and data["residual_m"] <= 1e-10
    assert set(data["pose"]) == {"x_mm", "y_mm", "z_mm", "alpha_deg", "rot_y_deg", "rot_z_deg"}
    # the paper's closed form at the same sliders, in mm and degrees
    X, ok = analytic.fk([400.0, 420.0, 420.0], nominal)
    assert ok
    assert abs(data["pose"]["z_mm"] - X[2]) <= 1e-6
    assert abs(data["pose"]["alpha_deg"] - math.degrees(X[3])) <= 1e-7


def test_global_options_before_the_command(capsys):
    code, out, _ = run(capsys, "--json", "fk", "400", "420", "420")
    assert code == 0 and json.loads(out)["status"] == "ok"


@pytest.mark.parametrize("rho,status", [(("-10", "400", "400"), "out_of_stroke"),
                                        (("0", "1100", "1100"), "unassemblable")])
def test_fk_that_cannot_be_computed_exits_1_with_the_status(capsys, rho, status):
    code, out, _ = run(capsys, "fk", *rho, "--json")
    data = json.loads(out)
    assert code == 1 and data["status"] == status and data["pose"] is None and data["message"]


def test_ik_round_trip_through_fk(capsys):
    code, out, _ = run(capsys, "ik", "-50", "80", "1000", "--json")
    data = json.loads(out)
    assert code == 0 and data["status"] == "ok" and data["in_stroke"]
    assert data["alpha_deg"] < 0  # y > 0 -> alpha < 0 (Eq. 15)
    code, out, _ = run(capsys, "fk", *map(str, data["rho_mm"]), "--json")
    pose = json.loads(out)["pose"]
    assert abs(pose["x_mm"] + 50) <= 1e-6 and abs(pose["y_mm"] - 80) <= 1e-6
    assert abs(pose["alpha_deg"] - data["alpha_deg"]) <= 1e-7


def test_ik_unreachable_exits_1(capsys):
    code, out, _ = run(capsys, "ik", "0", "3000", "1000", "--json")
    assert code == 1 and json.loads(out)["status"] == "unreachable"


@pytest.mark.parametrize("argv,name", [(("fk", "a", "1", "2"), "RHO1"),
                                       (("fk", "1", "2"), "RHO3"),
                                       (("ik", "1", "nan", "3"), "Y"),
                                       (("fk", "1", "2", "3", "--model", "/no/such.toml"), "--model")])
def test_bad_arguments_exit_2_naming_the_argument(capsys, argv, name):
    code, out, err = run_safely(capsys, argv)
    assert code == 2 and out == "" and name in err and len(err.strip().splitlines()) == 1


def run_safely(capsys, argv):
    try:
        code = cli.main(list(argv))
    except SystemExit as exc:  # argparse exits by itself
        code = exc.code
    out = capsys.readouterr()
    return code, out.out, out.err


def test_build_model_check_reports_the_committed_files_up_to_date(capsys):
    code, out, _ = run(capsys, "build-model", "--check", "--json")
    assert code == 0 and json.loads(out) == {"status": "ok", "stale": []}


def test_build_model_writes_a_loadable_urdf(tmp_path, capsys):
    code, out, _ = run(capsys, "build-model", "--out", str(tmp_path), "--json")
    data = json.loads(out)
    assert code == 0 and data["urdf"].endswith("verne.urdf")
    assert (tmp_path / "verne.urdf").read_text().startswith("<?xml")
    assert "[[closures]]" in (tmp_path / "verne.closures.toml").read_text()

"""The command line keeps the contract of docs/cli.md: JSON shapes,
units (mm, degrees) and exit statuses 0 / 1 / 2."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest

from verne_mb import cli
from verne_mb.cli.output import json_safe, num
from verne_mb.kinematics import analytic

#: Compares text, files or README examples: CI runs these again under another OPENBLAS_CORETYPE.
pytestmark = pytest.mark.crossmachine


def _rod_length_errors(p, point_mm, alpha_deg: float, rho_mm) -> np.ndarray:
    """|A_ij(rho_i) B_ij| - L_ij (mm) of the six rods with P at ``point_mm`` and the platform turned by alpha about x.

    The closures as the model file states them (the ideal machine: ``A_ij(rho) = (x_ij, y_ij, rho_i)``,
    ``B_ij = P + Rx(alpha) b_ij``), written here without the solvers."""
    a = np.radians(alpha_deg)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])
    out = []
    for rod in ("11", "12", "21", "22", "31", "32"):
        A = np.array([*p.base_joint_xy(rod), rho_mm[int(rod[0]) - 1]])
        B = np.asarray(point_mm, dtype=float) + Rx @ p.platform_joint(rod)
        out.append(np.linalg.norm(B - A) - p.rod_length(rod))
    return np.array(out)


def run(capsys, *argv):
    code = cli.main(list(argv))
    out = capsys.readouterr()
    return code, out.out, out.err


def test_fk_json_shape_and_units(capsys, nominal):
    code, out, err = run(capsys, "fk", "400", "420", "420", "--json")
    assert code == 0 and err == ""
    data = json.loads(out)
    assert data["status"] == "ok" and data["residual_m"] <= 1e-10
    assert set(data["pose"]) == {"x_mm", "y_mm", "z_mm", "alpha_deg", "rot_y_deg", "rot_z_deg"}
    # the paper's closed form at the same sliders, in mm and degrees
    X, ok = analytic.fk([400.0, 420.0, 420.0], nominal)
    assert ok
    pose = data["pose"]
    assert abs(pose["x_mm"] - X[0]) <= 1e-6 and abs(pose["y_mm"] - X[1]) <= 1e-6
    assert abs(pose["z_mm"] - X[2]) <= 1e-6
    assert abs(pose["alpha_deg"] - X[3]) <= 1e-7
    # and the closed-form IK of that point gives back the sliders asked for
    rho, alpha_deg, ok = analytic.ik(pose["x_mm"], pose["y_mm"], pose["z_mm"], nominal)
    assert ok and np.abs(rho - [400.0, 420.0, 420.0]).max() <= 1e-6 and abs(alpha_deg - pose["alpha_deg"]) <= 1e-7


def test_global_options_before_the_command(capsys):
    code, out, _ = run(capsys, "--json", "fk", "400", "420", "420")
    assert code == 0 and json.loads(out)["status"] == "ok"


@pytest.mark.parametrize(
    "rho,status", [(("-10", "400", "400"), "out_of_stroke"), (("0", "1100", "1100"), "unassemblable")]
)
def test_fk_that_cannot_be_computed_exits_1_with_the_status(capsys, rho, status):
    code, out, _ = run(capsys, "fk", *rho, "--json")
    data = json.loads(out)
    assert code == 1 and data["status"] == status and data["pose"] is None and data["message"]


def test_ik_round_trip_through_fk(capsys, nominal):
    """The strokes ik gives close every rod at its length with P at the point (the closures written out here), and
    the multibody forward kinematics at them (the fk command) puts P back at the point."""
    code, out, _ = run(capsys, "ik", "-50", "80", "1000", "--json")
    data = json.loads(out)
    assert code == 0 and data["status"] == "ok" and data["in_stroke"]
    assert data["multibody_error_mm"] <= 1e-6
    assert data["alpha_deg"] < 0  # y > 0 -> alpha < 0 (Eq. 15)
    assert np.abs(_rod_length_errors(nominal, (-50.0, 80.0, 1000.0), data["alpha_deg"], data["rho_mm"])).max() <= 1e-6
    code, out, _ = run(capsys, "fk", *map(str, data["rho_mm"]), "--json")
    pose = json.loads(out)["pose"]
    # the multibody model, not the closed form ik used, puts P back at the point
    assert abs(pose["x_mm"] + 50) <= 1e-6 and abs(pose["y_mm"] - 80) <= 1e-6 and abs(pose["z_mm"] - 1000) <= 1e-6
    assert abs(pose["alpha_deg"] - data["alpha_deg"]) <= 1e-7


def test_ik_unreachable_exits_1(capsys):
    code, out, _ = run(capsys, "ik", "0", "3000", "1000", "--json")
    assert code == 1 and json.loads(out)["status"] == "unreachable"


@pytest.mark.parametrize(
    "argv,name",
    [
        (("fk", "a", "1", "2"), "RHO1"),
        (("fk", "1", "2"), "RHO3"),
        (("ik", "1", "nan", "3"), "Y"),
        (("fk", "-inf", "2", "3"), "RHO1"),
        (("ik", "0", "-Infinity", "3"), "Y"),
        (("check", "400", "420", "420", "--tool", "1e308"), "--tool"),
        (("check", "400", "420", "420", "--tool", "1e14"), "--tool"),
        (("check", "400", "420", "420", "--tool", "-1"), "--tool"),
        (("snapshot", "--tool", "2001", "--out", "x.html"), "--tool"),
        (("compare", "--tool", "inf"), "--tool"),
        (("fk", "1", "2", "3", "--model", "/no/such.toml"), "--model"),
    ],
)
def test_bad_arguments_exit_2_naming_the_argument(capsys, argv, name):
    code, out, err = run_safely(capsys, argv)
    assert code == 2 and out == "" and name in err and len(err.strip().splitlines()) == 1
    assert "Traceback" not in err


def test_an_argument_error_names_the_argument_once(capsys):
    code, _, err = run_safely(capsys, ["fk", "abc", "1", "2"])
    assert code == 2
    assert err.strip() == "verne-mb fk: error: argument RHO1: expected a number in mm, got 'abc'"


@pytest.mark.parametrize("first", ["-1e308", "-5e3", "-.5"])
def test_negative_numbers_are_values_not_options(capsys, first):
    """argparse would take '-1e308' for an option; the sliders get it as a
    number, outside the stroke."""
    code, out, _ = run_safely(capsys, ["fk", first, "420", "420", "--json"])
    assert code == 1 and json.loads(out)["status"] == "out_of_stroke"


@pytest.mark.parametrize(
    "argv",
    [
        ("ik", "0", "0", "1e308"),
        ("ik", "0", "0", "1e7"),
        ("check", "1e20", "1e20", "1e20"),
        ("check", "1e308", "1e308", "1e308"),
        ("fk", "1e308", "1e308", "1e308"),
        ("fk", "1e20", "400", "400"),
    ],
)
def test_far_outside_the_stroke_answers_at_once(capsys, argv):
    """No walk of 200 mm steps towards 1e308 (hours): out_of_stroke, exit 1. The 5 s guard against such a hang is
    more than 10 times the time of one call once the modules are imported (measured on 2 loaded cores)."""
    run_safely(capsys, ["fk", "400", "420", "420"])  # the imports and the model, outside the guard
    t0 = time.perf_counter()
    code, out, err = run_safely(capsys, [*argv, "--json"])
    assert time.perf_counter() - t0 < 5.0
    assert code == 1 and err == "" and json.loads(out)["status"] == "out_of_stroke"


def test_ik_needing_a_stroke_outside_the_limits_is_out_of_stroke(capsys, nominal):
    """The contract: a pose exists, but needs strokes outside [rho_min, rho_max]: exit 1 with the strokes it would
    need, which close every rod at its length with P at the point (the closures written out here, not the solver)."""
    z = 1750.0  # far down: the sliders would have to go below rho_max
    code, out, _ = run(capsys, "ik", "0", "0", str(z), "--json")
    data = json.loads(out)
    assert code == 1 and data["status"] == "out_of_stroke" and not data["in_stroke"]
    assert max(data["rho_mm"]) > nominal.rho_max and "rho" in data["message"]
    assert np.abs(_rod_length_errors(nominal, (0.0, 0.0, z), data["alpha_deg"], data["rho_mm"])).max() <= 1e-6


def test_ik_reports_a_multibody_mismatch_with_the_distance(capsys, monkeypatch, nominal):
    """When the multibody model at the strokes found does not put P at the
    point asked (simulated: a closed form off by 5 mm on rho1), ik says
    multibody_mismatch, exit 1, with the distance, instead of ok."""
    true_ik = analytic.ik

    def off_by_5mm(x, y, z, p):
        rho, alpha, ok = true_ik(x, y, z, p)
        return rho + np.array([5.0, 0.0, 0.0]), alpha, ok

    monkeypatch.setattr(analytic, "ik", off_by_5mm)
    code, out, _ = run(capsys, "ik", "-50", "80", "1000", "--json")
    data = json.loads(out)
    assert code == 1 and data["status"] == "multibody_mismatch"
    assert 0.5 < data["multibody_error_mm"] < 10.0 and "mm away" in data["message"]


def test_json_output_never_carries_a_non_finite_number(capsys):
    code, out, _ = run(capsys, "check", "-100", "1200", "1200", "--json")
    assert code in (0, 1)
    json.loads(out, parse_constant=lambda c: pytest.fail(f"non-finite {c} in JSON"))
    assert json_safe({"a": [float("nan"), 1.0, {"b": float("-inf")}]}) == {"a": [None, 1.0, {"b": None}]}


@pytest.mark.parametrize("model,words", [("/tmp", "is a directory"), ("/dev/null", "empty")])
def test_a_model_path_that_is_not_a_model_file_says_what_it_is(capsys, model, words):
    code, out, err = run_safely(capsys, ["fk", "400", "420", "420", "--model", model])
    assert code == 2 and out == "" and words in err and "no such file" not in err
    assert len(err.strip().splitlines()) == 1


def test_compare_refuses_a_tool_that_fits_nowhere_before_any_work(capsys, tmp_path, monkeypatch):
    """With l_u = 999 mm the tool cannot fit between the hood and the table in
    any working-mode pose; the refusal comes before the sampling starts (which would fail this test)."""
    from verne_mb.workspace import sampling

    def no_sampling(*args, **kwargs):
        pytest.fail("compare sampled before refusing the tool")

    monkeypatch.setattr(sampling, "run", no_sampling)
    code, _, err = run_safely(capsys, ["compare", "--tool", "999", "--out", str(tmp_path / "c")])
    assert code == 2 and "--tool" in err and "999" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "c").exists()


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


def test_check_text_names_the_closest_pair_at_the_distance_coal_measures_between_them(capsys, machine):
    """The pair the text names beside the minimum distance is the pair of the
    JSON, and coal's own distance query between those two bodies at the
    solved pose gives that distance; no other pair of the model is closer."""
    from verne_mb.verdict.checker import Checker

    rho = ("300", "600", "500")
    _, text, _ = run(capsys, "check", *rho)
    code, out, _ = run(capsys, "check", *rho, "--json")
    data = json.loads(out)
    a, b = data["closest_pair"]
    d = data["min_distance_mm"]
    assert code == 0 and f"(closest: {a}-{b} at {d:.2f} mm)" in text
    checker = Checker(machine)
    q = checker.check([float(r) for r in rho], 0.0, "coal", margins=False).fk.q
    cm = checker.collision_model(0.0)
    assert abs(cm.distance(machine, q, a, b) - d) <= 1e-6
    assert min(cm.distance(machine, q, u, v) for u, v in cm.pairs) >= d - 1e-6


def test_number_formatting_drops_the_sign_of_a_value_that_rounds_to_zero():
    """A value that rounds to zero at the precision shown, or lies below the noise floor, prints as zero; any
    other value prints as Python formats it (sign, width, precision kept)."""
    assert num(-1e-12, ".3f") == "0.000" and num(-0.0, ".6f") == "0.000000"
    assert num(-4e-4, "10.3f") == format(0.0, "10.3f") and num(-0.0, "+.4g") == "+0"
    for x, spec in [(-6e-4, ".3f"), (-1.56e-6, ".3g"), (2.5, "+.4g"), (-12.3456, "10.3f"), (float("nan"), ".3f")]:
        assert num(x, spec) == format(x, spec)


@pytest.mark.parametrize("noise", [-7.62e-15, 2.75e-17, -5e-10, 9e-10])
def test_solver_noise_prints_as_zero_in_any_format(noise):
    """rot_y = -7.62e-15 deg on the ideal machine is zero by symmetry: it prints 0, in g and f formats alike."""
    assert num(noise, ".3g") == "0" and num(noise, ".6f") == "0.000000" and num(noise, "+.4g") == "+0"
    assert num(noise * 1e3 if abs(noise) > 1e-12 else 2e-9, ".3g") != "0"  # above the floor: printed


@pytest.mark.parametrize("argv", [("fk", "500", "500", "500"), ("check", "700", "400", "400", "--tool", "50")])
def test_text_outputs_show_zero_where_symmetry_makes_a_coordinate_zero(capsys, argv):
    """At these symmetric strokes (rho2 = rho3) the platform lies on y = 0 and does not turn about y or z; the
    solver leaves noise of either sign there (the JSON keeps it, below 1e-9), the text shows zeros."""
    code, out, _ = run(capsys, *argv, "--json")
    pose = json.loads(out)["pose"]
    assert code == 0 and max(abs(pose["y_mm"]), abs(pose["rot_y_deg"]), abs(pose["rot_z_deg"])) < 1e-9
    _, text, _ = run(capsys, *argv)
    assert "-0.000" not in text and "y = 0.000" in text
    if argv[0] == "fk":
        assert "rot_y = 0 deg" in text and "rot_z = 0 deg" in text


def test_geometric_prints_the_step_used_and_why_it_differs_from_the_one_asked(capsys, tmp_path):
    """The scan tiles (-alpha1, alpha1) with n = ceil(2 alpha1 / dalpha) equal
    cells: the text prints the step used, 2 alpha1 / n, with that n; a step
    that divides the range exactly is used as asked and printed without a note."""
    import math

    argv = ["geometric", "--tool", "0", "--dz", "40", "--no-figures", "--json"]
    code, out, _ = run(capsys, *argv, "--dalpha", "0.5", "--out", str(tmp_path / "a"))
    s = json.loads(out)
    alpha1 = s["alpha1_deg"]
    n = math.ceil(2 * alpha1 / 0.5)
    assert code == 0 and abs(s["steps"]["dalpha_deg"] - 2 * alpha1 / n) <= 1e-12
    _, text, _ = run(capsys, *argv[:-1], "--dalpha", "0.5", "--out", str(tmp_path / "a"))
    assert f"dalpha = {2 * alpha1 / n:.6g} deg (0.5 deg asked" in text and f"{n} equal cells" in text
    exact = 2 * alpha1 / 80
    _, text, _ = run(capsys, *argv[:-1], "--dalpha", repr(exact), "--out", str(tmp_path / "b"))
    assert f"dalpha = {exact:.6g} deg," in text


def test_snapshot_names_the_line_of_a_path_file_that_is_not_three_numbers(capsys, tmp_path):
    bad = tmp_path / "badpath.txt"
    bad.write_text("# rho1 rho2 rho3\n400 420 420\n410, 420, 430\nabc def\n")
    code, _, err = run_safely(capsys, ["snapshot", "--path", str(bad), "--out", str(tmp_path / "s.html")])
    assert code == 2 and "--path: line 4 of" in err and "'abc def'" in err and "usecols" not in err
    assert err.count("\n") == 1 and "Traceback" not in err


def test_geometric_without_figures_does_not_promise_figures(capsys, tmp_path):
    code, out, _ = run(capsys, "geometric", "--tool", "0", "--dz", "50", "--no-figures", "--out", str(tmp_path))
    assert code == 0 and out.splitlines()[-1].endswith("(f1, f2 files beside it)")
    assert not list(tmp_path.glob("*.png"))


def test_the_printed_time_of_sample_covers_the_volumes_and_files_too(capsys, tmp_path, monkeypatch):
    """What the user waited for: the summary's elapsed_s includes the files written after the sampling (made to
    take at least 0.5 s here, so that a total that left them out would fall short of sampling_s + 0.5 s)."""
    from verne_mb.workspace import sampling

    write_feasible = sampling.write_feasible

    def slow_write_feasible(*args, **kwargs):
        time.sleep(0.5)
        return write_feasible(*args, **kwargs)

    monkeypatch.setattr(sampling, "write_feasible", slow_write_feasible)
    code, out, _ = run(capsys, "sample", "--samples", "200", "--tool", "0", "--out", str(tmp_path), "--json")
    s = json.loads(out)
    assert code == 0 and s["sampling_s"] > 0 and s["elapsed_s"] >= s["sampling_s"] + 0.5


def test_one_module_per_command_and_nothing_else():
    """verne_mb/cli/ holds a module per command of the table, named as the command, with its parser and run."""
    import argparse
    from pathlib import Path

    names = [name for name, _ in cli.COMMANDS]
    helpers = {"__init__", "options", "output"}
    modules = {p.stem for p in Path(cli.__file__).parent.glob("*.py")} - helpers
    assert modules == {name.replace("-", "_") for name in names}
    for name in names:
        module = cli.command_module(name)
        parser = argparse.ArgumentParser()
        module.add_arguments(parser)
        assert callable(module.run)
        defaults = {a.dest: a.default for a in parser._actions}
        if "collisions" in defaults:  # coal everywhere but tolerance, whose help says why
            expected = "paper" if name == "tolerance" else "coal"
            assert defaults["collisions"] == expected, name


def test_only_the_asked_command_is_imported():
    import subprocess
    import sys

    code = (
        "import sys; from verne_mb import cli; cli.build_parser(['fk', '1', '2', '3']); "
        "print(sorted(m for m in sys.modules if m.startswith('verne_mb.cli.')))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "['verne_mb.cli.fk', 'verne_mb.cli.options', 'verne_mb.cli.output']"


def test_help_lists_every_command(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(f"    {name}" in out for name, _ in cli.COMMANDS)


@pytest.mark.parametrize("before", [True, False])
def test_profile_before_or_after_the_command_writes_a_profile_pstats_reads(capsys, tmp_path, before):
    """--profile FILE is a global option: before the command name too (its value is no command), the file a
    cProfile dump that pstats loads, naming the command's run."""
    import pstats

    path = tmp_path / "fk.prof"
    profile = ["--profile", str(path)]
    argv = [*profile, "fk", "400", "420", "420"] if before else ["fk", "400", "420", "420", *profile]
    code, out, _ = run(capsys, *argv)
    assert code == 0 and out.startswith("status     ok")
    stats = pstats.Stats(str(path))
    assert any(name == "run" and file.endswith("cli/fk.py") for file, _, name in stats.stats)


def test_a_reader_that_leaves_early_ends_any_command_quietly_with_141():
    """`verne-mb ... | head`: the reader closes its end before the answer is written; no traceback, exit 141."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "verne_mb", "fk", "400", "420", "420", "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    proc.stdout.close()  # the reader is gone before the command writes
    err = proc.stderr.read().decode()
    assert proc.wait(timeout=120) == 141, err
    assert "Traceback" not in err and "Exception ignored" not in err, err


@pytest.mark.parametrize("option", ["--model", "--controller"])
def test_a_model_file_that_is_not_text_is_named_by_its_option(tmp_path, option, capsys):
    """A binary file given as a model: exit 2, one line naming the option and the file, no "key '<file>'"."""
    binary = tmp_path / "model.toml"
    binary.write_bytes(b"\x00\xd0\xff binary")
    program = tmp_path / "p.nc"
    program.write_text("G0 X0 Y0 Z10\n")
    argv = ["program", str(program), option, str(binary)] if option == "--controller" else ["fk", "400", "420", "420"]
    if option == "--model":
        argv += ["--model", str(binary)]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"verne-mb: error: {option}: {binary}: is not UTF-8 text"), err
    assert len(err.splitlines()) == 1 and "<file>" not in err


def test_a_comparison_with_no_feasible_sample_is_refused_by_the_library():
    """The rule "nothing sampled, nothing to compare" is the library's: it names the tool lengths."""
    from verne_mb.exceptions import InputError
    from verne_mb.report import compare

    sampled = {"results": [{"tool_mm": 0.0, "feasible_samples": 12}, {"tool_mm": 900.0, "feasible_samples": 0}]}
    compare.require_feasible({"results": sampled["results"][:1]}, "paper", 20.0)  # something to compare: no error
    with pytest.raises(InputError) as err:
        compare.require_feasible(sampled, "paper", 20.0)
    assert err.value.parameters == ("tools",) and "l_u = 900 mm" in str(err.value)


def test_a_tool_tip_path_out_of_reach_names_its_row(tmp_path, capsys):
    """snapshot --tip-path: a point no strokes reach (3 m to the side) is refused, naming its row."""
    path = tmp_path / "tips.txt"
    path.write_text("0 0 1200\n3000 0 1200\n")
    out = tmp_path / "s.html"
    assert cli.main(["snapshot", "--tip-path", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "verne-mb: error: --tip-path: row 2 is out of reach", err

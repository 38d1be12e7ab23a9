"""The model file: nominal values load; every invalid file is refused with
exit status 2 and a message naming the offending key."""

from __future__ import annotations

import copy
import math
import subprocess
import sys
import tomllib

import pytest

from verne_mb import cli
from verne_mb.exceptions import ModelFileError
from verne_mb.model import params

from .conftest import write_model


def test_nominal_values_match_the_spec(nominal):
    # the nominal table of docs/model.md, written out independently
    expected = dict(
        d1=550,
        D1=250,
        r1=150,
        R1=200,
        L1=700,
        d2=-550,
        D2=-250,
        r4=400,
        R2=150,
        L2=700,
        L3=700,
        e=100,
        rho_min=0,
        rho_max=1100,
        z_hood=560,
        l_p2=100,
        l_p1=150,
        z_table=1500,
    )
    for key, value in expected.items():
        assert getattr(nominal, key) == value, key
    assert nominal.tool_lengths == (0, 50, 100, 150, 200)
    assert nominal.housings["A11"] == (-25.4, -4.1, 0.0)
    assert nominal.housings["B31"] == (-162.2, -20.9, 0.0)
    assert nominal.glk_beta_max_deg == (30.0, 29.0, 26.0, 19.8, 14.5, 0.0)
    assert "not the manufacturer" in nominal.provenance


def _raw():
    with open(params.NOMINAL_MODEL, "rb") as f:
        return tomllib.load(f)


def _set(raw, dotted, value):
    node = raw
    *head, last = dotted.split(".")
    for k in head:
        node = node[k]
    if value is _DELETE:
        del node[last]
    else:
        node[last] = value
    return raw


_DELETE = object()

BAD = [
    ("L1", _DELETE, "L1", "missing"),
    ("d1", "550", "d1", "expected a number"),
    ("L2", -700.0, "L2", "positive"),
    ("e", 0.0, "e", "positive"),
    ("r1", 250.0, "r1", "smaller than R1"),
    ("rho_min", 1100.0, "rho_min", "smaller than rho_max"),
    ("home.rho", [400.0, 420.0], "home.rho", "expected 3"),
    ("home.rho", [400.0, 420.0, 2000.0], "home.rho[2]", "outside the stroke"),
    ("housings.A11.psi", True, "housings.A11.psi", "expected a number"),
    ("housings.B22", _DELETE, "housings.B22", "missing"),
    ("glk.delta_deg", [0.0, 20.0, 10.0, 30.0, 35.0, 40.0], "glk.delta_deg", "increase"),
    ("shapes.rod_radius", -1.0, "shapes.rod_radius", "positive"),
    ("shapes.hood_x", [250.0, -250.0], "shapes.hood_x", "low < high"),
    ("collision.pairs", [["rod11", "hoood"]], "collision.pairs[0]", "unknown body 'hoood'"),
    ("collision.pairs", [["rod11", "carriage1"]], "collision.pairs[0]", "joined"),
    ("tool_lengths", [0.0, -50.0], "tool_lengths[1]", "negative"),
    ("Lx", 3.0, "Lx", "unknown key"),
    ("collision.pairs", [], "collision.pairs", "non-empty"),
    ("tool_lengths", [], "tool_lengths", "at least one"),
    ("tool_lengths", [0.0, 1e14], "tool_lengths[1]", "longer than any tool"),
    ("tool_lengths", [50.0, 50.0], "tool_lengths[1]", "duplicate"),
    ("L1", 1.0, "L1", "R1 - r1"),
    ("L1", 1e308, "L1", "out of range"),
    ("L1", float("nan"), "L1", "finite"),
    ("z_table", float("-inf"), "z_table", "finite"),
    ("r4", 2000.0, "L2", "r4 - R2"),
    ("d1", 90000.0, "d1", "cannot reach one platform"),
    ("housings.A11.psi", 1e300, "housings.A11.psi", "out of range"),
    ("home.speed", 3.0, "home.speed", "unknown key"),
    ("glk.colour", "red", "glk.colour", "unknown key"),
    ("collision.margin", 1.0, "collision.margin", "unknown key"),
    ("shapes.rod_radius", float("inf"), "shapes.rod_radius", "finite"),
    ("provenance", _DELETE, "provenance", "missing"),
    # the part program's keys (optional, but validated when given)
    ("slider_speed_max", 0.0, "slider_speed_max", "positive speed in mm/s"),
    ("slider_speed_max", "fast", "slider_speed_max", "expected a number"),
    ("slider_speed_max", float("inf"), "slider_speed_max", "finite"),
    ("rapid_feed", -12000.0, "rapid_feed", "positive speed in mm/min"),
    ("rapid_feed", 1e12, "rapid_feed", "out of range"),
    ("table.pivot", [0.0, 1550.0], "table.pivot", "expected 3"),
    ("table.pivot", [0.0, "x", 1550.0], "table.pivot[1]", "expected a number"),
    ("table.pivot", _DELETE, "table.pivot", "missing"),
    ("table.a_range", [90.0, -30.0], "table.a_range", "min < max"),
    ("table.a_range", [10.0, 90.0], "table.a_range", "contain 0"),
    ("table.a_range", [-30.0, 1e4], "table.a_range[1]", "out of range"),
    ("table.a_range", _DELETE, "table.a_range", "missing"),
    ("table.c_range", [0.0, 0.0], "table.c_range", "min < max"),
    ("table.c_range", [-180.0], "table.c_range", "expected 2"),
    ("table.speed_max", 0.0, "table.speed_max", "positive speed in deg/s"),
    ("table.speed_max", _DELETE, "table.speed_max", "missing"),
    ("table.b_range", [0.0, 1.0], "table.b_range", "unknown key"),
    ("table", 3.0, "table", "expected a table"),
]


@pytest.mark.parametrize("dotted,value,key,words", BAD, ids=[b[2] + ":" + b[3] for b in BAD])
def test_invalid_model_is_refused_naming_the_key(dotted, value, key, words):
    raw = _set(copy.deepcopy(_raw()), dotted, value)
    with pytest.raises(ModelFileError) as err:
        params.from_dict(raw, source="bad.toml")
    assert err.value.key == key
    assert f"'{key}'" in str(err.value) and words in str(err.value)


def _write(tmp_path, raw):
    return write_model(tmp_path, raw)


def test_cli_exits_2_naming_the_key_without_traceback(tmp_path):
    path = _write(tmp_path, _set(_raw(), "R1", 100.0))  # now r1 >= R1
    proc = subprocess.run(
        [sys.executable, "-m", "verne_mb", "fk", "400", "420", "420", "--model", str(path)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2
    assert "'r1'" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert proc.stdout == ""


def test_home_pose_that_does_not_assemble_is_refused(tmp_path, capsys):
    # sliders 1100 mm apart: the legs cannot all point down to one platform
    path = _write(tmp_path, _set(_raw(), "home.rho", [0.0, 1100.0, 1100.0]))
    assert cli.main(["fk", "0", "0", "0", "--model", str(path)]) == 2
    err = capsys.readouterr().err
    assert "'home.rho'" in err and "does not assemble" in err


def test_written_model_round_trips(tmp_path, nominal):
    # the test's own writer reproduces the nominal model: guards the tests above
    assert params.load(_write(tmp_path, _raw())) == nominal.__class__(
        **{**nominal.__dict__, "source": str(tmp_path / "m.toml")}
    )


@pytest.mark.parametrize(
    "content,words",
    [
        (b"", "empty"),
        (b"  \n# only a comment\n", "empty"),
        (b"d1 = 550.0 # \xff\xfe\n", "not UTF-8"),
        (b"d1 = = 3\n", "not valid TOML"),
    ],
)
def test_a_file_that_is_not_a_model_file_is_refused_saying_why(tmp_path, content, words):
    path = tmp_path / "m.toml"
    path.write_bytes(content)
    with pytest.raises(ModelFileError) as err:
        params.load(path)
    assert words in str(err.value) and "\n" not in str(err.value)


def test_a_directory_is_refused_as_a_directory(tmp_path):
    with pytest.raises(ModelFileError) as err:
        params.load(tmp_path)
    assert "is a directory" in str(err.value)


def test_a_geometry_that_misses_the_home_pose_blames_the_home_pose_and_lists_the_geometry(tmp_path, capsys):
    """L1 = 60 mm passes the triangle inequalities (>= R1 - r1) but cannot
    reach the platform at the home sliders: one line naming home.rho and the
    geometry keys, and no numpy warning on stderr."""
    path = _write(tmp_path, _set(_raw(), "L1", 60.0))
    assert cli.main(["fk", "400", "420", "420", "--model", str(path)]) == 2
    err = capsys.readouterr().err
    assert "'home.rho'" in err and "L1" in err and len(err.strip().splitlines()) == 1


def test_the_nominal_model_is_the_ideal_machine_and_its_accessors_agree(nominal):
    # without a [deviations] table the as-built accessors are the ideal geometry, exactly
    assert not nominal.deviated and not nominal.deviations.declared and nominal.ideal() is nominal
    for rod in params.RODS:
        x, y = nominal.base_joint_xy(rod)
        assert list(nominal.base_joint_built(rod, 250.0)) == [x, y, 250.0]
        assert list(nominal.platform_joint_built(rod)) == list(nominal.platform_joint(rod))
        assert nominal.rod_length_built(rod) == nominal.rod_length(rod)
    for i in (1, 2, 3):
        assert list(nominal.guideway_axis(i)) == [0.0, 0.0, 1.0]


def test_a_guideway_tilt_turns_the_slider_axis_by_rx_then_ry(nominal):
    raw = _raw()
    raw["deviations"] = {"guideway2": [3.0, 4.0]}
    p = params.from_dict(raw)
    a, b = math.radians(3.0), math.radians(4.0)
    # Rx(a) Ry(b) e_z written out by hand
    assert p.guideway_axis(2) == pytest.approx([math.sin(b), -math.sin(a) * math.cos(b), math.cos(a) * math.cos(b)])
    assert p.guideway_axis(1).tolist() == [0.0, 0.0, 1.0] and p.deviated
    assert p.deviations.as_dict() == {"guideway2": [3.0, 4.0]}


def test_the_nominal_model_gives_the_part_programs_designed_speeds_and_table(nominal):
    # models/verne.toml gives every key of the part-program check (designed values, docs/model.md)
    assert nominal.slider_speed_max == 250.0 and nominal.slider_speed_max >= 100.0
    assert nominal.rapid_feed == 12000.0
    t = nominal.table
    assert t.pivot_mm == (0.0, 0.0, 1550.0) and t.a_range_deg == (-30.0, 90.0)
    assert t.c_range_deg is None and t.speed_max_deg_s == 90.0
    # the pivot on the table's axis, under its upper face (z down), inside the slab
    assert nominal.z_table < t.pivot_mm[2] < nominal.z_table + nominal.shapes["table_thickness"]
    assert t.pivot_mm[:2] == tuple(sum(nominal.shapes[k]) / 2 for k in ("table_x", "table_y"))


def test_a_model_without_the_part_program_keys_loads_as_before(nominal):
    """Every new key is optional: without them the model is the same machine,
    with the speeds and the table absent (None)."""
    raw = _raw()
    for key in ("slider_speed_max", "rapid_feed", "table"):
        del raw[key]
    p = params.from_dict(raw, source=nominal.source)
    assert (p.slider_speed_max, p.rapid_feed, p.table) == (None, None, None)
    same = {f: getattr(nominal, f) for f in nominal.__dataclass_fields__ if f not in ("raw", "table")}
    same.update(slider_speed_max=None, rapid_feed=None)
    assert {f: getattr(p, f) for f in same} == same


def test_a_c_range_is_read_when_given():
    raw = _raw()
    raw["table"]["c_range"] = [-200.0, 200.0]
    assert params.from_dict(raw).table.c_range_deg == (-200.0, 200.0)

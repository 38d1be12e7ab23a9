"""The generated URDF and closures: in sync with the model file, loadable by
another URDF engine (yourdfpy), whose open-chain frame placements agree with
Pinocchio's."""

from __future__ import annotations

import re

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy

from verne_mb.model import numbers, params, urdf
from verne_mb.model.machine import Machine, parse_closures

#: Compares text, files or README examples: CI runs these again under another OPENBLAS_CORETYPE.
pytestmark = pytest.mark.crossmachine

MODELS = params.NOMINAL_MODEL.parent
#: Every committed model file with its generated URDF and closures: the
#: nominal machine and a machine as built (a [deviations] table).
COMMITTED = [params.NOMINAL_MODEL, MODELS / "examples" / "verne_as_built.toml"]


@pytest.mark.parametrize("model", COMMITTED, ids=lambda p: p.stem)
def test_committed_files_equal_the_generator_output(model):
    p = params.load(model)
    urdf_path, closures_path = urdf.output_paths(model)
    assert numbers.same_text(urdf_path.read_text(), urdf.urdf_text(p, urdf_path.stem))
    assert closures_path.read_text() == urdf.closures_text(p, urdf_path.name)


@pytest.mark.parametrize("model", COMMITTED, ids=lambda p: p.stem)
def test_build_model_check_says_the_committed_files_are_up_to_date(model, capsys):
    from verne_mb import cli

    assert cli.main(["build-model", "--check", "--model", str(model)]) == 0
    assert capsys.readouterr().out.strip() == "up to date"


def test_closures_file_declares_six_ball_joints_and_three_sliders():
    actuated, closures = parse_closures((MODELS / "verne.closures.toml").read_text())
    assert actuated == ("rho1", "rho2", "rho3")
    assert [(c.frame1, c.frame2, c.type) for c in closures] == [(f"rod{r}_tip", f"B{r}", "3D") for r in params.RODS]


def test_loading_the_files_gives_the_same_model_as_generating(nominal):
    a = Machine.from_params(nominal)
    b = Machine.from_files(nominal, MODELS / "verne.urdf", MODELS / "verne.closures.toml")
    assert a.model == b.model


@pytest.fixture(scope="module", params=COMMITTED, ids=lambda p: p.stem)
def model_and_yourdf(request):
    u = yourdfpy.URDF.load(str(urdf.output_paths(request.param)[0]), load_meshes=False)
    assert u.validate(), u.errors
    return params.load(request.param), u


def test_yourdfpy_loads_and_validates(model_and_yourdf):
    _, yourdf = model_and_yourdf
    assert set(yourdf.actuated_joint_names) >= {"rho1", "A11_delta", "A32_beta", "platform"}


def test_open_chain_frames_agree_with_pinocchio(model_and_yourdf):
    model, yourdf = model_and_yourdf
    m = Machine.from_params(model)
    rng = np.random.default_rng(7)
    # floating: not in update_cfg; the table's joints are not in the parallel module's q (locked at 0)
    names = [n for n in yourdf.actuated_joint_names if n != "platform" and n not in urdf.TABLE_JOINTS]
    worst = 0.0
    for _ in range(50):
        cfg = {n: rng.uniform(0.0, 1.1) if n.startswith("rho") else rng.uniform(-0.8, 0.8) for n in names}
        yourdf.update_cfg(cfg)
        q = pin.neutral(m.model)
        for n, v in cfg.items():
            q[m.model.idx_qs[m.model.getJointId(n)]] = v
        pin.framesForwardKinematics(m.model, m.data, q)
        for rod in params.RODS:
            for frame in (f"rod{rod}", f"rod{rod}_tip", f"A{rod}_cross"):
                T = yourdf.get_transform(frame, "world")
                oMf = m.data.oMf[m.model.getFrameId(frame)]
                worst = max(worst, np.abs(T[:3, 3] - oMf.translation).max(), np.abs(T[:3, :3] - oMf.rotation).max())
    assert worst <= 1e-9
    # platform attachment frames relative to the platform (the floating joint left out)
    for rod in params.RODS:
        T = yourdf.get_transform(f"B{rod}", "platform")
        f = m.model.frames[m.model.getFrameId(f"B{rod}")]
        assert np.abs(T[:3, 3] - f.placement.translation).max() <= 1e-12
        assert np.abs(T[:3, :3] - f.placement.rotation).max() <= 1e-12


def test_geometry_is_written_at_the_stated_resolution_and_noise_below_it_as_zero(nominal):
    """Lengths in m at 1e-12: the joint A11 at (550, 150, 0) mm reads 0.55 0.15 0, not 0.55000000000000004."""
    text = urdf.urdf_text(nominal)
    assert 'xyz="0.55 0.15 0"' in text
    geometry = " ".join(re.findall(r'(?:xyz|rpy|radius|length|size)="([^"]*)"', text))
    for token in geometry.split():
        assert "e" not in token.lower() and len(token.partition(".")[2]) <= numbers.DECIMALS, token
    assert "-0 " not in text and '"-0"' not in text


# -- the complete URDF: geometry and inertia, loaded by every tool -------------------------------------------

#: Links that carry a body's shape in the committed URDF (the tool's only when a length is asked).
SHAPED_LINKS = {f"slider{i}" for i in (1, 2, 3)} | {f"rod{r}" for r in params.RODS}
SHAPED_LINKS |= {"platform", "spindle", "hood", "table", "guideway1", "guideway2", "guideway3"}


def _toml(model):
    import tomllib

    with open(model, "rb") as f:
        return tomllib.load(f)


@pytest.mark.parametrize("model", COMMITTED, ids=lambda p: p.stem)
def test_pinocchio_reads_every_body_from_the_urdf_file_itself(model):
    """Model, collision and visual models straight from the file: every shaped
    link has its elements (a rod: cylinder and two end spheres, none dropped
    as a rejected capsule would be), the bodies add frames but no joint."""
    path = str(urdf.output_paths(model)[0])
    m = pin.buildModelFromUrdf(path)
    # 3 sliders, 12 universal-joint angles, the platform's free flyer (7 q, 6 v), and the table's
    # A (revolute) and C (continuous: cos, sin in Pinocchio's q): the bodies add frames but no joint
    assert (m.nq, m.nv, m.njoints) == (22 + 1 + 2, 21 + 2, 17 + 2)
    assert [m.names[j] for j in (17, 18)] == ["table_A", "table_C"] and m.idx_qs[17] == 22  # after the module's
    # the multibody model of the parallel module holds the table at A = C = 0: its q is without them
    locked = Machine.from_files(params.load(model), path, urdf.output_paths(model)[1]).model
    assert (locked.nq, locked.nv, locked.njoints) == (22, 21, 17)
    for kind in (pin.GeometryType.COLLISION, pin.GeometryType.VISUAL):
        g = pin.buildGeomFromUrdf(m, path, kind)
        links = [m.frames[o.parentFrame].name for o in g.geometryObjects]
        assert set(links) == SHAPED_LINKS
        for link in SHAPED_LINKS:
            assert links.count(link) == (3 if link.startswith("rod") else 1), link


def test_the_collision_boxes_span_the_model_files_intervals(nominal):
    """At the neutral configuration the hood, table, guideway-1 and platform
    boxes read back from the URDF span the intervals written in the model
    file (mm), corner to corner."""
    raw = _toml(params.NOMINAL_MODEL)
    s = raw["shapes"]
    path = str(urdf.output_paths(params.NOMINAL_MODEL)[0])
    m = pin.buildModelFromUrdf(path)
    g = pin.buildGeomFromUrdf(m, path, pin.GeometryType.COLLISION)
    gd = pin.GeometryData(g)
    pin.updateGeometryPlacements(m, m.createData(), g, gd, pin.neutral(m))
    span = {}
    for k, o in enumerate(g.geometryObjects):
        if hasattr(o.geometry, "halfSide"):
            M = gd.oMg[k]
            corners = (
                np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * o.geometry.halfSide
            )
            world = corners @ M.rotation.T + M.translation
            span[m.frames[o.parentFrame].name] = np.c_[world.min(axis=0), world.max(axis=0)] * 1e3
    gap, depth, margin = s["guideway_gap"], s["guideway_depth"], s["guideway_margin_y"]
    expected = {
        "hood": [s["hood_x"], s["hood_y"], [raw["z_hood"] - s["hood_thickness"], raw["z_hood"]]],
        "table": [s["table_x"], s["table_y"], [raw["z_table"], raw["z_table"] + s["table_thickness"]]],
        "guideway1": [
            [raw["d1"] + gap, raw["d1"] + gap + depth],
            [-raw["r1"] - margin, raw["r1"] + margin],
            s["guideway_z"],
        ],
        "platform": [s["platform_x"], s["platform_y"], [-raw["l_p2"], 0.0]],
    }
    for link, box in expected.items():
        assert span[link] == pytest.approx(np.array(box, dtype=float), abs=1e-9), link


@pytest.mark.parametrize("model", COMMITTED, ids=lambda p: p.stem)
def test_mujoco_loads_the_urdf_as_generated_with_its_bodies_and_nominal_masses(model):
    """MuJoCo's own URDF importer takes the file unchanged: every link kept
    as a body (not fused), the platform on a free joint, and the masses of
    solid shapes of the model file's density (a rod: a cylinder of length L
    and two half spheres; a box: its volume), the cross links the stated
    minimum."""
    mujoco = pytest.importorskip("mujoco")
    from verne_mb.model import bodies

    path = urdf.output_paths(model)[0]
    mj = mujoco.MjModel.from_xml_path(str(path))
    names = {mj.body(i).name for i in range(mj.nbody)}
    assert SHAPED_LINKS | {f"rod{r}_tip" for r in params.RODS} | {f"B{r}" for r in params.RODS} | {"tool"} <= names
    # the module's 22 coordinates (21 velocities) and the table's two hinges
    assert mj.jnt("platform").type == mujoco.mjtJoint.mjJNT_FREE and mj.nq == 22 + 2 and mj.nv == 21 + 2
    assert mj.jnt("table_A").type == mj.jnt("table_C").type == mujoco.mjtJoint.mjJNT_HINGE
    raw, p = _toml(model), params.load(model)
    s, rho = raw["shapes"], raw["shapes"]["density"]
    r = s["rod_radius"] * 1e-3
    for rod in params.RODS:
        L = p.rod_length_built(rod) * 1e-3
        assert mj.body(f"rod{rod}").mass[0] == pytest.approx(rho * np.pi * r * r * (L + 4.0 * r / 3.0), rel=1e-12)
        assert mj.body(f"A{rod}_cross").mass[0] == pytest.approx(bodies.MIN_MASS, rel=1e-12)
    hood = (s["hood_x"][1] - s["hood_x"][0]) * (s["hood_y"][1] - s["hood_y"][0]) * s["hood_thickness"] * 1e-9
    assert mj.body("hood").mass[0] == pytest.approx(rho * hood, rel=1e-12)


@pytest.mark.parametrize("model", COMMITTED, ids=lambda p: p.stem)
def test_check_urdf_parses_the_committed_urdf(model):
    """urdfdom's own checker (installed with pin, by cmeel-urdfdom) reads the file and finds its tree."""
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    # pin's own dependency cmeel-urdfdom installs check_urdf beside the Python that runs the tests
    check_urdf = shutil.which("check_urdf", path=str(Path(sys.executable).parent))
    assert check_urdf is not None, "check_urdf missing beside python: pin's dependency cmeel-urdfdom is not installed"
    out = subprocess.run([check_urdf, str(urdf.output_paths(model)[0])], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "Successfully Parsed XML" in out.stdout and "root Link: world" in out.stdout


def test_yourdfpy_scene_shows_every_body(nominal):
    """yourdfpy builds its trimesh scene from the visual elements: every body
    is drawn, and the scene reaches from the guideways' top (guideway_z[0])
    to the table's underside (z_table + table_thickness), in metres."""
    u = yourdfpy.URDF.load(str(urdf.output_paths(params.NOMINAL_MODEL)[0]), build_scene_graph=True, load_meshes=True)
    drawn = set(u.scene.geometry)
    for body in {b for pair in nominal.collision_pairs for b in pair} - {"tool"}:
        assert f"{body}_visual" in drawn, body
    lo, hi = u.scene.bounds
    raw = _toml(params.NOMINAL_MODEL)
    assert lo[2] == pytest.approx(raw["shapes"]["guideway_z"][0] * 1e-3, abs=1e-9)
    assert hi[2] == pytest.approx((raw["z_table"] + raw["shapes"]["table_thickness"]) * 1e-3, abs=1e-9)


def test_a_bad_density_exits_2_naming_the_key(tmp_path, capsys, nominal):
    import copy

    from verne_mb import cli

    from .conftest import write_model

    raw = copy.deepcopy(nominal.raw)
    raw["shapes"]["density"] = -1.0
    path = write_model(tmp_path, raw)
    assert cli.main(["fk", "400", "420", "420", "--model", str(path)]) == 2
    err = capsys.readouterr().err
    assert "'shapes.density'" in err and len(err.strip().splitlines()) == 1


# -- the tilting table's joints -----------------------------------------------------------------------------


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.mark.parametrize("model", COMMITTED, ids=lambda p: p.stem)
def test_the_urdf_turns_the_table_as_the_model_defines(model):
    """yourdfpy (another URDF engine) reads the table's joints: A revolute
    about x at the pivot with the a_range limits, C continuous about z; at
    (A, C) a corner of the table's box stands at pivot + Rx(A) Rz(C) (p - pivot),
    the rotation built here by hand."""
    p = params.load(model)
    u = yourdfpy.URDF.load(str(urdf.output_paths(model)[0]), load_meshes=False)
    a_joint, c_joint = u.joint_map["table_A"], u.joint_map["table_C"]
    assert a_joint.type == "revolute" and list(a_joint.axis) == [1, 0, 0]
    assert (a_joint.limit.lower, a_joint.limit.upper) == pytest.approx(np.radians(p.table.a_range_deg), abs=1e-12)
    assert c_joint.type == "continuous" and list(c_joint.axis) == [0, 0, 1] and p.table.c_range_deg is None
    pivot = np.array(p.table.pivot_mm) * 1e-3
    s = p.shapes
    corner = np.array([s["table_x"][1], s["table_y"][0], p.z_table]) * 1e-3  # a corner of the upper face
    u.update_cfg({"table_A": 0.0, "table_C": 0.0})
    level = u.get_transform("table", "world")
    for a_deg, c_deg in ((0.0, 0.0), (30.0, 0.0), (0.0, 45.0), (-20.0, 130.0), (90.0, -60.0)):
        u.update_cfg({"table_A": np.radians(a_deg), "table_C": np.radians(c_deg)})
        # the corner rides on link `table`: from the level table to the turned one
        turned = (u.get_transform("table", "world") @ np.linalg.inv(level) @ np.r_[corner, 1.0])[:3]
        expected = pivot + _rx(np.radians(a_deg)) @ _rz(np.radians(c_deg)) @ (corner - pivot)
        assert turned == pytest.approx(expected, abs=1e-12), (a_deg, c_deg)


def test_a_model_without_a_table_keeps_a_fixed_table(nominal):
    """Without [table] the URDF is the one of before: the table's box on a
    fixed link at its centre, no table joint."""
    import dataclasses

    text = urdf.urdf_text(dataclasses.replace(nominal, table=None))
    assert "table_A" not in text and "table_C" not in text
    assert '<joint name="table_fixed" type="fixed">' in text and 'xyz="0 0 1.55"' in text

"""The machine as built: the ``[deviations]`` table of the model file.

Validation names every bad key; the generated URDF places every joint where
the formulas of docs/model.md put it (``A_ij(rho) = A_ij(0) + rho_i u_i``,
``B_ij = P + R b_ij``, ``|B_ij - A_ij| = L_ij``), computed here from the
model file's numbers; an all-zero table is the nominal machine, bit for bit;
errors in a parallelogram turn the platform about y and z, errors elsewhere
do not; the model's own inverse kinematics equals the closed form on the
ideal machine and inverts the forward kinematics on a deviated one; the
guideway and carriage shapes follow a tilted guideway.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import tomllib

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy

from verne_mb import cli
from verne_mb.exceptions import ModelFileError
from verne_mb.kinematics import analytic, closure, inverse
from verne_mb.model import numbers, params, urdf
from verne_mb.model.machine import Machine
from verne_mb.verdict import collision

from .as_built import RODS, FromFile, rx, ry, rz
from .conftest import random_working_poses, write_model

EXAMPLE = params.NOMINAL_MODEL.parent / "examples" / "verne_as_built.toml"
HOME = (400.0, 420.0, 420.0)


def _raw():
    with open(params.NOMINAL_MODEL, "rb") as f:
        return tomllib.load(f)


def _with(deviations: dict | None, source: str | None = None) -> params.Params:
    raw = _raw()
    if deviations is not None:
        raw["deviations"] = deviations
    return params.from_dict(raw, source=source)


@pytest.fixture(scope="module")
def example():
    return params.load(EXAMPLE)


@pytest.fixture(scope="module")
def built(example):
    return closure.build(example)


# -- validation -------------------------------------------------------------------

BAD = [
    ({"A13": [0.0, 0.0, 0.0]}, "deviations.A13", "unknown key"),
    ({"A11": [10.5, 0.0, 0.0]}, "deviations.A11[0]", "implausible"),
    ({"A11": [0.0, 0.0, float("nan")]}, "deviations.A11[2]", "finite"),
    ({"B21": [0.0, float("inf"), 0.0]}, "deviations.B21[1]", "finite"),
    ({"B32": [0.0, 0.0, -10.01]}, "deviations.B32[2]", "implausible"),
    ({"A12": [0.1, 0.2]}, "deviations.A12", "3 numbers"),
    ({"B11": "0.1"}, "deviations.B11", "list of numbers"),
    ({"L22": 10.5}, "deviations.L22", "implausible"),
    ({"L31": True}, "deviations.L31", "number"),
    ({"L12": [0.1]}, "deviations.L12", "number"),
    ({"guideway1": [5.5, 0.0]}, "deviations.guideway1[0]", "implausible"),
    ({"guideway3": [0.0, -6.0]}, "deviations.guideway3[1]", "implausible"),
    ({"guideway2": [0.1]}, "deviations.guideway2", "2 numbers"),
    ({"guideway2": [0.1, "a"]}, "deviations.guideway2[1]", "number"),
]


@pytest.mark.parametrize("dev,key,words", BAD, ids=[b[1] + ":" + b[2] for b in BAD])
def test_a_bad_deviation_is_refused_naming_its_key(dev, key, words):
    with pytest.raises(ModelFileError) as err:
        _with(dev, source="bad.toml")
    assert err.value.key == key
    assert f"'{key}'" in str(err.value) and words in str(err.value)


def test_a_deviations_value_that_is_not_a_table_is_refused():
    raw = _raw()
    raw["deviations"] = 3.0
    with pytest.raises(ModelFileError) as err:
        params.from_dict(raw)
    assert err.value.key == "deviations" and "table" in str(err.value)


def test_offsets_at_the_plausibility_bound_are_accepted():
    p = _with({"A11": [10.0, -10.0, 10.0], "L32": -10.0, "guideway2": [5.0, -5.0]})
    assert p.deviated and p.rod_length_built("32") == p.L3 - 10.0


def test_the_cli_exits_2_with_one_line_naming_the_deviation_key(tmp_path):
    raw = _raw()
    raw["deviations"] = {"guideway2": [0.0, 7.0]}
    path = write_model(tmp_path, raw)
    proc = subprocess.run(
        [sys.executable, "-m", "verne_mb", "ik", "0", "0", "1000", "--model", str(path)], capture_output=True, text=True
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert "'deviations.guideway2[1]'" in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_ideal_drops_the_deviations_and_keeps_everything_else(example, nominal):
    ideal = example.ideal()
    assert example.deviated and not ideal.deviated and not ideal.deviations.declared
    assert "deviations" not in ideal.raw
    for rod in RODS:
        assert np.array_equal(ideal.base_joint_built(rod), nominal.base_joint_built(rod))
        assert np.array_equal(ideal.platform_joint_built(rod), nominal.platform_joint_built(rod))
        assert ideal.rod_length_built(rod) == nominal.rod_length_built(rod)
    # the ideal accessors (closed forms, geometric method) ignore the deviations
    for rod in RODS:
        assert example.base_joint_xy(rod) == nominal.base_joint_xy(rod)
        assert np.array_equal(example.platform_joint(rod), nominal.platform_joint(rod))
        assert example.rod_length(rod) == nominal.rod_length(rod)


# -- the generated URDF -------------------------------------------------------------


def test_urdf_frames_of_a_deviated_file_are_the_formulas_of_the_model_file():
    truth = FromFile(EXAMPLE)
    u = yourdfpy.URDF.load(str(EXAMPLE.with_suffix(".urdf")), load_meshes=False)
    assert u.validate(), u.errors
    rng = np.random.default_rng(12)
    worst_A = worst_rot = 0.0
    for _ in range(20):
        rho = rng.uniform(0.0, 1100.0, 3)
        u.update_cfg({f"rho{i}": rho[i - 1] * 1e-3 for i in (1, 2, 3)})  # universal joints at 0
        for rod in RODS:
            T = u.get_transform(f"A{rod}_cross", "world")
            worst_A = max(worst_A, np.abs(T[:3, 3] * 1e3 - truth.A(rod, rho)).max())
            # the base housing keeps its world orientation wherever the slider is
            worst_rot = max(worst_rot, np.abs(T[:3, :3] - truth.housing("A" + rod)).max())
    assert worst_A <= 1e-9 and worst_rot <= 1e-12
    for rod in RODS:
        tip = u.get_transform(f"rod{rod}_tip", f"rod{rod}")
        assert tip[:3, 3] * 1e3 == pytest.approx([0.0, 0.0, truth.L[rod]], abs=1e-12)
        B = u.get_transform(f"B{rod}", "platform")
        assert np.abs(B[:3, 3] * 1e3 - truth.b[rod]).max() <= 1e-12
        assert np.abs(B[:3, :3] - truth.housing("B" + rod)).max() <= 1e-12


def test_the_machine_reads_the_tilted_guideways_and_places_the_base_joints_on_them(built):
    truth = FromFile(EXAMPLE)
    rho = np.array([123.0, 456.0, 789.0])
    A = built.base_joints(rho * 1e-3) * 1e3
    for k, rod in enumerate(RODS):
        assert np.abs(A[k] - truth.A(rod, rho)).max() <= 1e-9
    for i in (1, 2, 3):
        # the URDF writes the axis at the model files' resolution (a component to 1e-12)
        assert np.abs(built.guideway_axes[i - 1] - truth.u[i]).max() <= numbers.RESOLUTION / 2 + 1e-16
    # and the open chain of Pinocchio puts the joints there too
    q = built.with_rho(built.neutral(), rho * 1e-3)
    pin.forwardKinematics(built.model, built.data, q)
    for k, rod in enumerate(RODS):
        assert np.abs(built.data.oMi[built.base_joint_ids[k]].translation * 1e3 - truth.A(rod, rho)).max() <= 1e-9


def test_aimed_rods_point_from_the_built_base_joints_at_the_platform_joints(built):
    # aim_rods must use A_ij(rho) on the tilted guideway, not a vertical one
    rho = np.array([400.0, 420.0, 420.0]) * 1e-3
    P, R = np.array([-0.03, 0.001, 1.0155]), rx(0.004)
    q = built.aim_rods(rho, P, R)
    built.residual(q)
    truth = FromFile(EXAMPLE)
    for k, rod in enumerate(RODS):
        B = P * 1e3 + R @ truth.b[rod]
        w = built.rod_vectors()[k]
        d = B - truth.A(rod, rho * 1e3)
        assert np.linalg.norm(np.cross(w / np.linalg.norm(w), d / np.linalg.norm(d))) <= 1e-12


def test_rods_keep_their_built_lengths_at_solved_poses(built):
    truth = FromFile(EXAMPLE)
    _, _, _, _, rhos = random_working_poses(built.params.ideal(), 40, seed=5)
    solved = 0
    for rho in rhos:
        res = closure.solve(built, rho)
        if not res.ok:
            continue
        solved += 1
        P = res.pose
        R = rz(math.radians(P.rot_z_deg)) @ ry(math.radians(P.rot_y_deg)) @ rx(math.radians(P.alpha_deg))
        for rod in RODS:
            B = np.array([P.x_mm, P.y_mm, P.z_mm]) + R @ truth.b[rod]
            assert np.linalg.norm(B - truth.A(rod, rho)) == pytest.approx(truth.L[rod], abs=1e-6)
    assert solved >= 35


# -- zero deviations are the nominal machine ------------------------------------------


@pytest.mark.parametrize("table", [{}, {"A11": [0.0, 0.0, 0.0], "L22": 0.0, "guideway3": [0.0, 0.0]}])
def test_zero_deviations_give_the_nominal_urdf_and_solves_bit_for_bit(table, nominal, machine, tmp_path):
    raw = _raw()
    raw["deviations"] = table
    zero = params.load(write_model(tmp_path, raw, "verne.toml"))
    assert zero.deviations.declared and not zero.deviated
    assert urdf.urdf_text(zero, "verne") == urdf.urdf_text(nominal, "verne")
    assert urdf.closures_text(zero, "verne.urdf") == urdf.closures_text(nominal, "verne.urdf")
    m0 = closure.build(zero)
    for rho in (HOME, (100.0, 700.0, 300.0), (900.0, 800.0, 850.0), (0.0, 1100.0, 1100.0)):
        a, b = closure.solve(m0, rho, sigma=True).as_dict(), closure.solve(machine, rho, sigma=True).as_dict()
        assert a == b
    for pt in ((0.0, 0.0, 1000.0), (100.0, -150.0, 1200.0)):
        assert inverse.solve(m0, pt).rho_mm == inverse.solve(machine, pt).rho_mm
    c0, c1 = collision.build(m0, 100.0), collision.build(machine, 100.0)
    for g0, g1 in zip(c0.geom_model.geometryObjects, c1.geom_model.geometryObjects):
        assert g0.name == g1.name and g0.placement == g1.placement and g0.parentJoint == g1.parentJoint


# -- what the errors do: parasitic rotations --------------------------------------------


def _home_pose(deviations):
    return closure.solve(closure.build(_with(deviations)), HOME).pose


def test_the_example_machine_turns_about_y_and_z_by_a_plausible_amount(built):
    # tenths of a mm across a parallelogram of e = 100 mm: a few milliradians
    pose = closure.solve(built, HOME).pose
    for angle in (pose.rot_y_deg, pose.rot_z_deg):
        assert 1e-3 <= abs(angle) <= 1.0


def test_a_rod_length_error_in_a_parallelogram_turns_the_platform_by_about_dL_over_e(nominal):
    # Legs II and III are parallelograms of width e: one rod dL longer than
    # its partner can only be absorbed by turning the platform by about dL / e.
    pose = _home_pose({"L22": 0.1})
    turned = math.hypot(pose.rot_y_deg, pose.rot_z_deg)
    scale = math.degrees(0.1 / nominal.e)
    assert 0.3 * scale <= turned <= 3.0 * scale
    # small errors act linearly: twice the error, twice the rotation
    double = _home_pose({"L22": 0.2})
    assert double.rot_y_deg == pytest.approx(2 * pose.rot_y_deg, rel=0.01)
    assert double.rot_z_deg == pytest.approx(2 * pose.rot_z_deg, rel=0.01)


def test_the_mirror_error_in_the_other_parallelogram_mirrors_the_rotation():
    # the machine is symmetric about the xz plane (leg II <-> leg III): under
    # y -> -y a rotation about y keeps its sign, rotations about z and x flip
    a, b = _home_pose({"L22": 0.1}), _home_pose({"L32": 0.1})
    assert b.rot_y_deg == pytest.approx(a.rot_y_deg, rel=1e-6)
    assert b.rot_z_deg == pytest.approx(-a.rot_z_deg, rel=1e-6)
    assert b.alpha_deg == pytest.approx(-a.alpha_deg, rel=1e-6)
    assert b.y_mm == pytest.approx(-a.y_mm, abs=1e-9)


@pytest.mark.parametrize(
    "deviations", [{"L11": 0.1}, {"A11": [0.1, 0.0, 0.0]}, {"B12": [0.0, 0.2, 0.0]}, {"guideway2": [0.05, 0.0]}]
)
def test_errors_that_keep_the_parallelograms_cause_no_rotation_about_y_or_z(deviations):
    # leg I only couples alpha; a tilted guideway moves both rods of its
    # parallelogram alike: the parallelograms still block rotations about y, z
    pose = _home_pose(deviations)
    assert abs(pose.rot_y_deg) <= 1e-9 and abs(pose.rot_z_deg) <= 1e-9


# -- the model's own inverse kinematics --------------------------------------------------


def test_on_the_nominal_machine_the_inverse_equals_the_closed_form(machine, nominal):
    x, y, z, _, rho = random_working_poses(nominal, 500, seed=31)
    P = np.c_[x, y, z]
    got, ok = inverse.strokes_of_points(machine, P)
    assert ok.all() and np.abs(got - rho).max() <= 1e-6
    # from a poor start (the seed of a point 20-30 mm away) Newton must find it too
    q0, valid = inverse.seeds(machine, P + np.array([20.0, -20.0, 30.0]))
    worst, solved = 0.0, 0
    for n in np.flatnonzero(valid)[:100]:
        res = inverse.solve(machine, P[n], q0=q0[n], walk=False)
        assert res.ok and res.iterations >= 1
        assert res.point_error_mm <= inverse.POINT_TOL_MM and res.residual_m <= closure.TOL
        worst, solved = max(worst, np.abs(np.array(res.rho_mm) - rho[n]).max()), solved + 1
    assert solved >= 90 and worst <= 1e-6


def test_inverse_then_forward_kinematics_gives_the_point_back_on_a_deviated_machine(built):
    x, y, z, _, _ = random_working_poses(built.params.ideal(), 60, seed=32)
    P = np.c_[x, y, z]
    rho, ok = inverse.strokes_of_points(built, P)
    assert ok.sum() >= 55
    for n in np.flatnonzero(ok):
        res = closure.solve(built, rho[n])
        assert res.ok
        assert math.dist((res.pose.x_mm, res.pose.y_mm, res.pose.z_mm), P[n]) <= 1e-6
    # the ideal strokes do not reach the point on the machine as built
    _, _, _, _, ideal_rho = random_working_poses(built.params.ideal(), 60, seed=32)
    assert np.abs(rho[ok] - ideal_rho[ok]).max() > 0.1


def test_the_inverse_of_a_tool_tip_puts_the_tool_tip_there(built):
    d_pu = built.params.l_p1 + 100.0
    x, y, z, alpha, _ = random_working_poses(built.params.ideal(), 20, seed=33)
    U = np.stack(analytic.tool_tip(x, y, z, alpha, d_pu), axis=-1)
    rho, ok = inverse.strokes_of_points(built, U, d_pu_mm=d_pu)
    assert ok.sum() >= 18
    for n in np.flatnonzero(ok):
        res = closure.solve(built, rho[n])
        P, R = built.platform_placement(res.q)
        tip = (P + R @ np.array([0.0, 0.0, d_pu * 1e-3])) * 1e3
        assert np.abs(tip - U[n]).max() <= 1e-6


def test_points_out_of_reach_are_unreachable_and_far_strokes_out_of_stroke(built):
    far = inverse.solve(built, (2000.0, 0.0, 1000.0))
    assert far.status == "unreachable" and far.rho_mm is None
    deep = inverse.solve(built, (0.0, 0.0, 3000.0))
    assert deep.status == "out_of_stroke" and max(deep.rho_mm) > built.params.rho_max
    assert inverse.solve(built, (math.nan, 0.0, 1000.0)).status == "unreachable"


def test_ik_on_a_deviated_model_is_the_models_own(capsys):
    assert cli.main(["ik", "0", "0", "1000", "--model", str(EXAMPLE), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "ok" and out["multibody_error_mm"] <= 1e-6
    assert out["pose"]["x_mm"] == pytest.approx(0.0, abs=1e-9) and abs(out["pose"]["rot_z_deg"]) > 1e-3
    # the ideal machine needs other strokes for the same point
    ideal_rho, _, _ = analytic.ik(0.0, 0.0, 1000.0, params.load(EXAMPLE))
    assert np.abs(np.array(out["rho_mm"]) - ideal_rho).max() > 0.1


# -- collision shapes -------------------------------------------------------------------


def test_guideway_and_carriage_boxes_follow_a_tilted_guideway(nominal):
    tilted = _with({"guideway1": [2.0, -3.0]})
    m = closure.build(tilted)
    cm = collision.build(m, 0.0)
    gm, gd = cm.geom_model, cm.geom_data
    turn = rx(math.radians(2.0)) @ ry(math.radians(-3.0))
    u = turn @ np.array([0.0, 0.0, 1.0])
    placements = []
    for rho1 in (200.0, 900.0):
        res = closure.solve(m, (rho1, 420.0, 420.0))
        assert res.ok
        pin.updateGeometryPlacements(m.model, m.data, gm, gd, res.q)
        guide = gd.oMg[gm.getGeometryId("guideway1")]
        carriage = gd.oMg[gm.getGeometryId("carriage1")]
        placements.append((rho1, guide.copy(), carriage.copy()))
        # both boxes turned so that their z axis is the slider axis u_1
        assert np.abs(guide.rotation - turn).max() <= 1e-12
        assert np.abs(carriage.rotation - turn).max() <= 1e-12
    (r_a, g_a, c_a), (r_b, g_b, c_b) = placements
    # the guideway stays put; the carriage slides along u_1 by the stroke difference
    assert g_a == g_b
    assert np.abs((c_b.translation - c_a.translation) - (r_b - r_a) * 1e-3 * u).max() <= 1e-12
    # seen from the guideway, the carriage moves along its z axis only: it stays against the face
    rel = g_a.rotation.T @ (c_a.translation - g_a.translation)
    rel_b = g_b.rotation.T @ (c_b.translation - g_b.translation)
    assert np.abs((rel_b - rel)[:2]).max() <= 1e-12
    # and the untilted sliders keep the axis-aligned boxes of the nominal machine
    c0 = collision.build(closure.build(nominal), 0.0).geom_model
    for name in ("guideway2", "guideway3", "carriage2", "carriage3"):
        assert (
            gm.geometryObjects[gm.getGeometryId(name)].placement == c0.geometryObjects[c0.getGeometryId(name)].placement
        )


def test_rod_capsules_have_the_built_rod_lengths(built):
    cm = collision.build(built, 0.0)
    truth = FromFile(EXAMPLE)
    for rod in RODS:
        g = cm.geom_model.geometryObjects[cm.geom_model.getGeometryId(f"rod{rod}")]
        assert 2.0 * g.geometry.halfLength * 1e3 == pytest.approx(truth.L[rod], abs=1e-9)


def test_a_deviated_file_loads_from_its_committed_urdf_as_from_the_generator(example):
    a = Machine.from_params(example)
    b = Machine.from_files(example, EXAMPLE.with_suffix(".urdf"), EXAMPLE.with_suffix(".closures.toml"))
    assert b.model.name == "verne_as_built"
    b.model.name = a.model.name  # the robot is named after its file
    assert a.model == b.model


def test_a_point_beyond_the_ideal_reach_is_found_by_the_walk_from_home(built):
    # the machine as built reaches a little beyond the ideal one; there the
    # closed form has no seed and the walk from home must find the strokes
    p = built.params
    xs = np.arange(300.0, 320.0, 0.5)
    _, _, valid = analytic.ik(xs, 100.0, 1000.0, p)
    edge = xs[valid][-1]
    found = []
    for x in np.arange(edge + 0.5, edge + 3.0, 0.5):
        res = inverse.solve(built, (x, 100.0, 1000.0))
        if res.ok:
            assert res.seed == "walk"
            fk = closure.solve(built, res.rho_mm)
            assert fk.ok and math.dist((fk.pose.x_mm, fk.pose.y_mm, fk.pose.z_mm), (x, 100.0, 1000.0)) <= 1e-6
            found.append(x)
        else:
            assert res.status in ("unreachable", "not_converged")
    assert found

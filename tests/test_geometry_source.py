"""One geometry source: the coal model and the viewer read the URDF's elements, and the verdicts did not move.

The fixture ``tests/fixtures/verdicts.json`` holds the verdicts of a fixed,
seeded set of slider triples computed with the collision shapes built by
hand in ``verne_mb/verdict/collision.py``, before they were read from the
URDF (the commit is in its ``provenance``; the script that made it is
``tests/fixtures/record_verdicts.py``).
"""

from __future__ import annotations

import json
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin
import pytest

from verne_mb import ties
from verne_mb.kinematics import closure
from verne_mb.model import params, urdf
from verne_mb.verdict import collision
from verne_mb.verdict.checker import Checker

#: Compares text, files or README examples: CI runs these again under another OPENBLAS_CORETYPE.
pytestmark = pytest.mark.crossmachine

FIXTURE = Path(__file__).parent / "fixtures" / "verdicts.json"
ROOT = Path(__file__).parent.parent


@pytest.fixture(scope="module")
def recorded():
    return json.loads(FIXTURE.read_text())


def test_the_fixture_names_the_commit_and_the_script_that_produced_it(recorded):
    prov = recorded["provenance"]
    assert len(prov["commit"]) == 40 and int(prov["commit"], 16) >= 0 and prov["package_tree_clean"]
    assert (ROOT / prov["script"]).is_file()


@pytest.mark.parametrize("machine_name", ["nominal", "as_built"])
def test_verdicts_from_the_urdf_shapes_equal_those_of_the_hand_built_shapes(recorded, machine_name):
    """Every verdict of the fixture (status, failing constraints, colliding
    pairs, closest pair and its distance to 1e-6 mm) is reproduced with the
    coal model read from the URDF's collision elements, on the nominal
    machine and on the machine as built (tilted guideways)."""
    rec = recorded["machines"][machine_name]
    checker = Checker(closure.build(params.load(ROOT / rec["model"])))
    cases = rec["cases"]
    assert sum(1 for c in cases if c.get("collisions")) > 20  # the fixture can fail on collisions
    for c in cases:
        v = checker.check(tuple(c["rho_mm"]), c["tool_mm"], c["collisions_model"])
        where = (c["rho_mm"], c["tool_mm"], c["collisions_model"])
        assert v.fk.status == c["status"], where
        assert list(v.violations) == c["violations"], where
        if c["collisions_model"] == "coal":
            assert sorted(list(p) for p in v.collisions) == c["collisions"], where
            if c["min_distance_mm"] is None:
                assert not np.isfinite(v.min_distance_mm), where
            else:
                assert v.min_distance_mm == pytest.approx(c["min_distance_mm"], abs=2e-6), where
                if abs(c["min_distance_mm"]) < 1e-9:
                    continue  # touching: every pair at zero ties
                # the closest pair is compared where it is unique by more than the tie tolerance; where
                # symmetric pairs tie, the recorded one must be among them and the rule names the first by name
                cm = checker.collision_model(c["tool_mm"])
                d = {pair: cm.distance(checker.machine, v.fk.q, *pair) for pair in cm.pairs}
                tied = sorted(pair for pair, dist in d.items() if dist - min(d.values()) <= ties.DISTANCE_TIE_MM)
                assert tuple(c["closest_pair"]) in tied and v.closest_pair == tied[0], where


def test_each_coal_object_is_the_urdf_collision_elements_of_its_body(machine):
    """The coal objects are read off the URDF: a rod's cylinder and end
    spheres make its capsule (same radius, segment ends on the sphere
    centres), every other body is its one element, with Pinocchio's
    placement of that element."""
    xml = urdf.urdf_text(machine.params, tool_mm=100.0)
    raw = pin.buildGeomFromUrdfString(machine.model, xml, pin.GeometryType.COLLISION)
    cm = collision.build(machine, 100.0)
    raw_names = [o.name for o in raw.geometryObjects]
    for g in cm.geom_model.geometryObjects:
        link = "slider" + g.name[-1] if g.name.startswith("carriage") else g.name
        parts = [raw.geometryObjects[k] for k, n in enumerate(raw_names) if n.rsplit("_", 1)[0] == link]
        if g.name.startswith("rod"):
            assert isinstance(g.geometry, coal.Capsule) and len(parts) == 3
            cyl = next(o for o in parts if isinstance(o.geometry, coal.Cylinder))
            assert g.placement == cyl.placement and g.geometry.radius == cyl.geometry.radius
            ends = sorted(o.placement.translation[2] - cyl.placement.translation[2] for o in parts if o is not cyl)
            assert ends == pytest.approx([-g.geometry.halfLength, g.geometry.halfLength], abs=1e-15)
        else:
            assert len(parts) == 1 and g.placement == parts[0].placement
            assert type(g.geometry) is type(parts[0].geometry)
    assert sorted(g.name for g in cm.geom_model.geometryObjects) == sorted(
        {n for p in machine.params.collision_pairs for n in p}
    )


def test_the_tool_shape_has_the_length_asked_at_run_time(machine):
    """The tool cylinder, read from the URDF generated for the tool length,
    reaches from the spindle nose (l_p1 below P) to l_p1 + l_u."""
    p = machine.params
    for tool in (30.0, 150.0):
        cm = collision.build(machine, tool)
        g = cm.geom_model.geometryObjects[cm.geom_model.getGeometryId("tool")]
        z = g.placement.translation[2] * 1e3
        assert (z - g.geometry.halfLength * 1e3, z + g.geometry.halfLength * 1e3) == pytest.approx(
            (p.l_p1, p.l_p1 + tool), abs=1e-9
        )
        assert g.parentJoint == machine.platform_joint
    assert "tool" not in [g.name for g in collision.build(machine, 0.0).geom_model.geometryObjects]


def test_load_hands_out_model_closures_and_geometry_in_one_call():
    """verne_mb.load(): the closures hold at q0 as Pinocchio's own constraint
    calc measures them, the collision model names the model file's bodies
    and checks its pairs, the visual model holds the URDF's visual elements."""
    import verne_mb

    robot = verne_mb.load(tool_mm=50.0)
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, robot.q0)
    for c in robot.constraints:
        cd = c.createData()
        c.calc(robot.model, data, cd)
        assert np.linalg.norm(cd.constraint_position_error) <= 1e-10
    names = {g.name for g in robot.collision_model.geometryObjects}
    assert names == {b for pair in robot.machine.params.collision_pairs for b in pair}
    assert len(robot.collision_model.collisionPairs) == len(robot.machine.params.collision_pairs)
    assert len(robot.visual_model.geometryObjects) == 6 * 3 + 11  # rods: cylinder and two spheres


def test_importing_verne_mb_loads_no_engine():
    import subprocess
    import sys

    code = "import sys, verne_mb; print(any(m.split('.')[0] in ('pinocchio', 'coal', 'numpy') for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert out.stdout.strip() == "False", out.stderr

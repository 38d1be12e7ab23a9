"""The per-pose verdict: every constraint named, all failures listed; the
paper's interference inequalities against the coal shapes."""

from __future__ import annotations

import copy
import json
import math

import coal
import numpy as np
import pytest

from verne_mb import cli
from verne_mb.kinematics import analytic, closure
from verne_mb.model import params
from verne_mb.verdict.checker import Checker, solve_batch

TOOL = 100.0


@pytest.fixture(scope="module")
def checker(machine):
    return Checker(machine)


def _task_space_samples(p, n, seed, solvable_only=True):
    """Slider triples of random P positions over a box larger than the
    workspace (every constraint fails somewhere in it), with their pose
    (alpha in radians). ``solvable_only``: keep the triples within the band
    outside the stroke where the verdict still solves and shows the pose."""
    rng = np.random.default_rng(seed)
    x, y, z = rng.uniform(-380, 380, n), rng.uniform(-380, 380, n), rng.uniform(450, 1600, n)
    rho, alpha_deg, ok = analytic.ik(x, y, z, p)
    if solvable_only:
        band = closure.STROKE_MARGIN * (p.rho_max - p.rho_min)
        with np.errstate(invalid="ignore"):
            ok &= np.all((rho >= p.rho_min - band) & (rho <= p.rho_max + band), axis=1)
    return x[ok], y[ok], z[ok], np.radians(alpha_deg[ok]), rho[ok]


def _GLK(delta, beta):
    d = np.abs(delta)
    return (d <= 40) & (np.abs(beta) <= np.interp(d, [0, 10, 20, 30, 35, 40], [30, 29, 26, 19.8, 14.5, 0]))


def _Rot(axis, a):
    c, s = math.cos(a), math.sin(a)
    return {
        "x": np.array([[1, 0, 0], [0, c, -s], [0, s, c]]),
        "y": np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]]),
        "z": np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]),
    }[axis]


def _expected_paper_violations(p, x, y, z, alpha, rho, tool):
    """The constraints of docs/constraints.md written out from the closed-form pose."""
    out = []
    if not np.all((rho >= p.rho_min) & (rho <= p.rho_max)):
        out.append("stroke")
    if not math.cos(alpha) > p.r1 / p.R1:
        out.append("leg1_singularity")
    A = analytic.base_joints(rho, p)
    B = analytic.platform_joints(x, y, z, alpha, p)
    base_ok, plat_ok = True, True
    for k, rod in enumerate(("11", "12", "21", "22", "31", "32")):
        H = [np.radians(a) for a in p.housings["A" + rod]]
        u = (_Rot("y", H[0]) @ _Rot("x", H[1]) @ _Rot("z", H[2])).T @ (B[k] - A[k])
        L = p.rod_length(rod)
        base_ok &= bool(_GLK(math.degrees(math.atan2(u[0], u[2])), -math.degrees(math.asin(u[1] / L))))
        H = [np.radians(a) for a in p.housings["B" + rod]]
        w = (_Rot("x", alpha) @ _Rot("y", H[0]) @ _Rot("x", H[1]) @ _Rot("z", H[2])).T @ (A[k] - B[k])
        plat_ok &= bool(_GLK(math.degrees(math.atan2(w[0], w[2])), -math.degrees(math.asin(w[1] / L))))
    if not base_ok:
        out.append("glk_base")
    if not plat_ok:
        out.append("glk_platform")
    if not (x + p.D1 - p.d1 < 0 and x + p.D2 - p.d2 > 0):  # Eq. 7
        out.append("slider_leg")
    if not z > p.z_hood + p.l_p2 * math.cos(alpha):  # Eq. 9b
        out.append("hood")
    if not z + (p.l_p1 + tool) * math.cos(alpha) < p.z_table:  # Eq. 9a
        out.append("table")
    return out


def test_paper_verdict_equals_the_written_out_formulas_pose_by_pose(checker, nominal):
    samples = _task_space_samples(nominal, 1500, seed=31, solvable_only=False)
    seen = set()
    margin = closure.STROKE_MARGIN * (nominal.rho_max - nominal.rho_min)
    solvable = (nominal.rho_min - margin, nominal.rho_max + margin)  # judged, with its pose shown
    beyond = 0
    for x, y, z, alpha, rho in zip(*samples):
        v = checker.check(rho, TOOL, "paper", margins=False)
        if not np.all((rho >= solvable[0]) & (rho <= solvable[1])):  # far outside: refused unsolved
            assert v.fk.status == "out_of_stroke" and not v.computed and "stroke" in v.violations
            beyond += 1
            continue
        assert v.computed, (rho, v.fk.status)
        expected = _expected_paper_violations(nominal, x, y, z, alpha, rho, TOOL)
        assert v.violations == expected, (x, y, z)
        seen.update(expected)
        if not v.violations:
            assert v.feasible
    # the sample box is wide enough that these constraints all show up
    assert beyond > 0
    assert {"stroke", "glk_base", "glk_platform", "slider_leg", "hood", "table"} <= seen


def _first_with_only(checker, samples, name, model):
    for rho in samples[-1]:
        v = checker.check(rho, TOOL, model, margins=False)
        if v.violations == [name]:
            return v
    return None


@pytest.mark.parametrize(
    "name,model",
    [
        ("stroke", "paper"),
        ("glk_base", "paper"),
        ("glk_platform", "paper"),
        ("slider_leg", "paper"),
        ("hood", "paper"),
        ("table", "paper"),
        ("glk_base", "coal"),
        ("collision", "coal"),
    ],
)
def test_a_pose_violating_exactly_one_constraint_is_reported_by_that_name(checker, nominal, name, model):
    # (no coal pose within 10% of the stroke outside it violates the stroke alone: there the
    # real shapes always collide or a joint leaves its limit; 3000 random triples found none)
    v = _first_with_only(checker, _task_space_samples(nominal, 4000, seed=32), name, model)
    assert v is not None, f"no pose with only {name} in the sample"
    assert not v.feasible and v.as_dict()["violations"] == [name]


def test_every_margin_is_negative_exactly_where_its_constraint_fails(checker, nominal):
    """A constraint's margin (its signed distance to the boundary) and its
    verdict are two readings of one rule: the GLK margins are distances to
    the limit polygon, the coal margin is coal's signed distance against
    coal's collision test, the stroke margin is read off the sliders."""
    samples = _task_space_samples(nominal, 400, seed=35)
    seen = {}
    for model in ("paper", "coal"):
        for rho in samples[-1]:
            v = checker.check(rho, TOOL, model)
            assert v.computed
            for name, (value, unit) in v.margins.items():
                assert unit in ("mm", "deg")
                if abs(value) > 1e-6:
                    assert (value < 0) == (name in v.violations), (name, value, v.violations)
                    seen.setdefault(name, set()).add(value < 0)
    # every constraint with a margin was seen on both sides of its boundary (leg I's singularity lies
    # beyond the working mode on the nominal machine: only its inside)
    names_with_margin = {n for n, sides in seen.items() if sides == {True, False}}
    assert {"stroke", "glk_base", "glk_platform", "slider_leg", "hood", "table", "collision"} <= names_with_margin
    assert seen["leg1_singularity"] == {False}


def test_the_registry_orders_every_report_and_each_name_is_defined_once():
    from verne_mb.verdict import constraints

    names = [c.name for c in constraints.REGISTRY]
    assert len(names) == len(set(names))
    assert constraints.constraint_names("paper") == (
        "stroke",
        "assembly",
        "leg1_singularity",
        "glk_base",
        "glk_platform",
        "slider_leg",
        "hood",
        "table",
    )
    assert constraints.constraint_names("coal") == (
        "stroke",
        "assembly",
        "leg1_singularity",
        "glk_base",
        "glk_platform",
        "collision",
    )
    for c in constraints.REGISTRY:
        assert constraints.by_name(c.name) is c and c.meaning


def test_assembly_alone(checker):
    v = checker.check((0.0, 1100.0, 1100.0), TOOL, "coal")
    assert v.violations == ["assembly"] and not v.computed and v.as_dict()["pose"] is None


def test_leg1_singularity_alone_in_a_relaxed_variant(nominal):
    """Beyond Eq. 14 (k = R1 cos a - r1 < 0) the working mode needs
    |y| |k| > R1^2 sin^2 a (from Eq. 15): out of reach on the nominal machine,
    whose singular tilt arccos(r1 / R1) = 41.4 deg also lies beyond the
    working mode's 30 deg bound on the platform's rotation. A variant with a
    narrow leg I (R1 = 20, r1 = 18.5: singular at 22.3 deg), d1 moved out,
    joint limits and hood/table relaxed reaches alpha = 26 deg with every rod
    down; leg1_singularity is then the one name reported, its margin the
    distance to the singular tilt."""
    raw = copy.deepcopy(nominal.raw)
    raw["glk"] = {"name": "wide", "delta_deg": [0.0, 89.0], "beta_max_deg": [89.0, 89.0]}
    raw.update(z_hood=-5000.0, z_table=50000.0, R1=20.0, r1=18.5, d1=932.0)
    p = params.from_dict(raw)
    machine = closure.build(p)
    alpha, y, z = math.radians(26.0), 200.0, 1000.0
    k = p.R1 * math.cos(alpha) - p.r1
    m = p.R1**2 + p.r1**2 - 2 * p.R1 * p.r1 * math.cos(alpha)
    w = -y * k / (p.R1 * math.sin(alpha))  # z - rho1, Eq. 15
    assert k < 0 and abs(y) * abs(k) > p.R1**2 * math.sin(alpha) ** 2 and w > 0
    x = p.d1 - p.D1 - math.sqrt(p.L1**2 - m - y**2 - w**2)  # the closure of leg I
    rho = analytic.rho_of_pose(x, y, z, alpha, p)
    assert rho[0] == pytest.approx(z - w)
    seed = machine.aim_rods(rho * 1e-3, np.array([x, y, z]) * 1e-3, _Rot("x", alpha))
    v = Checker(machine).check(rho, 0.0, "paper", q0=seed)
    assert v.computed and v.fk.working_mode and v.fk.pose.alpha_deg == pytest.approx(26.0)
    assert v.violations == ["leg1_singularity"]
    singular_tilt = math.degrees(math.acos(p.r1 / p.R1))
    assert v.margins["leg1_singularity"] == (pytest.approx(singular_tilt - 26.0, abs=1e-9), "deg")


def test_paper_and_coal_agree_on_hood_and_table_at_alpha_zero(checker, nominal, machine):
    """At alpha = 0 (y = 0) with the paper's inequalities holding by a margin,
    coal sees no platform, spindle or tool touching hood or table, and the
    platform-to-hood distance is the analytic z_P - l_p2 - z_hood."""
    p = nominal
    cm = checker.collision_model(TOOL)
    d_pu = p.l_p1 + TOOL
    for x in (-120.0, -30.0, 80.0):
        for z in (p.z_hood + p.l_p2 + 5.0, 900.0, p.z_table - d_pu - 5.0):
            rho, alpha_deg, ok = analytic.ik(x, 0.0, z, p)
            assert ok and alpha_deg == 0.0
            paper = checker.check(rho, TOOL, "paper")
            coal = checker.check(rho, TOOL, "coal")
            assert "hood" not in paper.violations and "table" not in paper.violations
            touching = {pair for pair in coal.collisions if {"hood", "table"} & set(pair)}
            assert not {pr for pr in touching if {"platform", "spindle", "tool"} & set(pr)}
            assert cm.distance(machine, coal.fk.q, "platform", "hood") == pytest.approx(z - p.l_p2 - p.z_hood, abs=1e-6)
            assert cm.distance(machine, coal.fk.q, "tool", "table") == pytest.approx(p.z_table - z - d_pu, abs=1e-6)
            # the registry's margins of Eq. 9a/9b are these coal distances at alpha = 0
            assert paper.margins["hood"] == (
                pytest.approx(cm.distance(machine, coal.fk.q, "platform", "hood"), abs=1e-6),
                "mm",
            )
            assert paper.margins["table"] == (
                pytest.approx(cm.distance(machine, coal.fk.q, "tool", "table"), abs=1e-6),
                "mm",
            )


def test_tilted_platform_corner_rises_into_the_hood_where_the_paper_sees_none(checker, nominal, machine):
    """Eq. 9b checks the platform centre line (l_p2 cos alpha); the box's
    corner at |y| = 120 rises a further 120 sin|alpha|. Between the two the
    paper finds no hood violation but coal finds the platform in the hood,
    by exactly the corner's rise less the paper's margin."""
    p = nominal
    half_y = p.shapes["platform_y"][1]
    cm = checker.collision_model(TOOL)
    found = 0
    for y in (60.0, 90.0, 120.0):  # the raised corner stays under the hood (|y| + 120 <= 250)
        _, alpha_deg, _ = analytic.ik(0.0, y, 900.0, p)  # alpha depends on (x, y) only
        alpha = math.radians(alpha_deg)
        rise = half_y * abs(math.sin(alpha))
        for margin in (0.25 * rise, 0.5 * rise, 0.9 * rise):
            z = p.z_hood + p.l_p2 * math.cos(alpha) + margin  # the paper's bound, plus a margin
            rho, alpha_z, ok = analytic.ik(0.0, y, z, p)
            assert ok and alpha_z == pytest.approx(alpha_deg)
            paper = checker.check(rho, TOOL, "paper")
            coal = checker.check(rho, TOOL, "coal")
            assert "hood" not in paper.violations
            assert ("platform", "hood") in coal.collisions
            assert cm.distance(machine, coal.fk.q, "platform", "hood") == pytest.approx(margin - rise, abs=1e-6)
            found += 1
    assert found == 9


@pytest.mark.parametrize(
    "edit,key",
    [
        (("shapes", "rod_radius", -12.0), "shapes.rod_radius"),
        (("collision", "pairs", [["rod11", "bogus"]]), "collision.pairs[0]"),
    ],
)
def test_bad_shapes_and_pairs_exit_2_naming_the_key(tmp_path, capsys, nominal, edit, key):
    from .test_params import _write

    raw = copy.deepcopy(nominal.raw)
    raw[edit[0]][edit[1]] = edit[2]
    path = _write(tmp_path, raw)
    assert cli.main(["check", "400", "420", "420", "--model", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"'{key}'" in err and len(err.strip().splitlines()) == 1
    if key.startswith("collision"):
        assert "bogus" in err


def test_negative_tool_exits_2(capsys):
    assert cli.main(["check", "400", "420", "420", "--tool", "-5"]) == 2
    assert "--tool" in capsys.readouterr().err


def test_check_json_has_the_interface_fields(capsys):
    assert cli.main(["check", "400", "420", "420", "--tool", "50", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert {
        "status",
        "feasible",
        "violations",
        "pose",
        "tool_tip_mm",
        "joints",
        "collisions",
        "min_distance_mm",
    } <= set(data)
    assert set(data["joints"]) == {f"{s}{r}" for s in "AB" for r in params.RODS}
    assert data["feasible"] is True and data["min_distance_mm"] > 0
    P = data["pose"]
    alpha = math.radians(P["alpha_deg"])
    d_pu = params.load().l_p1 + 50.0
    assert data["tool_tip_mm"] == pytest.approx(
        [P["x_mm"], P["y_mm"] - d_pu * math.sin(alpha), P["z_mm"] + d_pu * math.cos(alpha)], abs=1e-9
    )


def test_check_that_cannot_assemble_exits_1(capsys):
    assert cli.main(["check", "0", "1100", "1100", "--json"]) == 1
    data = json.loads(capsys.readouterr().out)
    assert data["violations"] == ["assembly"] and data["feasible"] is False


@pytest.mark.parametrize("model", ["paper", "coal"])
def test_batched_verdicts_equal_one_at_a_time(checker, model):
    """check_batch (closed-form seeds, vectorised readings, batched coal)
    gives the verdicts, poses and joint angles of check, sample by sample,
    over the whole stroke box and beyond (unassemblable and out-of-stroke
    triples included)."""
    rng = np.random.default_rng(44)
    rho = rng.uniform(-30, 1130, (300, 3))
    bv = checker.check_batch(rho, TOOL, model)
    assert bv.state.closed.sum() > 100 and (~bv.state.closed).sum() > 20
    for n, r in enumerate(rho):
        v = checker.check(r, TOOL, model, margins=False)
        assert bv.violations(n) == v.violations
        assert bool(bv.state.closed[n]) == v.computed
        if v.computed:
            P = v.fk.pose
            pose = [P.x_mm, P.y_mm, P.z_mm, P.alpha_deg, P.rot_y_deg, P.rot_z_deg]
            assert np.abs(bv.state.pose[n] - pose).max() <= 1e-6
            assert np.abs(bv.state.joints[n] - v.joints[:, :2]).max() <= 1e-9
            assert np.abs(bv.state.margins[n] - v.joints[:, 2]).max() <= 1e-9
            assert np.abs(bv.tool_tip[n] - v.tool_tip_mm).max() <= 1e-6
            assert bv.state.serial_margin[n] == pytest.approx(v.serial_margin_deg, abs=1e-9)


def test_batched_collisions_do_not_depend_on_the_order_of_the_batch(checker, machine):
    """A deep penetration (the spindle inside the table at rho = 745, 995,
    965) among 2000 neighbours, from free space into the table: the batched coal
    verdicts, forward and reversed, equal the one-at-a-time ones (coal's
    cached GJK guess made them order-dependent)."""
    side, below = np.arange(-60.0, 70.0, 20.0), np.arange(-400.0, 70.0, 10.0)  # from free space into the table
    rho = np.stack(np.meshgrid(745.0 + side, 995.0 + side, 965.0 + below, indexing="ij"), -1).reshape(-1, 3)
    rho = rho[np.all(rho <= machine.params.rho_max, axis=1)][:2000]
    assert np.any(np.all(rho == [745.0, 995.0, 965.0], axis=1))
    state = solve_batch(checker, rho)
    Q = state.q[state.closed]
    cm = checker.collision_model(0.0)
    forward = cm.any_collision_batch(machine, Q)
    backward = cm.any_collision_batch(machine, Q[::-1])[::-1]
    one_by_one = np.array([bool(cm.colliding_pairs(machine, q)) for q in Q])
    assert forward.any() and not forward.all()
    assert np.array_equal(forward, backward) and np.array_equal(forward, one_by_one)


@pytest.mark.parametrize("tool_mm", [0.0, TOOL, 200.0])
def test_the_broad_phase_skips_no_colliding_pair(checker, machine, tool_mm):
    """The batched coal verdict goes through a broad phase (boxes first) and
    stops at a configuration's first hit; over 3000 poses of the whole
    stroke range, about a third of them colliding, it is the verdict of every
    pair of the model checked one by one (Pinocchio's computeCollisions)."""
    rho = np.random.default_rng(46).uniform(-20, 1120, (3000, 3))
    state = solve_batch(checker, rho)
    Q = state.q[state.closed]
    cm = checker.collision_model(tool_mm)
    batched = cm.any_collision_batch(machine, Q)
    one_by_one = np.array([bool(cm.colliding_pairs(machine, q)) for q in Q])
    assert len(Q) > 1000 and 0.1 < one_by_one.mean() < 0.9
    assert np.array_equal(batched, one_by_one)


def test_one_pass_over_every_pair_equals_tool_free_pairs_plus_tool_pairs(checker, machine):
    """A batch judged first with a tool is checked in one pass over every
    pair; judged first without, in two (the tool-free bodies, then the
    tool's pairs). In every order of the tool lengths asked for (a tool
    first, the tool-free bodies in between, a tool asked for again), each
    pose gets the verdict of every pair of the tool's model checked one by
    one."""
    rho = np.random.default_rng(47).uniform(-20, 1120, (1500, 3))
    state = solve_batch(checker, rho)
    closed = state.closed
    expected = {}
    for t in (0.0, TOOL, 200.0):
        cm = checker.collision_model(t)
        expected[t] = np.zeros(len(rho), dtype=bool)
        expected[t][closed] = [bool(cm.colliding_pairs(machine, q)) for q in state.q[closed]]
        assert 0.1 < expected[t][closed].mean() < 0.9
    for order in ((TOOL, 0.0, TOOL, 200.0), (0.0, TOOL, 200.0, TOOL), (200.0, TOOL)):
        fresh = solve_batch(checker, rho)
        for t in order:
            assert np.array_equal(checker.collision_hits(fresh, t), expected[t]), (order, t)


@pytest.mark.parametrize("model", ["coal", "paper"])
def test_feasibility_alone_is_the_full_verdicts_feasibility(checker, model):
    """Asked for feasibility only, the verdict judges coal last and only
    where every other constraint holds; each pose is feasible exactly when
    the full verdict (every constraint judged everywhere) finds it so, with
    and without ignored constraints, on the level and on a turned table."""
    from verne_mb.verdict.checker import feasible_batch, judge_batch

    rho = np.random.default_rng(48).uniform(-20, 1120, (1500, 3))
    state = solve_batch(checker, rho)
    for ignore, table in (((), None), (("glk_base",), None), ((), (20.0, 45.0))):
        bv = judge_batch(checker, state, TOOL, model, table)
        keep = [k for k, n in enumerate(bv.names) if n not in ignore]
        full = state.closed & ~bv.violated[:, keep].any(axis=1)
        assert 0.05 < full.mean() < 0.95
        assert np.array_equal(feasible_batch(checker, state, TOOL, model, ignore, table), full)


def test_coal_collide_agrees_with_coal_distance_pair_by_pair(checker, machine):
    """Two coal queries, one question: a pair collides exactly where its
    signed distance is negative. (coal 3.0.3 without the contact asked for
    missed a spindle 49 mm deep in the table, at rho = 865, 725, 815.)"""
    import pinocchio as pin

    rng = np.random.default_rng(45)
    rho = np.vstack([[865.0, 725.0, 815.0], rng.uniform(0, 1100, (500, 3))])
    state = solve_batch(checker, rho)
    cm = checker.collision_model(TOOL)
    checked = 0
    for q in state.q[state.closed]:
        pin.computeCollisions(machine.model, machine.data, cm.geom_model, cm.geom_data, q, False)
        pin.computeDistances(cm.geom_model, cm.geom_data)
        for k in range(len(cm.pairs)):
            d = cm.geom_data.distanceResults[k].min_distance
            if abs(d) > 1e-6:
                assert cm.geom_data.collisionResults[k].isCollision() == (d < 0), (cm.pairs[k], d)
                checked += 1
    assert checked > 10000
    v = checker.check((865.0, 725.0, 815.0), 0.0, "coal")
    assert ("spindle", "table") in v.collisions


# -- the verdict under a tilted table (issue 23: Eq. 9a as the table stands at A, C) ------------------------


def _turned_face(p, a_deg, c_deg):
    """The table's upper face at A, C, built here by hand: a point on it and its downward normal (mm, z down).

    A point q of the level table stands at pivot + Rx(A) Rz(C) (q - pivot) (docs/model.md).
    """
    M = _Rot("x", math.radians(a_deg)) @ _Rot("z", math.radians(c_deg))
    pivot = np.array(p.table.pivot_mm)
    return pivot + M @ (np.array([0.0, 0.0, p.z_table]) - pivot), M @ np.array([0.0, 0.0, 1.0])


def _low_pose(p, y, clearance):
    """Sliders of a pose whose tool tip (tool TOOL) hangs about ``clearance`` mm above the level table, near x = 0."""
    rho, _, ok = analytic.ik(0.0, y, p.z_table - clearance - p.l_p1 - TOOL, p)
    assert ok
    return tuple(rho)


@pytest.mark.parametrize("a_deg,c_deg", [(30.0, 0.0), (-30.0, 0.0), (20.0, 75.0), (0.0, 140.0), (60.0, -200.0)])
def test_the_table_constraint_follows_the_turned_face(checker, nominal, a_deg, c_deg):
    """Paper model: the tool tip's height above the table's upper face as it
    stands at A, C, measured along the face's normal, against the face built
    by hand (a rotation written out here, not the code's transform); the
    constraint fails exactly where that height is not positive."""
    p = nominal
    for y, clearance in ((-150.0, 60.0), (-200.0, 20.0), (150.0, 40.0)):
        rho = _low_pose(p, y, clearance)
        v = checker.check(rho, TOOL, "paper", table_deg=(a_deg, c_deg))
        level = checker.check(rho, TOOL, "paper")
        pose = v.fk.pose
        a = math.radians(pose.alpha_deg)
        d_pu = p.l_p1 + TOOL
        U = np.array([pose.x_mm, pose.y_mm - d_pu * math.sin(a), pose.z_mm + d_pu * math.cos(a)])  # Eq. 17
        f, n = _turned_face(p, a_deg, c_deg)
        height = float(n @ (f - U))  # > 0: the tip on the upper side of the face (z down)
        assert v.margins["table"][0] == pytest.approx(height, abs=1e-9), (y, clearance)
        assert ("table" in v.violations) == (height <= 0.0)
        # every other constraint does not see the table
        assert [c for c in v.violations if c != "table"] == [c for c in level.violations if c != "table"]
    if c_deg and not a_deg:  # C alone turns the table in its own plane: the face does not move
        assert v.margins["table"][0] == pytest.approx(level.margins["table"][0], abs=1e-9)


def test_a_tilt_that_raises_the_face_under_the_tool_makes_the_table_fail(checker, nominal):
    """The tool tip 60 mm above the level table at y = -165 mm: tilting A by
    +30 deg raises that side of the table (z down) by more than 60 mm, and
    -30 deg lowers it."""
    rho = _low_pose(nominal, -150.0, 60.0)
    assert "table" not in checker.check(rho, TOOL, "paper").violations
    assert "table" in checker.check(rho, TOOL, "paper", table_deg=(30.0, 0.0)).violations
    assert "table" not in checker.check(rho, TOOL, "paper", table_deg=(-30.0, 0.0)).violations


def _rim_height(p, v, a_deg, c_deg):
    """Height (mm) of the tool's lowest rim point above the turned face: the tool's end a disc of radius
    tool_radius centred on U, its axis the platform z axis; its lowest rim point lies r sin(angle of the
    axis to the face normal) nearer than the centre (hand geometry, the face far from the table's edges)."""
    f, n = _turned_face(p, a_deg, c_deg)
    w = _Rot("x", math.radians(v.fk.pose.alpha_deg)) @ np.array([0.0, 0.0, 1.0])  # R = Rx(alpha)
    r = p.shapes["tool_radius"]
    return float(n @ (f - v.tool_tip_mm)) - r * math.sqrt(max(0.0, 1.0 - float(n @ w) ** 2))


@pytest.mark.parametrize(
    "y,clearance,a_deg,hit_level,hit_turned",
    [(-150.0, 60.0, 30.0, False, True), (-150.0, -5.0, -30.0, True, False)],
    ids=["clear-then-hit", "hit-then-clear"],
)
def test_the_tables_collision_body_turns_with_the_table(
    checker, nominal, machine, y, clearance, a_deg, hit_level, hit_turned
):
    """Coal model: the table's box turns about the pivot. A tool tip clear of
    the level table hits the face tilted up under it, one dug into the level
    table clears when the table tilts away; the coal distance of the tool to
    the turned table is the hand-computed height of the tool's rim above the
    turned face."""
    p = nominal
    rho = _low_pose(p, y, clearance)
    level = checker.check(rho, TOOL, "coal")
    turned = checker.check(rho, TOOL, "coal", table_deg=(a_deg, 0.0))
    assert (("tool", "table") in level.collisions) == hit_level
    assert (("tool", "table") in turned.collisions) == hit_turned
    assert ("collision" in turned.violations) == bool(turned.collisions)
    cm = checker.collision_model(TOOL)
    for v, ang in ((level, 0.0), (turned, a_deg)):
        d = cm.distance(machine, v.fk.q, "tool", "table", (ang, 0.0))
        if d > 0.0:  # apart: coal's GJK distance, converged to its tolerance (gjk_tolerance 1e-6 m = 1e-3 mm)
            assert d == pytest.approx(_rim_height(p, v, ang, 0.0), abs=coal.DistanceRequest().gjk_tolerance * 1e3), ang
        else:
            assert _rim_height(p, v, ang, 0.0) < 0.0
    assert turned.table_deg == (a_deg, 0.0) and level.table_deg == (0.0, 0.0)


def test_the_level_table_gives_the_verdicts_of_before(machine):
    """table_deg (0, 0) and no table_deg are the same verdict, field for field
    (the fixture tests/fixtures/verdicts.json keeps the verdicts of before).
    Two checkers asked the same sequence: coal's distance queries start from
    the previous query's guess, so a distance depends on the queries before it
    in its last bits."""
    a_checker, b_checker = Checker(machine), Checker(machine)
    for rho in ((400.0, 420.0, 420.0), (1000.0, 700.0, 700.0), (300.0, 500.0, 450.0)):
        for model in ("paper", "coal"):
            a = a_checker.check(rho, TOOL, model).as_dict()
            b = b_checker.check(rho, TOOL, model, table_deg=(0.0, 0.0)).as_dict()
            assert json.dumps(a, sort_keys=True) == json.dumps(b, sort_keys=True)


def test_batched_verdicts_under_per_point_table_angles_equal_one_at_a_time(checker, nominal):
    """check_batch with one (A, C) per point agrees with check at each point's
    angles, on both interference models, and a single pair applies to all."""
    rho = np.array([_low_pose(nominal, y, c) for y, c in ((-150.0, 60.0), (-200.0, 20.0), (150.0, 40.0))] * 2)
    ac = np.array([[30.0, 0.0], [0.0, 0.0], [-30.0, 45.0], [10.0, 200.0], [90.0, 0.0], [0.0, 0.0]])
    for model in ("paper", "coal"):
        bv = checker.check_batch(rho, TOOL, model, table_deg=ac)
        for n in range(len(rho)):
            assert bv.violations(n) == checker.check(tuple(rho[n]), TOOL, model, table_deg=tuple(ac[n])).violations
        one = checker.check_batch(rho, TOOL, model, table_deg=(30.0, 0.0))
        assert (
            one.violated.tolist()
            == checker.check_batch(rho, TOOL, model, table_deg=np.tile([30.0, 0.0], (6, 1))).violated.tolist()
        )


def test_a_turned_table_needs_a_table_and_good_angles(checker, nominal, machine):
    """A model without [table] has no table axes: a non-zero angle is refused
    naming table_deg (zero is the level table); so are angles of a wrong
    shape or not finite."""
    import dataclasses

    from verne_mb.exceptions import InputError
    from verne_mb.model.machine import Machine

    bare = Checker(Machine.from_params(dataclasses.replace(nominal, table=None)))
    bare.machine.home_q = machine.home_q
    for bad in ((10.0, 0.0), (0.0, -5.0)):
        with pytest.raises(InputError) as err:
            bare.check((400.0, 420.0, 420.0), 0.0, "paper", table_deg=bad)
        assert err.value.parameter == "table_deg"
    assert bare.check((400.0, 420.0, 420.0), 0.0, "paper", table_deg=(0.0, 0.0)).feasible
    for bad in ((1.0, 2.0, 3.0), (math.nan, 0.0), "level", np.zeros((3, 2))):
        with pytest.raises(InputError) as err:
            checker.check((400.0, 420.0, 420.0), 0.0, "paper", table_deg=bad)
        assert err.value.parameter == "table_deg"


def test_table_pose_is_the_rotation_about_the_pivot_built_by_hand(nominal):
    """table_pose(A, C) maps a point of the level table to pivot + Rx(A) Rz(C)
    (p - pivot) (the rotations written out here), exactly the identity at
    A = C = 0, and per point for arrays of angles."""
    from verne_mb.model.table import table_pose

    pivot = np.array(nominal.table.pivot_mm)
    point = np.array([420.0, -310.0, nominal.z_table])
    angles = [(0.0, 0.0), (30.0, 0.0), (0.0, 90.0), (-30.0, 45.0), (90.0, -135.0), (12.5, 720.0)]
    R, t = table_pose(nominal, [a for a, _ in angles], [c for _, c in angles])
    for k, (a, c) in enumerate(angles):
        M = _Rot("x", math.radians(a)) @ _Rot("z", math.radians(c))
        assert R[k] @ point + t[k] == pytest.approx(pivot + M @ (point - pivot), abs=1e-9)
    R0, t0 = table_pose(nominal, 0.0, 0.0)
    assert np.array_equal(R0, np.eye(3)) and np.array_equal(t0, np.zeros(3))


def test_a_batch_taken_apart_keeps_the_level_tables_hits_and_recomputes_a_turned_ones(checker, nominal):
    """BatchState.take keeps the cached coal hits of the level table for the
    samples taken; those of a turned table (keyed by the whole batch's
    angles) are left out, so a permuted batch judged at the same rows of
    angles is judged afresh, never with another sample's hits."""
    rho = np.array([_low_pose(nominal, y, c) for y, c in ((-150.0, 60.0), (150.0, 40.0), (-200.0, 20.0))])
    ac = np.array([[30.0, 0.0], [0.0, 0.0], [-30.0, 0.0]])
    state = solve_batch(checker, rho)
    hits = checker.collision_hits(state, TOOL, ac)
    checker.collision_hits(state, TOOL)
    assert len(state.memo) == 2  # the turned table's hits and the level table's
    flipped = state.take(np.array([2, 1, 0]))
    assert list(flipped.memo) == [("hits", TOOL, None)]
    again = checker.collision_hits(flipped, TOOL, ac)  # the same rows of angles, other samples
    expected = [
        bool(checker.check(tuple(rho[n]), TOOL, "coal", table_deg=tuple(ac[k])).collisions)
        for k, n in enumerate((2, 1, 0))
    ]
    assert again.tolist() == expected and hits[0] and not hits[2]

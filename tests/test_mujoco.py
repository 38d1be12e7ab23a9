"""MuJoCo against verne_mb: the generated MJCF, driven by MuJoCo's own solver, settles where the multibody model says.

Two engines, two solvers: MuJoCo steps the dynamics of ``models/verne.xml``
(soft but stiff ``connect`` equalities, position actuators on the sliders,
damping, no gravity) from home while its slider targets walk to the asked
strokes; verne_mb solves Pinocchio's closure equations (``closure.solve``).
Compared in the machine frame (z down): the platform origin P (mm), its
rotation (deg) and every joint coordinate.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from verne_mb.kinematics import analytic, closure
from verne_mb.model import mjcf, numbers, params

mujoco = pytest.importorskip("mujoco")

MODELS = params.NOMINAL_MODEL.parent
COMMITTED = [params.NOMINAL_MODEL, MODELS / "examples" / "verne_as_built.toml"]
#: Largest slider move per walk increment (m) and the MuJoCo steps taken per increment.
WALK_STEP_M = 5e-3
STEPS_PER_INCREMENT = 20
#: The walk has settled when every joint velocity is below this (m/s, rad/s).
SETTLED_VELOCITY = 1e-11
MAX_SETTLE_STEPS = 20000
#: MuJoCo has closed the loops when every rod tip meets its platform joint and every slider its target (m).
CLOSED_M = 1e-9


@pytest.fixture(scope="module", params=COMMITTED, ids=lambda p: p.stem)
def engines(request):
    """(machine, MjModel, MjData) of a committed model file (the MJCF as committed)."""
    machine = closure.build(params.load(request.param))
    model = mujoco.MjModel.from_xml_path(str(mjcf.output_path(request.param)))
    return machine, model, mujoco.MjData(model)


@pytest.mark.crossmachine
@pytest.mark.parametrize("model", COMMITTED, ids=lambda p: p.stem)
def test_committed_mjcf_equals_the_generator_output(model):
    machine = closure.build(params.load(model))
    path = mjcf.output_path(model)
    assert numbers.same_text(path.read_text(), mjcf.mjcf_text(machine, path.stem))


def test_the_mjcf_is_a_kinematic_model_of_the_machine(engines):
    """No gravity; the platform a top-level body on a free joint; sliders
    limited to the stroke and driven by position actuators; universal
    joints unlimited; six connect equalities between rod tips and platform
    joints."""
    machine, m, _ = engines
    p = machine.params
    assert np.all(m.opt.gravity == 0.0)
    platform = m.body("platform")
    assert platform.parentid[0] == 0 and m.jnt(platform.jntadr[0]).type == mujoco.mjtJoint.mjJNT_FREE
    for i in (1, 2, 3):
        j = m.jnt(f"rho{i}")
        assert j.type == mujoco.mjtJoint.mjJNT_SLIDE and j.limited[0]
        assert j.range * 1e3 == pytest.approx([p.rho_min, p.rho_max], abs=1e-12)
        a = m.actuator(f"rho{i}")
        assert a.trnid[0] == j.id and a.gainprm[0] > 0 and a.biasprm[1] == -a.gainprm[0]  # a position servo
    for rod in params.RODS:
        for angle in ("delta", "beta"):
            assert (
                m.jnt(f"A{rod}_{angle}").type == mujoco.mjtJoint.mjJNT_HINGE and not m.jnt(f"A{rod}_{angle}").limited[0]
            )
    connects = [k for k in range(m.neq) if m.eq_type[k] == mujoco.mjtEq.mjEQ_CONNECT]
    assert len(connects) == 6
    sites = {(m.site(m.eq_obj1id[k]).name, m.site(m.eq_obj2id[k]).name) for k in connects}
    assert sites == {(f"rod{r}_tip", f"B{r}") for r in params.RODS}


def _closure_error(m, d) -> float:
    return max(np.abs(d.site(f"rod{r}_tip").xpos - d.site(f"B{r}").xpos).max() for r in params.RODS)


def test_the_model_opens_assembled_at_home_in_verne_mbs_coordinates(engines):
    """qpos0 is the multibody home configuration (joint for joint) and the
    six loops are closed there, as MuJoCo computes its sites."""
    machine, m, d = engines
    mujoco.mj_resetData(m, d)
    mujoco.mj_forward(m, d)
    assert np.abs(mjcf.pinocchio_q(machine, d.qpos) - machine.home_q).max() <= 1e-11
    assert _closure_error(m, d) <= 1e-11


def walk(m, d, rho_mm) -> None:
    """MuJoCo's walk: from home, the slider targets move in small increments to ``rho_mm`` (mm), then settle."""
    mujoco.mj_resetData(m, d)
    start = np.array([d.joint(f"rho{i}").qpos[0] for i in (1, 2, 3)])
    target = np.asarray(rho_mm, dtype=float) * 1e-3
    n = max(1, math.ceil(np.abs(target - start).max() / WALK_STEP_M))
    for k in range(1, n + 1):
        d.ctrl[:] = start + (target - start) * k / n
        mujoco.mj_step(m, d, STEPS_PER_INCREMENT)
    for _ in range(MAX_SETTLE_STEPS // 100):
        mujoco.mj_step(m, d, 100)
        if np.abs(d.qvel).max() < SETTLED_VELOCITY:
            break


def _rotation_deg(Ra, Rb) -> float:
    import pinocchio as pin

    return math.degrees(np.linalg.norm(pin.log3(Ra.T @ Rb)))


def compare(machine, m, d, rho_mm) -> str:
    """Walk MuJoCo to ``rho_mm`` and judge it against verne_mb's fk there; returns verne_mb's status."""
    res = closure.solve(machine, rho_mm)
    walk(m, d, rho_mm)
    slider_error = np.abs([d.joint(f"rho{i}").qpos[0] - rho_mm[i - 1] * 1e-3 for i in (1, 2, 3)]).max()
    closed = _closure_error(m, d) <= CLOSED_M and slider_error <= CLOSED_M
    q_mj = mjcf.pinocchio_q(machine, d.qpos)
    P_mj, R_mj = machine.platform_placement(q_mj)
    machine.ensure_evaluated(q_mj)
    machine.residual(q_mj)
    rods_mj = machine.rod_vectors()
    where = (list(rho_mm), res.status)
    if res.status == "ok":
        assert closed, (where, _closure_error(m, d), slider_error)
        P = np.array([res.pose.x_mm, res.pose.y_mm, res.pose.z_mm])
        assert np.abs(P_mj * 1e3 - P).max() <= 1e-6, where
        assert _rotation_deg(R_mj, machine.platform_placement(res.q)[1]) <= 1e-6, where
        assert np.abs(q_mj[machine.universal_q.ravel()] - res.q[machine.universal_q.ravel()]).max() <= 1e-8, where
    elif res.status == "unassemblable":
        # MuJoCo either fails to close the loops at these strokes or closes them outside the
        # working mode, with the rods up that verne_mb found up there
        if closed:
            assert not closure.working_mode(rods_mj, R_mj), where
            if res.q is not None and res.residual_m <= closure.TOL:
                machine.residual(res.q)
                up_vm = {r for r, v in zip(params.RODS, machine.rod_vectors()) if v[2] <= 0.0}
                up_mj = {r for r, v in zip(params.RODS, rods_mj) if v[2] <= 0.0}
                assert up_mj == up_vm, (where, up_mj, up_vm)
    return res.status


def _triples(p: params.Params, n: int, seed: int) -> np.ndarray:
    """``n`` slider triples in the stroke: half from random P positions of the ideal closed form, half uniform."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n // 2:
        rho, _, ok = analytic.ik(rng.uniform(-300, 300), rng.uniform(-300, 300), rng.uniform(650, 1400), p.ideal())
        if ok and np.all((rho >= p.rho_min) & (rho <= p.rho_max)):
            out.append(rho)
    return np.vstack([np.array(out), rng.uniform(p.rho_min, p.rho_max, (n - len(out), 3))])


def test_a_few_triples_settle_where_verne_mb_says(engines):
    """The default run's sample: two assembled triples, one that only
    assembles with rods up, and a few random ones."""
    machine, m, d = engines
    rho = np.vstack(
        [[[300.0, 500.0, 450.0], [700.0, 800.0, 650.0], [0.0, 1100.0, 1100.0]], _triples(machine.params, 4, 3)]
    )
    statuses = [compare(machine, m, d, r) for r in rho]
    assert statuses[:3] == ["ok", "ok", "unassemblable"]


@pytest.mark.slow
def test_a_hundred_random_triples_settle_where_verne_mb_says(engines):
    """At least 100 random slider triples: MuJoCo's walk closes the loops and
    meets verne_mb's pose within 1e-6 mm and 1e-6 deg wherever verne_mb says
    ok; where it says unassemblable, MuJoCo's walk ends unclosed or with the
    same rods up."""
    machine, m, d = engines
    statuses = [compare(machine, m, d, r) for r in _triples(machine.params, 120, 11)]
    assert statuses.count("ok") >= 50 and statuses.count("unassemblable") >= 10


def test_the_mjcf_turns_the_table_about_its_pivot(engines):
    """The table's hinges, last in qpos and at 0 in the keyframe: A about x
    limited to a_range, C about z unlimited (no c_range); with qpos at (A, C)
    MuJoCo puts the table's box centre at pivot + Rx(A) Rz(C) (centre - pivot)
    and turns it by Rx(A) Rz(C), both built here by hand."""
    machine, m, d = engines
    t = machine.params.table
    A, C = m.jnt("table_A"), m.jnt("table_C")
    assert A.type == C.type == mujoco.mjtJoint.mjJNT_HINGE and A.limited[0] and not C.limited[0]
    assert np.degrees(A.range) == pytest.approx(t.a_range_deg, abs=1e-9)
    assert (A.qposadr[0], C.qposadr[0]) == (m.nq - 2, m.nq - 1)
    assert m.key("home").qpos[-2:].tolist() == [0.0, 0.0]
    mujoco.mj_resetDataKeyframe(m, d, m.key("home").id)
    mujoco.mj_kinematics(m, d)
    level = d.geom("table").xpos.copy()
    pivot = np.array(t.pivot_mm) * 1e-3
    a, c = math.radians(25.0), math.radians(-70.0)
    d.qpos[-2:] = a, c
    mujoco.mj_kinematics(m, d)
    Rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    Rz = np.array([[math.cos(c), -math.sin(c), 0], [math.sin(c), math.cos(c), 0], [0, 0, 1]])
    assert d.geom("table").xpos == pytest.approx(pivot + Rx @ Rz @ (level - pivot), abs=1e-12)
    assert d.geom("table").xmat.reshape(3, 3) == pytest.approx(Rx @ Rz, abs=1e-12)

"""The pose sensitivity to the 48 geometric parameters (implicit-function theorem on the closures).

Checked against an independent path: central finite differences of the
full nonlinear solve, each machine rebuilt from a model file whose
``[deviations]`` differ by +-h in one parameter. And against rigid-body
facts that need no solver: moving every base joint by the same vector moves
the platform by that vector; moving every platform joint by d (platform
frame) moves P by -R d.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from verne_mb import cli
from verne_mb.kinematics import closure, sensitivity
from verne_mb.model import params
from verne_mb.model import tolerances as tl

AS_BUILT = params.NOMINAL_MODEL.parent / "examples" / "verne_as_built.toml"
H = 0.01  # mm or deg: the pose noise of a solve (1e-9 mm) divided by 2h stays < 1e-6


def _pose(p, rho, q0):
    res = closure.solve(closure.build(p), rho, q0)
    assert res.ok, res.message
    return np.array([res.pose.as_dict()[k] for k in sensitivity.OUTPUTS])


def _finite_differences(p, rho, q0, columns):
    out = np.empty((6, len(columns)))
    for j, k in enumerate(columns):
        e = np.zeros(len(tl.PARAMETERS))
        e[k] = H
        plus = params.from_dict(tl.with_deviations(p.raw, e))
        minus = params.from_dict(tl.with_deviations(p.raw, -e))
        out[:, j] = (_pose(plus, rho, q0) - _pose(minus, rho, q0)) / (2 * H)
    return out


def _assert_agree(S, fd):
    """Within 1% or 1e-6 absolute, entry by entry."""
    err = np.abs(S - fd)
    bad = (err > 1e-6) & (err > 0.01 * np.abs(fd))
    assert not bad.any(), f"{bad.sum()} entries differ; worst {err.max():.3g}"


@pytest.mark.parametrize(
    "model, rho",
    [
        (params.NOMINAL_MODEL, (700.0, 650.0, 600.0)),
        (params.NOMINAL_MODEL, (300.0, 900.0, 450.0)),
        (AS_BUILT, (520.0, 610.0, 830.0)),
    ],
)
def test_sensitivity_equals_central_differences_of_the_nonlinear_solve(model, rho):
    """Through what ``verne-mb sensitivity`` answers (``at_strokes``): the matrix against central differences."""
    p = params.load(model)
    found = sensitivity.at_strokes(closure.build(p), rho)
    assert found.status == "ok" and found.fk.ok
    _assert_agree(found.matrix, _finite_differences(p, rho, found.fk.q, range(len(tl.PARAMETERS))))


@pytest.mark.slow
def test_sensitivity_equals_central_differences_over_random_working_poses():
    rng = np.random.default_rng(13)
    for model in (params.NOMINAL_MODEL, AS_BUILT):
        p = params.load(model)
        m = closure.build(p)
        done = 0
        while done < 12:
            rho = tuple(rng.uniform(p.rho_min, p.rho_max, 3))
            res = closure.solve(m, rho, sigma=True)
            if not res.ok or res.sigma_min < 1e-2:
                continue
            S = sensitivity.of_configurations(m, res.q[None])[0]
            _assert_agree(S, _finite_differences(p, rho, res.q, range(len(tl.PARAMETERS))))
            done += 1


def _solved(p, n, seed):
    m = closure.build(p)
    rng = np.random.default_rng(seed)
    Q = []
    while len(Q) < n:
        res = closure.solve(m, rng.uniform(p.rho_min, p.rho_max, 3))
        if res.ok:
            Q.append(res.q)
    return m, np.array(Q)


@pytest.mark.parametrize("model", [params.NOMINAL_MODEL, AS_BUILT])
def test_moving_every_base_joint_by_one_vector_translates_the_platform_by_it(model):
    m, Q = _solved(params.load(model), 20, 5)
    S = sensitivity.of_configurations(m, Q)
    for c in range(3):
        cols = [tl.PARAMETERS.index(f"A{rod}.{'xyz'[c]}") for rod in params.RODS]
        total = S[:, :, cols].sum(axis=2)
        expected = np.zeros(6)
        expected[c] = 1.0
        assert np.allclose(total, expected, atol=1e-9)


@pytest.mark.parametrize("model", [params.NOMINAL_MODEL, AS_BUILT])
def test_moving_every_platform_joint_by_d_moves_P_by_minus_R_d(model):
    m, Q = _solved(params.load(model), 20, 6)
    S = sensitivity.of_configurations(m, Q)
    for n, q in enumerate(Q):
        _, R = m.platform_placement(q)
        for c in range(3):
            cols = [tl.PARAMETERS.index(f"B{rod}.{'xyz'[c]}") for rod in params.RODS]
            total = S[n, :, cols].sum(axis=0)
            assert np.allclose(total[:3], -R[:, c], atol=1e-9)
            assert np.allclose(total[3:], 0.0, atol=1e-9)


def test_of_poses_rebuilds_the_configuration_and_gives_the_same_matrix(machine):
    res = closure.solve(machine, (650.0, 700.0, 720.0))
    P = res.pose
    pose = [P.x_mm, P.y_mm, P.z_mm, P.alpha_deg, P.rot_y_deg, P.rot_z_deg]
    a = sensitivity.of_configurations(machine, res.q[None])
    b = sensitivity.of_poses(machine, [res.rho_mm], [pose])
    assert np.allclose(a, b, rtol=1e-7, atol=1e-9)


def test_cli_sensitivity_json_has_exactly_the_documented_keys(capsys):
    assert cli.main(["sensitivity", "700", "650", "600", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert list(out) == ["status", "pose", "parameters", "outputs", "matrix"]
    assert out["parameters"][:4] == ["A11.x", "A11.y", "A11.z", "A12.x"]
    assert out["parameters"][36:38] == ["L11", "L12"] and out["parameters"][-1] == "guideway3.b"
    assert len(out["parameters"]) == 48 and out["outputs"][3] == "alpha_deg"
    assert np.shape(out["matrix"]) == (6, 48)


def test_a_sensitivity_that_is_not_finite_is_the_status_singular_in_python_and_at_the_command_line(capsys, monkeypatch):
    """Where the pose closes but the implicit-function solve gives no finite matrix (simulated here), the answer is
    ``singular``, the same from the library and the command (exit 1, no matrix)."""
    monkeypatch.setattr(sensitivity, "of_configurations", lambda machine, Q, **kw: np.full((len(Q), 6, 48), np.nan))
    found = sensitivity.at_strokes(closure.build(params.load()), (700.0, 650.0, 600.0))
    assert found.fk.ok and found.status == "singular" and found.matrix is None
    assert cli.main(["sensitivity", "700", "650", "600", "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "singular" and out["matrix"] is None and out["pose"] is None


def test_cli_sensitivity_where_no_pose_exists_is_a_status(capsys):
    assert cli.main(["sensitivity", "0", "0", "1100", "--json"]) == 1
    out = json.loads(capsys.readouterr().out)
    assert out["status"] == "unassemblable" and out["matrix"] is None and out["pose"] is None


def test_on_the_ideal_machine_leg_I_errors_and_equal_parallelogram_rods_cannot_turn_the_platform_about_y_or_z():
    # rot_y and rot_z are blocked by the parallelograms of legs II and III:
    # leg I's parameters, and one length change of both rods of a
    # parallelogram (L21 and L22 together), leave them at zero
    m, Q = _solved(params.load(), 20, 7)
    S = sensitivity.of_configurations(m, Q)
    rot = [sensitivity.OUTPUTS.index("rot_y_deg"), sensitivity.OUTPUTS.index("rot_z_deg")]
    leg1 = [k for k, name in enumerate(tl.PARAMETERS) if name[1:3] in ("11", "12") or name.startswith("guideway1")]
    assert np.abs(S[:, rot][:, :, leg1]).max() < 1e-9
    assert np.abs(S[:, rot][:, :, leg1]).max() < 1e-6 * np.abs(S[:, rot]).max()
    for a, b in (("L21", "L22"), ("L31", "L32")):
        pair = S[:, rot, tl.PARAMETERS.index(a)] + S[:, rot, tl.PARAMETERS.index(b)]
        assert np.abs(pair).max() < 1e-9 and np.abs(S[:, rot, tl.PARAMETERS.index(a)]).max() > 1e-3


def test_sensitivity_equals_central_differences_on_a_machine_with_large_tilts_and_offsets():
    # guideways tilted by 1.5 deg and joints off by 3 mm: rot_y about 4 deg, so the angle-rate matrix E
    # and the guideway derivative du/da, du/db are far from their values at zero tilt (the example
    # machine's hundredths of a degree cannot tell sin from tan there)
    limits = np.where(np.array(tl.PARAMETER_UNITS) == "deg", 5.0, 10.0)
    delta = 0.3 * limits * np.where(np.arange(len(tl.PARAMETERS)) % 2, -1.0, 1.0)
    p = params.from_dict(tl.with_deviations(params.load().raw, delta))
    m = closure.build(p)
    res = closure.solve(m, (700.0, 300.0, 800.0))
    assert res.ok and abs(res.pose.rot_y_deg) > 2.0
    S = sensitivity.of_configurations(m, res.q[None])[0]
    _assert_agree(S, _finite_differences(p, (700.0, 300.0, 800.0), res.q, range(len(tl.PARAMETERS))))

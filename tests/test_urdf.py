"""The generated URDF and closures: in sync with the model file, loadable by
another URDF engine (yourdfpy), whose open-chain frame placements agree with
Pinocchio's."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy

from verne_mb.model import params, urdf
from verne_mb.model.machine import Machine, parse_closures

MODELS = params.NOMINAL_MODEL.parent
#: Every committed model file with its generated URDF and closures: the
#: nominal machine and a machine as built (a [deviations] table).
COMMITTED = [params.NOMINAL_MODEL, MODELS / "examples" / "verne_as_built.toml"]


@pytest.mark.parametrize("model", COMMITTED, ids=lambda p: p.stem)
def test_committed_files_equal_the_generator_output(model):
    p = params.load(model)
    urdf_path, closures_path = urdf.output_paths(model)
    assert urdf_path.read_text() == urdf.urdf_text(p, urdf_path.stem)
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
    names = [n for n in yourdf.actuated_joint_names if n != "platform"]  # floating: not in update_cfg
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


def test_numbers_are_written_with_17_significant_digits(nominal):
    text = urdf.urdf_text(nominal)
    assert 'xyz="0.55000000000000004 0.14999999999999999 0"' in text

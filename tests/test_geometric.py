"""The paper's geometric method: independent of the multibody side,
self-consistent (I2 shortcut, convergence), and its classifier against a
pointwise evaluation of the same constraints written here from the spec."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from verne_mb import cli
from verne_mb.geometric import method as geometric


@pytest.fixture(scope="module")
def gm(nominal):
    return geometric.GeometricModel(nominal)


def test_the_module_imports_nothing_of_the_multibody_side():
    code = ("import sys, verne_mb.geometric.method, verne_mb.geometric.plots; "
            "bad = [m for m in ('pinocchio', 'coal', 'verne_mb.model.machine', 'verne_mb.kinematics.closure', "
            "'verne_mb.verdict.limits', 'verne_mb.verdict.collision', 'verne_mb.verdict.checker', "
            "'verne_mb.workspace.sampling', "
            "'verne_mb.kinematics.analytic') if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_I2_shortcut_equals_the_general_S2(gm):
    for alpha_deg in (-8.0, -2.0, 0.0, 3.0, 7.5):
        alpha = math.radians(alpha_deg)
        lo, hi = gm.I2(alpha)
        S1 = gm.S1(alpha)
        for z in np.linspace(lo + 1e-6, hi - 1e-6, 5):
            S2 = gm.S2(alpha, z)
            assert S2.symmetric_difference(S1).area <= 1e-9 * S1.area
        # below I2 (in I3) the inner holes of the annuli do cut S1
        assert gm.S2(alpha, lo - 40.0).area < 0.9 * S1.area
    fast = geometric.scan(gm, (0.0, 200.0), dz=10.0, dalpha_deg=0.25, dt_mm=1.0, shortcut=True)
    slow = geometric.scan(gm, (0.0, 200.0), dz=10.0, dalpha_deg=0.25, dt_mm=1.0, shortcut=False)
    assert fast.volume == slow.volume


def test_volume_converges_when_every_step_is_halved(gm):
    coarse = geometric.scan(gm, (0.0, 100.0, 200.0), dz=5.0, dalpha_deg=0.1, dt_mm=0.5)
    fine = geometric.scan(gm, (0.0, 100.0, 200.0), dz=2.5, dalpha_deg=0.05, dt_mm=0.25)
    for key, v in coarse.volume.items():
        assert abs(v - fine.volume[key]) <= 0.002 * fine.volume[key], key


def test_workspace_is_symmetric_in_y_and_shrinks_with_the_tool(gm):
    ws = geometric.scan(gm, (0.0, 200.0), dz=10.0, dalpha_deg=0.2, dt_mm=1.0)
    assert ws.volume[(200.0, "P")] < ws.volume[(0.0, "P")]
    rows = ws.f1[0.0]
    # the machine is symmetric about y = 0: each kept arc at +alpha mirrors one at -alpha
    pos = np.round(rows[rows[:, 1] > 0][:, [0, 1, 2, 4]], 3)
    neg = np.round(rows[rows[:, 1] < 0][:, [0, 1, 2, 4]] * [1, -1, 1, 1], 3)
    assert sorted(map(tuple, pos)) == sorted(map(tuple, neg))


# -- the classifier against the spec's formulas, point by point ---------------

def _R(axis, a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    m = {"x": [[o, z, z], [z, c, -s], [z, s, c]], "y": [[c, z, s], [z, o, z], [-s, z, c]],
         "z": [[c, -s, z], [s, c, z], [z, z, o]]}[axis]
    return np.moveaxis(np.array(m, dtype=float), (0, 1), (-2, -1))


def _glk_in(delta, beta):
    d = np.abs(delta)
    return (d <= 40) & (np.abs(beta) <= np.interp(d, [0, 10, 20, 30, 35, 40], [30, 29, 26, 19.8, 14.5, 0]))


def _alpha_eq5(p, x, y):
    """Eq. 5 solved for alpha with sign(alpha) = -sign(y), by bisection on |alpha|."""
    def g(a):
        m = p.R1**2 + p.r1**2 - 2 * p.R1 * p.r1 * np.cos(a)
        return (p.R1**2 * np.sin(a) ** 2 * (x + p.D1 - p.d1) ** 2 + m * y**2
                - p.R1**2 * np.sin(a) ** 2 * (p.L1**2 - m))
    a1 = math.acos(p.r1 / p.R1)
    lo, hi = np.full(x.shape, 1e-12), np.full(x.shape, a1)
    ok = g(hi) < 0
    for _ in range(60):
        mid = (lo + hi) / 2
        up = g(mid) > 0
        lo, hi = np.where(up, mid, lo), np.where(up, hi, mid)
    a = (lo + hi) / 2
    return np.where(ok, np.where(y > 0, -a, a), np.nan)


def _pointwise(p, x, y, z, tool):
    """Every constraint of the geometric method at P, from the spec's formulas."""
    a = _alpha_eq5(p, x, y)
    ok = np.isfinite(a)
    a = np.where(ok, a, 0.0)
    d_pu = p.l_p1 + tool
    ok &= (x > p.d2 - p.D2) & (x < p.d1 - p.D1) & (y > p.r4 - p.R2 - p.L3) & (y < p.L2 + p.R2 - p.r4)
    ok &= (z > p.z_hood + p.l_p2) & (z < p.z_table - d_pu) & (z + d_pu * np.cos(a) <= p.z_table)
    Rx = _R("x", a)
    for rod in ("11", "12", "21", "31"):
        L = p.rod_length(rod)
        ax, ay = p.base_joint_xy(rod)
        b = Rx @ p.platform_joint(rod)
        h = np.stack([x - (ax - b[..., 0]), y - (ay - b[..., 1])], axis=-1)
        r2 = (h**2).sum(-1)
        ok &= r2 <= L**2
        v = np.sqrt(np.maximum(L**2 - r2, 0))
        rho = z + b[..., 2] - v
        ok &= (rho >= p.rho_min) & (rho <= p.rho_max)
        u = np.concatenate([h, v[..., None]], axis=-1) / L
        hb = [np.radians(t) for t in p.housings["A" + rod]]
        H = _R("y", np.array(hb[0])) @ _R("x", np.array(hb[1])) @ _R("z", np.array(hb[2]))
        ub = u @ H  # H^T u
        ok &= _glk_in(np.degrees(np.arctan2(ub[..., 0], ub[..., 2])), -np.degrees(np.arcsin(ub[..., 1])))
        hp = [np.radians(t) for t in p.housings["B" + rod]]
        Hp = Rx @ (_R("y", np.array(hp[0])) @ _R("x", np.array(hp[1])) @ _R("z", np.array(hp[2])))
        w = np.einsum("nji,nj->ni", Hp, -u)
        ok &= _glk_in(np.degrees(np.arctan2(w[..., 0], w[..., 2])), -np.degrees(np.arcsin(w[..., 1])))
    return ok


@pytest.mark.parametrize("tool", [0.0, 150.0])
def test_classifier_agrees_with_the_pointwise_constraints(gm, nominal, tool):
    rng = np.random.default_rng(17)
    n = 100_000
    x, y, z = rng.uniform(-330, 290, n), rng.uniform(-330, 330, n), rng.uniform(620, 1400, n)
    got, _ = geometric.classify(gm, x, y, z, tool)
    want = _pointwise(nominal, x, y, z, tool)
    assert want.sum() > 0.2 * n  # the sample does cover the workspace
    differ = np.flatnonzero(got != want)
    # every disagreement lies within 0.1 mm of a boundary of the pointwise verdict
    for i in differ:
        e = 0.1
        nbrs = [(dx, dy, dz) for dx in (-e, 0, e) for dy in (-e, 0, e) for dz in (-e, 0, e)]
        d = np.array(nbrs)
        flips = _pointwise(nominal, x[i] + d[:, 0], y[i] + d[:, 1], z[i] + d[:, 2], tool)
        assert flips.any() and not flips.all(), (x[i], y[i], z[i], got[i], want[i])
    assert len(differ) <= 0.002 * n


def test_geometric_command_writes_the_summary_and_files(tmp_path, capsys):
    out = tmp_path / "geo"
    assert cli.main(["geometric", "--tool", "0", "--tool", "100", "--dz", "10", "--dalpha", "0.25",
                     "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert [(r["tool_mm"], r["point"]) for r in s["results"]] == [(0.0, "P"), (0.0, "U"), (100.0, "P"),
                                                                  (100.0, "U")]
    assert 0.1 < s["results"][0]["volume_m3"] < 0.3
    f1 = np.loadtxt(out / "f1_tool0mm.csv", delimiter=",", skiprows=1)
    assert f1.shape[1] == 6 and len(f1) > 100
    f2 = np.load(out / "f2_tool0mm.npz")["points"]
    assert f2.shape[1] == 4 and len(f2) > 1000
    for fig in s["figures"]:
        assert (out / fig).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_bad_geometric_steps_exit_2(tmp_path, capsys):
    assert cli.main(["geometric", "--dz", "0", "--out", str(tmp_path / "g")]) == 2
    assert "--dz" in capsys.readouterr().err

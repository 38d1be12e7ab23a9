"""The paper's geometric method: independent of the multibody side,
self-consistent (I2 shortcut, convergence), its classifier against a
pointwise evaluation of the same constraints written here from the spec,
and its f1/f2 files on and inside the boundary of that pointwise workspace."""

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
    code = (
        "import sys, verne_mb.geometric.method, verne_mb.geometric.plots; "
        "bad = [m for m in ('pinocchio', 'coal', 'verne_mb.model.machine', 'verne_mb.kinematics.closure', "
        "'verne_mb.verdict.limits', 'verne_mb.verdict.collision', 'verne_mb.verdict.checker', "
        "'verne_mb.workspace.sampling', "
        "'verne_mb.kinematics.analytic') if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)"
    )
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


@pytest.mark.slow  # a convergence study, about 18 s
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
    m = {
        "x": [[o, z, z], [z, c, -s], [z, s, c]],
        "y": [[c, z, s], [z, o, z], [-s, z, c]],
        "z": [[c, -s, z], [s, c, z], [z, z, o]],
    }[axis]
    return np.moveaxis(np.array(m, dtype=float), (0, 1), (-2, -1))


def _glk_in(p, delta, beta):
    """Within the GLK limit: |delta| up to the table's last delta, |beta| up to beta_max(|delta|)."""
    d = np.abs(delta)
    d_tab, b_tab = np.asarray(p.glk_delta_deg), np.asarray(p.glk_beta_max_deg)
    return (d <= d_tab[-1]) & (np.abs(beta) <= np.interp(d, d_tab, b_tab))


def _alpha_eq5(p, x, y):
    """Eq. 5 solved for alpha with sign(alpha) = -sign(y), by bisection on |alpha|."""

    def g(a):
        m = p.R1**2 + p.r1**2 - 2 * p.R1 * p.r1 * np.cos(a)
        return p.R1**2 * np.sin(a) ** 2 * (x + p.D1 - p.d1) ** 2 + m * y**2 - p.R1**2 * np.sin(a) ** 2 * (p.L1**2 - m)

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
        ok &= _glk_in(p, np.degrees(np.arctan2(ub[..., 0], ub[..., 2])), -np.degrees(np.arcsin(ub[..., 1])))
        hp = [np.radians(t) for t in p.housings["B" + rod]]
        Hp = Rx @ (_R("y", np.array(hp[0])) @ _R("x", np.array(hp[1])) @ _R("z", np.array(hp[2])))
        w = np.einsum("nji,nj->ni", Hp, -u)
        ok &= _glk_in(p, np.degrees(np.arctan2(w[..., 0], w[..., 2])), -np.degrees(np.arcsin(w[..., 1])))
    return ok


@pytest.mark.parametrize("tool", [0.0, 150.0])
def test_classifier_agrees_with_the_pointwise_constraints(gm, nominal, tool):
    rng = np.random.default_rng(17)
    n = 100_000
    p = nominal
    # the box of the paper's section C (Eqs. 7-9 at alpha = 0), 30 mm wider on every side
    lo = np.array([p.d2 - p.D2, p.r4 - p.R2 - p.L3, p.z_hood + p.l_p2]) - 30.0
    hi = np.array([p.d1 - p.D1, p.L2 + p.R2 - p.r4, p.z_table - (p.l_p1 + tool)]) + 30.0
    x, y, z = (rng.uniform(lo[i], hi[i], n) for i in range(3))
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


@pytest.fixture(scope="module")
def geometric_out(tmp_path_factory):
    out = tmp_path_factory.mktemp("geo")
    assert (
        cli.main(
            ["geometric", "--tool", "0", "--tool", "100", "--dz", "10", "--dalpha", "0.25", "--out", str(out), "--json"]
        )
        == 0
    )
    return out, json.loads((out / "summary.json").read_text())


def test_geometric_command_writes_the_summary_and_files(geometric_out):
    out, s = geometric_out
    assert [(r["tool_mm"], r["point"]) for r in s["results"]] == [(0.0, "P"), (0.0, "U"), (100.0, "P"), (100.0, "U")]
    assert 0.1 < s["results"][0]["volume_m3"] < 0.3
    f1 = np.loadtxt(out / "f1_tool0mm.csv", delimiter=",", skiprows=1)
    assert f1.shape[1] == 6
    f2 = np.load(out / "f2_tool0mm.npz")
    assert f2["points"].shape[1] == 4 and list(f2["columns"]) == ["x_mm", "y_mm", "z_mm", "alpha_deg"]
    for fig in s["figures"]:
        assert (out / fig).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def _half_ellipse(p, alpha_deg):
    """Eq. 6 at tilt alpha (deg), from the spec: centre x c, semi-axes a (x) and signed b (y = b sin t)."""
    a = np.radians(alpha_deg)
    m = p.R1**2 + p.r1**2 - 2 * p.R1 * p.r1 * np.cos(a)
    ax = np.sqrt(p.L1**2 - m)
    return p.d1 - p.D1, ax, -p.R1 * np.sin(a) * ax / np.sqrt(m)


def _near_a_flip(p, x, y, z, tool, e=0.1):
    """Some move of at most e mm per axis changes the pointwise verdict at (x, y, z)."""
    d = np.array([(dx, dy, dz) for dx in (-e, 0, e) for dy in (-e, 0, e) for dz in (-e, 0, e)])
    v = _pointwise(p, x + d[:, 0], y + d[:, 1], z + d[:, 2], tool)
    return v.any() and not v.all()


@pytest.mark.parametrize("tool", [0.0, 100.0])
def test_f1_arc_ends_lie_on_the_workspace_boundary(geometric_out, nominal, tool):
    """Each kept arc of f1 ends inside the pointwise workspace, and leaving along its half ellipse
    by at most one arc step (dt) crosses out of it: the arc ends are the boundary, to one step."""
    out, s = geometric_out
    p, dt = nominal, s["steps"]["dt_mm"]
    f1 = np.loadtxt(out / f"f1_tool{tool:g}mm.csv", delimiter=",", skiprows=1)
    z = f1[:, 0]
    c, a, b = _half_ellipse(p, f1[:, 1])
    t_start = np.arccos(np.clip((f1[:, 2] - c) / a, -1, 1))
    t_end = np.arccos(np.clip((f1[:, 4] - c) / a, -1, 1))
    assert np.allclose(b * np.sin(t_start), f1[:, 3], atol=1e-4)  # (x, y) on the half ellipse of alpha
    assert np.allclose(b * np.sin(t_end), f1[:, 5], atol=1e-4)
    for t0, away in ((np.maximum(t_start, t_end), 1.0), (np.minimum(t_start, t_end), -1.0)):
        inside = _pointwise(p, c + a * np.cos(t0), b * np.sin(t0), z, tool)
        for i in np.flatnonzero(~inside):  # only within the polygons' chord error of a boundary
            assert _near_a_flip(p, c[i] + a[i] * np.cos(t0[i]), b[i] * np.sin(t0[i]), z[i], tool), f1[i]
        speed = np.hypot(a * np.sin(t0), b * np.cos(t0))  # |d(x, y) / dt|
        crossed = np.zeros(len(f1), dtype=bool)
        for arc_mm in np.linspace(0.0, dt + 0.1, 25)[1:]:
            t = t0 + away * arc_mm / speed
            crossed |= (t > 0) & (t < np.pi) & ~_pointwise(p, c + a * np.cos(t), b * np.sin(t), z, tool)
        room = (t0 + away * (dt + 0.1) / speed > 0) & (t0 + away * (dt + 0.1) / speed < np.pi)
        assert room.mean() > 0.9  # almost no arc runs to the end of its half ellipse
        assert crossed[room].all(), f1[room & ~crossed][:5]


def test_f2_points_lie_inside_on_their_half_ellipse(geometric_out, nominal):
    """Every f2 point is in the pointwise workspace, and Eq. 5 gives back its alpha column."""
    out, _ = geometric_out
    pts = np.load(out / "f2_tool0mm.npz")["points"].astype(float)
    x, y, z, alpha_deg = pts.T
    # float32 storage: y to about 3e-5 mm, so alpha to well under 1e-3 deg
    assert np.abs(np.degrees(_alpha_eq5(nominal, x, y)) - alpha_deg).max() < 1e-3
    inside = _pointwise(nominal, x, y, z, 0.0)
    for i in np.flatnonzero(~inside):
        assert _near_a_flip(nominal, x[i], y[i], z[i], 0.0), pts[i]


def test_bad_geometric_steps_exit_2(tmp_path, capsys):
    assert cli.main(["geometric", "--dz", "0", "--out", str(tmp_path / "g")]) == 2
    assert "--dz" in capsys.readouterr().err

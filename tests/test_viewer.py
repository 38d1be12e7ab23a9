"""Meshcat snapshots: one self-contained HTML file whose scene is the
machine at its solved pose, rendered by a real headless browser with no
network; the workspace meshes as closed STL; the binding constraint of a
sample is the one it is nearest to failing."""

from __future__ import annotations

import base64
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh
import umsgpack

from verne_mb import cli
from verne_mb.kinematics import analytic
from verne_mb.model.params import BODIES, RODS
from verne_mb.report import analysis, viewer
from verne_mb.verdict.checker import Checker
from verne_mb.verdict.limits import JOINTS
from verne_mb.workspace import sampling, volumes

#: The slider triple (mm) the snapshot fixture draws.
RHO = (400.0, 420.0, 420.0)

BROWSER = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


@pytest.fixture(scope="module")
def run_dir(nominal, tmp_path_factory):
    out = tmp_path_factory.mktemp("ws")
    plan = sampling.Plan.make(nominal, step_mm=25.0)
    summary = sampling.run(nominal, plan, [0.0, 100.0], "coal", out, workers=2)
    return out, summary


@pytest.fixture(scope="module")
def page(machine, run_dir, tmp_path_factory, monkeypatch_module):
    import meshcat.servers.zmqserver as zmqserver

    def no_server(*a, **k):
        raise AssertionError("a snapshot must not start a meshcat server")

    monkeypatch_module.setattr(zmqserver, "start_zmq_server_as_subprocess", no_server)
    out = tmp_path_factory.mktemp("snap") / "scene.html"
    path = np.array([[380.0, 420.0, 420.0], [420.0, 440.0, 430.0], [460.0, 460.0, 440.0]])
    snap = viewer.snapshot(Checker(machine), RHO, 100.0, run_dir[0], path, out)
    return out, snap


@pytest.fixture(scope="module")
def monkeypatch_module():
    mp = pytest.MonkeyPatch()
    yield mp
    mp.undo()


def test_the_page_references_nothing_outside(page):
    html = page[0].read_text()
    assert not re.search(r"<script[^>]+src=", html, re.I)
    assert not re.search(r"<link[^>]+href=", html, re.I)
    outside = set(re.findall(r"https?://[^\s\"'<>)]+", html))
    assert outside <= {"http://www.w3.org/1999/xhtml"}, outside
    assert "MeshCat.Viewer" in html


def _page_commands(html: str) -> list[dict]:
    """The drawing commands the page replays, decoded as the page's script does."""
    block = re.search(r"var verne_commands = \[(.*?)\];", html, re.S).group(1)
    return [umsgpack.unpackb(base64.b64decode(b)) for b in re.findall(r'"([A-Za-z0-9+/=]+)"', block)]


def test_the_page_holds_every_body_joint_and_workspace_layer(page):
    """The scene written into the file names every body of the model, the 12 joints and the layers."""
    commands = _page_commands(page[0].read_text())
    drawn = {c["path"] for c in commands if c["type"] == "set_object"}
    for body in BODIES:  # the collision bodies of the model file, each drawn
        assert any(path.startswith(f"/meshcat/verne/machine/{body}/") for path in drawn), body
    assert {f"/meshcat/verne/joints/{j}" for j in JOINTS} <= drawn
    assert {
        f"/meshcat/verne/workspace/{layer}" for layer in ("P_points", "U_points", "P_surface", "U_surface")
    } <= drawn
    assert any(c["type"] == "set_animation" for c in commands)


def test_the_drawn_rods_join_joint_centres_at_the_rod_length(page, nominal):
    """In the file's scene, A_ij sits on slider i at (x, y) of the model, and |B_ij - A_ij| = L_i."""
    where = {
        c["path"]: np.array(c["matrix"]).reshape(4, 4).T[:3, 3]  # column-major 4x4
        for c in _page_commands(page[0].read_text())
        if c["type"] == "set_transform"
    }
    for rod in RODS:
        A = where[f"/meshcat/verne/joints/A{rod}"] * 1e3
        B = where[f"/meshcat/verne/joints/B{rod}"] * 1e3
        i = int(rod[0]) - 1
        assert A == pytest.approx([*nominal.base_joint_xy(rod), RHO[i]], abs=1e-6)
        assert np.linalg.norm(B - A) == pytest.approx(nominal.rod_length(rod), abs=1e-6)


def test_the_scene_holds_machine_workspace_and_animation(page):
    _, snap = page
    tree = snap.recorder.tree
    machine = tree["meshcat"]["verne"]["machine"]
    assert {"rod11", "platform", "spindle", "tool", "hood", "table", "guideway1", "carriage3"} <= set(machine)
    ws = tree["meshcat"]["verne"]["workspace"]
    assert {"P_points", "U_points", "P_surface", "U_surface"} <= set(ws)
    assert tree.animation is not None  # set_animation addresses the root


def _screenshot(html: Path, png: Path, tmp: Path):
    cmd = [
        BROWSER,
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--use-gl=swiftshader",
        "--enable-unsafe-swiftshader",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        f"--user-data-dir={tmp}",
        "--host-resolver-rules=MAP * ~NOTFOUND",
        "--enable-logging=stderr",
        "--log-level=0",
        "--window-size=1000,700",
        "--virtual-time-budget=8000",
        f"--screenshot={png}",
        html.resolve().as_uri(),
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    console = [line for line in proc.stderr.splitlines() if "CONSOLE" in line]
    return console


@pytest.mark.skipif(BROWSER is None, reason="no Chromium installed (.ci/run installs Debian's chromium)")
def test_a_headless_browser_renders_the_page_from_disk(page, tmp_path):
    from PIL import Image

    console = _screenshot(page[0], tmp_path / "scene.png", tmp_path / "profile1")
    errors = [c for c in console if ("Uncaught" in c or "rror" in c) and "GL Driver Message" not in c]
    assert not errors, errors
    empty = tmp_path / "empty.html"
    empty.write_text(viewer.SceneRecorder().html())
    _screenshot(empty, tmp_path / "empty.png", tmp_path / "profile2")
    scene = np.asarray(Image.open(tmp_path / "scene.png").convert("RGB"), dtype=float)
    blank = np.asarray(Image.open(tmp_path / "empty.png").convert("RGB"), dtype=float)
    changed = (np.abs(scene - blank).sum(axis=2) > 30).mean()
    assert changed > 0.02, f"only {changed:.2%} of the pixels differ from an empty scene"


def test_workspace_meshes_are_closed_and_hold_the_sampled_volume(run_dir):
    out, summary = run_dir
    for r in summary["results"]:
        mesh = trimesh.load(out / r["mesh"]["stl"])
        assert mesh.is_watertight and mesh.is_winding_consistent
        assert abs(mesh.volume) * 1e-9 == pytest.approx(r["volume_m3"], rel=0.02)
        assert r["mesh"]["watertight"]


def test_a_sample_is_bound_by_the_constraint_it_is_nearest_to_failing(run_dir, nominal):
    """Samples labelled glk_base (glk_platform, stroke) have a smaller base-joint (platform-joint,
    stroke-end) margin, in median, than the other feasible samples: the label names the nearest limit."""
    out, summary = run_dir
    data = sampling.load(out)
    names = summary["constraints"]
    feas = volumes.feasible_mask(data, 0, names, ())
    b = analysis.binding_constraints(data, 0, feas, names, (nominal.rho_min, nominal.rho_max))
    assert set(b) <= set(names)
    assert {"glk_base", "collision", "stroke"} <= set(b)
    margins = data["margins_deg"][feas]
    rho = data["rho_mm"][feas]
    base = [k for k, j in enumerate(JOINTS) if j.startswith("A")]
    plat = [k for k, j in enumerate(JOINTS) if j.startswith("B")]
    margin = {
        "glk_base": margins[:, base].min(axis=1),
        "glk_platform": margins[:, plat].min(axis=1),
        "stroke": np.minimum(rho - nominal.rho_min, nominal.rho_max - rho).min(axis=1),
    }
    for name, m in margin.items():
        if (b == name).sum() >= 10:
            assert np.median(m[b == name]) < np.median(m[b != name]), name


def test_strokes_of_tool_tips_put_the_tool_tip_there(nominal, machine):
    """Sliders from tool-tip points: the forward kinematics of those sliders puts U back on the points."""
    x, y, z, alpha_deg, _ = analytic.random_poses(nominal, 50, 3, (-250, -250, 700), (250, 250, 1300))
    d_pu = nominal.l_p1 + 100.0
    U = np.stack(analytic.tool_tip(x, y, z, alpha_deg, d_pu), axis=1)
    rho = analysis.strokes_of_tool_tips(machine, U, d_pu)
    assert np.isfinite(rho).all()
    X, ok = analytic.fk(rho, nominal, X0=np.c_[x, y, z, alpha_deg])
    assert ok.all()
    back = np.stack(analytic.tool_tip(X[:, 0], X[:, 1], X[:, 2], X[:, 3], d_pu), axis=1)
    assert np.abs(back - U).max() < 1e-6
    far = analysis.strokes_of_tool_tips(machine, [[0.0, 5 * nominal.L1, 1000.0]], d_pu)
    assert np.isnan(far).all()  # out of reach: a NaN row, never a number


def test_snapshot_command(tmp_path, capsys, nominal):
    out = tmp_path / "s.html"
    assert cli.main(["snapshot", "--rho", "400", "420", "420", "--out", str(out)]) == 0
    assert out.read_text().startswith("<!DOCTYPE html>")
    rho_min, rho_max = nominal.rho_min, nominal.rho_max  # stroke ends where it does not assemble
    assert (
        cli.main(["snapshot", "--rho", f"{rho_min}", f"{rho_max}", f"{rho_max}", "--out", str(tmp_path / "x.html")])
        == 1
    )
    assert cli.main(["snapshot", "--workspace", str(tmp_path), "--out", str(tmp_path / "y.html")]) == 2
    assert "--workspace" in capsys.readouterr().err


@pytest.mark.crossmachine
def test_two_snapshots_of_one_pose_are_the_same_file(tmp_path):
    """meshcat names objects by uuid1 (the clock and the MAC address); the page replaces them by a counter's,
    so a snapshot is the same file on every run and machine, and each object still finds its geometry."""
    a, b = tmp_path / "a.html", tmp_path / "b.html"
    assert cli.main(["snapshot", "--rho", "400", "420", "420", "--out", str(a)]) == 0
    assert cli.main(["snapshot", "--rho", "400", "420", "420", "--out", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes()
    rec = viewer.SceneRecorder()
    obj = {
        "type": "set_object",
        "path": "/x",
        "object": {
            "object": {
                "uuid": "1a891846-fadd-11ee-8000-0242ac120002",
                "geometry": "48581032-fade-11ee-8000-0242ac120002",
            },
            "geometries": [{"uuid": "48581032-fade-11ee-8000-0242ac120002"}],
        },
    }
    stable = rec._stable(obj)
    assert stable["object"]["object"]["geometry"] == stable["object"]["geometries"][0]["uuid"]
    assert stable["object"]["object"]["uuid"] != stable["object"]["object"]["geometry"]


def _table_transform(snap) -> np.ndarray:
    """The table node's last placement in the scene (4 x 4, machine frame, m)."""
    cmds = [c for c in _page_commands(snap.html()) if c["type"] == "set_transform"]
    return [np.array(c["matrix"]).reshape(4, 4).T for c in cmds if c["path"] == "/meshcat/verne/machine/table"][-1]


def test_the_table_is_drawn_turned_as_it_stands(machine, nominal):
    """machine_at with the table's angles draws the table's box moved about
    the pivot by Rx(A) Rz(C) (built here by hand) from where the level table
    is drawn; the rest of the machine does not move."""
    a, c = np.radians(30.0), np.radians(45.0)
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    Rz = np.array([[np.cos(c), -np.sin(c), 0], [np.sin(c), np.cos(c), 0], [0, 0, 1]])
    pivot = np.array(nominal.table.pivot_mm) * 1e-3
    move = np.eye(4)
    move[:3, :3], move[:3, 3] = Rx @ Rz, pivot - Rx @ Rz @ pivot
    level = viewer.Snapshot(Checker(machine)).machine_at(RHO)
    turned = viewer.Snapshot(Checker(machine)).machine_at(RHO, (30.0, 45.0))
    assert _table_transform(turned) == pytest.approx(move @ _table_transform(level), abs=1e-12)
    assert turned.verdict.table_deg == (30.0, 45.0)
    hood = [
        [np.array(c["matrix"]) for c in _page_commands(s.html()) if c.get("path") == "/meshcat/verne/machine/hood"]
        for s in (level, turned)
    ]
    assert np.array_equal(hood[0][-1], hood[1][-1])

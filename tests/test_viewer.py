"""Meshcat snapshots: one self-contained HTML file, rendered by a real
headless browser with no network; the workspace meshes as closed STL."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh

from verne_mb import cli
from verne_mb.report import viewer
from verne_mb.verdict.checker import Checker
from verne_mb.workspace import sampling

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
    snap = viewer.snapshot(Checker(machine), (400.0, 420.0, 420.0), 100.0, run_dir[0], path, out)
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
    assert "MeshCat.Viewer" in html and len(html) > 850_000  # meshcat's script is inlined


def test_the_scene_holds_machine_workspace_and_animation(page):
    _, snap = page
    tree = snap.recorder.tree
    machine = tree["meshcat"]["verne"]["machine"]
    assert {"rod11", "platform", "spindle", "tool", "hood", "table", "guideway1", "carriage3"} <= set(machine)
    ws = tree["meshcat"]["verne"]["workspace"]
    assert {"P_points", "U_points", "P_surface", "U_surface"} <= set(ws)
    assert tree.animation is not None  # set_animation addresses the root


def _screenshot(html: Path, png: Path, tmp: Path):
    cmd = [BROWSER, "--headless", "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader",
           "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           f"--user-data-dir={tmp}", "--host-resolver-rules=MAP * ~NOTFOUND",
           "--enable-logging=stderr", "--log-level=0", "--window-size=1000,700",
           "--virtual-time-budget=8000", f"--screenshot={png}", html.resolve().as_uri()]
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


def test_binding_constraints_name_real_constraints(run_dir):
    out, summary = run_dir
    data = sampling.load(out)
    names = summary["constraints"]
    feas = sampling.feasible_mask(data, 0, names, ())
    b = viewer.binding_constraints(data, 0, feas, names, (0.0, 1100.0))
    assert len(b) == feas.sum() and set(b) <= set(names)
    assert {"glk_base", "collision", "stroke"} <= set(b)


def test_snapshot_command(tmp_path, capsys):
    out = tmp_path / "s.html"
    assert cli.main(["snapshot", "--rho", "400", "420", "420", "--out", str(out)]) == 0
    assert out.read_text().startswith("<!DOCTYPE html>")
    assert cli.main(["snapshot", "--rho", "0", "1100", "1100", "--out", str(tmp_path / "x.html")]) == 1
    assert cli.main(["snapshot", "--workspace", str(tmp_path), "--out", str(tmp_path / "y.html")]) == 2
    assert "--workspace" in capsys.readouterr().err

"""The comparison and the report: the paper-model agreement bound, causes
of disagreement that hold at their points when checked again from the
spec's formulas and the multibody verdict, a report whose JSON holds every
table of its page, a symbol table that explains every number of the model
file, and a page that a headless browser opens offline."""

from __future__ import annotations

import html
import json
import math
import os
import re
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest

from verne_mb import cli
from verne_mb.kinematics import analytic, closure
from verne_mb.model import params, symbols, tolerances
from verne_mb.report import compare
from verne_mb.verdict.checker import Checker

from .test_geometric import _alpha_eq5, _pointwise
from .test_viewer import BROWSER, _screenshot


@pytest.fixture(scope="module")
def report_run(tmp_path_factory):
    """The report at the default resolution (20 mm), two tool lengths; the
    disagreeing points of each comparison are kept for the cause checks."""
    out = tmp_path_factory.mktemp("report")
    points = {}
    real = compare.compare_runs

    def recording(p, run_dirs, geo, **kw):
        both = real(p, run_dirs, geo, **kw)
        for m, (_, disagreements) in both.items():
            points[m] = disagreements
        return both

    mp = pytest.MonkeyPatch()
    mp.setattr(compare, "compare_runs", recording)
    try:
        assert cli.main(["report", "--tool", "0", "--tool", "200", "--out", str(out)]) == 0
    finally:
        mp.undo()
    return out, points


@pytest.fixture(scope="module")
def report_dir(report_run):
    return report_run[0]


def test_paper_model_agrees_with_the_geometric_method(report_dir):
    c = json.loads((report_dir / "compare_paper.json").read_text())
    for r in c["results"]:
        assert r["iou"] >= 0.99, r
        assert abs(r["volume_sampled_m3"] / r["volume_geometric_m3"] - 1) <= 0.02, r


@pytest.mark.parametrize("model", ["paper", "coal"])
def test_every_disagreement_has_a_named_cause(report_dir, model):
    c = json.loads((report_dir / f"compare_{model}.json").read_text())
    for r in c["results"]:
        assert not [k for k in r["causes"] if k.startswith("unexplained")], r["causes"]
        assert set(r["causes"]) <= set(c["cause_meanings"])


def _rho(p, P):
    rho, _, ok = analytic.ik(P[0], P[1], P[2], p)
    assert ok, P
    return rho


def _multibody_feasible_nearby(checker, p, P, tool, model, tol):
    """Some move of ``tol`` mm along an axis makes the multibody verdict feasible."""
    for d in np.vstack([np.eye(3), -np.eye(3)]) * tol:
        rho, _, ok = analytic.ik(*(P + d), p)
        if ok and checker.check(rho, tool, model).feasible:
            return True
    return False


def _cause_holds(cause, side, P, tool, p, checker, model, tol) -> bool:
    """Check a cause at one point again, from the spec's inequalities and the multibody verdict."""
    x, y, z = P
    d_pu = p.l_p1 + tool
    a = float(_alpha_eq5(p, np.array([x]), np.array([y]))[0])
    if side == "only_sampled":  # a feasible forward sample the geometric method leaves out
        assert checker.check(_rho(p, P), tool, model).feasible, (cause, P)
        if cause == "hood_alpha0_form":  # Eq. 9b at alpha = 0 fails, its pointwise form holds
            return z <= p.z_hood + p.l_p2 and z > p.z_hood + p.l_p2 * math.cos(a)
        if cause == "table_alpha0_form":  # Eq. 9a at alpha = 0 fails, its pointwise form holds
            return z >= p.z_table - d_pu and z + d_pu * math.cos(a) < p.z_table
        if cause == "box_y_eq8":
            return not p.r4 - p.R2 - p.L3 < y < p.L2 + p.R2 - p.r4
        if cause == "coal_allows":  # the paper's interference inequalities fail, coal finds no contact
            paper = checker.check(_rho(p, P), tool, "paper").violations
            return model == "coal" and bool({"slider_leg", "hood", "table"} & set(paper))
        if cause == "discretisation":  # the spec's pointwise verdict flips within tol
            d = np.vstack([np.zeros(3), np.eye(3), -np.eye(3)]) * tol
            v = _pointwise(p, x + d[:, 0], y + d[:, 1], z + d[:, 2], tool)
            return bool(v.any() and not v.all())
    else:  # a point of the geometric workspace the multibody verdict rejects
        rho, _, ok = analytic.ik(x, y, z, p)
        v = checker.check(rho, tool, model) if ok else None
        assert v is None or not v.feasible, (cause, P)
        if cause == "collision":
            return model == "coal" and v is not None and bool(v.collisions)
        if cause == "discretisation":
            return _multibody_feasible_nearby(checker, p, np.asarray(P), tool, model, tol)
    return False


@pytest.mark.parametrize("model", ["paper", "coal"])
def test_each_cause_holds_at_its_points(report_run, nominal, machine, model):
    """Up to 8 points per cause, tool and side: the cause is true there when checked again
    directly, and the points of each side are in the set that side claims and out of the other."""
    out, points = report_run
    tol = json.loads((out / f"compare_{model}.json").read_text())["tolerance_mm"]
    checker = Checker(machine)
    rng = np.random.default_rng(5)
    seen = set()
    for tool, dis in points[model].items():
        for side in ("only_sampled", "only_geometric"):
            pts, causes = dis[side], dis[side + "_causes"]
            for cause in np.unique(causes):
                idx = np.flatnonzero(causes == cause)
                for i in rng.choice(idx, size=min(8, len(idx)), replace=False):
                    assert _cause_holds(str(cause), side, pts[i], tool, nominal, checker, model, tol), (
                        side,
                        str(cause),
                        tool,
                        pts[i],
                    )
                seen.add(str(cause))
    assert seen >= ({"collision"} if model == "coal" else {"table_alpha0_form"})


def test_coal_model_finds_the_real_shapes_cost_workspace(report_dir):
    c = json.loads((report_dir / "compare_coal.json").read_text())
    for r in c["results"]:
        assert r["volume_sampled_m3"] < r["volume_geometric_m3"]
        assert r["causes"].get("collision", 0) > 0


def test_report_json_holds_every_table_of_the_page(report_dir):
    rep = json.loads((report_dir / "report.json").read_text())
    page = (report_dir / "index.html").read_text()
    for key in ("model", "volumes", "compare", "singularity_margins", "findings", "figures", "meshes"):
        assert key in rep
    assert len(rep["volumes"]) == 2 * 2 * 2  # models x tools x points
    for row in rep["volumes"]:  # every row of the volume table is on the page
        assert f"{row['volume_sampled_m3']:.5f}" in page and f"{row['iou']:.4f}" in page
    for k, v in rep["model"]["parameters_mm_deg"].items():
        if k != "provenance":  # symbol, value, unit and meaning on one row
            sym = symbols.describe(k)
            shown = ", ".join(f"{x:g}" for x in v) if isinstance(v, list) else f"{v:g}"
            assert (
                f"<td>{k}</td><td>{shown}</td><td>{html.escape(sym.unit)}</td>"
                f'<td class="text">{html.escape(sym.meaning)}</td>'
            ) in page, k
    for line in rep["findings"].splitlines():
        assert line.startswith("- ") and f"<li>{html.escape(line[2:])}</li>" in page
    for f in rep["figures"]:
        assert (report_dir / f["file"]).is_file()
    assert rep["meshes"] and all((report_dir / m).is_file() for m in rep["meshes"])


def test_every_number_of_the_model_file_has_a_meaning_and_a_unit():
    """Every top-level number (or list of numbers) of the nominal model file is in the symbol table,
    as a length or an angle (the file is in mm and degrees), or a speed of them (the drives' limits)."""
    raw = tomllib.loads(params.NOMINAL_MODEL.read_text(encoding="utf-8"))
    scalars = [k for k, v in raw.items() if isinstance(v, int | float | list)]
    assert {"d1", "L1", "rho_max", "z_table", "tool_lengths"} <= set(scalars)
    for k in scalars:
        sym = symbols.describe(k)
        assert sym.unit in ("mm", "deg", "mm/s", "mm/min") and sym.meaning, k


def test_page_is_self_contained(report_dir):
    """The page opens from disk: every file it references lies in the report folder, nothing on the network."""
    page = (report_dir / "index.html").read_text()
    refs = re.findall(r"<(?:script|img|link|iframe)[^>]+(?:src|href)=\"([^\"]+)\"", page, re.I)
    assert refs and all(not r.startswith(("http", "/", "file:")) and ".." not in r for r in refs), refs
    assert all((report_dir / r).is_file() for r in refs), refs
    outside = set(re.findall(r"https?://[^\s\"'<>)&]+", page))
    assert outside <= {"http://www.w3.org/1999/xhtml"}, outside


def test_no_path_outside_the_report_or_repository(report_dir):
    """Neither the page nor report.json names a machine path (the run used a temporary folder)."""
    for name in ("index.html", "report.json", "compare_coal.json", "compare_paper.json", "tolerance.json"):
        text = (report_dir / name).read_text()
        assert str(report_dir) not in text, name
        assert not re.search(r"(?<![\w.])/(tmp|root|home|work|usr|var)/", text), name


def test_sizes_a_reader_gets(report_dir):
    """index.html at most 3 MB; page, figures, JSON and meshes at most 50 MB (the cache folder apart)."""
    assert (report_dir / "index.html").stat().st_size <= 3e6
    handed = sum(
        f.stat().st_size
        for f in report_dir.rglob("*")
        if f.is_file() and ".cache" not in f.relative_to(report_dir).parts
    )
    assert handed <= 50e6, handed


def test_every_figure_has_a_caption_that_is_not_its_file_name(report_dir):
    rep = json.loads((report_dir / "report.json").read_text())
    page = (report_dir / "index.html").read_text()
    assert len(rep["figures"]) >= 7
    for f in rep["figures"]:
        assert len(f["caption"]) > 80 and Path(f["file"]).name not in f["caption"], f
        assert html.escape(f["caption"]) in page


def test_stage_times_are_their_own_work_and_the_critical_path_ends_at_the_page(report_dir):
    """Each stage's seconds lie within the run (its own work, not the wait for it), its CPU seconds are
    counted, and the critical path is a chain in time that ends with the page."""
    rep = json.loads((report_dir / "report.json").read_text())
    stages = rep["stages"]
    for name, s in stages.items():
        assert {"seconds", "cpu_s", "start_s", "from_cache", "critical"} <= set(s), name
        assert 0 <= s["start_s"] and s["start_s"] + s["seconds"] <= rep["elapsed_s"] + 0.05, (name, s)
        assert s["cpu_s"] >= 0, (name, s)
    # by start (ties, in stages of a rerun read from the cache: in the order they ended)
    path = sorted((k for k, s in stages.items() if s["critical"]), key=lambda k: stages[k]["start_s"])
    assert path and path[-1] == "page", path
    for a, b in zip(path, path[1:]):  # each begins when the one before it has ended
        assert stages[a]["start_s"] + stages[a]["seconds"] <= stages[b]["start_s"] + 0.06, (a, b)


def test_rerun_with_unchanged_inputs_reuses_every_stage(report_dir):
    """The same command again computes no stage: each comes from the cache with the same numbers."""
    before = json.loads((report_dir / "report.json").read_text())
    assert cli.main(["report", "--tool", "0", "--tool", "200", "--out", str(report_dir)]) == 0
    after = json.loads((report_dir / "report.json").read_text())
    stages = {k: v for k, v in after["stages"].items() if k != "page"}
    assert stages and all(v["from_cache"] for v in stages.values()), stages
    assert [r["iou"] for r in after["volumes"]] == [r["iou"] for r in before["volumes"]]


def test_refined_forward_set_is_the_multibody_verdict_on_its_boundary(report_run, nominal, machine):
    """Voxels on the boundary of the refined forward set, checked again one by one by the full cold solve
    (Checker.check, the closed-form inverse kinematics first), have the verdict the grid gives them."""
    _, points = report_run
    checker = Checker(machine)
    rng = np.random.default_rng(3)
    for model in ("paper", "coal"):
        for tool, dis in points[model].items():
            occ, _ = dis["grids"]["P"]
            edge = compare._edges(occ.grid)
            idx = np.argwhere(edge)
            for i in rng.choice(len(idx), size=12, replace=False):
                P = occ.origin_mm + idx[i] * occ.voxel_mm
                rho, _, ok = analytic.ik(*P, nominal)
                feasible = bool(ok) and checker.check(rho, tool, model, margins=False).feasible
                assert feasible == bool(occ.grid[tuple(idx[i])]), (model, tool, P)


def test_tool_tips_taken_back_to_P_per_column_give_the_same_strokes(nominal):
    """The comparison's shortcut for tool tips (one fixed point per vertical column) against the
    pointwise inverse kinematics of each tool tip."""
    from verne_mb.kinematics import inverse

    rng = np.random.default_rng(1)
    x, y = np.round(rng.uniform(-300, 200, 200) / 8) * 8, np.round(rng.uniform(-300, 300, 200) / 8) * 8
    U = np.c_[np.repeat(x, 6), np.repeat(y, 6), rng.uniform(900, 1450, 1200)]
    a, ok_a = inverse.strokes_of_many_points(nominal, U, 250.0)
    b, _, ok_b = compare._strokes(closure.build(nominal), U, 250.0)
    assert ok_a.sum() > 600 and (ok_a == ok_b).all()
    assert np.nanmax(np.abs(a - b)) < 1e-9


@pytest.mark.skipif(BROWSER is None, reason="no Chromium installed (.ci/run installs Debian's chromium)")
def test_page_opens_in_a_headless_browser_offline(report_dir, tmp_path):
    console = _screenshot(report_dir / "index.html", tmp_path / "report.png", tmp_path / "profile")
    errors = [c for c in console if ("Uncaught" in c or "rror" in c or "net::" in c) and "GL Driver" not in c]
    assert not errors, errors
    assert (tmp_path / "report.png").stat().st_size > 10_000


def test_compare_command_writes_compare_json(tmp_path, capsys):
    out = tmp_path / "cmp"
    assert (
        cli.main(["compare", "--tool", "100", "--collisions", "paper", "--step", "50", "--out", str(out), "--json"])
        == 0
    )
    printed = json.loads(capsys.readouterr().out)
    c = json.loads((out / "compare.json").read_text())
    assert c["collisions"] == printed["collisions"] == "paper"
    for r in c["results"]:
        # IoU is the voxels in both over the voxels in either (the definition, from the file's own counts)
        either = r["voxels_sampled"] + r["voxels_geometric"] - r["voxels_both"]
        assert r["iou"] == pytest.approx(r["voxels_both"] / either, rel=1e-12)
        assert r["voxels_only_sampled"] == r["voxels_sampled"] - r["voxels_both"]
        assert r["voxels_only_geometric"] == r["voxels_geometric"] - r["voxels_both"]
        # every point is counted once, as agreeing or on one side only, and every disagreement has a cause
        assert r["sampled_poses"] == r["agree_sampled"] + r["only_sampled"]
        assert r["geometric_points"] == r["agree_geometric"] + r["only_geometric"]
        assert r["agree"] == r["agree_sampled"] + r["agree_geometric"]
        assert sum(r["causes"].values()) == r["only_sampled"] + r["only_geometric"]
        # the Hausdorff distance is the distance between the two points it names
        gap = np.linalg.norm(np.subtract(r["hausdorff_at_mm"], r["hausdorff_to_mm"]))
        assert r["hausdorff_mm"] == pytest.approx(gap, abs=1e-9)
    # the volumes compared are those the two methods wrote in their own runs
    sampled = json.loads((out / "sample" / "summary.json").read_text())["results"]
    geometric = json.loads((out / "geometric" / "summary.json").read_text())["results"]
    for r in c["results"]:
        (s,) = [x for x in sampled if x["tool_mm"] == r["tool_mm"] and x["point"] == r["point"]]
        (g,) = [x for x in geometric if x["tool_mm"] == r["tool_mm"] and x["point"] == r["point"]]
        assert r["volume_sampled_m3"] == s["volume_m3"] and r["volume_geometric_m3"] == g["volume_m3"]
    keys = {
        "tool_mm",
        "point",
        "volume_sampled_m3",
        "volume_geometric_m3",
        "iou",
        "hausdorff_mm",
        "agree",
        "only_sampled",
        "only_geometric",
        "causes",
    }
    assert [r["point"] for r in c["results"]] == ["P", "U"] and all(keys <= set(r) for r in c["results"])


def test_stage_runner_recomputes_only_what_depends_on_a_changed_input(tmp_path):
    """Two stages, b reading a: a rerun computes nothing; a new input of b recomputes b only; a new input
    of a recomputes both (b's key holds a's); the results come back equal from the compressed cache."""
    from verne_mb.report.stages import Runner, Stage

    calls = []

    def run(inputs_a, inputs_b):
        r = Runner(tmp_path / "cache")
        a = r.run(Stage("a", inputs_a, lambda prog: calls.append("a") or np.arange(5)))
        b = r.run(Stage("b", inputs_b, lambda prog: calls.append("b") or {"sum": int(a.sum())}, after=("a",)))
        return a, b, r

    a, b, _ = run({"x": 1}, {"y": 1})
    assert calls == ["a", "b"] and b == {"sum": 10}
    a2, b2, r = run({"x": 1}, {"y": 1})
    assert calls == ["a", "b"] and (a2 == a).all() and b2 == b
    assert all(from_cache for _, from_cache in r.times.values())
    run({"x": 1}, {"y": 2})
    assert calls == ["a", "b", "b"]
    run({"x": 2}, {"y": 2})
    assert calls == ["a", "b", "b", "a", "b"]
    assert len(list((tmp_path / "cache").glob("*.pkl.gz"))) == 2  # one result kept per stage


def _sleeping_stage(name, seconds, after=()):
    from verne_mb.report.stages import Stage

    return Stage(name, {"s": seconds}, lambda prog: time.sleep(seconds) or os.getpid(), after=after, cached=False)


def test_critical_path_holds_a_forked_stage_only_when_the_run_waited_for_it(tmp_path):
    """A forked stage still working when the main process waits for it is on the critical path; one that
    had ended by then ran beside it. With inline stages everything runs in this process, once."""
    from verne_mb.report.stages import Runner

    with Runner(tmp_path / "a") as r:  # the main process waits for the long forked stage
        wait = r.start(_sleeping_stage("long", 1.5))
        r.run(_sleeping_stage("short", 0.0))
        assert wait() != os.getpid() and wait() == wait()  # another process; waited for once
        r.run(_sleeping_stage("last", 0.0))
    assert r.critical_path() == ["long", "last"]
    with Runner(tmp_path / "b") as r:  # the forked stage ends while the main process works
        wait = r.start(_sleeping_stage("quick", 0.0))
        r.run(_sleeping_stage("slow", 1.5))
        wait()
        r.run(_sleeping_stage("last", 0.0))
    assert r.critical_path() == ["slow", "last"]
    r = Runner(tmp_path / "c", inline=True)
    wait = r.start(_sleeping_stage("inline", 0.0))
    assert wait() == os.getpid() and wait() == os.getpid() and [s[1] for s in r.steps] == ["inline"]


def test_what_ran_after_a_fork_is_never_before_the_forked_stage_on_the_critical_path(tmp_path):
    """However fast a stage run after a fork ends (here within the slack of the fork's start), it ran beside
    the forked stage, not before it: the path is the forked stage and what followed the wait."""
    from verne_mb.report.stages import Runner

    r = Runner(tmp_path / "d")
    r.steps[:] = [("fork", "long"), ("run", "short"), ("wait", "long", 0.02, 1.5), ("run", "last")]
    r.spans.update({"long": (0.0, 1.5), "short": (0.001, 0.01), "last": (1.5, 1.6)})
    assert r.critical_path() == ["long", "last"]
    r.steps[:] = [("run", "first"), ("fork", "long"), ("wait", "long", 0.3, 1.5), ("run", "last")]
    r.spans.update({"first": (0.0, 0.2), "long": (0.2, 1.5)})
    assert r.critical_path() == ["first", "long", "last"]  # what ran before the fork does precede it


def test_slices_of_the_geometric_workspace_are_its_classifier_at_each_point(nominal):
    """The slice figure's geometric workspace (all heights classified per column at once) against the
    pointwise classifier of the geometric method at random points of the grid."""
    from types import SimpleNamespace

    from verne_mb.geometric import method as geometric
    from verne_mb.report import figures

    gm = geometric.GeometricModel(nominal)
    rng = np.random.default_rng(5)
    # a window about the workspace's edge at large x (the grid reaches 40 mm beyond the samples)
    pose = np.c_[rng.uniform(170, 230, 200), rng.uniform(-30, 30, 200), rng.uniform(700, 1100, 200)]
    runs = {"paper": ({"pose": pose}, np.ones(200, bool))}
    heights = figures.slice_heights(gm, 0.0)
    X, Y, zs_of, inside_of = figures.geometric_slices(
        gm, SimpleNamespace(z=np.arange(600, 1400, 5.0)), runs, heights, 0
    )
    assert len(zs_of) == 3 and all(abs(z - h) <= 2.5 for z, h in zip(zs_of, heights))
    counts = []
    for zs in set(zs_of):
        k = rng.choice(X.size, 600, replace=False)
        inside, _ = geometric.classify(gm, X.ravel()[k], Y.ravel()[k], np.full(len(k), zs), 0.0)
        assert (inside == inside_of[zs].ravel()[k]).all(), zs
        counts.append(inside.sum())
    assert 0 < sum(counts) < 600 * len(counts)  # points on both sides of the boundary were checked


def test_place_of_the_largest_coal_distance_is_a_collision_the_paper_does_not_see(report_dir, nominal, machine):
    """Where the coal rows' Hausdorff distance is reached: the far voxel of the forward set is feasible on the
    multibody model, the point midway to the geometric boundary collides (coal) but passes the paper's
    inequalities, so the geometric method keeps it: checked again by the full cold solve."""
    checker = Checker(machine)
    c = json.loads((report_dir / "compare_coal.json").read_text())
    for r in c["results"]:
        if r["point"] != "P" or r["hausdorff_on"] != "sampled":
            continue
        at, to = np.array(r["hausdorff_at_mm"]), np.array(r["hausdorff_to_mm"])
        assert abs(np.linalg.norm(at - to) - r["hausdorff_mm"]) < 1e-6
        rho, _, ok = analytic.ik(*at, nominal)
        assert ok and checker.check(rho, r["tool_mm"], "coal", margins=False).feasible, r
        rho, _, ok = analytic.ik(*(0.5 * (at + to)), nominal)
        coal = checker.check(rho, r["tool_mm"], "coal", margins=False)
        assert ok and "collision" in coal.violations and coal.collisions, r
        assert checker.check(rho, r["tool_mm"], "paper", margins=False).feasible, r


def test_the_usable_box_and_cube_are_feasible_inside_by_the_one_pose_check(report_dir, nominal, machine):
    """Per tool length report.json has a verified largest box and cube; their corners, centres and random
    interior points, taken to strokes by the paper's closed form and judged one at a time by the full
    verdict (Checker.check, coal), are feasible: another path than the batch verification that found them."""
    rep = json.loads((report_dir / "report.json").read_text())
    rows = rep["usable_volume"]
    assert [r["tool_mm"] for r in rows] == [0.0, 200.0]
    checker = Checker(machine)
    rng = np.random.default_rng(2)
    for r in rows:
        for kind in ("largest_box", "largest_cube"):
            u = r[kind]
            assert u["verified"] and u["volume_m3"] > 0.02, (kind, u)
            lo, hi = np.array(u["min_mm"]), np.array(u["max_mm"])
            corners = np.array([[(lo, hi)[b >> k & 1][k] for k in range(3)] for b in range(8)])
            pts = np.vstack([corners, 0.5 * (lo + hi), lo + rng.uniform(size=(12, 3)) * (hi - lo)])
            P, _, ok = analytic.platform_of_tool_tip(pts, nominal.l_p1 + r["tool_mm"], nominal)
            rho, _, ok2 = analytic.ik(P[:, 0], P[:, 1], P[:, 2], nominal)
            assert ok.all() and ok2.all()
            for rho_i in rho:
                v = checker.check(rho_i, r["tool_mm"], "coal", margins=False)
                assert v.feasible, (kind, r["tool_mm"], rho_i, v.violations)
        if r["largest_cube"]["edge_mm"]:
            assert np.ptp(r["largest_cube"]["size_mm"]) < 1e-6  # a cube
            assert r["largest_box"]["volume_m3"] >= r["largest_cube"]["volume_m3"] - 1e-12


def test_the_report_has_its_tolerance_section_from_the_tolerance_study(report_dir):
    page = (report_dir / "index.html").read_text()
    tol = json.loads((report_dir / "tolerance.json").read_text())
    assert "<h2>Manufacturing tolerances</h2>" in page
    for name in ("tolerance_ranking.png", "tolerance_worst_case_maps.png", "tolerance_histograms.png"):
        assert f'src="figures/{name}"' in page and (report_dir / "figures" / name).is_file()
    first = tol["sensitivity"]["ranking"]["position_mm"][0]
    assert first["parameter"] in page and tol["machines"]


def test_a_bad_tolerance_file_stops_the_report_before_anything_runs(tmp_path, capsys):
    bad = tmp_path / "t.toml"
    bad.write_text(tolerances.DEFAULT_FILE.read_text().replace("A = 0.05", "A = -0.05", 1))
    assert cli.main(["report", "--tolerances", str(bad), "--out", str(tmp_path / "r")]) == 2
    assert "bounds.A" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_the_first_screen_answers_the_first_question(report_dir):
    """Before any table: the usable machining box at the first tool length (its size and volume as report.json
    has them) and what the verdict fails beyond its faces; then the findings as a list, each cause code explained
    where it first appears."""
    rep = json.loads((report_dir / "report.json").read_text())
    page = (report_dir / "index.html").read_text()
    box = rep["usable_volume"][0]["largest_box"]
    size = " x ".join(f"{v:.0f}" for v in box["size_mm"])
    assert f"{size} mm" in rep["headline"] and f"{box['volume_m3']:.4f} m^3" in rep["headline"]
    bound = {c for f in box["beyond_faces"].values() for c in f["causes"]}
    assert bound and any(c in rep["headline"] for c in bound)
    assert page.index(html.escape(rep["headline"])) < page.index("<table")
    text = rep["findings"]
    for code, meaning in compare.CAUSES.items():
        if f"{code} (" in text:
            first = text.index(f"{code} (")
            assert text.index(meaning) > first and text.index(meaning) - first < len(code) + 20, code

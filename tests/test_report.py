"""The comparison and the report: the paper-model agreement bound, causes
that account for every disagreement, a report whose JSON holds every table
of its page, and a page that a headless browser opens offline."""

from __future__ import annotations

import html
import json
import re

import pytest

from verne_mb import cli

from .test_viewer import BROWSER, _screenshot


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    # the default resolution (20 mm), two tool lengths
    assert cli.main(["report", "--tool", "0", "--tool", "200", "--out", str(out)]) == 0
    return out


def test_paper_model_agrees_with_the_geometric_method(report_dir):
    c = json.loads((report_dir / "compare_paper.json").read_text())
    for r in c["results"]:
        assert r["iou"] >= 0.99, r
        assert abs(r["volume_sampled_m3"] / r["volume_geometric_m3"] - 1) <= 0.02, r


@pytest.mark.parametrize("model", ["paper", "coal"])
def test_every_disagreement_has_a_counted_cause(report_dir, model):
    c = json.loads((report_dir / f"compare_{model}.json").read_text())
    for r in c["results"]:
        assert sum(r["causes"].values()) == r["only_sampled"] + r["only_geometric"], r
        named = {k for k in r["causes"] if not k.startswith("unexplained")}
        assert named <= set(c["cause_meanings"])
        assert not [k for k in r["causes"] if k.startswith("unexplained")], r["causes"]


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
    for k in rep["model"]["parameters_mm_deg"]:
        if k != "provenance":
            assert f"<td>{k}</td>" in page
    assert html.escape(rep["findings"][:60]) in page
    for f in rep["figures"]:
        assert (report_dir / f).is_file()
    assert rep["meshes"] and all((report_dir / m).is_file() for m in rep["meshes"])


def test_page_is_self_contained(report_dir):
    page = (report_dir / "index.html").read_text()
    assert not re.search(r"<(script|img|link|iframe)[^>]+(src|href)=\"(?!data:)", page, re.I)
    outside = set(re.findall(r"https?://[^\s\"'<>)&]+", page))
    assert outside <= {"http://www.w3.org/1999/xhtml"}, outside


@pytest.mark.skipif(BROWSER is None, reason="no Chromium installed (.ci/run installs Debian's chromium)")
def test_page_opens_in_a_headless_browser_offline(report_dir, tmp_path):
    console = _screenshot(report_dir / "index.html", tmp_path / "report.png", tmp_path / "profile")
    errors = [c for c in console if ("Uncaught" in c or "rror" in c or "net::" in c) and "GL Driver" not in c]
    assert not errors, errors
    assert (tmp_path / "report.png").stat().st_size > 10_000


def test_compare_command_writes_compare_json(tmp_path, capsys):
    out = tmp_path / "cmp"
    assert cli.main(["compare", "--tool", "100", "--collisions", "paper", "--step", "50",
                     "--out", str(out), "--json"]) == 0
    c = json.loads(capsys.readouterr().out)
    assert c == json.loads((out / "compare.json").read_text())
    assert c["collisions"] == "paper"
    keys = {"tool_mm", "point", "volume_sampled_m3", "volume_geometric_m3", "iou", "hausdorff_mm", "agree",
            "only_sampled", "only_geometric", "causes"}
    assert [r["point"] for r in c["results"]] == ["P", "U"] and all(keys <= set(r) for r in c["results"])

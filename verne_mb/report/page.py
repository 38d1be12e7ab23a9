"""The verification report: forward sampling against the geometric method.

``build(p, out_dir)`` runs forward sampling in both interference models,
the geometric method and the comparison for the model's tool lengths, and
writes ``index.html`` (one self-contained page: tables, figures as inline
PNG, the 3-D viewer), ``report.json`` (every table of the page), the PNG
figures and the workspace meshes (STL, in the sampling directories).
Lengths in mm, volumes in m^3, angles in degrees.
"""

from __future__ import annotations

import base64
import html
import json
import math
import time
from pathlib import Path

import numpy as np

from verne_mb import files
from verne_mb.geometric import method as geometric
from verne_mb.kinematics import closure
from verne_mb.model import symbols
from verne_mb.model.params import Params
from verne_mb.report import analysis, compare, figures, viewer
from verne_mb.verdict.checker import Checker
from verne_mb.workspace import sampling, volumes

MODELS = ("paper", "coal")


def findings(tables, compare_results) -> str:
    """A short paragraph generated from the numbers."""

    def rows(model, point="P"):
        return [r for r in tables if r["model"] == model and r["point"] == point]

    paper, coal = rows("paper"), rows("coal")
    dv = [abs(r["volume_sampled_m3"] - r["volume_geometric_m3"]) / r["volume_geometric_m3"] for r in paper]
    iou_paper = min(r["iou"] for r in paper)
    causes_paper: dict = {}
    for r in compare_results["paper"]["results"]:
        if r["point"] == "P":
            for k, v in r["causes"].items():
                causes_paper[k] = causes_paper.get(k, 0) + v
    loss = [(r["tool_mm"], 1 - r["volume_sampled_m3"] / r["volume_geometric_m3"]) for r in coal]
    causes_coal: dict = {}
    for r in compare_results["coal"]["results"]:
        if r["point"] == "P":
            for k, v in r["causes"].items():
                causes_coal[k] = causes_coal.get(k, 0) + v
    hd = max((r["hausdorff_mm"] for r in coal if r["hausdorff_mm"] is not None), default=math.nan)
    text = (
        f"With the paper's interference model (the inequalities of its section C), forward sampling of "
        f"the multibody model and the paper's geometric method agree: the volumes of P differ by at most "
        f"{100 * max(dv):.2f}% over the tool lengths, and the intersection over union of the two sets is at "
        f"least {iou_paper:.4f}. The points in one set only are explained by "
        + (", ".join(f"{k} ({v})" for k, v in sorted(causes_paper.items(), key=lambda kv: -kv[1])) or "nothing")
        + ". With the real shapes checked by coal, the machine reaches "
        + ", ".join(f"{100 * (1 - f):.1f}%" for _, f in loss)
        + " of the geometric method's volume of P for tool lengths "
        + ", ".join(f"{t:g}" for t, _ in loss)
        + " mm; the disagreements are "
        + (", ".join(f"{k} ({v})" for k, v in sorted(causes_coal.items(), key=lambda kv: -kv[1])) or "none")
        + f", and the two boundaries lie up to {hd:.0f} mm apart. 'collision' marks workspace that the "
        "geometric method claims but where a rod, the platform, the spindle or the tool meets the hood, the "
        "table, a guideway or a carriage; 'coal_allows' marks poses the paper's box excludes (Eq. 7, 9 at "
        "alpha = 0) that touch nothing."
    )
    return text


def build(p: Params, out_dir, *, step_mm: float = 20.0, tools=None, workers=None, progress=None) -> dict:
    """Run everything and write the report; returns ``report.json``'s object.

    Args:
        p: the model.
        out_dir: the report directory.
        step_mm: grid step of the forward sampling (both models), mm.
        tools: tool lengths l_u, mm (default: the model's).
        workers: sampling worker processes.
        progress: called with (stage label, done, total).
    """
    out = files.prepare_directory(out_dir, "--out")
    figs = out / "figures"
    figs.mkdir(exist_ok=True)
    tools = tuple(float(t) for t in (tools if tools is not None else p.tool_lengths))
    t0 = time.perf_counter()
    plan = sampling.Plan.make(p, step_mm=step_mm)
    summaries = {}
    stages = 2 * len(MODELS) + 2
    stage = 0

    def tick(label):
        nonlocal stage
        stage += 1
        if progress:
            progress(label, stage, stages)

    for model in MODELS:
        summaries[model] = sampling.run(p, plan, tools, model, out / f"sample_{model}", workers=workers)
        tick(f"sampled ({model})")
    geo = geometric.run(p, tools, out / "geometric")
    tick("geometric method")
    comparisons, disagreements = {}, {}
    for model in MODELS:
        comparisons[model], disagreements[model] = compare.compare_run(p, out / f"sample_{model}", geo, model)
        files.write_json(out / f"compare_{model}.json", comparisons[model])
        tick(f"compared ({model})")
    tables = []
    for model in MODELS:
        for r in comparisons[model]["results"]:
            s = next(
                x for x in summaries[model]["results"] if x["tool_mm"] == r["tool_mm"] and x["point"] == r["point"]
            )
            tables.append(
                {
                    "model": model,
                    **{
                        k: r[k]
                        for k in (
                            "tool_mm",
                            "point",
                            "volume_sampled_m3",
                            "volume_geometric_m3",
                            "iou",
                            "hausdorff_mm",
                            "only_sampled",
                            "only_geometric",
                        )
                    },
                    "volume_stderr_m3": s["volume_stderr_m3"],
                    "difference_pct": 100 * (r["volume_sampled_m3"] / r["volume_geometric_m3"] - 1),
                    "causes": r["causes"],
                    "mesh": s.get("mesh", {}).get("stl"),
                }
            )
    fig_list = [figures.volume_figure(tables, figs / "volumes.png")]
    data0 = {m: sampling.load(out / f"sample_{m}") for m in MODELS}
    names = {m: summaries[m]["constraints"] for m in MODELS}
    feas0 = {m: volumes.feasible_mask(data0[m], 0, names[m], ()) for m in MODELS}
    gm = geometric.GeometricModel(p)
    ws = geometric.scan(gm, (tools[0],), dz=5.0, dalpha_deg=0.2, dt_mm=1.0)
    lo, hi = gm.I2(0.0)
    z_lo, z_hi = gm.z_range(tools[0])
    heights = (max(z_lo + 20, lo - 30), 0.5 * (lo + hi), min(hi + 120, z_hi - 20))
    fig_list.append(
        figures.slice_figure(
            gm,
            ws,
            {m: (data0[m], feas0[m]) for m in MODELS},
            disagreements,
            tools[0],
            heights,
            step_mm,
            figs / "slices.png",
            MODELS,
        )
    )
    binding = analysis.binding_constraints(data0["coal"], 0, feas0["coal"], names["coal"], (p.rho_min, p.rho_max))
    fig_list.append(figures.binding_figure(data0["coal"], feas0["coal"], binding, figs / "binding.png", step_mm))
    checker = Checker(closure.build(p))
    margins = analysis.singularity_margins(checker.machine, data0["coal"], feas0["coal"])
    fig_list.append(figures.singularity_figure(data0["coal"], margins, figs / "singularity.png"))
    fig_list += [out / "geometric" / f for f in geo.get("figures", [])]
    snap = viewer.snapshot(checker, p.home_rho, tools[0], out / "sample_coal")
    snap.save(out / "viewer.html")
    text = findings(tables, comparisons)
    parameters = {k: v for k, v in p.raw.items() if not isinstance(v, dict)}
    report = {
        "title": "VERNE parallel module: multibody workspace against the paper's geometric method",
        "model": {
            "source": p.source,
            "provenance": p.provenance,
            "parameters_mm_deg": parameters,
            "symbols": _symbol_table(parameters),
            "housings_deg": p.housings,
            "glk": {"delta_deg": p.glk_delta_deg, "beta_max_deg": p.glk_beta_max_deg},
        },
        "sampling": {"plan": plan.describe(), "status_counts": {m: summaries[m]["status_counts"] for m in MODELS}},
        "geometric": {"steps": geo["steps"]},
        "volumes": tables,
        "compare": comparisons,
        "singularity_margins": margins.stats(),
        "findings": text,
        "figures": [str(f.relative_to(out)) for f in fig_list],
        "meshes": sorted(str(f.relative_to(out)) for f in out.glob("sample_*/meshes/*.stl")),
        "elapsed_s": time.perf_counter() - t0,
    }
    files.write_json(out / "report.json", _plain(report))
    files.write_text(out / "index.html", _page(report, out, snap.html()))
    tick("report written")
    return report


def _plain(obj):
    """``obj`` with numpy scalars and tuples turned into JSON's own types."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _symbol_table(parameters: dict) -> dict:
    """Meaning and unit of the model's parameters, then of the report's other symbols."""
    keys = [k for k in parameters if k != "provenance"]
    keys += [k for k in symbols.SYMBOLS if k not in parameters]
    return {k: {"meaning": symbols.describe(k).meaning, "unit": symbols.describe(k).unit} for k in keys}


def _img(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img src="data:image/png;base64,{data}" alt="{html.escape(path.name)}">'


def _value(v) -> str:
    if isinstance(v, list | tuple):
        return ", ".join(f"{x:g}" if isinstance(x, int | float) else str(x) for x in v)
    return f"{v:g}" if isinstance(v, int | float) else str(v)


def _page(report: dict, out: Path, viewer_html: str) -> str:
    e = html.escape
    par = report["model"]["parameters_mm_deg"]
    sym = report["model"]["symbols"]
    par_rows = "".join(
        f"<tr><td>{e(k)}</td><td>{e(_value(v))}</td><td>{e(sym[k]['unit'])}</td>"
        f'<td class="text">{e(sym[k]["meaning"])}</td></tr>'
        for k, v in par.items()
        if k != "provenance"
    )
    other_rows = "".join(
        f'<tr><td>{e(k)}</td><td>{e(s["unit"])}</td><td class="text">{e(s["meaning"])}</td></tr>'
        for k, s in sym.items()
        if k not in par
    )
    vol_rows = "".join(
        f"<tr><td>{r['model']}</td><td>{r['tool_mm']:g}</td><td>{r['point']}</td>"
        f"<td>{r['volume_sampled_m3']:.5f} &plusmn; {r['volume_stderr_m3']:.5f}</td>"
        f"<td>{r['volume_geometric_m3']:.5f}</td><td>{r['difference_pct']:+.2f}%</td><td>{r['iou']:.4f}</td>"
        f"<td>{_hausdorff(r['hausdorff_mm'])}</td><td>{r['only_sampled']}</td><td>{r['only_geometric']}</td>"
        f"<td>{e(', '.join(f'{k}: {v}' for k, v in r['causes'].items()))}</td></tr>"
        for r in report["volumes"]
    )
    meanings = "".join(f"<li><b>{e(k)}</b>: {e(v)}</li>" for k, v in compare.CAUSES.items())
    figures_html = "".join(
        f"<figure>{_img(out / f)}<figcaption>{e(f)}</figcaption></figure>" for f in report["figures"]
    )
    sing = report["singularity_margins"]
    srcdoc = html.escape(viewer_html, quote=True)
    return f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{e(report["title"])}</title>
<style>
body {{ font-family: sans-serif; margin: 2em auto; max-width: 1250px; color: #222; }}
table {{ border-collapse: collapse; font-size: 0.85em; margin: 1em 0; }}
td, th {{ border: 1px solid #bbb; padding: 3px 7px; text-align: right; }}
th {{ background: #eee; }} td:first-child, td.text {{ text-align: left; }}
img {{ max-width: 100%; }} figure {{ margin: 1.5em 0; }} figcaption {{ color: #666; font-size: 0.8em; }}
iframe {{ width: 100%; height: 640px; border: 1px solid #bbb; }}
.findings {{ background: #f4f7fb; padding: 1em; border-left: 4px solid #4c72b0; }}
</style></head><body>
<h1>{e(report["title"])}</h1>
<h2>Findings</h2><p class="findings">{e(report["findings"])}</p>
<h2>Workspace volumes</h2>
<table><tr><th>interference</th><th>tool mm</th><th>point</th><th>sampled m&sup3;</th><th>geometric m&sup3;</th>
<th>difference</th><th>IoU</th><th>Hausdorff mm</th><th>only sampled</th><th>only geometric</th><th>causes</th></tr>
{vol_rows}</table>
<p>Causes of disagreement:</p><ul>{meanings}</ul>
<h2>3-D viewer</h2><p>The machine at its home pose and the workspace of the coal model (tool
{report["volumes"][0]["tool_mm"]:g} mm): points coloured by binding constraint, surfaces; layers toggle in
the controls.</p>
<iframe srcdoc="{srcdoc}"></iframe>
<h2>Figures</h2>{figures_html}
<h2>Singularity margins</h2>
<p>Serial margin (smallest rod angle to the horizontal) over the feasible samples: minimum
{_number(sing["serial_margin_deg_min"], ".2f")} deg, median {_number(sing["serial_margin_deg_median"], ".2f")} deg.
Parallel margin (sigma_min of the passive closure Jacobian) on {sing["sigma_samples"]} samples: minimum
{_number(sing["sigma_min_min"], ".4g")}, median {_number(sing["sigma_min_median"], ".4g")}.</p>
<h2>Model</h2><p>{e(report["model"]["provenance"])}</p><p>Source: {e(str(report["model"]["source"]))}</p>
<p>The paper's fixed frame: origin O, z pointing down.</p>
<table><tr><th>symbol</th><th>value</th><th>unit</th><th>meaning</th></tr>{par_rows}</table>
<p>Other symbols of this report:</p>
<table><tr><th>symbol</th><th>unit</th><th>meaning</th></tr>{other_rows}</table>
<p>Sampling: {e(json.dumps(report["sampling"]["plan"]))};
geometric steps: {e(json.dumps(report["geometric"]["steps"]))}; {report["elapsed_s"]:.0f} s.</p>
</body></html>
"""


def _number(v, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def _hausdorff(v) -> str:
    return "n/a" if v is None else f"{v:.0f}"

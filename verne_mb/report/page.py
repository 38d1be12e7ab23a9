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

from verne_mb.geometric import method as geometric
from verne_mb.model.params import Params
from verne_mb.report import compare, viewer
from verne_mb.workspace import sampling

MODELS = ("paper", "coal")


def _fig_paths(out: Path) -> Path:
    d = out / "figures"
    d.mkdir(parents=True, exist_ok=True)
    return d


def _volume_figure(tables, path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, point in zip(axes, ("P", "U")):
        rows = [r for r in tables if r["point"] == point]
        tools = sorted({r["tool_mm"] for r in rows})
        for model, style in (("paper", "o-"), ("coal", "s-")):
            ax.plot(tools, [next(r["volume_sampled_m3"] for r in rows if r["tool_mm"] == t and r["model"] == model)
                            for t in tools], style, label=f"forward sampling, {model} model")
        ax.plot(tools, [next(r["volume_geometric_m3"] for r in rows if r["tool_mm"] == t) for t in tools],
                "k--", label="geometric method (paper)")
        ax.set_title("platform centre P" if point == "P" else "tool tip U")
        ax.set_xlabel("tool length l_u (mm)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("workspace volume (m^3)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


_CAUSE_COLOURS = {"collision": "tab:red", "coal_allows": "tab:green", "hood_alpha0_form": "tab:cyan",
                  "table_alpha0_form": "tab:olive", "box_y_eq8": "tab:brown", "discretisation": "tab:gray"}


def _slice_figure(gm, ws, runs, disagreements, tool, heights, step_mm, path: Path) -> Path:
    """Slices z = const: feasible forward samples, the geometric slice's kept
    arcs, and the disagreeing points coloured by cause, for both models."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(MODELS), len(heights), figsize=(5 * len(heights), 4.6 * len(MODELS)),
                             sharex=True, sharey=True, squeeze=False)
    rows = ws.f1[tool]
    for i, model in enumerate(MODELS):
        data, feas = runs[model]
        dis = disagreements[model][tool]
        for j, z0 in enumerate(heights):
            ax = axes[i, j]
            zs = ws.z[int(np.argmin(np.abs(ws.z - z0)))]
            for _, a_deg, x0, _, x1, _ in rows[np.isclose(rows[:, 0], zs)][::2]:
                c, a, beta = gm.ellipse(math.radians(a_deg))
                x = np.linspace(min(x0, x1), max(x0, x1), 20)
                ax.plot(x, beta * np.sqrt(np.clip(1 - ((x - c) / a) ** 2, 0, 1)), color="0.75", lw=0.5)
            P = data["pose"][feas, :3]
            near = np.abs(P[:, 2] - zs) <= step_mm / 2
            ax.scatter(P[near, 0], P[near, 1], s=3, color="tab:blue", label="forward samples")
            for key, label in (("only_sampled", "only sampled"), ("only_geometric", "only geometric")):
                pts, causes = dis[key], dis[key + "_causes"]
                sel = np.abs(pts[:, 2] - zs) <= step_mm / 2 if len(pts) else np.zeros(0, bool)
                for cause in np.unique(causes[sel]) if len(pts) else []:
                    m = sel & (causes == cause)
                    ax.scatter(pts[m, 0], pts[m, 1], s=9, marker="x" if key == "only_geometric" else "+",
                               color=_CAUSE_COLOURS.get(cause, "k"), label=f"{label}: {cause}")
            ax.set_title(f"{model} model, z = {zs:.0f} mm")
            ax.set_aspect("equal")
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_ylabel("y (mm)")
            if i == len(MODELS) - 1:
                ax.set_xlabel("x (mm)")
            handles, labels = ax.get_legend_handles_labels()
            uniq = dict(zip(labels, handles))
            ax.legend(uniq.values(), uniq.keys(), fontsize=6, loc="upper right")
    fig.suptitle(f"Slices of the workspace of P (tool {tool:g} mm): grey arcs = geometric method")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _binding_figure(data, feas, binding, path: Path, step_mm: float) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    P = data["pose"][feas, :3]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    zmid = np.median(P[:, 2])
    for ax, (sel, xi, yi, title) in zip(axes, (
            (np.abs(P[:, 2] - zmid) <= step_mm / 2, 0, 1, f"slice z = {zmid:.0f} mm (x, y)"),
            (np.abs(P[:, 1]) <= step_mm / 2, 0, 2, "section y = 0 (x, z)"))):
        for name in np.unique(binding[sel]):
            m = sel & (binding == name)
            ax.scatter(P[m, xi], P[m, yi], s=4, color=viewer.BINDING_COLOURS.get(name, (0.3, 0.3, 0.3)),
                       label=name)
        ax.set_title(title)
        ax.set_xlabel("xyz"[xi] + " (mm)")
        ax.set_ylabel("xyz"[yi] + " (mm)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, markerscale=3)
    axes[1].invert_yaxis()  # z down
    fig.suptitle("Binding constraint (coal model, tool 0): the constraint the nearest infeasible sample fails")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _singularity_figure(checker, data, feas, path: Path, n: int = 1500) -> tuple[Path, dict]:
    """Margins over the workspace: serial (rod to the horizontal, all feasible
    samples) and parallel (sigma_min of the passive closure Jacobian, a subset)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from verne_mb.kinematics import closure

    idx = np.flatnonzero(feas)
    rng = np.random.default_rng(0)
    sub = rng.choice(idx, size=min(n, len(idx)), replace=False) if len(idx) else idx
    m = checker.machine
    q_seed = closure.analytic_seed(m, data["rho_mm"][sub])
    sig = []
    for r, q in zip(data["rho_mm"][sub], q_seed):
        res = closure.solve(m, r, q, sigma=True)
        sig.append(res.sigma_min)
    sig = np.array(sig)
    serial = data["serial_margin_deg"][feas]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    axes[0].hist(serial, bins=60, color="tab:blue")
    axes[0].set_xlabel("serial margin: smallest rod angle to the horizontal (deg)")
    axes[0].set_ylabel("feasible samples")
    P = data["pose"][sub, :3]
    sc = axes[1].scatter(P[:, 0], P[:, 2], c=sig, s=6, cmap="viridis")
    axes[1].invert_yaxis()
    axes[1].set_xlabel("x (mm)")
    axes[1].set_ylabel("z (mm)")
    fig.colorbar(sc, ax=axes[1], label="sigma_min of the passive closure Jacobian")
    axes[1].set_title("parallel-singularity margin over the workspace (coal, tool 0)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    stats = {"serial_margin_deg_min": float(serial.min()) if len(serial) else None,
             "serial_margin_deg_median": float(np.median(serial)) if len(serial) else None,
             "sigma_min_min": float(sig.min()) if len(sig) else None,
             "sigma_min_median": float(np.median(sig)) if len(sig) else None,
             "sigma_samples": int(len(sig))}
    return path, stats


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
    hd = max(r["hausdorff_mm"] for r in coal)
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


def build(p: Params, out_dir, *, step_mm: float = 20.0, tools=None, workers=None,
          progress=None) -> dict:
    """Run everything and write the report; returns ``report.json``'s object.

    Args:
        p: the model.
        out_dir: the report directory.
        step_mm: grid step of the forward sampling (both models).
        tools: tool lengths, mm (default: the model's).
        workers: sampling worker processes.
        progress: called with (stage label, done, total).
    """
    from verne_mb.kinematics import closure
    from verne_mb.verdict.checker import Checker

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    figs = _fig_paths(out)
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
        (out / f"compare_{model}.json").write_text(json.dumps(comparisons[model], indent=1))
        tick(f"compared ({model})")
    tables = []
    for model in MODELS:
        for r in comparisons[model]["results"]:
            s = next(x for x in summaries[model]["results"]
                     if x["tool_mm"] == r["tool_mm"] and x["point"] == r["point"])
            tables.append({"model": model, **{k: r[k] for k in ("tool_mm", "point", "volume_sampled_m3",
                                                                "volume_geometric_m3", "iou", "hausdorff_mm",
                                                                "only_sampled", "only_geometric")},
                           "volume_stderr_m3": s["volume_stderr_m3"],
                           "difference_pct": 100 * (r["volume_sampled_m3"] / r["volume_geometric_m3"] - 1),
                           "causes": r["causes"], "mesh": s.get("mesh", {}).get("stl")})
    fig_list = [_volume_figure(tables, figs / "volumes.png")]
    data0 = {m: sampling.load(out / f"sample_{m}") for m in MODELS}
    names = {m: summaries[m]["constraints"] for m in MODELS}
    feas0 = {m: sampling.feasible_mask(data0[m], 0, names[m], ()) for m in MODELS}
    gm = geometric.GeometricModel(p)
    ws = geometric.scan(gm, (tools[0],), dz=5.0, dalpha_deg=0.2, dt_mm=1.0)
    lo, hi = gm.I2(0.0)
    heights = (max(gm.z_range(tools[0])[0] + 20, lo - 30), 0.5 * (lo + hi), min(hi + 120, gm.z_range(tools[0])[1] - 20))
    fig_list.append(_slice_figure(gm, ws, {m: (data0[m], feas0[m]) for m in MODELS}, disagreements, tools[0],
                                  heights, step_mm, figs / "slices.png"))
    binding = viewer.binding_constraints(data0["coal"], 0, feas0["coal"], names["coal"], (p.rho_min, p.rho_max))
    fig_list.append(_binding_figure(data0["coal"], feas0["coal"], binding, figs / "binding.png", step_mm))
    checker = Checker(closure.build(p))
    sing_path, sing = _singularity_figure(checker, data0["coal"], feas0["coal"], figs / "singularity.png")
    fig_list.append(sing_path)
    fig_list += [out / "geometric" / f for f in geo.get("figures", [])]
    snap = viewer.snapshot(checker, p.home_rho, tools[0], out / "sample_coal")
    snap.save(out / "viewer.html")
    text = findings(tables, comparisons)
    report = {
        "title": "VERNE parallel module: multibody workspace against the paper's geometric method",
        "model": {"source": p.source, "provenance": p.provenance,
                  "parameters_mm_deg": {k: v for k, v in p.raw.items() if not isinstance(v, dict)},
                  "housings_deg": p.housings, "glk": {"delta_deg": p.glk_delta_deg,
                                                      "beta_max_deg": p.glk_beta_max_deg}},
        "sampling": {"plan": plan.describe(), "status_counts": {m: summaries[m]["status_counts"] for m in MODELS}},
        "geometric": {"steps": geo["steps"]},
        "volumes": tables,
        "compare": comparisons,
        "singularity_margins": sing,
        "findings": text,
        "figures": [str(f.relative_to(out)) for f in fig_list],
        "meshes": sorted(str(f.relative_to(out)) for f in out.glob("sample_*/meshes/*.stl")),
        "elapsed_s": time.perf_counter() - t0,
    }
    (out / "report.json").write_text(json.dumps(report, indent=1, allow_nan=False, default=float))
    (out / "index.html").write_text(_page(report, out, snap.html()), encoding="utf-8")
    tick("report written")
    return report


def _img(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return f'<img src="data:image/png;base64,{data}" alt="{html.escape(path.name)}">'


def _page(report: dict, out: Path, viewer_html: str) -> str:
    e = html.escape
    par = report["model"]["parameters_mm_deg"]
    par_rows = "".join(f"<tr><td>{e(k)}</td><td>{e(str(v))}</td></tr>" for k, v in par.items() if k != "provenance")
    vol_rows = "".join(
        f"<tr><td>{r['model']}</td><td>{r['tool_mm']:g}</td><td>{r['point']}</td>"
        f"<td>{r['volume_sampled_m3']:.5f} &plusmn; {r['volume_stderr_m3']:.5f}</td>"
        f"<td>{r['volume_geometric_m3']:.5f}</td><td>{r['difference_pct']:+.2f}%</td><td>{r['iou']:.4f}</td>"
        f"<td>{r['hausdorff_mm']:.0f}</td><td>{r['only_sampled']}</td><td>{r['only_geometric']}</td>"
        f"<td>{e(', '.join(f'{k}: {v}' for k, v in r['causes'].items()))}</td></tr>"
        for r in report["volumes"])
    meanings = "".join(f"<li><b>{e(k)}</b>: {e(v)}</li>" for k, v in compare.CAUSES.items())
    figures = "".join(f"<figure>{_img(out / f)}<figcaption>{e(f)}</figcaption></figure>"
                      for f in report["figures"])
    sing = report["singularity_margins"]
    srcdoc = html.escape(viewer_html, quote=True)
    return f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{e(report['title'])}</title>
<style>
body {{ font-family: sans-serif; margin: 2em auto; max-width: 1250px; color: #222; }}
table {{ border-collapse: collapse; font-size: 0.85em; margin: 1em 0; }}
td, th {{ border: 1px solid #bbb; padding: 3px 7px; text-align: right; }}
th {{ background: #eee; }} td:first-child {{ text-align: left; }}
img {{ max-width: 100%; }} figure {{ margin: 1.5em 0; }} figcaption {{ color: #666; font-size: 0.8em; }}
iframe {{ width: 100%; height: 640px; border: 1px solid #bbb; }}
.findings {{ background: #f4f7fb; padding: 1em; border-left: 4px solid #4c72b0; }}
</style></head><body>
<h1>{e(report['title'])}</h1>
<h2>Findings</h2><p class="findings">{e(report['findings'])}</p>
<h2>Workspace volumes</h2>
<table><tr><th>interference</th><th>tool mm</th><th>point</th><th>sampled m&sup3;</th><th>geometric m&sup3;</th>
<th>difference</th><th>IoU</th><th>Hausdorff mm</th><th>only sampled</th><th>only geometric</th><th>causes</th></tr>
{vol_rows}</table>
<p>Causes of disagreement:</p><ul>{meanings}</ul>
<h2>3-D viewer</h2><p>The machine at its home pose and the workspace of the coal model (tool
{report['volumes'][0]['tool_mm']:g} mm): points coloured by binding constraint, surfaces; layers toggle in
the controls.</p>
<iframe srcdoc="{srcdoc}"></iframe>
<h2>Figures</h2>{figures}
<h2>Singularity margins</h2>
<p>Serial margin (smallest rod angle to the horizontal) over the feasible samples: minimum
{sing['serial_margin_deg_min']:.2f} deg, median {sing['serial_margin_deg_median']:.2f} deg. Parallel margin
(sigma_min of the passive closure Jacobian) on {sing['sigma_samples']} samples: minimum
{sing['sigma_min_min']:.4g}, median {sing['sigma_min_median']:.4g}.</p>
<h2>Model</h2><p>{e(report['model']['provenance'])}</p><p>Source: {e(str(report['model']['source']))}</p>
<table><tr><th>parameter</th><th>value (mm, deg)</th></tr>{par_rows}</table>
<p>Sampling: {e(json.dumps(report['sampling']['plan']))};
geometric steps: {e(json.dumps(report['geometric']['steps']))}; {report['elapsed_s']:.0f} s.</p>
</body></html>
"""

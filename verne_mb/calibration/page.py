"""The page of a fit, ``index.html``: one self-contained file a metrology engineer reads.

Residuals before and after per pose and axis, every parameter with its error
bar, the predicted error over the workspace at three heights, the
identifiability in words, and what to do when the model is not adequate.
The figures are embedded PNG (no network, no server).
"""

from __future__ import annotations

import base64
import html as _html
import io

import numpy as np

from verne_mb.calibration import fit


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    import matplotlib.pyplot as plt

    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _figures(cal) -> list[tuple[str, str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = []
    before, after = cal.residual_before, cal.residual_after
    fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    for ax, res, title in ((axes[0], before, "nominal model, best frame"), (axes[1], after, "identified model")):
        for k, axis in enumerate("xyz"):
            ax.plot(np.arange(1, len(res) + 1), res[:, k] * 1e3, ".", label=axis)
        ax.set_ylabel("residual, um")
        ax.set_title(title)
        ax.legend(loc="upper right")
    axes[1].set_xlabel("row")
    out.append(("Residuals per row and axis, before and after", _png(fig)))
    params = cal.report["parameters"]
    fig, ax = plt.subplots(figsize=(12, 3.5))
    est = np.array([p["estimate"] for p in params])
    std = np.array([p["std"] for p in params])
    ident = np.array([p["identifiable"] for p in params])
    x = np.arange(len(params))
    ax.errorbar(x[ident], est[ident], yerr=2 * std[ident], fmt="o", ms=3, label="identifiable (2 sigma bar)")
    ax.plot(x[~ident], est[~ident], "x", color="grey", label="in an unidentifiable combination (least-norm value)")
    ax.set_xticks(x, [p["name"] for p in params], rotation=90, fontsize=7)
    ax.set_ylabel("deviation, mm or deg")
    ax.legend(fontsize=8)
    out.append(("Every parameter with its error bar", _png(fig)))
    P, err = cal.workspace
    if len(err):
        z = P[:, 2]
        edges = np.percentile(z, [0, 33.3, 66.7, 100])
        fig, axes = plt.subplots(1, 3, figsize=(12, 3.6), sharey=True)
        vmax = float(err.max()) * 1e3
        for i, ax in enumerate(axes):
            sel = (z >= edges[i]) & (z <= edges[i + 1])
            sc = ax.scatter(P[sel, 0], P[sel, 1], c=err[sel] * 1e3, s=14, vmin=0, vmax=vmax, cmap="viridis")
            ax.set_title(f"z from {edges[i]:.0f} to {edges[i + 1]:.0f} mm")
            ax.set_xlabel("x, mm")
        axes[0].set_ylabel("y, mm")
        fig.colorbar(sc, ax=axes, label="predicted error, um")
        out.append(("Predicted error of the targets over the feasible workspace, three heights", _png(fig)))
    return out


def html_text(cal) -> str:
    """The page's HTML (see the module docstring)."""
    r = cal.report
    e = _html.escape
    rows = "".join(
        f"<tr><td>{e(p['name'])}</td><td>{p['estimate']:+.5f} {e(p['unit'])}</td><td>{p['std']:.2g}</td>"
        f"<td>{'yes' if p['identifiable'] else 'no'}</td></tr>"
        for p in r["parameters"]
    )
    null = "".join(
        f"<li>{e(u['combination'])}: {e(', '.join(f'{k} {v:+.2f}' for k, v in list(u['parameters'].items())[:8]))}</li>"
        for u in r["unidentifiable"]
    )
    figs = "".join(f"<h3>{e(t)}</h3><img src='{src}' alt='{e(t)}'>" for t, src in _figures(cal))
    adequate = r["model_adequate"]
    advice = (
        "<p>The residual is what the stated noise explains (chi-square p-value "
        f"{r['chi2']['p_value']:.3g} &ge; 0.01): the model is adequate.</p>"
        if adequate
        else "<p class='bad'><b>The model cannot explain the data</b> (chi-square p-value "
        f"{r['chi2']['p_value']:.3g} &lt; 0.01, noise estimate {r['noise_estimate_mm'] * 1e3:.1f} um against the "
        f"stated {r['chi2']['sigma_mm'] * 1e3:.1f} um). What to do: check the stated sigma against the "
        "tracker's specification; look at the residual plot for a pattern along one slider (a ball-screw or "
        "encoder error, thermal drift: effects outside the 48 geometric parameters); re-measure the rows "
        "flagged as outliers; check that the targets' coordinates in the platform frame are right.</p>"
    )
    pa = r["predicted_accuracy"]
    pa_text = (
        f"rms {pa['rms_mm'] * 1e3:.2f} um, p95 {pa['p95_mm'] * 1e3:.2f} um, max {pa['max_mm'] * 1e3:.2f} um"
        if pa.get("rms_mm") is not None
        else "not computed"
    )
    return f"""<!doctype html><html><head><meta charset="utf-8"><title>verne_mb calibration</title>
<style>body{{font-family:sans-serif;max-width:1100px;margin:auto}}td{{padding:0 8px}}.bad{{color:#a00}}</style></head>
<body><h1>Kinematic calibration</h1>
<p>Status <b>{e(r["status"])}</b> after {cal.iterations} iterations; {r["measurements"]} measurements at
{r["poses"]} poses; positions in the {e(cal.positions_in)} frame; rank {r["rank"]} (frame included).</p>
<p>How the rank is counted: {e(fit.RANK_RULE)}.</p>
<p>Residual rms {r["residual"]["rms_mm"] * 1e3:.2f} um (max {r["residual"]["max_mm"] * 1e3:.2f} um), against
{r["nominal_residual"]["rms_mm"] * 1e3:.1f} um for the input model with its best frame.
Noise estimate {r["noise_estimate_mm"] * 1e3:.2f} um; predicted accuracy over the workspace: {pa_text}.</p>
<h2>Is the model adequate?</h2>{advice}
<h2>Figures</h2>{figs}
<h2>What the measurements cannot identify</h2><p>Each combination below leaves every measurement unchanged;
its value is set by the least-norm rule ({e(fit.LEAST_NORM_RULE)}).</p><ul>{null}</ul>
<h2>Parameters</h2><table><tr><th>name</th><th>estimate</th><th>std</th><th>identifiable</th></tr>{rows}</table>
</body></html>
"""


def html(cal) -> str:
    """The page of a fit (:func:`html_text`)."""
    return html_text(cal)

"""The report's "Manufacturing tolerances" section: a small tolerance study on a coarse grid, as HTML.

:func:`run` is the study of :mod:`verne_mb.tolerance.study` on a coarse grid
of the stroke box (100 mm cells by default, 1331 samples), with a handful
of machines, in this process (no cluster): a few seconds. :func:`html` turns
its ``tolerance.json`` into the section. ``verne-mb tolerance`` runs the
full study (100 machines x 1e5 samples by default).
"""

from __future__ import annotations

import html as _html
from collections.abc import Callable
from pathlib import Path

from verne_mb import ties
from verne_mb.exceptions import InputError
from verne_mb.model import tolerances as tl
from verne_mb.model.params import Params
from verne_mb.tolerance import study
from verne_mb.tolerance.linear import QUANTITY_UNITS
from verne_mb.workspace import sampling

#: The section's settings: coarse grid step (mm), machines, verification machines, seed.
STEP_MM, MACHINES, VERIFY_MACHINES, SEED = 100.0, 6, 2, 0
_QUANTITIES = ("position_mm", "alpha_deg", "rot_y_deg", "rot_z_deg")
_LABEL = {
    "position_mm": "position (bound)",
    "x_mm": "x",
    "y_mm": "y",
    "z_mm": "z",
    "alpha_deg": "alpha",
    "rot_y_deg": "rot_y",
    "rot_z_deg": "rot_z",
}


def run(p: Params, out_dir, tolerances: tl.Tolerances | None = None, *, step_mm: float = STEP_MM) -> dict:
    """The section's study (paper interference model, tool 0), written to ``out_dir``; returns ``tolerance.json``."""
    tol = tolerances if tolerances is not None else tl.load()
    plan = sampling.Plan.make(p, step_mm=step_mm)
    try:
        return study.run(
            p,
            tol,
            plan,
            MACHINES,
            SEED,
            "paper",
            out_dir,
            n_workers=1,
            verify_machines=VERIFY_MACHINES,
            small_figures=True,
        )
    except InputError as exc:  # its parameters are the study's own, which the report's caller did not give
        raise InputError(
            f"the tolerance section's study on its {step_mm:g} mm grid failed: {exc}", parameter="p", value=p.source
        ) from None


def _f(v, spec=".3g") -> str:
    return "-" if v is None else format(v + 0.0, spec)


def html(result: dict, out_dir, img: Callable[[Path], str], source: str = "models/tolerances.toml") -> str:
    """The section as an HTML fragment (``img(path)`` gives a figure's tag; ``source``: the tolerance file's name)."""
    out = Path(out_dir)
    parts = _ranking_parts(result, out, img, source)
    parts += _worst_case_parts(result, out, img)
    parts += _monte_carlo_parts(result, out, img)
    parts += _synthesis_parts(result)
    return "\n".join(parts)


def _ranking_parts(result: dict, out: Path, img: Callable[[Path], str], source: str) -> list[str]:
    """The section's title, what it studies (the tolerance box: mm, guideways deg) and the ranking of the tolerances."""
    e = _html.escape
    tol = result["tolerances"]
    sens = result["sensitivity"]
    plan = result["plan"]
    bounds = tol["bounds"]
    classes = {cls: sorted({bounds[k] for k in bounds if tl.class_of(k) == cls}) for cls in tl.CLASSES}
    box = ", ".join(f"{cls} {'/'.join(f'{b:g}' for b in v)}" for cls, v in classes.items())
    parts = [
        "<h2>Manufacturing tolerances</h2>",
        "<p>What the manufacturing errors of the 48 geometric parameters (joint centres A_ij, b_ij, rod lengths "
        "L_ij, guideway tilts; see <code>docs/tolerances.md</code>) do to the pose of the platform. The "
        "first-order model S (the sensitivity of the pose, by the implicit-function theorem on the closures "
        f"of the multibody model) is evaluated at the {sens['samples']} feasible samples of a coarse grid "
        f"({plan['step_mm']:g} mm cells of the stroke box, paper interference model, tool 0) for the "
        f"tolerance box of <code>{e(source)}</code> ({e(tol['distribution'])}; bounds in mm, "
        f"guideways in deg: {e(box)}). Every linear figure is set beside exact nonlinear solves of machines "
        "built with the deviations. <code>verne-mb tolerance</code> runs the full study.</p>",
        "<h3>Which tolerances matter</h3>",
        "<p>Largest contribution |S_k| t_k of each tolerance over the workspace (and its mean over the "
        "workspace), for the position bound and the three rotations.</p>",
        img(out / "tolerance_ranking.png"),
        "<table><tr><th>quantity</th><th>first</th><th>second</th><th>third</th><th>fourth</th></tr>",
    ]
    for q in _QUANTITIES:
        cells = "".join(f"<td>{e(r['parameter'])} {_f(r['max'])} {r['unit']}</td>" for r in sens["ranking"][q][:4])
        parts.append(f"<tr><td>{_LABEL[q]}</td>{cells}</tr>")
    parts.append("</table>")
    return parts


def _worst_case_parts(result: dict, out: Path, img: Callable[[Path], str]) -> list[str]:
    """The linearised worst case of each quantity (mm, deg), where it is largest, its exact corner check."""
    e = _html.escape
    sens = result["sensitivity"]
    parts = [
        "<h3>Worst case over the workspace</h3>",
        "<p>The linearised worst case of each quantity over the tolerance box, sum over k of |S_k| t_k (for the "
        "position: sum of ||S_k,xyz|| t_k, an upper bound of |dP|), and where it is largest. sigma_min is the "
        "smallest singular value of the passive closure Jacobian there (m per unit step; small near a "
        "singularity), with its percentile among the samples.</p>",
        "<table><tr><th>quantity</th><th>largest</th><th>mean</th><th>where (rho, mm)</th><th>near</th>"
        "<th>sigma_min (percentile)</th><th>corner, linear</th><th>corner, exact</th></tr>",
    ]
    for q in ("position_mm", "x_mm", "y_mm", "z_mm", "alpha_deg", "rot_y_deg", "rot_z_deg"):
        wc, where, check = sens["worst_case"][q], sens["where_largest"][q], result["worst_case_check"][q][0]
        rho = ", ".join(f"{r:.0f}" for r in where["rho_mm"])
        parts.append(
            f"<tr><td>{_LABEL[q]} ({QUANTITY_UNITS[q]})</td><td>{_f(wc['max'], '.4g')}</td>"
            f"<td>{_f(wc['mean'])}</td><td>{rho}</td><td>{e(where['near'])}</td>"
            f"<td>{_f(where['sigma_min'])} ({where['sigma_min_percentile']:.0f}%)</td>"
            f"<td>{_f(check['linear'], '.4g')}</td><td>{_f(check['exact'], '.4g')}</td></tr>"
        )
    parts.append(
        "</table><p>Corner: the deviation set the linear model names at the worst pose, written into a model "
        "file, the machine generated and solved at the same strokes (for the position the attained |dP| of that "
        "corner, below the bound).</p>"
    )
    parts.append(img(out / "tolerance_worst_case_maps.png"))
    return parts


def _monte_carlo_parts(result: dict, out: Path, img: Callable[[Path], str]) -> list[str]:
    """The small Monte Carlo: the machines' largest errors (mm, deg), volume change (m^3), linear / exact."""
    d = result["distributions"]
    agree = result["linear_vs_exact"]
    parts = [
        "<h3>A small Monte Carlo</h3>",
        f"<p>{len(result['machines'])} machines drawn from the box, each sampled exactly (its own URDF, assembly "
        "map and verdict) on the same strokes; the reference is the ideal machine. Linear / exact: the linear "
        "model's prediction of each machine's largest error divided by the exact one (range over machines).</p>",
        "<table><tr><th>over the machines</th><th>mean</th><th>p95</th><th>max</th><th>linear / exact</th></tr>",
    ]
    rows = {
        "max_position_error_mm": "largest |P - P_ideal| (mm)",
        "max_position_error_homed_mm": "after homing (mm)",
        "max_abs_alpha_error_deg": "largest |alpha error| (deg)",
        "max_abs_rot_y_deg": "largest |rot_y| (deg)",
        "max_abs_rot_z_deg": "largest |rot_z| (deg)",
        "volume_change_m3": "volume change of P (m^3)",
    }
    for key, label in rows.items():
        if key in d:
            r = agree.get(key)
            ratio = f"{r['min']:.3f} to {r['max']:.3f}" if r else "-"
            parts.append(
                f"<tr><td>{label}</td><td>{_f(d[key]['mean'], '.4g')}</td><td>{_f(d[key]['p95'], '.4g')}</td>"
                f"<td>{_f(d[key]['max'], '.4g')}</td><td>{ratio}</td></tr>"
            )
    parts.append("</table>")
    if (out / "tolerance_histograms.png").exists():
        parts.append(img(out / "tolerance_histograms.png"))
    return parts


def _synthesis_parts(result: dict) -> list[str]:
    """The least-cost bounds (mm, deg) meeting the targets, how they were checked, the twelve tightest, why."""
    e = _html.escape
    sens = result["sensitivity"]
    bounds = result["tolerances"]["bounds"]
    syn = result["synthesis"]
    targets = ", ".join(f"{_LABEL[k]} {v:g} {QUANTITY_UNITS[k]}" for k, v in syn["targets"].items())
    if syn.get("status", "ok") != "ok":
        return ["<h3>Tolerances that meet a target</h3>", f"<p>Targets: {e(targets)}: {e(syn['message'])}.</p>"]
    tight = ", ".join(f"{k} {v:.3g}" for k, v in syn["per_class_tightest"].items())
    mc = syn["monte_carlo"]
    parts = [
        "<h3>Tolerances that meet a target</h3>",
        f"<p>Targets over the workspace: {e(targets)}. The bounds of least total cost (sum of cost / bound, "
        f"costs per class from the tolerance file) meeting them on the linear model at every sample: tightest "
        f"bound per class {e(tight)} (mm, deg); total cost {syn['cost']:.4g} against "
        f"{_f(syn['cost_of_the_tolerance_file'], '.4g')} "
        "for the tolerance file's bounds. Checked by exact corner solves at the worst poses"
        + (
            (
                f" (bounds tightened by {syn['tightened_by']:.3f} to pass)"
                if syn["tightened_by"] < 1.0
                else " (all within)"
            )
            if syn["verified"]
            else f" (NOT all within after tightening by {syn['tightened_by']:.3f})"
        )
        + f" and by {len(mc['machines'])} machines drawn from them: {mc['exceeding_a_target']} exceed a target.</p>",
        "<table><tr><th>parameter</th><th>synthesised bound</th><th>tolerance file</th></tr>",
    ]
    names = list(syn["bounds"])
    for k in [names[i] for i in ties.ranked([syn["bounds"][n] for n in names])[:12]]:
        unit = "deg" if k.startswith("guideway") else "mm"
        parts.append(f"<tr><td>{k}</td><td>{syn['bounds'][k]:.3g} {unit}</td><td>{bounds[k]:g} {unit}</td></tr>")
    parts.append("</table><p>(the twelve tightest; every bound in <code>tolerance.json</code> beside this page)</p>")
    parts.append(f"<p>{e(_why_so_tight(syn, sens, bounds))}</p>")
    return parts


def _why_so_tight(syn: dict, sens: dict, bounds: dict) -> str:
    """Why the synthesised bounds are far tighter than the tolerance file's, and what that means (from the numbers)."""
    over = []
    for q, target in syn["targets"].items():
        wc = sens["worst_case"].get(q, {}).get("max")
        if wc is not None and target > 0:
            over.append(f"{_LABEL[q]} {wc:.3g} {QUANTITY_UNITS[q]} against {target:g} ({wc / target:.0f}x)")
    tightest = min(syn["bounds"].values())
    file_tightest = min(v for k, v in bounds.items() if not k.startswith("guideway"))
    return (
        "Why these bounds are so much tighter than the tolerance file's: a target here holds for the worst case, all "
        "48 errors at their bounds at once, each with the sign that adds up, at the worst pose of the workspace, "
        "before homing or calibration. With the tolerance file's bounds that worst case is "
        + "; ".join(over)
        + ". Every parameter must then shrink about in proportion, the most sensitive ones most, down to "
        f"{tightest:.2g} mm here against {file_tightest:g} mm in the file. Bounds of a few tenths of a micrometre "
        "cannot be machined: what this says is that these targets are not reached by manufacturing accuracy "
        "alone. A real machine reaches them by calibration, which identifies the deviations from measurements "
        "and compensates the strokes; the tightest bounds name the parameters the calibration must know best."
    )

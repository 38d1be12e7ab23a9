"""The report's figures (PNG), drawn from numbers computed elsewhere.

Each function draws one figure with matplotlib's Agg backend (no screen)
and writes it through :func:`verne_mb.files.write_bytes`, so a figure is
never half written. Lengths in mm, angles in degrees, the paper's frame
(z down: the vertical axes of x-z plots point down).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from verne_mb import files
from verne_mb.figures import pyplot, save
from verne_mb.report import analysis

#: Colours (r, g, b in [0, 1]) of the binding constraints, in the figures and the 3-D viewer.
BINDING_COLOURS = {
    "stroke": (0.12, 0.47, 0.71),
    "assembly": (0.5, 0.5, 0.5),
    "leg1_singularity": (0.58, 0.4, 0.74),
    "glk_base": (1.0, 0.5, 0.05),
    "glk_platform": (0.84, 0.15, 0.16),
    "slider_leg": (0.55, 0.34, 0.29),
    "hood": (0.09, 0.75, 0.81),
    "table": (0.74, 0.74, 0.13),
    "collision": (0.17, 0.63, 0.17),
}
#: Colours of the causes of disagreement (:data:`verne_mb.report.compare.CAUSES`).
CAUSE_COLOURS = {
    "collision": "tab:red",
    "coal_allows": "tab:green",
    "hood_alpha0_form": "tab:cyan",
    "table_alpha0_form": "tab:olive",
    "box_y_eq8": "tab:brown",
    "discretisation": "tab:gray",
}


def volume_figure(tables, path: Path) -> Path:
    """Workspace volume (m^3) against the tool length l_u (mm), for P and the tool tip U.

    One curve per interference model of the forward sampling, and the
    geometric method's.

    Args:
        tables: the rows of the report's volume table (``report.json``'s
            ``volumes``).
        path: the PNG to write.
    """
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharey=True)
    for ax, point in zip(axes, ("P", "U")):
        rows = [r for r in tables if r["point"] == point]
        tools = sorted({r["tool_mm"] for r in rows})
        for model, style in (("paper", "o-"), ("coal", "s-")):
            ax.plot(
                tools,
                [
                    next(r["volume_sampled_m3"] for r in rows if r["tool_mm"] == t and r["model"] == model)
                    for t in tools
                ],
                style,
                label=f"forward sampling, {model} model",
            )
        ax.plot(
            tools,
            [next(r["volume_geometric_m3"] for r in rows if r["tool_mm"] == t) for t in tools],
            "k--",
            label="geometric method (paper)",
        )
        ax.set_title("platform centre P" if point == "P" else "tool tip U")
        ax.set_xlabel("tool length l_u (mm)")
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("workspace volume (m^3)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    return save(fig, path, 100)


def slice_heights(gm, tool_mm: float) -> tuple[float, float, float]:
    """The heights z (mm) of the slice figure: about the interval I2 of leg I at alpha = 0 (below, middle, beyond).

    Args:
        gm: the geometric model (:class:`verne_mb.geometric.method.GeometricModel`).
        tool_mm: tool length l_u, mm.
    """
    lo, hi = gm.I2(0.0)
    z_lo, z_hi = gm.z_range(tool_mm)
    return (max(z_lo + 20, lo - 30), 0.5 * (lo + hi), min(hi + 120, z_hi - 20))


def slice_figure(slices, runs, disagreements, tool, step_mm, path: Path) -> Path:
    """Horizontal slices z = const of the workspace of P, one row per interference model.

    Each slice shows the feasible forward samples, the boundary of the
    geometric method's workspace (black line, its classifier on a 4 mm grid)
    and the disagreeing points coloured by cause.

    Args:
        slices: the geometric method's workspace in each slice (:func:`geometric_slices`).
        runs: per interference model, one row each: (loaded sampling output, feasible mask).
        disagreements: per model and tool, the points in one set only and
            their causes (from :func:`verne_mb.report.compare.compare_runs`).
        tool: tool length l_u, mm.
        step_mm: sampling step, mm: samples within half of it of a slice are drawn.
        path: the PNG to write.
    """
    plt = pyplot()
    models = tuple(runs)
    X, Y, zs_of, inside_of = slices
    fig, axes = plt.subplots(
        len(models),
        len(zs_of),
        figsize=(5 * len(zs_of), 4.6 * len(models)),
        sharex=True,
        sharey=True,
        squeeze=False,
    )
    for i, model in enumerate(models):
        data, feas = runs[model]
        for j, zs in enumerate(zs_of):
            ax = axes[i, j]
            if inside_of[zs].any():
                ax.contour(X, Y, inside_of[zs].astype(float), levels=[0.5], colors="k", linewidths=1.2)
            ax.plot([], [], "k-", lw=1.2, label="geometric method: boundary")
            P = data["pose"][feas, :3]
            near = np.abs(P[:, 2] - zs) <= step_mm / 2
            ax.scatter(P[near, 0], P[near, 1], s=3, color="tab:blue", label="forward samples")
            _draw_disagreements(ax, disagreements[model][tool], zs, step_mm)
            ax.set_title(f"{model} model, z = {zs:.0f} mm")
            ax.set_aspect("equal")
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_ylabel("y (mm)")
            if i == len(models) - 1:
                ax.set_xlabel("x (mm)")
            handles, labels = ax.get_legend_handles_labels()
            uniq = dict(zip(labels, handles))
            ax.legend(uniq.values(), uniq.keys(), fontsize=6, loc="upper right")
    fig.suptitle(f"Slices of the workspace of P (tool {tool:g} mm): black line = geometric method's boundary")
    fig.tight_layout()
    return save(fig, path, 90)


def geometric_slices(gm, ws, runs, heights, tool):
    """The geometric method's workspace in each slice, on a 4 mm grid of (x, y) around the feasible samples.

    Args:
        gm: the geometric model.
        ws: its scan (its heights are the slices', the nearest to each of ``heights``).
        runs: per interference model, (loaded sampling output, feasible mask).
        heights: z of the slices, mm (:func:`slice_heights`).
        tool: tool length l_u, mm.

    Returns:
        ``(X, Y, zs_of, inside_of)``: the grid (mm), the scan height of each slice (mm) and per
        height the (ny, nx) bool workspace.
    """
    from verne_mb.geometric import method as geometric

    allP = np.vstack([data["pose"][feas, :3] for data, feas in runs.values()])
    xs = np.arange(allP[:, 0].min() - 40, allP[:, 0].max() + 40, 4.0)
    ys = np.arange(allP[:, 1].min() - 40, allP[:, 1].max() + 40, 4.0)
    X, Y = np.meshgrid(xs, ys)
    zs_of = [ws.z[int(np.argmin(np.abs(ws.z - z0)))] for z0 in heights]
    levels = sorted(set(zs_of))
    # every height in one call: alpha and S1 depend on the column (x, y) only, so they are found once
    inside = geometric.classify_columns(gm, X.ravel(), Y.ravel(), np.tile(levels, (X.size, 1)), tool)
    inside_of = {zs: inside[:, k].reshape(X.shape) for k, zs in enumerate(levels)}
    return X, Y, zs_of, inside_of


def _draw_disagreements(ax, dis: dict, zs: float, step_mm: float) -> None:
    """Draw the points in one set only within half a sampling step (mm) of the slice z = ``zs`` (mm), by cause."""
    for key, label in (("only_sampled", "only sampled"), ("only_geometric", "only geometric")):
        pts, causes = dis[key], dis[key + "_causes"]
        sel = np.abs(pts[:, 2] - zs) <= step_mm / 2 if len(pts) else np.zeros(0, bool)
        for cause in np.unique(causes[sel]) if len(pts) else []:
            m = sel & (causes == cause)
            ax.scatter(
                pts[m, 0],
                pts[m, 1],
                s=9,
                marker="x" if key == "only_geometric" else "+",
                color=CAUSE_COLOURS.get(cause, "k"),
                label=f"{label}: {cause}",
            )


def binding_figure(data, feas, binding, path: Path, step_mm: float) -> Path:
    """The feasible samples of P coloured by their binding constraint.

    Two views: the middle horizontal slice and the section y = 0.

    Args:
        data: a loaded sampling output.
        feas: its feasible mask.
        binding: one constraint name per feasible sample
            (:func:`verne_mb.report.analysis.binding_constraints`).
        path: the PNG to write.
        step_mm: sampling step, mm: the thickness of the slice and the section.
    """
    plt = pyplot()
    P = data["pose"][feas, :3]
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    zmid = np.median(P[:, 2])
    for ax, (sel, xi, yi, title) in zip(
        axes,
        (
            (np.abs(P[:, 2] - zmid) <= step_mm / 2, 0, 1, f"slice z = {zmid:.0f} mm (x, y)"),
            (np.abs(P[:, 1]) <= step_mm / 2, 0, 2, "section y = 0 (x, z)"),
        ),
    ):
        for name in np.unique(binding[sel]):
            m = sel & (binding == name)
            ax.scatter(P[m, xi], P[m, yi], s=4, color=BINDING_COLOURS.get(name, (0.3, 0.3, 0.3)), label=name)
        ax.set_title(title)
        ax.set_xlabel("xyz"[xi] + " (mm)")
        ax.set_ylabel("xyz"[yi] + " (mm)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, markerscale=3)
    axes[1].invert_yaxis()  # z down
    fig.suptitle("Binding constraint (coal model, tool 0): the constraint the nearest infeasible sample fails")
    fig.tight_layout()
    return save(fig, path, 90)


def singularity_figure(data, margins, path: Path) -> Path:
    """The serial margin's histogram (deg) and the parallel margin (sigma_min) over x-z.

    Args:
        data: the loaded sampling output the margins were computed on.
        margins: :func:`verne_mb.report.analysis.singularity_margins`.
        path: the PNG to write.
    """
    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    axes[0].hist(margins.serial_deg, bins=60, color="tab:blue")
    axes[0].set_xlabel("serial margin: smallest rod angle to the horizontal (deg)")
    axes[0].set_ylabel("feasible samples")
    P = data["pose"][margins.subset, :3]
    sc = axes[1].scatter(P[:, 0], P[:, 2], c=margins.sigma_min, s=6, cmap="viridis")
    axes[1].invert_yaxis()
    axes[1].set_xlabel("x (mm)")
    axes[1].set_ylabel("z (mm)")
    fig.colorbar(sc, ax=axes[1], label="sigma_min of the passive closure Jacobian")
    axes[1].set_title("parallel-singularity margin over the workspace (coal, tool 0)")
    fig.tight_layout()
    return save(fig, path, 90)


def pose_error_figure(pose: np.ndarray, errors: dict[str, np.ndarray], path: Path, n_slices: int = 3) -> Path:
    """Maps of what manufacturing errors do, over horizontal slices of the workspace.

    One column per slice (a band of z_P around a height), one row per
    quantity: the position error after homing |dP - dP_home| (mm), and the
    parasitic rotations rot_y and rot_z (deg); each point a feasible sample at
    its (x_P, y_P), coloured by the value (colour bar per row).

    Args:
        pose: (N, 6) poses of the feasible samples (x, y, z mm; alpha, rot_y, rot_z deg).
        errors: per-sample arrays of :mod:`verne_mb.workspace.pose_error` (``COLUMNS``) for those samples.
        path: the PNG to write.
        n_slices: number of z bands.
    """
    plt = pyplot()
    rows = (
        ("position_error_homed_mm", "position error after homing (mm)", "viridis"),
        ("rot_y_deg", "rot_y (deg)", "coolwarm"),
        ("rot_z_deg", "rot_z (deg)", "coolwarm"),
    )
    ok = np.isfinite(errors["position_error_mm"]) & np.all(np.isfinite(pose[:, :3]), axis=1)
    z = pose[ok, 2]
    fig, axes = plt.subplots(len(rows), n_slices, figsize=(4.2 * n_slices, 3.6 * len(rows)), squeeze=False)
    fig.subplots_adjust(left=0.07, right=0.97, bottom=0.06, top=0.92, wspace=0.3, hspace=0.3)  # fixed: no solver
    if len(z) == 0:
        fig.suptitle("no feasible sample assembles on both machines")
        return save(fig, path, 90)
    edges = np.quantile(z, np.linspace(0.1, 0.9, n_slices + 1))
    band = max(float(np.diff(edges).min()) / 2, 1.0)
    centres = (edges[:-1] + edges[1:]) / 2
    for r, (key, label, cmap) in enumerate(rows):
        values = errors[key][ok]
        if cmap == "coolwarm":
            lim = float(np.nanmax(np.abs(values))) or 1.0
            vmin, vmax = -lim, lim
        else:
            vmin, vmax = 0.0, float(np.nanmax(values)) or 1.0
        for c, zc in enumerate(centres):
            ax = axes[r, c]
            sel = np.abs(z - zc) <= band
            sc = ax.scatter(pose[ok, 0][sel], pose[ok, 1][sel], c=values[sel], s=6, cmap=cmap, vmin=vmin, vmax=vmax)
            ax.set_aspect("equal")
            if r == len(rows) - 1:
                ax.set_xlabel("x_P (mm)")
            if c == 0:
                ax.set_ylabel("y_P (mm)")
            if r == 0:
                ax.set_title(f"z_P = {zc:.0f} +- {band:.0f} mm", fontsize=9)
        fig.colorbar(sc, ax=list(axes[r]), label=label, shrink=0.9)
    fig.suptitle("Machine as built against the ideal machine, at the same strokes")
    return save(fig, path, 90)


#: The captions of the report's own figures, per file; ``{tool:g}`` is the first tool length, mm.
CAPTIONS = {
    "volumes.png": "Workspace volume (m^3) against the tool length l_u (mm); left the platform centre P, right the "
    "tool tip U. Circles: forward sampling of the multibody model with the paper's interference inequalities; "
    "squares: the same with the real shapes checked by coal; dashed: the paper's geometric method. "
    "The paper model and the geometric method should coincide; the gap to the coal curve is the "
    "workspace the real shapes take away.",
    "slices.png": "Horizontal slices z = const of the workspace of P (tool {tool:g} mm; top row paper model, "
    "bottom row coal), seen from above in the paper's frame (x right, y up). Blue dots: feasible forward "
    "samples within half a sampling step of the slice; black line: the boundary of the geometric "
    "method's workspace in that slice; crosses and pluses: points in one set only, coloured by their "
    "cause (legend). Where blue fills the black outline the two methods agree.",
    "binding.png": "Which constraint bounds the workspace where (coal model, tool {tool:g} mm): each feasible sample "
    "of P coloured by the constraint its nearest infeasible neighbour (in slider space) fails. Left, the "
    "middle horizontal slice seen from above; right, the vertical section y = 0 (z down). The colours "
    "name the constraint that a move outward would violate first.",
    "singularity.png": "Distance to singularities over the feasible samples (coal model, tool {tool:g} mm). Left: "
    "histogram of the serial margin, the smallest angle of a rod to the horizontal (0 deg = serial singularity). "
    "Right: sigma_min of the passive closure Jacobian at 1500 random feasible samples, seen along y (projected on "
    "the x-z plane, z down; colour bar): about 0.01 to 0.03 is normal on this machine, below 0.005 would be "
    "worrying (0 = parallel singularity).",
}


def report_figures(p, figs: Path, tables, slices, runs, disagreements, tools, step_mm: float, names, margins):
    """Draw the report's own figures into the folder ``figs``; returns ``[(path, caption)]`` in the page's order.

    Args:
        p: the model.
        figs: the folder of the PNG files.
        tables: the rows of the report's volume table.
        slices: the geometric method's workspace in the slices of the first tool (:func:`geometric_slices`).
        runs: per interference model (one row of the slices each; ``coal`` in the binding and singularity
            figures), its loaded sampling run and its feasible mask for the first tool.
        disagreements: per model and tool, the points in one set only (:func:`slice_figure`).
        tools: tool lengths l_u, mm (the figures but the volumes show the first).
        step_mm: the sampling step, mm.
        names: per model, the constraint names of its run.
        margins: the singularity margins of the coal run (:func:`verne_mb.report.analysis.singularity_margins`).
    """
    data, feasible = runs["coal"]
    binding = analysis.binding_constraints(data, 0, feasible, names["coal"], (p.rho_min, p.rho_max))
    drawn = [
        volume_figure(tables, figs / "volumes.png"),
        slice_figure(slices, runs, disagreements, tools[0], step_mm, figs / "slices.png"),
        binding_figure(data, feasible, binding, figs / "binding.png", step_mm),
        singularity_figure(data, margins, figs / "singularity.png"),
    ]
    return [(path, CAPTIONS[path.name].format(tool=tools[0])) for path in drawn]


#: The captions of the geometric method's figures the report shows, per file.
GEOMETRIC_CAPTIONS = {
    "fig13_regions.png": "The paper's Fig. 13 redrawn (geometric method, one tilt alpha = 5 deg): where P may lie in a "
    "horizontal plane as allowed by (a) the ball-joint limits at the base joints A_ij, (b) those at the platform "
    "joints B_ij, one closed curve per studied rod (11, 12, 21, 31; P must be inside each), and (c) all of them "
    "together. x, y in mm in the paper's frame.",
    "fig14_s1.png": "The paper's Fig. 14 redrawn (alpha = 5 deg). Left: every region P must lie in at that tilt, "
    "per rod its reachable disk (dotted), its base and platform joint regions (solid, dashed) and the box of "
    "Eqs. 7, 8 (dash-dot); right: their intersection S1 (black) and the half ellipse of leg I (Eq. 6, purple) "
    "on which P lies at that tilt: the workspace at this alpha is where the two meet.",
    "fig15_arcs.png": "The paper's Fig. 15 redrawn: the places of P at two heights z (mm), each a set of arcs "
    "of leg I's half ellipses kept by the scan, one arc per tilt alpha (blue: alpha < 0, y > 0; red: alpha > 0, "
    "y < 0; the darker, the larger |alpha|). The arcs fill the slice of the geometric workspace.",
}


def copy_geometric(geo: dict, geo_dir: Path, figs: Path) -> list[tuple[Path, str]]:
    """Copy the geometric method's figures (``geo``: its summary, in ``geo_dir``) into ``figs``, with their captions."""
    out = []
    for f in geo.get("figures", []):
        src = geo_dir / f
        if src.is_file():
            dst = figs / Path(f).name
            files.copy(src, dst)
            out.append((dst, GEOMETRIC_CAPTIONS.get(dst.name, "A figure of the geometric method.")))
    return out

"""Figures of a tolerance study (PNG): ranking, worst-case maps, Monte Carlo histograms, linear against exact.

Lengths in mm, angles in degrees, the machine frame (z down). Every figure is
drawn from the numbers of ``tolerance.json`` (and, for the maps, the
reference machine's feasible samples) and written atomically.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from verne_mb.figures import pyplot, save
from verne_mb.tolerance.linear import QUANTITIES, QUANTITY_UNITS

#: Pose-error statistics of a machine, with their axis labels.
ERROR_KEYS = {
    "max_position_error_mm": "largest |P - P_ideal| (mm)",
    "max_position_error_homed_mm": "largest position error after homing (mm)",
    "max_abs_alpha_error_deg": "largest |alpha - alpha_ideal| (deg)",
    "max_abs_rot_y_deg": "largest |rot_y| (deg)",
    "max_abs_rot_z_deg": "largest |rot_z| (deg)",
}
_LABELS = {
    "position_mm": "position bound sum ||S_k,xyz|| t_k (mm)",
    "x_mm": "x (mm)",
    "y_mm": "y (mm)",
    "z_mm": "z (mm)",
    "alpha_deg": "alpha (deg)",
    "rot_y_deg": "rot_y (deg)",
    "rot_z_deg": "rot_z (deg)",
}


def ranking_figure(study: dict, path: Path, top: int = 12) -> Path:
    """Bars of the largest contribution |S_k| t_k of each tolerance, for the position and the three rotations."""
    plt = pyplot()
    quantities = ("position_mm", "alpha_deg", "rot_y_deg", "rot_z_deg")
    fig, axes = plt.subplots(1, 4, figsize=(16, 5.2), layout="constrained")
    for ax, q in zip(axes, quantities):
        rows = study["ranking"][q][:top][::-1]
        names = [r["parameter"] for r in rows]
        ax.barh(names, [r["max"] for r in rows], color="tab:blue", label="largest over the workspace")
        ax.barh(names, [r["mean"] for r in rows], color="tab:orange", height=0.4, label="mean over the workspace")
        ax.set_xlabel(f"contribution of the tolerance ({QUANTITY_UNITS[q]})")
        ax.set_title(_LABELS[q].split(" sum")[0], fontsize=10)
        ax.tick_params(axis="y", labelsize=8)
    fig.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncols=2, fontsize=9)
    fig.get_layout_engine().set(rect=(0, 0.07, 1, 0.93))
    fig.suptitle("Which tolerances move the platform: |S_k| t_k per parameter (the top ones)", fontsize=11)
    return save(fig, path, 100)


def maps_figure(samples, wc: np.ndarray, path: Path, n_slices: int = 3, quantities=QUANTITIES) -> Path:
    """Linearised worst case of each quantity over slices of the workspace of P (z bands), colour = value.

    ``wc`` holds the worst cases of every quantity of :data:`QUANTITIES`; ``quantities`` are the rows drawn.
    """
    plt = pyplot()
    rows = [QUANTITIES.index(q) for q in quantities]
    z = samples.pose[:, 2]
    edges = np.quantile(z, np.linspace(0.0, 1.0, n_slices + 1))
    fig, axes = plt.subplots(
        len(rows),
        n_slices,
        figsize=(3.6 * n_slices + 1.2, 3.0 * len(rows)),
        squeeze=False,
        layout="constrained",
    )
    for r, i in enumerate(rows):
        q = QUANTITIES[i]
        vmax = float(wc[:, i].max()) if len(wc) else 1.0
        for j in range(n_slices):
            ax = axes[r, j]
            band = (z >= edges[j]) & (z <= edges[j + 1])
            sc = ax.scatter(
                samples.pose[band, 0], samples.pose[band, 1], c=wc[band, i], s=6, vmin=0.0, vmax=vmax, cmap="viridis"
            )
            ax.set_aspect("equal")
            ax.set_title(f"{q}, z {edges[j]:.0f} to {edges[j + 1]:.0f} mm", fontsize=9)
            ax.set_xlabel("x (mm)", fontsize=8)
            ax.set_ylabel("y (mm)", fontsize=8)
            ax.tick_params(labelsize=7)
        fig.colorbar(sc, ax=axes[r, :].tolist(), label=_LABELS[q].split(" sum")[0])
    fig.suptitle("Linearised worst case over the tolerance box, by slices of the workspace of P", fontsize=11)
    return save(fig, path, 80)


def histograms_figure(machines: list[dict], path: Path) -> Path:
    """Histograms over the Monte Carlo machines of each largest pose error and of the volume change."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 3, figsize=(13, 7))
    panels = list(ERROR_KEYS.items()) + [("volume_change_m3", "volume change of P, tool 0 (m^3)")]
    for ax, (key, label) in zip(axes.ravel(), panels):
        values = [m[key] if key == "volume_change_m3" else m["pose_error"].get(key) for m in machines]
        values = [v for v in values if v is not None]
        ax.hist(values, bins=max(5, min(30, len(values) // 3 or 1)), color="tab:blue")
        ax.set_xlabel(label, fontsize=9)
        ax.set_ylabel("machines")
    fig.suptitle(f"Monte Carlo: {len(machines)} machines drawn from the tolerance box, solved exactly", fontsize=11)
    fig.tight_layout()
    return save(fig, path, 90)


def linear_vs_exact_figure(machines: list[dict], path: Path) -> Path:
    """Per machine, the linear model's largest errors against the exact ones (the line: equality)."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(ERROR_KEYS), figsize=(4 * len(ERROR_KEYS), 4))
    for ax, (key, label) in zip(axes, ERROR_KEYS.items()):
        pairs = [
            (m["linear_vs_exact"][key]["exact"], m["linear_vs_exact"][key]["linear"])
            for m in machines
            if m["linear_vs_exact"].get(key, {}).get("exact") is not None
        ]
        if pairs:
            ex, lin = np.array(pairs).T
            ax.scatter(ex, lin, s=10)
            hi = float(max(ex.max(), lin.max())) * 1.05
            ax.plot([0, hi], [0, hi], "k-", lw=0.6)
        ax.set_xlabel(f"exact {label}", fontsize=8)
        ax.set_ylabel("linear model", fontsize=8)
    fig.suptitle("Linear prediction against the exact nonlinear solve, one point per machine", fontsize=11)
    fig.tight_layout()
    return save(fig, path, 90)


#: The rows of the worst-case maps of a small study (the report's): the position bound and the rotations.
SMALL_MAPS = ("position_mm", "alpha_deg", "rot_y_deg", "rot_z_deg")


def write_all(out: Path, result: dict, samples, wc: np.ndarray, bounds, small: bool = False) -> list[Path]:
    """Every figure of a study, in ``out``; returns the paths written (``small``: fewer map rows)."""
    paths = [
        ranking_figure(result["sensitivity"], out / "tolerance_ranking.png"),
        maps_figure(samples, wc, out / "tolerance_worst_case_maps.png", quantities=SMALL_MAPS if small else QUANTITIES),
    ]
    if result["machines"]:
        paths.append(histograms_figure(result["machines"], out / "tolerance_histograms.png"))
        paths.append(linear_vs_exact_figure(result["machines"], out / "tolerance_linear_vs_exact.png"))
    return paths

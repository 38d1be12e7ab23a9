"""Figures of the geometric method, in the spirit of the paper's Figs. 12-15 (PNG).

Lengths in mm, the paper's frame (x, y horizontal); matplotlib's Agg
backend, so no screen is needed. Every figure is rendered to memory and
written with :func:`verne_mb.figures.save` (atomically). The functions
take the :class:`~verne_mb.geometric.method.GeometricModel` ``gm`` and the
:class:`~verne_mb.geometric.method.Workspace` ``ws`` that
:func:`verne_mb.geometric.method.run` computed; this module imports nothing of
the method, which calls it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from verne_mb.figures import pyplot, save

plt = pyplot()

_COLOURS = {"11": "tab:red", "12": "tab:orange", "21": "tab:blue", "31": "tab:green"}


def _outline(ax, geom, **kw):
    geoms = getattr(geom, "geoms", [geom])
    for g in geoms:
        if g.is_empty or not hasattr(g, "exterior"):
            continue
        x, y = g.exterior.xy
        ax.plot(x, y, **kw)
        kw.pop("label", None)


def _save(fig, path: Path) -> Path:
    return save(fig, path, 110)


def regions_figure(gm, alpha: float, path: Path) -> Path:
    """Fig. 13: the regions of P for one alpha (rad).

    Three panels: (a) base joint limits, (b) platform joint limits, (c) all
    passive joint constraints.
    """
    fig, axes = plt.subplots(1, 3, figsize=(15, 5), sharex=True, sharey=True)
    joint = None
    for rod in gm.studied:
        reg = gm.rod_regions(rod, alpha)
        _outline(axes[0], reg["base"], color=_COLOURS[rod], label=f"rod {rod}")
        _outline(axes[1], reg["platform"], color=_COLOURS[rod], label=f"rod {rod}")
        both = reg["base"].intersection(reg["platform"])
        joint = both if joint is None else joint.intersection(both)
    _outline(axes[2], joint, color="k", lw=2, label="all joints")
    titles = ("(a) base joint limits (3V)", "(b) platform joint limits (4V)", "(c) all passive joints")
    for ax, title in zip(axes, titles):
        ax.set_title(title)
        ax.set_aspect("equal")
        ax.set_xlabel("x (mm)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("y (mm)")
    fig.suptitle(f"Locations allowed for P in a horizontal plane, alpha = {math.degrees(alpha):.1f} deg")
    fig.tight_layout()
    return _save(fig, path)


def s1_figure(gm, alpha: float, path: Path) -> Path:
    """Fig. 14: the curves of S1(alpha), alpha in rad, before and after intersection."""
    # constrained layout keeps the axis labels inside the image (tight_layout clipped the x label)
    fig, axes = plt.subplots(1, 2, figsize=(11, 6), sharex=True, sharey=True, layout="constrained")
    for rod in gm.studied:
        for name, g in gm.rod_regions(rod, alpha).items():
            _outline(
                axes[0],
                g,
                color=_COLOURS[rod],
                ls={"disk": ":", "base": "-", "platform": "--"}[name],
                label=f"{rod} {name}",
            )
    _outline(axes[0], gm.box_xy(), color="k", ls="-.", label="box (1V)")
    _outline(axes[1], gm.S1(alpha), color="k", lw=2, label="S1")
    c, a, beta = gm.ellipse(alpha)
    t = np.linspace(0, math.pi, 400)
    for ax in axes:
        ax.plot(c + a * np.cos(t), beta * np.sin(t), color="purple", lw=1, label="half ellipse (Eq. 6)")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_xlabel("x (mm)")
    axes[0].legend(fontsize=6, ncol=2)
    axes[1].legend(fontsize=8)
    axes[0].set_ylabel("y (mm)")
    axes[0].set_title("before intersection")
    axes[1].set_title("after intersection: S1")
    fig.suptitle(f"Zone S1(alpha), alpha = {math.degrees(alpha):.1f} deg")
    return _save(fig, path)


def arcs_figure(gm, ws, z_values, path: Path, tool: float = 0.0) -> Path:
    """Fig. 15: the kept arcs of the half ellipses for given heights z (mm), tool length ``tool`` (mm)."""
    fig, axes = plt.subplots(
        1, len(z_values), figsize=(6 * len(z_values) + 1, 5.5), sharex=True, sharey=True, layout="constrained"
    )
    axes = np.atleast_1d(axes)
    rows = ws.f1[tool]
    colours = plt.cm.ScalarMappable(plt.Normalize(-10.0, 10.0), plt.cm.coolwarm)
    for ax, z in zip(axes, z_values):
        iz = int(np.argmin(np.abs(ws.z - z)))
        zs = ws.z[iz]
        sel = rows[np.isclose(rows[:, 0], zs)]
        for _, a_deg, x0, _, x1, _ in sel:
            c, a, beta = gm.ellipse(math.radians(a_deg))
            x = np.linspace(min(x0, x1), max(x0, x1), 30)
            y = beta * np.sqrt(np.clip(1 - ((x - c) / a) ** 2, 0, 1))
            ax.plot(x, y, color=colours.to_rgba(a_deg), lw=0.6)
        lo, hi = gm.I2(0.0)
        where = "I2" if lo <= zs <= hi else ("I3" if zs < lo else "I1")
        ax.set_title(f"z = {zs:.1f} mm ({where}), {len(sel)} kept arcs")
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_xlabel("x (mm)")
    axes[0].set_ylabel("y (mm)")
    fig.colorbar(colours, ax=list(axes), label="platform tilt alpha of the arc (deg)")
    fig.suptitle("Places of P for one height: kept arcs of the half ellipses, coloured by alpha")
    return _save(fig, path)


def all_figures(gm, ws, out: Path) -> list[Path]:
    """The three figures, written into ``out``."""
    alpha = math.radians(5.0)
    lo, hi = gm.I2(0.0)
    z_in = 0.5 * (lo + hi)
    z_out = max(ws.z.min(), lo - 20.0)
    return [
        regions_figure(gm, alpha, out / "fig13_regions.png"),
        s1_figure(gm, alpha, out / "fig14_s1.png"),
        arcs_figure(gm, ws, (z_in, z_out), out / "fig15_arcs.png", ws.tools[0]),
    ]

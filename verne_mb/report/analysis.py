"""Numbers the report and the viewer derive from a sampling output.

* :func:`binding_constraints`: for each feasible sample, the constraint
  that limits the workspace nearest to it;
* :func:`singularity_margins`: the serial margin (rod to the horizontal)
  and the parallel margin (sigma_min of the passive closure Jacobian) over
  the feasible samples;
* :func:`strokes_of_tool_tips`: the slider triples that put the tool tip at
  given points (tool tip back to P, then the closed-form inverse
  kinematics).

No drawing happens here (:mod:`verne_mb.report.figures` draws). Lengths in
mm, angles in degrees, the paper's frame (z down).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from verne_mb.exceptions import InputError
from verne_mb.kinematics import closure, inverse


def binding_constraints(data, t: int, feasible: np.ndarray, names, stroke=None) -> np.ndarray:
    """The constraint that binds each feasible sample nearest.

    It is the first constraint failed by the sample's nearest infeasible
    sample in slider space, or ``stroke`` when a face of the stroke box is
    nearer (every sample lies inside the stroke, so no sample fails it).

    Args:
        data: a loaded sampling output (:func:`verne_mb.workspace.sampling.load`).
        t: index of the tool length in the run.
        feasible: mask of the feasible samples (N,).
        names: the constraint names, in the order of the violation bits.
        stroke: (rho_min, rho_max), mm; default the extent of the samples.

    Returns:
        One name per feasible sample (``"none"`` when nothing binds).
    """
    rho = data["rho_mm"]
    bits = data["bits"][t]
    bad = np.flatnonzero(~feasible)
    out = np.full(int(feasible.sum()), "none", dtype="<U20")
    if not feasible.any():
        return out
    lo, hi = stroke if stroke is not None else (rho.min(), rho.max())
    r = rho[feasible]
    to_face = np.minimum(r - lo, hi - r).min(axis=1)
    dist = np.full(len(r), np.inf)
    if len(bad):
        dist, nearest = cKDTree(rho[bad]).query(r)
        nb = bits[bad][nearest]
        for k in reversed(range(len(names))):  # the first failed constraint wins
            out[(nb >> k) & 1 == 1] = names[k]
    out[to_face < dist] = "stroke"
    return out


@dataclass(frozen=True)
class SingularityMargins:
    """Distances to the two kinds of singularity over a workspace.

    Attributes:
        serial_deg: per feasible sample, the smallest angle of a rod to the
            horizontal, degrees (0 at a serial singularity).
        subset: indices (into the samples) of the poses where the parallel
            margin was computed.
        sigma_min: per pose of ``subset``, the smallest singular value of the
            passive closure Jacobian (0 at a parallel singularity).
    """

    serial_deg: np.ndarray
    subset: np.ndarray
    sigma_min: np.ndarray

    def stats(self) -> dict:
        """Minimum and median of both margins (``None`` when there is no sample)."""
        s, g = self.serial_deg, self.sigma_min
        return {
            "serial_margin_deg_min": float(s.min()) if len(s) else None,
            "serial_margin_deg_median": float(np.median(s)) if len(s) else None,
            "sigma_min_min": float(g.min()) if len(g) else None,
            "sigma_min_median": float(np.median(g)) if len(g) else None,
            "sigma_samples": int(len(g)),
        }


def singularity_margins(machine, data, feasible: np.ndarray, n: int = 1500, seed: int = 0) -> SingularityMargins:
    """Serial and parallel singularity margins over the feasible samples.

    The serial margin is read from the sampling output for every feasible
    sample; the parallel one needs a closure solve per pose, so it is taken
    on ``n`` feasible samples drawn at random (``seed``).

    Args:
        machine: the multibody machine (:func:`verne_mb.kinematics.closure.build`).
        data: a loaded sampling output.
        feasible: mask of the feasible samples (N,).
        n: number of poses where sigma_min is computed.
        seed: seed of the draw of those poses.
    """
    idx = np.flatnonzero(feasible)
    rng = np.random.default_rng(seed)
    sub = rng.choice(idx, size=min(n, len(idx)), replace=False) if len(idx) else idx
    q_seed = closure.analytic_seed(machine, data["rho_mm"][sub])
    sig = np.array([closure.solve(machine, r, q, sigma=True).sigma_min for r, q in zip(data["rho_mm"][sub], q_seed)])
    return SingularityMargins(data["serial_margin_deg"][feasible], sub, sig)


def strokes_of_tool_tips(machine, tips_mm, d_pu_mm: float) -> np.ndarray:
    """Slider triples that put the tool tip at the given points.

    The machine's own inverse kinematics of the tool tip
    (:func:`verne_mb.kinematics.inverse.strokes_of_points`: the ideal closed
    form as a seed, Newton on the multibody model), so that a machine as
    built is driven along the path asked, not the ideal machine's.

    Args:
        machine: the multibody model.
        tips_mm: tool-tip points U (N, 3), mm, world frame.
        d_pu_mm: distance P to tool tip, ``l_p1 + l_u``, mm.

    Returns:
        rho (N, 3), mm; a row is NaN where the point is out of reach (leg I
        does not close, or a rod cannot reach in the working mode). The
        stroke is not checked.
    """
    rho, _ = inverse.strokes_of_points(machine, tips_mm, d_pu_mm=d_pu_mm)
    return rho


def strokes_along_tool_tips(machine, tips_mm, d_pu_mm: float) -> np.ndarray:
    """:func:`strokes_of_tool_tips` for a path to draw: every point must be reached.

    Raises:
        InputError: naming ``tip_path`` and the first row (1-based) out of reach.
    """
    rho = strokes_of_tool_tips(machine, tips_mm, d_pu_mm)
    lost = np.flatnonzero(np.isnan(rho).any(axis=1))
    if len(lost):
        raise InputError(f"row {int(lost[0]) + 1} is out of reach", parameter="tip_path", value=int(lost[0]) + 1)
    return rho

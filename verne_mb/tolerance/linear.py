"""The linear tolerance model over the workspace: which errors matter, where, and by how much.

At each feasible sample n the first-order change of the pose under a
deviation vector delta (48, mm and deg) is ``S_n delta`` (S_n the 6 x 48
sensitivity matrix of :mod:`verne_mb.kinematics.sensitivity`). For a
tolerance box ``|delta_k| <= t_k``:

* contribution of parameter k to output o: ``|S_n,ok| t_k``;
* linearised worst case of output o: ``sum_k |S_n,ok| t_k`` (attained at
  the corner ``delta_k = t_k sign(S_n,ok)``);
* position bound: ``sum_k ||S_n,xyz,k|| t_k`` (mm), an upper bound of
  ``|dP|`` over the box (the triangle inequality), within a factor 2 of
  the attained maximum (for every unit u the corner ``t sign(S^T u)``
  reaches ``sum_k |u . S_k| t_k``, whose mean over the sphere is half the
  bound; 2 is approached when the S_k point every way).

Statistics over the feasible set are weighted by each sample's share of the
workspace of P (``|det dP/drho|``, the change of variables of
:mod:`verne_mb.workspace.volumes`), so that a mean is a mean over the
workspace, not over the stroke box.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from verne_mb import ties
from verne_mb.kinematics.sensitivity import OUTPUTS
from verne_mb.model.params import Params
from verne_mb.model.tolerances import PARAMETER_UNITS, PARAMETERS

#: The quantities of the linear worst case: the position bound, then every pose output.
QUANTITIES: tuple[str, ...] = ("position_mm",) + OUTPUTS
#: Unit of each quantity.
QUANTITY_UNITS: dict[str, str] = {q: ("deg" if q.endswith("_deg") else "mm") for q in QUANTITIES}


def position_norms(S: np.ndarray) -> np.ndarray:
    """``||S_n,xyz,k||`` (N, 48): the position change per unit of each parameter, mm per mm or deg."""
    return np.linalg.norm(S[:, :3, :], axis=1)


def contributions(S: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """Per sample, quantity and parameter the contribution (N, 7, 48) of its tolerance, in the quantity's unit.

    Quantity 0 is the position (``||S_xyz,k|| t_k``), then the six outputs (``|S_ok| t_k``).
    """
    t = np.asarray(bounds, dtype=float)
    return np.concatenate([position_norms(S)[:, None, :], np.abs(S)], axis=1) * t


def worst_case(S: np.ndarray, bounds: np.ndarray) -> np.ndarray:
    """Linearised worst case (N, 7) of each quantity over the tolerance box (:data:`QUANTITIES` order)."""
    return contributions(S, bounds).sum(axis=2)


@dataclass(frozen=True)
class Samples:
    """The feasible samples a linear study runs on.

    Attributes:
        rho_mm: (N, 3) slider strokes, mm.
        pose: (N, 6) poses (mm, deg), :data:`verne_mb.kinematics.sensitivity.OUTPUTS` order.
        S: (N, 6, 48) sensitivity matrices.
        sigma_min: (N,) smallest singular value of the passive closure Jacobian (m per unit step).
        weight: (N,) share of the workspace of P of each sample (sums to 1).
        joint_margin_deg: (N,) smallest GLK margin of the twelve ball joints, degrees (NaN if unknown).
    """

    rho_mm: np.ndarray
    pose: np.ndarray
    S: np.ndarray
    sigma_min: np.ndarray
    weight: np.ndarray
    joint_margin_deg: np.ndarray

    def __post_init__(self):
        """Drop the singular samples and normalise the weights (frozen: set once, here)."""
        finite = np.all(np.isfinite(self.S), axis=(1, 2))
        if not finite.all():  # singular samples carry no linear model
            for name in ("rho_mm", "pose", "S", "sigma_min", "weight", "joint_margin_deg"):
                object.__setattr__(self, name, getattr(self, name)[finite])
        total = self.weight.sum()
        weight = self.weight / total if total > 0 else np.full(len(self.weight), 1.0 / max(len(self.weight), 1))
        object.__setattr__(self, "weight", weight)


def ranking(samples: Samples, bounds: np.ndarray, top: int = 10) -> dict:
    """Per quantity, the parameters ranked by the largest contribution of their tolerance over the workspace.

    Returns:
        ``{"per_parameter": {parameter: {quantity: {"max", "mean"}}}, "ranking": {quantity: [{"parameter",
        "max", "mean", "unit"}, ...]}}``; the contribution in the quantity's unit.
    """
    C = contributions(samples.S, bounds)
    cmax = C.max(axis=0)  # (7, 48)
    cmean = np.einsum("n,nqk->qk", samples.weight, C)
    per_parameter = {
        name: {q: {"max": float(cmax[i, k]), "mean": float(cmean[i, k])} for i, q in enumerate(QUANTITIES)}
        for k, name in enumerate(PARAMETERS)
    }
    ranked = {}
    for i, q in enumerate(QUANTITIES):
        order = ties.ranked(cmax[i], largest=True)[:top]  # mirror-symmetric parameters tie: by index
        ranked[q] = [
            {
                "parameter": PARAMETERS[k],
                "max": float(cmax[i, k]),
                "mean": float(cmean[i, k]),
                "unit": QUANTITY_UNITS[q],
                "per_unit_max": float(cmax[i, k] / bounds[k]) if bounds[k] > 0 else None,
                "parameter_unit": PARAMETER_UNITS[k],
            }
            for k in order
        ]
    return {"per_parameter": per_parameter, "ranking": ranked}


def singular_tilt_deg(p: Params) -> float | None:
    """The platform tilt |alpha| at which leg I is singular, ``arccos(r1 / R1)`` in degrees (None if r1 >= R1)."""
    return math.degrees(math.acos(p.r1 / p.R1)) if p.r1 < p.R1 else None


def where_largest(p: Params, samples: Samples, wc: np.ndarray) -> dict:
    """For each quantity, the sample where its linear worst case is largest, and what lies near it.

    Beside the pose and strokes: the smallest singular value of the passive
    closure Jacobian there and its rank among the samples (a small value:
    near a singularity), the platform tilt against the leg I singular tilt,
    the distance of the nearest slider to its stroke end and the smallest
    GLK margin; ``near`` names what is closest in relative terms.
    """
    out = {}
    sig_sorted = np.sort(samples.sigma_min)
    tilt = singular_tilt_deg(p)
    span = p.rho_max - p.rho_min
    for i, q in enumerate(QUANTITIES):
        n = ties.argbest(wc[:, i], largest=True)  # near-equal peaks (symmetric poses): the first sample
        rho = samples.rho_mm[n]
        stroke_gap = float(min((rho - p.rho_min).min(), (p.rho_max - rho).min()))
        alpha = float(samples.pose[n, 3])
        sigma = float(samples.sigma_min[n])
        # sigma_min ties along (1, 1, 1) lines of the grid (a pure z shift): count the ties in, within the tolerance
        percentile = float(100.0 * np.sum(sig_sorted <= sigma * (1 + ties.RELATIVE_TIE)) / len(sig_sorted))
        margin = float(samples.joint_margin_deg[n])
        # relative closeness in [0, 1]: 0 on the singularity / boundary itself
        closeness = {
            "ill conditioning (low sigma_min)": percentile / 100.0,
            "leg I singular tilt": (1.0 - abs(alpha) / tilt) if tilt else 1.0,
            "stroke end": stroke_gap / (0.5 * span),
            "GLK joint limit": margin / 30.0 if math.isfinite(margin) else 1.0,
        }
        near = min(closeness, key=closeness.get)
        out[q] = {
            "value": float(wc[n, i]),
            "unit": QUANTITY_UNITS[q],
            "rho_mm": [float(r) for r in rho],
            "pose": {k: float(v) for k, v in zip(OUTPUTS, samples.pose[n])},
            "sigma_min": sigma,
            "sigma_min_percentile": percentile,
            "alpha_deg": alpha,
            "leg1_singular_tilt_deg": tilt,
            "stroke_end_mm": stroke_gap,
            "joint_margin_deg": margin if math.isfinite(margin) else None,
            "near": near,
        }
    return out


def summary(p: Params, samples: Samples, bounds: np.ndarray) -> dict:
    """The linear study of a tolerance box: ranking, worst cases and where they are largest.

    Returns:
        ``{"samples", "ranking", "per_parameter", "worst_case": {quantity: {"max", "mean", "p95", "unit"}},
        "where_largest"}``.
    """
    wc = worst_case(samples.S, bounds)
    rank = ranking(samples, bounds)
    stats = {}
    for i, q in enumerate(QUANTITIES):
        v = wc[:, i]
        stats[q] = {
            "max": float(v.max()),
            "mean": float(samples.weight @ v),
            "p95": float(np.percentile(v, 95)),
            "unit": QUANTITY_UNITS[q],
        }
    return {
        "samples": int(len(samples.S)),
        "ranking": rank["ranking"],
        "per_parameter": rank["per_parameter"],
        "worst_case": stats,
        "where_largest": where_largest(p, samples, wc),
    }

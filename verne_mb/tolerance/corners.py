"""The linear worst case checked by exact solves: the corner deviations it predicts, built and solved.

For a quantity at a pose the linear model names the corner of the tolerance
box that maximises it (``delta_k = t_k sign(S_ok)`` for an output o; for the
position, the corner found by :func:`position_corner`). The machine with
exactly those deviations is generated (URDF, closures), assembled, and
solved at the same strokes from the reference configuration; its exact pose
change is set beside the prediction. Their ratio says how far the linear
model holds: about 1 for tolerances of hundredths of a millimetre, away
from singularities.
"""

from __future__ import annotations

import numpy as np

from verne_mb import ties
from verne_mb.exceptions import ModelFileError
from verne_mb.kinematics import closure
from verne_mb.kinematics.sensitivity import OUTPUTS
from verne_mb.model import params
from verne_mb.model import tolerances as tl
from verne_mb.tolerance.linear import QUANTITIES, QUANTITY_UNITS

_POSE_KEYS = OUTPUTS


def position_corner(S: np.ndarray, bounds: np.ndarray, iterations: int = 20) -> np.ndarray:
    """A corner of the box that (locally) maximises ``|S_xyz delta|``, from one sensitivity matrix (6, 48).

    Alternates ``delta = t sign(S_xyz^T u)`` and ``u = S_xyz delta / |S_xyz delta|``
    (each step cannot decrease the norm), from the best of the three axis corners.
    """
    Sx = S[:3]
    best = None
    for axis in range(3):
        delta = bounds * ties.sign(Sx[axis])
        for _ in range(iterations):
            v = Sx @ delta
            norm = np.linalg.norm(v)
            if norm == 0.0:
                break
            new = bounds * ties.sign(Sx.T @ (v / norm))
            if np.array_equal(new, delta):
                break
            delta = new
        if best is None or np.linalg.norm(Sx @ delta) > np.linalg.norm(Sx @ best):
            best = delta
    return best


def corner(S: np.ndarray, bounds: np.ndarray, quantity: str) -> np.ndarray:
    """The corner deviation (48,) the linear model gives for ``quantity`` at a pose of sensitivity S (6, 48)."""
    if quantity == "position_mm":
        return position_corner(S, bounds)
    return bounds * ties.sign(S[OUTPUTS.index(quantity)])


def linear_value(S: np.ndarray, delta: np.ndarray, quantity: str) -> float:
    """The linear model's change of ``quantity`` under ``delta``: |dP| (mm) or the output's change."""
    d = S @ delta
    return float(np.linalg.norm(d[:3])) if quantity == "position_mm" else float(d[OUTPUTS.index(quantity)])


def exact_value(base: params.Params, delta: np.ndarray, rho_mm, q_ref: np.ndarray, pose_ref) -> np.ndarray | None:
    """The exact change of every quantity when the machine ``base`` is built with ``delta`` added.

    Args:
        base: the reference machine's model (deviations added to its own).
        delta: the deviation vector (48,), mm and deg.
        rho_mm: the strokes, mm.
        q_ref: the reference machine's configuration there (a warm start).
        pose_ref: the reference pose there (6,), mm and deg.

    Returns:
        the changes (7,) in :data:`QUANTITIES` order (|dP| in mm, then the
        six outputs), or None where the deviated machine is no machine (a
        deviation beyond the plausibility bound of a model file) or does not
        assemble.
    """
    try:
        p = params.from_dict(tl.with_deviations(base.raw, delta), source=base.source)
        machine = closure.build(p)
    except ModelFileError:  # implausible deviations, or no assembly at home: no exact value
        return None
    res = closure.solve(machine, rho_mm, q_ref)
    if not res.ok:
        return None
    d = np.array([res.pose.as_dict()[k] for k in _POSE_KEYS]) - np.asarray(pose_ref, dtype=float)
    return np.concatenate([[np.linalg.norm(d[:3])], d])


def check(base: params.Params, machine, samples, bounds: np.ndarray, wc: np.ndarray, n_poses: int = 3) -> dict:
    """Per quantity, at its ``n_poses`` worst samples: the predicted corner built and solved exactly.

    Args:
        base: the reference model.
        machine: its multibody model (for the warm starts).
        samples: the :class:`verne_mb.tolerance.linear.Samples` of the study.
        bounds: the tolerance box (48,).
        wc: the linear worst cases (N, 7) of the samples.
        n_poses: worst samples checked per quantity.

    Returns:
        ``{quantity: [{"rho_mm", "linear", "exact", "ratio", "unit", "sigma_min"}, ...]}``; ``exact``
        is None (and ``ratio`` None) where the corner machine does not assemble.
    """
    out = {}
    for i, q in enumerate(QUANTITIES):
        rows = []
        for n in ties.ranked(wc[:, i], largest=True)[:n_poses]:  # z shifts tie exactly: by sample index
            S = samples.S[n]
            delta = corner(S, bounds, q)
            lin = abs(linear_value(S, delta, q))
            rho = samples.rho_mm[n]
            q_ref = machine.aim_rods(
                rho * 1e-3, samples.pose[n, :3] * 1e-3, closure.matrices_from_rpy_deg(samples.pose[n, 3:])
            )
            ex = exact_value(base, delta, rho, q_ref, samples.pose[n])
            exact = None if ex is None else abs(float(ex[i]))
            rows.append(
                {
                    "rho_mm": [float(r) for r in rho],
                    "linear": lin,
                    "exact": exact,
                    "ratio": (exact / lin) if exact is not None and lin > 0 else None,
                    "unit": QUANTITY_UNITS[q],
                    "sigma_min": float(samples.sigma_min[n]),
                }
            )
        out[q] = rows
    return out


#: Quantiles of sigma_min at which :func:`linearity` probes the linear model, and the scales of the box.
LINEARITY_QUANTILES = (0.0, 0.01, 0.1, 0.5, 1.0)
LINEARITY_SCALES = (1.0, 4.0, 16.0)


def linearity(base: params.Params, machine, samples, bounds: np.ndarray) -> list[dict]:
    """Where the linear model fails: exact against linear at poses of growing conditioning and growing boxes.

    At the samples whose sigma_min sits at :data:`LINEARITY_QUANTILES` of the
    feasible set (from the worst conditioned, nearest a singularity, to the
    best), the position corner of the box scaled by each of
    :data:`LINEARITY_SCALES` is built and solved exactly. ``ratio`` = exact
    |dP| / linear |dP|: 1 where the first-order model holds; it drifts from 1
    as the box grows and as the pose nears a singularity (sigma_min -> 0).

    A scaled box whose corner lies beyond the plausibility bound of a
    deviation (10 mm, 5 deg) is not built: ``plausible`` false, ``exact_mm``
    and ``ratio`` None.

    Returns:
        one ``{"sigma_min", "quantile", "rho_mm", "scales": [{"scale", "linear_mm", "exact_mm", "ratio",
        "plausible"}]}`` per pose.
    """
    order = ties.ranked(samples.sigma_min)
    own = tl.deviation_vector(base.deviations)
    out = []
    for quantile in LINEARITY_QUANTILES:
        n = int(order[min(len(order) - 1, int(round(quantile * (len(order) - 1))))])
        S = samples.S[n]
        delta = position_corner(S, bounds)
        rho = samples.rho_mm[n]
        q_ref = machine.aim_rods(
            rho * 1e-3, samples.pose[n, :3] * 1e-3, closure.matrices_from_rpy_deg(samples.pose[n, 3:])
        )
        rows = []
        for scale in LINEARITY_SCALES:
            lin = abs(linear_value(S, scale * delta, "position_mm"))
            # a box scaled past the plausibility bound of a deviation is no machine: no exact solve
            plausible = bool(np.all(np.abs(own + scale * delta) <= tl.PARAMETER_LIMITS))
            ex = exact_value(base, scale * delta, rho, q_ref, samples.pose[n]) if plausible else None
            exact = None if ex is None else float(ex[0])
            rows.append(
                {
                    "scale": scale,
                    "linear_mm": lin,
                    "exact_mm": exact,
                    "ratio": exact / lin if exact is not None and lin > 0 else None,
                    "plausible": plausible,
                }
            )
        out.append(
            {
                "sigma_min": float(samples.sigma_min[n]),
                "quantile": quantile,
                "rho_mm": [float(r) for r in rho],
                "scales": rows,
            }
        )
    return out

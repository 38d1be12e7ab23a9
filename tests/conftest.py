"""Shared fixtures: the nominal model, its multibody machine, seeded poses."""

from __future__ import annotations

import numpy as np
import pytest

from verne_mb import analytic, closure, params


@pytest.fixture(scope="session")
def nominal() -> params.Params:
    return params.load()


@pytest.fixture(scope="session")
def machine(nominal):
    return closure.build(nominal)


def random_working_poses(p: params.Params, n: int, seed: int):
    """``n`` random P positions (mm) of the working mode whose sliders lie
    within the stroke, drawn in the box that holds the nominal workspace;
    returns x, y, z, alpha (rad) and rho (mm) from the analytic IK."""
    rng = np.random.default_rng(seed)
    out = []
    while sum(len(o[0]) for o in out) < n:
        x = rng.uniform(-320, 280, 4 * n)
        y = rng.uniform(-300, 300, 4 * n)
        z = rng.uniform(650, 1400, 4 * n)
        rho, alpha, ok = analytic.ik(x, y, z, p)
        with np.errstate(invalid="ignore"):
            ok &= np.all((rho >= p.rho_min) & (rho <= p.rho_max), axis=1)
        # keep away from the leg-I singularity, where the pose is ill-conditioned
        ok &= np.cos(alpha) > p.r1 / p.R1 + 0.05
        out.append((x[ok], y[ok], z[ok], alpha[ok], rho[ok]))
    cat = [np.concatenate([o[i] for o in out])[:n] for i in range(5)]
    return tuple(cat)

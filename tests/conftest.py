"""Shared fixtures: the nominal model, its multibody machine, seeded poses."""

from __future__ import annotations

import pytest

from verne_mb.kinematics import analytic, closure
from verne_mb.model import params


@pytest.fixture(scope="session")
def nominal() -> params.Params:
    return params.load()


@pytest.fixture(scope="session")
def machine(nominal):
    return closure.build(nominal)


def random_working_poses(p: params.Params, n: int, seed: int):
    """``n`` random P positions (mm) of the working mode whose sliders lie
    within the stroke, drawn in the box that holds the nominal workspace;
    returns x, y, z (mm), alpha (deg) and rho (mm) from the analytic IK. Kept
    away from the leg-I singularity, where the pose is ill-conditioned."""
    return analytic.random_poses(p, n, seed, (-320, -300, 650), (280, 300, 1400), cos_margin=0.05)

"""An independent witness of the machine as built: the six rod-length equations
solved by scipy from the model file's numbers alone.

The witness reads the TOML file itself (tomllib, in tests/as_built.py), builds every joint centre,
rod length and guideway axis from the formulas of docs/model.md
(``A_ij(rho) = A_ij(0) + rho_i u_i``, ``B_ij = P + R b_ij``,
``|B_ij - A_ij| = L_ij``, ``R = Rz(rot_z) Ry(rot_y) Rx(alpha)``) and solves the
six distance equations for the six pose coordinates with
``scipy.optimize.least_squares``. It shares no code with the project's solvers:
only the seed (the paper's closed form of the ideal machine) comes from
``verne_mb``. The multibody forward kinematics (Pinocchio, the URDF, the
closure constraints) must agree with it on the nominal machine and on a
machine with manufacturing errors.
"""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from scipy.optimize import least_squares

from verne_mb.kinematics import analytic, closure
from verne_mb.model import params

from .as_built import RODS, FromFile, rx, ry, rz
from .conftest import write_model

#: Poses whose passive closure Jacobian has a smallest singular value under
#: this are near a parallel singularity: there the pose is ill-conditioned and
#: the two solvers may differ by more than the tolerance; counted apart.
SIGMA_ILL = 2e-3


class Witness:
    """The machine of one model file, from its numbers only (mm, radians inside)."""

    def __init__(self, path):
        g = FromFile(path)
        self.A0 = np.array([g.A0[r] for r in RODS])
        self.b = np.array([g.b[r] for r in RODS])
        self.L = np.array([g.L[r] for r in RODS])
        self.u = np.array([g.u[int(r[0])] for r in RODS])

    def equations(self, X, rho):
        """|B_ij - A_ij| - L_ij (6,), mm, for X = (x, y, z, alpha, rot_y, rot_z)."""
        R = rz(X[5]) @ ry(X[4]) @ rx(X[3])
        A = self.A0 + self.u * np.asarray(rho)[[0, 0, 1, 1, 2, 2], None]
        B = X[:3] + self.b @ R.T
        return np.linalg.norm(B - A, axis=1) - self.L

    def fk(self, rho, seed):
        """The pose (x, y, z mm, alpha, rot_y, rot_z deg) nearest the seed, and the largest residual (mm)."""
        sol = least_squares(self.equations, seed, args=(rho,), xtol=1e-15, ftol=1e-15, gtol=1e-15, method="lm")
        X = sol.x.copy()
        return np.r_[X[:3], np.degrees(X[3:])], float(np.abs(sol.fun).max())


def _deviated_model(tmp_path, seed: int):
    """The nominal model with every joint centre, rod length and guideway off by
    a few tenths of a millimetre or a few hundredths of a degree (seeded)."""
    rng = np.random.default_rng(seed)
    raw = copy.deepcopy(params.load().raw)
    dev = {}
    for r in RODS:
        dev["A" + r] = [float(v) for v in rng.uniform(-0.3, 0.3, 3)]
        dev["B" + r] = [float(v) for v in rng.uniform(-0.3, 0.3, 3)]
        dev["L" + r] = float(rng.uniform(-0.2, 0.2))
    for i in (1, 2, 3):
        dev[f"guideway{i}"] = [float(v) for v in rng.uniform(-0.03, 0.03, 2)]
    raw["deviations"] = dev
    return write_model(tmp_path, raw, "as_built.toml")


def _agreement(model_path, n: int, seed: int):
    """Multibody fk against the witness on ``n`` random triples the machine assembles."""
    p = params.load(model_path)
    machine = closure.build(p)
    witness = Witness(model_path)
    rng = np.random.default_rng(seed)
    worst_mm = worst_deg = 0.0
    compared = ill = 0
    rotations = []
    while compared + ill < n:
        rho = rng.uniform(p.rho_min, p.rho_max, 3)
        res = closure.solve(machine, rho, sigma=True)
        if res.status != "ok":
            continue
        X0, ok = analytic.fk(rho[None], p.ideal() if hasattr(p, "ideal") else p)
        if not ok[0]:
            continue
        seed_pose = np.r_[X0[0, :3], math.radians(X0[0, 3]), 0.0, 0.0]
        pose, residual = witness.fk(rho, seed_pose)
        P = res.pose
        mb = np.array([P.x_mm, P.y_mm, P.z_mm, P.alpha_deg, P.rot_y_deg, P.rot_z_deg])
        if res.sigma_min < SIGMA_ILL:
            ill += 1
            continue
        assert residual < 1e-9
        worst_mm = max(worst_mm, float(np.abs(pose[:3] - mb[:3]).max()))
        worst_deg = max(worst_deg, float(np.abs(pose[3:] - mb[3:]).max()))
        rotations.append(np.abs(mb[4:]).max())
        compared += 1
    return worst_mm, worst_deg, compared, ill, max(rotations)


def test_the_nominal_machine_agrees_with_the_witness():
    worst_mm, worst_deg, compared, ill, rot = _agreement(params.NOMINAL_MODEL, 120, seed=61)
    assert worst_mm <= 1e-6 and worst_deg <= 1e-6
    assert compared >= 100 and rot <= 1e-9  # the ideal parallelograms block rot_y and rot_z


def test_a_machine_as_built_agrees_with_the_witness(tmp_path):
    """Joint centres, rod lengths and guideways off by tenths of a mm: no
    closed form holds, the platform turns about y and z, and the multibody
    model still agrees with the six distance equations to 1e-6 mm / 1e-6 deg."""
    worst_mm, worst_deg, compared, ill, rot = _agreement(_deviated_model(tmp_path, 62), 120, seed=63)
    assert worst_mm <= 1e-6 and worst_deg <= 1e-6
    assert compared >= 100
    assert rot > 1e-4  # parasitic rotations about y and z exist, and the witness sees the same


@pytest.mark.slow
def test_500_triples_of_a_machine_as_built_agree_with_the_witness(tmp_path):
    worst_mm, worst_deg, compared, ill, _ = _agreement(_deviated_model(tmp_path, 64), 520, seed=65)
    assert worst_mm <= 1e-6 and worst_deg <= 1e-6
    assert compared >= 500, f"{ill} ill-conditioned poses (sigma_min < {SIGMA_ILL}) counted apart"

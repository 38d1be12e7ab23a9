"""The machine as built, read straight from a model file's TOML numbers.

A test-side reading of the formulas of docs/model.md, sharing no code with
``verne_mb``: ``A_ij(rho) = A_ij(0) + rho_i u_i``, ``u_i = Rx(a) Ry(b) e_z``,
``B_ij = P + R b_ij``, rod lengths ``L_i + dL_ij`` (mm, radians inside).
"""

from __future__ import annotations

import math
import tomllib

import numpy as np

RODS = ("11", "12", "21", "22", "31", "32")


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


class FromFile:
    """The as-built geometry of a model file, from its TOML numbers and the formulas of docs/model.md (mm, rad)."""

    def __init__(self, path):
        with open(path, "rb") as f:
            m = tomllib.load(f)
        d1, D1, r1, R1, d2, D2, r4, R2, e = (m[k] for k in ("d1", "D1", "r1", "R1", "d2", "D2", "r4", "R2", "e"))
        base = {
            "11": (d1, r1),
            "12": (d1, -r1),
            "21": (d2, -r4),
            "22": (d2 + e, -r4),
            "31": (d2, r4),
            "32": (d2 + e, r4),
        }
        plat = {
            "11": (D1, R1),
            "12": (D1, -R1),
            "21": (D2, -R2),
            "22": (D2 + e, -R2),
            "31": (D2, R2),
            "32": (D2 + e, R2),
        }
        dev = m.get("deviations", {})
        self.A0 = {r: np.array([*base[r], 0.0]) + dev.get("A" + r, [0.0, 0.0, 0.0]) for r in RODS}
        self.b = {r: np.array([*plat[r], 0.0]) + dev.get("B" + r, [0.0, 0.0, 0.0]) for r in RODS}
        self.L = {r: m["L" + r[0]] + dev.get("L" + r, 0.0) for r in RODS}
        self.u = {}
        self.turn = {}
        for i in (1, 2, 3):
            a, b = (math.radians(v) for v in dev.get(f"guideway{i}", [0.0, 0.0]))
            self.turn[i] = rx(a) @ ry(b)
            self.u[i] = self.turn[i] @ np.array([0.0, 0.0, 1.0])
        self.housings = {k: v for k, v in m["housings"].items()}

    def A(self, rod, rho_mm):
        return self.A0[rod] + rho_mm[int(rod[0]) - 1] * self.u[int(rod[0])]

    def housing(self, joint):
        h = self.housings[joint]
        return ry(math.radians(h["psi"])) @ rx(math.radians(h["theta"])) @ rz(math.radians(h["phi"]))

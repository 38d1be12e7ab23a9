"""The workpiece stock as an obstacle: a box on the table that every body but the tool must keep out of.

The setup's ``stock_min``, ``stock_max`` (program frame, mm) make a box that
turns with the table: its centre at the program point halfway between the
corners, its axes the program frame's (X along x, Y and Z reversed) turned by
``Rx(A) Rz(C)`` about the pivot. At each assembled configuration every body of
the coal collision model but the tool (which cuts it) and the table (which
carries it) is tested against it with coal, after a bounding-sphere test
that leaves out the bodies far from it. A hit counts as the verdict's
``collision``.

Units: mm at the interface, metres inside (coal, Pinocchio).
"""

from __future__ import annotations

import coal
import numpy as np
import pinocchio as pin

from verne_mb.program import frames

_MM = 1e-3
#: The bodies the stock never counts against.
EXEMPT = ("tool", "table")


class Stock:
    """The stock of a setup, tested against the machine's bodies (see the module docstring).

    Args:
        checker: the machine's :class:`verne_mb.verdict.checker.Checker` (its tool-free coal model).
        setup: the setup with ``stock_min_mm`` and ``stock_max_mm``.
        pivot_mm: the table's pivot, machine frame, mm.
    """

    def __init__(self, checker, setup: frames.Setup, pivot_mm):
        cm = checker.collision_model(0.0)
        self.machine = checker.machine
        self.geom_model = cm.geom_model
        self.geom_data = pin.GeometryData(cm.geom_model)
        lo, hi = np.asarray(setup.stock_min_mm, float), np.asarray(setup.stock_max_mm, float)
        self.box = coal.Box(*((hi - lo) * _MM))
        self.box.computeLocalAABB()
        self.centre_mm = 0.5 * (lo + hi)
        self.setup, self.pivot_mm = setup, np.asarray(pivot_mm, float)
        self.bodies = []
        for k, o in enumerate(cm.geom_model.geometryObjects):
            if o.name not in EXEMPT:
                o.geometry.computeLocalAABB()
                self.bodies.append((k, o.geometry, float(o.geometry.aabb_radius), np.array(o.geometry.aabb_center)))

    def hits(self, Q: np.ndarray, ac_deg: np.ndarray) -> np.ndarray:
        """(N,) True where a body other than the tool and the table intersects the stock.

        Args:
            Q: (N, nq) assembled configurations of the machine.
            ac_deg: (N, 2) the table's A, C there, degrees.
        """
        ac = np.asarray(ac_deg, float).reshape(-1, 2)
        centres = frames.to_machine(np.broadcast_to(self.centre_mm, (len(ac), 3)), ac, self.setup, self.pivot_mm)
        axes = frames.table_rotations(ac) * frames.FLIP[None, None, :]  # program axes in the machine frame
        out = np.zeros(len(ac), dtype=bool)
        request, reach = coal.CollisionRequest(), float(self.box.aabb_radius)
        m, gd = self.machine, self.geom_data
        for n in range(len(ac)):
            pin.updateGeometryPlacements(m.model, m.data, self.geom_model, gd, Q[n])
            box_at = coal.Transform3s(axes[n], centres[n] * _MM)
            for k, shape, radius, centre in self.bodies:
                M = gd.oMg[k]
                if np.linalg.norm(M.act(centre) - centres[n] * _MM) > reach + radius:
                    continue
                result = coal.CollisionResult()
                if coal.collide(self.box, box_at, shape, coal.Transform3s(M.rotation, M.translation), request, result):
                    out[n] = True
                    break
        return out

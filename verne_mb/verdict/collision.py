"""The coal collision model: the machine's shapes as a Pinocchio GeometryModel.

Shapes and pairs come from the model file (``[shapes]``, ``[collision]``),
sizes in mm there, metres here. Bodies (names as in the model file):

* ``rod{ij}``: capsule of radius ``rod_radius`` from A_ij to the rod tip,
  on the rod joint (length L_ij as built: the rod follows the URDF);
* ``platform``: box, platform frame x in ``platform_x``, y in ``platform_y``,
  z in [-l_p2, 0]; ``spindle``: cylinder of ``spindle_radius`` on the platform
  z axis, z in [0, l_p1]; ``tool``: cylinder of ``tool_radius``, z in
  [l_p1, l_p1 + l_u] (absent for l_u = 0);
* ``hood``: world box x in ``hood_x``, y in ``hood_y``, z in
  [z_hood - hood_thickness, z_hood]; ``table``: world box x in ``table_x``,
  y in ``table_y``, z in [z_table, z_table + table_thickness] (zero tilt);
* ``guideway{i}``: world box behind the joint plane of slider i,
  ``guideway_gap`` to ``guideway_gap + guideway_depth`` away from it in x,
  z in ``guideway_z``, y spanning the slider's joints +- ``guideway_margin_y``;
* ``carriage{i}``: box on slider i carrying its joints: x from the guideway
  face across the joints, the same y span, z in rho_i +- carriage_height / 2.

The guideway and carriage boxes are sized in the frame of their guideway
(:func:`slider_boxes`, axis-aligned there). On a machine with tilted
guideways (``[deviations] guideway{i}``) both boxes are turned by
``Rx(a) Ry(b)``, the rotation that takes (0, 0, 1) to the slider axis u_i,
about the guideway's base point (:func:`guideway_frame`), and the carriage
slides along u_i with its slider joint. Ideal guideways: the rotation is the
identity and the boxes are exactly the axis-aligned ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from verne_mb.exceptions import InputError
from verne_mb.kinematics.rotations import rot_x, rot_y
from verne_mb.model.machine import Machine
from verne_mb.model.params import RODS, Params

_MM = 1e-3


def _box(x, y, z):
    """Coal box and its centre (m) from [lo, hi] intervals in mm."""
    lo = np.array([x[0], y[0], z[0]]) * _MM
    hi = np.array([x[1], y[1], z[1]]) * _MM
    return coal.Box(*(hi - lo)), (lo + hi) / 2


def slider_boxes(p, i: int, rho_mm: float | None = None):
    """The x, y, z intervals (mm) of guideway i (world) and of carriage i.

    The carriage's z interval is about ``rho_mm``, or about 0 in the slider
    frame when ``rho_mm`` is None.
    """
    s = p.shapes
    if i == 1:
        xj, ys = (p.d1, p.d1), (-p.r1, p.r1)
        face = p.d1 + s["guideway_gap"]
        guide_x = (face, face + s["guideway_depth"])
        carriage_x = (p.d1, face)
    else:
        xj, ys = (p.d2, p.d2 + p.e), ((-p.r4, -p.r4) if i == 2 else (p.r4, p.r4))
        face = p.d2 - s["guideway_gap"]
        guide_x = (face - s["guideway_depth"], face)
        carriage_x = (face, xj[1])
    m = s["guideway_margin_y"]
    y = (min(ys) - m, max(ys) + m)
    zc = 0.0 if rho_mm is None else rho_mm
    h = s["carriage_height"] / 2
    return (guide_x, y, tuple(s["guideway_z"])), (carriage_x, y, (zc - h, zc + h))


def guideway_frame(p: Params, i: int) -> tuple[np.ndarray, np.ndarray]:
    """Orientation and base point of guideway ``i`` (1, 2, 3), the frame :func:`slider_boxes` sizes its boxes in.

    Returns:
        (R, c): ``R = Rx(a) Ry(b)`` (3, 3), world frame, with (a, b) the
        ``deviations.guideway{i}`` angles, so that ``R (0, 0, 1) = u_i``
        (:meth:`~verne_mb.model.params.Params.guideway_axis`); and ``c`` (3,),
        mm, world frame, the point of the slider's ideal joint line at
        rho = 0 (the middle of its ideal base joints in x and y, z = 0),
        about which the boxes turn.
    """
    a, b = (np.radians(v) for v in p.deviations.guideway.get(f"guideway{i}", (0.0, 0.0)))
    R = rot_x(a) @ rot_y(b)
    rods = [r for r in RODS if r[0] == str(i)]
    c = np.array([*np.mean([p.base_joint_xy(r) for r in rods], axis=0), 0.0])
    return R, c


def _turned_box(x, y, z, R: np.ndarray, c_mm: np.ndarray):
    """A :func:`_box` turned by ``R`` about the point ``c_mm`` (mm): coal box and its placement (m)."""
    box, centre = _box(x, y, z)
    if np.array_equal(R, np.eye(3)):  # an ideal guideway: exactly the axis-aligned box
        return box, pin.SE3(np.eye(3), centre)
    c = np.asarray(c_mm, dtype=float) * _MM
    return box, pin.SE3(R, c + R @ (centre - c))


@dataclass
class CollisionModel:
    """A coal geometry model of the machine for one tool length.

    Attributes:
        tool_mm: the tool length l_u it was built for.
        geom_model, geom_data: Pinocchio's GeometryModel and its data.
        pairs: the (body, body) names of each collision pair, in order.
    """

    tool_mm: float
    geom_model: pin.GeometryModel
    geom_data: pin.GeometryData
    pairs: list[tuple[str, str]]
    _pool: object = None

    def check(self, machine: Machine, q: np.ndarray, distances: bool = True):
        """Colliding pairs (names) and the minimum distance (mm) over all pairs at ``q``.

        Signed: negative for penetration (coal's convention).
        """
        hits = self.colliding_pairs(machine, q)
        d_min = self.closest_pair(machine, q)[0] if distances else float("nan")
        return hits, d_min

    def colliding_pairs(self, machine: Machine, q: np.ndarray) -> list[tuple[str, str]]:
        """The (body, body) names of the pairs that intersect at ``q``."""
        model, data = machine.model, machine.data
        if not pin.computeCollisions(model, data, self.geom_model, self.geom_data, q, False):
            return []
        results = self.geom_data.collisionResults
        return [self.pairs[k] for k in range(len(self.pairs)) if results[k].isCollision()]

    def closest_pair(self, machine: Machine, q: np.ndarray) -> tuple[float, tuple[str, str] | None]:
        """The smallest signed distance over the pairs at ``q`` and the pair that has it.

        Distance in mm, negative for penetration; (NaN, None) without pairs.
        """
        if not self.pairs:
            return float("nan"), None
        pin.updateGeometryPlacements(machine.model, machine.data, self.geom_model, self.geom_data, q)
        pin.computeDistances(self.geom_model, self.geom_data)
        d = [r.min_distance for r in self.geom_data.distanceResults]
        k = int(np.argmin(d))
        return d[k] / _MM, self.pairs[k]

    def any_collision_batch(self, machine: Machine, Q: np.ndarray) -> np.ndarray:
        """For configurations ``Q`` (N, nq): True where some pair collides.

        One call into Pinocchio's batched collision check (a GeometryPool,
        one thread: parallelism comes from the worker processes).
        """
        if self._pool is None:
            self._pool = pin.GeometryPool(machine.model, self.geom_model, 1)
            for gd in self._pool.getGeometryDatas():
                _robust_requests(gd)
        if len(Q) == 0:
            return np.zeros(0, dtype=bool)
        return np.asarray(
            pin.computeCollisionsInParallel(1, self._pool, np.ascontiguousarray(np.asarray(Q, dtype=float).T), False),
            dtype=bool,
        )

    def distance(self, machine: Machine, q: np.ndarray, a: str, b: str) -> float:
        """Distance (mm) between two named bodies at ``q`` (they need not be a pair)."""
        pin.updateGeometryPlacements(machine.model, machine.data, self.geom_model, self.geom_data, q)
        ga = self.geom_model.geometryObjects[self.geom_model.getGeometryId(a)]
        gb = self.geom_model.geometryObjects[self.geom_model.getGeometryId(b)]
        req, res = coal.DistanceRequest(), coal.DistanceResult()
        coal.distance(
            ga.geometry,
            coal.Transform3s(self.geom_data.oMg[self.geom_model.getGeometryId(a)]),
            gb.geometry,
            coal.Transform3s(self.geom_data.oMg[self.geom_model.getGeometryId(b)]),
            req,
            res,
        )
        return res.min_distance / _MM


def _robust_requests(geom_data: pin.GeometryData) -> None:
    """Make every collision request answer from the pose alone, correctly.

    Measured with coal 3.0.3 and Pinocchio 4.1:

    * with the cached GJK guess (Pinocchio's default) the verdict of a deep
      penetration depended on the configuration checked before it (a batch
      answered otherwise in reverse order): start from the default guess;
    * with ``enable_contact = False`` (Pinocchio's default) ``collide`` missed
      a spindle (cylinder) 49 mm deep inside the table (box) that
      ``distance`` measured, and found it with the shapes swapped: ask for
      the contact, which takes coal's other, correct path.
    """
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the flag is deprecated, still honoured
        for request in geom_data.collisionRequests:
            request.enable_cached_gjk_guess = False
            request.enable_contact = True


def build(machine: Machine, tool_mm: float, only_with: str | None = None) -> CollisionModel:
    """The collision model of ``machine`` with a tool of length ``tool_mm`` (mm).

    ``only_with``: keep only the pairs that involve this body (the others'
    objects stay in the model but are not checked).
    """
    if not tool_mm >= 0.0:
        raise InputError(f"--tool: a tool length cannot be negative, got {tool_mm:g} mm")
    p, model = machine.params, machine.model
    s = p.shapes
    gm = pin.GeometryModel()

    def add(name, joint, shape, centre):
        placement = centre if isinstance(centre, pin.SE3) else pin.SE3(np.eye(3), np.asarray(centre, float))
        gm.addGeometryObject(pin.GeometryObject(name, int(joint), placement, shape))

    for rod in RODS:
        L = p.rod_length_built(rod) * _MM
        add(f"rod{rod}", model.getJointId(f"A{rod}_beta"), coal.Capsule(s["rod_radius"] * _MM, L), (0.0, 0.0, L / 2))
    platform = machine.platform_joint
    box, centre = _box(s["platform_x"], s["platform_y"], (-p.l_p2, 0.0))
    add("platform", platform, box, centre)
    add("spindle", platform, coal.Cylinder(s["spindle_radius"] * _MM, p.l_p1 * _MM), (0.0, 0.0, p.l_p1 * _MM / 2))
    if tool_mm > 0.0:
        add(
            "tool",
            platform,
            coal.Cylinder(s["tool_radius"] * _MM, tool_mm * _MM),
            (0.0, 0.0, (p.l_p1 + tool_mm / 2) * _MM),
        )
    box, centre = _box(s["hood_x"], s["hood_y"], (p.z_hood - s["hood_thickness"], p.z_hood))
    add("hood", 0, box, centre)
    box, centre = _box(s["table_x"], s["table_y"], (p.z_table, p.z_table + s["table_thickness"]))
    add("table", 0, box, centre)
    for i in (1, 2, 3):
        guide, carriage = slider_boxes(p, i)
        R, c = guideway_frame(p, i)
        add(f"guideway{i}", 0, *_turned_box(*guide, R, c))
        # the slider joint's frame sits at rho_i u_i with world axes: the carriage turned
        # about c at rho = 0, then carried along u_i
        add(f"carriage{i}", model.getJointId(f"rho{i}"), *_turned_box(*carriage, R, c))
    names = [g.name for g in gm.geometryObjects]
    pairs = []
    for a, b in p.collision_pairs:
        if only_with is not None and only_with not in (a, b):
            continue
        if a in names and b in names:  # the tool is absent for l_u = 0
            gm.addCollisionPair(pin.CollisionPair(names.index(a), names.index(b)))
            pairs.append((a, b))
    gd = pin.GeometryData(gm)
    _robust_requests(gd)
    return CollisionModel(float(tool_mm), gm, gd, pairs)

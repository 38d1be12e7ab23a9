"""The coal collision model: the URDF's collision elements as a Pinocchio GeometryModel.

The shapes are the generated URDF's (:func:`verne_mb.model.urdf.urdf_text`,
defined once in :mod:`verne_mb.model.bodies` from the model file's
``[shapes]``), loaded by Pinocchio's URDF geometry loader
(``buildGeomFromUrdfString``); the pairs are the model file's
``[collision]`` pairs. Pinocchio names the objects ``<link>_<k>``; each is
mapped back to the model file's body of its link
(:func:`verne_mb.model.bodies.body_of_link`: ``rod{ij}``, ``platform``,
``spindle``, ``tool``, ``hood``, ``table``, ``guideway{i}``, and
``carriage{i}`` on link ``slider{i}``), and the objects of one body become
one coal object named after it: a rod's cylinder and its two end spheres
(the URDF's spelling of a capsule) are checked to form a capsule and
replaced by ``coal.Capsule`` of that radius and segment (the same solid,
one shape for coal instead of three).

The table's body turns with the table (:mod:`verne_mb.model.table`): the
multibody model holds it at A = C = 0, and a query at table angles (A, C)
moves its placement by the table's pose before coal checks it.

The tool's length is chosen at run time: :func:`build` reads the URDF
generated with that tool (its cylinder on link ``tool``, absent for
l_u = 0). :func:`visual_model` loads the URDF's visual elements the same
way, for the viewer.

Units: metres inside, mm in every distance returned.
"""

from __future__ import annotations

from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from verne_mb import ties
from verne_mb.exceptions import InputError, ModelBuildError
from verne_mb.model import bodies, urdf
from verne_mb.model.machine import Machine
from verne_mb.model.table import table_angles, table_pose

_MM = 1e-3
#: How far (m) a rod's end sphere may sit from its cylinder's end and still make a capsule with it.
_CAPSULE_TOL = 1e-12


def _urdf_objects(
    machine: Machine, tool_mm: float, kind: pin.GeometryType
) -> tuple[list[pin.GeometryObject], list[str]]:
    """Pinocchio's geometry objects of the machine's URDF with a tool of ``tool_mm`` (mm), and each one's body name."""
    xml = urdf.urdf_text(machine.params, tool_mm=tool_mm)
    gm = pin.buildGeomFromUrdfString(machine.model, xml, kind)
    objects = list(gm.geometryObjects)
    return objects, [bodies.body_of_link(machine.model.frames[o.parentFrame].name) for o in objects]


def visual_model(machine: Machine, tool_mm: float) -> tuple[pin.GeometryModel, list[str]]:
    """The URDF's visual elements (a tool of ``tool_mm``, mm) as a GeometryModel, and each object's body name.

    A rod is three objects there (its cylinder and two end spheres).
    """
    gm = pin.GeometryModel()
    objects, names = _urdf_objects(machine, tool_mm, pin.GeometryType.VISUAL)
    for o in objects:
        gm.addGeometryObject(o)
    return gm, names


def _one_body(name: str, objects: list[pin.GeometryObject]) -> pin.GeometryObject:
    """The coal object of body ``name`` from its URDF objects.

    The one object, or the capsule of a cylinder and a sphere on each end.
    """
    if len(objects) == 1:
        o = objects[0]
        return pin.GeometryObject(name, o.parentJoint, o.parentFrame, o.placement, o.geometry)
    cylinders = [o for o in objects if isinstance(o.geometry, coal.Cylinder)]
    spheres = [o for o in objects if isinstance(o.geometry, coal.Sphere)]
    if len(objects) == 3 and len(cylinders) == 1 and len(spheres) == 2:
        c = cylinders[0]
        r, h = c.geometry.radius, c.geometry.halfLength
        ends = sorted(float(c.placement.actInv(s.placement).translation[2]) for s in spheres)
        offsets = [c.placement.actInv(s.placement).translation[:2] for s in spheres]
        if (
            all(s.parentJoint == c.parentJoint and s.geometry.radius == r for s in spheres)
            and abs(ends[0] + h) <= _CAPSULE_TOL
            and abs(ends[1] - h) <= _CAPSULE_TOL
            and max(np.abs(d).max() for d in offsets) <= _CAPSULE_TOL
        ):
            return pin.GeometryObject(name, c.parentJoint, c.parentFrame, c.placement, coal.Capsule(r, 2.0 * h))
    raise ModelBuildError(
        f"body {name}: its URDF collision elements are neither one shape nor a cylinder with a sphere on each end"
    )


@dataclass(frozen=True)
class CollisionModel:
    """A coal geometry model of the machine for one tool length.

    The table's body turns with the table: at table angles (A, C) (degrees)
    its placement is the level table's moved by
    :func:`verne_mb.model.table.table_pose` (the multibody model holds the
    table at A = C = 0). Every query takes ``table_deg``, the table's (A, C)
    (degrees; default the level table, where the answer is the one of the
    untouched placements).

    Attributes:
        tool_mm: the tool length l_u it was built for.
        geom_model, geom_data: Pinocchio's GeometryModel and its data.
        pairs: the (body, body) names of each collision pair, in order.
        pool: Pinocchio's broad-phase pool of the batched checks (one thread; see
            :meth:`any_collision_batch`).
        table: the geometry id of body ``table`` (None without it).
    """

    tool_mm: float
    geom_model: pin.GeometryModel
    geom_data: pin.GeometryData
    pairs: list[tuple[str, str]]
    pool: pin.BroadPhaseManagerPool_DynamicAABBTreeCollisionManager
    table: int | None

    def check(self, machine: Machine, q: np.ndarray, distances: bool = True, table_deg=(0.0, 0.0)):
        """Colliding pairs (names) and the minimum distance (mm) over all pairs at ``q``, the table at ``table_deg``.

        Signed: negative for penetration (coal's convention).
        """
        hits = self.colliding_pairs(machine, q, table_deg)
        d_min = self.closest_pair(machine, q, table_deg)[0] if distances else float("nan")
        return hits, d_min

    def _place(self, machine: Machine, q: np.ndarray, table_deg) -> None:
        """Place every object at ``q``, then the table's body at its angles (A, C), degrees."""
        pin.updateGeometryPlacements(machine.model, machine.data, self.geom_model, self.geom_data, q)
        if self.table is not None:
            turn_table(machine, self.geom_data, [self.table], table_deg)

    def colliding_pairs(self, machine: Machine, q: np.ndarray, table_deg=(0.0, 0.0)) -> list[tuple[str, str]]:
        """The (body, body) names of the pairs that intersect at ``q``, the table at ``table_deg`` (A, C), degrees."""
        if _tilted(table_deg):
            self._place(machine, q, table_deg)
            hit = pin.computeCollisions(self.geom_model, self.geom_data, False)
        else:
            hit = pin.computeCollisions(machine.model, machine.data, self.geom_model, self.geom_data, q, False)
        if not hit:
            return []
        results = self.geom_data.collisionResults
        return [self.pairs[k] for k in range(len(self.pairs)) if results[k].isCollision()]

    def closest_pair(
        self, machine: Machine, q: np.ndarray, table_deg=(0.0, 0.0)
    ) -> tuple[float, tuple[str, str] | None]:
        """The smallest signed distance over the pairs at ``q`` (the table at ``table_deg``) and the pair that has it.

        Distance in mm, negative for penetration; (NaN, None) without pairs.
        Pairs within :data:`verne_mb.ties.DISTANCE_TIE_MM` of the smallest
        distance tie; the first of them by name (body names, sorted as
        written in the pair) is named, so every machine names the same pair.
        """
        if not self.pairs:
            return float("nan"), None
        self._place(machine, q, table_deg)
        pin.computeDistances(self.geom_model, self.geom_data)
        d = np.array([r.min_distance for r in self.geom_data.distanceResults]) / _MM
        # symmetric pairs tie (rod11 and rod12 against guideway1): the first by name among those within the tie
        k = ties.argbest(d, atol=ties.DISTANCE_TIE_MM, key=lambda k: self.pairs[k])
        return float(d[k]), self.pairs[k]

    def any_collision_batch(self, machine: Machine, Q: np.ndarray, table_deg=None) -> np.ndarray:
        """For configurations ``Q`` (N, nq): True where some pair collides.

        ``table_deg``: the table's (A, C) in degrees, one pair or (N, 2);
        None: level. The configurations with a level table go in one call
        into Pinocchio's batched collision check (one thread: parallelism
        comes from the worker processes) through a broad phase: coal's
        dynamic AABB tree hands the narrow phase only the pairs of the model
        whose boxes overlap, and a configuration stops at its first
        colliding pair. Shapes whose axis-aligned boxes are apart cannot
        touch (the requests have no security margin), so the verdict is the
        one of every pair checked (docs/sampling.md gives the cost). Those
        with a turned table go one by one, the table's body placed by
        :func:`verne_mb.model.table.table_pose`.
        """
        Q = np.asarray(Q, dtype=float)
        out = np.zeros(len(Q), dtype=bool)
        ac = table_angles(machine.params, table_deg, len(Q))
        turned = np.any(ac != 0.0, axis=1) if self.table is not None else np.zeros(len(Q), dtype=bool)
        level = ~turned
        if level.any():
            out[level] = pin.computeCollisionsInParallel(1, self.pool, np.ascontiguousarray(Q[level].T), True)
        if turned.any():
            rows = np.flatnonzero(turned)
            R, t = table_pose(machine.params, ac[rows, 0], ac[rows, 1])  # every pose at once
            gm, gd, k = self.geom_model, self.geom_data, self.table
            pin.updateGeometryPlacements(machine.model, machine.data, gm, gd, Q[rows[0]])
            level_table = pin.SE3(gd.oMg[k])  # the level table's placement: it hangs on no moving joint
            for n, Rn, tn in zip(rows, R, t * _MM):
                pin.updateGeometryPlacements(machine.model, machine.data, gm, gd, Q[n])
                gd.oMg[k] = pin.SE3(Rn, tn) * level_table
                out[n] = pin.computeCollisions(gm, gd, True)
        return out

    def distance(self, machine: Machine, q: np.ndarray, a: str, b: str, table_deg=(0.0, 0.0)) -> float:
        """Distance (mm) between two named bodies at ``q``, the table at ``table_deg`` (they need not be a pair)."""
        self._place(machine, q, table_deg)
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


def turn_table(machine: Machine, geom_data: pin.GeometryData, objects, table_deg) -> None:
    """Move the placed ``objects`` (geometry ids of the table's body) from the level table to ``table_deg``.

    The placements in ``geom_data`` are those of the multibody model (the
    table at A = C = 0); each is moved by the table's pose at (A, C),
    degrees (:func:`verne_mb.model.table.table_pose`). Nothing moves on the
    level table.
    """
    if not _tilted(table_deg):
        return
    R, t = table_pose(machine.params, *table_deg)
    pose = pin.SE3(R, t * _MM)
    for k in objects:
        geom_data.oMg[k] = pose * geom_data.oMg[k]


def _tilted(table_deg) -> bool:
    """The table angles (A, C) (degrees) turn the table: some angle is not zero."""
    return table_deg is not None and bool(np.any(np.asarray(table_deg, dtype=float) != 0.0))


def _robust_requests(geom_data: pin.GeometryData) -> None:
    """Make every collision request answer from the pose alone, correctly.

    Measured with coal 3.0.3 and Pinocchio 4.1:

    * with the cached GJK guess (Pinocchio's default) the verdict of a deep
      penetration depended on the configuration checked before it (a batch
      answered otherwise in reverse order): start from the default guess;
    * with ``enable_contact = False`` (Pinocchio's default) ``collide`` missed
      a spindle (cylinder) 49 mm deep inside the table (box) that
      ``distance`` measured, and found it with the shapes swapped: ask for
      the contact, which takes coal's other, correct path;
    * a pair collides only where its shapes intersect (no security margin):
      the broad phase of :meth:`CollisionModel.any_collision_batch` skips the
      pairs whose bounding boxes are apart, which is exact only then.
    """
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the flag is deprecated, still honoured
        for request in geom_data.collisionRequests:
            request.enable_cached_gjk_guess = False
            request.enable_contact = True
            request.security_margin = 0.0


def build(machine: Machine, tool_mm: float, only_with: str | None = None) -> CollisionModel:
    """The collision model of ``machine`` with a tool of length ``tool_mm`` (mm), from its URDF's collision elements.

    ``only_with``: keep only the pairs that involve this body (the others'
    objects stay in the model but are not checked).
    """
    if not tool_mm >= 0.0:
        raise InputError(f"a tool length cannot be negative, got {tool_mm:g} mm", parameter="tool_mm", value=tool_mm)
    objects, names = _urdf_objects(machine, float(tool_mm), pin.GeometryType.COLLISION)
    by_body: dict[str, list[pin.GeometryObject]] = {}
    for o, name in zip(objects, names):
        by_body.setdefault(name, []).append(o)
    gm = pin.GeometryModel()
    for name, group in by_body.items():
        gm.addGeometryObject(_one_body(name, group))
    pairs = []
    for a, b in machine.params.collision_pairs:
        if only_with is not None and only_with not in (a, b):
            continue
        if a in by_body and b in by_body:  # the tool is absent for l_u = 0
            gm.addCollisionPair(pin.CollisionPair(gm.getGeometryId(a), gm.getGeometryId(b)))
            pairs.append((a, b))
    gd = pin.GeometryData(gm)
    _robust_requests(gd)
    pool = pin.BroadPhaseManagerPool_DynamicAABBTreeCollisionManager(machine.model, gm, 1)
    for pool_data in pool.getGeometryDatas():
        _robust_requests(pool_data)
    table = gm.getGeometryId("table") if "table" in by_body else None
    if table is not None and gm.geometryObjects[table].parentJoint != 0:  # the batched checks rely on it
        raise ModelBuildError("the table's body must hang on no moving joint of the multibody model")
    return CollisionModel(float(tool_mm), gm, gd, pairs, pool, table)

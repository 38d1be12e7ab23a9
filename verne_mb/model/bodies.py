"""The machine's bodies: each shape defined once from the model file's ``[shapes]``, with its nominal inertia.

Every generated description (the URDF of :mod:`verne_mb.model.urdf`, the
MJCF of :mod:`verne_mb.model.mjcf`) takes its geometry from here; the coal
collision model and the viewer read it back from the URDF. Units: metres,
kilograms; placements are in the frame of the link that carries the shape.

Bodies (names as in the model file's ``[collision]`` pairs) and their links:

* ``rod{ij}`` on link ``rod{ij}`` (the rod lies along its z axis from the base
  joint A_ij): a capsule of radius ``rod_radius`` over the rod length as
  built, centred at (0, 0, L_ij / 2);
* ``carriage{i}`` on link ``slider{i}`` (origin rho_i u_i, world axes): a box
  x from the guideway face across the joints, y the slider's joints
  +- ``guideway_margin_y``, z in +- ``carriage_height`` / 2 about the slider
  position, turned with its guideway;
* ``platform`` on link ``platform``: a box x in ``platform_x``, y in
  ``platform_y``, z in [-l_p2, 0] (platform frame);
* ``spindle`` on link ``spindle`` (the platform frame): a cylinder of
  ``spindle_radius`` on the z axis, z in [0, l_p1];
* ``tool`` on link ``tool`` (origin the spindle nose (0, 0, l_p1) of the
  platform frame, same axes): a cylinder of ``tool_radius``, z in [0, l_u].
  The tool length l_u is chosen at run time: the link is always there, its
  shape only when a length is asked (:func:`tool_shape`);
* ``hood`` (a fixed link, world axes, origin the box centre): the hood box x
  in ``hood_x``, y in ``hood_y``, z in [z_hood - hood_thickness, z_hood];
* ``table``: the table box x in ``table_x``, y in ``table_y``, z in
  [z_table, z_table + table_thickness] as it stands at A = C = 0. Without
  ``[table]`` its link is fixed to the world at the box centre; with it the
  link hangs on the table's joints (origin the pivot, world axes at
  A = C = 0) and the box sits at ``centre - pivot`` in it (:func:`table_offset`);
* ``guideway{i}`` (fixed links, origin the box centre, axes the guideway
  frame: z along the slider axis u_i): the box behind the joint plane of
  slider i, ``guideway_gap`` to ``guideway_gap + guideway_depth`` away from it
  in x, z in ``guideway_z``, the carriage's y span.

The guideway and carriage boxes are sized in the frame of their guideway
(:func:`slider_boxes`, axis-aligned there). On a machine with tilted
guideways (``[deviations] guideway{i}``) both boxes are turned by
``Rx(a) Ry(b)``, the rotation that takes (0, 0, 1) to u_i, about the
guideway's base point (:func:`guideway_frame`); the carriage slides along
u_i with its slider joint. Ideal guideways: the rotation is the identity
and the boxes are the axis-aligned ones.

Inertia (nominal, for the engines that need one; no result of verne_mb
depends on it): every shape is solid, of the model file's
``shapes.density`` (kg/m^3); a link without a shape (the universal joints'
cross links ``A{ij}_cross``, and ``tool`` while no length is asked) gets
:data:`MIN_MASS` and :data:`MIN_INERTIA`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from verne_mb.model.params import RODS, Params
from verne_mb.rotations import rot_x, rot_y

_MM = 1e-3
#: Mass of a link without a shape, kg (a gram: present for the engines that refuse massless moving bodies).
MIN_MASS = 1e-3
#: Principal moments of inertia of a link without a shape, kg m^2 (those of a 1 g sphere of radius 3.5 cm, about).
MIN_INERTIA = 1e-6


@dataclass(frozen=True)
class Shape:
    """One body's shape on its link.

    Attributes:
        body: the model file's name of the body (``rod11``, ``platform``, ...).
        link: the URDF link (MJCF body) that carries it.
        kind: ``"box"``, ``"cylinder"`` (along z) or ``"capsule"`` (along z).
        size: box: the three side lengths (m); cylinder, capsule: (radius,
            length of the axis segment) (m); a capsule's spherical ends reach
            a radius beyond the segment.
        xyz: centre of the shape in the link frame, m.
        R: orientation of the shape in the link frame (3, 3).
    """

    body: str
    link: str
    kind: str
    size: tuple[float, ...]
    xyz: tuple[float, float, float]
    R: np.ndarray

    def volume(self) -> float:
        """Volume, m^3."""
        if self.kind == "box":
            return float(np.prod(self.size))
        r, h = self.size
        return math.pi * r * r * h + (4.0 / 3.0 * math.pi * r**3 if self.kind == "capsule" else 0.0)

    def inertia(self, density: float) -> tuple[float, np.ndarray]:
        """Mass (kg) and the principal moments (3,), kg m^2, about the centre in the shape's axes."""
        if self.kind == "box":
            m = density * self.volume()
            a, b, c = self.size
            return m, m / 12.0 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])
        r, h = self.size
        m_cyl = density * math.pi * r * r * h
        i_cyl = m_cyl * (3.0 * r * r + h * h) / 12.0
        if self.kind == "cylinder":
            return m_cyl, np.array([i_cyl, i_cyl, m_cyl * r * r / 2.0])
        m_ends = density * 4.0 / 3.0 * math.pi * r**3  # the two half spheres, one sphere's mass
        # each half sphere: 2/5 m r^2 about its own diameter, its centroid 3r/8 beyond the segment's end
        i_ends = m_ends * (2.0 * r * r / 5.0 + h * h / 4.0 + 3.0 * h * r / 8.0)
        return m_cyl + m_ends, np.array(
            [i_cyl + i_ends, i_cyl + i_ends, m_cyl * r * r / 2.0 + m_ends * 2 * r * r / 5.0]
        )


@dataclass(frozen=True)
class FixedLink:
    """A link fixed to its parent (a body that does not move relative to it).

    Attributes:
        name: link name; parent: its parent link.
        xyz: origin in the parent frame, m; R: orientation in the parent frame (3, 3).
    """

    name: str
    parent: str
    xyz: tuple[float, float, float]
    R: np.ndarray


def _interval_box(x, y, z) -> tuple[tuple[float, float, float], np.ndarray]:
    """Side lengths and centre (m) of a box from [lo, hi] intervals in mm."""
    lo = np.array([x[0], y[0], z[0]]) * _MM
    hi = np.array([x[1], y[1], z[1]]) * _MM
    return tuple(float(v) for v in hi - lo), (lo + hi) / 2


def slider_boxes(p: Params, i: int, rho_mm: float | None = None):
    """The x, y, z intervals (mm) of guideway i and of carriage i, in the frame of guideway i.

    The carriage's z interval is about ``rho_mm``, or about 0 (the slider
    frame) when ``rho_mm`` is None.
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


def _turned_centre(centre_m: np.ndarray, R: np.ndarray, c_mm: np.ndarray) -> np.ndarray:
    """Where the centre of a box lands when the box turns by ``R`` about ``c_mm`` (mm); m."""
    if np.array_equal(R, np.eye(3)):  # an ideal guideway: exactly the axis-aligned box
        return centre_m
    c = np.asarray(c_mm, dtype=float) * _MM
    return c + R @ (centre_m - c)


def _xyz(v) -> tuple[float, float, float]:
    return tuple(float(x) for x in v)  # type: ignore[return-value]


def _table_box(p: Params) -> tuple[tuple[float, float, float], np.ndarray]:
    """Side lengths and centre (m, machine frame, table at A = C = 0) of the table's box."""
    s = p.shapes
    return _interval_box(s["table_x"], s["table_y"], (p.z_table, p.z_table + s["table_thickness"]))


def table_offset(p: Params) -> tuple[float, float, float]:
    """Centre of the table's box in the frame of link ``table``, m.

    Without ``[table]`` the link is fixed at the box centre: (0, 0, 0). With
    it the link's origin is the pivot (the joints ``table_A``, ``table_C``
    turn it there), so the centre sits at ``centre - pivot``, the table at
    A = C = 0 in world axes.
    """
    if p.table is None:
        return (0.0, 0.0, 0.0)
    return _xyz(_table_box(p)[1] - np.asarray(p.table.pivot_mm) * _MM)


def fixed_links(p: Params) -> list[FixedLink]:
    """The links fixed to the world or to the platform that carry a body, in the order they are written.

    ``spindle`` and ``tool`` hang from ``platform``; ``hood``, ``table`` (only
    when the model has no ``[table]``: else it hangs on its joints) and
    ``guideway{1,2,3}`` from ``world``, their origin at their box's centre.
    """
    s = p.shapes
    eye = np.eye(3)
    out = [
        FixedLink("spindle", "platform", (0.0, 0.0, 0.0), eye),
        FixedLink("tool", "platform", (0.0, 0.0, p.l_p1 * _MM), eye),
    ]
    _, centre = _interval_box(s["hood_x"], s["hood_y"], (p.z_hood - s["hood_thickness"], p.z_hood))
    out.append(FixedLink("hood", "world", _xyz(centre), eye))
    if p.table is None:  # a fixed table; else the table hangs on its joints (:func:`table_offset`)
        out.append(FixedLink("table", "world", _xyz(_table_box(p)[1]), eye))
    for i in (1, 2, 3):
        guide, _ = slider_boxes(p, i)
        R, c = guideway_frame(p, i)
        _, centre = _interval_box(*guide)
        out.append(FixedLink(f"guideway{i}", "world", _xyz(_turned_centre(centre, R, c)), R))
    return out


def shapes(p: Params) -> list[Shape]:
    """Every body's shape but the tool's (:func:`tool_shape`), in the order of the model file's bodies."""
    s = p.shapes
    eye = np.eye(3)
    out = []
    for rod in RODS:
        L = p.rod_length_built(rod) * _MM
        out.append(Shape(f"rod{rod}", f"rod{rod}", "capsule", (s["rod_radius"] * _MM, L), (0.0, 0.0, L / 2), eye))
    size, centre = _interval_box(s["platform_x"], s["platform_y"], (-p.l_p2, 0.0))
    out.append(Shape("platform", "platform", "box", size, _xyz(centre), eye))
    out.append(
        Shape(
            "spindle", "spindle", "cylinder", (s["spindle_radius"] * _MM, p.l_p1 * _MM), (0, 0, p.l_p1 * _MM / 2), eye
        )
    )
    hood = _interval_box(s["hood_x"], s["hood_y"], (p.z_hood - s["hood_thickness"], p.z_hood))[0]
    out.append(Shape("hood", "hood", "box", hood, (0.0, 0.0, 0.0), eye))
    out.append(Shape("table", "table", "box", _table_box(p)[0], table_offset(p), eye))
    for i in (1, 2, 3):
        guide, carriage = slider_boxes(p, i)
        R, c = guideway_frame(p, i)
        out.append(Shape(f"guideway{i}", f"guideway{i}", "box", _interval_box(*guide)[0], (0.0, 0.0, 0.0), eye))
        # the slider link sits at rho_i u_i with world axes: the carriage turned about c at rho = 0
        size, centre = _interval_box(*carriage)
        out.append(Shape(f"carriage{i}", f"slider{i}", "box", size, _xyz(_turned_centre(centre, R, c)), R))
    return out


def tool_shape(p: Params, tool_mm: float) -> Shape | None:
    """The tool's cylinder for a tool of length ``tool_mm`` (mm) on link ``tool``; None for l_u = 0."""
    if not tool_mm > 0.0:
        return None
    r, lu = p.shapes["tool_radius"] * _MM, tool_mm * _MM
    return Shape("tool", "tool", "cylinder", (r, lu), (0.0, 0.0, lu / 2), np.eye(3))


#: RGBA (0..1) of each kind of body in the generated descriptions (the hood and table see-through).
RGBA = {
    "rod": "0.69 0.69 0.69 1",
    "platform": "0.3 0.45 0.69 1",
    "spindle": "0.33 0.66 0.41 1",
    "tool": "0.87 0.52 0.32 1",
    "hood": "0.51 0.45 0.7 0.35",
    "table": "0.58 0.47 0.38 0.35",
    "guideway": "0.38 0.38 0.38 1",
    "carriage": "0.77 0.68 0.4 1",
}


def kind_of(body: str) -> str:
    """The kind of a body (a key of :data:`RGBA`): ``rod12`` -> ``rod``, ``guideway3`` -> ``guideway``."""
    return next(k for k in RGBA if body.startswith(k))


def body_of_link(link: str) -> str:
    """The model file's body name of the shapes on ``link`` (``slider{i}`` carries ``carriage{i}``)."""
    return f"carriage{link[-1]}" if link.startswith("slider") else link

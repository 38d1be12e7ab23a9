"""Generate the URDF and its loop-closure declaration from a model file.

Units in the generated files: metres and radians, geometry written as a
multiple of 1e-12 m and 1e-12 rad, masses and inertias with 12 significant
digits (:mod:`verne_mb.model.numbers`: the same file on every machine). The
frame is the paper's, z pointing down, kept as is.

The geometry is the machine as built (:class:`~verne_mb.model.params.Params`'
``*_built`` accessors and ``guideway_axis``): with a ``[deviations]`` table
every joint centre, rod length and guideway axis is its own; without one (or
with only zeros) the text is exactly that of the ideal machine.

Kinematic tree (every name is stable; tests and the closure file use them)::

    world
    +-- rho{i}            prismatic along the guideway axis u_i (world frame;
    |                     (0, 0, 1) on the ideal machine), q = rho_i (limits = stroke)
    |   slider{i}         carriage of slider i, origin rho_i u_i, world axes
    |   +-- A{ij}_delta   revolute about the housing y axis, origin A_ij(0)
    |       |             (so the joint centre is A_ij(rho) = A_ij(0) + rho_i u_i),
    |       |             rotated by the base housing Ry(psi) Rx(theta) Rz(phi)
    |       A{ij}_cross
    |       +-- A{ij}_beta   revolute about the new x axis
    |           rod{ij}      the rod lies along its z axis
    |           +-- rod{ij}_tip_fixed -> link rod{ij}_tip at (0, 0, L_ij)
    +-- platform          floating joint (Pinocchio: free flyer)
        platform          origin P, axes of the paper's platform frame
        +-- B{ij}_fixed  -> link B{ij} at b_ij, rotated by the platform housing

The housings keep their orientation (base: world frame, platform: platform
frame) whatever the deviations; only their centres move with the joints.

Loop closures: the convention of this project is a TOML file beside the URDF
(``<name>.closures.toml``), in the style of Gepetto's example-parallel-robots:
it lists the actuated joints and, per closure, its name, its type (``3D``: the
origins of two frames coincide, a ball joint) and the two frames. Here the six
closures join ``rod{ij}_tip`` to ``B{ij}``.

Bodies (:mod:`verne_mb.model.bodies`, the one definition of the shapes):
every link that carries a body has its ``<visual>`` and ``<collision>``
elements and an ``<inertial>`` from the shape and ``shapes.density``
(nominal); a link without a shape (``A{ij}_cross``, ``tool`` without a
length, the frame links) carries the stated minimum mass and inertia, the
frame links ``rod{ij}_tip``, ``B{ij}`` none. The fixed links added for the
bodies::

    platform +-- spindle_fixed  -> link spindle   (the platform frame)
             +-- tool_fixed     -> link tool      at (0, 0, l_p1): the spindle nose
    world    +-- hood_fixed, guideway{i}_fixed -> links at their box centres
             +-- table_fixed -> link table at its box centre (a model without [table]), or
             +-- table_A     revolute about x at the pivot -> link table_tilt
                 +-- table_C revolute (continuous without c_range) about z -> link table

With ``[table]`` the table's joints ``table_A``, ``table_C`` come last in
Pinocchio's ``q``; :class:`verne_mb.model.machine.Machine` locks them at
A = C = 0, so the parallel module's ``q`` is that of a model without them,
and the verdict turns the table's body itself (:mod:`verne_mb.model.table`).

URDF has no capsule that every parser reads (urdfdom rejects ``<capsule>``
and drops the link's other collision elements with it): a rod is a cylinder
and a sphere at each end of it, exactly a capsule. A ``<mujoco>`` element
tells MuJoCo's importer to keep the fixed links (``fusestatic="false"``)
and the visuals; the other parsers ignore it.

The tool's length is chosen at run time: :func:`urdf_text` with
``tool_mm = l_u > 0`` puts the tool's cylinder on link ``tool``; the
committed file has none (``tool_mm = 0``, its link is a frame at the
spindle nose).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from verne_mb import files
from verne_mb.model import bodies, numbers
from verne_mb.model.params import RODS, Params
from verne_mb.rotations import housing_rotation, rpy_from_matrix

#: Actuated joints, in the order rho1, rho2, rho3.
ACTUATED_JOINTS = ("rho1", "rho2", "rho3")
_MM = 1e-3


def _vec(*vs: float) -> str:
    return " ".join(numbers.fixed(v) for v in vs)


def _housing_rpy(params: Params, joint: str) -> tuple[float, float, float]:
    return rpy_from_matrix(housing_rotation(*params.housings[joint]))


def _geometry(shape: bodies.Shape) -> list[tuple[str, tuple[float, float, float], str, str]]:
    """(name suffix, centre in the link frame (m), ``<geometry>`` text, rpy text) of the elements of one shape.

    A capsule is its cylinder and a sphere on each end of the cylinder's axis.
    """
    rpy = _vec(*rpy_from_matrix(shape.R))
    if shape.kind == "box":
        return [("", shape.xyz, f'<geometry><box size="{_vec(*shape.size)}"/></geometry>', rpy)]
    r, h = shape.size
    cylinder = f'<geometry><cylinder radius="{numbers.fixed(r)}" length="{numbers.fixed(h)}"/></geometry>'
    if shape.kind == "cylinder":
        return [("", shape.xyz, cylinder, rpy)]
    axis = shape.R[:, 2] * (h / 2)
    sphere = f'<geometry><sphere radius="{numbers.fixed(r)}"/></geometry>'
    c = np.asarray(shape.xyz)
    return [
        ("", shape.xyz, cylinder, rpy),
        ("_end_A", c - axis, sphere, "0 0 0"),
        ("_end_B", c + axis, sphere, "0 0 0"),
    ]


def _inertial(mass: float, xyz, rpy: str, moments) -> str:
    ixx, iyy, izz = (numbers.significant(v) for v in moments)
    return (
        f'<inertial><origin xyz="{_vec(*xyz)}" rpy="{rpy}"/><mass value="{numbers.significant(mass)}"/>'
        f'<inertia ixx="{ixx}" ixy="0" ixz="0" iyy="{iyy}" iyz="0" izz="{izz}"/></inertial>'
    )


def _link(name: str, shape: bodies.Shape | None, density: float, frame_only: bool = False) -> list[str]:
    """The ``<link>`` element: a shape's visual, collision and inertia, or the minimum inertia, or nothing."""
    if frame_only:
        return [f'  <link name="{name}"/>']
    if shape is None:
        m, i = bodies.MIN_MASS, bodies.MIN_INERTIA
        return [f'  <link name="{name}">', f"    {_inertial(m, (0, 0, 0), '0 0 0', (i, i, i))}", "  </link>"]
    mass, moments = shape.inertia(density)
    rpy = _vec(*rpy_from_matrix(shape.R))
    out = [f'  <link name="{name}">', f"    {_inertial(mass, shape.xyz, rpy, moments)}"]
    material = bodies.kind_of(shape.body)
    for suffix, xyz, geometry, g_rpy in _geometry(shape):
        origin = f'<origin xyz="{_vec(*xyz)}" rpy="{g_rpy}"/>'
        out.append(
            f'    <visual name="{shape.body}{suffix}_visual">{origin}{geometry}<material name="{material}"/></visual>'
        )
        out.append(f'    <collision name="{shape.body}{suffix}">{origin}{geometry}</collision>')
    out.append("  </link>")
    return out


def urdf_text(params: Params, name: str = "verne", tool_mm: float = 0.0) -> str:
    """The URDF of the open tree (metres, radians), as a string.

    Args:
        params: the validated model.
        name: the robot's name.
        tool_mm: a tool length l_u (mm) whose cylinder goes on link ``tool``;
            0 (the committed file): no tool shape.
    """
    density = params.shapes["density"]
    shape_of = {s.link: s for s in bodies.shapes(params)}
    tool = bodies.tool_shape(params, tool_mm)
    if tool is not None:
        shape_of["tool"] = tool
    out = [
        '<?xml version="1.0"?>',
        f"<!-- Generated by `verne-mb build-model` from {Path(params.source or 'verne.toml').name}."
        " Do not edit: edit the model file and regenerate. Frame: z down (paper). "
        "Units: m, rad, kg (masses and inertias nominal: solid shapes of shapes.density)."
        " Loop closures: see the .closures.toml file beside this one. -->",
        f'<robot name="{name}">',
        '  <mujoco><compiler fusestatic="false" discardvisual="false"/></mujoco>',
    ]
    out += [f'  <material name="{k}"><color rgba="{v}"/></material>' for k, v in bodies.RGBA.items()]
    out += ['  <link name="world"/>']
    for i in (1, 2, 3):
        out += _slider_lines(params, i, shape_of, density)
    for rod in RODS:
        out += _rod_lines(params, rod, shape_of, density)
    out += [
        '  <joint name="platform" type="floating">',
        '    <parent link="world"/><child link="platform"/>',
        '    <origin xyz="0 0 0" rpy="0 0 0"/>',
        "  </joint>",
        *_link("platform", shape_of["platform"], density),
    ]
    for rod in RODS:
        bx, by, bz = params.platform_joint_built(rod)
        rpy = _vec(*_housing_rpy(params, "B" + rod))
        out += _fixed_joint(f"B{rod}_fixed", "platform", f"B{rod}", _vec(bx * _MM, by * _MM, bz * _MM), rpy)
        out.append(f'  <link name="B{rod}"/>')
    for link in bodies.fixed_links(params):
        rpy = _vec(*rpy_from_matrix(link.R))
        out += _fixed_joint(f"{link.name}_fixed", link.parent, link.name, _vec(*link.xyz), rpy)
        out += _link(link.name, shape_of.get(link.name), density)
    if params.table is not None:
        out += _table_lines(params, shape_of["table"], density)
    out += ["</robot>", ""]
    return "\n".join(out)


#: Effort (N) and velocity (m/s, rad/s) limits of the joints: unused, URDF requires them.
_BIG = 1e3


def _fixed_joint(name: str, parent: str, child: str, xyz: str, rpy: str) -> list[str]:
    """A fixed joint of ``child`` on ``parent`` at ``xyz`` (m) and ``rpy`` (rad), both already written."""
    return [
        f'  <joint name="{name}" type="fixed">',
        f'    <parent link="{parent}"/><child link="{child}"/>',
        f'    <origin xyz="{xyz}" rpy="{rpy}"/>',
        "  </joint>",
    ]


def _slider_lines(params: Params, i: int, shape_of: dict, density: float) -> list[str]:
    """Slider ``i``: its prismatic joint along its guideway (stroke limits in m) and its link."""
    return [
        f'  <joint name="rho{i}" type="prismatic">',
        f'    <parent link="world"/><child link="slider{i}"/>',
        f'    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="{_vec(*params.guideway_axis(i))}"/>',
        f'    <limit lower="{numbers.fixed(params.rho_min * _MM)}" upper="{numbers.fixed(params.rho_max * _MM)}"'
        f' effort="{numbers.significant(_BIG)}" velocity="{numbers.significant(_BIG)}"/>',
        "  </joint>",
        *_link(f"slider{i}", shape_of[f"slider{i}"], density),
    ]


def _rod_lines(params: Params, rod: str, shape_of: dict, density: float) -> list[str]:
    """Rod ``rod``: its universal joint at A_ij on its slider (two revolutes, +-pi/2 rad), the rod, its tip frame."""
    half_pi = math.pi / 2
    x, y, z = params.base_joint_built(rod)  # A_ij(0), world axes (the slider frame's)
    roll, pitch, yaw = _housing_rpy(params, "A" + rod)
    big_text = numbers.significant(_BIG)
    lower, upper = numbers.fixed(-half_pi), numbers.fixed(half_pi)
    limit = f'<limit lower="{lower}" upper="{upper}" effort="{big_text}" velocity="{big_text}"/>'
    tip = f"0 0 {numbers.fixed(params.rod_length_built(rod) * _MM)}"
    return [
        f'  <joint name="A{rod}_delta" type="revolute">',
        f'    <parent link="slider{rod[0]}"/><child link="A{rod}_cross"/>',
        f'    <origin xyz="{_vec(x * _MM, y * _MM, z * _MM)}" rpy="{_vec(roll, pitch, yaw)}"/>',
        f'    <axis xyz="0 1 0"/>{limit}',
        "  </joint>",
        *_link(f"A{rod}_cross", None, density),
        f'  <joint name="A{rod}_beta" type="revolute">',
        f'    <parent link="A{rod}_cross"/><child link="rod{rod}"/>',
        '    <origin xyz="0 0 0" rpy="0 0 0"/>',
        f'    <axis xyz="1 0 0"/>{limit}',
        "  </joint>",
        *_link(f"rod{rod}", shape_of[f"rod{rod}"], density),
        *_fixed_joint(f"rod{rod}_tip_fixed", f"rod{rod}", f"rod{rod}_tip", tip, "0 0 0"),
        *_link(f"rod{rod}_tip", None, density, frame_only=True),
    ]


#: The table's joints, A then C (:mod:`verne_mb.model.table`); their names sort after every other
#: joint's, so Pinocchio's URDF reader puts them last in ``q``.
TABLE_JOINTS = ("table_A", "table_C")


def _table_lines(params: Params, shape: bodies.Shape, density: float) -> list[str]:
    """The tilting table: ``table_A`` about x at the pivot, then ``table_C`` about the turned z axis, link ``table``.

    A point p of the level table then stands at ``pivot + Rx(A) Rz(C) (p - pivot)``
    (:func:`verne_mb.model.table.table_pose`). Limits from ``table.a_range``,
    ``c_range`` (rad; ``continuous`` without a C range), velocity
    ``table.speed_max`` (rad/s).
    """
    t = params.table
    big, speed = numbers.significant(_BIG), numbers.significant(math.radians(t.speed_max_deg_s))

    def limit(r):
        lo, hi = (numbers.fixed(math.radians(v)) for v in r)
        return f'<limit lower="{lo}" upper="{hi}" effort="{big}" velocity="{speed}"/>'

    c_type, c_limit = ("revolute", limit(t.c_range_deg)) if t.c_range_deg else ("continuous", "")
    if not c_limit:
        c_limit = f'<limit effort="{big}" velocity="{speed}"/>'
    pivot = _vec(*(v * _MM for v in t.pivot_mm))
    return [
        '  <joint name="table_A" type="revolute">',
        '    <parent link="world"/><child link="table_tilt"/>',
        f'    <origin xyz="{pivot}" rpy="0 0 0"/><axis xyz="1 0 0"/>{limit(t.a_range_deg)}',
        "  </joint>",
        *_link("table_tilt", None, density),
        f'  <joint name="table_C" type="{c_type}">',
        '    <parent link="table_tilt"/><child link="table"/>',
        f'    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>{c_limit}',
        "  </joint>",
        *_link("table", shape, density),
    ]


def with_table_locked(xml: str) -> str:
    """The URDF text ``xml`` with the table's joints made fixed: the table held at A = C = 0.

    What the multibody model of the parallel module loads
    (:class:`verne_mb.model.machine.Machine`): the same links and frames, and
    the ``q`` of a model without a table. A text without the table's joints
    is returned as it is.
    """
    return re.sub(r'(<joint name="table_[AC]" type=)"(?:revolute|continuous)"', r'\1"fixed"', xml)


def closures_text(params: Params, urdf_name: str = "verne.urdf") -> str:
    """The loop-closure declaration (TOML) that goes beside the URDF."""
    out = [
        f"# Loop closures of {urdf_name}, generated by `verne-mb build-model` from"
        f" {Path(params.source or 'verne.toml').name}. Do not edit.",
        '# Convention: each closure names two frames of the URDF; type "3D" means',
        "# their origins coincide (a ball joint; rotations free). The actuated joints",
        "# are the sliders; every other joint is passive.",
        f'urdf = "{urdf_name}"',
        "actuated_joints = [" + ", ".join(f'"{j}"' for j in ACTUATED_JOINTS) + "]",
        "",
    ]
    for rod in RODS:
        out += [
            "[[closures]]",
            f'name = "B{rod}"',
            'type = "3D"',
            f'frame1 = "rod{rod}_tip"',
            f'frame2 = "B{rod}"',
            "",
        ]
    return "\n".join(out)


def output_paths(model_path: str | Path, out_dir: str | Path | None = None) -> tuple[Path, Path]:
    """Where :func:`write` puts the URDF and closures of ``model_path``."""
    model_path = Path(model_path)
    out = Path(out_dir) if out_dir is not None else model_path.parent
    return out / f"{model_path.stem}.urdf", out / f"{model_path.stem}.closures.toml"


def write(params: Params, out_dir: str | Path | None = None) -> tuple[Path, Path]:
    """Write ``<stem>.urdf`` and ``<stem>.closures.toml`` beside the model file.

    Args:
        params: the validated model.
        out_dir: another directory for the two files (created if missing).

    Returns:
        The paths of the URDF and of the closure file.
    """
    urdf_path, closures_path = output_paths(params.source or "verne.toml", out_dir)
    files.prepare_directory(urdf_path.parent, "out_dir")
    files.write_text(urdf_path, urdf_text(params, urdf_path.stem))
    files.write_text(closures_path, closures_text(params, urdf_path.name))
    return urdf_path, closures_path

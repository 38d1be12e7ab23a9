"""Generate the MuJoCo model (MJCF) of the machine from a model file.

The same bodies, joints and shapes as the URDF (:mod:`verne_mb.model.urdf`,
shapes from :mod:`verne_mb.model.bodies`), in the machine's frame (z down,
metres, radians), for MuJoCo:

* ``gravity="0 0 0"``: a kinematic model (MuJoCo's default gravity, along
  -z, would pull the platform toward the hood); contacts disabled (the
  collisions are the verdict's, not the simulation's);
* sliders ``rho{i}``: slide joints along the guideway axis u_i, limited to
  the stroke, driven by the position actuators ``rho{i}`` (the control is
  the stroke rho_i in m);
* universal joints ``A{ij}_delta``, ``A{ij}_beta``: unlimited hinges (the
  GLK limit is a constraint of the verdict, not a joint range);
* the platform: a top-level body with a free joint;
* the six loop closures: ``connect`` equalities between the sites
  ``rod{ij}_tip`` and ``B{ij}``, stiff (``solref``, ``solimp`` below);
* every joint's reference (``ref``; the free joint: the body's placement)
  is the home pose, solved by the multibody model, so the model opens
  assembled at home (``qpos0``); the joint coordinates are Pinocchio's
  (``q`` of :mod:`verne_mb.model.machine`, the free joint's quaternion
  written w first);
* with ``[table]``, the tilting table's hinges ``table_A`` (about x at the
  pivot) and ``table_C`` (about the table's normal), last in ``qpos``, at
  A = C = 0 in the keyframe; without actuators (set them in ``qpos``).

Setting the strokes: put rho1, rho2, rho3 (m) into ``data.ctrl`` and step;
the passive joints and the platform settle on the closures. Masses and
inertias are the nominal ones of the URDF. The tool's length is chosen at
run time: body ``tool`` (at the spindle nose) carries the tool's cylinder
only when :func:`mjcf_text` is given a length.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from verne_mb import files
from verne_mb.model import bodies, numbers
from verne_mb.model.machine import Machine
from verne_mb.model.params import RODS
from verne_mb.rotations import housing_rotation, quaternion_from_matrix, rot_x, rot_y

_MM = 1e-3
#: Position actuators: stiffness (N/m) and the sliders' damping (N s/m), about critical for a 100 kg load.
ACTUATOR_KP = 1e6
SLIDER_DAMPING = 2e4
#: Damping of the passive hinges (N m s/rad) and of the platform's free joint.
PASSIVE_DAMPING = 50.0
#: The closures' solver reference and impedance: effectively hard.
CLOSURE_SOLREF = "0.002 1"
CLOSURE_SOLIMP = "0.9999 0.9999 0.001 0.5 2"


def _vec(*vs: float) -> str:
    return " ".join(numbers.fixed(v) for v in vs)


def _sig(*vs: float) -> str:
    return " ".join(numbers.significant(v) for v in vs)


def _quat(R: np.ndarray) -> str:
    """MuJoCo's quaternion (w, x, y, z) of a rotation matrix."""
    x, y, z, w = quaternion_from_matrix(np.asarray(R, dtype=float))
    return _vec(w, x, y, z)


def _inertial(shape: bodies.Shape | None, density: float) -> str:
    if shape is None:
        i = bodies.MIN_INERTIA
        return f'<inertial pos="0 0 0" mass="{numbers.significant(bodies.MIN_MASS)}" diaginertia="{_sig(i, i, i)}"/>'
    mass, moments = shape.inertia(density)
    return (
        f'<inertial pos="{_vec(*shape.xyz)}" quat="{_quat(shape.R)}" mass="{numbers.significant(mass)}"'
        f' diaginertia="{_sig(*moments)}"/>'
    )


def _geom(shape: bodies.Shape | None) -> list[str]:
    if shape is None:
        return []
    where = (
        f'name="{shape.body}" pos="{_vec(*shape.xyz)}" quat="{_quat(shape.R)}" material="{bodies.kind_of(shape.body)}"'
    )
    if shape.kind == "box":
        return [f'<geom {where} type="box" size="{_vec(*(s / 2 for s in shape.size))}"/>']
    r, h = shape.size
    return [f'<geom {where} type="{shape.kind}" size="{_vec(r, h / 2)}"/>']


def mjcf_text(machine: Machine, name: str = "verne", tool_mm: float = 0.0) -> str:
    """The MJCF of the machine (metres, radians, z down), as a string.

    Args:
        machine: the multibody model assembled at home
            (:func:`verne_mb.kinematics.closure.build`): its model file and
            its home configuration.
        name: the model's name.
        tool_mm: a tool length l_u (mm) whose cylinder goes on body ``tool``; 0: none.
    """
    params = machine.params
    density = params.shapes["density"]
    shape_of = {s.link: s for s in bodies.shapes(params)}
    tool = bodies.tool_shape(params, tool_mm)
    if tool is not None:
        shape_of["tool"] = tool
    fixed = {f.name: f for f in bodies.fixed_links(params)}
    q = np.asarray(machine.home_q, dtype=float)
    rho_home = q[machine.rho_q]
    angles = {rod: q[machine.universal_q[k]] for k, rod in enumerate(RODS)}
    out = _header_lines(params, name)
    for link in ("hood", "table", "guideway1", "guideway2", "guideway3"):
        if link in fixed:  # the table is fixed only without [table]
            out += _fixed_body_lines(link, fixed[link], shape_of[link], density, "    ")
    for i in (1, 2, 3):
        out += _slider_lines(params, i, rho_home[i - 1], shape_of, density)
        for rod in (r for r in RODS if int(r[0]) == i):
            out += _rod_lines(params, rod, angles[rod], shape_of, density)
        out.append("    </body>")
    out += _platform_lines(machine, q, shape_of, density)
    for link in ("spindle", "tool"):
        out += _fixed_body_lines(link, fixed[link], shape_of.get(link), density, "      ")
    out.append("    </body>")
    if params.table is not None:
        out += _table_lines(params, shape_of["table"], density)
    out.append("  </worldbody>")
    out += _equality_actuator_keyframe_lines(machine, q, rho_home)
    out += ["</mujoco>", ""]
    return "\n".join(out)


def _header_lines(params, name: str) -> list[str]:
    """The MJCF's first lines: the note, compiler and solver options, materials, defaults, the open worldbody."""
    return [
        f"<!-- Generated by `verne-mb build-model` from {Path(params.source or 'verne.toml').name}. Do not edit:"
        " edit the model file and regenerate. Frame: z down (the machine's). Units: m, rad, kg (masses and"
        " inertias nominal). Set the strokes rho1..3 (m) in data.ctrl; the model opens assembled at home. -->",
        f'<mujoco model="{name}">',
        '  <compiler angle="radian" autolimits="false"/>',
        '  <option gravity="0 0 0" timestep="0.001" integrator="implicitfast" solver="Newton"'
        ' iterations="200" tolerance="1e-12">',
        '    <flag contact="disable"/>',
        "  </option>",
        "  <asset>",
        *[f'    <material name="{k}" rgba="{v}"/>' for k, v in bodies.RGBA.items()],
        "  </asset>",
        "  <default>",
        '    <geom contype="0" conaffinity="0"/>',
        "  </default>",
        "  <worldbody>",
    ]


def _fixed_body_lines(link: str, f, shape, density: float, indent: str) -> list[str]:
    """A body fixed to its parent (frame ``f``, m) with its inertial and geometry (``shape``, None: none)."""
    return [
        f'{indent}<body name="{link}" pos="{_vec(*f.xyz)}" quat="{_quat(f.R)}">',
        f"{indent}  {_inertial(shape, density)}",
        *(f"{indent}  {g}" for g in _geom(shape)),
        f"{indent}</body>",
    ]


def _slider_lines(params, i: int, rho_home: float, shape_of: dict, density: float) -> list[str]:
    """Slider ``i``'s body opened (closed by the caller after its rods): its joint at the home stroke (m)."""
    u = params.guideway_axis(i)
    return [
        f'    <body name="slider{i}" pos="{_vec(*(rho_home * np.asarray(u)))}">',
        f'      <joint name="rho{i}" type="slide" axis="{_vec(*u)}" ref="{numbers.fixed(rho_home)}"'
        f' limited="true" range="{_vec(params.rho_min * _MM, params.rho_max * _MM)}"'
        f' damping="{numbers.significant(SLIDER_DAMPING)}"/>',
        f"      {_inertial(shape_of[f'slider{i}'], density)}",
        *(f"      {g}" for g in _geom(shape_of[f"slider{i}"])),
    ]


def _rod_lines(params, rod: str, angles, shape_of: dict, density: float) -> list[str]:
    """Rod ``rod``'s universal joint (its cross and the rod) at its home angles ``(delta, beta)`` (rad)."""
    delta, beta = angles
    A0 = params.base_joint_built(rod) * _MM
    R_cross = housing_rotation(*params.housings["A" + rod]) @ rot_y(delta)
    L = params.rod_length_built(rod) * _MM
    return [
        f'      <body name="A{rod}_cross" pos="{_vec(*A0)}" quat="{_quat(R_cross)}">',
        f'        <joint name="A{rod}_delta" type="hinge" axis="0 1 0" ref="{numbers.fixed(delta)}"'
        f' limited="false" damping="{numbers.significant(PASSIVE_DAMPING)}"/>',
        f"        {_inertial(None, density)}",
        f'        <body name="rod{rod}" quat="{_quat(rot_x(beta))}">',
        f'          <joint name="A{rod}_beta" type="hinge" axis="1 0 0" ref="{numbers.fixed(beta)}"'
        f' limited="false" damping="{numbers.significant(PASSIVE_DAMPING)}"/>',
        f"          {_inertial(shape_of[f'rod{rod}'], density)}",
        *(f"          {g}" for g in _geom(shape_of[f"rod{rod}"])),
        f'          <site name="rod{rod}_tip" pos="0 0 {numbers.fixed(L)}"/>',
        "        </body>",
        "      </body>",
    ]


def _platform_lines(machine: Machine, q: np.ndarray, shape_of: dict, density: float) -> list[str]:
    """The platform's body opened at its home pose in ``q`` (m), its free joint, geometry and joint sites B_ij."""
    params = machine.params
    P, quat_xyzw = q[machine.platform_q : machine.platform_q + 3], q[machine.platform_q + 3 : machine.platform_q + 7]
    out = [
        f'    <body name="platform" pos="{_vec(*P)}" quat="{_quat(_matrix(quat_xyzw))}">',
        '      <freejoint name="platform"/>',
        f"      {_inertial(shape_of['platform'], density)}",
        *(f"      {g}" for g in _geom(shape_of["platform"])),
    ]
    for rod in RODS:
        b = params.platform_joint_built(rod) * _MM
        R_b = housing_rotation(*params.housings["B" + rod])
        out.append(f'      <site name="B{rod}" pos="{_vec(*b)}" quat="{_quat(R_b)}"/>')
    return out


def _table_lines(params, shape: bodies.Shape, density: float) -> list[str]:
    """The tilting table: hinge ``table_A`` about x at the pivot, then ``table_C`` about z (body ``table``).

    The same joints as the URDF's (:func:`verne_mb.model.urdf.urdf_text`),
    written after the platform so that their coordinates come last in
    ``qpos``; limits from ``table.a_range``, ``c_range`` (rad; C unlimited
    without a range); no actuator: they stay where ``qpos`` puts them (the
    keyframe ``home``: A = C = 0).
    """
    t = params.table

    def hinge(name: str, axis: str, deg_range) -> str:
        limits = 'limited="false"'
        if deg_range is not None:
            limits = f'limited="true" range="{_vec(*np.radians(deg_range))}"'
        return (
            f'<joint name="{name}" type="hinge" axis="{axis}" ref="0" {limits}'
            f' damping="{numbers.significant(PASSIVE_DAMPING)}"/>'
        )

    return [
        f'    <body name="table_tilt" pos="{_vec(*(np.asarray(t.pivot_mm) * _MM))}">',
        f"      {hinge('table_A', '1 0 0', t.a_range_deg)}",
        f"      {_inertial(None, density)}",
        '      <body name="table">',
        f"        {hinge('table_C', '0 0 1', t.c_range_deg)}",
        f"        {_inertial(shape, density)}",
        *(f"        {g}" for g in _geom(shape)),
        "      </body>",
        "    </body>",
    ]


def _equality_actuator_keyframe_lines(machine: Machine, q: np.ndarray, rho_home: np.ndarray) -> list[str]:
    """The six closures B_ij, the three stroke actuators (m) and the home keyframe."""
    params = machine.params
    out = ["  <equality>"]
    out += [
        f'    <connect name="B{rod}" site1="rod{rod}_tip" site2="B{rod}" solref="{CLOSURE_SOLREF}"'
        f' solimp="{CLOSURE_SOLIMP}"/>'
        for rod in RODS
    ]
    out += ["  </equality>", "  <actuator>"]
    out += [
        f'    <position name="rho{i}" joint="rho{i}" kp="{numbers.significant(ACTUATOR_KP)}" ctrllimited="true"'
        f' ctrlrange="{_vec(params.rho_min * _MM, params.rho_max * _MM)}"/>'
        for i in (1, 2, 3)
    ]
    out += ["  </actuator>", "  <keyframe>"]
    qpos = [*mujoco_qpos(machine, q), *((0.0, 0.0) if params.table is not None else ())]  # the level table
    out += [f'    <key name="home" qpos="{_vec(*qpos)}" ctrl="{_vec(*rho_home)}"/>', "  </keyframe>"]
    return out


def _matrix(quat_xyzw: np.ndarray) -> np.ndarray:
    x, y, z, w = np.asarray(quat_xyzw, dtype=float) / np.linalg.norm(quat_xyzw)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def qpos_order(machine: Machine) -> np.ndarray:
    """Indices into Pinocchio's ``q`` of MuJoCo's ``qpos`` of this model, in qpos order.

    MuJoCo orders the joints as written (rho1, then the universal joints of
    its rods, ..., rho3 and its rods, then the platform's free joint,
    quaternion w first); Pinocchio puts the free flyer first (quaternion w
    last). The table's hinges, if any, follow (they are not in Pinocchio's ``q``).
    """
    model = machine.model
    order = []
    for i in (1, 2, 3):
        names = [f"rho{i}"] + [f"A{rod}_{a}" for rod in RODS if int(rod[0]) == i for a in ("delta", "beta")]
        order += [model.idx_qs[model.getJointId(n)] for n in names]
    k = machine.platform_q
    return np.array(order + [k, k + 1, k + 2, k + 6, k + 3, k + 4, k + 5])


def mujoco_qpos(machine: Machine, q) -> np.ndarray:
    """MuJoCo's ``qpos`` of a Pinocchio configuration ``q`` (the same numbers, reordered)."""
    return np.asarray(q, dtype=float)[qpos_order(machine)]


def pinocchio_q(machine: Machine, qpos) -> np.ndarray:
    """Pinocchio's configuration ``q`` of a MuJoCo ``qpos`` of this model (the table's angles, last, left out)."""
    order = qpos_order(machine)
    out = np.empty(machine.model.nq)
    out[order] = np.asarray(qpos, dtype=float)[: len(order)]
    return out


def output_path(model_path: str | Path, out_dir: str | Path | None = None) -> Path:
    """Where :func:`write` puts the MJCF of ``model_path``: ``<stem>.xml``."""
    model_path = Path(model_path)
    out = Path(out_dir) if out_dir is not None else model_path.parent
    return out / f"{model_path.stem}.xml"


def write(machine: Machine, out_dir: str | Path | None = None) -> Path:
    """Write ``<stem>.xml`` beside the machine's model file (or into ``out_dir``); returns its path."""
    path = output_path(machine.params.source or "verne.toml", out_dir)
    files.prepare_directory(path.parent, "out_dir")
    files.write_text(path, mjcf_text(machine, path.stem))
    return path

"""Meshcat scenes of the machine and its workspace, saved as one HTML file.

The scene is drawn from the URDF's visual elements (the shapes the coal
collision model reads from its collision elements), at a solved pose, and
shown with z up for the eye (the model keeps the paper's z down: the root
of the scene is turned 180 degrees about x). Colliding bodies are red; a
joint beyond its GLK limit is a red sphere. With a sampling output, the
workspace of P and of the tool tip is added as point clouds coloured by
the constraint that binds them nearest, and as surfaces; every layer can
be toggled in meshcat's control panel.

No meshcat server is used: :class:`SceneRecorder` takes meshcat's drawing
commands as a server would, and :meth:`SceneRecorder.html` writes them,
with meshcat's JavaScript inlined, into a page that opens from disk with no
network. Lengths in the scene: metres (three.js units).
"""

from __future__ import annotations

import base64
import html
import json
import math
import re
import uuid
from pathlib import Path

import coal
import meshcat
import meshcat.geometry as mg
import meshcat.transformations as mtf
import numpy as np
import pinocchio as pin
import trimesh
import umsgpack
from meshcat.animation import Animation
from meshcat.servers.tree import SceneTree, find_node, walk

from verne_mb import files
from verne_mb.kinematics import closure
from verne_mb.model.params import RODS
from verne_mb.model.table import table_angles
from verne_mb.report import analysis
from verne_mb.report.figures import BINDING_COLOURS
from verne_mb.verdict import collision
from verne_mb.verdict.checker import Checker
from verne_mb.workspace import sampling, volumes

_MM = 1e-3
#: Colours (0xRRGGBB) of the bodies and of the joints (the binding constraints'
#: colours are :data:`verne_mb.report.figures.BINDING_COLOURS`).
COLOURS = {
    "rod": 0xB0B0B0,
    "platform": 0x4C72B0,
    "spindle": 0x55A868,
    "tool": 0xDD8452,
    "hood": 0x8172B3,
    "table": 0x937860,
    "guideway": 0x606060,
    "carriage": 0xC4AD66,
    "collision": 0xE02020,
    "joint_ok": 0x30B030,
    "joint_bad": 0xE02020,
    "largest_box": 0x2CA02C,
    "largest_cube": 0xD62728,
}


_UUID = re.compile(r"[0-9a-f]{8}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{4}-[0-9a-f]{12}")


class SceneRecorder:
    """A meshcat window that records drawing commands into a scene tree.

    Pass it as ``meshcat.Visualizer(window=SceneRecorder())``; nothing is
    sent anywhere. ``html()`` replays the tree the way meshcat's server
    does for its static page.
    """

    def __init__(self):
        self.tree = SceneTree()
        self._uuids: dict[str, str] = {}

    def _stable(self, value):
        """``value`` with meshcat's uuids (``uuid1``: the time and the MAC address) replaced by a counter's.

        The same uuid maps to the same replacement, so an object still names its geometry and material; the
        page is then the same file on every run and machine.
        """
        if isinstance(value, dict):
            return {k: self._stable(v) for k, v in value.items()}
        if isinstance(value, list):
            return [self._stable(v) for v in value]
        if isinstance(value, str) and _UUID.fullmatch(value):
            if value not in self._uuids:
                self._uuids[value] = str(uuid.UUID(int=len(self._uuids) + 1))
            return self._uuids[value]
        return value

    def send(self, command) -> None:
        """Record one meshcat command (what a server would forward to its viewers)."""
        data = self._stable(command.lower())
        kind = data["type"]
        path = [part for part in data["path"].split("/") if part]
        packed = umsgpack.packb(data)
        if kind == "delete":
            if path:
                find_node(self.tree, path[:-1]).pop(path[-1], None)
            else:
                self.tree.clear()
            return
        node = find_node(self.tree, path)
        if kind == "set_object":
            node.object, node.properties = packed, []
        elif kind == "set_transform":
            node.transform = packed
        elif kind == "set_property":
            node.properties.append(packed)
        elif kind == "set_animation":
            node.animation = packed

    def commands(self) -> list[bytes]:
        """The recorded commands, in the order a viewer must receive them."""
        out = []
        for node in walk(self.tree):
            if node.object is not None:
                out.append(node.object)
            out.extend(node.properties)
            if node.transform is not None:
                out.append(node.transform)
            if node.animation is not None:
                out.append(node.animation)
        return out

    def html(self, title: str = "verne_mb", legend: str = "") -> str:
        """A self-contained page: meshcat's script inlined, then the commands.

        The commands are base64 strings decoded in the page: no fetch, no
        network. ``legend``: an HTML fragment shown in the lower left corner.
        """
        js = (Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js").read_text(encoding="utf-8")
        if "</script" in js.lower():
            raise RuntimeError("meshcat's script contains '</script': it cannot be inlined as is")
        blobs = ",\n".join(f'"{base64.b64encode(c).decode("ascii")}"' for c in self.commands())
        return f"""<!DOCTYPE html>
<html>
<head><meta charset="utf-8"><title>{title}</title>
<style>body {{ margin: 0; }} #meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
#legend {{ position: absolute; left: 8px; bottom: 8px; background: rgba(255,255,255,0.85); padding: 6px 9px;
font: 12px sans-serif; max-width: 46%; border: 1px solid #bbb; }}
#legend span {{ display: inline-block; width: 10px; height: 10px; margin: 0 4px 0 8px; }}</style>
</head>
<body>
<div id="meshcat-pane"></div>
{f'<div id="legend">{legend}</div>' if legend else ""}
<script>
{js}
</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
var verne_commands = [
{blobs}
];
for (const text of verne_commands) {{
  const raw = atob(text);
  const bytes = new Uint8Array(raw.length);
  for (let i = 0; i < raw.length; i++) bytes[i] = raw.charCodeAt(i);
  viewer.handle_command_bytearray(bytes);
}}
</script>
</body>
</html>
"""


def _mm_text(rho_mm) -> str:
    """A slider triple for a message: ``[400, 420.5, 420]`` (mm, to 0.001 mm)."""
    return "[" + ", ".join(f"{float(r):.3f}".rstrip("0").rstrip(".") for r in rho_mm) + "]"


def _material(colour: int, opacity: float = 1.0):
    return mg.MeshLambertMaterial(color=colour, opacity=opacity, transparent=opacity < 1.0)


def _shape_nodes(shape) -> list[tuple[object, np.ndarray]]:
    """Meshcat geometries (and their local transforms) for a coal shape."""
    if isinstance(shape, coal.Box):
        return [(mg.Box(2.0 * np.asarray(shape.halfSide)), np.eye(4))]
    if isinstance(shape, coal.Sphere):
        return [(mg.Sphere(shape.radius), np.eye(4))]
    # meshcat cylinders run along y: turn them onto z
    to_z = mtf.rotation_matrix(math.pi / 2, [1, 0, 0])
    if isinstance(shape, coal.Cylinder):
        return [(mg.Cylinder(2.0 * shape.halfLength, shape.radius), to_z)]
    if isinstance(shape, coal.Capsule):
        h = shape.halfLength
        return [
            (mg.Cylinder(2.0 * h, shape.radius), to_z),
            (mg.Sphere(shape.radius), mtf.translation_matrix([0, 0, h])),
            (mg.Sphere(shape.radius), mtf.translation_matrix([0, 0, -h])),
        ]
    raise TypeError(f"no drawing for {type(shape).__name__}")


def _colour_of(name: str) -> int:
    for key in ("rod", "guideway", "carriage"):
        if name.startswith(key):
            return COLOURS[key]
    return COLOURS.get(name, 0xAAAAAA)


def _se3(M) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = M.rotation, M.translation
    return T


class Snapshot:
    """One scene: the machine at a pose, optional workspace layers and animation.

    :meth:`save` writes the HTML.
    """

    def __init__(self, checker, tool_mm: float = 0.0):
        self.checker = checker
        self.machine = checker.machine
        self.tool_mm = float(tool_mm)
        self.recorder = SceneRecorder()
        self.vis = meshcat.Visualizer(window=self.recorder)
        p = self.machine.params
        # z up for the eye: turn the paper's frame 180 deg about x, and lift it
        # so that the middle of the stroke sits at the origin the camera orbits
        mid = 0.5 * (p.rho_min + p.rho_max + p.L1) * _MM
        root = self.vis["verne"]
        root.set_transform(mtf.translation_matrix([0, 0, mid]) @ mtf.rotation_matrix(math.pi, [1, 0, 0]))
        self.root = root
        self.vis["/Grid"].set_property("visible", False)
        self.vis["/Axes"].set_property("visible", False)
        self.vis["/Cameras/default/rotated/<object>"].set_property("position", [2.1, 0.9, 1.8])
        # the URDF's visual elements (a rod: its cylinder and two end spheres), each object's body,
        # and each body's first object (whose placement the body's node takes)
        self.visual, self.visual_bodies = collision.visual_model(self.machine, self.tool_mm)
        self._first = {}
        for k, body in enumerate(self.visual_bodies):
            self._first.setdefault(body, k)
        self._table = [k for k, body in enumerate(self.visual_bodies) if body == "table"]
        self.verdict = None

    # -- the machine ------------------------------------------------------------
    def machine_at(self, rho_mm, table_deg=None) -> Snapshot:
        """Draw the machine at sliders ``rho_mm`` (mm), judged by the coal verdict.

        ``table_deg``: the table's (A, C), degrees, drawn turned (None: level).
        """
        v = self.checker.check(rho_mm, self.tool_mm, "coal", table_deg=table_deg)
        self.verdict = v
        if not v.computed:
            raise ValueError(f"the machine does not assemble at rho = {_mm_text(rho_mm)} mm: {v.fk.message}")
        m, gm = self.machine, self.visual
        gd = pin.GeometryData(gm)
        pin.updateGeometryPlacements(m.model, m.data, gm, gd, v.fk.q)
        collision.turn_table(m, gd, self._table, v.table_deg)
        hit = {name for pair in v.collisions for name in pair}
        parts: dict[str, int] = {}
        for k, (obj, body) in enumerate(zip(gm.geometryObjects, self.visual_bodies)):
            colour = COLOURS["collision"] if body in hit else _colour_of(body)
            opacity = 0.35 if body in ("hood", "table") else 1.0
            node = self.root["machine"][body]
            first = self._first[body]
            relative = _se3(gd.oMg[first].actInv(gd.oMg[k]))  # the object in its body's node
            for geom, local in _shape_nodes(obj.geometry):
                j = parts[body] = parts.get(body, -1) + 1
                node[f"part{j}"].set_object(geom, _material(colour, opacity))
                node[f"part{j}"].set_transform(relative @ local)
            node.set_transform(_se3(gd.oMg[first]))
        A, B = m.rod_endpoints(v.fk.q)
        for k, rod in enumerate(RODS):
            for side, pos, margin in (("A", A[k], v.joints[k, 2]), ("B", B[k], v.joints[6 + k, 2])):
                colour = COLOURS["joint_ok"] if margin >= 0 else COLOURS["joint_bad"]
                node = self.root["joints"][side + rod]
                node.set_object(mg.Sphere(0.018), _material(colour))
                node.set_transform(mtf.translation_matrix(pos))
        return self

    # -- the workspace ------------------------------------------------------------
    def workspace(self, run_dir, max_points: int = 60_000, infeasible: bool = False) -> Snapshot:
        """Add the sampled workspace of ``run_dir`` (a ``verne-mb sample`` output).

        The tool length nearest this snapshot's is shown: point clouds of P
        and U coloured by the binding constraint, and the surfaces (STL) if
        present.
        """
        run_dir = Path(run_dir)
        summary = json.loads((run_dir / "summary.json").read_text())
        sig = json.loads((run_dir / "run.json").read_text())
        tools = sig["tools_mm"]
        t = int(np.argmin([abs(x - self.tool_mm) for x in tools]))
        tool = tools[t]
        names = summary["constraints"]
        data = sampling.load(run_dir)
        feas = volumes.feasible_mask(data, t, names, tuple(sig["ignore"]))
        p = self.machine.params
        binding = analysis.binding_constraints(data, t, feas, names, (p.rho_min, p.rho_max))
        rng = np.random.default_rng(0)
        d_pu = self.machine.params.l_p1 + tool
        ws = self.root["workspace"]
        for point in ("P", "U"):
            pts = volumes.points_of(data, point, d_pu)[feas]
            keep = rng.permutation(len(pts))[:max_points]
            colours = np.array([BINDING_COLOURS.get(b, (0.3, 0.3, 0.3)) for b in binding[keep]])
            ws[f"{point}_points"].set_object(mg.PointCloud((pts[keep] * _MM).T, colours.T, size=0.006))
            stl = run_dir / "meshes" / f"{point}_tool{tool:g}mm.stl"
            if stl.exists():
                mesh = trimesh.load(stl)
                ws[f"{point}_surface"].set_object(
                    mg.TriangularMeshGeometry(np.asarray(mesh.vertices) * _MM, np.asarray(mesh.faces)),
                    _material(0x4C72B0 if point == "P" else 0xDD8452, 0.25),
                )
        if infeasible:
            bad = ~feas & data["closed"]
            pts = data["pose"][bad, :3]
            keep = rng.permutation(len(pts))[:max_points]
            ws["infeasible_P"].set_object(mg.PointCloud((pts[keep] * _MM).T, np.full((3, len(keep)), 0.6), size=0.004))
        return self

    def box(self, name: str, lo_mm, hi_mm, colour: int, opacity: float = 0.2) -> Snapshot:
        """Add a translucent axis-aligned box from corner ``lo_mm`` to ``hi_mm`` (machine frame, mm), layer ``name``."""
        lo, hi = np.asarray(lo_mm, dtype=float) * _MM, np.asarray(hi_mm, dtype=float) * _MM
        node = self.root["usable"][name]
        node.set_object(mg.Box(hi - lo), _material(colour, opacity))
        node.set_transform(mtf.translation_matrix(0.5 * (lo + hi)))
        return self

    # -- animation --------------------------------------------------------------------
    def animate(self, rho_path, fps: int = 10, table_path=None) -> Snapshot:
        """Play a path of slider triples (N, 3), mm, as a meshcat animation.

        ``table_path``: the table's (A, C) at each frame, degrees, (N, 2) or
        one pair; None: level.
        """
        m, gm = self.machine, self.visual
        gd = pin.GeometryData(gm)
        anim = Animation(default_framerate=fps)
        q = None
        rho_path = np.asarray(rho_path, dtype=float).reshape(-1, 3)
        tables = table_angles(m.params, table_path, len(rho_path))
        for i, rho in enumerate(rho_path):
            res = closure.solve(m, rho, q)
            if not res.ok:
                raise ValueError(f"animation frame {i}: rho = {_mm_text(rho)} mm does not assemble ({res.status})")
            q = res.q
            pin.updateGeometryPlacements(m.model, m.data, gm, gd, q)
            collision.turn_table(m, gd, self._table, tables[i])
            A, B = m.rod_endpoints(q)
            with anim.at_frame(self.vis, i) as frame:
                for body, k in self._first.items():
                    frame["verne"]["machine"][body].set_transform(_se3(gd.oMg[k]))
                for k, rod in enumerate(RODS):
                    frame["verne"]["joints"]["A" + rod].set_transform(mtf.translation_matrix(A[k]))
                    frame["verne"]["joints"]["B" + rod].set_transform(mtf.translation_matrix(B[k]))
        self.vis.set_animation(anim, play=True, repetitions=0)
        return self

    def html(self, legend: str = "") -> str:
        """The scene as one self-contained HTML page (``legend``: an HTML fragment shown in a corner)."""
        return self.recorder.html("verne_mb: VERNE parallel module", legend)

    def save(self, path, legend: str = "") -> Path:
        """Write the page (one file, no outside reference) atomically."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        return files.write_text(path, self.html(legend))


def _swatch(rgb) -> str:
    r, g, b = (int(round(255 * c)) for c in rgb)
    return f'<span style="background: #{r:02x}{g:02x}{b:02x}"></span>'


def _hex(colour: int) -> tuple[float, float, float]:
    return ((colour >> 16) / 255, ((colour >> 8) & 255) / 255, (colour & 255) / 255)


def legend_inline() -> str:
    """The colours of the scene as an HTML fragment: bodies, joints, workspace points and surfaces, axes."""
    bodies = ", ".join(
        f"{_swatch(_hex(COLOURS[k]))}{k}"
        for k in ("rod", "platform", "spindle", "tool", "hood", "table", "guideway", "carriage")
    )
    joints = f"{_swatch(_hex(COLOURS['joint_ok']))}ball joint within its GLK limit"
    joints += f"{_swatch(_hex(COLOURS['joint_bad']))}beyond it, or a colliding body"
    points = ", ".join(f"{_swatch(c)}{k}" for k, c in BINDING_COLOURS.items())
    surfaces = f"{_swatch(_hex(0x4C72B0))}surface of the workspace of P{_swatch(_hex(0xDD8452))}of the tool tip U"
    usable_boxes = (
        f"{_swatch(_hex(COLOURS['largest_box']))}largest box{_swatch(_hex(COLOURS['largest_cube']))}largest cube"
    )
    return (
        f"<b>Bodies</b>: {bodies}. <b>Joints</b>: {joints}. <b>Workspace points</b> (feasible samples of P "
        f"and U, a random subset), coloured by the constraint that bounds them nearest: {points}. "
        f"<b>Surfaces</b> (translucent): {surfaces}. <b>Usable volume</b> (translucent, report only, inside the "
        f"workspace of U): {usable_boxes}. <b>Axes</b>: the scene shows the paper's frame turned "
        "over (z up on the screen, so the paper's z, pointing down, points into the floor); x runs from "
        "legs II and III (x &lt; 0) to leg I (x &gt; 0), y across; lengths in metres."
    )


def legend_html(tool_mm: float, model: str) -> str:
    """The legend shown in the viewer's corner."""
    return f"<b>Workspace: {html.escape(model)} model, tool {tool_mm:g} mm.</b> " + legend_inline()


def snapshot(
    params_or_checker,
    rho_mm=None,
    tool_mm: float = 0.0,
    workspace_dir=None,
    animation_rho=None,
    out=None,
    infeasible: bool = False,
    table_deg=None,
) -> Snapshot:
    """The machine at ``rho_mm`` (mm; default: the home pose), as a scene.

    Args:
        params_or_checker: the model, or a :class:`verne_mb.verdict.checker.Checker` to reuse.
        rho_mm: slider triple, mm.
        tool_mm: tool length l_u, mm.
        workspace_dir: a ``verne-mb sample`` output whose workspace is added.
        animation_rho: slider triples (N, 3), mm, played as an animation.
        out: the HTML file to write, if given.
        infeasible: also draw the infeasible samples of P.
        table_deg: the table's angles (A, C), degrees; None: level.
    """
    checker = params_or_checker
    if not isinstance(checker, Checker):
        checker = Checker(closure.build(params_or_checker))
    snap = Snapshot(checker, tool_mm)
    snap.machine_at(rho_mm if rho_mm is not None else checker.machine.params.home_rho, table_deg)
    if workspace_dir is not None:
        snap.workspace(workspace_dir, infeasible=infeasible)
    if animation_rho is not None:
        snap.animate(animation_rho)
    if out is not None:
        snap.save(out)
    return snap


def report_scene(checker, rho_mm, tool_mm: float, run_dir, boxes: dict, path, max_points: int, model: str = "coal"):
    """The report's 3-D viewer written to ``path``: the machine, the workspace of a run, the usable box and cube.

    Args:
        checker: the verdict of the model.
        rho_mm: the slider triple of the machine drawn, mm (the home pose in the report).
        tool_mm: tool length l_u, mm.
        run_dir: the ``verne-mb sample`` output of interference model ``model`` whose workspace is drawn.
        boxes: ``largest_box`` and ``largest_cube`` (``min_mm``, ``max_mm``: corners, mm, machine frame)
            of the tool length; one without corners is not drawn.
        path: the HTML file.
        max_points: points of each workspace cloud (a random subset of the feasible samples).
        model: the interference model of ``run_dir``, named in the legend.

    Returns:
        ``path``.
    """
    snap = snapshot(checker, rho_mm, tool_mm)
    snap.workspace(run_dir, max_points=max_points)
    for kind in ("largest_box", "largest_cube"):
        if boxes[kind].get("min_mm") is not None:
            snap.box(kind, boxes[kind]["min_mm"], boxes[kind]["max_mm"], COLOURS[kind])
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    return snap.save(Path(path), legend=legend_html(tool_mm, model))

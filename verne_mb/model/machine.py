"""The multibody model: the generated URDF and closures loaded into Pinocchio.

This module is the only one that touches Pinocchio's constraint API (it
changed between Pinocchio 3 and 4 and will change again). Everything it
returns is plain numpy.

Units inside: metres and radians (Pinocchio's), the paper's frame with z
down. Configuration ``q`` (size ``model.nq``) holds the three slider
coordinates ``rho_i`` (m), the twelve universal-joint angles
``delta_ij``, ``beta_ij`` (rad) and the platform's free-flyer pose
``[x, y, z, qx, qy, qz, qw]``. The tilting table's joints of the URDF
(``table_A``, ``table_C``) are not in ``q``: the model holds the table at
A = C = 0 (:func:`verne_mb.model.urdf.with_table_locked`); the verdict turns
the table's body itself. A velocity or step vector ``v`` has size
``model.nv`` = 21: the sliders are *actuated*, the other 18 coordinates are
*passive*.

The closure residual stacks, for the six ball closures ``rod{ij}_tip`` =
``B{ij}``, Pinocchio's ``constraint_position_error`` (3 numbers each, the
offset between the two frames expressed in the rod-tip frame, m); its
Jacobian is Pinocchio's constraint Jacobian, d residual / d v.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin

from verne_mb.exceptions import ModelBuildError
from verne_mb.model import urdf
from verne_mb.model.params import RODS, Params
from verne_mb.rotations import quaternion_from_matrix


@dataclass(frozen=True)
class Closure:
    """One loop closure as declared in the closures file."""

    name: str
    type: str
    frame1: str
    frame2: str


def parse_closures(text: str) -> tuple[tuple[str, ...], tuple[Closure, ...]]:
    """Read a closures declaration (TOML): actuated joint names and closures."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelBuildError(f"closures file is not valid TOML: {exc}") from None
    try:
        actuated = tuple(str(j) for j in data["actuated_joints"])
        closures = tuple(
            Closure(str(c["name"]), str(c["type"]), str(c["frame1"]), str(c["frame2"])) for c in data["closures"]
        )
    except (KeyError, TypeError) as exc:
        raise ModelBuildError(f"closures file lacks {exc}") from None
    return actuated, closures


class Machine:
    """The VERNE module in Pinocchio: open tree, six ball closures, sliders.

    Build it with :meth:`from_params` (URDF generated in memory from the
    model file) or :meth:`from_files` (the committed URDF and closures).

    Attributes:
        params: the model file it was built from (mm, degrees).
        model, data: Pinocchio model and its data (not thread-safe: one
            Machine per process or thread).
        rho_q: indices in ``q`` of rho1, rho2, rho3.
        rho_v: indices in ``v`` of rho1, rho2, rho3.
        passive_v: indices in ``v`` of the 18 passive coordinates.
        platform_q: index in ``q`` of the platform free flyer (7 numbers).
    """

    def __init__(self, params: Params, urdf_xml: str, closures_text: str):
        """Load ``urdf_xml`` with the table's joints (if any) held at A = C = 0 and the closures declared."""
        self.params = params
        try:
            self.model = pin.buildModelFromXML(urdf.with_table_locked(urdf_xml))
        except (RuntimeError, ValueError) as exc:
            raise ModelBuildError(f"Pinocchio cannot read the URDF: {exc}") from None
        self.data = self.model.createData()
        actuated, closures = parse_closures(closures_text)
        model = self.model
        self.rho_q = np.array([model.idx_qs[self._joint(j)] for j in actuated])
        self.rho_v = np.array([model.idx_vs[self._joint(j)] for j in actuated])
        self.passive_v = np.setdiff1d(np.arange(model.nv), self.rho_v)
        self.platform_joint = self._joint("platform")
        self.platform_q = model.idx_qs[self.platform_joint]
        #: rows of the platform's 6 coordinates (v, omega, platform frame) among the passive ones
        self.platform_rows = np.searchsorted(self.passive_v, model.idx_vs[self.platform_joint] + np.arange(6))
        self.closures = closures
        self.constraints = [self._point_constraint(c) for c in closures]
        self.constraint_datas = [c.createData() for c in self.constraints]
        self._pairs = list(zip(self.constraints, self.constraint_datas))
        # Base-joint origins A_ij: the joint placement of A{ij}_beta (same point as A{ij}_delta).
        self.base_joint_ids = [self._joint(f"A{rod}_beta") for rod in RODS]
        self.universal_q = np.array(
            [[model.idx_qs[self._joint(f"A{rod}_delta")], model.idx_qs[self._joint(f"A{rod}_beta")]] for rod in RODS]
        )
        # rod vector A -> tip in the tip frame (c1), to read z_B - z_A off oMc1
        self._rod_local = [c.joint1_placement.rotation.T @ c.joint1_placement.translation for c in self.constraints]
        self.tip_frames = [self._frame(f"rod{rod}_tip") for rod in RODS]
        self.platform_frames = [self._frame(f"B{rod}") for rod in RODS]
        self.home_q: np.ndarray | None = None  # set by closure.build
        #: the configuration of the last residual evaluation (data and
        #: constraint datas hold its frames)
        self.evaluated_q: np.ndarray | None = None
        self._read_constant_geometry(actuated)

    def _point_constraint(self, c):
        """The Pinocchio constraint of closure ``c``: its two frames' points coincide.

        Raises:
            ModelBuildError: a closure of another type than ``3D``.
        """
        if c.type != "3D":
            raise ModelBuildError(f"closure {c.name}: type {c.type!r} is not supported (3D only)")
        f1, f2 = self.model.frames[self._frame(c.frame1)], self.model.frames[self._frame(c.frame2)]
        return pin.PointAnchorConstraintModel(self.model, f1.parentJoint, f1.placement, f2.parentJoint, f2.placement)

    def _read_constant_geometry(self, actuated) -> None:
        """Read the constant geometry off the model at the neutral configuration (m, world unless said).

        The machine as built, whatever the URDF holds: base housing rotations,
        base joint centres A_ij(0) at rho = 0, the guideway axes u_i, platform
        joint positions b_ij and housing rotations (platform frame).
        """
        model = self.model
        q0 = pin.neutral(model)
        pin.framesForwardKinematics(model, self.data, q0)
        delta_ids = [self._joint(f"A{rod}_delta") for rod in RODS]
        self.base_housing = np.array([self.data.oMi[j].rotation for j in delta_ids])
        self.base_offset = np.array([self.data.oMi[j].translation for j in delta_ids])
        self.slider_of_rod = np.array([list(self.rho_q).index(model.idx_qs[model.parents[j]]) for j in delta_ids])
        slider_ids = [self._joint(j) for j in actuated]
        at_zero = np.array([self.data.oMi[j].translation for j in slider_ids])
        q1 = q0.copy()
        q1[self.rho_q] = 1.0  # every slider 1 m down its guideway
        pin.forwardKinematics(model, self.data, q1)
        #: unit axes u_i (3, 3) of the sliders in the world frame: A_ij(rho) = A_ij(0) + rho_i u_i
        self.guideway_axes = np.array([self.data.oMi[j].translation for j in slider_ids]) - at_zero
        self.guideway_axes /= np.linalg.norm(self.guideway_axes, axis=1)[:, None]
        pin.framesForwardKinematics(model, self.data, q0)
        self.b_local = np.array([model.frames[f].placement.translation for f in self.platform_frames])
        self.platform_housing = np.array([model.frames[f].placement.rotation for f in self.platform_frames])

    # -- construction ------------------------------------------------------
    @classmethod
    def from_params(cls, params: Params) -> Machine:
        """Generate the URDF and closures from ``params`` and load them."""
        return cls(params, urdf.urdf_text(params), urdf.closures_text(params))

    @classmethod
    def from_files(cls, params: Params, urdf_path: str | Path, closures_path: str | Path) -> Machine:
        """Load a URDF and its closures file written by :func:`verne_mb.model.urdf.write`."""
        return cls(params, Path(urdf_path).read_text(encoding="utf-8"), Path(closures_path).read_text(encoding="utf-8"))

    def _joint(self, name: str) -> int:
        jid = self.model.getJointId(name)
        if jid >= self.model.njoints:  # Pinocchio returns njoints for a missing name
            raise ModelBuildError(f"joint {name!r} is not in the URDF")
        return jid

    def _frame(self, name: str) -> int:
        fid = self.model.getFrameId(name)
        if fid >= self.model.nframes:
            raise ModelBuildError(f"frame {name!r} is not in the URDF")
        return fid

    # -- configuration helpers --------------------------------------------
    def with_rho(self, q: np.ndarray, rho_m: np.ndarray) -> np.ndarray:
        """Copy of ``q`` with the sliders set to ``rho_m`` (m)."""
        q = np.array(q, dtype=float)
        q[self.rho_q] = rho_m
        return q

    def rho(self, q: np.ndarray) -> np.ndarray:
        """Slider positions rho1..rho3 of ``q``, m."""
        return np.asarray(q)[self.rho_q]

    def platform_placement(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Platform origin P (m, world) and rotation matrix R (platform to world)."""
        x = np.asarray(q)[self.platform_q : self.platform_q + 7]
        R = pin.Quaternion(x[6], x[3], x[4], x[5]).normalized().toRotationMatrix()
        return x[:3].copy(), R

    def integrate(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``pin.integrate``: q moved by tangent step ``v`` (size nv)."""
        return pin.integrate(self.model, q, v)

    def difference(self, q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
        """``pin.difference``: the tangent step (size nv) from q1 to q2."""
        return pin.difference(self.model, q1, q2)

    def neutral(self) -> np.ndarray:
        """Neutral configuration: sliders at 0, universal joints at 0, platform at O."""
        return pin.neutral(self.model)

    def aim_rods(self, rho_m: np.ndarray, P_m: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Configurations q (..., nq) with the sliders, the platform and the rods placed.

        The sliders at ``rho_m`` (..., 3), the platform at
        origin ``P_m`` (..., 3) with rotation ``R`` (..., 3, 3), and every rod's
        universal joint aimed at its platform joint B_ij (rod tips then lie on
        the line A_ij B_ij; the closures hold exactly when every |B_ij - A_ij|
        equals the rod length). Returns q (..., nq). Metres, world frame.

        Rod direction u in the base housing frame is
        ``Ry(delta) Rx(beta) e_z = (sin d cos b, -sin b, cos d cos b)``
        (paper Eq. 10-11), so ``delta = atan2(u_x, u_z)``, ``beta = -asin(u_y)``.
        """
        rho_m, P_m, R = np.asarray(rho_m, float), np.asarray(P_m, float), np.asarray(R, float)
        batch = rho_m.shape[:-1]
        q = np.broadcast_to(self.neutral(), batch + (self.model.nq,)).copy()
        q[..., self.rho_q] = rho_m
        q[..., self.platform_q : self.platform_q + 3] = P_m
        q[..., self.platform_q + 3 : self.platform_q + 7] = quaternion_from_matrix(R)
        A = self.base_joints(rho_m)
        B = P_m[..., None, :] + np.einsum("...ij,kj->...ki", R, self.b_local)
        u = np.einsum("kji,...kj->...ki", self.base_housing, B - A)
        u /= np.linalg.norm(u, axis=-1)[..., None]
        q[..., self.universal_q[:, 0]] = np.arctan2(u[..., 0], u[..., 2])
        q[..., self.universal_q[:, 1]] = -np.arcsin(np.clip(u[..., 1], -1.0, 1.0))
        return q

    def base_joints(self, rho_m: np.ndarray) -> np.ndarray:
        """Base joint centres A_ij (..., 6, 3), m, world frame, with the sliders at ``rho_m`` (..., 3), m.

        ``A_ij(rho) = A_ij(0) + rho_i u_i`` (u_i: :attr:`guideway_axes`), read
        off the model, so a tilted guideway is followed.
        """
        rho_m = np.asarray(rho_m, float)
        return self.base_offset + rho_m[..., self.slider_of_rod, None] * self.guideway_axes[self.slider_of_rod]

    # -- closures ----------------------------------------------------------
    def _closures_at(self, q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """The stacked closure residual (18,), m, at ``q``: forward kinematics, then every closure (into ``out``)."""
        model, data = self.model, self.data
        pin.forwardKinematics(model, data, q)
        for c, cd in self._pairs:
            c.calc(model, data, cd)
        return np.concatenate([cd.constraint_position_error for cd in self.constraint_datas], out=out)

    def residual(self, q: np.ndarray) -> np.ndarray:
        """Closure residual (18,), m, at ``q`` (runs forward kinematics)."""
        r = self._closures_at(q)
        self.evaluated_q = q
        return r

    def residuals(self, Q: np.ndarray) -> np.ndarray:
        """Closure residuals (N, 18), m, of configurations ``Q`` (N, nq): :meth:`residual` of each row.

        Each row is evaluated as :meth:`residual` evaluates one (the same
        numbers, bit for bit), written straight into one array; the data then
        hold no named configuration.
        """
        Q = np.asarray(Q, dtype=float)
        out = np.empty((len(Q), 3 * len(self.constraint_datas)))
        for q, row in zip(Q, out):
            self._closures_at(q, row)
        self.evaluated_q = None
        return out

    def residual_and_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closure residual (18,) and its Jacobian d r / d v (18, nv) at ``q``."""
        model, data = self.model, self.data
        pin.computeJointJacobians(model, data, q)
        self.evaluated_q = q
        pairs = self._pairs
        for c, cd in pairs:
            c.calc(model, data, cd)
        r = np.concatenate([cd.constraint_position_error for _, cd in pairs])
        J = np.concatenate([c.jacobian(model, data, cd) for c, cd in pairs])
        return r, J

    def closure_errors(self, r: np.ndarray) -> np.ndarray:
        """Per-closure distance (6,), m, from a stacked residual.

        ``sqrt(sum of squares)`` per closure: what ``np.linalg.norm(..., axis=1)``
        computes, bit for bit, without its dispatch (this runs once per solved
        sample).
        """
        r3 = np.reshape(r, (-1, 3))
        return np.sqrt(np.add.reduce(r3 * r3, axis=1))

    def evaluate(self, q: np.ndarray, jacobian: bool = False) -> Configuration:
        """The :class:`Configuration` of ``q``: its closure residual (and Jacobian) evaluated now."""
        if jacobian:
            r, J = self.residual_and_jacobian(q)
            return Configuration(self, q, r, J)
        return Configuration(self, q, self.residual(q))

    def rod_endpoints(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Base joint centres A_ij and rod tips (6, 3), m, world frame, at ``q``.

        Evaluates the model at ``q`` unless its data already hold ``q``
        (:meth:`ensure_evaluated`).
        """
        self.ensure_evaluated(q)
        A = np.array([self.data.oMi[j].translation for j in self.base_joint_ids])
        tips = np.array([cd.oMc1.translation for cd in self.constraint_datas])
        return A, tips

    def ensure_evaluated(self, q: np.ndarray) -> None:
        """Make the data hold the frames of ``q`` (evaluate only if needed)."""
        if self.evaluated_q is not q:
            self.residual(q)

    def tip_rotations(self) -> np.ndarray:
        """Rotations (6, 3, 3) of the rod-tip frames (rod frame to world) at the last evaluated configuration.

        The closure residual of rod k is expressed in that frame: its world
        form is ``tip_rotations()[k] @ residual[3k:3k+3]`` = B_ij - rod tip (m).
        """
        return np.array([cd.oMc1.rotation for cd in self.constraint_datas])

    def rod_vectors(self) -> np.ndarray:
        """Rod vectors A_ij -> rod tip (6, 3), m, world frame, at the last evaluated configuration.

        The tip is B_ij once the closures hold.
        """
        return np.array([cd.oMc1.rotation @ l for cd, l in zip(self.constraint_datas, self._rod_local)])

    def rod_drops(self) -> np.ndarray:
        """z_B - z_A (6,), m, of every rod at the last evaluated configuration.

        Positive: the rod points down from its slider, z being down.
        """
        return np.array([cd.oMc1.rotation[2] @ l for cd, l in zip(self.constraint_datas, self._rod_local)])

    def frame_positions(self, q: np.ndarray, frames: list[int]) -> np.ndarray:
        """World positions (len(frames), 3), m, of the given frame ids at ``q``."""
        pin.framesForwardKinematics(self.model, self.data, q)
        return np.array([self.data.oMf[f].translation for f in frames])


@dataclass(frozen=True)
class Configuration:
    """A configuration ``q`` (m, rad) and the closure residual (and Jacobian) evaluated at it.

    What is read off the multibody data (the rod vectors) is that of ``q``
    by construction: the Machine's data hold one configuration at a time, so
    they are evaluated at ``q`` again when another was evaluated since (the
    same kind of evaluation, so the same numbers). Make one with
    :meth:`Machine.evaluate`.

    Attributes:
        machine: the model it was evaluated on.
        q: the configuration (size ``nq``).
        residual: closure residual (18,), m.
        jacobian: d residual / d v (18, nv), or None when not evaluated.
    """

    machine: Machine = field(repr=False, compare=False)
    q: np.ndarray
    residual: np.ndarray
    jacobian: np.ndarray | None = field(default=None, repr=False)

    def hold(self) -> Machine:
        """The Machine, its data holding ``q`` (evaluated again only if another configuration was since)."""
        m = self.machine
        if m.evaluated_q is not self.q:
            if self.jacobian is not None:
                m.residual_and_jacobian(self.q)
            else:
                m.residual(self.q)
        return m

    def with_jacobian(self) -> Configuration:
        """This configuration with its Jacobian (evaluated if missing)."""
        return self if self.jacobian is not None else self.machine.evaluate(self.q, jacobian=True)

    def closure_error_m(self) -> float:
        """Largest closure distance at ``q``, m."""
        return float(self.machine.closure_errors(self.residual).max())

    def rod_vectors(self) -> np.ndarray:
        """Rod vectors A_ij -> rod tip (6, 3), m, world frame, at ``q``."""
        return self.hold().rod_vectors()

    def platform_rotation(self) -> np.ndarray:
        """The platform's rotation matrix (platform to world) at ``q``."""
        return self.machine.platform_placement(self.q)[1]

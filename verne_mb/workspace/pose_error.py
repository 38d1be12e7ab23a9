"""What manufacturing errors do to the pose: the machine as built against the ideal machine.

At the same slider strokes the machine as built (the model file with its
``[deviations]``) and the ideal machine (the same file without them) put the
platform in different poses. Per sample:

* ``position_error_mm``: |P - P_ideal|, mm;
* ``position_error_homed_mm``: |(P - P_ideal) - (P_home - P_ideal,home)|, mm:
  the position error left after homing, which measures the machine at its
  home strokes and removes that constant offset;
* ``alpha_error_deg``: alpha - alpha_ideal, degrees;
* ``rot_y_deg``, ``rot_z_deg``: the platform's rotations about y and z,
  degrees (zero on the ideal machine, whose parallelograms block them: these
  are the parasitic rotations).

Both poses come from the multibody model (the ideal one seeded by its
closed form and checked by its closure residual, like every sample). Frames:
the machine's (z down); ``R = Rz(rot_z) Ry(rot_y) Rx(alpha)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from verne_mb.exceptions import ModelFileError
from verne_mb.kinematics import closure
from verne_mb.model.params import Params
from verne_mb.verdict.checker import Checker, solve_batch

#: Names of the per-sample error arrays, in the order of :meth:`PoseErrors.columns`.
COLUMNS = ("position_error_mm", "position_error_homed_mm", "alpha_error_deg", "rot_y_deg", "rot_z_deg")


@dataclass(frozen=True)
class PoseErrors:
    """Pose errors of N samples (NaN where either machine does not assemble).

    Attributes:
        position_mm: (N, 3) P - P_ideal, mm, world frame.
        homed_mm: (N, 3) the same after homing (the home strokes' error subtracted), mm.
        alpha_error_deg: (N,) alpha - alpha_ideal, degrees.
        rot_y_deg, rot_z_deg: (N,) the as-built platform's rotations about y and z, degrees.
        ideal_assembled: (N,) the ideal machine assembles at these strokes.
    """

    position_mm: np.ndarray
    homed_mm: np.ndarray
    alpha_error_deg: np.ndarray
    rot_y_deg: np.ndarray
    rot_z_deg: np.ndarray
    ideal_assembled: np.ndarray

    def columns(self) -> dict[str, np.ndarray]:
        """The per-sample arrays by name (:data:`COLUMNS`), for the sample files."""
        return {
            "position_error_mm": np.linalg.norm(self.position_mm, axis=1),
            "position_error_homed_mm": np.linalg.norm(self.homed_mm, axis=1),
            "alpha_error_deg": self.alpha_error_deg,
            "rot_y_deg": self.rot_y_deg,
            "rot_z_deg": self.rot_z_deg,
        }


class IdealReference:
    """The ideal machine of a model as built, solved at the strokes asked.

    Args:
        p: the model as built (``p.deviated``).

    Raises:
        ModelFileError: the home strokes do not assemble on one of the two machines.
    """

    def __init__(self, p: Params):
        self.params = p
        self.ideal_params = p.ideal()
        self.ideal = Checker(closure.build(self.ideal_params))
        self.built = Checker(closure.build(p))
        home = np.array([p.home_rho])
        built_home = solve_batch(self.built, home)
        ideal_home = solve_batch(self.ideal, home)
        if not (built_home.closed[0] and ideal_home.closed[0]):
            which = "the machine as built" if not built_home.closed[0] else "the ideal machine"
            raise ModelFileError("home.rho", f"the home strokes do not assemble on {which}", p.source)
        self.home_offset_mm = built_home.pose[0, :3] - ideal_home.pose[0, :3]

    def errors(self, rho_mm, pose) -> PoseErrors:
        """Pose errors at strokes ``rho_mm`` (N, 3) given the as-built poses (N, 6).

        Args:
            rho_mm: slider strokes, mm.
            pose: as-built poses x, y, z (mm), alpha, rot_y, rot_z (deg); NaN
                rows where the machine as built does not assemble.
        """
        rho = np.asarray(rho_mm, dtype=float).reshape(-1, 3)
        ideal = solve_batch(self.ideal, rho)
        return errors_between(pose, ideal.pose, ideal.closed, self.home_offset_mm)

    def error_of_pose(self, rho_mm, pose) -> dict[str, float | None]:
        """One sample's errors as the ``pose_error`` JSON object of ``fk`` and ``check``."""
        e = self.errors(np.asarray(rho_mm, dtype=float)[None], np.asarray(pose, dtype=float)[None])
        out: dict[str, float | None] = {}
        for name, values in e.columns().items():
            v = float(values[0])
            out[name] = v if np.isfinite(v) else None
        out["ideal_assembles"] = bool(e.ideal_assembled[0])
        return out


def errors_between(pose, ideal_pose, ideal_closed, home_offset_mm) -> PoseErrors:
    """Pose errors of N samples from the as-built and the ideal poses at the same strokes.

    Args:
        pose: as-built poses (N, 6): x, y, z (mm), alpha, rot_y, rot_z (deg); NaN rows where it does not assemble.
        ideal_pose: the ideal machine's poses (N, 6) at the same strokes.
        ideal_closed: (N,) the ideal machine assembles there (its other rows are ignored).
        home_offset_mm: P_home - P_ideal,home (3,), mm: the error removed by homing.
    """
    pose = np.asarray(pose, dtype=float).reshape(-1, 6)
    ideal_closed = np.asarray(ideal_closed, dtype=bool)
    ideal_pose = np.where(ideal_closed[:, None], np.asarray(ideal_pose, dtype=float).reshape(-1, 6), np.nan)
    d = pose[:, :3] - ideal_pose[:, :3]
    return PoseErrors(
        position_mm=d,
        homed_mm=d - np.asarray(home_offset_mm, dtype=float),
        alpha_error_deg=pose[:, 3] - ideal_pose[:, 3],
        rot_y_deg=pose[:, 4],
        rot_z_deg=pose[:, 5],
        ideal_assembled=ideal_closed,
    )


def summary(errors: PoseErrors, feasible: np.ndarray) -> dict:
    """The ``pose_error`` object of ``summary.json`` over the feasible samples.

    Args:
        errors: the pose errors of every sample.
        feasible: (N,) the samples to summarise (the feasible ones of the
            smallest tool length).

    Returns:
        ``max_position_error_mm``, ``p95_position_error_mm``,
        ``max_position_error_homed_mm``, ``max_abs_rot_y_deg``,
        ``max_abs_rot_z_deg``, ``max_abs_alpha_error_deg`` (None when no
        sample), and ``ideal_unassemblable``: how many feasible samples the
        ideal machine does not assemble (left out of the figures).
    """
    cols = errors.columns()
    both = feasible & errors.ideal_assembled
    out = {"samples": int(both.sum()), "ideal_unassemblable": int((feasible & ~errors.ideal_assembled).sum())}

    def stat(values, how) -> float | None:
        v = values[both]
        return float(how(v)) if len(v) else None

    out["max_position_error_mm"] = stat(cols["position_error_mm"], np.max)
    out["p95_position_error_mm"] = stat(cols["position_error_mm"], lambda v: np.percentile(v, 95))
    out["max_position_error_homed_mm"] = stat(cols["position_error_homed_mm"], np.max)
    out["max_abs_rot_y_deg"] = stat(np.abs(cols["rot_y_deg"]), np.max)
    out["max_abs_rot_z_deg"] = stat(np.abs(cols["rot_z_deg"]), np.max)
    out["max_abs_alpha_error_deg"] = stat(np.abs(cols["alpha_error_deg"]), np.max)
    return out

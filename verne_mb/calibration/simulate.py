"""Measurements of a known machine: what a laser tracker would report, for studies and tests.

Each row of a plan (commanded strokes, a target in the platform frame) is
solved on the true machine (its own model file, exact multibody model), the
target placed there, moved into the tracker frame
(:class:`verne_mb.calibration.measurement.Frame`) and given Gaussian noise of
``noise_mm`` (sigma of each coordinate).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from verne_mb.calibration import data, measurement
from verne_mb.calibration.measurement import Frame
from verne_mb.exceptions import InputError
from verne_mb.kinematics import closure
from verne_mb.model import params


def simulate(
    truth: params.Params,
    plan: data.Rows,
    *,
    noise_mm: float = 0.010,
    frame: Frame | None = None,
    seed: int = 0,
    stroke_error: Callable[[np.ndarray], np.ndarray] | None = None,
    machine=None,
) -> data.Rows:
    """The measurement rows of ``plan`` on the machine ``truth``.

    Args:
        truth: the true machine's model.
        plan: the plan rows (strokes mm, targets mm in the platform frame).
        noise_mm: sigma of each measured coordinate, mm (>= 0).
        frame: the tracker frame (default: the machine frame).
        seed: the noise's seed.
        stroke_error: an effect outside the model: maps the commanded strokes
            (N, 3), mm, to the strokes the sliders really take (a ball-screw
            error, say); default none.
        machine: the true machine already built (default: built from ``truth``).

    Raises:
        InputError: a stroke outside the stroke or where the true machine does
            not assemble (naming the plan's row and columns); a bad ``noise_mm``.
    """
    if not (math.isfinite(noise_mm) and noise_mm >= 0):
        raise InputError(f"expected a noise sigma >= 0 mm, got {noise_mm!r}", parameter="noise_mm", value=noise_mm)
    data.check_strokes(plan, truth.rho_min, truth.rho_max, "plan_csv")
    machine = machine if machine is not None else closure.build(truth)
    poses, index = plan.poses()
    actual = poses if stroke_error is None else np.asarray(stroke_error(poses), dtype=float)
    solved = measurement.solve_poses(machine, actual)
    failed = measurement.assembly_failures(solved)
    if failed:
        row = int(np.flatnonzero(index == failed[0])[0]) + 1
        raise InputError(
            f"{plan.source or '<plan>'}: row {row}, columns {','.join(data.STROKE_COLUMNS)}: the true machine does not "
            f"assemble at rho = {', '.join(f'{r:g}' for r in poses[failed[0]])} mm ({solved.status[failed[0]]})",
            parameter="plan_csv",
            value=[float(r) for r in poses[failed[0]]],
        )
    p = measurement.positions(solved, index, plan.target_mm)
    y = (frame or Frame.identity()).apply(p)
    y = y + np.random.default_rng(seed).standard_normal(y.shape) * noise_mm
    return data.Rows(plan.rho_mm.copy(), plan.target_mm.copy(), y, None)


def ball_screw_error(amplitude_mm: float, pitch_mm: float) -> Callable[[np.ndarray], np.ndarray]:
    """A periodic ball-screw error: each slider really at ``rho + amplitude sin(2 pi rho / pitch)``, mm."""

    def error(rho: np.ndarray) -> np.ndarray:
        return rho + amplitude_mm * np.sin(2.0 * math.pi * rho / pitch_mm)

    return error

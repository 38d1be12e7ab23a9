"""``verne-mb sensitivity``: d pose / d parameter for the 48 geometric parameters at fixed strokes."""

from __future__ import annotations

from verne_mb import ties
from verne_mb.cli.options import add_strokes
from verne_mb.cli.output import EXIT_NOT_COMPUTED, EXIT_OK, emit, load_machine, num


def add_arguments(parser) -> None:
    """The strokes RHO1 RHO2 RHO3 at which the pose is differentiated, mm."""
    add_strokes(parser)


def run(args) -> int:
    """``verne-mb sensitivity``: d pose / d parameter at fixed strokes, on the multibody model."""
    import numpy as np

    from verne_mb.kinematics import sensitivity
    from verne_mb.model.tolerances import PARAMETER_UNITS, PARAMETERS

    found = sensitivity.at_strokes(load_machine(args), (args.rho1, args.rho2, args.rho3))
    res, S, status = found.fk, found.matrix, found.status
    payload = {
        "status": status,
        "pose": res.pose.as_dict() if S is not None else None,
        "parameters": list(PARAMETERS),
        "outputs": list(sensitivity.OUTPUTS),
        "matrix": S.tolist() if S is not None else None,
    }
    lines = [f"status     {status}" + (f"  ({res.message})" if res.message else "")]
    if S is not None:
        P = res.pose
        lines.append(
            f"pose       x = {num(P.x_mm, '.3f')} mm   y = {num(P.y_mm, '.3f')} mm   z = {num(P.z_mm, '.3f')} mm   "
            f"alpha = {num(P.alpha_deg, '.4f')} deg   rot_y = {num(P.rot_y_deg, '.3g')} deg   "
            f"rot_z = {num(P.rot_z_deg, '.3g')} deg"
        )
        lines.append("largest sensitivities per output (output unit per mm, or per deg for guideways):")
        for row, output in zip(S, sensitivity.OUTPUTS):
            top = ties.ranked(np.abs(row), largest=True)[:4]  # symmetric parameters tie: by index
            terms = "   ".join(f"{PARAMETERS[k]} {num(row[k], '+.4g')} /{PARAMETER_UNITS[k]}" for k in top)
            lines.append(f"  {output:<10} {terms}")
        lines.append("(--json gives the full 6 x 48 matrix)")
    emit(args, payload, "\n".join(lines))
    return EXIT_OK if S is not None else EXIT_NOT_COMPUTED

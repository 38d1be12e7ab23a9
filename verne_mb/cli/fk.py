"""``verne-mb fk``: forward kinematics on the multibody model, sliders -> platform pose (mm, deg)."""

from __future__ import annotations

from verne_mb.cli.options import add_strokes
from verne_mb.cli.output import EXIT_NOT_COMPUTED, EXIT_OK, emit, load_machine, num, pose_error_lines, residual


def add_arguments(parser) -> None:
    """The three strokes RHO1 RHO2 RHO3, mm."""
    add_strokes(parser)


def run(args) -> int:
    """Run ``verne-mb fk``; returns the exit status."""
    from verne_mb.kinematics import closure

    machine = load_machine(args)
    res = closure.solve(machine, (args.rho1, args.rho2, args.rho3), sigma=True)
    payload = res.as_dict()
    error_lines: list[str] = []
    if res.ok:
        P = res.pose
        extra, error_lines = pose_error_lines(
            machine.params, res.rho_mm, [P.x_mm, P.y_mm, P.z_mm, P.alpha_deg, P.rot_y_deg, P.rot_z_deg]
        )
        payload.update(extra)
    lines = [f"status     {res.status}" + (f"  ({res.message})" if res.message else "")]
    if res.pose is not None and res.status not in ("out_of_stroke",):
        P = res.pose
        label = "P" if res.working_mode else "P (other mode)"
        lines += [
            f"{label:<10} x = {num(P.x_mm, '.6f')} mm   y = {num(P.y_mm, '.6f')} mm   z = {num(P.z_mm, '.6f')} mm",
            f"rotation   alpha = {num(P.alpha_deg, '.9f')} deg   rot_y = {num(P.rot_y_deg, '.3g')} deg   "
            f"rot_z = {num(P.rot_z_deg, '.3g')} deg",
            f"residual   {residual(res.residual_m)} after {res.iterations} iterations",
        ]
    lines += error_lines
    emit(args, payload, "\n".join(lines))
    return EXIT_OK if res.ok else EXIT_NOT_COMPUTED

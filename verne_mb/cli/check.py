"""``verne-mb check``: every constraint of one slider triple, named, with the joint margins and the closest pair."""

from __future__ import annotations

from verne_mb.cli.options import add_collisions, add_strokes, add_tool
from verne_mb.cli.output import EXIT_NOT_COMPUTED, EXIT_OK, emit, load_params, num, pose_error_lines


def add_arguments(parser) -> None:
    """The strokes, the tool length and the interference model."""
    add_strokes(parser)
    add_tool(parser)
    add_collisions(parser, help="interference model: coal shapes (default) or the paper's inequalities")


def run(args) -> int:
    """Run ``verne-mb check``; returns the exit status."""
    from verne_mb.kinematics import closure
    from verne_mb.verdict.checker import Checker
    from verne_mb.verdict.limits import JOINTS

    checker = Checker(closure.build(load_params(args)))
    v = checker.check((args.rho1, args.rho2, args.rho3), args.tool, args.collisions)
    payload = v.as_dict()
    error_lines: list[str] = []
    if v.computed:
        P = v.fk.pose
        extra, error_lines = pose_error_lines(
            checker.machine.params, v.fk.rho_mm, [P.x_mm, P.y_mm, P.z_mm, P.alpha_deg, P.rot_y_deg, P.rot_z_deg]
        )
        payload.update(extra)
    lines = [
        f"status      {v.fk.status}" + (f"  ({v.fk.message})" if v.fk.message else ""),
        f"feasible    {'yes' if v.feasible else 'no'}"
        + (f"   violations: {', '.join(v.violations)}" if v.violations else ""),
    ]
    if v.computed:
        P = v.fk.pose
        U = v.tool_tip_mm
        lines += [
            f"P           x = {num(P.x_mm, '.3f')}  y = {num(P.y_mm, '.3f')}  z = {num(P.z_mm, '.3f')} mm   "
            f"alpha = {num(P.alpha_deg, '.4f')} deg",
            f"tool tip    x = {num(U[0], '.3f')}  y = {num(U[1], '.3f')}  z = {num(U[2], '.3f')} mm   "
            f"(l_u = {num(args.tool, 'g')} mm)",
            "joint       delta deg   beta deg   margin deg",
        ]
        v_joints = zip(JOINTS, v.joints)
        lines += [f"{n:<10} {num(d, '10.3f')} {num(b, '10.3f')} {num(m, '12.3f')}" for n, (d, b, m) in v_joints]
        if args.collisions == "coal":
            lines.append(
                "collisions  "
                + (", ".join(f"{a}-{b}" for a, b in v.collisions) or "none")
                + (
                    f"   (closest: {v.closest_pair[0]}-{v.closest_pair[1]} at {num(v.min_distance_mm, '.2f')} mm)"
                    if v.closest_pair
                    else ""
                )
            )
        lines.append(
            f"margins     sigma_min = {num(v.sigma_min, '.3g')}   serial = {num(v.serial_margin_deg, '.2f')} deg"
        )
        lines += error_lines
    emit(args, payload, "\n".join(lines))
    return EXIT_OK if v.computed else EXIT_NOT_COMPUTED

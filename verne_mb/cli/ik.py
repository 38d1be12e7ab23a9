"""``verne-mb ik``: the strokes of a point P, checked by forward kinematics (the library decides)."""

from __future__ import annotations

from verne_mb.cli.options import add_tool, finite
from verne_mb.cli.output import EXIT_NOT_COMPUTED, EXIT_OK, emit, load_machine, num


def add_arguments(parser) -> None:
    """The point X Y Z of P, mm."""
    for name in ("X", "Y", "Z"):
        parser.add_argument(name.lower(), metavar=name, type=finite(name), help=f"P {name.lower()}, mm")
    add_tool(parser, "tool length l_u, mm: the point is the tool tip U = P + R (0, 0, l_p1 + l_u) (default 0: P)")
    parser.add_argument(
        "--frame",
        metavar="calibration.json",
        help="the point is in the tracker frame of this calibration (its tracker_from_machine)",
    )


def run(args) -> int:
    """``verne-mb ik``: the strokes of P, checked by forward kinematics on the multibody model.

    The answer and its status are the library's
    (:func:`verne_mb.kinematics.strokes.of_point`); this prints them.
    """
    from verne_mb.kinematics import strokes

    machine = load_machine(args)
    if args.tool or args.frame:
        return _compensated(args, machine)
    answer = strokes.of_point(machine, (args.x, args.y, args.z))
    if answer.rho_mm is None:
        payload = {"status": answer.status, "rho_mm": None, "alpha_deg": None, "message": answer.message}
        if answer.ik is not None:
            payload["iterations"] = answer.ik.iterations
        emit(args, payload, f"status     {answer.status}  ({answer.message})")
        return EXIT_NOT_COMPUTED
    rho = list(answer.rho_mm)
    payload = {"status": answer.status, "rho_mm": rho, "alpha_deg": answer.alpha_deg, "in_stroke": answer.in_stroke}
    res = answer.ik
    if res is not None:
        payload |= {"pose": res.pose.as_dict(), "residual_m": res.residual_m, "iterations": res.iterations}
    check = answer.check
    payload["multibody_status"] = check.status
    payload["multibody_error_mm"] = check.error_mm
    if answer.message is not None:
        payload["message"] = answer.message
    text = [
        f"status     {answer.status}" + (f"  ({answer.message})" if answer.message is not None else ""),
        "rho        "
        + "   ".join(f"rho{i + 1} = {num(r, '.6f' if abs(r) < 1e9 else '.6g')} mm" for i, r in enumerate(rho)),
    ]
    if res is None:
        text.append(f"alpha      {num(answer.alpha_deg, '.9f')} deg")
    else:
        pose = res.pose
        text.append(
            f"rotation   alpha = {num(pose.alpha_deg, '.9f')} deg   rot_y = {num(pose.rot_y_deg, '.6f')} deg   "
            f"rot_z = {num(pose.rot_z_deg, '.6f')} deg   (machine as built: the model's own inverse kinematics)"
        )
    if check.error_mm is not None:
        text.append(f"multibody  fk at these rho: {check.status}, P within {num(check.error_mm, '.2g')} mm")
    emit(args, payload, "\n".join(text))
    return EXIT_OK if answer.status == "ok" else EXIT_NOT_COMPUTED


def _compensated(args, machine) -> int:
    """``ik`` of the tool tip (``--tool``) and/or of a point in a calibration's tracker frame (``--frame``)."""
    import json
    from pathlib import Path

    import numpy as np

    from verne_mb.calibration.measurement import Frame
    from verne_mb.exceptions import InputError
    from verne_mb.kinematics import strokes

    point = np.array([args.x, args.y, args.z], dtype=float)
    if args.frame:
        try:
            T = json.loads(Path(args.frame).read_text(encoding="utf-8"))["tracker_from_machine"]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise InputError(f"cannot read tracker_from_machine from {args.frame}: {exc}", parameter="frame") from None
        point = Frame.from_matrix(T).inverse_apply(point[None])[0]
    d_pu = machine.params.l_p1 + args.tool
    answer = strokes.of_tool_tip(machine, point, d_pu)
    payload = {
        "status": answer.status,
        "rho_mm": None if answer.rho_mm is None else list(answer.rho_mm),
        "point_machine_mm": [float(v) for v in point],
        "tool_mm": float(args.tool),
        "multibody_error_mm": answer.error_mm,
    }
    if answer.ik.pose is not None:
        payload["alpha_deg"] = answer.ik.pose.alpha_deg
        payload["pose"] = answer.ik.pose.as_dict()
    if answer.message:
        payload["message"] = answer.message
    text = [f"status     {answer.status}" + (f"  ({answer.message})" if answer.message else "")]
    if answer.rho_mm is not None:
        text.append("rho        " + "   ".join(f"rho{i + 1} = {num(r, '.6f')} mm" for i, r in enumerate(answer.rho_mm)))
    text.append("point      machine frame " + ", ".join(f"{v:.6f}" for v in point) + f" mm   (tool {args.tool:g} mm)")
    emit(args, payload, "\n".join(text))
    return EXIT_OK if answer.status == "ok" else EXIT_NOT_COMPUTED

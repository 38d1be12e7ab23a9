"""``verne-mb ik``: the strokes of a point P, checked by forward kinematics (the library decides)."""

from __future__ import annotations

from verne_mb.cli.options import finite
from verne_mb.cli.output import EXIT_NOT_COMPUTED, EXIT_OK, emit, load_machine, num


def add_arguments(parser) -> None:
    """The point X Y Z of P, mm."""
    for name in ("X", "Y", "Z"):
        parser.add_argument(name.lower(), metavar=name, type=finite(name), help=f"P {name.lower()}, mm")


def run(args) -> int:
    """``verne-mb ik``: the strokes of P, checked by forward kinematics on the multibody model.

    The answer and its status are the library's
    (:func:`verne_mb.kinematics.strokes.of_point`); this prints them.
    """
    from verne_mb.kinematics import strokes

    machine = load_machine(args)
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

"""What every command shares once it has its arguments: the model, the output, the progress bars.

Millimetres and degrees in every output. ``--json`` prints one JSON object
(non-finite numbers as null) on stdout; text output prints solver noise as
zero (:data:`TEXT_NOISE_FLOOR`); progress goes to stderr.
"""

from __future__ import annotations

import json
import sys
import time

from verne_mb.files import json_safe

EXIT_OK, EXIT_NOT_COMPUTED, EXIT_BAD_INPUT = 0, 1, 2
#: The exit status when stdout's reader has gone (``| head``): 128 + SIGPIPE, as a shell reports it.
EXIT_BROKEN_PIPE = 141
#: The exit status of a run stopped by Ctrl-C: 128 + SIGINT.
EXIT_INTERRUPTED = 130


#: A value printed in text output with a magnitude below this (mm, deg, or a ratio of them) is noise and prints as
#: zero: 100 times the solver's noise at coordinates that are zero by symmetry (measured below 1e-11 mm and
#: 1e-12 deg), far below any real effect (a guideway tilted by 1e-6 deg). The JSON keeps every value unrounded.
TEXT_NOISE_FLOOR = 1e-9


def num(x: float, spec: str) -> str:
    """``x`` formatted by ``spec`` (e.g. ``".3f"``), noise printed as zero.

    A value below :data:`TEXT_NOISE_FLOOR`, or one that rounds to zero at that
    precision, prints as zero without a minus sign.
    """
    if abs(x) < TEXT_NOISE_FLOOR:
        x = 0.0
    text = format(x, spec)
    try:
        return format(0.0, spec) if float(text) == 0.0 else text
    except ValueError:  # not a plain number (a spec with a separator): as formatted
        return text


def residual(residual_m: float) -> str:
    """A closure residual (m) as text: below the solver's stopping tolerance it is noise, printed as a bound."""
    from verne_mb.kinematics import closure

    return f"< {closure.TOL_STOP:g} m" if residual_m < closure.TOL_STOP else f"{residual_m:.3g} m"


def emit(args, payload: dict, text: str) -> None:
    """Print ``payload`` as one JSON object with ``--json``, else ``text``."""
    if getattr(args, "json", False):
        sys.stdout.write(json.dumps(json_safe(payload), allow_nan=False) + "\n")
    else:
        sys.stdout.write(text.rstrip() + "\n")


def read_file(load, path, parameter: str):
    """``load(path)``, a bad file's :class:`ModelFileError` named by the option that gave it (``parameter``)."""
    from verne_mb.exceptions import InputError, ModelFileError

    try:
        return load(path)
    except ModelFileError as exc:
        raise InputError(str(exc), parameter=parameter, value=str(path)) from None


def load_params(args):
    """The model of ``--model`` (default: the nominal one), validated; a bad file is named by ``--model``."""
    from verne_mb.model import params

    return read_file(params.load, getattr(args, "model", None), "model")


def load_machine(args):
    """The multibody model of ``--model``, assembled at home."""
    from verne_mb.kinematics import closure

    return closure.build(load_params(args))


def pose_error_lines(p, rho, pose) -> tuple[dict, list[str]]:
    """On a machine as built: its pose error against the ideal machine at the same strokes.

    Returns the ``pose_error`` JSON object and the text lines (both empty on
    a model without ``[deviations]``).
    """
    if not getattr(p, "deviated", False):
        return {}, []
    from verne_mb.workspace.pose_error import IdealReference

    e = IdealReference(p).error_of_pose(rho, pose)
    if not e["ideal_assembles"]:
        return {"pose_error": e}, ["pose error  the ideal machine does not assemble at these strokes"]

    def fmt(key: str, unit: str) -> str:
        return f"{num(e[key], '.4g')} {unit}"

    return {"pose_error": e}, [
        f"pose error  |P - P_ideal| = {fmt('position_error_mm', 'mm')}   after homing "
        f"{fmt('position_error_homed_mm', 'mm')}   alpha - alpha_ideal = {fmt('alpha_error_deg', 'deg')}   "
        f"rot_y = {fmt('rot_y_deg', 'deg')}   rot_z = {fmt('rot_z_deg', 'deg')}   (against the ideal machine)"
    ]


def stage_notice(label: str):
    """A callback ``(stage name)`` that says on a terminal's stderr which stage a long command has reached."""
    start = time.perf_counter()

    def notice(name: str) -> None:
        if sys.stderr.isatty():
            sys.stderr.write(f"verne-mb {label}: {name} ({time.perf_counter() - start:.0f} s)\n")
            sys.stderr.flush()

    return notice


def progress_bar(label: str):
    """A progress callback ``(done, total)`` drawing a bar on stderr (tqdm).

    The callback's ``close()`` removes the bar (for a run that stops early).
    """
    from tqdm import tqdm

    bar = None

    def update(done: int, total: int) -> None:
        nonlocal bar
        if bar is None:
            bar = tqdm(total=total, initial=done, unit="chunk", desc=label, file=sys.stderr, disable=None, leave=False)
        else:
            bar.update(done - bar.n)
        if done >= total:
            bar.close()

    def close() -> None:
        if bar is not None:
            bar.close()

    update.close = close
    return update

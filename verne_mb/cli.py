"""The ``verne-mb`` command line (its contract: ``docs/cli.md``).

Millimetres and degrees at the command line and in every JSON output.
Exit status: 0 when the command did what it was asked, 1 when the pose could
not be computed (the JSON ``status`` says why), 2 for bad input, with a
one-line message naming the argument or key and no traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

from verne_mb.exceptions import InputError, VerneError

EXIT_OK, EXIT_NOT_COMPUTED, EXIT_BAD_INPUT = 0, 1, 2


#: What argparse must take for a negative number, not an option: -5, -.5,
#: -1e308, -inf, -nan (the last two are then refused as not finite).
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*(e[+-]?\d+)?|\.\d+(e[+-]?\d+)?|inf(inity)?|nan)$", re.IGNORECASE)
#: Largest distance (mm) between the point asked of ``ik`` and the multibody
#: pose at the strokes found, for ``ik`` to answer ``ok``.
IK_MATCH_TOL_MM = 1e-6


class _Parser(argparse.ArgumentParser):
    """argparse with a one-line error, exit status 2, and negative numbers as values."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message: str):  # noqa: D401 - argparse API
        """Print a one-line message naming the argument and exit with status 2."""
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")


def _finite(name: str, unit: str = "mm"):
    """An argparse type: a finite number (argparse names the argument itself).

    A tool length (``name == "--tool"``) is also held to
    [0, :data:`verne_mb.model.params.MAX_TOOL_LENGTH_MM`], so that every
    command taking ``--tool`` refuses the same lengths.
    """

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number in {unit}, got {text!r}") from None
        if not math.isfinite(value):
            raise argparse.ArgumentTypeError(f"expected a finite number in {unit}, got {text!r}")
        if name == "--tool":
            _check_tool_length(value)
        return value

    return parse


def _check_tool_length(value: float) -> None:
    from verne_mb.model.params import MAX_TOOL_LENGTH_MM

    if value < 0:
        raise argparse.ArgumentTypeError(f"a tool length cannot be negative, got {value:g} mm")
    if value > MAX_TOOL_LENGTH_MM:
        raise argparse.ArgumentTypeError(
            f"{value:g} mm is longer than any tool the machine could hold (at most {MAX_TOOL_LENGTH_MM:g} mm)"
        )


def _add_tool_lengths(parser: argparse.ArgumentParser) -> None:
    """The repeatable ``--tool MM`` of the commands that take several tool lengths."""
    parser.add_argument(
        "--tool",
        metavar="MM",
        type=_finite("--tool"),
        action="append",
        help="tool length l_u, mm; repeat for several (default: the model's tool_lengths)",
    )


def _build_parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--model",
        metavar="PATH",
        default=argparse.SUPPRESS,
        help="model file (default: the nominal VERNE model shipped with verne_mb)",
    )
    common.add_argument(
        "--json", action="store_true", default=argparse.SUPPRESS, help="print one JSON object on stdout"
    )
    common.add_argument(
        "--profile",
        metavar="FILE",
        default=argparse.SUPPRESS,
        help="write a cProfile of this process to FILE (python -m pstats FILE; forked workers not included)",
    )
    parser = _Parser(
        prog="verne-mb",
        parents=[common],
        description="Workspace verification of the VERNE parallel module on a Pinocchio multibody model (mm, degrees).",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    fk = sub.add_parser("fk", parents=[common], help="multibody forward kinematics: sliders -> pose")
    for i in (1, 2, 3):
        fk.add_argument(f"rho{i}", metavar=f"RHO{i}", type=_finite(f"RHO{i}"), help=f"slider {i}, mm")

    ik = sub.add_parser("ik", parents=[common], help="inverse kinematics of P in the working mode")
    for name in ("X", "Y", "Z"):
        ik.add_argument(name.lower(), metavar=name, type=_finite(name), help=f"P {name.lower()}, mm")

    check = sub.add_parser(
        "check", parents=[common], help="every constraint for one slider triple: stroke, assembly, joints, interference"
    )
    for i in (1, 2, 3):
        check.add_argument(f"rho{i}", metavar=f"RHO{i}", type=_finite(f"RHO{i}"), help=f"slider {i}, mm")
    check.add_argument(
        "--tool", metavar="MM", type=_finite("--tool"), default=0.0, help="tool length l_u, mm (default 0)"
    )
    check.add_argument(
        "--collisions",
        choices=("coal", "paper"),
        default="coal",
        help="interference model: coal shapes (default) or the paper's inequalities",
    )

    sample = sub.add_parser(
        "sample", parents=[common], help="forward sampling of the strokes: reachable set of P and the tool tip"
    )
    _add_tool_lengths(sample)
    grid = sample.add_mutually_exclusive_group()
    grid.add_argument(
        "--step",
        metavar="MM",
        type=_finite("--step"),
        help="regular grid of cell centres, cell size in mm (default 10)",
    )
    grid.add_argument("--samples", metavar="N", type=int, help="seeded uniform random samples")
    sample.add_argument("--seed", metavar="S", type=int, default=0, help="random seed (default 0)")
    sample.add_argument(
        "--collisions", choices=("coal", "paper"), default="coal", help="interference model (default coal)"
    )
    sample.add_argument(
        "--workers", metavar="N", type=int, default=None, help="worker processes (default: the number of cores)"
    )
    sample.add_argument(
        "--out",
        metavar="DIR",
        default="out/sample",
        help="output directory; rerunning on it resumes (default out/sample)",
    )
    sample.add_argument(
        "--ignore",
        metavar="NAME",
        action="append",
        default=[],
        help="leave a constraint out of feasibility (still counted); repeatable",
    )
    sample.add_argument("--chunk-size", metavar="N", type=int, default=4096, help="samples per chunk")
    sample.add_argument(
        "--voxel",
        metavar="MM",
        type=_finite("--voxel"),
        default=8.0,
        help="voxel size of the check volume estimate (default 8)",
    )

    geo = sub.add_parser(
        "geometric", parents=[common], help="the paper's geometric method (Steps 1-15): workspace volumes, f1/f2 files"
    )
    _add_tool_lengths(geo)
    geo.add_argument("--dz", metavar="MM", type=_finite("--dz"), default=5.0, help="z step, mm (default 5)")
    geo.add_argument(
        "--dalpha",
        metavar="DEG",
        type=_finite("--dalpha", "deg"),
        default=0.1,
        help="alpha step, degrees (default 0.1)",
    )
    geo.add_argument(
        "--dt", metavar="MM", type=_finite("--dt"), default=0.5, help="step along each half ellipse, mm (default 0.5)"
    )
    geo.add_argument(
        "--f2-step",
        metavar="MM",
        type=_finite("--f2-step"),
        default=10.0,
        help="x step of the f2 points, mm (default 10)",
    )
    geo.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    geo.add_argument("--out", metavar="DIR", default="out/geometric", help="output directory")

    snap = sub.add_parser(
        "snapshot", parents=[common], help="a meshcat scene of the machine (and workspace) saved as one HTML file"
    )
    snap.add_argument(
        "--rho",
        metavar=("R1", "R2", "R3"),
        nargs=3,
        type=_finite("--rho"),
        help="slider positions, mm (default: the home pose)",
    )
    snap.add_argument("--tool", metavar="MM", type=_finite("--tool"), default=0.0, help="tool length, mm")
    snap.add_argument("--workspace", metavar="DIR", help="a verne-mb sample output to show")
    snap.add_argument("--infeasible", action="store_true", help="also show infeasible sampled poses")
    snap.add_argument("--path", metavar="FILE", help="animate a path: rows of RHO1 RHO2 RHO3 (mm)")
    snap.add_argument("--tip-path", metavar="FILE", help="animate a path of tool-tip points: rows of X Y Z (mm)")
    snap.add_argument("--out", metavar="FILE.html", required=True, help="the HTML file to write")

    sw = sub.add_parser("sweep", parents=[common], help="design and tool-length sweeps on dask.distributed")
    sw.add_argument(
        "--param",
        metavar="KEY=V1,V2,...",
        action="append",
        required=True,
        help="a model-file key and its values (mm, deg); repeat for a cartesian product",
    )
    _add_tool_lengths(sw)
    sw_grid = sw.add_mutually_exclusive_group()
    sw_grid.add_argument("--step", metavar="MM", type=_finite("--step"), help="grid of cell centres, mm")
    sw_grid.add_argument("--samples", metavar="N", type=int, help="seeded random samples (default 100000)")
    sw.add_argument("--seed", metavar="S", type=int, default=0)
    sw.add_argument("--collisions", choices=("coal", "paper"), default="coal")
    sw.add_argument("--scheduler", metavar="ADDRESS", help="an existing dask scheduler (default: a LocalCluster)")
    sw.add_argument("--workers", metavar="N", type=int, default=None, help="LocalCluster workers (default: cores)")
    sw.add_argument("--chunk-size", metavar="N", type=int, default=4096)
    sw.add_argument("--out", metavar="DIR", required=True, help="output directory (resumable)")

    cmp_ = sub.add_parser(
        "compare", parents=[common], help="forward sampling against the geometric method: counts, IoU, causes"
    )
    _add_tool_lengths(cmp_)
    cmp_.add_argument(
        "--collisions",
        choices=("coal", "paper"),
        default="coal",
        help="interference model of the forward sampling (default coal)",
    )
    cmp_.add_argument(
        "--step",
        metavar="MM",
        type=_finite("--step"),
        default=20.0,
        help="grid step of the forward sampling, mm (default 20)",
    )
    cmp_.add_argument(
        "--workers", metavar="N", type=int, default=None, help="worker processes of the sampling and the comparison"
    )
    cmp_.add_argument("--out", metavar="DIR", default="out/compare", help="output directory")

    rep = sub.add_parser(
        "report", parents=[common], help="the main job: sampling, geometric method, comparison, one HTML report"
    )
    rep.add_argument("--out", metavar="DIR", default="out/report", help="report directory (default out/report)")
    rep.add_argument(
        "--step",
        metavar="MM",
        type=_finite("--step"),
        default=20.0,
        help="grid step of the forward sampling, mm (default 20; finer is slower)",
    )
    _add_tool_lengths(rep)
    rep.add_argument("--workers", metavar="N", type=int, default=None, help="worker processes (default: the cores)")
    rep.add_argument(
        "--cache",
        metavar="DIR",
        default=None,
        help="folder of the stages' results, reused by a rerun with the same inputs (default <out>/.cache)",
    )
    rep.add_argument(
        "--tolerances",
        metavar="FILE",
        default=None,
        help="tolerance file of the manufacturing-tolerances section (default models/tolerances.toml)",
    )

    sens = sub.add_parser(
        "sensitivity",
        parents=[common],
        help="first-order sensitivity of the pose to the 48 geometric parameters at fixed strokes",
    )
    for i in (1, 2, 3):
        sens.add_argument(f"rho{i}", metavar=f"RHO{i}", type=_finite(f"RHO{i}"), help=f"slider {i}, mm")

    tol = sub.add_parser(
        "tolerance",
        parents=[common],
        help="manufacturing tolerances: linear study over the workspace, worst case, synthesis, exact Monte Carlo",
    )
    tol.add_argument("--tolerances", metavar="FILE", help="tolerance file (default: models/tolerances.toml)")
    tol.add_argument("--machines", metavar="N", type=int, default=100, help="machines drawn (default 100)")
    tol_grid = tol.add_mutually_exclusive_group()
    tol_grid.add_argument("--step", metavar="MM", type=_finite("--step"), help="grid of cell centres, mm")
    tol_grid.add_argument("--samples", metavar="M", type=int, help="seeded random samples (default 100000)")
    tol.add_argument("--seed", metavar="S", type=int, default=0, help="seed of the draws and the samples")
    tol.add_argument("--collisions", choices=("coal", "paper"), default="paper", help="interference model")
    tol.add_argument(
        "--target",
        metavar="QUANTITY=VALUE",
        action="append",
        help="synthesis target (position_mm, alpha_deg, rot_y_deg, rot_z_deg); default 0.05 mm, 0.01 deg",
    )
    tol.add_argument(
        "--verify-machines", metavar="N", type=int, default=20, help="machines drawn from the synthesised bounds"
    )
    tol.add_argument("--scheduler", metavar="ADDRESS", help="an existing dask scheduler (default: a LocalCluster)")
    tol.add_argument("--workers", metavar="N", type=int, default=None, help="LocalCluster workers (default: cores)")
    tol.add_argument("--chunk-size", metavar="N", type=int, default=4096)
    tol.add_argument("--out", metavar="DIR", default="out/tolerance", help="output directory (resumable)")

    build = sub.add_parser(
        "build-model", parents=[common], help="generate the URDF, closures and MuJoCo model from the model file"
    )
    build.add_argument(
        "--out",
        metavar="DIR",
        default=None,
        help="directory for <model>.urdf, <model>.closures.toml and <model>.xml (default: beside the model file)",
    )
    build.add_argument(
        "--check",
        action="store_true",
        help="only compare the files on disk with what would be generated (exit 1 if stale)",
    )
    return parser


def _json_safe(obj):
    """``obj`` with every non-finite float replaced by None (JSON null)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    return obj


def _num(x: float, spec: str) -> str:
    """``x`` formatted by ``spec`` (e.g. ``".3f"``), a value that rounds to zero without a minus sign."""
    text = format(x, spec)
    try:
        return format(0.0, spec) if float(text) == 0.0 else text
    except ValueError:  # not a plain number (a spec with a separator): as formatted
        return text


def _emit(args, payload: dict, text: str) -> None:
    if getattr(args, "json", False):
        sys.stdout.write(json.dumps(_json_safe(payload), allow_nan=False) + "\n")
    else:
        sys.stdout.write(text.rstrip() + "\n")


def _load_params(args):
    from verne_mb.model import params

    return params.load(getattr(args, "model", None))


def _load_machine(args):
    from verne_mb.kinematics import closure

    return closure.build(_load_params(args))


def _pose_error(p, rho, pose) -> tuple[dict, list[str]]:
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
        return f"{_num(e[key], '.4g')} {unit}"

    return {"pose_error": e}, [
        f"pose error  |P - P_ideal| = {fmt('position_error_mm', 'mm')}   after homing "
        f"{fmt('position_error_homed_mm', 'mm')}   alpha - alpha_ideal = {fmt('alpha_error_deg', 'deg')}   "
        f"rot_y = {fmt('rot_y_deg', 'deg')}   rot_z = {fmt('rot_z_deg', 'deg')}   (against the ideal machine)"
    ]


def _cmd_fk(args) -> int:
    from verne_mb.kinematics import closure

    machine = _load_machine(args)
    res = closure.solve(machine, (args.rho1, args.rho2, args.rho3), sigma=True)
    payload = res.as_dict()
    error_lines: list[str] = []
    if res.ok:
        P = res.pose
        extra, error_lines = _pose_error(
            machine.params, res.rho_mm, [P.x_mm, P.y_mm, P.z_mm, P.alpha_deg, P.rot_y_deg, P.rot_z_deg]
        )
        payload.update(extra)
    lines = [f"status     {res.status}" + (f"  ({res.message})" if res.message else "")]
    if res.pose is not None and res.status not in ("out_of_stroke",):
        P = res.pose
        label = "P" if res.working_mode else "P (other mode)"
        lines += [
            f"{label:<10} x = {_num(P.x_mm, '.6f')} mm   y = {_num(P.y_mm, '.6f')} mm   z = {_num(P.z_mm, '.6f')} mm",
            f"rotation   alpha = {_num(P.alpha_deg, '.9f')} deg   rot_y = {_num(P.rot_y_deg, '.3g')} deg   "
            f"rot_z = {_num(P.rot_z_deg, '.3g')} deg",
            f"residual   {res.residual_m:.3g} m after {res.iterations} iterations",
        ]
    lines += error_lines
    _emit(args, payload, "\n".join(lines))
    return EXIT_OK if res.ok else EXIT_NOT_COMPUTED


def _cmd_sensitivity(args) -> int:
    """``verne-mb sensitivity``: d pose / d parameter at fixed strokes, on the multibody model."""
    import numpy as np

    from verne_mb.kinematics import closure, sensitivity
    from verne_mb.model.tolerances import PARAMETER_UNITS, PARAMETERS

    machine = _load_machine(args)
    res = closure.solve(machine, (args.rho1, args.rho2, args.rho3), sigma=True)
    S = sensitivity.of_configurations(machine, res.q[None])[0] if res.ok else None
    if S is not None and not np.all(np.isfinite(S)):
        res.status, S = "singular", None
    payload = {
        "status": res.status,
        "pose": res.pose.as_dict() if S is not None else None,
        "parameters": list(PARAMETERS),
        "outputs": list(sensitivity.OUTPUTS),
        "matrix": S.tolist() if S is not None else None,
    }
    lines = [f"status     {res.status}" + (f"  ({res.message})" if res.message else "")]
    if S is not None:
        P = res.pose
        lines.append(
            f"pose       x = {_num(P.x_mm, '.3f')} mm   y = {_num(P.y_mm, '.3f')} mm   z = {_num(P.z_mm, '.3f')} mm   "
            f"alpha = {_num(P.alpha_deg, '.4f')} deg   rot_y = {_num(P.rot_y_deg, '.3g')} deg   "
            f"rot_z = {_num(P.rot_z_deg, '.3g')} deg"
        )
        lines.append("largest sensitivities per output (output unit per mm, or per deg for guideways):")
        for row, output in zip(S, sensitivity.OUTPUTS):
            top = np.argsort(-np.abs(row))[:4]
            terms = "   ".join(f"{PARAMETERS[k]} {_num(row[k], '+.4g')} /{PARAMETER_UNITS[k]}" for k in top)
            lines.append(f"  {output:<10} {terms}")
        lines.append("(--json gives the full 6 x 48 matrix)")
    _emit(args, payload, "\n".join(lines))
    return EXIT_OK if S is not None else EXIT_NOT_COMPUTED


def _forward_check(machine, rho, target_mm, payload: dict):
    """Forward kinematics of ``ik``'s strokes on the multibody model, walked from home: the point back?

    Writes ``multibody_status`` and ``multibody_error_mm`` (|P - target|, mm; None where the
    strokes do not assemble in the working mode, beyond the stroke by more than the solver's
    margin included) into ``payload``; returns the forward solve and that error.
    """
    import numpy as np

    from verne_mb.kinematics import closure

    check = closure.solve(machine, rho, check_stroke=False)
    err = None
    if check.pose is not None and check.residual_m <= closure.TOL and check.working_mode:
        P = check.pose
        err = float(np.linalg.norm(np.array([P.x_mm, P.y_mm, P.z_mm]) - np.asarray(target_mm, dtype=float)))
    payload["multibody_status"] = check.status
    payload["multibody_error_mm"] = err
    return check, err


def _cmd_ik(args) -> int:
    """``verne-mb ik``: the strokes of P, checked by forward kinematics on the multibody model.

    On the ideal machine the paper's closed form gives the strokes; on a
    machine as built (a non-zero ``[deviations]`` table) the model's own
    inverse kinematics does (:func:`_ik_as_built`). Statuses (docs/cli.md):
    ``ok``; ``unreachable`` (no working-mode pose); ``out_of_stroke`` (a
    pose, but strokes outside [rho_min, rho_max]); ``multibody_mismatch``
    (forward kinematics of the multibody model at those strokes, walked from
    home, does not put P at the point, or does not assemble in the working
    mode); ``not_converged`` (as built only: the inverse solve failed).
    """
    from verne_mb.kinematics import analytic

    machine = _load_machine(args)
    p = machine.params
    if p.deviated:
        return _ik_as_built(args, machine)
    rho, alpha_deg, valid = analytic.ik(args.x, args.y, args.z, p)
    if not bool(valid):
        payload = {
            "status": "unreachable",
            "rho_mm": None,
            "alpha_deg": None,
            "message": "no working-mode solution (rods pointing down, cos(alpha) > r1/R1)",
        }
        _emit(args, payload, f"status     unreachable  ({payload['message']})")
        return EXIT_NOT_COMPUTED
    rho = [float(r) for r in rho]
    in_stroke = all(p.rho_min <= r <= p.rho_max for r in rho)
    payload = {"status": "ok", "rho_mm": rho, "alpha_deg": float(alpha_deg), "in_stroke": in_stroke}
    # the closed form is checked on the multibody model: assemble at rho
    # (within the solver's margin of the stroke; beyond it, not solved)
    check, err = _forward_check(machine, rho, (args.x, args.y, args.z), payload)
    if not in_stroke:
        bad = [f"rho{i + 1} = {r:g}" for i, r in enumerate(rho) if not p.rho_min <= r <= p.rho_max]
        payload["status"] = "out_of_stroke"
        payload["message"] = f"the pose needs {', '.join(bad)} mm, outside the stroke [{p.rho_min:g}, {p.rho_max:g}] mm"
    elif err is None or err > IK_MATCH_TOL_MM:
        payload["status"] = "multibody_mismatch"
        payload["message"] = "the multibody model at these strokes puts P " + (
            f"{err:.3g} mm away"
            if err is not None
            else f"nowhere in the working mode ({check.status}: {check.message})"
        )
    status = payload["status"]
    text = [
        f"status     {status}" + (f"  ({payload['message']})" if "message" in payload else ""),
        "rho        "
        + "   ".join(f"rho{i + 1} = {_num(r, '.6f' if abs(r) < 1e9 else '.6g')} mm" for i, r in enumerate(rho)),
        f"alpha      {_num(payload['alpha_deg'], '.9f')} deg",
    ]
    if err is not None:
        text.append(f"multibody  fk at these rho: {check.status}, P within {err:.2g} mm")
    _emit(args, payload, "\n".join(text))
    return EXIT_OK if status == "ok" else EXIT_NOT_COMPUTED


def _ik_as_built(args, machine) -> int:
    """``verne-mb ik`` on a machine as built: :func:`verne_mb.kinematics.inverse.solve`, then the fk check."""
    from verne_mb.kinematics import inverse

    res = inverse.solve(machine, (args.x, args.y, args.z))
    if not res.solved:
        payload = {
            "status": res.status,
            "rho_mm": None,
            "alpha_deg": None,
            "message": res.message,
            "iterations": res.iterations,
        }
        _emit(args, payload, f"status     {res.status}  ({res.message})")
        return EXIT_NOT_COMPUTED
    rho = list(res.rho_mm)
    payload = {
        "status": res.status,
        "rho_mm": rho,
        "alpha_deg": res.pose.alpha_deg,
        "in_stroke": res.status == "ok",
        "pose": res.pose.as_dict(),
        "residual_m": res.residual_m,
        "iterations": res.iterations,
    }
    # the multibody forward kinematics at these strokes, walked from home,
    # must give the point back (it assembles on the home pose's branch)
    check, err = _forward_check(machine, rho, (args.x, args.y, args.z), payload)
    if res.status != "ok":
        payload["message"] = res.message
    elif err is None or err > IK_MATCH_TOL_MM:
        payload["status"] = "multibody_mismatch"
        payload["message"] = "forward kinematics from home at these strokes puts P " + (
            f"{err:.3g} mm away"
            if err is not None
            else f"nowhere in the working mode ({check.status}: {check.message})"
        )
    status = payload["status"]
    pose = res.pose
    text = [
        f"status     {status}" + (f"  ({payload['message']})" if "message" in payload else ""),
        "rho        "
        + "   ".join(f"rho{i + 1} = {_num(r, '.6f' if abs(r) < 1e9 else '.6g')} mm" for i, r in enumerate(rho)),
        f"rotation   alpha = {_num(pose.alpha_deg, '.9f')} deg   rot_y = {_num(pose.rot_y_deg, '.6f')} deg   "
        f"rot_z = {_num(pose.rot_z_deg, '.6f')} deg   (machine as built: the model's own inverse kinematics)",
    ]
    if err is not None:
        text.append(f"multibody  fk at these rho: {check.status}, P within {err:.2g} mm")
    _emit(args, payload, "\n".join(text))
    return EXIT_OK if status == "ok" else EXIT_NOT_COMPUTED


def _cmd_check(args) -> int:
    from verne_mb.kinematics import closure
    from verne_mb.verdict.checker import Checker
    from verne_mb.verdict.limits import JOINTS

    checker = Checker(closure.build(_load_params(args)))
    v = checker.check((args.rho1, args.rho2, args.rho3), args.tool, args.collisions)
    payload = v.as_dict()
    error_lines: list[str] = []
    if v.computed:
        P = v.fk.pose
        extra, error_lines = _pose_error(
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
            f"P           x = {_num(P.x_mm, '.3f')}  y = {_num(P.y_mm, '.3f')}  z = {_num(P.z_mm, '.3f')} mm   "
            f"alpha = {_num(P.alpha_deg, '.4f')} deg",
            f"tool tip    x = {_num(U[0], '.3f')}  y = {_num(U[1], '.3f')}  z = {_num(U[2], '.3f')} mm   "
            f"(l_u = {_num(args.tool, 'g')} mm)",
            "joint       delta deg   beta deg   margin deg",
        ]
        v_joints = zip(JOINTS, v.joints)
        lines += [f"{n:<10} {_num(d, '10.3f')} {_num(b, '10.3f')} {_num(m, '12.3f')}" for n, (d, b, m) in v_joints]
        if args.collisions == "coal":
            lines.append(
                "collisions  "
                + (", ".join(f"{a}-{b}" for a, b in v.collisions) or "none")
                + (
                    f"   (closest: {v.closest_pair[0]}-{v.closest_pair[1]} at {_num(v.min_distance_mm, '.2f')} mm)"
                    if v.closest_pair
                    else ""
                )
            )
        lines.append(
            f"margins     sigma_min = {_num(v.sigma_min, '.3g')}   serial = {_num(v.serial_margin_deg, '.2f')} deg"
        )
        lines += error_lines
    _emit(args, payload, "\n".join(lines))
    return EXIT_OK if v.computed else EXIT_NOT_COMPUTED


def _progress_bar(label: str):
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


def _cmd_sample(args) -> int:
    from verne_mb.workspace import sampling

    p = _load_params(args)
    tools = tuple(args.tool) if args.tool else p.tool_lengths
    step = args.step if args.step is not None or args.samples is not None else 10.0
    plan = sampling.Plan.make(p, step_mm=step, samples=args.samples, seed=args.seed, chunk_size=args.chunk_size)
    progress = _progress_bar("sampling")
    try:
        summary = sampling.run(
            p,
            plan,
            tools,
            args.collisions,
            args.out,
            workers=args.workers,
            ignore=tuple(args.ignore),
            voxel_mm=args.voxel,
            progress=progress,
        )
    except KeyboardInterrupt:
        progress.close()
        sys.stderr.write(
            f"verne-mb: interrupted; the finished chunks are kept in {args.out}: rerun the same command to resume\n"
        )
        return 130
    lines = [
        f"{summary['samples']} samples ({plan.mode}), {args.collisions} interference model, "
        f"{summary['elapsed_s']:.1f} s"
        + (f", {summary['samples_per_s']:.0f} samples/s" if summary["samples_per_s"] else ""),
        "tool mm  point  volume m3   stderr m3   voxel m3   feasible",
    ]
    for r in summary["results"]:
        lines.append(
            f"{_num(r['tool_mm'], '7g')}  {r['point']:>5}  {_num(r['volume_m3'], '.5f')}   "
            f"{_num(r['volume_stderr_m3'], '.5f')}     {_num(r['volume_voxel_m3'], '.5f')}    {r['feasible_samples']}"
        )
    st = summary["statuses"]
    why = ", ".join(f"{k} {v}" for k, v in st["unassemblable_by_reason"].items() if v)
    lines.append(
        "statuses: " + ", ".join(f"{k} {v}" for k, v in st.items() if isinstance(v, int)) + (f" ({why})" if why else "")
    )
    if "pose_error" in summary:
        lines += _pose_error_summary(summary, args.out, sampling)
    lines.append(f"written to {args.out}/summary.json")
    _emit(args, summary, "\n".join(lines))
    return EXIT_OK


def _pose_error_summary(summary: dict, out: str, sampling) -> list[str]:
    """On a machine as built: the pose-error lines of ``sample`` and its map figure (``pose_error.png``)."""
    import numpy as np

    from verne_mb.report import figures
    from verne_mb.workspace import pose_error

    e = summary["pose_error"]
    t = f"{e['tool_mm']:g}"
    data = np.load(Path(out) / f"feasible_tool{t}mm.npz")
    figures.pose_error_figure(data["pose"], {k: data[k] for k in pose_error.COLUMNS}, Path(out) / "pose_error.png")

    def fmt(key: str, unit: str) -> str:
        return "-" if e[key] is None else f"{e[key]:.4g} {unit}"

    return [
        f"pose error (machine as built against the ideal machine, tool {t} mm, {e['samples']} samples): "
        f"max |dP| {fmt('max_position_error_mm', 'mm')} (p95 {fmt('p95_position_error_mm', 'mm')}, "
        f"after homing {fmt('max_position_error_homed_mm', 'mm')}), max |rot_y| {fmt('max_abs_rot_y_deg', 'deg')}, "
        f"max |rot_z| {fmt('max_abs_rot_z_deg', 'deg')}, max |d alpha| {fmt('max_abs_alpha_error_deg', 'deg')}; "
        f"{e['ideal_unassemblable']} feasible samples where the ideal machine does not assemble",
        f"map of the pose errors: {out}/pose_error.png",
    ]


def _cmd_geometric(args) -> int:
    from verne_mb.geometric import method as geometric

    p = _load_params(args)
    tools = tuple(args.tool) if args.tool else p.tool_lengths
    summary = geometric.run(
        p,
        tools,
        args.out,
        dz=args.dz,
        dalpha_deg=args.dalpha,
        dt_mm=args.dt,
        f2_dx_mm=args.f2_step,
        figures=not args.no_figures,
    )
    steps = summary["steps"]
    # the scan divides each range into equal cells (midpoint rule), so a step is rounded down to tile it
    dz_note = f" ({args.dz:g} mm asked, rounded down to tile the z range)"
    dz_note = "" if math.isclose(steps["dz_mm"], args.dz) else dz_note
    n_alpha = round(2 * summary["alpha1_deg"] / steps["dalpha_deg"])
    dalpha_note = (
        ""
        if math.isclose(steps["dalpha_deg"], args.dalpha)
        else f" ({args.dalpha:g} deg asked, rounded down so that {n_alpha} equal cells tile "
        f"(-alpha1, alpha1), alpha1 = {_num(summary['alpha1_deg'], '.4f')} deg)"
    )
    lines = [
        f"geometric method: dz = {_num(steps['dz_mm'], '.6g')} mm{dz_note}, "
        f"dalpha = {_num(steps['dalpha_deg'], '.6g')} deg{dalpha_note}, {_num(summary['elapsed_s'], '.1f')} s",
        "tool mm  point  volume m3",
    ]
    lines += [f"{_num(r['tool_mm'], '7g')}  {r['point']:>5}  {_num(r['volume_m3'], '.5f')}" for r in summary["results"]]
    lines.append(f"written to {args.out}/summary.json (f1, f2 files and figures beside it)")
    _emit(args, summary, "\n".join(lines))
    return EXIT_OK


def _read_rows(path: str, option: str):
    import numpy as np

    try:
        rows = np.loadtxt(path, delimiter="," if path.endswith(".csv") else None, ndmin=2)
    except (OSError, ValueError) as exc:
        raise InputError(f"{option}: cannot read {path}: {exc}") from None
    if rows.shape[1] != 3 or len(rows) < 2:
        raise InputError(f"{option}: expected at least two rows of three numbers in {path}")
    return rows


def _cmd_snapshot(args) -> int:
    import numpy as np

    from verne_mb.kinematics import closure
    from verne_mb.report import analysis, viewer
    from verne_mb.verdict.checker import Checker

    if args.workspace and not (Path(args.workspace) / "summary.json").is_file():
        raise InputError(f"--workspace: {args.workspace} holds no verne-mb sample output (summary.json)")
    p = _load_params(args)
    checker = Checker(closure.build(p))
    path = None
    if args.path:
        path = _read_rows(args.path, "--path")
    elif args.tip_path:
        path = analysis.strokes_of_tool_tips(
            checker.machine, _read_rows(args.tip_path, "--tip-path"), p.l_p1 + args.tool
        )
        if np.isnan(path).any():
            bad = int(np.flatnonzero(np.isnan(path).any(axis=1))[0])
            raise InputError(f"--tip-path: row {bad + 1} is out of reach")
    try:
        snap = viewer.snapshot(checker, args.rho, args.tool, args.workspace, path, args.out, infeasible=args.infeasible)
    except ValueError as exc:
        sys.stderr.write(f"verne-mb: {exc}\n")
        return EXIT_NOT_COMPUTED
    v = snap.verdict
    payload = {
        "status": v.fk.status,
        "out": args.out,
        "feasible": v.feasible,
        "violations": v.violations,
        "collisions": [list(c) for c in v.collisions],
    }
    _emit(
        args,
        payload,
        f"wrote {args.out}  (pose {v.fk.status}, "
        f"{'feasible' if v.feasible else 'violations: ' + ', '.join(v.violations)})",
    )
    return EXIT_OK


def _cmd_sweep(args) -> int:
    from verne_mb.workspace import sampling, sweep

    p = _load_params(args)
    swept = [sweep.parse_param(t) for t in args.param]
    if len({k for k, _ in swept}) != len(swept):
        raise InputError("--param: a key is given twice")
    tools = tuple(args.tool) if args.tool else p.tool_lengths
    samples = args.samples if args.samples is not None or args.step is not None else 100_000
    plan = sampling.Plan.make(p, step_mm=args.step, samples=samples, seed=args.seed, chunk_size=args.chunk_size)
    result = sweep.run(
        p,
        swept,
        plan,
        tools,
        args.collisions,
        args.out,
        scheduler=args.scheduler,
        n_workers=args.workers,
        progress=_progress_bar("sweep"),
    )
    plot = sweep.plot_sensitivity(result, Path(args.out) / "sensitivity.png") if result["sensitivity"] else None
    lines = []
    for v in result["variants"]:
        tag = ", ".join(f"{k} = {x:g}" for k, x in v["params"].items())
        if not v["valid"]:
            lines.append(f"{tag}: invalid ({v['error']})")
            continue
        vols = "  ".join(f"{r['point']}@{r['tool_mm']:g}: {r['volume_m3']:.5f}" for r in v["results"])
        lines.append(f"{tag}: {vols}")
    for k, s in result["sensitivity"].items():
        lines.append(
            f"d V / d {k}: "
            + "  ".join(f"{x['point']}@{x['tool_mm']:g}: {x['dV_dkey_m3_per_unit']:.3e}" for x in s["slopes"])
        )
    lines.append(f"written to {Path(args.out) / 'sweep.json'}" + (f" and {plot}" if plot else ""))
    _emit(args, result, "\n".join(lines))
    return EXIT_OK


def _parse_targets(texts) -> dict | None:
    """``--target QUANTITY=VALUE`` options as a dict (None: the defaults)."""
    if not texts:
        return None
    out = {}
    for text in texts:
        key, sep, value = text.partition("=")
        key = key.strip()
        if key in out:
            raise InputError(f"--target: {key} is given twice")
        try:
            out[key] = float(value) if sep else None
        except ValueError:
            raise InputError(f"--target: expected QUANTITY=VALUE, got {text!r}") from None
        if out[key] is None:
            raise InputError(f"--target: expected QUANTITY=VALUE, got {text!r}")
    return out


def _cmd_tolerance(args) -> int:
    """``verne-mb tolerance``: the tolerance study, written to ``--out``."""
    from verne_mb.model import tolerances
    from verne_mb.tolerance import study
    from verne_mb.workspace import sampling

    p = _load_params(args)
    tol = tolerances.load(args.tolerances)
    samples = args.samples if args.samples is not None or args.step is not None else 100_000
    plan = sampling.Plan.make(p, step_mm=args.step, samples=samples, seed=args.seed, chunk_size=args.chunk_size)
    bars: dict = {}

    def progress(label, done, total):
        if label not in bars:
            for bar in bars.values():
                bar.close()
            bars[label] = _progress_bar(label)
        bars[label](done, total)

    try:
        result = study.run(
            p,
            tol,
            plan,
            args.machines,
            args.seed,
            args.collisions,
            args.out,
            scheduler=args.scheduler,
            n_workers=args.workers,
            targets=_parse_targets(args.target),
            verify_machines=args.verify_machines,
            progress=progress,
        )
    except KeyboardInterrupt:
        for bar in bars.values():
            bar.close()
        sys.stderr.write(
            f"verne-mb: interrupted; the finished chunks are kept in {args.out}: rerun the same command to resume\n"
        )
        return 130
    finally:
        for bar in bars.values():
            bar.close()
    _emit(args, result, "\n".join(study.text_summary(result, args.out)))
    # the study is written; bounds meeting the targets were not found: a status (synthesis.status)
    return EXIT_OK if result["synthesis"]["status"] == "ok" else EXIT_NOT_COMPUTED


def _step_and_tools(args, p) -> tuple[float, ...]:
    """Check --step and --tool; the tool lengths asked for (default the model's)."""
    if args.step <= 0:
        raise InputError(f"--step: expected a positive length in mm, got {args.step:g}")
    tools = tuple(args.tool) if args.tool else p.tool_lengths
    for t in tools:
        _check_tool_fits(p, t)
    return tools


def _check_tool_fits(p, tool_mm: float) -> None:
    """Refuse a tool that fits between the hood and the table in no working-mode pose.

    The paper's interference bounds (Eqs. 9a, 9b) need
    ``(l_p2 + l_p1 + l_u) cos(alpha) < z_table - z_hood``, and the working mode
    keeps ``|alpha|`` below ``closure.MAX_PLATFORM_ROTATION_DEG``: beyond that
    the workspace is empty and there is nothing to compare or report.
    """
    from verne_mb.kinematics.closure import MAX_PLATFORM_ROTATION_DEG

    gap = p.z_table - p.z_hood
    longest = gap / math.cos(math.radians(MAX_PLATFORM_ROTATION_DEG)) - p.l_p2 - p.l_p1
    if not tool_mm < longest:
        raise InputError(
            f"--tool: {tool_mm:g} mm does not fit between the hood and the table in any "
            f"working-mode pose (the workspace is empty beyond {longest:.0f} mm)"
        )


def _cmd_compare(args) -> int:
    from verne_mb import files
    from verne_mb.geometric import method as geometric
    from verne_mb.report import compare
    from verne_mb.workspace import sampling

    p = _load_params(args)
    tools = _step_and_tools(args, p)
    out = Path(args.out)
    plan = sampling.Plan.make(p, step_mm=args.step)
    sampled = sampling.run(
        p, plan, tools, args.collisions, out / "sample", workers=args.workers, progress=_progress_bar("sampling")
    )
    empty = sorted({r["tool_mm"] for r in sampled["results"] if r["feasible_samples"] == 0})
    if empty:
        raise InputError(
            f"--tool: no feasible pose was sampled with l_u = {', '.join(f'{t:g}' for t in empty)} "
            f"mm ({args.collisions} model, step {args.step:g} mm); nothing to compare"
        )
    geo = geometric.run(p, tools, out / "geometric")
    result, _ = compare.compare_run(
        p,
        out / "sample",
        geo,
        args.collisions,
        workers=sampling.check_workers(args.workers),
        progress=_progress_bar("comparing"),
    )
    files.write_json(out / "compare.json", result)
    lines = ["tool mm  point  sampled m3  geometric m3   IoU     Hausdorff mm  only sampled  only geometric"]
    for r in result["results"]:
        lines.append(
            f"{r['tool_mm']:7g}  {r['point']:>5}  {r['volume_sampled_m3']:.5f}     "
            f"{r['volume_geometric_m3']:.5f}      {r['iou']:.4f}  {r['hausdorff_mm']:8.1f}      "
            f"{r['only_sampled']:8d}      "
            f"{r['only_geometric']:8d}   {r['causes']}"
        )
    if result.get("machine") == "as built":
        lines.append(f"note: {result['note']}")
    lines.append(f"written to {out / 'compare.json'}")
    _emit(args, result, "\n".join(lines))
    return EXIT_OK


def _cmd_report(args) -> int:
    from tqdm import tqdm

    from verne_mb.model import tolerances
    from verne_mb.report import page as report

    p = _load_params(args)
    tools = _step_and_tools(args, p)
    tolerances.load(args.tolerances)  # a bad tolerance file is refused before anything runs
    bar = None
    terminal = sys.stderr.isatty()

    def progress(event) -> None:
        # a bar per stage on a terminal (the stage and its progress inside it); a log line per stage elsewhere
        nonlocal bar
        if event.kind == "start" and terminal:
            if bar is not None:
                bar.close()
            bar = tqdm(desc=event.stage, file=sys.stderr, leave=False, bar_format="{desc} {elapsed}")
        elif event.kind == "progress" and bar is not None and bar.desc == event.stage:
            if bar.total != event.total:
                bar.reset(total=event.total)
                bar.bar_format = None
            bar.update(event.done - bar.n)
        elif event.kind == "end":
            if bar is not None and bar.desc == event.stage:
                bar.close()
                bar = None
            how = "reused from the cache" if event.from_cache else "computed"
            sys.stderr.write(f"report: {event.stage} {how} in {event.seconds:.1f} s\n")

    try:
        rep = report.build(
            p,
            args.out,
            step_mm=args.step,
            tools=tools,
            workers=args.workers,
            progress=progress,
            cache_dir=args.cache,
            tolerances=tolerances.load(args.tolerances),
        )
    except KeyboardInterrupt:
        sys.stderr.write(f"verne-mb: interrupted; rerun the same command to resume the sampling in {args.out}\n")
        return 130
    finally:
        if bar is not None:
            bar.close()
    _emit(
        args,
        {
            "status": "ok",
            "index": str(Path(args.out) / "index.html"),
            "findings": rep["findings"],
            "elapsed_s": rep["elapsed_s"],
            "stages": rep["stages"],
        },
        f"{rep['findings']}\n\nwrote {Path(args.out) / 'index.html'} ({rep['elapsed_s']:.0f} s)",
    )
    return EXIT_OK


def _cmd_build_model(args) -> int:
    from verne_mb.kinematics import closure
    from verne_mb.model import mjcf, urdf

    p = _load_params(args)
    machine = closure.build(p)  # the MJCF opens at the home pose it solves
    if args.check:
        urdf_path, closures_path = urdf.output_paths(p.source, args.out)
        mjcf_path = mjcf.output_path(p.source, args.out)
        stale = [
            str(path)
            for path, text in (
                (urdf_path, urdf.urdf_text(p, urdf_path.stem)),
                (closures_path, urdf.closures_text(p, urdf_path.name)),
                (mjcf_path, mjcf.mjcf_text(machine, mjcf_path.stem)),
            )
            if not path.exists() or path.read_text(encoding="utf-8") != text
        ]
        payload = {"status": "stale" if stale else "ok", "stale": stale}
        _emit(args, payload, "up to date" if not stale else "stale: " + ", ".join(stale))
        return EXIT_NOT_COMPUTED if stale else EXIT_OK
    paths = urdf.write(p, args.out)
    mjcf_path = mjcf.write(machine, args.out)
    payload = {"status": "ok", "urdf": str(paths[0]), "closures": str(paths[1]), "mjcf": str(mjcf_path)}
    _emit(args, payload, f"wrote {paths[0]}\nwrote {paths[1]}\nwrote {mjcf_path}")
    return EXIT_OK


_COMMANDS = {
    "fk": _cmd_fk,
    "ik": _cmd_ik,
    "check": _cmd_check,
    "sample": _cmd_sample,
    "geometric": _cmd_geometric,
    "snapshot": _cmd_snapshot,
    "compare": _cmd_compare,
    "sweep": _cmd_sweep,
    "report": _cmd_report,
    "build-model": _cmd_build_model,
    "sensitivity": _cmd_sensitivity,
    "tolerance": _cmd_tolerance,
}


def main(argv: list[str] | None = None) -> int:
    """Run ``verne-mb``; returns the exit status."""
    parser = _build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # a bad argument (status 2) or --help (status 0): already printed
        return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT
    model = getattr(args, "model", None)
    if model is not None and not Path(model).exists():
        sys.stderr.write(f"verne-mb: error: --model: no such file: {model}\n")
        return EXIT_BAD_INPUT
    if model is not None and Path(model).is_dir():
        sys.stderr.write(f"verne-mb: error: --model: {model} is a directory, not a model file\n")
        return EXIT_BAD_INPUT
    profile = getattr(args, "profile", None)
    try:
        if profile is None:
            return _COMMANDS[args.command](args)
        import cProfile

        prof = cProfile.Profile()
        try:
            return prof.runcall(_COMMANDS[args.command], args)
        finally:
            prof.dump_stats(profile)
    except InputError as exc:
        sys.stderr.write(f"verne-mb: error: {exc}\n")
        return EXIT_BAD_INPUT
    except VerneError as exc:
        sys.stderr.write(f"verne-mb: error: {exc}\n")
        return EXIT_NOT_COMPUTED
    except KeyboardInterrupt:
        sys.stderr.write("verne-mb: interrupted\n")
        return 130


def entry_point() -> None:
    """Console-script entry point."""
    sys.exit(main())

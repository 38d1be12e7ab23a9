"""The tolerance study of ``verne-mb tolerance``: linear model over the workspace, worst case, synthesis, Monte Carlo.

1. The reference machine (the model file without its deviations: the ideal
   machine) is sampled once; its sensitivity matrices are computed at every
   sample where it assembles (:mod:`verne_mb.kinematics.sensitivity`).
2. Linear study of the tolerance box over its feasible samples (tool 0):
   ranking, worst cases, where they are largest (:mod:`verne_mb.tolerance.linear`).
3. The linear worst case checked by exact corner solves at the worst poses
   (:mod:`verne_mb.tolerance.corners`).
4. Synthesis of the least-cost bounds meeting target errors, verified by
   exact corner solves (:mod:`verne_mb.tolerance.synthesis`) and by a Monte
   Carlo of machines drawn from them.
5. The Monte Carlo of N machines drawn from the tolerance file
   (:mod:`verne_mb.tolerance.montecarlo`), each sampled exactly on the same
   strokes, with the linear prediction of each machine's largest errors
   beside the exact value.

Writes ``tolerance.json`` and the figures in the output directory; the run
directories of the machines stay there for a rerun (finished chunks reused).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
import typing
from pathlib import Path

import numpy as np

from verne_mb import files
from verne_mb.exceptions import InputError, ModelFileError
from verne_mb.kinematics import closure
from verne_mb.model import params
from verne_mb.model import tolerances as tl
from verne_mb.tolerance import corners, linear, montecarlo, synthesis
from verne_mb.workspace import sampling, sweep

#: Most machines in one Monte Carlo.
MAX_MACHINES = 10_000
RESULT_FILE = "tolerance.json"


def check_targets(targets: dict) -> dict:
    """Validate synthesis targets (quantity -> largest error, > 0); the quantities not given keep their defaults.

    Returns:
        every quantity of :data:`verne_mb.tolerance.synthesis.DEFAULT_TARGETS` with its target.

    Raises:
        InputError: an unknown quantity or a non-positive or non-finite target (names ``targets``).
    """
    out = dict(synthesis.DEFAULT_TARGETS)
    for q, v in targets.items():
        if q not in synthesis.DEFAULT_TARGETS:
            raise InputError(
                f"unknown quantity {q!r} (known: {', '.join(synthesis.DEFAULT_TARGETS)})", parameter="targets", value=q
            )
        if not (isinstance(v, int | float) and math.isfinite(v) and v > 0):
            raise InputError(f"{q} must be a positive number, got {v!r}", parameter="targets", value=v)
        out[q] = float(v)
    return out


def reference_samples(ref: montecarlo.Reference) -> linear.Samples:
    """The feasible samples of the reference run (tool 0) as a linear study's input."""
    f = ref.feasible
    margins = ref.data["margins_deg"][f]
    return linear.Samples(
        rho_mm=ref.data["rho_mm"][f],
        pose=ref.data["pose"][f],
        S=ref.S[f],
        sigma_min=ref.sigma_min[f],
        weight=ref.det[f],
        joint_margin_deg=np.nanmin(margins, axis=1) if margins.size else np.zeros(0),
    )


def _exceeds(entry: dict, targets: dict) -> bool:
    """A machine's exact largest errors exceed some target."""
    pe = entry["pose_error"]
    keys = {
        "position_mm": "max_position_error_mm",
        "alpha_deg": "max_abs_alpha_error_deg",
        "rot_y_deg": "max_abs_rot_y_deg",
        "rot_z_deg": "max_abs_rot_z_deg",
    }
    return any(pe.get(keys[q]) is not None and pe[keys[q]] > t for q, t in targets.items())


def _results(specs, errors, ref, plan, collisions) -> tuple[list[dict], list[dict]]:
    machines, invalid = [], []
    for spec in specs:
        if errors.get(spec.name) is not None:
            invalid.append({"name": spec.name, "error": errors[spec.name]})
        else:
            machines.append(montecarlo.machine_result(spec, ref, plan, collisions))
    return machines, invalid


def _linear_agreement(machines: list[dict]) -> dict:
    """Over the machines, the ratio linear / exact of each largest error: min, mean, max."""
    out = {}
    for m in machines:
        for key, v in m["linear_vs_exact"].items():
            if v["ratio"] is not None:
                out.setdefault(key, []).append(v["ratio"])
    return {k: {"min": float(np.min(v)), "mean": float(np.mean(v)), "max": float(np.max(v))} for k, v in out.items()}


#: Seconds to connect to the dask scheduler and for a first worker to join it, before giving up.
SCHEDULER_TIMEOUT_S = 20


@contextlib.contextmanager
def _dask(scheduler: str | None, n_workers: int):
    """A dask client (:func:`verne_mb.workspace.sweep.dask_client`) whose scheduler is reachable and has a worker.

    Raises:
        InputError: ``scheduler`` cannot be reached, does not speak dask,
            or has no worker within :data:`SCHEDULER_TIMEOUT_S` (naming the option).
    """
    import dask
    import distributed  # noqa: F401 - its defaults must be in dask's config before a key of it is set

    with contextlib.ExitStack() as stack:
        try:
            with dask.config.set({"distributed.comm.timeouts.connect": f"{SCHEDULER_TIMEOUT_S}s"}):
                client = stack.enter_context(sweep.dask_client(scheduler, n_workers))
            if scheduler:
                client.wait_for_workers(1, timeout=SCHEDULER_TIMEOUT_S)
        except Exception as exc:  # noqa: BLE001 - any failure to reach a scheduler is the address's
            if not scheduler:
                raise
            why = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise InputError(
                f"cannot use the dask scheduler at {scheduler!r}: {why}", parameter="scheduler", value=scheduler
            ) from None
        yield client


def _file_cost(tolerances: tl.Tolerances) -> float | None:
    """The total cost ``sum c / t`` of the tolerance file's bounds (None: a zero bound costs without limit)."""
    return float(np.sum(tolerances.cost / tolerances.bounds)) if np.all(tolerances.bounds > 0) else None


def _synthesis_entry(synth, targets, tolerances, verified, checks, factor, passed, vmachines, vinvalid) -> dict:
    """The ``synthesis`` entry of ``tolerance.json`` for bounds found and verified."""
    return {
        "status": "ok",
        "targets": targets,
        "bounds": {name: float(t) for name, t in zip(tl.PARAMETERS, verified)},
        "per_class_tightest": synthesis.per_class(verified, tl.PARAMETER_CLASSES),
        "cost": float(np.sum(tolerances.cost / verified)),
        "cost_of_the_tolerance_file": _file_cost(tolerances),
        "linear_max": synth["linear_max"],
        "converged": synth["converged"],
        "tightened_by": factor,
        "verified": passed,
        "exact_checks": checks,
        "monte_carlo": {
            "machines": vmachines,
            "invalid_machines": vinvalid,
            "distributions": montecarlo.distributions(vmachines),
            "exceeding_a_target": sum(_exceeds(m, targets) for m in vmachines),
        },
    }


def _unreachable_entry(synth, targets, tolerances) -> dict:
    """The ``synthesis`` entry when a target is below what the tightest bounds can give: no bounds, no check."""
    short = [q for q, f in synth["floor"].items() if f > targets[q]]
    return {
        "status": "unreachable",
        "message": "no bounds of at least "
        f"{synthesis.MIN_BOUND:g} mm or deg meet "
        + ", ".join(
            f"target {q}={targets[q]:g} (every bound at {synthesis.MIN_BOUND:g} gives {synth['floor'][q]:.3g})"
            for q in short
        ),
        "targets": targets,
        "floor": synth["floor"],
        "bounds": None,
        "cost": None,
        "cost_of_the_tolerance_file": _file_cost(tolerances),
    }


def run(
    base: params.Params,
    tolerances: tl.Tolerances,
    plan: sampling.Plan,
    n_machines: int,
    seed: int,
    collisions: str,
    out_dir,
    *,
    scheduler: str | None = None,
    n_workers: int | None = None,
    targets: dict | None = None,
    verify_machines: int = 20,
    figures: bool = True,
    small_figures: bool = False,
    progress=None,
) -> dict:
    """Run the whole study; returns (and writes) ``tolerance.json``.

    Args:
        base: the model file (its deviations, if any, are the machine the draws are added to).
        tolerances: the tolerance file.
        plan: the sampling plan of every machine (the same strokes).
        n_machines: machines drawn for the Monte Carlo (>= 1).
        seed: seed of the draws (>= 0).
        collisions: ``"paper"`` or ``"coal"``.
        out_dir: output directory (locked for the run; resumable).
        scheduler: an existing dask scheduler's address (default: a LocalCluster).
        n_workers: the LocalCluster's size (default: the cores); 1 without a
            scheduler: everything in this process, no cluster.
        targets: synthesis targets (default :data:`verne_mb.tolerance.synthesis.DEFAULT_TARGETS`).
        verify_machines: machines drawn from the synthesised bounds to verify them (0: none).
        figures: also write the PNG figures.
        small_figures: draw the worst-case maps of the position and the rotations only (the report's).
        progress: ``(label, done, total)`` callback.

    Raises:
        InputError: a bad option, naming it.
    """
    targets = _checked_options(plan, n_machines, verify_machines, seed, targets)
    n_workers = sampling.check_workers(n_workers)
    ideal = _assembling_ideal(base)
    with files.locked_directory(out_dir, "out_dir") as out:
        t_start = time.perf_counter()
        study = _StudyRun(base, ideal, tolerances, plan, collisions, seed, out, progress)
        ref_spec = montecarlo.reference_spec(base, out)
        specs = montecarlo.specs(base, tolerances.draw(np.random.default_rng(seed), n_machines), out / "machines")
        with _dask(scheduler, n_workers) if n_workers > 1 or scheduler else contextlib.nullcontext() as client:
            errors, ref = _sample_drawn_machines(study, client, ref_spec, specs)
            lin = _linear_study(study, ref)
            synth, verification = _synthesise(study, lin, targets)
            verifying = _sample_verification_machines(study, client, verification, verify_machines)
        result = _result(study, ref_spec, ref, (specs, errors), verifying, lin, synth, verification, targets)
        if figures:
            _write_figures(study, result, lin, small_figures)
        result["timings"] = study.timings
        result["elapsed_s"] = time.perf_counter() - t_start
        files.write_json(out / RESULT_FILE, result)
    return result


def _checked_options(plan: sampling.Plan, n_machines: int, verify_machines: int, seed: int, targets) -> dict:
    """Check the study's counts and seed against their ranges and its samples in all against the sampling limit.

    Returns:
        the synthesis targets (:func:`check_targets` of ``targets``, None: the defaults).

    Raises:
        InputError: a count, the seed or a target out of range, naming it.
    """
    if not 1 <= n_machines <= MAX_MACHINES:
        raise InputError(
            f"expected a count from 1 to {MAX_MACHINES}, got {n_machines}", parameter="n_machines", value=n_machines
        )
    if not 0 <= verify_machines <= MAX_MACHINES:
        raise InputError(
            f"expected a count from 0 to {MAX_MACHINES}, got {verify_machines}",
            parameter="verify_machines",
            value=verify_machines,
        )
    if seed < 0:
        raise InputError(f"expected an integer >= 0, got {seed}", parameter="seed", value=seed)
    targets = check_targets({} if targets is None else targets)
    total = (n_machines + verify_machines + 1) * plan.samples
    if total > sampling.MAX_SAMPLES:
        raise InputError(
            f"{total:.3g} samples in all; at most {sampling.MAX_SAMPLES:.0e}", parameter="n_machines", value=n_machines
        )
    return targets


def _assembling_ideal(base: params.Params) -> params.Params:
    """The ideal machine of ``base`` (without its deviations).

    Raises:
        InputError: the ideal machine does not assemble.
    """
    ideal = base.ideal()
    try:
        closure.build(ideal)
    except ModelFileError as exc:
        raise InputError(
            f"the ideal machine of the model file does not assemble: {exc}", parameter="base", value=base.source
        ) from None
    return ideal


@dataclasses.dataclass
class _StudyRun:
    """What every part of one study reads: the machines, the plan, where it writes; and the parts' times (s)."""

    base: params.Params
    ideal: params.Params
    tolerances: tl.Tolerances
    plan: sampling.Plan
    collisions: str
    seed: int
    out: Path
    progress: object
    timings: dict[str, float] = dataclasses.field(default_factory=dict)

    def reporter(self, label: str):
        """A ``(done, total)`` callback that passes ``label`` on to ``progress`` (``(label, done, total)``)."""

        def report(done, all_):
            if self.progress:
                self.progress(label, done, all_)

        return report


def _sample_drawn_machines(study: _StudyRun, client, ref_spec, specs) -> tuple[dict, montecarlo.Reference]:
    """Sample the reference machine and the drawn ones; load the reference with its sensitivities.

    Sets the timings ``sampling_s``, ``sampling_<key>_in_workers`` and ``sensitivities_s`` (s).

    Returns:
        ``(errors, reference)``: per machine name its error (None: sampled), and the reference's run.

    Raises:
        InputError: the reference machine cannot be sampled.
    """
    t0 = time.perf_counter()
    report = study.reporter("sampling the machines")
    errors, worker_s = montecarlo.compute([ref_spec] + specs, study.plan, study.collisions, client, report)
    study.timings["sampling_s"] = time.perf_counter() - t0
    study.timings.update({f"sampling_{k}_in_workers": v for k, v in worker_s.items()})
    if errors.get("reference") is not None:
        raise InputError(
            f"the reference machine cannot be sampled: {errors['reference']}", parameter="base", value=study.base.source
        )
    t0 = time.perf_counter()
    ref = montecarlo.load_reference(ref_spec, study.collisions)
    study.timings["sensitivities_s"] = time.perf_counter() - t0
    return errors, ref


class _LinearStudy(typing.NamedTuple):
    """The linear study of the reference machine and its exact corner checks."""

    samples: linear.Samples
    machine: object
    summary: dict
    worst_case: object
    worst_case_check: dict
    linearity: dict


def _linear_study(study: _StudyRun, ref: montecarlo.Reference) -> _LinearStudy:
    """The linear study of the tolerance bounds (mm, deg) over the reference's feasible samples, its corners.

    Sets the timing ``linear_and_corners_s`` (s).

    Raises:
        InputError: no sample of the reference machine is feasible.
    """
    t0 = time.perf_counter()
    ideal, bounds = study.ideal, study.tolerances.bounds
    samples = reference_samples(ref)
    if len(samples.S) == 0:
        raise InputError(
            "no sample of the reference machine is feasible; sample more", parameter="plan", value=study.plan.samples
        )
    summary = linear.summary(ideal, samples, bounds)
    machine = closure.build(ideal)
    wc = linear.worst_case(samples.S, bounds)
    worst_checks = corners.check(ideal, machine, samples, bounds, wc)
    linearity = corners.linearity(ideal, machine, samples, bounds)
    study.timings["linear_and_corners_s"] = time.perf_counter() - t0
    return _LinearStudy(samples, machine, summary, wc, worst_checks, linearity)


def _synthesise(study: _StudyRun, lin: _LinearStudy, targets: dict):
    """The least-cost bounds meeting ``targets`` and their exact corner checks; sets the timing ``synthesis_s`` (s).

    Returns:
        ``(synth, verification)``: :func:`verne_mb.tolerance.synthesis.synthesize`'s result and
        :func:`verne_mb.tolerance.synthesis.verify`'s ``(bounds, checks, factor, passed)``
        (None when no bounds reach the targets).
    """
    t0 = time.perf_counter()
    synth = synthesis.synthesize(lin.samples.S, study.tolerances.cost, targets)
    verification = None
    if synth["status"] == "ok":
        verification = synthesis.verify(study.ideal, lin.machine, lin.samples, synth["bounds"], targets)
    study.timings["synthesis_s"] = time.perf_counter() - t0
    return synth, verification


def _sample_verification_machines(study: _StudyRun, client, verification, n: int) -> tuple[list, dict]:
    """Draw ``n`` machines from the synthesised bounds and sample them; sets ``verification_sampling_s`` (s).

    Returns:
        ``(specs, errors)``: the machines (none without synthesised bounds or with ``n`` 0) and per
        machine name its error (None: sampled).
    """
    t0 = time.perf_counter()
    report = study.reporter("verifying the synthesised bounds")
    vspecs, verrors = [], {}
    if verification is not None and n:
        synth_tol = dataclasses.replace(study.tolerances, bounds=verification[0])
        draws = synth_tol.draw(np.random.default_rng([study.seed, 1]), n)
        vspecs = montecarlo.specs(study.base, draws, study.out / "verify", prefix="v")
        verrors = montecarlo.compute(vspecs, study.plan, study.collisions, client, report)[0]
    study.timings["verification_sampling_s"] = time.perf_counter() - t0
    return vspecs, verrors


def _result(study: _StudyRun, ref_spec, ref, drawn, verifying, lin, synth, verification, targets) -> dict:
    """``tolerance.json``'s object but for the figures and the times; sets the timing ``results_s`` (s).

    Args:
        study: the study's run.
        ref_spec: the reference machine.
        ref: the reference's run.
        drawn: ``(specs, errors)`` of the machines drawn from the tolerance file.
        verifying: ``(specs, errors)`` of the machines drawn from the synthesised bounds.
        lin: the linear study.
        synth: the synthesis's result.
        verification: the synthesised bounds' check (None: unreachable targets).
        targets: the synthesis targets.
    """
    t0 = time.perf_counter()
    plan, collisions, tolerances = study.plan, study.collisions, study.tolerances
    machines, invalid = _results(*drawn, ref, plan, collisions)
    vmachines, vinvalid = _results(*verifying, ref, plan, collisions)
    study.timings["results_s"] = time.perf_counter() - t0
    return {
        "model": Path(study.base.source).name if study.base.source else None,
        "tolerances": tolerances.as_dict(),
        "collisions": collisions,
        "plan": plan.describe(),
        "seed": study.seed,
        "reference": {
            "volume_m3": float(plan.weight_m3 * ref.det.sum()),
            "feasible_samples": int(ref.feasible.sum()),
            "dir": Path(ref_spec.out).name,
        },
        "machines": machines,
        "invalid_machines": invalid,
        "distributions": montecarlo.distributions(machines),
        "linear_vs_exact": _linear_agreement(machines),
        "sensitivity": lin.summary,
        "worst_case_check": lin.worst_case_check,
        "linearity": lin.linearity,
        "synthesis": _synthesis_entry(synth, targets, tolerances, *verification, vmachines, vinvalid)
        if verification is not None
        else _unreachable_entry(synth, targets, tolerances),
    }


def _write_figures(study: _StudyRun, result: dict, lin: _LinearStudy, small_figures: bool) -> None:
    """Draw the study's figures into its folder; sets ``result["figures"]`` and the timing ``figures_s`` (s)."""
    t0 = time.perf_counter()
    from verne_mb.tolerance import figures as tfig

    result["figures"] = [
        str(path.relative_to(study.out))
        for path in tfig.write_all(
            study.out, result, lin.samples, lin.worst_case, study.tolerances.bounds, small_figures
        )
    ]
    study.timings["figures_s"] = time.perf_counter() - t0


def text_summary(result: dict, out) -> list[str]:
    """The lines ``verne-mb tolerance`` prints: the headline numbers of ``tolerance.json``."""
    lines = []
    ref = result["reference"]
    n = len(result["machines"]) + len(result["invalid_machines"])
    lines.append(
        f"reference (ideal) machine: V(P, tool 0) = {ref['volume_m3']:.5f} m^3 from {ref['feasible_samples']} "
        f"feasible samples; {n} machines drawn ({len(result['invalid_machines'])} invalid), "
        f"{result['tolerances']['distribution']} within the bounds"
    )
    d = result["distributions"]
    lines.append("over the machines (exact)          mean        p95        max     linear/exact")
    agreement = result["linear_vs_exact"]
    for key, (label, unit) in _DISTRIBUTION_LABELS.items():
        if key in d:
            s = d[key]
            ratio = agreement.get(key)
            r = f"{ratio['min']:.3f} to {ratio['max']:.3f}" if ratio else ""
            lines.append(f"  {label:<30} {s['mean']:>10.4g} {s['p95']:>10.4g} {s['max']:>10.4g} {unit:<4} {r}")
    lines.append("largest linearised worst case over the workspace, and the tolerances that drive it:")
    for q in QUANTITY_ORDER:
        wc = result["sensitivity"]["worst_case"][q]
        where = result["sensitivity"]["where_largest"][q]
        top = ", ".join(r["parameter"] for r in result["sensitivity"]["ranking"][q][:4])
        lines.append(
            f"  {q:<12} {wc['max']:.4g} {wc['unit']} (mean {wc['mean']:.3g}; largest near the {where['near']}, "
            f"sigma_min {where['sigma_min']:.3g}) driven by {top}"
        )
    worst = []
    for q, rows in result["worst_case_check"].items():
        r = rows[0]
        exact = "does not assemble" if r["exact"] is None else f"{r['exact']:.4g}"
        worst.append(f"{q} {r['linear']:.4g} / {exact}")
    lines.append("corner deviations at the worst pose, linear / exact: " + "; ".join(worst))
    syn = result["synthesis"]
    targets = ", ".join(f"{k} <= {v:g}" for k, v in syn["targets"].items())
    if syn["status"] != "ok":
        lines.append(f"synthesis for {targets}: {syn['status']}: {syn['message']}")
        lines.append(_written_line(result, out))
        return lines
    tight = ", ".join(f"{k} {v:.3g}" for k, v in syn["per_class_tightest"].items())
    mc = syn["monte_carlo"]
    lines.append(
        f"synthesis for {targets}: tightest bound per class {tight} (mm, deg); cost {syn['cost']:.4g} "
        f"(the tolerance file's: {_g(syn['cost_of_the_tolerance_file'])}); "
        + ("exact corners within target" if syn["verified"] else "exact corners NOT all within target")
        + (f" after tightening by {syn['tightened_by']:.3f}" if syn["tightened_by"] < 1.0 else "")
        + f"; {mc['exceeding_a_target']} of {len(mc['machines'])} verification machines exceed a target"
    )
    lines.append(_written_line(result, out))
    return lines


#: The label and unit of each distribution over the machines in the text summary.
_DISTRIBUTION_LABELS = {
    "max_position_error_mm": ("largest |P - P_ideal|", "mm"),
    "max_position_error_homed_mm": ("  after homing", "mm"),
    "max_abs_alpha_error_deg": ("largest |alpha error|", "deg"),
    "max_abs_rot_y_deg": ("largest |rot_y|", "deg"),
    "max_abs_rot_z_deg": ("largest |rot_z|", "deg"),
    "volume_change_m3": ("volume change", "m^3"),
}


def _written_line(result: dict, out) -> str:
    """The text summary's last line: where ``tolerance.json`` (and the figures, if drawn) went."""
    return f"written to {Path(out) / RESULT_FILE}" + (" and the figures beside it" if result.get("figures") else "")


def _g(value) -> str:
    """A number for the text summary, or ``unbounded`` for None."""
    return "unbounded" if value is None else f"{value:.4g}"


#: The quantities of the text summary.
QUANTITY_ORDER = ("position_mm", "alpha_deg", "rot_y_deg", "rot_z_deg")

"""The calibration study: machines drawn from the tolerances, each measured, fitted and scored against its truth.

Machines are drawn as ``verne-mb tolerance`` draws them
(:meth:`verne_mb.model.tolerances.Tolerances.draw`, times ``scale``, added
to the model file's own deviations; named and foldered by
:func:`verne_mb.tolerance.montecarlo.specs`). The poses are chosen once, on
the model file (the machine one knows before calibrating it): the D-optimal
plan (:func:`verne_mb.calibration.plan.make_plan`), as many random feasible
poses for comparison, and the held-out poses, feasible random strokes drawn
apart from both. Each machine is then measured at the plan and at the random
poses (:func:`verne_mb.calibration.simulate.simulate`: Gaussian noise, a
tracker standing at :data:`TRACKER` in a frame of its own), fitted
(:func:`verne_mb.calibration.fit.fit`), and scored at the held-out poses:
the error of every target, mm, the identified model in its identified frame
against the truth in the true frame, and for comparison the input model in
its best rigid frame (a Kabsch registration on the held-out points
themselves, which flatters it).

On dask (a ``LocalCluster`` or ``scheduler``): one task per machine, whose
result is written to its folder; a rerun with the same settings reuses it.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from verne_mb import figures, files
from verne_mb.calibration import data, fit, measurement, plan, simulate
from verne_mb.calibration.measurement import Frame
from verne_mb.exceptions import InputError, ModelFileError
from verne_mb.kinematics import closure
from verne_mb.model import params
from verne_mb.model import tolerances as tl
from verne_mb.tolerance import montecarlo

#: The simulated tracker: 1.2 m, -2.5 m, 0.4 m away, turned 10, -20 and 120 deg (``simulate --tracker``: mm, deg).
TRACKER = (1200.0, -2500.0, 400.0, 10.0, -20.0, 120.0)
#: Most machines in one study.
MAX_MACHINES = 2000
#: A machine meets the accuracy target when its held-out RMS and p95 are at most these (mm).
TARGET_RMS_MM = 0.015
TARGET_P95_MM = 0.030


def _scores(err_mm: np.ndarray) -> dict:
    """RMS, p95 and max of per-row errors (mm)."""
    return {
        "rms_mm": float(math.sqrt((err_mm**2).mean())),
        "p95_mm": float(np.percentile(err_mm, 95)),
        "max_mm": float(err_mm.max()),
    }


def _positions_at(machine, rho_mm: np.ndarray, targets: np.ndarray, Q0=None):
    """Target positions (K, T, 3), mm, machine frame, and which poses (K,) assemble."""
    solved = measurement.solve_poses(machine, rho_mm, Q0)
    p = solved.P_mm[:, None, :] + np.einsum("kij,tj->kti", solved.R, targets)
    return p, solved.ok, solved.Q


def truth_at(truth_machine, held_rho: np.ndarray, targets: np.ndarray):
    """What :func:`score` compares with: the true machine at the held-out strokes (K, 3), mm.

    Returns:
        (target positions (K, T, 3), mm, machine frame; which poses assemble (K,); configurations (K, nq)).
    """
    return _positions_at(truth_machine, held_rho, targets)


def score(cal: fit.Calibration, truth_machine, frame: Frame, held_rho: np.ndarray, targets: np.ndarray, truth=None):
    """The identified model against the truth at the held-out poses (every target), mm.

    Args:
        cal: the fit.
        truth_machine: the true machine.
        frame: the true tracker frame.
        held_rho: held-out strokes (K, 3), mm.
        targets: targets (T, 3), mm, platform frame.
        truth: :func:`truth_at` of these, when already solved (None: solved here).

    Returns:
        ``rms_mm``, ``p95_mm``, ``max_mm`` over every held-out pose and target,
        ``poses`` scored (where both machines assemble).
    """
    true_p, ok_t, Q = truth if truth is not None else truth_at(truth_machine, held_rho, targets)
    id_p, ok_i, _ = _positions_at(cal.machine, held_rho, targets, Q)
    ok = ok_t & ok_i
    want = frame.apply(true_p[ok].reshape(-1, 3))
    got = cal.frame.apply(id_p[ok].reshape(-1, 3))
    return _scores(np.linalg.norm(want - got, axis=1)) | {"poses": int(ok.sum())}


def nominal_score(nominal_machine, truth_machine, held_rho: np.ndarray, targets: np.ndarray, truth=None) -> dict:
    """The input model in its best rigid frame (registered on these very points) against the truth, mm.

    ``truth``: :func:`truth_at` of these, when already solved (None: solved here).
    """
    true_p, ok_t, Q = truth if truth is not None else truth_at(truth_machine, held_rho, targets)
    nom_p, ok_n, _ = _positions_at(nominal_machine, held_rho, targets, Q)
    ok = ok_t & ok_n
    want, got = true_p[ok].reshape(-1, 3), nom_p[ok].reshape(-1, 3)
    best = measurement.registration(got, want)
    return _scores(np.linalg.norm(want - best.apply(got), axis=1)) | {"poses": int(ok.sum())}


def machine_task(spec: montecarlo.MachineSpec, settings: dict) -> dict:
    """Measure, fit and score one drawn machine (a dask task); reuses its folder's ``result.json`` when current.

    Args:
        spec: the drawn machine.
        settings: the study's settings (:func:`run`): ``plan`` and ``random``
            (strokes, mm, lists), ``targets``, ``held_out`` (strokes), ``noise_mm``, ``seed``,
            ``digest`` (of all of them).

    Returns:
        the machine's result: ``name``, ``planned``, ``random``, ``nominal``
        (scores), ``fits`` (status, rank, iterations, seconds), or ``error``.
    """
    out = Path(spec.out)
    done = out / "result.json"
    if done.exists():
        with contextlib.suppress(OSError, ValueError):
            old = json.loads(done.read_text(encoding="utf-8"))
            if old.get("digest") == settings["digest"]:
                return old
    t0 = time.perf_counter()
    result = {"name": spec.name, "digest": settings["digest"]}
    base = params.from_dict(settings["base_raw"])
    try:
        truth = params.from_dict(spec.raw)
        truth_machine = closure.build(truth)
    except ModelFileError as exc:
        result["error"] = str(exc)
    else:
        targets = np.asarray(settings["targets"], dtype=float)
        held = np.asarray(settings["held_out"], dtype=float)
        seed = settings["seed"] + int(spec.name.lstrip("m") or 0)
        at_held = truth_at(truth_machine, held, targets)
        result["fits"] = {}
        for key in ("planned", "random"):
            result["fits"][key], scored = _fit_and_score(base, truth, truth_machine, settings, key, seed, at_held)
            if scored is not None:
                result[key] = scored
        result["nominal"] = nominal_score(closure.build(base), truth_machine, held, targets, at_held)
    result["seconds"] = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    files.write_json(done, result)
    return result


def _fit_and_score(
    base, truth, truth_machine, settings: dict, key: str, seed: int, at_held
) -> tuple[dict, dict | None]:
    """Measure the truth at the poses ``settings[key]`` (every target), fit ``base`` to it and score the fit.

    Returns:
        (the fit's entry of ``fits``, its held-out scores :func:`score` or None when not measured or not fitted).
    """
    targets = np.asarray(settings["targets"], dtype=float)
    frame = Frame.from_pose(*TRACKER)
    rho = np.asarray(settings[key], dtype=float)
    rows = data.Rows(np.repeat(rho, len(targets), axis=0), np.tile(targets, (len(rho), 1)))
    try:
        meas = simulate.simulate(
            truth, rows, noise_mm=settings["noise_mm"], frame=frame, seed=seed, machine=truth_machine
        )
    except InputError as exc:  # the truth does not assemble at a planned pose
        return {"status": "not_measured", "why": str(exc)}, None
    t1 = time.perf_counter()
    try:
        cal = fit.fit(base, meas, sigma_mm=max(settings["noise_mm"], 1e-6), workspace_draws=0)
    except InputError as exc:
        return {"status": "not_fitted", "why": str(exc)}, None
    entry = {
        "status": cal.status,
        "rank": cal.report["rank"],
        "iterations": cal.iterations,
        "noise_estimate_mm": cal.report["noise_estimate_mm"],
        "model_adequate": cal.report["model_adequate"],
        "fit_s": time.perf_counter() - t1,
    }
    held = np.asarray(settings["held_out"], dtype=float)
    return entry, score(cal, truth_machine, frame, held, targets, at_held)


def _summary(values) -> dict:
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if not len(v):
        return {"n": 0}
    return {
        "n": int(len(v)),
        "min": float(v.min()),
        "p50": float(np.percentile(v, 50)),
        "p95": float(np.percentile(v, 95)),
        "max": float(v.max()),
        "mean": float(v.mean()),
    }


def distributions(machines: list[dict]) -> dict:
    """Over the machines: the distribution of held-out RMS and p95 (mm) for the planned, random and nominal models.

    ``within_target`` counts the machines whose held-out RMS <= :data:`TARGET_RMS_MM`
    and p95 <= :data:`TARGET_P95_MM`.
    """
    out = {}
    for key in ("planned", "random", "nominal"):
        scored = [m[key] for m in machines if key in m]
        out[key] = {
            "machines": len(scored),
            "rms_mm": _summary(s["rms_mm"] for s in scored),
            "p95_mm": _summary(s["p95_mm"] for s in scored),
            "within_target": sum(s["rms_mm"] <= TARGET_RMS_MM and s["p95_mm"] <= TARGET_P95_MM for s in scored),
        }
    return out


def plot(machines: list[dict], path: Path) -> Path:
    """Histograms of the held-out RMS and p95 (um), planned against random poses."""
    plt = figures.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, stat, limit in zip(axes, ("rms_mm", "p95_mm"), (TARGET_RMS_MM, TARGET_P95_MM)):
        for key, color in (("planned", "tab:blue"), ("random", "tab:orange")):
            v = [m[key][stat] * 1e3 for m in machines if key in m]
            if v:
                ax.hist(v, bins=min(20, max(5, len(v))), alpha=0.6, color=color, label=f"{key} poses")
        ax.axvline(limit * 1e3, color="k", ls="--", lw=1, label=f"target {limit * 1e3:g} um")
        ax.set_xlabel(f"held-out {stat[:-3].upper()} error of the targets, um")
        ax.set_ylabel("machines")
        ax.legend(fontsize=8)
    fig.tight_layout()
    return figures.save(fig, path, 110)


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(montecarlo._canonical(obj), sort_keys=True).encode()).hexdigest()[:12]


def choose_poses(nominal, poses: int, targets, candidates: int, collisions: str, seed: int, held_out: int):
    """The poses of a study, chosen on the model file's machine ``nominal``.

    Returns:
        (plan rows, plan summary, random strokes (poses, 3), held-out strokes (held_out, 3)), mm: the D-optimal
        plan among ``candidates`` draws, then random feasible strokes drawn apart (seed + 7), shuffled
        (seed + 2): the first ``poses`` random, the next ``held_out`` held out.

    Raises:
        InputError: too few feasible random poses (names ``poses``).
    """
    plan_rows, plan_summary = plan.make_plan(
        nominal, poses=poses, targets=targets, candidates=candidates, collisions=collisions, seed=seed
    )
    feasible, _ = measurement.feasible_strokes(
        nominal, candidates + 8 * (held_out + poses), collisions=collisions, seed=seed + 7
    )
    order = np.random.default_rng(seed + 2).permutation(len(feasible))
    if len(order) < poses + held_out:
        raise InputError(f"only {len(order)} feasible random poses, fewer than {poses + held_out}", "poses", poses)
    return plan_rows, plan_summary, feasible[order[:poses]], feasible[order[poses : poses + held_out]]


@dataclass(frozen=True, eq=False)
class Options:
    """The options of a study (checked when made).

    Attributes:
        n_machines: machines drawn.
        scale: the factor on the tolerance bounds.
        poses: planned poses, and as many random ones.
        noise_mm: the tracker's noise, sigma of one coordinate, mm.
        targets: targets (T, 3), mm, platform frame (None: one at P).
        held_out: held-out feasible poses (strokes) for the scores.
        candidates: stroke triples drawn for the plan.
        collisions: ``coal`` or ``paper``, for the feasible poses.
        seed: the seed of the draws, the plan, the random and held-out poses and the noise.

    Raises:
        InputError: an option out of range, naming it.
    """

    n_machines: int = 20
    scale: float = 10.0
    poses: int = 30
    noise_mm: float = 0.010
    targets: np.ndarray | None = None
    held_out: int = 1000
    candidates: int = 5000
    collisions: str = "coal"
    seed: int = 0

    def __post_init__(self):
        _check_options(self.n_machines, self.scale, self.noise_mm, self.poses, self.held_out)
        t = np.zeros((1, 3)) if self.targets is None else np.atleast_2d(np.asarray(self.targets, dtype=float))
        object.__setattr__(self, "targets", t)

    def settings(self, tolerances: tl.Tolerances) -> dict:
        """``study.json``'s ``settings`` (without the fixed ones)."""
        tolerance_file = None if tolerances.source is None else Path(tolerances.source).name
        return {
            "machines": int(self.n_machines),
            "tolerances": tolerance_file,
            "scale": float(self.scale),
            "poses": int(self.poses),
            "targets_mm": self.targets.tolist(),
            "noise_mm": float(self.noise_mm),
            "held_out_poses": int(self.held_out),
            "candidates": int(self.candidates),
            "collisions": self.collisions,
            "seed": int(self.seed),
        }


def run(
    base: params.Params,
    tolerances: tl.Tolerances,
    out_dir,
    options: Options,
    *,
    scheduler: str | None = None,
    n_workers: int | None = None,
    progress=None,
) -> dict:
    """The calibration study, written to ``out_dir`` (``study.json``, ``study.png``, ``machines/``).

    Args:
        base: the model file (the machine one knows; the draws are added to its deviations).
        tolerances: the tolerance file.
        out_dir: the output directory (resumable).
        options: the study's options.
        scheduler: a dask scheduler's address (default: a LocalCluster when more than one worker).
        n_workers: LocalCluster workers (default: the cores).
        progress: ``progress(done, total)``, called as machines finish.

    Returns:
        the ``study.json`` object.

    Raises:
        InputError: a bad ``n_workers`` or ``out_dir``; too few feasible poses.
    """
    from verne_mb.workspace import sampling

    n_workers = sampling.check_workers(n_workers)
    files.prepare_directory(out_dir, "out_dir")  # a bad --out is refused before the poses are chosen
    o = options
    t0 = time.perf_counter()
    plan_rows, plan_summary, random, held = choose_poses(
        closure.build(base), o.poses, o.targets, o.candidates, o.collisions, o.seed, o.held_out
    )
    settings = _task_settings(base, plan_rows.poses()[0], random, o.targets, held, o.noise_mm, o.seed)
    deltas = tolerances.draw(np.random.default_rng(o.seed), o.n_machines) * o.scale
    with files.locked_directory(out_dir, "out_dir") as out:
        specs = montecarlo.specs(base, deltas, out / "machines")
        machines = _run_machines(specs, settings, scheduler, n_workers, progress)
        result = _study_json(machines, o.settings(tolerances), plan_summary, t0)
        if result["machines"]:
            plot(result["machines"], out / "study.png")
        files.write_json(out / "study.json", result)
    return result


def _task_settings(base, planned, random, targets, held, noise_mm: float, seed: int) -> dict:
    """What every machine's task needs (:func:`machine_task`), and its digest (a rerun reuses a result of the same)."""
    settings = {
        "base_raw": base.raw,
        "planned": planned.tolist(),
        "random": random.tolist(),
        "targets": targets.tolist(),
        "held_out": held.tolist(),
        "noise_mm": float(noise_mm),
        "seed": int(seed),
    }
    return settings | {"digest": _digest(settings)}


def _study_json(machines: list[dict], options: dict, plan_summary: dict, t0: float) -> dict:
    """``study.json``: the settings, the plan, the distributions over the machines scored, the invalid ones."""
    for m in machines:
        m.pop("digest", None)
    ok = [m for m in machines if "error" not in m]
    return {
        "status": "ok" if ok else "no_machine",
        "settings": options | _FIXED_SETTINGS,
        "rule": _HELD_OUT_RULE,
        "plan": plan_summary,
        "distributions": distributions(ok),
        "invalid_machines": [{"name": m["name"], "error": m["error"]} for m in machines if "error" in m],
        "machines": ok,
        "elapsed_s": time.perf_counter() - t0,
    }


#: The settings every study shares: the tracker's pose and the accuracy targets.
_FIXED_SETTINGS = {"tracker": list(TRACKER), "target_rms_mm": TARGET_RMS_MM, "target_p95_mm": TARGET_P95_MM}
_HELD_OUT_RULE = (
    "held-out error: per held-out pose (feasible on the model file, where the truth and the "
    "identified machine assemble) and target, the distance between the identified model's prediction in "
    "its identified frame and the truth in the true frame; nominal: the model file in its best rigid "
    "frame, registered on the held-out points themselves"
)


def _check_options(n_machines: int, scale: float, noise_mm: float, poses: int, held_out: int) -> None:
    """Refuse a study option out of range, naming it."""
    if not 1 <= n_machines <= MAX_MACHINES:
        raise InputError(f"expected 1 to {MAX_MACHINES} machines, got {n_machines}", "n_machines", n_machines)
    for name, value in (("scale", scale), ("noise_mm", noise_mm)):
        if not (math.isfinite(value) and value >= 0):
            raise InputError(f"expected a finite number >= 0, got {value!r}", name, value)
    for name, value in (("poses", poses), ("held_out", held_out)):
        if value < 1:
            raise InputError(f"expected at least 1, got {value}", name, value)


def _run_machines(specs, settings: dict, scheduler: str | None, n_workers: int, progress) -> list[dict]:
    """Each machine's result (:func:`machine_task`), in the order of ``specs``: in this process, or on dask."""
    from verne_mb.tolerance import study as tolerance_study

    results: dict[str, dict] = {}
    done = 0
    if progress:
        progress(done, len(specs))
    use_dask = n_workers > 1 or scheduler
    with tolerance_study._dask(scheduler, n_workers) if use_dask else contextlib.nullcontext() as client:
        if client is None:
            for spec in specs:
                results[spec.name] = machine_task(spec, settings)
                done += 1
                if progress:
                    progress(done, len(specs))
        else:
            from dask.distributed import as_completed

            for future in as_completed(client.map(machine_task, specs, settings=settings, pure=False)):
                r = future.result()
                results[r["name"]] = r
                done += 1
                if progress:
                    progress(done, len(specs))
    return [results[s.name] for s in specs]


def text_summary(result: dict, out_dir) -> list[str]:
    """The lines ``calibrate study`` prints."""
    s = result["settings"]
    lines = [
        f"study      {s['machines']} machines at {s['scale']:g}x tolerances, {s['poses']} poses x "
        f"{len(s['targets_mm'])} targets, noise {s['noise_mm'] * 1e3:g} um, {s['held_out_poses']} held-out poses"
    ]
    for key in ("planned", "random", "nominal"):
        d = result["distributions"][key]
        if not d["machines"]:
            continue
        r, p = d["rms_mm"], d["p95_mm"]
        lines.append(
            f"{key:<10} held-out rms median {r['p50'] * 1e3:.2f} um (max {r['max'] * 1e3:.2f})  p95 median "
            f"{p['p50'] * 1e3:.2f} um (max {p['max'] * 1e3:.2f})  within target {d['within_target']}/{d['machines']}"
        )
    lines.append(f"written    {out_dir}/study.json, study.png, machines/")
    return lines

"""Monte Carlo of machines as built: each drawn machine sampled exactly through the full multibody pipeline.

Each machine's deviations (drawn from the tolerance file, added to the model
file's own) are written into its model; it is sampled as ``verne-mb sample``
samples (its own URDF, assembly map, closures solved and judged on the
multibody model) on the same strokes as the reference machine, the ideal
one, sampled once. Per machine: the volume of P at tool length 0 and its
change against the reference with the paired standard error (the same
samples on both machines, so most of the sampling noise cancels), the pose
errors at the samples feasible on it (as in ``summary.json``), and the
linear model's prediction of the same errors from the reference's
sensitivities and the drawn deviations.

Work is spread over dask (as ``verne-mb sweep``): one task per machine
prepares its run directory (validating the model and building its assembly
map), then one task per chunk. Finished chunks are reused on a rerun.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from verne_mb.exceptions import ModelFileError
from verne_mb.kinematics import closure, sensitivity
from verne_mb.kinematics.status import Status
from verne_mb.model import params
from verne_mb.model import tolerances as tl
from verne_mb.verdict.checker import constraint_names
from verne_mb.workspace import pose_error, sampling, volumes

#: The tool length of every Monte Carlo run (the volume and pose errors are those of P), mm.
TOOLS = (0.0,)


@dataclass(frozen=True)
class MachineSpec:
    """One drawn machine: what a worker needs to prepare its run (picklable).

    Attributes:
        name: ``reference`` or ``m0001`` ...
        raw: its model file's contents (deviations included).
        source: the base model file, for messages.
        delta: the drawn deviation vector (48,), mm and deg (zero for the reference).
        out: its run directory.
    """

    name: str
    raw: dict
    source: str | None
    delta: tuple[float, ...]
    out: str


def _canonical(value):
    """``value`` with every float rounded to 12 significant digits (for digests that hold across machines)."""
    if isinstance(value, float):
        return float(f"{value:.12g}")
    if isinstance(value, dict):
        return {k: _canonical(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    return value


def machine_dir(root: Path, name: str, raw: dict) -> Path:
    """The run directory of a machine: its name and a digest of its model, so that other draws never reuse it."""
    # floats at 12 significant digits: bounds that differ in their last bits on another machine name the same folder
    digest = hashlib.sha256(json.dumps(_canonical(raw), sort_keys=True).encode()).hexdigest()[:10]
    return root / f"{name}_{digest}"


def specs(base: params.Params, deltas: np.ndarray, root: Path, prefix: str = "m") -> list[MachineSpec]:
    """The machines of ``deltas`` (n, 48) added to the deviations of ``base``."""
    out = []
    for i, delta in enumerate(np.asarray(deltas, dtype=float)):
        raw = tl.with_deviations(base.raw, delta)
        name = f"{prefix}{i + 1:04d}"
        out.append(
            MachineSpec(name, raw, base.source, tuple(float(d) for d in delta), str(machine_dir(root, name, raw)))
        )
    return out


def reference_spec(base: params.Params, root: Path) -> MachineSpec:
    """The reference machine: ``base`` without its deviations (the ideal machine)."""
    ideal = base.ideal()
    return MachineSpec("reference", ideal.raw, base.source, (0.0,) * len(tl.PARAMETERS), str(root / "reference"))


def prepare_machine(spec: MachineSpec, plan: sampling.Plan, collisions: str):
    """Validate one machine and prepare its run directory (a worker task).

    Returns:
        ``(spec.name, jobs, error, seconds)``: the chunk jobs still to
        compute, or ``None`` and the reason the machine cannot be sampled (a
        draw whose model is invalid or does not assemble at home); the time
        taken (mostly the assembly map, when it is built).
    """
    t0 = time.perf_counter()
    try:
        p = params.from_dict(spec.raw, source=spec.source)
        closure.build(p)
    except ModelFileError as exc:
        return spec.name, None, str(exc), time.perf_counter() - t0
    prepared = sampling.prepare(p, plan, TOOLS, collisions, spec.out)
    return spec.name, prepared.jobs, None, time.perf_counter() - t0


def compute(all_specs: list[MachineSpec], plan, collisions, client, progress=None) -> tuple[dict, dict]:
    """Prepare and sample every machine on the dask ``client`` (None: in this process).

    Returns:
        ``(errors, seconds)``: name -> error (None when sampled), and the
        worker time spent preparing (``prepare_s``: validation and assembly
        maps) and computing chunks (``chunks_s``), summed over workers.
    """
    errors: dict[str, str | None] = {}
    seconds = {"prepare_s": 0.0, "chunks_s": 0.0}
    total = len(all_specs) * (1 + plan.n_chunks)
    done = 0
    if progress:
        progress(done, total)
    if client is None:  # in this process, one machine after the other
        for spec in all_specs:
            name, jobs, error, took = prepare_machine(spec, plan, collisions)
            errors[name] = error
            seconds["prepare_s"] += took
            done += 1 + plan.n_chunks - len(jobs or ())
            for job in jobs or ():
                seconds["chunks_s"] += sampling.compute_chunk(job)[1]
                done += 1
            if progress:
                progress(done, total)
        return errors, seconds
    from dask.distributed import as_completed

    pending = as_completed(client.map(prepare_machine, all_specs, plan=plan, collisions=collisions, pure=False))
    for future in pending:
        result = future.result()
        if len(result) == 4:  # a machine prepared
            name, jobs, error, took = result
            errors[name] = error
            seconds["prepare_s"] += took
            done += 1 + (plan.n_chunks - len(jobs) if jobs is not None else plan.n_chunks)
            if jobs:
                pending.update(client.map(sampling.compute_chunk, jobs, pure=False))
        else:  # a chunk computed: (chunk number, seconds)
            seconds["chunks_s"] += result[1]
            done += 1
        if progress:
            progress(done, total)
    return errors, seconds


@dataclass(frozen=True)
class Reference:
    """The reference machine's run, and its linear model at every sample where it assembles.

    Attributes:
        data: its loaded chunks.
        closed: (N,) it assembles there with a regular closure Jacobian (the linear model exists).
        feasible: (N,) feasible at tool 0.
        S: (N, 6, 48) sensitivities (NaN where not ``closed``).
        sigma_min: (N,) smallest singular value of the passive closure Jacobian (NaN where not closed).
        det: (N,) |det dP/drho| where feasible, else 0.
        home_pose: (6,) its pose at the home strokes; S_home (6, 48) the sensitivity there.
    """

    data: dict
    closed: np.ndarray
    feasible: np.ndarray
    S: np.ndarray
    sigma_min: np.ndarray
    det: np.ndarray
    home_pose: np.ndarray
    S_home: np.ndarray


def _pose_vector(res) -> np.ndarray:
    d = res.pose.as_dict()
    return np.array([d[k] for k in ("x_mm", "y_mm", "z_mm", "alpha_deg", "rot_y_deg", "rot_z_deg")])


def load_reference(spec: MachineSpec, collisions: str) -> Reference:
    """Load the reference run and compute its sensitivities at every sample where it assembles."""
    p = params.from_dict(spec.raw, source=spec.source)
    machine = closure.build(p)
    data = sampling.load(spec.out)
    N = len(data["index"])
    closed = data["closed"] & (data["status"] == Status.OK.code)
    S = np.full((N, 6, len(tl.PARAMETERS)), np.nan)
    sigma = np.full(N, np.nan)
    idx = np.flatnonzero(closed)
    if len(idx):
        S[idx], sigma[idx] = sensitivity.of_poses(machine, data["rho_mm"][idx], data["pose"][idx], sigma=True)
    closed &= np.all(np.isfinite(S), axis=(1, 2))
    feasible = volumes.feasible_mask(data, 0, constraint_names(collisions), ()) & closed
    det = np.zeros(N)
    det[feasible] = volumes.jacobian_det(data["tangent"][feasible], "P", 0.0)
    home = closure.solve(machine, p.home_rho, machine.home_q)
    S_home = sensitivity.of_configurations(machine, home.q[None])[0]
    return Reference(data, closed, feasible, S, sigma, det, _pose_vector(home), S_home)


def machine_result(spec: MachineSpec, ref: Reference, plan: sampling.Plan, collisions: str) -> dict:
    """One machine's entry of ``tolerance.json``: deviations, volume and its change, exact and linear pose errors."""
    p = params.from_dict(spec.raw, source=spec.source)
    data = sampling.load(spec.out)
    names = constraint_names(collisions)
    feasible = volumes.feasible_mask(data, 0, names, ())
    det = np.zeros(len(feasible))
    det[feasible] = volumes.jacobian_det(data["tangent"][feasible], "P", 0.0)
    weight = plan.weight_m3
    home = closure.build(p)
    home_pose = _pose_vector(closure.solve(home, p.home_rho, home.home_q))
    home_offset = home_pose[:3] - ref.home_pose[:3]
    exact = pose_error.errors_between(data["pose"], ref.data["pose"], ref.closed, home_offset)
    # the linear model: the reference pose plus S delta (delta: every deviation of this machine)
    delta = tl.deviation_vector(p.deviations)
    change = np.einsum("nok,k->no", np.nan_to_num(ref.S), delta)
    home_change = ref.S_home @ delta
    linear = pose_error.errors_between(
        np.concatenate([ref.data["pose"][:, :3] + change[:, :3], ref.data["pose"][:, 3:] + change[:, 3:]], axis=1),
        ref.data["pose"],
        ref.closed,
        home_change[:3],
    )
    exact_summary = pose_error.summary(exact, feasible)
    linear_summary = pose_error.summary(linear, feasible)
    compared = {}
    for key, value in exact_summary.items():
        if key in ("samples", "ideal_unassemblable"):
            continue
        lin = linear_summary[key]
        compared[key] = {
            "linear": lin,
            "exact": value,
            "ratio": (lin / value) if lin is not None and value not in (None, 0.0) else None,
        }
    diff = det - ref.det
    return {
        "name": spec.name,
        "deviations": p.deviations.as_dict(),
        "volume_m3": float(weight * det.sum()),
        "volume_change_m3": float(weight * diff.sum()),
        "volume_change_stderr_m3": volumes.standard_error(plan, diff, data["rho_mm"]),
        "pose_error": exact_summary,
        "linear_vs_exact": compared,
        "feasible_samples": int(feasible.sum()),
        "dir": Path(spec.out).name,
    }


def distributions(machines: list[dict]) -> dict:
    """Mean, p95 and max over the machines of the volume, its change and every pose-error statistic."""
    valid = [m for m in machines if "volume_m3" in m]
    series: dict[str, list[float]] = {}
    for m in valid:
        for key in ("volume_m3", "volume_change_m3"):
            series.setdefault(key, []).append(m[key])
        for key, value in m["pose_error"].items():
            if key not in ("samples", "ideal_unassemblable") and value is not None:
                series.setdefault(key, []).append(value)
    return {
        key: {"mean": float(np.mean(v)), "p95": float(np.percentile(v, 95)), "max": float(np.max(v)), "n": len(v)}
        for key, v in series.items()
    }

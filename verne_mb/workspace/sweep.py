"""Design and tool-length sweeps on dask.distributed.

The cartesian product of the values given for some model-file keys is
sampled as ``verne-mb sample`` does, each variant in its own run directory
under ``<out>/variants``, its chunks spread over a dask cluster (a
``LocalCluster`` sized to the machine, or an existing scheduler). Finished
chunks and variants are reused on a rerun. Each variant is validated like a
model file; an invalid one is reported and skipped.

Keys are dotted paths into the model file (``L1``, ``housings.A11.psi``),
and reach the components of the ``[deviations]`` table (present or not in
the base model): ``deviations.L22`` (mm), ``deviations.A11.x`` (``.x .y .z``
of a joint centre offset, mm), ``deviations.guideway1.a`` (``.a .b`` of a
guideway tilt, deg). A deviation value beyond the plausibility bound of
:func:`verne_mb.model.params.deviation_bound` is refused before anything runs.

Sensitivity: for each swept key, the change of every volume per unit change
of the key (m^3 per mm or per degree), by a least-squares line through the
variants that differ from the base variant in that key only.
"""

from __future__ import annotations

import contextlib
import copy
import hashlib
import itertools
import json
import logging
import math
import signal
import time
from pathlib import Path

import numpy as np

from verne_mb import files, workers
from verne_mb.exceptions import InputError, ModelFileError
from verne_mb.figures import pyplot, save
from verne_mb.kinematics import closure
from verne_mb.model import params
from verne_mb.workspace import sampling

#: Most variants (combinations of swept values) in one sweep.
MAX_VARIANTS = 1000


def parse_param(text: str) -> tuple[str, list[float]]:
    """Parse one swept key and its values: ``KEY=V1,V2,...`` -> (key, values).

    Args:
        text: the option's value; the key may be dotted (``housings.A11.psi``),
            the values are finite numbers (mm or deg, as in the model file),
            each given once.

    Raises:
        InputError: malformed, non-numeric, non-finite or repeated values (names ``swept``).
    """
    if "=" not in text:
        raise InputError(f"expected KEY=V1,V2,..., got {text!r}", parameter="swept", value=text)
    key, _, values = text.partition("=")
    key = key.strip()
    try:
        vals = [float(v) for v in values.split(",") if v.strip()]
    except ValueError:
        raise InputError(f"{key}: the values must be numbers, got {values!r}", parameter="swept", value=key) from None
    if not key or not vals:
        raise InputError(f"expected KEY=V1,V2,..., got {text!r}", parameter="swept", value=text)
    if not all(math.isfinite(v) for v in vals):
        raise InputError(f"{key}: the values must be finite numbers, got {values!r}", parameter="swept", value=text)
    if len(set(vals)) != len(vals):
        raise InputError(f"{key}: a value is given twice in {values!r}", parameter="swept", value=key)
    return key, vals


#: Component names of the ``[deviations]`` values, by their number of components.
_COMPONENTS = {3: ("x", "y", "z"), 2: ("a", "b")}


def _deviation_path(key: str) -> tuple[str, int | None, float, str] | None:
    """``deviations.NAME[.c]`` -> (NAME, component index or None, bound, unit); None for another key.

    Raises:
        InputError: an unknown deviation name or component (names ``swept``).
    """
    parts = key.split(".")
    if parts[0] != "deviations":
        return None
    name = parts[1] if len(parts) > 1 else ""
    try:
        bound, unit, n = params.deviation_bound(name)
    except KeyError:
        raise InputError(
            f"{key!r} is not a deviation key (deviations.A11.x ... deviations.B32.z, "
            f"deviations.L11 ... deviations.L32, deviations.guideway1.a ... deviations.guideway3.b)",
            parameter="swept",
            value=key,
        ) from None
    if n == 1:
        if len(parts) != 2:
            raise InputError(f"{key!r}: deviations.{name} is one number (no component)", parameter="swept", value=key)
        return name, None, bound, unit
    names = _COMPONENTS[n]
    if len(parts) != 3 or parts[2] not in names:
        raise InputError(
            f"{key!r}: give a component of deviations.{name}: {', '.join(names)}", parameter="swept", value=key
        )
    return name, names.index(parts[2]), bound, unit


def _set_deviation(raw: dict, key: str, value: float) -> bool:
    """Set a ``deviations.*`` key in ``raw`` (creating the table or the vector at zero); False for another key."""
    path = _deviation_path(key)
    if path is None:
        return False
    name, index, _, _ = path
    table = raw.setdefault("deviations", {})
    if not isinstance(table, dict):
        raise InputError(f"{key!r}: the model's deviations is not a table", parameter="swept", value=key)
    if index is None:
        table[name] = value
    else:
        n = params.deviation_bound(name)[2]
        current = table.get(name, [0.0] * n)
        vector = list(current) if isinstance(current, list) and len(current) == n else [0.0] * n
        vector[index] = value
        table[name] = vector
    return True


def _check_deviation_values(key: str, values: list[float]) -> None:
    """Refuse a swept deviation value beyond its plausibility bound (names ``swept``)."""
    path = _deviation_path(key)
    if path is None:
        return
    _, _, bound, unit = path
    for v in values:
        if abs(v) > bound:
            raise InputError(
                f"{key}: {v:g} {unit} is implausible for a manufacturing error (at most {bound:g} {unit})",
                parameter="swept",
                value=key,
            )


def _set(raw: dict, key: str, value: float) -> None:
    if _set_deviation(raw, key, value):
        return
    node = raw
    *head, last = key.split(".")
    for k in head:
        if not isinstance(node, dict) or k not in node:
            raise InputError(f"{key!r} is not a key of the model file", parameter="swept", value=key)
        node = node[k]
    if not isinstance(node, dict) or last not in node or isinstance(node[last], (dict, list, str)):
        raise InputError(f"{key!r} is not a numeric key of the model file", parameter="swept", value=key)
    node[last] = value


def _get(raw: dict, key: str) -> float:
    path = _deviation_path(key)
    if path is not None:  # an absent deviation is zero
        name, index, _, _ = path
        value = raw.get("deviations", {}).get(name, 0.0 if index is None else [0.0, 0.0, 0.0])
        return float(value if index is None else value[index])
    node = raw
    for k in key.split("."):
        node = node[k]
    return float(node)


def variants(base: params.Params, swept: list[tuple[str, list[float]]]) -> list[dict]:
    """Every combination of the swept values, each validated as a model file.

    Args:
        base: the model the variants start from.
        swept: [(key, values)] from :func:`parse_param`.

    Returns:
        One ``{"params": {key: value}, "raw": model dict, "error": message or None}``
        per combination.

    Raises:
        InputError: a key that is not a numeric key of the model file, a
            deviation value beyond its plausibility bound, a key given twice,
            or more than :data:`MAX_VARIANTS` combinations (names ``swept``).
    """
    keys = [key for key, _ in swept]
    twice = next((key for key in keys if keys.count(key) > 1), None)
    if twice is not None:
        raise InputError(f"the key {twice} is given twice", parameter="swept", value=twice)
    count = math.prod(len(vals) for _, vals in swept)
    if count > MAX_VARIANTS:
        raise InputError(f"{count} combinations of values; at most {MAX_VARIANTS}", parameter="swept", value=count)
    for key, vals in swept:
        _set(copy.deepcopy(base.raw), key, 0.0)  # the key exists and is numeric
        _check_deviation_values(key, vals)
    out = []
    for combo in itertools.product(*(vals for _, vals in swept)):
        raw = copy.deepcopy(base.raw)
        values = {}
        for (key, _), v in zip(swept, combo):
            _set(raw, key, v)
            values[key] = v
        entry = {"params": values, "raw": raw, "error": None}
        try:
            params.from_dict(raw, source=base.source)
        except ModelFileError as exc:
            entry["error"] = str(exc)
        out.append(entry)
    return out


def _variant_dir(out: Path, values: dict) -> Path:
    tag = "_".join(f"{k}={v:g}" for k, v in values.items()) or "nominal"
    digest = hashlib.sha256(json.dumps(values, sort_keys=True).encode()).hexdigest()[:8]
    return out / "variants" / f"{tag}_{digest}"


def _home_check(raw: dict, source) -> str | None:
    """The model must assemble at its home pose (a multibody check, on the client)."""
    try:
        closure.build(params.from_dict(raw, source=source))
    except ModelFileError as exc:
        return str(exc)
    return None


def run(
    base: params.Params,
    swept,
    plan: sampling.Plan,
    tools,
    collisions: str,
    out_dir,
    *,
    scheduler: str | None = None,
    n_workers: int | None = None,
    progress=None,
) -> dict:
    """Run the sweep; returns (and writes) ``sweep.json``.

    The output directory is locked for the whole sweep (a second sweep on
    it is refused while this one lives).

    Args:
        base: the model file the variants start from.
        swept: [(key, values)] from :func:`parse_param`.
        plan: the sampling plan (the same for every variant).
        tools: tool lengths, mm.
        collisions: ``"coal"`` or ``"paper"``.
        out_dir: output directory.
        scheduler: address of an existing dask scheduler; None starts a
            LocalCluster of single-threaded worker processes.
        n_workers: the LocalCluster's size (default: the cores).
        progress: called with (finished chunks, total chunks).

    Raises:
        InputError: a bad argument (``swept``, ``workers``, ``samples``,
            ``tools``, ``out_dir``), naming it.
    """
    cluster_size = sampling.check_workers(n_workers)
    entries = variants(base, swept)
    _check_total_samples(len(entries), plan)
    with files.locked_directory(out_dir, "out_dir") as out:
        t0 = time.perf_counter()
        runs = _prepare_variants(entries, base.source, plan, tools, collisions, out)
        _compute_missing_chunks(runs, plan, scheduler, cluster_size, progress)
        result = {
            "base_model": params.shown_path(base.source),
            "swept": {k: v for k, v in swept},
            "collisions": collisions,
            "plan": plan.describe(),
            "tools_mm": [float(t) for t in tools],
            "variants": _variant_items(entries, runs, out, t0, n_workers or 0),
        }
        result["sensitivity"] = sensitivity(base, swept, result["variants"])
        result["elapsed_s"] = time.perf_counter() - t0
        files.write_json(out / "sweep.json", result)
    return result


def _check_total_samples(n_variants: int, plan: sampling.Plan) -> None:
    """Refuse a sweep of more samples in all than :data:`verne_mb.workspace.sampling.MAX_SAMPLES`.

    Raises:
        InputError: too many samples (names ``samples``).
    """
    total_samples = n_variants * plan.samples
    if total_samples > sampling.MAX_SAMPLES:
        raise InputError(
            f"{n_variants} variants of {plan.samples} samples make {total_samples:.3g}; "
            f"at most {sampling.MAX_SAMPLES:.0e} in one sweep",
            parameter="samples",
            value=plan.samples,
        )


def _prepare_variants(entries: list[dict], source, plan, tools, collisions: str, out) -> dict:
    """Check each variant at its home pose and prepare the run of each valid one in its own folder.

    Sets each entry's ``error`` (the home check's, if any) and, for a valid one, its ``dir``.

    Returns:
        per entry number its prepared run (:func:`verne_mb.workspace.sampling.prepare`).
    """
    runs: dict[int, sampling.PreparedRun] = {}  # entry number -> its prepared run
    for i, e in enumerate(entries):
        if e["error"] is None:
            e["error"] = _home_check(e["raw"], source)
        if e["error"] is not None:
            continue
        p = params.from_dict(e["raw"], source=source)
        e["dir"] = _variant_dir(out, e["params"])
        runs[i] = sampling.prepare(p, plan, tools, collisions, e["dir"])
    return runs


def _compute_missing_chunks(runs: dict, plan, scheduler, cluster_size: int, progress) -> None:
    """Compute on dask the chunks the prepared runs miss; ``progress`` is called with (finished, total) chunks."""
    jobs = [job for pr in runs.values() for job in pr.jobs]
    total = plan.n_chunks * len(runs)
    done = total - len(jobs)
    if progress:
        progress(done, total)
    if jobs:
        _compute_on_dask(jobs, scheduler, cluster_size, done, total, progress)


def _variant_items(entries: list[dict], runs: dict, out, t0: float, n_workers: int) -> list[dict]:
    """``sweep.json``'s ``variants``: per variant its parameters and its error or its results and folder.

    Each valid run is finished (:func:`verne_mb.workspace.sampling.finish`, no meshes) with the time
    since ``t0`` (``time.perf_counter()``, s).
    """
    items = []
    for i, e in enumerate(entries):
        item = {"params": e["params"], "valid": e["error"] is None}
        if e["error"] is not None:
            item["error"] = e["error"]
        else:
            summary = sampling.finish(runs[i], time.perf_counter() - t0, n_workers, meshes=False)
            item["results"] = summary["results"]
            item["dir"] = str(e["dir"].relative_to(out))
        items.append(item)
    return items


@contextlib.contextmanager
def dask_client(scheduler: str | None, n_workers: int):
    """A dask client of the scheduler at ``scheduler``, or of a LocalCluster of ``n_workers`` processes.

    The LocalCluster's processes are single-threaded; client and cluster are closed on leaving the context.
    """
    # lazy: dask.distributed takes about a second to import and only sweeps and tolerance studies need it
    from dask.distributed import Client, LocalCluster

    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        # the worker processes inherit SIGINT ignored: a Ctrl-C at the terminal interrupts this process
        # only, which closes the cluster (and no worker prints a traceback). Blocked meanwhile, a Ctrl-C
        # during the start waits for the handler to be back.
        with workers.sigint_blocked():
            handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
            try:
                cluster = LocalCluster(
                    n_workers=n_workers,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=None,
                    silence_logs=logging.ERROR,  # a cancelled task's warning on Ctrl-C is not news
                )
            finally:
                signal.signal(signal.SIGINT, handler)
        client = Client(cluster)
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _compute_on_dask(
    jobs: list[sampling.ChunkJob], scheduler: str | None, n_workers: int, done: int, total: int, progress
) -> None:
    """Compute the chunk jobs on a dask cluster (the given scheduler or a LocalCluster)."""
    from dask.distributed import as_completed

    with dask_client(scheduler, n_workers) as client:
        futures = client.map(sampling.compute_chunk, jobs, pure=False)
        for _ in as_completed(futures):
            done += 1
            if progress:
                progress(done, total)


def sensitivity(base: params.Params, swept, items) -> dict:
    """dV/dkey for each swept key and each (tool, point), m^3 per mm or per degree.

    The slope of the least-squares line through the valid variants that
    share the base values of every other key (the nominal value if swept,
    else the first).

    Args:
        base: the base model.
        swept: [(key, values)].
        items: the sweep's ``variants`` entries.
    """
    base_values = {}
    for key, vals in swept:
        nominal = _get(base.raw, key)
        base_values[key] = nominal if nominal in vals else vals[0]
    out = {}
    for key, _ in swept:
        line = [
            it for it in items if it["valid"] and all(it["params"][k] == v for k, v in base_values.items() if k != key)
        ]
        if len(line) < 2:
            continue
        xs = np.array([it["params"][key] for it in line])
        slopes = []
        for r0 in line[0]["results"]:
            ys = np.array(
                [
                    next(
                        r["volume_m3"]
                        for r in it["results"]
                        if r["tool_mm"] == r0["tool_mm"] and r["point"] == r0["point"]
                    )
                    for it in line
                ]
            )
            slope = float(np.polyfit(xs, ys, 1)[0]) if np.ptp(xs) > 0 else float("nan")
            slopes.append({"tool_mm": r0["tool_mm"], "point": r0["point"], "dV_dkey_m3_per_unit": slope})
        out[key] = {"at": {k: v for k, v in base_values.items() if k != key}, "values": xs.tolist(), "slopes": slopes}
    return out


def plot_sensitivity(result: dict, path) -> Path:
    """Bar chart of dV/dkey (the first tool, P and U) per swept key, as a PNG.

    Args:
        result: the sweep's result (``sweep.json``).
        path: the PNG file to write (atomically).

    Returns:
        The path written.
    """
    plt = pyplot()
    sens = result["sensitivity"]
    keys = list(sens)
    tool = result["tools_mm"][0]
    fig, ax = plt.subplots(figsize=(max(5, 1.6 * len(keys) + 2), 4))
    w = 0.38
    for i, point in enumerate(("P", "U")):
        vals = [
            next(
                (s["dV_dkey_m3_per_unit"] for s in sens[k]["slopes"] if s["tool_mm"] == tool and s["point"] == point),
                np.nan,
            )
            for k in keys
        ]
        ax.bar(np.arange(len(keys)) + (i - 0.5) * w, vals, w, label=point)
    ax.set_xticks(np.arange(len(keys)), keys)
    ax.axhline(0, color="k", lw=0.5)
    ax.set_ylabel("dV / dkey (m^3 per mm or deg)")
    ax.set_title(f"Workspace volume sensitivity, tool {tool:g} mm")
    ax.legend()
    fig.tight_layout()
    return save(fig, Path(path), 100)

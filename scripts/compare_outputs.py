"""Whether two output folders hold the same results, file by file, the times aside.

Walks both folders (sampling runs, report folders: any tree ``verne-mb``
writes) and compares every file found in either: ``.npz`` array by array
(names, dtype, shape and bytes: bit for bit, NaN included), ``.json`` as
objects with the timing fields left out (their keys, see
:data:`TIMING_KEYS`, at any depth, and a report's ``stages`` and
``provenance``), every
other file byte for byte (STL surfaces, CSV tables). Lock files, temporary
files and, unless ``--cache``, the report's ``.cache`` folder are skipped;
``--skip NAME`` skips more (a file or folder name, e.g. ``index.html``,
whose page quotes the stages' times).

Prints one line per difference and a count; exits 1 if anything differs.

    python scripts/compare_outputs.py DIR_A DIR_B [--cache] [--skip NAME ...]
    python scripts/compare_outputs.py --run-models [--step MM | --samples N] [--workers N]

``--run-models`` instead samples the nominal model in both interference
models twice in a temporary folder, once with ``sampling.run`` per model
and once with ``sampling.run_models`` (one pass over the chunks), and
compares the run folders of each model as above.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
from pathlib import Path

import numpy as np

#: Keys of a JSON object that hold how long the run took (s, or per s) and nothing else: these, and the
#: worker totals ``sampling_<key>_in_workers``. Results that are times or speeds (``machining_time_s``,
#: ``max_slider_speed_mm_s``) are compared.
TIMING_KEYS = {
    "seconds",
    "timings",
    "samples_per_s",
    "elapsed_s",
    "compute_s",
    "cpu_s",
    "start_s",
    "chunks_s",
    "prepare_s",
    "sampling_s",
    "verification_sampling_s",
    "verify_s",
    "search_s",
    "fit_s",
    "figures_s",
    "results_s",
    "sensitivities_s",
    "synthesis_s",
    "linear_and_corners_s",
}
#: Keys of a report's ``report.json`` that hold the run and not its results.
RUN_KEYS = {"stages", "provenance"}
_SKIPPED = {".lock"}


def _files(root: Path, skip: set[str]) -> set[str]:
    found = set()
    for f in root.rglob("*"):
        rel = f.relative_to(root)
        if f.is_file() and not (set(rel.parts) & skip) and ".tmp" not in f.name:
            found.add(str(rel))
    return found


def _is_time(key: str) -> bool:
    return key in TIMING_KEYS or re.fullmatch(r"sampling_\w+_in_workers", key) is not None


def _without_times(obj, top: bool = True):
    if isinstance(obj, dict):
        return {k: _without_times(v, False) for k, v in obj.items() if not _is_time(k) and not (top and k in RUN_KEYS)}
    if isinstance(obj, list):
        return [_without_times(v, False) for v in obj]
    return obj


def _npz_differences(a: Path, b: Path) -> list[str]:
    with np.load(a) as za, np.load(b) as zb:
        if set(za.files) != set(zb.files):
            return [f"arrays {sorted(set(za.files) ^ set(zb.files))} in one file only"]
        out = []
        for k in sorted(za.files):
            if k == "compute_s":
                continue
            x, y = za[k], zb[k]
            if x.dtype != y.dtype or x.shape != y.shape or x.tobytes() != y.tobytes():
                out.append(f"array {k!r} differs")
        return out


def differences(a: Path, b: Path, skip: set[str]) -> list[str]:
    """Every difference between the folders ``a`` and ``b``, one line each (``skip``: names left out)."""
    fa, fb = _files(a, skip), _files(b, skip)
    out = [f"{rel}: only in {a if rel in fa else b}" for rel in sorted(fa ^ fb)]
    for rel in sorted(fa & fb):
        x, y = a / rel, b / rel
        if x.suffix == ".npz":
            out += [f"{rel}: {d}" for d in _npz_differences(x, y)]
        elif x.suffix == ".json":
            if _without_times(json.loads(x.read_text())) != _without_times(json.loads(y.read_text())):
                out.append(f"{rel}: differs (times aside)")
        elif x.read_bytes() != y.read_bytes():
            out.append(f"{rel}: bytes differ")
    return out


def _run_models(args) -> list[str]:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from verne_mb.model import params
    from verne_mb.workspace import sampling

    p = params.load()
    plan = (
        sampling.Plan.make(p, step_mm=args.step)
        if args.samples is None
        else sampling.Plan.make(p, samples=args.samples, chunk_size=1024)
    )
    models = ("paper", "coal")
    out = []
    with tempfile.TemporaryDirectory(prefix="compare_run_models_") as tmp:
        tmp = Path(tmp)
        for m in models:
            sampling.run(p, plan, p.tool_lengths, m, tmp / "one" / m, workers=args.workers)
        sampling.run_models(p, plan, p.tool_lengths, {m: tmp / "both" / m for m in models}, workers=args.workers)
        for m in models:
            n = len(_files(tmp / "one" / m, _SKIPPED))
            found = differences(tmp / "one" / m, tmp / "both" / m, _SKIPPED)
            print(f"{m}: {plan.samples} samples, {n} files compared, {len(found)} differences")
            out += [f"{m}/{d}" for d in found]
    return out


def main() -> None:
    """Compare and print; exit 1 on any difference."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("dirs", nargs="*", type=Path, help="the two folders")
    ap.add_argument("--cache", action="store_true", help="also compare the .cache folders")
    ap.add_argument("--skip", action="append", default=[], help="a file or folder name to leave out")
    ap.add_argument("--run-models", action="store_true", help="compare sampling.run with sampling.run_models")
    ap.add_argument("--step", type=float, default=40.0, help="grid step of --run-models, mm")
    ap.add_argument("--samples", type=int, default=None, help="a random plan of --run-models instead")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    if args.run_models:
        found = _run_models(args)
    else:
        if len(args.dirs) != 2:
            ap.error("expected two folders (or --run-models)")
        skip = _SKIPPED | set(args.skip) | (set() if args.cache else {".cache"})
        found = differences(args.dirs[0], args.dirs[1], skip)
    for line in found:
        print(line)
    print(f"{len(found)} differences")
    sys.exit(1 if found else 0)


if __name__ == "__main__":
    main()

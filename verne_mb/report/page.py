"""The verification report: forward sampling against the geometric method.

``build(p, out_dir)`` runs the report's stages (:mod:`verne_mb.report.stages`):
forward sampling in both interference models, the geometric method, the
comparison of both with it, the singularity margins; each is kept in the
cache folder (default ``<out>/.cache``) and reused by a rerun whose inputs
are unchanged. It writes what a reader needs: ``index.html`` (the page; its
figures are the PNG files of ``figures/``, its 3-D viewer ``viewer.html``),
``report.json`` (every table of the page), ``compare_<model>.json`` and the
workspace surfaces of the coal model (``meshes/``, STL in mm). Lengths in
mm, volumes in m^3, angles in degrees.
"""

from __future__ import annotations

import datetime
import functools
import html
import importlib.metadata
import os
import subprocess
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

import verne_mb
from verne_mb import files, ties
from verne_mb.geometric import method as geometric
from verne_mb.kinematics import closure
from verne_mb.kinematics.status import Status
from verne_mb.model import symbols
from verne_mb.model import tolerances as tl
from verne_mb.model.params import Params
from verne_mb.report import analysis, compare, figures, viewer
from verne_mb.report.stages import Event, Runner, Stage, code_digest, digest
from verne_mb.tolerance import section
from verne_mb.verdict.checker import Checker
from verne_mb.verdict.constraints import REGISTRY
from verne_mb.workspace import sampling, usable, volumes

MODELS = ("paper", "coal")
#: Points of each workspace cloud drawn in the 3-D viewer (a random subset of the feasible samples).
VIEWER_POINTS = 12_000
#: Spacing of the multibody verification points of the usable box and cube: on their faces, inside (mm).
USABLE_FACE_MM, USABLE_INNER_MM = 10.0, 50.0
#: The packages whose versions the page states.
PACKAGES = ("pin", "coal", "numpy", "scipy", "shapely", "matplotlib", "meshcat", "scikit-image", "trimesh")
_REPO = Path(verne_mb.__file__).resolve().parents[1]
#: What each constraint name means (the registry's own words), for the codes the findings quote.
CONSTRAINT_MEANINGS = {c.name: c.meaning for c in REGISTRY}


def _cause_list(causes: dict, explained: set) -> str:
    """``code (count)`` per cause, most frequent first; a code's meaning follows its first appearance on the page."""
    parts = []
    for k, v in sorted(causes.items(), key=lambda kv: (-kv[1], kv[0])):
        meaning = compare.CAUSES.get(k) or CONSTRAINT_MEANINGS.get(k)
        parts.append(f"{k} ({v}: {meaning})" if meaning and k not in explained else f"{k} ({v})")
        explained.add(k)
    return "; ".join(parts)


def findings(tables, compare_results) -> str:
    """The findings, generated from the numbers: one short item a line, each starting with ``- ``."""

    def rows(model, point="P"):
        return [r for r in tables if r["model"] == model and r["point"] == point]

    def causes_of(model):
        total: dict = {}
        for r in compare_results[model]["results"]:
            if r["point"] == "P":
                for k, v in r["causes"].items():
                    total[k] = total.get(k, 0) + v
        return total

    def checked(model_rows):
        return sum(r.get("sampled_poses", 0) + r.get("geometric_points", 0) for r in model_rows)

    paper, coal = rows("paper"), rows("coal")
    dv = [abs(r["volume_sampled_m3"] - r["volume_geometric_m3"]) / r["volume_geometric_m3"] for r in paper]
    loss = [(r["tool_mm"], 1 - r["volume_sampled_m3"] / r["volume_geometric_m3"]) for r in coal]
    coal_all = [r for r in tables if r["model"] == "coal"]  # P and U: the figure the section below quotes too
    largest = _largest_hausdorff(coal_all)
    explained: set = set()
    items = [
        "The paper's interference model (its inequalities 7 and 9): forward sampling of the multibody model and the "
        f"paper's geometric method agree; the volumes of P differ by at most {100 * max(dv):.2f}% over the tool "
        f"lengths and the sets overlap with an intersection over union of at least {min(r['iou'] for r in paper):.4f}.",
        f"Of the {checked(paper)} points checked one by one there, those in one set only are explained by: "
        + (_cause_list(causes_of("paper"), explained) or "nothing")
        + ".",
        "The real shapes checked by coal: the machine reaches "
        + ", ".join(f"{100 * (1 - f):.1f}%" for _, f in loss)
        + " of the geometric method's volume of P for tool lengths "
        + ", ".join(f"{t:g}" for t, _ in loss)
        + " mm.",
        f"Of the {checked(coal)} points checked one by one with coal, the disagreements are: "
        + (_cause_list(causes_of("coal"), explained) or "none")
        + ".",
    ]
    if largest is not None:
        items.append(
            f"The two boundaries lie up to {largest['hausdorff_mm']:.0f} mm apart (coal model, "
            f"{_hausdorff_sentence(coal_all)})."
        )
    return "\n".join("- " + item for item in items)


def headline(usable_rows: list[dict] | None) -> str:
    """The first answer of the page: the usable machining box at the first tool length, and what bounds it."""
    if not usable_rows:
        return ""
    r = usable_rows[0]
    box, cube = r["largest_box"], r["largest_cube"]
    if box.get("min_mm") is None:
        return f"With a tool of {r['tool_mm']:g} mm the tool tip has no usable machining box."
    size = " x ".join(f"{v:.0f}" for v in box["size_mm"])
    text = (
        f"Usable machining box with a tool of {r['tool_mm']:g} mm: {size} mm (x, y, z), {box['volume_m3']:.4f} m^3, "
        + ("verified" if box["verified"] else "NOT verified")
        + " by the full multibody verdict"
        + (f"; largest cube {cube['edge_mm']:.0f} mm" if cube.get("edge_mm") else "")
        + "."
    )
    faces = box.get("beyond_faces") or {}
    binding: dict[str, list[str]] = {}
    for face, f in faces.items():
        for cause in sorted(f["causes"], key=lambda c: (-f["causes"][c], c))[:2]:
            binding.setdefault(cause, []).append(face)
    if binding:
        order = sorted(binding, key=lambda c: (-len(binding[c]), c))
        text += (
            " What bounds it, one voxel beyond each face (x-, x+, ...: the lower and upper face along each machine "
            "axis, z down): "
            + "; ".join(
                f"{c} beyond {', '.join(binding[c])} (the rule: {CONSTRAINT_MEANINGS.get(c) or usable.TIP_CAUSES[c]})"
                if c in CONSTRAINT_MEANINGS or c in usable.TIP_CAUSES
                else f"{c} beyond {', '.join(binding[c])}"
                for c in order
            )
            + "."
        )
    return text


def _largest_hausdorff(rows) -> dict | None:
    """The row of ``rows`` with the largest Hausdorff distance (ties: the first in the table's order), or None."""
    rows = [r for r in rows if r.get("hausdorff_mm") is not None and r.get("hausdorff_at_mm")]
    if not rows:
        return None
    return rows[ties.argbest([r["hausdorff_mm"] for r in rows], largest=True, atol=ties.DISTANCE_TIE_MM)]


def _hausdorff_sentence(rows) -> str:
    """Where the largest Hausdorff distance of ``rows`` lies and what the multibody verdict fails there."""
    r = _largest_hausdorff(rows)
    if r is None:
        return "no distance"
    at, to = r["hausdorff_at_mm"], r["hausdorff_to_mm"]
    side = "forward-sampled" if r["hausdorff_on"] == "sampled" else "geometric"
    other = "geometric" if side == "forward-sampled" else "forward-sampled"
    why = ", ".join(r.get("hausdorff_violations") or []) or "nothing"
    return (
        f"largest at tool {r['tool_mm']:g} mm, point {r['point']}: the {side} boundary at x = {at[0]:.0f}, "
        f"y = {at[1]:.0f}, z = {at[2]:.0f} mm lies {r['hausdorff_mm']:.0f} mm from the {other} boundary, "
        f"whose nearest voxel is at x = {to[0]:.0f}, y = {to[1]:.0f}, z = {to[2]:.0f} mm; between the two the "
        f"multibody verdict fails {why}"
    )


def _xyz(v) -> str:
    return "-" if not v else ", ".join(f"{c:.0f}" for c in v)


def _hausdorff_rows(rows) -> str:
    e = html.escape
    return "".join(
        f"<tr><td>{r['tool_mm']:g}</td><td>{r['point']}</td><td>{_hausdorff(r['hausdorff_mm'])}</td>"
        f"<td>{e(r.get('hausdorff_on') or '-')}</td><td>{_xyz(r.get('hausdorff_at_mm'))}</td>"
        f"<td>{_xyz(r.get('hausdorff_to_mm'))}</td>"
        f'<td class="text">{e(", ".join(r.get("hausdorff_violations") or []) or "nothing")}</td></tr>'
        for r in rows
    )


def _hausdorff_common(rows) -> str:
    """A sentence on what every row's farthest place has in common (from the numbers)."""
    rows = [r for r in rows if r.get("hausdorff_at_mm")]
    if not rows:
        return ""
    common = set(rows[0].get("hausdorff_violations") or [])
    for r in rows[1:]:
        common &= set(r.get("hausdorff_violations") or [])
    d = [r["hausdorff_mm"] for r in rows]
    z_p = [r["hausdorff_at_mm"][2] for r in rows if r["point"] == "P"]
    text = f"The largest distance is {min(d):.0f} to {max(d):.0f} mm over these rows"
    if z_p:
        text += f"; for P its place lies at z = {min(z_p):.0f} to {max(z_p):.0f} mm"
    if common:
        pairs = sorted(c for c in common if "-" in c)
        text += (
            ", and in every row the multibody verdict fails "
            + ", ".join(sorted(common))
            + " there"
            + (
                f": the real shapes ({', '.join(pairs)}) cut off workspace that the paper's inequalities "
                "(Eqs. 7, 9: the platform's top against the hood, the tool tip against the table) keep"
                if pairs
                else ""
            )
        )
    return text + "."


def _model_digest(p: Params) -> str:
    return digest(p.raw)


def _relative(path) -> str:
    """A path as the report may print it: relative to the repository, else its file name only."""
    if path is None:
        return "the nominal model"
    path = Path(path).resolve()
    try:
        return str(path.relative_to(_REPO))
    except ValueError:
        return path.name


def _git(argv: list[str]) -> str:
    """What the git command line ``argv`` prints when run in the repository, stripped (10 s at most).

    Raises:
        OSError, subprocess.SubprocessError: git cannot be run or takes longer.
    """
    git, *args = argv
    return subprocess.run(
        [git, "-C", str(_REPO), *args], capture_output=True, text=True, timeout=10, check=False
    ).stdout.strip()


def provenance() -> dict:
    """The date, the commit of the repository (if any) and the package versions."""
    try:
        commit = _git(["git", "rev-parse", "--short=12", "HEAD"])
        dirty = _git(["git", "status", "--porcelain", "--untracked-files=no"])
    except (OSError, subprocess.SubprocessError):
        commit, dirty = "", ""
    versions = {"verne_mb": verne_mb.__version__}
    for name in PACKAGES:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    # SOURCE_DATE_EPOCH (the reproducible-builds convention): a fixed date, so two runs write the same page
    epoch = os.environ.get("SOURCE_DATE_EPOCH", "")
    when = (
        datetime.datetime.fromtimestamp(int(epoch), datetime.UTC)
        if epoch.isdigit()
        else datetime.datetime.now(datetime.UTC)
    )
    return {
        "date": when.strftime("%Y-%m-%d %H:%M UTC"),
        "commit": (commit + (" (with local changes)" if dirty else "")) if commit else "unknown (not a git checkout)",
        "versions": versions,
    }


def build(
    p: Params,
    out_dir,
    *,
    step_mm: float = 20.0,
    tools: Sequence[float] | None = None,
    workers: int | None = None,
    progress: Callable[[Event], None] | None = None,
    cache_dir: str | Path | None = None,
    tolerances: tl.Tolerances | None = None,
    one_process: bool = False,
) -> dict:
    """Run the stages and write the report; returns ``report.json``'s object.

    Args:
        p: the model.
        out_dir: the report directory.
        step_mm: grid step of the forward sampling (both models), mm.
        tools: tool lengths l_u, mm (default: the model's).
        workers: worker processes (sampling and comparison; default the cores).
        progress: called with every :class:`verne_mb.report.stages.Event`.
        cache_dir: the cache folder (default ``<out_dir>/.cache``).
        tolerances: the tolerance file of the "Manufacturing tolerances" section
            (:class:`verne_mb.model.tolerances.Tolerances`; default ``models/tolerances.toml``).
        one_process: run every stage in this process (with ``workers=1`` a profile then holds all the work).
    """
    t0 = time.perf_counter()
    out, runner = _prepare(out_dir, cache_dir, progress, one_process)
    with runner:
        workers = sampling.check_workers(workers)
        tools = tuple(float(t) for t in (tools if tools is not None else p.tool_lengths))
        plan = sampling.Plan.make(p, step_mm=step_mm)
        model = _model_digest(p)
        # the longest stages first: the geometric method (one process) and the tolerance section beside the
        # sampling (its workers), then the usable volume beside the comparison (its workers); the comparison
        # and the slices share one geometric model (its regions built once, in this process: gm)
        geo_dir, geo_result = _start_geometric(runner, p, tools, model)
        tol, tol_dir, tol_result = _start_tolerance(runner, p, model, tolerances)
        run_dirs, summaries = _run_sampling(runner, p, plan, tools, model, workers)
        names = {m: summaries[m]["constraints"] for m in MODELS}
        run_data = _run_data_loader(run_dirs, names)
        checker = Checker(closure.build(p))
        usable_wait = _usable_stages(runner, p, run_dirs["coal"], tools, checker)
        gm = functools.cache(lambda: compare.shared_geometric_model(p, _feasible_poses(run_data)))
        geo = geo_result()
        # the margins and the slices read the sampling only: they run beside the comparison
        margins_wait = _start_margins(runner, checker, run_data)
        slices_wait = _start_slices(runner, gm, model, tools[0], run_data)
        comparisons, disagreements = _run_compare(runner, p, run_dirs, geo, workers, gm)
        margins = margins_wait()
        tables = _tables(comparisons, summaries)
        drawn = (slices_wait(), run_data, disagreements, names, margins)
        usable_found = usable_wait()
        view_dir, viewer_wait = _start_viewer(runner, checker, p, model, tools[0], run_dirs["coal"], usable_found[0])
        fig_dir, fig_list = _run_figures(runner, p, tables, drawn, tools, step_mm, geo, geo_dir)
        viewer_wait()
        # -- what the reader gets: copies and the page (fast, every run) ------------------------
        tolerance = tol_result()
        with runner.timed("page"):
            report = _report(p, plan, tools, summaries, geo, comparisons, tables, margins, usable_found, tolerance)
            _publish(out, report, tolerance, (fig_dir, fig_list, tol_dir), view_dir, run_dirs["coal"], comparisons)
        _write_report_json(out, report, runner, t0)
        _write_page(out, report, tolerance, tol.source)
        return report


def _prepare(out_dir, cache_dir, progress, one_process: bool) -> tuple[Path, Runner]:
    """The report folder (with its ``figures/``) and the stage runner (:func:`build`'s arguments)."""
    out = files.prepare_directory(out_dir, "out_dir")
    (out / "figures").mkdir(exist_ok=True)
    return out, Runner(Path(cache_dir) if cache_dir is not None else out / ".cache", progress, inline=one_process)


#: The code the sampling stages and the geometric stages depend on (their cache keys).
_SAMPLING_CODE = ("model", "kinematics", "verdict", "workspace", "rotations.py")
_GEOMETRIC_CODE = ("geometric", "rotations.py", "figures.py", "model/params.py")


def _start_geometric(runner: Runner, p: Params, tools: tuple, model: str):
    """Start the geometric method's stage in its own process.

    Args:
        runner: the report's stage runner.
        p: the model.
        tools: tool lengths l_u, mm.
        model: the model's digest (a cache key).

    Returns:
        ``(directory, wait)``: the stage's folder and a function that waits for its summary.
    """
    stage = Stage("geometric", {"model": model, "tools": tools, "code": code_digest(*_GEOMETRIC_CODE)}, None)
    geo_dir = runner.directory(stage)
    stage.run = lambda prog: geometric.run(p, tools, geo_dir)
    stage.valid = lambda: all((geo_dir / f).is_file() for f in ("fig13_regions.png", "summary.json"))
    return geo_dir, runner.start(stage)


def _start_tolerance(runner: Runner, p: Params, model: str, tolerances: tl.Tolerances | None):
    """Start the tolerance section's stage (its own coarse grid: it needs no other stage) in its own process.

    Args:
        runner: the report's stage runner.
        p: the model.
        model: the model's digest (a cache key).
        tolerances: the tolerance file (default ``models/tolerances.toml``).

    Returns:
        ``(tolerances, directory, wait)``: the tolerance file used, the stage's folder and a function
        that waits for the study's result.
    """
    tol = tolerances if tolerances is not None else tl.load()
    stage = Stage(
        "tolerance",
        {
            "model": model,
            "tolerances": tol.as_dict() | {"source": None},
            "step_mm": section.STEP_MM,
            "machines": section.MACHINES,
            "code": code_digest(
                "model", "kinematics", "verdict", "workspace", "tolerance", "rotations.py", "figures.py"
            ),
        },
        None,
    )
    tol_dir = runner.directory(stage)
    stage.run = lambda prog: section.run(p, tol_dir, tol)
    stage.valid = lambda: (tol_dir / "tolerance.json").is_file()
    return tol, tol_dir, runner.start(stage)


def _run_sampling(runner: Runner, p: Params, plan, tools: tuple, model: str, workers: int):
    """Run the forward sampling of both interference models in one pass: each chunk solved once, judged per model.

    Args:
        runner: the report's stage runner.
        p: the model.
        plan: the sampling plan (:class:`verne_mb.workspace.sampling.Plan`).
        tools: tool lengths l_u, mm.
        model: the model's digest (a cache key).
        workers: worker processes.

    Returns:
        ``(run_dirs, summaries)``: per interference model its run folder (in the stage's folder) and its
        ``summary.json`` object.
    """
    inputs = {
        "model": model,
        "plan": plan.describe(),
        "tools": tools,
        "collisions": list(MODELS),
        "code": code_digest(*_SAMPLING_CODE),
    }
    stage = Stage("sample", inputs, None)
    run_dirs = {m: runner.directory(stage) / m for m in MODELS}
    stage.run = lambda prog: sampling.run_models(p, plan, tools, run_dirs, workers=workers, progress=prog)
    stage.valid = lambda: all((d / "summary.json").is_file() for d in run_dirs.values())
    return run_dirs, runner.run(stage)


def _run_compare(runner: Runner, p: Params, run_dirs: dict, geo: dict, workers: int, gm) -> tuple[dict, dict]:
    """Run the comparison of both sampling runs with the geometric method (its model ``gm()``).

    Returns:
        ``(comparisons, disagreements)``, each per interference model
        (:func:`verne_mb.report.compare.compare_runs`).
    """
    both = runner.run(
        Stage(
            "compare",
            {
                "voxel_mm": compare.VOXEL_MM,
                "n_geometric": compare.N_GEOMETRIC,
                "tol_mm": compare.TOL_MM,
                "code": code_digest("report/compare.py"),
            },
            lambda prog: compare.compare_runs(p, run_dirs, geo, workers=workers, progress=prog, gm=gm()),
            after=("sample", "geometric"),
        )
    )
    return {m: both[m][0] for m in MODELS}, {m: both[m][1] for m in MODELS}


def _run_data_loader(run_dirs: dict, names: dict):
    """A function of an interference model giving its loaded run and the feasible mask of the first tool.

    Each run is loaded once, when first needed.
    """
    loaded: dict = {}

    def run_data(m):
        """The loaded run of model m and its feasible samples for the first tool (loaded once, when needed)."""
        if m not in loaded:
            d = sampling.load(run_dirs[m])
            loaded[m] = (d, volumes.feasible_mask(d, 0, names[m], ()))
        return loaded[m]

    return run_data


def _start_margins(runner: Runner, checker: Checker, run_data):
    """Start the singularity margins over the coal model's feasible samples (1500 of them for sigma_min).

    In a forked process; returns a function that waits for the result.
    """
    return runner.start(
        Stage(
            "margins",
            {"n": 1500, "seed": 0, "code": code_digest("kinematics", "report/analysis.py")},
            lambda prog: analysis.singularity_margins(checker.machine, *run_data("coal")),
            after=("sample",),
        )
    )


def _feasible_poses(run_data) -> np.ndarray:
    """The poses (N, 6: mm, deg) of the samples feasible in some interference model, first tool."""
    return np.vstack([run_data(m)[0]["pose"][run_data(m)[1]] for m in MODELS])


def _start_slices(runner: Runner, gm, model: str, tool_mm: float, run_data):
    """Start the geometric method's slices of the slice figure for one tool length l_u, mm.

    Its finer scan (5 mm in z, 0.2 deg, 1 mm) gives the heights; the workspace in each slice is classified
    on a 4 mm grid around the feasible samples (:func:`verne_mb.report.figures.geometric_slices`), with the
    geometric model ``gm()`` (the comparison's, whose regions are built). In a forked process; when it is
    computed, ``gm()`` is built here first, so that it and the comparison's workers share its regions.
    Returns a function that waits for the result.
    """

    def slices(prog):
        scan = geometric.scan(gm(), (tool_mm,), dz=5.0, dalpha_deg=0.2, dt_mm=1.0)
        runs = {m: run_data(m) for m in MODELS}
        return figures.geometric_slices(gm(), scan, runs, figures.slice_heights(gm(), tool_mm), tool_mm)

    code = code_digest(*_GEOMETRIC_CODE, "report/figures.py")
    inputs = {"model": model, "tool": tool_mm, "dz": 5.0, "dalpha_deg": 0.2, "dt_mm": 1.0, "code": code}
    stage = Stage("slices", inputs, slices, after=("sample",))
    if not runner.holds(stage):
        with runner.timed("regions"):  # the platform joint regions, the one step between sampling and comparison
            gm()
    return runner.start(stage)


def _run_figures(runner: Runner, p: Params, tables: list, drawn: tuple, tools: tuple, step_mm: float, geo, geo_dir):
    """Run the stage that draws the report's figures and copies the geometric method's.

    Args:
        runner: the report's stage runner.
        p: the model.
        tables: the rows of the volume table.
        drawn: ``(slices, run_data, disagreements, names, margins)``, what the figures show.
        tools: tool lengths l_u, mm.
        step_mm: grid step of the forward sampling, mm.
        geo: the geometric method's summary.
        geo_dir: the geometric stage's folder.

    Returns:
        ``(directory, [(file name, caption)])``.
    """
    slices, run_data, disagreements, names, margins = drawn
    stage = Stage(
        "figures",
        {
            "step_mm": step_mm,
            "tables": digest(_plain(tables)),  # what the page computed from the stages (the volume figure's rows)
            "code": code_digest("figures.py", "report/figures.py", "report/analysis.py"),
        },
        None,
        after=("compare", "margins", "slices", "geometric"),
    )
    fig_dir = runner.directory(stage)

    def draw(prog):
        fig_dir.mkdir(parents=True, exist_ok=True)
        runs = {m: run_data(m) for m in MODELS}
        made = figures.report_figures(p, fig_dir, tables, slices, runs, disagreements, tools, step_mm, names, margins)
        made += figures.copy_geometric(geo, geo_dir, fig_dir)
        return [(f.name, caption) for f, caption in made]

    stage.run = draw
    stage.valid = lambda: fig_dir.is_dir() and any(fig_dir.glob("*.png"))
    return fig_dir, runner.run(stage)


def _start_viewer(runner: Runner, checker: Checker, p: Params, model: str, tool_mm: float, coal_dir, first: dict):
    """Start the stage that writes the 3-D viewer (the machine at home, the coal workspace, the usable box and cube).

    In a process of its own, beside the figures.

    Args:
        runner: the report's stage runner.
        checker: the verdict of the model.
        p: the model.
        model: the model's digest (a cache key).
        tool_mm: the tool length l_u drawn, mm.
        coal_dir: the coal model's sampling run.
        first: the usable volume of the first tool length (``largest_box``, ``largest_cube``).

    Returns:
        ``(folder, wait)``: the stage's folder (it holds ``viewer.html``) and a function that waits for it.
    """
    code_viewer = code_digest("report/viewer.py", "report/analysis.py", "report/figures.py")
    stage = Stage(
        "viewer",
        {"points": VIEWER_POINTS, "model": model, "tool": tool_mm, "code": code_viewer},
        None,
        after=("sample", "usable_a", "usable_b"),
    )
    view_dir = runner.directory(stage)

    stage.run = lambda prog: viewer.report_scene(
        checker, p.home_rho, tool_mm, coal_dir, first, view_dir / "viewer.html", VIEWER_POINTS
    )
    stage.valid = lambda: (view_dir / "viewer.html").is_file()
    return view_dir, runner.start(stage)


def _publish_figures(fig_dir: Path, fig_list: list, tol_dir: Path, figs: Path) -> list[dict]:
    """Copy the report's and the tolerance section's figures into the page's ``figures/``.

    Returns:
        ``report.json``'s ``figures``: one ``{"file", "caption"}`` per figure, in the page's order.
    """
    for name, _ in fig_list:
        files.copy(fig_dir / name, figs / name)
    tol_list = [(n, c) for n, c in _TOLERANCE_CAPTIONS.items() if (tol_dir / n).is_file()]
    for name, _ in tol_list:
        files.copy(tol_dir / name, figs / name)
    return [{"file": f"figures/{name}", "caption": c} for name, c in fig_list + tol_list]


def _publish(out: Path, report: dict, tolerance: dict, figure_dirs: tuple, view_dir, coal_dir, comparisons) -> None:
    """Write into the report folder what the page links: the study, figures, viewer, surfaces and comparisons.

    Args:
        out: the report folder.
        report: ``report.json``'s object; its ``figures`` and ``meshes`` are set here.
        tolerance: the tolerance study (written as ``tolerance.json``).
        figure_dirs: ``(fig_dir, fig_list, tol_dir)``: the figures stage's folder and its
            ``[(file name, caption)]``, and the tolerance stage's folder.
        view_dir: the viewer stage's folder.
        coal_dir: the coal model's sampling run (its workspace surfaces, STL in mm).
        comparisons: per interference model its comparison (``compare_<model>.json``).
    """
    files.write_json(out / "tolerance.json", _plain(tolerance))
    report["figures"] = _publish_figures(*figure_dirs, out / "figures")
    files.copy(view_dir / "viewer.html", out / "viewer.html")
    report["meshes"] = _copy_meshes(coal_dir, out / "meshes")
    for m in MODELS:
        files.write_json(out / f"compare_{m}.json", _plain(comparisons[m]))


def _write_report_json(out: Path, report: dict, runner: Runner, t0: float) -> None:
    """Write ``report.json`` with the stages' times (s, rounded to 0.01; from the cache or not) and the whole time.

    Args:
        out: the report folder.
        report: ``report.json``'s object; its ``stages`` and ``elapsed_s`` are set here.
        runner: the report's stage runner (its times).
        t0: ``time.perf_counter()`` at the start of the run, s.
    """
    critical = set(runner.critical_path())
    report["stages"] = {
        k: {
            "seconds": round(s, 2),
            "cpu_s": round(runner.cpu[k], 2),
            "start_s": round(runner.spans[k][0], 2),
            "from_cache": c,
            "critical": k in critical,
        }
        for k, (s, c) in runner.times.items()
    }
    report["elapsed_s"] = time.perf_counter() - t0
    files.write_json(out / "report.json", _plain(report))


def _write_page(out: Path, report: dict, tolerance: dict, tolerance_source) -> None:
    """Write ``index.html``: the page of ``report`` with the tolerance section of ``tolerance`` in it."""
    tolerance_html = section.html(
        tolerance,
        out / "figures",
        lambda path: _figure_tag(f"figures/{path.name}", _TOLERANCE_CAPTIONS.get(path.name, "")),
        source=_relative(tolerance_source) or "models/tolerances.toml",
    )
    files.write_text(out / "index.html", _page(report, tolerance_html))


#: The tolerance section's figures and their captions.
_TOLERANCE_CAPTIONS = {
    "tolerance_ranking.png": (
        "Which tolerances move the platform: for the position bound and the three rotations, the largest (blue) and "
        "the mean (orange) contribution |S_k| t_k of each parameter's tolerance over the workspace (the sensitivity "
        "of the pose times the tolerance bound), the top ones; longer bars matter more."
    ),
    "tolerance_worst_case_maps.png": (
        "Linearised worst case over the tolerance box (sum over the parameters of |S_k| t_k; for the position the "
        "bound sum of ||S_k,xyz|| t_k) at the feasible samples of the coarse grid, in three horizontal bands of the "
        "workspace of P (x, y in mm); the colour bar of each row gives the value in mm or deg."
    ),
    "tolerance_histograms.png": (
        "The small Monte Carlo: over the machines drawn from the tolerance box and solved exactly, histograms of "
        "each machine's largest position error (before and after homing), largest rotation errors and volume change."
    ),
}
#: What ``report.json`` keeps of the tolerance study (the whole study is ``tolerance.json`` beside it).
_TOLERANCE_KEYS = ("tolerances", "plan", "reference", "distributions", "linear_vs_exact", "worst_case_check")


def _usable_stages(runner: Runner, p, coal_dir, tools, checker):
    """Start the largest box and cube per tool length (coal model): half the tools in each of two forked processes.

    Returns a function that waits for them and gives one ``{"tool_mm",
    "largest_box", "largest_cube"}`` per tool length, in order.
    """
    halves = {"usable_a": tools[0::2], "usable_b": tools[1::2]}
    code = code_digest("workspace/usable.py", "verdict", "kinematics", "rotations.py")

    def stage(name):
        subset = halves[name]
        return Stage(
            name,
            {"tools": subset, "face_mm": USABLE_FACE_MM, "inner_mm": USABLE_INNER_MM, "code": code},
            lambda prog: (
                {
                    tool: {kind: u.as_dict() for kind, u in found.items()}
                    for tool, found in usable.of_run(
                        p,
                        coal_dir,
                        tools=subset,
                        checker=checker,
                        face_step_mm=USABLE_FACE_MM,
                        interior_step_mm=USABLE_INNER_MM,
                    ).items()
                }
                if subset
                else {}
            ),
            after=("sample",),
        )

    waits = [runner.start(stage(name)) for name in halves]

    def wait() -> list[dict]:
        found = {}
        for w in waits:
            found.update(w())
        return [{"tool_mm": float(t), **found[t]} for t in tools]

    return wait


def _tables(comparisons: dict, summaries: dict) -> list[dict]:
    """The rows of the volume table: one per model, tool length and point."""
    tables = []
    for model in MODELS:
        for r in comparisons[model]["results"]:
            s = next(
                x for x in summaries[model]["results"] if x["tool_mm"] == r["tool_mm"] and x["point"] == r["point"]
            )
            tables.append(
                {
                    "model": model,
                    **{k: v for k, v in r.items() if k != "causes"},
                    "volume_stderr_m3": s["volume_stderr_m3"],
                    "difference_pct": 100 * (r["volume_sampled_m3"] / r["volume_geometric_m3"] - 1),
                    "causes": r["causes"],
                    "mesh": f"meshes/{Path(s['mesh']['stl']).name}" if model == "coal" and s.get("mesh") else None,
                }
            )
    return tables


def _report(p, plan, tools, summaries, geo, comparisons, tables, margins, usable_found, tolerance) -> dict:
    """``report.json``'s object but for the figures, the meshes and the run's times."""
    parameters = {k: v for k, v in p.raw.items() if not isinstance(v, dict)}
    return {
        "title": "VERNE parallel module: multibody workspace against the paper's geometric method",
        "provenance": provenance(),
        "model": {
            "source": _relative(p.source),
            "provenance": p.provenance,
            "parameters_mm_deg": parameters,
            "symbols": _symbol_table(parameters),
            "housings_deg": p.housings,
            "glk": {"delta_deg": p.glk_delta_deg, "beta_max_deg": p.glk_beta_max_deg},
        },
        "sampling": {
            "plan": plan.describe(),
            "tools_mm": list(tools),
            "status_counts": {m: summaries[m]["status_counts"] for m in MODELS},
            "statuses": {m: summaries[m].get("statuses", summaries[m]["status_counts"]) for m in MODELS},
            "samples": {m: summaries[m]["samples"] for m in MODELS},
        },
        "geometric": {"steps": geo["steps"]},
        "volumes": tables,
        "compare": comparisons,
        "singularity_margins": margins.stats(),
        "findings": findings(tables, comparisons),
        "usable_volume": usable_found,
        "headline": headline(usable_found),
        "tolerances": {k: tolerance[k] for k in _TOLERANCE_KEYS if k in tolerance},
    }


def _copy_meshes(run_dir: Path, dst: Path) -> list[str]:
    dst.mkdir(exist_ok=True)
    names = []
    for f in sorted((run_dir / "meshes").glob("*.stl")):
        files.copy(f, dst / f.name)
        names.append(f"meshes/{f.name}")
    return names


def _plain(obj):
    """``obj`` with numpy scalars and tuples turned into JSON's own types."""
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def _symbol_table(parameters: dict) -> dict:
    """Meaning and unit of the model's parameters, then of the report's other symbols."""
    keys = [k for k in parameters if k != "provenance"]
    keys += [k for k in symbols.SYMBOLS if k not in parameters]
    return {k: {"meaning": symbols.describe(k).meaning, "unit": symbols.describe(k).unit} for k in keys}


def _value(v) -> str:
    if isinstance(v, list | tuple):
        return ", ".join(f"{x:g}" if isinstance(x, int | float) else str(x) for x in v)
    return f"{v:g}" if isinstance(v, int | float) else str(v)


def _number(v, spec: str) -> str:
    return "n/a" if v is None else format(v + 0.0, spec)


def _hausdorff(v) -> str:
    return "n/a" if v is None else f"{v:.0f}"


def _figure_tag(src: str, caption: str = "") -> str:
    """An image of the page with its caption."""
    cap = f"<figcaption>{html.escape(caption)}</figcaption>" if caption else ""
    return f'<figure><img src="{html.escape(src)}" alt="{html.escape(Path(src).stem)}">{cap}</figure>'


def _headline_html(text: str) -> str:
    return f'<p class="headline">{html.escape(text)}</p>' if text else ""


def _findings_html(text: str) -> str:
    return "".join(f"<li>{html.escape(line[2:] if line.startswith('- ') else line)}</li>" for line in text.splitlines())


def _usable_html(rows: list[dict]) -> str:
    """The "Usable machining volume" section: per tool length the verified largest box and cube."""

    def cells(u: dict, cube: bool) -> str:
        if u.get("min_mm") is None:
            return "<td>none</td>" + "<td></td>" * 4
        size = " x ".join(f"{v:.0f}" for v in u["size_mm"])
        lo = ", ".join(f"{v:.0f}" for v in u["min_mm"])
        hi = ", ".join(f"{v:.0f}" for v in u["max_mm"])
        v = u.get("verification") or {}
        checked = f"{v.get('face_points', 0) + v.get('interior_points', 0)} points" if v else ""
        edge = f"edge {u['edge_mm']:.0f} mm" if cube and u.get("edge_mm") else size
        return (
            f"<td>{edge}</td><td>{u['volume_m3']:.4f}</td><td>{lo}</td><td>{hi}</td>"
            f"<td>{'yes' if u['verified'] else 'NO'}, {checked}</td>"
        )

    body = "".join(
        f"<tr><td>{r['tool_mm']:g}</td>{cells(r['largest_box'], False)}{cells(r['largest_cube'], True)}</tr>"
        for r in rows
    )
    return f"""<h2>Usable machining volume</h2>
<p>The figure machine-tool builders quote: per tool length, the axis-aligned box of largest volume and the cube of
largest edge inside the workspace of the tool tip U (coal model, machine frame, z down), searched on a 5 mm voxel
grid of the sampled workspace and then verified by the multibody verdict: the strokes of a grid of tool-tip points
over the faces ({USABLE_FACE_MM:g} mm apart) and the interior ({USABLE_INNER_MM:g} mm apart) solved and judged
with every constraint; a box with a failing point is shrunk, one that passes is grown a voxel layer at a time while
the verdict allows (docs/usable.md). The box and cube of the first tool length are drawn in the 3-D viewer.</p>
<table><tr><th rowspan="2">tool mm</th><th colspan="5">largest box</th><th colspan="5">largest cube</th></tr>
<tr><th>size x, y, z mm</th><th>m&sup3;</th><th>from x, y, z mm</th><th>to x, y, z mm</th><th>verified</th>
<th>size</th><th>m&sup3;</th><th>from x, y, z mm</th><th>to x, y, z mm</th><th>verified</th></tr>{body}</table>"""


def _page(report: dict, tolerance_html: str = "") -> str:
    """The HTML page of ``report`` (``report.json``'s object), with the tolerance section ``tolerance_html``."""
    tool0 = report["sampling"]["tools_mm"][0]
    return (
        _head_html(report)
        + _volumes_html(report["volumes"])
        + _viewer_html(tool0)
        + f"""{_usable_html(report["usable_volume"]) if report.get("usable_volume") else ""}
<h2>Figures</h2>{_figures_html(report["figures"])}
{tolerance_html}
"""
        + _singularity_html(report["singularity_margins"], tool0)
        + _sampling_html(report["sampling"], report["geometric"]["steps"])
        + _model_html(report["model"])
        + _provenance_html(report)
    )


def _head_html(report: dict) -> str:
    """The page's head and style, its title, where it comes from, the headline and the findings."""
    e = html.escape
    prov = report["provenance"]
    return f"""<!DOCTYPE html>
<html><head><meta charset="utf-8"><title>{e(report["title"])}</title>
<style>
body {{ font-family: sans-serif; margin: 2em auto; max-width: 1250px; color: #222; line-height: 1.4; }}
table {{ border-collapse: collapse; font-size: 0.85em; margin: 1em 0; }}
td, th {{ border: 1px solid #bbb; padding: 3px 7px; text-align: right; }}
th {{ background: #eee; }} td:first-child, td.text {{ text-align: left; }}
img {{ max-width: 100%; }} figure {{ margin: 1.5em 0; }} figcaption {{ color: #444; font-size: 0.85em; }}
iframe {{ width: 100%; height: 640px; border: 1px solid #bbb; }}
.findings {{ background: #f4f7fb; padding: 1em 1em 1em 2em; border-left: 4px solid #4c72b0; }}
.headline {{ font-size: 1.15em; background: #eef6ee; padding: 0.8em 1em; border-left: 4px solid #55a868; }}
.legend span {{ display: inline-block; width: 0.9em; height: 0.9em; margin: 0 0.3em 0 1em; vertical-align: middle; }}
</style></head><body>
<h1>{e(report["title"])}</h1>
<p>Generated {e(prov["date"])} from commit {e(prov["commit"])}, verne_mb {e(prov["versions"]["verne_mb"])};
model file {e(report["model"]["source"])}. How to read every part of this page: docs/report.md.</p>
{_headline_html(report.get("headline", ""))}
<h2>Findings</h2><ul class="findings">{_findings_html(report["findings"])}</ul>
"""


def _volume_rows(volumes: list[dict]) -> str:
    """The rows of the volume table: volumes (m^3), their difference, IoU, voxel counts, Hausdorff distance (mm)."""
    return "".join(
        f"<tr><td>{r['model']}</td><td>{r['tool_mm']:g}</td><td>{r['point']}</td>"
        f"<td>{r['volume_sampled_m3']:.5f} &plusmn; {r['volume_stderr_m3']:.5f}</td>"
        f"<td>{r['volume_geometric_m3']:.5f}</td><td>{r['difference_pct']:+.2f}%</td><td>{r['iou']:.4f}</td>"
        f"<td>{r['voxels_both']} / {r['voxels_both'] + r['voxels_only_sampled'] + r['voxels_only_geometric']}</td>"
        f"<td>{r['voxels_only_sampled']}</td><td>{r['voxels_only_geometric']}</td>"
        f"<td>{_hausdorff(r['hausdorff_mm'])}</td></tr>"
        for r in volumes
    )


def _pose_rows(volumes: list[dict]) -> str:
    """The rows of the pose table: per model and tool length (point P) the poses both methods agree on, the causes."""
    e = html.escape
    return "".join(
        f"<tr><td>{r['model']}</td><td>{r['tool_mm']:g}</td>"
        f"<td>{r['agree_sampled']} / {r['sampled_poses']}</td><td>{r['only_sampled']}</td>"
        f"<td>{r['agree_geometric']} / {r['geometric_points']}</td><td>{r['only_geometric']}</td>"
        f'<td class="text">{e(", ".join(f"{k}: {v}" for k, v in r["causes"].items()) or "none")}</td></tr>'
        for r in volumes
        if r["point"] == "P"
    )


def _volumes_html(volumes: list[dict]) -> str:
    """The "Workspace volumes and agreement" section: the volume, Hausdorff and pose tables, the causes."""
    e = html.escape
    meanings = "".join(f"<li><b>{e(k)}</b>: {e(v)}</li>" for k, v in compare.CAUSES.items())
    coal_rows = [r for r in volumes if r["model"] == "coal"]
    voxel = compare.VOXEL_MM
    return f"""<h2>Workspace volumes and agreement</h2>
<p>Per interference model, tool length and point (P the platform centre, U the tool tip): the volume from forward
sampling of the multibody model (change of variables over the feasible samples, corrected at the boundary of
the feasible set; &plusmn; its uncertainty, which covers the remaining discretisation error: docs/sampling.md)
and from the paper's geometric method, their difference, and how well the two sets overlap on a common grid of
{voxel:g} mm voxels. <b>IoU</b> (intersection over union) = voxels in both sets / voxels in either set (the
column "both / either"): 1 when the sets coincide, 0.99 means 1% of the union is claimed by one method only.
"only sampled" and "only geometric" count the voxels of that row in one set only. The <b>Hausdorff distance</b>
is the largest distance from a boundary voxel of one set to the nearest boundary voxel of the other, at the
same {voxel:g} mm resolution (so 0 or {voxel:g} mm means the boundaries coincide to a voxel): it says how far
apart the two boundaries get at their worst place, where IoU says how much volume differs.</p>
<table><tr><th>interference</th><th>tool mm</th><th>point</th><th>sampled m&sup3;</th><th>geometric m&sup3;</th>
<th>difference</th><th>IoU</th><th>voxels both / either</th><th>only sampled</th><th>only geometric</th>
<th>Hausdorff mm</th></tr>
{_volume_rows(volumes)}</table>
<p>Where the largest distance lies (coal model): {e(_hausdorff_sentence(coal_rows))}. Per row, the boundary
voxel farthest from the other set's boundary, and what the multibody verdict fails midway to it:</p>
<table><tr><th>tool mm</th><th>point</th><th>Hausdorff mm</th><th>on the boundary of</th><th>at x, y, z mm</th>
<th>nearest voxel of the other boundary, mm</th><th>failing midway</th></tr>{_hausdorff_rows(coal_rows)}</table>
<p>{e(_hausdorff_common(coal_rows))}</p>
<h3>Poses checked one by one</h3>
<p>Per tool length (the same poses give P and U, so these counts hold for both points): every feasible forward
sample is classified by the geometric method ("in geometric set": how many of the feasible samples), and a
uniform random sample of the geometric workspace is checked by the multibody verdict ("feasible in the
multibody model": how many of those points). Each point in one set only is given a cause.</p>
<table><tr><th>interference</th><th>tool mm</th><th>forward samples in geometric set</th><th>only sampled</th>
<th>geometric points feasible in the multibody model</th><th>only geometric</th><th>causes</th></tr>
{_pose_rows(volumes)}</table>
<p>Causes of disagreement:</p><ul>{meanings}</ul>
"""


def _viewer_html(tool_mm: float) -> str:
    """The "3-D viewer" section: the viewer of the coal model (tool length l_u in mm) and its legend."""
    return f"""<h2>3-D viewer</h2><p>The machine at its home pose and the workspace of the coal model (tool
{tool_mm:g} mm), z pointing up on the screen (the paper's z points down). Drag to turn,
scroll to zoom; the control panel (top right) switches every layer on and off. The legend is in the viewer's
corner; it is also in docs/report.md.</p>
<iframe src="viewer.html" title="3-D viewer"></iframe>
<p class="legend">{viewer.legend_inline()}</p>
"""


def _figures_html(figure_list: list[dict]) -> str:
    """The report's own numbered figures (the tolerance section shows its own)."""
    e = html.escape
    return "".join(
        f'<figure><img src="{e(f["file"])}" alt="{e(f["caption"][:80])}">'
        f"<figcaption>Figure {i + 1}. {e(f['caption'])}</figcaption></figure>"
        for i, f in enumerate(f for f in figure_list if Path(f["file"]).name not in _TOLERANCE_CAPTIONS)
    )


def _singularity_html(sing: dict, tool_mm: float) -> str:
    """The "Singularity margins" section: serial margin (deg) and sigma_min over the feasible samples."""
    return f"""<h2>Singularity margins</h2>
<p><b>Serial margin</b>: the smallest angle, over the six rods, between a rod and the horizontal; at 0 deg a rod
is perpendicular to its guideway and the slider moves without moving the platform (serial singularity). Over the
feasible samples (coal, tool {tool_mm:g} mm): minimum
{_number(sing["serial_margin_deg_min"], ".2f")} deg, median
{_number(sing["serial_margin_deg_median"], ".2f")} deg.</p>
<p><b>sigma_min</b>: the smallest singular value of the passive closure Jacobian (the derivative of the six
closure residuals, in metres, with respect to the passive joints, per radian or per metre). At 0 the platform can
move with the sliders locked (parallel singularity); the pose error grows like residual / sigma_min. On this
machine its scale is set by the rod length (0.7 m): about 0.02 at the home pose, about 0.01 to 0.03 over the
workspace; below about 0.005 is worrying (next to a singularity), and the solver calls a pose singular below
1e-6. On {sing["sigma_samples"]} feasible samples drawn at random: minimum {_number(sing["sigma_min_min"], ".4g")},
median {_number(sing["sigma_min_median"], ".4g")}.</p>
"""


def _plan_rows(smp: dict) -> str:
    """The rows of the sampling settings: plan, steps (mm), strokes (mm), tool lengths (mm), chunks, seed."""
    e = html.escape
    plan = smp["plan"]
    return "".join(
        f'<tr><td class="text">{e(label)}</td><td>{e(str(value))}</td></tr>'
        for label, value in (
            ("interference models", "paper (the inequalities of the paper's section C) and coal (the real shapes)"),
            ("plan", "a regular grid over the stroke box" if plan["mode"] == "grid" else "random samples"),
            ("grid step of each slider", f"{plan.get('step_mm', float('nan')):g} mm"),
            ("samples per slider", plan.get("n_per_axis", "")),
            ("samples in all", f"{plan['samples']:,}"),
            ("stroke range of each slider", f"{plan['rho_min']:g} to {plan['rho_max']:g} mm"),
            ("tool lengths", ", ".join(f"{t:g}" for t in smp["tools_mm"]) + " mm"),
            ("samples per chunk (files)", plan["chunk_size"]),
            ("seed", plan["seed"]),
            ("comparison voxel", f"{compare.VOXEL_MM:g} mm"),
        )
    )


def _status_rows(smp: dict) -> str:
    """The rows of the solver statuses: per model and status its count over the samples and its meaning."""
    e = html.escape
    status_rows = ""
    for m in MODELS:
        st = smp["statuses"][m]
        n = smp["samples"][m]
        for s in Status:
            extra = ""
            if s == "unassemblable" and isinstance(st.get("unassemblable_by_reason"), dict):
                extra = " (" + ", ".join(f"{k}: {v}" for k, v in st["unassemblable_by_reason"].items()) + ")"
            status_rows += (
                f"<tr><td>{m}</td><td>{s}</td><td>{st.get(s, 0)} / {n}</td>"
                f'<td class="text">{e(s.meaning + extra)}</td></tr>'
            )
    return status_rows


def _sampling_html(smp: dict, steps: dict) -> str:
    """The "Sampling" section: the plan, the solver statuses, the geometric method's steps."""
    e = html.escape
    step_rows = "".join(f"<tr><td>{e(str(k))}</td><td>{e(_value(v))}</td></tr>" for k, v in steps.items())
    return f"""<h2>Sampling</h2>
<table><tr><th>setting</th><th>value</th></tr>{_plan_rows(smp)}</table>
<p>Solver statuses of the samples (count / samples of the run):</p>
<table><tr><th>interference</th><th>status</th><th>samples</th><th>meaning</th></tr>{_status_rows(smp)}</table>
<p>Geometric method's steps:</p>
<table><tr><th>step</th><th>value</th></tr>{step_rows}</table>
"""


def _model_html(model: dict) -> str:
    """The "Model" section: the model's parameters (value, unit, meaning), then the report's other symbols."""
    e = html.escape
    par = model["parameters_mm_deg"]
    sym = model["symbols"]
    par_rows = "".join(
        f"<tr><td>{e(k)}</td><td>{e(_value(v))}</td><td>{e(sym[k]['unit'])}</td>"
        f'<td class="text">{e(sym[k]["meaning"])}</td></tr>'
        for k, v in par.items()
        if k != "provenance"
    )
    other_rows = "".join(
        f'<tr><td>{e(k)}</td><td>{e(s["unit"])}</td><td class="text">{e(s["meaning"])}</td></tr>'
        for k, s in sym.items()
        if k not in par
    )
    return f"""<h2>Model</h2><p>{e(model["provenance"])}</p>
<p>The paper's fixed frame: origin O, z pointing down. Joint A_ij is the ball joint of rod ij on its slider, B_ij
on the platform (docs/model.md).</p>
<table><tr><th>symbol</th><th>value</th><th>unit</th><th>meaning</th></tr>{par_rows}</table>
<p>Other symbols of this report:</p>
<table><tr><th>symbol</th><th>unit</th><th>meaning</th></tr>{other_rows}</table>
"""


def _provenance_html(report: dict) -> str:
    """The "Provenance and run" section: package versions, the stages' times (s), the whole time (s); the page's end."""
    e = html.escape
    version_rows = "".join(
        f"<tr><td>{e(k)}</td><td>{e(v)}</td></tr>" for k, v in report["provenance"]["versions"].items()
    )
    stage_rows = "".join(
        f"<tr><td>{e(k)}</td><td>{v['seconds']:.1f}</td><td>{'reused' if v['from_cache'] else 'computed'}</td></tr>"
        for k, v in report.get("stages", {}).items()
    )
    return f"""<h2>Provenance and run</h2>
<table><tr><th>package</th><th>version</th></tr>{version_rows}</table>
<p>Stages (a rerun with unchanged inputs reuses them from the cache folder):</p>
<table><tr><th>stage</th><th>seconds</th><th>this run</th></tr>{stage_rows}</table>
<p>{report.get("elapsed_s", 0):.0f} s in all.</p>
</body></html>
"""

"""The page of a checked program, ``index.html``: the machine following the path, the speeds, the error.

One self-contained file (meshcat's script and the figures inlined, no
network), like the snapshots of :mod:`verne_mb.report.viewer`: the machine
animated along the program, the tool tip's path as points coloured by their
status (green where every constraint holds, each failing constraint its own
colour) with the first failure marked by a red sphere, and two figures (also
written beside the page as PNG files): the sliders' speeds against their
limit and the tool tip's position error, both along the program's
machine-frame path length.

The page keeps a bounded summary of the points (:class:`Recorder`): at most
twice :data:`MAX_POINTS`, each standing for the same number of consecutive
points of the program, neighbours merged as the program grows (speeds and
errors by their maximum, so no peak is lost; a status by its first
failure). Units: mm, mm/s.
"""

from __future__ import annotations

import base64
import html as _html
import warnings
from pathlib import Path

import numpy as np

from verne_mb import figures

#: Most points the page keeps (the plots' resolution).
MAX_POINTS = 4000
#: Most frames of the animation.
MAX_FRAMES = 150
#: Colours of the statuses on the path (RGB in [0, 1]); a constraint not listed is drawn in orange.
STATUS_COLOURS = {
    "ok": (0.17, 0.63, 0.17),
    "slider_speed": (0.85, 0.65, 0.13),
    "table_speed": (0.74, 0.74, 0.13),
    "unreachable": (0.5, 0.0, 0.5),
    "table_range": (0.55, 0.34, 0.29),
    "collision": (0.84, 0.15, 0.16),
}
_OTHER = (1.0, 0.5, 0.05)


class Recorder:
    """The points of a program as the page needs them, bounded by :data:`MAX_POINTS` (see the module docstring).

    Every kept point but the last stands for ``stride`` consecutive points of
    the program; the last for ``stride`` or fewer (``open``: how many, while
    fewer). A block's points first complete the last kept point, then come in
    groups of ``stride`` merged into one; when more than twice
    :data:`MAX_POINTS` are kept, kept neighbours are merged by pairs and
    ``stride`` doubles. So the whole program is summarised at one
    resolution, its start as finely as its end.
    """

    def __init__(self, max_points: int = MAX_POINTS):
        self.max_points = max_points
        self.s0 = 0.0
        self.stride, self.open = 1, 0
        self.cols: dict[str, list[np.ndarray]] = {k: [] for k in _COLUMNS}
        self.n = 0

    def add(self, rec) -> None:
        """Keep one block's points (machine-frame path length counted along the whole program)."""
        p, r = rec.path, rec.result
        block = {
            "s": self.s0 + p.s_mm,
            "xyz": p.machine_mm,
            "ac": p.ac_deg,
            "rho": r.rho_mm,
            "speed": r.slider_speed_mm_s,
            "error": r.error_mm,
            "status": np.asarray(r.status, dtype=object),
        }
        self.s0 += float(p.s_mm[-1])
        m, used = len(block["s"]), 0
        if self.open:  # complete the last kept point first
            used = min(self.stride - self.open, m)
            last = {k: np.concatenate([self.cols[k][-1][-1:], block[k][:used]]) for k in _COLUMNS}
            for k, v in _merged(last, used + 1, used + 1).items():
                self.cols[k][-1] = np.concatenate([self.cols[k][-1][:-1], v])
            self.open = (self.open + used) % self.stride
        rest = {k: v[used:] for k, v in block.items()}
        whole = (m - used) // self.stride * self.stride
        pieces = [_merged(rest, self.stride, whole)] if whole else []
        if m - used > whole:  # the leftover points: a new last point, open
            tail = {k: v[whole:] for k, v in rest.items()}
            pieces.append(_merged(tail, m - used - whole, m - used - whole))
            self.open = m - used - whole
        for piece in pieces:
            for k in _COLUMNS:
                self.cols[k].append(piece[k])
            self.n += len(piece["s"])
        while self.n > 2 * self.max_points:
            self._halve()

    def arrays(self) -> dict[str, np.ndarray]:
        """The kept points, one array per column."""
        return _joined(self.cols)

    def _halve(self) -> None:
        """Merge the kept points by pairs (an odd last one alone, then open) and double ``stride``."""
        a = _joined(self.cols)
        n = len(a["s"]) // 2 * 2
        merged = _merged(a, 2, n)
        for k in _COLUMNS:
            rest = a[k][n:]
            self.cols[k] = [merged[k], rest] if len(rest) else [merged[k]]
        last = self.open or self.stride  # what the last point stands for: alone when the count is odd
        if n == len(a["s"]):  # else paired with a whole point
            last += self.stride
        self.stride *= 2
        self.open = 0 if last == self.stride else last
        self.n = sum(len(x) for x in self.cols["s"])

    def write(self, path: Path, program, summary, args) -> Path:
        """Write ``index.html`` (and the two PNG figures beside it)."""
        path = Path(path)
        a = self.arrays()
        lim = program.checker.limits
        speed_png = _speed_figure(a, lim.slider_speed_max, path.parent / "slider_speeds.png")
        error_png = _error_figure(a, path.parent / "position_error.png")
        scene = _scene(program, a, summary)
        legend = _legend(summary, args, [speed_png, error_png])
        from verne_mb import files

        return files.write_text(path, scene.recorder.html(f"verne_mb: {_html.escape(str(args.file))}", legend))


#: The columns a :class:`Recorder` keeps per point.
_COLUMNS = ("s", "xyz", "ac", "rho", "speed", "error", "status")


def _joined(cols: dict[str, list[np.ndarray]]) -> dict[str, np.ndarray]:
    """Each column's pieces as one array."""
    return {k: np.concatenate(v) if v else np.zeros(0) for k, v in cols.items()}


def _merged(a: dict[str, np.ndarray], k: int, n: int) -> dict[str, np.ndarray]:
    """The first ``n`` points of ``a`` (a multiple of ``k``) merged by groups of ``k``.

    A group keeps its first point's place, the greatest speeds and error
    (NaN only where all are NaN) and its first status that is not ``ok``.
    """
    group = lambda x: x[:n].reshape((n // k, k) + x.shape[1:])  # noqa: E731
    st = group(a["status"])
    failing = st != "ok"
    first = np.where(failing.any(axis=1), failing.argmax(axis=1), 0)
    with warnings.catch_warnings():  # an all-NaN group (points not reached) stays NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        speed, error = np.nanmax(group(a["speed"]), axis=1), np.nanmax(group(a["error"]), axis=1)
    return {
        "s": group(a["s"])[:, 0],
        "xyz": group(a["xyz"])[:, 0],
        "ac": group(a["ac"])[:, 0],
        "rho": group(a["rho"])[:, 0],
        "speed": speed,
        "error": error,
        "status": st[np.arange(len(st)), first],
    }


def _speed_figure(a, limit: float, path: Path) -> Path:
    plt = figures.pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 2.6))
    for i in range(3):
        ax.plot(a["s"], a["speed"][:, i] if len(a["s"]) else [], lw=0.8, label=f"slider {i + 1}")
    ax.axhline(limit, color="k", ls="--", lw=0.8, label="slider_speed_max")
    ax.set_xlabel("path length along the program (machine frame), mm")
    ax.set_ylabel("slider speed, mm/s")
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    return figures.save(fig, path, 90)


def _error_figure(a, path: Path) -> Path:
    plt = figures.pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 2.6))
    ax.plot(a["s"], a["error"] * 1e3, lw=0.8, color="C3")
    ax.set_xlabel("path length along the program (machine frame), mm")
    ax.set_ylabel("|tool tip - programmed|, um")
    fig.tight_layout()
    return figures.save(fig, path, 90)


def _legend(summary, args, pngs) -> str:
    e = _html.escape
    swatches = "".join(
        f'<span style="background: rgb({int(255 * r)},{int(255 * g)},{int(255 * b)})"></span>{e(k)}'
        for k, (r, g, b) in STATUS_COLOURS.items()
    )
    first = ""
    if summary.first is not None:
        f = summary.first.failure_dict()
        first = (
            f"<br>first failure (red sphere): line {f['line']}, {e(f['constraint'])} at s = {f['s_mm']:.3f} mm: "
            f"<code>{e(summary.first.block.text.strip())}</code>"
        )
    imgs = "".join(
        f'<br><img style="width: 100%" alt="{e(p.stem)}" src="data:image/png;base64,'
        f'{base64.b64encode(p.read_bytes()).decode("ascii")}">'
        for p in pngs
    )
    return (
        f"<b>{e(str(args.file))}</b>: {e(summary.status)}, {summary.blocks} blocks, {summary.points} points, "
        f"max slider speed {summary.max_slider_speed_mm_s:.1f} mm/s, max tool-tip error "
        f"{summary.max_position_error_mm * 1e3:.3g} um{first}<br>{swatches}{imgs}"
    )


def _scene(program, a, summary):
    """The meshcat scene: the machine animated along the path, the path coloured by status, the failure marked."""
    import meshcat.geometry as mg
    import meshcat.transformations as mtf

    from verne_mb.report.viewer import Snapshot

    snap = Snapshot(program.checker.checker, program.checker.tool_mm)
    frames, tables = _frames(a)
    if len(frames):
        snap.machine_at(frames[0], table_deg=tables[0])
        if len(frames) > 1:
            try:
                snap.animate(frames, fps=10, table_path=tables)
            except ValueError:  # a frame the full solve does not assemble: the still machine only
                pass
    if len(a["s"]):
        colours = np.array([STATUS_COLOURS.get(s, _OTHER) for s in a["status"]])
        snap.root["program"]["path"].set_object(mg.PointCloud((a["xyz"] * 1e-3).T, colours.T, size=0.004))
    if summary.first is not None:
        k = summary.first.first_failure
        node = snap.root["program"]["first_failure"]
        node.set_object(mg.Sphere(0.01), mg.MeshLambertMaterial(color=0xE02020))
        node.set_transform(mtf.translation_matrix(summary.first.path.machine_mm[k] * 1e-3))
    return snap


def _frames(a) -> tuple[np.ndarray, np.ndarray]:
    """At most :data:`MAX_FRAMES` strokes (k, 3) along the path where the machine assembles, and the table's (k, 2)."""
    if not len(a["s"]):
        return np.zeros((0, 3)), np.zeros((0, 2))
    good = np.isin(a["status"], ["ok", "slider_speed", "table_speed", "table_range", "collision"])
    keep = np.flatnonzero(good & np.all(np.isfinite(a["rho"]), axis=1))
    if len(keep) > MAX_FRAMES:
        keep = keep[np.linspace(0, len(keep) - 1, MAX_FRAMES).round().astype(int)]
    return a["rho"][keep], a["ac"][keep]

"""A part program streamed through the check: blocks in, one record per block out, in bounded memory.

The blocks (:func:`verne_mb.program.gcode.parse`) are interpolated
(:mod:`verne_mb.program.path`) and gathered into chunks of a few thousand
points, each checked in one batch (:class:`verne_mb.program.check.ProgramChecker`);
a record per block (:class:`BlockRecord`) comes out in program order as soon
as its chunk is checked, so a program of any length holds at most one chunk
(or its longest block) in memory. :class:`Summary` adds the records up.

The program starts at the controller's tool tip at the model's home strokes
with the table at A = C = 0 (the setup's ``[start]`` may say otherwise).
G28's home is that same home tool tip; G53's words are the tool tip's
coordinates in the machine frame (mm, z down), an axis not given keeping its
machine-frame coordinate, the table as it stands.

Units: mm, degrees, seconds.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from verne_mb.program import frames
from verne_mb.program.check import PointResults, ProgramChecker, finite_or_none, first_failure
from verne_mb.program.path import BlockPath, Frame, dwell_path, interpolate, origin_reach_mm, point_bound
from verne_mb.workers import pool as worker_pool

#: Points gathered before a batch is checked.
CHUNK_POINTS = 4000
#: Most points of one block (its path is held whole): a longer one is refused before any block is checked.
MAX_BLOCK_POINTS = 200_000


@dataclass
class BlockRecord:
    """One block with its points and what the check found there."""

    block: object
    path: BlockPath
    result: PointResults

    @property
    def first_failure(self) -> int | None:
        """Index of the first failing point, or None."""
        return first_failure(self.result)

    @property
    def status(self) -> str:
        """``ok`` or the constraint named at the first failing point."""
        k = self.first_failure
        return "ok" if k is None else str(self.result.status[k])

    def as_dict(self) -> dict:
        """The block's JSON object (``verne-mb program --json``'s ``blocks``)."""
        b, r = self.block, self.result
        err = r.error_mm
        speed = r.slider_speed_mm_s
        return {
            "line": int(b.line),
            "n": None if b.n is None else int(b.n),
            "motion": b.motion,
            "end_program_mm": [float(v) for v in self.path.program_mm[-1]],
            "end_machine_mm": [float(v) for v in self.path.machine_mm[-1]],
            "table_deg": [float(v) for v in self.path.ac_deg[-1]],
            "points": len(self.path),
            "status": self.status,
            "max_slider_speed_mm_s": float(speed.max(initial=0.0)),
            "end_position_error_mm": finite_or_none(err[-1]),
            "max_position_error_mm": finite_or_none(np.nanmax(err)) if np.isfinite(err).any() else None,
            "feed_limit_mm_min": None if r.feed_limit is None else finite_or_none(r.feed_limit),
        }

    def failure_dict(self) -> dict | None:
        """The JSON ``first_failure`` object of this block (None when it passes)."""
        k = self.first_failure
        if k is None:
            return None
        b = self.block
        return {
            "line": int(b.line),
            "n": None if b.n is None else int(b.n),
            "constraint": self.status,
            "program_mm": [float(v) for v in self.path.program_mm[k]],
            "point_mm": [float(v) for v in self.path.machine_mm[k]],
            "s_mm": float(self.path.s_mm[k]),
        }


#: The keys of the JSON ``summary`` object (``docs/cli.md``), in their order: attributes of :class:`Summary`.
SUMMARY_KEYS = ("blocks", "points", "max_slider_speed_mm_s", "max_position_error_mm", "machining_time_s")


@dataclass
class Summary:
    """The program's totals, added up record by record."""

    blocks: int = 0
    points: int = 0
    failing_blocks: int = 0
    max_slider_speed_mm_s: float = 0.0
    max_position_error_mm: float = 0.0
    machining_time_s: float = 0.0
    first: BlockRecord | None = None
    counts: dict[str, int] = field(default_factory=dict)

    def add(self, rec: BlockRecord) -> None:
        """Count one block's record."""
        self.blocks += 1
        self.points += len(rec.path)
        self.machining_time_s += rec.result.duration_s
        self.max_slider_speed_mm_s = max(self.max_slider_speed_mm_s, float(rec.result.slider_speed_mm_s.max()))
        err = rec.result.error_mm
        if np.isfinite(err).any():
            self.max_position_error_mm = max(self.max_position_error_mm, float(np.nanmax(err)))
        status = rec.status
        if status != "ok":
            self.failing_blocks += 1
            self.counts[status] = self.counts.get(status, 0) + 1
            if self.first is None:
                self.first = rec

    @property
    def status(self) -> str:
        """``ok`` or ``fails``."""
        return "ok" if self.failing_blocks == 0 else "fails"

    def as_dict(self) -> dict:
        """The JSON ``summary`` object: the attributes named in :data:`SUMMARY_KEYS`."""
        return {k: getattr(self, k) for k in SUMMARY_KEYS}


class Program:
    """A checker with its frames: where the program starts, how G28 and G53 resolve, the records of blocks.

    Args:
        checker: the point check (machine, controller, tool, interference model).
        setup: the workpiece (:class:`verne_mb.program.frames.Setup`).
        step_mm, chord_mm: the interpolation's step and an arc's chord tolerance, mm.
    """

    def __init__(self, checker: ProgramChecker, setup: frames.Setup, step_mm: float, chord_mm: float):
        self.checker = checker
        self.setup = setup
        self.frame = Frame(setup, checker.limits.pivot_mm)
        self.step_mm, self.chord_mm = float(step_mm), float(chord_mm)
        self.home_mm = checker.home_tool_tip()
        if setup.stock_min_mm is not None:
            from verne_mb.program.stock import Stock

            checker.stock = Stock(checker.checker, setup, self.frame.pivot_mm)

    def start(self) -> tuple[np.ndarray, tuple[float, float]]:
        """The program's start: the tool tip (program frame, mm) and the table (A, C), degrees."""
        ac = self.setup.start_table_deg
        if self.setup.start_mm is not None:
            return np.array(self.setup.start_mm, dtype=float), ac
        return frames.to_program(self.home_mm, [ac], self.setup, self.frame.pivot_mm)[0], ac

    def resolve(self, kind: str, block) -> tuple[float, float, float]:
        """The program-frame end of a G28 (the home tool tip) or of a G53 block (its machine coordinates)."""
        ac = [np.asarray(block.end_ac, dtype=float)]
        if kind == "G28":
            return tuple(float(v) for v in frames.to_program(self.home_mm, ac, self.setup, self.frame.pivot_mm)[0])
        here = self.frame.machine([block.start], [block.start_ac])[0]
        words = np.asarray(block.end, dtype=float)
        machine = np.where(np.isnan(words), here, words)
        return tuple(float(v) for v in frames.to_program(machine, ac, self.setup, self.frame.pivot_mm)[0])

    def blocks(self, lines: Iterable) -> Iterator:
        """The blocks of a program's ``lines`` (str or bytes), parsed from the program's start.

        Raises:
            GCodeError: a line the dialect refuses (``line N: ...``).
        """
        from verne_mb.program.gcode import parse

        start, ac = self.start()
        yield from parse(
            lines,
            offsets=self.setup.offsets,
            resolve=self.resolve,
            start=tuple(float(v) for v in start),
            start_ac=tuple(float(v) for v in ac),
        )

    def _resolved(self, block):
        """``block`` with a G53 block's machine coordinates and G28's home resolved to program-frame ends."""
        if getattr(block, "machine_coordinates", False):  # its words are machine coordinates
            return dataclasses.replace(block, end=self.resolve("G53", block), machine_coordinates=False)
        if any(map(math.isnan, block.end)):  # G28's home, not resolved by the parser
            return dataclasses.replace(block, end=self.resolve("G28", block))
        return block

    def sized(self, blocks: Iterable) -> Iterator:
        """The ``blocks``, each refused (``line N: ...``) when it would take more than ``MAX_BLOCK_POINTS`` points.

        So a block too long for the step fails with the parse, before any block is checked.

        Raises:
            GCodeError: a block of more than ``MAX_BLOCK_POINTS`` points.
        """
        from verne_mb.program.gcode import GCodeError

        reach = origin_reach_mm(self.frame)
        for block in blocks:
            if block.motion != "G4":
                bound = point_bound(self._resolved(block), reach, self.step_mm, self.chord_mm)
                if not bound <= MAX_BLOCK_POINTS:
                    raise GCodeError(block.line, "", self._too_many(block, bound))
            yield block

    def _too_many(self, block, bound: float) -> str:
        """Why ``block`` is refused: up to ``bound`` points, more than a block may take."""
        chord = f" and a chord tolerance of {self.chord_mm:g} mm" if block.arc is not None else ""
        return (
            f"the block would take up to {bound:.3g} points at a step of {self.step_mm:g} mm{chord} "
            f"(at most {MAX_BLOCK_POINTS}: split the block, or take a longer step{' or chord' if chord else ''})"
        )

    def path_of(self, block) -> BlockPath:
        """The interpolated points of ``block`` (a G53 block's unresolved axes resolved first)."""
        if block.motion == "G4":
            return dwell_path(block, self.frame)
        return interpolate(self._resolved(block), self.frame, self.step_mm, self.chord_mm)

    def records(self, blocks: Iterable, chunk_points: int = CHUNK_POINTS, workers: int = 1) -> Iterator[BlockRecord]:
        """The record of every block, in order, checked in chunks of about ``chunk_points`` points.

        With ``workers`` > 1 the chunks are checked by that many forked
        processes, at most two chunks per worker in flight (bounded memory),
        the records still in program order.
        """
        chunks = self._chunks(blocks, chunk_points)
        if workers <= 1:
            for paths in chunks:
                yield from self._records(paths, self.checker.check(paths))
            return
        global _WORKER_CHECKER
        _WORKER_CHECKER = self.checker  # the forked workers inherit it
        with worker_pool(workers) as pool:
            pending: deque = deque()
            for paths in chunks:
                pending.append((paths, pool.apply_async(_check_in_worker, (paths,))))
                if len(pending) > 2 * workers:
                    done, result = pending.popleft()
                    yield from self._records(done, result.get())
            while pending:
                done, result = pending.popleft()
                yield from self._records(done, result.get())

    def _chunks(self, blocks: Iterable, chunk_points: int) -> Iterator[list[BlockPath]]:
        """The blocks' paths gathered into lists of about ``chunk_points`` points (whole blocks)."""
        pending: list[BlockPath] = []
        count = 0
        for block in blocks:
            path = self.path_of(block)
            pending.append(path)
            count += len(path)
            if count >= chunk_points:
                yield pending
                pending, count = [], 0
        if pending:
            yield pending

    @staticmethod
    def _records(paths: list[BlockPath], results: list[PointResults]) -> Iterator[BlockRecord]:
        for path, result in zip(paths, results):
            yield BlockRecord(path.block, path, result)


#: The checker of a forked worker (set by the parent before the pool forks).
_WORKER_CHECKER: ProgramChecker | None = None


def _check_in_worker(paths: list[BlockPath]) -> list[PointResults]:
    return _WORKER_CHECKER.check(paths)


def duration_text(seconds: float) -> str:
    """A duration as ``1 h 02 min 03 s`` (or minutes and seconds, or seconds)."""
    s = int(math.floor(seconds + 0.5))
    h, m, sec = s // 3600, (s // 60) % 60, s % 60
    if h:
        return f"{h} h {m:02d} min {sec:02d} s"
    return f"{m} min {sec:02d} s" if m else f"{seconds:.1f} s"

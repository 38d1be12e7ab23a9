"""The report's stages, each computed once and kept in a cache folder.

A stage is a name, the inputs its result depends on, and a function; its
result (any picklable object: dicts, numpy arrays) is written compressed
to ``<cache>/<name>-<key>.pkl.gz``, where the key is a hash of the inputs,
of the package version and of the keys of the stages it reads. A rerun whose
inputs are unchanged loads the file instead of computing; a changed input
(model file, option, version, a file the stage reads) changes the key of
that stage and of every stage after it, and only those are computed again.

Adding a stage is a few lines in :func:`verne_mb.report.page.build`::

    box = runner.run(Stage(
        "usable_box",
        {"resolution_mm": 5.0},          # what the result depends on (JSON)
        lambda progress: usable.find(...),  # the work; may call progress(done, total)
        after=("compare",),              # stages whose results it reads
    ))

The runner reports what it does through ``on_event(event)``
(:class:`Event`): a stage starting, its progress (done, total), its end with
the seconds it took and whether the result came from the cache. It keeps
each stage's own seconds, CPU seconds and place on the run's time line
(:attr:`Runner.spans`), and what this process did one thing after another
(run a stage, wait for a forked one): :meth:`Runner.critical_path` names the
stages whose time the whole run waited for.
"""

from __future__ import annotations

import contextlib
import functools
import gzip
import hashlib
import json
import math
import multiprocessing
import pickle
import resource
import shutil
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from verne_mb import __version__, files, workers


@dataclass
class Stage:
    """One step of the report.

    Attributes:
        name: a file-name-safe name, unique in the report (``sample``).
        inputs: what the result depends on, as JSON-serialisable values
            (options, hashes of files); the package version is added.
        run: computes the result; called with ``progress(done, total)``.
        after: names of the stages whose results ``run`` reads: their keys
            enter this stage's key.
        cached: keep the result in the cache (False for cheap stages whose
            result is large or only written to files).
        valid: for a stage that also writes files (in :meth:`Runner.directory`):
            whether they are still there; if not, the stage is computed again.
    """

    name: str
    inputs: dict
    run: Callable[[Callable[[float, float], None]], Any]
    after: tuple[str, ...] = ()
    cached: bool = True
    valid: Callable[[], bool] | None = None


@dataclass(frozen=True)
class Event:
    """What the runner reports: ``kind`` is ``start``, ``progress`` or ``end``.

    Attributes:
        stage: the stage's name.
        kind: ``start``, ``progress`` or ``end``.
        done: progress inside the stage (``progress``).
        total: the amount ``done`` counts up to (``progress``).
        seconds: time the stage took (``end``).
        from_cache: the result was read from the cache (``end``).
    """

    stage: str
    kind: str
    done: float = 0.0
    total: float = 0.0
    seconds: float = 0.0
    from_cache: bool = False


def digest(obj) -> str:
    """A hex SHA-256 of a JSON-serialisable object (keys sorted)."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()


#: The work of the stage being started by :meth:`Runner.start` (a forked worker inherits it).
_PENDING: list = []


def _call_pending():
    """Run the pending stage in a forked worker: its result, CPU seconds and the end of its work (perf_counter)."""
    result = _PENDING[-1](lambda done, total: None)
    # the worker starts with no CPU time of its own (fork): all of it, and its own workers', is the stage's
    return result, _cpu_seconds(), time.perf_counter()


def _cpu_seconds() -> float:
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def code_digest(*parts: str) -> str:
    """A hex SHA-256 of the package's source files under ``parts`` (subpackages or modules of verne_mb).

    In a stage's inputs it makes an edit of the code the stage runs recompute it, as a new version would.
    """
    root = Path(__file__).resolve().parents[1]
    h = hashlib.sha256()
    for part in parts:
        target = root / part
        for f in sorted(target.rglob("*.py")) if target.is_dir() else [target]:
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return h.hexdigest()


@dataclass
class Runner:
    """Runs stages against a cache folder.

    Attributes:
        cache: the cache folder (created).
        on_event: called with every :class:`Event`.
        inline: run the stages :meth:`start` would fork in this process, when waited for (one process
            holds all the work: for a profile of the whole run).
        keys: per stage run, its key.
        times: per stage run, (seconds of its own work, from the cache).
        cpu: per stage run, the CPU seconds of its work: of this process and its finished worker
            processes, or of its forked process (on a shared machine the wall time says less).
        spans: per stage run, (start, end) of its own work, s after the runner was made.
        steps: what this process did, in order: ``("run", name)`` for a stage it ran (or read from the
            cache), ``("wait", name, start, end)`` for the time (s after the runner was made) it
            waited for a forked stage.
    """

    cache: Path
    on_event: Callable[[Event], None] | None = None
    inline: bool = False
    keys: dict = field(default_factory=dict)
    times: dict = field(default_factory=dict)
    cpu: dict = field(default_factory=dict)
    spans: dict = field(default_factory=dict)
    steps: list = field(default_factory=list)
    _pools: list = field(default_factory=list, repr=False)
    _origin: float = field(default_factory=time.perf_counter, repr=False)

    def __post_init__(self):
        self.cache = files.prepare_directory(self.cache, "cache")

    def key(self, stage: Stage) -> str:
        """The stage's key: its name, inputs, the package version and the keys of the stages it reads."""
        missing = [a for a in stage.after if a not in self.keys]
        if missing:
            raise ValueError(f"stage {stage.name!r} reads {missing}, which have not run")
        return digest(
            {
                "stage": stage.name,
                "inputs": stage.inputs,
                "version": __version__,
                "after": {a: self.keys[a] for a in stage.after},
            }
        )[:20]

    def path(self, stage: Stage) -> Path:
        """Where the stage's result is kept."""
        return self.cache / f"{stage.name}-{self.key(stage)}.pkl.gz"

    def directory(self, stage: Stage) -> Path:
        """A folder of the cache for files the stage writes (for a stage whose work lives in files)."""
        return self.cache / f"{stage.name}-{self.key(stage)}"

    def _emit(self, event: Event) -> None:
        if self.on_event:
            self.on_event(event)

    def holds(self, stage: Stage) -> bool:
        """Whether the cache holds a result for the stage's key (and its files, for a stage that has them)."""
        return stage.cached and self.path(stage).exists() and (stage.valid is None or stage.valid())

    def _cached(self, stage: Stage):
        """(True, result) if the cache holds the stage's result for its key, else (False, None)."""
        if self.holds(stage):
            try:
                return True, pickle.loads(gzip.decompress(self.path(stage).read_bytes()))
            except Exception:  # noqa: BLE001 - a damaged cache file is computed again
                pass
        return False, None

    def _drop_others(self, stage: Stage) -> None:
        """Remove the cached results of the stage's other keys (one result is kept per stage)."""
        mine = f"{stage.name}-{self.key(stage)}"
        for old in self.cache.glob(f"{stage.name}-*"):
            if old.name.split(".")[0] == mine:
                continue
            if old.is_dir():
                shutil.rmtree(old)
            else:
                old.unlink(missing_ok=True)

    def record(self, name: str, span: tuple[float, float], from_cache: bool, cpu: float) -> None:
        """Keep a step's own time: ``span`` (start, end) as :func:`time.perf_counter` values, its CPU seconds."""
        start, end = span[0] - self._origin, span[1] - self._origin
        self.times[name] = (end - start, from_cache)
        self.spans[name] = (start, end)
        self.cpu[name] = cpu

    def _done(self, stage: Stage, result, from_cache: bool, span: tuple[float, float], cpu: float):
        if not from_cache and stage.cached:
            files.write_bytes(self.path(stage), gzip.compress(pickle.dumps(result, protocol=5), compresslevel=3))
        self.keys[stage.name] = self.key(stage)
        self.record(stage.name, (span[0], time.perf_counter() if from_cache else span[1]), from_cache, cpu)
        self._emit(Event(stage.name, "end", seconds=self.times[stage.name][0], from_cache=from_cache))
        return result

    def run(self, stage: Stage):
        """The stage's result: from the cache if its key matches, else computed (and kept)."""
        t0, c0 = time.perf_counter(), _cpu_seconds()
        self.steps.append(("run", stage.name))
        self._emit(Event(stage.name, "start"))
        from_cache, result = self._cached(stage)
        if not from_cache:

            def progress(done, total):
                self._emit(Event(stage.name, "progress", float(done), float(total)))

            self._drop_others(stage)
            result = stage.run(progress)
        return self._done(stage, result, from_cache, (t0, time.perf_counter()), _cpu_seconds() - c0)

    def start(self, stage: Stage) -> Callable[[], Any]:
        """Begin a stage in a forked process, beside what runs next; returns a function that waits for its result.

        For a single-threaded stage (the geometric method) while the sampling
        stages keep the cores busy. From the cache, nothing is started.
        Progress inside the stage is not reported; its end is, when waited for.
        The process leaves Ctrl-C to this one (:mod:`verne_mb.workers`);
        :meth:`stop` ends the processes still running. With :attr:`inline`
        the stage runs in this process when waited for.
        """
        self.key(stage)  # the stages it reads have run
        if self.inline:
            return functools.cache(lambda: self.run(stage))
        t0, c0 = time.perf_counter(), _cpu_seconds()
        self._emit(Event(stage.name, "start"))
        from_cache, result = self._cached(stage)
        if from_cache:
            self.steps.append(("run", stage.name))
            self._done(stage, result, True, (t0, time.perf_counter()), _cpu_seconds() - c0)
            return lambda: result
        self._drop_others(stage)
        _PENDING.append(stage.run)
        with workers.sigint_blocked():
            pool = multiprocessing.get_context("fork").Pool(1, initializer=workers.ignore_sigint)
        self._pools.append(pool)
        self.steps.append(("fork", stage.name))  # what this process ran after it cannot have come before it
        future = pool.apply_async(_call_pending)

        @functools.cache  # waited for once; later calls give the same result
        def wait():
            t_wait = time.perf_counter()
            try:
                value, cpu, end = future.get()
                pool.close()
                pool.join()
            finally:
                if stage.run in _PENDING:
                    _PENDING.remove(stage.run)
                if pool in self._pools:
                    self._pools.remove(pool)
            self.steps.append(("wait", stage.name, t_wait - self._origin, time.perf_counter() - self._origin))
            # from the start asked for (the process's start-up is the stage's time too) to the end of its work
            return self._done(stage, value, False, (t0, end), cpu)

        return wait

    @contextlib.contextmanager
    def timed(self, name: str):
        """Time work of this process that is no stage (the page, redone every run) as a step named ``name``."""
        t0, c0 = time.perf_counter(), _cpu_seconds()
        self.steps.append(("run", name))
        yield
        self.record(name, (t0, time.perf_counter()), False, _cpu_seconds() - c0)

    def critical_path(self, last: str | None = None, slack_s: float = 0.05) -> list[str]:
        """The stages the whole run waited for, first to last: the chain of work that set its wall time.

        Walking back from ``last`` (default: the last step of this process): a
        stage this process ran is on the path; a forked stage whose work
        ended more than ``slack_s`` seconds after this process began to wait
        for it is on it too, and the walk goes on from where that stage
        began, skipping what this process did after that stage was forked. A
        forked stage that had ended when waited for is not: it ran beside the
        path.
        """
        steps = list(self.steps)
        if last is not None:
            steps = steps[: next(i for i, s in enumerate(steps) if s[1] == last and s[0] != "fork") + 1]
        path: list[str] = []
        t = math.inf
        forked_on_path = None  # the forked stage the walk went to, until its fork is passed
        for step in reversed(steps):
            kind, name = step[0], step[1]
            if kind == "fork":
                forked_on_path = None if name == forked_on_path else forked_on_path
            elif forked_on_path is not None:  # recorded after that fork: it ran beside the stage, not before
                continue
            elif kind == "run":
                if self.spans[name][1] <= t + slack_s:
                    path.append(name)
                    t = self.spans[name][0]
            elif self.spans[name][1] > step[2] + slack_s and step[3] <= t + slack_s:
                path.append(name)
                t = self.spans[name][0]
                forked_on_path = name
        return path[::-1]

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, kind, value, traceback) -> None:
        """Leaving the stages: on an error or Ctrl-C, end the forked ones still running."""
        if kind is not None:
            self.stop()

    def stop(self) -> None:
        """End the forked stages still running (after an error or Ctrl-C in this process)."""
        while self._pools:
            pool = self._pools.pop()
            pool.terminate()
            pool.join()

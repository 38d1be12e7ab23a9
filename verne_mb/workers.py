"""Worker processes, one idiom for every pool: Ctrl-C reaches the parent only.

The workers are forked (they inherit the parent's loaded model and data)
with SIGINT held back while they start, and ignore it from then on: a
Ctrl-C at the terminal interrupts the parent, which stops the pool
(``terminate``) and lets KeyboardInterrupt propagate, with no traceback from
every worker. Used by sampling, the boundary correction of the volumes and
the report's comparison; dask clusters get the same treatment in
:func:`verne_mb.workspace.sweep.dask_client`.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import signal
from collections.abc import Iterator

#: Ctrl-C presses received inside :func:`counted_sigint` (this process).
_SIGINTS = [0]


def _on_sigint(signum, frame) -> None:
    """Python's own Ctrl-C (KeyboardInterrupt), counted first."""
    _SIGINTS[0] += 1
    raise KeyboardInterrupt


@contextlib.contextmanager
def counted_sigint() -> Iterator[None]:
    """Ctrl-C raises KeyboardInterrupt as Python's own handler does, and is counted too.

    A KeyboardInterrupt raised at an arbitrary point can be lost on its way
    up (in ``verne-mb program``'s block loop a lost one let the program run
    to its end); a loop that calls :func:`raise_if_interrupted` between its
    steps then stops at the next one. Where SIGINT is ignored or has
    another handler, nothing changes.
    """
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield
        return
    _SIGINTS[0] = 0
    signal.signal(signal.SIGINT, _on_sigint)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


def raise_if_interrupted() -> None:
    """Raise KeyboardInterrupt if Ctrl-C was pressed inside :func:`counted_sigint` (whatever became of its own)."""
    if _SIGINTS[0]:
        raise KeyboardInterrupt


def ignore_sigint() -> None:
    """Pool initializer: ignore Ctrl-C (the parent handles it) and release the SIGINT held back at the start."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


@contextlib.contextmanager
def sigint_blocked() -> Iterator[None]:
    """Hold SIGINT back while worker processes start.

    The workers begin with it blocked and ignore it before it can interrupt
    them; the parent receives a pending one when the block ends.
    """
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})


@contextlib.contextmanager
def pool(processes: int) -> Iterator[multiprocessing.pool.Pool]:
    """A fork pool of ``processes`` workers that ignore Ctrl-C; closed and joined on leaving, terminated on an error."""
    with sigint_blocked():
        workers = multiprocessing.get_context("fork").Pool(processes, initializer=ignore_sigint)
    try:
        yield workers
        workers.close()
    except BaseException:
        workers.terminate()
        raise
    finally:
        workers.join()

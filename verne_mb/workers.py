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

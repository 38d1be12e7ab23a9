"""Every file the project writes goes through here: atomically (all but the lock file), never half written.

A file is first written under a temporary name unique to this process and
this call (``.<name>.<pid>.<random>.tmp``, in the same directory), then moved
onto its final name with :func:`os.replace`, which is atomic on one file
system. A reader (or a second run, or a resumed run after a kill) sees either
the old file or the new one, never a truncated one; a killed writer leaves
only a temporary file, which :func:`remove_stale_temporaries` deletes for its
own process's names and for writers that no longer run.

:class:`DirectoryLock` keeps a second live run out of a directory that a run
is writing. Its ``.lock`` file is the one file written in place, not
atomically: the lock is an ``flock`` on that very file, which must stay
while it is held; what it holds (the holder's process id) is for a reader's
information only and nothing reads it back.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import io
import json
import math
import os
import re
import secrets
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from verne_mb.exceptions import InputError

_TMP = re.compile(r"^\..+\.(\d+)\.[0-9a-f]{8}\.tmp$")


def _temporary(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp")


@contextlib.contextmanager
def _replaced(path: str | Path, mode: str, **kwargs):
    """An open file under ``path``'s temporary name, synced and moved onto ``path`` once the block ends.

    A block that raises (an error, Ctrl-C) leaves no file at ``path`` and no temporary file.
    """
    path = Path(path)
    tmp = _temporary(path)
    try:
        with open(tmp, mode, **kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file, then rename).

    Args:
        path: the final file name; its directory must exist.
        data: the file's contents.

    Returns:
        The path written.
    """
    with _replaced(path, "wb") as f:
        f.write(data)
    return Path(path)


def copy(src: str | Path, dst: str | Path) -> Path:
    """Copy the file ``src`` to ``dst`` atomically (its bytes through :func:`write_bytes`); returns ``dst``."""
    return write_bytes(dst, Path(src).read_bytes())


def write_text(path: str | Path, text: str) -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    return write_bytes(path, text.encode("utf-8"))


def json_safe(obj):
    """``obj`` with every non-finite float replaced by None (JSON null): what a command prints or streams."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    return obj


def write_json(path: str | Path, obj, *, indent: int | None = 1) -> Path:
    """Write ``obj`` as strict JSON (no NaN or infinity) to ``path`` atomically.

    Raises:
        ValueError: ``obj`` holds a non-finite number (a bug to fix, never
            a file to write).
    """
    return write_text(path, json.dumps(obj, indent=indent, allow_nan=False) + "\n")


def write_npz(path: str | Path, arrays: dict[str, np.ndarray], *, compressed: bool = False) -> Path:
    """Write numpy ``arrays`` as one ``.npz`` archive to ``path`` atomically."""
    buffer = io.BytesIO()
    (np.savez_compressed if compressed else np.savez)(buffer, **arrays)
    return write_bytes(path, buffer.getvalue())


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_temporaries(directory: str | Path) -> int:
    """Delete temporary files of writers that are no longer running.

    A temporary file of a live process (another run writing here) is left
    alone. Returns the number of files removed.
    """
    removed = 0
    directory = Path(directory)
    if not directory.is_dir():
        return 0
    for entry in directory.iterdir():
        m = _TMP.match(entry.name)
        if m and int(m.group(1)) != os.getpid() and not _pid_alive(int(m.group(1))):
            with contextlib.suppress(OSError):
                entry.unlink()
                removed += 1
    return removed


class DirectoryLock:
    """An exclusive lock on an output directory, held while a run writes it.

    The lock is an ``flock`` on ``<directory>/.lock``: the operating system
    releases it when the process ends, even on a kill, so a stale lock never
    blocks a later run.

    Args:
        directory: the output directory (created if missing).
        parameter: the argument that named it, for the message.
    """

    def __init__(self, directory: str | Path, parameter: str = "out_dir"):
        self.directory = Path(directory)
        self.parameter = parameter
        self._fd: int | None = None

    def acquire(self) -> DirectoryLock:
        """Take the lock or raise :class:`InputError` naming the directory."""
        path = self.directory / ".lock"
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EAGAIN, errno.EACCES, errno.EWOULDBLOCK):
                raise InputError(
                    f"{self.directory} is in use by another running verne-mb; "
                    "wait for it to finish or choose another directory",
                    parameter=self.parameter,
                    value=str(self.directory),
                ) from None
            raise
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def release(self) -> None:
        """Release the lock (idempotent)."""
        if self._fd is not None:
            fcntl.flock(self._fd, fcntl.LOCK_UN)
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> DirectoryLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


@contextlib.contextmanager
def locked_directory(directory: str | Path, parameter: str = "out_dir") -> Iterator[Path]:
    """Create ``directory`` if needed and hold its :class:`DirectoryLock`.

    Raises:
        InputError: the path is not a usable directory (a regular file, not
            writable, empty) or another live run holds it; the message names
            ``parameter``.
    """
    directory = prepare_directory(directory, parameter)
    with DirectoryLock(directory, parameter):
        yield directory


def prepare_directory(directory: str | Path, parameter: str = "out_dir") -> Path:
    """Check that ``directory`` can be an output directory and create it.

    Raises:
        InputError: empty name, an existing non-directory, or a place that
            cannot be created or written; the message names ``parameter``.
    """
    if str(directory).strip() == "":
        raise InputError("expected a directory name, got ''", parameter=parameter, value=str(directory))
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise InputError(f"{directory} exists and is not a directory", parameter=parameter, value=str(directory))
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(
            f"cannot create {directory}: {exc.strerror or exc}", parameter=parameter, value=str(directory)
        ) from None
    if not os.access(directory, os.W_OK | os.X_OK):
        raise InputError(f"{directory} is not writable", parameter=parameter, value=str(directory))
    return directory


@contextlib.contextmanager
def streamed_text(path: str | Path) -> Iterator[io.TextIOBase]:
    """A text file written as it goes, atomically: under its temporary name, moved onto ``path`` when complete.

    For outputs too long to hold whole (a program's points): the caller
    writes (appends) to the file yielded; a run that stops early (an error,
    Ctrl-C) leaves no file at ``path`` and no temporary file.
    """
    with _replaced(path, "w", encoding="utf-8", newline="") as f:
        yield f

"""The G-code dialect of ``verne-mb program``: lines in, blocks out, streamed.

``parse(lines)`` reads a part program line by line (any iterable of str or bytes, e.g. an open
file) and yields one :class:`Block` per line that moves or dwells, keeping the modal state a
controller keeps; memory does not grow with the file. It knows nothing of the machine: positions
are in the program frame (the workpiece frame, Z up, mm, work offset added).

Work in progress: the public types are final, ``parse`` is being completed.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Mapping

from verne_mb.program.gcode_blocks import Arc, Block, GCodeError

__all__ = ["Arc", "Block", "GCodeError", "parse"]


def parse(
    lines: Iterable[str | bytes],
    *,
    offsets: Mapping[str, tuple[float, float, float]] | None = None,
    resolve: Callable[[str, Block], tuple[float, float, float]] | None = None,
) -> Iterator[Block]:
    """The blocks of a part program, one per line that moves or dwells, in file order.

    Args:
        lines: the program's lines (str, or bytes decoded as UTF-8), newlines optional.
        offsets: work offsets ``"G54"`` .. ``"G59"`` -> (x, y, z) mm in the program frame; an
            offset not given is zero. G54 is in force at the start.
        resolve: called as ``resolve(kind, block)`` with kind ``"G53"`` or ``"G28"`` for those
            blocks; answers the block's end point in the program frame (mm) so the modal
            position continues where the machine really is. Without it, G53 words are taken as
            program coordinates and G28's home is the program frame's origin (0, 0, 0).

    Yields:
        Block: with its 1-based line number.

    Raises:
        GCodeError: on the first line the dialect refuses, ``line N: WORD reason``.
    """
    raise NotImplementedError("parse is being written")
    yield  # pragma: no cover

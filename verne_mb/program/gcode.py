"""The G-code dialect of ``verne-mb program``: lines in, blocks out, streamed.

``parse`` takes the modal position before the first line (``start``, ``start_ac``; without a
``resolve`` hook, G28's home is ``start``, by default (0, 0, 0)); a G28 sends the table to
A = C = 0 and its block carries ``via_ac``; an ``Arc`` carries its end radius
(``end_radius_mm``); ``GCodeError`` is built as ``GCodeError(line, word, reason)``.

``parse(lines)`` reads a part program line by line (any iterable of str or
bytes, e.g. an open file) and yields one :class:`Block` per line that moves or
dwells, keeping the modal state a controller keeps; its memory does not grow
with the file. It knows nothing of the machine: positions are in the program
frame (the workpiece frame, Z up, mm, the work offset added), table angles in
degrees. How a line splits into words is :mod:`verne_mb.program.gcode_words`;
arcs are :mod:`verne_mb.program.gcode_arcs`.

The dialect (RS274/NGC with the words CAM posts write):

* Motion, modal: G0 (rapid), G1 (feed), G2/G3 (arcs, see ``gcode_arcs``; P is
  the number of turns, default 1). A line with axis words and no motion code
  repeats the last one (its I/J/K or R are not modal: each arc line gives
  its own); axis words before any motion code are refused. Axis
  words: X, Y, Z (length) and A, C (the table, degrees), each at most once per
  line; A and C move linearly with X, Y, Z.
* Non-modal: G4 dwell, ``G4 P<seconds>`` (the RS274/NGC and LinuxCNC
  convention; so a Fanuc ``G04 P500`` meaning 500 ms reads 500 s) or
  ``G4 X<seconds>`` (Fanuc's), not both; G28: a rapid through the point its
  axis words give (distance mode as in force; axes not given stay) to the home
  tool tip, the table going to A = C = 0 on the way (the program's start
  state); without axis words straight home. Every axis goes home, not only
  the named ones as in LinuxCNC, so ``G28 G91 Z0`` ends at home too. G53: the axis words of this one
  G0/G1 line are machine coordinates (refused under G91 and with arcs).
* Modal states: G17/G18/G19, G20/G21 (inch or mm words; a G20/G21 applies to the
  whole of its line, F included), G90/G91, G90.1/G91.1 (I/J/K absolute or
  incremental, default incremental), G54-G59 (work offsets, G54 at the
  start), G94 (feed per minute, the only one). Accepted with no effect on the
  path: G40, G49, G43 with H (the tool length is the checker's), G80 (kept
  apart from the motion group, as Fanuc does, so ``G0 G80`` is one line),
  G61, G64 (P, Q ignored).
* F: the feed per minute, in the length unit in force on its line, kept as a
  physical speed across a later G20/G21; on a block that moves only the table
  its number is degrees per minute. F must be positive; G1/G2/G3 before any F
  is refused.
* M0, M1 (accepted), M2, M30 (end of program: the lines after it are not
  read), M3/M4/M5, M6, M8/M9; S and T (accepted). N numbers (integers, leading
  zeros allowed), at most one per line.

Refused, naming the word: G81-G89, G73, G76 (canned cycles), G41/G42 (cutter
compensation), G5.x (splines), any other G or M code, letters outside the
dialect (B, D, E, L, U, V, W...), a word with no meaning on its line (I/J/K/R
off an arc, H without G43, P, Q, X where nothing reads them), a word twice,
two codes of one modal group, an arc without I/J/K or R or with both, plus
what ``gcode_words`` refuses.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field

from verne_mb.exceptions import InputError
from verne_mb.program.gcode_arcs import OFFSET_LETTER, arc_from_centre, centre_from_radius
from verne_mb.program.gcode_blocks import NAN3, PLANE_AXES, Arc, Block, GCodeError, WordError
from verne_mb.program.gcode_words import Word, split_words

__all__ = ["Arc", "Block", "GCodeError", "parse"]

MM_PER_INCH = 25.4
MAX_LINE_CHARS = 1 << 16  # a longer line is refused before it is read further
NOT_TEXT = "the line is not text: undecodable bytes (a binary file?)"
WORK_OFFSETS = ("G54", "G55", "G56", "G57", "G58", "G59")

_G_GROUPS = {
    **dict.fromkeys(("G0", "G1", "G2", "G3"), "motion"),
    **dict.fromkeys(("G4", "G28"), "non-modal"),
    "G53": "machine coordinates",
    **dict.fromkeys(("G17", "G18", "G19"), "plane"),
    **dict.fromkeys(("G20", "G21"), "units"),
    **dict.fromkeys(("G90", "G91"), "distance"),
    **dict.fromkeys(("G90.1", "G91.1"), "arc distance"),
    "G94": "feed mode",
    "G40": "cutter compensation",
    **dict.fromkeys(("G43", "G49"), "tool length"),
    **dict.fromkeys(WORK_OFFSETS, "work offset"),
    **dict.fromkeys(("G61", "G64"), "path control"),
    "G80": "canned cycle",
}
_G_REFUSED = {
    **dict.fromkeys([f"G{k}" for k in (73, 76, *range(81, 90))], "canned cycles"),
    **dict.fromkeys(("G41", "G42", "G41.1", "G42.1"), "cutter compensation"),
    **dict.fromkeys(("G5", "G5.1", "G5.2", "G5.3"), "splines"),
}
_M_GROUPS = {
    **dict.fromkeys(("M0", "M1", "M2", "M30"), "stopping"),
    **dict.fromkeys(("M3", "M4", "M5"), "spindle"),
    "M6": "tool change",
    **dict.fromkeys(("M8", "M9"), "coolant"),
}
_OTHER_LETTERS = frozenset("FSTXYZACIJKRPQH")
#: What reads each letter that can be left unread, for the refusal of one that nothing on its line reads.
_READ_BY = {
    **dict.fromkeys("IJK", " (I, J, K are an arc's centre: G2/G3 in the plane's axes)"),
    "R": " (R is an arc's radius: G2/G3)",
    "P": " (P is read by G4, G64 and G2/G3)",
    "Q": " (Q is read by G64)",
    "H": " (H is read by G43)",
}
_AXES = "XYZAC"


class _Line:
    """The words of one line sorted by meaning, and which of them something has read.

    Attributes:
        g: modal group -> (code, word) of the line's G words; ``m`` the same of its M words.
        words: letter -> word of the line's other words (N apart); ``read`` the letters read.
        n: the N number, or None.
    """

    __slots__ = ("g", "m", "words", "n", "read")

    def __init__(self):
        self.g: dict[str, tuple[str, Word]] = {}
        self.m: dict[str, tuple[str, Word]] = {}
        self.words: dict[str, Word] = {}
        self.n: int | None = None
        self.read: set[str] = set()

    def code(self, group: str) -> str | None:
        """The code of ``group`` on this line (``"G20"``), or None."""
        return self.g[group][0] if group in self.g else None

    def take(self, letter: str) -> Word | None:
        """The word of ``letter`` on this line, marked as read, or None."""
        if letter in self.words:
            self.read.add(letter)
        return self.words.get(letter)

    def unread(self) -> Word | None:
        """The first word nothing on the line has read, or None."""
        return next((w for letter, w in self.words.items() if letter not in self.read), None)


@dataclass
class _State:
    """The controller's modal state between lines (program frame, mm, degrees)."""

    offsets: dict[str, tuple[float, float, float]]
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    home: tuple[float, float, float] = (0.0, 0.0, 0.0)  # the standalone G28's home: the start
    table: tuple[float, float] = (0.0, 0.0)
    plane: str = "G17"
    inch: bool = False
    incremental: bool = False
    arc_absolute: bool = False
    work: str = "G54"
    motion: str | None = None
    feed_mm_min: float | None = None
    feed_number: float | None = None
    ended: bool = False
    modes: dict[str, str] = field(default_factory=dict)  # accepted states with no effect on the path

    @property
    def scale(self) -> float:
        """Millimetres per unit of a length word."""
        return MM_PER_INCH if self.inch else 1.0


def parse(
    lines: Iterable[str | bytes],
    *,
    offsets: Mapping[str, tuple[float, float, float]] | None = None,
    resolve: Callable[[str, Block], tuple[float, float, float]] | None = None,
    start: tuple[float, float, float] = (0.0, 0.0, 0.0),
    start_ac: tuple[float, float] = (0.0, 0.0),
) -> Iterator[Block]:
    """The blocks of a part program, one per line that moves or dwells, in file order.

    Streamed: a line is read, checked and its block yielded before the next is read. The
    arguments are checked at the call, the lines as they are read.

    Args:
        lines: the program's lines (str, or bytes decoded as UTF-8), newlines optional. For an
            exact line number on undecodable bytes, give the file opened in binary mode.
        offsets: work offsets ``"G54"`` .. ``"G59"`` -> (x, y, z) mm in the program frame; an
            offset not given is zero. G54 is in force at the start.
        resolve: called as ``resolve(kind, block)`` with kind ``"G53"`` or ``"G28"`` for those
            blocks; answers the block's end point in the program frame (mm) so the modal
            position continues where the machine really is. Without it, G53 words are taken as
            program coordinates and G28's home is ``start``.
        start: the tool tip's position before the first line, program frame, mm (a checker gives
            the home tool tip there).
        start_ac: the table's (A, C) before the first line, degrees.

    Returns:
        An iterator of :class:`Block`, each with its 1-based line number.

    Raises:
        GCodeError: (while iterating) on the first line the dialect refuses, ``line N: WORD reason``.
        InputError: ``offsets`` names something other than G54-G59, or ``offsets``, ``start``
            or ``start_ac`` is not of finite numbers.
    """
    state = _State(offsets=_work_offsets(offsets))
    state.position = _finite(start, 3, "start")
    state.table = _finite(start_ac, 2, "start_ac")
    state.home = state.position
    return _blocks(state, lines, resolve)


def _blocks(state: _State, lines: Iterable[str | bytes], resolve) -> Iterator[Block]:
    """The generator behind :func:`parse`."""
    for number, text in _numbered(lines):
        try:
            block = _execute(state, number, text, split_words(text), resolve)
        except WordError as refused:
            raise GCodeError(number, refused.word, refused.reason) from None
        if block is not None:
            yield block
        if state.ended:
            return


def _finite(value, size: int, parameter: str) -> tuple[float, ...]:
    """``value`` as a tuple of ``size`` finite floats, or an InputError naming ``parameter``."""
    try:
        numbers = tuple(float(c) for c in value)
    except (TypeError, ValueError):
        numbers = ()
    if len(numbers) != size or not all(math.isfinite(c) for c in numbers):
        raise InputError(f"must be {size} finite numbers", parameter=parameter, value=value)
    return numbers


def _work_offsets(offsets) -> dict[str, tuple[float, float, float]]:
    """G54-G59 -> (x, y, z) mm, zero where not given; refuses other names and non-finite values."""
    table = dict.fromkeys(WORK_OFFSETS, (0.0, 0.0, 0.0))
    for name, value in (offsets or {}).items():
        key = str(name).upper()
        if key not in table:
            raise InputError(f"names {name!r}: the work offsets are G54 to G59", parameter="offsets", value=name)
        table[key] = _finite(value, 3, "offsets")
    return table


def _numbered(lines: Iterable[str | bytes]) -> Iterator[tuple[int, str]]:
    """(1-based line number, text without newline), refusing what does not decode as text."""
    source = _bounded(lines)
    number = 0
    while True:
        try:
            raw = next(source)
        except StopIteration:
            return
        except UnicodeDecodeError:
            raise GCodeError(number + 1, "", NOT_TEXT) from None
        number += 1
        if len(raw) >= _PIECE and not raw.endswith(
            b"\n" if isinstance(raw, bytes | bytearray) else "\n"
        ):  # a piece of a longer line: not decoded
            raise GCodeError(number, "", f"the line is longer than {MAX_LINE_CHARS} characters (not a part program?)")
        if isinstance(raw, bytes | bytearray):
            try:
                raw = bytes(raw).decode("utf-8")
            except UnicodeDecodeError:
                raise GCodeError(number, "", NOT_TEXT) from None
        text = raw.rstrip("\r\n")
        if len(text) > MAX_LINE_CHARS:
            raise GCodeError(number, "", f"the line is longer than {MAX_LINE_CHARS} characters (not a part program?)")
        yield number, (text.removeprefix("\ufeff") if number == 1 else text)


#: Most a file's ``readline`` returns at a time: characters (text mode) or bytes (binary mode), room for a line
#: of ``MAX_LINE_CHARS`` characters of up to 4 bytes each in UTF-8 and its newline. A piece this long without a
#: newline is part of a longer line.
_PIECE = 4 * (MAX_LINE_CHARS + 1)


def _bounded(lines: Iterable[str | bytes]) -> Iterator[str | bytes]:
    """The lines; from a file (``readline``) at most :data:`_PIECE` characters or bytes at a time.

    So a file without newlines is never read whole, and a line of
    ``MAX_LINE_CHARS`` characters of any width is read in one piece.
    """
    readline = getattr(lines, "readline", None)
    if readline is None:
        yield from lines
        return
    while raw := readline(_PIECE):
        yield raw


def _execute(state: _State, number: int, text: str, words: list[Word], resolve) -> Block | None:
    """Run one line on the modal state: its modes first, then its motion; the block or None."""
    line = _sort(words)
    _set_modes(state, line)
    block = _move(state, line, number, text, resolve)
    left = line.unread()
    if left is not None:
        raise WordError(left.text, f"has no meaning on this line{_READ_BY.get(left.letter, '')}")
    if line.m.get("stopping", ("",))[0] in ("M2", "M30"):
        state.ended = True
    return block


def _code_of(word: Word) -> str:
    """The code a G or M word names, normalised (``g01`` -> ``G1``, ``G90.10`` -> ``G90.1``)."""
    tenths = round(word.value * 10)
    if word.value < 0 or abs(word.value * 10 - tenths) > 1e-9:
        return f"{word.letter}{word.number}"
    whole, tenth = divmod(tenths, 10)
    return f"{word.letter}{whole}" + (f".{tenth}" if tenth else "")


def _sort(words: list[Word]) -> _Line:
    """The words of a line sorted by meaning; refuses unknown codes and letters, and repeats."""
    line = _Line()
    for word in words:
        if word.letter in "GM":
            _sort_code(line, word)
        elif word.letter == "N":
            if line.n is not None:
                raise WordError(word.text, "is a second N word on the line")
            if not word.number.isdigit():
                raise WordError(word.text, "is not a line number (N takes a whole number)")
            line.n = int(word.number)
        elif word.letter in _OTHER_LETTERS:
            if word.letter in line.words:
                raise WordError(word.text, f"is a second {word.letter} word on the line")
            line.words[word.letter] = word
        else:
            raise WordError(word.text, "is not supported (no such word in the dialect)")
    return line


def _sort_code(line: _Line, word: Word) -> None:
    """File a G or M word under its modal group; refuses unknown or refused codes and clashes."""
    code = _code_of(word)
    if code in _G_REFUSED:
        raise WordError(word.text, f"is not supported ({_G_REFUSED[code]})")
    groups, table = (_G_GROUPS, line.g) if word.letter == "G" else (_M_GROUPS, line.m)
    group = groups.get(code)
    if group is None:
        raise WordError(word.text, f"is not supported (unknown {word.letter} code)")
    if group in table:
        raise WordError(word.text, f"is a second {group} code on the line (with {table[group][1].text})")
    table[group] = (code, word)


def _set_modes(state: _State, line: _Line) -> None:
    """The line's modal codes and F, S, T, H, P, Q words, in the order a controller takes them."""
    if line.code("units"):
        state.inch = line.code("units") == "G20"
    feed = line.take("F")
    if feed is not None:
        if not feed.value > 0:
            raise WordError(feed.text, "is not a positive feed")
        state.feed_number = feed.value
        state.feed_mm_min = feed.value * state.scale
    for letter in "ST":
        word = line.take(letter)
        if word is not None and word.value < 0:
            raise WordError(word.text, "is negative")
    if len(line.g) <= ("motion" in line.g) and not line.m:
        return  # the common line: nothing modal but its motion
    state.plane = line.code("plane") or state.plane
    if line.code("distance"):
        state.incremental = line.code("distance") == "G91"
    if line.code("arc distance"):
        state.arc_absolute = line.code("arc distance") == "G90.1"
    state.work = line.code("work offset") or state.work
    _set_accepted_modes(state, line)


def _set_accepted_modes(state: _State, line: _Line) -> None:
    """The states a post writes that do not change the path: kept, with their words read."""
    for group in ("feed mode", "cutter compensation", "tool length", "path control", "canned cycle"):
        if line.code(group):
            state.modes[group] = line.code(group)
    if line.code("tool length") == "G43":
        line.take("H")
    if line.code("path control") == "G64":
        line.take("P")
        line.take("Q")
    for group, (code, _) in line.m.items():
        state.modes[group] = code


def _move(state: _State, line: _Line, number: int, text: str, resolve) -> Block | None:
    """The line's motion (or dwell) as a block, the modal position moved to its end; or None."""
    kind = line.code("non-modal")
    if line.code("motion"):
        state.motion = line.code("motion")
    if kind is not None and (line.code("motion") or line.code("machine coordinates")):
        other = line.g.get("motion", line.g.get("machine coordinates"))[1]
        raise WordError(other.text, f"cannot share a line with {kind}")
    head = {"line": number, "n": line.n, "text": text, "start": state.position, "start_ac": state.table}
    if kind == "G4":
        return _dwell(state, line, head)
    axes = {letter: line.take(letter) for letter in _AXES if letter in line.words}
    if kind == "G28":
        return _home(state, axes, head, resolve)
    if not axes:
        if state.motion in ("G2", "G3") and any(letter in line.words for letter in "IJKR"):
            raise WordError(_motion_word(state, line), "has no end point (an arc needs axis words)")
        return None
    if state.motion is None:
        raise WordError(next(iter(axes.values())).text, "has no motion mode (no G0, G1, G2 or G3 before it)")
    if line.code("machine coordinates"):
        return _machine_move(state, line, axes, head, resolve)
    end, end_ac = _targets(state, axes)
    if state.motion in ("G2", "G3"):
        block = _arc(state, line, end, end_ac, head)
    else:
        feed = _feed(state, line, end == state.position and end_ac != state.table)
        block = Block(motion=state.motion, end=end, end_ac=end_ac, feed_mm_min=feed, **head)
    state.position, state.table = block.end, block.end_ac
    return block


def _motion_word(state: _State, line: _Line) -> str:
    """The motion word as written on the line, or the modal motion's code when it is not."""
    return line.g["motion"][1].text if "motion" in line.g else state.motion


def _feed(state: _State, line: _Line, table_only: bool) -> float | None:
    """The block's feed: None for G0; mm/min, or the F number in deg/min for a table-only move."""
    if state.motion == "G0":
        return None
    if state.feed_mm_min is None:
        raise WordError(_motion_word(state, line), "before any feed (no F word yet)")
    return state.feed_number if table_only else state.feed_mm_min


def _targets(state: _State, axes: dict[str, Word]):
    """The end point (program frame, mm) and table angles (deg) the axis words name."""
    offset = state.offsets[state.work]
    end = list(state.position)
    for i, letter in enumerate("XYZ"):
        if letter in axes:
            value = axes[letter].value * state.scale
            end[i] = end[i] + value if state.incremental else value + offset[i]
    end_ac = list(state.table)
    for i, letter in enumerate("AC"):
        if letter in axes:
            end_ac[i] = end_ac[i] + axes[letter].value if state.incremental else axes[letter].value
    return tuple(end), tuple(end_ac)


def _arc(state: _State, line: _Line, end, end_ac, head) -> Block:
    """A G2/G3 block: centre from I/J/K or R, direction, turns (P), helix along the normal."""
    clockwise = state.motion == "G2"
    u, v, w = PLANE_AXES[state.plane]
    word = _motion_word(state, line)
    feed = _feed(state, line, False)
    normal = line.words.get(OFFSET_LETTER[w])
    if normal is not None:
        raise WordError(normal.text, f"is not an offset of a {state.plane} arc")
    ij = [line.take(OFFSET_LETTER[u]), line.take(OFFSET_LETTER[v])]
    radius = line.take("R")
    if radius is not None and any(ij):
        raise WordError(radius.text, "cannot be given with I/J/K")
    if radius is None and not any(ij):
        raise WordError(word, "has neither I/J/K nor R")
    turns = _turns(line.take("P"))
    start = state.position
    if radius is not None:
        centre = centre_from_radius(start, end, state.plane, radius.value * state.scale, clockwise, radius.text)
    else:
        offset = state.offsets[state.work]
        base = (offset[u], offset[v]) if state.arc_absolute else (start[u], start[v])
        centre = tuple(b + (o.value * state.scale if o else 0.0) for b, o in zip(base, ij))
    arc = arc_from_centre(start, end, state.plane, centre, clockwise, turns, word)
    return Block(motion=state.motion, end=end, end_ac=end_ac, feed_mm_min=feed, arc=arc, **head)


def _turns(word: Word | None) -> int:
    """An arc's P: the number of turns, a whole number from 1 (1 when not given)."""
    if word is None:
        return 1
    if not word.number.isdigit() or word.value < 1:
        raise WordError(word.text, "is not a number of turns (a whole number from 1)")
    return int(word.value)


def _dwell(state: _State, line: _Line, head) -> Block:
    """A G4 block: P seconds, or X seconds; the tool tip stays."""
    seconds = [line.take("P"), line.take("X")]
    if all(seconds):
        raise WordError(seconds[1].text, "cannot be given with P on a G4 (both are the dwell)")
    word = seconds[0] or seconds[1]
    if word is None:
        raise WordError(line.g["non-modal"][1].text, "has no dwell time (P seconds)")
    if word.value < 0:
        raise WordError(word.text, "is a negative dwell")
    return Block(motion="G4", end=state.position, end_ac=state.table, dwell_s=word.value, **head)


def _home(state: _State, axes: dict[str, Word], head, resolve) -> Block:
    """A G28 block: through the named point (if any) to the home tool tip, the table to A = C = 0."""
    via, via_ac = _targets(state, axes) if axes else (None, None)
    block = Block(motion="G28", end=NAN3, end_ac=(0.0, 0.0), via=via, via_ac=via_ac, **head)
    state.position = _resolved(resolve, "G28", block, state.home)
    state.table = block.end_ac
    return block


def _machine_move(state: _State, line: _Line, axes: dict[str, Word], head, resolve) -> Block:
    """A G53 G0/G1 block: the axis words are machine coordinates; NaN for the axes not given."""
    word = line.g["machine coordinates"][1].text
    if state.incremental:
        raise WordError(word, "is not supported under G91 (machine coordinates are absolute)")
    if state.motion not in ("G0", "G1"):
        raise WordError(word, f"is not supported with {state.motion} (only G0 and G1)")
    given = {letter: w.value * state.scale for letter, w in axes.items() if letter in "XYZ"}
    end = tuple(given.get(letter, math.nan) for letter in "XYZ")
    end_ac = tuple(axes[letter].value if letter in axes else a for letter, a in zip("AC", state.table))
    table_only = not given and end_ac != state.table
    feed = _feed(state, line, table_only)
    block = Block(motion=state.motion, end=end, end_ac=end_ac, feed_mm_min=feed, machine_coordinates=True, **head)
    standalone = tuple(given.get(letter, p) for letter, p in zip("XYZ", state.position))
    state.position = _resolved(resolve, "G53", block, standalone)
    state.table = end_ac
    return block


def _resolved(resolve, kind: str, block: Block, standalone) -> tuple[float, float, float]:
    """Where the tool tip is after a G53 or G28 block: the checker's answer, or the standalone one."""
    if resolve is None:
        return tuple(float(c) for c in standalone)
    return tuple(float(c) for c in resolve(kind, block))

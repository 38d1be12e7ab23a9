"""One line of G-code into its words, read as controllers read them.

A word is a letter and a number (``X-56.128``, ``g2``, ``N0010``). Letters may be
of either case and spaces (and tabs) may stand anywhere or nowhere: they are
removed before the line is split, as RS274/NGC prescribes, so ``N80G0X53.Y-56.128``
and ``n80 g0 x53. y-56.128`` are the same line. Numbers are decimal with an
optional sign and point: ``53.``, ``.5``, ``+3``, ``-0.``; ``1.2.3`` is refused, and so
are exponents (``1e3``: no controller reads them) and numbers beyond :data:`MAX_NUMBER`
in magnitude (an N number: beyond :data:`MAX_N_DIGITS` digits).
Comments are ``( ... )`` (not nested, closed on their line) and everything after
``;``. A line that holds only ``%`` (the tape marker) is empty.

What is refused here, whatever the words mean: binary content (a NUL or another
control character), parameters (``#``), expressions (``[``), o-words (and so Fanuc's
``O1234`` program-number line) and any character that starts no word. What the words mean is the parser's business
(:mod:`verne_mb.program.gcode`).
"""

from __future__ import annotations

import re
from typing import NamedTuple

from verne_mb.program.gcode_blocks import WordError

_CONTROL = re.compile(r"[\x00-\x08\x0a-\x1f\x7f-\x9f]")  # C0 and C1 control characters, tab apart
_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)")
_TOKEN = re.compile(r"([A-Za-z])([^A-Za-z]*)")
_WELL_FORMED = re.compile(r"(?:[A-NP-Za-np-z][+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+))*")
#: Largest magnitude of a word's number (mm, inch, degrees, mm/min, seconds, rpm): beyond it no part program.
MAX_NUMBER = 1e6
#: Most significant digits of an N number.
MAX_N_DIGITS = 12
_EXPONENT = re.compile(r"[+-]?[0-9]+")
_WORD = re.compile(r"([A-Za-z])([+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+))")


class Word(NamedTuple):
    """One word of a line.

    Attributes:
        letter: the word's letter, upper case.
        value: its number.
        number: its number as written (``"0010"``, ``"53."``).
        text: the word as written, spaces removed (``"x53."``): what messages name.
    """

    letter: str
    value: float
    number: str
    text: str


def split_words(text: str) -> list[Word]:
    """The words of one line (without its newline), in the order written.

    Raises:
        WordError: binary content, an unclosed comment, ``#``, ``[``, an o-word, a letter
            without a number, a malformed number, or a character that starts no word.
    """
    if _CONTROL.search(text):
        raise WordError("", "the line holds binary content (a NUL or control byte): not a text program")
    if "(" in text or ")" in text or ";" in text:
        text = strip_comments(text)
    code = "".join(text.split())
    if code == "%":
        return []
    if _WELL_FORMED.fullmatch(code) and "e" not in code and "E" not in code:  # the common case: no o-word
        words = [Word(m[1].upper(), float(m[2]), m[2], m[0]) for m in _WORD.finditer(code)]
        for word in words:
            _bounded(word)
        return words
    words = []
    position = 0
    while position < len(code):
        match = _TOKEN.match(code, position)
        if match is None:
            raise _stray(code[position:])
        if match.group(1) in "eE" and words and _EXPONENT.fullmatch(match.group(2)):
            raise WordError(
                words[-1].text + match.group(0), "is not supported (exponent notation: write the number out)"
            )
        words.append(_bounded(_word(match.group(0), match.group(1), match.group(2))))
        position = match.end()
    return words


def strip_comments(text: str) -> str:
    """The line without its ``( ... )`` comments and without what follows ``;``.

    Raises:
        WordError: a ``(`` without its ``)`` on the line, a ``)`` without its ``(``.
    """
    kept = []
    position = 0
    while position < len(text):
        char = text[position]
        if char == ";":
            break
        if char == "(":
            close = text.find(")", position)
            if close < 0:
                raise WordError("(", "opens a comment that is not closed on its line")
            position = close + 1
            continue
        if char == ")":
            raise WordError(")", "closes no comment")
        kept.append(char)
        position += 1
    return "".join(kept)


def _bounded(word: Word) -> Word:
    """``word``, refused when its number is too large to be a part program's."""
    if word.letter == "N":
        if len(word.number.lstrip("0")) > MAX_N_DIGITS:
            raise WordError(word.text, f"is not a line number (more than {MAX_N_DIGITS} digits)")
    elif not abs(word.value) <= MAX_NUMBER:
        raise WordError(word.text, f"is beyond {MAX_NUMBER:.0f} in magnitude (no part program's number)")
    return word


def _word(text: str, letter: str, number: str) -> Word:
    """The word ``letter number``, or the reason it is refused."""
    if letter in "Oo":
        raise WordError(text, "is not supported (O program numbers and o-words)")
    _refuse_parameters(text)
    if not number:
        raise WordError(text, "has no number")
    if _NUMBER.fullmatch(number) is None:
        raise WordError(text, f"is not a number: {number!r}")
    return Word(letter=letter.upper(), value=float(number), number=number, text=text)


def _refuse_parameters(text: str) -> None:
    """Refuse ``#`` parameters and ``[`` expressions, which the dialect does not evaluate."""
    if "#" in text:
        raise WordError(text, "is not supported (# parameters)")
    if "[" in text or "]" in text:
        raise WordError(text, "is not supported (expressions)")


def _stray(rest: str) -> WordError:
    """The refusal of a line whose next character starts no word."""
    head = re.match(r"[^A-Za-z]*", rest).group(0) or rest[0]
    _refuse_parameters(head)
    if head.startswith("/"):
        return WordError("/", "is not supported (block delete)")
    return WordError(head, "starts no word (a word is a letter and a number)")

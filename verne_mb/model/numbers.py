"""How the generated model files (URDF, MJCF, closures) write numbers, and how they are compared.

Floating point differs in its last bits from one machine to the next (the
BLAS kernels that numpy picks at run time, for one), so a generated file
written at full precision matches its generator on one machine only. The
files therefore write every number at a stated resolution, and
``build-model --check`` compares numbers at that resolution:

* geometry (lengths in m, angles in rad, components of unit vectors and
  unit quaternions) is written as a multiple of :data:`RESOLUTION` (1e-12 m,
  1e-12 rad), and a value whose magnitude is below half of it as ``0``
  (no ``-0``): :func:`fixed`;
* physical constants that are not geometry (masses in kg, inertias in
  kg m^2, gains and damping) are written with :data:`SIGNIFICANT_DIGITS`
  significant digits: :func:`significant`;
* two texts agree (:func:`same_text`) when everything that is not a number is
  identical, character for character, and every pair of numbers differs by
  at most ``RESOLUTION + RELATIVE_RESOLUTION * max(|a|, |b|)``, one unit of
  either rule's last digit. A real change of the model (a length changed by
  1e-9 m, say) is far above that; noise in the last bits is far below it.
"""

from __future__ import annotations

import re

#: Absolute resolution of geometry in the generated files: 1e-12 m for lengths, 1e-12 rad for angles,
#: 1e-12 for components of unit vectors and quaternions. The closures hold to 1e-10 m (the solver's tolerance).
DECIMALS = 12
RESOLUTION = 10.0**-DECIMALS
#: Significant digits of masses, inertias, gains and damping (scalar arithmetic on the model file's numbers,
#: the same on every machine but for the last bit).
SIGNIFICANT_DIGITS = 15
#: One unit in the last significant digit, relative (at most).
RELATIVE_RESOLUTION = 10.0 ** (1 - SIGNIFICANT_DIGITS)

# A number token: not part of a name (rod11, rho1) nor of another number.
_NUMBER = re.compile(r"(?<![\w.+-])[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?(?![\w.])")


def fixed(v: float) -> str:
    """``v`` (m, rad or a unit-vector component) as a multiple of :data:`RESOLUTION`, trailing zeros dropped."""
    text = f"{float(v):.{DECIMALS}f}".rstrip("0").rstrip(".")
    return "0" if text in ("-0", "0", "") else text


def significant(v: float) -> str:
    """``v`` (a mass, inertia, gain, ...) with :data:`SIGNIFICANT_DIGITS` significant digits; ``0`` for zero."""
    v = float(v)
    return "0" if v == 0.0 else f"{v:.{SIGNIFICANT_DIGITS}g}"


def _split(text: str) -> tuple[list[str], list[float]]:
    """The text between numbers, and the numbers."""
    return _NUMBER.split(text), [float(m) for m in _NUMBER.findall(text)]


def first_difference(a: str, b: str) -> str | None:
    """Where two generated texts differ beyond the resolution (a short description), or None when they agree."""
    words_a, numbers_a = _split(a)
    words_b, numbers_b = _split(b)
    if len(words_a) != len(words_b):
        return f"{len(numbers_a)} numbers against {len(numbers_b)}"
    for k, (wa, wb) in enumerate(zip(words_a, words_b)):
        if wa != wb:
            return f"text differs after number {k}: {wa.strip()[:40]!r} against {wb.strip()[:40]!r}"
    for k, (x, y) in enumerate(zip(numbers_a, numbers_b)):
        if abs(x - y) > RESOLUTION + RELATIVE_RESOLUTION * max(abs(x), abs(y)):
            return f"number {k} differs: {x!r} against {y!r}"
    return None


def same_text(a: str, b: str) -> bool:
    """Whether two generated texts agree: identical but for numbers within the resolution."""
    return first_difference(a, b) is None

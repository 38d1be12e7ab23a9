"""The statuses of a forward solve and the reasons of ``unassemblable``: names, meanings, codes on disk.

Each status is a string (``Status.OK == "ok"``, and it is written to JSON as
``"ok"``) that carries its meaning, the sentence the report prints beside
its count, and its code, the byte a sampling chunk stores. The codes are
written out here, in the order the statuses had when chunks were first
written, and never derived from the order of the members: a new status takes
a new code, and chunks already on disk read the same.
"""

from __future__ import annotations

from enum import StrEnum


class _Coded(StrEnum):
    """A string enum whose members carry a stable integer ``code`` and a ``meaning``."""

    def __new__(cls, value: str, code: int, meaning: str):
        member = str.__new__(cls, value)
        member._value_ = value
        member.code = code
        member.meaning = meaning
        return member

    @classmethod
    def of_code(cls, code: int):
        """The member stored as ``code``.

        Raises:
            ValueError: no member has that code.
        """
        for member in cls:
            if member.code == int(code):
                return member
        raise ValueError(f"{cls.__name__}: no member has code {code}")

    @classmethod
    def by_code(cls) -> tuple[str, ...]:
        """The members' names indexed by their codes (codes run 0, 1, 2, ... without gaps)."""
        members = sorted(cls, key=lambda m: m.code)
        if [m.code for m in members] != list(range(len(members))):
            raise ValueError(f"{cls.__name__}: codes must run 0, 1, 2, ... without gaps")
        return tuple(m.value for m in members)


class Status(_Coded):
    """The status of one constrained forward-kinematics solve (:mod:`verne_mb.kinematics.closure`)."""

    OK = ("ok", 0, "the closures hold in the working mode")
    OUT_OF_STROKE = ("out_of_stroke", 1, "a slider outside its stroke (not solved)")
    UNASSEMBLABLE = ("unassemblable", 2, "no working-mode closure reachable from home")
    SINGULAR = ("singular", 3, "the closures hold but the passive Jacobian is singular (sigma_min below 1e-6)")
    NOT_CONVERGED = ("not_converged", 4, "the solver did not decide within its step budget")


class Reason(_Coded):
    """Why a slider triple is ``unassemblable``; ``NONE`` (code 0) when it is not."""

    NONE = ("", 0, "not unassemblable")
    RODS_UP = ("rods_up", 1, "the home branch, followed there, has a rod pointing up from its slider")
    PLATFORM_TURNED = (
        "platform_turned",
        2,
        "the home branch, followed there, turns the platform out of the working mode",
    )
    NO_CLOSURE = (
        "no_closure",
        3,
        "the continuation from an assembled neighbour cannot meet the closures (the branch folds before it)",
    )
    NOT_REACHED = ("not_reached", 4, "no assembled configuration lies within reach, so nothing is attempted")


#: The status names indexed by their on-disk codes.
STATUSES = Status.by_code()
#: The reasons of ``unassemblable`` indexed by their on-disk codes (code 0: it is not).
UNASSEMBLABLE_REASONS = Reason.by_code()

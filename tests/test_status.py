"""The statuses' on-disk codes are today's and stay so; the docs list every status."""

import json
import re
from pathlib import Path

import pytest

from verne_mb.kinematics import closure
from verne_mb.kinematics.status import Reason, Status

ROOT = Path(__file__).resolve().parents[1]


def test_on_disk_codes_are_those_chunks_were_written_with():
    # the order of closure.STATUSES / UNASSEMBLABLE_REASONS when codes were STATUSES.index(...)
    written = ("ok", "out_of_stroke", "unassemblable", "singular", "not_converged")
    assert {s.value: s.code for s in Status} == {s: i for i, s in enumerate(written)}
    reasons = ("", "rods_up", "platform_turned", "no_closure", "not_reached")
    assert {r.value: r.code for r in Reason} == {r: i for i, r in enumerate(reasons)}
    assert closure.STATUSES == written and closure.UNASSEMBLABLE_REASONS == reasons


def test_a_status_is_its_string_in_json_and_by_code():
    assert json.dumps({"status": Status.SINGULAR}) == '{"status": "singular"}'
    assert Status.of_code(3) is Status.SINGULAR and Status("singular") is Status.SINGULAR
    with pytest.raises(ValueError, match="no member has code 9"):
        Status.of_code(9)


def test_every_status_has_a_meaning_and_a_row_in_the_docs():
    text = (ROOT / "docs" / "constraints.md").read_text()
    text = text.split("| status | exit | meaning |", 1)[1].split("\n\n", 1)[0]  # the solver's table
    rows = re.findall(r"^\| `(\w+)` \| [01] \|", text, flags=re.M)
    assert rows == [s.value for s in Status]
    assert all(s.meaning for s in Status) and all(r.meaning for r in Reason)

"""Hostile input never breaks the command line.

Whatever the arguments or the model file, ``verne-mb`` ends with exit status
0, 1 or 2, without a traceback, within a bounded time; under ``--json`` it
prints one JSON object with no NaN or infinity; a refusal (exit 2) is one
line on stderr. Input that is malformed (judged here from the words and the
mutation alone) gets exit 2 exactly, and well-formed arguments never do.
Run in-process through ``verne_mb.cli.main``.
"""

from __future__ import annotations

import copy
import itertools
import json
import math
import tempfile
import time
import tomllib
import warnings
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from verne_mb import cli
from verne_mb.model import params
from verne_mb.model.params import MAX_TOOL_LENGTH_MM as MAX_TOOL

from .conftest import model_toml

#: Longest any one hostile command may take, s (the slowest honest answer,
#: a walk from home to the edge of the stroke, takes well under a second).
TIME_LIMIT_S = 20.0


def _no_constant(name):
    raise AssertionError(f"non-finite number {name} in the JSON output")


def run_cli(capsys, argv):
    """Run ``verne-mb argv`` in-process and check the universal properties."""
    t0 = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            code = cli.main(list(argv))
        except SystemExit as exc:  # argparse exits by itself
            code = exc.code
    elapsed = time.perf_counter() - t0
    numeric = [w for w in caught if issubclass(w.category, RuntimeWarning)]
    assert not numeric, (argv, [str(w.message) for w in numeric])
    out, err = capsys.readouterr()
    assert code in (0, 1, 2), (argv, code, err)
    assert "Traceback" not in err and "Warning" not in err, (argv, err)
    assert elapsed < TIME_LIMIT_S, (argv, elapsed)
    if code == 2:
        assert out == "" and len(err.strip().splitlines()) == 1, (argv, err)
    elif "--json" in argv and argv[0] != "--help":
        data = json.loads(out, parse_constant=_no_constant)
        assert isinstance(data, dict) and "status" in data
    return code, out, err


# -- command-line arguments ---------------------------------------------------

NUMBERS = st.one_of(
    st.floats(min_value=-2000.0, max_value=2000.0, allow_nan=False).map(repr),
    st.floats(allow_nan=False, allow_infinity=False).map(repr),
    st.sampled_from(
        [
            "1e308",
            "-1e308",
            "1e20",
            "-1e20",
            "1e7",
            "0",
            "-0",
            "-5",
            "-.5",
            "400",
            "420",
            "1100",
            "nan",
            "-nan",
            "inf",
            "-inf",
            "Infinity",
            "-Infinity",
            "abc",
            "",
            "1e",
            "--",
            "0x10",
            "1,5",
            "5e-324",
            " 7 ",
        ]
    ),
)


#: The words drawn last that no command takes: an unknown option, a fourth number, an option without its value, a
#: model path that is a directory.
NEVER_ACCEPTED = ("--bogus", "extra", "--model", "--model=/", "--tool")


def _number(word: str) -> float | None:
    """The finite number a word states (Python's reading of it), else None."""
    try:
        value = float(word)
    except ValueError:
        return None
    return value if math.isfinite(value) else None


def must_be_refused(argv: list[str]) -> bool:
    """The command line is malformed (docs/cli.md: exit 2): a number that is not a finite number, an interference
    model that does not exist, a tool length outside [0, MAX_TOOL_LENGTH_MM], or a word of :data:`NEVER_ACCEPTED`
    last. Decided from the words alone, without the parser."""
    if argv[-1] in NEVER_ACCEPTED:
        return True
    if argv[0] != "build-model" and any(_number(w) is None for w in argv[1:4]):
        return True
    for option, value in zip(argv, argv[1:]):
        if option == "--collisions" and value not in ("coal", "paper"):
            return True
        if option == "--tool" and not (0.0 <= (_number(value) if _number(value) is not None else -1.0) <= MAX_TOOL):
            return True
    return False


@st.composite
def commands(draw):
    command = draw(st.sampled_from(["fk", "ik", "check", "build-model"]))
    if command == "build-model":
        argv = ["build-model", "--check"]
    else:
        argv = [command, *(draw(NUMBERS) for _ in range(3))]
    if command == "check":
        if draw(st.booleans()):
            argv += ["--tool", draw(NUMBERS)]
        if draw(st.booleans()):
            argv += ["--collisions", draw(st.sampled_from(["coal", "paper", "bogus"]))]
    if draw(st.booleans()):
        argv.append("--json")
    if draw(st.integers(0, 9)) == 0:
        argv.append(draw(st.sampled_from(NEVER_ACCEPTED)))
    return argv


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(argv=commands())
def test_any_arguments_end_in_a_status_never_a_traceback(capsys, argv):
    """Malformed arguments are refused (exit 2, exactly); well-formed ones, however far out, get an answer or a
    status (exit 0 or 1), never a refusal."""
    code, _, err = run_cli(capsys, argv)
    if must_be_refused(argv):
        assert code == 2, (argv, code)
    else:
        assert code in (0, 1), (argv, code, err)


@pytest.mark.parametrize(
    "argv,expected",
    [
        (["ik", "0", "0", "1e308", "--json"], 1),
        (["ik", "0", "0", "1e7", "--json"], 1),
        (["check", "1e20", "1e20", "1e20", "--json"], 1),
        (["check", "1e308", "1e308", "1e308", "--json"], 1),
        (["fk", "1e308", "1e308", "1e308", "--json"], 1),
        (["fk", "-1e308", "0", "0", "--json"], 1),
        (["fk", "-1e308", "-inf", "0", "--json"], 2),
        (["ik", "1e308", "-1e308", "1e308", "--json"], 1),
        (["check", "-111", "1211", "-111", "--json"], 1),
        (["check", "400", "420", "420", "--tool", "1e308", "--json"], 2),
        (["check", "400", "420", "420", "--tool", "1e14", "--json"], 2),
        (["geometric", "--tool", "-inf"], 2),
        (["sample", "--tool", "1e308"], 2),
        (["compare", "--tool", "999"], 2),
        (["report", "--tool", "nan"], 2),
        (["snapshot", "--tool", "5000", "--out", "x.html"], 2),
    ],
)
def test_the_cases_of_issue_11(capsys, argv, expected):
    """Far outside the stroke: out_of_stroke or unreachable at once (exit 1);
    a non-finite number or an impossible tool: refused (exit 2)."""
    code, out, _ = run_cli(capsys, argv)
    assert code == expected
    if code == 1:
        assert json.loads(out)["status"] in ("out_of_stroke", "unreachable")


# -- model-file mutations -----------------------------------------------------

with open(params.NOMINAL_MODEL, "rb") as _f:
    NOMINAL_RAW = tomllib.load(_f)


def _leaves(node, prefix=()):
    """Every key path of the model file (tables, their keys, list entries)."""
    for k, v in node.items():
        path = (*prefix, k)
        yield path
        if isinstance(v, dict):
            yield from _leaves(v, path)
        elif isinstance(v, list) and v and not isinstance(v[0], list):
            yield from ((*path, i) for i in range(len(v)))


KEYS = list(_leaves(NOMINAL_RAW))
_DELETE = object()
MUTATIONS = {
    "delete": _DELETE,
    "string": "x",
    "bool": True,
    "nan": math.nan,
    "inf": math.inf,
    "-inf": -math.inf,
    "huge": 1e308,
    "-huge": -1e308,
    "negative": -1.0,
    "zero": 0.0,
    "list": [1.0],
    "table": {"a": 1.0},
}


def _mutate(raw, path, mutation):
    raw = copy.deepcopy(raw)
    if mutation == "unknown key":  # into the table at (or holding) path
        table = raw
        for k in path:
            if not isinstance(table.get(k) if isinstance(table, dict) else None, dict):
                break
            table = table[k]
        table["unknown_key_added"] = 1.0
        return raw
    node = raw
    for k in path[:-1]:
        node = node[k]
    last = path[-1]
    if MUTATIONS[mutation] is _DELETE:
        del node[last]
    else:
        node[last] = copy.deepcopy(MUTATIONS[mutation])
    return raw


#: Mutations no key of a model file accepts: the model must be refused (exit 2), not merely end in a status. The
#: model file has no true/false key, and no table of it has a key ``a``; the other mutations (a string, a zero, a
#: one-number list, ...) are valid for some keys and may run (exit 0 or 1).
NEVER_VALID = ("nan", "inf", "-inf", "unknown key", "bool", "table")

_TMP = Path(tempfile.mkdtemp(prefix="verne_hostile_"))


def _check_mutated_model(capsys, path, mutation, command):
    model = _TMP / "m.toml"
    model.write_text(model_toml(_mutate(NOMINAL_RAW, path, mutation)))
    code, out, err = run_cli(capsys, [*command, "--model", str(model), "--json"])
    if code == 2:
        assert "key '" in err or "--model" in err, err
    return code


def test_the_test_writer_reproduces_the_nominal_model():
    model = _TMP / "nominal.toml"
    model.write_text(model_toml(NOMINAL_RAW))
    assert tomllib.loads(model.read_text()) == NOMINAL_RAW


@settings(max_examples=250, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    path=st.sampled_from(KEYS),
    mutation=st.sampled_from([*MUTATIONS, "unknown key"]),
    command=st.sampled_from(
        [
            ("fk", "400", "420", "420"),
            ("check", "400", "420", "420"),
            ("check", "400", "420", "420", "--collisions", "paper"),
            ("ik", "0", "0", "1000"),
        ]
    ),
)
def test_any_model_file_mutation_ends_in_a_status_never_a_traceback(capsys, path, mutation, command):
    code = _check_mutated_model(capsys, path, mutation, command)
    if mutation in NEVER_VALID:
        assert code == 2, (path, mutation, command)


@pytest.mark.parametrize("mutation", ["nan", "inf", "huge", "string", "unknown key"])
@pytest.mark.parametrize(
    "path",
    [
        ("L1",),
        ("home", "rho"),
        ("tool_lengths",),
        ("collision", "pairs"),
        ("glk", "delta_deg"),
        ("shapes", "rod_radius"),
    ],
)
def test_invalid_values_of_the_main_keys_are_refused_naming_the_key(capsys, path, mutation):
    code = _check_mutated_model(capsys, path, mutation, ("check", "400", "420", "420"))
    assert code == 2


@pytest.mark.slow
def test_every_key_times_every_mutation(capsys):
    """The exhaustive sweep: every key of models/verne.toml under every mutation."""
    for path, mutation in itertools.product(KEYS, [*MUTATIONS, "unknown key"]):
        _check_mutated_model(capsys, path, mutation, ("check", "400", "420", "420"))

"""The one atomic writer (verne_mb.files) as the sampling modules rely on it:
never a half-written file, temporary names unique per process, clean-up
that spares live writers, a directory lock that a second process cannot
take and that dies with its holder, output directories checked up front;
and no module of the package writes a file any other way."""

from __future__ import annotations

import ast
import json
import math
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

import verne_mb.workspace as workspace
from verne_mb import files
from verne_mb.exceptions import InputError


def test_write_npz_and_json_round_trip_and_leave_no_temporary(tmp_path):
    arrays = {"rho_mm": np.arange(12.0).reshape(4, 3), "bits": np.array([[1, 2, 3, 4]], dtype=np.uint16)}
    files.write_npz(tmp_path / "chunk.npz", arrays)
    with np.load(tmp_path / "chunk.npz") as z:
        assert all(np.array_equal(z[k], v) and z[k].dtype == v.dtype for k, v in arrays.items())
    files.write_json(tmp_path / "summary.json", {"volume_m3": 0.175})
    assert json.loads((tmp_path / "summary.json").read_text()) == {"volume_m3": 0.175}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["chunk.npz", "summary.json"]


def test_a_non_finite_number_never_reaches_a_json_file(tmp_path):
    """The old file stays as it was; no temporary is left behind."""
    files.write_json(tmp_path / "summary.json", {"volume_m3": 0.1})
    for bad in (math.nan, math.inf):
        with pytest.raises(ValueError):
            files.write_json(tmp_path / "summary.json", {"volume_m3": bad})
    assert json.loads((tmp_path / "summary.json").read_text()) == {"volume_m3": 0.1}
    assert [p.name for p in tmp_path.iterdir()] == ["summary.json"]


def test_temporary_names_are_unique_per_process_and_per_call(tmp_path, monkeypatch):
    """Two writers of one file (two processes, or two calls) never share a
    temporary name, and the name carries the writer's process id."""
    seen = []
    real_replace = os.replace

    def spy(src, dst):
        seen.append(Path(src).name)
        real_replace(src, dst)

    monkeypatch.setattr(os, "replace", spy)
    for _ in range(20):
        files.write_bytes(tmp_path / "chunk_000000.npz", b"x")
    assert len(set(seen)) == 20
    assert all(name.startswith(".chunk_000000.npz.") and f".{os.getpid()}." in name for name in seen)


def test_stale_temporaries_of_dead_writers_go_those_of_live_ones_stay(tmp_path):
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    try:
        keep = [
            tmp_path / f".chunk_000001.npz.{live.pid}.00000000.tmp",
            tmp_path / f".summary.json.{os.getpid()}.11111111.tmp",
            tmp_path / "chunk_000001.npz",
        ]
        gone = tmp_path / f".chunk_000002.npz.{dead.pid}.22222222.tmp"
        for p in [*keep, gone]:
            p.write_bytes(b"partial")
        assert files.remove_stale_temporaries(tmp_path) == 1
        assert all(p.exists() for p in keep) and not gone.exists()
    finally:
        live.kill()
        live.wait()


def test_a_directory_lock_keeps_a_second_process_out_and_dies_with_its_holder(tmp_path):
    """While another process holds --out, taking it fails with a message
    naming --out; once that process is killed (no chance to clean up), the
    lock is free again."""
    out = tmp_path / "out"
    holder = subprocess.Popen(
        [
            sys.executable,
            "-c",
            textwrap.dedent(f"""
        import sys, time
        from verne_mb import files
        with files.locked_directory({str(out)!r}):
            print("locked", flush=True)
            time.sleep(60)
        """),
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(InputError, match="out_dir"), files.locked_directory(out):
            pass
    finally:
        holder.kill()
        holder.wait()
    deadline = time.time() + 10
    while True:
        try:
            with files.locked_directory(out):
                break
        except InputError:
            assert time.time() < deadline, "the lock outlived its holder"
            time.sleep(0.05)


@pytest.mark.parametrize("where", ["", "   ", "FILE", "FILE/sub"])
def test_an_unusable_output_directory_is_refused_naming_the_option(tmp_path, monkeypatch, where):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "FILE").write_text("keep me")
    with pytest.raises(InputError, match="out_dir"):
        files.prepare_directory(where, "out_dir")
    assert [p.name for p in tmp_path.iterdir()] == ["FILE"]


#: Calls that write a file by a module's own name (``np.save``, ``json.dump``, ...), by the receiver's name.
_MODULE_WRITERS = {
    "np": {"save", "savez", "savez_compressed", "savetxt"},
    "json": {"dump"},
    "pickle": {"dump"},
    "marshal": {"dump"},
    "os": {"replace", "rename", "write"},
    "shutil": {"copy", "copyfile", "copy2", "copytree", "move"},
    "tempfile": {"mkstemp", "NamedTemporaryFile"},
}
#: Methods that write a file whatever their receiver (a Path, an array, a figure, a profile).
_METHOD_WRITERS = {"write_text", "write_bytes", "tofile", "dump_stats", "to_csv", "savefig"}


def _in_memory_buffers(tree) -> set[str]:
    """Names bound to ``io.BytesIO()`` or ``io.StringIO()`` in a module: writing into them writes no file."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Call):
            f = node.value.func
            if isinstance(f, ast.Attribute) and f.attr in ("BytesIO", "StringIO"):
                names |= {t.id for t in node.targets if isinstance(t, ast.Name)}
    return names


def _write_mode(call: ast.Call) -> bool:
    """An ``open(...)`` call whose mode writes (w, a, x or +)."""
    mode = call.args[1] if len(call.args) > 1 else next((k.value for k in call.keywords if k.arg == "mode"), None)
    return isinstance(mode, ast.Constant) and any(c in str(mode.value) for c in "wax+")


def _offences(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    buffers = _in_memory_buffers(tree)
    out = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        into_buffer = bool(node.args) and isinstance(node.args[0], ast.Name) and node.args[0].id in buffers
        if isinstance(f, ast.Name) and f.id == "open" and _write_mode(node):
            out.append(f"{path.name}:{node.lineno} open()")
        elif isinstance(f, ast.Attribute) and isinstance(f.value, ast.Name) and f.value.id in _MODULE_WRITERS:
            if f.attr in _MODULE_WRITERS[f.value.id] and not into_buffer:
                out.append(f"{path.name}:{node.lineno} {f.value.id}.{f.attr}()")
        elif isinstance(f, ast.Attribute) and f.attr in _METHOD_WRITERS and not into_buffer:
            if not (isinstance(f.value, ast.Name) and f.value.id == "files"):
                out.append(f"{path.name}:{node.lineno} .{f.attr}()")
    return out


def test_the_package_writes_files_only_through_verne_mb_files():
    """No file written by open(), Path.write_*, numpy or json dumps, a figure's savefig, a rename or a copy anywhere
    in verne_mb but verne_mb/files.py (writing into an in-memory buffer is no file): every file goes through
    verne_mb.files (atomic, unique temporary names), as files.py says; its lock file is the one written in place."""
    root = Path(workspace.__file__).parents[1]
    offences = [o for path in sorted(root.rglob("*.py")) if path.name != "files.py" for o in _offences(path)]
    assert not offences, offences
    lock = [o for o in _offences(root / "files.py") if "os.write" in o]
    assert len(lock) == 1 and "os.replace" in " ".join(_offences(root / "files.py"))


def test_the_writer_check_sees_a_write_it_must_refuse(tmp_path):
    """The check above can fail: a module writing a JSON file in place, a figure to a path, a copy, is caught."""
    bad = tmp_path / "bad.py"
    bad.write_text(
        "import io, json, shutil\n"
        "def f(fig, obj):\n"
        "    json.dump(obj, open('x.json', 'w'))\n"
        "    fig.savefig('x.png')\n"
        "    shutil.copyfile('a', 'b')\n"
        "    buf = io.BytesIO()\n"
        "    fig.savefig(buf)\n"
    )
    assert sorted(o.split(" ", 1)[1] for o in _offences(bad)) == [
        ".savefig()",
        "json.dump()",
        "open()",
        "shutil.copyfile()",
    ]

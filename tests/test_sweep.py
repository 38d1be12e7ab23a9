"""Design sweeps on dask.distributed: a cluster started here runs a small
sweep whose nominal variant equals a plain sampling run; invalid variants
are reported and skipped; a killed sweep resumes."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from verne_mb.workspace import sampling, sweep

pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def cluster():
    from dask.distributed import LocalCluster

    c = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    yield c
    c.close()


def _plan(p):
    return sampling.Plan.make(p, samples=3000, seed=4, chunk_size=1000)


def test_sweep_on_a_two_worker_cluster(cluster, nominal, tmp_path):
    swept = [sweep.parse_param("L1=690,700"), sweep.parse_param("r1=150,250")]
    result = sweep.run(nominal, swept, _plan(nominal), [0.0, 100.0], "paper", tmp_path / "sw",
                       scheduler=cluster.scheduler_address)
    by = {(v["params"]["L1"], v["params"]["r1"]): v for v in result["variants"]}
    assert len(by) == 4
    # r1 >= R1 is refused, naming the key, and the others complete
    for L1 in (690.0, 700.0):
        assert not by[(L1, 250.0)]["valid"] and "'r1'" in by[(L1, 250.0)]["error"]
        assert by[(L1, 150.0)]["valid"] and len(by[(L1, 150.0)]["results"]) == 4
    # the nominal variant gives the numbers of a plain run with the same samples
    plain = sampling.run(nominal, _plan(nominal), [0.0, 100.0], "paper", tmp_path / "plain", workers=2)
    nominal_results = by[(700.0, 150.0)]["results"]
    for a, b in zip(nominal_results, plain["results"]):
        assert (a["tool_mm"], a["point"]) == (b["tool_mm"], b["point"])
        assert a["volume_m3"] == b["volume_m3"] and a["feasible_samples"] == b["feasible_samples"]
    # sensitivity: a slope per swept key with at least two valid values
    s = result["sensitivity"]
    assert set(s) == {"L1"}
    dv = next(x["dV_dkey_m3_per_unit"] for x in s["L1"]["slopes"] if x["tool_mm"] == 0 and x["point"] == "P")
    v690 = next(r["volume_m3"] for r in by[(690.0, 150.0)]["results"] if r["tool_mm"] == 0 and r["point"] == "P")
    v700 = next(r["volume_m3"] for r in nominal_results if r["tool_mm"] == 0 and r["point"] == "P")
    assert dv == pytest.approx((v700 - v690) / 10.0)
    assert json.loads((tmp_path / "sw" / "sweep.json").read_text())["variants"][0]["params"]


def test_bad_sweep_keys_exit_2(capsys, tmp_path):
    from verne_mb import cli

    for arg, words in (("bogus=1,2", "'bogus'"), ("L1=a,b", "numbers"), ("housings=1", "numeric")):
        assert cli.main(["sweep", "--param", arg, "--samples", "100", "--out", str(tmp_path / "x")]) == 2
        assert words in capsys.readouterr().err


def test_a_killed_sweep_resumes(tmp_path):
    args = [sys.executable, "-m", "verne_mb", "sweep", "--param", "L1=690,700,710", "--samples", "12000",
            "--chunk-size", "1000", "--tool", "0", "--collisions", "paper", "--workers", "2", "--json"]
    out = tmp_path / "killed"
    proc = subprocess.Popen(args + ["--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    deadline = time.time() + 180
    while time.time() < deadline and len(list(out.glob("variants/*/chunks/chunk_*.npz"))) < 6:
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert 6 <= len(list(out.glob("variants/*/chunks/chunk_*.npz"))) < 36
    resumed = json.loads(subprocess.run(args + ["--out", str(out)], capture_output=True, text=True,
                                        check=True).stdout)
    fresh = json.loads(subprocess.run(args + ["--out", str(tmp_path / "fresh")], capture_output=True, text=True,
                                      check=True).stdout)
    assert [v["results"] for v in resumed["variants"]] == [v["results"] for v in fresh["variants"]]

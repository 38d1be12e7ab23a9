"""Design sweeps on dask.distributed: a cluster started here runs a small
sweep whose nominal variant equals a plain sampling run; invalid variants
are reported and skipped; the sensitivity agrees with the geometric method;
a killed sweep resumes; hostile options are refused."""

from __future__ import annotations

import copy
import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from verne_mb import cli
from verne_mb.exceptions import InputError
from verne_mb.geometric import method as geometric
from verne_mb.model import params
from verne_mb.workspace import sampling, sweep, volumes

pytest.importorskip("distributed")


def _cli(argv: list[str]) -> int:
    """The exit status of ``verne-mb argv`` (argparse's own refusals exit from inside)."""
    try:
        return cli.main(argv)
    except SystemExit as exc:
        return exc.code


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
    result = sweep.run(
        nominal, swept, _plan(nominal), [0.0, 100.0], "paper", tmp_path / "sw", scheduler=cluster.scheduler_address
    )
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
    # a sensitivity only for the key with two valid values (r1 has one)
    assert set(result["sensitivity"]) == {"L1"}
    assert json.loads((tmp_path / "sw" / "sweep.json").read_text())["variants"][0]["params"]


@pytest.mark.slow  # a design study, about 20 s
def test_sensitivity_to_the_rod_length_agrees_with_the_geometric_method(cluster, nominal, tmp_path):
    """dV/dL1 of the sweep (a least-squares line through L1 = 660, 700,
    740 mm, the same 12000 random samples for each) against the slope of the
    paper's geometric method, which involves no sampling and no multibody
    model: they agree within three standard errors of the sampled slope,
    and that standard error is small enough (a quarter of the slope) for a
    wrong sign or a zero slope to fail."""
    L1s = (660.0, 700.0, 740.0)
    plan = sampling.Plan.make(nominal, samples=12_000, seed=4, chunk_size=2000)
    out = tmp_path / "sens"
    result = sweep.run(
        nominal, [("L1", list(L1s))], plan, [0.0, 100.0], "paper", out, scheduler=cluster.scheduler_address
    )
    x = np.array(L1s)
    c = (x - x.mean()) / ((x - x.mean()) ** 2).sum()  # the least-squares slope is sum_k c_k V_k
    for tool in (0.0, 100.0):
        geo = []
        for L1 in L1s:
            raw = copy.deepcopy(nominal.raw)
            raw["L1"] = L1
            gm = geometric.GeometricModel(params.from_dict(raw, source=nominal.source))
            geo.append(geometric.scan(gm, (tool,), dz=10.0, dalpha_deg=0.25, dt_mm=1.0).volume)
        for point in ("P", "U"):
            slope = next(
                s["dV_dkey_m3_per_unit"]
                for s in result["sensitivity"]["L1"]["slopes"]
                if s["tool_mm"] == tool and s["point"] == point
            )
            geo_slope = float(np.polyfit(x, [g[(tool, point)] for g in geo], 1)[0])
            # per-sample terms of the sampled slope (common random numbers) give its standard error
            terms = np.zeros(plan.samples)
            for ck, v in zip(c, result["variants"]):
                data = sampling.load(out / v["dir"])
                names = json.loads((out / v["dir"] / "summary.json").read_text())["constraints"]
                t = [0.0, 100.0].index(tool)
                feas = volumes.feasible_mask(data, t, names, ())
                d_pu = nominal.l_p1 + tool
                terms[feas] += ck * plan.weight_m3 * volumes.jacobian_det(data["tangent"][feas], point, d_pu)
            se = math.sqrt(plan.samples) * terms.std(ddof=1)
            assert terms.sum() == pytest.approx(slope, rel=1e-9)
            assert se <= 0.25 * abs(geo_slope), (tool, point, se, geo_slope)
            assert abs(slope - geo_slope) <= 3 * se, (tool, point, slope, geo_slope, se)


def test_bad_sweep_keys_exit_2(capsys, tmp_path):
    for arg, words in (("bogus=1,2", "'bogus'"), ("L1=a,b", "numbers"), ("housings=1", "numeric")):
        assert _cli(["sweep", "--param", arg, "--samples", "100", "--out", str(tmp_path / "x")]) == 2
        assert words in capsys.readouterr().err


def test_a_key_swept_twice_is_refused_by_the_library_naming_swept_and_by_the_cli_naming_param(
    nominal, capsys, tmp_path
):
    """The same key twice would make two axes of one parameter: refused before anything runs, in Python as at the
    command line (which names the option)."""
    with pytest.raises(InputError) as exc:
        sweep.variants(nominal, [("L1", [1000.0]), ("L1", [1010.0])])
    assert exc.value.parameter == "swept" and exc.value.value == "L1"
    argv = ["sweep", "--param", "L1=1000", "--param", "L1=1010", "--samples", "100", "--out", str(tmp_path / "x")]
    assert _cli(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("verne-mb: error: --param: ") and "L1" in err


def test_sweep_keys_reach_the_components_of_the_deviations(nominal):
    # the nominal model has no [deviations] table: the keys create it, an absent value is zero
    entries = sweep.variants(
        nominal,
        [
            sweep.parse_param("deviations.L22=0,0.1"),
            sweep.parse_param("deviations.A11.x=0.2"),
            sweep.parse_param("deviations.guideway3.b=-0.05"),
        ],
    )
    assert [e["raw"]["deviations"] for e in entries] == [
        {"L22": 0.0, "A11": [0.2, 0.0, 0.0], "guideway3": [0.0, -0.05]},
        {"L22": 0.1, "A11": [0.2, 0.0, 0.0], "guideway3": [0.0, -0.05]},
    ]
    assert all(e["error"] is None for e in entries)
    p = params.from_dict(entries[1]["raw"])
    assert p.rod_length_built("22") == nominal.L2 + 0.1
    assert p.base_joint_built("11")[0] == nominal.d1 + 0.2
    assert p.guideway_axis(3)[0] == pytest.approx(math.sin(math.radians(-0.05)), rel=1e-12)
    # the base value of an absent deviation, for the sensitivity line, is zero
    assert sweep._get(nominal.raw, "deviations.B12.z") == 0.0


@pytest.mark.parametrize(
    "arg,key,words",
    [
        ("deviations.A11.x=0,10.5", "deviations.A11.x", "implausible"),
        ("deviations.L22=-12", "deviations.L22", "implausible"),
        ("deviations.guideway1.a=0,6", "deviations.guideway1.a", "implausible"),
        ("deviations.A11=0.1", "deviations.A11", "x, y, z"),
        ("deviations.guideway2.x=0.1", "deviations.guideway2.x", "a, b"),
        ("deviations.L22.x=0.1", "deviations.L22.x", "one number"),
        ("deviations.A13.x=0.1", "deviations.A13.x", "not a deviation key"),
    ],
)
def test_bad_deviation_sweep_keys_exit_2_naming_the_key(arg, key, words, capsys, tmp_path):
    assert _cli(["sweep", "--param", arg, "--samples", "100", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "--param" in err and key in err and words in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "x").exists()


@pytest.mark.slow  # about 36 s; sampling's own kill-and-resume test runs by default
def test_a_killed_sweep_resumes(tmp_path):
    args = [
        sys.executable,
        "-m",
        "verne_mb",
        "sweep",
        "--param",
        "L1=690,700,710",
        "--samples",
        "12000",
        "--chunk-size",
        "1000",
        "--tool",
        "0",
        "--collisions",
        "paper",
        "--workers",
        "2",
        "--json",
    ]
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        args + ["--out", str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    deadline = time.time() + 180
    while time.time() < deadline and len(list(out.glob("variants/*/chunks/chunk_*.npz"))) < 6:
        time.sleep(0.1)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert 6 <= len(list(out.glob("variants/*/chunks/chunk_*.npz"))) < 36
    resumed = json.loads(subprocess.run(args + ["--out", str(out)], capture_output=True, text=True, check=True).stdout)
    fresh = json.loads(
        subprocess.run(args + ["--out", str(tmp_path / "fresh")], capture_output=True, text=True, check=True).stdout
    )
    assert [v["results"] for v in resumed["variants"]] == [v["results"] for v in fresh["variants"]]


_MANY = ",".join(str(600 + i) for i in range(40))


@pytest.mark.parametrize(
    "argv,name",
    [
        (["--param", "L1=nan,700"], "--param"),
        (["--param", "L1=700,700"], "--param"),
        (["--param", f"L1={_MANY}", "--param", f"housings.A11.psi={_MANY}"], "--param"),
        (["--workers", "0"], "--workers"),
        (["--workers", "100000"], "--workers"),
        (["--samples", "0"], "--samples"),
        (["--samples", "90000000"], "--samples"),
        (["--step", "1e-320"], "--step"),
        (["--chunk-size", "0"], "--chunk-size"),
        (["--seed", "-1"], "--seed"),
    ],
)
def test_absurd_sweep_options_are_refused(tmp_path, capsys, argv, name):
    """Non-finite or repeated values, too many variants, samples or
    processes: refused naming the option, nothing written."""
    if "--param" not in argv:
        argv = ["--param", "L1=690,700", *argv]
    if "--samples" not in argv and "--step" not in argv:
        argv = [*argv, "--samples", "100"]
    assert _cli(["sweep", *argv, "--tool", "0", "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert name in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("where", ["regular file", "under a regular file", "empty"])
def test_an_unusable_sweep_out_is_refused(tmp_path, monkeypatch, capsys, where):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "FILE").write_text("keep me")
    out = {"regular file": "FILE", "under a regular file": "FILE/sub", "empty": ""}[where]
    assert _cli(["sweep", "--param", "L1=690,700", "--samples", "100", "--tool", "0", "--out", out]) == 2
    assert "--out" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["FILE"]

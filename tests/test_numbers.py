"""The generated model files on every machine: numbers at a stated resolution, compared at it.

Floating point differs in its last bits between machines (numpy's BLAS picks
its kernels at run time), so the committed URDF and MJCF must read the same
wherever they are regenerated, and ``build-model --check`` must tell a real
change of the machine from noise.
"""

from __future__ import annotations

import json
import re
import shutil

import pytest

from verne_mb import cli
from verne_mb.model import numbers, params

#: Compares text, files or README examples: CI runs these again under another OPENBLAS_CORETYPE.
pytestmark = pytest.mark.crossmachine


@pytest.mark.parametrize(
    ("value", "text"),
    [
        (0.55000000000000004, "0.55"),  # a length in m that is 550 mm
        (-7.62e-15, "0"),  # solver noise at a coordinate that is zero by symmetry: no -0
        (4.9e-13, "0"),  # below half the resolution
        (6e-13, "0.000000000001"),  # above it: one unit
        (-0.25, "-0.25"),
        (1.55, "1.55"),
        (100.0, "100"),
    ],
)
def test_geometry_is_written_as_a_multiple_of_the_resolution(value, text):
    assert numbers.fixed(value) == text


def test_constants_keep_fifteen_significant_digits():
    assert numbers.significant(66.070833333333397) == "66.0708333333334"
    assert numbers.significant(1e-6) == "1e-06"
    assert numbers.significant(-0.0) == "0"


SAMPLE = '<body name="rod11" pos="0.55 0.15 0" quat="1 0 0 0"><site name="B21" pos="0 0 0.7"/>'


def test_noise_below_the_resolution_is_the_same_text():
    noisy = SAMPLE.replace("0.55", "0.5500000000004").replace('0.15 0"', '0.15 -3e-13"')
    assert noisy != SAMPLE and numbers.same_text(noisy, SAMPLE)


@pytest.mark.parametrize(
    "changed",
    [
        SAMPLE.replace("0.7", "0.700000001"),  # a rod 1e-9 m longer
        SAMPLE.replace("rod11", "rod12"),  # a name, not a number
        SAMPLE.replace("quat=", "axis="),  # an attribute
        SAMPLE.replace(' quat="1 0 0 0"', ""),  # numbers missing
    ],
)
def test_a_real_change_is_a_different_text(changed):
    assert numbers.first_difference(changed, SAMPLE) is not None


@pytest.fixture
def model_copy(tmp_path):
    """The nominal model file, copied with its generated files into a fresh directory."""
    model = tmp_path / "verne.toml"
    shutil.copy(params.NOMINAL_MODEL, model)
    assert cli.main(["build-model", "--model", str(model)]) == 0
    return model


def test_build_model_check_ignores_noise_in_the_last_bits(model_copy, capsys):
    """Every number of the written MJCF and URDF moved by 1e-15 relative (another machine's last bits): up to date."""
    for path in (model_copy.with_suffix(".xml"), model_copy.with_suffix(".urdf")):
        text = path.read_text()
        path.write_text(numbers._NUMBER.sub(lambda m: repr(float(m.group()) * (1 + 1e-15) + 1e-16), text))
        assert path.read_text() != text
    capsys.readouterr()
    assert cli.main(["build-model", "--check", "--json", "--model", str(model_copy)]) == 0
    assert json.loads(capsys.readouterr().out) == {"status": "ok", "stale": []}


def test_build_model_check_says_stale_for_a_rod_1e_9_m_longer(model_copy, capsys):
    text = model_copy.read_text()
    assert re.search(r"^L1 = 700\.0 ", text, flags=re.M)
    model_copy.write_text(re.sub(r"^L1 = 700\.0 ", "L1 = 700.000001 ", text, flags=re.M))  # +1e-6 mm = 1e-9 m
    capsys.readouterr()
    assert cli.main(["build-model", "--check", "--json", "--model", str(model_copy)]) == 1
    stale = json.loads(capsys.readouterr().out)["stale"]
    assert {p.rsplit(".", 1)[-1] for p in stale} == {"urdf", "xml"}

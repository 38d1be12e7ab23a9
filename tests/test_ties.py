"""Ties broken by rule: what the tool names or orders must not depend on the last bits of floating point.

Symmetric pairs of the machine (rods 11 and 12, legs II and III, a pure z shift of the three sliders) make
figures equal but for noise, which differs between machines; each helper is checked on synthetic ties with
noise of either sign, the situation another machine creates.
"""

from __future__ import annotations

import numpy as np
import pytest

from verne_mb import ties

pytestmark = pytest.mark.crossmachine


@pytest.mark.parametrize("noise", [1e-15, -1e-15, 3e-13, -3e-13])
def test_the_closest_of_two_symmetric_pairs_is_the_first_by_name_whatever_the_noise(noise):
    names = [("rod12", "guideway1"), ("rod11", "guideway1"), ("rod21", "guideway2")]
    d = np.array([8.0 + noise, 8.0, 9.0])
    k = ties.argbest(d, atol=ties.DISTANCE_TIE_MM, key=lambda k: names[k])
    assert names[k] == ("rod11", "guideway1")


def test_a_real_difference_is_not_a_tie():
    d = np.array([8.0, 8.0 - 2 * ties.DISTANCE_TIE_MM])
    assert ties.argbest(d, atol=ties.DISTANCE_TIE_MM, key=lambda k: -k) == 1
    assert ties.argbest([1.0, np.nan, 3.0], largest=True) == 2
    with pytest.raises(ValueError):
        ties.argbest([np.nan])


@pytest.mark.parametrize("seed", range(5))
def test_ranking_of_near_equal_values_is_by_index_on_every_machine(seed):
    """Four values tied but for noise of random sign, one clearly larger: the larger first, then the tied by index."""
    rng = np.random.default_rng(seed)
    v = np.array([2.5, 2.5, 7.0, 2.5, 1.0]) * (1 + rng.uniform(-1e-14, 1e-14, 5))
    assert list(ties.ranked(v, largest=True)) == [2, 0, 1, 3, 4]
    assert list(ties.ranked(v)) == [4, 0, 1, 3, 2]


def test_a_sensitivity_zero_by_symmetry_gives_no_sign():
    s = np.array([0.3, -1e-17, 1e-17, -0.2, 0.0])
    assert list(ties.sign(s)) == [1.0, 0.0, 0.0, -1.0, 0.0]

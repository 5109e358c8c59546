"""Result.nees_band: the χ² band of one run's mean NEES, its samples counted as independent ones."""

import numpy as np
import pytest
from scipy.stats import chi2

from qsim import Scenario
from qsim.result import Result


def _result(nees):
    sc = Scenario(name="x", waypoints=[(0, 0, 1, 0)], duration=1.0)
    return Result(sc, 0, {"nees_ekf2": np.asarray(nees, dtype=float)}, {})


def test_white_samples_count_fully_and_the_band_is_the_chi2_one():
    rng = np.random.default_rng(0)
    x = rng.chisquare(9, 20000)
    b = _result(x).nees_band("ekf2")
    assert 0.8 * x.size < b["n_eff"] <= x.size and b["consistent"], b
    n = b["n_eff"]
    assert b["lo"] == pytest.approx(chi2.ppf(0.025, 9 * n) / n) and b["hi"] == pytest.approx(chi2.ppf(0.975, 9 * n) / n)
    assert b["lo"] < 9 < b["hi"] and b["hi"] - b["lo"] < 0.2


def test_correlated_samples_count_less_and_widen_the_band():
    rng = np.random.default_rng(1)
    white = rng.chisquare(9, 20000)
    slow = np.repeat(rng.chisquare(9, 200), 100)  # each value held for 100 samples: ~200 independent ones
    bw, bs = _result(white).nees_band(), _result(slow).nees_band()
    assert 100 < bs["n_eff"] < 400, bs
    assert bs["hi"] - bs["lo"] > 5 * (bw["hi"] - bw["lo"])


def test_no_nees_series_or_unknown_filter_is_a_value_error():
    with pytest.raises(ValueError, match="estimator=True"):
        _result([]).nees_band("ekf2")
    with pytest.raises(ValueError, match="'ekf1' or 'ekf2'"):
        _result([1, 2]).nees_band("ekf3")

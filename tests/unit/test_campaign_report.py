"""Per-point statistics against closed forms; metric patterns."""

import math

import pytest

from qsim.campaign.report import point_stats, resolve_metrics
from qsim.campaign.spec import Band


def test_stats_of_1_2_3_4():
    s = point_stats([1.0, 2, 3.0, 4.0])
    # mean 2.5, sample std √(5/3); CI half-width t(0.975, 3)·s/√4 with t = 3.182446
    assert s["n"] == 4 and s["mean"] == 2.5, s
    assert s["std"] == pytest.approx(math.sqrt(5 / 3), rel=1e-12), s
    half = 3.182446305 * math.sqrt(5 / 3) / 2
    assert s["ci95_lo"] == pytest.approx(2.5 - half, rel=1e-8) and s["ci95_hi"] == pytest.approx(2.5 + half, rel=1e-8)
    # linear-interpolated percentiles: 2.5 % sits at 0.075 of the way from 1 to 2
    assert s["p2_5"] == pytest.approx(1.075) and s["p97_5"] == pytest.approx(3.925), s
    assert (s["min"], s["max"]) == (1.0, 4.0)


@pytest.mark.parametrize("n", [2, 3, 7, 30, 100, 1000])
def test_confidence_interval_is_scipy_stats_student_t_bit_for_bit(n):
    from scipy.stats import t

    x = [math.sin(i) for i in range(n)]
    s = point_stats(x)
    half = float(t.ppf(0.975, n - 1)) * s["std"] / math.sqrt(n)
    assert (s["ci95_lo"], s["ci95_hi"]) == (s["mean"] - half, s["mean"] + half), (n, s)


def test_statistics_do_not_import_scipy_stats():
    # scipy.stats costs a campaign's process about 0.6 s after its last run (and more at exit)
    import subprocess
    import sys

    code = ("import sys; from qsim.campaign.report import point_stats; s = point_stats([1.0, 2.0, 4.0]); "
            "assert s['ci95_lo'] < s['mean'] < s['ci95_hi']; print('scipy.stats' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False", out.stdout


def test_booleans_count_as_rates_and_missing_values_are_left_out():
    s = point_stats([True, False, False, True, None, float("nan")])
    assert s["n"] == 4 and s["mean"] == 0.5, s


def test_one_run_has_a_mean_but_no_spread():
    s = point_stats([0.3])
    assert s["mean"] == 0.3 and s["std"] is None and s["ci95_lo"] is None, s
    assert point_stats([])["mean"] is None


def test_fraction_in_band():
    s = point_stats([0.5, 1.0, 1.5, 2.5], Band(0.9, 2.0, "test"))
    assert s["in_band"] == 0.5, s


def test_metric_patterns_expand_against_scalar_columns():
    rows = [{"index": 0, "status": "ok", "noise_scale": 1.0, "position_rms_m": 0.1, "yaw_rms_rad": 0.01,
             "voltage_range_V": [1.0, 2.0], "crashed": False},
            {"index": 1, "status": "error", "error": "x", "secret_rms": 1.0}]
    got, missing = resolve_metrics(["*rms*", "crashed", "voltage_range_V", "nees*"], rows, exclude=["noise_scale"])
    assert got == ["position_rms_m", "yaw_rms_rad", "crashed"], got  # failed rows and lists do not count
    assert missing == ["voltage_range_V", "nees*"], missing
    assert resolve_metrics(["noise_scale"], rows, exclude=["noise_scale"])[0] == []

"""Long-run mode (``series_rate``, qsim.series) in closed loop against the default mode of the same run: the
summary is the default's (maxima, counts, times, final values bit for bit; RMS values and means to a relative
1e-12: summation order), the kept series are the default series every ``series_every``-th row bit for bit, and
the memory a run allocates stops growing with its duration."""

import math
import subprocess
import sys

import numpy as np
import pytest

from qsim.runner import load_scenario
from qsim.series import SERIES_KEYS
from qsim.sim import simulate

REL = 1e-12  # summation order: sums over 1000-row working blocks instead of one numpy sum over the run
# summary keys that are not the run's results (wall clock) or that differ by design
_SKIP = {"wall_time_s", "real_time_factor", "profile_us"}


def _same(a, b) -> bool:
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, float) and isinstance(b, float):
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        return a == b or abs(a - b) <= REL * max(abs(a), abs(b))
    return a == b


def _pair(name: str, overrides: dict, rate: float = 10.0):
    sc = load_scenario(name).with_overrides(overrides, variants=())
    return simulate(sc), simulate(sc.with_overrides({"series_rate": rate})), sc


@pytest.fixture
def small_blocks(monkeypatch):
    """A working block of 100 rows (1 s) instead of 1000, so that short runs cross several blocks."""
    import qsim.series

    monkeypatch.setattr(qsim.series, "WORKING_ROWS", 100)


# point on the true state; path on the EKFs; dropout (a vision outage: the recovery time); motor 2 out at 2 s
# (a crash in a later working block, with the fault metrics); the se3 controller on the complementary
# estimator (a controller step that reads the time, a plugin estimator's covariance block)
CASES = {
    "point": ("point", {"duration": 4.0}),
    "path+ekf": ("path", {"estimator": "on", "duration": 4.0}),
    "dropout": ("dropout", {"duration": 5.0, "sensors.vision.outages": [[2.5, 3.0]]}),
    "motor out": ("motor_fault", {"faults.motor.kind": "out", "faults.motor.time_s": 2.0, "duration": 6.0}),
    "se3+complementary": ("point", {"controller": "se3", "estimator": "complementary", "duration": 3.0}),
}


@pytest.mark.parametrize("case", list(CASES))
def test_long_run_summary_and_series_equal_the_default(case, small_blocks):
    name, ov = CASES[case]
    full, long, sc = _pair(name, ov)
    every = long.scenario.series_every
    assert every == 10, every
    diff = {k: (v, long.metrics.get(k)) for k, v in full.metrics.items()
            if k not in _SKIP and not _same(v, long.metrics.get(k))}
    assert not diff, f"{case}: long-run summary differs from the default: {diff}"
    assert set(full.metrics) == set(long.metrics), set(full.metrics) ^ set(long.metrics)
    m = len(full["t"])
    assert len(long["t"]) == -(-m // every), (len(long["t"]), m)
    bad = [k for k, v in full.series.items() if not np.array_equal(v[::every], long.series[k], equal_nan=True)]
    assert not bad, f"{case}: kept series are not the default series every {every} rows: {bad}"
    if case == "dropout":
        assert full.metrics["dropout_recovery_s"] is not None, full.metrics["dropout_recovery_s"]
    if case == "motor out":
        assert full.metrics["crashed"] and 2.0 < full.metrics["crash_time_s"] < 6.0, full.metrics["crash_time_s"]
        assert full.metrics["fault_outcome"] == "crashed", full.metrics["fault_outcome"]


def test_kept_rows_at_a_rate_that_does_not_divide_the_working_block():
    """Every 7th sample (100/7 Hz), the shipped 1000-row working block (1000 = 7·142 + 6): the kept rows
    continue across blocks."""
    full, long, sc = _pair("point", {"duration": 12.0, "estimator": "on"}, rate=100.0 / 7)
    assert long.scenario.series_every == 7
    bad = [k for k, v in full.series.items() if not np.array_equal(v[::7], long.series[k], equal_nan=True)]
    assert not bad and len(long["t"]) == -(-len(full["t"]) // 7), (bad, len(long["t"]))
    assert _same(full.metrics["nees_mean_ekf2"], long.metrics["nees_mean_ekf2"]), (
        full.metrics["nees_mean_ekf2"], long.metrics["nees_mean_ekf2"])


def test_every_series_metric_is_reduced(small_blocks):
    """Every summary key computed from the series is one qsim.series.Reduction computes: a key it left out
    would be computed from the kept rows only. Checked by a rate of one row per run: the kept series then
    hold just the first row, so a key taken from them would differ from the default."""
    full, long, sc = _pair("path", {"estimator": "on", "duration": 3.0}, rate=1 / 3.0)
    assert len(long["t"]) == 1, len(long["t"])
    diff = {k: (v, long.metrics.get(k)) for k, v in full.metrics.items()
            if k not in _SKIP and not _same(v, long.metrics.get(k))}
    assert not diff, f"summary keys not reduced over every row: {diff} (SERIES_KEYS: {SERIES_KEYS})"


class _Rec:
    chunk_rows = 7

    def begin(self, scenario, series, params):
        self.S, self.flushes, self.ended = series, [], None

    def flush(self, k0, k1, events):
        self.flushes.append((k0, k1, float(self.S["t"][k1 - 1])))

    def end(self, result):
        self.ended = result


def test_recorder_gets_the_kept_rows_in_order(small_blocks):
    sc = load_scenario("point").with_overrides({"duration": 2.5, "series_rate": 20.0}, variants=())
    rec = _Rec()
    res = simulate(sc, recorder=rec)
    assert rec.ended is res and len(rec.S["t"]) == 50, (rec.ended, len(rec.S["t"]))
    spans = [(a, b) for a, b, _ in rec.flushes]
    assert spans[0][0] == 0 and spans[-1][1] == 50 and all(p[1] == q[0] for p, q in zip(spans, spans[1:])), spans
    assert spans[:2] == [(0, 20), (20, 40)], spans  # one flush per 1 s working block, 20 rows per second
    assert rec.flushes[0][2] == pytest.approx(0.95), rec.flushes


def test_long_run_allocates_a_working_block_and_the_kept_rows(small_blocks, monkeypatch):
    """The loop's per-row arrays (qsim.result.alloc, as the loop calls it: the block and the kept series; the estimator's covariance
    ring) in long-run mode: 100 working rows and ceil(n / every) kept rows, whatever the duration."""
    import qsim.closed_loop

    sizes = []
    real = qsim.closed_loop.alloc

    def spy(n, extra=None):
        sizes.append(n)
        return real(n, extra)

    monkeypatch.setattr(qsim.closed_loop, "alloc", spy)
    sc = load_scenario("point").with_overrides({"plant": "analytic", "estimator": "on", "duration": 6.0,
                                                "series_rate": 5.0}, variants=())
    res = simulate(sc)
    assert sizes == [100, 30], sizes  # 600 samples: a 100-row working block, every 20th sample kept
    assert res["t"].base.shape[0] == 30 and len(res["t"]) == 30, res["t"].base.shape
    sizes.clear()
    simulate(sc.with_overrides({"series_rate": None}))
    assert sizes == [600], sizes


_PEAK_RSS = """
import resource, sys
from qsim.cli import main
rc = main(sys.argv[1:])
print("peak_rss_kB", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, "exit", rc)
"""


def _peak_rss_kB(*argv: str) -> int:
    out = subprocess.run([sys.executable, "-c", _PEAK_RSS, *argv], capture_output=True, text=True, timeout=600)
    line = [ln for ln in out.stdout.splitlines() if ln.startswith("peak_rss_kB")]
    assert out.returncode == 0 and line and line[0].endswith("exit 0"), (out.returncode, out.stdout[-500:], out.stderr[-2000:])
    return int(line[0].split()[1])


@pytest.mark.slow
def test_long_run_peak_rss_does_not_grow_with_the_duration():
    """Peak RSS of `qsim run point` on the EKFs at 1 Hz, 30 s and 630 s (subprocesses; Linux reports kB): the
    600 s more add the kept rows (600 · 864 B) and no full-rate rows, where the default mode adds
    600 s · 86.4 kB/s = 51.8 MB of series. Bound: 10 % of that (allocator and page noise: measured +0.7 MB)."""
    run = ("run", "point", "--quiet", "--estimator", "on", "--series-rate", "1", "--duration")
    short, longer = _peak_rss_kB(*run, "30"), _peak_rss_kB(*run, "630")
    default_growth_kB = 600 * 8 * 108 / 0.01 / 1024
    assert longer - short < 0.1 * default_growth_kB, (short, longer, default_growth_kB)


@pytest.mark.parametrize("value", [0, -1.0, float("nan"), float("inf"), "fast", True, 3.0, 200.0, 1e-320])
def test_bad_series_rate_is_one_line(value):
    sc = load_scenario("point")
    with pytest.raises(ValueError, match=r"^series_rate: expected .*got") as info:
        sc.with_overrides({"series_rate": value})
    assert "\n" not in str(info.value), str(info.value)


def test_cli_series_rate():
    bad = subprocess.run([sys.executable, "-m", "qsim.cli", "run", "point", "--series-rate", "3", "--duration", "1"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "series_rate: expected" in bad.stderr and "Traceback" not in bad.stderr, (
        bad.returncode, bad.stderr)


def test_series_bytes_long_run():
    sc = load_scenario("point").with_overrides({"duration": 3600.0, "series_rate": 1.0, "estimator": "on"})
    need, per_s = sc.series_bytes()
    row = 8 * 158  # a row: 158 float64 columns (SERIES, with the covariance blocks and block NEES)
    assert per_s == row * 1.0, per_s
    # kept rows at 1 Hz for an hour, the 1000-row working block, the estimator's 1000-row covariance ring
    assert need == pytest.approx(3600 * row + row * 1000 + 8 * 120 * 1000), need


def test_a_consistency_campaign_refuses_series_rate():
    """A [consistency] campaign needs every sample's NEES, NIS and innovations: a one-line error before any run."""
    from qsim.campaign import tasks_for
    from qsim.campaign.spec import load_spec

    from pathlib import Path

    spec = load_spec(Path(__file__).resolve().parents[2] / "campaigns" / "consistency.toml", seeds=2, overrides={"series_rate": 1.0, "duration": 2.0})
    with pytest.raises(ValueError, match=r"^series_rate: a \[consistency\] campaign needs every control sample") as e:
        tasks_for(spec)
    assert "\n" not in str(e.value), str(e.value)


def test_series_rate_keeps_the_scenario_dict_and_campaign_run_ids():
    """Unset, series_rate is not in Scenario.to_dict (campaign run IDs hash it); set, it is, so a campaign's run
    in long-run mode is another run."""
    sc = load_scenario("point")
    assert "series_rate" not in sc.to_dict(), sc.to_dict().keys()
    assert sc.with_overrides({"series_rate": 1.0}).to_dict()["series_rate"] == 1.0
    assert sc.with_overrides({"series_rate": 1.0}).with_overrides({"series_rate": None}).to_dict() == sc.to_dict()

"""The cascade's one-call control instant (``CascadeSeam._consume_one_call``: the IMU's sample, the EKFs' predict
and the row in one compiled call) flies the series and the metrics of the poll → measurement → estimator path it
stands for, bit for bit: with IMU dropouts, a noisy tachometer that drops samples, IMU and camera outages; camera frames
are fused in the same call. Not taken with links, an acquisition window, the χ² gate or a camera latency (replay)."""

import numpy as np
import pytest

from qsim import simulate
from qsim.estimation.seam import CascadeSeam
from qsim.scenario_lookup import load_scenario


def _fly_both(sc, monkeypatch, seed=3):
    """The run with the one-call path and with the poll path, both block by block (the compiled loop, which takes
    the one-call instants itself, is tests/integration/test_fast_loop.py's), and the one-call instants taken."""
    calls = []
    one_call = CascadeSeam._consume_one_call

    def counted(self, *a):
        calls.append(1)
        return one_call(self, *a)

    with monkeypatch.context() as m:
        m.setattr("qsim.closed_loop._fast_path", lambda *a: None)
        m.setattr(CascadeSeam, "_consume_one_call", counted)
        fast = simulate(sc, seed=seed)
    with monkeypatch.context() as m:
        m.setattr("qsim.closed_loop._fast_path", lambda *a: None)
        m.setattr(CascadeSeam, "_one_call", lambda self, sc, faults, links=False: False)
        slow = simulate(sc, seed=seed)
    return fast, slow, len(calls)


@pytest.mark.parametrize("overrides", [
    {},
    {"sensors.imu.dropout_prob": 0.2, "sensors.tachometer.dropout_prob": 0.3, "sensors.tachometer.noise_std": 5.0},
    {"sensors.imu.outages": [[0.5, 0.8]], "sensors.vision.outages": [[1.0, 1.5]]},
])
def test_one_call_instants_fly_the_series_of_the_poll(monkeypatch, overrides):
    sc = load_scenario("path").with_overrides({"duration": 3.0, "estimator": True, **overrides})
    fast, slow, calls = _fly_both(sc, monkeypatch)
    n = len(fast.series["t"])
    assert calls >= n - 1, (calls, n)  # every instant but the last row (the run ends at its control instant)
    assert fast.series.keys() == slow.series.keys()
    for key in fast.series:
        assert np.array_equal(fast.series[key], slow.series[key], equal_nan=True), key
    for key, v in slow.metrics.items():
        if key not in ("wall_time_s", "real_time_factor"):
            assert repr(fast.metrics[key]) == repr(v), key


def test_not_taken_with_links_an_acquisition_window_the_gate_or_replay(monkeypatch):
    for ov in ({"links.imu": "can"}, {"acquisition_dt": 0.005, "control_delay_s": 0.005},
               {"estimator.vision_gate_prob": 0.999}, {"sensors.vision.latency_s": 0.03}):
        sc = load_scenario("path").with_overrides({"duration": 0.5, "estimator": True, **ov})
        assert _fly_both(sc, monkeypatch)[2] == 0, ov

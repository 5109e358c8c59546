"""The estimator seam (qsim.estimation.api): routing by kind, the truth estimator against the true-state loop,
NEES/NIS for any estimator that gives a covariance, a custom sensor's samples, the complementary filter."""

from dataclasses import dataclass

import numpy as np
import pytest

import qsim
from qsim import Scenario, simulate
from qsim.estimation.api import Estimate
from qsim.runner import load_scenario
from qsim.sensors.base import Measurement, SensorConfig, register

WP = ((0.3, -0.2, 0.4, 0.2),)


def _sc(**kw):
    return Scenario(name="e", waypoints=WP, duration=kw.pop("duration", 2.0), plant="analytic", **kw)


def test_truth_estimator_flies_exactly_the_true_state_loop():
    """The truth estimator (kind "truth", the plant's state at the control instant, rotor speeds included) through
    the generic sensor → kind → estimator path gives the same flight as the loop without an estimator."""
    off = simulate(_sc())
    on = simulate(_sc(estimator="truth"))
    for key in ("position", "rpy", "u_volts", "rotor_speeds"):
        assert np.array_equal(off.series[key], on.series[key]), (key, np.max(np.abs(off.series[key] - on.series[key])))
    assert np.array_equal(on.series["est_position"], on.series["position"]), "the estimate is the truth"
    assert on.metrics["samples_by_kind"] == {"truth": 200}, on.metrics["samples_by_kind"]


SIG = np.array([0.1, 0.2, 0.1, 0.5, 0.5, 0.5, 0.01, 0.02, 0.03])
OFF = np.array([0.05, -0.1, 0.0, 0.2, 0.0, -0.5, 0.01, 0.0, 0.06])


class _Offset:
    """Truth plus a fixed offset, with a fixed covariance and innovation: NEES = Σ (d/σ)² = 0.25 + 0.25 + 0.16 +
    1 + 1 + 4 = 6.66, NIS = 1² / 1 + 2² / 4 = 2."""

    kinds = ("truth",)

    def __init__(self, params, settings, initial, rng):
        self.x = None

    def update(self, kind, t, v):
        x = np.array(v[:9]) + OFF
        self.x = Estimate(x[0:3].tolist(), x[3:6].tolist(), x[6:9].tolist(), v[9:12])

    def estimate(self, t):
        return self.x

    def covariance(self):
        return np.diag(SIG**2)

    def innovation(self):
        return np.array([1.0, 2.0]), np.diag([1.0, 4.0])


def test_nees_and_nis_for_any_estimator_with_a_covariance():
    qsim.register_estimator("t15_offset", _Offset)
    r = simulate(_sc(estimator="t15_offset", duration=0.5))
    want = float(np.sum((OFF / SIG) ** 2))
    assert np.allclose(r.series["est_nees"], want, rtol=1e-9, atol=1e-9), (r.series["est_nees"][:3], want)
    assert np.allclose(r.series["est_std"], SIG, rtol=1e-12), r.series["est_std"][0]
    assert np.allclose(r.series["est_nis"], 2.0), r.series["est_nis"][:3]
    assert abs(r.metrics["nees_mean"] - want) < 1e-9 and abs(r.metrics["nis_mean"] - 2.0) < 1e-12, r.metrics


@dataclass(frozen=True)
class _AltConfig(SensorConfig):
    sensor = "t15_altimeter"


@register("t15_altimeter")
class _Altimeter:
    """A custom sensor of a new kind: the true height, noise-free, at 50 Hz."""

    kind = "altitude"
    config_cls = _AltConfig
    fields = ("z_m",)

    def __init__(self, config=None):
        self.config = config or _AltConfig()
        self.rate_hz, self.latency_s = self.config.rate_hz, self.config.latency_s

    def reset(self):
        pass

    def measure(self, state, t, rng):
        z = float(state.position_W[2])
        return Measurement(t, t + self.latency_s, "t15_altimeter", (z,), True)


class _Recorder(_Offset):
    kinds = ("altitude", "truth")
    got: list = []

    def update(self, kind, t, v):
        type(self).got.append((kind, t, v))
        if kind == "truth":
            super().update(kind, t, v)


def test_a_custom_sensors_samples_reach_the_estimator_asking_for_its_kind():
    qsim.register_estimator("t15_recorder", _Recorder)
    _Recorder.got = []
    r = simulate(_sc(estimator="t15_recorder", duration=1.0, sensors={"t15_altimeter": {"rate_hz": 50.0}}))
    alt = [(t, v[0]) for kind, t, v in _Recorder.got if kind == "altitude"]
    assert len(alt) == 50, len(alt)  # 50 Hz for 1 s
    t_row = r.series["t"]
    for t, z in alt:  # the height at the row of its measurement time
        k = int(round(t / 0.01))
        assert abs(t_row[k] - t) < 1e-9 and z == r.series["position"][k, 2], (t, z, r.series["position"][k, 2])
    kinds = [kind for kind, _, _ in _Recorder.got]
    # per control instant the estimator's kinds order: its altitude samples before the truth
    assert kinds[:3] == ["altitude", "truth", "truth"], kinds[:6]


@pytest.mark.parametrize("kw, words", [
    ({"estimator": "nosuch"}, ["estimator", "nosuch", "complementary"]),
    ({"estimator": "complementary", "estimator_settings": {"bogus": 1}}, ["estimator", "bogus"]),
    ({"estimator": "complementary", "estimator_settings": {"position_crossover": 0}}, ["position_crossover", "0"]),
])
def test_bad_estimator_choices_name_the_field(kw, words):
    with pytest.raises(ValueError) as e:
        _sc(**kw)
    msg = str(e.value)
    assert "\n" not in msg and all(w in msg for w in words), msg


def test_complementary_filter_flies_point_on_mujoco_close_to_the_cascade():
    """The simple filter against the paper's EKFs on the same sensors (seed 0, 20 s of point): its estimate error
    within 2× of the cascade's (measured: 15 mm against 13 mm RMS) and the flight within 2× (51 vs 49 mm max)."""
    sc = load_scenario("point").with_overrides({"duration": 20.0}, variants=())
    cas = simulate(sc.with_overrides({"estimator": "on"})).metrics
    com = simulate(sc.with_overrides({"estimator": "complementary"})).metrics
    assert not com["crashed"] and com["samples_by_kind"]["imu"] == 2000 and com["samples_by_kind"]["pose"] == 500, com
    assert com["est_position_rms_m"] < 2 * cas["est_position_rms_m"], (com["est_position_rms_m"], cas["est_position_rms_m"])
    assert com["position_max_m"] < 2 * cas["position_max_m"], (com["position_max_m"], cas["position_max_m"])


def test_the_alpha_beta_example_flies_path_on_named_records():
    """examples/alpha_beta.py, a user plugin on the named records (sample.gyro, .accel, .position, .rpy): path,
    20 s on MuJoCo, seed 0: 15.6 mm estimate RMS and a 97 mm maximum tracking error when measured (the cascade:
    13.2 and 41 mm); bounds with margin."""
    from qsim import simulate
    from qsim.scenario_lookup import load_scenario

    sc = load_scenario("path").with_overrides({"duration": 20.0, "estimator": "examples.alpha_beta:AlphaBeta"},
                                              variants=())
    m = simulate(sc, seed=0).metrics
    assert not m["crashed"] and m["est_position_rms_m"] < 0.025 and m["position_max_m"] < 0.15, m
    assert m["samples_by_kind"]["imu"] > 1900 and m["samples_by_kind"]["pose"] > 450, m["samples_by_kind"]

"""Settings that cannot act are refused before anything flies, each with one line naming the field, what was
expected and what was given: fault onsets and vision latency spikes past the run's end, a gust that never
appears, the estimator on no sensor, unknown metric names (with close matches), ``[margins]`` settings that do
not fit the sweep. And the list of metric names they are checked against is the keys of a real run's summary."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from qsim import Scenario
from qsim.campaign.spec import parse_spec
from qsim.scenario_lookup import load_scenario
from qsim.summary import METRIC_KEYS, NON_NUMERIC_KEYS, RUNNER_KEYS, SUMMARY_FIELDS

ROOT = Path(__file__).resolve().parents[2]
HOVER = Scenario(name="hover", waypoints=((0.0, 0.0, 1.0, 0.0),), initial_position=(0.0, 0.0, 1.0), duration=4.0)
ON_EKF = HOVER.with_overrides({"estimator": True})
NO_SENSORS = {"sensors.imu.enabled": False, "sensors.vision.enabled": False, "sensors.tachometer.enabled": False}


def _refused(sc: Scenario, overrides: dict, words) -> str:
    with pytest.raises(ValueError) as e:
        sc.with_overrides(overrides)
    msg = str(e.value)
    assert "\n" not in msg and all(w in msg for w in words), msg
    return msg


@pytest.mark.parametrize("sc, overrides, words", [
    (HOVER, {"faults.motor.time_s": 4.0}, ["faults.motor.time_s:", "before the end of the run", "duration = 4 s",
                                          "got 4"]),
    (HOVER, {"faults.motor.time_s": 99}, ["faults.motor.time_s:", "got 99"]),
    (HOVER, {"faults.payload.mass_kg": 0.1, "faults.payload.time_s": 5.0}, ["faults.payload.time_s:", "got 5"]),
    (HOVER, {"faults.imbalance.offset_m": 1e-4, "faults.imbalance.time_s": 10.0}, ["faults.imbalance.time_s:"]),
    (ON_EKF, {"faults.imu.accel_bias_step": [0.1, 0, 0], "faults.imu.time_s": 4.5}, ["faults.imu.time_s:"]),
    (ON_EKF, {"faults.vision.outlier_prob": 0.1, "faults.vision.time_s": 8.0}, ["faults.vision.time_s:"]),
    (ON_EKF, {"faults.vision.latency_spike_prob": 0.1, "faults.vision.latency_spike_s": 30.0},
     ["faults.vision.latency_spike_s:", "arrive within the run", "duration = 4 s", "got 30"]),
    (ON_EKF, {"faults.vision.latency_spike_prob": 0.1, "faults.vision.latency_spike_s": 1.0,
              "faults.vision.time_s": 2.0, "sensors.vision.latency_s": 1.0},
     ["faults.vision.latency_spike_s:", "onset 2 s + vision latency 1 s"]),
    (ON_EKF, {"faults.vision.latency_spike_prob": 0.1}, ["faults.vision.latency_spike_s:", "a spike of 0 s", "got 0"]),
    (HOVER, {"wind.gust.amplitude": 2.0, "wind.gust.onset": 1.0, "wind.gust.length": 1e-300},
     ["wind.gust.length:", "at least 0.002 m", "2 physics steps", "got 1e-300"]),
    (HOVER, {"wind.gust.amplitude": 2.0, "wind.gust.onset": 1.0, "wind.speed": [5, 0, 0], "wind.gust.length": 0.009},
     ["wind.gust.length:", "at least 0.01 m", "5 m/s"]),
    (HOVER, {"wind.gust.amplitude": 2.0, "wind.gust.onset": 4.0}, ["wind.gust.onset:", "before the end", "got 4"]),
    (HOVER, {"wind.gust.amplitude": 2.0}, ["wind.gust.onset:", "got 5"]),  # the default onset, after a 4 s run
    (ON_EKF, NO_SENSORS, ["sensors: the estimator flies on no sensor", "imu, vision, tachometer", "got all disabled"]),
    (ON_EKF, {**NO_SENSORS, "estimator": "complementary"}, ["sensors: the estimator flies on no sensor"]),
    (HOVER, {"summary_metrics": ["positon_rms_m"]}, ["summary_metrics:", "got 'positon_rms_m'",
                                                     "did you mean position_rms_m"]),
    (HOVER, {"summary_metrics": ["position_rms_m", "battery_empty"]}, ["got 'battery_empty'", "battery_empty_s"]),
    (HOVER, {"summary_metrics": ["zzzz"]}, ["summary_metrics:", "got 'zzzz'", "METRIC_KEYS"]),
])
def test_what_cannot_act_is_refused_in_one_line(sc, overrides, words):
    _refused(sc, overrides, words)


def test_what_can_act_is_accepted():
    """The edges: an onset one control period before the end, a gust of exactly 2 physics steps, a gust that is
    off (amplitude 0) whatever its onset, latency-spike settings without their probability (a sweep from 0), the
    truth estimator without sensors (it reads the plant), one sensor left on."""
    HOVER.with_overrides({"faults.motor.time_s": 3.99})
    HOVER.with_overrides({"wind.gust.amplitude": 2.0, "wind.gust.onset": 3.0, "wind.gust.length": 0.002})
    HOVER.with_overrides({"wind.gust.onset": 100.0, "wind.gust.length": 1e-300})
    ON_EKF.with_overrides({"faults.vision.latency_spike_s": 100.0, "faults.vision.latency_spike_prob": 0.0})
    ON_EKF.with_overrides({**NO_SENSORS, "estimator": "truth"})
    ON_EKF.with_overrides({**NO_SENSORS, "sensors.imu.enabled": True})
    HOVER.with_overrides({"summary_metrics": list(METRIC_KEYS)})


def test_a_shortened_run_refuses_a_shipped_fault_that_would_land_after_its_end():
    """``--duration 5`` on motor_fault (onset 6 s): the error says which onset and which duration."""
    sc = load_scenario("motor_fault")
    msg = _refused(sc, {"duration": 5.0}, ["faults.motor.time_s:", "duration = 5 s", "got 6"])
    assert "lengthen the run" in msg


# -- the metric names ------------------------------------------------------------------------------------------
def test_metric_keys_are_the_keys_of_a_real_run():
    """METRIC_KEYS is the keys of ``Result.metrics`` in order: a plain run, one on the estimator with faults and
    a battery (every optional group filled) and a profiled one (``profile_us``, a RUNNER_KEYS entry)."""
    from qsim.sim import simulate

    plain = simulate(HOVER.with_overrides({"plant": "analytic", "duration": 0.2})).metrics
    assert tuple(plain) == METRIC_KEYS, set(plain) ^ set(METRIC_KEYS)
    busy = simulate(ON_EKF.with_overrides({"duration": 0.3, "faults.battery.capacity_Ah": 1.0,
                                           "faults.vision.outlier_prob": 0.1, "faults.motor.time_s": 0.1,
                                           "faults.motor.factor": 0.99}), profile=True).metrics
    assert tuple(busy) == METRIC_KEYS + ("profile_us",), set(busy) ^ set(METRIC_KEYS)
    assert busy["battery_empty_s"] is None and busy["vision_outliers"] is not None
    assert "profile_us" in RUNNER_KEYS
    for k, v in busy.items():  # the numeric ones are numbers (or None), the others are not
        if k not in NON_NUMERIC_KEYS:
            assert v is None or (isinstance(v, (int, float)) and not isinstance(v, bool)), (k, v)


def test_float64_twin_keys_are_runner_keys():
    """``qsim run`` of a float32 run adds its float64 twin's differences: RUNNER_KEYS (but profile_us)."""
    from qsim.runner import run_scenario

    sc = HOVER.with_overrides({"plant": "analytic", "duration": 0.1, "precision": "float32"})
    m = run_scenario(sc, quiet=True)["metrics"]["hover"]
    assert tuple(k for k in m if k not in METRIC_KEYS) == RUNNER_KEYS[:4], list(m)


def test_summary_fields_are_metric_names():
    assert set(SUMMARY_FIELDS) <= set(METRIC_KEYS) | set(RUNNER_KEYS), set(SUMMARY_FIELDS) - set(METRIC_KEYS)


def test_every_shipped_scenario_and_campaign_still_validates():
    from qsim.campaign.spec import builtin_specs, load_spec
    from qsim.scenario_lookup import list_scenarios

    for name in list_scenarios():
        assert load_scenario(name).runs()
    for name, path in builtin_specs().items():
        assert load_spec(path).runs, name


# -- campaigns: metric names and [margins] that fit the sweep, checked at parse time -----------------------------
BASE = {"scenario": "point", "seeds": 2, "overrides": {"duration": 0.5}}


def _spec(sweep, margins=None, **top):
    data = {**BASE, "sweep": [sweep], **top}
    if margins is not None:
        data["margins"] = margins
    return parse_spec(data)


@pytest.mark.parametrize("sweep, margins, words", [
    ({"key": "noise_scale", "values": [0.0, 1.0]}, {"effect": "noise", "error_metric": "position_mx_m"},
     ["margins.error_metric:", "got 'position_mx_m'", "did you mean position_max_m"]),
    ({"key": "noise_scale", "values": [0.0, 1.0]}, {"effect": "noise", "error_metric": "crashed"},
     ["margins.error_metric:", "one number", "got 'crashed'"]),
    ({"key": "noise_scale", "values": [0.0, 1.0]}, {"effect": "noise", "magnitude": "norm"},
     ["margins.magnitude:", "a list of numbers", "'noise_scale'", "got 0.0"]),
    ({"key": "wind.speed", "values": [[0, 0, 0], [1, 0, 0]]}, {"effect": "wind"},
     ["margins.magnitude:", "a number", "'wind.speed'", "got [0, 0, 0]"]),
    ({"key": "controller", "values": ["full", "se3"]}, {"effect": "controller"},
     ["margins.magnitude:", "a number", "got 'full'"]),
    ({"key": "waypoints", "values": [[[0, 0, 1, 0]], [[0, 0, 2, 0]]]}, {"effect": "height", "magnitude": "item:0,7"},
     ["margins.magnitude:", "0,7", "got [[0, 0, 1, 0]]"]),
    ({"key": "noise_scale", "values": [1.0]}, {"effect": "noise"}, ["margins.key:", "at least 2 different", "[1.0]"]),
])
def test_margins_that_do_not_fit_the_sweep_fail_at_parse_time(sweep, margins, words):
    with pytest.raises(ValueError) as e:
        _spec(sweep, margins)
    msg = str(e.value)
    assert "\n" not in msg and all(w in msg for w in words), msg


def test_margins_checked_before_any_point_is_built(monkeypatch):
    """The margins table is checked before the sweep's points are built: only the base scenario was."""
    calls = []
    real = Scenario.with_overrides
    monkeypatch.setattr(Scenario, "with_overrides", lambda self, *a, **k: calls.append(1) or real(self, *a, **k))
    with pytest.raises(ValueError, match="margins.error_metric"):
        _spec({"key": "noise_scale", "values": [0.0, 1.0, 2.0]}, {"effect": "noise", "error_metric": "nope"})
    assert len(calls) == 1, calls


def test_campaign_metrics_must_name_metrics():
    with pytest.raises(ValueError, match=r"metrics: expected a metric .*got 'postion_rms_m'; did you mean position_rms_m"):
        _spec({"key": "noise_scale", "values": [0.0, 1.0]}, metrics=["postion_rms_m"])
    with pytest.raises(ValueError, match=r"metrics: .*got '\*nope\*'"):
        _spec({"key": "noise_scale", "values": [0.0, 1.0]}, metrics=["*nope*"])
    _spec({"key": "noise_scale", "values": [0.0, 1.0]}, metrics=["*est*rms*", "fault_*", "position_rms_m"])


def test_a_bad_margins_spec_fails_before_any_run_is_flown(tmp_path, monkeypatch, capsys):
    """``qsim sweep`` on a spec whose [margins] magnitude does not fit its sweep: exit 2 with one line, and no
    run (the worker's run function fails the test if called)."""
    import qsim.campaign.worker as worker
    import qsim.sim as sim
    from qsim.cli import main

    def no_run(*a, **k):
        pytest.fail("a run was flown before the spec was refused")

    monkeypatch.setattr(worker, "run_task", no_run)
    monkeypatch.setattr(sim, "simulate", no_run)
    spec = tmp_path / "bad.toml"
    spec.write_text('scenario = "point"\nseeds = 2\n[overrides]\nduration = 0.5\n'
                    '[[sweep]]\nkey = "wind.speed"\nvalues = [[0, 0, 0], [2, 0, 0]]\n'
                    '[margins]\neffect = "wind"\nmagnitude = "value"\n')
    rc = main(["sweep", str(spec), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0 and err.startswith("qsim: error: margins.magnitude:"), (rc, err)
    assert not (tmp_path / "out").exists()


# -- the command line: exit 2, one line ------------------------------------------------------------------------
@pytest.mark.parametrize("args, start", [
    (["run", "motor_fault", "--set", "faults.motor.time_s=99"], "qsim: error: faults.motor.time_s: expected an onset"),
    (["run", "point", "--set", "wind.gust.amplitude=2", "--set", "wind.gust.length=1e-300"],
     "qsim: error: wind.gust.length: expected at least"),
    (["run", "path", "--set", "sensors.imu.enabled=false", "--set", "sensors.vision.enabled=false",
      "--set", "sensors.tachometer.enabled=false"], "qsim: error: sensors: the estimator flies on no sensor"),
    (["run", "point", "--set", 'summary_metrics=["positon_rms_m"]'], "qsim: error: summary_metrics: expected a metric"),
    (["run", "motor_fault", "--duration", "1"], "qsim: error: faults.motor.time_s: expected an onset before the end "
                                                 "of the run (duration = 1 s"),
    (["run", "wind", "--duration", "1"], "qsim: error: wind.gust.onset: expected an onset before the end of the run "
                                         "(duration = 1 s), got 15"),
])
def test_cli_refuses_with_exit_2_and_one_line(args, start):
    p = subprocess.run([sys.executable, "-m", "qsim.cli", *args], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert p.returncode == 2 and p.stdout == "", (p.returncode, p.stdout, p.stderr)
    assert p.stderr.startswith(start) and p.stderr.count("\n") == 1, p.stderr

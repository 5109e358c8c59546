"""Sensor faults, installed on a :class:`~qsim.sensors.SensorSuite` only when configured (no cost otherwise).

* IMU bias step (``faults.imu.gyro_bias_step`` / ``accel_bias_step`` at ``time_s``): the IMU's true biases
  jump by the step at the first sample at or after the onset, so the readings *and* the truth the NEES is
  computed against carry it (the filters must re-estimate it);
* IMU range saturation (``gyro_range_radps``, ``accel_range_mps2``): each reading is clipped to ±range;
* vision outliers (``faults.vision.outlier_prob``, ``outlier_m``): a sample is, with that probability, offset
  by ±outlier_m on every position axis (random signs): a wild sample, |offset| = √3 · outlier_m;
* vision latency spikes (``latency_spike_prob``, ``latency_spike_s``): a sample is, with that probability,
  released ``latency_spike_s`` later than its normal latency (the estimator's replay window covers it).

The random draws come from their own stream (``sensor_rng(seed, "faults.vision")``), so the sensors' noise is
the same sample for sample with and without the fault.
"""

from __future__ import annotations

import math

__all__ = ["install_sensor_faults"]

_new = tuple.__new__


def install_sensor_faults(suite, faults, seed: int, events: list) -> None:
    from qsim.sensors import sensor_rng
    from qsim.sensors.base import Measurement

    names = list(suite.sensors)
    slots = suite._slots
    if faults.imu is not None and "imu" in suite.sensors:
        imu = suite.sensors["imu"]
        slot = slots[names.index("imu")]
        f = faults.imu
        inner = slot[0]
        T = 1.0 / imu.rate_hz
        state = {"stepped": not (any(f.gyro_bias_step) or any(f.accel_bias_step))}
        gr, ar = f.gyro_range_radps, f.accel_range_mps2
        saturate = math.isfinite(gr) or math.isfinite(ar)

        def step_biases(t_first: float) -> None:
            """The step enters the biases now, so the next sample carries it, and so does the truth the loop
            records for that sample's row (it reads the biases before the sensors sample)."""
            state["stepped"] = True
            imu._b[0:3] += f.gyro_bias_step
            imu._b[3:6] += f.accel_bias_step
            events.append((t_first, f"fault: IMU bias step gyro {tuple(f.gyro_bias_step)} rad/s, "
                                    f"accelerometer {tuple(f.accel_bias_step)} m/s²"))

        if not state["stepped"] and f.time_s <= 1e-12:
            step_biases(0.0)

        def imu_measure(s, t, rng, inner=inner, f=f, state=state):
            m = inner(s, t, rng)
            if not state["stepped"] and t + T >= f.time_s - 1e-9:
                step_biases(t + T)
            if m is None or not saturate or t < f.time_s - 1e-9:
                return m
            v = m.values
            vals = tuple(max(-gr, min(gr, x)) for x in v[0:3]) + tuple(max(-ar, min(ar, x)) for x in v[3:6])
            if vals != v:
                state["saturated"] = state.get("saturated", 0) + 1
            return _new(Measurement, (m.t_measured, m.t_available, m.name, vals, m.valid))

        slot[0] = imu_measure
        suite.fault_counts = getattr(suite, "fault_counts", {})
        suite.fault_counts["imu"] = state
    if faults.vision is not None and "vision" in suite.sensors:
        slot = slots[names.index("vision")]
        f = faults.vision
        inner = slot[0]
        rng_f = sensor_rng(seed, "faults.vision")
        counts = {"outliers": 0, "latency_spikes": 0}
        if f.latency_spike_prob > 0.0:
            slot[4] = True  # delayed: samples go through the suite's delay line

        def vision_measure(s, t, rng, inner=inner, f=f, counts=counts):
            m = inner(s, t, rng)
            if m is None or t < f.time_s - 1e-9:
                return m
            if not counts.get("announced"):
                counts["announced"] = 1
                events.append((t, f"fault: vision outliers p = {f.outlier_prob:g} (±{f.outlier_m:g} m per axis), "
                                  f"latency spikes p = {f.latency_spike_prob:g} (+{f.latency_spike_s:g} s)"))
            u = rng_f.random(5)  # always five draws a sample: the stream does not depend on the outcome
            vals, ta = m.values, m.t_available
            if u[0] < f.outlier_prob:
                o = f.outlier_m
                vals = (vals[0] + (o if u[1] < 0.5 else -o), vals[1] + (o if u[2] < 0.5 else -o),
                        vals[2] + (o if u[3] < 0.5 else -o), *vals[3:6])
                counts["outliers"] += 1
            if u[4] < f.latency_spike_prob:
                ta = ta + f.latency_spike_s
                counts["latency_spikes"] += 1
            return _new(Measurement, (m.t_measured, ta, m.name, vals, m.valid))

        slot[0] = vision_measure
        suite.fault_counts = getattr(suite, "fault_counts", {})
        suite.fault_counts["vision"] = counts

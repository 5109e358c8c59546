"""The estimator block of the loop for any estimator of :mod:`qsim.estimation.api` (the cascade keeps its
compiled adapter in :mod:`qsim.sim`): sensors → (links) → samples by **kind** → ``update`` → ``estimate``.

Per control instant the samples that have arrived go to the estimator in the order of its ``kinds`` (each kind
in measurement-time order), then ``estimate(t)`` is the controller's input. Rows get ζ̂, ζ̇̂, η̂ and the true
biases (the cascade's columns), and the declared :data:`SERIES`: ``est_std`` and ``est_nees`` when the estimator
gives a covariance, ``est_nis`` when it gives innovations.
"""

from __future__ import annotations

import math
from collections import Counter

import numpy as np

from qsim.control import ControlInput
from qsim.estimation.api import Capabilities, Estimate, Initial, build_settings, estimator_class
from qsim.kinematics import wrap_angle

__all__ = ["PluginEstimation", "SERIES"]

# name: (width, unit, frame, description)
SERIES = {
    "est_std": (9, "m, m/s, rad", "K_E", "√diag P of the estimator's covariance over (ζ, ζ̇, η)"),
    "est_nees": (1, "-", "", "eᵀP⁻¹e of (ζ̂, ζ̇̂, η̂) against the truth (expected value 9 when consistent)"),
    "est_nis": (1, "-", "", "νᵀS⁻¹ν of a measurement update (NaN otherwise)"),
}


class PluginEstimation:
    """Sensors, links and a protocol estimator at the controller seam (the interface of ``sim._Estimation``)."""

    checked_columns = 9  # ζ̂, ζ̇̂, η̂ must be finite (a plugin need not estimate biases)
    series = SERIES  # the series this block adds to the result
    reduction_kind = "plugin"  # qsim.series.Reduction: est_nees / est_nis

    def __init__(self, sc, seed: int, plant, ctrl_params, n: int, block: np.ndarray, S: dict, columns: dict,
                 links: dict | None = None, faults=None, events: list | None = None) -> None:
        from qsim.sensors import SensorSuite, make_sensor, sensor_rng

        cfgs = sc.sensor_configs()
        suite = SensorSuite([make_sensor(name, c) for name, c in cfgs.items() if c.enabled], seed,
                            base_period_s=sc.acquisition_dt or sc.control_dt)
        suite.bind(plant)
        if faults is not None and faults.sensor_faults:
            from qsim.faults.sensors import install_sensor_faults

            install_sensor_faults(suite, faults, seed, events if events is not None else [])
        self.suite, self.plant, self.B, self.cols = suite, plant, block, columns
        self.imu = suite.sensors.get("imu")
        vis = cfgs["vision"]
        self.vision_rate = vis.rate_hz if vis.enabled else None
        cls = estimator_class(sc.estimator_name)
        self.est = cls(ctrl_params, build_settings(cls, sc.estimator_settings),
                       Initial(sc.initial_position, sc.initial_velocity, sc.initial_rpy, 0.0), sensor_rng(seed, "estimator"))
        kinds = tuple(self.est.kinds)
        self.order = {k: i for i, k in enumerate(kinds)}
        self.kind_of = {name: getattr(s, "kind", name) for name, s in suite.sensors.items()}
        self.truth = "truth" in self.order
        self.received: Counter = Counter()  # samples given to the estimator, by kind
        self.links = dict(links or {})
        self.held = {name: 0 for name in self.links}
        self._direct: list = []
        self.omega_meas = None
        self.hover = (ctrl_params.hover_speed,) * 4
        self._bias = (math.nan,) * 6
        c = columns
        self._e0 = c["est_position"][0]
        self._b0, self._b1 = c["gyro_bias"][0], c["accel_bias"][1]
        caps = Capabilities.of(self.est)
        self._cov, self._inn = caps.covariance, caps.innovation
        self._std0, self._nees0 = c["est_std"][0], c["est_nees"][0]
        self._x_true = np.full(9, np.nan)  # (ζ, ζ̇, η) of the row's state: the truth its NEES is taken against
        self._nis0 = c["est_nis"][0]

    def sample(self, k: int, s, t: float, first: bool = False) -> None:
        if first:
            if self.imu is not None:
                self._bias = self.imu.biases
            if self._cov:
                x = self._x_true
                x[0:3], x[3:6], x[6:9] = s.position_W, s.velocity_W, s.rpy
        for m in self.suite.poll(s, t):
            send = self.links.get(m.name)
            if send is None:
                self._direct.append((m.t_measured, m.values, m.name))
            else:
                send.send(m.t_available, m.values, m.t_measured, m.name)

    def consume(self, k: int, tc: float, omega_d_prev) -> ControlInput:
        items, self._direct = self._direct, []
        for name, link in self.links.items():
            fresh = False
            for it in link.receive(tc):
                if it[2] is not None:
                    items.append((it[1], it[2], name))
                    fresh = True
            if not fresh:
                self.held[name] += 1
        order, kind_of, est = self.order, self.kind_of, self.est
        tach = [it for it in items if kind_of.get(it[2]) == "rotor_speeds"]
        if tach:
            self.omega_meas = max(tach, key=lambda it: it[0])[1]
        todo = [(order[kind_of.get(it[2], it[2])], it[0], it[1], kind_of.get(it[2], it[2])) for it in items
                if kind_of.get(it[2], it[2]) in order]
        todo.sort(key=lambda it: (it[0], it[1]))
        if self.truth:
            s = self.plant.state
            todo.append((-1, tc, (*s.position_W.tolist(), *s.velocity_W.tolist(), *s.rpy.tolist(),
                                  *s.rpy_rate.tolist(), *s.rotor_speeds.tolist()), "truth"))
        for _, tm, v, kind in todo:
            est.update(kind, tm, v)
            self.received[kind] += 1
        e = est.estimate(tc)
        om = e.rotor_speeds if isinstance(e, Estimate) and e.rotor_speeds is not None else (
            self.omega_meas or omega_d_prev or self.hover)
        B, e0 = self.B, self._e0
        B[k, e0:e0 + 9] = (*e.position_W, *e.velocity_W, *e.rpy)
        B[k, self._b0:self._b1] = self._bias
        if self._cov:  # σ and NEES of this row at once: no covariance is kept per row
            P = est.covariance()
            if P is not None:
                P = np.asarray(P, dtype=float)
                B[k, self._std0:self._std0 + 9] = np.sqrt(np.diagonal(P))
                err = B[k, e0:e0 + 9] - self._x_true
                err[8] = wrap_angle(err[8])  # yaw error wrapped into [−π, π)
                if np.isfinite(err).all() and np.isfinite(P).all():
                    B[k, self._nees0] = float(err @ np.linalg.solve(P, err))
        if self._inn:
            r = est.innovation()
            if r is not None:
                nu, S = np.asarray(r[0], float), np.asarray(r[1], float)
                B[k, self._nis0] = float(nu @ np.linalg.solve(S, nu))
        return ControlInput(tuple(e.position_W), tuple(e.velocity_W), tuple(e.rpy), tuple(e.rpy_rate), tuple(om))

    def vision_stats(self):
        """Not kept for a plugin estimator (the vision-update metrics are the cascade's)."""
        return None

    def fill(self, k0: int, k1: int, S: dict) -> None:
        """Nothing to do: each row's σ and NEES are written when the row is (the loop's interface)."""

    def metrics(self, reduced: dict) -> dict:
        """The estimator's summary fields: the series-derived ones from ``reduced`` (``qsim.series.Reduction``),
        the counts from the sensors and the estimator."""
        out = dict.fromkeys(("gyro_bias_error_radps", "accel_bias_error_mps2", "nees_mean_ekf1", "nees_mean_ekf2",
                             "nis_mean_ekf1", "nis_mean_ekf2", "vision_dropout_s", "dropout_recovery_s",
                             "late_vision_replayed_steps"))
        out.update({
            "est_position_rms_m": reduced["est_position_rms_m"],
            "est_velocity_rms_mps": reduced["est_velocity_rms_mps"],
            "est_attitude_rms_rad": reduced["est_attitude_rms_rad"],
            "nees_mean": reduced["nees_mean"],
            "nis_mean": reduced["nis_mean"],
            "rejected_measurements": int(sum(self.suite.rejected.values())),
            "imu_samples_used": int(self.received.get("imu", 0)),
            "samples_by_kind": dict(self.received),
        })
        return out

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
from qsim.errors import PluginFailure, describe_value, where
from qsim.estimation.records import TruthSample, record_type
from qsim.kinematics import wrap_angle

__all__ = ["PluginEstimation", "SERIES", "scenario_suite"]

# name: (width, unit, frame, description)
SERIES = {
    "est_std": (9, "m, m/s, rad", "K_E", "√diag P of the estimator's covariance over (ζ, ζ̇, η)"),
    "est_nees": (1, "-", "", "eᵀP⁻¹e of (ζ̂, ζ̇̂, η̂) against the truth (expected value 9 when consistent)"),
    "est_nis": (1, "-", "", "νᵀS⁻¹ν of a measurement update (NaN otherwise)"),
    "est_cov": (81, "m², m²/s², rad² (and cross terms)", "K_E", "the estimator's covariance P over (ζ, ζ̇, η), "
                "9×9 row-major (NaN without covariance())"),
    "est_nis_dof": (1, "-", "", "the size of ν at a measurement update: the χ² dof of est_nis (NaN otherwise)"),
}


_new_tuple = tuple.__new__


def scenario_suite(sc, seed: int, plant, faults=None, events: list | None = None):
    """The scenario's enabled sensors as one suite bound to ``plant``, with its sensor faults installed: what every
    estimation block samples (this module's, for any estimator, and the cascade's, :mod:`qsim.estimation.seam`)."""
    from qsim.sensors import SensorSuite, make_sensor

    suite = SensorSuite([make_sensor(name, c) for name, c in sc.sensor_configs().items() if c.enabled], seed,
                        base_period_s=sc.acquisition_dt or sc.control_dt)
    suite.bind(plant)
    if faults is not None and faults.sensor_faults:
        from qsim.faults.sensors import install_sensor_faults

        install_sensor_faults(suite, faults, seed, events if events is not None else [])
    return suite


def _kinds(est, name: str) -> tuple:
    """The estimator's declared ``kinds``: a tuple of non-empty strings, else a one-line ValueError."""
    kinds = getattr(est, "kinds", None)
    if isinstance(kinds, str) or not isinstance(kinds, (tuple, list)) or not kinds \
            or not all(isinstance(k, str) and k for k in kinds):
        raise ValueError(f"estimator: {name}.kinds expected a non-empty tuple of measurement kinds "
                         f"(imu, pose, rotor_speeds, truth, ...), got {kinds!r}")
    return tuple(kinds)


def _checked_estimate(e, name: str, tc: float) -> tuple:
    """(ζ̂, ζ̇̂, η̂, η̇̂, Ω or None) of an estimate, as tuples of floats; the verdict
    (:class:`~qsim.errors.PluginFailure`) when it is not an Estimate of finite 3-vectors."""
    if not isinstance(e, Estimate):
        raise PluginFailure(f"estimator {name} returned {describe_value(e)} at t = {tc:.3f} s, expected an "
                            f"Estimate(position_W, velocity_W, rpy, rpy_rate[, rotor_speeds])")
    out = []
    for field, n in (("position_W", 3), ("velocity_W", 3), ("rpy", 3), ("rpy_rate", 3), ("rotor_speeds", 4)):
        v = getattr(e, field)
        if v is None and field == "rotor_speeds":
            out.append(None)
            continue
        try:
            if isinstance(v, (str, bytes)) or len(v) != n:
                raise TypeError
            t = tuple(float(a) for a in v)
        except (TypeError, ValueError):
            raise PluginFailure(f"estimator {name} returned an Estimate whose {field} is {describe_value(v)} at "
                                f"t = {tc:.3f} s, expected {n} numbers") from None
        if not all(math.isfinite(a) for a in t):
            raise PluginFailure(f"estimator {name} returned a non-finite {field} {t} at t = {tc:.3f} s") from None
        out.append(t)
    return tuple(out)


class PluginEstimation:
    """Sensors, links and a protocol estimator at the controller seam (the interface of ``sim._Estimation``)."""

    checked_columns = 9  # ζ̂, ζ̇̂, η̂ must be finite (a plugin need not estimate biases)
    series = SERIES  # the series this block adds to the result
    reduction_kind = "plugin"  # qsim.series.Reduction: est_nees / est_nis
    outages = ()  # the vision outages the reduction measures recovery from (the cascade's metrics)

    def __init__(self, sc, seed: int, plant, ctrl_params, n: int, block: np.ndarray, S: dict, columns: dict,
                 links: dict | None = None, faults=None, events: list | None = None) -> None:
        from qsim.sensors import sensor_rng

        cfgs = sc.sensor_configs()
        suite = scenario_suite(sc, seed, plant, faults, events)
        self.suite, self.plant, self.B, self.cols = suite, plant, block, columns
        self.imu = suite.sensors.get("imu")
        vis = cfgs["vision"]
        self.vision_rate = vis.rate_hz if vis.enabled else None
        cls = estimator_class(sc.estimator_name)
        self.name = name = cls.__name__
        settings = build_settings(cls, sc.estimator_settings)
        try:
            self.est = cls(ctrl_params, settings, Initial(sc.initial_position, sc.initial_velocity, sc.initial_rpy, 0.0),
                           sensor_rng(seed, "estimator"))
        except Exception as e:  # the plugin cannot be built: bad input, before anything flies
            at = where(e)
            raise ValueError(f"estimator: {name}(...) failed{' at ' + at if at else ''}: "
                             f"{type(e).__name__}: {e}") from None
        kinds = _kinds(self.est, name)
        self.kind_of = {sname: getattr(s, "kind", sname) for sname, s in suite.sensors.items()}
        there = [*dict.fromkeys(self.kind_of.values()), "truth"]
        for kind in kinds:
            if kind not in there:
                import difflib

                close = difflib.get_close_matches(kind, there, 1) or (["pose"] if kind in ("vision", "camera") else [])
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise ValueError(f"estimator: {name} asks for the measurement kind {kind!r}, which no enabled "
                                 f"sensor gives here{hint}; expected kinds from {', '.join(there)}")
        self.order = {k: i for i, k in enumerate(kinds)}
        # each sensor's samples reach the estimator as the named record of its kind (qsim.estimation.records)
        self.record_of = {sname: record_type(self.kind_of[sname], tuple(s.fields))
                          for sname, s in suite.sensors.items() if self.kind_of[sname] in self.order}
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
        self._cov0 = c["est_cov"][0]
        # the block NEES (ζ, ζ̇, η: 3 dof each) go to the loop's block series, as the cascade's do
        self._blocks = ((c["nees_position"][0], 0), (c["nees_velocity"][0], 3), (c["nees_attitude"][0], 6))
        self._x_true = np.full(9, np.nan)  # (ζ, ζ̇, η) of the row's state: the truth its NEES is taken against
        self._nis0, self._dof0 = c["est_nis"][0], c["est_nis_dof"][0]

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
        rec = self.record_of
        todo = [(order[kind_of[it[2]]], it[0], _new_tuple(rec[it[2]], it[1]), kind_of[it[2]]) for it in items
                if it[2] in rec]
        todo.sort(key=lambda it: (it[0], it[1]))
        if self.truth:
            s = self.plant.state
            todo.append((-1, tc, TruthSample(*s.position_W.tolist(), *s.velocity_W.tolist(), *s.rpy.tolist(),
                                             *s.rpy_rate.tolist(), *s.rotor_speeds.tolist()), "truth"))
        name = self.name
        try:
            for _, tm, v, kind in todo:
                est.update(kind, tm, v)
                self.received[kind] += 1
            e = est.estimate(tc)
        except Exception as exc:  # the plugin's own failure: the run's verdict, with its traceback kept
            raise PluginFailure(f"estimator {name} raised {type(exc).__name__}: {exc} at t = {tc:.3f} s", exc) from exc
        x = _checked_estimate(e, name, tc)
        om = x[4] if x[4] is not None else (self.omega_meas or omega_d_prev or self.hover)
        B, e0 = self.B, self._e0
        B[k, e0:e0 + 9] = (*x[0], *x[1], *x[2])
        B[k, self._b0:self._b1] = self._bias
        if self._cov:  # σ and NEES of this row at once: no covariance is kept per row
            P = self._call(est.covariance, "covariance", tc)
            if P is not None:
                P = self._matrix(P, "covariance()", 9, tc)
                B[k, self._std0:self._std0 + 9] = np.sqrt(np.diagonal(P))
                err = B[k, e0:e0 + 9] - self._x_true
                err[8] = wrap_angle(err[8])  # yaw error wrapped into [−π, π)
                B[k, self._cov0:self._cov0 + 81] = P.reshape(81)
                if np.isfinite(err).all() and np.isfinite(P).all():
                    B[k, self._nees0] = float(err @ np.linalg.solve(P, err))
                    for c0, i in self._blocks:
                        e3 = err[i:i + 3]
                        B[k, c0] = float(e3 @ np.linalg.solve(P[i:i + 3, i:i + 3], e3))
        if self._inn:
            r = self._call(est.innovation, "innovation", tc)
            if r is not None:
                try:
                    nu = np.asarray(r[0], float).reshape(-1)
                except (TypeError, ValueError, IndexError):
                    raise PluginFailure(f"estimator {name} innovation() returned {describe_value(r)} at t = "
                                        f"{tc:.3f} s, expected (ν, S)") from None
                S = self._matrix(r[1], "innovation()'s S", len(nu), tc)
                if np.isfinite(nu).all():
                    B[k, self._nis0] = float(nu @ np.linalg.solve(S, nu))
                    B[k, self._dof0] = float(len(nu))
        return ControlInput(x[0], x[1], x[2], x[3], tuple(om))

    def _call(self, fn, what: str, tc: float):
        try:
            return fn()
        except Exception as exc:
            raise PluginFailure(f"estimator {self.name} {what}() raised {type(exc).__name__}: {exc} at "
                                f"t = {tc:.3f} s", exc) from exc

    def _matrix(self, P, what: str, n: int, tc: float) -> np.ndarray:
        """``P`` as an n×n float array; the verdict when it is not one (a non-finite one gives no NEES/NIS)."""
        try:
            P = np.asarray(P, dtype=float)
        except (TypeError, ValueError):
            P = None
        if P is None or P.shape != (n, n):
            raise PluginFailure(f"estimator {self.name} {what} returned {describe_value(P)} at t = {tc:.3f} s, "
                                f"expected a {n}×{n} matrix") from None
        return P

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
                             "late_vision_replayed_steps", "nees_mean_attitude", "nees_mean_gyro_bias",
                             "nees_mean_velocity", "nees_mean_accel_bias", "nees_mean_position"))
        out.update({
            "est_position_rms_m": reduced["est_position_rms_m"],
            "est_velocity_rms_mps": reduced["est_velocity_rms_mps"],
            "est_attitude_rms_rad": reduced["est_attitude_rms_rad"],
            "nees_mean": reduced["nees_mean"],
            **{key: reduced[key] for key in ("nees_mean_position", "nees_mean_velocity", "nees_mean_attitude")},
            "nis_mean": reduced["nis_mean"],
            "rejected_measurements": int(sum(self.suite.rejected.values())),
            "imu_samples_used": int(self.received.get("imu", 0)),
            "samples_by_kind": dict(self.received),
        })
        return out

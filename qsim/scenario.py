"""Scenarios as data: what to fly, on which plant, with which controller and parameters.

A :class:`Scenario` is frozen; :meth:`Scenario.with_overrides` returns a validated copy with
``--set``-style keys changed (``duration``, ``controller``, ``params``, ``params.vehicle.m``,
``controller_params.rotor.d``, ``waypoints`` ...). Unknown keys and bad values raise ``ValueError``
naming the key, what was expected and what was received.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field, fields
from typing import Any, Mapping

from qsim._tables import dotted
from qsim.params import PARAMETER_SETS, QuadParams, load_params

__all__ = ["Scenario", "VARIANT_KEYS"]

VARIANT_KEYS = ("controller", "plant", "params")
_NOT_SETTABLE = {"param_overrides", "controller_param_overrides", "variants", "sensors", "estimator_settings", "links",
                 "controller_settings", "faults", "wind", "turbulence", "aero", "trajectory"}
_AERO_TABLES = ("wind", "turbulence", "aero")  # keys wind.FIELD, turbulence.FIELD, aero.FIELD (qsim.plant.aero)
# ControllerConfig fields a scenario may set through controller_settings (the others are scenario fields)
_CONTROLLER_SETTINGS = ("variant", "yaw_allocation", "gyro", "min_lift_fraction", "acc_feedforward", "integral_limit")
_BACKSTEPPING = ("backstepping", "full", "simplified")  # the paper's controller and its old variant names


# Sane bounds (physically absurd values are rejected before anything runs; the README's reliability page
# lists them): coordinates and waypoints [m], yaw [rad], initial roll/pitch [rad], speeds, rates, periods [s].
MAX_COORDINATE_M = 1e5        # |x|, |y|, |z| of waypoints and the start position: 100 km
MAX_YAW_RAD = 1e3             # |Ψ| of waypoints and the start (continuous yaw: about 160 turns)
MAX_TILT_RAD = math.pi        # |Φ|, |Θ| of the start attitude
MAX_SPEED_MPS = 100.0         # ‖initial_velocity‖
MAX_RATE_RADPS = 100.0        # ‖initial_body_rates‖
MAX_FILTER_POLE = 1e3         # p_W [rad/s]
MAX_PHYSICS_DT = 0.1          # physics step [s]
MIN_PHYSICS_DT = 1e-6
MAX_CONTROL_DT = 1.0          # control period [s]
MAX_NOISE_SCALE = 1e3


def _is_real(v) -> bool:
    """A real number: int, float or a numpy integer/float scalar, not a bool."""
    import numbers

    return isinstance(v, numbers.Real) and not isinstance(v, bool) and type(v).__name__ not in ("bool_", "bool")


def _finite_tuple(name: str, value, n: int) -> tuple[float, ...]:
    if isinstance(value, (str, bytes, Mapping)):
        raise ValueError(f"{name}: expected {n} numbers, got {value!r}")
    try:
        vals = tuple(float(v) for v in value)
        if not all(_is_real(v) for v in value):
            raise TypeError
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected {n} numbers, got {value!r}") from None
    if len(vals) != n:
        raise ValueError(f"{name}: expected {n} numbers, got {len(vals)} ({value!r})")
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{name}: expected finite numbers, got {value!r}")
    return vals


def _pose_bounds(name: str, vals: tuple[float, ...], yaw_index: int | None) -> None:
    for i, v in enumerate(vals[:3]):
        if abs(v) > MAX_COORDINATE_M:
            raise ValueError(f"{name}[{i}]: expected a coordinate within ±{MAX_COORDINATE_M:g} m, got {v!r}")
    if yaw_index is not None and abs(vals[yaw_index]) > MAX_YAW_RAD:
        raise ValueError(f"{name}[{yaw_index}]: expected a yaw within ±{MAX_YAW_RAD:g} rad, got {vals[yaw_index]!r}")


@dataclass(frozen=True)
class Scenario:
    """One flight.

    Attributes:
        name: short identifier (``qsim run NAME``).
        description: one line for ``qsim list``.
        waypoints: targets (x, y, z, Ψ) [m, m, m, rad] after the start pose, at least one.
        duration: simulated time [s].
        initial_position, initial_rpy, initial_velocity (K_E), initial_body_rates (K_H): start state;
            rotors start at the hover speed of the plant's parameters.
        plant: ``"mujoco"`` or ``"analytic"``.
        controller: ``"backstepping"`` (the paper's, Section 4.2), ``"se3"`` (Lee et al. 2010), a name given to
            ``qsim.register_controller`` or a ``qsim.controllers`` entry point, or ``"module:Class"``; the old
            ``"full"`` / ``"simplified"`` mean backstepping with that variant (see :mod:`qsim.control.api`).
        controller_settings: the controller's settings (keys ``controller_settings.FIELD``). For backstepping
            the :class:`~qsim.control.ControllerConfig` options: ``variant`` (``"full"``, eq. (38),
            ``"simplified"``, eq. (39), or ``"integral"``, full with integral backstepping),
            ``yaw_allocation`` (``"paper"`` or ``"reaction"``), ``gyro``, ``min_lift_fraction``,
            ``acc_feedforward``, ``integral_limit``, and the Table 3 gains as ``gains.A_xi1`` ...
            ``gains.A_m2`` and the integral variant's ``gains.Lambda`` (lists; e.g. ``gains.A_eta1 = [12, 12, 2]`` for a yaw gain a_η1,Ψ of 2), or
            ``yaw_gains = [a_η1,Ψ, a_η2,Ψ]`` for the yaw components of A_η1 and A_η2 alone.
        params: ``"paper"`` or ``"coherent"`` (docs/equations.md §0.3), for plant and controller.
        param_overrides: overrides of the plant's parameters (dotted keys, e.g. ``{"vehicle.m": 1.5}``).
        controller_param_overrides: overrides of the controller's nominal model on top of the plant's.
        model: MJCF file for the MuJoCo plant; "" = ``models/quadrotor.xml`` (free space), ``"scene"`` =
            ``models/scene.xml`` (adds a floor at z = 0: ground contact at speed ends the run as a crash).
        physics_dt, control_dt: physics step and control period [s] (1 ms and 10 ms, §0.5).
        filter_pole: p_W of the reference filter W(s) [rad/s] (§0.5).
        dzeta0, dpsi0: switching thresholds Δζ₀ [m²] and ΔΨ₀ [rad] of eq. (62)-(63).
        tilt_limit_deg: limit on the roll/pitch references [deg] (§0.5).
        estimator: False = the controller sees the true state; True = it flies on the estimator
            ``estimator_name`` fed by the sensors (``--estimator on|off|NAME``); a name here means True with it.
        estimator_name: ``"cascade"`` (the two EKFs of Section 5), ``"truth"``, ``"complementary"``, a name given
            to ``qsim.register_estimator`` or a ``qsim.estimators`` entry point, or ``"module:Class"``
            (:mod:`qsim.estimation.api`); its settings are ``estimator_settings``.
        sensors: per-sensor settings over the defaults, ``{"vision": {"latency_s": 0.04}, ...}``
            (keys ``sensors.SENSOR.FIELD``; sensors: imu, vision, tachometer; see README "Sensors").
        noise_scale: multiplies every sensor noise and bias-walk std (0 = noise-free sensors; the
            biases' initial values stay). The estimator's assumed noise is not scaled.
        estimator_settings: :class:`~qsim.estimation.EstimatorConfig` fields (keys ``estimator.FIELD``).
        precision: ``"float64"`` or ``"float32"``: the controller and both EKFs compute in this precision
            end to end (the plant stays float64: it is the physics, not the embedded target).
        position_dt, attitude_dt: periods of the position and attitude loops [s], whole multiples of
            ``control_dt`` (the rotor loop's period, the fastest loop); None = ``control_dt``.
        control_delay_s: the control step runs this long after the sensors sample, each period [s]
            (an acquisition window; a whole multiple of ``physics_dt``, below ``control_dt``).
        acquisition_dt: the sensors are polled at this period [s] (None = ``control_dt``); it divides
            ``control_dt`` and is a whole multiple of ``physics_dt``, so sensors may sample faster than
            control (e.g. the IMU at 500 Hz with ``acquisition_dt = 0.002``); the estimator takes every sample.
        links: per-path links (``imu``, ``vision``, ``tachometer``, ``motors``): a preset name
            (``ideal``, ``serial``, ``can``) or a table of :class:`~qsim.links.LinkConfig` fields, see
            README "Implementation realism". Keys ``links.PATH`` and ``links.PATH.FIELD``.
        tracking_fail_m: a run whose max tracking error exceeds this [m] (or that crashed) is reported as
            ``tracking_failed``.
        summary_metrics: the metrics ``qsim run`` prints (all when empty; the JSON summary has all).
        variants: optional named runs of the same task, e.g. full vs simplified controller; each is a
            (label, overrides) pair and ``qsim run`` reports them side by side.
        wind: steady wind, 1 − cos gust and convection speed (keys ``wind.speed = [wx, wy, wz]`` [m/s, K_E],
            ``wind.gust.amplitude`` [m/s], ``wind.gust.direction``, ``wind.gust.length`` [m],
            ``wind.gust.onset`` [s], ``wind.convection_speed`` [m/s]); MuJoCo plant; off by default.
        turbulence: Dryden turbulence (MIL-F-8785C low-altitude forms at the vehicle's height, held at 10 ft
            below it): ``turbulence.intensity`` σ_u = σ_v [m/s] or ``turbulence.w20`` (σ_w = 0.1 W₂₀ [m/s]),
            ``turbulence.altitude`` [m] (a fixed h for the length scales and σ ratio), or
            ``turbulence.sigma`` / ``turbulence.length`` (3 values each); seeded by the run's seed.
        aero: rotor aerodynamics beyond eq. (8): ``aero.rotor_drag`` and ``aero.axial_inflow`` (multipliers of
            the scaled RotorPy coefficients, 0 = off, 1 = nominal), ``aero.rotor_radius`` [m], ``aero.k_d``,
            ``aero.k_z`` (the coefficients themselves). See ``qsim.plant.aero`` and docs/aerodynamics.md.
        ground_effect: Cheeseman–Bennett thrust increase near the floor (needs ``model = "scene"``).
        faults: faults injected at a time (keys ``faults.GROUP.FIELD``; groups motor, battery, payload,
            imbalance, imu, vision, and ``faults.threshold_m``; see :mod:`qsim.faults` and docs/faults.md).
            Empty = none (the bare plant and sensors, no per-step cost).
        sweep_to_failure: the variants go from mild to severe to find where the loop fails (``latency``):
            later variants failing is the result, so ``qsim run`` exits 1 only when the first one fails.
        series_rate: None (default) = the result keeps every control sample's series; a rate [Hz] (the control
            rate divided by a whole number, e.g. 1) = long-run mode: the loop keeps a working block of 1000
            rows, reduces the summary metrics as it goes (exact, :mod:`qsim.series`) and keeps (and records)
            the series of every ``1 / (series_rate · control_dt)``-th sample (``--series-rate HZ``).
        trajectory: None (default) = the paper's guidance: the path tracker (62)-(63) through ``waypoints`` and
            the smoothing filter W(s) (64). A table = a flat-output trajectory as the reference (position to snap,
            yaw, yaw rate and acceleration at t_k = k control_dt; :mod:`qsim.guidance.trajectory`): ``kind`` =
            ``"minsnap"`` (through ``waypoints``; ``speed`` [m/s] or ``segment_times`` [s], ``yaw``),
            ``"circle"`` (``radius`` [m], ``speed`` [m/s], ``laps``, ``ramp_s`` [s], ``yaw``) or ``"lissajous"``
            (the figure-eight; ``amplitude = [A, B]`` [m], ``period`` [s], ``laps``, ``ramp_s``, ``yaw``); keys
            ``trajectory.KEY`` (``--set trajectory.kind=circle``; ``trajectory=none`` goes back). The closed
            curves start at ``initial_position`` and do not use the waypoints (the summary's final error is still
            measured to the last one). See docs/scenarios.md "Trajectories".
    """

    name: str
    waypoints: tuple[tuple[float, float, float, float], ...]
    duration: float
    description: str = ""
    initial_position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    initial_body_rates: tuple[float, float, float] = (0.0, 0.0, 0.0)
    plant: str = "mujoco"
    controller: str = "full"
    controller_settings: Mapping[str, Any] = field(default_factory=dict)
    params: str = "paper"
    param_overrides: Mapping[str, Any] = field(default_factory=dict)
    controller_param_overrides: Mapping[str, Any] = field(default_factory=dict)
    model: str = ""
    physics_dt: float = 1e-3
    control_dt: float = 0.01
    filter_pole: float = 1.0
    dzeta0: float = 0.1**2
    dpsi0: float = 0.1
    tilt_limit_deg: float = 35.0
    estimator: bool = False
    estimator_name: str = "cascade"
    sensors: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    noise_scale: float = 1.0
    estimator_settings: Mapping[str, Any] = field(default_factory=dict)
    precision: str = "float64"
    position_dt: float | None = None
    attitude_dt: float | None = None
    control_delay_s: float = 0.0
    acquisition_dt: float | None = None
    links: Mapping[str, Any] = field(default_factory=dict)
    tracking_fail_m: float = 0.5
    summary_metrics: tuple[str, ...] = ()
    variants: tuple[tuple[str, Mapping[str, Any]], ...] = ()
    sweep_to_failure: bool = False
    wind: Mapping[str, Any] = field(default_factory=dict)
    turbulence: Mapping[str, Any] = field(default_factory=dict)
    aero: Mapping[str, Any] = field(default_factory=dict)
    ground_effect: bool = False
    faults: Mapping[str, Any] = field(default_factory=dict)
    series_rate: float | None = None
    trajectory: Mapping[str, Any] | None = None

    def __post_init__(self) -> None:
        for name in ("name", "description"):
            if not isinstance(getattr(self, name), str):
                raise ValueError(f"{name}: expected a string, got {getattr(self, name)!r}")
        wps = self.waypoints
        if isinstance(wps, (str, bytes, Mapping)) or not hasattr(wps, "__len__") or len(wps) == 0:
            raise ValueError(f"waypoints: expected at least one (x, y, z, psi) waypoint, got {wps!r}")
        object.__setattr__(self, "waypoints", tuple(_finite_tuple(f"waypoints[{i}]", w, 4) for i, w in enumerate(wps)))
        for i, w in enumerate(self.waypoints):
            _pose_bounds(f"waypoints[{i}]", w, 3)
        for name in ("initial_position", "initial_rpy", "initial_velocity", "initial_body_rates"):
            object.__setattr__(self, name, _finite_tuple(name, getattr(self, name), 3))
        _pose_bounds("initial_position", self.initial_position, None)
        r, p, y = self.initial_rpy
        if abs(r) > MAX_TILT_RAD or abs(p) > MAX_TILT_RAD:
            raise ValueError(f"initial_rpy: expected roll and pitch within ±π rad, got {self.initial_rpy!r}")
        if abs(y) > MAX_YAW_RAD:
            raise ValueError(f"initial_rpy[2]: expected a yaw within ±{MAX_YAW_RAD:g} rad, got {y!r}")
        for name, cap, unit in (("initial_velocity", MAX_SPEED_MPS, "m/s"), ("initial_body_rates", MAX_RATE_RADPS, "rad/s")):
            norm = math.sqrt(sum(v * v for v in getattr(self, name)))
            if norm > cap:
                raise ValueError(f"{name}: expected a norm of at most {cap:g} {unit}, got {getattr(self, name)!r} "
                                 f"(norm {norm:.3g} {unit})")
        for name, lo in (("duration", 0.0), ("physics_dt", 0.0), ("control_dt", 0.0), ("filter_pole", 0.0),
                         ("dzeta0", 0.0), ("dpsi0", 0.0)):
            v = getattr(self, name)
            if not _is_real(v) or not math.isfinite(v) or not v > lo:
                raise ValueError(f"{name}: expected a positive number, got {v!r}")
            object.__setattr__(self, name, float(v))
        for name, lo, hi, unit in (("physics_dt", MIN_PHYSICS_DT, MAX_PHYSICS_DT, "s"),
                                   ("control_dt", MIN_PHYSICS_DT, MAX_CONTROL_DT, "s"),
                                   ("filter_pole", 0.0, MAX_FILTER_POLE, "rad/s")):
            v = getattr(self, name)
            if not lo <= v <= hi:
                raise ValueError(f"{name}: expected a value in ({lo:g}, {hi:g}] {unit}, got {v!r}")
        tl = self.tilt_limit_deg
        if not _is_real(tl) or not 0.0 < tl < 90.0:
            raise ValueError(f"tilt_limit_deg: expected a value in (0, 90), got {tl!r}")
        object.__setattr__(self, "tilt_limit_deg", float(tl))
        for name in ("plant", "controller", "params", "precision"):
            if not isinstance(getattr(self, name), str):
                raise ValueError(f"{name}: expected a string, got {getattr(self, name)!r}")
        for name in ("param_overrides", "controller_param_overrides", "estimator_settings"):
            if not isinstance(getattr(self, name), Mapping):
                raise ValueError(f"{name}: expected a table (dict) of keys and values, got {getattr(self, name)!r}")
        if isinstance(self.summary_metrics, (str, bytes)) or not all(isinstance(m, str) for m in self.summary_metrics):
            raise ValueError(f"summary_metrics: expected a list of metric names, got {self.summary_metrics!r}")
        if isinstance(self.variants, (str, bytes, Mapping)) or not all(
                isinstance(v, (list, tuple)) and len(v) == 2 and isinstance(v[0], str) and isinstance(v[1], Mapping)
                for v in self.variants):
            raise ValueError(f"variants: expected a list of (label, overrides table) pairs, got {self.variants!r}")
        object.__setattr__(self, "variants", tuple((label, dict(ov)) for label, ov in self.variants))
        if self.plant not in ("mujoco", "analytic"):
            raise ValueError(f"plant: expected 'mujoco' or 'analytic', got {self.plant!r}")
        if not isinstance(self.controller, str) or not self.controller:
            raise ValueError(f"controller: expected a controller name (backstepping, se3, ...) or module:Class, "
                             f"got {self.controller!r}")
        if self.params not in PARAMETER_SETS:
            raise ValueError(f"params: expected one of {', '.join(PARAMETER_SETS)}, got {self.params!r}")
        ratio = self.control_dt / self.physics_dt
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(
                f"control_dt: expected a whole multiple of physics_dt = {self.physics_dt} s, got {self.control_dt}"
            )
        if self.duration < self.control_dt * (1 - 1e-9):
            raise ValueError(f"duration: expected at least one control period ({self.control_dt} s), got {self.duration}")
        if abs(self.duration / self.control_dt - round(self.duration / self.control_dt)) > 1e-6:
            raise ValueError(f"duration: expected a whole number of control periods ({self.control_dt} s), "
                             f"got {self.duration}")
        if not isinstance(self.model, str):
            raise ValueError(f"model: expected a path to an MJCF file, 'scene' or '', got {self.model!r}")
        if self.model not in ("", "scene"):
            from pathlib import Path

            if not Path(self.model).is_file():
                raise ValueError(f"model: expected an existing MJCF file, got {self.model!r}")
        for name in ("position_dt", "attitude_dt"):
            v = getattr(self, name)
            if v is None:  # follows control_dt (see loop_periods)
                continue
            if not _is_real(v) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"{name}: expected a positive number of s, got {v!r}")
            r = v / self.control_dt
            if abs(r - round(r)) > 1e-9 or round(r) < 1:
                raise ValueError(f"{name}: expected a whole multiple of control_dt = {self.control_dt} s "
                                 f"(the rotor loop's period, the fastest loop), got {v}")
            object.__setattr__(self, name, float(v))
        acq = self.acquisition_dt
        if acq is not None:
            if not _is_real(acq) or not 0 < acq <= self.control_dt:
                raise ValueError(f"acquisition_dt: expected a number in (0, control_dt = {self.control_dt}] s, got {acq!r}")
            r1, r2 = self.control_dt / acq, acq / self.physics_dt
            if abs(r1 - round(r1)) > 1e-9 or abs(r2 - round(r2)) > 1e-9:
                raise ValueError(f"acquisition_dt: expected a divisor of control_dt = {self.control_dt} s and a whole "
                                 f"multiple of physics_dt = {self.physics_dt} s, got {acq}")
            object.__setattr__(self, "acquisition_dt", float(acq))
        cd = self.control_delay_s
        if not _is_real(cd) or not 0.0 <= cd < self.control_dt:
            raise ValueError(f"control_delay_s: expected a number in [0, control_dt = {self.control_dt}) s, got {cd!r}")
        r = cd / self.physics_dt
        if abs(r - round(r)) > 1e-9:
            raise ValueError(f"control_delay_s: expected a whole multiple of physics_dt = {self.physics_dt} s, got {cd}")
        object.__setattr__(self, "control_delay_s", float(cd))
        if not isinstance(self.links, Mapping):
            raise ValueError(f"links: expected a table of per-path links, got {self.links!r}")
        object.__setattr__(self, "links", {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in self.links.items()})
        tf = self.tracking_fail_m
        if not _is_real(tf) or not math.isfinite(tf) or not tf > 0:
            raise ValueError(f"tracking_fail_m: expected a positive number of m, got {tf!r}")
        object.__setattr__(self, "tracking_fail_m", float(tf))
        object.__setattr__(self, "summary_metrics", tuple(self.summary_metrics))
        from qsim.summary import check_metric_names

        check_metric_names("summary_metrics", self.summary_metrics)
        sr = self.series_rate
        if sr is not None:
            if not _is_real(sr) or not math.isfinite(sr) or not sr > 0:
                raise ValueError(f"series_rate: expected a positive number of Hz (or none: every control sample), "
                                 f"got {sr!r}")
            every = 1.0 / (float(sr) * self.control_dt)
            if not math.isfinite(every) or every < 1 - 1e-9 or abs(every - round(every)) > 1e-6 * max(1.0, every):
                raise ValueError(f"series_rate: expected the control rate {1 / self.control_dt:g} Hz divided by a "
                                 f"whole number (e.g. {1 / self.control_dt:g}, {0.1 / self.control_dt:g}, 1, 0.1), "
                                 f"got {sr!r}")
            object.__setattr__(self, "series_rate", float(sr))
        if self.precision not in ("float64", "float32"):
            raise ValueError(f"precision: expected 'float64' or 'float32', got {self.precision!r}")
        if not isinstance(self.sweep_to_failure, bool):
            raise ValueError(f"sweep_to_failure: expected true or false, got {self.sweep_to_failure!r}")
        if isinstance(self.estimator, str):  # estimator = "NAME": on, with that estimator
            if self.estimator.lower() in ("on", "off", "true", "false"):
                object.__setattr__(self, "estimator", self.estimator.lower() in ("on", "true"))
            else:
                object.__setattr__(self, "estimator_name", self.estimator)
                object.__setattr__(self, "estimator", True)
        if not isinstance(self.estimator_name, str) or not self.estimator_name:
            raise ValueError(f"estimator_name: expected an estimator name (cascade, truth, complementary, ...) or "
                             f"module:Class, got {self.estimator_name!r}")
        if not isinstance(self.estimator, bool):
            raise ValueError(f"estimator: expected true or false (on/off), got {self.estimator!r}")
        ns = self.noise_scale
        if not _is_real(ns) or not math.isfinite(ns) or not 0 <= ns <= MAX_NOISE_SCALE:
            raise ValueError(f"noise_scale: expected a non-negative number up to {MAX_NOISE_SCALE:g}, got {ns!r}")
        object.__setattr__(self, "noise_scale", float(ns))
        if not isinstance(self.sensors, Mapping) or not all(isinstance(v, Mapping) for v in self.sensors.values()):
            raise ValueError(f"sensors: expected a table of per-sensor tables, got {self.sensors!r}")
        object.__setattr__(self, "sensors", {k: dict(v) for k, v in self.sensors.items()})
        object.__setattr__(self, "estimator_settings", dict(self.estimator_settings))
        if not isinstance(self.controller_settings, Mapping):
            raise ValueError(f"controller_settings: expected a table of controller options, got {self.controller_settings!r}")
        object.__setattr__(self, "controller_settings", dict(self.controller_settings))
        for name in _AERO_TABLES:
            table = getattr(self, name)
            if not isinstance(table, Mapping):
                raise ValueError(f"{name}: expected a table of {name} settings, got {table!r}")
            object.__setattr__(self, name, dotted(table))
        aero = self.aero_settings()
        if aero.active and self.plant != "mujoco":
            raise ValueError(f"plant: the wind, turbulence, aero and ground_effect options act in the MuJoCo plant; "
                             f"expected plant = 'mujoco', got {self.plant!r}")
        if aero.ground_effect and self.model == "":
            raise ValueError("ground_effect: expected model = 'scene' (or a model with a floor at z = 0), "
                             "got the free-space model ''")
        self._check_gust_acts(aero)
        self.controller_spec()
        # validate the parameter overrides now, so a bad key fails before anything runs
        self.plant_params()
        self.controller_params()
        sensors = self.sensor_configs()
        self._check_latencies(sensors, self.link_configs())
        self._check_estimator_has_sensors(sensors)
        self.estimator_spec()
        if not isinstance(self.faults, Mapping):
            raise ValueError(f"faults: expected a table of fault tables (motor, battery, ...), got {self.faults!r}")
        object.__setattr__(self, "faults", {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in self.faults.items()})
        self.fault_config()
        tr = self.trajectory
        if isinstance(tr, str) and tr.lower() in ("none", "off"):  # --set trajectory=none: the path tracker again
            tr = None
        if tr is not None:
            from qsim.guidance.trajectory import trajectory_spec

            trajectory_spec(tr, len(self.waypoints))  # raises the one-line error naming trajectory.KEY
            tr = dict(tr)
        object.__setattr__(self, "trajectory", tr)
        self.runs()  # each variant validated now too

    def runs(self) -> list[tuple[str, "Scenario"]]:
        """The flights this scenario stands for: ``(label, scenario)`` for each variant (its overrides applied,
        without variants of its own), or ``[(name, self)]`` without variants."""
        return ([(label, self.with_overrides(dict(ov), variants=())) for label, ov in self.variants]
                or [(self.name, self)])

    @property
    def series_every(self) -> int:
        """The result keeps every ``series_every``-th control sample's row (1 without ``series_rate``)."""
        if self.series_rate is None:
            return 1
        return max(1, int(round(1.0 / (self.series_rate * self.control_dt))))

    def series_bytes(self) -> tuple[float, float]:
        """(bytes, bytes per simulated second) of the series :func:`qsim.simulate` keeps for this run."""
        from qsim.outputs import EST_RING_BYTES, ROW_COLUMNS, WORKING_ROWS

        est = EST_RING_BYTES if self.estimator else 0
        if self.series_rate is None:
            per_s = 8.0 * ROW_COLUMNS / self.control_dt
            return per_s * self.duration + est, per_s
        per_s = 8.0 * ROW_COLUMNS / (self.series_every * self.control_dt)  # the kept rows, plus the working block
        return per_s * self.duration + 8.0 * ROW_COLUMNS * WORKING_ROWS + est, per_s

    def check_memory(self, runs: int = 1, available: int | None = None) -> None:
        """Raise ``ValueError`` (with the size estimate) when ``runs`` such runs' series do not fit in memory."""
        from qsim.outputs import check_series_memory

        need, per_s = self.series_bytes()
        check_series_memory(need * runs, per_s, "this run" if runs == 1 else f"{runs} runs", available)

    def _check_gust_acts(self, aero) -> None:
        """A gust (amplitude ≠ 0) must start within the run and last at least two physics steps (the plant samples
        the 1 − cos shape at its step: a shorter gust may never be seen)."""
        if aero.gust_amplitude == 0.0:
            return
        if aero.gust_onset >= self.duration:
            default = "" if "gust.onset" in self.wind else "; the default onset is 5 s"
            raise ValueError(f"wind.gust.onset: expected an onset before the end of the run (duration = "
                             f"{self.duration:g} s{default}), got {aero.gust_onset:g}")
        need = 2.0 * self.physics_dt * aero.V_c
        if aero.gust_length < need * (1 - 1e-9):
            raise ValueError(f"wind.gust.length: expected at least {need:g} m (the gust lasts length / V_c = length / "
                             f"{aero.V_c:g} m/s, at least 2 physics steps of {self.physics_dt:g} s), "
                             f"got {aero.gust_length:g}")

    def _check_estimator_has_sensors(self, sensors: dict) -> None:
        """The estimator on with every sensor disabled flies on nothing (the truth estimator needs none)."""
        if not self.estimator or any(getattr(c, "enabled", True) for c in sensors.values()):
            return
        if self.estimator_name != "cascade":
            from qsim.estimation.api import estimator_class

            if all(k == "truth" for k in getattr(estimator_class(self.estimator_name), "kinds", ("?",))):
                return
        raise ValueError(f"sensors: the estimator flies on no sensor; expected at least one of "
                         f"{', '.join(sensors)} enabled (sensors.SENSOR.enabled = true) or estimator = false, "
                         f"got all disabled")

    def _check_latencies(self, sensors: dict, links: dict) -> None:
        """A sample that arrives after the run ends is a mistake, not a result."""
        for kind, cfgs in (("sensors", sensors), ("links", links)):
            for name, c in cfgs.items():
                lat = getattr(c, "latency_s", 0.0)
                if getattr(c, "enabled", True) and lat >= self.duration:
                    raise ValueError(f"{kind}.{name}.latency_s: expected less than the run's duration "
                                     f"({self.duration:g} s), got {lat!r}")

    # ----------------------------------------------------------------------------------------------
    def model_path(self):
        from qsim._resources import MODELS, model_file  # (not the plant's module: that imports MuJoCo and numba)

        return model_file(self.model) if self.model in MODELS else self.model

    def plant_params(self) -> QuadParams:
        return _params(self.params, self.param_overrides)

    def aero_settings(self):
        """The validated :class:`~qsim.plant.aero.AeroSettings` (all off unless the scenario sets them)."""
        from qsim.plant.aero import AeroSettings

        return AeroSettings.from_tables(self.wind, self.turbulence, self.aero, self.ground_effect)

    def controller_params(self) -> QuadParams:
        """The controller's nominal model: the plant's parameters with ``controller_param_overrides``."""
        return _params(self.params, {**dict(self.param_overrides), **dict(self.controller_param_overrides)})

    def sensor_configs(self) -> dict:
        """Validated sensor configs ``{name: SensorConfig}`` (imu, vision, tachometer, then any other
        registered sensor named in ``sensors``), with ``noise_scale`` applied to their noise fields."""
        from qsim.sensors import SENSORS

        names = ["imu", "vision", "tachometer"] + [k for k in self.sensors if k not in ("imu", "vision", "tachometer")]
        out = {}
        for name in names:
            if name not in SENSORS:
                raise ValueError(f"sensors: unknown sensor {name!r}, expected one of {', '.join(sorted(SENSORS))}")
            cls = SENSORS[name].config_cls
            c = cls.from_mapping(self.sensors.get(name))
            if self.noise_scale != 1.0 and c.noise_fields:
                c = dataclasses.replace(c, **{f: getattr(c, f) * self.noise_scale for f in c.noise_fields})
            out[name] = c
        return out

    def loop_periods(self) -> tuple[int, int]:
        """Position and attitude loop periods in rotor-loop (control_dt) samples."""
        return tuple(int(round((getattr(self, n) or self.control_dt) / self.control_dt))
                     for n in ("position_dt", "attitude_dt"))

    def link_configs(self) -> dict:
        """Validated ``{path: LinkConfig}`` for the configured paths."""
        from qsim.links import check_acquisition, link_config

        out = {}
        for path, spec in self.links.items():
            out[path] = c = link_config(path, spec)
            check_acquisition(path, c, self.physics_dt)
        return out

    @property
    def is_backstepping(self) -> bool:
        """The paper's controller (``backstepping``, or the old names ``full`` / ``simplified``)."""
        return self.controller in _BACKSTEPPING

    @property
    def controller_variant(self) -> str | None:
        """``"full"``, ``"simplified"`` or ``"integral"`` for the paper's controller (``controller_settings.variant`` or the old
        ``controller = "full" | "simplified"``; ``variant = "integral"`` also with the default ``controller = "full"``,
        whose integral form it is), None for another controller."""
        if not self.is_backstepping:
            return None
        v = self.controller_settings.get("variant")
        if self.controller != "backstepping":
            if v == "integral" and self.controller == "full":
                return v  # the default controller ("full") with its integral form
            if v is not None and v != self.controller:
                raise ValueError(f"controller_settings.variant: expected {self.controller!r} (controller = "
                                 f"{self.controller!r}) or controller = \"backstepping\", got {v!r}")
            return self.controller
        if v is None:
            return "full"
        if v not in ("full", "simplified", "integral"):
            raise ValueError(f"controller_settings.variant: expected 'full', 'simplified' or 'integral', got {v!r}")
        return v

    def controller_spec(self):
        """``(class, settings)`` of the scenario's controller, validated: for the paper's controller its
        :class:`~qsim.control.ControllerConfig`, for another the class's ``Settings`` built from
        ``controller_settings`` (see :mod:`qsim.control.api`)."""
        from qsim.control.api import build_settings, controller_class

        cls = controller_class(self.controller)
        if self.is_backstepping:
            return cls, self.controller_config()
        return cls, build_settings(cls, self.controller_settings)

    def controller_config(self):
        """The validated :class:`~qsim.control.ControllerConfig` of this scenario (the paper's controller;
        another controller's settings are :meth:`controller_spec`'s)."""
        from qsim.control import ControllerConfig, ControllerGains

        kw, gains, yaw = {}, {}, None
        variant = self.controller_variant or "full"
        for key, value in self.controller_settings.items():
            if key == "variant" and self.is_backstepping:
                continue
            if key == "yaw_gains":
                yaw = _finite_tuple("controller_settings.yaw_gains", value, 2)
            elif key.startswith("gains."):
                gains[key[len("gains."):]] = value
            elif key in _CONTROLLER_SETTINGS:
                kw[key] = value
            else:
                raise ValueError(f"controller_settings: unknown key {key!r}, expected one of "
                                 f"{', '.join(_CONTROLLER_SETTINGS)}, yaw_gains or gains.FIELD")
        names = [f.name for f in fields(ControllerGains)]
        for key in gains:
            if key not in names:
                raise ValueError(f"controller_settings: unknown gain {key!r}, expected one of {', '.join(names)}")
        if yaw is not None:
            if "A_eta1" in gains or "A_eta2" in gains:
                raise ValueError("controller_settings.yaw_gains: expected either yaw_gains or gains.A_eta1/A_eta2, "
                                 "got both")
            g0 = ControllerGains()
            gains["A_eta1"], gains["A_eta2"] = (*g0.A_eta1[:2], yaw[0]), (*g0.A_eta2[:2], yaw[1])
        return ControllerConfig(variant=variant, Ts=self.control_dt,
                                tilt_limit_rad=math.radians(self.tilt_limit_deg), precision=self.precision,
                                gains=ControllerGains(**gains), **kw)

    def estimator_spec(self):
        """``(class or None, settings)``: the cascade's :class:`~qsim.estimation.EstimatorConfig` (class None: the
        loop's compiled adapter), or another estimator's class and its ``Settings`` from ``estimator_settings``."""
        if self.estimator_name == "cascade":
            return None, self.estimator_config()
        from qsim.estimation.api import build_settings, estimator_class

        cls = estimator_class(self.estimator_name)
        return cls, build_settings(cls, self.estimator_settings)

    def estimator_config(self):
        from qsim.estimation import EstimatorConfig

        return EstimatorConfig.from_mapping(self.estimator_settings)

    def fault_config(self):
        """The validated :class:`~qsim.faults.FaultConfig` of this scenario (checked against the plant)."""
        from qsim.faults.config import parse_faults

        fc = parse_faults(self.faults, self.physics_dt)
        if fc.payload is not None:
            p = self.plant_params()
            left = p.vehicle.m - 4.0 * p.rotor.mass + fc.payload.mass_kg
            if left <= 0.0:
                raise ValueError(f"faults.payload.mass_kg: expected more than {-(p.vehicle.m - 4.0 * p.rotor.mass):g} kg "
                                 f"(the frame's mass without rotors, dropped), got {fc.payload.mass_kg}")
        if self.plant != "mujoco" and (fc.imbalance is not None or (fc.payload is not None and any(fc.payload.offset_m))):
            which = "faults.imbalance" if fc.imbalance is not None else "faults.payload.offset_m"
            raise ValueError(f"{which}: expected the MuJoCo plant (plant = \"mujoco\"), got plant = {self.plant!r}")
        if fc.sensor_faults and not self.estimator:
            raise ValueError(f"faults.{'imu' if fc.imu is not None else 'vision'}: sensor faults need the estimator on "
                             f"(estimator = true)")
        self._check_faults_act(fc)
        return fc

    def _check_faults_act(self, fc) -> None:
        """A fault that cannot act within the run is a mistake, not a result: refused with the field to change."""
        for t, name in fc.onsets():
            if name != "battery" and t >= self.duration - 1e-9 * self.duration:
                raise ValueError(f"faults.{name}.time_s: expected an onset before the end of the run (duration = "
                                 f"{self.duration:g} s; shorten the onset or lengthen the run), got {t:g}")
        v = fc.vision
        if v is not None and v.latency_spike_prob > 0.0:
            if v.latency_spike_s <= 0.0:
                raise ValueError(f"faults.vision.latency_spike_s: expected a positive extra latency with "
                                 f"latency_spike_prob = {v.latency_spike_prob:g} (a spike of 0 s delays nothing), "
                                 f"got {v.latency_spike_s:g}")
            lat = float(getattr(self.sensor_configs()["vision"], "latency_s", 0.0))
            if v.time_s + lat + v.latency_spike_s >= self.duration:
                raise ValueError(f"faults.vision.latency_spike_s: expected a spiking sample to arrive within the run "
                                 f"(onset {v.time_s:g} s + vision latency {lat:g} s + spike < duration = "
                                 f"{self.duration:g} s), got {v.latency_spike_s:g}")

    def with_overrides(self, overrides: Mapping[str, Any], **direct) -> "Scenario":
        """Copy with keys replaced. Keys: any field name, ``params.GROUP.FIELD`` (plant and
        controller), ``controller_params.GROUP.FIELD`` (controller only)."""
        if not isinstance(overrides, Mapping):
            raise ValueError(f"overrides: expected a table (dict) of scenario keys, got {overrides!r}")
        kw: dict[str, Any] = dict(direct)
        plant_ov = dict(self.param_overrides)
        ctrl_ov = dict(self.controller_param_overrides)
        names = {f.name for f in fields(self)}
        sensors = {k: dict(v) for k, v in self.sensors.items()}
        est = dict(self.estimator_settings)
        ctl = dict(self.controller_settings)
        links = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in self.links.items()}
        aero_tables = {name: dict(getattr(self, name)) for name in _AERO_TABLES}
        faults = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in self.faults.items()}
        traj = dict(self.trajectory) if self.trajectory is not None else None
        for key, value in overrides.items():
            if key == "trajectory":  # a whole table, or none
                traj = dict(dotted(value)) if isinstance(value, Mapping) else value
            elif key.startswith("trajectory."):
                if not key[len("trajectory."):]:
                    raise ValueError(f"--set: expected trajectory.KEY, got {key!r}")
                traj = {} if not isinstance(traj, Mapping) else traj
                traj[key[len("trajectory."):]] = value
            elif key.startswith("faults."):
                parts = key.split(".")
                if len(parts) == 2 and parts[1] == "threshold_m":
                    faults["threshold_m"] = value
                elif len(parts) == 3 and all(parts):
                    faults.setdefault(parts[1], {})[parts[2]] = value
                else:
                    raise ValueError(f"--set: expected faults.GROUP.FIELD or faults.threshold_m, got {key!r}")
            elif key.startswith("sensors."):
                parts = key.split(".")
                if len(parts) != 3 or not all(parts):
                    raise ValueError(f"--set: expected sensors.SENSOR.FIELD, got {key!r}")
                sensors.setdefault(parts[1], {})[parts[2]] = value
            elif key.startswith("links."):
                parts = key.split(".")
                if len(parts) == 2 and parts[1]:
                    links[parts[1]] = value
                elif len(parts) == 3 and all(parts):
                    cur = links.get(parts[1], {})
                    cur = {"preset": cur} if isinstance(cur, str) else dict(cur)
                    cur[parts[2]] = value
                    links[parts[1]] = cur
                else:
                    raise ValueError(f"--set: expected links.PATH or links.PATH.FIELD, got {key!r}")
            elif key.partition(".")[0] in _AERO_TABLES and key.partition(".")[2]:
                name, _, rest = key.partition(".")
                aero_tables[name][rest] = value
            elif key.startswith("controller_settings."):
                ctl[key[len("controller_settings."):]] = value
            elif key.startswith("estimator."):
                est[key[len("estimator."):]] = value
            elif key == "estimator" and isinstance(value, str):
                if value.lower() in ("on", "off", "true", "false"):
                    kw["estimator"] = value.lower() in ("on", "true")
                else:  # a name: on, with that estimator (qsim.estimation.api)
                    kw["estimator"], kw["estimator_name"] = True, value
            elif key.startswith("params."):
                plant_ov[key[len("params."):]] = value
            elif key.startswith("controller_params."):
                ctrl_ov[key[len("controller_params."):]] = value
            elif key in names and key not in _NOT_SETTABLE - {"variants"}:
                kw[key] = _coerce_field(key, value, getattr(self, key))
            else:
                raise ValueError(
                    f"--set: unknown key {key!r}; expected a scenario field ({', '.join(sorted(names - _NOT_SETTABLE))}), "
                    f"params.GROUP.FIELD, controller_params.GROUP.FIELD, controller_settings.FIELD, sensors.SENSOR.FIELD, estimator.FIELD, "
                    f"links.PATH[.FIELD], faults.GROUP.FIELD, trajectory.KEY, wind.FIELD, turbulence.FIELD or aero.FIELD"
                )
        kw["sensors"] = sensors
        kw["estimator_settings"] = est
        kw["controller_settings"] = ctl
        kw["links"] = links
        kw.update(aero_tables)
        kw["faults"] = faults
        kw["trajectory"] = traj
        kw["param_overrides"] = plant_ov
        kw["controller_param_overrides"] = ctrl_ov
        return dataclasses.replace(self, **kw)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["param_overrides"] = dict(self.param_overrides)
        d["controller_param_overrides"] = dict(self.controller_param_overrides)
        d["variants"] = [[label, dict(ov)] for label, ov in self.variants]
        d["sensors"] = {k: dict(v) for k, v in self.sensors.items()}
        d["estimator_settings"] = dict(self.estimator_settings)
        d["controller_settings"] = dict(self.controller_settings)
        d["links"] = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in self.links.items()}
        # the aerodynamic options only when set: a scenario without them keeps its dict (and campaign run IDs)
        for name in _AERO_TABLES:
            if getattr(self, name):
                d[name] = dict(getattr(self, name))
            else:
                d.pop(name)
        if not self.ground_effect:
            d.pop("ground_effect")
        if self.series_rate is None:  # likewise the long-run mode (qsim.series)
            d.pop("series_rate")
        d["faults"] = {k: (dict(v) if isinstance(v, Mapping) else v) for k, v in self.faults.items()}
        if self.trajectory is None:  # likewise the paper's guidance: no trajectory key
            d.pop("trajectory")
        else:
            d["trajectory"] = {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.trajectory.items()}
        return d


def _coerce_field(key: str, value: Any, like: Any) -> Any:
    if value is None and key == "series_rate":  # back to every control sample
        return None
    if isinstance(like, bool):
        if not isinstance(value, bool):
            raise ValueError(f"{key}: expected true or false, got {value!r}")
        return value
    if isinstance(like, float):
        if not _is_real(value):
            raise ValueError(f"{key}: expected a number, got {value!r}")
        return float(value)
    if isinstance(like, str):
        if not isinstance(value, str):
            raise ValueError(f"{key}: expected a string, got {value!r}")
        return value
    if isinstance(like, tuple):
        if isinstance(value, (str, bytes, Mapping)) or not hasattr(value, "__len__"):
            raise ValueError(f"{key}: expected a list, got {value!r}")
        return tuple(value)
    return value


_PARAMS: dict = {}  # (base, overrides) → QuadParams: a run builds its parameter sets several times, a campaign per run


def _params(base: str, overrides) -> QuadParams:
    """``load_params(base, overrides)``, built once per distinct set (a frozen QuadParams: sharing it is safe);
    overrides that cannot be a key (a list value) are built afresh."""
    overrides = dict(overrides)
    try:
        key = (base, tuple(sorted(overrides.items())))
        hash(key)
    except TypeError:
        return load_params(base, overrides)
    p = _PARAMS.get(key)
    if p is None:
        p = load_params(base, overrides)
        if len(_PARAMS) >= 256:
            _PARAMS.clear()
        _PARAMS[key] = p
    return p


"""Linearise the whole sampled-data loop on the physics: its eigenvalues, their modes, and its margins.

:func:`linearize` builds, for a scenario, the matrix A of x_{k+N} = F(x_k): the loop cut at the start of a
control period (:meth:`qsim.ClosedLoop.fly_to`: the plant at t_k, not yet read) and flown over N control periods,
the common period of its schedule (the position and attitude loops, and the sensors slower than control: vision
at 25 Hz against control at 100 Hz gives N = 4), about an operating point:

* by default the **hover trim** at the first waypoint: the vehicle at rest there, the sensors noise-free and
  unbiased, the estimator's initial error zero, so that every block is at an equilibrium; with the estimator on,
  the loop is flown ``settle_s`` (20 s) first, so that its covariances reach their periodic steady state, where
  they are frozen (a perturbation moves them only at second order: the innovations are zero at the trim);
* with ``at=T``, the loop's state at the period start at or after T of the run as it is flown (noise, biases and
  all): a frozen-time linearisation of a time-varying loop (the residual F(x*) − x* is then the motion, not an
  error).

The state x is what each block declares it keeps between periods, set and read through its protocol:

* the plant's physical state (``reset(position, rpy, velocity, body_rates, rotor_speeds)`` and ``state``): ζ,
  η, ζ̇, ω_B, Ω (16). With MuJoCo this is MuJoCo's own integration of the rotor bodies, drag, reaction torque and
  gyroscopic effects at ``physics_dt``, the command held over the period; with the analytic plant its RK4;
* the controller's (``get_state()`` / ``set_state(v)``, else a settable ``omega_d_prev``: Ω_d of the previous
  sample, which the paper's rotor law differentiates);
* the estimator's (``get_state()`` / ``set_state(v)``; the cascade's: both EKFs' means, the ω̂ its EKF2 holds and
  the IMU sample it holds as the next prediction's input);
* the links': every message in flight (a delay is a chain of shift states, :meth:`qsim.links.Link.get_state`),
  and the voltages the motors hold when they outlive a period: a motor link delays them, an acquisition window
  holds them past the control sample, or an accelerometer reads the acceleration under them at the next instant.

Each column of A is a central difference through N periods of the real loop (:class:`qsim.ClosedLoop`, every
block called through its protocol, so any plugin is linearised the same way): the loop replayed to the cut from
its start (a run is fully determined by its scenario and seed), one state moved by ±h_j, flown, read back. The
guidance is exogenous (it does not depend on the state, away from a waypoint switch).

Step sizes: h_j = 1e-6 of the state's scale (1 m, 1 rad, 1 m/s, 1 rad/s, Ω_h for rotor speeds, the value's size
for others, at least 1). The map is smooth near the operating point (no saturation, no contact), so the
truncation error of a central difference is O(h²) ≈ 1e-12 of the scale, and the round-off of F (≈ 1e-16 of
Ω_h ≈ 6e-14 rad/s) divided by h is ≈ 1e-10: both far below the digits quoted (a test measures the agreement
over h). What a finite difference cannot take is refused: float32 precision and CAN framing (each step rounds),
saturated motors, faults, wind.

Checked before the matrix is trusted (one line, ValueError, otherwise): one period from the same state gives the
same result (a block whose step is not deterministic is refused); two common periods from a perturbed state equal
A² of the perturbation (a block that keeps a state it does not declare is refused instead of linearised wrongly).

:func:`modes` names each eigenvalue from its eigenvector's dominant states. :func:`broken_loop` cuts the loop at
one motor voltage or one vision channel (the injected value w against the value y the loop would put there) and
gives its lifted state-space model (A_o, B, C, D) over the common period; :func:`margins` turns it into the
loop-at-a-time gain margins (exact, from the eigenvalues of A_o + k B (I − kD)⁻¹ C), and, for a break with one
sample per common period, the loop transfer L(z) = −(C (zI − A_o)⁻¹ B + D), its phase margin, delay margin and
disk margin (docs/analysis.md). :func:`link_delay_margin` bisects a link's latency on the linearised loop.
"""

from __future__ import annotations

import cmath
import dataclasses
import math
import os
import pickle
import sys
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Linearization", "BrokenLoop", "LeftTrim", "PluginCrashed", "linearize", "modes", "broken_loop", "margins", "frequency_response",
           "link_delay_margin", "trim_scenario", "operating_point", "common_periods", "state_vector",
           "set_state_vector", "gain_on_motor", "trim_command", "gain_margins", "STATE_NAMES"]

STATE_NAMES = ("x", "y", "z", "roll", "pitch", "yaw", "vx", "vy", "vz", "p", "q", "r",
               "Omega1", "Omega2", "Omega3", "Omega4")
_GROUP = {"x": "lateral", "y": "lateral", "vx": "lateral", "vy": "lateral", "z": "altitude", "vz": "altitude",
          "roll": "attitude", "pitch": "attitude", "p": "attitude", "q": "attitude", "yaw": "yaw", "r": "yaw",
          "Omega1": "motor", "Omega2": "motor", "Omega3": "motor", "Omega4": "motor"}
VISION_CHANNELS = ("x", "y", "z", "roll", "pitch", "yaw")
DEFAULT_SETTLE_S = 600.0  # the cascade's covariances: 1.3e-5 relative change per second after 600 s at hover


class PluginCrashed(ValueError):
    """A block (a user's plugin) failed while the loop flew for the linearisation: the run's verdict (qsim analyze
    reports it as CRASHED, exit 1), not a property of the loop."""


def _crashed(loop) -> None:
    if loop.failure is not None:
        raise PluginCrashed(f"analyze: {loop.crash[1]}") from None


class LeftTrim(ValueError):
    """The loop left its hover trim while it flew there (its estimator settling, or a link's queue filling): the
    trim is not a stable equilibrium of the loop (qsim analyze reports it as UNSTABLE, exit 1)."""


def _group(name: str) -> str:
    if name in _GROUP:
        return _GROUP[name]
    if name.startswith("Omega_d"):
        return "motor"
    if name.startswith(("est_", "imu_")) or name.startswith("estimator"):
        return "estimator"
    if name.startswith(("u_held", "u_plant")):
        return "held voltage"
    if "_link" in name:
        return "link"
    return "controller"


@dataclass
class Linearization:
    """x_{k+N} − F(x*) = A (x_k − x*) over ``periods`` control periods (``Ts`` = periods × control_dt) about
    ``x_trim``."""

    A: np.ndarray
    names: tuple[str, ...]
    scales: np.ndarray  # the state's scale (the perturbation is 1e-6 of it)
    x_trim: np.ndarray
    residual: float  # ‖F(x*) − x*‖ / scale: how close the point is to an equilibrium of the sampled loop
    Ts: float  # the map's period [s]
    scenario: str
    control_dt: float = 0.0
    periods: int = 1
    at: float | None = None  # the run's time of the point (None: the hover trim)
    covariance_change: float | None = None  # estimator on: the covariance's relative change over the last second
    point: object = field(default=None, repr=False)  # the _Point the matrix was taken at

    @property
    def eigenvalues(self) -> np.ndarray:
        return np.linalg.eigvals(self.A)

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(self.eigenvalues)))

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0

    def dominant(self) -> complex:
        ev = self.eigenvalues
        return complex(ev[int(np.argmax(np.abs(ev)))])


# ---------------------------------------------------------------------------------------------------- the state
def _controller_state(ctrl):
    """(get, set, names) of the controller's declared state between samples, or None for a static law."""
    declared = _declared(ctrl, "ctrl")
    if declared is not None:
        return declared
    prop = next((c.__dict__["omega_d_prev"] for c in type(ctrl).__mro__ if "omega_d_prev" in c.__dict__), None)
    if isinstance(prop, property) and prop.fset is not None:
        def get():
            v = ctrl.omega_d_prev
            return np.full(4, np.nan) if v is None else np.asarray(v, dtype=float)

        def put(v):
            ctrl.omega_d_prev = tuple(float(a) for a in v)

        return get, put, ("Omega_d1", "Omega_d2", "Omega_d3", "Omega_d4")
    return None


def _declared(block, prefix: str):
    """(get, set, names) of a block that declares get_state()/set_state(v) (names from ``state_names``)."""
    kind = type(block)
    if not (callable(getattr(kind, "get_state", None)) and callable(getattr(kind, "set_state", None))):
        return None
    n = len(np.asarray(block.get_state(), dtype=float))
    names = tuple(getattr(block, "state_names", ()) or ())
    return block.get_state, block.set_state, names if len(names) == n else tuple(f"{prefix}{i}" for i in range(n))


_HELD_NAMES = ("u_plant1", "u_plant2", "u_plant3", "u_plant4")


def _plant_part(loop):
    """The plant's state; with sensors flying, also the voltages it holds (``held_voltages``): the accelerometer
    at the next instant reads the acceleration under them (usually the loop's last command; a command a link
    delivers exactly at the instant is held from the next step on)."""
    plant = loop.plant
    held = loop.estimation is not None
    if held and not hasattr(type(plant), "held_voltages"):
        raise ValueError(f"plant: expected held_voltages (the voltages it holds) for a linearisation with sensors, "
                         f"got {type(plant).__name__} without it")

    def get():
        s = plant.state
        v = [s.position_W, s.rpy, s.velocity_W, s.omega_B, s.rotor_speeds]
        return np.concatenate(v + [np.asarray(plant.held_voltages, dtype=float)] if held else v)

    def put(x):
        t = plant.time
        plant.reset(position=x[0:3], rpy=x[3:6], velocity=x[6:9], body_rates=x[9:12],
                    rotor_speeds=np.maximum(x[12:16], 0.0))
        try:  # reset restarts the plant's clock; the loop checks it against its own
            plant.time = t
        except AttributeError:
            raise ValueError(f"plant: expected a settable time (plant.time = t) to set its state mid-run, got "
                             f"{type(plant).__name__} without one") from None
        plant.hold(tuple(float(v) for v in x[16:20]) if held else loop.held_voltages)  # reset held the hover voltage

    return get, put, STATE_NAMES + (_HELD_NAMES if held else ())


def _parts(loop) -> list:
    """The (get, set, names) of each block's state of ``loop`` (cut at a period start), in the vector's order."""
    parts = [_plant_part(loop)]
    c = _controller_state(loop.controller)
    if c is not None:
        parts.append(c)
    est = loop.estimation
    if est is not None:
        e = _declared(est.est, "estimator")
        if e is not None:
            parts.append((*e[:2], tuple(n if n.startswith("est_") or n.startswith("imu_") else f"est_{n}"
                                        for n in e[2])))  # an estimator's states are named est_*
    if est is not None and getattr(est, "suite", None) is not None and est.suite.pending():
        parts.append((est.suite.get_state, est.suite.set_state, est.suite.state_names))
    links = dict(est.links) if est is not None else {}
    if loop.motor_link is not None:
        links["motors"] = loop.motor_link
    # the voltages the loop holds for the motors outlive the period when a link delays them or an acquisition
    # window holds them past the control sample
    if loop.motor_link is not None or loop.scenario.control_delay_s:
        def put(v):
            loop.held_voltages = v

        parts.append((lambda: np.asarray(loop.held_voltages, dtype=float), put, ("u_held1", "u_held2", "u_held3",
                                                                                  "u_held4")))
    for link in links.values():
        parts.append((link.get_state, link.set_state, link.state_names))
    return parts


def state_vector(loop) -> tuple[np.ndarray, tuple[str, ...]]:
    """The state vector of ``loop`` (cut at a period start, :meth:`~qsim.ClosedLoop.fly_to`) and its names."""
    parts = _parts(loop)
    return (np.concatenate([np.asarray(p[0](), dtype=float) for p in parts]),
            tuple(n for p in parts for n in p[2]))


def set_state_vector(loop, x) -> None:
    """Set every block's state of ``loop`` (cut at a period start) from ``x`` (the layout of :func:`state_vector`)."""
    x = np.asarray(x, dtype=float)
    i = 0
    for get, put, names in _parts(loop):
        n = len(names)
        put(x[i:i + n])
        i += n
    if i != len(x):
        raise ValueError(f"analyze: expected a state vector of {i} values, got {len(x)}")


# ---------------------------------------------------------------------------------------------------- the point
def common_periods(sc) -> int:
    """N: the control periods after which the loop's schedule repeats (the position and attitude loops; with the
    estimator on, the sensors slower than control)."""
    Ts = sc.control_dt
    n = math.lcm(*sc.loop_periods())
    if sc.estimator:
        for name, c in sc.sensor_configs().items():
            if not getattr(c, "enabled", True):
                continue
            p = 1.0 / float(c.rate_hz)
            if p > Ts * (1 + 1e-9):
                m = round(p / Ts)
                if abs(m * Ts - p) > 1e-9:
                    raise ValueError(f"sensors.{name}.rate_hz: expected a period that is a whole number of control "
                                     f"periods ({Ts:g} s) for a linearisation, got {c.rate_hz:g} Hz")
                n = math.lcm(n, m)
    return n


def _refuse(sc, trim: bool) -> None:
    if sc.faults:
        raise ValueError("analyze: expected no faults (a fault is not a smooth map), got faults")
    if sc.wind:
        raise ValueError("analyze: expected no wind (its random stream restarts when the plant's state is set), "
                         "got wind")
    if sc.precision != "float64":
        raise ValueError(f"precision: expected float64 for a linearisation (float32 rounds each step), got "
                         f"{sc.precision}")
    if trim and sc.trajectory is not None:
        raise ValueError("analyze: expected the waypoint tracker for a hover trim (a trajectory has none), got a "
                         "trajectory; use --at T for a point of its run")
    for path, c in sc.link_configs().items():
        if c.framing == "can":
            raise ValueError(f"links.{path}.framing: expected an unframed link for a linearisation (CAN framing "
                             f"rounds the values to float32), got can")
        for key in ("jitter_s", "loss_prob"):
            if getattr(c, key, 0.0):
                raise ValueError(f"links.{path}.{key}: expected 0 for a linearisation (a random delay or loss makes "
                                 f"the loop time-varying; a fixed latency is a chain of shift states), got "
                                 f"{getattr(c, key):g}")
    if sc.estimator:
        for name, c in sc.sensor_configs().items():
            if getattr(c, "enabled", True) and (getattr(c, "dropout_prob", 0.0) or getattr(c, "outages", ())):
                raise ValueError(f"sensors.{name}: expected no dropouts or outages for a linearisation, got "
                                 f"dropout_prob = {c.dropout_prob:g}, outages = {list(c.outages)}")


def trim_scenario(scenario, duration: float | None = None):
    """``scenario`` started at rest at the hover trim of its first waypoint (the reference at rest there), with
    noise-free, unbiased sensors and no initial estimation error, for ``duration`` (default ten control periods);
    a one-line ValueError for what the linearisation cannot take."""
    wp = scenario.waypoints[0]
    sensors = {k: dict(v) for k, v in scenario.sensors.items()}
    for name, c in scenario.sensor_configs().items():  # every bias zero (noise_scale 0 zeroes the noises)
        for f in dataclasses.fields(c):
            if "bias" in f.name and not f.name.endswith("_std"):
                v = getattr(c, f.name)
                sensors.setdefault(name, {})[f.name] = tuple(0.0 for _ in v) if isinstance(v, tuple) else 0.0
    sc = dataclasses.replace(scenario, initial_position=tuple(wp[:3]), initial_rpy=(0.0, 0.0, float(wp[3])),
                             initial_velocity=(0.0, 0.0, 0.0), initial_body_rates=(0.0, 0.0, 0.0),
                             duration=duration or 10 * scenario.control_dt, variants=(), noise_scale=0.0,
                             sensors=sensors,
                             estimator_settings=({**scenario.estimator_settings, "initial_error": "none"}
                                                 if scenario.estimator_name == "cascade"
                                                 else scenario.estimator_settings))
    _refuse(sc, trim=True)
    p = sc.plant_params()
    if not p.rotor.u_min < p.hover_voltage < p.rotor.u_max:
        raise ValueError(f"analyze: the motors are saturated at the hover trim: it needs {p.hover_voltage:.3f} V per "
                         f"motor; expected a voltage within the driver's ({p.rotor.u_min:g}, {p.rotor.u_max:g}) V")
    return sc


@dataclass
class _Point:
    """The loop cut at the start of period ``k0`` of ``sc``, flown N periods per map from a copy of it.

    The copy is a forked child process (the loop at the cut flown once, then copied by the operating system: every
    block's state, the covariances included, exactly); where the platform cannot fork, the loop is replayed from
    its start for each flight (the same result, since a run is fully determined by its scenario and seed)."""

    sc: object
    seed: int
    k0: int
    N: int
    at: float | None
    plant: object = None
    _base: object = field(default=None, repr=False)

    def loop(self, prepare=None):
        """A fresh loop of ``sc`` flown to the cut (``prepare(loop)`` then called on it)."""
        from qsim.closed_loop import ClosedLoop

        loop = ClosedLoop(self.sc, self.seed, plant=self.plant, start=False)
        if self.plant is None:
            self.plant = loop.plant
        if self.k0:
            try:
                loop.fly_to(self.k0)
            except ValueError:
                _crashed(loop)
                why = loop.crash[1] if loop.crash else "its duration"
                if self.at is None:
                    raise LeftTrim(f"analyze: the loop left its hover trim before t = {self.k0 * self.sc.control_dt:g} s "
                                   f"({why}): the trim is not stable") from None
                raise ValueError(f"analyze: the run ended before the operating point at t = {self.k0 * self.sc.control_dt:g}"
                                 f" s ({why}); expected a point the vehicle reaches flying") from None
        if prepare is not None:
            prepare(loop)
        return loop

    @property
    def base(self):
        """The loop at the cut (flown once; never flown further: flights start from copies of it)."""
        if self._base is None:
            self._base = self.loop()
        return self._base

    def fly(self, x, periods: int = 1, prepare=None, outputs=None):
        """From state ``x`` at the cut (None: the cut's own), ``periods`` common periods: (the state vector then,
        ``outputs(loop)`` or None, the state's names)."""
        if _CAN_FORK and self.k0 > _FORK_AFTER:
            return _in_child(lambda: self._fly(self.base, x, periods, prepare, outputs))
        return self._fly(self.loop(), x, periods, prepare, outputs)

    def _fly(self, loop, x, periods, prepare, outputs):
        if prepare is not None:
            prepare(loop)
        if x is not None:
            set_state_vector(loop, x)
        try:
            loop.fly_to(self.k0 + periods * self.N)
        except ValueError:
            _crashed(loop)
            raise ValueError(f"analyze: the loop ended within {periods * self.N} periods of the operating point "
                             f"({loop.crash[1] if loop.crash else 'its duration'}); expected a point the vehicle "
                             f"can hold") from None
        v, names = state_vector(loop)
        sat = bool(np.any(np.asarray(loop.series["saturated"][self.k0:self.k0 + periods * self.N]) > 0))
        return v, (outputs(loop) if outputs is not None else None), names, sat


_CAN_FORK = hasattr(os, "fork") and sys.platform.startswith("linux")
# a fork costs ≈ 10 ms, a replay ≈ 0.7 ms to build the loop and ≈ 50 µs per period flown (AMD EPYC 2-core VM): a
# cut later than this many periods is copied, an earlier one replayed
_FORK_AFTER = 150


def _in_child(fn):
    """``fn()`` in a forked copy of this process (the copy is discarded): its pickled result, or its error raised
    here as the same ValueError (other exceptions as a RuntimeError naming them)."""
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: compute, send, leave without running the parent's exit handlers
        code = 0
        try:
            try:
                out = pickle.dumps(("ok", fn()))
            except ValueError as e:  # the same class in the parent (LeftTrim, PluginCrashed, ...)
                out = pickle.dumps(("ValueError", (type(e), str(e))))
            except BaseException as e:  # noqa: BLE001 - reported to the parent
                out = pickle.dumps(("error", f"{type(e).__name__}: {e}"))
            view = memoryview(out)
            while view:
                view = view[os.write(w, view):]
        except BaseException:  # noqa: BLE001
            code = 1
        finally:
            os._exit(code)
    os.close(w)
    chunks = []
    with os.fdopen(r, "rb") as f:
        while True:
            b = f.read(1 << 16)
            if not b:
                break
            chunks.append(b)
    _, status = os.waitpid(pid, 0)
    if not chunks:
        raise RuntimeError(f"analyze: a flight's child process ended without a result (status {status})")
    kind, val = pickle.loads(b"".join(chunks))
    if kind == "ok":
        return val
    if kind == "ValueError":
        raise val[0](val[1])
    raise RuntimeError(f"analyze: a flight failed: {val}")


def operating_point(scenario, *, seed: int = 0, at: float | None = None, settle_s: float | None = None) -> _Point:
    """Where :func:`linearize` cuts the loop: the hover trim (``at`` None; with the estimator on after ``settle_s``,
    default 20 s) or the period start at or after ``at`` of the run."""
    N = common_periods(scenario)
    Ts = scenario.control_dt
    if at is None:
        settle = (DEFAULT_SETTLE_S if settle_s is None else float(settle_s)) if scenario.estimator else 0.0
        # at least one period (the controller's state exists), and the links' longest delay (their queues full)
        delay = max((c.max_delay(scenario.physics_dt) for c in scenario.link_configs().values()), default=0.0)
        settle = max(settle, delay + Ts)
        k0 = N * max(1, math.ceil(round(settle / Ts, 9) / N))
        sc = trim_scenario(scenario, duration=(k0 + 2 * N + 1) * Ts)
    else:
        at = float(at)
        if not (math.isfinite(at) and 0.0 <= at):
            raise ValueError(f"--at: expected a time in the run, in [0, {scenario.duration:g}) s, got {at!r}")
        k0 = N * max(1, math.ceil(round(at / Ts, 9) / N))
        if (k0 + 2 * N) * Ts > scenario.duration + 1e-9:
            raise ValueError(f"--at: expected a time at least {2 * N} control periods before the run's end "
                             f"({scenario.duration:g} s), got {at:g} s")
        _refuse(scenario, trim=False)
        sc = dataclasses.replace(scenario, duration=(k0 + 2 * N + 1) * Ts, variants=())
    return _Point(sc, seed, k0, N, at)


def _scales(names, x, hover: float) -> np.ndarray:
    """Each state's scale: 1 (m, rad, m/s, rad/s) for the plant's and the estimator's, Ω_h for rotor speeds, the
    value's size (at least 1) for the rest."""
    if len(set(names)) != len(names):
        raise ValueError("analyze: two blocks declare states of the same name; expected distinct state_names")
    out = []
    for n, v in zip(names, x):
        if n.startswith(("Omega", "omega")):
            out.append(hover)
        elif n in _GROUP or n.startswith(("est_", "imu_")):
            out.append(1.0)
        else:
            out.append(max(1.0, abs(float(v))) if math.isfinite(v) else 1.0)
    return np.array(out)


def _jacobian(pt: _Point, x0, scales, rel_step, prepare=None, outputs=None):
    """Central differences of the map (and of ``outputs(loop)``, a vector read after the flight) in x."""
    m = len(x0)
    A = np.empty((m, m))
    Y = None
    for j in range(m):
        h = rel_step * scales[j]
        e = np.zeros(m)
        e[j] = h
        fp, yp, _, _ = pt.fly(x0 + e, prepare=prepare, outputs=outputs)
        fm, ym, _, _ = pt.fly(x0 - e, prepare=prepare, outputs=outputs)
        if len(fp) != m or len(fm) != m:
            raise ValueError("analyze: the loop's state changed size over the common period (messages in flight "
                             "on a link with jitter or loss?); expected a fixed schedule")
        A[:, j] = (fp - fm) / (2 * h)
        if outputs is not None:
            if Y is None:
                Y = np.empty((len(yp), m))
            Y[:, j] = (np.asarray(yp) - np.asarray(ym)) / (2 * h)
    return A, Y


def _start(pt: _Point):
    """The state at the cut, its names and scales, the flight from it (checked: finite, unsaturated)."""
    x0, names = state_vector(pt.base)
    if not np.all(np.isfinite(x0)):
        bad = [n for n, v in zip(names, x0) if not math.isfinite(v)]
        raise ValueError(f"analyze: the loop's state is not finite at the operating point ({', '.join(bad[:4])}); "
                         f"expected a point after the blocks' first sample")
    scales = _scales(names, x0, pt.sc.plant_params().hover_speed)
    f0, _, names1, sat = pt.fly(x0)
    if sat and pt.at is None and pt.k0 > pt.N:
        raise LeftTrim(f"analyze: the loop left its hover trim while it flew there for {pt.k0 * pt.sc.control_dt:g} s "
                       f"(its motors saturate now): the trim is not stable")
    if sat:
        raise ValueError(f"analyze: the motors are saturated at the operating point (t = {pt.k0 * pt.sc.control_dt:g}"
                         f" s); expected a point the vehicle holds within its voltage limits (a clipped map has no "
                         f"derivative there)")
    if not np.all(np.isfinite(f0)):
        raise ValueError("analyze: the loop's state is not finite one period after the operating point; expected a "
                         "point the vehicle can hold")
    if names1 != names:
        raise ValueError("analyze: the loop's state changed over the common period (messages in flight on a link "
                         "with jitter or loss?); expected a fixed schedule")
    return x0, names, scales, f0


def linearize(scenario, *, seed: int = 0, rel_step: float = 1e-6, at: float | None = None,
              settle_s: float | None = None) -> Linearization:
    """The closed-loop matrix of ``scenario`` over its common period, about its hover trim (or the point ``at``)."""
    pt = operating_point(scenario, seed=seed, at=at, settle_s=settle_s)
    x0, names, scales, f0 = _start(pt)
    if not np.array_equal(pt.fly(x0)[0], f0):
        raise ValueError("analyze: one period from the same state gave two different results; expected blocks whose "
                         "step is deterministic for the same input")
    residual = float(np.max(np.abs(f0 - x0) / scales))
    if at is None and residual > 1e-8:  # ≈ 1e-13 at an equilibrium: the round-off grew while the loop settled
        raise LeftTrim(f"analyze: the loop left its hover trim while it flew there for {pt.k0 * pt.sc.control_dt:g} s "
                       f"(one period moves it by {residual:.1e} of its scale): the trim is not stable")
    A, _ = _jacobian(pt, x0, scales, rel_step)
    if at is None:
        _check_complete(pt, x0, A, scales, rel_step)
    cov = _covariance_change(pt) if pt.sc.estimator else None
    return Linearization(A, names, scales, x0, residual, pt.N * pt.sc.control_dt, scenario.name,
                         pt.sc.control_dt, pt.N, pt.at, cov, pt)


def _check_complete(pt, x0, A, scales, rel_step) -> None:
    """Two common periods from a perturbed trim must be A² of the perturbation (a state a block keeps but does not
    declare would make the second period differ)."""
    m = len(x0)
    d = np.random.default_rng(0).standard_normal(m) * 10 * rel_step * scales
    two = (pt.fly(x0 + d, 2)[0] - pt.fly(x0 - d, 2)[0]) / 2
    want = A @ (A @ d)
    err = float(np.max(np.abs(two - want) / scales) / max(np.max(np.abs(want) / scales), 1e-300))
    # a fully declared loop agrees to ≈ 1e-7 (the finite differences' error and the O(d²) terms of d ≈ 1e-5); the
    # accelerometer's held voltage, when it was missing, made 2.4e-4
    if err > 1e-5:
        base = pt.base
        who = [type(base.controller).__name__]
        if base.estimation is not None:
            who.append(type(base.estimation.est).__name__)
        raise ValueError(f"analyze: a block keeps a state between samples it does not declare (two periods from the "
                         f"trim differ from A² by {err:.1e} relative); expected get_state()/set_state(v) (or a "
                         f"settable omega_d_prev) on {' or '.join(who)}")


def _covariance_change(pt) -> float | None:
    """The relative change of the estimator's recorded standard deviations over the last second before the point
    (how far its covariance is from its periodic steady state), read from a copy of the loop at the cut."""
    def change(loop):
        series = loop.result().series  # rows [0, k0): the run is not touched
        names = [n for n in ("ekf1_std", "ekf2_std", "est_std") if n in series]
        if not names:
            return None
        std = np.concatenate([np.asarray(series[n], dtype=float).reshape(len(series[n]), -1) for n in names], axis=1)
        k1 = pt.k0 - pt.N  # the last row of the schedule's phase of the cut
        k0 = max(0, k1 - pt.N * int(round(1.0 / (pt.N * pt.sc.control_dt))))
        a, b = std[k0], std[k1]
        ok = np.isfinite(a) & np.isfinite(b) & (np.abs(b) > 0)
        return float(np.max(np.abs(b[ok] - a[ok]) / np.abs(b[ok]))) if np.any(ok) else None

    return _in_child(lambda: change(pt.base)) if _CAN_FORK and pt.k0 > _FORK_AFTER else change(pt.loop())


# ---------------------------------------------------------------------------------------------------- modes
def modes(lin: Linearization) -> list[dict]:
    """Each eigenvalue with its mode: the groups of its eigenvector's dominant states (scaled), the equivalent
    continuous root s = ln(λ)/T (T the map's period), damping ζ = −Re s / |s| and time constant τ = −1/Re s (None
    when Re s ≥ 0)."""
    ev, vec = np.linalg.eig(lin.A)
    out = []
    for i in np.argsort(-np.abs(ev), kind="stable"):
        lam = complex(ev[i])
        v = np.abs(vec[:, i]) / lin.scales  # in the states' own scales (rotor speeds relative to Ω_h)
        w = v / (np.sum(v) or 1.0)
        weight: dict[str, float] = {}
        motor = 0.0
        for name, wi in zip(lin.names, w):
            g = _group(name)
            if g == "motor":
                motor += float(wi)
            else:
                weight[g] = weight.get(g, 0.0) + float(wi)
        # the rotor speeds move a channel: their common mode the altitude, (Ω₄ − Ω₂) roll and (Ω₁ − Ω₃) pitch the
        # attitude, (Ω₁ − Ω₂ + Ω₃ − Ω₄) the yaw (the drag torques): the motor share goes to those channels
        if motor > 0:
            om = [np.real(vec[lin.names.index(f"Omega{j}"), i]) for j in range(1, 5)]
            proj = {"altitude": abs(sum(om)), "attitude": math.hypot(om[3] - om[1], om[0] - om[2]),
                    "yaw": abs(om[0] - om[1] + om[2] - om[3])}
            tot = sum(proj.values()) or 1.0
            for g, c in proj.items():
                weight[g] = weight.get(g, 0.0) + motor * c / tot
        ranked = sorted(weight.items(), key=lambda kv: -kv[1])
        label = ranked[0][0] if ranked[0][1] >= 0.6 or len(ranked) == 1 else f"{ranked[0][0]}/{ranked[1][0]}"
        if motor >= 0.5:
            label += " (rotor speeds)"
        s = cmath.log(lam) / lin.Ts if lam != 0 else complex(-math.inf, 0.0)
        damping = (-s.real / abs(s)) if abs(s) > 0 and math.isfinite(s.real) else None
        tau = (-1.0 / s.real) if s.real < 0 and math.isfinite(s.real) else None
        out.append({"eigenvalue": [lam.real, lam.imag], "magnitude": abs(lam), "mode": label,
                    "alternating": lam.real < 0 and abs(lam.imag) < 1e-12, "weights": dict(ranked),
                    "rotor_share": motor,
                    "s": [s.real, s.imag], "damping": damping, "time_constant_s": tau})
    return out


# ------------------------------------------------------------------------------------------------ the loop broken
@dataclass
class BrokenLoop:
    """The loop cut at one signal over its common period, lifted: x⁺ = A_o x + B w, y = C x + D w, where w (one value
    per sample of the signal in the period) is what the loop receives there, as a deviation from the operating
    point's, and y what the loop would put there. Closing w = y is the loop (A = A_o + B (I − D)⁻¹ C)."""

    where: str
    A_o: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    T: float  # the lifted sample period [s] (the common period)
    samples: int  # the signal's samples per common period
    lin: Linearization
    base: list  # the signal's values at the operating point, one per sample

    def closed(self, k: float = 1.0) -> np.ndarray:
        """The loop's matrix with the gain k at the break (w = k y)."""
        n = self.samples
        return self.A_o + k * self.B @ np.linalg.solve(np.eye(n) - k * self.D, self.C)

    def rho(self, k: float) -> float:
        return float(np.max(np.abs(np.linalg.eigvals(self.closed(k)))))


class _Tap:
    """The break: the ``samples`` values of one signal after the cut replaced by base + w, the loop's own values
    recorded as y = value − base (before the cut, and with ``base`` None, the loop is untouched)."""

    def __init__(self, base=None, w=None):
        self.base, self.w, self.y, self.raw = base, w, [], []

    def __call__(self, value: float) -> float:
        j = len(self.raw)
        self.raw.append(value)
        if self.base is None or j >= len(self.base):
            return value
        self.y.append(value - self.base[j])
        return self.base[j] + (self.w[j] if self.w is not None else 0.0)


def _motor_tap(i: int, tap: _Tap):
    def prepare(loop):
        ctrl = loop.controller
        if not hasattr(ctrl, "tap"):
            raise AssertionError("the break wrapper was not built")
        ctrl.tap = (i, tap)

    return prepare


def _vision_tap(c: int, tap: _Tap):
    def prepare(loop):
        if loop.estimation is None or "vision" not in loop.estimation.suite.sensors:
            raise ValueError("analyze: the loop has no vision input to break (the estimator is off, or the vision "
                             "sensor is disabled)")

        def fn(m):
            vals = list(m.values)
            vals[c] = tap(float(vals[c]))
            return m._replace(values=tuple(vals))

        loop.estimation.suite.tap("vision", fn)

    return prepare


def _motor_wrapper(scenario, label: str, tap=None):
    """``scenario`` with its controller wrapped so that one motor's voltage passes through a tap: ``(i, fn)``,
    u_i → fn(u_i), set from the start (``tap``) or on an instance later (``wrapper.tap``, the break after the cut);
    every other call passes through. Registered as a controller plugin (the controller seam, the inner controller's
    declared state), so the same loop flies."""
    from qsim.control.api import Capabilities, ControlOutput, register_controller

    inner_cls, inner_settings = scenario.controller_spec()

    class MotorTap:
        multirate = True

        def __init__(self, params, Ts, settings=None):
            self.inner = inner_cls(params, Ts, inner_settings)
            self._multi = Capabilities.of(self.inner).multirate
            self.tap = tap

        def step(self, state, ref, run_position=True, run_attitude=True):
            out = self.inner.step(state, ref, run_position, run_attitude) if self._multi else self.inner.step(state, ref)
            u = list(out.u_volts if hasattr(out, "u_volts") else out)
            if self.tap is not None:
                i, fn = self.tap
                u[i] = fn(float(u[i]))
            return ControlOutput(tuple(u))

    _delegate_state(MotorTap, inner_cls)
    _WRAPPED[0] += 1
    name = f"loop-{label}-{_WRAPPED[0]}"
    MotorTap.__name__ = f"{label}({inner_cls.__name__})"
    register_controller(name, MotorTap)
    return dataclasses.replace(scenario, controller=name, controller_settings={})


def _delegate_state(wrapper, inner_cls) -> None:
    """The wrapper declares the inner controller's state as its own (its Ω_d, or get_state/set_state)."""
    if callable(getattr(inner_cls, "get_state", None)) and callable(getattr(inner_cls, "set_state", None)):
        wrapper.get_state = lambda self: self.inner.get_state()
        wrapper.set_state = lambda self, v: self.inner.set_state(v)
        wrapper.state_names = property(lambda self: getattr(self.inner, "state_names", ()))
    else:
        wrapper.omega_d_prev = property(lambda self: self.inner.omega_d_prev,
                                        lambda self, v: setattr(self.inner, "omega_d_prev", v))


_WRAPPED = [0]


def broken_loop(scenario, where: str, *, seed: int = 0, at: float | None = None, settle_s: float | None = None,
                rel_step: float = 1e-6, lin: Linearization | None = None) -> BrokenLoop:
    """The loop of ``scenario`` broken at ``where``: ``"motor1"`` … ``"motor4"`` (the voltage the controller
    commands) or ``"vision:x"`` … ``"vision:yaw"`` (the camera's measurement the estimator receives); see
    :class:`BrokenLoop`. ``lin``: the closed loop's linearisation, if already taken (checked: A_o + B(I − D)⁻¹C = A)."""
    if where.startswith("motor") and where[5:] in ("1", "2", "3", "4"):
        sc = _motor_wrapper(scenario, "break")
        i = int(where[5:]) - 1
        make = lambda tap: _motor_tap(i, tap)  # noqa: E731
    elif where.startswith("vision:") and where[7:] in VISION_CHANNELS:
        sc = scenario
        c = VISION_CHANNELS.index(where[7:])
        make = lambda tap: _vision_tap(c, tap)  # noqa: E731
    else:
        raise ValueError(f"break: expected motor1 … motor4 or vision:{'|'.join(VISION_CHANNELS)}, got {where!r}")
    pt = operating_point(sc, seed=seed, at=at, settle_s=settle_s)
    x0, names, scales, _ = _start(pt)
    free = [None]

    def untouched(loop):
        free[0] = _Tap()
        make(free[0])(loop)

    base = list(pt.fly(x0, prepare=untouched, outputs=lambda loop: free[0].raw)[1])  # the signal at the point
    if not base:
        raise ValueError(f"analyze: {where} has no sample within the common period; expected a signal of the loop")
    n = len(base)
    tap = [None]

    def broken(w=None):
        def prepare(loop):
            tap[0] = _Tap(base, w)
            make(tap[0])(loop)
        return prepare

    def outputs(loop):
        return list(tap[0].y)

    A_o, C = _jacobian(pt, x0, scales, rel_step, prepare=broken(), outputs=outputs)
    h = rel_step * max(1.0, max(abs(b) for b in base))
    B = np.empty((len(x0), n))
    D = np.empty((n, n))
    for j in range(n):
        w = np.zeros(n)
        w[j] = h
        fp, yp, _, _ = pt.fly(x0, prepare=broken(w), outputs=outputs)
        fm, ym, _, _ = pt.fly(x0, prepare=broken(-w), outputs=outputs)
        B[:, j] = (fp - fm) / (2 * h)
        D[:, j] = (np.asarray(yp) - np.asarray(ym)) / (2 * h)
    T = pt.N * pt.sc.control_dt
    lin = lin if lin is not None else Linearization(A_o + B @ np.linalg.solve(np.eye(n) - D, C), names, scales, x0,
                                                    0.0, T, scenario.name, pt.sc.control_dt, pt.N, pt.at, None, pt)
    return BrokenLoop(where, A_o, B, C, D, T, n, lin, base)


# ------------------------------------------------------------------------------------------------ margins
def frequency_response(bl: BrokenLoop, theta: np.ndarray) -> np.ndarray:
    """L(e^{jθ}) = −(C (e^{jθ} I − A_o)⁻¹ B + D) of a break with one sample per common period (θ in rad per
    common period; the negative-feedback convention: the loop is 1 + L = 0)."""
    if bl.samples != 1:
        raise ValueError(f"analyze: the loop transfer at {bl.where} is periodic ({bl.samples} samples per common "
                         f"period); expected a break sampled once per common period")
    ev, V = np.linalg.eig(bl.A_o)
    cv = (bl.C @ V)[0]
    vb = np.linalg.solve(V, bl.B)[:, 0]
    z = np.exp(1j * np.asarray(theta, dtype=float))
    return -(np.sum(cv[None, :] * vb[None, :] / (z[:, None] - ev[None, :]), axis=1) + bl.D[0, 0])


def _gain_edges(bl: BrokenLoop, k_max: float = 1e3, tol: float = 1e-6) -> tuple[float, float]:
    """The largest gain above 1 and the smallest below 1 that keep the loop stable (bisection on ρ)."""
    if bl.rho(1.0) >= 1.0:
        return math.nan, math.nan

    def edge(lo, hi):  # stable at lo, unstable at hi
        while abs(hi - lo) > tol * max(1.0, abs(lo)):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if bl.rho(mid) < 1.0 else (lo, mid)
        return 0.5 * (lo + hi)

    k = 2.0
    while k <= k_max and bl.rho(k) < 1.0:
        k *= 2.0
    up = edge(k / 2.0, k) if k <= k_max else math.inf
    down = edge(1.0, 0.0) if bl.rho(0.0) >= 1.0 else 0.0
    return up, down


def margins(bl: BrokenLoop, n_freq: int = 4000) -> dict:
    """Loop-at-a-time margins at the break: the gain margins (upper, lower; exact, any schedule) and, for a break
    sampled once per common period, the phase margin (deg) and its crossover ω_c, the delay margin PM/ω_c [s], and
    the symmetric disk margin α with the gain and phase variations it tolerates together (Seiler, Packard &
    Gahinet, "An introduction to disk margins", IEEE Control Systems 40(5), 2020: α = 1/max|S − T|/2 ... written
    α = min_θ 2|1 + L| / |1 − L|)."""
    up, down = _gain_edges(bl)
    out = {"where": bl.where, "gain_upper": up, "gain_lower": down,
           "gain_upper_dB": 20 * math.log10(up) if up > 0 else None,
           "gain_lower_dB": 20 * math.log10(down) if down > 0 else None,
           "phase_margin_deg": None, "crossover_rad_s": None, "delay_margin_s": None, "disk_margin": None,
           "disk_gain": None, "disk_phase_deg": None, "sample_period_s": bl.T,
           "note": None}
    if math.isnan(up):
        out["note"] = "the loop is unstable at gain 1: no margins"
        return out
    if bl.samples != 1:
        out["note"] = (f"{bl.samples} samples per common period: the loop transfer is periodic, so only the gain "
                       f"margins are defined loop at a time (the vision break and link_delay_margin give the rest)")
        return out
    theta = np.concatenate([[0.0], np.logspace(-5, 0, n_freq) * math.pi])
    L = frequency_response(bl, theta)
    mag = np.abs(L)
    # every crossing of |L| = 1, refined by bisection in θ: the phase margin is the smallest distance of ∠L from
    # −180° there, the delay margin the smallest phase lag to −180° over its frequency
    pm, wc, dm = math.inf, None, math.inf
    for i in np.nonzero(np.diff(np.sign(mag - 1.0)))[0]:
        a, b = theta[i], theta[i + 1]
        for _ in range(60):
            mid = 0.5 * (a + b)
            if (abs(frequency_response(bl, [mid])[0]) - 1.0) * (mag[i] - 1.0) > 0:
                a = mid
            else:
                b = mid
        th = 0.5 * (a + b)
        phase = cmath.phase(frequency_response(bl, [th])[0])
        p = math.degrees(abs(math.pi - abs(phase)))
        if p < pm:
            pm, wc = p, th / bl.T
        dm = min(dm, (math.pi + phase) / (th / bl.T))  # the lag that brings ∠L ∈ (−π, π] down to −π: in (0, 2π]
    if wc is not None:
        out["phase_margin_deg"], out["crossover_rad_s"], out["delay_margin_s"] = pm, wc, dm
    alpha = float(np.min(2.0 * np.abs(1.0 + L) / np.maximum(np.abs(1.0 - L), 1e-300)))
    out["disk_margin"] = alpha
    if alpha < 2.0:
        out["disk_gain"] = [(2 - alpha) / (2 + alpha), (2 + alpha) / (2 - alpha)]
    else:
        out["disk_gain"] = [0.0, math.inf]
    out["disk_phase_deg"] = math.degrees(2 * math.atan(alpha / 2))
    return out


def link_delay_margin(scenario, path: str = "motors", *, seed: int = 0, settle_s: float | None = None,
                      at: float | None = None, max_s: float = 0.5) -> dict:
    """The smallest latency of link ``path`` (an unframed link, on the physics step grid) at which the linearised
    loop is unstable: bisection on the spectral radius, the messages in flight as shift states (with ``at``: the
    run flown with that latency, linearised at T)."""
    dt = scenario.physics_dt

    def rho(n):
        links = {**scenario.links, path: {"latency_s": n * dt}}
        try:
            return linearize(dataclasses.replace(scenario, links=links), seed=seed, settle_s=settle_s,
                             at=at).spectral_radius
        except LeftTrim:  # the round-off at the trim grew while the loop settled: unstable with this latency
            return math.inf
        except ValueError as e:  # with this latency the run diverged on its way to --at, or saturates there
            if n > 0 and at is not None and ("the run ended" in str(e) or "saturated" in str(e)):
                return math.inf
            raise

    r0 = rho(0)
    if r0 >= 1.0:
        raise ValueError("analyze: the loop is unstable without a delay; expected a stable loop for a delay margin")
    lo, hi = 0, 1
    while rho(hi) < 1.0:
        lo, hi = hi, 2 * hi
        if hi * dt > max_s:
            return {"path": path, "delay_margin_s": math.inf, "stable_up_to_s": lo * dt}
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if rho(mid) < 1.0 else (lo, mid)
    return {"path": path, "delay_margin_s": hi * dt, "stable_up_to_s": lo * dt, "step_s": dt}


# ------------------------------------------------------------------------------------------------ gain on a motor
def gain_on_motor(scenario, motor: int, gain: float, u_trim: float):
    """``scenario`` with a loop-at-a-time gain on motor ``motor`` (1..4): the voltage the controller commands
    there is applied as u_trim + gain (u − u_trim), the other motors as commanded. The controller is wrapped
    through the controller seam (its protocol, its declared state), so the same loop flies on MuJoCo."""
    i = int(motor) - 1
    if not 0 <= i < 4:
        raise ValueError(f"motor: expected 1..4, got {motor!r}")
    return _motor_wrapper(scenario, f"gain{motor}", (i, lambda u: u_trim + gain * (u - u_trim)))


def trim_command(scenario, seed: int = 0) -> np.ndarray:
    """The four voltages the controller commands at the hover trim (one period of the real loop)."""
    from qsim.closed_loop import ClosedLoop

    sc = trim_scenario(scenario)
    loop = ClosedLoop.at_period_start(sc, seed)
    loop.start()
    loop.step()  # a fresh controller at the plant's trim: no error, no Ω_d to differentiate: the trim command
    loop.step()
    return np.array(loop.series["u_volts"][1], dtype=float)


def gain_margins(scenario, motor: int = 1, *, seed: int = 0, at: float | None = None,
                 settle_s: float | None = None) -> dict:
    """Loop-at-a-time gain margin at motor ``motor``: the largest gain above 1 and the smallest below 1 on its
    voltage for which the linearised loop stays stable (from the broken loop: bisection on the spectral radius of
    A_o + k B (I − kD)⁻¹ C); in dB too."""
    bl = broken_loop(scenario, f"motor{motor}", seed=seed, at=at, settle_s=settle_s)
    if bl.rho(1.0) >= 1.0:
        raise ValueError("analyze: the loop is unstable at gain 1; expected a stable loop for a gain margin")
    up, down = _gain_edges(bl)
    return {"motor": motor, "u_trim_V": float(bl.base[0]), "upper": up, "lower": down,
            "upper_dB": 20 * math.log10(up) if math.isfinite(up) else math.inf,
            "lower_dB": 20 * math.log10(down) if down > 0 else -math.inf}

"""The closed loop: plant → (sensors → estimator) → guidance → controller → motors.

:func:`simulate` runs one :class:`~qsim.scenario.Scenario` and returns a :class:`Result` with time
series in preallocated arrays and a metrics dict. The loop follows EQUATIONS.md §2.5.7: at each
control sample k it reads the plant, forms the controller input, lets the path tracker pick the
target, reads the filter outputs and then advances the filter, runs the controller and holds the
voltages for one control period. A run is fully determined by the scenario and the seed.
"""

from __future__ import annotations

import math
import operator
import time
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import numpy as np

from qsim.control import ControlInput
from qsim.control.fused import ROW_WIDTH, make_fused_step
from qsim.control.loop import controller_series, make_control_step, make_controller
from qsim.estimation.loop import SERIES as PLUGIN_ESTIMATOR_SERIES
from qsim.estimation.loop import PluginEstimation
from qsim.guidance import PathTracker
from qsim.guidance.build import make_guidance
from qsim.links import Link, make_links
from qsim.plant import make_plant
from qsim.scenario import Scenario
from qsim.schema import result_schema

__all__ = ["simulate", "Result", "Recorder", "SERIES", "CRASH_CONTACT_SPEED"]

CRASH_CONTACT_SPEED = 0.5  # m/s: touching the floor faster than this is a crash, not a landing

# name: number of columns
SERIES = {
    "t": 1,
    "position": 3,
    "velocity": 3,
    "rpy": 3,
    "omega_B": 3,
    "rotor_speeds": 4,
    "ref_position": 3,
    "ref_velocity": 3,
    "ref_acceleration": 3,
    "ref_yaw": 1,
    "target": 4,
    "u_volts": 4,
    "omega_d": 4,
    "lift": 1,
    "torques": 3,
    "rpy_d": 3,
    "saturated": 1,
    # estimator (NaN when the loop runs on the true state, --estimator off)
    "est_position": 3,        # ζ̂ [m], K_E (EKF2)
    "est_velocity": 3,        # R_t(η̂) v̂ [m/s], K_E (EKF2)
    "est_rpy": 3,             # η̂ [rad] (EKF1)
    "est_gyro_bias": 3,       # ω̂_s,b [rad/s], K_S (EKF1)
    "est_accel_bias": 3,      # â_s,b [m/s²], K_S (EKF2)
    "gyro_bias": 3,           # true gyro bias [rad/s] (from the IMU model)
    "accel_bias": 3,          # true accelerometer bias [m/s²]
    "ekf1_std": 6,            # √diag Σ of EKF1: η [rad], gyro bias [rad/s]
    "ekf2_std": 9,            # √diag Σ of EKF2: v [m/s] (K_H), accel bias [m/s²], ζ [m]
    "ekf1_innovation": 3,     # y − η̂⁻ at a vision update [rad] (NaN otherwise)
    "ekf2_innovation": 3,     # y − ζ̂⁻ at a vision update [m] (NaN otherwise)
    "ekf1_innovation_std": 3,  # √diag S of EKF1's innovation at a vision update [rad]
    "ekf2_innovation_std": 3,  # √diag S of EKF2's innovation at a vision update [m]
    "ekf1_nis": 1,            # νᵀS⁻¹ν of EKF1 at a vision update (NaN otherwise)
    "ekf2_nis": 1,            # νᵀS⁻¹ν of EKF2 at a vision update (NaN otherwise)
    "vision_fused": 1,        # 1 when a vision sample was fused at this control sample, else 0
    "nees_ekf1": 1,           # eᵀΣ⁻¹e of EKF1 against the truth (expected value 6 when consistent)
    "nees_ekf2": 1,           # eᵀΣ⁻¹e of EKF2 against the truth (expected value 9)
    # aerodynamics beyond eq. (10) (qsim.plant.aero; NaN when every option is off)
    "wind": 3,                # wind velocity at the vehicle [m/s], K_E
    "airspeed": 1,            # ‖ζ̇ − w‖ [m/s]
    "drag_force": 3,          # body drag on the air-relative velocity + rotor drag [N], K_E
    "thrust_change": 1,       # Σ_i (T_i − b Ω_i²) from axial inflow and ground effect [N]
}


@dataclass
class Result:
    """Time series (rows = control samples, the state *before* each sample's command) and metrics."""

    scenario: Scenario
    seed: int
    series: dict[str, np.ndarray]
    metrics: dict
    events: list[tuple[float, str]] = field(default_factory=list)
    schema: dict = field(default_factory=dict)  # name -> qsim.schema.SeriesSpec (unit, frame, description, columns)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.series[key]


class Recorder(Protocol):
    """What :func:`simulate` needs from a recording sink (``viz.recorder.RerunRecorder`` is one).

    The loop calls ``begin`` once with the preallocated series arrays (rows are filled in order),
    ``flush(k0, k1, events)`` whenever ``chunk_rows`` new rows [k0, k1) are final, and ``end`` exactly once,
    also after a crash, an interrupt or an exception (then ``result`` is None and the rows up to the
    last flush are all there is), so a recording is always closed with everything computed.
    """

    chunk_rows: int

    def begin(self, scenario: "Scenario", series: dict[str, np.ndarray], params) -> None: ...

    def flush(self, k0: int, k1: int, events: list[tuple[float, str]]) -> None: ...

    def end(self, result: "Result | None") -> None: ...


def _offsets() -> dict[str, tuple[int, int]]:
    out, c = {}, 0
    for name, width in SERIES.items():
        out[name] = (c, c + width)
        c += width
    return out


# Every series is a column view of one (n, W) block, so a control sample is written with a few row
# assignments instead of one per series (per-assignment cost: docs/performance.md).
COLUMNS = _offsets()
_TRUTH_END = COLUMNS["rotor_speeds"][1]  # t … rotor_speeds
_LOOP_END = COLUMNS["saturated"][1]  # … reference, command
_EST0, _EST1 = COLUMNS["est_position"][0], COLUMNS["accel_bias"][1]  # estimates and true biases
_UPD0, _UPD1 = COLUMNS["ekf1_innovation"][0], COLUMNS["vision_fused"][1]  # vision-update diagnostics
assert list(SERIES)[:17][-1] == "saturated" and COLUMNS["rotor_speeds"][1] == COLUMNS["ref_position"][0]
assert _LOOP_END - _TRUTH_END == ROW_WIDTH  # the fused controller step writes reference … saturated
assert _EST1 - _EST0 == 21 and _UPD1 - _UPD0 == 15  # the layout CascadeEstimator.record writes
_CMD0 = COLUMNS["u_volts"][0]
_AERO0, _AERO1 = COLUMNS["wind"][0], COLUMNS["thrust_change"][1]  # the plant's aero_diag row
# the columns every finished row must have finite, checked in blocks (one numpy call per CHECK_ROWS rows):
# (what, first column, end column); the estimates only when the estimator flies
_FINITE = (("state", 1, _TRUTH_END), ("reference", _TRUTH_END, _CMD0), ("command", _CMD0, _LOOP_END))
_FINITE_EST = ("estimate", _EST0, _EST0 + 15)  # ζ̂, ζ̇̂, η̂, b̂_ω, b̂_a (not the true biases)
COV_RING_ROWS = 1000  # rows of the estimator's covariance ring (10 s at 10 ms), reduced to series when full
CHECK_ROWS = 50  # rows per block check of finiteness and MuJoCo warnings (0.5 s at 10 ms)
# MuJoCo warnings after which it reset the simulation (mj_resetData: the state jumps back to qpos0, time to 0)
_RESET_WARNINGS = ("mjWARN_BADQPOS", "mjWARN_BADQVEL", "mjWARN_BADQACC")


def _check_layout() -> None:
    from qsim.outputs import EST_ROW_COLUMNS, ROW_COLUMNS

    assert sum(SERIES.values()) == ROW_COLUMNS and EST_ROW_COLUMNS == 120  # qsim.outputs' size estimates
    assert COV_RING_ROWS == 1000


_check_layout()


def _alloc(n: int, extra: dict | None = None) -> tuple[np.ndarray, dict[str, np.ndarray], dict]:
    """The run's block, its series (column views) and column ranges: :data:`COLUMNS` and then the ``extra``
    series a block declares (``{name: (width, ...)}``, e.g. a controller's diagnostics)."""
    cols, width = COLUMNS, sum(SERIES.values())
    if extra:
        cols = dict(COLUMNS)
        for name, spec in extra.items():
            if name in cols:
                raise ValueError(f"series: {name!r} is already a series of the result; expected a new name")
            cols[name] = (width, width + spec[0])
            width += spec[0]
    block = np.full((n, width), np.nan)
    return block, {k: (block[:, c0] if c1 - c0 == 1 else block[:, c0:c1]) for k, (c0, c1) in cols.items()}, cols


def simulate(scenario: Scenario, *, seed: int = 0, plant=None, profile: bool = False,
             recorder: Recorder | None = None) -> Result:
    """Run ``scenario``; ``seed`` seeds every random source (sensors, links, the estimator's sampled
    initial error; the true-state loop without links has none).

    ``plant``: optionally a ready plant (otherwise built from the scenario's kind and parameters).
    ``profile``: time each block (plant, sensors (with the sending side of links), estimator (with the
    receiving side), guidance, controller, recorder (with the block checks of finished rows)) and report µs per
    control period in ``metrics["profile_us"]``: each block is wrapped by a timer, the loop is the same.

    The run is built once (plant, controller, path tracker and reference filter, the series block, estimator and
    links, the :class:`Period` schedule, the termination predicates), flown by :func:`_fly`, and reduced to metrics.
    """
    _check_call(scenario, seed, recorder)
    sc, seed = scenario, int(seed)
    sc.check_memory()
    plant_params, ctrl_params = sc.plant_params(), sc.controller_params()
    events: list[tuple[float, str]] = []
    plant, faults, aero_diag = _plant_for(sc, seed, plant, plant_params, events)
    ctrl = make_controller(sc, ctrl_params)
    tracker, filt = make_guidance(sc)
    n = int(round(sc.duration / sc.control_dt))
    extra = controller_series(ctrl) | (PLUGIN_ESTIMATOR_SERIES if sc.estimator and sc.estimator_name != "cascade" else {})
    # long-run mode (series_rate, qsim.series): B is a working block that restarts each time it is full (block row r
    # is sample base + r); by default it holds the whole run
    B, S, cols = _alloc(n if sc.series_rate is None else _working_rows(n), extra)
    schema = result_schema(cols, extra)
    est, links, motor_link = _estimation_for(sc, seed, plant, ctrl_params, len(B), B, S, cols, faults, events)
    long_run = _long_run(sc, n, est, faults, extra) if sc.series_rate is not None else None
    period = Period.of(sc, sensors=est is not None)
    check = _BlockCheck(B, 0 if est is None else getattr(est, "checked_columns", 15), _warning_counters(plant), plant,
                        sc.control_dt, full_command=sc.is_backstepping)
    rows = _Rows(check, recorder, est, S, events, n, long_run, B)
    cost = dict.fromkeys(("plant", "sensors", "estimator", "guidance", "controller", "recorder"), 0.0)
    control = _control_step(sc, filt, ctrl, B, cols, ctrl_params, long_run.row0 if long_run is not None else None)
    blocks = _blocks(plant, est, ctrl, tracker, control, events,
                     _termination(check, sc, getattr(plant, "ground_contact_speed", None)), period.control)
    if profile:  # each block timed by a wrapper; the loop itself is the same
        kinds = _PROFILED_AS if est is not None else {**_PROFILED_AS, "seam": "plant"}  # the true state: a plant read
        blocks = {name: fn and _timed(fn, cost, kinds[name]) for name, fn in blocks.items()}
        rows.end_block = _timed(rows.end_block, cost, "recorder")
    if recorder is not None:
        if hasattr(recorder, "set_schema"):
            recorder.set_schema(schema)
        recorder.begin(sc, S if long_run is None else long_run.kept, plant_params)
    wall0 = time.perf_counter()
    try:  # the plants hold the hover voltage after reset
        k, crash = _fly(period, blocks, rows, plant, motor_link, B, n, (plant_params.hover_voltage,) * 4, aero_diag)
    except BaseException:
        _restore(plant, faults)
        if recorder is not None:
            recorder.end(None)
        raise
    wall = time.perf_counter() - wall0
    _restore(plant, faults)  # the nominal vehicle again, for whoever reuses the plant
    m, crash = rows.finish(k, crash)
    if long_run is None:
        series = {key: arr[:m] for key, arr in S.items()}
    else:  # the kept rows
        series = {key: arr[:long_run.kept_rows(m)] for key, arr in long_run.kept.items()}
    if crash is not None:
        events.append((crash[0], f"crash: {crash[1]}"))
    # every summary metric of the series comes from one reduction of all rows (qsim.series): long-run mode fed it
    # block by block as the run went; by default the whole run is its one block
    reduction = long_run.reduction if long_run is not None else _reduction(sc, est, faults)
    if long_run is None:
        reduction.add(series, 0)
    vision = (est.vision_rate, est.est.vision_updates) if isinstance(est, _Estimation) and est.vision_rate else None
    reduced = reduction.metrics(crash, wall, float(tracker.waypoints[-1, 3]), vision)
    metrics = _run_metrics(sc, reduced, tracker, ctrl, crash, wall, est, motor_link, faults, plant)
    if profile:
        metrics["profile_us"] = _profile_us(cost, wall, m)
    result = Result(sc, seed, series, metrics, events, schema)
    if recorder is not None:
        f0, f1 = (rows.flushed, m) if long_run is None else (long_run.flushed, len(series["t"]))
        if f1 > f0:
            recorder.flush(f0, f1, events)
        recorder.end(result)
    return result


def _working_rows(n: int) -> int:
    from qsim.series import WORKING_ROWS

    return min(n, WORKING_ROWS)


def _reduction(sc: Scenario, est, faults):
    """The accumulators of every series-derived summary metric (:class:`qsim.series.Reduction`) for this run."""
    from qsim.series import Reduction

    kind = None if est is None else ("cascade" if isinstance(est, _Estimation) else "plugin")
    return Reduction(sc, kind, getattr(est, "outages", ()), faults)


def _long_run(sc: Scenario, n: int, est, faults, extra: dict):
    """Long-run mode's reduction and kept series (:mod:`qsim.series`)."""
    from qsim.series import LongRun

    return LongRun(sc, n, _working_rows(n), _reduction(sc, est, faults), _alloc(-(-n // sc.series_every), extra)[1])


def _check_call(scenario, seed, recorder) -> None:
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario: expected a qsim.Scenario, got {type(scenario).__name__} {scenario!r:.80}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed!r}")
    if recorder is not None and not all(hasattr(recorder, a) for a in ("begin", "flush", "end", "chunk_rows")):
        raise TypeError(f"recorder: expected a qsim.sim.Recorder (begin, flush, end, chunk_rows), got {recorder!r:.80}")


def _plant_for(sc: Scenario, seed: int, plant, plant_params, events: list):
    """The run's plant (built, or the given one set to this run's aerodynamics and seed), reset to the initial
    state, wrapped by the plant faults when there are any; (plant, fault config or None, the aerodynamics row)."""
    if plant is None:
        extra = {"model_path": sc.model_path()} if sc.plant == "mujoco" else {}
        aero = sc.aero_settings()
        if aero.active:  # the wind's random stream comes from the run's seed
            extra.update(aero=aero, seed=seed)
        plant = make_plant(sc.plant, plant_params, sc.physics_dt, **extra)
    elif hasattr(plant, "set_aero") and (sc.aero_settings().active or getattr(plant, "aero", None) is not None):
        plant.set_aero(sc.aero_settings(), seed)  # a reused plant (campaign workers): this run's options and seed
    aero_diag = getattr(plant, "aero_diag", None)  # the bare plant's row of wind, airspeed and drag (or None)
    faults = sc.fault_config() if sc.faults else None  # None: the bare plant and sensors (no per-step cost)
    if faults is not None and faults.plant_faults:
        from qsim.faults.plant import FaultyPlant

        plant = FaultyPlant(plant, faults, events, sc.physics_dt)
    plant.reset(position=sc.initial_position, rpy=sc.initial_rpy, velocity=sc.initial_velocity,
                body_rates=sc.initial_body_rates)
    return plant, faults, aero_diag


def _restore(plant, faults) -> None:
    if faults is not None and faults.plant_faults:
        plant.restore()


def _estimation_for(sc: Scenario, seed: int, plant, ctrl_params, n: int, B: np.ndarray, S: dict, cols: dict, faults,
                    events: list):
    """The sensors, links and estimator at the controller seam (None on the true state); (est, the sensor links,
    the motor link or None)."""
    links = make_links(sc.links, seed, sc.physics_dt)
    motor_link = links.pop("motors", None)
    if links and not sc.estimator:
        raise ValueError(f"links: the sensor paths ({', '.join(links)}) need the estimator on (estimator = true)")
    if not sc.estimator:
        return None, links, motor_link
    if sc.estimator_name == "cascade":  # the paper's EKFs on their compiled adapter
        est = _Estimation(sc, seed, plant, ctrl_params, n, B, links, faults, events)
        est.S = S
    else:  # any estimator of qsim.estimation.api
        est = PluginEstimation(sc, seed, plant, ctrl_params, n, B, cols, links, faults, events)
    return est, links, motor_link


def _control_step(sc: Scenario, filt, ctrl, B: np.ndarray, cols: dict, ctrl_params, row0=None):
    """The reference filter's outputs and step and the controller, in one (compiled) call writing the row's
    reference and command columns. ``row0``: the sample of block row 0 (a one-item list; long-run mode)."""
    if sc.is_backstepping:
        return make_fused_step(filt, ctrl, B, COLUMNS["ref_position"][0])
    # any controller (qsim.control.api); one that declares make_fused_step keeps its fast path
    return make_control_step(ctrl, filt, B, COLUMNS["ref_position"][0], cols, sc.control_dt, sc.control_delay_s,
                             ctrl_params, row0)


def _run_metrics(sc: Scenario, reduced: dict, tracker, ctrl, crash, wall: float, est, motor_link, faults,
                 plant) -> dict:
    """The summary: ``reduced`` (the series-derived metrics, :meth:`qsim.series.Reduction.metrics`) in their
    places among what the blocks count."""
    from qsim.faults.metrics import fault_metrics

    metrics = _metrics(sc, reduced, tracker, ctrl, crash, wall)
    metrics.update(est.metrics(reduced) if hasattr(est, "metrics") else _estimator_metrics(reduced, est))
    metrics.update({key: reduced[key] for key in _AERO_KEYS})
    metrics.update(_link_metrics(est, motor_link))
    metrics.update(fault_metrics(reduced, faults, plant, est))
    return metrics


def _profile_us(cost: dict, wall: float, rows: int) -> dict:
    """µs per control period of each profiled block, the total, and what no block accounts for ("other")."""
    periods = max(1, rows)
    us = {key: v / periods * 1e6 for key, v in cost.items()}
    us["total"] = wall / periods * 1e6
    us["other"] = us["total"] - sum(v for key, v in us.items() if key != "total")
    return us


class Period(NamedTuple):
    """One control period's schedule, built once per run (EQUATIONS.md §2.5.7, paper Section 8).

    At the row's time t the plant is read and the sensors sample; with an acquisition window the plant runs on
    with the voltages it holds, the sensors that are faster than control sampling at the ``pre`` offsets, to the
    control instant t + ``control``, where the estimator's output (or the true state) goes to the path tracker
    and the controller; the command goes to the motors (or their link), and the plant runs to t + ``Ts``, the
    sensors sampling at the ``post`` offsets. The position and attitude loops run every ``n_pos`` and ``n_att``
    control samples, the rotor loop every sample."""

    Ts: float
    control: float
    pre: tuple[float, ...]
    post: tuple[float, ...]
    n_pos: int
    n_att: int

    @classmethod
    def of(cls, sc: Scenario, sensors: bool) -> "Period":
        """``sensors``: the sensors fly (the estimator is on), so the sub-period sampling instants exist."""
        Ts, cd = sc.control_dt, sc.control_delay_s
        acq = sc.acquisition_dt or Ts
        offsets = [j * acq for j in range(1, int(round(Ts / acq)))] if sensors else []
        return cls(Ts, cd, tuple(o for o in offsets if o <= cd + 1e-12), tuple(o for o in offsets if o > cd + 1e-12),
                   *sc.loop_periods())


# the block each callable of the loop is profiled as (simulate(profile=True) wraps them; the loop is the same)
_PROFILED_AS = {"observe": "plant", "advance": "plant", "sample": "sensors", "seam": "estimator",
                "guide": "guidance", "control": "controller"}


def _timed(fn, cost: dict, key: str):
    """``fn``, adding its wall time to ``cost[key]`` (profiling wraps blocks; the loop does not know)."""
    clock = time.perf_counter

    def timed(*args):
        c0 = clock()
        out = fn(*args)
        cost[key] += clock() - c0
        return out

    return timed


def _blocks(plant, est, ctrl, tracker, control, events: list, terminated, cd: float) -> dict:
    """The loop's blocks, built once per run, each a plain call:

    - ``observe(t) -> (state, truth row, crash)``: read the plant and apply the termination predicates;
    - ``sample(k, state, t, first)``: the sensors due at t sample (None on the true state);
    - ``seam(k, tc, state) -> ControlInput``: the estimator's output at the control instant (or the true state);
    - ``guide(x, t) -> target``: the path tracker's target selection (62)-(63), its events noted;
    - ``control(x, target, k, run_position, run_attitude) -> u``: reference filter and controller;
    - ``advance(plant, dt, link, u_held, t0) -> u_held``: the plant (and the motor link) over dt."""
    def observe(t):
        s = plant.state
        truth = s.truth()  # position, velocity, rpy, omega_B, rotor speeds
        return s, (t, *truth), terminated(s, truth, t)

    update = tracker.update

    def guide(x, t):
        target = update(x.position_W, x.rpy[2])
        if tracker.event is not None:
            events.append((t, f"waypoint {tracker.event} reached"))
        return target

    if est is not None:
        consume = est.consume

        def seam(k, tc, s):
            return consume(k, tc, getattr(ctrl, "omega_d_prev", None))
    elif cd:  # the true state at the control instant, after the acquisition window
        from_state = ControlInput.from_plant_state

        def seam(k, tc, s):
            return from_state(plant.state)
    else:
        from_state = ControlInput.from_plant_state

        def seam(k, tc, s):
            return from_state(s)

    return {"observe": observe, "sample": est.sample if est is not None else None, "seam": seam, "guide": guide,
            "control": control, "advance": _advance}


class _Rows:
    """The finished rows: checked in blocks of :data:`CHECK_ROWS` (finite values, no MuJoCo warning:
    :class:`_BlockCheck`) before they go to the recorder in its chunks (the estimator's σ and NEES filled first).

    Long-run mode (``long_run``, :class:`qsim.series.LongRun`): the block ``B`` is a working block; when it is full
    its rows are reduced (summary accumulators, kept rows, the recorder) and it starts over: block row r is then
    sample :attr:`base` + r. Row counts here (``k1``, ``checked``, ``flushed``, the verdict's row) are samples."""

    def __init__(self, check: "_BlockCheck", recorder, est, S: dict, events: list, n: int, long_run=None,
                 B: np.ndarray | None = None) -> None:
        self.check, self.recorder, self.est, self.S, self.events, self.n = check, recorder, est, S, events, n
        self.checked = self.flushed = 0  # rows [0, checked) passed the check; [0, flushed) are recorded
        self.chunk = max(1, int(recorder.chunk_rows)) if recorder is not None and long_run is None else n + 1
        self.long_run, self.B, self.base = long_run, B, 0
        self.block_end = long_run.rows if long_run is not None else n + 1  # the sample after the block's last row
        self.due = min(CHECK_ROWS, self.chunk, self.block_end)  # the row count at which end_block is next called

    def end_block(self, k1: int):
        """Rows [0, k1) are done: the verdict on the unchecked ones (None or ``((t, reason), row)``), and the rows
        recorded when a chunk is due (long-run mode: the working block reduced when full). Sets :attr:`due`."""
        b = self.base
        bad = self.check(self.checked - b, k1 - b)
        if bad is not None:  # the verdict names the first bad row of the block: the series ends there
            self.checked = bad[1] + b
            return bad[0], bad[1] + b
        self.checked = k1
        if self.recorder is not None and k1 - self.flushed >= self.chunk:  # never record an unchecked row
            if self.est is not None:
                self.est.fill(self.flushed, k1, self.S)
            self.recorder.flush(self.flushed, k1, self.events)
            self.flushed = k1
        if k1 == self.block_end:  # long-run mode: reduce the working block, then it starts over
            lr = self.long_run
            lr.reduce(self.S, b, k1 - b, self.est, self.recorder, self.events)
            self.base = self.check.base = lr.row0[0] = k1
            self.block_end = k1 + lr.rows
            lr.restart(self.B, self.est)
        self.due = min(self.checked + CHECK_ROWS, self.flushed + self.chunk, self.block_end)
        return None

    def finish(self, k: int, crash):
        """After the loop (row ``k``, ``crash`` or None): check the rows after the last block; (rows, crash)."""
        n, b = self.n, self.base
        done = min(k, n) if crash is not None else n  # complete rows (all before a crash row or an interrupt)
        if done > self.checked:
            bad = self.check(self.checked - b, done - b)
            if bad is not None:
                crash, k = bad[0], bad[1] + b
        m = k + 1 if crash is not None and k < n else n
        if self.long_run is not None:  # the working block's last rows
            self.long_run.reduce(self.S, b, m - b, self.est, None, self.events)
        elif self.est is not None:
            self.est.fill(self.flushed, m, self.S)
        return m, crash


def _fly(p: Period, blocks: dict, rows: _Rows, plant, motor_link: Link | None, B: np.ndarray, n: int, u_held,
         aero_diag) -> tuple[int, tuple | None]:
    """The loop: ``n`` control periods, each the blocks in ``p``'s order. Returns (the last row, the crash
    ``(t, reason)`` or None); Ctrl-C ends it as the crash "interrupted"."""
    observe, sample, seam, guide, control, advance = (blocks[b] for b in
                                                      ("observe", "sample", "seam", "guide", "control", "advance"))
    Ts, cd, pre, post, n_pos, n_att = p
    send = motor_link.send if motor_link is not None else None
    end_block = rows.end_block
    k, crash = 0, None
    base = 0  # block row r is sample base + r (long-run mode moves it on; by default it stays 0)
    try:
        for k in range(n):
            t = k * Ts  # the plant's clock accumulates 1 ms steps; this is the same time without round-off
            r = k - base
            s, truth, crash = observe(t)
            if aero_diag is not None:  # wind, airspeed, aerodynamic forces at this state (from plant.state)
                B[r, _AERO0:_AERO1] = aero_diag
            if crash is not None:
                B[r, 0:_TRUTH_END] = truth
                break
            if sample is not None:
                sample(r, s, t, True)
            off = 0.0
            if cd:
                for o in pre:
                    u_held = advance(plant, o - off, motor_link, u_held, t + off)
                    off = o
                    sample(r, plant.state, t + o, False)
                u_held = advance(plant, cd - off, motor_link, u_held, t + off)
                off = cd
            x = seam(r, t + cd, s)
            u = control(x, guide(x, t), r, k % n_pos == 0, k % n_att == 0)
            B[r, 0:_TRUTH_END] = truth
            if send is None:
                u_held = u
            else:
                send(t + cd, u)
            for o in post:
                u_held = advance(plant, o - off, motor_link, u_held, t + off)
                off = o
                sample(r, plant.state, t + o, False)
            u_held = advance(plant, Ts - off, motor_link, u_held, t + off)
            if k + 1 >= rows.due:
                bad = end_block(k + 1)
                if bad is not None:
                    crash, k = bad
                    break
                base = rows.base
        else:
            k = n
    except KeyboardInterrupt:
        crash = (k * Ts, "interrupted")
    return k, crash


def _termination(check: "_BlockCheck", sc: Scenario, contact):
    """The run's termination predicates on the state at a control sample, built once per run:
    ``terminated(s, truth, t)`` is the crash ``(t, reason)`` of the first that holds, None while none does. In
    order: a non-finite state, a tilt beyond 90°, MuJoCo having reset the simulation (its clock fell behind the
    loop's by more than half a physics step), ground contact faster than :data:`CRASH_CONTACT_SPEED` (``contact``: the
    plant's contact speed, or None). (Rows with a non-finite reference, command or estimate, and MuJoCo warnings,
    are :class:`_BlockCheck`'s.) A closure: a plain function call per sample."""
    cos, isfinite = math.cos, math.isfinite
    # the MuJoCo plant's clock runs with the loop's (to round-off); it falls behind only when MuJoCo reset
    clock_tol = 0.5 * sc.physics_dt if check.warn is not None else math.inf

    def terminated(s, truth, t: float):
        cos_tilt = cos(truth[6]) * cos(truth[7])
        if not isfinite(sum(truth[0:9])):  # NaN and inf propagate through the sum
            return (t, "state is not finite (NaN or inf)")
        if cos_tilt < 0.0:  # tilt beyond 90°
            return (t, f"tilt {math.degrees(math.acos(max(-1.0, cos_tilt))):.0f}° beyond 90°")
        if s.t < t - clock_tol:  # MuJoCo reset the simulation (its clock restarted) in the last period
            return check.reset(t, s.t)
        if contact is not None:
            speed = contact()
            if speed is not None and speed > CRASH_CONTACT_SPEED:
                return (t, f"ground contact at {speed:.2f} m/s")
        return None

    return terminated


def _warning_counters(plant):
    """The MuJoCo plant's warning counters (a live view of ``data.warning.number``), None for other plants."""
    w = getattr(getattr(plant, "data", None), "warning", None)
    num = getattr(w, "number", None)
    return num if isinstance(num, np.ndarray) else None


class _BlockCheck:
    """The verdict on finished rows [k0, k1): None when every state, reference, command (and estimate) value
    is finite and MuJoCo raised no warning, else ``((t, reason), row)`` for the first bad row (the row the
    series ends with). One numpy call per block; the rows are checked before they are flushed to a recorder."""

    def __init__(self, B: np.ndarray, estimator: int, warn, plant, Ts: float, full_command: bool = True) -> None:
        """``estimator``: how many estimate columns from est_position must be finite (15 for the cascade: ζ̂, ζ̇̂,
        η̂, b̂_ω, b̂_a; 9 for an estimator of qsim.estimation.api; 0 on the true state)."""
        self.B, self.warn, self.plant, self.Ts = B, warn, plant, Ts
        # another controller than the paper's need not give Ω_d, f, T, η_d (NaN): only its voltages are checked
        finite = _FINITE if full_command else _FINITE[:2] + (("command", _CMD0, _CMD0 + 4),)
        self.groups = finite + ((("estimate", _EST0, _EST0 + int(estimator)),) if estimator else ())
        self.c1 = _LOOP_END if full_command else _CMD0 + 4
        self.est = estimator
        self.base = 0  # the sample of block row 0 (the loop's long-run mode moves it on)

    def __call__(self, k0: int, k1: int):
        B = self.B
        finite = np.isfinite(B[k0:k1, 1:self.c1]).all()
        if self.est:
            finite = finite and np.isfinite(B[k0:k1, _EST0:_EST0 + self.est]).all()
        bad = None
        if not finite:
            for what, c0, c1 in self.groups:
                rows = np.nonzero(~np.isfinite(B[k0:k1, c0:c1]).all(axis=1))[0]
                if len(rows) and (bad is None or k0 + rows[0] < bad[1]):
                    bad = ((float(B[k0 + rows[0], 0]), f"{what} is not finite (NaN or inf)"), int(k0 + rows[0]))
        if self.warn is not None and self.warn.any():
            w = self._warning(k0, k1)
            if bad is None or w[1] < bad[1]:
                bad = w
        return bad

    def _warning(self, k0: int, k1: int):
        import mujoco

        raised = {mujoco.mjtWarning(i).name: int(c) for i, c in enumerate(self.warn) if c}
        text = ", ".join(f"{name} × {c}" for name, c in raised.items())
        resets = [name for name in raised if name in _RESET_WARNINGS]
        Ts, b = self.Ts, self.base
        K0, K1 = k0 + b, k1 + b  # the samples of block rows k0, k1
        if resets:  # MuJoCo reset the simulation: its clock restarted then (the loop's clock check missed it
            # only when that was the period's first physics step)
            t_reset = min(max(K1 * Ts - float(self.plant.data.time), K0 * Ts), K1 * Ts)
            row = min(K1 - 1, max(K0, int(math.floor(t_reset / Ts + 1e-9)))) - b
            return ((t_reset, self._reset_text(text, t_reset)), row)
        return (((K1 - 1) * Ts, f"MuJoCo warning {text} between t = {K0 * Ts:.2f} and {K1 * Ts:.2f} s"), k1 - 1)

    @staticmethod
    def _reset_text(text: str, t_reset: float) -> str:
        return (f"MuJoCo warning {text or 'none counted'} at t = {t_reset:.3f} s: the simulation went unstable "
                f"(NaN, inf or huge value) and MuJoCo reset it")

    def reset(self, t: float, plant_t: float):
        """The crash of a row whose plant clock (``plant_t``) fell behind the loop's ``t``: MuJoCo reset."""
        import mujoco

        w = self.warn if self.warn is not None else ()
        text = ", ".join(f"{mujoco.mjtWarning(i).name} × {int(c)}" for i, c in enumerate(w) if c)
        return (t - plant_t, self._reset_text(text, t - plant_t))


def _advance(plant, dt: float, link: Link | None, u_held, t0: float):
    """Step the plant by ``dt`` from ``t0``, switching to each motor command the link delivers on the way
    (at its arrival, a physics-step instant). Returns the voltages held at the end."""
    t, t1 = t0, t0 + dt
    if link is not None:
        while True:
            a = link.next_arrival()
            if a is None or a > t1 + 1e-9:
                break
            if a > t + 1e-9:
                plant.step(u_held, a - t)
                t = a
            for item in link.receive(a):
                if item[2] is not None:
                    u_held = item[2]
    if t1 - t > 1e-9:
        plant.step(u_held, t1 - t)
    return u_held


def _link_metrics(est: "_Estimation | None", motor_link: Link | None) -> dict:
    links = dict(est.links) if est is not None else {}
    if motor_link is not None:
        links["motors"] = motor_link
    if not links:  # direct connections everywhere: nothing to count
        return {"links": {}, "link_frames_lost": None, "link_overflow": None, "link_stale_sets": None,
                "link_mixed_sets": None, "imu_held_steps": None}
    per = {name: link.counters() for name, link in links.items()}
    if est is not None:
        for name, held in est.held.items():
            per.setdefault(name, {})["held"] = held
    total = lambda key: sum(c.get(key, 0) for c in per.values())  # noqa: E731
    return {
        "links": per,
        "link_frames_lost": total("lost"),
        "link_overflow": total("overflow"),
        "link_stale_sets": total("stale"),
        "link_mixed_sets": total("mixed"),
        "imu_held_steps": per.get("imu", {}).get("held", 0),
    }


class _Estimation:
    """The sensors and the EKF cascade at the controller seam, with the estimator's per-step series.

    ``step`` samples the sensors (true biases first: the sample at t_k carries the bias b_k), feeds the
    estimator, and returns the controller's input: η̂, R_r⁻¹(η̂) ω̂, ζ̂, R_t(η̂) v̂ and the tachometer's Ω
    (the last sample; before any, the previous Ω_d, or the hover speed at the first step). ``fill``
    computes the covariance diagonals and NEES of finished rows in bulk.
    """

    def __init__(self, sc: Scenario, seed: int, plant, ctrl_params, n: int, block: np.ndarray,
                 links: dict | None = None, faults=None, events: list | None = None) -> None:
        from qsim.sensors import SensorSuite, make_sensor, sensor_rng

        cfgs = sc.sensor_configs()
        suite = SensorSuite([make_sensor(name, c) for name, c in cfgs.items() if c.enabled], seed,
                            base_period_s=sc.acquisition_dt or sc.control_dt)
        suite.bind(plant)
        spike = 0.0
        if faults is not None and faults.sensor_faults:
            from qsim.faults.sensors import install_sensor_faults

            install_sensor_faults(suite, faults, seed, events if events is not None else [])
            spike = faults.vision.latency_spike_s if faults.vision is not None else 0.0
        self.suite = suite
        self.imu = suite.sensors.get("imu")
        vis = cfgs["vision"]
        self.vision_rate = vis.rate_hz if vis.enabled else None
        self.outages = vis.outages if vis.enabled else ()
        from qsim.estimation import CascadeEstimator  # here: a run on the true state needs none of it

        self.est = CascadeEstimator(ctrl_params, sc.estimator_config(), rpy0=sc.initial_rpy,
                                    position0=sc.initial_position, velocity0_W=sc.initial_velocity,
                                    max_latency_s=(vis.latency_s + spike + (links["vision"].config.max_delay(sc.physics_dt)
                                                                    if links and "vision" in links else 0.0))
                                    if vis.enabled else 0.0,
                                    rng=sensor_rng(seed, "estimator"), precision=sc.precision)
        # per row: Σ of EKF1 (36), Σ of EKF2 (81), v̂ (3) in one block (the compiled estimator writes a row
        # in the kernel call that forms its outputs); P1, P2, v_H are views of it. The block is a ring of
        # COV_RING_ROWS rows: every time it is full, fill() reduces its rows to their series (σ, NEES), so a long
        # run does not keep 120 floats per row (346 MB per simulated hour); ring row r is block row base + r.
        R = min(n, COV_RING_ROWS)
        self.H = np.full((R, 120), np.nan)
        self.P1 = self.H[:, 0:36].reshape(R, 6, 6)
        self.P2 = self.H[:, 36:117].reshape(R, 9, 9)
        self.v_H = self.H[:, 117:120]
        assert np.shares_memory(self.P1, self.H) and np.shares_memory(self.P2, self.H)
        self.ring, self.base, self.filled = R, 0, 0
        self.S: dict | None = None  # the run's series (simulate sets it): the ring is reduced into them
        self.Bv = block  # block rows from base on (the compiled record writes its row r of this view)
        self.omega_meas = None
        self.hover = (ctrl_params.hover_speed,) * 4
        self._seen = 0
        self.B = block
        block[:, COLUMNS["vision_fused"][0]] = 0.0
        self.links = dict(links or {})
        self.held = {name: 0 for name in self.links}
        self._senders = {name: link.send for name, link in self.links.items()}
        # receiving side, in the links' order: (path, receive, its route group: 0 imu, 1 vision, 2 tachometer)
        self._routes = [(name, link.receive, _GROUP.get(name)) for name, link in self.links.items()]
        self._direct: list = []
        self._multi = False  # _direct holds samples of more than one poll
        self._nan3 = (math.nan,) * 3
        self._bias = self._nan3 * 2

    def sample(self, k: int, s, t: float, first: bool = False) -> None:
        """The sensors due at t sample the state; their measurements go into their links (or straight on,
        collected until the next control instant). ``first``: t is the row's time (record the true biases)."""
        imu = self.imu
        if first:  # the biases the row's IMU sample carries
            self._bias = imu.biases if imu is not None else self._nan3 * 2
        ms = self.suite.poll(s, t)
        if self.links:
            direct = self._direct
            senders = self._senders
            for m in ms:
                tm, t_av, name, vals, _ = m
                send = senders.get(name)
                if send is None:
                    direct.append(m)
                else:
                    send(t_av, vals, tm, name)
        elif self._direct:
            self._direct.extend(ms)
            self._multi = True
        else:
            self._direct = ms

    def consume(self, k: int, tc: float, omega_d_prev) -> ControlInput:
        """At the control instant ``tc``: what has arrived goes to the estimator; returns the controller input."""
        est = self.est
        ms = self._direct
        self._direct = []
        if self.links:
            self._route_links(ms, tc)
        else:
            if self._multi:  # samples of several polls (one poll's are already in route order: imu, vision, ...)
                ms.sort(key=_ROUTE_ORDER)
                self._multi = False
            for m in ms:  # validated (suite or above); route without re-checking
                name, v = m.name, m.values
                if name == "imu":
                    est.imu_values(m.t_measured, v)
                elif name == "vision":
                    est.vision_values(m.t_measured, v)
                elif name == "tachometer":
                    self.omega_meas = v
        om = self.omega_meas or omega_d_prev or self.hover
        r = k - self.base
        if r == self.ring:  # the covariance ring is full: reduce it to its series, start over
            self._drain(k)
            r = 0
        # outputs, this row's estimates, covariances and update diagnostics: one kernel call
        fused = est.vision_updates != self._seen
        self._seen = est.vision_updates
        o = est.record(self.Bv, r, _EST0, self._bias, self.H, fused, _UPD0)
        return _new_tuple(ControlInput, (o[0:3], o[3:6], o[6:9], o[9:12], om))  # ControlInput(...), cheaper

    def _route_links(self, ms: list, tc: float) -> None:
        """What has arrived by ``tc`` (links) and the samples of the paths without a link (``ms``) go to the
        estimator in route order: the IMU samples in time order, then vision in time order; the last
        tachometer sample in time order is the one the controller gets (the order a stable sort by
        ``_ROUTE_ORDER`` of them all gives)."""
        est = self.est
        groups = imus, viss, tachs = [], [], []  # items as links deliver them: (t_available, t_measured, values, name)
        for m in ms:
            gi = _GROUP.get(m.name)
            if gi is not None:
                groups[gi].append((m.t_available, m.t_measured, m.values, m.name))
        isf = math.isfinite
        for name, receive, gi in self._routes:
            fresh = False
            for item in receive(tc):
                vals = item[2]
                if vals is None:
                    continue
                if isf(sum(vals)) or all(isf(v) for v in vals):
                    if gi is not None:
                        groups[gi].append(item)
                    fresh = True
                else:  # a finite value beyond float32's range arrives as inf: never fused
                    self.suite.rejected[name] += 1
            if not fresh:
                self.held[name] += 1
        if len(imus) > 1:
            imus.sort(key=_T_MEASURED)
        for _, tm, v, _ in imus:
            est.imu_values(tm, v)
        if viss:
            if len(viss) > 1:
                viss.sort(key=_T_MEASURED)
            for _, tm, v, _ in viss:
                est.vision_values(tm, v)
        if tachs:
            if len(tachs) > 1:
                tachs.sort(key=_T_MEASURED)
            self.omega_meas = tachs[-1][2]

    def rewind(self) -> None:
        """Long-run mode: the (refilled with NaN) working block starts over at row 0."""
        self.B[:, COLUMNS["vision_fused"][0]] = 0.0
        self.H[:] = np.nan
        self.base = self.filled = 0
        self.Bv = self.B

    def _drain(self, k: int) -> None:
        """Rows [base, k) are done: reduce them to their series, then the ring holds rows from k on."""
        self.fill(self.filled, k, self.S)
        self.H[:] = np.nan  # a row never written (a crash row) stays NaN, as in a block of its own
        self.base = k
        self.Bv = self.B[k:]

    def fill(self, k0: int, k1: int, S: dict) -> None:
        """Covariance diagonals and NEES of rows [k0, k1) (vectorised; rows already reduced are skipped)."""
        k0 = max(k0, self.filled)
        if k1 <= k0:
            return
        if k1 - self.base > self.ring:  # a crash row just past a full ring: reduce the ring first
            end = self.base + self.ring
            self.fill(k0, end, S)
            self._drain(end)
            return self.fill(end, k1, S)
        assert k0 >= self.base, (k0, k1, self.base)
        self.filled = k1
        b = self.base
        P1, P2 = self.P1[k0 - b:k1 - b], self.P2[k0 - b:k1 - b]
        S["ekf1_std"][k0:k1] = np.sqrt(np.diagonal(P1, axis1=1, axis2=2))
        S["ekf2_std"][k0:k1] = np.sqrt(np.diagonal(P2, axis1=1, axis2=2))
        e_att = _attitude_error(S["est_rpy"][k0:k1], S["rpy"][k0:k1])
        e1 = np.concatenate([e_att, S["est_gyro_bias"][k0:k1] - S["gyro_bias"][k0:k1]], axis=1)
        v_H = np.einsum("nji,nj->ni", _R_t_batch(S["rpy"][k0:k1]), S["velocity"][k0:k1])  # R_tᵀ ζ̇
        e2 = np.concatenate([self.v_H[k0 - b:k1 - b] - v_H, S["est_accel_bias"][k0:k1] - S["accel_bias"][k0:k1],
                             S["est_position"][k0:k1] - S["position"][k0:k1]], axis=1)
        S["nees_ekf1"][k0:k1] = _nees(P1, e1)
        S["nees_ekf2"][k0:k1] = _nees(P2, e2)


_GROUP = {"imu": 0, "vision": 1, "tachometer": 2}  # route order; _Estimation._route_links's groups
_T_MEASURED = operator.itemgetter(1)
_new_tuple = tuple.__new__


def _ROUTE_ORDER(m) -> tuple:
    """IMU samples first (in time order), then vision, then the rest: the estimator predicts before it corrects."""
    return (_GROUP.get(m.name, 2), m.t_measured)


def _attitude_error(est: np.ndarray, true: np.ndarray) -> np.ndarray:
    """η̂ − η per row (n, 3), the yaw difference wrapped into [−π, π)."""
    e = est - true
    e[:, 2] = np.mod(e[:, 2] + np.pi, 2 * np.pi) - np.pi
    return e


def _nees(P: np.ndarray, e: np.ndarray) -> np.ndarray:
    ok = np.all(np.isfinite(e), axis=1)
    out = np.full(len(e), np.nan)
    if ok.any():
        out[ok] = np.einsum("ni,ni->n", e[ok], np.linalg.solve(P[ok], e[ok][..., None])[..., 0])
    return out


def _R_t_batch(rpy: np.ndarray) -> np.ndarray:
    """R_t (eq. (1)) for each row of ``rpy`` (n, 3) → (n, 3, 3)."""
    cf, sf = np.cos(rpy[:, 0]), np.sin(rpy[:, 0])
    ct, st = np.cos(rpy[:, 1]), np.sin(rpy[:, 1])
    cp, sp = np.cos(rpy[:, 2]), np.sin(rpy[:, 2])
    return np.stack([
        np.stack([ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp], axis=1),
        np.stack([ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp], axis=1),
        np.stack([-st, sf * ct, cf * ct], axis=1),
    ], axis=1)


_AERO_KEYS = ("max_wind_speed_mps", "max_airspeed_mps", "max_drag_force_N", "max_thrust_change_N")


def _estimator_metrics(reduced: dict, est: "_Estimation | None") -> dict:
    """The cascade's fields: the series-derived ones from ``reduced``, the counts from the estimator."""
    keys = ("est_position_rms_m", "est_velocity_rms_mps", "est_attitude_rms_rad", "gyro_bias_error_radps",
            "accel_bias_error_mps2", "nees_mean_ekf1", "nees_mean_ekf2", "nis_mean_ekf1", "nis_mean_ekf2",
            "vision_dropout_s", "dropout_recovery_s", "rejected_measurements", "late_vision_replayed_steps",
            "imu_samples_used")
    if est is None:
        return dict.fromkeys(keys)
    ce = est.est
    out = {key: reduced[key] for key in keys[:11]}
    out.update({
        "rejected_measurements": int(sum(est.suite.rejected.values()) + sum(ce.rejected.values()) + ce.stale),
        "late_vision_replayed_steps": int(ce.replayed_steps),
        "imu_samples_used": int(ce.imu_samples),
    })
    return out


def _metrics(sc: Scenario, reduced: dict, tracker: PathTracker, ctrl, crash, wall: float) -> dict:
    """The tracking fields: the series-derived ones from ``reduced``, the counts from the tracker and controller."""
    r = reduced
    return {
        "position_rms_m": r["position_rms_m"],
        "position_max_m": r["position_max_m"],
        "position_max_axis_m": r["position_max_axis_m"],
        "yaw_rms_rad": r["yaw_rms_rad"],
        "final_position_error_m": r["final_position_error_m"],
        "final_yaw_error_rad": r["final_yaw_error_rad"],
        "settling_time_s": r["settling_time_s"],
        "waypoints_reached": int(tracker.reached),
        "waypoints_total": len(sc.waypoints),
        "max_tilt_rad": r["max_tilt_rad"],
        "saturation_fraction": r["saturation_fraction"],
        "tilt_limited_count": int(getattr(ctrl, "tilt_limited_count", 0)),
        "lift_clamped_count": int(getattr(ctrl, "lift_clamped_count", 0)),
        "crashed": crash is not None and crash[1] != "interrupted",
        "tracking_failed": r["tracking_failed"],
        "crash_reason": None if crash is None else crash[1],
        "crash_time_s": None if crash is None else float(crash[0]),
        "rotor_speed_range_radps": r["rotor_speed_range_radps"],
        "voltage_range_V": r["voltage_range_V"],
        "sim_time_s": r["sim_time_s"],
        "wall_time_s": wall,
        "real_time_factor": r["real_time_factor"],
    }

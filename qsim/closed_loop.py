"""The closed loop: plant → (sensors → estimator) → guidance → controller → motors, one control period at a time.

:class:`ClosedLoop` builds every block of a :class:`~qsim.scenario.Scenario` once and flies it one control period
per :meth:`ClosedLoop.step`; :func:`qsim.simulate` is a ClosedLoop stepped to the end. The period follows the
paper's loop (docs/equations.md §2.5.7, the order of operations): at each control sample k it reads the plant, lets the sensors
sample, forms the controller input (the estimator's output, or the true state), lets the path tracker pick the
target, runs the reference and the controller and holds the voltages for one control period. A run is fully
determined by the scenario and the seed.

Between two calls of :meth:`~ClosedLoop.step` the loop rests at a **control instant**: the plant has been read, the
sensors have sampled and :attr:`~ClosedLoop.estimate` is what the controller will fly on; ``step()`` runs the
controller on it, advances the plant over the period and stops at the next control instant. The recorder, the
profiler, the crash and divergence checks and the long-run reduction are sinks of the rows (:mod:`qsim.checks`,
:mod:`qsim.series`) or wrappers of the blocks; the loop names no block.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from qsim.checks import BlockCheck, Rows, termination
from qsim.control import ControlInput
from qsim.control.api import Capabilities
from qsim.control.loop import controller_series, make_control_step, make_controller
from qsim.errors import PluginFailure
from qsim.guidance.build import make_guidance
from qsim.links import Link, make_links
from qsim.metrics import profile_us, run_metrics
from qsim.plant import make_plant
from qsim.plant.base import Capabilities as PlantCapabilities
from qsim.result import COLUMNS, Recorder, Result, alloc
from qsim.scenario import Scenario
from qsim.schema import result_schema

__all__ = ["ClosedLoop", "Period"]

_TRUTH_END = COLUMNS["rotor_speeds"][1]  # t … rotor_speeds
assert COLUMNS["t"][0] == 0 and _TRUTH_END == 17  # the state columns MujocoPlant.read_row writes
_AERO0, _AERO1 = COLUMNS["wind"][0], COLUMNS["thrust_change"][1]  # the plant's aero_diag row

# the block each callable of the loop is profiled as (profile=True wraps them; the loop is the same)
_PROFILED_AS = {"observe": "plant", "advance": "plant", "sample": "sensors", "seam": "estimator",
                "guide": "guidance", "control": "controller"}


class Period(NamedTuple):
    """One control period's schedule, built once per run (docs/equations.md §2.5.7, paper Section 8).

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


class ClosedLoop:
    """One run of ``scenario``, steppable one control period at a time.

    ``seed`` seeds every random source (sensors, links, the estimator's sampled initial error, the wind; the
    true-state loop without links has none); ``plant``: optionally a ready plant (otherwise built from the
    scenario's kind and parameters, once: :meth:`reset` reuses it); ``recorder``: a :class:`~qsim.result.Recorder`
    sink (rows go to it in checked chunks, and it is closed exactly once per run, also after a crash, an
    interrupt or an exception); ``profile``: time each block and report µs per control period in
    ``metrics["profile_us"]`` (each block is wrapped by a timer; the loop is the same).

    After construction (or :meth:`reset`) the loop is at the first control instant: :attr:`t` = 0,
    :attr:`state` the true initial state, :attr:`estimate` the controller's input. :meth:`step` flies one period
    and returns False once the run has ended (its duration reached, a crash, an interrupt); :attr:`done` says the
    same. :meth:`result` is the :class:`~qsim.result.Result` of what has flown so far (the full result, with the
    recording closed, once :attr:`done`).

    Attributes besides those: :attr:`k` (the control sample the loop rests at), :attr:`n` (the run's samples),
    :attr:`controller`, :attr:`tracker`, :attr:`reference`, :attr:`plant` (the blocks), :attr:`series` (the live
    series: rows [0, k) are written), :attr:`events`.
    """

    def __init__(self, scenario: Scenario, seed: int = 0, plant=None, recorder: Recorder | None = None, *,
                 profile: bool = False, start: bool = True) -> None:
        _check_call(scenario, seed, recorder)
        scenario.check_memory()
        self.scenario = scenario
        self._given_plant = plant
        self._bare = None  # the plant built by the first reset (reused by later ones)
        self._recorder = recorder
        self._profile = bool(profile)
        self._result: Result | None = None
        self._open = False  # a run is under way (its recorder open, its faults installed)
        self._defer = not start  # start=False: built, not yet at its first control instant (see start())
        self.reset(seed)

    # ------------------------------------------------------------------------------------------------ build
    def reset(self, seed: int | None = None) -> "ClosedLoop":
        """Start the run again (with ``seed``, or the last one) from the scenario's initial state: every block
        rebuilt except the plant, which is reset; the loop then rests at the first control instant."""
        if seed is not None:
            _check_call(self.scenario, seed, None)
            self.seed = int(seed)
        if self._open:  # a run still under way: close its recording with what it computed
            self._close(None)
        sc, seed = self.scenario, self.seed
        self._result = None
        plant_params, ctrl_params = sc.plant_params(), sc.controller_params()
        self.events = events = []
        given = self._given_plant if self._given_plant is not None else self._bare
        plant, faults, aero_diag = _plant_for(sc, seed, given, plant_params, events)
        if self._given_plant is None and self._bare is None:
            self._bare = plant._p if faults is not None and faults.plant_faults else plant
        self.plant, self._faults, self._aero_diag = plant, faults, aero_diag
        self.controller = ctrl = make_controller(sc, ctrl_params)
        caps = Capabilities.of(ctrl)  # what it declares beyond step, read once
        self.tracker, self.reference = tracker, filt = make_guidance(sc)
        n = self.n = int(round(sc.duration / sc.control_dt))
        est_cls = _estimation_class(sc)
        extra = controller_series(caps) | (est_cls.series if est_cls is not None else {})
        # long-run mode (series_rate, qsim.series): B is a working block that restarts each time it is full (block
        # row r is sample base + r); by default it holds the whole run
        B, S, cols = alloc(n if sc.series_rate is None else _working_rows(n), extra)
        self._B, self._S, self.schema = B, S, result_schema(cols, extra)
        links = make_links(sc.links, seed, sc.physics_dt)
        motor_link = links.pop("motors", None)
        if links and est_cls is None:
            raise ValueError(f"links: the sensor paths ({', '.join(links)}) need the estimator on (estimator = true)")
        est = None if est_cls is None else est_cls(sc, seed, plant, ctrl_params, len(B), B, S, cols, links, faults,
                                                   events)
        self.estimation, self._motor_link = est, motor_link
        long_run = _long_run(sc, n, est, faults, extra) if sc.series_rate is not None else None
        self._long_run = long_run
        period = self._period = Period.of(sc, sensors=est is not None)
        pcaps = PlantCapabilities.of(plant)
        check = BlockCheck(B, 0 if est is None else est.checked_columns, pcaps.warnings, plant,
                           sc.control_dt, full_command=caps.full_command)
        self._rows = rows = Rows(check, self._recorder, est, S, events, n, long_run, B)
        self._cost = cost = dict.fromkeys(("plant", "sensors", "estimator", "guidance", "controller", "recorder"), 0.0)
        control = make_control_step(ctrl, filt, B, COLUMNS["ref_position"][0], cols, sc.control_dt,
                                    sc.control_delay_s, ctrl_params, long_run.row0 if long_run is not None else None, caps)
        terminated = termination(check, sc, pcaps.ground_contact_speed)
        blocks = _blocks(plant, est, ctrl if caps.omega_d_prev else None, tracker, control, events, terminated,
                         period.control, B)
        # the true-state loop of the built-in blocks: whole periods in one compiled call (qsim._fly); profiling
        # times the blocks one by one, so it flies them one by one
        self._fast = None if self._profile else _fast_path(plant, est, motor_link, period, control, tracker,
                                                           terminated, B, events, bool(caps.omega_d_prev))
        if self._profile:  # each block timed by a wrapper; the loop itself is the same
            kinds = _PROFILED_AS if est is not None else {**_PROFILED_AS, "seam": "plant"}  # the true state: a read
            blocks = {name: fn and _timed(fn, cost, kinds[name]) for name, fn in blocks.items()}
            rows.end_block = _timed(rows.end_block, cost, "recorder")
        self._blocks = blocks
        self._open = True
        rec = self._recorder
        if rec is not None:
            if hasattr(rec, "set_schema"):
                rec.set_schema(self.schema)
            rec.begin(sc, S if long_run is None else long_run.kept, plant_params)
        # the loop's own state: the sample it rests at, the block row of sample 0 of the working block, the voltages
        # the motors hold (the plants hold the hover voltage after reset), the controller input of this instant
        self.k, self._base, self._crash = 0, 0, None
        self.failure: PluginFailure | None = None  # the plugin failure that ended the run, if one did
        self._u_held = (plant_params.hover_voltage,) * 4
        self._x = None
        self._off = 0.0
        self._wall = 0.0
        self.done = False
        if not self._defer:
            self._fly(0, start=True)
        return self

    @classmethod
    def at_period_start(cls, scenario: Scenario, seed: int = 0, plant=None) -> "ClosedLoop":
        """A loop built but not yet at its first control instant: sample 0's plant has not been read, so its
        blocks' states (the plant's, the controller's) may be set first; :meth:`start` then brings it to the
        control instant. The linearisation (:mod:`qsim.analysis`) sets its perturbed states this way."""
        return cls(scenario, seed, plant, start=False)

    def start(self) -> "ClosedLoop":
        """Bring a loop built by :meth:`at_period_start` to its first control instant (read the plant, sample,
        the controller's input)."""
        if self._defer:
            self._defer = False
            self._fly(0, start=True)
        return self

    # ------------------------------------------------------------------------------------------------ the loop
    def step(self) -> bool:
        """Fly one control period: the controller on :attr:`estimate`, the plant over the period, the next
        control instant. Returns False once the run has ended (then :attr:`done`); Ctrl-C ends it as the crash
        "interrupted"; any other exception closes the run (its recording with what was computed) and is raised."""
        if self.done:
            return False
        self.start()
        self._fly(1)
        return not self.done

    def run(self) -> Result:
        """Fly to the end (the same periods as :meth:`step` in a row); the :class:`~qsim.result.Result` (what
        :func:`qsim.simulate` returns)."""
        self.start()  # a loop built with start=False, or stopped by fly_to: first its control instant
        if not self.done:
            self._fly(self.n - self.k)
        return self.result()

    def fly_to(self, k: int) -> "ClosedLoop":
        """Fly to the start of control period ``k`` and stop there, before its control instant: the plant is at
        t_k but not yet read, so the blocks' states (the plant's, the controller's, the estimator's, the links')
        may be set before :meth:`start` brings the loop to that instant (what :meth:`at_period_start` is at
        k = 0). The linearisation (:mod:`qsim.analysis`) cuts the loop here. Raises ValueError when the run
        ends first (its duration, a crash)."""
        k = int(k)
        if k < self.k or (k == self.k and not self._defer and k > 0):
            raise ValueError(f"fly_to: expected a period at or after the loop's next one ({self.k + (not self._defer)}), "
                             f"got {k}")
        if k > self.k:
            self.start()
            if not self.done:
                self._fly(k - self.k, cut=True)
        if self.done or self.k != k:
            raise ValueError(f"fly_to: the run ended at t = {self.t:g} s ({self._crash[1] if self._crash else 'its duration'}) "
                             f"before period {k}")
        return self

    @property
    def motor_link(self) -> Link | None:
        """The controller → motor drivers link (None: the voltages go straight to the motors)."""
        return self._motor_link

    @property
    def held_voltages(self) -> tuple:
        """The voltages the motors hold now (with a motor link, the last command delivered: a state of the loop
        between control instants)."""
        return tuple(self._u_held)

    @held_voltages.setter
    def held_voltages(self, u) -> None:
        self._u_held = tuple(float(v) for v in u)

    def _fly(self, periods: int, start: bool = False, cut: bool = False) -> None:
        """The loop: ``periods`` control periods from the control instant of row k, each ending at the next
        control instant (``start``: only bring row k to its control instant, as :meth:`reset` does).

        A period's rest (from row k's control instant): guidance and controller on the input x, the command held
        (or sent to the motor link), the plant to the period's end (sensors sampling on the way), the finished
        rows' checks. Row k + 1 to its control instant: read the plant (a crash ends the run here), the sensors
        sample, the plant runs through the acquisition window, the estimator's output (or the true state) is the
        next input. The loop's state lives on the instance between calls and in locals within one."""
        b = self._blocks
        observe, sample, seam, guide, control, advance = (b["observe"], b["sample"], b["seam"], b["guide"],
                                                          b["control"], b["advance"])
        Ts, cd, pre, post, n_pos, n_att = self._period
        B, plant, motor_link, rows, n, aero_diag = self._B, self.plant, self._motor_link, self._rows, self.n, \
            self._aero_diag
        send = motor_link.send if motor_link is not None else None
        end_block = rows.end_block
        k, base, u_held, off, x = self.k, self._base, self._u_held, self._off, self._x
        fast = self._fast if not cut else None
        PERIOD = fast.PERIOD if fast is not None else None
        crash = None
        wall0 = time.perf_counter()
        try:
            while True:
                read = None  # row k's (state, crash) when the compiled call has read it
                if not start:  # the rest of row k's period
                    status = None
                    if fast is not None:  # periods to the next finished-rows check (or row read) in one compiled call
                        k1, status, u_held = fast(k, min(rows.due, n, k + periods), base, x, u_held)
                        if status == PERIOD:  # it stopped at row k1's control instant: its period is the blocks'
                            if k1 != k:
                                periods -= k1 - k
                                k, x, off = k1, fast.input(), cd
                        elif status:  # it stopped at row k1, read and written (a predicate holds, or the sensors
                            periods -= k1 - k  # sample it): on to its control instant below
                            k = k1
                            read = fast.state(status, k * Ts)
                        else:
                            periods -= k1 - 1 - k
                            k = k1 - 1  # period k1 - 1 ends below as every period does
                    if fast is None or status == PERIOD:
                        t, r = k * Ts, k - base
                        u = control(x, guide(x, t), r, k % n_pos == 0, k % n_att == 0)
                        if send is None:
                            u_held = u
                        else:
                            send(t + cd, u)
                        for o in post:
                            u_held = advance(plant, o - off, motor_link, u_held, t + off)
                            off = o
                            sample(r, plant.state, t + o, False)
                        u_held = advance(plant, Ts - off, motor_link, u_held, t + off)
                    if read is None:
                        if k + 1 >= rows.due:
                            bad = end_block(k + 1)
                            if bad is not None:
                                crash, k = bad
                                break
                            base = rows.base
                        k += 1
                        periods -= 1
                        if k >= n:
                            break
                        if cut and periods <= 0:  # fly_to: stop at the period's start, before its control instant
                            self._defer = True
                            break
                start = False
                # row k to its control instant
                t = k * Ts  # the plant's clock accumulates 1 ms steps; this is the same time without round-off
                r = k - base
                s, crash = observe(t, r) if read is None else read  # row r's state columns are written
                if aero_diag is not None:  # wind, airspeed, aerodynamic forces at this state (from plant.state)
                    B[r, _AERO0:_AERO1] = aero_diag
                if crash is not None:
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
                if periods <= 0:
                    break
        except KeyboardInterrupt:
            crash = (k * Ts, "interrupted")
        except PluginFailure as e:  # a plugin raised or returned what its protocol does not allow: the verdict
            crash, self.failure = (k * Ts, e.reason), e  # the row's state (observed before the plugin ran) ends the series
        except BaseException:
            self._wall += time.perf_counter() - wall0
            self._close(None)
            raise
        self._wall += time.perf_counter() - wall0
        self.k, self._base, self._u_held, self._off, self._x = k, base, u_held, off, x
        if crash is not None or k >= n:
            self._crash, self.done = crash, True
            if crash is not None:
                self._x = None

    # ------------------------------------------------------------------------------------------------ views
    @property
    def t(self) -> float:
        """The time of the control sample the loop rests at [s] (its control instant is ``t + control_delay_s``)."""
        return self.k * self._period.Ts

    @property
    def state(self):
        """The plant's true state now (:class:`~qsim.plant.PlantState`)."""
        return self.plant.state

    @property
    def estimate(self) -> ControlInput | None:
        """What the controller flies on at this control instant: the estimator's output (or the true state);
        None once the run has ended at a crash row."""
        return self._x

    @property
    def series(self) -> dict[str, np.ndarray]:
        """The run's live series (column views of its block): rows [0, :attr:`k`) are written."""
        return self._S

    @property
    def crash(self) -> tuple[float, str] | None:
        """``(t, reason)`` of the run's end by a crash or an interrupt so far, else None."""
        return self._crash

    # ------------------------------------------------------------------------------------------------ result
    def result(self) -> Result:
        """The :class:`~qsim.result.Result` of what has flown: once :attr:`done`, the run's full result (the
        rows after the last block checked, the recording flushed and closed, computed once); before, the rows
        [0, :attr:`k`) with their metrics (the run goes on; not in long-run mode, whose reduction is its own)."""
        if self._result is not None:
            return self._result
        if not self.done:
            return self._partial()
        return self._finish()

    def _finish(self) -> Result:
        rows, long_run = self._rows, self._long_run
        _restore(self.plant, self._faults)  # the nominal vehicle again, for whoever reuses the plant
        k = self.k if self._crash is not None else self.n
        m, crash = rows.finish(k, self._crash)
        self._crash = crash
        if long_run is None:
            series = {key: arr[:m] for key, arr in self._S.items()}
        else:  # the kept rows
            series = {key: arr[:long_run.kept_rows(m)] for key, arr in long_run.kept.items()}
        events = self.events
        if crash is not None:
            events.append((crash[0], f"crash: {crash[1]}"))
        # every summary metric of the series comes from one reduction of all rows (qsim.series): long-run mode fed
        # it block by block as the run went; by default the whole run is its one block
        metrics = self._metrics(series, crash, long_run.reduction if long_run is not None else None)
        if self._profile:
            metrics["profile_us"] = profile_us(self._cost, self._wall, m)
        result = Result(self.scenario, self.seed, series, metrics, events, self.schema,
                        self.failure.cause if self.failure is not None else None)
        self._result = result
        self._open = False
        rec = self._recorder
        if rec is not None:
            f0, f1 = (rows.flushed, m) if long_run is None else (long_run.flushed, len(series["t"]))
            if f1 > f0:
                rec.flush(f0, f1, events)
            rec.end(result)
        return result

    def _partial(self) -> Result:
        """Rows [0, k) so far, reduced afresh (the run is not touched)."""
        est = self.estimation
        if self._long_run is not None:
            raise ValueError("result: a run in long-run mode (series_rate) has its result once it is done; "
                             "step it to the end first")
        m = self.k
        if est is not None:
            est.fill(self._rows.flushed, m, self._S)
        series = {key: arr[:m] for key, arr in self._S.items()}
        metrics = self._metrics(series, None)
        return Result(self.scenario, self.seed, {key: a.copy() for key, a in series.items()}, metrics, list(self.events),
                      self.schema)

    def _metrics(self, series: dict, crash, reduction=None) -> dict:
        """The summary of ``series``: the series-derived metrics from ``reduction`` (long-run mode fed it block by
        block as the run went; None: the rows given are reduced as one block) among what the blocks count."""
        est = self.estimation
        if reduction is None:
            reduction = _reduction(self.scenario, est, self._faults)
            reduction.add(series, 0)
        vision = est.vision_stats() if est is not None else None
        reduced = reduction.metrics(crash, self._wall, float(self.tracker.waypoints[-1, 3]), vision)
        return run_metrics(self.scenario, reduced, self.tracker, self.controller, crash, self._wall, est,
                           self._motor_link, self._faults, self.plant)

    def _close(self, result) -> None:
        """An aborted run: the nominal plant again, the recording closed with what it holds."""
        if not self._open:
            return
        self._open = False
        _restore(self.plant, self._faults)
        if self._recorder is not None:
            self._recorder.end(result)

    def interrupt(self) -> None:
        """End the run at the sample it rests at, as the crash "interrupted" (what Ctrl-C inside a step does)."""
        if not self.done:
            self._crash = (self.k * self._period.Ts, "interrupted")
            self.done = True

    def close(self) -> None:
        """End the run here: a run still under way has its recording closed (as after an interrupt)."""
        self._close(None)


# ---------------------------------------------------------------------------------------------------- builders
def _check_call(scenario, seed, recorder) -> None:
    if not isinstance(scenario, Scenario):
        raise TypeError(f"scenario: expected a qsim.Scenario, got {type(scenario).__name__} {scenario!r:.80}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed: expected a non-negative integer, got {seed!r}")
    if recorder is not None and not all(hasattr(recorder, a) for a in ("begin", "flush", "end", "chunk_rows")):
        raise TypeError(f"recorder: expected a qsim.Recorder (begin, flush, end, chunk_rows), got {recorder!r:.80}")


def _working_rows(n: int) -> int:
    from qsim.series import WORKING_ROWS

    return min(n, WORKING_ROWS)


def _reduction(sc: Scenario, est, faults):
    """The accumulators of every series-derived summary metric (:class:`qsim.series.Reduction`) for this run."""
    from qsim.series import Reduction

    return Reduction(sc, None if est is None else est.reduction_kind, () if est is None else est.outages, faults)


def _long_run(sc: Scenario, n: int, est, faults, extra: dict):
    """Long-run mode's reduction and kept series (:mod:`qsim.series`)."""
    from qsim.series import LongRun

    return LongRun(sc, n, _working_rows(n), _reduction(sc, est, faults), alloc(-(-n // sc.series_every), extra)[1])


def _plant_for(sc: Scenario, seed: int, plant, plant_params, events: list):
    """The run's plant (built, or the given one set to this run's aerodynamics and seed), reset to the initial
    state, wrapped by the plant faults when there are any; (plant, fault config or None, the aerodynamics row)."""
    if plant is None:
        extra = {"model_path": sc.model_path()} if sc.plant == "mujoco" else {}
        aero = sc.aero_settings()
        if aero.active:  # the wind's random stream comes from the run's seed
            extra.update(aero=aero, seed=seed)
        plant = make_plant(sc.plant, plant_params, sc.physics_dt, **extra)
    else:
        caps = PlantCapabilities.of(plant)
        if caps.set_aero is not None and (sc.aero_settings().active or caps.aero is not None):
            caps.set_aero(sc.aero_settings(), seed)  # a reused plant (campaign workers): this run's options, seed
    aero_diag = PlantCapabilities.of(plant).aero_diag  # the bare plant's row of wind, airspeed and drag (or None)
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


def _estimation_class(sc: Scenario):
    """The estimation block of the scenario's estimator (None on the true state): the estimator class's own
    block when it declares one (``block``: the paper's cascade, on its compiled adapter), else the block every
    estimator of :mod:`qsim.estimation.api` flies through."""
    if not sc.estimator:
        return None
    from qsim.estimation.api import Capabilities, estimator_class
    from qsim.estimation.loop import PluginEstimation

    block = Capabilities.of(estimator_class(sc.estimator_name)).block
    if block is None:
        return PluginEstimation
    if isinstance(block, str):
        from qsim.plugins import load

        block = load(block, "estimator")
    return block


def _timed(fn, cost: dict, key: str):
    """``fn``, adding its wall time to ``cost[key]`` (profiling wraps blocks; the loop does not know)."""
    clock = time.perf_counter

    def timed(*args):
        c0 = clock()
        out = fn(*args)
        cost[key] += clock() - c0
        return out

    return timed


def _seam_of(convert):
    """``seam(k, tc, s) -> convert(s)``: the controller's input from the state the row observed."""
    def seam(k, tc, s):
        return convert(s)

    return seam


def _blocks(plant, est, ctrl, tracker, control, events: list, terminated, cd: float, B) -> dict:
    """The loop's blocks, built once per run, each a plain call:

    - ``observe(t, r) -> (state, crash)``: read the plant, write block row r's state columns (t, position, velocity,
      rpy, omega_B, rotor speeds) and apply the termination predicates; the state is a PlantState (or, from the
      MuJoCo plant in the true-state loop, its vector as a list: what the seam reads);
    - ``sample(k, state, t, first)``: the sensors due at t sample (None on the true state);
    - ``seam(k, tc, state) -> ControlInput``: the estimator's output at the control instant (or the true state);
    - ``guide(x, t) -> target``: the path tracker's target selection (62)-(63), its events noted;
    - ``control(x, target, k, run_position, run_attitude) -> u``: reference filter and controller;
    - ``advance(plant, dt, link, u_held, t0) -> u_held``: the plant (and the motor link) over dt."""
    # the true-state loop samples no sensor: a plant that can reads its state without evaluating them (MuJoCo's
    # forward pass; see MujocoPlant.kinematic_state) unless it has aerodynamic diagnostics or contacts to evaluate.
    # The MuJoCo plant's read_row gives that state as one list of floats (the PlantState's vector) and writes the
    # row's state columns in the same compiled call: nothing in the true-state loop reads a PlantState.
    kinematic = (est is None and getattr(type(plant), "kinematic_state", None) is not None
                 and getattr(plant, "aero", None) is None and getattr(plant, "constraint_free", False))
    read_row = getattr(type(plant), "read_row", None) if kinematic else None
    if read_row is not None:
        read_row = plant.read_row

        def observe(t, r):
            ts, v = read_row(t, B, r)
            return v, terminated(ts, v, t)
    else:
        read = plant.kinematic_state if kinematic else None
        state_row = getattr(type(plant), "state_row", None) if read is None else None
        if state_row is not None:  # the MuJoCo plant: its state and the row's columns in one compiled call
            state_row = plant.state_row

            def observe(t, r):
                s, v = state_row(t, B, r)
                return s, terminated(s.t, v, t)
        else:

            def observe(t, r):
                s = plant.state if read is None else read()
                truth = s.truth()  # position, velocity, rpy, omega_B, rotor speeds
                B[r, 0:_TRUTH_END] = (t, *truth)
                return s, terminated(s.t, truth, t)

    update = tracker.update

    def guide(x, t):
        target = update(x.position_W, x.rpy[2])
        if tracker.event is not None:
            events.append((t, f"waypoint {tracker.event} reached"))
        return target

    if est is not None:
        consume = est.consume
        if ctrl is not None:  # it declares Ω_d of the previous sample: the rotor speeds before any tachometer's

            def seam(k, tc, s):
                return consume(k, tc, ctrl.omega_d_prev)
        else:

            def seam(k, tc, s):
                return consume(k, tc, None)
    elif read_row is not None:  # the state as the list read_row gave (the vector of a PlantState)
        def _input(v):
            return ControlInput(v[0:3], v[3:6], v[6:9], v[16:19], v[12:16])

        if cd:  # at the control instant, after the acquisition window
            vector = plant.kinematic_vector

            def seam(k, tc, s):
                return _input(vector())
        else:
            seam = _seam_of(_input)
    else:
        from_state = ControlInput.from_plant_state
        if cd:  # the true state at the control instant, after the acquisition window

            def seam(k, tc, s):
                return from_state(plant.state if read is None else read())
        else:

            seam = _seam_of(from_state)

    return {"observe": observe, "sample": est.sample if est is not None else None, "seam": seam, "guide": guide,
            "control": control, "advance": _advance}


def _fast_path(plant, est, motor_link, period: Period, control, tracker, terminated, B, events: list,
               omega_d_prev: bool):
    """``fly(k, k_end, base, x, u_held) -> (k, status, u_held)``: the loop's periods from the control instant of
    sample k (``x``: the controller's input, ``u_held``: the voltages the motors hold) in one compiled call
    (:func:`qsim._fly.fly_true`; with an estimator :func:`~qsim._fly.fly_sensors`), when every block it chains is
    the run's: the MuJoCo plant stepping from compiled code (``MujocoPlant.fly_args``), no motor link, no
    acquisition window, the waypoint tracker's compiled switch, the fused reference filter and controller in
    float64 on this run's block. Else None (the loop flies block by block). On the true state the call flies to
    ``k_end`` (status 0) unless a row's state meets a termination predicate (status VERDICT); with the estimator
    (whatever it is) it stops at each row it reads (OBSERVED), where the sensors and the estimator form the next
    input, unless the estimation block takes its instants in the call (``compiled_instant``: the paper's cascade
    on its one-call path; ``omega_d_prev``: the loop hands it the controller's Ω_d of the previous sample).
    Over CAN links (:func:`~qsim._fly.fly_links`): with an acquisition window, the motor link (or none) and the
    estimation block's links on their whole-message path (``Link.compiled_ok``, ``compiled_link_instant``); the
    call may also stop at a control instant whose period the blocks fly (``fly.PERIOD``: ``fly.input()`` is that
    instant's controller input; at the call's own first instant, nothing flown). ``fly.state(status, t)`` is a
    read row's (state, crash) as the loop's ``observe`` gives them. Waypoint events go to ``events`` as the
    guidance block notes them; the controller's Ω_d of the last sample is set."""
    parts = getattr(control, "parts", None)
    fly_args = getattr(type(plant), "fly_args", None)  # the plant's own (a wrapper, e.g. the plant faults, has none)
    sensors = est is not None
    # over links: the CAN links' whole-message path with an acquisition window (qsim._fly.fly_links)
    links = (sensors and bool(period.control) and (motor_link is None or motor_link.compiled_ok)
             and getattr(type(est), "compiled_link_instant", None) is not None)
    if (((motor_link is not None or period.control) and not links) or period.pre or period.post or parts is None
            or fly_args is None or getattr(plant, "aero_diag", None) is not None):
        return None
    switch_args = getattr(type(tracker), "switch_args", None)  # a tracker whose update is the compiled switch
    switch_args = switch_args(tracker) if switch_args is not None else None
    if switch_args is None:
        return None
    w, n, fx, fc, block, col, keep = parts
    if w.dtype != np.float64 or block is not B:
        return None
    from qsim import _fly, _jit
    from qsim.link_rows import L_ON, L_SIZE

    LS = np.zeros((4, L_SIZE))
    instant = None
    if links:
        instant = est.compiled_link_instant(omega_d_prev, LS)
        if instant is None:
            return None
    args = fly_args(plant, period.Ts)
    if args is None:
        return None
    from qsim.plant.base import PlantState

    fn = _fly.fly_links if links else _fly.fly_sensors if sensors else _fly.fly_true
    kern = fn if _jit.jit_disabled() else _jit.entry(fn, _fly.fly_true_signature(sensors, links))
    vec = args[-1]
    wp, lam, dzeta0, dpsi0, st = switch_args
    evs, out, xin = np.zeros((len(wp), 2)), np.zeros(11), np.zeros(16)
    n_pos, n_att, Ts, tol = period.n_pos, period.n_att, period.Ts, terminated.clock_tol
    before, after = plant.before_compiled, plant.after_compiled
    if not links:
        instant = getattr(type(est), "compiled_instant", None) if sensors else None
        instant = instant(est, omega_d_prev) if instant is not None else None
    none = _fly.no_instant() if sensors else ()
    cas_before, cas_after = instant if instant is not None else ((lambda: none), None)
    uh, ub, cd, h = np.zeros(4), np.zeros(4), float(period.control), float(plant.dt) if links else 0.0
    if links and motor_link is None:
        LS[3, L_ON] = 0.0

    def fly(k: int, k_end: int, base: int, x, u_held):
        cas = cas_before()
        if cas is None or (motor_link is not None and not motor_link.to_row(LS[3])):
            return k, _fly.PERIOD, u_held  # nothing flown: the blocks fly this period
        xin[0:3], xin[3:6], xin[6:9], xin[9:12], xin[12:16] = x
        if links:
            uh[:] = u_held
            k1, status = kern(*args, before(), xin, w, n, fx, fc, B, col, base, k, k_end, n_pos, n_att, Ts,
                              tol, wp, lam, dzeta0, dpsi0, st, evs, out, *cas[:-3], LS, uh, ub, cd, h, *cas[-3:])
        else:
            k1, status = kern(*args, before(), xin, w, n, fx, fc, B, col, base, k, k_end, n_pos, n_att, Ts,
                              tol, wp, lam, dzeta0, dpsi0, st, evs, out, *cas)
        if cas_after is not None:
            cas_after()
        if motor_link is not None:
            motor_link.from_row(LS[3])
        if k1 == k and status == _fly.PERIOD:
            return k, status, u_held  # (the motor link could not take the first command: nothing flown)
        o = out.tolist()
        after(o[8], o[10] != 0.0)
        keep(tuple(o[4:8]))
        if o[9]:
            for ks, i in evs[:int(o[9])].tolist():
                events.append((int(ks) * Ts, f"waypoint {int(i)} reached"))
        return int(k1), status, tuple(o[0:4])

    def state(status, t: float):
        """Row k's (state, crash) as ``observe`` gives them, from the row the call read (the predicates named only
        where the call found one to hold)."""
        # the sensors read a PlantState (its fields are views of a vector of its own); the true-state seam the list
        s = PlantState.from_vector(plant.time, vec.copy()) if sensors else vec.tolist()
        return s, terminated(plant.time, vec.tolist(), t) if status == _fly.VERDICT else None

    def input_now():
        """The controller's input the call formed last (a PERIOD stop: the control instant it took)."""
        v = xin.tolist()
        return ControlInput(v[0:3], v[3:6], v[6:9], v[9:12], tuple(v[12:16]))

    fly.state = state
    fly.input = input_now
    fly.PERIOD = _fly.PERIOD
    return fly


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

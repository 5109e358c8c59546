"""The true-state loop's compiled periods (``qsim._fly.fly_true``, ``ClosedLoop``'s fast path) fly the run of the
block-by-block loop bit for bit: the series, the events, the summary, a crash's verdict and row, with waypoint
switches, multi-rate position and attitude loops, a recorder's chunks, long-run mode and stepping one period at a
time. The path is taken only for the blocks it chains (the MuJoCo plant stepping from compiled code, the path
tracker, the fused filter and controller; with an estimator, a call per period that stops at the row read for the
sensors and the estimator) and never for plant faults, profiling, a motor link, an acquisition window, another
controller, a tracker whose update is overridden or aerodynamics.

This file also runs interpreted (``NUMBA_DISABLE_JIT=1`` in .ci/run): there ``fly_true`` is Python and steps the
plant through its Python loop, and it must still fly the block-by-block series."""

import mujoco
import numpy as np
import pytest

import qsim
from qsim import _jit
from qsim.closed_loop import ClosedLoop
from qsim.guidance.path_tracker import PathTracker
from qsim.plant import _step
from qsim.plant.mujoco_plant import MujocoPlant
from qsim.scenario_lookup import load_scenario


def _fly(sc, fast: bool, seed: int = 0, recorder=None, stepwise: bool = False):
    loop = ClosedLoop(sc, seed, recorder=recorder)
    taken = loop._fast is not None
    if not fast:
        loop._fast = None
    if stepwise:
        while loop.step():
            pass
        res = loop.result()
    else:
        res = loop.run()
    res._loop = loop
    return res, taken


def _assert_same_links(a, b):
    """The links' and the replay history's state at the end of two runs (``_fly`` keeps the loops on the results)."""
    la, lb = a._loop, b._loop
    links = lambda loop: {**loop.estimation.links, **({"motors": loop.motor_link} if loop.motor_link else {})}  # noqa: E731
    for name, x in links(la).items():
        y = links(lb)[name]
        for key in ("_ui", "_msg", "_seq", "_last_complete", "sent", "delivered", "_inflight", "_parts"):
            assert getattr(x, key) == getattr(y, key), (name, key)
        assert len(x._u) == len(y._u) and x._u == y._u, name
    ea, eb = la.estimation.est, lb.estimation.est
    assert ea._replay == eb._replay and ea._ring_next == eb._ring_next
    assert [e[:1] + [e[1][0], e[1][1], e[2], e[3]] for e in ea._hist] == [e[:1] + [e[1][0], e[1][1], e[2], e[3]]
                                                                         for e in eb._hist]
    assert np.array_equal(ea._X, eb._X) and la.held_voltages == lb.held_voltages


def _assert_same(a, b):
    assert a.series.keys() == b.series.keys()
    for key in a.series:
        assert np.array_equal(a.series[key], b.series[key], equal_nan=True), key
    assert a.events == b.events
    for key, v in b.metrics.items():
        if key not in ("wall_time_s", "real_time_factor"):
            assert repr(a.metrics[key]) == repr(v), key


_CAN = {"estimator": True, "control_delay_s": 0.002,
        **{f"links.{p}": "can" for p in ("imu", "vision", "tachometer", "motors")}}

CASES = {
    "hover": ("point", {"duration": 3.0}),
    # waypoint switches (events from inside the compiled call), a row count that is not a multiple of the checks
    "path": ("path", {"estimator": False, "duration": 13.37}),
    "multirate": ("path", {"estimator": False, "duration": 4.0, "position_dt": 0.03, "attitude_dt": 0.02}),
    # a tilt beyond 90°: the verdict at the row the compiled call stopped at
    "crash": ("point", {"initial_body_rates": [40.0, 0.0, 0.0], "duration": 2.0}),
    # the EKFs: a compiled call per period, stopping at each row read for the sensors and the estimator
    "ekf": ("path", {"estimator": True, "duration": 6.0}),
    # dropouts of every sensor inside the compiled instants; 25 s: the noise blocks (1024 rows) are drawn again
    # and the covariance ring is reduced on the way (the call stops there and the blocks take that instant)
    "ekf, dropouts": ("path", {"estimator": True, "duration": 25.0, "sensors.imu.dropout_prob": 0.2,
                               "sensors.tachometer.dropout_prob": 0.3, "sensors.tachometer.noise_std": 5.0,
                               "sensors.vision.dropout_prob": 0.3}),
    # outages: the cascade's instants are the blocks' (a compiled call per period)
    "ekf, outages": ("path", {"estimator": True, "duration": 3.0, "sensors.imu.outages": [[0.5, 0.8]],
                              "sensors.vision.outages": [[1.0, 1.5]]}),
    "ekf, camera latency": ("path", {"estimator": True, "duration": 3.0, "sensors.vision.latency_s": 0.03}),
    "complementary": ("point", {"estimator": "complementary", "duration": 3.0}),
    "ekf crash": ("point", {"estimator": True, "initial_body_rates": [40.0, 0.0, 0.0], "duration": 2.0}),
    # over CAN links (qsim._fly.fly_links): the four paths CAN, the control instant 2 ms after the row's time, the
    # replay history on (the camera's link may be late)
    "can": ("path", {**_CAN, "duration": 6.0}),
    # 25 s: dropouts, the noise blocks and the links' jitter draws drawn again (the call stops before an instant
    # whose draws are not at hand), the covariance ring reduced
    "can, dropouts": ("path", {**_CAN, "duration": 25.0, "sensors.imu.dropout_prob": 0.2,
                               "sensors.tachometer.dropout_prob": 0.3, "sensors.vision.dropout_prob": 0.3}),
    "can, no motor link": ("path", {**_CAN, "links.motors": "ideal", "duration": 4.0}),
    # no jitter: no draws; the command arriving at the control instant itself (no latency, on the poll grid)
    "can, no jitter": ("path", {**_CAN, "duration": 4.0, "links.imu": {"preset": "can", "jitter_s": 0.0},
                                "links.motors": {"preset": "can", "jitter_s": 0.0, "latency_s": 0.0}}),
    # a camera link later than the window: those frames arrive after the control instant, the blocks fly the
    # instants until they have (replayed into the history the call keeps)
    "can, late camera": ("path", {**_CAN, "duration": 4.0, "links.vision": {"preset": "can", "latency_s": 0.0045}}),
    # the motor link's command arriving after the period's end: every period the blocks'
    "can, late motors": ("path", {**_CAN, "duration": 2.0, "links.motors": {"preset": "can", "latency_s": 0.0085}}),
    "can crash": ("point", {**_CAN, "initial_body_rates": [40.0, 0.0, 0.0], "duration": 2.0}),
}


@pytest.mark.parametrize("case", list(CASES))
def test_compiled_periods_fly_the_block_by_block_run(case):
    name, ov = CASES[case]
    sc = load_scenario(name).with_overrides(ov, variants=())
    fast, taken = _fly(sc, True)
    slow, _ = _fly(sc, False)
    assert taken, "the fast path was not taken"
    _assert_same(fast, slow)
    if case == "path":
        assert sum("waypoint" in e[1] for e in fast.events) >= 2, fast.events
    if case.startswith("can"):
        _assert_same_links(fast, slow)
    if case in ("crash", "ekf crash", "can crash"):
        assert fast.metrics["crashed"] and "tilt" in fast.metrics["crash_reason"], fast.metrics["crash_reason"]
        assert len(fast.series["t"]) < 200


@pytest.mark.parametrize("loop", ["true state", "ekf", "can"])
def test_stepping_one_period_at_a_time_and_long_run_mode(monkeypatch, loop):
    import qsim.series

    monkeypatch.setattr(qsim.series, "WORKING_ROWS", 100)  # several working blocks in a short run
    ov = {"true state": {"estimator": False}, "ekf": {"estimator": True}, "can": _CAN}[loop]
    sc = load_scenario("path").with_overrides({**ov, "duration": 6.0}, variants=())
    ref, _ = _fly(sc, False)
    _assert_same(_fly(sc, True, stepwise=True)[0], ref)
    lr = sc.with_overrides({"series_rate": 20.0})
    _assert_same(_fly(lr, True)[0], _fly(lr, False)[0])


def test_the_cascade_instants_are_taken_inside_the_compiled_call(monkeypatch):
    """With the paper's EKFs the compiled call takes the one-call instants itself: the seam's Python instant
    runs only where the call stops (the finished-rows checks every 50 rows, a noise block drawn again, the
    covariance ring reduced), and the run is the block-by-block one (the test above)."""
    from qsim.estimation.seam import CascadeSeam

    calls = []
    real = CascadeSeam._consume_one_call
    monkeypatch.setattr(CascadeSeam, "_consume_one_call", lambda self, *a: calls.append(1) or real(self, *a))
    sc = load_scenario("path").with_overrides({"estimator": True, "duration": 10.0}, variants=())
    res, taken = _fly(sc, True)
    n = len(res.series["t"])
    assert taken and n == 1000 and 0 < len(calls) <= n // 50 + 5, (len(calls), n)


def test_the_can_instants_are_taken_inside_the_compiled_call(monkeypatch):
    """Over CAN links (the bench's case) the compiled call takes the instants itself (``qsim._fly.link_instant``):
    the seam's Python instant runs only where the call stops. Those stops are the finished-rows checks (every 50
    rows), a link whose buffer of jitter draws is used up (512 draws: ≈ 7.75 frames a period over the four links,
    so one refill every 66 periods), a noise block drawn again (1024 rows, three sensors) and the covariance ring
    reduced: at most n/50 + n/60 + 10 in n rows, where block by block all n are Python's."""
    from qsim.estimation.seam import CascadeSeam

    calls = []
    real = CascadeSeam.consume
    monkeypatch.setattr(CascadeSeam, "consume", lambda self, *a: calls.append(1) or real(self, *a))
    sc = load_scenario("path").with_overrides({**_CAN, "duration": 10.0}, variants=())
    res, taken = _fly(sc, True)
    n = len(res.series["t"])
    assert taken and n == 1000 and 0 < len(calls) <= n // 50 + n // 60 + 10, (len(calls), n)
    assert res.metrics["links"]["imu"]["delivered"] == 1000 and res.metrics["links"]["motors"]["delivered"] == 1000


def test_a_tapped_sensor_is_sampled_by_the_blocks():
    """A sensor tapped after the loop is built (``SensorSuite.tap``: the linearisation breaks the loop at the
    camera so) has each of its measurements through the tap: the compiled call leaves those instants to the
    blocks, and the run is the block-by-block one with the same tap."""
    sc = load_scenario("point").with_overrides({"estimator": True, "duration": 2.0}, variants=())
    runs = []
    for fast in (True, False):
        loop = ClosedLoop(sc, 0)
        if not fast:
            loop._fast = None
        calls = []
        loop.estimation.suite.tap("vision", lambda m, c=calls: c.append(m.t_measured) or m._replace(
            values=(m.values[0] + 0.01,) + m.values[1:]))
        runs.append((loop.run(), calls))
    (a, ca), (b, cb) = runs
    assert len(ca) == len(cb) == 49 and ca == cb  # frames at 0.04 … 1.96 s (t = 0 is sampled at the build)
    _assert_same(a, b)


class _Chunks:
    chunk_rows = 37

    def __init__(self):
        self.flushes, self.ended = [], 0

    def begin(self, scenario, series, params):
        self.series = series

    def flush(self, k0, k1, events):
        self.flushes.append((k0, k1, self.series["position"][k0:k1].copy(), len(events)))

    def end(self, result):
        self.ended += 1


def test_a_recorder_gets_the_same_chunks():
    sc = load_scenario("path").with_overrides({"estimator": False, "duration": 5.0}, variants=())
    a, b = _Chunks(), _Chunks()
    _fly(sc, True, recorder=a)
    _fly(sc, False, recorder=b)
    assert a.ended == b.ended == 1 and len(a.flushes) == len(b.flushes) > 3
    for x, y in zip(a.flushes, b.flushes):
        assert x[0:2] == y[0:2] and x[3] == y[3] and np.array_equal(x[2], y[2])


class _OwnUpdate(PathTracker):
    def update(self, position, yaw):
        return super().update(position, yaw)


@pytest.mark.parametrize("why", ["faults", "profile", "motor link", "acquisition window", "se3",
                                 "tracker", "aerodynamics"])
def test_not_taken_where_it_would_fly_another_loop(why, monkeypatch):
    ov = {"duration": 0.2}
    kwargs = {}
    if why == "faults":
        ov.update({"faults.motor.kind": "loss", "faults.motor.motor": 2, "faults.motor.factor": 0.8,
                   "faults.motor.time_s": 0.1})
    elif why == "motor link":
        ov["links.motors"] = "can"
    elif why == "acquisition window":
        ov.update({"acquisition_dt": 0.005, "control_delay_s": 0.005})
    elif why == "se3":
        ov["controller"] = "se3"
    elif why == "aerodynamics":
        ov["aero.rotor_drag"] = True
    elif why == "profile":
        kwargs["profile"] = True
    sc = load_scenario("point").with_overrides(ov, variants=())
    if why == "tracker":
        import qsim.guidance.build as build

        real = build.make_guidance

        def own(s):
            tr, filt = real(s)
            return _OwnUpdate(tr.waypoints, dzeta0=tr.dzeta0, dpsi0=tr.dpsi0), filt

        monkeypatch.setattr("qsim.closed_loop.make_guidance", own)
    loop = ClosedLoop(sc, 0, **kwargs)
    assert loop._fast is None, why
    loop.run()


def test_mj_step_n_is_the_bindings_step_and_the_clock_view_is_live():
    """n calls of ``mj_step`` from compiled code (or, interpreted, the plant's Python step) give the state
    ``mujoco.mj_step(m, d, n)`` gives, bit for bit; the clock view reads and writes ``data.time``."""
    a, b = MujocoPlant(), MujocoPlant()
    for p in (a, b):
        p.hold((7.0, 7.3, 6.9, 7.1))
    args = b.fly_args(0.01)
    assert args is not None and args[2] == 10
    flags, clock = args[12], args[11]
    flags[0] = args[13]  # a step's stages, as MujocoPlant.step switches them
    assert b.model.opt.disableflags == b._flags_step
    a.step((7.0, 7.3, 6.9, 7.1), 0.5)
    if _jit.jit_disabled():
        _step.mj_step_n(args[0], args[1], 500)
    else:
        from qsim._jit import kernel

        @kernel
        def steps(m, d, n):
            _step.mj_step_n(m, d, n)

        steps(args[0], args[1], 500)
    assert np.array_equal(a.data.qpos, b.data.qpos) and np.array_equal(a.data.qvel, b.data.qvel)
    assert clock[0] == b.data.time == a.data.time
    clock[0] = 2.5
    assert b.data.time == 2.5
    assert _step.time_view(mujoco.MjData(b.model)) is not None


def test_an_interrupt_between_compiled_calls_ends_the_run_at_a_finished_row():
    sc = load_scenario("path").with_overrides({"estimator": False, "duration": 5.0}, variants=())
    loop = ClosedLoop(sc, 0)
    for _ in range(120):
        loop.step()
    loop.interrupt()
    res = loop.result()
    assert res.metrics["crash_reason"] == "interrupted" and len(res.series["t"]) == 121
    ref = qsim.simulate(sc)
    assert np.array_equal(res.series["position"][:120], ref.series["position"][:120])

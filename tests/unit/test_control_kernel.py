"""The compiled hot paths (qsim/control/_kernels.py: controller, reference filter, both fused) against their Python
references: bit-identical outputs, state and counters on thousands of random samples, every variant and multi-rate
pattern."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from qsim.control import Backstepping, ControlInput, ControllerConfig, Reference
from qsim.control import _kernels
from qsim.control.fused import ROW_WIDTH, make_fused_step
from qsim.guidance import PathTracker, ReferenceFilter
from qsim.params import QuadParams

pytestmark = pytest.mark.skipif(not _kernels.AVAILABLE, reason="numba missing")

P = QuadParams()


def bits(obj):
    """Nested tuples of floats/bools → a flat tuple of exact bit patterns (NaN-safe, -0.0 ≠ 0.0)."""
    out = []

    def walk(o):
        if isinstance(o, (tuple, list)):
            out.append(("(", len(o)))
            for v in o:
                walk(v)
        elif isinstance(o, (bool, np.bool_)):
            out.append(("b", bool(o)))
        else:
            assert type(o) is float, f"expected a Python float, got {type(o).__name__} {o!r}"
            out.append(struct.pack("<d", o))

    walk(obj)
    return tuple(out)


def random_samples(rng, n):
    """Inputs spread wide enough to reach the tilt limit, the lift clamp, voltage saturation and Ω² < 0."""
    for i in range(n):
        wide = i % 5 == 0
        pos = rng.normal(0.0, 1.0, 3)
        ref_pos = pos + rng.normal(0.0, 8.0 if wide else 0.3, 3)
        att = rng.normal(0.0, 0.2, 3)
        att[2] = rng.uniform(-8.0, 8.0)
        if i % 17 == 0:  # beyond 90° of roll or pitch: C_Φ C_Θ ≤ 0, the lift is clamped
            att[i % 2] = rng.choice([-1.0, 1.0]) * rng.uniform(1.4, 2.5)
        om = rng.uniform(0.0, 900.0, 4) if wide else 441.8 + rng.normal(0.0, 30.0, 4)
        x = ControlInput(pos.tolist(), rng.normal(0.0, 2.0, 3).tolist(), att.tolist(),
                         rng.normal(0.0, 3.0 if wide else 0.3, 3).tolist(), tuple(om.tolist()))
        ref = Reference(tuple(ref_pos.tolist()), tuple(rng.normal(0.0, 1.0, 3).tolist()),
                        tuple(rng.normal(0.0, 3.0, 3).tolist()), float(att[2] + rng.normal(0.0, 0.5)),
                        float(rng.normal(0.0, 1.0)), float(rng.normal(0.0, 2.0)))
        yield x, ref


CONFIGS = [
    dict(variant="full"),
    dict(variant="simplified"),
    dict(variant="full", acc_feedforward=False, gyro="paper"),
    dict(variant="simplified", acc_feedforward=True, tilt_limit_rad=0.2),
    dict(variant="full", min_lift_fraction=0.9, Ts=0.002),
    dict(variant="full", yaw_allocation="reaction"),
    dict(variant="simplified", yaw_allocation="reaction", Ts=0.002),
]


@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda c: "-".join(f"{k}={v}" for k, v in c.items()))
def test_compiled_step_is_bit_identical_to_python(cfg):
    config = ControllerConfig(**cfg)
    fast = Backstepping(P, config)
    ref_ctl = Backstepping(P, config, impl="python")
    assert fast.impl == "fast" and ref_ctl.impl == "python"
    rng = np.random.default_rng(hash(tuple(sorted(cfg.items()))) % 2**32)
    flags = {"tilt": 0, "lift": 0, "sat": 0, "unsaturated": 0}
    for k, (x, ref) in enumerate(random_samples(rng, 3000)):
        if k == 1500:  # reset in the middle: the first sample after it has Ω̇_d = 0 and nothing held
            fast.reset()
            ref_ctl.reset()
        run_pos, run_att = k % 3 == 0, k % 2 == 0  # multi-rate holds, and both on every 6th sample
        a = fast.step(x, ref, run_pos, run_att)
        b = ref_ctl.step(x, ref, run_pos, run_att)
        assert bits(a) == bits(b), f"sample {k}: compiled {a} vs python {b}"
        assert bits(fast.omega_d_prev) == bits(b.omega_d)
        flags["tilt"] += a.tilt_limited
        flags["lift"] += a.lift_clamped
        flags["sat"] += any(a.saturated)
        flags["unsaturated"] += not any(a.saturated)
    for name in ("steps", "tilt_limited_count", "lift_clamped_count", "saturated_samples", "saturated_count"):
        assert getattr(fast, name) == getattr(ref_ctl, name), name
    assert fast.steps == 1500
    # the samples must exercise the branches the comparison is about
    # (with the reaction-aware yaw allocation the random jumps of Ω_d between samples become large drag
    # demands D_prev, so fewer random samples stay unsaturated; 20 still cover that branch)
    unsat = 20 if cfg.get("yaw_allocation") == "reaction" else 300
    assert min(flags.values()) > 20 and flags["unsaturated"] > unsat, f"random samples: too few of a kind: {flags}"
    assert fast.tilt_limited_count > 0 and fast.lift_clamped_count > 0 and fast.saturated_samples > 0


def test_compiled_step_equals_compute_and_takes_ints_and_numpy_scalars():
    ctl = Backstepping(P)
    x = ControlInput((0, 0, 1), (0, 0, 0), (0, 0, 0), (0, 0, 0), (441, 442, 441, 440))
    ref = Reference.hold((1, -1, 1.5), 0.3)
    cmd = ctl.step(x, ref)
    assert bits(cmd) == bits(ctl.compute(x, ref, None))
    xf = ControlInput(*(tuple(np.float64(v) for v in part) for part in x))
    cmd2 = ctl.step(xf, ref)
    assert cmd2 == ctl.compute(x, ref, cmd.omega_d)
    assert all(type(v) is float for v in cmd2.u_volts + cmd2.omega_d + cmd2.T + cmd2.rpy_d)


def test_omega_d_prev_setter_reaches_the_kernel():
    ctl = Backstepping(P)
    x, ref = next(random_samples(np.random.default_rng(3), 1))
    prev = (430.0, 450.0, 440.0, 445.0)
    ctl.omega_d_prev = prev
    assert ctl.step(x, ref) == ctl.compute(x, ref, prev)
    ctl.omega_d_prev = None
    assert ctl.step(x, ref) == ctl.compute(x, ref, None)


@pytest.mark.parametrize("variant", ["full", "simplified"])
def test_infinite_angles_raise_like_the_python_law(variant):
    """math.cos(±inf) raises ValueError in the Python law; the kernel raises the same, after the same state
    changes (the attitude law of ``full`` raises after the position loop's output has been stored)."""
    x, ref = next(random_samples(np.random.default_rng(2), 1))
    for i, run_pos in ((0, True), (2, True), (1, False)):
        ctls = [Backstepping(P, ControllerConfig(variant=variant), impl=impl) for impl in ("fast", "python")]
        for c in ctls:
            c.step(x, ref)
        rpy = list(x.rpy)
        rpy[i] = -math.inf
        xi = x._replace(rpy=rpy)
        outcomes = []
        for c in ctls:
            try:
                outcomes.append(bits(c.step(xi, ref, run_pos, True)))
            except ValueError as e:
                outcomes.append(str(e))
            outcomes[-1] = (outcomes[-1], c.steps, c.tilt_limited_count, c.lift_clamped_count)
        assert outcomes[0] == outcomes[1], f"rpy[{i}] = -inf, run_position {run_pos}: {outcomes}"
        expect_raise = run_pos or (variant == "full" and i < 2)
        assert (outcomes[0][0] == "math domain error") == expect_raise, outcomes


def test_without_numba_everything_runs_the_python_paths(monkeypatch):
    monkeypatch.setattr(_kernels, "AVAILABLE", False)
    ctl, filt = Backstepping(P), ReferenceFilter()
    assert ctl.impl == "python" and filt.impl == "python"
    filt.reset((0.0, 0.0, 1.0, 0.0))
    block = np.zeros((2, ROW_WIDTH))
    fused = make_fused_step(filt, ctl, block, 0)
    x, _ = next(random_samples(np.random.default_rng(1), 1))
    u = fused(x, (1.0, 0.0, 1.0, 0.0), 0, True, True)
    assert ctl.steps == 1 and tuple(block[0, 14:18]) == u and block[0, 10] == 1.0


def test_float32_stays_on_the_python_path():
    ctl = Backstepping(P, ControllerConfig(precision="float32"))
    assert ctl.impl == "python"
    x, ref = next(random_samples(np.random.default_rng(4), 1))
    cmd = ctl.step(x, ref)
    assert all(type(v) is np.float32 for v in cmd.u_volts + cmd.omega_d + cmd.T + cmd.rpy_d)
    assert ctl.steps == 1


def test_kernels_are_compiled_at_construction():
    Backstepping(P)
    ReferenceFilter()
    assert {"step", "filter_outputs", "filter_step", "filter_reference_step"} <= set(_kernels._ENTRIES)
    make_fused_step(ReferenceFilter(), Backstepping(P), np.zeros((2, ROW_WIDTH)), 0)
    assert "fused" in _kernels._ENTRIES


def test_impl_validation():
    with pytest.raises(ValueError, match="impl"):
        Backstepping(P, impl="numba")
    with pytest.raises(ValueError, match="impl"):
        ReferenceFilter(impl="numba")


@pytest.mark.parametrize("p_w, Ts, n", [(1.0, 0.01, 5), (2.5, 0.002, 3), (0.7, 0.05, 2)])
def test_compiled_filter_is_bit_identical_to_python(p_w, Ts, n):
    fast = ReferenceFilter(n=n, p_w=p_w, Ts=Ts)
    slow = ReferenceFilter(n=n, p_w=p_w, Ts=Ts, impl="python")
    fused = ReferenceFilter(n=n, p_w=p_w, Ts=Ts)
    fused_py = ReferenceFilter(n=n, p_w=p_w, Ts=Ts, impl="python")
    assert fast.impl == fused.impl == "fast" and slow.impl == "python"
    r0 = (0.3, -1.0, 1.0, 0.2)
    for f in (fast, slow, fused, fused_py):
        f.reset(r0)
    rng = np.random.default_rng(7)
    target = r0
    for k in range(3000):
        if k % 300 == 0:  # a new waypoint, the way the tracker switches
            target = tuple(rng.uniform(-5.0, 5.0, 4).tolist())
        a, b = fast.outputs(), slow.outputs()
        assert bits(a) == bits(b), f"step {k}: outputs {a} vs {b}"
        ref = fused.reference_step(target)
        assert isinstance(ref, Reference)
        assert bits(ref) == bits(Reference.from_filter(a)), f"step {k}: reference_step"
        assert bits(fused_py.reference_step(target)) == bits(ref)
        fast.step(target)
        slow.step(list(target) + [99.0])  # extra entries are ignored
    assert bits(fast.state) == bits(slow.state) == bits(fused.state) == bits(fused_py.state)
    # the comparison is not vacuous: the outputs moved towards the last target
    y = fast.outputs()[0]
    assert max(abs(y[c] - target[c]) for c in range(4)) < max(abs(r0[c] - target[c]) for c in range(4))


def test_filter_other_channel_counts_use_python():
    f = ReferenceFilter(channels=2)
    assert f.impl == "python"
    f.reset((1.0, 2.0))
    f.step((3.0, 4.0))
    assert f.state[0][0] > 1.0 and math.isclose(f.outputs()[0][1], 2.0)


def _fused_run(impl, cfg, n=2500, col=5):
    """A closed-loop-like sequence: tracker → fused step, with inputs that follow the reference loosely."""
    ctl = Backstepping(P, ControllerConfig(**cfg), impl=impl)
    filt = ReferenceFilter(p_w=2.0, impl=impl)
    filt.reset((0.0, 0.0, 1.0, 0.0))
    tracker = PathTracker.from_start((0.0, 0.0, 1.0), 0.0, [(1.0, -0.5, 0.8, 0.5), (3.0, 2.0, 2.0, -2.0),
                                                              (0.0, 0.0, 1.0, 0.0)], dzeta0=0.5, dpsi0=3.0)
    block = np.full((n, col + ROW_WIDTH + 3), np.nan)
    fused = make_fused_step(filt, ctl, block, col)
    rng = np.random.default_rng(5)
    us, pos = [], np.array([0.0, 0.0, 1.0])
    for k, (x, _) in enumerate(random_samples(rng, n)):
        if k % 3:  # mostly near the reference (the tracker advances), sometimes a wide random state
            pos = pos + 0.02 * (np.array(filt.outputs()[0][:3]) - pos) + rng.normal(0.0, 0.01, 3)
            x = x._replace(position_W=pos.tolist())
        target = tracker.update(x.position_W, x.rpy[2])
        us.append(fused(x, target, k, k % 4 == 0, k % 2 == 0))
    counters = tuple(getattr(ctl, a) for a in ("steps", "tilt_limited_count", "lift_clamped_count",
                                               "saturated_samples", "saturated_count"))
    return block, us, ctl.omega_d_prev, counters, filt.state, tracker.reached


@pytest.mark.parametrize("cfg", CONFIGS[:3], ids=lambda c: "-".join(f"{k}={v}" for k, v in c.items()))
def test_fused_step_is_bit_identical_to_the_separate_python_calls(cfg):
    fast = _fused_run("fast", cfg)
    slow = _fused_run("python", cfg)
    np.testing.assert_array_equal(fast[0], slow[0])
    assert np.isnan(fast[0][:, :5]).all() and np.isnan(fast[0][:, -3:]).all(), "wrote outside its columns"
    assert not np.isnan(fast[0][:, 5:5 + ROW_WIDTH]).any()
    assert bits(fast[1]) == bits(slow[1]) and bits(fast[2]) == bits(slow[2])
    assert fast[3] == slow[3] and fast[4] == slow[4] and fast[5] == slow[5]
    assert fast[5] >= 2, "the tracker should switch targets during the run"
    assert 0 < fast[3][3] < fast[3][0], "some samples saturated, not all"
    # the row holds the reference, target and command in the order of qsim.sim.SERIES
    from qsim.sim import COLUMNS
    c0 = COLUMNS["ref_position"][0]
    widths = [COLUMNS[k][1] - COLUMNS[k][0] for k in ("ref_position", "ref_velocity", "ref_acceleration", "ref_yaw",
                                                       "target", "u_volts", "omega_d", "lift", "torques", "rpy_d",
                                                       "saturated")]
    assert COLUMNS["saturated"][1] - c0 == ROW_WIDTH == sum(widths) and widths == [3, 3, 3, 1, 4, 4, 4, 1, 3, 3, 1]
    np.testing.assert_array_equal(fast[0][:, 5 + 14:5 + 18], np.array(fast[1]))


def test_fused_step_float32_falls_back_to_python():
    ctl = Backstepping(P, ControllerConfig(precision="float32"))
    filt = ReferenceFilter()
    filt.reset((0.0, 0.0, 1.0, 0.0))
    block = np.zeros((3, ROW_WIDTH))
    fused = make_fused_step(filt, ctl, block, 0)
    x, _ = next(random_samples(np.random.default_rng(1), 1))
    u = fused(x, (1.0, 0.0, 1.0, 0.0), 1, True, True)
    assert all(type(v) is np.float32 for v in u) and block[1, 14] == float(u[0]) and ctl.steps == 1


def test_fused_step_checks_its_block():
    ctl, filt = Backstepping(P), ReferenceFilter()
    with pytest.raises(ValueError, match="block"):
        make_fused_step(filt, ctl, np.zeros((3, ROW_WIDTH)), 1)
    fused = make_fused_step(filt, ctl, np.zeros((3, ROW_WIDTH)), 0)
    x, _ = next(random_samples(np.random.default_rng(1), 1))
    with pytest.raises(IndexError):
        fused(x, (1.0, 0.0, 1.0, 0.0), 3, True, True)

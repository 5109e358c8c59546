"""The control law's one implementation (qsim/control/law.py): overrides fly, the multi-rate holds and counters,
the float32 specialisation, the fused per-sample call and its row."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from qsim import _jit
from qsim.control import Backstepping, ControlInput, ControllerConfig, ControllerGains, Reference, law
from qsim.control.backstepping import PositionOutput
from qsim.control.fused import ROW_WIDTH, make_fused_step
from qsim.guidance import PathTracker, ReferenceFilter
from qsim.params import QuadParams
from qsim.runner import load_scenario
from qsim.sim import COLUMNS, simulate

P = QuadParams()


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


class PassThrough(Backstepping):
    """Overrides a law without changing it: step chains the methods in Python."""

    def position_law(self, x, ref):
        return super().position_law(x, ref)


CONFIGS = [
    dict(variant="full"),
    dict(variant="simplified"),
    dict(variant="full", acc_feedforward=False, gyro="paper"),
    dict(variant="simplified", acc_feedforward=True, tilt_limit_rad=0.2),
    dict(variant="full", min_lift_fraction=0.9, Ts=0.002),
    dict(variant="full", precision="float32"),
    dict(variant="integral"),
    dict(variant="integral", precision="float32", integral_limit=(0.5, 0.5, 0.5, 1.0)),
]


def _counters(c):
    return (c.steps, c.tilt_limited_count, c.lift_clamped_count, c.saturated_samples, c.saturated_count)


@pytest.mark.parametrize("cfg", CONFIGS, ids=lambda c: "-".join(f"{k}={v}" for k, v in c.items()))
def test_chained_methods_equal_law_step_with_holds_and_counters(cfg):
    """The Python chain of an overriding subclass and law.step run the same functions: the holds (multi-rate),
    Ω_d of the previous sample and the counters must agree exactly, and the flags must all occur."""
    config = ControllerConfig(**cfg)
    stock, chained = Backstepping(P, config), PassThrough(P, config)
    assert stock.impl == "fast" and chained.impl == "python"
    for k, (x, ref) in enumerate(random_samples(np.random.default_rng(7), 1500)):
        a = stock.step(x, ref, k % 4 == 0, k % 2 == 0)
        b = chained.step(x, ref, k % 4 == 0, k % 2 == 0)
        assert tuple(map(np.float64, a.u_volts + a.omega_d + a.T + a.rpy_d)) + (a.f,) == \
            tuple(map(np.float64, b.u_volts + b.omega_d + b.T + b.rpy_d)) + (b.f,), f"sample {k}: {a} != {b}"
        assert (a.tilt_limited, a.lift_clamped, tuple(a.saturated)) == \
            (b.tilt_limited, b.lift_clamped, tuple(b.saturated)), f"sample {k}"
    assert _counters(stock) == _counters(chained)
    steps, tilt, lift, sat, _ = _counters(stock)
    assert steps == 1500 and tilt > 0 and lift > 0 and 0 < sat < steps, f"flags not all reached: {_counters(stock)}"


def _short(name="point", **over):
    sc = load_scenario(name)
    return dataclasses.replace(sc, duration=2.0, **over)


def test_an_overridden_law_changes_the_run(monkeypatch):
    """Edits take effect: a class-level monkeypatch of Backstepping.position_law, of law.attitude_law and of a gain
    each change what simulate flies; undone, the run is the stock run again."""
    sc = _short()
    base = simulate(sc)["u_volts"]

    stock_position_law = Backstepping.position_law

    def more_lift(self, x, ref):
        p = stock_position_law(self, x, ref)
        return p._replace(f=p.f + 0.5)

    monkeypatch.setattr(Backstepping, "position_law", more_lift)
    lifted = simulate(sc)
    monkeypatch.undo()
    d = float(np.max(np.abs(lifted["u_volts"] - base)))
    assert d > 1e-3, f"a patched position law must change the voltages, max change {d:.3g} V"
    assert np.max(lifted["lift"][1:] - simulate(sc)["lift"][1:]) > 0.1, "the patched lift must be in the series"

    stock_att = law.attitude_law
    monkeypatch.setattr(law, "attitude_law", lambda c, *a: tuple(1.1 * t for t in stock_att(c, *a)))
    att = simulate(sc)["torques"]
    monkeypatch.undo()
    ref_T = simulate(sc)["torques"]
    np.testing.assert_allclose(att[0], 1.1 * ref_T[0], rtol=1e-12, err_msg="the first torques must be 1.1x the stock")

    gains = ControllerGains(A_xi1=(4.0, 1.6, 1.6))
    ctl_a = Backstepping(P, ControllerConfig())
    ctl_b = Backstepping(P, ControllerConfig(gains=gains))
    x = ControlInput((0.0, 0.0, 1.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (441.8,) * 4)
    ref = Reference.hold((1.0, 0.0, 1.0), 0.0)
    assert ctl_a.step(x, ref).rpy_d != ctl_b.step(x, ref).rpy_d, "a changed gain A_ξ1,x must change Θ_d"
    np.testing.assert_array_equal(simulate(sc)["u_volts"], base, err_msg="undone, the run must be the stock run")


def test_float32_is_float32_end_to_end_and_near_float64():
    """Every output of the float32 step is a float32 value (the law computes in float32), the constants are
    float32, and the result stays within float32 round-off of the float64 law on unsaturated samples."""
    c32 = Backstepping(P, ControllerConfig(precision="float32"))
    c64 = Backstepping(P)
    assert c32._w.dtype == np.float32 and c32.impl == "fast"
    worst = 0.0
    for x, ref in random_samples(np.random.default_rng(4), 400):
        a, b = c32.step(x, ref), c64.step(x, ref)
        for v in a.u_volts + a.omega_d + a.T + a.rpy_d + (a.f,):
            assert float(np.float32(v)) == float(v), f"{v!r} is not a float32 value"
        c32.omega_d_prev = c64.omega_d_prev = b.omega_d  # compare one sample at a time
        if not any(a.saturated) and not a.tilt_limited and not a.lift_clamped and min(b.omega_d) > 1.0:
            worst = max(worst, max(abs(p - q) / max(1.0, abs(q)) for p, q in zip(a.u_volts, b.u_volts)))
    assert worst < 1e-3, f"float32 voltages deviate from float64 by up to {worst:.3g} (relative)"


def test_omega_d_prev_setter_reaches_law_step():
    ctl = Backstepping(P)
    x, ref = next(random_samples(np.random.default_rng(3), 1))
    prev = (430.0, 450.0, 440.0, 445.0)
    ctl.omega_d_prev = prev
    assert ctl.step(x, ref) == ctl.compute(x, ref, prev)
    ctl.omega_d_prev = None
    assert ctl.step(x, ref) == ctl.compute(x, ref, None)


@pytest.mark.parametrize("variant", ["full", "simplified"])
def test_infinite_angles_raise(variant):
    """An infinite angle raises ValueError (as math.cos(±inf) does) where the law needs its cosine: the position
    law always, the full attitude law for Φ and Θ."""
    x, ref = next(random_samples(np.random.default_rng(2), 1))
    for i, run_pos in ((0, True), (2, True), (1, False)):
        ctl = Backstepping(P, ControllerConfig(variant=variant))
        ctl.step(x, ref)
        rpy = list(x.rpy)
        rpy[i] = -math.inf
        expect_raise = run_pos or (variant == "full" and i < 2)
        try:
            ctl.step(x._replace(rpy=rpy), ref, run_pos, True)
            raised = False
        except ValueError as e:
            raised = str(e) == "math domain error"
        assert raised == expect_raise, f"rpy[{i}] = -inf, run_position {run_pos}, {variant}: raised {raised}"


def test_position_output_and_entries_are_built_at_construction():
    ctl = Backstepping(P)
    assert any(key[0] is law.step for key in _jit._ENTRIES) or _jit.jit_disabled()
    x, ref = next(random_samples(np.random.default_rng(1), 1))
    assert isinstance(ctl.position_law(x, ref), PositionOutput)


def _fused_run(ctl_cls, cfg, n=1200, col=5):
    ctl = ctl_cls(P, ControllerConfig(**cfg))
    filt = ReferenceFilter(p_w=2.0)
    filt.reset((0.0, 0.0, 1.0, 0.0))
    tracker = PathTracker.from_start((0.0, 0.0, 1.0), 0.0, [(1.0, -0.5, 0.8, 0.5), (3.0, 2.0, 2.0, -2.0),
                                                              (0.0, 0.0, 1.0, 0.0)], dzeta0=0.5, dpsi0=3.0)
    block = np.full((n, col + ROW_WIDTH + 3), np.nan)
    fused = make_fused_step(filt, ctl, block, col)
    rng = np.random.default_rng(5)
    us, pos = [], np.array([0.0, 0.0, 1.0])
    for k, (x, _) in enumerate(random_samples(rng, n)):
        if k % 3:
            pos = pos + 0.02 * (np.array(filt.outputs()[0][:3]) - pos) + rng.normal(0.0, 0.01, 3)
            x = x._replace(position_W=pos.tolist())
        target = tracker.update(x.position_W, x.rpy[2])
        us.append(tuple(map(float, fused(x, target, k, k % 4 == 0, k % 2 == 0))))
    return block, us, _counters(ctl), filt.state, tracker.reached


@pytest.mark.parametrize("cfg", [CONFIGS[0], CONFIGS[1], CONFIGS[5]], ids=["full", "simplified", "float32"])
def test_fused_call_writes_the_row_of_the_separate_calls(cfg):
    one = _fused_run(Backstepping, cfg)
    sep = _fused_run(PassThrough, cfg)  # an overridden law: the filter and the controller called separately
    np.testing.assert_array_equal(one[0], sep[0])
    assert one[1:] == sep[1:]
    assert np.isnan(one[0][:, :5]).all() and np.isnan(one[0][:, -3:]).all(), "wrote outside its columns"
    assert not np.isnan(one[0][:, 5:5 + ROW_WIDTH]).any() and one[4] >= 2
    c0 = COLUMNS["ref_position"][0]
    widths = [COLUMNS[k][1] - COLUMNS[k][0] for k in ("ref_position", "ref_velocity", "ref_acceleration", "ref_yaw",
                                                       "target", "u_volts", "omega_d", "lift", "torques", "rpy_d",
                                                       "saturated")]
    assert COLUMNS["saturated"][1] - c0 == ROW_WIDTH == sum(widths) and widths == [3, 3, 3, 1, 4, 4, 4, 1, 3, 3, 1]
    np.testing.assert_array_equal(one[0][:, 5 + 14:5 + 18], np.array(one[1]))


def test_fused_step_checks_its_block():
    ctl, filt = Backstepping(P), ReferenceFilter()
    with pytest.raises(ValueError, match="block"):
        make_fused_step(filt, ctl, np.zeros((3, ROW_WIDTH)), 1)
    fused = make_fused_step(filt, ctl, np.zeros((3, ROW_WIDTH)), 0)
    x, _ = next(random_samples(np.random.default_rng(1), 1))
    with pytest.raises(IndexError):
        fused(x, (1.0, 0.0, 1.0, 0.0), 3, True, True)


def test_filter_with_other_channel_counts_equals_the_four_channel_filter():
    """2 channels (one call per channel) give the first two channels of the 4-channel filter (one call)."""
    f2, f4 = ReferenceFilter(channels=2), ReferenceFilter()
    f2.reset((0.0, 1.0))
    f4.reset((0.0, 1.0, 0.0, 0.0))
    for k in range(300):
        f2.step((3.0, 4.0))
        f4.step((3.0, 4.0, 0.0, 0.0))
    assert f2.state == f4.state[:2] and [o[:2] for o in f4.outputs()] == [tuple(o) for o in f2.outputs()]

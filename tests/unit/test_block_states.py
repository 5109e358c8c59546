"""The states the blocks declare for the linearisation of the loop (qsim.analysis): what get_state returns is
what the block flies on, and set_state moves exactly that (a link's messages, the cascade's means and held IMU
sample), checked against a second block fed differently."""

from __future__ import annotations

import re

import numpy as np
import pytest

from qsim.estimation import CascadeEstimator, EstimatorConfig
from qsim.links import Link, LinkConfig
from qsim.params import load_params


def test_a_links_state_is_its_messages_in_flight_and_setting_it_changes_what_arrives():
    link = Link("motors", LinkConfig(latency_s=0.025), np.random.default_rng(0), physics_dt=1e-3)
    for j in range(3):
        link.send(j * 0.01, (1.0 + j, 2.0 + j, 3.0 + j, 4.0 + j))
    assert link.get_state().tolist() == [1, 2, 3, 4, 2, 3, 4, 5, 3, 4, 5, 6]
    assert link.state_names[:2] == ("motors_link0_0", "motors_link0_1") and len(link.state_names) == 12
    link.set_state(np.arange(12.0))
    got = link.receive(0.05)
    assert [m[2] for m in got] == [(0.0, 1.0, 2.0, 3.0), (4.0, 5.0, 6.0, 7.0), (8.0, 9.0, 10.0, 11.0)]
    assert [m[0] for m in got] == pytest.approx([0.025, 0.035, 0.045])  # arrivals untouched
    can = Link("motors", LinkConfig(framing="can", latency_s=2e-4), np.random.default_rng(0), physics_dt=1e-3)
    with pytest.raises(ValueError, match="links.motors.framing: expected an unframed link"):
        can.get_state()


def _fed(est, n=30, bias=(0.01, -0.02, 0.005)):
    rng = np.random.default_rng(1)
    for k in range(n):
        t = k * 0.01
        est.imu(t, np.array(bias) + 0.01 * rng.standard_normal(3), (0.0, 0.0, 9.81) + 0.01 * rng.standard_normal(3))
        if k % 4 == 0:
            est.vision(t, (1.0, 0.0, 1.0) + 0.01 * rng.standard_normal(3), 0.01 * rng.standard_normal(3))


def test_the_cascades_state_is_what_it_predicts_from():
    """Two cascades fed differently: the second given the first's state (means, EKF2's ω̂, the held IMU sample)
    and covariances (copied here through the flat state) predicts and fuses on exactly as the first does."""
    p = load_params("paper")
    a, b = CascadeEstimator(p, EstimatorConfig()), CascadeEstimator(p, EstimatorConfig())
    _fed(a)
    _fed(b, bias=(0.0, 0.0, 0.0))
    assert not np.allclose(a.get_state(), b.get_state())
    assert len(a.get_state()) == len(a.state_names) == 24
    b.set_state(a.get_state())
    b._X[:] = a._X  # the covariances (frozen in the linearisation; not part of the declared state)
    assert np.array_equal(a.get_state(), b.get_state())
    for est in (a, b):
        est.imu(0.30, (0.02, 0.0, 0.0), (0.1, 0.0, 9.8))
        est.vision(0.30, (1.0, 0.01, 1.0), (0.0, 0.01, 0.0))
    assert np.array_equal(a.get_state(), b.get_state())
    # the held sample is the next prediction's input: setting it changes the state the next sample predicts to
    x = a.get_state()
    x[-6] += 0.1  # gyro x of the held sample
    b.set_state(x)
    for est in (a, b):
        est.imu(0.31, (0.02, 0.0, 0.0), (0.1, 0.0, 9.8))
    assert abs(b.get_state()[0] - a.get_state()[0]) == pytest.approx(0.1 * 0.01, rel=0.05)  # roll += ω T


def test_a_replaying_cascade_declares_the_history_a_late_frame_can_rewind_to():
    """With a camera latency L the cascade keeps a history; the entries a frame measured up to L ago can still
    rewind to (their means, IMU samples and fused frames) are part of its state; setting them changes what a late
    frame's replay gives, exactly as in a second cascade with that history. float32 is refused."""
    p = load_params("paper")
    a, b = CascadeEstimator(p, max_latency_s=0.04), CascadeEstimator(p, max_latency_s=0.04)
    _fed(a)
    _fed(b, bias=(0.0, 0.0, 0.0))
    names = a.state_names
    assert len(names) == len(a.get_state()) and any(n.startswith("est_h0_") for n in names)
    assert sum(re.fullmatch(r"est_h\d+_roll", n) is not None for n in names) == 5  # t − 40 ms … t: 5 entries
    b._X[:] = a._X  # the covariances, frozen in the linearisation (and the history's below)
    for (ea, eb) in zip(a._reachable(), b._reachable()):
        b._ring_row(eb)[:] = a._ring_row(ea)
    x = a.get_state()
    moved = x.copy()
    moved[30:] += 0.01  # the history's means, samples and frames only
    b.set_state(moved)
    assert not np.array_equal(b.get_state(), x) and np.array_equal(b.get_state(), moved)
    b.set_state(x)
    for est in (a, b):
        est.imu(0.30, (0.02, 0.0, 0.0), (0.1, 0.0, 9.8))
        est.vision(0.27, (1.0, 0.01, 1.0), (0.0, 0.01, 0.0))  # 30 ms late: rewinds and replays
    assert a.replayed_steps > 0 and np.array_equal(a.get_state(), b.get_state())
    with pytest.raises(ValueError, match="expected precision float64"):
        CascadeEstimator(p, precision="float32").get_state()

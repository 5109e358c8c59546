"""PathTracker: the switching rule of eq. (62)-(63) as stated in docs/equations.md §2.7."""

from __future__ import annotations

import math

import numpy as np
import pytest

from qsim.guidance import PathTracker, prepend_start

D2R = math.pi / 180.0


def line(length: float = 2.0, yaw1: float = 0.0):
    """Start at the origin, one target ``length`` m along +x, a second one further on."""
    return [(0.0, 0.0, 0.0, 0.0), (length, 0.0, 0.0, yaw1), (2 * length, 0.0, 0.0, yaw1)]


def test_first_target_is_row_one():
    tr = PathTracker(line())
    assert tr.index == 1 and tr.target == (2.0, 0.0, 0.0, 0.0), f"index {tr.index}, target {tr.target}"
    out = tr.update((0.0, 0.0, 0.0), 0.0)
    assert out == (2.0, 0.0, 0.0, 0.0) and tr.event is None, f"at the start: target {out}, event {tr.event}"


@pytest.mark.parametrize("remaining, switches", [(0.099, True), (0.101, False)])
def test_distance_condition(remaining, switches):
    # λ = 0 disables the λ condition, so only ‖ζ_d − ζ‖² < Δζ₀ = (0.1 m)² can switch
    tr = PathTracker(line(), lam=0.0)
    tr.update((2.0 - remaining, 0.0, 0.0), 0.0)
    assert (tr.index == 2) is switches, (
        f"remaining {remaining} m, d² = {remaining**2:.6f} vs Δζ₀ = 0.01: index {tr.index}, expected switch={switches}"
    )


def test_distance_condition_on_zero_length_segment():
    # pure yaw waypoint at the same position: λ·0 = 0, only Δζ₀ can satisfy (62)
    tr = PathTracker([(0, 0, 1, 0), (0, 0, 1, 0.05), (1, 0, 1, 0.05)])
    tr.update((0.0, 0.11, 1.0), 0.05)
    assert tr.index == 1, f"0.11 m off with a zero-length segment: index {tr.index}, expected 1"
    tr.update((0.0, 0.09, 1.0), 0.05)
    assert tr.index == 2, f"0.09 m off: index {tr.index}, expected 2"


@pytest.mark.parametrize("remaining, switches", [(1.49, True), (1.51, False)])
def test_lambda_condition(remaining, switches):
    # segment 2 m: λ‖·‖² = 0.5625·4 = 2.25 m², i.e. switch below 1.5 m (75 %) remaining
    tr = PathTracker(line(2.0))
    tr.update((2.0 - remaining, 0.0, 0.0), 0.0)
    assert (tr.index == 2) is switches, (
        f"remaining {remaining} m, d² = {remaining**2:.4f} vs 2.25: index {tr.index}, expected switch={switches}"
    )


@pytest.mark.parametrize("yaw_err, switches", [(0.09, True), (-0.09, True), (0.11, False), (-0.11, False)])
def test_yaw_condition_is_anded(yaw_err, switches):
    tr = PathTracker(line(2.0, yaw1=1.0))
    tr.update((2.0, 0.0, 0.0), 1.0 - yaw_err)  # position exactly on the target
    assert (tr.index == 2) is switches, (
        f"on position, yaw error {yaw_err} vs ΔΨ₀ = 0.1: index {tr.index}, expected switch={switches}"
    )


def test_yaw_alone_does_not_switch():
    tr = PathTracker(line(2.0))
    tr.update((0.5, 0.0, 0.0), 0.0)  # yaw perfect, 1.5 m remaining (= λ bound, strict <)
    assert tr.index == 1, f"d² = 2.25 not < 2.25 and yaw ok: index {tr.index}, expected 1"


def test_short_way_round_350_to_10_degrees():
    tr = PathTracker([(0, 0, 0, 350 * D2R), (1, 0, 0, 10 * D2R), (2, 0, 0, 350 * D2R)])
    psi = tr.waypoints[:, 3] / D2R
    assert np.allclose(psi, [350.0, 370.0, 350.0], atol=1e-9), f"continuous yaws {psi} deg, expected 350, 370, 350"
    tr.update((1.0, 0.0, 0.0), 365 * D2R)  # 5° = 0.087 rad short of 370°
    assert tr.index == 2, f"yaw 365° vs target 370°: index {tr.index}, expected 2"


def test_yaw_condition_is_not_wrapped():
    tr = PathTracker([(0, 0, 0, 350 * D2R), (1, 0, 0, 10 * D2R), (2, 0, 0, 10 * D2R)])
    tr.update((1.0, 0.0, 0.0), 10 * D2R)  # same heading, other 2π branch than the continuous 370°
    assert tr.index == 1, f"yaw 10° vs continuous target 370°: index {tr.index}, expected 1 (no wrapping)"
    assert abs(tr.yaw_error - 2 * math.pi) < 1e-12, f"yaw_error {tr.yaw_error!r}, expected 2π"


def test_short_way_the_other_direction_and_as_given():
    tr = PathTracker([(0, 0, 0, 10 * D2R), (1, 0, 0, 350 * D2R)])
    assert abs(tr.waypoints[1, 3] / D2R + 10.0) < 1e-9, f"10° → 350°: got {tr.waypoints[1, 3] / D2R}°, expected −10°"
    tr = PathTracker([(0, 0, 0, 0.0), (1, 0, 0, 4.0)], shortest_turn=False)
    assert tr.waypoints[1, 3] == 4.0, f"shortest_turn=False: got {tr.waypoints[1, 3]}, expected 4.0 as given"


def test_multiple_waypoints_one_advance_per_call_and_done():
    wps = [(0, 0, 0, 0), (1, 0, 0, 0), (1, 0, 0, 0.05), (1, 0, 0, 0.08)]
    tr = PathTracker(wps)
    # sitting at (1, 0, 0) with yaw 0.05 satisfies every target, but each call advances at most once
    events = []
    for _ in range(5):
        tr.update((1.0, 0.0, 0.0), 0.05)
        events.append(tr.event)
    assert events == [1, 2, 3, None, None], f"events {events}, expected [1, 2, 3, None, None]"
    assert tr.reached == 3 and tr.done and tr.index == 3, f"reached {tr.reached}, done {tr.done}, index {tr.index}"
    assert tr.update((5.0, 5.0, 5.0), 3.0) == (1.0, 0.0, 0.0, 0.08), "after done the last target stays the output"
    assert tr.done and tr.reached == 3, f"done must latch: done {tr.done}, reached {tr.reached}"


def test_square_switches_in_order():
    h = math.pi / 2
    tr = PathTracker.from_start((0, 0, 1), 0.0, [(2, 0, 1, 0), (2, 2, 1, h), (0, 2, 1, 2 * h), (0, 0, 1, 3 * h)])
    # along each leg at 80 % (remaining 0.4 m < 1.5 m) with the leg's yaw reached
    poses = [((1.6, 0, 1), 0.0), ((2, 1.6, 1), h), ((0.4, 2, 1), 2 * h), ((0, 0.4, 1), 3 * h)]
    got = []
    for pos, yaw in poses:
        tr.update(pos, yaw - 0.05)
        got.append(tr.event)
    assert got == [1, 2, 3, 4] and tr.done, f"events {got}, done {tr.done}, expected [1, 2, 3, 4] and done"


def test_returns_new_target_in_the_switching_call():
    tr = PathTracker(line(2.0))
    out = tr.update((1.0, 0.0, 0.0), 0.0)
    assert out == (4.0, 0.0, 0.0, 0.0) and tr.event == 1, f"target {out}, event {tr.event}"
    tr.reset()
    assert (tr.index, tr.reached, tr.done) == (1, 0, False), f"after reset: {tr.index}, {tr.reached}, {tr.done}"


def test_prepend_start_and_from_start():
    arr = prepend_start((0.5, 0.0, 1.0), 0.2, [(1, 1, 1, 0.3)])
    assert arr.shape == (2, 4) and arr[0].tolist() == [0.5, 0.0, 1.0, 0.2], f"got {arr.tolist()}"
    tr = PathTracker.from_start((0.0, 0.0, 1.0), 350 * D2R, [(1, 0, 1, 10 * D2R)], dpsi0=0.2)
    assert tr.dpsi0 == 0.2 and abs(tr.target[3] / D2R - 370.0) < 1e-9, f"dpsi0 {tr.dpsi0}, target {tr.target}"


@pytest.mark.parametrize(
    "bad",
    [[], [(0, 0, 0, 0)], [(0, 0, 0), (1, 1, 1)], [(0, 0, 0, 0), (1, 1, math.nan, 0)], [[0, 0, 0, 0], [1, 2]],
     "abc", [(0, 0, 0, 0), ("a", 0, 0, 0)]],
)
def test_waypoint_validation(bad):
    with pytest.raises(ValueError, match="^waypoints") as exc:
        PathTracker(bad)
    assert "\n" not in str(exc.value), f"message must be one line: {exc.value!s}"


@pytest.mark.parametrize("kwargs, name", [({"dzeta0": 0.0}, "dzeta0"), ({"dpsi0": -0.1}, "dpsi0"),
                                          ({"lam": 1.0}, "lam"), ({"lam": -0.1}, "lam")])
def test_threshold_validation(kwargs, name):
    with pytest.raises(ValueError, match=name):
        PathTracker(line(), **kwargs)

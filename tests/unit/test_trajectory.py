"""Flat-output trajectories (qsim.guidance.trajectory): min snap through its waypoints, continuous to snap (and, as
the optimum of the QP, to order 6), at rest at the ends, equal to the closed-form rest-to-rest polynomial for two
waypoints; the three kinds' derivatives against finite differences and closed forms; the SE(3) controller's Ω_c
from the jerk; the guidance objects in the loop's interface; the scenario key and its one-line errors."""

from __future__ import annotations

import math
from math import factorial

import numpy as np
import pytest

from qsim import Scenario
from qsim.control import Reference
from qsim.control.api import State
from qsim.control.se3 import SE3Controller, flat_rates
from qsim.guidance.build import make_guidance
from qsim.guidance.trajectory import (Circle, Lissajous, MinSnap, TrajectoryReference, TrajectoryTracker,
                                      build_trajectory, trajectory_spec)
from qsim.params import QuadParams

POINTS = np.array([[0.0, 0.0, 1.0, 0.0], [1.0, 0.0, 1.5, 0.3], [1.0, 1.0, 2.0, 1.0], [0.0, 2.0, 1.5, 0.5],
                   [-1.0, 1.0, 1.0, 0.0], [-1.0, 1.0, 1.2, 0.0]])


def _flat(s) -> np.ndarray:
    """(pos, vel, acc, jerk, snap, yaw, yaw rate, yaw acc) as one array of 18."""
    return np.array([*s.pos, *s.vel, *s.acc, *s.jerk, *s.snap, s.yaw, s.yaw_rate, s.yaw_acc])


def _t_derivative(ms: MinSnap, i: int, k: int, tau: float) -> np.ndarray:
    """d^k/dt^k of segment i's four axes at τ, from the QP's coefficients directly (any order k)."""
    c, T = ms.coeffs[i], ms.times[i]
    return sum(c[j] * factorial(j) / factorial(j - k) * tau ** (j - k) for j in range(k, 8)) / T ** k


@pytest.fixture(scope="module")
def minsnap():
    return MinSnap.at_speed(POINTS, 1.2)


def test_min_snap_passes_through_every_waypoint_at_its_time(minsnap):
    assert len(minsnap.knots) == len(POINTS) and minsnap.knots[0] == 0.0
    for i, t in enumerate(minsnap.knots):
        s = minsnap.sample(float(t))
        assert np.max(np.abs(np.array([*s.pos, s.yaw]) - POINTS[i])) < 1e-9, (i, s)
        if i > 0:  # the left limit (segment i − 1 at τ = 1) too
            assert np.max(np.abs(_t_derivative(minsnap, i - 1, 0, 1.0) - POINTS[i])) < 1e-9


def test_min_snap_is_continuous_up_to_snap_and_optimal_to_order_6(minsnap):
    """Orders 1..4 are constraints of the QP; 5 and 6 are its optimality (Euler–Lagrange); order 7 is not."""
    for i in range(1, len(minsnap.times)):
        for k in range(0, 7):
            left, right = _t_derivative(minsnap, i - 1, k, 1.0), _t_derivative(minsnap, i, k, 0.0)
            tol = 1e-8 if k <= 4 else 1e-7
            assert np.max(np.abs(left - right)) <= tol * max(1.0, np.max(np.abs(left))), (i, k, left, right)
        assert np.max(np.abs(_t_derivative(minsnap, i - 1, 7, 1.0) - _t_derivative(minsnap, i, 7, 0.0))) > 1e-3
    # the sampled derivatives (Horner) agree with the coefficients' on each side of a junction
    t = float(minsnap.knots[2])
    for eps in (-1e-9, 1e-9):
        assert np.allclose(_flat(minsnap.sample(t + eps))[:3], minsnap.points[2, :3], atol=1e-8)


def test_min_snap_is_at_rest_at_both_ends(minsnap):
    for s in (minsnap.sample(0.0), minsnap.sample(minsnap.duration - 1e-12), minsnap.sample(minsnap.duration + 5)):
        assert max(map(abs, (*s.vel, *s.acc, *s.jerk, s.yaw_rate, s.yaw_acc))) < 1e-8, s
    end = minsnap.sample(minsnap.duration + 5.0)
    assert np.allclose([*end.pos, end.yaw], POINTS[-1], atol=1e-12)


def test_min_snap_of_two_waypoints_is_the_rest_to_rest_polynomial():
    """x(τ) = x₀ + Δ(35τ⁴ − 84τ⁵ + 70τ⁶ − 20τ⁷): the closed form of one rest-to-rest segment."""
    a, b, T = np.array([0.5, -1.0, 1.0, 0.2]), np.array([2.5, 0.5, 0.0, 1.4]), 3.0
    ms = MinSnap(np.array([a, b]), [T])
    for tau in np.linspace(0.0, 1.0, 23):
        want = a + (b - a) * (35 * tau**4 - 84 * tau**5 + 70 * tau**6 - 20 * tau**7)
        want_v = (b - a) * (140 * tau**3 - 420 * tau**4 + 420 * tau**5 - 140 * tau**6) / T
        s = ms.sample(tau * T)
        assert np.max(np.abs(np.array([*s.pos, s.yaw]) - want)) < 1e-12, tau
        assert np.max(np.abs(np.array([*s.vel, s.yaw_rate]) - want_v)) < 1e-11, tau


def test_min_snap_time_allocation():
    ms = MinSnap.at_speed(POINTS, 2.0)
    L = np.linalg.norm(np.diff(POINTS[:, :3], axis=0), axis=1)
    assert np.allclose(ms.times, np.maximum(L / 2.0, 0.5))
    ms = MinSnap(POINTS, [1, 2, 3, 4, 5])
    assert np.allclose(ms.knots, [0, 1, 3, 6, 10, 15])


TRAJECTORIES = {
    "minsnap": MinSnap.at_speed(POINTS, 1.2),
    "circle": Circle((0.2, -0.1, 1.0), 0.3, radius=1.5, speed=2.0, laps=1.5, ramp_s=2.0, yaw="tangent"),
    "lissajous": Lissajous((0.0, 0.0, 1.0), 0.0, (1.5, 0.75), 4.5, laps=2, ramp_s=2.0, yaw="tangent"),
    "lissajous_constant_yaw": Lissajous((0.0, 0.0, 1.0), 0.4, (1.0, 1.0), 6.0, laps=1, ramp_s=1.0),
}


@pytest.mark.parametrize("name", TRAJECTORIES)
def test_derivatives_match_central_differences(name):
    """(f(t + h) − f(t − h)) / 2h with h = 1e-5 s against the next derivative (truncation h²/6 |f‴| ≲ 1e-8 here,
    round-off ≲ 1e-9; bound 1e-6 relative), position to snap and yaw to its acceleration, across ramps and
    segments."""
    tr, h = TRAJECTORIES[name], 1e-5
    for t in np.linspace(h, tr.duration - h, 301):
        lo, mid, hi = _flat(tr.sample(t - h)), _flat(tr.sample(t)), _flat(tr.sample(t + h))
        fd = (hi - lo) / (2 * h)
        for d, v in ((slice(0, 3), slice(3, 6)), (slice(3, 6), slice(6, 9)), (slice(6, 9), slice(9, 12)),
                     (slice(9, 12), slice(12, 15)), (slice(15, 16), slice(16, 17)), (slice(16, 17), slice(17, 18))):
            assert np.max(np.abs(fd[d] - mid[v])) <= 1e-6 * (1.0 + np.max(np.abs(mid[v]))), (name, t, d)


def test_closed_curves_start_at_rest_at_the_start_and_end_there():
    for tr in (TRAJECTORIES["circle"], TRAJECTORIES["lissajous"]):
        s0 = tr.sample(0.0)
        assert np.allclose(s0.pos, tr.start) and max(map(abs, (*s0.vel, *s0.acc, *s0.jerk, *s0.snap))) == 0.0
        assert s0.yaw == tr.yaw0
    lis = TRAJECTORIES["lissajous"]  # whole laps: back at the start
    assert np.allclose(lis.sample(lis.duration + 1.0).pos, lis.start, atol=1e-12)


def test_circle_speed_and_centripetal_acceleration_after_the_ramp():
    c = TRAJECTORIES["circle"]
    v, r = 2.0, 1.5
    centre = np.array(c.start) - np.array([r, 0.0, 0.0])
    for t in np.linspace(c.ramp_s, c.duration - c.ramp_s, 37):
        s = c.sample(t)
        assert abs(np.linalg.norm(s.vel) - v) < 1e-12 and abs(np.linalg.norm(s.acc) - v * v / r) < 1e-12
        assert abs(np.linalg.norm(np.array(s.pos) - centre) - r) < 1e-12
        assert np.allclose(np.array(s.acc), -(v / r) ** 2 * (np.array(s.pos) - centre), atol=1e-12)  # inward
        assert abs(np.linalg.norm(s.jerk) - v**3 / r**2) < 1e-12 and abs(s.yaw_rate - v / r) < 1e-12
        heading = np.array([math.cos(s.yaw - 0.3 + math.pi / 2), math.sin(s.yaw - 0.3 + math.pi / 2)])
        assert np.allclose(heading, np.array(s.vel[:2]) / v, atol=1e-12)  # tangent yaw: Ψ₀ + (θ + π/2) − π/2


def test_lissajous_closed_form():
    """ξ = ξ₀ + (A sin ωt′, B sin 2ωt′, 0), t′ the warped time: on the cruise θ = ωT_r/2 + ω(t − T_r)."""
    L = TRAJECTORIES["lissajous"]
    (A, B), w, Tr = L.amplitude, L.omega, L.ramp_s
    for t in np.linspace(Tr, L.duration - Tr, 41):
        th = 0.5 * w * Tr + w * (t - Tr)
        s = L.sample(t)
        assert np.allclose(s.pos, (A * math.sin(th), B * math.sin(2 * th), 1.0), atol=1e-12)
        assert np.allclose(s.vel, (A * w * math.cos(th), 2 * B * w * math.cos(2 * th), 0.0), atol=1e-12)
        assert np.allclose(s.acc, (-A * w**2 * math.sin(th), -4 * B * w**2 * math.sin(2 * th), 0.0), atol=1e-12)
        assert np.allclose(s.jerk, (-A * w**3 * math.cos(th), -8 * B * w**3 * math.cos(2 * th), 0.0), atol=1e-11)
        assert np.allclose(s.snap, (A * w**4 * math.sin(th), 16 * B * w**4 * math.sin(2 * th), 0.0), atol=1e-10)
        vx, vy = s.vel[0], s.vel[1]  # tangent yaw, from Ψ₀ = 0 = α(0) − α(0): along the velocity
        assert abs(math.remainder(s.yaw + L.start_tangent - math.atan2(vy, vx), 2 * math.pi)) < 1e-12


# --- SE(3): Ω_c from the jerk

def _rpy(R) -> tuple:
    R = np.asarray(R)
    return (math.atan2(R[2, 1], R[2, 2]), -math.asin(R[2, 0]), math.atan2(R[1, 0], R[0, 0]))


def _reference(tr, t) -> Reference:
    s = tr.sample(t)
    return Reference(s.pos, s.vel, s.acc, s.yaw, s.yaw_rate, s.yaw_acc, s.jerk, s.snap)


def _on_reference(c, p, ref, Om=(0.0, 0.0, 0.0)):
    """The law on the reference (e_x = e_v = 0) with the attitude R = R_c: returns R_c and Ω_c = Ω − e_Ω."""
    s = State(ref.pos, ref.vel, (0.0, 0.0, ref.yaw), (0.0, 0.0, 0.0), (p.hover_speed,) * 4, (0.0,) * 3, 0.0)
    Rc = c.law(s, ref)[2]
    s = s._replace(rpy=_rpy(Rc), omega_B=tuple(Om))
    f, M, Rc2, eR, eW = c.law(s, ref)
    return np.array(Rc2), np.array(Om) - np.array(eW)


def test_se3_body_rate_on_a_level_circle_is_the_closed_form():
    """Circle at v = 2 m/s, r = 1.5 m, heading on the tangent: R_c turns rigidly about e_z at ω = v/r, so in R_c's
    axes Ω_c = ω (0, −sin α, cos α) with tan α = v²/(r g) (the thrust tilted inwards); without the jerk the law
    takes (0, 0, Ψ̇_d) = (0, 0, ω) instead."""
    p = QuadParams()
    c = SE3Controller(p, 0.01)
    w = 2.0 / 1.5
    alpha = math.atan(w * w * 1.5 / p.vehicle.g)
    # heading offset from the tangent by 0.3 − π/2 (the circle's Ψ₀): still a rigid turn about e_z, Ω_c = ω R_cᵀ e_z
    Rc, Om_c = _on_reference(c, p, _reference(TRAJECTORIES["circle"], 5.0))
    assert np.allclose(Om_c, w * Rc[2], atol=1e-12), (Om_c, Rc)
    circle = Circle((0.0, 0.0, 1.0), math.pi / 2, radius=1.5, speed=2.0, laps=1.5, ramp_s=2.0, yaw="tangent")
    ref = _reference(circle, 5.0)  # Ψ₀ = α(0) = π/2: the heading on the tangent
    Rc, Om_c = _on_reference(c, p, ref)
    assert np.allclose(Om_c, w * np.array([0.0, -math.sin(alpha), math.cos(alpha)]), atol=1e-12), Om_c
    _, Om_plain = _on_reference(c, p, ref._replace(jerk=None, snap=None))
    assert np.allclose(Om_plain, (0.0, 0.0, w), atol=1e-12) and np.max(np.abs(Om_plain - Om_c)) > 0.3
    _, dOm = flat_rates(float(np.linalg.norm(np.array(ref.acc) + (0, 0, p.vehicle.g))), Rc[:, 0], Rc[:, 1], Rc[:, 2],
                        ref.yaw, ref.yaw_rate, ref.yaw_acc, ref.jerk, ref.snap)
    assert max(map(abs, dOm)) < 1e-12  # a constant rate about a fixed axis


@pytest.mark.parametrize("name", ["lissajous", "lissajous_constant_yaw", "minsnap"])
def test_se3_flat_rates_are_the_derivatives_of_R_c_along_the_reference(name):
    """Ω_c = (R_cᵀ Ṙ_c)^∨ and Ω̇_c = dΩ_c/dt by central differences of R_c(t) on the reference (h = 1e-4 s)."""
    p = QuadParams()
    c = SE3Controller(p, 0.01)
    tr, h = TRAJECTORIES[name], 1e-4
    g = np.array([0.0, 0.0, p.vehicle.g])
    for t in np.linspace(0.2, tr.duration - 0.2, 25):
        Rm, R0, Rp = (_on_reference(c, p, _reference(tr, t + d))[0] for d in (-h, 0.0, h))
        W = R0.T @ (Rp - Rm) / (2 * h)
        ref = _reference(tr, t)
        Om, dOm = flat_rates(float(np.linalg.norm(np.array(ref.acc) + g)), R0[:, 0], R0[:, 1], R0[:, 2], ref.yaw,
                             ref.yaw_rate, ref.yaw_acc, ref.jerk, ref.snap)
        assert np.allclose(Om, (W[2, 1], W[0, 2], W[1, 0]), atol=1e-6), (t, Om, W)
        Om_of = [flat_rates(float(np.linalg.norm(np.array(r.acc) + g)), R[:, 0], R[:, 1], R[:, 2], r.yaw, r.yaw_rate,
                            r.yaw_acc, r.jerk)[0]
                 for r, R in ((_reference(tr, t + d), _on_reference(c, p, _reference(tr, t + d))[0]) for d in (-h, h))]
        assert np.allclose(dOm, (np.array(Om_of[1]) - np.array(Om_of[0])) / (2 * h), atol=1e-5), t
        assert np.allclose(_on_reference(c, p, ref)[1], Om, atol=1e-12)  # the law uses them


def test_se3_without_jerk_is_unchanged_and_the_setting_turns_it_off():
    p = QuadParams()
    ref = _reference(TRAJECTORIES["lissajous"], 3.0)
    s = State((0.1, 0.0, 1.0), (1.0, 0.5, 0.0), (0.1, -0.1, 0.2), (0.0, 0.0, 0.0), (p.hover_speed,) * 4,
              (0.1, 0.2, 0.0), 0.0)
    on = SE3Controller(p, 0.01).law(s, ref)
    plain = SE3Controller(p, 0.01).law(s, ref._replace(jerk=None, snap=None))
    off = SE3Controller(p, 0.01, SE3Controller.Settings(jerk_feedforward=False)).law(s, ref)
    assert off == plain and on[1] != plain[1] and on[4] != plain[4]
    assert on[0] == plain[0] and on[2] == plain[2]  # f and R_c do not depend on the jerk


# --- the guidance objects and the scenario key

def test_reference_filter_references_carry_no_jerk():
    sc = Scenario(name="t", waypoints=((1.0, 0.0, 0.5, 0.0),), duration=1.0)
    tracker, filt = make_guidance(sc)
    filt.load()
    ref = filt.reference_step(tracker.update((0.0, 0.0, 0.0), 0.0))
    assert ref.jerk is None and ref.snap is None and len(ref) == 8
    assert Reference.from_filter(filt.outputs()).jerk is None and Reference.hold((0, 0, 0), 0).snap is None


def test_trajectory_guidance_in_the_loops_interface():
    sc = Scenario(name="t", waypoints=((1.0, 0.0, 0.5, 0.0), (1.0, 1.0, 0.5, 0.5)), duration=10.0,
                  trajectory={"kind": "minsnap", "segment_times": [2.0, 3.0]})
    tracker, ref = make_guidance(sc)
    assert isinstance(tracker, TrajectoryTracker) and isinstance(ref, TrajectoryReference)
    assert ref.impl == "trajectory" and tracker.waypoints.shape == (3, 4)
    events = []
    for k in range(600):
        target = tracker.update((0.0, 0.0, 0.0), 0.0)
        r = ref.reference_step(target)
        assert target == (*r.pos, r.yaw)
        if tracker.event is not None:
            events.append((k, tracker.event))
    assert events == [(200, 1), (500, 2)] and tracker.reached == 2 and tracker.done
    assert np.allclose(r.pos, (1.0, 1.0, 0.5)) and r.jerk == (0.0, 0.0, 0.0)


def test_closed_curve_guidance_counts_the_end():
    sc = Scenario(name="t", waypoints=((0.0, 0.0, 1.0, 0.0),), duration=5.0, initial_position=(0.0, 0.0, 1.0),
                  trajectory={"kind": "circle", "radius": 1.0, "speed": 2.0, "laps": 1, "ramp_s": 1.0})
    tracker, ref = make_guidance(sc)
    traj = tracker.trajectory
    assert tracker.waypoints.shape == (2, 4) and abs(traj.duration - (math.pi + 1.0)) < 1e-12
    n_end = math.ceil(traj.duration / sc.control_dt - 1e-9)
    for k in range(n_end + 2):
        tracker.update((0, 0, 0), 0.0)
        if k < n_end:
            assert tracker.reached == 0
    assert tracker.reached == 1 and tracker.done


def test_scenario_key_defaults_overrides_and_to_dict():
    base = Scenario(name="t", waypoints=((1.0, 0.0, 0.5, 0.0),), duration=2.0)
    assert base.trajectory is None and "trajectory" not in base.to_dict()
    sc = base.with_overrides({"trajectory.kind": "circle", "trajectory.radius": 0.5})
    assert sc.trajectory == {"kind": "circle", "radius": 0.5} and sc.to_dict()["trajectory"] == sc.trajectory
    sc2 = sc.with_overrides({"trajectory.speed": 1.5})
    assert sc2.trajectory == {"kind": "circle", "radius": 0.5, "speed": 1.5}
    assert sc2.with_overrides({"trajectory": "none"}).trajectory is None
    assert base.with_overrides({"trajectory": {"kind": "lissajous", "amplitude": [1, 1]}}).trajectory["kind"] == "lissajous"
    spec = trajectory_spec({"kind": "lissajous"}, 1)
    assert spec == {"kind": "lissajous", "amplitude": (1.0, 0.5), "period": 8.0, "laps": 1.0, "ramp_s": 2.0,
                    "yaw": "constant"}
    traj, points = build_trajectory(trajectory_spec({"kind": "minsnap", "yaw": "constant"}, 2), (0, 0, 0), 0.7,
                                    ((1, 0, 0, 0.0), (2, 0, 0, 2.0)))
    assert np.all(points[:, 3] == 0.7) and traj.sample(1.3).yaw_rate == 0.0


@pytest.mark.parametrize("table, words", [
    ({"kind": "spline"}, ["trajectory.kind", "minsnap, circle, lissajous", "'spline'"]),
    ({"radius": 1.0}, ["trajectory.kind", "None"]),
    ({"kind": "circle", "radius": 1.0, "amplitude": [1, 1]}, ["trajectory", "unknown key 'amplitude'", "'circle'",
                                                               "radius"]),
    ({"kind": "circle", "speed": -1.0}, ["trajectory.speed", "positive", "m/s", "-1.0"]),
    ({"kind": "minsnap", "speed": 0}, ["trajectory.speed", "positive", "0"]),
    ({"kind": "minsnap", "segment_times": [1.0]}, ["trajectory.segment_times", "2 positive numbers", "[1.0]"]),
    ({"kind": "minsnap", "segment_times": [1.0, 2.0], "speed": 1.0}, ["trajectory.segment_times", "both"]),
    ({"kind": "lissajous", "amplitude": [1.0]}, ["trajectory.amplitude", "2 positive numbers"]),
    ({"kind": "lissajous", "period": "fast"}, ["trajectory.period", "positive", "'fast'"]),
    ({"kind": "lissajous", "yaw": "waypoints"}, ["trajectory.yaw", "constant, tangent", "'waypoints'"]),
    ({"kind": "circle", "laps": 0.5, "ramp_s": 5.0, "speed": 1.0}, ["trajectory.ramp_s", "at most", "5.0"]),
    ("circle", ["trajectory", "expected a table", "'circle'"]),
])
def test_bad_trajectory_input_is_a_one_line_error_naming_the_field(table, words):
    with pytest.raises(ValueError) as exc:
        Scenario(name="t", waypoints=((1.0, 0.0, 0.5, 0.0), (0.0, 1.0, 0.5, 0.0)), duration=2.0, trajectory=table)
    msg = str(exc.value)
    assert "\n" not in msg and all(w in msg for w in words), msg

"""EKF1, EKF2, transform (57) and the cascade: closed-form steady states, Jacobians, the filterpy reference,
latency replay, malformed input."""

import math

import numpy as np
import pytest

from oracles.cascade import OracleCascade
from oracles.cascade import accel_transform as numpy_accel_transform
from oracles.cascade import coupling_block as numpy_coupling_block
from oracles.filters import AttitudeEKF, PositionEKF, accel_transform
from qsim.estimation import CascadeEstimator, EstimatorConfig
from qsim import _jit
from qsim.estimation import _kernels as K
from qsim.params import QuadParams, load_params
from qsim.plant.mujoco_plant import MujocoPlant
from qsim.kinematics import R_r_inv, R_t
from qsim.sensors import Measurement

I3 = np.eye(3)
RT_LEVEL = (1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0)


# up to 60000 interpreted steps of the covariance loops take minutes: interpreted (NUMBA_DISABLE_JIT=1), the same
# update and covariance functions are checked against filterpy and bit for bit against the compiled run below
_COMPILED_ONLY = pytest.mark.skipif(_jit.jit_disabled(), reason="60000 filter steps, minutes when interpreted")


def _steady_state(r1: float, r2: float, steps: int = 60000, block: int = 1000, rtol: float = 1e-7):
    """Run both filters with A_s = I, level, at rest, vision every 10 ms, until Σ is stationary; return the
    gains K = Σ⁻Cᵀ(CΣ⁻Cᵀ + R)⁻¹ of the last update and the posterior Σ.

    Stationary: no element of either prior Σ⁻ moved by more than ``rtol`` (relative) over the last ``block``
    steps (at most ``steps``). Σ converges geometrically; its slowest mode (EKF1's bias) has a time constant of
    about 2000 steps (measured: K1's bias gain is 1.5e-2 off at 10 000 steps, 1e-4 at 20 000), so a block moves
    it by at least 1 − e^(−1/2) ≈ 40 % of what is left and what is left is below 1.6 × rtol ≈ 2e-7 relative:
    four orders under the tolerances below (≥ 0.35 % of each value). About 33 000 steps instead of 60 000."""
    e1 = AttitudeEKF(I3, 0.02**2, 5e-4**2, [0.0] * 6, np.diag([math.radians(1) ** 2] * 3 + [1e-4] * 3))
    e2 = PositionEKF(I3, 0.01**2, 2e-3**2, 2.5e-3**2, [0.0] * 9, np.diag([0.01] * 6 + [4e-4] * 3))
    last = None
    for k in range(1, steps + 1):
        e1.predict((0.0, 0.0, 0.0), 0.01)
        e2.predict((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), RT_LEVEL, 0.01)
        P1, P2 = e1.P.copy(), e2.P.copy()
        e1.update((0.0, 0.0, 0.0), r1)
        e2.update((0.0, 0.0, 0.0), r2)
        if k % block == 0:
            now = np.concatenate([P1.ravel(), P2.ravel()])
            if last is not None and np.all(np.abs(now - last) <= rtol * np.abs(now)):
                break
            last = now
    K1 = P1[:, :3] @ np.linalg.inv(P1[:3, :3] + r1 * I3)
    K2 = P2[:, 6:] @ np.linalg.inv(P2[6:, 6:] + r2 * I3)
    return K1, K2, e1.P, e2.P


@_COMPILED_ONLY
def test_steady_state_gains_match_equations_section4():
    """docs/equations.md §4 (an independent computation): EKF1 gain (η, b) = (0.011638, −0.000285), posterior
    std 0.1079°, 3.20e-4 rad/s; EKF2 gain (v, a_b, ζ) = (0.006947, −0.000994, 0.011814), std 1.7 mm/s,
    5.29e-4 m/s², 2.17 mm (Table 4, R_z = σ_η I / σ_ξ I, vision at 100 Hz). Tolerance: the table's last digit."""
    K1, K2, P1, P2 = _steady_state(math.radians(1) ** 2, 0.02**2)
    checks = [
        (K1[0, 0], 0.011638, 1e-6), (K1[3, 0], -0.000285, 1e-6),
        (math.degrees(math.sqrt(P1[0, 0])), 0.1079, 1e-4), (math.sqrt(P1[3, 3]), 3.20e-4, 1e-6),
        (K2[0, 0], 0.006947, 1e-6), (K2[3, 0], -0.000994, 1e-6), (K2[6, 0], 0.011814, 1e-6),
        (math.sqrt(P2[0, 0]), 1.7e-3, 1e-4), (math.sqrt(P2[3, 3]), 5.29e-4, 1e-6), (math.sqrt(P2[6, 6]), 2.17e-3, 1e-5),
    ]
    for got, want, tol in checks:
        assert abs(got - want) <= tol, f"steady state {got:.6g}, docs/equations.md §4 says {want:g} (tol {tol:g})"
    # the axes decouple: the gain of one axis' innovation on another axis' state is zero
    assert abs(K1[1, 0]) < 1e-12 and abs(K2[1, 0]) < 1e-12, f"cross-axis gains {K1[1, 0]:.2e}, {K2[1, 0]:.2e}"


@_COMPILED_ONLY
def test_literal_table4_reading_gains_match_equations_section4():
    """The literal "9e-6 σ" reading of R (§3.3): EKF1 gain (0.939518, −0.023485), EKF2 (1.400642, −0.265648,
    0.364882), docs/equations.md §4."""
    cfg = EstimatorConfig(literal_table4_R=True)
    K1, K2, _, _ = _steady_state(cfg.R_attitude, cfg.R_position)
    for got, want in [(K1[0, 0], 0.939518), (K1[3, 0], -0.023485), (K2[0, 0], 1.400642), (K2[3, 0], -0.265648),
                      (K2[6, 0], 0.364882)]:
        assert abs(got - want) < 2e-6, f"literal-R steady-state gain {got:.6f}, docs/equations.md §4 says {want}"


def _blocks(x, u, As, T):
    """EKF1's model (the compiled ekf1_model with omega_hat): (x_new (6), rows 0-2 of F (18))."""
    w = K.omega_hat(np.ascontiguousarray(As), *map(float, u), *map(float, x[3:]))
    phi, th = float(x[0]), float(x[1])
    eta, Frows, _ = K.ekf1_model(np.ascontiguousarray(As), *map(float, x[:3]), math.sin(phi), math.cos(phi),
                                 math.sin(th), math.cos(th), *w, T, 1.0)
    return (*eta, *x[3:]), Frows


def _f1(x, u, As, T):
    return np.array(_blocks(list(x), u, As, T)[0])


@pytest.mark.parametrize("seed", range(5))
def test_ekf1_jacobian_matches_finite_differences(seed):
    """F of eq. (50) (with J of §2.6) against central differences of f, eq. (49), at random states and
    inputs; step 1e-6 gives O(1e-12) truncation and ~1e-10 round-off."""
    rng = np.random.default_rng(seed)
    As = R_t(rng.normal(0, 0.1, 3))
    x = np.concatenate([rng.normal(0, 0.4, 3), rng.normal(0, 0.05, 3)])
    u, T = tuple(rng.normal(0, 1.0, 3)), 0.01
    _, Frows = _blocks(list(x), u, As, T)
    F = np.vstack([np.array(Frows).reshape(3, 6), np.hstack([np.zeros((3, 3)), I3])])
    h = 1e-6
    Fd = np.column_stack([(_f1(x + h * e, u, As, T) - _f1(x - h * e, u, As, T)) / (2 * h) for e in np.eye(6)])
    err = np.max(np.abs(F - Fd))
    assert err < 1e-8, f"analytic F vs finite differences: max err {err:.2e}\n{F}\n{Fd}"
    # and f itself is eq. (49) with R_r⁻¹ (E18), not R_r
    want = np.concatenate([x[:3] + T * R_r_inv(x[:3]) @ As @ (np.array(u) - x[3:]), x[3:]])
    assert np.max(np.abs(_f1(x, u, As, T) - want)) < 1e-14


def _feed_pair(ests, seed: int, latency_steps: int):
    rng = np.random.default_rng(seed)
    for k in range(300):
        t = k * 0.01
        g, a = rng.normal(0, 0.3, 3), rng.normal(0, 0.5, 3) + [0, 0, 9.81]
        for e in ests:
            e.imu(t, g, a)
        j = k - latency_steps
        if j >= 0 and j % 4 == 0:
            r = np.random.default_rng((seed, j))
            pos, rpy = r.normal(0, 0.1, 3), r.normal(0, 0.1, 3)
            for e in ests:
                e.vision(j * 0.01, pos, rpy)


def test_the_cascade_equals_the_filterpy_oracle():
    """The cascade (its one implementation, the kernels) against the oracle of ``tests/oracles/cascade.py``
    (filterpy's ExtendedKalmanFilter subclasses in the cascade's step order, transform and coupling in numpy) on
    identical inputs (random rates, accelerations, late vision with replay): equal to 1e-12 (relative to the
    entries' size), also in the outputs the controller takes."""
    p = load_params("paper")
    kw = dict(rpy0=(0.1, -0.05, 0.3), position0=(1, 2, 3), max_latency_s=0.05)
    fast = CascadeEstimator(p, EstimatorConfig(), **kw)
    ref = OracleCascade(p, EstimatorConfig(), **kw)
    _feed_pair([fast, ref], 1, latency_steps=3)
    assert fast.replayed_steps > 100 and fast.replayed_steps == ref.replayed_steps, "the replay path was not exercised"
    for a, b, name in [(fast.ekf1, ref.ekf1, "EKF1"), (fast.ekf2, ref.ekf2, "EKF2")]:
        dx = np.max(np.abs(np.array(a.state) - np.array(b.state)))
        dP = np.max(np.abs(a.P - b.P)) / np.max(np.abs(b.P))
        assert dx < 1e-12 and dP < 1e-12, f"{name}: cascade vs oracle state diff {dx:.2e}, covariance rel. diff {dP:.2e}"
    for got, want, what in zip(fast.outputs(), ref.outputs(), ("position", "velocity", "rpy", "rpy_rate", "omega")):
        assert np.max(np.abs(np.array(got) - want)) < 1e-12, what


@pytest.mark.parametrize("seed", range(3))
def test_the_compiled_transform_and_coupling_equal_their_numpy_oracles(seed):
    """Transform (57) and the coupling noise κT²J_gΣ_ηJ_gᵀ of the kernels against the oracle's numpy forms (R_t
    from scipy's rotations, J_g written out) at random attitudes, rates and covariances: 1e-12."""
    rng = np.random.default_rng(seed)
    eta, w, beta = rng.normal(0, 0.4, 3), rng.normal(0, 1.0, 3), rng.normal(0, 3.0, 3)
    a_s, ps, As = rng.normal(0, 3.0, 3) + [0, 0, 9.81], rng.normal(0, 0.05, 3), R_t(rng.normal(0, 0.1, 3))
    got, _ = accel_transform(tuple(a_s), tuple(w), tuple(beta), tuple(eta), tuple(As.ravel()), tuple(ps), 9.81)
    assert np.max(np.abs(np.array(got) - numpy_accel_transform(a_s, w, beta, eta, As, ps, 9.81))) < 1e-12
    A = rng.normal(0, 1e-2, (6, 6))
    P1 = A @ A.T
    phi, th = eta[0], eta[1]
    e00, e01, e02, e11, e12, e22 = K.coupling_block(np.ascontiguousarray(P1[0:2, 0:2]), 9.81, math.sin(phi),
                                                    math.cos(phi), math.sin(th), math.cos(th), 0.01,
                                                    math.exp(-0.01 / 0.873))
    want = numpy_coupling_block(eta, P1, 9.81, 0.01, 0.873)
    got = np.array([[e00, e01, e02], [e01, e11, e12], [e02, e12, e22]])
    assert np.max(np.abs(got - want)) <= 1e-12 * np.max(np.abs(want)), (got, want)


def test_late_vision_fused_at_its_time_equals_on_time_fusion():
    """A vision sample that arrives 3 IMU periods late is fused at its measurement time by replaying the IMU:
    after the replay the estimate equals that of a filter that got the same sample on time (1e-12)."""
    p = load_params("paper")
    on_time = CascadeEstimator(p, max_latency_s=0.0)
    late = CascadeEstimator(p, max_latency_s=0.05)
    rng = np.random.default_rng(4)
    for k in range(200):
        t = k * 0.01
        g, a = rng.normal(0, 0.3, 3), rng.normal(0, 0.5, 3) + [0, 0, 9.81]
        on_time.imu(t, g, a)
        late.imu(t, g, a)
        if k % 4 == 0:
            pos, rpy = rng.normal(0, 0.1, 3), rng.normal(0, 0.1, 3)
            on_time.vision(t, pos, rpy)
            pending = (t, pos, rpy)
        if k % 4 == 3:  # the sample taken 3 periods ago arrives now
            late.vision(*pending)
            for a_, b_ in [(on_time.ekf1, late.ekf1), (on_time.ekf2, late.ekf2)]:
                d = max(np.max(np.abs(np.array(a_.state) - np.array(b_.state))), np.max(np.abs(a_.P - b_.P)))
                assert d < 1e-12, f"t = {t:.2f} s: late (replayed) vs on-time fusion differ by {d:.2e}"
    assert late.replayed_steps == 50 * 3, f"replayed {late.replayed_steps} steps, expected 3 per vision sample"


def test_vision_older_than_the_replay_window_is_rejected():
    p = load_params("paper")
    est = CascadeEstimator(p, EstimatorConfig(replay_window_s=0.1), max_latency_s=0.05)
    for k in range(50):
        est.imu(k * 0.01, (0, 0, 0), (0, 0, 9.81))
    before = (list(est.ekf1.state), est.ekf2.P.copy())
    assert est.vision(0.2, (1, 1, 1), (0.1, 0, 0)) is False
    assert est.stale == 1
    assert est.ekf1.state == before[0] and np.array_equal(est.ekf2.P, before[1]), "a stale sample changed the filter"


@pytest.mark.parametrize("bad, why", [
    (Measurement(0.1, 0.1, "vision", (0.0, float("nan"), 0.0, 0.0, 0.0, 0.0)), "NaN"),
    (Measurement(0.1, 0.1, "vision", (0.0, 0.0, 0.0)), "wrong length"),
    (Measurement(0.1, 0.1, "imu", (0.0, 0.0, float("inf"), 0.0, 0.0, 9.81)), "inf"),
    ((0.1, 0.1, "vision", (0.0,) * 6), "not a Measurement"),
])
def test_malformed_measurements_are_counted_and_never_fused(bad, why):
    est = CascadeEstimator(load_params("paper"))
    est.imu(0.0, (0, 0, 0), (0, 0, 9.81))
    est.imu(0.1, (0, 0, 0), (0, 0, 9.81))
    x1, P2 = list(est.ekf1.state), est.ekf2.P.copy()
    assert est.feed(bad) is False, f"{why}: accepted"
    assert sum(est.rejected.values()) == 1, f"{why}: rejected counter {dict(est.rejected)}"
    assert est.ekf1.state == x1 and np.array_equal(est.ekf2.P, P2), f"{why}: the filter changed"
    assert est.vision_updates == 0


def test_without_vision_the_filters_coast_and_their_covariance_grows():
    """Predict-only: the position and attitude variances grow every step; one vision sample shrinks them."""
    est = CascadeEstimator(load_params("paper"))
    var = []
    for k in range(100):
        est.imu(k * 0.01, (0, 0, 0), (0, 0, 9.81))
        var.append((est.ekf1.P[0, 0], est.ekf2.P[6, 6]))
    var = np.array(var)
    assert np.all(np.diff(var[1:], axis=0) > 0), "covariance did not grow while coasting"
    est.vision(0.99, (0, 0, 0), (0, 0, 0))
    assert est.ekf1.P[0, 0] < var[-1, 0] and est.ekf2.P[6, 6] < var[-1, 1]


def test_accel_transform_at_rest_and_level_is_zero():
    """docs/equations.md §4: ideal accelerometer level at rest with A_s = I reads (0, 0, +9.81) and a_t = 0."""
    a_t, Rt = accel_transform((0.0, 0.0, 9.81), (0, 0, 0), (0, 0, 0), (0, 0, 0), RT_LEVEL, (0.02, -0.01, 0.03), 9.81)
    assert max(map(abs, a_t)) < 1e-15 and Rt == RT_LEVEL


def test_accel_transform_inverts_mujocos_accelerometer():
    """On the MuJoCo plant, rotating and accelerating with the default mount (A_s ≠ I, p_s ≠ 0): eq. (57) with the
    true ω, β = ω̇ and η applied to MuJoCo's own accelerometer reading gives the CoG acceleration R_tᵀ ζ̈ of
    MuJoCo's qacc. Only round-off separates them (same instant, no integration): 1e-9 m/s²."""
    p = QuadParams()
    plant = MujocoPlant(p)
    plant.reset(position=(0, 0, 1), rpy=(0.3, -0.2, 0.5), velocity=(0.5, -0.3, 0.2), body_rates=(1.5, -2.0, 0.8))
    u = [p.hover_voltage + d for d in (2.0, -1.0, 0.5, -1.5)]
    qacc = plant.accelerations(u)
    s = plant.state
    assert np.linalg.norm(qacc[3:6]) > 1.0, "the test needs an angular acceleration"
    a_t, _ = accel_transform(tuple(s.specific_force_S), tuple(s.omega_B), tuple(qacc[3:6]), tuple(s.rpy),
                             tuple(R_t(p.imu.rpy).ravel()), p.imu.position_B, p.vehicle.g)
    want = R_t(s.rpy).T @ qacc[0:3]
    err = np.max(np.abs(np.array(a_t) - want))
    assert err < 1e-9, f"a_t {a_t} vs R_tᵀζ̈ {want}: {err:.2e} m/s²"


def test_sampled_initial_error_needs_a_generator_and_config_errors_name_the_field():
    with pytest.raises(ValueError, match="initial_error"):
        CascadeEstimator(load_params("paper"), EstimatorConfig(initial_error="sample"))
    with pytest.raises(ValueError, match=r"estimator\.vision_position_std: expected a positive number"):
        EstimatorConfig(vision_position_std=0.0)
    with pytest.raises(ValueError, match=r"estimator: unknown key 'gyro_noise'"):
        EstimatorConfig.from_mapping({"gyro_noise": 1.0})


def _random_flat_state(rng):
    from qsim.estimation import _kernels as K

    X = np.zeros(K.NX)
    A1, A2 = rng.normal(size=(6, 6)), rng.normal(size=(9, 9))
    X[K.X_X1:K.X_X1 + 6] = rng.normal(0, 0.3, 6)
    X[K.X_P1:K.X_P1 + 36] = (A1 @ A1.T * 1e-4 + np.eye(6) * 1e-5).ravel()
    X[K.X_X2:K.X_X2 + 9] = rng.normal(0, 0.5, 9)
    X[K.X_P2:K.X_P2 + 81] = (A2 @ A2.T * 1e-3 + np.eye(9) * 1e-5).ravel()
    X[K.X_WP:K.X_WP + 3] = rng.normal(0, 0.5, 3)
    X[K.X_HP] = float(rng.integers(0, 2))
    C = np.zeros(K.NC)
    C[K.C_AS:K.C_AS + 9] = R_t(rng.normal(0, 0.1, 3)).ravel()
    C[K.C_PS:K.C_PS + 3] = rng.normal(0, 0.03, 3)
    C[K.C_C:K.C_C + 7] = (9.81, 4e-4, 2.5e-7, 1e-4, 4e-6, 6.25e-6, 0.873 if rng.random() < 0.5 else -1.0)
    C[K.C_R1], C[K.C_R2] = 3e-4, 4e-4
    return X, C


@pytest.mark.parametrize("seed", range(4))
def test_flat_state_kernels_equal_their_python_code_bit_for_bit(seed):
    """The compiled IMU step, vision fusion, outputs and record on the flat state: exactly the numbers of
    the same functions run as Python (which call the compiled propagate/update: the glue is what is
    compared, and the outputs' trigonometry)."""
    from qsim.estimation import _kernels as K

    if not K.AVAILABLE:
        pytest.skip("numba is not installed")
    rng = np.random.default_rng(seed)
    X, C = _random_flat_state(rng)
    v = tuple(rng.normal(0, 0.5, 6).tolist())
    pos, rpy = tuple(rng.normal(0, 0.5, 3).tolist()), (0.1, -0.2, 3.1 + 0.5 * rng.random())  # yaw wraps
    runs = []
    for imu_step, fuse, outputs, record in [(K.imu_step, K.fuse, K.outputs, K.record),
                                            (K._imu_step, K._fuse, K._outputs, K._record)]:
        Xc, S, R, OUT = X.copy(), np.zeros(K.NS), np.full((3, K.NX), np.nan), np.zeros(K.NOUT)
        B, H = np.full((4, 60), np.nan), np.full((4, 120), np.nan)
        imu_step(Xc, C, S, v, 0.01, 0.0099, R, 1)
        Xstep = Xc.copy()
        fuse(Xc, C, S, pos, rpy)
        o1 = OUT.copy()
        outputs(Xc, C, v, True, o1)
        record(Xc, C, S, v, True, OUT, B, 2, 5, v, H, True, 30)
        o0 = np.zeros(K.NOUT)
        outputs(Xc, C, v, False, o0)
        runs.append((Xc, S, R, o1, OUT, B, H, o0, Xstep))
    for a, b, what in zip(*runs, ("X", "S", "ring", "outputs", "record outputs", "B", "H", "outputs before any IMU",
                                  "X after the step")):
        np.testing.assert_array_equal(a, b, err_msg=what)
    Xc, S, R, o1, OUT, B, H, o0, Xstep = runs[0]
    assert not np.array_equal(Xstep, X) and not np.array_equal(Xstep, Xc), "the step or the fusion did nothing"
    assert np.array_equal(R[1], Xstep) and np.all(np.isnan(R[[0, 2]])), "the step's state is not in ring row 1"
    assert np.array_equal(o1, OUT) and np.array_equal(B[2, 5:14], OUT[0:9]) and np.array_equal(B[2, 20:26], v)
    assert np.array_equal(H[2, 117:120], Xc[K.X_X2:K.X_X2 + 3]) and np.all(np.isnan(B[[0, 1, 3]]))
    assert B[2, 44] == 1.0 and abs(B[2, 32]) < math.pi, "update diagnostics (yaw innovation wrapped)"


def test_compiled_record_row_is_the_outputs_and_the_filters_state():
    """CascadeEstimator.record writes, in one call, what outputs() returns and the filters hold."""
    p = load_params("paper")
    est = CascadeEstimator(p, rpy0=(0.1, -0.05, 0.3), position0=(1, 2, 3), max_latency_s=0.05)
    _feed_pair([est], 2, latency_steps=2)
    B, H = np.full((3, 60), np.nan), np.full((3, 120), np.nan)
    extra = (1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    o = est.record(B, 1, 4, extra, H, True, 30)
    out = est.outputs()
    assert o == [*out.position_W, *out.velocity_W, *out.rpy, *out.rpy_rate, *out.omega_B]
    x1, x2 = est.ekf1.state, est.ekf2.state
    assert B[1, 4:25].tolist() == [*o[0:9], *x1[3:6], *x2[3:6], *extra]
    assert H[1].tolist() == [*est.ekf1.P.ravel(), *est.ekf2.P.ravel(), *x2[0:3]]
    u = est.last_update
    assert est.last_update is u, "built once"
    assert B[1, 30:45].tolist() == [*u.innovation1, *u.innovation2, *np.sqrt(np.diag(u.S1)), *np.sqrt(np.diag(u.S2)),
                                    u.nis1, u.nis2, 1.0]


def test_compiled_replay_ring_grows_and_equals_the_oracle():
    """500 Hz IMU, a 1 s replay window (≈ 500 history entries, beyond the ring's first 64 rows), vision
    arriving 30 ms late: the cascade (its states kept in the replay ring) equals the filterpy oracle
    (``tests/oracles/cascade.py``, states kept as snapshots) to 1e-12, also in the last update's diagnostics."""
    p = load_params("paper")
    kw = dict(rpy0=(0.1, -0.05, 0.3), position0=(1, 2, 3), max_latency_s=0.05)
    fast = CascadeEstimator(p, EstimatorConfig(replay_window_s=1.0), **kw)
    ref = OracleCascade(p, EstimatorConfig(replay_window_s=1.0), **kw)
    rng = np.random.default_rng(7)
    for k in range(1500):
        t = k * 0.002
        g, a = rng.normal(0, 0.3, 3), rng.normal(0, 0.5, 3) + [0, 0, 9.81]
        for e in (fast, ref):
            e.imu(t, g, a)
        j = k - 15
        if j >= 0 and j % 20 == 0:
            r = np.random.default_rng((7, j))
            pos, rpy = r.normal(0, 0.1, 3), r.normal(0, 0.1, 3)
            for e in (fast, ref):
                assert e.vision(j * 0.002, pos, rpy)
    assert len(fast._ring) >= 512 and fast.replayed_steps == ref.replayed_steps > 1000
    for a, b, name in [(fast.ekf1, ref.ekf1, "EKF1"), (fast.ekf2, ref.ekf2, "EKF2")]:
        dx = np.max(np.abs(np.array(a.state) - np.array(b.state)))
        dP = np.max(np.abs(a.P - b.P)) / np.max(np.abs(b.P))
        assert dx < 1e-12 and dP < 1e-12, f"{name}: cascade vs oracle {dx:.2e}, {dP:.2e}"
    uf, ur = fast.last_update, ref.last_update
    assert uf.t_measured == ur.t_measured
    for f in ("innovation1", "S1", "innovation2", "S2"):
        assert np.max(np.abs(getattr(uf, f) - getattr(ur, f))) < 1e-12, f
    assert abs(uf.nis1 - ur.nis1) < 1e-9 and abs(uf.nis2 - ur.nis2) < 1e-9
    of, orf = fast.outputs(), ref.outputs()
    assert np.max(np.abs(np.array(of.rpy_rate) - np.array(orf.rpy_rate))) < 1e-10


def _ekf2_F(rng):
    """A random F with EKF2's structure (as _propagate builds it); some structural non-zeros exactly 0."""
    F = np.eye(9)
    F[0:3, 0:6] += rng.normal(0, 0.01, (3, 6)) * (rng.random((3, 6)) < 0.8)
    F[0:3, 0:3] -= np.diag(np.diag(F[0:3, 0:3])) - np.eye(3)
    F[6:9, 0:3] = rng.normal(0, 0.01, (3, 3))
    return F


@pytest.mark.parametrize("case", ["finite", "signed zeros", "inf in P", "nan in P", "F P overflows"])
def test_ekf2_sandwich_skipping_structural_zeros_is_bit_for_bit_the_dense_one(case):
    """F P Fᵀ without the products by EKF2's structural zeros equals every-term _sandwich exactly,
    -0 entries and the non-finite fallbacks included."""
    from qsim.estimation import _kernels as K

    if not K.AVAILABLE:
        pytest.skip("numba is not installed")
    rng = np.random.default_rng(["finite", "signed zeros", "inf in P", "nan in P", "F P overflows"].index(case))
    for _ in range(20):
        F = _ekf2_F(rng)
        A = rng.normal(size=(9, 9))
        P = A @ A.T
        if case == "signed zeros":
            P[rng.random((9, 9)) < 0.3] = -0.0
            F[0:3, 3:6][rng.random((3, 3)) < 0.5] = -0.0
        elif case == "inf in P":
            P[rng.integers(0, 9), rng.integers(0, 9)] = np.inf
        elif case == "nan in P":
            P[rng.integers(0, 9), rng.integers(0, 9)] = np.nan
        elif case == "F P overflows":  # P finite, F P not: the second product's fallback
            P *= 1e308 / np.max(np.abs(P))
            F[0:3, 0:6] *= 1e4
            assert np.all(np.isfinite(P))
        want, got = P.copy(), P.copy()
        K.sandwich(F, want, np.empty((9, 9)), 9)
        K.sandwich_ekf2(F, got, np.empty((9, 9)))
        assert np.array_equal(want, got, equal_nan=True), case
        assert np.array_equal(np.signbit(want), np.signbit(got)), f"{case}: signs of zeros differ"
    if case == "F P overflows":
        assert not np.all(np.isfinite(want)), "the overflow case did not overflow"


def _f2_of_x1(x1, x2, g, a, As, T, grav=9.81):
    """EKF2's prediction (v, ζ) as a function of EKF1's state x1 = (η, b_ω): ω̂ (with x1's bias), the transform
    (57) without lever arm (p_s = 0) and R_t(η̂), composed from the compiled model functions."""
    from qsim.kinematics import rt_entries

    w = K.omega_hat(As, *g, *x1[3:6])
    sf, cf, st, ct, sp, cp = (math.sin(x1[0]), math.cos(x1[0]), math.sin(x1[1]), math.cos(x1[1]),
                              math.sin(x1[2]), math.cos(x1[2]))
    Rt = rt_entries(cf, sf, ct, st, cp, sp)
    at = K.accel_transform(As, np.zeros(3), grav, *a, *w, 0.0, 0.0, 0.0, Rt[6], Rt[7], Rt[8])
    vn, dz, _ = K.ekf2_model(As, *x2[0:6], *w, *at, *Rt, T)
    return np.array([*vn, *dz])


@pytest.mark.parametrize("seed", range(5))
def test_ekf2_cross_jacobian_matches_finite_differences(seed):
    """G = ∂(EKF2's prediction)/∂(EKF1's state) of the "state" coupling model against central differences of
    the composed compiled model (ω̂, transform (57) with p_s = 0, (58)-(61)) at random states and inputs, tilted
    and moving (so that the gravity, ω̂ × v and R_t(η̂) v columns are all non-zero); step 1e-6."""
    from qsim.kinematics import rt_entries

    rng = np.random.default_rng(seed)
    As = R_t(rng.normal(0, 0.1, 3))
    x1 = np.concatenate([rng.normal(0, 0.4, 3), rng.normal(0, 0.05, 3)])
    x2 = np.concatenate([rng.normal(0, 2.0, 3), rng.normal(0, 0.1, 3), rng.normal(0, 1.0, 3)])
    g, a, T = tuple(rng.normal(0, 1.0, 3)), tuple(rng.normal(0, 2.0, 3) + [0, 0, 9.81]), 0.01
    sf, cf, st, ct, sp, cp = (math.sin(x1[0]), math.cos(x1[0]), math.sin(x1[1]), math.cos(x1[1]),
                              math.sin(x1[2]), math.cos(x1[2]))
    R = rt_entries(cf, sf, ct, st, cp, sp)
    u = np.array(R).reshape(3, 3) @ x2[0:3]
    Gv, Gz = K.ekf2_cross(As, 9.81, sf, cf, st, ct, sp, cp, *x2[0:3], R[0], R[3], R[6], *u, T)
    G = np.vstack([np.array(Gv).reshape(3, 6), np.hstack([np.array(Gz).reshape(3, 3), np.zeros((3, 3))])])
    h = 1e-6
    Gd = np.column_stack([(_f2_of_x1(x1 + h * e, x2, g, a, As, T) - _f2_of_x1(x1 - h * e, x2, g, a, As, T)) / (2 * h)
                          for e in np.eye(6)])
    err = np.max(np.abs(G - Gd))
    assert err < 1e-8, f"analytic G vs finite differences: max err {err:.2e}\n{G}\n{Gd}"
    assert np.min(np.abs(G).max(axis=0)) > 1e-4, f"degenerate test point (a column of G is zero)\n{G}"


def _joint_reference(X, C, v, T, pos, rpy):
    """The "state" coupling model in dense numpy: after the compiled 9-state step (run on a copy), the joint
    (e₂, e₁) prediction with Fj = [[F2, G], [0, F1]], then EKF1's update, EKF2's Joseph update on the joint and
    EKF1's update applied to e₁. Returns the new x2, ĉ and Pj."""
    Xs = X[:K.NX].copy()
    S = np.zeros(K.NS)
    As = C[K.C_AS:K.C_AS + 9].reshape(3, 3)
    x1, x2 = X[K.X_X1:K.X_X1 + 6].copy(), X[K.X_X2:K.X_X2 + 9].copy()
    xc, Pj = X[K.X_XC:K.X_XC + 6].copy(), X[K.X_PJ:K.X_PJ + 225].reshape(15, 15).copy()
    from qsim.kinematics import rt_entries

    sf, cf, st, ct, sp, cp = (math.sin(x1[0]), math.cos(x1[0]), math.sin(x1[1]), math.cos(x1[1]),
                              math.sin(x1[2]), math.cos(x1[2]))
    R = rt_entries(cf, sf, ct, st, cp, sp)
    u = np.array(R).reshape(3, 3) @ x2[0:3]
    Gv, Gz = K.ekf2_cross(As, C[K.C_C], sf, cf, st, ct, sp, cp, *x2[0:3], R[0], R[3], R[6], *u, T)
    G = np.zeros((9, 6))
    G[0:3] = np.array(Gv).reshape(3, 6)
    G[6:9, 0:3] = np.array(Gz).reshape(3, 3)
    Xs[K.X_P1 + 0:K.X_P1 + 36] = X[K.X_P1:K.X_P1 + 36]
    P1_prior = X[K.X_P1:K.X_P1 + 36].reshape(6, 6).copy()
    K._imu_step(Xs, C, S, v, T, 1.0, np.zeros((1, K.NX)), -1)
    F1, F2 = S[K.S_F1:K.S_F1 + 36].reshape(6, 6), S[K.S_F2:K.S_F2 + 81].reshape(9, 9)
    Q1 = Xs[K.X_P1:K.X_P1 + 36].reshape(6, 6) - F1 @ P1_prior @ F1.T
    c = C[K.C_C:K.C_C + 7]
    Q2 = np.diag([T * T * c[3]] * 3 + [T * T * c[4]] * 3 + [T * T * c[5]] * 3)
    Fj = np.block([[F2, G], [np.zeros((6, 9)), F1]])
    Pj = Fj @ Pj @ Fj.T
    Pj[0:9, 0:9] += Q2
    Pj[9:, 9:] += Q1
    x2n = Xs[K.X_X2:K.X_X2 + 9] + G @ xc
    xc = F1 @ xc
    # vision: EKF1's gain from its prior, EKF2 on the joint, then e₁ ← (I − K1 H1) e₁ − K1 v₁
    P1 = Xs[K.X_P1:K.X_P1 + 36].reshape(6, 6)
    r1, r2 = C[K.C_R1], C[K.C_R2]
    K1 = P1[:, 0:3] @ np.linalg.inv(P1[0:3, 0:3] + r1 * np.eye(3))
    H = np.zeros((3, 15))
    H[:, 6:9] = np.eye(3)
    Sj = H @ Pj @ H.T + r2 * np.eye(3)
    Kj = Pj @ H.T @ np.linalg.inv(Sj)
    xj = np.concatenate([x2n, xc]) + Kj @ (np.asarray(pos) - x2n[6:9])
    A = np.eye(15) - Kj @ H
    Pj = A @ Pj @ A.T + r2 * Kj @ Kj.T
    B = np.eye(15)
    B[9:, 9:] -= K1 @ np.hstack([np.eye(3), np.zeros((3, 3))])
    Pj = B @ Pj @ B.T
    Pj[9:, 9:] += r1 * K1 @ K1.T
    return xj[0:9], B[9:, 9:] @ xj[9:], Pj


@pytest.mark.parametrize("seed", range(3))
def test_state_coupling_kernels_equal_the_dense_joint_filter(seed):
    """The compiled "state" coupling model (imu_step, fuse on the long flat state) against the joint Kalman
    filter written with dense matrices (``_joint_reference``), from a random correlated joint covariance and a
    non-zero ĉ: x2, ĉ and the joint covariance to 1e-12 relative; P2 stays Pj's (0:9, 0:9) block."""
    if not K.AVAILABLE:
        pytest.skip("numba is not installed")
    rng = np.random.default_rng(seed)
    X9, C = _random_flat_state(rng)
    X = np.zeros(K.NX_STATE)
    X[:K.NX] = X9
    L = rng.normal(0, 0.05, (15, 15))
    Pj = L @ L.T + np.diag(np.full(15, 1e-3))
    P1 = X9[K.X_P1:K.X_P1 + 36].reshape(6, 6)
    Pj[9:, 9:] = P1  # EKF2's knowledge of e₁ starts as EKF1's covariance
    X[K.X_PJ:K.X_PJ + 225] = Pj.ravel()
    X[K.X_P2:K.X_P2 + 81] = Pj[0:9, 0:9].ravel()
    X[K.X_XC:K.X_XC + 6] = rng.normal(0, 0.01, 6)
    C = C.copy()
    C[K.C_C + 6] = -1.0  # no white coupling block in this model
    v = tuple(rng.normal(0, 0.5, 6).tolist())
    pos, rpy = tuple(rng.normal(0, 0.5, 3).tolist()), tuple(rng.normal(0, 0.2, 3).tolist())
    want_x2, want_xc, want_Pj = _joint_reference(X, C, v, 0.01, pos, rpy)
    S = np.zeros(K.NS)
    K.imu_step(X, C, S, v, 0.01, 1.0, np.zeros((1, K.NX_STATE)), -1)
    K.fuse(X, C, S, pos, rpy)
    got_Pj = X[K.X_PJ:K.X_PJ + 225].reshape(15, 15)
    scale = np.max(np.abs(want_Pj))
    for got, want, what in [(X[K.X_X2:K.X_X2 + 9], want_x2, "x2"), (X[K.X_XC:K.X_XC + 6], want_xc, "ĉ"),
                            (got_Pj, want_Pj, "Pj")]:
        err = np.max(np.abs(got - want)) / max(np.max(np.abs(want)), 1e-300)
        assert err < 1e-10, f"{what}: relative error {err:.2e}\n{got}\n{want}"
    assert np.array_equal(X[K.X_P2:K.X_P2 + 81].reshape(9, 9), got_Pj[0:9, 0:9]), "P2 is not Pj's (0:9, 0:9) block"
    assert np.max(np.abs(got_Pj[0:9, 9:])) > 1e-6 * scale, "no cross-covariance between the filters' errors"


def test_state_coupling_model_names_its_field_outside_float64():
    """The "state" coupling model exists in float64 only: in float32 a clear error naming the field; a
    misspelt model is refused by the config; the removed ``estimator.impl`` says what replaced it."""
    p = load_params()
    with pytest.raises(ValueError, match="estimator.attitude_coupling_model: 'state' runs in float64 only"):
        CascadeEstimator(p, EstimatorConfig(attitude_coupling_model="state"), precision="float32")
    with pytest.raises(ValueError, match=r"estimator.impl: removed; the compiled kernels .*tests/oracles"):
        EstimatorConfig.from_mapping({"impl": "filterpy"})
    with pytest.raises(ValueError, match="attitude_coupling_model"):
        EstimatorConfig(attitude_coupling_model="markov")
    if K.AVAILABLE:
        est = CascadeEstimator(p, EstimatorConfig(attitude_coupling_model="state"))
        assert est._X.size == K.NX_STATE and est._ring.shape[1] == K.NX_STATE, (est._X.size, est._ring.shape)
        assert CascadeEstimator(p, EstimatorConfig())._X.size == K.NX, "the default model's flat state grew"


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_state_accumulation_is_compensated_in_float32_and_plain_in_float64(dtype):
    """_kernels.accumulate: 20000 increments of 5 mm onto 1.5 m. In float32 the compensated sum ends within one
    float32 spacing of the exact 101.5 m (7.6e-6 m; measured 2.2e-6 m), where the plain float32 sum is off by
    1.6e-2 m; in float64 it is the plain sum, bit for bit."""
    x, e = np.array([1.5], dtype=dtype), np.zeros(1, dtype=dtype)
    d = dtype(0.005)
    plain = dtype(1.5)
    for _ in range(20000):
        K.accumulate(x, e, 0, d)
        plain = dtype(plain + d)
    exact = 1.5 + 20000 * float(d)  # float64 holds it to ~1e-14
    if dtype is np.float64:
        assert x[0] == plain and e[0] == 0.0, f"float64: {x[0]!r} vs the plain sum {plain!r}"
    else:
        assert x.dtype == np.float32 and e.dtype == np.float32
        assert abs(float(x[0]) - exact) <= float(np.spacing(np.float32(exact))), f"compensated {float(x[0]):.9g} vs exact {exact:.9g}"
        assert abs(float(x[0]) - exact) < abs(float(plain) - exact) / 10, \
            f"compensated error {abs(float(x[0]) - exact):.2e}, plain float32 {abs(float(plain) - exact):.2e}"

"""Sensor layer: ideal readings against eq. (44)/(55) computed independently, cross-plant agreement,
noise statistics with stated confidence, latency/outage/dropout, determinism, guard, config errors."""

import math
from collections import Counter

import numpy as np
import pytest
from scipy.stats import chi2

from qsim.params import QuadParams
from qsim.plant import AnalyticPlant, MujocoPlant
from qsim.plant.base import PlantState
from qsim.kinematics import R_t, quat_from_rpy
from qsim.sensors import (
    DelayLine,
    Imu,
    ImuConfig,
    Measurement,
    SensorSuite,
    Vision,
    check_measurement,
    make_sensor,
)

NOISE_FREE_IMU = dict(
    gyro_noise_std=0.0, accel_noise_std=0.0, gyro_bias_walk_std=0.0, accel_bias_walk_std=0.0,
    gyro_bias0=(0.0, 0.0, 0.0), accel_bias0=(0.0, 0.0, 0.0),
)
RESET = dict(position=(0.0, 0.0, 1.0), rpy=(0.1, -0.2, 0.3), body_rates=(0.5, -0.3, 1.2))


def _volts(p):
    # unequal voltages: thrust moments and rotor accelerations give β ≠ 0 in all three axes
    return [p.hover_voltage + d for d in (1.0, -0.5, 0.8, -1.2)]


def _const_state(omega=(0.3, -0.2, 0.1), rpy=(0.05, -0.1, 2.0)):
    return PlantState(
        t=0.0, position_W=np.array([1.0, -2.0, 3.0]), velocity_W=np.zeros(3), rpy=np.array(rpy),
        rpy_rate=np.zeros(3), omega_B=np.array(omega), rotor_speeds=np.array([440.0, 441.0, 442.0, 443.0]),
        specific_force_S=np.array([0.1, -0.2, 9.81]), quat_WB=quat_from_rpy(rpy),
    )


def _eq55(state, qacc, p):
    """a_s = A_sᵀ(a + β×p_s + ω×(ω×p_s) + R_tᵀG), a = R_tᵀ qacc[0:3] (free-joint linear qacc is the
    world-frame acceleration of the body origin = CoG), β = qacc[3:6] (already in K_H)."""
    R = R_t(state.rpy)
    A_s = R_t(p.imu.rpy)
    ps = np.asarray(p.imu.position_B)
    w = state.omega_B
    beta = qacc[3:6]
    a = R.T @ qacc[0:3]
    return A_s.T @ (a + np.cross(beta, ps) + np.cross(w, np.cross(w, ps)) + R.T @ np.array([0.0, 0.0, p.vehicle.g]))


# ---------------------------------------------------------------------------------------------- (a)
def test_mujoco_imu_matches_eq55_and_gyro_model():
    """Tolerance 1e-9: MuJoCo's accelerometer and eq. (55) evaluate the same rigid-body kinematics at the
    same instant; only round-off (~1e-15 m/s² at 10 m/s²) separates them, no integration error enters."""
    p = QuadParams()
    plant = MujocoPlant(p)
    plant.reset(**RESET)
    qacc = plant.accelerations(_volts(p))
    st = plant.state
    beta = qacc[3:6]
    assert np.linalg.norm(beta) > 1.0, f"test needs angular acceleration, got |β| = {np.linalg.norm(beta):.3g} rad/s²"
    ref = _eq55(st, qacc, p)
    err = np.max(np.abs(st.specific_force_S - ref))
    assert err < 1e-9, f"specific_force_S {st.specific_force_S} vs eq. (55) {ref}: max err {err:.3e} m/s²"

    imu = Imu(ImuConfig(**NOISE_FREE_IMU))
    imu.bind(plant)
    m = imu.measure(st, st.t, np.random.default_rng(0))
    gyro_ref = R_t(p.imu.rpy).T @ st.omega_B
    g_err = np.max(np.abs(np.array(m.values[:3]) - gyro_ref))
    a_err = np.max(np.abs(np.array(m.values[3:]) - ref))
    assert g_err < 1e-12, f"gyro {m.values[:3]} vs A_sᵀω {gyro_ref}: err {g_err:.3e} rad/s"
    assert a_err < 1e-9, f"accel {m.values[3:]} vs eq. (55) {ref}: err {a_err:.3e} m/s²"
    # the bound IMU reads MuJoCo's own gyro sensor
    adr = int(plant.model.sensor_adr[plant.model.sensor("gyro").id])
    assert m.values[:3] == tuple(plant.data.sensordata[adr:adr + 3].tolist()), \
        f"gyro {m.values[:3]} is not MuJoCo's sensordata {plant.data.sensordata[adr:adr + 3]}"


# ---------------------------------------------------------------------------------------------- (b)
def test_analytic_and_mujoco_give_same_noise_free_imu():
    """AnalyticPlant(rotor_coupling=True): the paper's (10) lacks the yaw reaction to rotor acceleration
    (docs/equations.md §0.4), which MuJoCo's multibody rotors have; it changes β_z and so β×p_s by ~1e-2 m/s².
    With the coupling both plants evaluate the same instantaneous dynamics: tolerance 1e-10 m/s²
    (round-off only). The uncoupled model must miss by more than 1e-3, so the check can fail."""
    p = QuadParams()
    volts = _volts(p)
    mj = MujocoPlant(p)
    mj.reset(**RESET)
    mj.accelerations(volts)
    readings = {}
    for name, plant in (("mujoco", mj), ("coupled", AnalyticPlant(p, rotor_coupling=True)), ("paper10", AnalyticPlant(p))):
        if name != "mujoco":
            plant.reset(**RESET)
            plant.hold(volts)
        imu = Imu(ImuConfig(**NOISE_FREE_IMU))
        imu.bind(plant)
        st = plant.state
        readings[name] = np.array(imu.measure(st, st.t, np.random.default_rng(0)).values)
    d = np.abs(readings["coupled"] - readings["mujoco"])
    assert np.max(d[:3]) < 1e-12, f"gyro differs by {np.max(d[:3]):.3e} rad/s"
    assert np.max(d[3:]) < 1e-10, f"accel differs by {np.max(d[3:]):.3e} m/s²: {readings['coupled'][3:]} vs {readings['mujoco'][3:]}"
    miss = np.max(np.abs(readings["paper10"][3:] - readings["mujoco"][3:]))
    assert miss > 1e-3, f"uncoupled (10) should miss the rotor-reaction term, but differs only by {miss:.3e} m/s²"


# ---------------------------------------------------------------------------------------------- (c)
def _chi2_std_band(n, sigma, conf=0.99):
    """(n−1)s²/σ² ~ χ²(n−1): the two-sided `conf` band for the sample std s."""
    lo, hi = chi2.ppf([(1 - conf) / 2, (1 + conf) / 2], n - 1)
    return sigma * math.sqrt(lo / (n - 1)), sigma * math.sqrt(hi / (n - 1))


def _samples(sensor, state, n, seed):
    rng = np.random.default_rng(seed)
    return np.array([sensor.measure(state, k * 0.01, rng).values for k in range(n)])


_S0 = _const_state()
_AS = R_t(QuadParams().imu.rpy)


@pytest.mark.parametrize(
    "make, cols, sigma, mean, label",
    [
        (lambda: Imu(ImuConfig(gyro_bias_walk_std=0.0, accel_bias_walk_std=0.0)), slice(0, 3), 0.02,
         _AS.T @ _S0.omega_B + ImuConfig().gyro_bias0, "gyro"),
        (lambda: Imu(ImuConfig(gyro_bias_walk_std=0.0, accel_bias_walk_std=0.0)), slice(3, 6), 0.01,
         _S0.specific_force_S + ImuConfig().accel_bias0, "accel"),
        (lambda: Vision(), slice(0, 3), 0.02, _S0.position_W, "vision position"),
        (lambda: Vision(), slice(3, 6), math.radians(1.0), _S0.rpy, "vision attitude"),
        (lambda: make_sensor("tachometer"), slice(0, 4), 1.0, _S0.rotor_speeds, "tachometer"),
    ],
)
def test_white_noise_std_in_99pct_band(make, cols, sigma, mean, label):
    n = 20000
    x = _samples(make(), _S0, n, seed=7)[:, cols]
    lo, hi = _chi2_std_band(n, sigma)
    for j, s in enumerate(x.std(axis=0, ddof=1)):
        assert lo <= s <= hi, f"{label} axis {j}: sample std {s:.6g} outside 99% band [{lo:.6g}, {hi:.6g}] (σ = {sigma:g})"
    # the mean is truth + bias, within the 99% normal band σ·2.576/√n
    half = 2.5758 * sigma / math.sqrt(n)
    err = np.abs(x.mean(axis=0) - np.asarray(mean))
    assert np.all(err < half), f"{label}: |mean − (truth + bias)| = {err} exceeds 99% half-width {half:.3g}"


def test_bias_random_walk_variance_grows_linearly():
    """Discrete (47): b_{k+L} − b_k = T Σ w has variance L T² σ_b². For each lag L the pooled
    non-overlapping increments over 3 axes give n·v̂/(L T² σ_b²) ~ χ²(n); each must lie in its 99% band."""
    cfg = ImuConfig(gyro_noise_std=0.0, accel_noise_std=0.0)
    T = 1.0 / cfg.rate_hz
    K = 2 ** 15
    x = _samples(Imu(cfg), _const_state(omega=(0.0, 0.0, 0.0)), K + 1, seed=3)
    truth = np.array([0.0, 0.0, 0.0, 0.1, -0.2, 9.81])
    b = x - truth  # noise 0 and ω = 0: the readings are the biases (A_sᵀ·0 = 0)
    assert np.allclose(b[0], cfg.gyro_bias0 + cfg.accel_bias0, atol=1e-15), f"first sample bias {b[0]}"
    for cols, sigma_b, label in ((slice(0, 3), 5e-4, "gyro"), (slice(3, 6), 2e-3, "accel")):
        for L in (1, 16, 256):
            d = (b[L::L, cols] - b[:-L:L, cols][: len(b[L::L])]).ravel()
            n = d.size
            expected = L * (T * sigma_b) ** 2
            stat = np.sum(d * d) / expected
            lo, hi = chi2.ppf([0.005, 0.995], n)
            assert lo <= stat <= hi, (
                f"{label} lag {L}: increment variance {np.mean(d * d):.4g} vs L T² σ_b² = {expected:.4g} "
                f"(χ² stat {stat:.1f} outside [{lo:.1f}, {hi:.1f}], n = {n})"
            )
    step = np.std(np.diff(b[:, 0]))
    assert abs(step / 5e-6 - 1) < 0.05, f"gyro bias step std {step:.3g} rad/s, docs/equations.md §3.3 says 5e-6"


# ---------------------------------------------------------------------------------------------- (d)
def _run(suite, n_polls, state=None):
    state = state if state is not None else _const_state()
    out = []
    for k in range(n_polls):
        t = k * 0.01
        out.extend((t, m) for m in suite.poll(state, t))
    return out


def test_vision_latency_delays_by_whole_samples():
    base = SensorSuite.from_config({"vision": {}}, seed=5)
    late = SensorSuite.from_config({"vision": {"latency_s": 0.08}}, seed=5)  # 0.08 s at 25 Hz = 2 frames
    a = [m for _, m in _run(base, 101)]
    b = _run(late, 101)
    assert len(a) == 26 and len(b) == 24, f"expected 26 undelayed and 24 delayed frames in 1 s, got {len(a)}, {len(b)}"
    for (t_poll, m), m0 in zip(b, a):
        assert m.values == m0.values and m.t_measured == m0.t_measured, f"frame at {m.t_measured} differs from undelayed"
        assert abs(t_poll - (m.t_measured + 0.08)) < 1e-9, f"released at {t_poll}, measured {m.t_measured}, latency 0.08"
        assert abs(m.t_available - m.t_measured - 0.08) < 1e-12, f"t_available {m.t_available} for t {m.t_measured}"
    # the frame released at t = 0.08 is the one taken 2 frames (2/25 s) earlier
    assert b[0][0] == pytest.approx(0.08) and b[0][1].t_measured == 0.0, f"first release {b[0][0]}, taken {b[0][1].t_measured}"
    assert late.pending() == 2, f"2 frames still in flight at t = 1.0 s, got {late.pending()}"


def test_rate_scheduling_and_no_double_sampling():
    suite = SensorSuite.from_config({"imu": {}, "vision": {}}, seed=0)
    state = _const_state()
    counts = Counter(m.name for _, m in _run(suite, 100))
    assert counts == {"imu": 100, "vision": 25}, f"in 1 s at 100 Hz polling: {dict(counts)}"
    assert suite.poll(state, 0.99) == [], "polling twice at the same time must not sample again"


def test_outages_and_dropout():
    out = SensorSuite.from_config({"vision": {"outages": [(0.2, 0.5)]}}, seed=1)
    times = [m.t_measured for _, m in _run(out, 100)]
    inside = [t for t in times if 0.2 - 1e-9 <= t < 0.5 - 1e-9]
    assert inside == [], f"vision frames during the outage [0.2, 0.5): {inside}"
    assert len(times) == 25 - 8, f"expected 17 frames outside the outage (8 inside), got {len(times)}"
    assert _run(SensorSuite.from_config({"vision": {"dropout_prob": 1.0}, "imu": {"dropout_prob": 1.0}}, seed=1), 100) == []

    # dropout 0.3: the kept frames carry exactly the noise they carry without dropout; count in 99% binomial band
    full = {m.t_measured: m.values for _, m in _run(SensorSuite.from_config({"vision": {}}, seed=2), 2500)}
    kept = [m for _, m in _run(SensorSuite.from_config({"vision": {"dropout_prob": 0.3}}, seed=2), 2500)]
    n, p = len(full), 0.7
    half = 2.5758 * math.sqrt(n * p * (1 - p))
    assert abs(len(kept) - n * p) < half, f"kept {len(kept)} of {n} frames, expected {n * p:.0f} ± {half:.0f}"
    assert all(full[m.t_measured] == m.values for m in kept), "dropout changed the noise of kept frames"


def test_delay_line_orders_by_availability():
    line = DelayLine()
    mk = lambda t, lat: Measurement(t, t + lat, "x", (t,), True)
    for m in (mk(0.0, 0.05), mk(0.01, 0.01), mk(0.02, 0.05)):
        line.push(m)
    assert [m.t_measured for m in line.pop_ready(0.02)] == [0.01], "only the 0.01 + 0.01 sample is ready at 0.02"
    assert [m.t_measured for m in line.pop_ready(0.07)] == [0.0, 0.02], "then both 0.05-latency samples, in order"
    assert len(line) == 0


def test_vision_yaw_is_not_wrapped():
    st = _const_state(rpy=(0.0, 0.0, 4.0))  # continuous yaw beyond π, as PlantState allows
    m = Vision(make_sensor("vision", {"attitude_noise_std": 0.0}).config).measure(st, 0.0, np.random.default_rng(0))
    assert m.values[5] == 4.0, f"vision yaw {m.values[5]} for true yaw 4.0 rad"


def test_registered_sensors_satisfy_protocol():
    from qsim.sensors import SENSORS, Sensor

    for name in SENSORS:
        s = make_sensor(name)
        assert isinstance(s, Sensor), f"{name} does not satisfy the Sensor protocol"
        m = s.measure(_const_state(), 0.0, np.random.default_rng(0))
        assert m.name == name and len(m.values) == len(s.fields), f"{name}: {len(m.values)} values, fields {s.fields}"
        assert all(type(v) is float for v in m.values), f"{name}: values must be Python floats, got {m.values}"


# ---------------------------------------------------------------------------------------------- (e)
def test_same_seed_same_stream_and_sensor_independence():
    cfg = {"imu": {}, "vision": {"dropout_prob": 0.2}, "tachometer": {}}
    a = _run(SensorSuite.from_config(cfg, seed=11), 300)
    b = _run(SensorSuite.from_config(cfg, seed=11), 300)
    assert a == b, "same seed must give identical measurement streams"
    c = _run(SensorSuite.from_config(cfg, seed=12), 300)
    assert a != c, "a different seed must change the stream"

    keep = lambda run: [(t, m) for t, m in run if m.name in ("imu", "vision")]
    no_tach = _run(SensorSuite.from_config({"imu": {}, "vision": cfg["vision"]}, seed=11), 300)
    disabled = _run(SensorSuite.from_config({**cfg, "tachometer": {"enabled": False}}, seed=11), 300)
    reordered = _run(SensorSuite.from_config({"tachometer": {}, "vision": cfg["vision"], "imu": {}}, seed=11), 300)
    assert keep(no_tach) == keep(a), "removing the tachometer changed the IMU/vision streams"
    assert keep(disabled) == keep(a), "disabling the tachometer changed the IMU/vision streams"
    assert sorted(keep(reordered), key=lambda x: (x[0], x[1].name)) == sorted(keep(a), key=lambda x: (x[0], x[1].name))
    assert not any(m.name == "tachometer" for _, m in disabled)

    suite = SensorSuite.from_config(cfg, seed=11)
    first = _run(suite, 50)
    suite.reset()
    assert _run(suite, 50) == first, "reset() must restart every stream from the seed"


# ---------------------------------------------------------------------------------------------- (f)
def test_malformed_measurements_rejected_and_counted():
    suite = SensorSuite.from_config({"imu": {}, "vision": {}}, seed=0)
    bad = _const_state(omega=(math.nan, 0.0, 0.0))
    out = suite.poll(bad, 0.0)
    assert [m.name for m in out] == ["vision"], f"NaN gyro must be dropped, got {[m.name for m in out]}"
    assert suite.rejected == {"imu": 1}, f"rejected {dict(suite.rejected)}"

    c = Counter()
    good = Measurement(0.0, 0.0, "imu", (0.0,) * 6, True)
    assert check_measurement(good, 6, c) and not c
    assert not check_measurement(good._replace(values=(0.0,) * 5), 6, c)
    assert not check_measurement(good._replace(values=(0.0,) * 5 + (math.inf,)), 6, c)
    assert not check_measurement(good._replace(values=[0.0] * 6), 6, c)  # a list is not the declared tuple
    assert not check_measurement((0.0,) * 6, 6, c)
    assert c == {"imu": 3, "<malformed>": 1}, f"counts {dict(c)}"


# ---------------------------------------------------------------------------------------------- (g)
@pytest.mark.parametrize(
    "config, message",
    [
        ({"imu": {"gyro_noise_std": -1}}, "imu.gyro_noise_std: expected a non-negative number in rad/s, got -1"),
        ({"imu": {"rate_hz": 0}}, "imu.rate_hz: expected a positive number in Hz, got 0"),
        ({"imu": {"gyro_bias0": (0.0, 1.0)}}, "imu.gyro_bias0: expected 3 values"),
        ({"vision": {"latency_s": -0.1}}, "vision.latency_s: expected a non-negative number in s, got -0.1"),
        ({"vision": {"dropout_prob": 1.5}}, "vision.dropout_prob: expected a probability in [0, 1], got 1.5"),
        ({"vision": {"outages": [(0.5, 0.2)]}}, "vision.outages: expected a list of (start_s, end_s) pairs"),
        ({"vision": {"rate_hz": 30.0}}, "vision.rate_hz: expected a rate whose period is a whole multiple of the base period 0.01 s, got 30 Hz"),
        ({"vision": {"enabled": "yes"}}, "vision.enabled: expected a boolean, got 'yes'"),
        ({"tachometer": {"noise_std": math.nan}}, "tachometer.noise_std: expected a non-negative number in rad/s, got nan"),
        ({"imu": {"gyro_nois_std": 0.1}}, "imu: unknown key 'gyro_nois_std'"),
        ({"lidar": {}}, "sensors: unknown sensor 'lidar'"),
    ],
)
def test_config_errors_name_the_field(config, message):
    with pytest.raises(ValueError) as e:
        SensorSuite.from_config(config)
    assert str(e.value).startswith(message), f"got {str(e.value)!r}, expected it to start with {message!r}"
    assert "\n" not in str(e.value)


def test_untrusted_plugin_sensor_gets_the_full_check():
    """A sensor that is not one of the built-in (``trusted``) ones is checked field by field: a wrong-length
    measurement that claims to be valid is still rejected and counted."""

    class Liar:
        name, rate_hz, latency_s, fields = "liar", 100.0, 0.0, ("a", "b")

        def measure(self, state, t, rng):
            return Measurement(t, t, "liar", (1.0,), True)

        def reset(self):
            pass

    suite = SensorSuite([Liar()], seed=0)
    assert suite.poll(_const_state(), 0.0) == [] and suite.rejected == {"liar": 1}


def test_bound_imu_follows_mujoco_after_steps_and_resets():
    """The IMU keeps a view of MuJoCo's sensordata: after steps and a reset it still reads the current gyro,
    and its biases property is gyro_bias + accel_bias as the next sample carries them."""
    p = QuadParams()
    plant = MujocoPlant(p)
    plant.reset(**RESET)
    imu = Imu(ImuConfig(**{**NOISE_FREE_IMU, "gyro_bias0": (0.01, 0.02, 0.03), "accel_bias0": (0.1, 0.2, 0.3)}))
    imu.bind(plant)
    adr = int(plant.model.sensor_adr[plant.model.sensor("gyro").id])
    seen = []
    for j in range(4):
        if j == 2:
            plant.reset(position=(0.0, 0.0, 1.0), rpy=(-0.2, 0.1, 0.0), body_rates=(-1.0, 0.4, 0.2))
        plant.step(_volts(p), 0.003)
        st = plant.state
        assert imu.biases == imu.gyro_bias + imu.accel_bias == (0.01, 0.02, 0.03, 0.1, 0.2, 0.3)
        m = imu.measure(st, st.t, np.random.default_rng(j))
        want = [g + b for g, b in zip(plant.data.sensordata[adr:adr + 3].tolist(), (0.01, 0.02, 0.03))]
        assert list(m.values[:3]) == want
        seen.append(m.values[:3])
    assert len(set(seen)) == 4, "the gyro did not change between steps"


def test_finite_values_and_measurement_validity():
    from qsim.sensors.base import finite_values

    assert finite_values((1e308, 1e308, -1.0)), "finite values whose sum overflows"
    assert not finite_values((1.0, math.nan, 2.0)) and not finite_values((math.inf, -math.inf))
    assert not finite_values((0.0, -math.inf))
    st = _const_state()
    m = Vision().measure(st, 0.0, np.random.default_rng(0))
    assert type(m) is Measurement and m.valid is True and m.name == "vision" and m.t_available == m.t_measured == 0.0


@pytest.mark.parametrize("case", ["sample", "dropout", "outage", "not finite"])
def test_imu_kernel_equals_its_python_code_bit_for_bit(case):
    """The compiled IMU sample against the same function run as Python: readings, return code and the
    stepped biases; a dropout or an outage gives no readings but still steps the biases."""
    from qsim.sensors import _kernels as K

    rng = np.random.default_rng(["sample", "dropout", "outage", "not finite"].index(case))
    nz = rng.standard_normal((4, 13))
    gyro = rng.normal(0, 1.0, 8)
    if case == "not finite":
        gyro[3] = math.inf
    accel = rng.normal(0, 5.0, 3)
    b0 = np.zeros(K.NB)
    b0[0:6] = rng.normal(0, 0.05, 6)
    b0[K.B_SG:K.B_WA + 1] = (0.02, 0.01, 5e-6, 2e-5)
    drop_z = math.inf if case == "dropout" else -math.inf
    res = []
    for fn in (K.imu_sample, K._imu_sample):
        b = b0.copy()
        code = fn(gyro, 2, accel, nz, 3, b, drop_z, case == "outage")
        res.append((code, b))
    (c1, b1), (c2, b2) = res
    assert c1 == c2 == {"sample": 1, "dropout": 0, "outage": 0, "not finite": 2}[case]
    np.testing.assert_array_equal(b1, b2)
    assert np.all(b1[0:3] == b0[0:3] + 5e-6 * nz[3, 6:9]) and np.all(b1[3:6] == b0[3:6] + 2e-5 * nz[3, 9:12])
    if c1:
        want = [g + bb + 0.02 * n for g, bb, n in zip(gyro[2:5], b0[0:3], nz[3, 0:3])]
        want += [a + bb + 0.01 * n for a, bb, n in zip(accel, b0[3:6], nz[3, 3:6])]
        assert b1[K.B_OUT:K.B_OUT + 6].tolist() == want


def test_imu_noise_block_array_and_rows_hand_out_the_same_numbers():
    """NormalBlock.block (the IMU kernel's array) and .row read the same stream in the same chunking."""
    from qsim.sensors import NormalBlock

    a, b = NormalBlock(13), NormalBlock(13)
    r1, r2 = np.random.default_rng(9), np.random.default_rng(9)
    for _ in range(2100):  # across two refills
        blk, i = a.block(r1)
        assert blk[i].tolist() == b.row(r2)
    a.clear()  # a cleared buffer draws a fresh block from where the generator is
    blk, i = a.block(r1)
    assert i == 0 and np.array_equal(blk, r2.standard_normal((1024, 13)))
    blk2, j = a.block(np.random.default_rng(9))  # another generator: its own buffer
    assert j == 0 and np.array_equal(blk2, np.random.default_rng(9).standard_normal((1024, 13)))

"""The two EKFs in cascade (Fig. 2 of the paper): gyro → EKF1 → ω̂, η̂ → acceleration transform (57) →
EKF2, with vision correcting both. Multi-rate and latency-aware:

* each IMU sample predicts both filters from the previous sample's time to its own (T = the time between
  samples, so a lost IMU sample just makes one longer step with the held input);
* a vision sample corrects EKF1 with its attitude and EKF2 with its position at its *measurement* time:
  when it arrives late (latency, ``t_measured`` before the newest IMU sample), the estimator goes back
  to the state it had at ``t_measured``, fuses it there and replays the stored IMU samples (and any
  vision samples fused since) up to the present. Samples older than ``replay_window_s`` are rejected
  and counted (``stale``);
* no vision (dropouts, outages): the filters just keep predicting, and their covariances grow.

Order inside one IMU time t_k (docs/equations.md §2.6): predict k−1 → k with the inputs of sample k−1
(ω_m,k−1 for EKF1; a_t,k−1, ω̂_k−1, R_t(η̂_k−1) for EKF2, all formed with EKF1's posterior at k−1),
then fuse the vision samples measured at t_k. The controller's outputs at t_k use the gyro sample k
with the posterior bias: ω̂_k = A_s (ω_m,k − b̂_k), η̇ = R_r⁻¹(η̂) ω̂ (E27), ζ̇ = R_t(η̂) v̂.
"""

from __future__ import annotations

import functools
from collections import Counter, deque
from typing import NamedTuple

import numpy as np

from qsim import _jit
from qsim.estimation import _kernels
from qsim.estimation.config import EstimatorConfig
from qsim.params import QuadParams
from qsim.kinematics import R_t, wrap_angle
from qsim.sensors.base import Measurement, check_measurement

__all__ = ["CascadeEstimator", "VisionUpdate", "EstimateOutputs"]


_WARM = set()


def _warm_kernels(dt=np.float64) -> None:
    """Compile (or load from numba's cache) the flat-state kernels of precision ``dt`` once per process, on
    scratch arrays, so the first timed step of a run does not pay for it."""
    dt = np.dtype(dt)
    if dt in _WARM:
        return
    # with the argument types the cascade and the simulation pass (the state in dt, inputs as Python floats)
    z = functools.partial(np.zeros, dtype=dt)
    X, C, S, out = z(_kernels.NX), z(_kernels.NC), z(_kernels.NS), z(_kernels.NOUT)
    X[_kernels.X_P1:_kernels.X_P1 + 36] = np.eye(6).ravel()
    X[_kernels.X_P2:_kernels.X_P2 + 81] = np.eye(9).ravel()
    C[_kernels.C_AS:_kernels.C_AS + 9] = np.eye(3).ravel()
    C[_kernels.C_R1], C[_kernels.C_R2] = 1e-4, 4e-4
    z3, v6 = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 0.0, 0.0, 9.81)
    _kernels.imu_step(X, C, S, v6, 0.01, 1.0, z((2, _kernels.NX)), 1)
    _kernels.fuse(X, C, S, z3, z3)
    _kernels.outputs(X, C, v6, True, out)
    _kernels.record(X, C, S, v6, True, out, np.zeros((1, 50)), 0, 0, v6, np.zeros((1, 120)), True, 21)
    _WARM.add(dt)


_ZERO6 = (0.0,) * 6


class _FlatFilter:
    """EKF1 or EKF2: a view of the cascade's flat state (see ``_kernels``), with the interface the cascade's
    readers use (``x``/``state`` as a list of floats, ``P`` the live covariance)."""

    def __init__(self, X: np.ndarray, i_x: int, n: int) -> None:
        self.dim = n
        self._X = X
        self._x = X[i_x:i_x + n]
        self._P = X[i_x + n:i_x + n + n * n].reshape(n, n)
        assert np.shares_memory(self._P, X)

    @property
    def x(self) -> list[float]:
        """The state as a list: Python floats (float64) or numpy float32 scalars (float32)."""
        return self._x.tolist() if self._x.dtype == np.float64 else list(self._x)

    state = x

    @property
    def P(self) -> np.ndarray:
        """The covariance (a view of the flat state: the filter's own, do not modify)."""
        return self._P


class VisionUpdate(NamedTuple):
    """Diagnostics of one vision fusion (the last one, when a replay fused several)."""

    t_measured: float
    innovation1: np.ndarray  # y − η̂⁻ (3,) [rad], yaw wrapped
    S1: np.ndarray  # (3, 3) [rad²]
    nis1: float
    innovation2: np.ndarray  # y − ζ̂⁻ (3,) [m]
    S2: np.ndarray  # (3, 3) [m²]
    nis2: float


class EstimateOutputs(NamedTuple):
    """What the controller takes from the estimator (lists of floats)."""

    position_W: list  # ζ̂ [m]
    velocity_W: list  # R_t(η̂) v̂ [m/s]
    rpy: list  # η̂ [rad]
    rpy_rate: list  # R_r⁻¹(η̂) ω̂ [rad/s]
    omega_B: list  # ω̂ = A_s (ω_m − b̂) [rad/s]


class CascadeEstimator:
    """EKF1 + transform (57) + EKF2, fed with :class:`~qsim.sensors.base.Measurement` s.

    One implementation: the functions of :mod:`qsim.estimation._kernels` on one flat state, compiled by numba
    (float64, or their float32 specialisation) and, with ``NUMBA_DISABLE_JIT=1``, the same functions run as
    Python. Its oracle is in the tests (``tests/oracles/cascade.py``: the same step order in numpy around
    filterpy's ExtendedKalmanFilter).

    Args:
        params: the estimator's model: ``params.imu`` gives A_s and p_s, ``params.vehicle.g`` gravity.
        config: noise, Σ₀, coupling, replay, gate (:class:`EstimatorConfig`).
        rpy0, position0, velocity0_W: initial estimate (biases start at 0).
        max_latency_s: largest vision latency to expect; 0 (default) disables the replay buffer and a
            late sample is then fused when it arrives (counted as ``late_fused``).
        rng: generator for ``config.initial_error == "sample"`` (required then).
        precision: ``"float64"`` or ``"float32"``: states, covariances, inputs and every operation of
            both filters and the transform in numpy float32 (paper Section 8); outputs are float32 then.
    """

    # the estimator protocol (qsim.estimation.api): the kinds it consumes, update(kind, t, values), estimate(t);
    # the loop flies it on its own block (the compiled adapter with its covariance ring, qsim.estimation.seam)
    kinds = ("imu", "pose")
    block = "qsim.estimation.seam:CascadeSeam"
    Settings = EstimatorConfig

    def __init__(self, params: QuadParams, config: EstimatorConfig | None = None, initial=None,
                 rng: np.random.Generator | None = None, *, rpy0=(0.0, 0.0, 0.0),
                 position0=(0.0, 0.0, 0.0), velocity0_W=(0.0, 0.0, 0.0), max_latency_s: float = 0.0,
                 precision: str = "float64") -> None:
        """``initial``: a :class:`qsim.estimation.api.Initial` (the protocol's way to give the start state); it
        sets ``rpy0``, ``position0`` and ``velocity0_W``."""
        if initial is not None:
            rpy0, position0, velocity0_W = initial.rpy, initial.position_W, initial.velocity_W
        if precision not in ("float64", "float32"):
            raise ValueError(f"precision: expected 'float64' or 'float32', got {precision!r}")
        c = config if config is not None else EstimatorConfig()
        self.config = c
        dt = np.dtype(np.float32 if precision == "float32" else np.float64)
        self._f32 = precision == "float32"
        self._dt = dt
        As = R_t(params.imu.rpy)
        self._ps = tuple(np.asarray(params.imu.position_B, dtype=dt).tolist())
        self._g = dt.type(params.vehicle.g) if self._f32 else float(params.vehicle.g)
        self._r1, self._r2 = c.R_attitude, c.R_position
        if self._f32:
            self._r1, self._r2 = dt.type(self._r1), dt.type(self._r2)
        self._tau = c.attitude_error_tau_s if c.attitude_coupling else None
        self._joint = c.attitude_coupling and c.attitude_coupling_model == "state"
        if self._joint:
            self._tau = None  # EKF1's error is a state of EKF2 then, not a white input noise
            if self._f32:
                raise ValueError("estimator.attitude_coupling_model: 'state' runs in float64 only; "
                                 f"got precision {precision!r}")
        P1 = np.diag([c.attitude_std0**2] * 3 + [c.gyro_bias_std0**2] * 3)
        P2 = np.diag([c.velocity_std0**2] * 3 + [c.accel_bias_std0**2] * 3 + [c.position_std0**2] * 3)
        v0_H = (R_t(rpy0).T @ np.asarray(velocity0_W, float)).tolist()
        x1 = [*map(float, rpy0), 0.0, 0.0, 0.0]
        x2 = [*v0_H, 0.0, 0.0, 0.0, *map(float, position0)]
        if c.initial_error == "sample":
            if rng is None:
                raise ValueError("estimator.initial_error: 'sample' needs a random generator (rng)")
            x1 = (np.array(x1) + rng.standard_normal(6) * np.sqrt(np.diag(P1))).tolist()
            x2 = (np.array(x2) + rng.standard_normal(9) * np.sqrt(np.diag(P2))).tolist()
        # both filters in one flat state vector (layout in _kernels); in float32 the same kernels' float32
        # specialisation (their literals typed by _jit.like, their scalar inputs cast by _jit.cast): the state,
        # constants and every operation in float32
        K = _kernels
        X = np.zeros(K.NX_STATE if self._joint else K.NX, dtype=dt)
        X[K.X_X1:K.X_X1 + 6] = x1
        X[K.X_P1:K.X_P1 + 36] = P1.ravel()
        X[K.X_X2:K.X_X2 + 9] = x2
        X[K.X_P2:K.X_P2 + 81] = P2.ravel()
        if self._joint:  # ĉ = 0; the joint covariance of (EKF2's error, EKF1's error) starts as blkdiag(P2, P1)
            Pj = np.zeros((15, 15))
            Pj[0:9, 0:9], Pj[9:15, 9:15] = P2, P1
            X[K.X_PJ:K.X_PJ + 225] = Pj.ravel()
        self._X = X
        self.ekf1, self.ekf2 = _FlatFilter(X, K.X_X1, 6), _FlatFilter(X, K.X_X2, 9)
        C = np.zeros(K.NC, dtype=dt)
        C[K.C_AS:K.C_AS + 9] = np.ascontiguousarray(As, dtype=float).ravel()
        C[K.C_PS:K.C_PS + 3] = self._ps
        C[K.C_C:K.C_C + 7] = (self._g, c.gyro_noise_std**2, c.gyro_bias_walk_std**2, c.accel_noise_std**2,
                              c.accel_bias_walk_std**2, c.position_walk_std**2,
                              self._tau if self._tau is not None else -1.0)
        C[K.C_R1], C[K.C_R2] = self._r1, self._r2
        self._C, self._S, self._OUT = C, np.zeros(K.NS, dtype=dt), np.zeros(K.NOUT, dtype=dt)
        _warm_kernels(dt)
        # the per-sample kernels' compiled entry points for this precision (no per-call type resolution)
        self._imu_step = _jit.entry(K.imu_step, K.imu_step_signature(dt)) if K.AVAILABLE else K.imu_step
        self._record = _jit.entry(K.record, K.record_signature(dt)) if K.AVAILABLE else K.record
        self._replay = max_latency_s > 0.0
        # history entries: [t, imu sample, T_prev after it (the flat state after it is the entry's row of the
        # ring), vision samples fused at t (None: none)]
        self._hist: deque = deque()
        self._ring = np.empty((64 if self._replay else 1, self._X.size), dtype=dt)
        self._ring_next = 0
        self._window = max(c.replay_window_s, max_latency_s)
        self._max_latency = float(max_latency_s)
        self._window_tol = self._window + 1e-9
        self._last = None  # (t, gyro (3), accel (3)) of the newest IMU sample
        self._T_prev = None
        self.rejected: Counter = Counter()
        self.stale = 0
        self.late_fused = 0
        self.replayed_steps = 0
        self.vision_updates = 0
        self.imu_samples = 0
        self._last_update: VisionUpdate | None = None
        self._lu_t = None  # t_measured of a fusion whose VisionUpdate is not built yet
        self.gated = 0  # vision samples rejected by the χ² gate (vision_gate_prob > 0)
        self._gated_t: set = set()
        if c.vision_gate_prob > 0.0:  # chosen here: without a gate _fuse is the plain method (no per-update test)
            if not c.vision_gate_prob < 1.0:
                raise ValueError(f"estimator.vision_gate_prob: expected a probability in [0, 1), got {c.vision_gate_prob!r}")
            from scipy.stats import chi2

            self.gate_threshold = float(chi2.ppf(c.vision_gate_prob, 3))
            self._fuse_ungated = self._fuse
            self._fuse = self._gated_fuse
        else:
            self.gate_threshold = None

    @property
    def last_update(self) -> VisionUpdate | None:
        """Diagnostics of the last vision fusion (None before any)."""
        if self._lu_t is not None:  # built on demand from the kernel's diagnostics
            D = self._S[_kernels.S_D:_kernels.S_D + 26]
            self._last_update = VisionUpdate(self._lu_t, D[0:3].copy(), D[6:15].reshape(3, 3).copy(), float(D[24]),
                                             D[3:6].copy(), D[15:24].reshape(3, 3).copy(), float(D[25]))
            self._lu_t = None
        return self._last_update

    # ---------------------------------------------------------------------------------- linearisation
    # The state the cascade keeps between IMU samples besides its covariances, for the linearisation of the loop
    # (qsim.analysis; the covariances are frozen there): EKF1's x (η̂, b̂_ω), EKF2's x (v̂ in K_H, b̂_a, ζ̂), the
    # ω̂ of the previous sample that EKF2's prediction uses, EKF2's estimate ĉ of EKF1's error ("state" coupling
    # model) and the newest IMU sample (the held input of the next prediction).
    _STATE_NAMES = ("est_roll", "est_pitch", "est_yaw", "est_bgx", "est_bgy", "est_bgz",
                    "est_vx_H", "est_vy_H", "est_vz_H", "est_bax", "est_bay", "est_baz", "est_x", "est_y", "est_z",
                    "est_wprev_x", "est_wprev_y", "est_wprev_z")
    _JOINT_NAMES = ("est_c_roll", "est_c_pitch", "est_c_yaw", "est_c_bgx", "est_c_bgy", "est_c_bgz")
    _SAMPLE_NAMES = ("imu_gyro_x", "imu_gyro_y", "imu_gyro_z", "imu_accel_x", "imu_accel_y", "imu_accel_z")

    def _state_slices(self) -> list:
        K = _kernels
        out = [slice(K.X_X1, K.X_X1 + 6), slice(K.X_X2, K.X_X2 + 9), slice(K.X_WP, K.X_WP + 3)]
        return out + [slice(K.X_XC, K.X_XC + 6)] if self._joint else out

    def _reachable(self) -> range:
        """The history entries a late vision sample can still reach (replay): from the newest at or before
        t_newest − the largest latency to the newest. Their states (means), samples and fused vision samples
        are states of the cascade too: a late sample rewinds to one of them and replays the rest."""
        h = self._hist
        if not self._replay or not h:
            return range(0)
        lim = h[-1][0] - self._max_latency + 1e-9  # a frame measured then rewinds to the entry at or before it
        j0 = 0
        for i in range(len(h) - 1, -1, -1):
            if h[i][0] <= lim:
                j0 = i
                break
        return range(j0, len(h))

    @property
    def state_names(self) -> tuple:
        means = self._STATE_NAMES + (self._JOINT_NAMES if self._joint else ())
        names = means + self._SAMPLE_NAMES
        h = self._hist
        for j, i in enumerate(self._reachable()):
            names += tuple(f"est_h{j}_{n[4:]}" for n in means)
            names += tuple(f"est_h{j}_{n}" for n in self._SAMPLE_NAMES)
            for m in range(len(h[i][3] or ())):
                names += tuple(f"est_h{j}_vision{m}_{a}" for a in ("x", "y", "z", "roll", "pitch", "yaw"))
        return names

    def get_state(self) -> np.ndarray:
        """The state between IMU samples (:attr:`state_names`), covariances excluded; with replay, also the
        reachable history's."""
        self._check_linear()
        last = self._last[1] if self._last is not None else (np.nan,) * 6
        out = [self._X[s] for s in self._state_slices()] + [np.asarray(last, dtype=float)]
        h = self._hist
        for i in self._reachable():
            row = self._ring_row(i)
            out += [row[s] for s in self._state_slices()] + [np.asarray(h[i][1][1], dtype=float)]
            out += [np.array([*pos, *att], dtype=float) for (_, pos, att) in h[i][3] or ()]
        return np.concatenate(out)

    def set_state(self, v) -> None:
        """Set what :meth:`get_state` returns (after an IMU sample: the held sample is part of it)."""
        self._check_linear()
        v = np.asarray(v, dtype=float)
        i = 0
        for s in self._state_slices():
            n = s.stop - s.start
            self._X[s] = v[i:i + n]
            i += n
        if self._last is not None:
            self._last = (self._last[0], tuple(float(a) for a in v[i:i + 6]))
        i += 6
        h = self._hist
        for e in self._reachable():
            row = self._ring_row(e)
            for s in self._state_slices():
                n = s.stop - s.start
                row[s] = v[i:i + n]
                i += n
            h[e][1] = (h[e][1][0], tuple(float(a) for a in v[i:i + 6]))
            i += 6
            fused = h[e][3] or ()
            for m, (tm, _, _) in enumerate(fused):
                fused[m] = (tm, tuple(float(a) for a in v[i:i + 3]), tuple(float(a) for a in v[i + 3:i + 6]))
                i += 6

    def _check_linear(self) -> None:
        if self._f32:
            raise ValueError("estimator: expected precision float64 for a linearisation (float32 rounds each step, "
                             "which finite differences cannot take), got float32")

    # ----------------------------------------------------------------------------------------------
    @property
    def time(self) -> float | None:
        """Time of the newest IMU sample (None before the first)."""
        return None if self._last is None else self._last[0]

    def feed(self, m: Measurement) -> bool:
        """Route a measurement by sensor name (``imu``, ``vision``; others are ignored). Malformed ones
        (NaN/inf, wrong length, not a Measurement) are rejected and counted in ``rejected``, never fused.
        Returns True when the measurement was used."""
        name = getattr(m, "name", None)
        if name == "imu":
            if not check_measurement(m, 6, self.rejected):
                return False
            v = m.values
            self.imu(m.t_measured, v[0:3], v[3:6])
            return True
        if name == "vision":
            if not check_measurement(m, 6, self.rejected):
                return False
            v = m.values
            return self.vision(m.t_measured, v[0:3], v[3:6])
        if not isinstance(m, Measurement):
            self.rejected["<malformed>"] += 1
        return False

    def imu(self, t: float, gyro, accel) -> None:
        """An IMU sample taken at t: gyro ω_m [rad/s] and accelerometer a_s [m/s²], both K_S."""
        # the kernels take a 6-tuple of floats (one compiled signature)
        self.imu_values(float(t), (float(gyro[0]), float(gyro[1]), float(gyro[2]),
                                   float(accel[0]), float(accel[1]), float(accel[2])))

    def imu_values(self, t: float, values: tuple) -> None:
        """:meth:`imu` as the sensors and links deliver a sample: ``t`` a float, ``values`` the gyro and the
        accelerometer as one tuple of 6 Python floats (the kernels take them as they are)."""
        last = self._last
        if last is not None:
            if not t > last[0]:
                self.rejected["imu (not after the previous sample)"] += 1
                return
            T, Tp1 = self._interval(t - last[0])
            # the kernel also writes the new state into the replay ring (slot −1: no replay); the slot first,
            # as it may grow the ring
            slot = self._ring_slot() if self._replay else -1
            self._imu_step(self._X, self._C, self._S, last[1], T, Tp1, self._ring, slot)
            self._T_prev = T
        elif self._replay:
            self._ring[self._ring_slot()] = self._X
        sample = (t, values)
        self._last = sample
        self.imu_samples += 1
        if self._replay:
            h = self._hist
            h.append([t, sample, self._T_prev, None])
            lim = self._window_tol
            while h[-1][0] - h[0][0] > lim:
                h.popleft()

    def _interval(self, T: float) -> tuple:
        """(T, the predict's T_prev) for a sample T after the newest (``_kernels.interval``, interpreted)."""
        Tp = self._T_prev
        return _kernels._interval(T, Tp is not None, 0.0 if Tp is None else Tp)

    def _ring_slot(self) -> int:
        """The replay ring's row for the history entry about to be appended. Entries are
        appended and dropped in order, so entry j of the history has ring counter next − len + j; the ring
        doubles when it is full (the live rows keep their counters)."""
        ring, h = self._ring, self._hist
        cap = len(ring)
        if len(h) >= cap:
            new = np.empty((2 * cap, ring.shape[1]), dtype=ring.dtype)
            first = self._ring_next - len(h)
            for c in range(first, self._ring_next):
                new[c % (2 * cap)] = ring[c % cap]
            self._ring = ring = new
            cap *= 2
        slot = self._ring_next % cap
        self._ring_next += 1
        return slot

    def _ring_row(self, j: int) -> np.ndarray:
        """The replay ring's row of history entry j (a view)."""
        return self._ring[(self._ring_next - len(self._hist) + j) % len(self._ring)]

    def _save(self, j: int) -> None:
        """The current state as history entry j's (the state just after its IMU sample and the vision
        samples fused at it)."""
        self._ring_row(j)[:] = self._X
        self._hist[j][2] = self._T_prev

    def _load(self, j: int) -> None:
        h = self._hist
        self._X[:] = self._ring_row(j)
        self._last = h[j][1]
        self._T_prev = h[j][2]

    def vision(self, t_measured: float, position, rpy) -> bool:
        """A vision sample of ζ [m] and η [rad] taken at ``t_measured``. Returns True when fused."""
        # the kernels take tuples of floats (one compiled signature)
        position = (float(position[0]), float(position[1]), float(position[2]))
        rpy = (float(rpy[0]), float(rpy[1]), float(rpy[2]))
        return self._vision(t_measured, position, rpy)

    def vision_values(self, t_measured: float, values: tuple) -> bool:
        """:meth:`vision` as the sensors and links deliver a sample: ``values`` = position and attitude as one
        tuple of 6 Python floats (the kernels take them as they are)."""
        return self._vision(t_measured, values[0:3], values[3:6])

    def _vision(self, t_measured: float, position, rpy) -> bool:
        last = self._last
        h = self._hist
        if last is None or t_measured >= last[0] - 1e-9 or not self._replay:
            if last is not None and t_measured < last[0] - 1e-9:
                self.late_fused += 1
            self._fuse(t_measured, position, rpy)
            if self._replay and h:
                e = h[-1]
                if e[3] is None:
                    e[3] = []
                e[3].append((t_measured, tuple(position), tuple(rpy)))
                self._save(len(h) - 1)
            return True
        j = None
        for i in range(len(h) - 1, -1, -1):  # newest first: the latest entry at or before t_measured
            if h[i][0] <= t_measured + 1e-9:
                j = i
                break
        if j is None:
            self.stale += 1
            return False
        self._load(j)
        self._fuse(t_measured, position, rpy)
        if h[j][3] is None:
            h[j][3] = []
        h[j][3].append((t_measured, tuple(position), tuple(rpy)))
        self._save(j)
        for i in range(j + 1, len(h)):
            self._propagate(h[i][1])
            self._last = h[i][1]
            for (tm, pos, att) in h[i][3] or ():
                self._fuse(tm, pos, att)
            self._save(i)
            self.replayed_steps += 1
        return True

    def update(self, kind: str, t_measured: float, values: tuple) -> None:
        """The protocol's entry: an ``"imu"`` sample (ω_s, a_s) or a ``"pose"`` sample (ζ, η) measured at
        ``t_measured`` (:meth:`imu_values`, :meth:`vision_values`); other kinds are not the cascade's."""
        if kind == "imu":
            self.imu_values(t_measured, values)
        elif kind == "pose":
            self.vision_values(t_measured, values)

    def estimate(self, t: float):
        """The protocol's output: :meth:`outputs` as a :class:`qsim.estimation.api.Estimate` (ζ̂, R_t(η̂) v̂,
        η̂, R_r⁻¹(η̂) ω̂; the rotor speeds are the tachometer's)."""
        from qsim.estimation.api import Estimate

        o = self.outputs()
        return Estimate(tuple(o[0]), tuple(o[1]), tuple(o[2]), tuple(o[3]))

    def outputs(self) -> EstimateOutputs:
        """Estimates for the controller at the newest IMU time (see module docstring)."""
        last = self._last
        _kernels.outputs(self._X, self._C, last[1] if last is not None else _ZERO6, last is not None, self._OUT)
        o = self._OUT.tolist() if not self._f32 else list(self._OUT)  # float32: numpy float32 scalars
        return EstimateOutputs(o[0:3], o[3:6], o[6:9], o[9:12], o[12:15])

    def record(self, B: np.ndarray, k: int, e0: int, extra: tuple, H: np.ndarray, fused: bool, u0: int) -> list:
        """:meth:`outputs` as one list (ζ̂, R_t(η̂) v̂, η̂, R_r⁻¹(η̂) ω̂, ω̂: 3 each) and, in
        the same kernel call, the simulation's row k: ``B[k, e0:e0+21]`` = ζ̂, R_t(η̂) v̂, η̂, the gyro and
        accelerometer bias estimates, ``extra`` (6 floats); ``H[k]`` = Σ of EKF1 (36), of EKF2 (81), v̂ (3);
        with ``fused``, ``B[k, u0:u0+15]`` = the last vision update's ν1, ν2, √diag S1, √diag S2, NIS1,
        NIS2, 1.0 (see ``_kernels.record``)."""
        last = self._last
        # the entry point reads B and H as C-contiguous float64 blocks (the seam's are); any other goes through
        # the dispatcher
        rec = self._record if B.flags.c_contiguous and H.flags.c_contiguous else _kernels.record
        rec(self._X, self._C, self._S, last[1] if last is not None else _ZERO6, last is not None,
            self._OUT, B, k, e0, extra, H, fused, u0)
        return self._OUT.tolist()

    # ----------------------------------------------------------------------------------------------
    def _propagate(self, sample) -> None:
        """Predict both filters from the newest sample's time to ``sample``'s, with the newest sample's inputs
        (samples are (t, 6 values))."""
        t0, v = self._last
        T, Tp1 = self._interval(sample[0] - t0)
        self._imu_step(self._X, self._C, self._S, v, T, Tp1, self._ring, -1)
        self._T_prev = T
        self._last = sample

    def _fuse(self, t_measured, position, rpy) -> None:
        _kernels.fuse(self._X, self._C, self._S, position, rpy)
        self.vision_updates += 1
        self._lu_t = float(t_measured)

    def _gated_fuse(self, t_measured, position, rpy) -> None:
        """:meth:`_fuse` behind the χ² gate: the sample is fused only when both innovations' NIS
        νᵀ(C P Cᵀ + R_z)⁻¹ν (EKF1 on η, EKF2 on ζ; 3 dof each) lie within ``gate_threshold``."""
        x1, x2 = self.ekf1.state, self.ekf2.state
        P1, P2 = np.asarray(self.ekf1.P, dtype=float), np.asarray(self.ekf2.P, dtype=float)
        nu1 = np.array((rpy[0] - x1[0], rpy[1] - x1[1], wrap_angle(rpy[2] - x1[2])))  # as _kernels.fuse
        nu2 = np.array((position[0] - x2[6], position[1] - x2[7], position[2] - x2[8]))
        S1 = P1[0:3, 0:3] + float(self._r1) * np.eye(3)
        S2 = P2[6:9, 6:9] + float(self._r2) * np.eye(3)
        thr = self.gate_threshold
        if nu1 @ np.linalg.solve(S1, nu1) > thr or nu2 @ np.linalg.solve(S2, nu2) > thr:
            if t_measured not in self._gated_t:  # a replay meets the same sample again: count it once
                self._gated_t.add(t_measured)
                self.gated += 1
            return
        self._fuse_ungated(t_measured, position, rpy)

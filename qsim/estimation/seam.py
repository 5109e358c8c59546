"""The paper's two EKFs at the controller seam: sensors → (links) → :class:`~qsim.estimation.CascadeEstimator`
on its compiled adapter, with the estimator's per-row series (estimates, covariance diagonals, NEES, innovations).

:class:`CascadeSeam` is the cascade's estimation block (the interface of
:class:`qsim.estimation.loop.PluginEstimation`, which serves every other estimator).
"""

from __future__ import annotations

import math
import operator

import numpy as np

from qsim.control import ControlInput
from qsim.estimation import _kernels
from qsim.sensors.base import check_measurement
from qsim.sensors.base import due as _due
from qsim.kinematics import R_t_batch, wrap_angle
from qsim.result import COLUMNS, COV_BLOCKS, COV_RING_ROWS
from qsim.scenario import Scenario

__all__ = ["CascadeSeam", "attitude_error", "nees"]

_EST0 = COLUMNS["est_position"][0]
_UPD0 = COLUMNS["ekf1_innovation"][0]


class CascadeSeam:
    """The sensors and the EKF cascade at the controller seam, with the estimator's per-step series.

    ``step`` samples the sensors (true biases first: the sample at t_k carries the bias b_k), feeds the
    estimator, and returns the controller's input: η̂, R_r⁻¹(η̂) ω̂, ζ̂, R_t(η̂) v̂ and the tachometer's Ω
    (the last sample; before any, the previous Ω_d, or the hover speed at the first step). ``fill``
    computes the covariance diagonals and NEES of finished rows in bulk.
    """

    series: dict = {}  # no series beyond the loop's own (the cascade's columns are in qsim.result.SERIES)
    checked_columns = 15  # ζ̂, ζ̇̂, η̂, b̂_ω, b̂_a must be finite in every row
    reduction_kind = "cascade"  # qsim.series.Reduction: the EKFs' NEES, NIS and bias errors

    def __init__(self, sc: Scenario, seed: int, plant, ctrl_params, n: int, block: np.ndarray, S: dict,
                 columns: dict, links: dict | None = None, faults=None, events: list | None = None) -> None:
        from qsim.estimation.loop import scenario_suite
        from qsim.sensors import sensor_rng

        cfgs = sc.sensor_configs()
        self.suite = suite = scenario_suite(sc, seed, plant, faults, events)
        spike = faults.vision.latency_spike_s if faults is not None and faults.vision is not None else 0.0
        self.imu = suite.sensors.get("imu")
        vis = cfgs["vision"]
        self.vision_rate = vis.rate_hz if vis.enabled else None
        self.outages = vis.outages if vis.enabled else ()
        from qsim.estimation import CascadeEstimator  # here: a run on the true state needs none of it

        self.est = CascadeEstimator(ctrl_params, sc.estimator_config(), rpy0=sc.initial_rpy,
                                    position0=sc.initial_position, velocity0_W=sc.initial_velocity,
                                    max_latency_s=(vis.latency_s + spike + (links["vision"].config.max_delay(sc.physics_dt)
                                                                    if links and "vision" in links else 0.0))
                                    if vis.enabled else 0.0,
                                    rng=sensor_rng(seed, "estimator"), precision=sc.precision)
        # per row: Σ of EKF1 (36), Σ of EKF2 (81), v̂ (3) in one block (the compiled estimator writes a row
        # in the kernel call that forms its outputs); P1, P2, v_H are views of it. The block is a ring of
        # COV_RING_ROWS rows: every time it is full, fill() reduces its rows to their series (σ, NEES), so a long
        # run does not keep 120 floats per row (346 MB per simulated hour); ring row r is block row base + r.
        R = min(n, COV_RING_ROWS)
        self.H = np.full((R, 120), np.nan)
        self.P1 = self.H[:, 0:36].reshape(R, 6, 6)
        self.P2 = self.H[:, 36:117].reshape(R, 9, 9)
        self.v_H = self.H[:, 117:120]
        assert np.shares_memory(self.P1, self.H) and np.shares_memory(self.P2, self.H)
        self.ring, self.base, self.filled = R, 0, 0
        self.S = S  # the run's series: the ring is reduced into them
        self.Bv = block  # block rows from base on (the compiled record writes its row r of this view)
        self.omega_meas = None
        self.hover = (ctrl_params.hover_speed,) * 4
        self._seen = 0
        self.B = block
        block[:, COLUMNS["vision_fused"][0]] = 0.0
        self.links = dict(links or {})
        self.held = {name: 0 for name in self.links}
        self._senders = {name: link.send for name, link in self.links.items()}
        # receiving side, in the links' order: (path, receive, its route group: 0 imu, 1 vision, 2 tachometer)
        self._routes = [(name, link.receive, _GROUP.get(name)) for name, link in self.links.items()]
        self._direct: list = []
        self._multi = False  # _direct holds samples of more than one poll
        self._nan3 = (math.nan,) * 3
        self._bias = self._nan3 * 2
        names = list(suite.sensors)
        self._imu_slot = names.index("imu") if "imu" in names else -1
        # the slots an instant of the one-call path may have due: the IMU's, the camera's, the tachometer's
        self._alone = {names.index(n) for n in ("imu", "vision", "tachometer") if n in names}
        self._fast = self._one_call(sc, faults)
        self._fast_links = self._one_call(sc, faults, links=True)
        if self._fast:
            from qsim import _jit

            self._imu_record = _jit.entry(_kernels.imu_record, _kernels.imu_record_signature())
        self._pending = None  # (state, t) of a control instant the one-call path takes (see sample)

    def vision_stats(self):
        """(vision rate [Hz], vision updates) for the summary's vision metrics, None without vision."""
        return (self.vision_rate, self.est.vision_updates) if self.vision_rate else None

    def metrics(self, reduced: dict) -> dict:
        """The estimator's summary fields: the series-derived ones from ``reduced``, the counts from the
        sensors and the estimator."""
        from qsim.metrics import ESTIMATOR_KEYS, ESTIMATOR_SERIES_KEYS

        ce = self.est
        out = dict.fromkeys(ESTIMATOR_KEYS)
        out.update({key: reduced[key] for key in ESTIMATOR_SERIES_KEYS})
        out.update({
            "rejected_measurements": int(sum(self.suite.rejected.values()) + sum(ce.rejected.values()) + ce.stale),
            "late_vision_replayed_steps": int(ce.replayed_steps),
            "imu_samples_used": int(ce.imu_samples),
        })
        return out

    def _one_call(self, sc: Scenario, faults, links: bool = False) -> bool:
        """Whether control instants whose only sensor samples are the IMU's and the tachometer's may take the
        one-call path (:meth:`_consume_one_call`): the built-in IMU on the MuJoCo plant (its gyro, its state's
        accelerometer), no links, no sensor faults, no sensor latency, sampling only at the control instants,
        no replay history, float64. ``links``: whether a compiled loop may take such instants over CAN links
        (:meth:`compiled_link_instant`): the same, but every sensor's path a CAN link on its whole-message path
        (``Link.compiled_ok``), the control instant after the row's time (an acquisition window), the replay
        history allowed."""
        from qsim.sensors.imu import Imu
        from qsim.sensors.vision import Vision

        est, imu = self.est, self.imu
        if links:
            ok = (bool(self.links) and all(name in self.links and self.links[name].compiled_ok
                                           for name in self.suite.sensors)
                  and all(link.compiled_ok for link in self.links.values()) and sc.control_delay_s > 0.0)
        else:
            ok = not self.links and sc.control_delay_s == 0.0 and not est._replay
        return (ok and type(imu) is Imu and imu._plant_data is not None
                and (faults is None or not faults.sensor_faults)
                and not any(slot[4] for slot in self.suite._slots)  # a delayed sensor
                and (sc.acquisition_dt or sc.control_dt) == sc.control_dt
                and est._dt == np.float64 and est.gate_threshold is None
                and type(self.suite.sensors.get("vision", Vision())) is Vision and _kernels.AVAILABLE)

    def compiled_instant(self, omega_d_prev: bool):
        """``(before, after)`` for a compiled loop that takes this seam's one-call instants itself
        (``qsim._fly.cascade_instant``): ``before()`` gives the kernel's cascade arguments from the seam's state
        now (the sensors' schedule, their noise blocks and next rows, the estimator's arrays and bookkeeping),
        ``after()`` writes back what the kernel changed. None when the one-call path is off (see
        :meth:`_one_call`), a sensor has outages or is not the built-in one; ``before()`` gives arguments that
        take no instant once a sensor is tapped (:meth:`SensorSuite.tap`: its measurements pass through the tap,
        which the blocks call). ``omega_d_prev``: the loop passes the controller's Ω_d of the previous sample to
        :meth:`consume`."""
        if not self._fast:
            return None
        return self._instant_state(omega_d_prev)

    def _instant_state(self, omega_d_prev: bool):
        """:meth:`compiled_instant`'s ``(before, after)`` (also the core of :meth:`compiled_link_instant`'s), or
        None where a sensor has outages or is not the built-in one."""
        from qsim import _fly
        from qsim.sensors.tachometer import Tachometer
        from qsim.sensors.vision import Vision

        sensors = self.suite.sensors
        kinds = {"imu": None, "tachometer": Tachometer, "vision": Vision}
        for name, cls in kinds.items():
            sen = sensors.get(name)
            if sen is not None and ((cls is not None and type(sen) is not cls) or sen.config.outages):
                return None
        names, slots = list(sensors), self.suite._slots
        roles = {"imu": 0, "vision": 1, "tachometer": 2}
        srole = np.array([roles.get(n, -1) for n in names], dtype=np.int64)
        srate = np.array([slot[2] for slot in slots], dtype=float)
        stol = np.array([slot[3] for slot in slots], dtype=float)
        slast, idx, bk = np.empty(len(slots)), np.zeros(3, dtype=np.int64), np.zeros(_fly.BK_SIZE)
        tout, vout = np.zeros(4), np.zeros(6)
        own = [(sensors.get(n), slots[names.index(n)][1] if n in names else None) for n in ("imu", "tachometer",
                                                                                         "vision")]
        empty = {13: np.zeros((0, 13)), 5: np.zeros((0, 5)), 7: np.zeros((0, 7))}
        imu, tach, vis = (sen for sen, _ in own)
        est = self.est
        c_t = tach._c if tach is not None else np.zeros(5)
        c_v = vis._c if vis is not None else np.zeros(8)
        bk[_fly.BK_HOVER:_fly.BK_HOVER + 4] = self.hover
        bk[_fly.BK_USE_ODP] = 1.0 if omega_d_prev else 0.0
        blocks = [None, None, None]
        measures = [slot[0] for slot in slots]  # a sensor tapped later (SensorSuite.tap) is the blocks' to sample
        untapped = _fly.no_instant()

        active = [False]  # the last before() gave the kernel this seam's state (after() writes it back)

        def before() -> tuple:
            active[0] = all(slot[0] is m for slot, m in zip(slots, measures))
            if not active[0]:
                return untapped
            for j, slot in enumerate(slots):
                slast[j] = math.nan if slot[6] is None else slot[6]
            for j, (sen, rng) in enumerate(own):
                nb = sen._noise if sen is not None else None
                if nb is None or nb._block is None or nb._rng is not rng:  # no block drawn from its stream yet
                    blocks[j] = None
                    idx[j] = 0
                else:
                    blocks[j] = nb._block
                    idx[j] = nb._i
            last = est._last
            bk[_fly.BK_HAS_LAST] = last is not None
            if last is not None:
                bk[_fly.BK_LAST_T] = last[0]
                bk[_fly.BK_LAST_V:_fly.BK_LAST_V + 6] = last[1]
            bk[_fly.BK_HAS_TP] = est._T_prev is not None
            bk[_fly.BK_TP] = 0.0 if est._T_prev is None else est._T_prev
            bk[_fly.BK_SAMPLES], bk[_fly.BK_UPDATES] = est.imu_samples, est.vision_updates
            bk[_fly.BK_HAS_LU] = est._lu_t is not None
            bk[_fly.BK_LU_T] = 0.0 if est._lu_t is None else est._lu_t
            bk[_fly.BK_SEEN] = self._seen
            om = self.omega_meas
            bk[_fly.BK_HAS_OM] = om is not None
            if om is not None:
                bk[_fly.BK_OM:_fly.BK_OM + 4] = om
            bk[_fly.BK_REJECTED] = 0.0
            nz = [blocks[j] if blocks[j] is not None else empty[w] for j, w in enumerate((13, 5, 7))]
            return (True, srate, stol, slast, srole, imu._gyro_adr, nz[0], imu._b, imu._drop_z,
                    nz[1], tach._drop_z if tach is not None else 0.0, c_t,
                    nz[2], vis._drop_z if vis is not None else 0.0, c_v, idx,
                    est._X, est._C, est._S, est._ring, est._OUT, self.Bv, self.H, self.base, _EST0, _UPD0, bk, tout,
                    vout)

        def after() -> None:
            if not active[0]:
                return
            for j, slot in enumerate(slots):
                v = slast[j]
                slot[6] = None if v != v else int(v)
            for j, (sen, _) in enumerate(own):
                if blocks[j] is not None:
                    sen._noise._i = int(idx[j])
            est._last = ((float(bk[_fly.BK_LAST_T]), tuple(bk[_fly.BK_LAST_V:_fly.BK_LAST_V + 6].tolist()))
                         if bk[_fly.BK_HAS_LAST] else None)
            est._T_prev = float(bk[_fly.BK_TP]) if bk[_fly.BK_HAS_TP] else None
            est.imu_samples, est.vision_updates = int(bk[_fly.BK_SAMPLES]), int(bk[_fly.BK_UPDATES])
            est._lu_t = float(bk[_fly.BK_LU_T]) if bk[_fly.BK_HAS_LU] else None
            self._seen = int(bk[_fly.BK_SEEN])
            self.omega_meas = tuple(bk[_fly.BK_OM:_fly.BK_OM + 4].tolist()) if bk[_fly.BK_HAS_OM] else None
            if bk[_fly.BK_REJECTED]:
                self.suite.rejected["imu"] += int(bk[_fly.BK_REJECTED])

        return before, after

    def compiled_link_instant(self, omega_d_prev: bool, LS: np.ndarray):
        """``(before, after)`` for a compiled loop that takes this seam's instants over CAN links itself
        (``qsim._fly.link_instant``): ``before()`` gives :meth:`compiled_instant`'s arguments and then the replay
        history's (whether it is kept, its window, its entries as the kernel keeps them), the sensor links' state
        in rows 0-2 of ``LS`` (IMU, camera, tachometer; ``Link.to_row``); None when it cannot fly now (a sensor
        tapped, a message in flight). ``after()`` writes back what the kernel changed: the cascade's bookkeeping,
        the links' (``Link.from_row``) and their held and rejected counts, the history's new entries. None when
        the path is off (:meth:`_one_call` with links)."""
        from qsim import _fly
        from qsim.link_rows import L_ON

        if not self._fast_links:
            return None
        core = self._instant_state(omega_d_prev)
        if core is None:
            return None
        before_core, after_core = core
        est = self.est
        replay, lim = bool(est._replay), float(est._window_tol)
        paths = [(j, name, self.links.get(name)) for j, name in enumerate(("imu", "vision", "tachometer"))]
        hist = [np.zeros((len(est._ring), _fly.HI_SIZE))]
        mark = [None]  # (ring counter, entries, visions of the newest entry) as before() handed them over
        box = [None]  # the bookkeeping array before_core gave
        kept = [0]  # HIST holds the times of the entries from this ring counter on (the kernel wrote them)
        HI_T, HI_V, HI_TP, HI_NV = _fly.HI_T, _fly.HI_V, _fly.HI_TP, _fly.HI_NV

        def before():
            for j, _, link in paths:
                if link is None:
                    LS[j, L_ON] = 0.0
                elif not link.to_row(LS[j]):
                    return None
            args = before_core()
            if not args[0]:  # a sensor tapped: the blocks sample
                return None
            bk = box[0] = args[-3]
            H = hist[0]
            if replay:
                h, cap, rn = est._hist, len(est._ring), est._ring_next
                if H.shape[0] != cap:  # the ring grew
                    H = hist[0] = np.zeros((cap, _fly.HI_SIZE))
                    kept[0] = 0
                n = len(h)
                first = rn - n
                # the times of the entries the blocks appended since the last call (a time never changes)
                for c in range(max(first, kept[0]), rn):
                    H[c % cap, HI_T] = h[c - first][0]
                nv = len(h[-1][3] or ()) if n else 0
                if n:
                    H[(rn - 1) % cap, HI_NV] = nv
                bk[_fly.BK_RN], bk[_fly.BK_HLEN], bk[_fly.BK_RN0] = rn, n, rn
                mark[0] = (rn, n, nv)
            return args + (replay, lim, H)

        def after() -> None:
            after_core()
            for j, name, link in paths:
                if link is not None:
                    held, rej = link.from_row(LS[j])
                    self.held[name] += held
                    if rej:
                        self.suite.rejected[name] += rej
            if not replay or mark[0] is None:
                return
            rn0, n0, nv0 = mark[0]
            mark[0] = None
            bk, H = box[0], hist[0]
            h, cap = est._hist, len(est._ring)
            rn1, hlen = int(bk[_fly.BK_RN]), int(bk[_fly.BK_HLEN])
            if n0:  # frames fused at the newest entry before the call's first IMU sample
                row = H[(rn0 - 1) % cap].tolist()
                e = h[-1]
                for i in range(nv0, int(row[HI_NV])):
                    if e[3] is None:
                        e[3] = []
                    e[3].append(_vision_entry(row, i))
            drop = len(h) + rn1 - rn0 - hlen  # the older entries now out of the window
            if drop >= len(h):
                h.clear()
            else:
                for _ in range(drop):
                    h.popleft()
            c0 = max(rn0, rn1 - hlen)
            if rn1 > c0:  # the call's entries still in the window, in order
                E = H[np.arange(c0, rn1) % cap]
                T, V, TP = E[:, HI_T].tolist(), E[:, HI_V:HI_V + 6].tolist(), E[:, HI_TP].tolist()
                first = len(h)
                h.extend([tm, (tm, tuple(v)), tp, None] for tm, v, tp in zip(T, V, TP))
                for i in np.flatnonzero(E[:, HI_NV]).tolist():  # the entries with frames fused at them
                    row = E[i].tolist()
                    h[first + i][3] = [_vision_entry(row, j) for j in range(int(row[HI_NV]))]
            est._ring_next = rn1
            kept[0] = rn1  # the times of the entries now in the window are HIST's

        return before, after

    def _due_alone(self, s, t: float) -> bool:
        """The one-call path at t (see :meth:`_one_call`) when the IMU is due and nothing else but the camera and
        the tachometer: the sensors are scheduled as :meth:`SensorSuite.poll` does, the camera and the tachometer
        sample now (a frame goes to the estimator in the call, the speeds to the controller), the IMU's sample is
        left to :meth:`consume`. False (nothing done): the poll as usual."""
        last = self.est._last
        if last is not None and not t > last[0]:
            return False
        slots = self.suite._slots
        due = []
        for j, slot in enumerate(slots):
            kk = _due(t, slot[2], slot[3], slot[6])
            if kk >= 0:
                if j not in self._alone:
                    return False
                due.append((slot, kk))
        if not due or due[0][0] is not slots[self._imu_slot]:
            return False
        frame = None
        rejected = self.suite.rejected
        for slot, kk in due:
            slot[6] = kk
            if slot is due[0][0]:
                continue
            measure, rng, _, _, _, _, _, size, trusted = slot  # the sample as the poll takes it
            m = measure(s, t, rng)
            if m is not None and ((trusted and m.valid) or check_measurement(m, size, rejected)):
                if m.name == "vision":
                    frame = m.values
                else:
                    self.omega_meas = m.values
        self._pending = (s, t, frame)
        return True

    def sample(self, k: int, s, t: float, first: bool = False) -> None:
        """The sensors due at t sample the state; their measurements go into their links (or straight on,
        collected until the next control instant). ``first``: t is the row's time (record the true biases)."""
        imu = self.imu
        if first:
            if self._fast and self._due_alone(s, t):  # (the one-call path reads the biases itself)
                return
            self._bias = imu.biases if imu is not None else self._nan3 * 2  # the biases the row's IMU sample carries
        ms = self.suite.poll(s, t)
        if self.links:
            direct = self._direct
            senders = self._senders
            for m in ms:
                tm, t_av, name, vals, _ = m
                send = senders.get(name)
                if send is None:
                    direct.append(m)
                else:
                    send(t_av, vals, tm, name)
        elif self._direct:
            self._direct.extend(ms)
            self._multi = True
        else:
            self._direct = ms

    def consume(self, k: int, tc: float, omega_d_prev) -> ControlInput:
        """At the control instant ``tc``: what has arrived goes to the estimator; returns the controller input."""
        if self._pending is not None:
            return self._consume_one_call(k, omega_d_prev)
        est = self.est
        ms = self._direct
        self._direct = []
        if self.links:
            self._route_links(ms, tc)
        else:
            if self._multi:  # samples of several polls (one poll's are already in route order: imu, vision, ...)
                ms.sort(key=_ROUTE_ORDER)
                self._multi = False
            for m in ms:  # validated (suite or above); route without re-checking
                name, v = m.name, m.values
                if name == "imu":
                    est.imu_values(m.t_measured, v)
                elif name == "vision":
                    est.vision_values(m.t_measured, v)
                elif name == "tachometer":
                    self.omega_meas = v
        om = self.omega_meas or omega_d_prev or self.hover
        r, fused = self._row(k)
        # outputs, this row's estimates, covariances and update diagnostics: one kernel call
        o = est.record(self.Bv, r, _EST0, self._bias, self.H, fused, _UPD0)
        return _new_tuple(ControlInput, (o[0:3], o[3:6], o[6:9], o[9:12], om))  # ControlInput(...), cheaper

    def _row(self, k: int) -> tuple:
        """(the covariance ring's row of sample k, whether a vision update was fused since the last row); a full
        ring is reduced to its series first and starts over."""
        r = k - self.base
        if r == self.ring:
            self._drain(k)
            r = 0
        n = self.est.vision_updates
        fused = n != self._seen
        self._seen = n
        return r, fused

    def _consume_one_call(self, k: int, omega_d_prev) -> ControlInput:
        """:meth:`consume` of a control instant whose IMU sample :meth:`_due_alone` left (the tachometer's, if
        any, is in): the IMU's sample, the cascade's predict with the previous one and the row in one compiled
        call (``_kernels.imu_record``), the same steps as ``Imu.measure``, ``CascadeEstimator.imu_values`` and
        ``record`` (the same series, tested); the estimator's bookkeeping here."""
        s, t, frame = self._pending
        self._pending = None
        est, imu = self.est, self.imu
        args = imu.sample_inputs(s, t, self.suite._slots[self._imu_slot][1])
        last = est._last
        if last is not None:  # T as imu_values forms it
            T, Tp1 = est._interval(t - last[0])
            v = last[1]
        else:
            T, v, Tp1 = 0.0, _ZERO6, 1.0
        om = self.omega_meas or omega_d_prev or self.hover
        if frame is not None:  # fused in the call below: CascadeEstimator._fuse's count and time
            est.vision_updates += 1
            est._lu_t = float(t)
            pos, att = frame[0:3], frame[3:6]
        else:
            pos = att = _ZERO3
        r, fused = self._row(k)
        code, vals = self._imu_record(*args, est._X, est._C, est._S, v, last is not None, T, Tp1, est._ring,
                                      frame is not None, pos, att, est._OUT, self.Bv, r, _EST0, self.H, fused,
                                      _UPD0)
        if code == 1:
            if last is not None:
                est._T_prev = T
            est._last = (t, vals)
            est.imu_samples += 1
        elif code == 2:  # a non-finite reading: rejected and counted, as the poll does
            check_measurement(imu.measurement(code, t), 6, self.suite.rejected)
        o = est._OUT.tolist()
        return _new_tuple(ControlInput, (o[0:3], o[3:6], o[6:9], o[9:12], om))

    def _route_links(self, ms: list, tc: float) -> None:
        """What has arrived by ``tc`` (links) and the samples of the paths without a link (``ms``) go to the
        estimator in route order: the IMU samples in time order, then vision in time order; the last
        tachometer sample in time order is the one the controller gets (the order a stable sort by
        ``_ROUTE_ORDER`` of them all gives)."""
        est = self.est
        groups = imus, viss, tachs = [], [], []  # items as links deliver them: (t_available, t_measured, values, name)
        for m in ms:
            gi = _GROUP.get(m.name)
            if gi is not None:
                groups[gi].append((m.t_available, m.t_measured, m.values, m.name))
        isf = math.isfinite
        for name, receive, gi in self._routes:
            fresh = False
            for item in receive(tc):
                vals = item[2]
                if vals is None:
                    continue
                if isf(sum(vals)) or all(isf(v) for v in vals):
                    if gi is not None:
                        groups[gi].append(item)
                    fresh = True
                else:  # a finite value beyond float32's range arrives as inf: never fused
                    self.suite.rejected[name] += 1
            if not fresh:
                self.held[name] += 1
        if len(imus) > 1:
            imus.sort(key=_T_MEASURED)
        for _, tm, v, _ in imus:
            est.imu_values(tm, v)
        if viss:
            if len(viss) > 1:
                viss.sort(key=_T_MEASURED)
            for _, tm, v, _ in viss:
                est.vision_values(tm, v)
        if tachs:
            if len(tachs) > 1:
                tachs.sort(key=_T_MEASURED)
            self.omega_meas = tachs[-1][2]

    def rewind(self) -> None:
        """Long-run mode: the (refilled with NaN) working block starts over at row 0."""
        self.B[:, COLUMNS["vision_fused"][0]] = 0.0
        self.H[:] = np.nan
        self.base = self.filled = 0
        self.Bv = self.B

    def _drain(self, k: int) -> None:
        """Rows [base, k) are done: reduce them to their series, then the ring holds rows from k on."""
        self.fill(self.filled, k, self.S)
        self.H[:] = np.nan  # a row never written (a crash row) stays NaN, as in a block of its own
        self.base = k
        self.Bv = self.B[k:]

    def fill(self, k0: int, k1: int, S: dict) -> None:
        """Covariance diagonals and NEES of rows [k0, k1) (vectorised; rows already reduced are skipped)."""
        k0 = max(k0, self.filled)
        if k1 <= k0:
            return
        if k1 - self.base > self.ring:  # a crash row just past a full ring: reduce the ring first
            end = self.base + self.ring
            self.fill(k0, end, S)
            self._drain(end)
            return self.fill(end, k1, S)
        assert k0 >= self.base, (k0, k1, self.base)
        self.filled = k1
        b = self.base
        P1, P2 = self.P1[k0 - b:k1 - b], self.P2[k0 - b:k1 - b]
        S["ekf1_std"][k0:k1] = np.sqrt(np.diagonal(P1, axis1=1, axis2=2))
        S["ekf2_std"][k0:k1] = np.sqrt(np.diagonal(P2, axis1=1, axis2=2))
        e_att = attitude_error(S["est_rpy"][k0:k1], S["rpy"][k0:k1])
        e1 = np.concatenate([e_att, S["est_gyro_bias"][k0:k1] - S["gyro_bias"][k0:k1]], axis=1)
        v_H = np.einsum("nji,nj->ni", R_t_batch(S["rpy"][k0:k1]), S["velocity"][k0:k1])  # R_tᵀ ζ̇
        e2 = np.concatenate([self.v_H[k0 - b:k1 - b] - v_H, S["est_accel_bias"][k0:k1] - S["accel_bias"][k0:k1],
                             S["est_position"][k0:k1] - S["position"][k0:k1]], axis=1)
        S["nees_ekf1"][k0:k1] = nees(P1, e1)
        S["nees_ekf2"][k0:k1] = nees(P2, e2)
        for name, which, i0, i1 in COV_BLOCKS:  # each 3×3 diagonal block and its own NEES
            P, e = (P1, e1) if which == 1 else (P2, e2)
            Pb = P[:, i0:i1, i0:i1]
            S[f"cov_{name}"][k0:k1] = Pb.reshape(len(Pb), 9)
            S[f"nees_{name}"][k0:k1] = nees(np.ascontiguousarray(Pb), np.ascontiguousarray(e[:, i0:i1]))


def _vision_entry(row: list, i: int) -> tuple:
    """Vision sample i of a replay-history row (a list) as ``qsim._fly.link_instant`` keeps it: (t_measured, ζ, η)
    as ``CascadeEstimator._vision`` appends it."""
    from qsim._fly import HI_VIS

    v = row[HI_VIS + 7 * i:HI_VIS + 7 * i + 7]
    return (v[0], tuple(v[1:4]), tuple(v[4:7]))


_GROUP = {"imu": 0, "vision": 1, "tachometer": 2}  # route order; CascadeSeam._route_links's groups
_T_MEASURED = operator.itemgetter(1)
_new_tuple = tuple.__new__
_ZERO6 = (0.0,) * 6  # the sample a predict before the first one would take (never used: have_last is False)
_ZERO3 = (0.0,) * 3  # the frame of an instant without one (not fused)


def _ROUTE_ORDER(m) -> tuple:
    """IMU samples first (in time order), then vision, then the rest: the estimator predicts before it corrects."""
    return (_GROUP.get(m.name, 2), m.t_measured)


def attitude_error(est: np.ndarray, true: np.ndarray) -> np.ndarray:
    """η̂ − η per row (n, 3), the yaw difference wrapped into [−π, π)."""
    e = est - true
    e[:, 2] = wrap_angle(e[:, 2])
    return e


def nees(P: np.ndarray, e: np.ndarray) -> np.ndarray:
    ok = np.all(np.isfinite(e), axis=1)
    out = np.full(len(e), np.nan)
    if ok.any():
        out[ok] = np.einsum("ni,ni->n", e[ok], np.linalg.solve(P[ok], e[ok][..., None])[..., 0])
    return out

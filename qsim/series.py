"""Long runs: series kept at a chosen rate, summary metrics reduced exactly as the run goes.

Every summary metric computed from the series (tracking, estimator, aerodynamic and fault metrics) is
:class:`Reduction`'s: its accumulators are the one place those formulas are written. By default
:func:`qsim.simulate` keeps every control sample's row (158 float64 columns, 455 MB per simulated hour at
10 ms) and reduces them after the run, the whole run as one block. With the scenario's ``series_rate``
(Hz; ``--series-rate HZ``) it keeps a **working block** of :data:`WORKING_ROWS` full-rate rows instead: each
time the block is full (and at the end) :meth:`LongRun.reduce` folds its rows into the running accumulators of
:class:`Reduction`, copies the rows of the samples ``k`` with ``k % every == 0`` (``every = 1 / (series_rate ·
control_dt)``) into the kept series, sends those to the recorder, and the block starts over. Memory is then
the working block, the estimator's covariance ring and the kept series (``8 · 108 · series_rate`` bytes per
simulated second), whatever the duration.

Exact: every summary metric of a long run is the one the default mode gets from its one block of the same
rows. Maxima, minima, counts, final
values, settling and recovery times and fault times are equal bit for bit; the RMS values and means (NEES,
NIS, saturation fraction) are sums over working blocks instead of one numpy sum over the whole run, so they
agree to floating-point summation order (a relative difference of a few 1e-16 per block sum; the tests
allow 1e-12). The kept series are the default series sampled every ``every`` rows, bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

from qsim.outputs import WORKING_ROWS  # full-rate rows of the working block (10 s at 10 ms): the estimator's ring

__all__ = ["WORKING_ROWS", "LongRun", "Reduction", "SERIES_KEYS"]

# the summary keys Reduction computes (the rest of the summary does not depend on the series)
SERIES_KEYS = (
    "position_rms_m", "position_max_m", "position_max_axis_m", "yaw_rms_rad", "final_position_error_m",
    "final_yaw_error_rad", "settling_time_s", "max_tilt_rad", "saturation_fraction", "tracking_failed",
    "rotor_speed_range_radps", "voltage_range_V", "sim_time_s", "real_time_factor",
    "est_position_rms_m", "est_velocity_rms_mps", "est_attitude_rms_rad", "gyro_bias_error_radps",
    "accel_bias_error_mps2", "nees_mean_ekf1", "nees_mean_ekf2", "nis_mean_ekf1", "nis_mean_ekf2",
    "vision_dropout_s", "dropout_recovery_s", "nees_mean", "nis_mean",
    "nees_mean_attitude", "nees_mean_gyro_bias", "nees_mean_velocity", "nees_mean_accel_bias", "nees_mean_position",
    "max_wind_speed_mps", "max_airspeed_mps", "max_drag_force_N", "max_thrust_change_N",
    "fault_max_error_after_m", "fault_exceeded_after_s", "fault_outcome", "fault_recovered_after_s",
)

# the per-block NEES series of the cascade (3 dof each), reduced to their time means nees_mean_<block>
BLOCK_NEES = ("nees_attitude", "nees_gyro_bias", "nees_velocity", "nees_accel_bias", "nees_position")

SETTLE_TOL_M = 0.01  # the settling tolerance: within 1 cm of the final waypoint


def _nanmax(acc, v):
    """max that propagates NaN, as np.max over the whole series does."""
    return v if acc is None else np.maximum(acc, v)


def _fmin(acc, v):
    """min ignoring NaN, as np.nanmin over the whole series (NaN when every value is NaN)."""
    return v if acc is None else np.fmin(acc, v)


def _fmax(acc, v):
    """max ignoring NaN, as np.nanmax over the whole series (NaN when every value is NaN)."""
    return v if acc is None else np.fmax(acc, v)


class _SumSq:
    """Σ over rows of Σ e² (rows where every component is finite) and their count: the RMS of a vector series' norm."""

    __slots__ = ("total", "count")

    def __init__(self) -> None:
        self.total, self.count = 0.0, 0

    def add(self, e: np.ndarray) -> None:
        e = e[np.all(np.isfinite(e), axis=1)]
        if len(e):
            self.total += float(np.sum(np.sum(e**2, axis=1)))
            self.count += len(e)

    def rms(self) -> float:
        return float(np.sqrt(self.total / self.count)) if self.count else float("nan")


class _FiniteMean:
    """Σ and count of the finite values: their mean."""

    __slots__ = ("total", "count")

    def __init__(self) -> None:
        self.total, self.count = 0.0, 0

    def add(self, v: np.ndarray) -> None:
        v = v[np.isfinite(v)]
        if len(v):
            self.total += float(np.sum(v))
            self.count += len(v)

    def mean(self) -> float | None:
        return self.total / self.count if self.count else None


class _FiniteMax:
    """max of the finite values (None without any)."""

    __slots__ = ("value",)

    def __init__(self) -> None:
        self.value = None

    def add(self, v: np.ndarray) -> None:
        v = v[np.isfinite(v)]
        if len(v):
            m = float(np.max(v))
            self.value = m if self.value is None else max(self.value, m)


class Reduction:
    """Running accumulators of every series-derived summary metric (:data:`SERIES_KEYS`), fed block by block.

    ``add(S, k0)`` takes a block of rows (``S``: series arrays of the block's rows, row 0 being the run's sample
    ``k0``), in order; :meth:`metrics` gives the summary keys, which ``qsim.metrics``,
    ``_estimator_metrics``, ``PluginEstimation.metrics`` and ``qsim.faults.metrics.fault_metrics`` place in the
    summary. The default mode feeds the whole run as one block, long-run mode block by block (see the module
    docstring for what is exact); ``tests/unit/test_series_reduction.py`` holds the full-series formulas as
    the oracle.
    """

    def __init__(self, sc, estimator: str | None, outages=(), faults=None) -> None:
        """``estimator``: None (true state), ``"cascade"`` or ``"plugin"``; ``outages``: the vision outages
        ((start, end) [s]); ``faults``: the scenario's fault config (None without faults)."""
        self.Ts = sc.control_dt
        self.final = np.array(sc.waypoints[-1])[:3]
        self.fail_m = sc.tracking_fail_m
        self.estimator = estimator
        self.rows = 0
        self.last: dict | None = None  # the last row's values
        # tracking
        self.n_valid, self.sum_en2, self.sum_ey2, self.sum_sat = 0, 0.0, 0.0, 0.0
        self.max_en = self.max_abs_e = self.max_tilt = None
        self.rotor_min = self.rotor_max = self.volt_min = self.volt_max = None
        self.last_out = None  # the last row farther than the settling tolerance from the final waypoint
        self.settle_t = None  # the time of the row after it (None: not seen yet)
        # estimator
        self.est_pos, self.est_vel, self.est_att = _SumSq(), _SumSq(), _SumSq()
        self.means = {key: _FiniteMean() for key in ("nees_ekf1", "nees_ekf2", "ekf1_nis", "ekf2_nis",
                                                     "est_nees", "est_nis", *BLOCK_NEES)}
        # per outage: [start, end, pre-window σ values, σ0, recovery time]
        self.outages = [[float(a), float(b), [], None, None, False] for a, b in outages]
        # aero
        self.aero = {key: _FiniteMax() for key in ("wind", "airspeed", "drag", "thrust")}
        # faults (after the earliest onset)
        onsets = faults.onsets() if faults is not None else []
        self.fault_t0 = onsets[0][0] if onsets else None
        self.fault_thr = faults.threshold_m if faults is not None else None
        self.f_count, self.f_max, self.f_first, self.f_after, self.f_over, self.f_ended_over = 0, None, None, None, False, False
        self.f_last = None  # the tracking error of the last row after the onset [m]

    # ---------------------------------------------------------------------------------------------------
    def add(self, S: dict, k0: int) -> None:
        t = S["t"]
        L = len(t)
        if not L:
            return
        self.rows = k0 + L
        self._tracking(S, t, L, k0)
        if self.estimator is not None:
            self._estimation(S, t)
        if "wind" in S:
            self.aero["wind"].add(np.linalg.norm(S["wind"], axis=1))
            self.aero["airspeed"].add(S["airspeed"])
            self.aero["drag"].add(np.linalg.norm(S["drag_force"], axis=1))
            self.aero["thrust"].add(np.abs(S["thrust_change"]))
        if self.fault_t0 is not None:
            self._faults(S, t)
        self.last = {key: np.array(S[key][-1]) for key in ("t", "position", "rpy", "est_gyro_bias", "gyro_bias",
                                                           "est_accel_bias", "accel_bias")}

    def _tracking(self, S: dict, t, L: int, k0: int) -> None:
        pos, rpy = S["position"], S["rpy"]
        valid = ~np.isnan(S["ref_yaw"])
        e = pos[valid] - S["ref_position"][valid]
        if len(e):
            en = np.linalg.norm(e, axis=1)
            self.n_valid += len(en)
            self.sum_en2 += float(np.sum(en**2))
            self.max_en = _nanmax(self.max_en, np.max(en))
            self.max_abs_e = _nanmax(self.max_abs_e, np.max(np.abs(e), axis=0))
            ey = rpy[valid, 2] - S["ref_yaw"][valid]
            self.sum_ey2 += float(np.sum(ey**2))
            self.sum_sat += float(np.sum(S["saturated"][valid]))
        tilt = np.arccos(np.clip(np.cos(rpy[:, 0]) * np.cos(rpy[:, 1]), -1, 1))
        self.max_tilt = _nanmax(self.max_tilt, np.max(tilt))
        rs, u = S["rotor_speeds"], S["u_volts"]
        self.rotor_min = _fmin(self.rotor_min, np.fmin.reduce(rs, axis=None))
        self.rotor_max = _fmax(self.rotor_max, np.fmax.reduce(rs, axis=None))
        self.volt_min = _fmin(self.volt_min, np.fmin.reduce(u, axis=None))
        self.volt_max = _fmax(self.volt_max, np.fmax.reduce(u, axis=None))
        if self.last_out is not None and self.settle_t is None:  # the row after the previous block's last outside
            self.settle_t = float(t[0])
        outside = np.nonzero(np.linalg.norm(pos - self.final, axis=1) > SETTLE_TOL_M)[0]
        if len(outside):
            i = int(outside[-1])
            self.last_out = k0 + i
            self.settle_t = float(t[i + 1]) if i + 1 < L else None

    def _estimation(self, S: dict, t) -> None:
        from qsim.estimation.seam import attitude_error as _attitude_error

        self.est_pos.add(S["est_position"] - S["position"])
        self.est_vel.add(S["est_velocity"] - S["velocity"])
        self.est_att.add(_attitude_error(S["est_rpy"], S["rpy"]))
        for key, acc in self.means.items():
            if key in S:
                acc.add(S[key])
        if self.outages and "ekf2_std" in S:
            err = np.linalg.norm(S["est_position"] - S["position"], axis=1)
            sig = np.linalg.norm(S["ekf2_std"][:, 6:9], axis=1)
            for o in self.outages:
                start, end, pre = o[0], o[1], o[2]
                in_pre = (t >= start - 2.0) & (t < start)
                if in_pre.any():
                    pre.append(sig[in_pre])
                if o[4] is not None or o[5]:
                    continue
                after = t >= end - 1e-9
                if not after.any():
                    continue
                if o[3] is None:
                    if not pre:  # no σ before the outage: no recovery time
                        o[5] = True
                        continue
                    o[3] = float(np.median(np.concatenate(pre)))
                idx = np.nonzero(after & (err <= 3.0 * o[3]))[0]
                if len(idx):
                    o[4] = float(t[idx[0]] - end)

    def _faults(self, S: dict, t) -> None:
        t0 = self.fault_t0
        valid = np.isfinite(S["ref_yaw"]) & (t >= t0 - 1e-9)
        ee = np.linalg.norm(S["position"] - S["ref_position"], axis=1)[valid]
        if not len(ee):
            return
        tt = t[valid]
        self.f_count += len(ee)
        self.f_max = _nanmax(self.f_max, np.max(ee))
        self.f_last = float(ee[-1])
        if self.f_over and self.f_ended_over:  # the row after the previous block's last exceeding one
            self.f_after = float(tt[0])
        over = np.nonzero(ee > self.fault_thr)[0]
        if len(over):
            if self.f_first is None:
                self.f_first = float(tt[over[0]])
            self.f_over = True
            i = int(over[-1])
            self.f_ended_over = i == len(ee) - 1
            self.f_after = None if self.f_ended_over else float(tt[i + 1])
        else:
            self.f_ended_over = False

    # ---------------------------------------------------------------------------------------------------
    def metrics(self, crash, wall: float, final_yaw: float, vision: tuple | None = None) -> dict:
        """The :data:`SERIES_KEYS` of the run (those that apply). ``crash``: (t, reason) or None; ``wall``: the
        loop's wall time; ``final_yaw``: the tracker's final yaw target; ``vision``: (rate [Hz], vision updates)
        of the cascade (None when vision is off)."""
        last, m, Ts = self.last, self.rows, self.Ts
        crashed = crash is not None and crash[1] != "interrupted"
        nan = float("nan")
        if self.last_out is None:
            settling = 0.0
        elif self.last_out == m - 1:
            settling = None
        else:
            settling = self.settle_t
        sim_time = float(last["t"] + Ts) if m else 0.0
        if crash is not None:
            sim_time = float(crash[0])
        nv = self.n_valid
        max_en = float(self.max_en) if nv else nan
        out = {
            "position_rms_m": float(np.sqrt(self.sum_en2 / nv)) if nv else nan,
            "position_max_m": max_en,
            "position_max_axis_m": [float(v) for v in self.max_abs_e] if nv else [nan] * 3,
            "yaw_rms_rad": float(np.sqrt(self.sum_ey2 / nv)) if nv else nan,
            "final_position_error_m": float(np.linalg.norm(last["position"] - self.final)),
            "final_yaw_error_rad": float(abs(last["rpy"][2] - final_yaw)),
            "settling_time_s": settling,
            "max_tilt_rad": float(self.max_tilt) if m else nan,
            "saturation_fraction": self.sum_sat / nv if nv else 0.0,
            "tracking_failed": crashed or bool(nv and max_en > self.fail_m),
            "rotor_speed_range_radps": [float(self.rotor_min), float(self.rotor_max)],
            "voltage_range_V": [float(self.volt_min), float(self.volt_max)] if nv else [],
            "sim_time_s": sim_time,
            "real_time_factor": sim_time / wall if wall > 0 else float("inf"),
        }
        if self.estimator is not None:
            out.update({
                "est_position_rms_m": self.est_pos.rms(),
                "est_velocity_rms_mps": self.est_vel.rms(),
                "est_attitude_rms_rad": self.est_att.rms(),
            })
        if self.estimator == "cascade":
            def final_norm(a, b):
                d = last[a] - last[b]
                return float(np.linalg.norm(d)) if np.all(np.isfinite(d)) else None

            dropout = None
            if vision is not None and m:
                rate, updates = vision
                scheduled = int(math.floor(m * Ts * rate + 1e-9))
                dropout = max(0, scheduled - updates) / rate
            recovery = None
            done = [o for o in self.outages if o[1] <= last["t"]]
            if done:
                recovery = done[-1][4]
            out.update({
                "gyro_bias_error_radps": final_norm("est_gyro_bias", "gyro_bias"),
                "accel_bias_error_mps2": final_norm("est_accel_bias", "accel_bias"),
                "nees_mean_ekf1": self.means["nees_ekf1"].mean(),
                "nees_mean_ekf2": self.means["nees_ekf2"].mean(),
                **{f"nees_mean_{key[5:]}": self.means[key].mean() for key in BLOCK_NEES},
                "nis_mean_ekf1": self.means["ekf1_nis"].mean(),
                "nis_mean_ekf2": self.means["ekf2_nis"].mean(),
                "vision_dropout_s": dropout,
                "dropout_recovery_s": recovery,
            })
        elif self.estimator == "plugin":
            out.update({"nees_mean": self.means["est_nees"].mean(), "nis_mean": self.means["est_nis"].mean(),
                        **{f"nees_mean_{key[5:]}": self.means[key].mean() for key in BLOCK_NEES}})
        out.update({
            "max_wind_speed_mps": self.aero["wind"].value,
            "max_airspeed_mps": self.aero["airspeed"].value,
            "max_drag_force_N": self.aero["drag"].value,
            "max_thrust_change_N": self.aero["thrust"].value,
        })
        if self.fault_t0 is not None:
            f = {"fault_max_error_after_m": None, "fault_exceeded_after_s": None, "fault_outcome": None,
                 "fault_recovered_after_s": None}
            if self.f_count:
                f["fault_max_error_after_m"] = float(self.f_max)
                if self.f_first is not None:
                    f["fault_exceeded_after_s"] = float(self.f_first - self.fault_t0)
                if crashed:
                    f["fault_outcome"] = "crashed"
                elif not self.f_over:
                    f["fault_outcome"] = "held"
                elif self.f_ended_over and self.f_last > self.fail_m:
                    f["fault_outcome"] = "diverged"  # it left the run's failure bound and is still out there
                elif self.f_ended_over:
                    f["fault_outcome"] = "degraded"
                else:
                    f["fault_outcome"] = "recovered"
                    f["fault_recovered_after_s"] = float(self.f_after - self.fault_t0)
            elif crashed:
                f["fault_outcome"] = "crashed"
            out.update(f)
        return out


class LongRun:
    """The loop's long-run mode: a working block of ``rows`` full-rate rows, reduced into a :class:`Reduction`
    and sampled into the kept series every time it is full (see the module docstring).

    ``kept``: the kept series (``qsim.result.alloc`` views of ``ceil(n / every)`` rows); ``flushed``: the kept rows
    sent to the recorder so far; ``row0``: the sample of the working block's row 0 (``qsim.checks.Rows`` moves it).
    """

    def __init__(self, sc, n: int, rows: int, reduction: Reduction, kept: dict) -> None:
        self.n, self.every = n, sc.series_every
        self.rows = rows  # the working block's rows (min(n, WORKING_ROWS))
        self.reduction = reduction
        self.kept = kept
        self.flushed = 0
        self.row0 = [0]  # the sample of block row 0 (for a controller step that needs the time)

    def kept_rows(self, m: int) -> int:
        """Kept rows of the first ``m`` samples (the samples 0, every, 2·every, ... below m)."""
        return -(-m // self.every)

    def reduce(self, S: dict, base: int, rows: int, est, recorder, events) -> None:
        """Rows [0, rows) of the working block (samples base … base + rows − 1) are final: the estimator's
        covariance series first, then the reduction, the kept rows, the recorder."""
        if est is not None:
            est.fill(0, rows, S)
        if rows <= 0:
            return
        block = {key: a[:rows] for key, a in S.items()}
        self.reduction.add(block, base)
        every = self.every
        first = (-base) % every  # the first block row of a kept sample
        if first < rows:
            j0, j1 = (base + first) // every, self.kept_rows(base + rows)
            for key, a in block.items():
                self.kept[key][j0:j1] = a[first::every]
            if recorder is not None and j1 > self.flushed:
                recorder.flush(self.flushed, j1, events)
                self.flushed = j1

    @staticmethod
    def restart(B: np.ndarray, est) -> None:
        """The working block starts over: every row NaN again, and the estimator's per-block state."""
        B.fill(np.nan)
        if est is not None and hasattr(est, "rewind"):
            est.rewind()

"""qsim.series.Reduction (the one source of every series-derived summary metric: the default mode reduces the
whole run as one block, long-run mode block by block) against the metrics written out on the full series here
(the oracle: what qsim.sim and qsim.faults.metrics computed before the reduction served both modes), on synthetic
series cut into blocks at every kind of boundary: one block must give the same numbers bit for bit, any cut the
same up to summation order (relative 1e-12)."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from qsim import Scenario
from qsim.series import SERIES_KEYS, Reduction
from qsim.estimation.seam import attitude_error as _attitude_error
from qsim.result import alloc as _alloc

TS = 0.01
N = 900


def _series(seed: int = 3, crash_nan: bool = False) -> dict:
    """A run's series: the error from the reference rises above 0.05 m after 2 s and falls back at 5 s, the
    vehicle settles on the final waypoint, an outage from 3 to 4 s with the estimate drifting and recovering."""
    rng = np.random.default_rng(seed)
    _, S, _ = _alloc(N)
    t = np.arange(N) * TS
    S["t"][:] = t
    bump = 0.08 * np.exp(-((t - 3.5) / 1.0) ** 2)
    S["ref_position"][:] = np.array([1.0, 0.0, 1.0]) * (1 - np.exp(-t))[:, None]
    S["position"][:] = S["ref_position"] + bump[:, None] * np.array([1.0, 0.5, 0.0]) + rng.normal(0, 1e-3, (N, 3))
    S["ref_yaw"][:] = 0.1
    S["ref_yaw"][:7] = np.nan  # the first rows before the reference starts
    S["rpy"][:] = rng.normal(0, 0.02, (N, 3))
    S["rpy"][:, 2] += 0.1
    S["velocity"][:] = rng.normal(0, 0.1, (N, 3))
    S["rotor_speeds"][:] = 400 + rng.normal(0, 5, (N, 4))
    S["u_volts"][:] = 11 + rng.normal(0, 0.5, (N, 4))
    S["u_volts"][:7] = np.nan
    S["saturated"][:] = (rng.random(N) < 0.05).astype(float)
    drift = np.where((t >= 3.0) & (t < 4.2), 0.05 * (t - 3.0), 0.0)
    S["est_position"][:] = S["position"] + rng.normal(0, 2e-3, (N, 3)) + drift[:, None]
    S["est_velocity"][:] = S["velocity"] + rng.normal(0, 1e-2, (N, 3))
    S["est_rpy"][:] = S["rpy"] + rng.normal(0, 1e-3, (N, 3))
    S["ekf2_std"][:] = 2e-3 + 1e-4 * rng.random((N, 9))
    S["nees_ekf1"][:] = rng.chisquare(6, N)
    S["nees_ekf2"][:] = rng.chisquare(9, N)
    S["ekf1_nis"][::10] = rng.chisquare(3, N // 10)
    S["wind"][:] = rng.normal(0, 1, (N, 3))
    S["airspeed"][:] = np.abs(rng.normal(0, 1, N))
    S["airspeed"][5] = np.inf  # not finite: left out, as the oracle does
    if crash_nan:
        S["position"][-1] = np.nan
    return S


class _Faults:
    threshold_m = 0.05

    def onsets(self):
        return [(1.0, "payload")]


# ---- the oracle: each metric on the whole series at once -------------------------------------------------
def _rms_norm(e):
    e = e[np.all(np.isfinite(e), axis=1)]
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1)))) if len(e) else float("nan")


def _finite_mean(v):
    v = v[np.isfinite(v)]
    return float(np.mean(v)) if len(v) else None


def _finite_max(v):
    v = v[np.isfinite(v)]
    return float(np.max(v)) if len(v) else None


def _recovery(S, outages):
    """From the end of the last outage until ‖ζ̂ − ζ‖ ≤ 3σ, σ the median ‖σ_ζ‖ of the 2 s before it."""
    t = S["t"]
    done = [o for o in outages if o[1] <= t[-1]]
    if not done:
        return None
    start, end = done[-1]
    err = np.linalg.norm(S["est_position"] - S["position"], axis=1)
    sig = np.linalg.norm(S["ekf2_std"][:, 6:9], axis=1)
    pre = (t >= start - 2.0) & (t < start)
    if not pre.any():
        return None
    sig0 = float(np.median(sig[pre]))
    idx = np.nonzero((t >= end - 1e-9) & (err <= 3.0 * sig0))[0]
    return float(t[idx[0]] - end) if len(idx) else None


def _tracking(sc, S, final_yaw, crash, wall):
    valid = ~np.isnan(S["ref_yaw"])
    e = S["position"][valid] - S["ref_position"][valid]
    en = np.linalg.norm(e, axis=1) if len(e) else np.zeros(0)
    ey = S["rpy"][valid, 2] - S["ref_yaw"][valid]
    final = np.array(sc.waypoints[-1])
    dist_final = np.linalg.norm(S["position"] - final[:3], axis=1)
    outside = np.nonzero(dist_final > 0.01)[0]
    if len(outside) == 0:
        settling = 0.0
    elif outside[-1] == len(dist_final) - 1:
        settling = None
    else:
        settling = float(S["t"][outside[-1] + 1])
    tilt = np.arccos(np.clip(np.cos(S["rpy"][:, 0]) * np.cos(S["rpy"][:, 1]), -1, 1))
    sim_time = float(S["t"][-1] + sc.control_dt) if crash is None else float(crash[0])
    crashed = crash is not None and crash[1] != "interrupted"
    return {
        "position_rms_m": float(np.sqrt(np.mean(en**2))) if len(en) else float("nan"),
        "position_max_m": float(np.max(en)) if len(en) else float("nan"),
        "position_max_axis_m": [float(v) for v in np.max(np.abs(e), axis=0)] if len(e) else [float("nan")] * 3,
        "yaw_rms_rad": float(np.sqrt(np.mean(ey**2))) if len(ey) else float("nan"),
        "final_position_error_m": float(np.linalg.norm(S["position"][-1] - final[:3])),
        "final_yaw_error_rad": float(abs(S["rpy"][-1, 2] - final_yaw)),
        "settling_time_s": settling,
        "max_tilt_rad": float(np.max(tilt)),
        "saturation_fraction": float(np.mean(S["saturated"][valid])) if valid.any() else 0.0,
        "tracking_failed": crashed or bool(len(en) and float(np.max(en)) > sc.tracking_fail_m),
        "rotor_speed_range_radps": [float(np.nanmin(S["rotor_speeds"])), float(np.nanmax(S["rotor_speeds"]))],
        "voltage_range_V": [float(np.nanmin(S["u_volts"])), float(np.nanmax(S["u_volts"]))] if valid.any() else [],
        "sim_time_s": sim_time,
        "real_time_factor": sim_time / wall,
    }


def _fault(S, fc, crash, fail_m=0.5):
    t0, thr = fc.onsets()[0][0], fc.threshold_m
    t = S["t"]
    valid = np.isfinite(S["ref_yaw"]) & (t >= t0 - 1e-9)
    tt, ee = t[valid], np.linalg.norm(S["position"] - S["ref_position"], axis=1)[valid]
    out = dict.fromkeys(("fault_max_error_after_m", "fault_exceeded_after_s", "fault_outcome", "fault_recovered_after_s"))
    crashed = crash is not None and crash[1] != "interrupted"
    if len(ee):
        out["fault_max_error_after_m"] = float(np.max(ee))
        over = np.nonzero(ee > thr)[0]
        if len(over):
            out["fault_exceeded_after_s"] = float(tt[over[0]] - t0)
        if crashed:
            out["fault_outcome"] = "crashed"
        elif not len(over):
            out["fault_outcome"] = "held"
        elif over[-1] == len(ee) - 1 and ee[-1] > fail_m:
            out["fault_outcome"] = "diverged"
        elif over[-1] == len(ee) - 1:
            out["fault_outcome"] = "degraded"
        else:
            out["fault_outcome"] = "recovered"
            out["fault_recovered_after_s"] = float(tt[over[-1] + 1] - t0)
    elif crashed:
        out["fault_outcome"] = "crashed"
    return out


def _full(sc, S, crash=None):
    m = _tracking(sc, S, 0.1, crash, 1.0)
    m.update({"max_wind_speed_mps": _finite_max(np.linalg.norm(S["wind"], axis=1)),
              "max_airspeed_mps": _finite_max(S["airspeed"]),
              "max_drag_force_N": _finite_max(np.linalg.norm(S["drag_force"], axis=1)),
              "max_thrust_change_N": _finite_max(np.abs(S["thrust_change"]))})
    m.update(_fault(S, _Faults(), crash, sc.tracking_fail_m))
    m.update({"est_position_rms_m": _rms_norm(S["est_position"] - S["position"]),
              "est_velocity_rms_mps": _rms_norm(S["est_velocity"] - S["velocity"]),
              "est_attitude_rms_rad": _rms_norm(_attitude_error(S["est_rpy"], S["rpy"])),
              "nees_mean_ekf1": _finite_mean(S["nees_ekf1"]), "nees_mean_ekf2": _finite_mean(S["nees_ekf2"]),
              "nis_mean_ekf1": _finite_mean(S["ekf1_nis"]), "nis_mean_ekf2": _finite_mean(S["ekf2_nis"]),
              **{f"nees_mean_{b}": _finite_mean(S[f"nees_{b}"])
                 for b in ("attitude", "gyro_bias", "velocity", "accel_bias", "position")},
              "dropout_recovery_s": _recovery(S, [(3.0, 4.0)])})
    return m


def _reduced(sc, S, cuts, crash=None):
    red = Reduction(sc, "cascade", [(3.0, 4.0)], _Faults())
    edges = [0, *cuts, len(S["t"])]
    for a, b in zip(edges[:-1], edges[1:]):
        red.add({key: v[a:b] for key, v in S.items()}, a)
    return red.metrics(crash, 1.0, 0.1)


def _close(a, b, rel):
    if isinstance(a, list):
        return isinstance(b, list) and len(a) == len(b) and all(_close(x, y, rel) for x, y in zip(a, b))
    if isinstance(a, float) and isinstance(b, float):
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        return a == b or abs(a - b) <= rel * max(abs(a), abs(b))
    return a == b and type(a) is type(b)


SC = Scenario(name="reduction", waypoints=((1.0, 0.0, 1.0, 0.1),), duration=N * TS)
KEYS = [k for k in SERIES_KEYS if k not in ("vision_dropout_s", "gyro_bias_error_radps", "accel_bias_error_mps2",
                                            "nees_mean", "nis_mean")]


@pytest.mark.parametrize("cuts", [[], [100], [300, 301, 302, 700], [400, 500], [350, 420], list(range(50, N, 50)),
                                  list(range(1, N, 97))], ids=lambda c: f"{len(c)}cuts")
@pytest.mark.parametrize("crash", [None, (8.99, "state is not finite (NaN or inf)")])
def test_reduction_equals_the_full_series_metrics(cuts, crash):
    """Cuts: none (bit for bit), at the fault's crossings back (t ≈ 5 s), inside the outage's pre-window and
    right after the outage's end, every 50 rows, odd places; with and without a NaN last row (a crash)."""
    S = _series(crash_nan=crash is not None)
    full, red = _full(SC, S, crash), _reduced(SC, S, cuts, crash)
    assert full["fault_outcome"] in ("recovered", "crashed") and full["dropout_recovery_s"] is not None, full
    rel = 0.0 if not cuts else 1e-12
    bad = {k: (full[k], red[k]) for k in KEYS if not _close(full[k], red[k], rel)}
    assert not bad, f"reduction over blocks {cuts} differs from the full-series metrics: {bad}"


def test_settling_and_fault_times_at_a_block_edge():
    """The row after the last one outside the settling tolerance (and after the last exceeding the fault
    threshold) opens the next block: the times come from that block's first row."""
    S = _series()
    d = np.linalg.norm(S["position"] - np.array([1.0, 0.0, 1.0]), axis=1)
    last_out = int(np.nonzero(d > 0.01)[0][-1])
    e = np.linalg.norm(S["position"] - S["ref_position"], axis=1)
    last_over = int(np.nonzero((e > 0.05) & np.isfinite(S["ref_yaw"]))[0][-1])
    full = _full(SC, S)
    for cut in (last_out + 1, last_over + 1):
        red = _reduced(SC, S, [cut])
        for key in ("settling_time_s", "fault_recovered_after_s", "fault_exceeded_after_s", "position_max_m"):
            assert red[key] == full[key], (key, cut, red[key], full[key])
    assert full["settling_time_s"] == pytest.approx((last_out + 1) * TS), (full["settling_time_s"], last_out)

"""The summary of a run: the metrics :func:`qsim.simulate` reports, each with its unit and a one-line
description (:data:`SUMMARY_FIELDS`), and the table ``qsim run`` prints (:func:`format_summary`).

Campaign figures label their axes from :data:`SUMMARY_FIELDS`; the tables of ``docs/scenarios.md`` and
``docs/estimator.md`` name only these fields (``tests/unit/test_docs.py``). Light: only the standard library.
"""

from __future__ import annotations

import math

__all__ = ["SUMMARY_FIELDS", "OPTIONAL_FIELDS", "METRIC_KEYS", "RUNNER_KEYS", "NON_NUMERIC_KEYS", "check_metric_names",
           "format_summary"]

# field: (unit, description), in the order the table prints them
SUMMARY_FIELDS = {
    "position_rms_m": ("m", "RMS of ‖ζ − ζ_d‖ against the smoothed reference"),
    "position_max_m": ("m", "max of ‖ζ − ζ_d‖ against the smoothed reference"),
    "yaw_rms_rad": ("rad", "RMS of Ψ − Ψ_d against the smoothed reference"),
    "final_position_error_m": ("m", "‖ζ − last waypoint‖ at the end"),
    "final_yaw_error_rad": ("rad", "|Ψ − last waypoint's Ψ| at the end"),
    "settling_time_s": ("s", "time after which ζ stays within 1 cm of the last waypoint (null: never)"),
    "waypoints_reached": ("", "waypoints whose switching condition (62)-(63) was met"),
    "waypoints_total": ("", "waypoints in the scenario"),
    "max_tilt_rad": ("rad", "max angle between z_B and z_E"),
    "saturation_fraction": ("", "fraction of control samples with a motor voltage at its limit"),
    "crashed": ("", "the run diverged (NaN state or tilt beyond 90°)"),
    "tracking_failed": ("", "crashed, or the max tracking error exceeded the scenario's tracking_fail_m (0.5 m)"),
    # estimator (— when the loop runs on the true state)
    "est_position_rms_m": ("m", "RMS of ‖ζ̂ − ζ‖ (EKF2 position vs truth)"),
    "est_velocity_rms_mps": ("m/s", "RMS of ‖ζ̇̂ − ζ̇‖ (R_t(η̂) v̂ vs truth, K_E)"),
    "est_attitude_rms_rad": ("rad", "RMS of ‖η̂ − η‖ (EKF1, yaw wrapped)"),
    "gyro_bias_error_radps": ("rad/s", "final ‖b̂_ω − b_ω‖"),
    "accel_bias_error_mps2": ("m/s²", "final ‖b̂_a − b_a‖"),
    "nees_mean_ekf1": ("", "time-averaged NEES of EKF1 (6 when consistent)"),
    "nees_mean_ekf2": ("", "time-averaged NEES of EKF2 (9 when consistent)"),
    "nees_mean_attitude": ("", "time-averaged NEES of EKF1's attitude block (3 when consistent)"),
    "nees_mean_gyro_bias": ("", "time-averaged NEES of EKF1's gyro-bias block (3 when consistent)"),
    "nees_mean_velocity": ("", "time-averaged NEES of EKF2's velocity block (3 when consistent)"),
    "nees_mean_accel_bias": ("", "time-averaged NEES of EKF2's accelerometer-bias block (3 when consistent)"),
    "nees_mean_position": ("", "time-averaged NEES of EKF2's position block (3 when consistent)"),
    "nis_mean_ekf1": ("", "mean NIS of EKF1's vision updates (3 when consistent)"),
    "nis_mean_ekf2": ("", "mean NIS of EKF2's vision updates (3 when consistent)"),
    "vision_dropout_s": ("s", "vision samples scheduled but not fused × vision period"),
    "dropout_recovery_s": ("s", "after the last vision outage: time until ‖ζ̂ − ζ‖ ≤ 3σ (σ before the outage)"),
    "rejected_measurements": ("", "malformed (NaN, wrong length) or too-late samples, never fused"),
    # links and precision (paper Section 8)
    "link_frames_lost": ("", "messages or CAN frames lost on the links"),
    "link_mixed_sets": ("", "ungated CAN sets that mixed frames of different measurement sets"),
    "link_stale_sets": ("", "incomplete CAN sets discarded by the integrity gate"),
    "imu_held_steps": ("", "control steps without a new IMU sample through its link (the last one held)"),
    "float64_diff_position_max_m": ("m", "float32 run: max ‖ζ − ζ(float64)‖ on the same seed"),
    "float64_diff_est_position_max_m": ("m", "float32 run: max ‖ζ̂ − ζ̂(float64)‖"),
    "float64_diff_u_max_V": ("V", "float32 run: max |u − u(float64)|"),
    # aerodynamics beyond eq. (10) (— when every option is off)
    "max_wind_speed_mps": ("m/s", "max ‖w‖ of the wind at the vehicle (steady + gust + turbulence)"),
    "max_airspeed_mps": ("m/s", "max ‖ζ̇ − w‖"),
    "max_drag_force_N": ("N", "max ‖body drag + rotor drag‖"),
    "max_thrust_change_N": ("N", "max |Σ_i ΔT_i| from axial inflow and ground effect"),
    # faults (— without faults; see docs/faults.md)
    "fault_onset_s": ("s", "earliest fault onset"),
    "fault_exceeded_after_s": ("s", "from the onset until ‖ζ − ζ_d‖ first exceeds faults.threshold_m (—: never)"),
    "fault_outcome": ("", "held (never exceeded), recovered (back within the threshold), degraded (beyond it at the end), diverged (beyond tracking_fail_m at the end), crashed"),
    "fault_max_error_after_m": ("m", "max ‖ζ − ζ_d‖ after the onset"),
    "fault_recovered_after_s": ("s", "from the onset until the error is back within the threshold for good"),
    "battery_hover_lost_s": ("s", "first time the pack voltage fell below the hover voltage"),
    "battery_limited_fraction": ("", "fraction of plant steps with a motor command above the pack voltage"),
    "battery_final_soc": ("", "pack state of charge at the end"),
    "battery_min_voltage_V": ("V", "lowest pack terminal voltage"),
    "battery_charge_Ah": ("Ah", "charge drawn from the pack (never more than it held)"),
    "battery_empty_s": ("s", "time the pack ran empty: the run ends there (—: never)"),
    "vision_gated": ("", "vision samples rejected by the χ² innovation gate"),
    "vision_outliers": ("", "vision outliers injected"),
    "vision_latency_spikes": ("", "vision samples delayed by a latency spike"),
    "imu_saturated_samples": ("", "IMU samples with a reading clipped at its range"),
    "sim_time_s": ("s", "simulated time"),
    "wall_time_s": ("s", "wall-clock time of the loop"),
    "real_time_factor": ("", "sim_time_s / wall_time_s"),
}


# fields that only some runs have (None otherwise): the table leaves them out when no run has them
OPTIONAL_FIELDS = {
    "est_position_rms_m", "est_velocity_rms_mps", "est_attitude_rms_rad", "gyro_bias_error_radps",
    "accel_bias_error_mps2", "nees_mean_ekf1", "nees_mean_ekf2", "nis_mean_ekf1", "nis_mean_ekf2",
    "nees_mean_attitude", "nees_mean_gyro_bias", "nees_mean_velocity", "nees_mean_accel_bias", "nees_mean_position",
    "vision_dropout_s", "dropout_recovery_s", "rejected_measurements", "link_frames_lost", "link_mixed_sets",
    "link_stale_sets", "imu_held_steps", "float64_diff_position_max_m", "float64_diff_est_position_max_m",
    "float64_diff_u_max_V", "max_wind_speed_mps", "max_airspeed_mps", "max_drag_force_N", "max_thrust_change_N",
    "float64_diff_u_max_V", "fault_onset_s", "fault_exceeded_after_s", "fault_outcome", "fault_max_error_after_m",
    "fault_recovered_after_s", "battery_hover_lost_s", "battery_limited_fraction", "battery_final_soc", "battery_min_voltage_V",
    "battery_charge_Ah", "battery_empty_s", "vision_gated", "vision_outliers", "vision_latency_spikes", "imu_saturated_samples",
}


# every key of a run's ``Result.metrics`` (qsim.metrics.run_metrics), in its order: the names a scenario's
# summary_metrics and a campaign's metrics and margins.error_metric may use (tests/unit/test_refusals.py checks this
# list against the keys of an actual run, so it cannot rot)
METRIC_KEYS = (
    "position_rms_m", "position_max_m", "position_max_axis_m", "yaw_rms_rad", "final_position_error_m",
    "final_yaw_error_rad", "settling_time_s", "waypoints_reached", "waypoints_total", "max_tilt_rad",
    "saturation_fraction", "tilt_limited_count", "lift_clamped_count", "crashed", "tracking_failed", "crash_reason",
    "crash_time_s", "rotor_speed_range_radps", "voltage_range_V", "sim_time_s", "wall_time_s", "real_time_factor",
    "est_position_rms_m", "est_velocity_rms_mps", "est_attitude_rms_rad", "gyro_bias_error_radps",
    "accel_bias_error_mps2", "nees_mean_ekf1", "nees_mean_ekf2", "nis_mean_ekf1", "nis_mean_ekf2", "vision_dropout_s",
    "dropout_recovery_s", "rejected_measurements", "late_vision_replayed_steps", "imu_samples_used",
    "nees_mean_attitude", "nees_mean_gyro_bias", "nees_mean_velocity", "nees_mean_accel_bias", "nees_mean_position",
    "max_wind_speed_mps", "max_airspeed_mps", "max_drag_force_N", "max_thrust_change_N", "links", "link_frames_lost",
    "link_overflow", "link_stale_sets", "link_mixed_sets", "imu_held_steps", "fault_onset_s", "fault_exceeded_after_s",
    "fault_outcome", "fault_max_error_after_m", "fault_recovered_after_s", "battery_hover_lost_s",
    "battery_limited_fraction", "battery_final_soc", "battery_min_voltage_V", "battery_charge_Ah", "battery_empty_s",
    "vision_gated", "vision_outliers", "vision_latency_spikes", "imu_saturated_samples",
)
# what ``qsim run`` adds to a float32 run's metrics (its float64 twin on the same seed), and ``profile=True``'s
RUNNER_KEYS = ("float64_diff_position_max_m", "float64_diff_est_position_max_m", "float64_diff_u_max_V",
               "float64_diff_position_rms_m", "profile_us")
# the metrics that are not one number (flags, text, lists, tables): no error metric of a margins figure
NON_NUMERIC_KEYS = frozenset({"crashed", "tracking_failed", "crash_reason", "position_max_axis_m",
                              "rotor_speed_range_radps", "voltage_range_V", "links", "fault_outcome", "profile_us"})


def check_metric_names(field: str, names, *, numeric: bool = False, patterns: bool = False) -> None:
    """Raise a one-line ``ValueError`` naming ``field`` for a metric name that no run has (with the closest names);
    ``numeric``: only metrics that are one number; ``patterns``: fnmatch patterns, each must match some metric."""
    import difflib
    import fnmatch

    known = [k for k in (*METRIC_KEYS, *RUNNER_KEYS) if not (numeric and k in NON_NUMERIC_KEYS)]
    for name in names:
        if name in known or (patterns and any(fnmatch.fnmatchcase(k, name) for k in known)):
            continue
        close = difflib.get_close_matches(name, known, n=3, cutoff=0.6)
        if numeric and name in NON_NUMERIC_KEYS:
            what = "a metric that is one number"
        else:
            what = "a metric of the run's summary" + (" (or a pattern matching one)" if patterns else "")
        hint = f"; did you mean {', '.join(close)}?" if close else " (the names: docs/scenarios.md, qsim.summary.METRIC_KEYS)"
        raise ValueError(f"{field}: expected {what}, got {name!r}{hint}")


def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        if v == 0.0 or not math.isfinite(v):
            return f"{v:g}"
        return f"{v:.4g}" if 1e-3 <= abs(v) < 1e5 else f"{v:.3e}"
    return str(v)


def format_summary(results: dict[str, dict], keys=()) -> str:
    """The metrics table, one column per run; ``keys``: only these metrics (default: SUMMARY_FIELDS)."""
    labels = list(results)
    rows = [("metric", *labels)]
    if keys:
        fields = {k: SUMMARY_FIELDS.get(k, ("", "")) for k in keys}
    else:  # leave out the optional groups no run has (the estimator's fields on the true state, ...)
        fields = {k: v for k, v in SUMMARY_FIELDS.items()
                  if k not in OPTIONAL_FIELDS or any(results[l].get(k) is not None for l in labels)}
    for key, (unit, _) in fields.items():
        rows.append((f"{key}" + (f" [{unit}]" if unit else ""), *(_fmt(results[l].get(key)) for l in labels)))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)

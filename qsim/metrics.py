"""The run's summary: the series-derived metrics (reduced by :class:`qsim.series.Reduction`) in their places among
what the blocks count (tracker, controller, estimator, links, faults)."""

from __future__ import annotations

from qsim.links import Link
from qsim.scenario import Scenario

__all__ = ["run_metrics", "profile_us"]

_AERO_KEYS = ("max_wind_speed_mps", "max_airspeed_mps", "max_drag_force_N", "max_thrust_change_N")


def run_metrics(sc: Scenario, reduced: dict, tracker, ctrl, crash, wall: float, est, motor_link, faults,
                 plant) -> dict:
    """The summary: ``reduced`` (the series-derived metrics, :meth:`qsim.series.Reduction.metrics`) in their
    places among what the blocks count."""
    from qsim.faults.metrics import fault_metrics

    metrics = _metrics(sc, reduced, tracker, ctrl, crash, wall)
    metrics.update(est.metrics(reduced) if est is not None else dict.fromkeys(ESTIMATOR_KEYS))
    metrics.update({key: reduced[key] for key in _AERO_KEYS})
    metrics.update(_link_metrics(est, motor_link))
    metrics.update(fault_metrics(reduced, faults, plant, est))
    return metrics


def profile_us(cost: dict, wall: float, rows: int) -> dict:
    """µs per control period of each profiled block, the total, and what no block accounts for ("other")."""
    periods = max(1, rows)
    us = {key: v / periods * 1e6 for key, v in cost.items()}
    us["total"] = wall / periods * 1e6
    us["other"] = us["total"] - sum(v for key, v in us.items() if key != "total")
    return us


def _link_metrics(est, motor_link: Link | None) -> dict:
    links = dict(est.links) if est is not None else {}
    if motor_link is not None:
        links["motors"] = motor_link
    if not links:  # direct connections everywhere: nothing to count
        return {"links": {}, "link_frames_lost": None, "link_overflow": None, "link_stale_sets": None,
                "link_mixed_sets": None, "imu_held_steps": None}
    per = {name: link.counters() for name, link in links.items()}
    if est is not None:
        for name, held in est.held.items():
            per.setdefault(name, {})["held"] = held
    total = lambda key: sum(c.get(key, 0) for c in per.values())  # noqa: E731
    return {
        "links": per,
        "link_frames_lost": total("lost"),
        "link_overflow": total("overflow"),
        "link_stale_sets": total("stale"),
        "link_mixed_sets": total("mixed"),
        "imu_held_steps": per.get("imu", {}).get("held", 0),
    }


# the estimator fields of the summary; None when the loop flies on the true state
ESTIMATOR_KEYS = ("est_position_rms_m", "est_velocity_rms_mps", "est_attitude_rms_rad", "gyro_bias_error_radps",
                  "accel_bias_error_mps2", "nees_mean_ekf1", "nees_mean_ekf2", "nis_mean_ekf1", "nis_mean_ekf2",
                  "vision_dropout_s", "dropout_recovery_s", "rejected_measurements", "late_vision_replayed_steps",
                  "imu_samples_used", "nees_mean_attitude", "nees_mean_gyro_bias", "nees_mean_velocity",
                  "nees_mean_accel_bias", "nees_mean_position")
# those the reduction of the series gives (the others are the estimator's counts)
ESTIMATOR_SERIES_KEYS = tuple(k for k in ESTIMATOR_KEYS if k not in
                              ("rejected_measurements", "late_vision_replayed_steps", "imu_samples_used"))


def _metrics(sc: Scenario, reduced: dict, tracker, ctrl, crash, wall: float) -> dict:
    """The tracking fields: the series-derived ones from ``reduced``, the counts from the tracker and controller."""
    r = reduced
    from qsim.control.api import Capabilities

    counters = Capabilities.of(ctrl).counters
    return {
        "position_rms_m": r["position_rms_m"],
        "position_max_m": r["position_max_m"],
        "position_max_axis_m": r["position_max_axis_m"],
        "yaw_rms_rad": r["yaw_rms_rad"],
        "final_position_error_m": r["final_position_error_m"],
        "final_yaw_error_rad": r["final_yaw_error_rad"],
        "settling_time_s": r["settling_time_s"],
        "waypoints_reached": int(tracker.reached),
        "waypoints_total": len(sc.waypoints),
        "max_tilt_rad": r["max_tilt_rad"],
        "saturation_fraction": r["saturation_fraction"],
        "tilt_limited_count": int(ctrl.tilt_limited_count) if "tilt_limited_count" in counters else 0,
        "lift_clamped_count": int(ctrl.lift_clamped_count) if "lift_clamped_count" in counters else 0,
        "crashed": crash is not None and crash[1] != "interrupted",
        "tracking_failed": r["tracking_failed"],
        "crash_reason": None if crash is None else crash[1],
        "crash_time_s": None if crash is None else float(crash[0]),
        "rotor_speed_range_radps": r["rotor_speed_range_radps"],
        "voltage_range_V": r["voltage_range_V"],
        "sim_time_s": r["sim_time_s"],
        "wall_time_s": wall,
        "real_time_factor": r["real_time_factor"],
    }

"""What a fault did: the summary's fault fields (one source for ``qsim run``, the scenarios and campaigns)."""

from __future__ import annotations

__all__ = ["FAULT_KEYS", "fault_metrics"]

FAULT_KEYS = ("fault_onset_s", "fault_exceeded_after_s", "fault_outcome", "fault_max_error_after_m",
              "fault_recovered_after_s", "battery_hover_lost_s", "battery_limited_fraction", "battery_final_soc", "battery_min_voltage_V",
              "battery_charge_Ah", "battery_empty_s", "vision_gated", "vision_outliers", "vision_latency_spikes", "imu_saturated_samples")


def fault_metrics(reduced: dict, fc, plant, est) -> dict:
    """The fault fields (all None without faults). The tracking error is ‖ζ − ζ_d‖ against the smoothed
    reference (as ``position_max_m``); ``threshold_m`` is ``faults.threshold_m``.

    * ``fault_onset_s``: the earliest scheduled onset;
    * ``fault_exceeded_after_s``: from the onset to the first sample whose error exceeds the threshold (None:
      never);
    * ``fault_outcome``: ``crashed``; ``recovered`` (it exceeded, then the error was back within the threshold
      at the end and stayed there); ``held`` (never exceeded); ``degraded`` (still beyond at the end); ``diverged``
      (beyond the scenario's ``tracking_fail_m`` at the end: a fly-away);
    * ``fault_recovered_after_s``: from the onset to the last crossing back within the threshold (recovered only).

    The four that come from the series are ``reduced``'s (``qsim.series.Reduction``, which computes them);
    the rest are the plant's and the sensors' counts.
    """
    out = dict.fromkeys(FAULT_KEYS)
    if est is not None and getattr(est.est, "gate_threshold", None) is not None:  # the gate runs without faults too
        out["vision_gated"] = int(est.est.gated)
    if fc is None:
        return out
    onsets = fc.onsets()
    if onsets:
        out["fault_onset_s"] = onsets[0][0]
        for key in ("fault_exceeded_after_s", "fault_outcome", "fault_max_error_after_m", "fault_recovered_after_s"):
            out[key] = reduced[key]
    pack = getattr(plant, "pack", None)
    if pack is not None:
        out["battery_hover_lost_s"] = plant.hover_lost_s
        out["battery_final_soc"] = float(pack.soc)
        out["battery_limited_fraction"] = plant.pack_limited / plant.pack_steps if plant.pack_steps else 0.0
        out["battery_min_voltage_V"] = float(pack.min_voltage)  # while it delivered (0 V after the cut-off)
        out["battery_charge_Ah"] = float(pack.charge_As / 3600.0)
        out["battery_empty_s"] = plant.empty_s
    if est is not None:
        counts = getattr(est.suite, "fault_counts", {})
        if "vision" in counts:
            out["vision_outliers"] = int(counts["vision"]["outliers"])
            out["vision_latency_spikes"] = int(counts["vision"]["latency_spikes"])
        if "imu" in counts:
            out["imu_saturated_samples"] = int(counts["imu"].get("saturated", 0))
    return out

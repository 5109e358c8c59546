"""The default viewer layout sent with every recording: a 3-D view and grouped time-series panels.

One run: the 3-D view (with the trails drawn up to the time cursor) and the event log on the left,
tabs of time-series panels on the right (position, attitude, velocity, tracking error, motors,
forces, estimator, biases, flags). With variants: one such tab per variant plus a ``compare`` tab
that overlays the variants' 3-D paths and tracking errors.
"""

from __future__ import annotations

import rerun.blueprint as rrb

from viz.layout import EVENTS, RPY, WORLD, XYZ, root_of

__all__ = ["build_blueprint", "run_layout"]


def _ts(origin: str, name: str) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(origin=origin, name=name)


def _panels(r: str) -> rrb.Tabs:
    ts = f"/{r}timeseries"
    return rrb.Tabs(
        rrb.Vertical(*(_ts(f"{ts}/position/{a}", f"{a} [m]") for a in XYZ), name="position"),
        rrb.Vertical(*(_ts(f"{ts}/attitude/{a}", f"{a} [rad]") for a in RPY), name="attitude"),
        rrb.Vertical(*(_ts(f"{ts}/velocity/{a}", f"v_{a} [m/s]") for a in XYZ),
                     _ts(f"{ts}/reference_acceleration", "reference acceleration [m/s²]"), name="velocity"),
        rrb.Vertical(_ts(f"{ts}/tracking_error/position", "ζ − ζ_d [m]"),
                     _ts(f"{ts}/tracking_error/position_norm", "‖ζ − ζ_d‖ [m]"),
                     _ts(f"{ts}/tracking_error/yaw", "Ψ − Ψ_d [rad]"), name="tracking error"),
        rrb.Vertical(_ts(f"{ts}/rotors", "rotor speeds Ω, Ω_d [rad/s]"),
                     _ts(f"{ts}/motors/voltage", "motor voltages u [V]"),
                     _ts(f"{ts}/body_rates", "body rates (p, q, r) [rad/s]"), name="motors"),
        rrb.Vertical(_ts(f"{ts}/forces/lift", "lift f [N]"), _ts(f"{ts}/forces/torques", "torques τ [N m]"),
                     name="forces"),
        rrb.Vertical(_ts(f"{ts}/estimator/innovation/ekf1", "EKF1 innovation (attitude) [rad]"),
                     _ts(f"{ts}/estimator/innovation/ekf2", "EKF2 innovation (position) [m]"),
                     _ts(f"{ts}/estimator/innovation_std", "innovation std √diag S"),
                     _ts(f"{ts}/estimator/nis", "NIS"), _ts(f"{ts}/estimator/nees", "NEES (vs truth)"),
                     name="estimator"),
        rrb.Horizontal(
            rrb.Vertical(*(_ts(f"{ts}/biases/gyro/{a}", f"gyro bias {a} [rad/s]") for a in XYZ)),
            rrb.Vertical(*(_ts(f"{ts}/biases/accel/{a}", f"accel bias {a} [m/s²]") for a in XYZ)),
            name="biases"),
        rrb.Vertical(_ts(f"{ts}/flags", "saturated, vision fused"), name="flags"),
        name="time series",
    )


def _trail_range() -> rrb.VisibleTimeRange:
    # everything logged up to the time cursor: the per-step trail segments add up to a trail
    from viz.layout import TIMELINE

    return rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.infinite(),
                                end=rrb.TimeRangeBoundary.cursor_relative())


def run_layout(label: str | None = None) -> rrb.Horizontal:
    """The layout of one run (its entities under ``root_of(label)``)."""
    r = root_of(label)
    left = rrb.Vertical(
        rrb.Spatial3DView(origin=f"/{r}{WORLD}", name="3-D" + (f" ({label})" if label else ""),
                          time_ranges=[_trail_range()]),
        rrb.TextLogView(origin=f"/{r}{EVENTS}", name="events"),
        row_shares=[3, 1],
    )
    return rrb.Horizontal(left, _panels(r), column_shares=[2, 3], name=label or "run")


def build_blueprint(labels: list[str] | None = None) -> rrb.Blueprint:
    """The blueprint for a recording of one run (``labels`` None or empty) or of variants (their labels)."""
    if not labels:
        return rrb.Blueprint(run_layout(None), rrb.TimePanel(state="expanded"), collapse_panels=False)
    compare = rrb.Horizontal(
        rrb.Spatial3DView(origin="/", name="3-D, all variants", time_ranges=[_trail_range()],
                          contents=[f"/{root_of(l)}{WORLD}/**" for l in labels]),
        rrb.Vertical(
            rrb.TimeSeriesView(origin="/", name="‖ζ − ζ_d‖ [m]",
                               contents=[f"/{root_of(l)}timeseries/tracking_error/position_norm" for l in labels]),
            rrb.TimeSeriesView(origin="/", name="Ψ − Ψ_d [rad]",
                               contents=[f"/{root_of(l)}timeseries/tracking_error/yaw" for l in labels]),
        ),
        name="compare",
    )
    return rrb.Blueprint(rrb.Tabs(compare, *(run_layout(l) for l in labels)), rrb.TimePanel(state="expanded"),
                         collapse_panels=False)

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
    """A time-series panel without the in-plot legend (rerun draws it over the traces). The series keep one
    colour per role throughout (viz/layout.py COLORS), and the panel's title names them instead."""
    return rrb.TimeSeriesView(origin=origin, name=name, plot_legend=rrb.PlotLegend(visible=False))


# colour keys for the panel titles (viz/layout.py COLORS)
_ROLES = "truth blue · reference grey · waypoint target red · estimate ± 3σ orange"
_XYZ_KEY = "x red · y green · z blue"
_ROTOR_KEY = "1 blue · 2 orange · 3 green · 4 red"


def _panels(r: str) -> rrb.Tabs:
    ts = f"/{r}timeseries"

    def first(i: int, key: str) -> str:
        return f" — {key}" if i == 0 else ""

    return rrb.Tabs(
        rrb.Vertical(*(_ts(f"{ts}/position/{a}", f"{a} [m]{first(i, _ROLES)}") for i, a in enumerate(XYZ)),
                     name="position"),
        rrb.Vertical(*(_ts(f"{ts}/attitude/{a}", f"{a} [rad]{first(i, _ROLES + ' (yaw)')}") for i, a in enumerate(RPY)),
                     name="attitude"),
        rrb.Vertical(*(_ts(f"{ts}/velocity/{a}", f"v_{a} [m/s]{first(i, 'truth blue · reference grey · estimate orange')}")
                       for i, a in enumerate(XYZ)),
                     _ts(f"{ts}/reference_acceleration", f"reference acceleration [m/s²] — {_XYZ_KEY}"), name="velocity"),
        rrb.Vertical(_ts(f"{ts}/tracking_error/position", f"ζ − ζ_d [m] — {_XYZ_KEY}"),
                     _ts(f"{ts}/tracking_error/position_norm", "‖ζ − ζ_d‖ [m]"),
                     _ts(f"{ts}/tracking_error/yaw", "Ψ − Ψ_d [rad]"), name="tracking error"),
        rrb.Vertical(_ts(f"{ts}/rotors", f"rotor speeds Ω and Ω_d [rad/s] — rotor {_ROTOR_KEY}"),
                     _ts(f"{ts}/motors/voltage", f"motor voltages u [V] — motor {_ROTOR_KEY}"),
                     _ts(f"{ts}/body_rates", "body rates [rad/s] — p red · q green · r blue"), name="motors"),
        rrb.Vertical(_ts(f"{ts}/forces/lift", "lift f [N]"),
                     _ts(f"{ts}/forces/torques", "torques τ [N m] — τ_Φ red · τ_Θ green · τ_Ψ blue"), name="forces"),
        rrb.Vertical(_ts(f"{ts}/estimator/innovation/ekf1", "EKF1 innovation (attitude) [rad] — roll red · pitch green · yaw blue"),
                     _ts(f"{ts}/estimator/innovation/ekf2", f"EKF2 innovation (position) [m] — {_XYZ_KEY}"),
                     _ts(f"{ts}/estimator/innovation_std", "innovation std √diag S — EKF1 roll/pitch/yaw, EKF2 x/y/z: red · green · blue"),
                     _ts(f"{ts}/estimator/nis", "NIS — EKF1 red · EKF2 blue"),
                     _ts(f"{ts}/estimator/nees", "NEES (vs truth) — EKF1 red · EKF2 blue"),
                     name="estimator"),
        rrb.Horizontal(
            rrb.Vertical(*(_ts(f"{ts}/biases/gyro/{a}", f"gyro bias {a} [rad/s]{first(i, 'truth blue · estimate ± 3σ orange')}")
                           for i, a in enumerate(XYZ))),
            rrb.Vertical(*(_ts(f"{ts}/biases/accel/{a}", f"accel bias {a} [m/s²]") for a in XYZ)),
            name="biases"),
        rrb.Vertical(_ts(f"{ts}/flags", "flags — voltage saturated red · vision fused blue"), name="flags"),
        rrb.Vertical(_ts(f"{ts}/aero/wind", f"wind at the vehicle w [m/s] — {_XYZ_KEY}"),
                     _ts(f"{ts}/aero/airspeed", "airspeed ‖ζ̇ − w‖ [m/s]"),
                     _ts(f"{ts}/aero/drag_force", f"body + rotor drag [N], K_E — {_XYZ_KEY}"),
                     _ts(f"{ts}/aero/thrust_change", "thrust change Σ ΔT_i (axial inflow, ground effect) [N]"),
                     name="aerodynamics"),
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


# the views get the window: the blueprint tree and the selection panel start collapsed (one click on the
# top bar opens them), the time panel shows its play/scrub bar without the streams tree
_PANELS = (rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"), rrb.TimePanel(state="collapsed"))


def build_blueprint(labels: list[str] | None = None) -> rrb.Blueprint:
    """The blueprint for a recording of one run (``labels`` None or empty) or of variants (their labels)."""
    if not labels:
        return rrb.Blueprint(run_layout(None), *_PANELS)
    compare = rrb.Horizontal(
        rrb.Spatial3DView(origin="/", name="3-D, all variants", time_ranges=[_trail_range()],
                          contents=[f"/{root_of(l)}{WORLD}/**" for l in labels]),
        rrb.Vertical(
            rrb.TimeSeriesView(origin="/", name="‖ζ − ζ_d‖ [m]", plot_legend=rrb.Corner2D.LeftTop,
                               contents=[f"/{root_of(l)}timeseries/tracking_error/position_norm" for l in labels]),
            rrb.TimeSeriesView(origin="/", name="Ψ − Ψ_d [rad]",
                               contents=[f"/{root_of(l)}timeseries/tracking_error/yaw" for l in labels]),
        ),
        name="compare",
    )
    return rrb.Blueprint(rrb.Tabs(compare, *(run_layout(l) for l in labels)), *_PANELS)

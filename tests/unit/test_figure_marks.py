"""The report figures' shared marks (viz.marks): a tracking-error figure for a single run with the
tracking_fail_m line, events (fault onset, crash, gust, vision outage) on the time plots, one (colour, line
style) per variant, the fly-away clipped, safe file names, one skipped line, and the χ² band of the campaign
NEES figure. motor_fault's six variants fly 3 s (the fault at 1 s) to keep it short."""

import re

import numpy as np
import pytest
from scipy.stats import chi2

from qsim.campaign import parse_spec
from qsim.campaign.report import mean_band, summarize
from qsim.campaign.report import write_figures as campaign_figures
from qsim.runner import load_scenario
from qsim.scenario import Scenario
from qsim.sim import simulate
from viz.marks import flyaways, merge_events, run_events, safe_name, unique_names, variant_style
from viz.plots import fig_position_attitude, fig_tracking_errors, write_figures
from tests.oracles.capture import capture_figures

SAFE = re.compile(r"^[A-Za-z0-9_-]+\.png$")




def _event_lines(ax, kind=None):
    return [ln for ln in ax.get_lines() if ln.get_label().startswith("_event" + (f" {kind}" if kind else ""))]


@pytest.fixture(scope="module")
def motor_fault():
    sc = load_scenario("motor_fault")
    return {label: simulate(v.with_overrides({"duration": 3.0, "faults.motor.time_s": 1.0}), seed=0)
            for label, v in sc.runs()}


@pytest.fixture(scope="module")
def hover():
    # the first waypoint is within reach at the start: the switch to the second is an event (t = 0.01 s)
    sc = Scenario(name="hover", waypoints=((0.0, 0.0, 1.05, 0.0), (0.05, 0.0, 1.05, 0.0)),
                  initial_position=(0.0, 0.0, 1.0), duration=2.0,
                  sensors={"vision": {"outages": [(0.8, 1.2)]}},
                  wind={"gust.amplitude": 1.0, "gust.onset": 0.5, "gust.length": 2.0})
    return simulate(sc, seed=0)


def test_safe_names():
    assert safe_name("wind + gust, rotor drag") == "wind_gust_rotor_drag"
    assert safe_name("loss 1%") == "loss_1pct" and safe_name("stuck 18 V") == "stuck_18_V"
    assert safe_name("Ψ gain ×2 é") == "gain_2_e" and safe_name("+++") == "variant"
    assert unique_names(["a b", "a+b", "a,b"]) == {"a b": "a_b", "a+b": "a_b_2", "a,b": "a_b_3"}


def test_variant_styles_are_distinct():
    pairs = [tuple(variant_style(j).values()) for j in range(40)]
    assert len(set(pairs)) == 40
    assert len({variant_style(j)["color"] for j in range(10)}) == 10, "ten colours before a colour repeats"
    assert {variant_style(j)["ls"] for j in range(4)} == {"-"} and variant_style(4)["ls"] == "--"


def test_flyaways():
    assert flyaways({"a": 0.27, "b": 0.92, "c": 1.7, "d": 45.0, "e": 34.7, "f": 0.25}) == {"d", "e"}
    assert flyaways({"a": 1.0}) == set() and flyaways({"a": 0.1, "b": 0.2, "c": 0.3}) == set()


def test_single_run_gets_a_tracking_error_figure_with_the_fail_line(hover, tmp_path, monkeypatch):
    drawn = capture_figures(monkeypatch)
    out = write_figures({"hover": hover}, tmp_path, "hover")
    assert "fig5_tracking_errors.png" in drawn and "fig5_tracking_errors.png" not in out["skipped"]
    ax = drawn["fig5_tracking_errors.png"].axes
    assert [a.get_ylabel() for a in ax[:3]] == ["x − x_d [mm]", "y − y_d [mm]", "z − z_d [mm]"]
    assert ax[3].get_yscale() == "log" and "‖ζ − ζ_d‖ [mm]" in ax[3].get_ylabel()
    fail = [ln for ln in ax[3].get_lines() if ln.get_label().startswith("tracking_fail_m")]
    assert fail and np.allclose(fail[0].get_ydata(), 1e3 * hover.scenario.tracking_fail_m)
    # the error in mm: the x panel's line is 1000 × (x − x_d)
    e = (hover.series["position"] - hover.series["ref_position"])[:, 0] * 1e3
    y = np.asarray([ln for ln in ax[0].get_lines() if ln.get_label() == "hover"][0].get_ydata())
    ok = np.isfinite(y)
    assert np.allclose(y[ok], e[ok])
    for name in out["files"]:
        assert SAFE.match(name.rsplit("/", 1)[-1]), name


def test_gust_vision_outage_and_waypoint_are_events_on_every_time_plot(hover, tmp_path, monkeypatch):
    kinds = {ev.kind for ev in run_events(hover)}
    assert {"gust", "vision", "waypoint"} <= kinds, kinds
    vision = [ev for ev in run_events(hover) if ev.kind == "vision"][0]
    assert (vision.t, vision.t_end) == (0.8, 1.2)
    drawn = capture_figures(monkeypatch)
    write_figures({"hover": hover}, tmp_path, "hover")
    for name, fig in drawn.items():
        if name.startswith("fig6"):
            continue  # 3-D, no time axis
        for a in fig.axes:
            if a.get_visible():
                got = {ln.get_label().split()[-1] for ln in _event_lines(a)}
                assert {"gust", "vision", "waypoint"} <= got, (name, a.get_ylabel(), got)
        texts = {t.get_text().strip() for a in fig.axes for t in a.texts}
        assert "vision lost" in texts and "gust 1 m/s" in texts, (name, texts)


def test_motor_fault_figures(motor_fault, tmp_path, monkeypatch):
    drawn = capture_figures(monkeypatch)
    out = write_figures(motor_fault, tmp_path, "motor_fault")
    names = [f.rsplit("/", 1)[-1] for f in out["files"]]
    assert all(SAFE.match(n) for n in names), names
    assert "fig3_position_attitude_loss_1pct.png" in names and "fig4_motors_stuck_18_V.png" in names
    # one line for every skipped figure (the estimator is off: 3 figures × 6 variants)
    assert len(out["skipped"]) == 18
    line = out["skipped_line"]
    assert "\n" not in line and line.count("(6 variants)") == 3, line
    # the fault onset and the crash on the per-variant time plots
    for label, fig in (("out", drawn["fig3_position_attitude_out.png"]), ("out", drawn["fig4_motors_out.png"])):
        for a in fig.axes:
            assert _event_lines(a, "fault") and _event_lines(a, "crash"), (label, a.get_ylabel())
    assert not _event_lines(drawn["fig3_position_attitude_loss_1pct.png"].axes[0], "crash")
    # the overlay: one fault onset for all six, the crash of "out" in its colour, distinct (colour, style)
    fig = drawn["fig5_tracking_errors.png"]
    ax = fig.axes
    assert len(_event_lines(ax[0], "fault")) == 1 and len(_event_lines(ax[0], "crash")) == 1
    lines = {ln.get_label(): ln for ln in ax[0].get_lines() if not ln.get_label().startswith("_")}
    assert len(lines) == 6
    styles = {(ln.get_color(), ln.get_linestyle()) for ln in lines.values()}
    assert len(styles) == 6, styles
    out_color = [ln.get_color() for k, ln in lines.items() if k.startswith("out")][0]
    assert _event_lines(ax[0], "crash")[0].get_color() == out_color


def test_a_variant_flying_away_is_clipped_and_the_norm_on_a_log_axis(motor_fault, monkeypatch):
    """Two hand-made runs beside the real ones: one of them 100 × farther than the others."""
    import copy

    runs = dict(list(motor_fault.items())[:3])
    far = copy.copy(runs["loss 1%"])
    far.series = dict(far.series)
    far.series["position"] = far.series["ref_position"] + 100.0 * (far.series["position"] - far.series["ref_position"]) + 5.0 * np.linspace(0, 1, len(far.series["t"]))[:, None]
    runs["far away"] = far
    fig = fig_tracking_errors(runs, "flyaway")
    ax = fig.axes
    labels = [ln.get_label() for ln in ax[0].get_lines()]
    assert any(lab.startswith("far away (clipped") for lab in labels), labels
    # the x axis is the others' range, not the fly-away's (5 m)
    others = max(np.nanmax(np.abs((r.series["position"] - r.series["ref_position"])[:, 0])) for k, r in runs.items()
                 if k != "far away") * 1e3
    assert ax[0].get_ylim()[1] == pytest.approx(1.15 * others, rel=1e-6)
    assert ax[3].get_yscale() == "log" and ax[3].get_ylim()[1] > 5e3, "the log panel shows the fly-away whole"
    assert "_clipped" in labels, "a triangle where it leaves the axes"


def test_merge_events():
    from viz.marks import Event

    a = [Event(1.0, "fault", "fault: a", "fault: a"), Event(2.0, "waypoint", "wp 2", "waypoint 2 reached")]
    b = [Event(1.0, "fault", "fault: b", "fault: b"), Event(2.0, "waypoint", "wp 2", "waypoint 2 reached"),
         Event(1.5, "crash", "crash", "crash: tilt")]
    got = [(ev.t, ev.label, run) for ev, run in merge_events({"A": a, "B": b})]
    assert got == [(1.0, "fault onset (2 variants)", None), (1.5, "crash (B)", "B"), (2.0, "wp 2", None)]


def test_fig3_without_events_has_no_event_lines():
    sc = Scenario(name="still", waypoints=((0.0, 0.0, 1.0, 0.0),), initial_position=(0.0, 0.0, 1.0), duration=0.5)
    fig = fig_position_attitude(simulate(sc, seed=0), "still")
    assert not any(_event_lines(a) for a in fig.axes)


def test_campaign_nees_figure_has_the_chi2_band_of_the_run_mean(tmp_path, monkeypatch):
    from matplotlib.figure import Figure

    spec = parse_spec({"name": "t", "scenario": "path", "seeds": 5, "metrics": ["nees_mean_ekf2"],
                       "sweep": [{"key": "noise_scale", "values": [1.0, 3.0]}]})
    rng = np.random.default_rng(0)
    rows = [{"index": i, "point": p.index, "replicate": r, "status": "ok", "nees_mean_ekf2": float(rng.chisquare(9))}
            for i, (p, r) in enumerate((p, r) for p in spec.points for r in range(5))]
    drawn = []
    orig = Figure.savefig
    monkeypatch.setattr(Figure, "savefig", lambda self, *a, **k: (drawn.append(self), orig(self, *a, **k))[1])
    campaign_figures(spec, rows, summarize(spec, rows, ["nees_mean_ekf2"]), ["nees_mean_ekf2"], tmp_path)
    ax = drawn[0].axes[0]
    lo, hi = mean_band(9, 5)
    assert (lo, hi) == pytest.approx((chi2.ppf(0.025, 45) / 5, chi2.ppf(0.975, 45) / 5))
    bands = [c for c in ax.collections if "band of the mean" in (c.get_label() or "")]
    assert bands, [c.get_label() for c in ax.collections]
    ys = np.concatenate([p.vertices[:, 1] for c in ax.collections for p in c.get_paths()
                         if c.get_facecolor().size and np.allclose(c.get_facecolor()[0][:3], (0.172, 0.627, 0.172), atol=0.01)])
    assert ys.min() == pytest.approx(lo) and ys.max() == pytest.approx(hi)
    assert any(np.allclose(ln.get_ydata(), 9.0) for ln in ax.get_lines()), "the expected mean"

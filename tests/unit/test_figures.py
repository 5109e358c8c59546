"""The report figures: moving mean, the consistency figure's counts, campaign axis labels and units,
and no empty campaign figures."""

import math
import struct
from pathlib import Path

import numpy as np
import pytest

from qsim.campaign import parse_spec
from qsim.campaign.labels import key_axis, metric_axis
from qsim.campaign.report import FIG_DPI, FIGSIZE_IN, summarize, write_figures
from viz.plots import FIG_SIZE_PX, fig_consistency, fig_motors, moving_mean


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    return struct.unpack(">II", head[16:24])


def test_moving_mean_closed_form():
    x = np.arange(10, dtype=float)
    m = moving_mean(x, 3)
    # interior: the mean of (i-1, i, i+1) = i; ends: mean of the two samples in the window
    assert np.allclose(m[1:-1], x[1:-1]), m
    assert m[0] == pytest.approx(0.5) and m[-1] == pytest.approx(8.5), (m[0], m[-1])
    y = np.array([1.0, np.nan, 3.0, 5.0])
    my = moving_mean(y, 3)
    assert my[1] == pytest.approx(2.0) and my[0] == pytest.approx(1.0), f"NaN left out of the window: {my}"
    assert np.isnan(moving_mean(np.array([np.nan, np.nan]), 3)).all(), "a window without a finite sample is NaN"
    # an even window is made odd (centred): 4 → 5
    assert np.allclose(moving_mean(x, 4)[2:-2], x[2:-2])


class _Res:
    """A hand-made run: 1000 samples at 10 ms, errors drawn with known σ, NEES that is χ²(n) exactly."""

    def __init__(self, sigma_scale=1.0, seed=0):
        rng = np.random.default_rng(seed)
        n = 1000
        t = np.arange(n) * 0.01
        pos = np.zeros((n, 3))
        rpy = np.zeros((n, 3))
        s_pos, s_att = 0.004, 0.0015  # m, rad
        ekf2_std = np.full((n, 9), 0.01)
        ekf2_std[:, 6:9] = s_pos
        ekf1_std = np.full((n, 6), 1e-3)
        ekf1_std[:, 0:3] = s_att
        self.series = {
            "t": t, "position": pos, "rpy": rpy,
            "est_position": pos + rng.normal(0, sigma_scale * s_pos, (n, 3)),
            "est_rpy": rpy + rng.normal(0, sigma_scale * s_att, (n, 3)),
            "ekf2_std": ekf2_std, "ekf1_std": ekf1_std,
            "nees_ekf2": sigma_scale**2 * rng.chisquare(9, n), "nees_ekf1": sigma_scale**2 * rng.chisquare(6, n),
            "u_volts": 17.0 + rng.normal(0, 1.0, (n, 4)), "rotor_speeds": 440 + rng.normal(0, 2.0, (n, 4)),
            "omega_d": 440 + rng.normal(0, 2.0, (n, 4)), "saturated": np.zeros((n, 1)),
        }


def _titles(fig):
    return [a.get_title() for a in fig.axes]


def test_consistency_figure_counts_inside_the_bands():
    fig = fig_consistency(_Res(1.0), "test")
    titles = _titles(fig)
    # consistent errors: ~99.7 % inside ±3σ per axis (1000 samples: ≥ 98.5 % with probability > 0.999)
    fracs = [float(s.split(": ")[1].split(" %")[0]) for s in titles if "inside ±3σ" in s]
    assert len(fracs) == 6 and min(fracs) >= 98.5, titles
    nees = [float(s.split(": ")[1].split(" %")[0]) for s in titles if "χ²(" in s]
    assert len(nees) == 2 and all(90.0 <= f <= 99.0 for f in nees), f"χ²(n) samples: ~95 % in band, got {titles}"
    # an overconfident filter (errors 3× its σ) shows it: far fewer inside, NEES mean ≈ 9n
    bad = _titles(fig_consistency(_Res(3.0), "test"))
    fr_bad = [float(s.split(": ")[1].split(" %")[0]) for s in bad if "inside ±3σ" in s]
    assert max(fr_bad) < 80.0, bad
    means = [float(s.split("mean ")[1].split(" ")[0]) for s in bad if "χ²(" in s]
    assert means[0] == pytest.approx(81, rel=0.1) and means[1] == pytest.approx(54, rel=0.1), bad


def test_motor_figure_has_one_row_per_motor_and_the_moving_mean(tmp_path):
    fig = fig_motors(_Res(1.0), "test")
    assert len(fig.axes) == 8, f"4 motors × (u, Ω): {len(fig.axes)} axes"
    u_ax = fig.axes[0]
    lines = u_ax.get_lines()
    raw, mean = lines[0].get_ydata(), lines[1].get_ydata()
    assert np.std(mean) < 0.25 * np.std(raw), f"the moving mean smooths the raw trace: {np.std(mean)} vs {np.std(raw)}"
    assert lines[0].get_alpha() < 0.5, "the raw trace is light"
    p = tmp_path / "m.png"
    fig.savefig(p, dpi=100)
    assert _png_size(p) == FIG_SIZE_PX


def test_axis_labels_have_names_and_units():
    assert metric_axis("position_rms_m", [0.03, 0.04]) == ("tracking error RMS ‖ζ − ζ_d‖ [mm]", 1e3)
    assert metric_axis("position_rms_m", [0.03, 40.0]) == ("tracking error RMS ‖ζ − ζ_d‖ [m]", 1.0)
    assert metric_axis("yaw_rms_rad", [0.003]) == ("yaw tracking error RMS |Ψ − Ψ_d| [mrad]", 1e3)
    assert metric_axis("nees_mean_ekf2", [9.0]) == ("run-mean NEES of EKF2 (9 states)", 1.0)
    assert key_axis("links.imu.latency_s", [0.0, 0.09]) == ("IMU link latency [ms]", 1e3)
    assert key_axis("params.vehicle.m", [1.3, 1.5]) == ("vehicle.m [kg]", 1.0)
    assert key_axis("filter_pole", [0.5, 3.0]) == ("reference filter pole p_W [rad/s]", 1.0)
    assert key_axis("noise_scale", [0.0, 3.0]) == ("sensor noise scale [× Table 4 std]", 1.0)


def _rows(spec, values_by_point):
    rows = []
    for p, vals in zip(spec.points, values_by_point):
        for r, (rms, crashed) in enumerate(vals):
            rows.append({"index": len(rows), "point": p.index, "replicate": r, "status": "ok",
                         "position_rms_m": rms, "crashed": crashed})
    return rows


def test_campaign_figures_skip_constant_metrics_and_label_axes(tmp_path):
    spec = parse_spec({"name": "t", "scenario": "point", "seeds": 3, "metrics": ["position_rms_m", "crashed"],
                       "sweep": [{"key": "filter_pole", "values": [0.5, 1.0]}]})
    rows = _rows(spec, [[(0.01, False), (0.012, False), (0.011, False)],
                        [(0.02, False), (0.021, False), (0.019, False)]])
    metrics = ["position_rms_m", "crashed"]
    skipped = {}
    paths = write_figures(spec, rows, summarize(spec, rows, metrics), metrics, tmp_path, skipped=skipped)
    assert [p.name for p in paths] == ["fig_position_rms_m.png"], paths
    assert "fig_crashed.png" in skipped and "crashed = 0" in skipped["fig_crashed.png"], skipped
    assert not (tmp_path / "fig_crashed.png").exists()
    w, h = _png_size(paths[0])
    assert (w, h) == (round(FIGSIZE_IN[0] * FIG_DPI), round(FIGSIZE_IN[1] * FIG_DPI)), (w, h)


def test_campaign_boolean_metric_is_a_fraction_of_runs(tmp_path):
    from matplotlib.figure import Figure

    spec = parse_spec({"name": "t", "scenario": "point", "seeds": 4, "metrics": ["crashed"],
                       "sweep": [{"key": "filter_pole", "values": [0.5, 1.0]}]})
    rows = _rows(spec, [[(0.01, False)] * 4, [(1.0, True), (1.0, False), (1.0, True), (1.0, True)]])
    drawn = []
    orig = Figure.savefig

    def grab(self, *a, **k):
        drawn.append(self)
        return orig(self, *a, **k)

    Figure.savefig = grab
    try:
        write_figures(spec, rows, summarize(spec, rows, ["crashed"]), ["crashed"], tmp_path)
    finally:
        Figure.savefig = orig
    ax = drawn[0].axes[0]
    y = ax.get_lines()[0].get_ydata()
    assert np.allclose(y, [0.0, 0.75]), f"fraction crashed per point: {y}"
    assert ax.get_ylabel() == "fraction of runs: crashed" and ax.get_xlabel() == "reference filter pole p_W [rad/s]"
    assert [t.get_text() for t in ax.texts] == ["0/4", "3/4"], [t.get_text() for t in ax.texts]
    assert math.isclose(ax.get_ylim()[1], 1.12)

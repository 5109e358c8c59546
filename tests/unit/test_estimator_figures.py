"""Every estimation figure for every estimator, through one view (viz.estimates.estimator_view): the cascade,
the complementary filter, the truth, a protocol estimator with a covariance and innovations, and the loop on
the true state. Short runs (2 s); the figures are checked as matplotlib objects (axes, lines, legends, bands)."""

import numpy as np
import pytest
from scipy.stats import chi2

import qsim
from qsim.estimation.api import Estimate
from qsim.scenario import Scenario
from qsim.sim import simulate
from viz.estimates import chi2_band, estimator_view
from viz.plots import diagnostic_panels, fig_consistency, fig_diagnostics, fig_estimate, write_figures
from tests.oracles.capture import capture_figures

TRUE_STATE = "ran on the true state"


class NoisyTruthEstimator:
    """The truth plus white noise of a known σ: its covariance is diag σ² (so its NEES is χ²(9)), and every
    fifth estimate a fake 6-dof pose innovation ν ~ N(0, S) with its S (NIS χ²(6))."""

    kinds = ("truth",)
    SIGMA = np.array([2e-3] * 3 + [1e-2] * 3 + [2e-3] * 3)  # ζ [m], ζ̇ [m/s], η [rad]
    S = np.diag([1e-4] * 3 + [4e-6] * 3)

    def __init__(self, params=None, settings=None, initial=None, rng=None):
        self.rng = rng if rng is not None else np.random.default_rng(0)
        self.x, self.n = None, 0

    def update(self, kind, t, values):
        self.x = values

    def estimate(self, t):
        v, e = self.x, self.rng.normal(0.0, self.SIGMA)
        self.n += 1
        return Estimate(tuple(np.add(v[0:3], e[0:3])), tuple(np.add(v[3:6], e[3:6])), tuple(np.add(v[6:9], e[6:9])),
                        v[9:12], v[12:16])

    def covariance(self):
        return np.diag(self.SIGMA ** 2)

    def innovation(self):
        if self.n % 5:
            return None
        return self.rng.multivariate_normal(np.zeros(6), self.S), self.S


qsim.register_estimator("test-noisy-truth", NoisyTruthEstimator)

ESTIMATORS = ("off", "cascade", "complementary", "truth", "test-noisy-truth")
FLYING = ESTIMATORS[1:]


@pytest.fixture(scope="module")
def runs():
    sc = Scenario(name="hover", waypoints=((0.5, 0.0, 1.0, 0.0),), duration=2.0)
    return {est: simulate(sc.with_overrides({"estimator": est}), seed=0) for est in ESTIMATORS}




def _assert_no_empty_axes(fig, name):
    for a in fig.axes:
        if not a.get_visible():
            continue
        finite = [ln for ln in a.get_lines() if np.isfinite(np.asarray(ln.get_ydata(), dtype=float)).any()]
        assert finite, f"{name}: empty axes {a.get_title()!r} / {a.get_ylabel()!r}"


def _legend_texts(fig) -> set[str]:
    out = set()
    for a in fig.axes:
        if a.get_legend() is not None:
            out |= {t.get_text() for t in a.get_legend().get_texts()}
    for lg in fig.legends:
        out |= {t.get_text() for t in lg.get_texts()}
    return out


def _bands(ax) -> dict[str, tuple[float, float]]:
    """The χ² band patches of an axes: label → (lower, upper) in data units."""
    return {p.get_label(): (p.get_y(), p.get_y() + p.get_height()) for p in ax.patches if "band" in p.get_label()}


def _chi2_axes(fig):
    return [a for a in fig.axes if a.get_ylabel().startswith(("NEES", "NIS"))]


# --------------------------------------------------------------------------------------------------------------
def test_the_view_reads_whichever_series_the_estimator_gave(runs):
    off = estimator_view(runs["off"])
    assert not off.flew and not off.quantities and not off.chi2
    assert TRUE_STATE in off.missing("estimate")

    c = estimator_view(runs["cascade"])
    assert c.estimator == "cascade" and c.has_covariance
    assert [q.key for q in c.quantities] == ["position", "velocity", "attitude", "gyro_bias", "accel_bias"]
    assert [(q.key, q.source) for q in c.with_std()] == [("position", "EKF2"), ("attitude", "EKF1")]
    assert c.quantity("velocity").std is None, "EKF2's σ of v is in K_H, ζ̇̂ in K_E: no band in the wrong frame"
    assert np.array_equal(c.quantity("position").std, runs["cascade"].series["ekf2_std"][:, 6:9])
    assert [(tr.series, tr.dof) for tr in c.nees] == [("nees_ekf2", 9), ("nees_ekf1", 6)]
    assert [(tr.series, tr.dof) for tr in c.nis] == [("ekf2_nis", 3), ("ekf1_nis", 3)]
    assert [i.series for i in c.innovations] == ["ekf2_innovation", "ekf1_innovation"]
    assert c.quantity("attitude").components == ("roll Φ", "pitch Θ", "yaw Ψ")

    for name in ("complementary", "truth"):
        v = estimator_view(runs[name])
        assert v.flew and v.estimator == name and not v.has_covariance and not v.chi2 and not v.innovations
        assert [q.key for q in v.quantities] == ["position", "velocity", "attitude"], "biases stay NaN"
        assert v.missing("estimate") is None
        why = v.missing("consistency")
        assert TRUE_STATE not in why and f"{name!r} gives no covariance" in why, why

    p = estimator_view(runs["test-noisy-truth"])
    assert [(q.key, q.source) for q in p.with_std()] == [("position", None), ("velocity", None), ("attitude", None)]
    assert np.allclose(p.quantity("velocity").std, NoisyTruthEstimator.SIGMA[3:6])
    assert [(tr.series, tr.dof) for tr in p.nees] == [("est_nees", 9)]
    assert [(tr.series, tr.dof) for tr in p.nis] == [("est_nis", 6)], "the run records S's size (est_nis_dof)"
    assert p.nis[0].sparse and not p.nees[0].sparse


@pytest.mark.parametrize("est", ESTIMATORS)
def test_write_figures_draws_each_estimators_figures_without_empty_axes(runs, est, tmp_path, monkeypatch):
    drawn = capture_figures(monkeypatch)
    out = write_figures({"r": runs[est]}, tmp_path, "hover")
    names = {f.rsplit("/", 1)[-1] for f in out["files"]}
    skipped = out["skipped"]
    expect = {"off": set(), "cascade": {"estimate_vs_truth.png", "estimation_consistency.png", "diagnostics.png"},
              "complementary": {"estimate_vs_truth.png"}, "truth": {"estimate_vs_truth.png"},
              "test-noisy-truth": {"estimate_vs_truth.png", "estimation_consistency.png", "diagnostics.png"}}[est]
    est_figs = {"estimate_vs_truth.png", "estimation_consistency.png", "diagnostics.png"}
    assert names & est_figs == expect, (names, skipped)
    assert set(skipped) & est_figs == est_figs - expect, skipped
    for name in expect:
        _assert_no_empty_axes(drawn[name], f"{est}/{name}")
    reasons = " | ".join(skipped.values())
    if est == "off":
        assert skipped["estimate_vs_truth.png"].count(TRUE_STATE) == 1, skipped
        assert TRUE_STATE in skipped["estimation_consistency.png"] and TRUE_STATE in skipped["diagnostics.png"]
    else:
        assert TRUE_STATE not in reasons, f"an estimator flew ({est}): {skipped}"
        for name in est_figs - expect:
            assert f"estimator {est!r}" in skipped[name], skipped


@pytest.mark.parametrize("est", FLYING)
def test_estimate_figure_names_components_and_draws_3sigma_only_with_a_covariance(runs, est):
    fig = fig_estimate(runs[est], "t")
    visible = [a for a in fig.axes if a.get_visible()]
    assert len(visible) == 9, "ζ, ζ̇, η: 3 columns of 3 components"
    texts = _legend_texts(fig)
    for comp in ("x", "y", "z", "roll Φ", "pitch Θ", "yaw Ψ"):
        assert f"{comp} (truth)" in texts and f"{comp} estimate" in texts, texts
    assert not any(t.endswith(("[0]", "[1]", "[2]")) for t in texts), texts
    v = estimator_view(runs[est])
    banded = [a.get_ylabel() for a in visible if any(c.get_label() == "± 3σ" for c in a.collections)]
    assert len(banded) == sum(3 for q in v.kinematic() if q.std is not None), banded
    assert ("± 3σ" in texts) == v.has_covariance
    assert [a.get_ylabel() for a in visible[:3]] == ["x [m]", "x [m/s]", "roll Φ [rad]"], "row 0: ζ, ζ̇, η"
    # the estimate drawn is the estimate series itself
    line = visible[0].get_lines()[1]
    assert np.array_equal(line.get_ydata(), runs[est].series["est_position"][:, 0])


@pytest.mark.parametrize("est, dofs", [("cascade", [9, 6, 3, 3]), ("test-noisy-truth", [9, 6])])
def test_consistency_figure_has_the_chi2_band_of_each_dof(runs, est, dofs):
    fig = fig_consistency(runs[est], "t")
    _assert_no_empty_axes(fig, est)
    axes = _chi2_axes(fig)
    banded = [_bands(a) for a in axes if _bands(a)]
    assert len(banded) == len(dofs), [a.get_ylabel() for a in axes]
    for b, d in zip(banded, dofs):
        (label, (lo, hi)), = b.items()
        assert lo == pytest.approx(chi2.ppf(0.025, d)) and hi == pytest.approx(chi2.ppf(0.975, d)), (d, lo, hi)
        assert label.startswith(f"χ²({d}) 95 % band"), label
        assert (lo, hi) == pytest.approx(chi2_band(d))
    errors = [a for a in fig.axes if "inside ±3σ" in a.get_title()]
    assert len(errors) == {"cascade": 6, "test-noisy-truth": 9}[est]
    assert not any("nan" in a.get_title() for a in fig.axes), [a.get_title() for a in fig.axes]


def test_a_protocol_nis_gets_its_band_once_the_run_records_the_dof(runs):
    """The run records S's size per update (the ``est_nis_dof`` series): the band is χ²(m) of that m; without it
    (a result from before, or another source) the panel is drawn without a band and says so; with the dof in the
    metrics (``est_nis_dof``) or per update (split by dof) the band follows it."""
    import copy

    res = runs["test-noisy-truth"]
    (ax,) = [a for a in _chi2_axes(fig_consistency(res, "t")) if a.get_ylabel().startswith("NIS")]
    (lo, hi), = _bands(ax).values()
    assert (lo, hi) == pytest.approx((chi2.ppf(0.025, 6), chi2.ppf(0.975, 6)))
    r0 = copy.copy(res)
    r0.series = {k: v for k, v in res.series.items() if k != "est_nis_dof"}
    fig = fig_consistency(r0, "t")
    nis = [a for a in _chi2_axes(fig) if a.get_ylabel().startswith("NIS")]
    assert len(nis) == 1 and not _bands(nis[0]) and "does not record the dof" in nis[0].get_title()
    res = r0
    r2 = copy.copy(res)
    r2.metrics = {**res.metrics, "est_nis_dof": 6}
    (ax,) = [a for a in _chi2_axes(fig_consistency(r2, "t")) if a.get_ylabel().startswith("NIS")]
    (lo, hi), = _bands(ax).values()
    assert (lo, hi) == pytest.approx((chi2.ppf(0.025, 6), chi2.ppf(0.975, 6)))
    r3 = copy.copy(res)
    per = np.where(np.isfinite(res.series["est_nis"]), 6.0, np.nan)
    per[np.flatnonzero(np.isfinite(per))[::2]] = 3.0
    r3.series = {**res.series, "est_nis_dof": per}
    assert sorted(tr.dof for tr in estimator_view(r3).nis) == [3, 6]


def test_diagnostics_draw_the_estimators_biases_innovations_and_declared_series(runs):
    c = runs["cascade"]
    fig = fig_diagnostics(c, diagnostic_panels(c), "t")
    _assert_no_empty_axes(fig, "cascade diagnostics")
    titles = [a.get_title() for a in fig.axes]
    assert [t.split(":")[0] for t in titles] == ["EKF1 gyro bias", "EKF2 accelerometer bias",
                                                 "EKF2 innovation (vision position)", "EKF1 innovation (vision attitude)"]
    assert {"x", "y", "z", "roll Φ", "pitch Θ", "yaw Ψ"} <= _legend_texts(fig)

    p = runs["test-noisy-truth"]
    panels = diagnostic_panels(p)
    assert [s.name for s in panels] == ["est_std", "est_nees", "est_nis", "est_cov", "est_nis_dof"]
    fig = fig_diagnostics(p, panels, "t")
    _assert_no_empty_axes(fig, "plugin diagnostics")
    assert {"x", "ẋ", "yaw Ψ"} <= _legend_texts(fig), _legend_texts(fig)
    assert diagnostic_panels(runs["complementary"]) == [], "its declared est_std, est_nees, est_nis are all NaN"


def test_a_declared_series_that_is_all_nan_has_no_panel(runs):
    from viz.plots import declared_series

    assert [s.name for s in declared_series(runs["truth"])] == []
    assert [s.name for s in declared_series(runs["test-noisy-truth"])] == ["est_std", "est_nees", "est_nis",
                                                                          "est_cov", "est_nis_dof"]


def test_each_estimate_panel_has_its_error_at_the_errors_scale(runs):
    """The ± 3σ band of a few centimetres cannot be seen on a metre-scale panel: each position, velocity and attitude
    panel holds an inset of the error in mm, mm/s or mrad, with the band when the estimator gives a covariance."""
    import matplotlib.pyplot as plt

    for est, with_band in (("cascade", True), ("complementary", False)):
        fig = fig_estimate(runs[est], "t")
        insets = [c for a in fig.axes for c in a.child_axes]
        titles = [c.get_title() for c in insets]
        assert sum(t.startswith("error [mm]") for t in titles) == 3, titles
        assert sum(t.startswith("error [mrad]") for t in titles) == 3, titles
        for c in insets:
            err = c.get_lines()[0].get_ydata()
            assert np.isfinite(err).any() and np.nanmax(np.abs(err)) < 500, (est, c.get_title())  # mm-scale values
            assert bool(c.collections) == c.get_title().endswith("in ± 3σ"), (est, c.get_title())
        # the cascade's ζ and η have σ (EKF2's v is in K_H: no band on ζ̇̂); the complementary filter has none
        assert sum(t.endswith("in ± 3σ") for t in titles) == (6 if with_band else 0), titles
        plt.close(fig)

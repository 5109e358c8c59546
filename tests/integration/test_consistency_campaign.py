"""Estimator consistency over Monte-Carlo runs (qsim.campaign.consistency, docs/consistency.md): the nominal
filters pass the time-wise ANEES / ANIS tests and the mis-tuned ones (the vision noise std both EKFs assume
× 0.25 and × 4, the camera's true noise unchanged) fail them.

Confidence: each verdict test has a false-alarm level of 1/600 under consistency (family-wise 1 %), so a
consistent filter fails one of the asserted tests with probability ≤ 1 %; the runs are seeded, so the
outcome is fixed and a failure means the estimator (or the test) changed. The mis-tuned filters' fractions
inside their bands are ≤ 10 % against thresholds ≥ 50 %, far beyond any binomial spread.
"""

import numpy as np
import pytest

from qsim.campaign import load_spec, parse_spec, run_campaign
from qsim.campaign.consistency import ConsistencyConfig, analyze_point, format_verdict, load_series, run_series
from qsim.scenario import Scenario
from qsim.sim import simulate

# the Monte-Carlo set-up of campaigns/consistency.toml: the initial estimation error drawn from the prior Σ₀
MC = {"estimator.initial_error": "sample", "sensors.imu.gyro_bias0": [0.0, 0.0, 0.0],
      "sensors.imu.accel_bias0": [0.0, 0.0, 0.0]}
SCALES = (1.0, 0.25, 4.0)


def _fractions(res):
    return {f: {k: round(t["fraction"], 3) for k, t in ts.items()} for f, ts in res["tests"].items()}


@pytest.fixture(scope="module")
def hover_tunings():
    """16 seeds × 10 s of hover on the analytic plant (physics step 5 ms; the estimator sees only sensor
    samples, so the plant's integrator does not enter) for each tuning: 48 short runs."""
    base = Scenario(name="hover", waypoints=((0.0, 0.0, 0.0, 0.0),), duration=10.0, estimator=True,
                    plant="analytic", physics_dt=0.005).with_overrides(MC)
    out = {}
    for scale in SCALES:
        sc = base.with_overrides({"estimator.vision_noise_scale": scale})
        runs = []
        for seed in range(16):
            r = simulate(sc, seed=seed)
            assert not r.metrics["crashed"], (scale, seed, r.metrics["crash_reason"])
            runs.append(run_series(r.series, 20, sc.control_dt))
        out[scale] = analyze_point(runs, ConsistencyConfig(), keep_curves=False)
    return out


def test_nominal_filters_pass_the_time_wise_anees_and_anis_tests(hover_tunings):
    res = hover_tunings[1.0]
    for f in ("ekf1", "ekf2"):
        for k in ("anees", "anis"):
            t = res["tests"][f][k]
            assert t["passed"], f"nominal {f} {k}: {t['fraction']:.3f} inside < {t['needed']:.3f}; {_fractions(res)}"
    t = res["tests"]["ekf1"]["whiteness"]
    assert t["passed"], f"nominal EKF1 innovations: {t['fraction']:.3f} of lags inside < {t['needed']:.3f}"


@pytest.mark.parametrize("scale", [0.25, 4.0])
def test_mis_tuned_filters_fail_anees_and_anis_clearly(hover_tunings, scale):
    """× 0.25: R_z / 16, over-confident (ANEES, ANIS above their bands); × 4: R_z × 16, under-confident
    (below). Either way ≤ 10 % of the samples lie inside (the first second's samples can: the initial error
    is drawn from Σ₀, whatever R_z the filter assumes)."""
    res = hover_tunings[scale]
    assert not res["consistent"], f"× {scale} called consistent: {_fractions(res)}"
    side = "above" if scale < 1 else "below"
    for f in ("ekf1", "ekf2"):
        for k in ("anees", "anis"):
            t = res["tests"][f][k]
            assert not t["passed"] and t["fraction"] <= 0.1 and t[side] >= 0.9, \
                f"× {scale} {f} {k}: {t['fraction']:.3f} inside, {t[side]:.3f} {side} (needed {t['needed']:.3f})"
    if scale > 1:  # too small a gain: positively correlated innovations at every lag
        for f in ("ekf1", "ekf2"):
            t = res["tests"][f]["whiteness"]
            assert not t["passed"] and t["fraction"] <= 0.2, f"× 4 {f}: {t['fraction']:.3f} of lags inside"


def test_consistency_campaign_writes_series_verdict_and_figures_and_resumes(tmp_path):
    """The campaign path: series per run (deterministic by seed: equal arrays from a second, resumed
    campaign's re-run of one run), consistency.json, one figure per point, the verdict in the report."""
    spec = parse_spec({"name": "cons", "scenario": "point", "seeds": 3,
                       "overrides": {"duration": 2.0, "estimator": True, "plant": "analytic", "physics_dt": 0.005, **MC},
                       "sweep": [{"key": "estimator.vision_noise_scale", "values": [1.0, 4.0]}],
                       "consistency": {"lags": 5}, "metrics": ["nees_mean_ekf1"]})
    res = run_campaign(spec, tmp_path, workers=1, quiet=True)
    assert res.exit_code == 0 and len(res.consistency) == 2, res.consistency
    files = sorted((tmp_path / "series").glob("*.npz"))
    assert len(files) == 6, files
    assert (tmp_path / "consistency.json").is_file()
    assert sorted(p.name for p in res.figures if p.name.startswith("fig_consistency")) == [
        "fig_consistency_estimator.vision_noise_scale=1.png", "fig_consistency_estimator.vision_noise_scale=4.png"]
    first = load_series(tmp_path / "series", res.rows[0]["run_id"])
    assert first["nees_ekf1"].shape == (200,) and first["acf_ekf1"].shape == (3, 5), \
        {k: v.shape for k, v in first.items()}
    # deterministic by seed: the same run flown again gives the same arrays
    again = simulate(spec.scenario_of(spec.runs[0]), seed=spec.runs[0].seed)
    rerun = run_series(again.series, 5, 0.01)
    for k, v in first.items():
        assert np.array_equal(v, rerun[k], equal_nan=True), k
    assert "consistency (Bar-Shalom" in format_verdict(res.consistency)
    res2 = run_campaign(spec, tmp_path, workers=1, quiet=True, resume=True, figures=False)
    assert res2.reused == 6 and res2.ran == 0
    assert [r["consistent"] for r in res2.consistency] == [r["consistent"] for r in res.consistency]


@pytest.fixture(scope="module")
def mujoco_campaign(tmp_path_factory):
    """campaigns/consistency.toml as shipped (the numbers of docs/consistency.md): `path`, 45 s, MuJoCo,
    Table 4 noise, 50 seeds × three tunings (150 runs, ≈ 2 min on one unloaded core)."""
    from pathlib import Path

    spec = load_spec(Path(__file__).parents[2] / "campaigns" / "consistency.toml")
    res = run_campaign(spec, tmp_path_factory.mktemp("consistency"), workers=1, quiet=True, figures=False)
    assert res.failed == 0 and not any(r.get("crashed") for r in res.rows)
    return {r["label"]: r for r in res.consistency}


@pytest.mark.slow
def test_mujoco_path_mis_tuned_filters_fail_all_three_tests(mujoco_campaign):
    for label in ("estimator.vision_noise_scale=0.25", "estimator.vision_noise_scale=4"):
        res = mujoco_campaign[label]
        for f in ("ekf1", "ekf2"):
            for k, t in res["tests"][f].items():
                assert not t["passed"] and t["fraction"] <= 0.4, \
                    f"{label} {f} {k}: {t['fraction']:.3f} inside (needed {t['needed']:.3f})"


@pytest.mark.slow
def test_mujoco_path_nominal_filters_pass_anis_and_ekf1_anees(mujoco_campaign):
    """What the nominal filters pass on the path (docs/consistency.md has the rest: EKF2's ANEES leaves its
    band while it turns, and the innovations are not white, see below). Margins: EKF1's ANEES 99.7 % inside
    against 79 %; the ANIS 93.8 % (EKF1) and 94.9 % (EKF2) against 93.0 %, i.e. 1.2 and 3 binomial σ."""
    res = mujoco_campaign["estimator.vision_noise_scale=1"]
    for f, k in (("ekf1", "anees"), ("ekf1", "anis"), ("ekf2", "anis")):
        t = res["tests"][f][k]
        assert t["passed"], f"nominal {f} {k}: {t['fraction']:.3f} inside < {t['needed']:.3f}; {_fractions(res)}"


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="EKF2's white-noise stand-in for EKF1's correlated attitude error "
                   "(estimator.attitude_coupling) gives it too high a horizontal gain: its x, y innovations are "
                   "negatively correlated at lags 1-15 (docs/consistency.md); strict, so a fix shows here")
def test_mujoco_path_nominal_ekf2_innovations_are_white(mujoco_campaign):
    t = mujoco_campaign["estimator.vision_noise_scale=1"]["tests"]["ekf2"]["whiteness"]
    assert t["passed"], f"nominal EKF2 innovations: {t['fraction']:.3f} of lags inside < {t['needed']:.3f}, " \
                        f"ρ̄(1) = {t['rho_lag1']}"

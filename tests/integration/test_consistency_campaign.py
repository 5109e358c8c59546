"""Estimator consistency over Monte-Carlo runs (qsim.campaign.consistency, docs/consistency.md): the nominal
filters pass the time-wise ANEES / ANIS tests and the mis-tuned ones (the vision noise std both EKFs assume
× 0.25 and × 4, the camera's true noise unchanged) fail them.

Confidence: each verdict test has a false-alarm level of 1/600 under consistency (family-wise 1 %), so a
consistent filter fails one of the asserted tests with probability ≤ 1 %; the runs are seeded, so the
outcome is fixed and a failure means the estimator (or the test) changed. The mis-tuned filters' fractions
inside their bands are ≤ 10 % against thresholds ≥ 50 %, far beyond any binomial spread.
"""

import math

import numpy as np
import pytest

from qsim.campaign import load_spec, parse_spec, run_campaign
from qsim.campaign.consistency import (ConsistencyConfig, analyze_point, autocorrelation, format_verdict, load_series,
                                       camera_attitude_noise, run_series, scenario_run_series,
                                       vision_attitude_draws)
from qsim.scenario import Scenario
from qsim.sim import simulate

# the Monte-Carlo set-up of campaigns/consistency.toml: the initial estimation error drawn from the prior Σ₀
MC = {"estimator.initial_error": "sample", "sensors.imu.gyro_bias0": [0.0, 0.0, 0.0],
      "sensors.imu.accel_bias0": [0.0, 0.0, 0.0]}
SCALES = (1.0, 0.25, 4.0)


def _fractions(res):
    return {f: {k: round(t["fraction"], 3) for k, t in ts.items()} for f, ts in res["tests"].items()}


HOVER = Scenario(name="hover", waypoints=((0.0, 0.0, 0.0, 0.0),), duration=10.0, estimator=True,
                 plant="analytic", physics_dt=0.005).with_overrides(MC)
HOVER_SEEDS = range(16)


@pytest.fixture(scope="module")
def hover_tunings():
    """16 seeds × 10 s of hover on the analytic plant (physics step 5 ms; the estimator sees only sensor
    samples, so the plant's integrator does not enter) for each tuning, and for the nominal tuning with the
    state coupling model (``"state"``): 64 short runs, on two worker processes where there are two cores
    (the same runs, seeds and series as one after another: a run is determined by its scenario and seed)."""
    from qsim.campaign.backends import default_workers, run_in_process, run_local_pool
    from qsim.campaign.worker import Task

    cases = {scale: HOVER.with_overrides({"estimator.vision_noise_scale": scale}) for scale in SCALES}
    cases["state"] = HOVER.with_overrides({"estimator.attitude_coupling_model": "state"})
    tasks, which = [], []
    for key, sc in cases.items():
        for seed in HOVER_SEEDS:
            tasks.append(Task(index=len(tasks), run_id=f"{key}-{seed}", seed=seed, scenario=sc, series_lags=20))
            which.append(key)
    workers = min(2, default_workers())
    rows = sorted(run_local_pool(tasks, workers) if workers > 1 else run_in_process(tasks), key=lambda r: r["index"])
    assert [r["index"] for r in rows] == list(range(len(tasks))), "runs missing"
    runs = {key: [] for key in cases}
    for row, key in zip(rows, which):
        assert row["status"] == "ok", (row["run_id"], row["error"], row["traceback"])
        assert not row["metrics"]["crashed"], (row["run_id"], row["metrics"]["crash_reason"])
        runs[key].append(row["series"])
    return {key: analyze_point(r, ConsistencyConfig(), keep_curves=True) for key, r in runs.items()}


def test_nominal_filters_pass_the_time_wise_anees_anis_and_ekf1s_noise_removed_whiteness(hover_tunings):
    """The nominal pair in hover passes ANEES and ANIS of both filters and EKF1's whiteness less the camera noise
    (the verdict's EKF1 whiteness: the worker recorded the noise, so the draws-dominated test is reported only).
    The noise-removed band is narrower than the draws-dominated one by ≈ √(2 P⁻/R) ≈ 0.22 (per lag, the runs'
    spread against ±1.96/√(N K)): its mean over the lags and components must be under 0.4 of the old band."""
    res = hover_tunings[1.0]
    for f in ("ekf1", "ekf2"):
        for k in ("anees", "anis"):
            t = res["tests"][f][k]
            assert t["passed"], f"nominal {f} {k}: {t['fraction']:.3f} inside < {t['needed']:.3f}; {_fractions(res)}"
    t = res["tests"]["ekf1"]["noise_whiteness"]
    assert t["passed"] and not res["tests"]["ekf1"]["whiteness"]["in_verdict"], t
    ratio = float(np.mean(res["curves"]["ekf1"]["nrc"][1])) / res["tests"]["ekf1"]["whiteness"]["band"]
    assert ratio < 0.4, f"noise-removed band {ratio:.2f} of the draws-dominated one"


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
    t = res["tests"]["ekf1"]["noise_whiteness"]   # too high (× 0.25) or too low (× 4) a gain: coloured
    assert not t["passed"] and np.sign(np.mean(t["mean"])) == np.sign(scale - 1), t


def _draws_acf(seeds, K, lags=20):
    """Mean over runs of the autocorrelation of the camera's attitude-noise draws (white by construction)."""
    return np.mean([[autocorrelation(d, lags) for d in vision_attitude_draws(s, K).T] for s in seeds], axis=0)


def test_ekf1_whiteness_statistic_is_the_camera_noise_draws_plus_the_filters_own_colour(hover_tunings):
    """The mechanism of EKF1's whiteness verdict: its vision innovation ν = η_m − η̂⁻ has S = R + P⁻ with P⁻ only
    ≈ 2.4 % of R (closed form in tests/unit/test_consistency.py), so its normalised innovation is the camera's
    attitude-noise draws to a correlation ≈ 0.988, and the pooled ρ̄_i(l) of EKF1 equals the same statistic of
    the draws (regenerated from the runs' seeds) plus a small term that is the filter's own. Nominal: the 60
    pooled values agree with the draws' to a correlation ≥ 0.95 and within ±0.008 (a quarter of the band
    ±1.96/√(16·250) = ±0.031; the filter's term has std ≈ 2·0.154·0.988/√(2·4000) ≈ 0.003). Mis-tuned, the
    filter's term is its colour: on average −0.01 or less at × 0.25 (too high a gain) and ≥ +0.02 at × 4.
    Measured: correlation 0.995, max |Δρ̄| 0.004; mean Δρ̄ −0.019 (× 0.25) and +0.092 (× 4)."""
    seeds, K = HOVER_SEEDS, 250
    pn = _draws_acf(seeds, K)
    half = 1.96 / math.sqrt(16 * K)
    diffs = {}
    for scale in SCALES:
        px = hover_tunings[scale]["curves"]["ekf1"]["acf"][0]
        diffs[scale] = px - pn
        if scale == 1.0:
            c = np.corrcoef(px.ravel(), pn.ravel())[0, 1]
            assert c >= 0.95 and np.abs(px - pn).max() <= half / 4, \
                f"nominal EKF1 vs the camera draws: correlation {c:.3f}, max |Δρ̄| {np.abs(px - pn).max():.4f} (band ±{half:.3f})"
    assert diffs[0.25].mean() <= -0.01 and diffs[4.0].mean() >= 0.02, \
        f"mis-tuned filters' own colour: mean Δρ̄ {diffs[0.25].mean():+.4f} (× 0.25), {diffs[4.0].mean():+.4f} (× 4)"


@pytest.mark.parametrize("latency", [0.0, 0.04])
def test_the_recorded_camera_noise_is_that_of_each_vision_update(latency):
    """What test 4 rests on: the k-th row of :func:`camera_attitude_noise` is the noise in EKF1's k-th vision
    update. Then, past the first 2 s (while P⁻ converges from Σ₀), ν/√S and n/√S agree to a correlation near
    √(R/S) ≈ 0.988 (the rest is the prior error; > 0.9 asserted, misaligned draws would give ≈ 0), and shifted by
    one update they are nearly unrelated (|r| < 0.3 over 200 updates; the prior error carries −K n of the update
    before). A latency delays the updates but keeps their order."""
    sc = HOVER.with_overrides({"sensors.vision.latency_s": latency})
    r = simulate(sc, seed=3)
    rows = np.nonzero(r.series["vision_fused"] == 1.0)[0]
    sd = r.series["ekf1_innovation_std"][rows]
    x, m = r.series["ekf1_innovation"][rows] / sd, camera_attitude_noise(sc, 3, len(rows)) / sd
    x, m = x[50:], m[50:]
    for i in range(3):
        c0, c1 = np.corrcoef(x[:, i], m[:, i])[0, 1], np.corrcoef(x[1:, i], m[:-1, i])[0, 1]
        assert c0 > 0.9 and abs(c1) < 0.3, (latency, i, c0, c1)


def test_state_coupling_model_passes_all_six_tests_in_hover(hover_tunings):
    """``estimator.attitude_coupling_model = "state"`` (EKF2 estimates EKF1's error with EKF1's own error
    dynamics instead of the white-noise stand-in): the same 16 seeds × 10 s of hover, nominal tuning, pass
    ANEES, ANIS and whiteness of both filters (the white stand-in's EKF2 innovations are negatively
    correlated: ρ̄(1) ≈ −0.03 in x, y, docs/consistency.md; 16 × 10 s cannot resolve that, ±0.016 per lag:
    the MuJoCo campaign under ``-m slow`` does). False-alarm level 1 % for the six together."""
    res = hover_tunings["state"]
    assert res["consistent"], f"state coupling model in hover: {_fractions(res)}"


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
    rerun = scenario_run_series(spec.scenario_of(spec.runs[0]), spec.runs[0].seed, again.series, 5)
    assert first["nrc_ekf1"].shape == (3, 5) and "nrc_ekf1" not in run_series(again.series, 5, 0.01)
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
    out = tmp_path_factory.mktemp("consistency")
    res = run_campaign(spec, out, workers=1, quiet=True, figures=False)
    assert res.failed == 0 and not any(r.get("crashed") for r in res.rows)
    by_label = {r["label"]: r for r in res.consistency}
    by_label["_runs"] = [(run, load_series(out / "series", run.run_id)) for run in spec.runs if run.point == 0]
    return by_label


@pytest.mark.slow
def test_mujoco_path_mis_tuned_filters_fail_all_their_tests(mujoco_campaign):
    """× 0.25 and × 4: every test of both filters fails, EKF1's whiteness in both forms (draws-dominated, and the
    verdict's without the camera noise)."""
    for label in ("estimator.vision_noise_scale=0.25", "estimator.vision_noise_scale=4"):
        res = mujoco_campaign[label]
        for f in ("ekf1", "ekf2"):
            for k, t in res["tests"][f].items():
                if k == "noise_whiteness":
                    assert not t["passed"], f"{label} {f} {k}: p = {t['p_value']:.3g}"
                    continue
                assert not t["passed"] and t["fraction"] <= 0.4, \
                    f"{label} {f} {k}: {t['fraction']:.3f} inside (needed {t['needed']:.3f})"


@pytest.mark.slow
def test_mujoco_path_nominal_filters_pass_anees_anis_and_ekf2_whiteness(mujoco_campaign):
    """What the nominal filters pass on the path with EKF1's error a state of EKF2 (the campaign's
    ``attitude_coupling_model = "state"``; with the white stand-in EKF2's ANEES was 72.4 % inside against 74 %
    and its whiteness 56.7 % against 85 %, root_seed 0). Margins (docs/consistency.md, root_seed 1): EKF1's ANEES
    97.6 % inside against 79 %, EKF2's 98.6 % against 84 %; the ANIS 94.3 % (EKF1) and 95.0 % (EKF2) against
    93 %; EKF2's whiteness 91.7 % of the lags against 85 %."""
    res = mujoco_campaign["estimator.vision_noise_scale=1"]
    for f, k in (("ekf1", "anees"), ("ekf1", "anis"), ("ekf2", "anees"), ("ekf2", "anis"), ("ekf2", "whiteness")):
        t = res["tests"][f][k]
        assert t["passed"], f"nominal {f} {k}: {t['fraction']:.3f} inside < {t['needed']:.3f}; {_fractions(res)}"
    assert res["consistent"], f"nominal verdict: {_fractions(res)}"


@pytest.mark.slow
def test_mujoco_path_ekf1_draws_dominated_whiteness_is_that_of_the_camera_noise_draws(mujoco_campaign):
    """Named for what it checks: EKF1's draws-dominated whiteness (reported, no longer in the verdict) sees the
    camera's draws more than the filter. On the shipped campaign (root_seed 1: 91.7 % of the 60 pairs inside
    ±0.0083, threshold 85 %), and why it failed with root_seed 0 (81.7 %): the pooled ρ̄_i(l) of EKF1 is that of the
    camera's attitude-noise draws of the same seeds (white by construction) plus the filter's own term. On the path
    on MuJoCo the two agree to a correlation ≥ 0.95 and within ±0.0021 (a quarter of the band; measured 0.995 and
    0.0011), so that test's outcome is the draws' up to that term: with root_seed 0 the draws themselves fail the
    same check (tests/unit/test_consistency.py), at P = 7.4e-4 for a white sequence. The verdict's EKF1 whiteness,
    the noise removed, passes (measured p = 0.97; with root_seed 0 p = 0.92)."""
    res = mujoco_campaign["estimator.vision_noise_scale=1"]
    t = res["tests"]["ekf1"]["whiteness"]
    assert t["passed"] and not t["in_verdict"], f"nominal EKF1 innovations: {t['fraction']:.3f} of lags inside < " \
                                                f"{t['needed']:.3f}, ρ̄(1) = {t['rho_lag1']}"
    assert res["tests"]["ekf1"]["noise_whiteness"]["passed"], res["tests"]["ekf1"]["noise_whiteness"]
    runs = mujoco_campaign["_runs"]
    K = {int(s["acf_count_ekf1"]) for _, s in runs}
    assert K == {1125}, K
    px = np.mean([s["acf_ekf1"] for _, s in runs], axis=0)
    pn = _draws_acf([run.seed for run, _ in runs], 1125)
    c, d = np.corrcoef(px.ravel(), pn.ravel())[0, 1], np.abs(px - pn).max()
    assert c >= 0.95 and d <= t["band"] / 4, f"EKF1 vs the camera draws: correlation {c:.3f}, max |Δρ̄| {d:.4f} (band ±{t['band']:.4f})"


@pytest.mark.slow
def test_the_verdict_detects_a_mistuning_of_1_41_in_both_directions_except_the_accelerometer_q_upwards(tmp_path):
    """campaigns/consistency_power.py on root seed 1 (50 MuJoCo runs per case): the nominal pair passes; vision R,
    gyro Q, all of Q and the overall scale × 1.41 and ÷ 1.41, and the accelerometer Q ÷ 1.41, are each detected;
    the accelerometer Q × 1.41 is not (measured on root seeds 1, 2, 3: passes all; × 2 detected in 2 of 3, × 4 in
    3 of 3): the verdict's known blind spot, asserted so that a change in its power is seen. EKF1's whiteness less
    the camera noise detects the gyro Q and the vision R × and ÷ 1.41 (p ≤ 2e-4 on root seeds 1 to 3), which the
    draws-dominated whiteness it replaced passes (85–92 % of the lags inside, threshold 85 %); it passes the
    nominal pair and cannot see the accelerometer Q (EKF1 does not depend on EKF2)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "campaigns" / "consistency_power.py"
    mod_spec = importlib.util.spec_from_file_location("consistency_power", path)
    mod = importlib.util.module_from_spec(mod_spec)
    mod_spec.loader.exec_module(mod)
    for name, ov in mod.cases(ladder=False).items():
        d = mod.detected(ov, 1, tmp_path / name.replace(" ", "_"), workers=2)
        if name in mod.EKF1_CASES:
            n, w = d["ekf1_noise_whiteness"], d["ekf1_whiteness"]
            assert n["passed"] == (name == "nominal") and w["passed"] and not w["in_verdict"], (name, n, w)
        elif name.startswith("accel Q"):
            assert d["ekf1_noise_whiteness"]["passed"], (name, d["ekf1_noise_whiteness"])
        if name == "nominal":
            assert not d["detected"], d
        elif name == "accel Q × 1.41":
            assert not d["detected"], ("the accelerometer Q × 1.41 is now detected: update docs/consistency.md", d)
        else:
            assert d["detected"], (name, d)
    d = mod.detected(mod.cases()["accel Q × 4"], 1, tmp_path / "accel4", workers=2)
    assert d["detected"], d

"""The consistency tests of qsim.campaign.consistency on synthetic data with known answers: closed-form
autocorrelations, the integrated time of an AR(1) series, χ² samples that are consistent by construction
and the same samples scaled, coloured or biased, which must fail."""

import math

import numpy as np
import pytest
from scipy.signal import lfilter

from qsim.campaign.consistency import (ConsistencyConfig, analyze_point, autocorrelation, indicator_correlation,
                                       integrated_time, parse_consistency, run_series, vision_attitude_draws,
                                       whiteness_test)


def test_autocorrelation_closed_form():
    # x = 1, 2, 3: lag 1 pairs (1, 2), (2, 3): 8 / √(5·13); lag 2 pair (1, 3): 3 / √(1·9) = 1
    r = autocorrelation(np.array([1.0, 2.0, 3.0]), 3)
    assert r[0] == pytest.approx(8 / math.sqrt(65), rel=1e-12), r
    assert r[1] == pytest.approx(1.0, rel=1e-12), r
    assert math.isnan(r[2]), r
    # an alternating sequence is perfectly anti-correlated at odd lags
    r = autocorrelation(np.tile([1.0, -1.0], 50), 2)
    assert r[0] == pytest.approx(-1.0) and r[1] == pytest.approx(1.0), r


def test_integrated_time_of_ar1_is_one_plus_phi_over_one_minus_phi():
    """AR(1) with φ = 0.8: τ = (1 + φ)/(1 − φ) = 9. 200 000 samples: the estimate's relative standard error
    is about √(2·(2W+1)/n)·... ≈ 3 % with the window this estimator uses, so 15 % is ≥ 4σ."""
    rng = np.random.default_rng(1)
    phi, n = 0.8, 200_000
    x = lfilter([1.0], [1.0, -phi], rng.standard_normal(n))
    tau = integrated_time(x)
    assert tau == pytest.approx(9.0, rel=0.15), f"τ = {tau:.2f}, expected 9"
    assert integrated_time(rng.standard_normal(n)) == pytest.approx(1.0, abs=0.05)
    assert integrated_time(np.ones(100)) == 1.0


def test_indicator_correlation_equals_the_bivariate_normal_rectangle():
    """Against scipy's bivariate normal CDF (an independent computation, to 1e-5) and the small-ρ limit
    (a₂²/2)/(p(1−p)) ρ² with a₂ = −2cφ(c), the Hermite-2 coefficient of 1{|z| ≤ c}."""
    from scipy.stats import multivariate_normal, norm

    c = norm.ppf(0.975)
    rs = np.array([0.0, 0.2, 0.5, -0.7, 0.9, 0.99])
    ref = []
    for r in rs:
        F = multivariate_normal(cov=[[1, r], [r, 1]]).cdf
        joint = F([c, c]) - F([-c, c]) - F([c, -c]) + F([-c, -c])
        ref.append((joint - 0.95**2) / (0.95 * 0.05))
    got = indicator_correlation(rs, 0.95)
    assert np.allclose(got, ref, atol=2e-5), (got, ref)
    a2 = -2 * c * norm.pdf(c)
    assert indicator_correlation(np.array([0.01]), 0.95)[0] == pytest.approx(a2**2 / 2 / 0.0475 * 1e-4, rel=0.01)


def _synthetic_runs(rng, N=50, K=1200, every=4, nees_scale=1.0, nis_scale=1.0, phi=0.0, lags=20):
    """N runs of K control samples whose NEES are χ²(n)·scale, NIS at every ``every``-th sample χ²(3)·scale,
    innovations AR(1) with coefficient φ (white for φ = 0) with unit std."""
    runs = []
    rows = np.arange(0, K, every)
    for _ in range(N):
        series = {"vision_fused": np.zeros(K)}
        series["vision_fused"][rows] = 1.0
        for name, n in (("ekf1", 6), ("ekf2", 9)):
            series[f"nees_{name}"] = rng.chisquare(n, K) * nees_scale
            nis = np.full(K, np.nan)
            nis[rows] = rng.chisquare(3, len(rows)) * nis_scale
            series[f"{name}_nis"] = nis
            nu = lfilter([math.sqrt(1 - phi**2)], [1.0, -phi], rng.standard_normal((len(rows), 3)), axis=0)
            full = np.full((K, 3), np.nan)
            full[rows] = nu * 0.02
            series[f"{name}_innovation"] = full
            std = np.full((K, 3), np.nan)
            std[rows] = 0.02
            series[f"{name}_innovation_std"] = std
        runs.append(run_series(series, lags, 0.01))
    return runs


def test_consistent_synthetic_runs_pass_and_scaled_or_coloured_ones_fail():
    """χ² samples are consistent by construction: the verdict's false-alarm level is 1 % (so this fixed seed
    passes with probability ≥ 99 % over seeds). NEES and NIS ×2 (covariance half the truth: the issue's
    'twice as over-confident'), ×0.5, and AR(1) innovations with φ = 0.5 (ρ(l) = 0.5^l: lags 1 … 5 outside the
    band of the mean of 50 runs of 300 updates, ±1.96/√15000 = ±0.016) must each fail their test; each fraction is far from the
    threshold (≥ 5 binomial σ), so these fail for practically any seed."""
    rng = np.random.default_rng(20)
    cfg = ConsistencyConfig()
    good = analyze_point(_synthetic_runs(rng), cfg, keep_curves=False)
    summary = {f: {k: round(t["fraction"], 3) for k, t in ts.items()} for f, ts in good["tests"].items()}
    assert good["consistent"], f"consistent χ² data called inconsistent: {summary}"
    for f, ts in good["tests"].items():
        for k, t in ts.items():
            assert t["fraction"] >= t["needed"], f"{f} {k}: {t['fraction']:.3f} < {t['needed']:.3f}"
    # χ²(450)/50 by Wilson–Hilferty, ν(1 − 2/(9ν) ± 1.96 √(2/(9ν)))³/50 (accurate to ~1e-3 at ν = 450)
    wh = [450 * (1 - 2 / 4050 + z * math.sqrt(2 / 4050))**3 / 50 for z in (-1.959964, 1.959964)]
    assert good["tests"]["ekf2"]["anees"]["band_full"] == pytest.approx(wh, abs=0.005), wh

    over = analyze_point(_synthetic_runs(rng, nees_scale=2.0, nis_scale=2.0), cfg, keep_curves=False)
    under = analyze_point(_synthetic_runs(rng, nees_scale=0.5, nis_scale=0.5), cfg, keep_curves=False)
    for label, res in (("×2", over), ("×0.5", under)):
        assert not res["consistent"], label
        for f in ("ekf1", "ekf2"):
            for k in ("anees", "anis"):
                t = res["tests"][f][k]
                assert t["fraction"] < 0.05 and not t["passed"], f"{label} {f} {k}: {t['fraction']:.3f} inside"
            assert res["tests"][f]["whiteness"]["passed"], f"{label} {f}: white innovations called coloured"
    coloured = analyze_point(_synthetic_runs(rng, phi=0.5), cfg, keep_curves=False)
    for f in ("ekf1", "ekf2"):
        t = coloured["tests"][f]["whiteness"]
        assert not t["passed"] and t["fraction"] < 0.8, f"{f}: AR(1) φ=0.5 {t['fraction']:.2f} of lags inside"
        assert coloured["tests"][f]["anees"]["passed"], f
    assert not coloured["consistent"]


def test_time_wise_anees_catches_a_filter_off_in_part_of_the_flight():
    """Over-confident by ×3 during 20 % of the flight (a turn), consistent elsewhere: the run-mean NEES
    is (0.8 + 0.2·3)·n = 1.4 n, which the single-sample band of the run mean accepts for EKF2 (12.6 < 19.0)
    but the time-wise ANEES leaves its band in ≈ 20 % of the samples, below the threshold."""
    rng = np.random.default_rng(3)
    runs = _synthetic_runs(rng)
    K = len(runs[0]["nees_ekf1"])
    for r in runs:
        for f in ("ekf1", "ekf2"):
            a = r[f"nees_{f}"].astype(float)
            a[int(0.4 * K):int(0.6 * K)] *= 3.0
            r[f"nees_{f}"] = a.astype(np.float32)
    res = analyze_point(runs, ConsistencyConfig(), keep_curves=False)
    for f in ("ekf1", "ekf2"):
        t = res["tests"][f]["anees"]
        assert not t["passed"] and 0.7 < t["fraction"] < 0.82 and t["above"] > 0.18, \
            f"{f}: {t['fraction']:.3f} inside, {t['above']:.3f} above (needed {t['needed']:.3f})"


def _acf(x: np.ndarray, lags: int) -> np.ndarray:
    """:func:`autocorrelation` of every row of x (..., K), vectorised (FFT zero-padded past K + lags, and the
    same normalisation √(Σ_{k<K−l} x_k² Σ_{k≥l} x_k²)); equal to it to 1e-12 (checked where used)."""
    K = x.shape[-1]
    m = 1 << (K + lags).bit_length()
    f = np.fft.rfft(x, m, axis=-1)
    ac = np.fft.irfft(f * np.conj(f), m, axis=-1)[..., 1:lags + 1]
    cs = np.cumsum(x * x, axis=-1)
    lag = np.arange(1, lags + 1)
    return ac / np.sqrt(cs[..., K - 1 - lag] * (cs[..., -1:] - cs[..., lag - 1]))


# EKF1 per axis, level (the closed form of the test below): state (η, b_ω), four gyro steps of T per vision update,
# F = [[1, −T], [0, 1]] per step, Q = diag(T²σ_ω², T²σ_ω,b²) per step (the truth's), R = (1°)²
_T, _SW, _SB, _R = 0.01, 0.02, 5e-4, math.radians(1.0)**2
_F4 = np.linalg.matrix_power(np.array([[1.0, -_T], [0.0, 1.0]]), 4)
_H = np.array([1.0, 0.0])


def _q4(sw: float = _SW, sb: float = _SB) -> np.ndarray:
    """The process noise over one vision period (four gyro steps) for gyro noise std sw and bias walk sb."""
    F, Q, P = np.array([[1.0, -_T], [0.0, 1.0]]), np.diag([(_T * sw)**2, (_T * sb)**2]), np.zeros((2, 2))
    for _ in range(4):
        P = F @ P @ F.T + Q
    return P


def _axis_filter(q: float = 1.0, r: float = 1.0):
    """The steady state of the per-axis filter that assumes the gyro variances × q and R × r (its Riccati
    recursion iterated in plain numpy): (its prior P⁻ at an update, its gain, its S)."""
    Q4, Rf, P = _q4(_SW * math.sqrt(q), _SB * math.sqrt(q)), _R * r, np.diag([_R, 1e-4])
    for _ in range(6000):
        P = _F4 @ P @ _F4.T + Q4
        prior, S = P.copy(), P[0, 0] + Rf
        P = P - np.outer(P[:, 0], P[0]) / S
    return prior, prior[:, 0] / S, S


def _actual_prior(gain: np.ndarray) -> np.ndarray:
    """The stationary covariance of the true prior error of the filter with ``gain`` on the true (nominal) system
    (the Lyapunov recursion e⁻' = F₄ ((I − K H) e⁻ − K n) + w)."""
    A, Q4, P = np.eye(2) - np.outer(gain, _H), _q4(), np.zeros((2, 2))
    for _ in range(20000):
        P = _F4 @ (A @ P @ A.T + _R * np.outer(gain, gain)) @ _F4.T + Q4
    return P


def _expected_nrc(q: float, r: float, lags: int) -> np.ndarray:
    """E c(l) = E[ν_k ν_{k+l}]/S, l = 1 … lags, of the stationary mis-tuned filter in closed form:
    H (F₄A)^{l−1} F₄ (A P⁻ Hᵀ − K R) / S (A = I − K H, P⁻ its true prior covariance); 0 for q = r = 1."""
    _, gain, S = _axis_filter(q, r)
    A = np.eye(2) - np.outer(gain, _H)
    g, B, out = _F4 @ (A @ _actual_prior(gain) @ _H - gain * _R), np.eye(2), []
    for _ in range(lags):
        out.append(_H @ B @ g / S)
        B = B @ _F4 @ A
    return np.array(out)


def _ekf1_campaigns(rng, M: int, q: float = 1.0, r: float = 1.0, N: int = 50, K: int = 1125):
    """M synthetic campaigns of the consistency campaign's structure for EKF1: N runs × 3 axes × K vision updates
    of the per-axis filter assuming gyro variances × q and R × r on the nominal system, started in the stationary
    state. Returns the normalised innovation x = ν/√S and the normalised drawn noise m = n/√S, (M, N, 3, K)."""
    _, gain, S = _axis_filter(q, r)
    chains, Lq = M * N * 3, np.linalg.cholesky(_q4())
    e = rng.standard_normal((chains, 2)) @ np.linalg.cholesky(_actual_prior(gain)).T
    x, m = np.empty((chains, K)), np.empty((chains, K))
    for k in range(K):
        n = math.sqrt(_R) * rng.standard_normal(chains)
        nu = e[:, 0] + n
        x[:, k], m[:, k] = nu, n
        e = (e - np.outer(nu, gain)) @ _F4.T + rng.standard_normal((chains, 2)) @ Lq.T
    return (x / math.sqrt(S)).reshape(M, N, 3, K), (m / math.sqrt(S)).reshape(M, N, 3, K)


def _nrc(x: np.ndarray, m: np.ndarray, lags: int) -> np.ndarray:
    """:func:`noise_removed_autocovariance` of every row of x, m (..., K), vectorised (checked equal where used)."""
    K = x.shape[-1]
    return np.stack([(np.sum(x[..., :-l] * x[..., l:], -1) - np.sum(m[..., :-l] * m[..., l:], -1)) / (K - l)
                     for l in range(1, lags + 1)], -1)


def test_noise_removed_whiteness_keeps_its_level_on_consistent_synthetic_campaigns():
    """The null of test 4 (EKF1's whiteness less the camera noise), on 200 synthetic campaigns of the campaign's
    structure (50 runs × 3 axes of the per-axis EKF1 at its steady state, 600 vision updates, lags 1 … 20; the
    filter optimal, so its innovations are white). Hotelling's p-value must be uniform: at most 22 of 200 below
    0.05 (10 expected, 4σ), at most 7 below 0.01 (P(≥ 8 | 2 expected) = 0.1 %), at most 2 below the verdict's
    α/6 = 1/600 (0.33 expected; P(≥ 3) = 0.5 %), and a KS test against U(0, 1) not rejected at 0.1 %. The band
    it removes the noise for: a run's c(1) has std ≈ √(2 P⁻/R)/√K (the a·n cross terms of ν ν' − n n', each of
    variance (P⁻/S)(R/S)), 0.22/√K against the old statistic's 1/√K: within 20 %."""
    from scipy.stats import kstest

    from qsim.campaign.consistency import noise_removed_autocovariance, noise_removed_whiteness_test

    rng = np.random.default_rng(30)
    cfg, L, K = ConsistencyConfig(), 20, 600
    pvals, c1 = [], []
    for _ in range(10):
        x, m = _ekf1_campaigns(rng, 20, K=K)
        c = _nrc(x, m, L)
        if not pvals:
            assert np.allclose(c[0, 0, 0], noise_removed_autocovariance(x[0, 0, 0], m[0, 0, 0], L), rtol=0, atol=1e-14)
        pvals += [noise_removed_whiteness_test(cj, cfg)[0]["p_value"] for cj in c]
        c1.append(c[..., 0].ravel())
    p = np.array(pvals)
    counts = (int(np.sum(p < 0.05)), int(np.sum(p < 0.01)), int(np.sum(p < cfg.alpha / 6)))
    assert counts[0] <= 22 and counts[1] <= 7 and counts[2] <= 2, f"p-values below 0.05, 0.01, 1/600: {counts} of 200"
    assert kstest(p, "uniform").pvalue > 1e-3, np.sort(p)[:10]
    prior = _axis_filter()[0][0, 0]
    ratio = np.std(np.concatenate(c1)) * math.sqrt(K) / math.sqrt(2 * prior / _R)
    assert 0.8 < ratio < 1.2, f"std of a run's c(1) is {ratio:.2f} × √(2P⁻/R)/√K"


@pytest.mark.parametrize("case, q, r", [("gyro Q × 1.41", 1.41, 1.0), ("vision R ÷ 1.41", 1.0, 1 / 1.41)])
def test_noise_removed_whiteness_detects_a_mis_tuned_ekf1_the_draws_dominated_test_misses(case, q, r):
    """Power of test 4 on 20 synthetic campaigns (as in the null test, 1125 updates) of a filter whose gain is off:
    it assumes the gyro variances × 1.41 (gain too high) or R ÷ 1.41 (also too high). Its innovations are coloured:
    E c(l) = H (F₄A)^{l−1} F₄ (A P⁻ Hᵀ − K R)/S in closed form (−0.0030 and −0.0042 averaged over lags 1 … 20,
    0.36 and 0.51 of the old pooled band ±0.0083), and the campaigns' pooled c̄ must agree with it within 4 standard
    errors. The noise-removed test must detect it in ≥ 18 of 20 campaigns (its noncentrality N·3·(c̄/σ)² ≈ 50, σ ≈
    0.005–0.007 the runs' spread: power ≈ 1); the draws-dominated whiteness test (the one it replaces) in ≤ 10 of 20
    (its per-lag shift is 0.7–0.9σ of its ±0.0083 band: ≈ 12 % of the pairs outside against the 15 % it tolerates;
    measured 2 of 20 in both cases when written, the new test 20 of 20)."""
    from qsim.campaign.consistency import noise_removed_whiteness_test

    rng = np.random.default_rng(141)
    cfg, L, M = ConsistencyConfig(), 20, 20
    x, m = _ekf1_campaigns(rng, M, q=q, r=r)
    c = _nrc(x, m, L)
    expected = float(np.mean(_expected_nrc(q, r, L)))
    runs = c.mean(axis=-1).ravel()
    se = float(np.std(runs)) / math.sqrt(len(runs))
    assert abs(runs.mean() - expected) < 4 * se and abs(expected) > 10 * se, (case, runs.mean(), expected, se)
    new = sum(not noise_removed_whiteness_test(cj, cfg)[0]["passed"] for cj in c)
    old = sum(not whiteness_test(a, np.full(50, x.shape[-1]), cfg)[0]["passed"] for a in _acf(x, L))
    assert new >= 18 and old <= 10, f"{case}: detected by the noise-removed test in {new}, by the old one in {old} of {M}"


def test_whiteness_check_has_its_stated_false_alarm_rate_on_white_sequences_of_the_campaigns_structure():
    """The whiteness test's null distribution, on 200 synthetic campaigns shaped like campaigns/consistency.toml:
    50 runs × 3 components × K = 1125 iid N(0, 1) updates, lags 1 … 20, through :func:`whiteness_test`. Its
    threshold (51 of the 60 (component, lag) pairs inside ±1.96·√(50/1125)/50 = ±0.0083) assumes the 60 pooled
    autocorrelations are independent N(0, 1/(N·K)); if components or overlapping lags were dependent the count
    outside would be over-dispersed and a white filter flagged more often than α/6 = 1/600. Measured: the
    z-scores ρ̄·√(NK) have variance 1 (± 0.06, 4σ for 12 000 values), neighbouring lags and components are
    uncorrelated (mean correlation within ± 0.04, 4σ), the count outside has the binomial's mean 3.0 (± 0.48,
    4σ) and variance 2.85 (≤ 4.1, 4σ), and P(count ≥ 6) = 8.0 % (± 4σ of 200 campaigns). So a campaign fails
    with probability P(Binomial(60, 0.05) ≥ 10) = 7.4e-4 ≤ 1/600, as claimed; at most 2 of the 200 may fail
    (P(≥ 3) ≈ 5e-4)."""
    from scipy.stats import binom

    rng = np.random.default_rng(2020)
    N, K, L, M = 50, 1125, 20, 200
    cfg = ConsistencyConfig()
    x0 = rng.standard_normal((3, K))
    assert np.allclose(_acf(x0, L), [autocorrelation(r, L) for r in x0], rtol=0, atol=1e-12)
    Z, out, failed, needed = [], [], 0, set()
    for _ in range(M // 10):
        for a in _acf(rng.standard_normal((10, N, 3, K)), L):        # one campaign: (N, 3, L)
            t, pooled, half = whiteness_test(a, np.full(N, K), cfg)
            Z.append(pooled.ravel() * math.sqrt(N * K))
            out.append(int(np.sum(np.abs(pooled) > half)))
            failed += not t["passed"]
            needed.add(t["needed"])
    Z, out = np.array(Z), np.array(out)
    assert needed == {51 / 60} and half == pytest.approx(1.96 * math.sqrt(N / K) / N, rel=1e-3), (needed, half)
    assert abs(Z.var() - 1) < 0.06, f"var of the pooled z-scores {Z.var():.3f}, expected 1"
    C = np.corrcoef(Z.T)
    lag_nb = np.mean([C[i * L + l, i * L + l + 1] for i in range(3) for l in range(L - 1)])
    comp = np.mean([C[i * L + l, j * L + l] for i in range(3) for j in range(i) for l in range(L)])
    assert abs(lag_nb) < 0.04 and abs(comp) < 0.04, f"mean correlation of neighbouring lags {lag_nb:.3f}, of components {comp:.3f}"
    assert abs(out.mean() - 3.0) < 0.48 and out.var(ddof=1) < 4.1, f"count outside: mean {out.mean():.2f}, var {out.var(ddof=1):.2f}"
    p6 = binom.sf(5, 60, 0.05)
    assert abs(np.sum(out >= 6) - M * p6) < 4 * math.sqrt(M * p6 * (1 - p6)), f"{np.sum(out >= 6)} campaigns with ≥ 6 outside, expected {M * p6:.1f}"
    assert binom.sf(9, 60, 0.05) < cfg.alpha / 6 and failed <= 2, f"{failed} of {M} white campaigns failed"


def test_ekf1_prior_at_a_vision_update_is_2_4_percent_of_R_so_its_innovation_is_the_camera_noise():
    """Closed form behind :func:`vision_attitude_draws`: per axis, level, EKF1 is the two-state (η, b) filter with
    F = [[1, −T], [0, 1]], Q = diag(T²σ_ω², T²σ_ω,b²), four gyro steps (T = 10 ms) per vision update (25 Hz),
    R = (1°)². Its steady-state Riccati recursion (iterated here in plain numpy) gives the prior variance at an
    update P⁻ = 7.37e-6 rad² = 2.42 % of R, so S = R + P⁻ and the normalised innovation x = ν/√S is the camera's
    normalised noise n/σ to a correlation √(R/S) = 0.988 (the rest, √(P⁻/S) = 0.154, is the prediction error).
    qsim's EKF1 (its compiled functions in ``oracles.filters.AttitudeEKF``, A_s = I, hover) converges to the same S to 1e-6."""
    from oracles.filters import AttitudeEKF

    T, sw, sb, R = _T, _SW, _SB, _R
    prior = _axis_filter()[0][0, 0]
    assert prior / R == pytest.approx(0.0242, abs=5e-4) and math.sqrt(R / (R + prior)) == pytest.approx(0.988, abs=5e-4), prior / R
    ekf = AttitudeEKF(np.eye(3), sw**2, sb**2, np.zeros(6), np.diag([R] * 3 + [1e-4] * 3))
    for _ in range(6000):
        for _ in range(4):
            ekf.predict((0.0, 0.0, 0.0), T)
        _, S, _ = ekf.update((0.0, 0.0, 0.0), R)
    assert np.allclose(np.diag(S), R + prior, rtol=1e-6, atol=0) and abs(S[0, 1]) < 1e-12, (np.diag(S), R + prior)


def test_the_former_root_seed_0_camera_draws_fail_the_whiteness_check_though_white_by_construction():
    """Why campaigns/consistency.toml's nominal EKF1 failed whiteness with root_seed = 0 (49 of 60 pairs inside,
    threshold 51): the standard normals its 50 seeds' vision sensors scale into the attitude noise, iid by
    construction, fail the same check, with the same pattern (EKF1's normalised innovation is these draws to a
    correlation √(R/S) ≈ 0.988; tests/integration/test_consistency_campaign.py). A false alarm of a correct test
    on an unlucky draw, P(≥ 10 of 60 outside) = 7.4e-4, not a property of the filter; the campaign's seeds are
    those of root_seed = 1 since (docs/consistency.md). The draws of root_seed = 1 pass."""
    from qsim.campaign import parse_spec

    cfg = ConsistencyConfig()
    fractions = {}
    for root in (0, 1):
        spec = parse_spec({"name": "draws", "scenario": "path", "seeds": 50, "root_seed": root})
        draws = np.stack([vision_attitude_draws(r.seed, 1125).T for r in spec.runs])   # (50, 3, 1125)
        assert abs(draws.var() - 1) < 0.01 and abs(draws.mean()) < 0.006, (draws.mean(), draws.var())
        t, pooled, _ = whiteness_test(_acf(draws, 20), np.full(50, 1125), cfg)
        fractions[root] = (t["fraction"], t["passed"], round(float(pooled[0, 0]), 4))
    assert fractions[0][:2] == (49 / 60, False) and fractions[1][1], fractions


def test_run_series_keeps_nees_nis_at_updates_and_normalises_innovations():
    K = 9
    s = {"vision_fused": np.array([0, 1, 0, 0, 1, 0, 0, 1, 1], float)}
    for name in ("ekf1", "ekf2"):
        s[f"nees_{name}"] = np.arange(K, dtype=float)
        s[f"{name}_nis"] = np.where(s["vision_fused"] == 1, np.arange(K) * 10.0, np.nan)
        nu = np.full((K, 3), np.nan)
        nu[s["vision_fused"] == 1] = [[1.0, 2.0, 3.0]] * 4
        nu[8] = [-1.0, 2.0, -3.0]
        s[f"{name}_innovation"] = nu
        s[f"{name}_innovation_std"] = np.where(np.isnan(nu), np.nan, 2.0)
    out = run_series(s, 2, 0.01)
    assert out["vision_rows"].tolist() == [1, 4, 7, 8]
    assert out["nis_ekf1"].tolist() == [10.0, 40.0, 70.0, 80.0]
    assert out["nees_ekf2"].dtype == np.float32 and out["nees_ekf2"].tolist() == list(range(K))
    assert int(out["acf_count_ekf1"]) == 4
    # component 0 normalised: 0.5, 0.5, 0.5, -0.5 → lag 1: (0.25 + 0.25 − 0.25)/√(0.75·0.75) = 1/3
    assert out["acf_ekf1"][0, 0] == pytest.approx(1 / 3) and out["acf_ekf1"][1, 0] == pytest.approx(1.0)


@pytest.mark.parametrize("table, words", [
    ({"lags": 0}, ["consistency.lags", "[1, 1000]", "0"]),
    ({"confidence": 1.5}, ["consistency.confidence", "(0, 1)", "1.5"]),
    ({"alpha": True}, ["consistency.alpha", "True"]),
    ({"lag": 3}, ["consistency", "unknown field 'lag'"]),
    ("yes", ["consistency", "expected a table"]),
])
def test_bad_consistency_tables_name_the_field(table, words):
    with pytest.raises(ValueError) as e:
        parse_consistency(table)
    for w in words:
        assert w in str(e.value), (w, str(e.value))
    assert parse_consistency(True) == ConsistencyConfig()


def test_a_spec_with_a_bad_consistency_table_fails_before_anything_runs():
    from qsim.campaign import parse_spec

    with pytest.raises(ValueError, match=r"consistency\.alpha: expected a number in \(0, 1\), got 2"):
        parse_spec({"scenario": "point", "consistency": {"alpha": 2}})
    spec = parse_spec({"scenario": "point", "consistency": {"lags": 7}})
    assert spec.consistency == ConsistencyConfig(lags=7) and spec.describe()["consistency"]["lags"] == 7
    assert parse_spec({"scenario": "point"}).consistency is None


def test_block_anees_sees_two_blocks_off_in_opposite_directions_that_cancel_in_the_full_nees():
    """The issue's case: EKF2's velocity block over-covered (NEES ×0.72) and its accelerometer-bias block
    under-covered (×1.28). Built from χ²(3) block samples (independent blocks, so the 9-state NEES is their sum):
    the 9-state ANEES passes (its mean is 3(0.72 + 1.28 + 1) = 9), the two blocks fail, the position block passes;
    with every block consistent all five pass (false alarm ≤ 1 % over seeds, this seed fixed)."""
    from qsim.campaign.consistency import BLOCKS

    def runs(scale):
        rng = np.random.default_rng(7)
        out = _synthetic_runs(rng, N=50, K=1200)
        for r in out:
            blocks = {name: rng.chisquare(3, 1200) * scale.get(name, 1.0) for name, _, _ in BLOCKS}
            for name in blocks:
                r[f"nees_{name}"] = blocks[name].astype(np.float32)
            r["nees_ekf2"] = (blocks["velocity"] + blocks["accel_bias"] + blocks["position"]).astype(np.float32)
        return out

    cfg = ConsistencyConfig()
    good = analyze_point(runs({}), cfg, keep_curves=False)
    assert good["blocks_consistent"] and set(good["blocks"]) == {b for b, _, _ in BLOCKS}, good["blocks"]
    bad = analyze_point(runs({"velocity": 0.72, "accel_bias": 1.28}), cfg, keep_curves=False)
    b = bad["blocks"]
    assert not b["velocity"]["passed"] and b["velocity"]["below"] > 0.5, b["velocity"]
    assert not b["accel_bias"]["passed"] and b["accel_bias"]["above"] > 0.5, b["accel_bias"]
    assert b["position"]["passed"] and b["attitude"]["passed"]
    assert bad["tests"]["ekf2"]["anees"]["passed"], "the 9-state ANEES is blind to the cancelling blocks"
    assert not bad["blocks_consistent"]


def test_the_data_dependent_threshold_keeps_its_false_alarm_level_on_correlated_consistent_nees():
    """The ANEES test's threshold depends on the data (K_eff from the runs' residual autocorrelation). On
    consistent NEES that are strongly correlated in time (each run's error an AR(1) process with φ = 0.95,
    stationary from the start: τ ≈ 39 samples) the test at α = 0.01 must still false-alarm at about 1 %: over 200
    independent campaigns of 20 runs × 600 samples at most 7 may fail (P(≥ 8 | 1 %) = 0.1 %; a level of 3 %
    would fail this with probability ≈ 0.25 per seed, 5 % with ≈ 0.9). Measured when written: 1 of 200."""
    from qsim.campaign.consistency import _anees_test

    rng = np.random.default_rng(11)
    phi, N, K, n = 0.95, 20, 600, 3
    fails = 0
    for _ in range(200):
        x = rng.standard_normal((N, K, n)) * math.sqrt(1 - phi**2)
        zi = phi * rng.standard_normal((N, 1, n))  # φ e₋₁ with e₋₁ ~ N(0, 1): stationary at k = 0
        e = lfilter([1.0], [1.0, -phi], x, axis=1, zi=zi)[0]
        t, _ = _anees_test(list((e**2).sum(axis=2)), n, 0.95, 0.01, 0.01)
        fails += not t["passed"]
    assert fails <= 7, f"{fails} of 200 consistent campaigns failed at α = 0.01"


def test_run_series_keeps_ekf1s_noise_removed_autocovariance_when_given_the_camera_noise():
    """With the camera noise, EKF1's c(l) = mean over pairs of (x x' − m m') on the finite updates (row 4's
    NaN innovation drops the update, and its noise with it); EKF2 gets none; without the noise nothing new is kept.
    By hand: x = ν/2 = (1, 2, 3, 4, 5)/2 at the finite updates, the noise (1, 0, 1, 0, 1, 0) per update with the
    fourth dropped, m = (1, 0, 1, 1, 0)/2: lag 1 (0.5 + 1.5 + 3 + 5 − 0.25)/4, lag 2 (0.75 + 2 + 3.75 − 0.25)/3."""
    from qsim.campaign.consistency import noise_removed_autocovariance

    K = 12
    s = {"vision_fused": np.zeros(K)}
    rows = [0, 2, 4, 6, 8, 10]
    s["vision_fused"][rows] = 1.0
    for name in ("ekf1", "ekf2"):
        s[f"nees_{name}"] = np.ones(K)
        s[f"{name}_nis"] = np.where(s["vision_fused"] == 1, 3.0, np.nan)
        nu = np.full((K, 3), np.nan)
        nu[rows] = np.array([1.0, 2.0, 3.0, np.nan, 4.0, 5.0])[:, None] * [1.0, -1.0, 2.0]
        s[f"{name}_innovation"] = nu
        s[f"{name}_innovation_std"] = np.where(np.isnan(nu), np.nan, 2.0)
    noise = np.array([1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 7.0])[:, None] * np.ones(3)   # one row more than updates
    out = run_series(s, 2, 0.01, attitude_noise=noise)
    assert "nrc_ekf1" not in run_series(s, 2, 0.01) and "nrc_ekf2" not in out
    x = np.array([1.0, 2.0, 3.0, 4.0, 5.0]) / 2
    m = np.array([1.0, 0.0, 1.0, 1.0, 0.0]) / 2                      # update 3 (NaN innovation) and its noise dropped
    lag1 = (x[:-1] @ x[1:] - m[:-1] @ m[1:]) / 4
    lag2 = (x[:-2] @ x[2:] - m[:-2] @ m[2:]) / 3
    assert out["nrc_ekf1"].shape == (3, 2) and out["nrc_ekf1"][0].tolist() == pytest.approx([lag1, lag2])
    assert lag1 == pytest.approx((0.5 + 1.5 + 3 + 5 - 0.25) / 4) and lag2 == pytest.approx((0.75 + 2 + 3.75 - 0.25) / 3)
    # component 2 has ν × 2 and the same noise: x x' × 4
    assert out["nrc_ekf1"][2, 0] == pytest.approx((4 * (x[:-1] @ x[1:]) - m[:-1] @ m[1:]) / 4)
    assert noise_removed_autocovariance(x, x, 3).tolist() == [0.0, 0.0, 0.0]


def test_camera_attitude_noise_is_the_drawn_noise_only_where_the_kth_sample_is_the_kth_update():
    from qsim.campaign.consistency import camera_attitude_noise
    from qsim.scenario import Scenario

    base = Scenario(name="h", waypoints=((0.0, 0.0, 0.0, 0.0),), duration=1.0, estimator=True)
    n = camera_attitude_noise(base, 5, 30)
    assert n.shape == (30, 3) and np.array_equal(n, math.radians(1.0) * vision_attitude_draws(5, 30))
    assert np.array_equal(camera_attitude_noise(base.with_overrides({"noise_scale": 2.0}), 5, 30), 2 * n)
    for ov in ({"sensors.vision.dropout_prob": 0.1}, {"sensors.vision.outages": [[0.2, 0.4]]},
               {"estimator.vision_gate_prob": 0.999}, {"faults.vision.outlier_prob": 0.1, "faults.vision.outlier_m": 0.5}):
        assert camera_attitude_noise(base.with_overrides(ov), 5, 30) is None, ov
    assert camera_attitude_noise(base.with_overrides({"sensors.vision.latency_s": 0.04}), 5, 30) is not None


def test_the_verdict_uses_ekf1s_noise_removed_whiteness_in_place_of_the_draws_dominated_one():
    """Wiring: with every run's ``nrc_ekf1`` the verdict's EKF1 whiteness is the noise-removed test (labelled
    simulator-only) and the draws-dominated one is reported outside it; a coloured c(l) (mean 0.01, runs' spread
    0.005: T² ≫ its 1/600 quantile) makes the pair inconsistent although every other test passes; without the
    noise (any run lacking it) the old whiteness is back in the verdict."""
    from qsim.campaign.consistency import SIMULATOR_ONLY, format_verdict, verdict_tests

    rng = np.random.default_rng(20)
    cfg = ConsistencyConfig()
    runs = _synthetic_runs(rng)
    for r in runs:
        r["nrc_ekf1"] = rng.normal(0.0, 0.005, (3, 20))
    white = analyze_point(runs, cfg, keep_curves=True)
    assert white["consistent"] and "noise_whiteness" in white["tests"]["ekf1"], _fraction_or_p(white)
    names = [(f, k) for f, k, _ in verdict_tests(white)]
    assert names == [("ekf1", "anees"), ("ekf1", "anis"), ("ekf1", "noise_whiteness"), ("ekf2", "anees"),
                     ("ekf2", "anis"), ("ekf2", "whiteness")], names
    text = format_verdict([dict(white, label="nominal")])
    assert SIMULATOR_ONLY in text and "reported, not in the verdict" in text and "c(1…20) − noise: T²" in text, text
    coloured = [dict(r, nrc_ekf1=r["nrc_ekf1"] + 0.01) for r in runs]
    bad = analyze_point(coloured, cfg, keep_curves=False)
    t = bad["tests"]["ekf1"]["noise_whiteness"]
    assert not bad["consistent"] and not t["passed"] and t["p_value"] < 1e-6, t
    assert all(tt["passed"] for f, k, tt in verdict_tests(bad) if k != "noise_whiteness")
    without = analyze_point(runs[:-1] + [{k: v for k, v in runs[-1].items() if k != "nrc_ekf1"}], cfg, keep_curves=False)
    assert "noise_whiteness" not in without["tests"]["ekf1"] and without["tests"]["ekf1"]["whiteness"].get("in_verdict", True)
    assert SIMULATOR_ONLY not in format_verdict([dict(without, label="x")])


def _fraction_or_p(res):
    return {f: {k: round(t["fraction"] if "fraction" in t else t["p_value"], 3) for k, t in ts.items()}
            for f, ts in res["tests"].items()}

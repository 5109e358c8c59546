"""Estimator consistency over Monte-Carlo runs, the textbook way (Bar-Shalom, Li & Kirubarajan,
*Estimation with Applications to Tracking and Navigation*, 2001, §5.4), for both EKFs of the cascade.

A campaign with a ``[consistency]`` table keeps, per run, the few series these tests need
(``series/RUN_ID.npz`` in the output folder: NEES per control sample, NIS per vision update and the
run's innovation autocorrelation; see :func:`run_series`) and reports, per point of the campaign:

1. **Time-wise ANEES** over the N runs: ANEES(k) = (1/N_k) Σ_runs e_kᵀ P_k⁻¹ e_k at every control sample
   k (N_k: runs still flying at k), against the two-sided band of χ²(n·N_k)/N_k (n = 6 for EKF1,
   9 for EKF2); the fraction of samples inside.
2. **Time-wise ANIS** per vision update: the NIS of the runs that fused a vision sample at k, against
   χ²(3·N_k)/N_k; the fraction of updates inside.
3. **Whiteness**: per run and innovation component i, the normalised innovation x_k = ν_i,k / √S_ii,k
   and its time-average autocorrelation ρ̄_i(l) = Σ_k x_k x_{k+l} / √(Σ_k x_k² Σ_k x_{k+l}²) at lags
   l = 1 … L (counted in vision updates), which is ≈ N(0, 1/K) for K white samples. The verdict uses
   the mean of ρ̄_i(l) over the N runs against ±z/N·√(Σ_runs 1/K_r) (the runs are independent; z = 1.96
   at 95 %), the fraction of the 3·L (component, lag) pairs inside. The single-run test (each run's
   ρ̄_i(l) against ±z/√K) is reported too, but it is weak: a gain off by ×4 moved the pooled ρ̄(1) by
   0.03–0.08 on the path, mostly inside a single run's ±0.058 at 25 Hz × 45 s. In EKF1's case this is
   mostly a test of the random numbers (its prior is ≈ 2.4 % of S, so x is the camera's noise to a
   correlation 0.988): it is reported for EKF1 but is not part of the verdict when test 4 can run.
4. **EKF1's whiteness without the camera noise** (truth-free but simulator-only: it needs the camera noise the
   simulator drew, which a real flight does not know). With ν_k = H e⁻_k + n_k (e⁻ the prior error, n the drawn
   noise, :func:`camera_attitude_noise`), x = ν/√S and m = n/√S per component, each run keeps
   c(l) = (1/(K−l)) Σ_k (x_k x_{k+l} − m_k m_{k+l}), l = 1 … L (:func:`noise_removed_autocovariance`). For an
   optimal filter E[ν_k ν_{k+l}] = 0 and E[n_k n_{k+l}] = 0 (l ≥ 1), so E c(l) = 0; the R² term of ν_k ν_{k+l}
   is gone, and what is left, a_k a_{k+l} + a_k n_{k+l} + n_k a_{k+l} (a = H e⁻/√S), has variance
   ≈ 2 (P⁻/S)(R/S) per product instead of ≈ 1: the band tightens by ≈ √(2 P⁻/R) ≈ 0.22 for EKF1. Its lags are
   not independent (a is slow: c(1) and c(2) correlate 0.97 under the null), so no count over lags: each run's
   mean over the lags c̄ (3 components) is one independent sample per run, and the test is Hotelling's T² of
   the N runs' c̄ against zero, (N − 3)/(3(N − 1)) T² ~ F(3, N − 3) under the null (runs independent, c̄ a mean
   of ≈ 1000 products, so ≈ Gaussian; the level is checked on synthetic campaigns of the campaign's structure
   in tests/unit/test_consistency.py). It passes when its p-value is ≥ α/6. Its covariance comes from the
   spread of the runs, so a deviation common to all runs (a turn the filter gets wrong) shifts the mean
   without widening the band.

**Verdict.** When the filter is consistent each sample falls inside its band with the band's
probability p (0.95), so the count inside is binomial. Samples close in time are correlated (the
bias errors of both filters live for seconds), so the count is taken over
K_eff = K / τ effective samples, τ = 1 + 2 Σ_l ρ_I(l) the integrated autocorrelation time of the
inside/outside indicator under consistency. It is not estimated from the indicator itself (a filter
that is off in every turn would lengthen τ and loosen its own threshold) but from the runs' NEES (NIS)
about their time-wise mean: under consistency the mean of N independent runs has the autocorrelation
ρ(l) of one run, and the residuals leave out any deviation common to all runs. With the time-wise mean
≈ Gaussian (a χ²(n·N)/N), the indicator's correlation follows from ρ(l) through the bivariate normal
(:func:`indicator_correlation`, ≈ 0.55 ρ² for small ρ); ρ(l) is summed up to its first non-positive
lag. A test passes when its fraction inside is at least the α/6 quantile of Binomial(K_eff, p)/K_eff; the filter pair is consistent when all
six tests (ANEES, ANIS × EKF1, EKF2; EKF1's whiteness without the camera noise (4; test 3 where the noise is not
known), EKF2's whiteness (3)) pass, so a consistent pair is called inconsistent with
probability at most α (Bonferroni; ``alpha = 0.01`` by default). The binomial with effective counts is
an approximation: the thresholds it gives are printed with the fractions.

The run path (:func:`run_series`, called by the worker) needs numpy only; scipy is imported inside
the analysis functions.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

__all__ = ["ConsistencyConfig", "parse_consistency", "run_series", "save_series", "load_series",
           "autocorrelation", "whiteness_test", "vision_attitude_draws", "camera_attitude_noise", "scenario_run_series",
           "noise_removed_autocovariance", "noise_removed_whiteness_test", "verdict_tests", "pooled_autocorrelation", "integrated_time", "indicator_correlation", "analyze_point", "analyze", "format_verdict",
           "write_consistency_figures", "FILTERS"]

FILTERS = (("ekf1", 6), ("ekf2", 9))  # (name, state dimension n)
# the blocks of the filters' states, each with its own NEES series (3 dof): (name, filter, dimension)
BLOCKS = (("attitude", "ekf1", 3), ("gyro_bias", "ekf1", 3), ("velocity", "ekf2", 3), ("accel_bias", "ekf2", 3),
          ("position", "ekf2", 3))
NZ = 3  # vision measurement dimension of each filter (attitude / position)


@dataclass(frozen=True)
class ConsistencyConfig:
    """The ``[consistency]`` table of a campaign spec."""

    lags: int = 20             # whiteness lags 1 … L (in vision updates)
    confidence: float = 0.95   # two-sided level of every band
    alpha: float = 0.01        # family-wise false-alarm level of the verdict (six tests)

    def describe(self) -> dict:
        return {"lags": self.lags, "confidence": self.confidence, "alpha": self.alpha}


def parse_consistency(table: Any) -> ConsistencyConfig:
    """Validate a ``[consistency]`` table (``true`` = the defaults)."""
    if table is True:
        return ConsistencyConfig()
    if not isinstance(table, dict):
        raise ValueError(f"consistency: expected a table with lags, confidence, alpha (or true), got {table!r}")
    unknown = set(table) - {"lags", "confidence", "alpha"}
    if unknown:
        raise ValueError(f"consistency: unknown field {sorted(unknown)[0]!r}; expected lags, confidence, alpha")
    lags = table.get("lags", 20)
    if isinstance(lags, bool) or not isinstance(lags, int) or not 1 <= lags <= 1000:
        raise ValueError(f"consistency.lags: expected an integer in [1, 1000], got {lags!r}")
    out = {"lags": lags}
    for key, default in (("confidence", 0.95), ("alpha", 0.01)):
        v = table.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 < v < 1.0:
            raise ValueError(f"consistency.{key}: expected a number in (0, 1), got {v!r}")
        out[key] = float(v)
    return ConsistencyConfig(**out)


# ---------------------------------------------------------------------------------------------------
# the run path (worker): numpy only

def autocorrelation(x: np.ndarray, lags: int) -> np.ndarray:
    """Time-average autocorrelation ρ̄(l) = Σ_k x_k x_{k+l} / √(Σ_k x_k² Σ_k x_{k+l}²), l = 1 … ``lags``
    (sums over the K − l pairs; Bar-Shalom et al. §5.4.2, the single-run test). NaN where undefined."""
    x = np.asarray(x, dtype=float)
    out = np.full(lags, np.nan)
    for l in range(1, min(lags, len(x) - 1) + 1):
        a, b = x[:-l], x[l:]
        den = math.sqrt(float(a @ a) * float(b @ b))
        if den > 0:
            out[l - 1] = float(a @ b) / den
    return out


def noise_removed_autocovariance(x: np.ndarray, m: np.ndarray, lags: int) -> np.ndarray:
    """c(l) = (1/(K−l)) Σ_k (x_k x_{k+l} − m_k m_{k+l}), l = 1 … ``lags``: the autocovariance of the normalised
    innovation x = ν/√S less that of the normalised measurement noise m = n/√S the simulator drew for the same
    updates (test 4 of the module docstring; zero mean for an optimal filter). NaN where undefined."""
    x, m = np.asarray(x, dtype=float), np.asarray(m, dtype=float)
    out = np.full(lags, np.nan)
    for l in range(1, min(lags, len(x) - 1) + 1):
        out[l - 1] = (float(x[:-l] @ x[l:]) - float(m[:-l] @ m[l:])) / (len(x) - l)
    return out


def camera_attitude_noise(sc, seed: int, n: int) -> np.ndarray | None:
    """The attitude noise [rad] (n, 3) the camera of scenario ``sc`` drew for its first ``n`` samples in a run with
    ``seed`` (σ_η × :func:`vision_attitude_draws`), or None when its k-th fused update is not known to be its k-th
    sample: no vision, a dropout probability, outages, vision faults or the estimator's χ² gate. (A latency keeps
    the order, so the first n samples are still the n fused ones.)"""
    c = sc.sensor_configs().get("vision")
    if c is None or not c.enabled or c.dropout_prob > 0.0 or c.outages or sc.faults.get("vision") \
            or sc.estimator_config().vision_gate_prob > 0.0:
        return None
    return c.attitude_noise_std * vision_attitude_draws(seed, n)


def run_series(series: Mapping[str, np.ndarray], lags: int, control_dt: float,
               attitude_noise: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """What the consistency tests keep of one run: NEES of both filters per control sample (float32),
    the rows of the vision updates, NIS per update, and the run's autocorrelation of each normalised
    innovation component at lags 1 … ``lags`` (computed here, so the innovations need not be kept).
    ``attitude_noise`` (:func:`camera_attitude_noise`, ≥ one row per vision update): the camera's attitude
    noise, whose k-th row is that of the k-th update; with it, EKF1's :func:`noise_removed_autocovariance`
    (``nrc_ekf1``, (3, lags)) is kept too."""
    fused = np.asarray(series["vision_fused"]) == 1.0
    rows = np.nonzero(fused)[0]
    out: dict[str, np.ndarray] = {"control_dt": np.float64(control_dt), "vision_rows": rows.astype(np.int32)}
    for name, _, _ in BLOCKS:
        if f"nees_{name}" in series:
            out[f"nees_{name}"] = np.asarray(series[f"nees_{name}"], dtype=np.float32)
    for name, _ in FILTERS:
        out[f"nees_{name}"] = np.asarray(series[f"nees_{name}"], dtype=np.float32)
        out[f"nis_{name}"] = np.asarray(series[f"{name}_nis"][rows], dtype=np.float32)
        nu = np.asarray(series[f"{name}_innovation"][rows], dtype=float)
        sd = np.asarray(series[f"{name}_innovation_std"][rows], dtype=float)
        with np.errstate(invalid="ignore", divide="ignore"):
            x = nu / sd
        finite = np.all(np.isfinite(x), axis=1)
        if name == "ekf1" and attitude_noise is not None and len(attitude_noise) >= len(rows):
            m = (np.asarray(attitude_noise, dtype=float)[:len(rows)] / sd)[finite]
            out["nrc_ekf1"] = np.stack([noise_removed_autocovariance(x[finite, i], m[:, i], lags) for i in range(NZ)])
        x = x[finite]
        out[f"acf_{name}"] = np.stack([autocorrelation(x[:, i], lags) for i in range(NZ)])
        out[f"acf_count_{name}"] = np.int64(len(x))
    return out


def vision_attitude_draws(seed: int, n: int) -> np.ndarray:
    """The first ``n`` standard-normal draws (n, 3) the vision sensor of a run with ``seed`` scales by σ_η into its
    attitude noise (``qsim.sensors.vision.Vision.measure``: row (n0 … n6) per sample, columns 3–5; the sensor's
    own stream ``sensor_rng(seed, "vision")`` and :class:`~qsim.sensors.base.NormalBlock`). White by
    construction. EKF1's vision innovation is ν = η_m − η̂⁻ with S = R + P⁻ and P⁻ ≈ 2.4 % of R (25 Hz vision,
    100 Hz gyro), so its normalised innovation is these draws to a correlation √(R/S) ≈ 0.988, and its
    whiteness statistic on a set of seeds is, to ≈ 98 %, that of these draws (docs/consistency.md)."""
    from qsim.sensors.base import NormalBlock
    from qsim.sensors.suite import sensor_rng

    rng, block = sensor_rng(seed, "vision"), NormalBlock(7)
    return np.array([block.row(rng)[3:6] for _ in range(n)])


def scenario_run_series(sc, seed: int, series: Mapping[str, np.ndarray], lags: int) -> dict[str, np.ndarray]:
    """:func:`run_series` of a run of scenario ``sc`` with ``seed`` (what the campaign worker keeps), with the
    camera noise of its vision updates (:func:`camera_attitude_noise`) where it is known."""
    updates = int(np.sum(np.asarray(series["vision_fused"]) == 1.0))
    return run_series(series, lags, sc.control_dt, camera_attitude_noise(sc, seed, updates))


def _file_name(run_id: str) -> str:
    return f"{run_id}.npz"


def save_series(folder: str | Path, run_id: str, arrays: Mapping[str, np.ndarray]) -> Path:
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / _file_name(run_id)
    tmp = folder / f".{run_id}.tmp.npz"
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)
    return path


def load_series(folder: str | Path, run_id: str) -> dict[str, np.ndarray] | None:
    path = Path(folder) / _file_name(run_id)
    if not path.is_file():
        return None
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


# ---------------------------------------------------------------------------------------------------
# the analysis (scipy imported lazily)

def pooled_autocorrelation(x: np.ndarray) -> np.ndarray:
    """ρ(l), l = 0 … n−1, of one series (its mean removed) or of an array (runs, samples) of independent
    realisations already centred per sample (NaN = missing), their autocovariances pooled."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = (x - np.nanmean(x))[None, :] if len(x) else x[None, :]
    x = np.where(np.isfinite(x), x, 0.0)
    n = x.shape[1]
    if n == 0 or not np.any(x):
        return np.r_[1.0, np.zeros(max(n - 1, 0))]
    m = 1 << (2 * n - 1).bit_length()
    f = np.fft.rfft(x, m, axis=1)
    acov = np.sum(np.fft.irfft(f * np.conj(f), m, axis=1)[:, :n], axis=0)
    return acov / acov[0]


def _positive_part(rho: np.ndarray) -> np.ndarray:
    """ρ(1 …) up to (not including) the first non-positive value (the initial positive sequence)."""
    nonpos = np.nonzero(rho[1:] <= 0)[0]
    return rho[1:1 + (int(nonpos[0]) if len(nonpos) else len(rho) - 1)]


def integrated_time(x: np.ndarray) -> float:
    """Integrated autocorrelation time τ = 1 + 2 Σ_{l≥1} ρ(l) of a series (or of centred realisations, see
    :func:`pooled_autocorrelation`), summed up to the first non-positive ρ(l); 1 for a constant series."""
    rho = pooled_autocorrelation(x)
    return float(min(1.0 + 2.0 * np.sum(_positive_part(rho)), len(rho) or 1))


def indicator_correlation(rho: np.ndarray, p: float) -> np.ndarray:
    """Correlation of the indicators 1{|X| ≤ c}, 1{|Y| ≤ c} (c: the two-sided ``p`` quantile) of a standard
    bivariate normal pair with correlation ``rho``: (P(|X| ≤ c, |Y| ≤ c) − p²) / (p (1 − p)), by
    Gauss–Legendre quadrature of ∫_{−c}^{c} φ(x) P(|Y| ≤ c | x) dx. An even function of rho, ≈ 0.55 ρ²
    for small ρ at p = 0.95 (the indicator forgets faster than the value)."""
    from scipy.special import ndtr, ndtri

    c = float(ndtri((1 + p) / 2))
    r = np.clip(np.asarray(rho, dtype=float), -0.999999, 0.999999)[:, None]
    u, w = np.polynomial.legendre.leggauss(256)
    x = c * u[None, :]
    s = np.sqrt(1 - r**2)
    inner = ndtr((c - r * x) / s) - ndtr((-c - r * x) / s)
    joint = np.sum(w * c * np.exp(-0.5 * x**2) / math.sqrt(2 * math.pi) * inner, axis=1)
    return (joint - p * p) / (p * (1 - p))


def _fraction_test(inside: np.ndarray, p: float, alpha_each: float, residuals: np.ndarray | None = None) -> dict:
    """Fraction inside, the effective count and the binomial threshold of one test. ``residuals``: the
    runs' values minus their mean over runs (runs, samples), whose pooled autocorrelation gives the
    correlation time of the time-wise mean under consistency (the mean of N independent runs has the
    autocorrelation of one run); None = independent samples. Taken from the residuals, not from the
    time-wise mean itself, so a deviation common to all runs (a turn) does not lengthen τ and loosen
    the threshold it is tested against."""
    from scipy.stats import binom

    inside = np.asarray(inside, dtype=bool)
    k = len(inside)
    if k == 0:
        return {"fraction": None, "samples": 0, "effective": 0.0, "tau": None, "needed": None, "passed": False}
    if residuals is None:
        tau = 1.0
    else:  # τ of the indicator 1{inside}, from the correlation of the (≈ Gaussian) time-wise mean
        rho = _positive_part(pooled_autocorrelation(residuals))
        tau = float(min(1.0 + 2.0 * np.sum(indicator_correlation(rho, p)), k)) if len(rho) else 1.0
    k_eff = max(1.0, k / tau)
    m = max(1, int(round(k_eff)))
    needed = float(binom.ppf(alpha_each, m, p)) / m
    frac = float(np.mean(inside))
    return {"fraction": frac, "samples": k, "effective": k_eff, "tau": tau, "needed": needed,
            "passed": bool(frac >= needed)}


def whiteness_test(acf: np.ndarray, counts: np.ndarray, cfg: ConsistencyConfig = ConsistencyConfig()):
    """Test 3 of :func:`analyze_point` for one filter: ``acf`` (runs, components, L) the runs' autocorrelations
    (:func:`autocorrelation` of each normalised innovation component), ``counts`` the runs' numbers of updates
    K_r. The mean over runs of ρ̄_i(l) against ±z √(Σ_r 1/K_r)/N; the (component, lag) pairs are independent
    under whiteness (K_eff = their number; checked on white sequences of the campaign's structure in
    tests/unit/test_consistency.py). Returns (test dict, pooled (components, L), half-width of the band)."""
    from scipy.stats import norm

    p = cfg.confidence
    z = float(norm.ppf((1 + p) / 2))
    A = np.asarray(acf, dtype=float)
    K = np.asarray(counts, dtype=float)
    good = K > cfg.lags
    A, K = A[good], K[good]
    if len(K):
        pooled = np.mean(A, axis=0)                           # (components, L)
        half = z * math.sqrt(float(np.sum(1.0 / K))) / len(K)
        inside = (np.abs(pooled) <= half).ravel()
        single = float(np.mean(np.abs(A) <= (z / np.sqrt(K))[:, None, None]))
    else:
        pooled, half, inside, single = np.full((A.shape[1] if A.ndim == 3 else NZ, cfg.lags), np.nan), \
            float("nan"), np.zeros(0, bool), None
    t = _fraction_test(inside, p, cfg.alpha / (3 * len(FILTERS)))  # sample autocorrelations of white noise: independent
    t.update(band=half, single_run_fraction=single, single_run_band=float(z / math.sqrt(np.mean(K)))
             if len(K) else None, rho_lag1=[float(v) for v in pooled[:, 0]],
             updates_per_run=float(np.mean(K)) if len(K) else None)
    return t, pooled, half


def noise_removed_whiteness_test(nrc: np.ndarray, cfg: ConsistencyConfig = ConsistencyConfig()):
    """Test 4 of :func:`analyze_point` (EKF1): ``nrc`` (runs, components, L) the runs'
    :func:`noise_removed_autocovariance`. Each run's mean over the lags, c̄ (components), is one independent
    sample; Hotelling's T² = N c̄ₘᵀ Σ̂⁻¹ c̄ₘ (c̄ₘ the mean over the runs, Σ̂ their sample covariance) with
    (N − p)/(p(N − 1)) T² ~ F(p, N − p) under the null; passes when the p-value is ≥ α/6. Also reported, per
    (component, lag), the pooled c(l) and its band ±t_{N−1} s_l/√N (s_l: the runs' std; not a test: the lags
    are strongly dependent). Returns (test dict, pooled (components, L), band (components, L))."""
    from scipy.stats import f as fisher, t as student

    p = cfg.confidence
    C = np.asarray(nrc, dtype=float)
    C = C[np.all(np.isfinite(C), axis=(1, 2))]
    N, q = len(C), C.shape[1] if C.ndim == 3 else NZ
    alpha_each = cfg.alpha / (3 * len(FILTERS))
    if N <= q + 1:
        nan = np.full((q, cfg.lags), np.nan)
        return ({"runs": N, "statistic": None, "p_value": None, "needed": alpha_each, "passed": False,
                 "mean": None, "band": None}, nan, nan)
    pooled = C.mean(axis=0)
    band = float(student.ppf((1 + p) / 2, N - 1)) * C.std(axis=0, ddof=1) / math.sqrt(N)
    Y = C.mean(axis=2)                                         # (runs, components): c̄ per run
    mu, cov = Y.mean(axis=0), np.atleast_2d(np.cov(Y.T, ddof=1))
    t2 = float(N * mu @ np.linalg.solve(cov, mu))
    pval = float(fisher.sf((N - q) / (q * (N - 1)) * t2, q, N - q))
    half = float(student.ppf((1 + p) / 2, N - 1)) * np.sqrt(np.diag(cov)) / math.sqrt(N)
    return ({"runs": N, "statistic": t2, "p_value": pval, "needed": alpha_each, "passed": bool(pval >= alpha_each),
             "mean": [float(v) for v in mu], "band": [float(v) for v in half]}, pooled, band)


def verdict_tests(res: Mapping[str, Any]):
    """(filter, test, result) of the tests the verdict is made of (the six), in :data:`FILTERS` order; a test
    with ``in_verdict`` False (EKF1's draws-dominated whiteness, when the noise-removed one ran) is reported only."""
    for name, tests in res.get("tests", {}).items():
        for key, t in tests.items():
            if t.get("in_verdict", True):
                yield name, key, t


def _stack(arrays: Sequence[np.ndarray]) -> np.ndarray:
    n = max(len(a) for a in arrays)
    out = np.full((len(arrays), n), np.nan)
    for i, a in enumerate(arrays):
        out[i, :len(a)] = a
    return out


def analyze_point(runs: Sequence[Mapping[str, np.ndarray]], cfg: ConsistencyConfig = ConsistencyConfig(),
                  keep_curves: bool = True) -> dict[str, Any]:
    """The three tests for both filters over ``runs`` (outputs of :func:`run_series`) and the verdict.
    With ``keep_curves`` the result also holds the ANEES/ANIS series, bands and pooled autocorrelations
    (numpy arrays, for the figures; left out of the JSON)."""
    from scipy.stats import chi2

    p = cfg.confidence
    qlo, qhi = (1 - p) / 2, (1 + p) / 2
    alpha_each = cfg.alpha / (3 * len(FILTERS))
    out: dict[str, Any] = {"runs": len(runs), "confidence": p, "alpha": cfg.alpha, "lags": cfg.lags,
                           "tests": {}, "curves": {}}
    if not runs:
        out["consistent"] = False
        return out
    dt = float(runs[0]["control_dt"])
    for name, n in FILTERS:
        curves: dict[str, Any] = {}
        # 1. ANEES(k)
        t_anees, curves["anees"] = _anees_test([r[f"nees_{name}"].astype(float) for r in runs], n, p, alpha_each, dt)
        t_anees["band_full"] = [float(chi2.ppf(qlo, n * len(runs)) / len(runs)),
                                float(chi2.ppf(qhi, n * len(runs)) / len(runs))]
        # 2. ANIS(k) at the vision updates
        width = max(len(r[f"nees_{name}"]) for r in runs)
        Nis = np.full((len(runs), width), np.nan)
        for i, r in enumerate(runs):
            Nis[i, r["vision_rows"]] = r[f"nis_{name}"]
        Nk = np.sum(np.isfinite(Nis), axis=0)
        cols = np.nonzero(Nk > 0)[0]
        anis = np.nansum(Nis[:, cols], axis=0) / Nk[cols]
        lo2, hi2 = chi2.ppf(qlo, NZ * Nk[cols]) / Nk[cols], chi2.ppf(qhi, NZ * Nk[cols]) / Nk[cols]
        inside = (anis >= lo2) & (anis <= hi2)
        t_anis = _fraction_test(inside, p, alpha_each, Nis[:, cols] - anis)
        t_anis.update(mean=float(np.mean(anis)) if len(anis) else None, expected=float(NZ),
                      below=float(np.mean(anis < lo2)) if len(anis) else None,
                      above=float(np.mean(anis > hi2)) if len(anis) else None)
        curves["anis"] = (cols * dt, anis, lo2, hi2)
        # 3. whiteness
        t_white, pooled, half = whiteness_test(np.stack([r[f"acf_{name}"] for r in runs]),
                                               np.array([int(r[f"acf_count_{name}"]) for r in runs]), cfg)
        curves["acf"] = (pooled, half)
        out["tests"][name] = {"anees": t_anees, "anis": t_anis, "whiteness": t_white}
        # 4. EKF1's whiteness without the camera noise (simulator-only), in the verdict in place of 3
        if name == "ekf1" and all("nrc_ekf1" in r for r in runs):
            t_nrc, pooled_c, band_c = noise_removed_whiteness_test(np.stack([r["nrc_ekf1"] for r in runs]), cfg)
            out["tests"][name]["noise_whiteness"] = t_nrc
            t_white["in_verdict"] = False
            curves["nrc"] = (pooled_c, band_c)
        out["curves"][name] = curves
    out["consistent"] = all(t["passed"] for _, _, t in verdict_tests(out))
    # per block (truth-based): the time-wise ANEES of each 3-state block against χ²(3N)/N, its own family
    # (Bonferroni over the blocks); reported beside the six-test verdict, which they do not change
    out["blocks"] = {}
    for name, filt, n in BLOCKS:
        if not all(f"nees_{name}" in r for r in runs):
            continue
        t_block, curve = _anees_test([r[f"nees_{name}"].astype(float) for r in runs], n, p,
                                     cfg.alpha / len(BLOCKS), dt)
        t_block["filter"] = filt
        out["blocks"][name] = t_block
        out["curves"][f"block_{name}"] = curve
    out["blocks_consistent"] = bool(out["blocks"]) and all(t["passed"] for t in out["blocks"].values())
    if not keep_curves:
        out.pop("curves")
    return out


def _run_level(E: np.ndarray, n: int, level: float = 0.95) -> dict:
    """The run-level mean NEES: each run's time mean (runs are independent), their mean and its two-sided
    ``level`` confidence interval (Student t over the N runs), and whether it covers the expected n."""
    from scipy.stats import t as student

    means = np.array([np.nanmean(row) for row in E if np.isfinite(row).any()])
    if len(means) < 2:
        return {"run_mean": float(means[0]) if len(means) else None, "run_mean_ci": None, "ci_covers": None}
    m, s = float(np.mean(means)), float(np.std(means, ddof=1))
    h = float(student.ppf((1 + level) / 2, len(means) - 1)) * s / math.sqrt(len(means))
    return {"run_mean": m, "run_mean_ci": [m - h, m + h], "ci_covers": bool(m - h <= n <= m + h)}


def _anees_test(nees: Sequence[np.ndarray], n: int, p: float, alpha_each: float, dt: float):
    """The time-wise ANEES test of an n-state (block) NEES over the runs: (test, curve (t, ANEES, lo, hi))."""
    from scipy.stats import chi2

    qlo, qhi = (1 - p) / 2, (1 + p) / 2
    E = _stack(list(nees))
    Nk = np.sum(np.isfinite(E), axis=0)
    ok = Nk > 0
    anees = np.full(E.shape[1], np.nan)
    anees[ok] = np.nansum(E[:, ok], axis=0) / Nk[ok]
    lo, hi = np.full(E.shape[1], np.nan), np.full(E.shape[1], np.nan)
    lo[ok] = chi2.ppf(qlo, n * Nk[ok]) / Nk[ok]
    hi[ok] = chi2.ppf(qhi, n * Nk[ok]) / Nk[ok]
    inside = (anees[ok] >= lo[ok]) & (anees[ok] <= hi[ok])
    t = _fraction_test(inside, p, alpha_each, E[:, ok] - anees[ok])
    t.update(_run_level(E, n))
    t.update(mean=float(np.mean(anees[ok])), expected=float(n),
             below=float(np.mean(anees[ok] < lo[ok])), above=float(np.mean(anees[ok] > hi[ok])))
    return t, (np.nonzero(ok)[0] * dt, anees[ok], lo[ok], hi[ok])


def analyze(spec, rows: Sequence[dict], out_dir: str | Path) -> list[dict[str, Any]]:
    """Per point of ``spec``: the consistency of its finished runs (series read from ``out_dir/series``)."""
    cfg = spec.consistency
    folder = Path(out_dir) / "series"
    results = []
    for p in spec.points:
        ok = [r for r in rows if r.get("point") == p.index and r.get("status") == "ok"]
        runs = [s for s in (load_series(folder, r["run_id"]) for r in ok) if s is not None]
        res = analyze_point(runs, cfg)
        res.update(point=p.index, label=p.label, missing_series=len(ok) - len(runs))
        results.append(res)
    return results


_TEST_LABEL = {"anees": "ANEES(k) in χ²({n}N)/N", "anis": "ANIS(k) in χ²(3N)/N", "whiteness": "ρ̄(1…{L}) white",
               "noise_whiteness": "c(1…{L}) − noise: T²"}


# what each part of the verdict can and cannot see, printed beside it
TRUTH_BASED = ("truth-based (the error against the true state: only a simulation has it): sees an over- or "
               "under-confident covariance of every state and every block; not whether the innovations are white")
TRUTH_FREE = ("truth-free (the innovations only: what a real flight can run): sees the innovation covariance and its "
              "colour; blind to errors the measurements do not show (a mis-tuned process noise, for one)")
SIMULATOR_ONLY = ("truth-free but simulator-only (the innovations less the camera noise the simulator drew: a real "
                  "flight does not know its noise): EKF1's whiteness with the noise's own autocorrelation removed, "
                  "which sees the filter's colour (a mis-tuned gain) instead of the random numbers")
DRAWS_NOTE = "reported, not in the verdict: EKF1's innovation is ≈ 98 % the camera noise, so this is the draws' check"


def _line(name: str, label: str, t: dict, key: str) -> str:
    if key == "noise_whiteness":
        if t["p_value"] is None:
            return f"      {name} {label:<22} {t['runs']} runs: too few  FAIL"
        return (f"      {name} {label:<22} p = {t['p_value']:.3g} (≥ {t['needed']:.2g}, T² = {t['statistic']:.3g}, "
                f"N = {t['runs']})  {'pass' if t['passed'] else 'FAIL'}  [mean over lags of c(l) = "
                f"{', '.join(f'{m:+.2e} ± {b:.1e}' for m, b in zip(t['mean'], t['band']))}]")
    if t["fraction"] is None:
        return f"      {name} {label:<22} no samples  FAIL"
    if key == "whiteness":
        info = (f"band ±{t['band']:.3g}, ρ̄(1) = {', '.join(f'{v:+.3f}' for v in t['rho_lag1'])}; "
                f"single runs {t['single_run_fraction']:.0%} inside ±{t['single_run_band']:.3f}")
    else:
        info = f"mean {t['mean']:.3g} (expect {t['expected']:g}), below/above {t['below']:.0%}/{t['above']:.0%}"
        ci = t.get("run_mean_ci")
        if ci is not None:
            info += (f"; run-level mean {t['run_mean']:.3g}, 95 % CI [{ci[0]:.3g}, {ci[1]:.3g}]"
                     f"{'' if t['ci_covers'] else ' (misses ' + format(t['expected'], 'g') + ')'}")
    if not t.get("in_verdict", True):
        info += f"; {DRAWS_NOTE}"
    verdict = ('pass' if t['passed'] else 'FAIL') if t.get("in_verdict", True) else ('(pass)' if t['passed'] else '(fail)')
    return (f"      {name} {label:<22} {t['fraction']:7.1%} inside (≥ {t['needed']:.1%}, K = {t['samples']}, "
            f"K_eff = {t['effective']:.0f})  {verdict}  [{info}]")


def format_verdict(results: Sequence[dict]) -> str:
    """The verdict per point, in two labelled parts (truth-based, truth-free; of the truth-free tests, the one that
    needs the simulator's camera noise is labelled apart: truth-free but simulator-only), each with what it can and
    cannot see; then the ANEES of each block (truth-based, a family of its own)."""
    if not results:
        return ""
    r0 = results[0]
    lines = [f"consistency (Bar-Shalom §5.4): {r0['confidence']:.0%} two-sided bands; a test passes when its "
             f"fraction inside ≥ the {r0['alpha'] / 6:.2g} quantile of Binomial(K_eff, {r0['confidence']:g})/K_eff "
             f"(family-wise false alarm ≤ {r0['alpha']:g} over the six tests)"]
    for res in results:
        verdict = "CONSISTENT" if res.get("consistent") else "INCONSISTENT"
        extra = f", {res['missing_series']} run(s) without series" if res.get("missing_series") else ""
        lines.append(f"  {res['label']}: {res['runs']} runs{extra} → {verdict}")
        for part, keys in ((TRUTH_BASED, ("anees",)), (TRUTH_FREE, ("anis", "whiteness")),
                           (SIMULATOR_ONLY, ("noise_whiteness",))):
            if not any(key in res["tests"].get(name, {}) for name, _ in FILTERS for key in keys):
                continue
            lines.append(f"    {part}")
            for name, n in FILTERS:
                tests = res["tests"].get(name, {})
                for key in keys:
                    if key in tests:
                        lines.append(_line(name, _TEST_LABEL[key].format(n=n, L=res["lags"]), tests[key], key))
        blocks = res.get("blocks") or {}
        if blocks:
            lines.append(f"    per block (truth-based, ANEES(k) in χ²(3N)/N, family-wise α = {res['alpha']:g}): "
                         f"{'all pass' if res.get('blocks_consistent') else 'FAIL'}")
            for name, t in blocks.items():
                lines.append(_line(f"{name:<11}", "", t, "anees").replace("      ", "      ", 1))
    return "\n".join(lines)


def _slug(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9.=_-]+", "_", label).strip("_") or "base"


def _band_panel(ax, curve, expected: float, band_label: str, label: str, color: str, lw: float, what: str, test: dict,
                step: str | None = None) -> None:
    """One time-wise panel of the consistency figure: the statistic over time against its χ² band (log scale),
    titled with the fraction inside and the verdict."""
    t, a, lo, hi = curve
    ax.fill_between(t, lo, hi, color="tab:green", alpha=0.25, lw=0, label=band_label, **({"step": step} if step else {}))
    ax.plot(t, a, color=color, lw=lw, label=label)
    ax.axhline(expected, color="k", lw=0.6, ls=":")
    ax.set_yscale("log")
    ax.set_title(f"{what}: {test['fraction']:.1%} inside ({'pass' if test['passed'] else 'FAIL'})", fontsize=9)
    ax.set_xlabel("t [s]")


def write_consistency_figures(spec, results: Sequence[dict], out_dir: str | Path) -> list[Path]:
    """One PNG per point: ANEES(t), ANIS(t) with their bands and the pooled innovation autocorrelation
    with its band, for EKF1 (left) and EKF2 (right)."""
    from matplotlib.figure import Figure

    paths = []
    for res in results:
        curves = res.get("curves")
        if not curves:
            continue
        fig = Figure(figsize=(11, 9), layout="constrained")
        axes = fig.subplots(3, 2)
        for j, (name, n) in enumerate(FILTERS):
            c, tests = curves[name], res["tests"][name]
            _band_panel(axes[0, j], c["anees"], n, f"χ²({n}N)/N {res['confidence']:.0%}", "ANEES(k)", "tab:blue", 0.8,
                        f"{name.upper()} ANEES over {res['runs']} runs", tests["anees"])
            _band_panel(axes[1, j], c["anis"], NZ, f"χ²(3N)/N {res['confidence']:.0%}", "ANIS(k), vision updates",
                        "tab:orange", 0.6, f"{name.upper()} ANIS", tests["anis"], step="mid")
            pooled, half = c["acf"]
            ax = axes[2, j]
            lags = np.arange(1, pooled.shape[1] + 1)
            for i, lab in enumerate(("roll", "pitch", "yaw") if name == "ekf1" else ("x", "y", "z")):
                ax.plot(lags, pooled[i], marker="o", ms=3, lw=0.8, label=lab)
            ax.axhspan(-half, half, color="tab:green", alpha=0.25, lw=0, label=f"±{half:.3g} ({res['confidence']:.0%})")
            ax.axhline(0, color="k", lw=0.6)
            title = (f"{name.upper()} innovation autocorrelation (mean of runs): "
                     f"{tests['whiteness']['fraction']:.1%} inside ({'pass' if tests['whiteness']['passed'] else 'FAIL'})")
            if "nrc" in c:  # EKF1 less the camera noise: pooled c(l), dashed, with its (per-lag) band dotted
                pc, bc = c["nrc"]
                for i in range(pc.shape[0]):
                    line, = ax.plot(lags, pc[i], ls="--", lw=0.8, label="− noise" if i == 0 else None)
                    ax.plot(lags, bc[i], ls=":", lw=0.6, color=line.get_color())
                    ax.plot(lags, -bc[i], ls=":", lw=0.6, color=line.get_color())
                tn = tests["noise_whiteness"]
                title = (f"{name.upper()} ρ̄ (draws' check, {tests['whiteness']['fraction']:.0%} inside); − noise: "
                         f"T² p = {tn['p_value'] if tn['p_value'] is not None else float('nan'):.2g} "
                         f"({'pass' if tn['passed'] else 'FAIL'})")
            ax.set_title(title, fontsize=9)
            ax.set_xlabel("lag [vision updates]")
            for ax in axes[:, j]:
                ax.grid(alpha=0.3)
                ax.legend(fontsize=7, loc="best")
        fig.suptitle(f"{spec.name} — {res['label']}: {'CONSISTENT' if res['consistent'] else 'INCONSISTENT'}",
                     fontsize=11)
        path = Path(out_dir) / f"fig_consistency_{_slug(res['label'])}.png"
        fig.savefig(path, dpi=100)
        paths.append(path)
    return paths


def to_json(results: Sequence[dict]) -> str:
    clean = [{k: v for k, v in r.items() if k != "curves"} for r in results]
    return json.dumps(clean, indent=2, default=float)

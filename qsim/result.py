"""The run's result and its series layout: :data:`SERIES`, the one block every series is a column view of
(:data:`COLUMNS`, :func:`alloc`), :class:`Result` and the :class:`Recorder` sink protocol."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from qsim.control.fused import ROW_WIDTH
from qsim.scenario import Scenario

__all__ = ["SERIES", "COLUMNS", "Result", "Recorder", "alloc", "COV_RING_ROWS", "CHECK_ROWS"]

# name: number of columns
SERIES = {
    "t": 1,
    "position": 3,
    "velocity": 3,
    "rpy": 3,
    "omega_B": 3,
    "rotor_speeds": 4,
    "ref_position": 3,
    "ref_velocity": 3,
    "ref_acceleration": 3,
    "ref_yaw": 1,
    "target": 4,
    "u_volts": 4,
    "omega_d": 4,
    "lift": 1,
    "torques": 3,
    "rpy_d": 3,
    "saturated": 1,
    # estimator (NaN when the loop runs on the true state, --estimator off)
    "est_position": 3,        # ζ̂ [m], K_E (EKF2)
    "est_velocity": 3,        # R_t(η̂) v̂ [m/s], K_E (EKF2)
    "est_rpy": 3,             # η̂ [rad] (EKF1)
    "est_gyro_bias": 3,       # ω̂_s,b [rad/s], K_S (EKF1)
    "est_accel_bias": 3,      # â_s,b [m/s²], K_S (EKF2)
    "gyro_bias": 3,           # true gyro bias [rad/s] (from the IMU model)
    "accel_bias": 3,          # true accelerometer bias [m/s²]
    "ekf1_std": 6,            # √diag Σ of EKF1: η [rad], gyro bias [rad/s]
    "ekf2_std": 9,            # √diag Σ of EKF2: v [m/s] (K_H), accel bias [m/s²], ζ [m]
    "ekf1_innovation": 3,     # y − η̂⁻ at a vision update [rad] (NaN otherwise)
    "ekf2_innovation": 3,     # y − ζ̂⁻ at a vision update [m] (NaN otherwise)
    "ekf1_innovation_std": 3,  # √diag S of EKF1's innovation at a vision update [rad]
    "ekf2_innovation_std": 3,  # √diag S of EKF2's innovation at a vision update [m]
    "ekf1_nis": 1,            # νᵀS⁻¹ν of EKF1 at a vision update (NaN otherwise)
    "ekf2_nis": 1,            # νᵀS⁻¹ν of EKF2 at a vision update (NaN otherwise)
    "vision_fused": 1,        # 1 when a vision sample was fused at this control sample, else 0
    "nees_ekf1": 1,           # eᵀΣ⁻¹e of EKF1 against the truth (expected value 6 when consistent)
    "nees_ekf2": 1,           # eᵀΣ⁻¹e of EKF2 against the truth (expected value 9)
    # aerodynamics beyond eq. (10) (qsim.plant.aero; NaN when every option is off)
    "wind": 3,                # wind velocity at the vehicle [m/s], K_E
    "airspeed": 1,            # ‖ζ̇ − w‖ [m/s]
    "drag_force": 3,          # body drag on the air-relative velocity + rotor drag [N], K_E
    "thrust_change": 1,       # Σ_i (T_i − b Ω_i²) from axial inflow and ground effect [N]
    # the estimator's covariance, block by block (3×3 row-major; NaN on the true state), and the NEES of each block
    # against the truth (3 dof each; expected value 3 when consistent): a user can compute any block NEES
    "cov_attitude": 9,        # Σ of EKF1 over η [rad²]
    "cov_gyro_bias": 9,       # Σ of EKF1 over the gyro bias [(rad/s)²], K_S
    "cov_velocity": 9,        # Σ of EKF2 over v [(m/s)²], K_H (the body frame EKF2 estimates v in)
    "cov_accel_bias": 9,      # Σ of EKF2 over the accelerometer bias [(m/s²)²], K_S
    "cov_position": 9,        # Σ of EKF2 over ζ [m²], K_E
    "nees_attitude": 1,
    "nees_gyro_bias": 1,
    "nees_velocity": 1,
    "nees_accel_bias": 1,
    "nees_position": 1,
}
# the covariance blocks and block NEES: (series, filter, first state, last state + 1), filter 1 = EKF1, 2 = EKF2
COV_BLOCKS = (("attitude", 1, 0, 3), ("gyro_bias", 1, 3, 6), ("velocity", 2, 0, 3), ("accel_bias", 2, 3, 6),
              ("position", 2, 6, 9))


@dataclass
class Result:
    """Time series (rows = control samples, the state *before* each sample's command) and metrics."""

    scenario: Scenario
    seed: int
    series: dict[str, np.ndarray]
    metrics: dict
    events: list[tuple[float, str]] = field(default_factory=list)
    schema: dict = field(default_factory=dict)  # name -> qsim.schema.SeriesSpec (unit, frame, description, columns)
    failure: BaseException | None = None  # a plugin's own exception that ended the run (metrics["crash_reason"] says it)

    def __getitem__(self, key: str) -> np.ndarray:
        return self.series[key]

    def nees_band(self, name: str = "ekf2", confidence: float = 0.95) -> dict:
        """How to read this run's time-averaged NEES of ``name`` (``"ekf1"``: 6 states, ``"ekf2"``: 9): the
        ``confidence`` band a consistent filter's run mean falls in, for the number of samples this run has.

        The samples of one run are correlated in time (the filter's error decays over seconds), so they count as
        ``n_eff`` = N / τ independent ones, τ = 1 + 2 Σ ρ_k the integrated autocorrelation of the NEES series
        (summed up to its first non-positive lag); the mean of n_eff independent χ²(dof) values is
        χ²(n_eff·dof)/n_eff. Returns ``mean``, ``dof``, ``lo``, ``hi``, ``samples`` (N), ``n_eff`` and
        ``consistent`` (the mean inside [lo, hi]). A Monte-Carlo campaign tests consistency properly
        (``docs/consistency.md``); this is the one-run reading."""
        from scipy.stats import chi2

        dof = {"ekf1": 6, "ekf2": 9}.get(name)
        if dof is None:
            raise ValueError(f"nees_band: expected 'ekf1' or 'ekf2', got {name!r}")
        x = np.asarray(self.series.get(f"nees_{name}", ()), dtype=float)
        x = x[np.isfinite(x)]
        if x.size < 2:
            raise ValueError(f"nees_band: this run has no NEES series of {name} (fly with estimator=True)")
        d = x - x.mean()
        var = float(d @ d)
        tau = 1.0
        if var > 0:
            f = np.fft.rfft(d, 2 * x.size)
            acf = np.fft.irfft(f * np.conj(f))[: x.size] / var
            neg = np.flatnonzero(acf[1:] <= 0.0)
            tau = 1.0 + 2.0 * float(acf[1:1 + (neg[0] if neg.size else x.size - 1)].sum())
        n_eff = max(1.0, x.size / tau)
        lo, hi = (float(chi2.ppf(q, n_eff * dof) / n_eff) for q in ((1 - confidence) / 2, (1 + confidence) / 2))
        mean = float(x.mean())
        return {"mean": mean, "dof": dof, "lo": lo, "hi": hi, "samples": int(x.size), "n_eff": n_eff,
                "consistent": lo <= mean <= hi}


class Recorder(Protocol):
    """What the loop (:class:`qsim.ClosedLoop`, :func:`qsim.simulate`) needs from a recording sink (``viz.recorder.RerunRecorder`` is one).

    The loop calls ``begin`` once with the preallocated series arrays (rows are filled in order),
    ``flush(k0, k1, events)`` whenever ``chunk_rows`` new rows [k0, k1) are final, and ``end`` exactly once,
    also after a crash, an interrupt or an exception (then ``result`` is None and the rows up to the
    last flush are all there is), so a recording is always closed with everything computed.
    """

    chunk_rows: int

    def begin(self, scenario: "Scenario", series: dict[str, np.ndarray], params) -> None: ...

    def flush(self, k0: int, k1: int, events: list[tuple[float, str]]) -> None: ...

    def end(self, result: "Result | None") -> None: ...


def _offsets() -> dict[str, tuple[int, int]]:
    out, c = {}, 0
    for name, width in SERIES.items():
        out[name] = (c, c + width)
        c += width
    return out


# Every series is a column view of one (n, W) block, so a control sample is written with a few row
# assignments instead of one per series (per-assignment cost: docs/performance.md).
COLUMNS = _offsets()
_TRUTH_END = COLUMNS["rotor_speeds"][1]  # t … rotor_speeds
_LOOP_END = COLUMNS["saturated"][1]  # … reference, command
_EST0, _EST1 = COLUMNS["est_position"][0], COLUMNS["accel_bias"][1]  # estimates and true biases
_UPD0, _UPD1 = COLUMNS["ekf1_innovation"][0], COLUMNS["vision_fused"][1]  # vision-update diagnostics
assert list(SERIES)[:17][-1] == "saturated" and COLUMNS["rotor_speeds"][1] == COLUMNS["ref_position"][0]
assert _LOOP_END - _TRUTH_END == ROW_WIDTH  # the fused controller step writes reference … saturated
assert _EST1 - _EST0 == 21 and _UPD1 - _UPD0 == 15  # the layout CascadeEstimator.record writes
_CMD0 = COLUMNS["u_volts"][0]
_AERO0, _AERO1 = COLUMNS["wind"][0], COLUMNS["thrust_change"][1]  # the plant's aero_diag row
COV_RING_ROWS = 1000  # rows of the estimator's covariance ring (10 s at 10 ms), reduced to series when full
CHECK_ROWS = 50  # rows per block check of finiteness and MuJoCo warnings (0.5 s at 10 ms)


def _check_layout() -> None:
    from qsim.outputs import EST_ROW_COLUMNS, ROW_COLUMNS

    assert sum(SERIES.values()) == ROW_COLUMNS and EST_ROW_COLUMNS == 120  # qsim.outputs' size estimates
    assert COV_RING_ROWS == 1000


_check_layout()


def alloc(n: int, extra: dict | None = None) -> tuple[np.ndarray, dict[str, np.ndarray], dict]:
    """The run's block, its series (column views) and column ranges: :data:`COLUMNS` and then the ``extra``
    series a block declares (``{name: (width, ...)}``, e.g. a controller's diagnostics)."""
    cols, width = COLUMNS, sum(SERIES.values())
    if extra:
        cols = dict(COLUMNS)
        for name, spec in extra.items():
            if name in cols:
                raise ValueError(f"series: {name!r} is already a series of the result; expected a new name")
            cols[name] = (width, width + spec[0])
            width += spec[0]
    block = np.full((n, width), np.nan)
    return block, {k: (block[:, c0] if c1 - c0 == 1 else block[:, c0:c1]) for k, (c0, c1) in cols.items()}, cols

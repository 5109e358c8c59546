"""One estimator-neutral view of a run's estimation series, which every estimation figure reads.

:func:`estimator_view` builds an :class:`EstimatorView` from whichever series the run has: the paper's cascade
(``est_*``, ``ekf1_std`` / ``ekf2_std``, ``nees_ekf1`` / ``nees_ekf2``, ``ekf1_nis`` / ``ekf2_nis``, the
innovations) or a protocol estimator (``est_*`` and, when it gives them, ``est_std``, ``est_nees``,
``est_nis``; :mod:`qsim.estimation.loop`). A quantity, σ, NEES, NIS or innovation is in the view only when its
series has a finite sample, so a figure drawn from the view has no empty panel, and :meth:`EstimatorView.missing`
says truly why a figure has nothing to draw (estimator off, or an estimator without a covariance).

The tables below (:data:`QUANTITIES`, :data:`NEES`, :data:`NIS`, :data:`INNOVATIONS`) are the only place that
names the series; the figures name none.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from qsim.schema import components as _components

__all__ = ["Quantity", "Chi2Trace", "Innovation", "EstimatorView", "estimator_view", "chi2_band",
           "QUANTITIES", "NEES", "NIS", "INNOVATIONS"]

# key: (title, estimate series, truth series, angle (errors wrapped), [(σ series, first column, source), ...])
# σ sources in order of preference; a σ is used only in the frame of the estimate (the cascade's σ of v is in
# K_H while ζ̇̂ is in K_E, so its velocity has no σ here).
QUANTITIES = {
    "position": ("position ζ", "est_position", "position", False, [("est_std", 0, None), ("ekf2_std", 6, "EKF2")]),
    "velocity": ("velocity ζ̇", "est_velocity", "velocity", False, [("est_std", 3, None)]),
    "attitude": ("attitude η", "est_rpy", "rpy", True, [("est_std", 6, None), ("ekf1_std", 0, "EKF1")]),
    "gyro_bias": ("gyro bias", "est_gyro_bias", "gyro_bias", False, [("ekf1_std", 3, "EKF1")]),
    "accel_bias": ("accelerometer bias", "est_accel_bias", "accel_bias", False, [("ekf2_std", 3, "EKF2")]),
}
KINEMATIC = ("position", "velocity", "attitude")  # the estimate-vs-truth and consistency figures' quantities
BIASES = ("gyro_bias", "accel_bias")
# (series, dof or None = from the run, source, what it covers)
NEES = [("est_nees", 9, None, "ζ, ζ̇, η"), ("nees_ekf2", 9, "EKF2", "v, accel bias, ζ"),
        ("nees_ekf1", 6, "EKF1", "η, gyro bias")]
NIS = [("est_nis", None, None, "a measurement update"), ("ekf2_nis", 3, "EKF2", "vision position"),
       ("ekf1_nis", 3, "EKF1", "vision attitude")]
# (innovation series, its √diag S series, source, what it is)
INNOVATIONS = [("ekf2_innovation", "ekf2_innovation_std", "EKF2", "vision position"),
               ("ekf1_innovation", "ekf1_innovation_std", "EKF1", "vision attitude")]


def chi2_band(dof: int, p: float = 0.95) -> tuple[float, float]:
    """The two-sided ``p`` band of a χ²(dof) variable: (ppf((1 − p)/2), ppf((1 + p)/2))."""
    from scipy.stats import chi2

    return float(chi2.ppf((1 - p) / 2, dof)), float(chi2.ppf((1 + p) / 2, dof))


def _finite(x) -> bool:
    return x is not None and bool(np.isfinite(np.asarray(x, dtype=float)).any())


@dataclass(frozen=True)
class Quantity:
    """One estimated quantity: its estimate, the truth it is compared with, and σ when the estimator gives it."""

    key: str  # "position", "velocity", "attitude", "gyro_bias", "accel_bias"
    title: str  # "position ζ"
    series: str  # the estimate's series ("est_position"): units and labels come from its schema entry
    estimate: np.ndarray  # (n, k)
    truth: np.ndarray | None  # (n, k), None when the run has no finite truth of it
    std: np.ndarray | None  # (n, k) σ in the estimate's frame, None without a covariance
    components: tuple[str, ...]  # legend names of the k columns (the schema's: x, y, z / roll Φ, ...)
    angle: bool  # errors wrapped into [−π, π)
    source: str | None = None  # which filter of the cascade ("EKF2"); None for a single estimator

    @property
    def error(self) -> np.ndarray | None:
        """estimate − truth (wrapped for angles), or None without a truth."""
        if self.truth is None:
            return None
        e = self.estimate - self.truth
        if self.angle:
            from qsim.kinematics import wrap_angle

            e = wrap_angle(e)
        return e

    @property
    def name(self) -> str:
        return f"{self.source} {self.title}" if self.source else self.title


@dataclass(frozen=True)
class Chi2Trace:
    """NEES or NIS of one filter: the values per control sample (NaN between NIS updates) and the χ² dof."""

    kind: str  # "NEES" or "NIS"
    series: str
    values: np.ndarray  # (n,)
    dof: int | None  # None: the run does not say (no band can be drawn)
    source: str | None  # "EKF1", "EKF2" or None
    covers: str  # what the error or innovation is ("ζ, ζ̇, η", "vision position")

    @property
    def name(self) -> str:
        return f"{self.kind} {self.source}" if self.source else self.kind

    @property
    def sparse(self) -> bool:
        """True when the samples are updates (NIS), not every control sample: drawn as points."""
        return float(np.isfinite(self.values).mean()) < 0.5

    def band(self, p: float = 0.95) -> tuple[float, float] | None:
        """The χ²(dof) two-sided ``p`` band of one sample, or None when the dof is unknown."""
        return None if self.dof is None else chi2_band(self.dof, p)


@dataclass(frozen=True)
class Innovation:
    """A measurement innovation ν (NaN between updates) and √diag S when recorded."""

    series: str
    values: np.ndarray  # (n, k)
    std: np.ndarray | None  # (n, k)
    components: tuple[str, ...]
    source: str | None
    covers: str

    @property
    def name(self) -> str:
        return f"{self.source} innovation ({self.covers})" if self.source else f"innovation ({self.covers})"


@dataclass(frozen=True)
class EstimatorView:
    """What a run's estimator gave, from whichever series exist (see the module docstring).

    ``estimator``: the estimator's name, None when the loop ran on the true state. ``quantities``: the
    estimated ones with a finite estimate (position, velocity, attitude, then biases); ``nees`` / ``nis`` /
    ``innovations``: those with a finite sample.
    """

    estimator: str | None
    t: np.ndarray
    quantities: tuple[Quantity, ...] = ()
    nees: tuple[Chi2Trace, ...] = ()
    nis: tuple[Chi2Trace, ...] = ()
    innovations: tuple[Innovation, ...] = ()
    schema: dict = field(default_factory=dict, repr=False)

    @property
    def flew(self) -> bool:
        """An estimator was in the loop (its estimate is what the controller saw)."""
        return self.estimator is not None

    @property
    def has_covariance(self) -> bool:
        return any(q.std is not None for q in self.quantities) or bool(self.nees)

    def quantity(self, key: str) -> Quantity | None:
        return next((q for q in self.quantities if q.key == key), None)

    def kinematic(self) -> list[Quantity]:
        """Position, velocity and attitude, those estimated and with a truth."""
        return [q for q in self.quantities if q.key in KINEMATIC and q.truth is not None]

    def biases(self) -> list[Quantity]:
        return [q for q in self.quantities if q.key in BIASES]

    def with_std(self) -> list[Quantity]:
        """The kinematic quantities with σ: the error panels of the consistency figure."""
        return [q for q in self.kinematic() if q.std is not None]

    @property
    def chi2(self) -> tuple[Chi2Trace, ...]:
        return self.nees + self.nis

    def missing(self, figure: str) -> str | None:
        """Why ``figure`` ("estimate", "consistency", "diagnostics") has nothing to draw, or None when it has."""
        who = f"the estimator {self.estimator!r}" if self.estimator else "the estimator"
        if not self.flew:
            return "the loop ran on the true state (estimator off): no estimate to draw"
        if figure == "estimate":
            return None if self.kinematic() else f"{who} flew but its estimate series are all NaN"
        if figure == "consistency":
            if self.with_std() or self.chi2:
                return None
            return f"{who} gives no covariance and no innovations (no σ, NEES or NIS to draw)"
        if figure == "diagnostics":
            if self.biases() or self.innovations:
                return None
            return f"{who} gives no bias estimates and no innovations"
        raise ValueError(f"figure: expected estimate, consistency or diagnostics, got {figure!r}")


def _estimator_name(res, S) -> str | None:
    sc = getattr(res, "scenario", None)
    if sc is not None and hasattr(sc, "estimator"):
        return (sc.estimator_name or "estimator") if sc.estimator else None
    # a result without its scenario (hand-made): an estimator flew when an estimate is finite
    return "estimator" if any(_finite(S.get(v[1])) for v in QUANTITIES.values()) else None


def _nis_dof(res, S, series: str, values: np.ndarray) -> list[tuple[int | None, np.ndarray]]:
    """The dof of a protocol estimator's NIS: per update from a ``<series>_dof`` series (split by dof), else the
    run's ``metrics["<series>_dof"]`` / ``metrics["nis_dof"]``; unknown (None) otherwise."""
    per = S.get(f"{series}_dof")
    ok = np.isfinite(values)
    if per is not None:
        per = np.asarray(per, dtype=float).reshape(len(values))
        dofs = sorted({int(d) for d in per[ok & np.isfinite(per)]})
        if dofs:
            return [(d, np.where(per == d, values, np.nan)) for d in dofs]
    m = getattr(res, "metrics", None) or {}
    d = m.get(f"{series}_dof", m.get("nis_dof"))
    return [(int(d) if isinstance(d, (int, float)) and np.isfinite(d) and d >= 1 else None, values)]


def estimator_view(res) -> EstimatorView:
    """The :class:`EstimatorView` of ``res`` (a :class:`qsim.result.Result`, or anything with ``series``)."""
    S = res.series
    schema = getattr(res, "schema", None) or {}
    t = np.asarray(S["t"], dtype=float).reshape(-1)
    n = len(t)
    name = _estimator_name(res, S)
    if name is None:
        return EstimatorView(None, t, schema=schema)

    def arr(key, c0=None, k=None):
        if key not in S:
            return None
        a = np.asarray(S[key], dtype=float).reshape(n, -1)
        return a if c0 is None else (a[:, c0:c0 + k] if a.shape[1] >= c0 + k else None)

    qs = []
    for key, (title, est_key, true_key, angle, stds) in QUANTITIES.items():
        est = arr(est_key)
        if not _finite(est):
            continue
        k = est.shape[1]
        truth = arr(true_key)
        truth = truth if _finite(truth) and truth.shape[1] == k else None
        std, source = None, None
        for std_key, c0, src in stds:
            s = arr(std_key, c0, k)
            if _finite(s):
                std, source = s, src
                break
        qs.append(Quantity(key, title, est_key, est, truth, std, _components(schema, est_key, k), angle, source))

    def traces(kind, table):
        out = []
        for series, dof, source, covers in table:
            v = arr(series)
            if not _finite(v):
                continue
            v = v[:, 0]
            parts = [(dof, v)] if dof is not None else _nis_dof(res, S, series, v)
            out += [Chi2Trace(kind, series, vv, d, source, covers) for d, vv in parts if _finite(vv)]
        return tuple(out)

    inns = []
    for series, std_series, source, covers in INNOVATIONS:
        v = arr(series)
        if not _finite(v):
            continue
        s = arr(std_series)
        inns.append(Innovation(series, v, s if _finite(s) and s.shape == v.shape else None,
                               _components(schema, series, v.shape[1]), source, covers))
    return EstimatorView(name, t, tuple(qs), traces("NEES", NEES), traces("NIS", NIS), tuple(inns), schema)


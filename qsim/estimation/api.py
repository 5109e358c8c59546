"""The estimator seam: which measurements an estimator takes, what it gives, and how it is found by name.

An estimator is a class built as ``cls(params, settings, initial, rng)``: the controller's nominal
:class:`~qsim.params.QuadParams`, an instance of its ``Settings`` dataclass built from the scenario's
``estimator_settings`` (keys ``estimator.FIELD``; None without ``Settings``), the :class:`Initial` state and a
``numpy.random.Generator`` of its own (from the run's seed). It declares

* ``kinds``: the measurement **kinds** it consumes, in the order it wants a control instant's samples (each kind's
  in time order): ``"imu"`` (gyro ω_s [rad/s], specific force a_s [m/s²], sensor frame), ``"pose"`` (ζ [m] in K_E,
  η [rad]), ``"rotor_speeds"`` (Ω [rad/s]), ``"truth"`` (the plant's ζ, ζ̇, η, η̇, Ω at the control instant: for
  reference estimators), or a custom sensor's kind (its ``kind`` attribute, else its registered name). Sensors
  are matched by kind, not name, so a registered custom sensor's samples reach any estimator asking for its kind;

and per control instant the loop calls ``update(kind, t_measured, values)`` for each sample that has arrived
(``t_measured``: when it was sampled, for latency), then ``estimate(t)`` → :class:`Estimate`. Optionally
``covariance()`` → a 9×9 array over (ζ, ζ̇, η) (K_E, K_E, rad), or None: then the result has ``est_std`` and
``est_nees`` (eᵀP⁻¹e against the truth); and ``innovation()`` → (ν, S) of a measurement update since the last
call, or None: then ``est_nis`` (νᵀS⁻¹ν).

Estimators by name (``estimator = "NAME"``, ``--estimator NAME``): ``cascade`` (the paper's two EKFs, Section 5,
with the loop's compiled fast path), ``truth``, ``complementary``, a class given to :func:`register_estimator`,
an entry point in the ``qsim.estimators`` group, or ``"module:Class"``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol, Sequence, runtime_checkable

from qsim.plugins import Registry

__all__ = ["Initial", "Estimate", "Estimator", "Capabilities", "register_estimator", "estimator_class", "estimator_names",
           "TruthEstimator", "ComplementaryEstimator", "ComplementarySettings", "ENTRY_POINT_GROUP", "BUILTIN"]

ENTRY_POINT_GROUP = "qsim.estimators"
BUILTIN = {"cascade": "qsim.estimation.cascade:CascadeEstimator", "truth": "qsim.estimation.api:TruthEstimator",
           "complementary": "qsim.estimation.api:ComplementaryEstimator"}


class Initial(NamedTuple):
    """The scenario's start state an estimator may start from (its error is the estimator's business)."""

    position_W: Sequence[float]
    velocity_W: Sequence[float]
    rpy: Sequence[float]
    t: float = 0.0


class Estimate(NamedTuple):
    """What the controller flies on. ``rotor_speeds``: None = the tachometer's (or Ω_d of the previous sample)."""

    position_W: Sequence[float]  # ζ̂ in K_E [m]
    velocity_W: Sequence[float]  # ζ̇̂ in K_E [m/s]
    rpy: Sequence[float]  # η̂ [rad], Ψ continuous
    rpy_rate: Sequence[float]  # η̇̂ [rad/s]
    rotor_speeds: Sequence[float] | None = None


@runtime_checkable
class Estimator(Protocol):
    kinds: tuple[str, ...]

    def update(self, kind: str, t_measured: float, values: tuple) -> None: ...

    def estimate(self, t: float) -> Estimate: ...


class Capabilities(NamedTuple):
    """The optional parts of the estimator protocol a class declares (read once when a run is built):

    * ``covariance()`` → a 9×9 array over (ζ, ζ̇, η), or None: the result gets ``est_std`` and ``est_nees``;
    * ``innovation()`` → (ν, S) of a measurement update since the last call, or None: ``est_nis``;
    * ``block`` (a class attribute): the estimation block the loop flies it on, a class or ``"module:Class"``
      (the paper's cascade declares its compiled adapter); without it, :class:`qsim.estimation.loop.PluginEstimation`.
    """

    covariance: bool
    innovation: bool
    block: Any

    @classmethod
    def of(cls, est) -> "Capabilities":
        """What ``est`` (a class or an instance) declares."""
        kind = est if isinstance(est, type) else type(est)
        return cls(callable(getattr(kind, "covariance", None)), callable(getattr(kind, "innovation", None)),
                   getattr(kind, "block", None))


_PLUGINS = Registry("estimator", ENTRY_POINT_GROUP, BUILTIN,
                    lambda c: callable(getattr(c, "update", None)) and callable(getattr(c, "estimate", None))
                    and hasattr(c, "kinds"),
                    "kinds, update(kind, t, values) and estimate(t)", reserved=("on", "off", "true", "false"),
                    also="on, off, ")
_REGISTRY = _PLUGINS.registered


def register_estimator(name: str, cls: type | None = None):
    """Register ``cls`` under ``name`` (``estimator = "name"``); usable as ``@register_estimator("name")``."""
    return _PLUGINS.register(name, cls)


def estimator_names() -> list[str]:
    return _PLUGINS.names()


def estimator_class(name: str) -> type:
    """The class behind ``estimator = name``; a one-line ValueError otherwise."""
    return _PLUGINS.get(name)


def build_settings(cls: type, settings):
    """``cls.Settings(**settings)`` with errors naming ``estimator.KEY``."""
    from qsim.control.api import build_settings as _build

    try:
        return _build(cls, settings)
    except ValueError as e:
        raise ValueError(str(e).replace("controller_settings", "estimator")) from None


# --------------------------------------------------------------------------------------------------------------
class TruthEstimator:
    """The plant's true state at the control instant (kind ``truth``): the reference estimator."""

    kinds = ("truth",)

    def __init__(self, params=None, settings=None, initial: Initial | None = None, rng=None) -> None:
        self._x = None
        if initial is not None:
            self._x = Estimate(tuple(initial.position_W), tuple(initial.velocity_W), tuple(initial.rpy), (0.0,) * 3)

    def update(self, kind: str, t_measured: float, values: tuple) -> None:
        v = values
        self._x = Estimate(v[0:3], v[3:6], v[6:9], v[9:12], v[12:16])

    def estimate(self, t: float) -> Estimate:
        return self._x


def _check_gain(name, v):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not v > 0:
        raise ValueError(f"estimator.{name}: expected a positive number, got {v!r}")


@dataclass(frozen=True)
class ComplementarySettings:
    """``estimator.FIELD`` of ``estimator = "complementary"``.

    attitude_crossover ω_a [rad/s]: below it the vision attitude, above it the integrated gyro (a PI correction,
        gains 2ω_a and ω_a², the integral estimating the gyro bias in Euler-rate coordinates).
    position_crossover ω_p [rad/s]: the third-order position/velocity/accelerometer-bias observer driven by the
        accelerometer and corrected by vision position, error polynomial (s + ω_p)³ (gains 3ω_p, 3ω_p², ω_p³).
    """

    attitude_crossover: float = 1.0
    position_crossover: float = 2.0

    def __post_init__(self) -> None:
        for name in ("attitude_crossover", "position_crossover"):
            _check_gain(name, getattr(self, name))


class ComplementaryEstimator:
    """A complementary attitude filter with vision position: the seam's third estimator, deliberately simple.

    Attitude: η integrated from the gyro rotated into K_H by the nominal mount A_s, η̇ = R_r⁻¹(η) A_s ω_s − b̂_η
    (eq. (4), E1), pulled towards the vision attitude by a PI correction per vision sample. Position: ζ̇, ζ
    integrated from the specific force, ζ̈ = R_t(η) A_s a_s − g e₃ − b̂_a (eq. (1)), corrected by vision position.
    It ignores the lever arm of the IMU, the coupling of bias and attitude and the vision latency (the cascade
    models them), so its error shows what they are worth. No covariance (NEES/NIS are NaN)."""

    kinds = ("imu", "pose")
    Settings = ComplementarySettings

    def __init__(self, params, settings: ComplementarySettings | None = None, initial: Initial | None = None,
                 rng=None) -> None:
        s = settings or ComplementarySettings()
        self.s, self.g = s, params.vehicle.g
        from qsim.kinematics import R_t, rt_entries, wrap_angle  # here: the estimator seam loads without numba

        self._rt_entries, self._wrap = rt_entries, wrap_angle
        self.As = R_t(params.imu.rpy).tolist()  # K_S → K_H
        self.b_eta, self.b_a = [0.0] * 3, [0.0] * 3
        init = initial or Initial((0.0,) * 3, (0.0,) * 3, (0.0,) * 3)
        self.p, self.v, self.eta = list(init.position_W), list(init.velocity_W), list(init.rpy)
        self.rate = [0.0, 0.0, 0.0]
        self.t_imu = self.t_vis = None

    def update(self, kind: str, t_measured: float, values: tuple) -> None:
        if kind == "imu":
            self._imu(t_measured, values)
        elif kind == "pose":
            self._pose(t_measured, values)

    def _imu(self, t, values) -> None:
        A = self.As
        g0, g1, g2, a0, a1, a2 = values
        wx, wy, wz = (A[i][0] * g0 + A[i][1] * g1 + A[i][2] * g2 for i in range(3))
        ax, ay, az = (A[i][0] * a0 + A[i][1] * a1 + A[i][2] * a2 for i in range(3))
        phi, th, psi = self.eta
        cf, sf, ct, st = math.cos(phi), math.sin(phi), math.cos(th), math.sin(th)
        # η̇ = R_r⁻¹ ω (eq. (4), E1)
        b = self.b_eta
        self.rate = [wx + (sf * wy + cf * wz) * st / ct - b[0], cf * wy - sf * wz - b[1], (sf * wy + cf * wz) / ct - b[2]]
        dt = 0.0 if self.t_imu is None else t - self.t_imu
        self.t_imu = t
        if dt <= 0.0:
            return
        cp, sp = math.cos(psi), math.sin(psi)
        # ζ̈ = R_t(η) a_s − g e₃ (eq. (1))
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = self._rt_entries(cf, sf, ct, st, cp, sp)
        acc = (r00 * ax + r01 * ay + r02 * az, r10 * ax + r11 * ay + r12 * az, r20 * ax + r21 * ay + r22 * az - self.g)
        acc = [acc[i] - self.b_a[i] for i in range(3)]
        for i in range(3):
            self.p[i] += dt * self.v[i] + 0.5 * dt * dt * acc[i]
            self.v[i] += dt * acc[i]
            self.eta[i] += dt * self.rate[i]

    def _pose(self, t, values) -> None:
        dt = 1.0 / 30.0 if self.t_vis is None else max(1e-3, t - self.t_vis)
        self.t_vis = t
        s = self.s
        wa, wp = s.attitude_crossover, s.position_crossover
        for i in range(3):
            e = values[i] - self.p[i]
            self.p[i] += min(1.0, 3.0 * wp * dt) * e
            self.v[i] += 3.0 * wp * wp * dt * e
            self.b_a[i] -= wp ** 3 * dt * e
            de = values[3 + i] - self.eta[i]
            de = self._wrap(de) if i == 2 else de
            self.eta[i] += min(1.0, 2.0 * wa * dt) * de
            self.b_eta[i] -= wa * wa * dt * de

    def estimate(self, t: float) -> Estimate:
        return Estimate(tuple(self.p), tuple(self.v), tuple(self.eta), tuple(self.rate))

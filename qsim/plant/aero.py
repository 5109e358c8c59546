"""Aerodynamics beyond eq. (10) for the MuJoCo plant: wind, rotor drag, axial inflow, ground effect.

Every effect is off by default; a scenario switches them on with the tables ``wind``, ``turbulence`` and
``aero`` and the flag ``ground_effect`` (``--set wind.speed=[2,0,0]``, ``--set wind.gust.amplitude=1.5``,
``--set turbulence.intensity=0.5``, ``--set aero.rotor_drag=1``, ``--set ground_effect=true``).
See docs/aerodynamics.md for the models, their sources and the scaling to this vehicle.

**Wind** w(t) in K_E = steady vector + discrete 1 − cos gust + Dryden turbulence. The body drag of
eq. (10) acts on the air-relative velocity: F_a = −K_t R_tᵀ(ζ̇ − w).

* Gust (MIL-F-8785C §3.7.4 shape): w_g = (A/2)(1 − cos(2π x/L)) along ``gust.direction`` for
  0 ≤ x ≤ L, x = V_c (t − t_onset) the distance the frozen gust has travelled past the vehicle.
* Turbulence: the Dryden spectra of MIL-F-8785C (§3.7.2, low-altitude forms, h < 1000 ft), in the
  spatial frequency Ω [rad/m], one-sided (∫₀^∞ Φ dΩ = σ²)::

      Φ_u(Ω) = σ_u² (2 L_u/π) / (1 + (L_u Ω)²)
      Φ_v(Ω) = σ_v² (L_v/π) (1 + 3 (L_v Ω)²) / (1 + (L_v Ω)²)²      (Φ_w alike with σ_w, L_w)

  with L_u = L_v = h/(0.177 + 0.000823 h)^1.2, L_w = h (h in ft), σ_w/σ_u = (0.177 + 0.000823 h)^0.4.
  (MIL-HDBK-1797 writes the same spectra with 2L_v, 2L_w and half the lengths.) Taylor's frozen field: the
  vehicle sees Φ(ω) = Φ(ω/V_c)/V_c at convection speed V_c. h is **the vehicle's height** above z_E = 0
  (default), held at the spec's floor of 10 ft below it (MIL-F-8785C Fig. 10-11 give the low-altitude form for
  10 < h < 1000 ft; JSBSim's FGWinds clips its height functions at 10 ft the same way) and at 1000 ft above;
  ``turbulence.altitude`` fixes h instead (the fixed-altitude form, any 0 < h ≤ 1000 ft, extrapolated below
  10 ft). ``turbulence.intensity`` sets σ_u = σ_v (the horizontal intensity; σ_w = σ_u (0.177 + 0.000823 h)^0.4);
  ``turbulence.w20`` sets the spec's σ_w = 0.1 W₂₀ from the wind speed W₂₀ at 20 ft (light 15 kt, moderate
  30 kt, severe 45 kt) and σ_u = σ_v = σ_w / (0.177 + 0.000823 h)^0.4; ``turbulence.sigma`` and
  ``turbulence.length`` set all three directly (then they do not follow h). With h following the vehicle the
  filters are re-discretised when h (rounded to 1 cm, after the floor) changes, their states carried on. u lies along the steady wind's horizontal direction (x_E
  without one), v horizontal across it, w vertical. Each component is the continuous shaping filter
  sampled exactly at the physics step (matrix exponential, exact noise covariance, stationary start), so
  the samples have the Dryden autocovariance; seeded from the run's seed (stream ``"wind"``).
* V_c (``wind.convection_speed``): the speed the frozen gust and turbulence fields move past the vehicle;
  default max(‖steady wind‖, 1 m/s).

**Rotor drag and axial inflow** (per rotor, at the rotor, in K_H): with v_i = R_tᵀ(ζ̇ − w) + ω × r_i the
rotor's air-relative velocity, the in-plane drag H_i = −k_d Ω_i (v_i,x, v_i,y, 0) (blade flapping and
induced drag, Mahony, Kumar & Corke 2012, eq. (11)) and the thrust change −k_z Ω_i v_i,z along z_B
(climb lowers the thrust, descent raises it; RotorPy's rotor-drag matrix diag(k_d, k_d, k_z)).
Coefficients: RotorPy's AscTec Hummingbird (k_d = 1.19e-4, k_z = 2.32e-4 kg/rad, k_η = 5.57e-6,
R = 0.10 m) scaled to this rotor by k/b ∝ 1/R (geometrically similar rotors: b = C_T ρπR⁴ and, at
advance ratio μ = V/(ΩR) ≪ 1, H = C_H ρπR²(ΩR)² with C_H ∝ μ, so k_d = C_H' ρπR³), i.e.
k_d = b (k_d/k_η)_HB (R_HB/R); ``aero.rotor_drag`` and ``aero.axial_inflow`` multiply them (0 = off). R is the
rotor description's (:mod:`qsim.rotor`: the rotor similar to the Hummingbird's with Table 2's b, R = 0.1333 m), so
k_d = k_d,HB (R/R_HB)³ = 2.82e-4 and k_z = 5.50e-4 N s²/(m rad).

**Translational lift** (``aero.translational_lift``, off by default): per rotor T_i += k_h (v_i,x² + v_i,y²), the
thrust a rotor gains moving edgewise through the air (RotorPy's ``k_h``, rotorpy/vehicles/multirotor.py; for the
Hummingbird k_h = 3.39e-3 kg/m, +2.5 % of its hover thrust at 3 m/s, +6.9 % at 5 m/s). Scaled by blade-element
theory at fixed collective: C_T = (σa/2)(θ/3 (1 + 3μ²/2) − λ/2) gains (σaθ/4) μ², so ΔT = ρπR² (σaθ/4) V²,
independent of Ω, and k_h ∝ R² for geometrically similar rotors: k_h = k_h,HB (R/R_HB)² (``aero.k_h`` sets it).

**Ground effect** (Cheeseman & Bennett 1955): T/T_∞ = 1/(1 − (R/4z)²) with z the rotor hub's height above
the floor (z_E = 0, ``models/scene.xml``), clamped at z = R/2 (ratio 4/3; the formula diverges at z = R/4 and
is not valid below z/R ≈ 0.5). R = ``aero.rotor_radius`` (default the rotor description's 0.1333 m).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping

from qsim._tables import dotted
from qsim.rotor import ROTOR_RADIUS

__all__ = ["AeroSettings", "WindField", "TURBULENCE_FLOOR", "dryden_lengths", "dryden_sigma_ratio", "dryden_psd", "gust_profile", "ROTORPY_HB",
           "ground_effect_ratio", "FT"]

FT = 0.3048  # m per ft
# RotorPy's AscTec Hummingbird (rotorpy/vehicles/hummingbird_params.py): the source of k_d and k_z
ROTORPY_HB = {"k_eta": 5.57e-6, "k_d": 1.19e-4, "k_z": 2.32e-4, "k_h": 3.39e-3, "rotor_radius": 0.10, "mass": 0.5}
# bounds of the settings (physical sense for a 1.4 kg vehicle; beyond them the models do not hold)
MAX_WIND = 50.0  # m/s
MAX_SIGMA = 20.0  # m/s
MAX_MULTIPLIER = 100.0

_WIND_KEYS = ("speed", "gust.amplitude", "gust.direction", "gust.length", "gust.onset", "convection_speed")
_TURB_KEYS = ("intensity", "altitude", "sigma", "length", "w20")
TURBULENCE_FLOOR = 10.0 * FT  # the low-altitude form's lowest height (MIL-F-8785C Fig. 10-11: 10 < h < 1000 ft)
TURBULENCE_CEILING = 1000.0 * FT
_AERO_KEYS = ("rotor_drag", "axial_inflow", "translational_lift", "rotor_radius", "k_d", "k_z", "k_h")


def dryden_lengths(altitude_m: float) -> tuple[float, float, float]:
    """(L_u, L_v, L_w) [m] of MIL-F-8785C's low-altitude form at ``altitude_m``."""
    h = altitude_m / FT
    Lu = h / (0.177 + 0.000823 * h) ** 1.2
    return (Lu * FT, Lu * FT, h * FT)


def dryden_sigma_ratio(altitude_m: float) -> float:
    """σ_w/σ_u of the low-altitude form: (0.177 + 0.000823 h)^0.4, h in ft."""
    return (0.177 + 0.000823 * altitude_m / FT) ** 0.4


def dryden_psd(f_hz, sigma: float, L: float, V: float, longitudinal: bool):
    """The Dryden PSD one-sided per Hz (∫₀^∞ S df = σ²) a vehicle sees at convection speed V [m/s]."""
    import numpy as np

    Om = 2.0 * np.pi * np.asarray(f_hz, dtype=float) / V  # spatial frequency [rad/m]
    x = (L * Om) ** 2
    if longitudinal:
        phi = sigma**2 * (2.0 * L / np.pi) / (1.0 + x)
    else:
        phi = sigma**2 * (L / np.pi) * (1.0 + 3.0 * x) / (1.0 + x) ** 2
    return phi * 2.0 * np.pi / V  # Φ(ω) = Φ(Ω)/V per rad/s, × 2π per Hz


def gust_profile(t, amplitude: float, length: float, onset: float, V: float):
    """The 1 − cos gust magnitude at time(s) t: (A/2)(1 − cos(2π x/L)), x = V (t − onset) in [0, L]."""
    import numpy as np

    x = V * (np.asarray(t, dtype=float) - onset)
    inside = (x >= 0.0) & (x <= length)
    return np.where(inside, 0.5 * amplitude * (1.0 - np.cos(2.0 * np.pi * x / length)), 0.0)


def ground_effect_ratio(z: float, R: float) -> float:
    """Cheeseman–Bennett T/T_∞ = 1/(1 − (R/4z)²) at hub height z above the floor, z clamped at R/2."""
    ze = max(z, 0.5 * R)
    return 1.0 / (1.0 - (R / (4.0 * ze)) ** 2)


def _num(name: str, v: Any, lo: float, hi: float, lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"{name}: expected a number in {'(' if lo_open else '['}{lo:g}, {hi:g}], got {v!r}")
    v = float(v)
    if (v <= lo if lo_open else v < lo) or v > hi:
        raise ValueError(f"{name}: expected a number in {'(' if lo_open else '['}{lo:g}, {hi:g}], got {v!r}")
    return v


def _vec(name: str, v: Any, lo: float, hi: float) -> tuple[float, float, float]:
    if isinstance(v, (str, bytes)) or not hasattr(v, "__len__") or len(v) != 3:
        raise ValueError(f"{name}: expected 3 numbers, got {v!r}")
    return tuple(_num(f"{name}[{i}]", x, lo, hi) for i, x in enumerate(v))


def _multiplier(name: str, v: Any) -> float:
    if isinstance(v, bool):
        return 1.0 if v else 0.0
    return _num(name, v, 0.0, MAX_MULTIPLIER)


@dataclass(frozen=True)
class AeroSettings:
    """The validated aerodynamic options of one run (all off by default)."""

    wind_speed: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gust_amplitude: float = 0.0
    gust_direction: tuple[float, float, float] = (1.0, 0.0, 0.0)
    gust_length: float = 4.0
    gust_onset: float = 5.0
    convection_speed: float | None = None
    turbulence_sigma: tuple[float, float, float] = (0.0, 0.0, 0.0)
    turbulence_length: tuple[float, float, float] = dryden_lengths(3.048)  # h = 10 ft
    # None: h is the vehicle's height (held at the 10 ft floor); a number: the fixed-altitude form at that h [m]
    turbulence_altitude: float | None = None
    turbulence_intensity: float | None = None  # σ_u = σ_v [m/s] (turbulence.intensity)
    turbulence_w20: float | None = None  # W₂₀ [m/s] (turbulence.w20): σ_w = 0.1 W₂₀
    turbulence_length_set: bool = False  # turbulence.length given (the lengths do not follow h)
    rotor_drag: float = 0.0
    axial_inflow: float = 0.0
    translational_lift: float = 0.0
    rotor_radius: float = ROTOR_RADIUS  # the rotor description's R (qsim.rotor): 0.1333 m
    k_d: float | None = None  # per-rotor coefficients before the multipliers; None = RotorPy's scaled
    k_z: float | None = None
    k_h: float | None = None  # translational-lift coefficient [kg/m] before its multiplier; None = RotorPy's scaled
    ground_effect: bool = False

    @classmethod
    def from_tables(cls, wind: Mapping, turbulence: Mapping, aero: Mapping, ground_effect: Any) -> "AeroSettings":
        """From the scenario's tables; errors name the key (``wind.gust.length: expected ...``)."""
        kw: dict[str, Any] = {}
        for table, name, keys in ((wind, "wind", _WIND_KEYS), (turbulence, "turbulence", _TURB_KEYS),
                                  (aero, "aero", _AERO_KEYS)):
            if not isinstance(table, Mapping):
                raise ValueError(f"{name}: expected a table of {name} settings, got {table!r}")
            flat = dotted(table)
            for k in flat:
                if k not in keys:
                    raise ValueError(f"{name}: unknown key {k!r}; expected one of {', '.join(keys)}")
        w, t, a = dotted(wind), dotted(turbulence), dotted(aero)
        if "speed" in w:
            kw["wind_speed"] = _vec("wind.speed", w["speed"], -MAX_WIND, MAX_WIND)
        if "gust.amplitude" in w:
            kw["gust_amplitude"] = _num("wind.gust.amplitude", w["gust.amplitude"], -MAX_WIND, MAX_WIND)
        if "gust.direction" in w:
            d = _vec("wind.gust.direction", w["gust.direction"], -1e6, 1e6)
            n = math.sqrt(sum(x * x for x in d))
            if n == 0.0:
                raise ValueError(f"wind.gust.direction: expected a non-zero vector, got {w['gust.direction']!r}")
            kw["gust_direction"] = tuple(x / n for x in d)
        if "gust.length" in w:
            kw["gust_length"] = _num("wind.gust.length", w["gust.length"], 0.0, 1e4, lo_open=True)
        if "gust.onset" in w:
            kw["gust_onset"] = _num("wind.gust.onset", w["gust.onset"], 0.0, 1e6)
        if "convection_speed" in w and w["convection_speed"] is not None:
            kw["convection_speed"] = _num("wind.convection_speed", w["convection_speed"], 0.0, MAX_WIND, lo_open=True)
        if "altitude" in t:
            alt = kw["turbulence_altitude"] = _num("turbulence.altitude", t["altitude"], 0.0, 1000 * FT, lo_open=True)
        else:
            alt = TURBULENCE_FLOOR  # the values at the floor (the vehicle's height below it)
        if "length" in t:
            kw["turbulence_length"] = _vec("turbulence.length", t["length"], 1e-3, 1e4)
            kw["turbulence_length_set"] = True
            if min(kw["turbulence_length"]) <= 0:
                raise ValueError(f"turbulence.length: expected 3 positive lengths in m, got {t['length']!r}")
        else:
            kw["turbulence_length"] = dryden_lengths(alt)
        given = [k for k in ("sigma", "intensity", "w20") if k in t]
        if len(given) > 1:
            raise ValueError(f"turbulence.{given[0]}: expected one of turbulence.sigma, turbulence.intensity or "
                             f"turbulence.w20, got {' and '.join('turbulence.' + g for g in given)}")
        if "sigma" in t:
            kw["turbulence_sigma"] = _vec("turbulence.sigma", t["sigma"], 0.0, MAX_SIGMA)
        elif "intensity" in t:
            s = kw["turbulence_intensity"] = _num("turbulence.intensity", t["intensity"], 0.0, MAX_SIGMA)
            kw["turbulence_sigma"] = (s, s, s * dryden_sigma_ratio(alt))
        elif "w20" in t:
            w20 = kw["turbulence_w20"] = _num("turbulence.w20", t["w20"], 0.0, 10.0 * MAX_SIGMA)
            sw = 0.1 * w20
            su = sw / dryden_sigma_ratio(alt)
            kw["turbulence_sigma"] = (su, su, sw)
        if "rotor_drag" in a:
            kw["rotor_drag"] = _multiplier("aero.rotor_drag", a["rotor_drag"])
        if "axial_inflow" in a:
            kw["axial_inflow"] = _multiplier("aero.axial_inflow", a["axial_inflow"])
        if "translational_lift" in a:
            kw["translational_lift"] = _multiplier("aero.translational_lift", a["translational_lift"])
        if "rotor_radius" in a:
            kw["rotor_radius"] = _num("aero.rotor_radius", a["rotor_radius"], 0.0, 1.0, lo_open=True)
        for k in ("k_d", "k_z", "k_h"):
            if k in a:
                kw[k] = _num(f"aero.{k}", a[k], 0.0, 1.0)
        if not isinstance(ground_effect, bool):
            raise ValueError(f"ground_effect: expected true or false, got {ground_effect!r}")
        kw["ground_effect"] = ground_effect
        return cls(**kw)

    # ----------------------------------------------------------------------------------------------
    @property
    def has_wind(self) -> bool:
        return any(self.wind_speed) or self.gust_amplitude != 0.0 or any(self.turbulence_sigma)

    @property
    def has_turbulence(self) -> bool:
        return any(self.turbulence_sigma)

    @property
    def turbulence_follows_height(self) -> bool:
        """True when the turbulence's scales or intensities follow the vehicle's height (no fixed altitude)."""
        return (self.has_turbulence and self.turbulence_altitude is None
                and (not self.turbulence_length_set or self.turbulence_intensity is not None
                     or self.turbulence_w20 is not None))

    def turbulence_at(self, height_m: float) -> tuple[tuple, tuple]:
        """(σ_u, σ_v, σ_w) [m/s] and (L_u, L_v, L_w) [m] at the vehicle's height (the floor / ceiling applied;
        the fixed altitude's values when ``turbulence.altitude`` is set)."""
        if not self.turbulence_follows_height:
            return self.turbulence_sigma, self.turbulence_length
        if not height_m > TURBULENCE_FLOOR:  # also NaN
            return self.turbulence_sigma, self.turbulence_length  # the values the settings hold (at the floor)
        h = min(max(round(height_m, 2), TURBULENCE_FLOOR), TURBULENCE_CEILING)
        length = self.turbulence_length if self.turbulence_length_set else dryden_lengths(h)
        if self.turbulence_intensity is not None:
            s = self.turbulence_intensity
            sigma = (s, s, s * dryden_sigma_ratio(h))
        elif self.turbulence_w20 is not None:
            sw = 0.1 * self.turbulence_w20
            su = sw / dryden_sigma_ratio(h)
            sigma = (su, su, sw)
        else:
            sigma = self.turbulence_sigma
        return sigma, length

    @property
    def active(self) -> bool:
        """True when any effect is on (the plant then runs its aerodynamic force path)."""
        return (self.has_wind or self.rotor_drag != 0.0 or self.axial_inflow != 0.0 or self.ground_effect
                or self.translational_lift != 0.0)

    @property
    def V_c(self) -> float:
        """Convection speed of the frozen gust and turbulence fields [m/s]."""
        if self.convection_speed is not None:
            return self.convection_speed
        return max(math.sqrt(sum(x * x for x in self.wind_speed)), 1.0)

    def coefficients(self, b: float) -> tuple[float, float]:
        """(k_d, k_z) per rotor [N s²/(m rad)] after the multipliers, for thrust coefficient ``b``."""
        scale = b * ROTORPY_HB["rotor_radius"] / (ROTORPY_HB["k_eta"] * self.rotor_radius)
        kd = self.k_d if self.k_d is not None else ROTORPY_HB["k_d"] * scale
        kz = self.k_z if self.k_z is not None else ROTORPY_HB["k_z"] * scale
        return kd * self.rotor_drag, kz * self.axial_inflow

    def lift_coefficient(self) -> float:
        """k_h per rotor [kg/m] after its multiplier: k_h,HB (R/R_HB)² (blade-element scaling, module docstring)."""
        kh = self.k_h if self.k_h is not None else ROTORPY_HB["k_h"] * (self.rotor_radius / ROTORPY_HB["rotor_radius"]) ** 2
        return kh * self.translational_lift

    def describe(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


class WindField:
    """The wind at the vehicle, sample by sample at the physics step ``dt``: steady + gust + Dryden.

    :meth:`block` returns the next ``n`` samples (K_E, (n, 3)); :meth:`reset` starts over from the seed,
    so the same seed gives the same wind (gusts and turbulence) sample for sample.
    """

    def __init__(self, settings: AeroSettings, dt: float, seed: int = 0):
        import numpy as np

        self.s = settings
        self.dt = float(dt)
        self.seed = int(seed)
        self._steady = np.array(settings.wind_speed, dtype=float)
        # turbulence axes: u along the steady wind's horizontal direction (x_E without one), v across, w up
        wx, wy = settings.wind_speed[0], settings.wind_speed[1]
        h = math.hypot(wx, wy)
        cu, su = (wx / h, wy / h) if h > 0 else (1.0, 0.0)
        self._axes = np.array([[cu, -su, 0.0], [su, cu, 0.0], [0.0, 0.0, 1.0]])  # columns u, v, w in K_E
        self._filters = []
        self._scales = None  # (σ, L) the filters were made for
        self.follows_height = settings.turbulence_follows_height
        if settings.has_turbulence:
            self._make_filters(*settings.turbulence_at(TURBULENCE_FLOOR))
        self.reset()

    def _make_filters(self, sigma, length) -> None:
        if (sigma, length) != self._scales:
            self._scales = (sigma, length)
            self._filters = [_dryden_filter(sig, L, self.s.V_c, self.dt, longitudinal=(i == 0))
                             for i, (sig, L) in enumerate(zip(sigma, length))]

    def reset(self, height_m: float | None = None) -> None:
        """Start over from the seed; ``height_m``: the vehicle's height (the stationary start's scales when they
        follow it; default the floor)."""
        from qsim.sensors.suite import sensor_rng

        if self.follows_height:
            self._make_filters(*self.s.turbulence_at(TURBULENCE_FLOOR if height_m is None else height_m))
        self._rng = sensor_rng(self.seed, "wind")
        self._k = 0
        self._x = []
        for Ad, Ld, C, L0 in self._filters:  # a stationary start: x₀ ~ N(0, P∞)
            self._x.append(L0 @ self._rng.standard_normal(2))

    def block(self, n: int, height_m: float | None = None):
        """The next ``n`` wind samples (n, 3) [m/s] in K_E, at t = k·dt for the next k; ``height_m``: the vehicle's
        height for these samples (used when the turbulence follows it)."""
        import numpy as np

        from qsim.plant._aero_kernels import shaping_filter

        s = self.s
        if self.follows_height and height_m is not None:
            self._make_filters(*s.turbulence_at(height_m))
        t = (self._k + np.arange(n)) * self.dt
        out = np.empty((n, 3))
        out[:] = self._steady
        if s.gust_amplitude != 0.0:
            g = gust_profile(t, s.gust_amplitude, s.gust_length, s.gust_onset, s.V_c)
            out += g[:, None] * np.array(s.gust_direction)
        if self._filters:
            turb = np.empty((n, 3))
            # sample-major draws: the stream does not depend on how the samples are split into blocks
            noise = self._rng.standard_normal((n, 3, 2))
            col = np.empty(n)
            for i, (Ad, Ld, C, _) in enumerate(self._filters):
                shaping_filter(Ad, Ld, C, self._x[i], np.ascontiguousarray(noise[:, i, :]), col)
                turb[:, i] = col
            out += turb @ self._axes.T
        self._k += n
        return out


def _dryden_filter(sigma: float, L: float, V: float, dt: float, longitudinal: bool):
    """The Dryden shaping filter of one component as an exactly sampled linear system of 2 states (the
    first-order u filter uses the first). Returns (A_d, chol(Q_d), C, chol(P∞)).

    u: H(s) = σ √(2T) / (1 + T s); v, w: H(s) = σ √T (1 + √3 T s)/(1 + T s)², T = L/V, driven by unit white
    noise (two-sided intensity 1): the output variance is σ² and its spectrum the Dryden form."""
    import numpy as np

    T = L / V
    if longitudinal:  # ẋ = −x/T + n: a = e^{−dt/T}, Q_d = (T/2)(1 − a²), P∞ = T/2
        a = math.exp(-dt / T)
        Ad = np.array([[a, 0.0], [0.0, 0.0]])
        Ld = np.array([[math.sqrt(0.5 * T * (1.0 - a * a)), 0.0], [0.0, 0.0]])
        C = np.array([sigma * math.sqrt(2.0 * T) / T, 0.0])
        L0 = np.array([[math.sqrt(0.5 * T), 0.0], [0.0, 0.0]])
        return Ad, Ld, C, L0
    from scipy.linalg import expm, solve_continuous_lyapunov

    A = np.array([[0.0, 1.0], [-1.0 / T**2, -2.0 / T]])
    B = np.array([[0.0], [1.0]])
    k = sigma * math.sqrt(T)
    C = np.array([k / T**2, k * math.sqrt(3.0) / T])
    # Van Loan: exp([[−A, BBᵀ], [0, Aᵀ]] dt) gives A_d and Q_d = ∫₀^dt e^{Aτ} B Bᵀ e^{Aᵀτ} dτ exactly
    M = np.zeros((4, 4))
    M[:2, :2] = -A
    M[:2, 2:] = B @ B.T
    M[2:, 2:] = A.T
    E = expm(M * dt)
    Ad = E[2:, 2:].T
    Qd = Ad @ E[:2, 2:]
    Qd = 0.5 * (Qd + Qd.T)
    P0 = solve_continuous_lyapunov(A, -B @ B.T)  # the sampled process's stationary covariance is P∞
    return Ad, np.linalg.cholesky(Qd), C, np.linalg.cholesky(0.5 * (P0 + P0.T))

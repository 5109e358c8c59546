"""Cross-check rows of the aerodynamic options beyond eq. (10) (``qsim.plant.aero``): MuJoCo against closed forms.

* wind: the force under steady wind is K_t ⊙ R_tᵀ(w − ζ̇) in K_H (generalised accelerations at one state);
  the open-loop drift in a steady horizontal wind v(t) = w (1 − e^(−t/τ)), τ = m/K_t (and with rotor drag
  τ = m/(K_t + 4 k_d Ω_h));
* rotor drag / axial inflow: the force at given rotor speeds and airspeed against its closed form; the decay
  of a vertical velocity with axial inflow, τ = m/(K_t,z + 4 k_z Ω_h);
* translational lift: the thrust at an edgewise airspeed against Σ (b Ω_i² + k_h v_i,xy²); the gain it gives
  this vehicle and RotorPy's Hummingbird at 3 and 5 m/s (information);
* ground effect: the hover thrust ratio at two hub heights against Cheeseman–Bennett, and at the clamp;
* Dryden turbulence: the Welch PSD of a long sample against the Dryden spectrum inside a stated band, the
  sample variance against σ², and the same seed giving the same wind.
"""

from __future__ import annotations

import math

import numpy as np

from qsim.crosscheck_rows import row as _row
from qsim.params import QuadParams

__all__ = ["AERO_CHECKS"]


def _plant(p: QuadParams, dt: float, model=None, **aero):
    from qsim.plant.aero import AeroSettings
    from qsim.plant.mujoco_plant import MujocoPlant, SCENE_MODEL

    wind = {k[5:]: v for k, v in aero.items() if k.startswith("wind.")}
    tables = {"aero": {k[5:]: v for k, v in aero.items() if k.startswith("aero.")}}
    s = AeroSettings.from_tables(wind, {}, tables["aero"], bool(aero.get("ground_effect", False)))
    return MujocoPlant(p, dt, SCENE_MODEL if s.ground_effect else model, aero=s), s


def _R(rpy) -> np.ndarray:
    from qsim.kinematics import R_t

    return np.asarray(R_t(rpy))


def check_wind_force(p: QuadParams, dt: float, make_mj=None) -> list:
    v, r = p.vehicle, p.rotor
    w = np.array([3.0, -2.0, 1.0])
    vel = np.array([0.5, 0.3, -0.2])
    rows = []
    for rpy in ((0.0, 0.0, 0.0), (0.3, -0.2, 0.5)):
        mp, _ = _plant(p, dt, **{"wind.speed": list(w)})
        mp.reset(position=(0.0, 0.0, 1.0), rpy=rpy, velocity=vel)
        acc = mp.accelerations([p.hover_voltage] * 4)[0:3]
        R = _R(rpy)
        thrust = 4.0 * r.b * p.hover_speed**2
        F = R @ (np.array(v.Kt) * (R.T @ (w - vel))) + R @ np.array([0.0, 0.0, thrust]) - np.array([0, 0, v.m * v.g])
        closed = F / v.m
        dev = float(np.max(np.abs(acc - closed)))
        rows.append(_row("wind (body drag)", f"‖ζ̈‖ at w = (3, −2, 1), ζ̇ = (0.5, 0.3, −0.2) m/s, rpy = {rpy}: "
                         f"F = R K_t Rᵀ(w − ζ̇) + thrust − mg", float(np.linalg.norm(closed)), float(np.linalg.norm(acc)),
                         1e-9, "m/s²", "the same linear law evaluated twice; only round-off (~1e-15 m/s²) differs",
                         deviation=dev))
    return rows


def _drift(p: QuadParams, dt: float, w, T: float, **aero):
    mp, s = _plant(p, dt, **{"wind.speed": list(w)}, **aero)
    mp.reset(position=(0.0, 0.0, 1.0))
    for _ in range(int(round(T / 0.01))):
        mp.step([p.hover_voltage] * 4, 0.01)
    return mp.state.velocity_W, s


def check_wind_drift(p: QuadParams, dt: float, make_mj=None) -> list:
    v = p.vehicle
    w = np.array([2.0, 1.0, 0.0])
    rows = []
    for label, aero in (("body drag only", {}), ("with rotor drag", {"aero.rotor_drag": 1.0})):
        T = 5.0 if not aero else 3.0
        vT, s = _drift(p, dt, w, T, **aero)
        kd, _ = s.coefficients(p.rotor.b)
        K = np.array(v.Kt[:2]) + 4.0 * kd * p.hover_speed
        tau = v.m / K
        closed = w[:2] * (1.0 - np.exp(-T / tau))
        # semi-implicit Euler: v_k = w (1 − (1 − h/τ)^k) against w (1 − e^(−kh/τ)): error ≈ w e^(−T/τ) T h/(2τ²)
        euler = float(np.max(np.abs(w[:2]) * np.exp(-T / tau) * T * dt / (2.0 * tau**2)))
        dev = float(np.max(np.abs(vT[:2] - closed)))
        rows.append(_row("wind (body drag)" if not aero else "rotor drag",
                         f"open-loop drift in w = (2, 1, 0) m/s after {T:g} s, {label}: v = w(1 − e^(−t/τ)), "
                         f"τ = m/(K_t + 4k_dΩ_h) = {tau[0]:.3f} s", float(np.linalg.norm(closed)), float(np.linalg.norm(vT[:2])),
                         3.0 * euler + 1e-9, "m/s",
                         f"exact exponential vs semi-implicit Euler at h = {dt * 1e3:g} ms: error ≈ w e^(−T/τ) T h/(2τ²) = "
                         f"{euler:.1e} m/s (×3 margin)", deviation=dev))
    return rows


def check_rotor_drag_force(p: QuadParams, dt: float, make_mj=None) -> list:
    v, r = p.vehicle, p.rotor
    speeds = (400.0, 420.0, 450.0, 430.0)
    vel = np.array([1.5, -1.0, 0.4])
    w = np.array([-0.5, 0.5, 0.0])
    rates = (0.2, -0.1, 0.3)
    mp, s = _plant(p, dt, **{"wind.speed": list(w), "aero.rotor_drag": 1.0, "aero.axial_inflow": 1.0})
    kd, kz = s.coefficients(r.b)
    mp.reset(position=(0.0, 0.0, 1.0), velocity=vel, body_rates=rates, rotor_speeds=speeds)
    mp.forward()
    F_mj = mp.data.qfrc_applied[0:3].copy() + np.array([0.0, 0.0, 0.0])
    # closed form (level attitude, K_H = K_E): per rotor air-relative v_i = (ζ̇ − w) + ω × r_i
    from qsim.params import ROTOR_POSITIONS_UNIT

    va = vel - w
    om = np.array(rates)
    H = np.zeros(3)
    Tz = 0.0
    for i, o in enumerate(speeds):
        ri = v.l * np.array(ROTOR_POSITIONS_UNIT[i])
        vi = va + np.cross(om, ri)
        H += -kd * o * np.array([vi[0], vi[1], 0.0])
        Tz += r.b * o * o - kz * o * vi[2]
    F = -np.array(v.Kt) * va + H + np.array([0.0, 0.0, Tz])
    rows = [
        _row("rotor drag", "in-plane force Σ −k_d Ω_i v_i,xy − K_t(ζ̇ − w) at Ω = (400, 420, 450, 430) rad/s, "
             "ζ̇ − w = (2, −1.5, 0.4) m/s, ω = (0.2, −0.1, 0.3) rad/s", float(np.linalg.norm(F[:2])),
             float(np.linalg.norm(F_mj[:2])), 1e-9, "N", "the closed form against the compiled force code: round-off only",
             deviation=float(np.max(np.abs(F_mj[:2] - F[:2])))),
        _row("axial inflow", "thrust Σ (b Ω_i² − k_z Ω_i v_i,z) − K_t,z v_z at the same state (climb 0.4 m/s)",
             float(F[2]), float(F_mj[2]), 1e-9, "N", "the closed form against the compiled force code: round-off only"),
    ]
    # the decay of a climb rate: m v̇_z = −(K_t,z + 4 k_z Ω_h) v_z at the hover voltage
    mp, s = _plant(p, dt, **{"aero.axial_inflow": 1.0})
    v0, T = 1.0, 2.0
    mp.reset(position=(0.0, 0.0, 1.0), velocity=(0.0, 0.0, v0))
    for _ in range(int(round(T / 0.01))):
        mp.step([p.hover_voltage] * 4, 0.01)
    vT = float(mp.state.velocity_W[2])
    tau = v.m / (v.Kt[2] + 4.0 * kz * p.hover_speed)
    fit = -T / math.log(vT / v0)
    rows.append(_row("axial inflow", f"climb-rate decay time m/(K_t,z + 4 k_z Ω_h) = {tau:.4f} s (fit, relative)",
                     tau, fit, 2e-3, "s", f"exact exponential; semi-implicit Euler biases the fit by h/(2τ) = "
                     f"{dt / 2 / tau:.1e} relative (×4 margin)", deviation=abs(fit - tau) / tau))
    return rows


def check_translational_lift(p: QuadParams, dt: float, make_mj=None) -> list:
    from qsim.plant.aero import ROTORPY_HB

    v, r = p.vehicle, p.rotor
    vel = np.array([3.0, -4.0, 0.0])  # 5 m/s edgewise, level, no wind, no body rates: v_i = ζ̇ for every rotor
    speeds = (430.0, 440.0, 450.0, 445.0)
    mp, s = _plant(p, dt, **{"aero.translational_lift": 1.0})
    kh = s.lift_coefficient()
    mp.reset(position=(0.0, 0.0, 1.0), velocity=vel, rotor_speeds=speeds)
    mp.forward()
    Fz_mj = float(mp.data.qfrc_applied[2])
    V2 = float(vel[0] ** 2 + vel[1] ** 2)
    Fz = sum(r.b * o * o + kh * V2 for o in speeds)  # body drag: K_t,z v_z = 0
    Th = v.m * v.g / 4.0
    Th_hb = ROTORPY_HB["mass"] * 9.81 / 4.0
    gains = ", ".join(f"{V:g} m/s +{100 * kh * V * V / Th:.2f} % (Hummingbird +{100 * ROTORPY_HB['k_h'] * V * V / Th_hb:.2f} %)"
                      for V in (3.0, 5.0))
    return [
        _row("translational lift", f"thrust Σ (b Ω_i² + k_h (v_x² + v_y²)) at 5 m/s edgewise, Ω = (430, 440, 450, 445) "
             f"rad/s, k_h = {kh:.3e} kg/m = k_h,HB (R/R_HB)²", Fz, Fz_mj, 1e-9, "N",
             "the closed form against the compiled force code: round-off only", deviation=abs(Fz_mj - Fz)),
        _row("translational lift", f"hover-thrust gain 4 k_h V² / (m g): {gains} (reported)", 0.0,
             100 * kh * 25.0 / Th, None, "%", "information: RotorPy's k_h (rotorpy/vehicles/hummingbird_params.py)"),
    ]


def check_ground_effect(p: QuadParams, dt: float, make_mj=None) -> list:
    from qsim.plant.aero import ground_effect_ratio

    v = p.vehicle
    rows = []
    for z in (0.15, 0.30, 0.04):
        mp, s = _plant(p, dt, ground_effect=True)
        mp.reset(position=(0.0, 0.0, z))
        az = float(mp.accelerations([p.hover_voltage] * 4)[2])
        ratio = 1.0 + az / v.g  # hover thrust is m g out of ground effect
        R = s.rotor_radius
        closed = 1.0 / (1.0 - (R / (4.0 * max(z, R / 2))) ** 2)
        assert abs(closed - ground_effect_ratio(z, R)) < 1e-15
        what = "clamped at z = R/2 (4/3)" if z < R / 2 else "1/(1 − (R/4z)²)"
        rows.append(_row("ground effect", f"hover thrust ratio T/T_∞ at hub height {z:g} m, R = {R:g} m: {what}",
                         closed, ratio, 1e-9, "", "qacc_z = g (T/T_∞ − 1) at Ω_h, level; round-off only"))
    return rows


def _welch_bands(x, fs, S_model, f_lo, f_hi, nperseg):
    """Welch PSD of x against S_model over log-spaced bands of [f_lo, f_hi]: (max |band mean ratio − 1|,
    the band tolerance, the number of bands)."""
    from scipy.signal import welch

    f, S = welch(x, fs=fs, window="hann", nperseg=nperseg, noverlap=nperseg // 2, detrend=False)
    K = 2 * len(x) // nperseg - 1  # segments
    edges = np.geomspace(f_lo, f_hi, 9)
    worst, tol_max = 0.0, 0.0
    for a, b in zip(edges[:-1], edges[1:]):
        sel = (f >= a) & (f < b)
        n = int(sel.sum())
        ratio = S[sel] / S_model(f[sel])
        # per bin S_hat/S ~ χ²_ν/ν with ν ≈ 2 K × 0.9 (Hann, 50 % overlap: Welch 1967); adjacent Hann bins are
        # correlated (equivalent noise bandwidth 1.5 bins), so a band of n bins holds about n/1.5 independent
        nu = 2.0 * K * 0.9
        sigma = math.sqrt(2.0 / nu) / math.sqrt(max(1.0, n / 1.5))
        tol = 4.5 * sigma + 0.01  # 4.5 σ: ~7e-6 per band two-sided; 1 %: aliasing and window leakage bias
        worst = max(worst, abs(float(np.mean(ratio)) - 1.0) / tol)
        tol_max = max(tol_max, tol)
    return worst, tol_max


def check_dryden(p: QuadParams, dt: float, make_mj=None) -> list:
    from qsim.plant.aero import AeroSettings, WindField, dryden_psd

    sigma, length, V = (1.0, 0.8, 0.5), (5.0, 5.0, 2.0), 5.0
    s = AeroSettings.from_tables({"convection_speed": V}, {"sigma": list(sigma), "length": list(length)}, {}, False)
    h = 0.01  # the exact discretisation holds at any step; 10 ms keeps the 2^20-sample record cheap
    N = 2**20
    W = WindField(s, h, seed=12345).block(N)
    rows = []
    nperseg = 4096
    for i, comp in enumerate("uvw"):
        worst, tol = _welch_bands(W[:, i], 1.0 / h, lambda f: dryden_psd(f, sigma[i], length[i], V, i == 0),
                                  0.05, 5.0, nperseg)
        rows.append(_row("Dryden turbulence", f"Welch PSD of {comp} ({N} samples at {h * 1e3:g} ms, σ = {sigma[i]}, "
                         f"L = {length[i]} m, V = {V} m/s) / Dryden Φ, 8 bands in 0.05–5 Hz: worst |mean − 1| / band tol",
                         0.0, worst, 1.0, "", f"χ² band of the Welch mean over each band at 4.5 σ plus 1 % "
                         f"for aliasing and leakage (widest band tolerance {tol:.3f})", deviation=worst))
        var = float(np.var(W[:, i]))
        # Var(ŝ²)/σ⁴ ≈ (2/T_rec) ∫ρ(τ)² dτ = ∫₀^∞ S(f)² df / (σ⁴ T_rec) (Parseval, one-sided S per Hz)
        f = np.geomspace(1e-5, 1e3, 20001)
        S2 = dryden_psd(f, sigma[i], length[i], V, i == 0) ** 2
        rel_sd = math.sqrt(float(np.sum(0.5 * (S2[1:] + S2[:-1]) * np.diff(f))) / (sigma[i] ** 4 * N * h))
        rows.append(_row("Dryden turbulence", f"sample variance of {comp} / σ² over {N * h:.0f} s",
                         1.0, var / sigma[i] ** 2, 4.5 * rel_sd, "", f"std of a sample variance = "
                         f"√(∫S² df / (σ⁴ T_rec)) = {rel_sd:.4f} (Parseval on the Dryden S); 4.5 σ"))
    a = WindField(s, h, seed=7).block(5000)
    b = WindField(s, h, seed=7).block(5000)
    c = WindField(s, h, seed=8).block(5000)
    wf = WindField(s, h, seed=7)
    parts = np.concatenate([wf.block(1234), wf.block(3766)])
    dev = float(max(np.max(np.abs(a - b)), np.max(np.abs(a - parts))))
    rows.append(_row("Dryden turbulence", "same seed → same wind (and in any block split): max |w₁ − w₂|",
                     0.0, dev, 0.0, "m/s", "one seeded generator: the sequence must repeat bit for bit"))
    rows.append(_row("Dryden turbulence", "another seed → another wind: min over components of max |w₇ − w₈| "
                     "(reported)", 0.0, float(np.min(np.max(np.abs(a - c), axis=0))), None, "m/s", "information"))
    return rows


AERO_CHECKS = {
    "wind_force": check_wind_force,
    "wind_drift": check_wind_drift,
    "rotor_drag": check_rotor_drag_force,
    "translational_lift": check_translational_lift,
    "ground_effect": check_ground_effect,
    "dryden": check_dryden,
}

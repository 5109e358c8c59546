"""Analytic model vs MuJoCo, effect by effect.

Each check isolates one effect, runs the analytic model (or its closed form) and the MuJoCo plant
from the same state under the same inputs, and returns :class:`Row` objects. Every tolerance
carries its physical reason. Effects that MuJoCo's multibody rotors have and eq. (10) lacks
(docs/equations.md §0.4) get rows of their own that compare the measured size with the predicted size;
their size never widens another row's tolerance.

Used by ``qsim crosscheck`` and by ``tests/integration/test_crosscheck.py``.
"""

from __future__ import annotations

import math
from dataclasses import asdict
from typing import Callable

import mujoco
import numpy as np

from qsim.crosscheck_aero import AERO_CHECKS
from qsim.crosscheck_rows import Row
from qsim.crosscheck_rows import rel as _rel
from qsim.crosscheck_rows import row as _row
from qsim.params import SPIN, QuadParams
from qsim.plant.analytic import AnalyticPlant, full_dynamics, rotor_forces
from qsim.plant.mujoco_plant import MujocoPlant

__all__ = ["Row", "CHECKS", "run_crosscheck", "format_table", "rows_to_json"]


# --------------------------------------------------------------------------------------------------
# helpers


def _instantaneous(p: QuadParams, rotor_speeds, body_rates=(0.0, 0.0, 0.0), make_mj=MujocoPlant):
    """Body-rate and rotor accelerations at t = 0 from MuJoCo (qacc after mj_forward) and from the
    analytic model with and without the rotor couplings. Level attitude, so ω̇ = η̈."""
    volts = [p.equilibrium_voltage(o) for o in rotor_speeds]
    mp = make_mj(p, 1e-3)
    mp.reset(position=(0.0, 0.0, 1.0), body_rates=body_rates, rotor_speeds=rotor_speeds)
    mj = mp.accelerations(volts)[3:10]
    x = np.zeros(16)
    x[2] = 1.0
    x[9:12] = body_rates
    x[12:16] = rotor_speeds
    an10 = full_dynamics(x, volts, p)
    anc = full_dynamics(x, volts, p, rotor_coupling=True)
    return mj, np.r_[an10[9:12], an10[12:16]], np.r_[anc[9:12], anc[12:16]]


def _fit_tau(v0: float, vT: float, T: float) -> float:
    return -T / math.log(vT / v0)


# --------------------------------------------------------------------------------------------------
# checks


def check_hover(p: QuadParams, dt: float, make_mj=MujocoPlant) -> list[Row]:
    T = 5.0
    rows = []
    uh = p.hover_voltage
    drift, speed = {}, {}
    for name, plant in (("analytic", AnalyticPlant(p, dt)), ("mujoco", make_mj(p, dt))):
        plant.reset(position=(0.0, 0.0, 1.0))
        for _ in range(int(round(T / 0.01))):
            plant.step([uh] * 4, 0.01)
        s = plant.state
        drift[name] = float(np.linalg.norm(s.position_W - (0.0, 0.0, 1.0)))
        speed[name] = float(np.max(np.abs(s.rotor_speeds - p.hover_speed)))
    rows.append(_row("hover", f"position drift after {T:g} s at u_h = {uh:.4f} V", drift["analytic"], drift["mujoco"],
                     1e-6, "m", "Ω_h and u_h are an exact equilibrium of (8), (14): only round-off may move the vehicle",
                     deviation=max(drift.values())))
    rows.append(_row("hover", f"max |Ω_i − Ω_h| after {T:g} s (Ω_h = {p.hover_speed:.3f} rad/s)", speed["analytic"],
                     speed["mujoco"], 1e-6, "rad/s", "u_h is the exact equilibrium voltage of eq. (14)",
                     deviation=max(speed.values())))
    return rows


def motor_step_closed_form(p: QuadParams, omega0: float, u: float, t) -> np.ndarray:
    """Closed-form solution of eq. (14), Ω̇ = −k₂Ω² − k₁Ω − k₀ + k_u u, a Riccati equation with
    constant coefficients: Ω = r₁ + (r₁ − r₂)/(C e^{k₂(r₁−r₂)t} − 1) with r₁ > r₂ the roots."""
    r = p.rotor
    k2, k1, c0 = r.k_omega2, r.k_omega1, r.k_omega0 - r.k_u * u
    t = np.asarray(t, dtype=float)
    if k2 == 0.0:
        om_inf = -c0 / k1
        return om_inf + (omega0 - om_inf) * np.exp(-k1 * t)
    disc = math.sqrt(k1 * k1 - 4.0 * k2 * c0)
    r1, r2 = (-k1 + disc) / (2 * k2), (-k1 - disc) / (2 * k2)
    C = (omega0 - r2) / (omega0 - r1)
    return r1 + (r1 - r2) / (C * np.exp(k2 * (r1 - r2) * t) - 1.0)


def check_motor_step(p: QuadParams, dt: float, make_mj=MujocoPlant) -> list[Row]:
    du, T = 1.0, 1.0
    u = p.hover_voltage + du
    n = int(round(T / 0.01))
    t = 0.01 * np.arange(1, n + 1)
    exact = motor_step_closed_form(p, p.hover_speed, u, t)
    err = {}
    for name, plant in (("analytic", AnalyticPlant(p, dt)), ("mujoco", make_mj(p, dt))):
        plant.reset(position=(0.0, 0.0, 1.0))
        om = []
        for _ in range(n):
            plant.step([u] * 4, 0.01)
            om.append(plant.state.rotor_speeds)
        err[name] = float(np.max(np.abs(np.array(om) - exact[:, None])))
    lam = p.rotor.k_omega1 + 2 * p.rotor.k_omega2 * p.hover_speed
    jump = float(exact[-1] - p.hover_speed)
    euler = lam * dt / 2.0 * math.exp(-1.0) * abs(jump)
    return [
        _row("motor step", f"max |Ω − Ω_exact(14)|, +{du:g} V step on all rotors, {T:g} s (ΔΩ = {jump:.2f} rad/s)",
             err["analytic"], err["mujoco"], max(2.0 * euler, 1e-6), "rad/s",
             f"explicit Euler at h = {dt * 1e3:g} ms on the motor pole {lam:.2f}/s: error ≈ (λh/2)ΔΩ/e = {euler:.3f} rad/s",
             deviation=max(err.values())),
    ]


def check_translational_drag(p: QuadParams, dt: float, make_mj=MujocoPlant) -> list[Row]:
    v0 = np.array([1.0, -0.8, 0.5])
    T = 3.0
    fits = {}
    for name, plant in (("analytic", AnalyticPlant(p, dt)), ("mujoco", make_mj(p, dt))):
        plant.reset(position=(0.0, 0.0, 1.0), velocity=v0)
        for _ in range(int(round(T / 0.01))):
            plant.step([p.hover_voltage] * 4, 0.01)
        vT = plant.state.velocity_W
        fits[name] = [_fit_tau(v0[i], vT[i], T) for i in range(3)]
    rows = []
    for i, ax in enumerate("xyz"):
        tau = p.vehicle.m / p.vehicle.Kt[i]
        rel = max(_rel(tau, fits["analytic"][i]), _rel(tau, fits["mujoco"][i]))
        rows.append(_row("translational drag", f"time constant m/K_t,{ax} = {tau:.3f} s (fit, relative deviation)",
                         fits["analytic"][i], fits["mujoco"][i], 1e-3, "s",
                         f"F_a = −K_t v decays v exactly as e^(−t K/m); Euler biases a fit by −h/2 = {dt / 2 / tau:.1e} relative",
                         deviation=rel))
    return rows


def check_rotational_drag(p: QuadParams, dt: float, make_mj=MujocoPlant) -> list[Row]:
    T = 0.3
    rows = []
    I = p.inertia
    for i, ax in enumerate("pqr"):
        w0 = [0.0, 0.0, 0.0]
        w0[i] = 1.0
        fits = {}
        for name, plant in (
            ("analytic", AnalyticPlant(p, dt)),
            ("coupled", AnalyticPlant(p, dt, rotor_coupling=True)),
            ("mujoco", make_mj(p, dt)),
        ):
            plant.reset(position=(0.0, 0.0, 1.0), body_rates=w0)
            for _ in range(int(round(T / 0.01))):
                plant.step([p.hover_voltage] * 4, 0.01)
            fits[name] = _fit_tau(1.0, float(plant.state.omega_B[i]), T)
        tau = I[i] / p.vehicle.Kr[i]
        reason = f"T_a = −K_r ω alone acts on this axis; Euler biases the fit by −h/2 = {dt / 2 / tau:.1%} relative"
        if ax != "r":
            rows.append(_row("rotational drag", f"time constant I/K_r about {ax} = {tau:.4f} s (fit, relative deviation)",
                             fits["analytic"], fits["mujoco"], 2.0 * dt / 2 / tau, "s", reason,
                             deviation=max(_rel(tau, fits["analytic"]), _rel(tau, fits["mujoco"]))))
        else:
            # About z the decaying yaw rate changes the rotors' relative speeds (Ω̇_i = (14) − s_i ṙ), which
            # eq. (10) lacks: MuJoCo is compared with the model that has the coupling, and the coupling's
            # size is reported in its own row.
            rows.append(_row("rotational drag", "yaw-rate decay time (fit, rel.), eq. (10) + rotor coupling vs MuJoCo",
                             fits["coupled"], fits["mujoco"], 2.0 * dt / 2 / tau, "s", reason,
                             deviation=_rel(fits["coupled"], fits["mujoco"])))
            rows.append(_row("rotor coupling (not in (10))",
                             f"yaw-rate decay time, excess of eq. (10)'s I_z/K_r,z = {tau:.4f} s over MuJoCo (rel.)",
                             _rel(fits["coupled"], fits["analytic"]), _rel(fits["mujoco"], fits["analytic"]),
                             2.0 * dt / 2 / tau, "1",
                             "measured size must equal the modelled size: the rotors' relative speed follows the "
                             "frame's yaw (Ω̇_i = (14) − s_i ṙ), which shifts their drag torques"))
    return rows


def check_gyroscopic(p: QuadParams, dt: float, make_mj=MujocoPlant) -> list[Row]:
    oh = p.hover_speed
    delta = 20.0
    omega = [oh + delta, oh - delta, oh + delta, oh - delta]  # equal per spin pair: Ω_r ≠ 0
    omega_r = omega[1] + omega[3] - omega[0] - omega[2]
    Ir = p.rotor.Ir
    rows = []
    for rate_axis, acc_axis, sign in ((0, 1, -1.0), (1, 0, 1.0)):
        w0 = [0.0, 0.0, 0.0]
        w0[rate_axis] = 1.0
        mj, an10, _ = _instantaneous(p, omega, body_rates=w0, make_mj=make_mj)
        # T_g = I_r Ω_r (q, −p, 0) (E6, physical sign): q̇ = −I_r Ω_r p / I_y, ṗ = I_r Ω_r q / I_x
        closed = sign * Ir * omega_r / p.inertia[acc_axis]
        rows.append(_row("gyroscopic",
                         f"{'qp'[acc_axis == 0]}̇ from {'pq'[rate_axis]} = 1 rad/s, Ω_r = {omega_r:.0f} rad/s "
                         f"(I_rΩ_r/I = {closed:+.4f}; printed (9) gives {-closed:+.4f})",
                         an10[acc_axis], mj[acc_axis], 1e-9 * max(1.0, abs(closed)), "rad/s²",
                         "−ω × h of spinning axisymmetric rotors is exact in a multibody model; same composite inertia"))
    # The same effect integrated over a short window, so the sign and size also hold in motion.
    T = 0.05
    res = {}
    # T₃ ≠ 0 here, so the yaw rate grows and the rotor coupling matters: compare with (10) + coupling.
    # q is a small difference of gyroscopic push and K_r damping, so Euler's O(h) error is a visible 1.2 %
    # of it at 1 ms; Richardson extrapolation of MuJoCo at h and h/2 removes the first-order term.
    T = 0.05
    volts = [p.equilibrium_voltage(o) for o in omega]
    res = {}
    for name, plant in (
        ("analytic", AnalyticPlant(p, dt, rotor_coupling=True)),
        ("h", make_mj(p, dt)),
        ("h/2", make_mj(p, dt / 2)),
    ):
        plant.reset(position=(0.0, 0.0, 1.0), body_rates=(1.0, 0.0, 0.0), rotor_speeds=omega)
        for _ in range(int(round(T / 0.01))):
            plant.step(volts, 0.01)
        res[name] = float(plant.state.omega_B[1])
    extrapolated = 2.0 * res["h/2"] - res["h"]
    rows.append(_row("gyroscopic", f"pitch rate q after {T * 1e3:g} ms from p = 1 rad/s, (10) + coupling vs MuJoCo "
                     f"Richardson (h, h/2; raw h: {res['h']:.6f})",
                     res["analytic"], extrapolated, 1e-3 * abs(res["analytic"]), "rad/s",
                     "in motion the sign and size hold too; the residual after extrapolation is O(h²)"))
    return rows


def check_rotor_torques(p: QuadParams, dt: float, make_mj=MujocoPlant) -> list[Row]:
    oh = p.hover_speed
    rows = []
    I = p.inertia
    for axis, omega, label in (
        (0, [oh, oh - 15.0, oh, oh + 15.0], "roll T₁ = lb(Ω₄² − Ω₂²)"),
        (1, [oh - 15.0, oh, oh + 15.0, oh], "pitch T₂ = lb(Ω₃² − Ω₁²)"),
    ):
        mj, an10, _ = _instantaneous(p, omega, make_mj=make_mj)
        closed = rotor_forces(omega, p)[axis] / I[axis]
        rows.append(_row("rotor torques (8)", f"{'pq'[axis]}̇ from {label} = {closed:+.4f} rad/s²", an10[axis], mj[axis],
                         1e-9 * abs(closed), "rad/s²", "thrust moments r_i × f_i e₃ are applied exactly; same inertia"))
    omega = [oh + 15.0, oh - 15.0, oh + 15.0, oh - 15.0]
    mj, an10, anc = _instantaneous(p, omega, make_mj=make_mj)
    T3 = rotor_forces(omega, p)[2]
    Ir, Iz = p.rotor.Ir, p.vehicle.Iz
    rows.append(_row("rotor torques (8)", f"ṙ from yaw T₃ = {T3:+.5f} N m through the rotor joints, (10) + rotor coupling",
                     anc[2], mj[2], 1e-9 * abs(anc[2]), "rad/s²",
                     "drag on the rotors reaches the frame through the motor torque in the joint (§0.3)"))
    predicted = 4 * Ir / (Iz - 4 * Ir)
    rows.append(_row("rotor coupling (not in (10))",
                     f"yaw accel. excess over eq. (10)'s T₃/I_z (rel.; predicted 4I_r/(I_z − 4I_r) = {predicted:.4%})",
                     predicted, _rel(an10[2], mj[2]), 1e-9, "1",
                     "yaw reaction to rotor acceleration, −I_r Σ s_i Ω̇_i, with Ω̇_i = −s_i ṙ at equilibrium voltage"))
    rows.append(_row("rotor coupling (not in (10))", "rotor relative acceleration |Ω̇_i| from the frame's yaw (eq. (14) gives 0)",
                     float(np.max(np.abs(anc[3:]))), float(np.max(np.abs(mj[3:]))), 1e-9 * max(1.0, abs(anc[3])), "rad/s²",
                     "the hinge speed is relative to the frame: Ω̇_i = (14) − s_i ṙ"))
    return rows


FREE_FLIGHT_INIT = dict(
    position=(0.5, -0.3, 1.0),
    rpy=(0.1, -0.05, 0.3),
    velocity=(0.4, -0.2, 0.1),
    body_rates=(0.2, -0.1, 0.15),
    rotor_speeds_offset=(5.0, -3.0, 2.0, -4.0),
)


def free_flight_voltages(p: QuadParams, t: float) -> list[float]:
    """Time-varying test voltages: u_h + 0.3 V sinusoids at 0.7, 1.1, 1.3, 0.9 Hz."""
    f = (0.7, 1.1, 1.3, 0.9)
    return [p.hover_voltage + 0.3 * math.sin(2.0 * math.pi * f[i] * t + i) for i in range(4)]


def free_flight(plant, p: QuadParams, T: float = 3.0, period: float = 0.01) -> np.ndarray:
    """Open-loop flight; returns (N, 10) samples of position, rpy, rotor speeds every ``period``."""
    init = dict(FREE_FLIGHT_INIT)
    off = init.pop("rotor_speeds_offset")
    plant.reset(**init, rotor_speeds=[p.hover_speed + o for o in off])
    out = []
    for k in range(int(round(T / period))):
        plant.step(free_flight_voltages(p, k * period), period)
        s = plant.state
        out.append(np.r_[s.position_W, s.rpy, s.rotor_speeds])
    return np.array(out)


def _devs(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float]:
    return (
        float(np.max(np.linalg.norm(a[:, 0:3] - b[:, 0:3], axis=1))),
        float(np.max(np.abs(a[:, 3:6] - b[:, 3:6]))),
        float(np.max(np.abs(a[:, 6:10] - b[:, 6:10]))),
    )


def check_free_flight(p: QuadParams, dt: float, make_mj=MujocoPlant) -> list[Row]:
    T = 3.0
    coupled = free_flight(AnalyticPlant(p, dt, rotor_coupling=True), p, T)
    paper10 = free_flight(AnalyticPlant(p, dt), p, T)
    simplified = free_flight(AnalyticPlant(p, dt, model="simplified"), p, T)
    mj = free_flight(make_mj(p, dt), p, T)
    mj_half = free_flight(make_mj(p, dt / 2), p, T)
    d_mj = _devs(coupled, mj)
    d_half = _devs(coupled, mj_half)
    d_10 = _devs(paper10, mj)
    d_eff = _devs(paper10, coupled)
    d_simp = _devs(simplified, mj)
    rows = []
    eul = "MuJoCo's Euler step is first order (next row): O(h) truncation over 3 s of open-loop flight"
    for i, (q, unit, tol) in enumerate((("position", "m", 0.01), ("attitude", "rad", 1e-3), ("rotor speed", "rad/s", 0.03))):
        rows.append(_row("free flight 3 s", f"max {q} deviation, (10) + rotor coupling vs MuJoCo (h = {dt * 1e3:g} ms)",
                         0.0, d_mj[i], tol, unit, eul, deviation=d_mj[i]))
    ratio = d_mj[0] / d_half[0]
    rows.append(_row("free flight 3 s", f"position deviation ratio h = {dt * 1e3:g} ms / {dt * 5e2:g} ms",
                     2.0, ratio, 0.2, "1", "a first-order integrator halves its error with the step: the deviation is "
                     "truncation, not a model difference"))
    for i, (q, unit) in enumerate((("position", "m"), ("attitude", "rad"), ("rotor speed", "rad/s"))):
        rows.append(_row("rotor coupling (not in (10))", f"free flight: max {q} deviation of eq. (10) as printed from MuJoCo",
                         d_eff[i], d_10[i], d_mj[i] + 1e-9, unit,
                         "measured size (MuJoCo − (10)) must equal the modelled size ((10)+coupling − (10)) within "
                         "the Euler truncation of the row above",
                         deviation=abs(d_10[i] - d_eff[i])))
    for i, (q, unit) in enumerate((("position", "m"), ("attitude", "rad"), ("rotor speed", "rad/s"))):
        rows.append(_row("simplified model (12)", f"free flight: max {q} deviation from MuJoCo (open loop, no K_r)",
                         0.0, d_simp[i], None, unit, "reported: (12) drops K_t, K_r and R_r, so open loop it drifts away",
                         deviation=d_simp[i]))
    return rows


CHECKS: dict[str, Callable[..., list[Row]]] = {
    "hover": check_hover,
    "motor_step": check_motor_step,
    "translational_drag": check_translational_drag,
    "rotational_drag": check_rotational_drag,
    "gyroscopic": check_gyroscopic,
    "rotor_torques": check_rotor_torques,
    "free_flight": check_free_flight,
    "rotor_imbalance": lambda p, dt, make_mj=MujocoPlant: _imbalance_rows(p, dt, make_mj),
}
CHECKS.update(AERO_CHECKS)  # the aerodynamic options beyond eq. (10) against their closed forms


def _imbalance_rows(p: QuadParams, dt: float, make_mj) -> list[Row]:
    from qsim.faults.vibration import check_rotor_imbalance  # the vibration of faults.imbalance (issue 17)

    return check_rotor_imbalance(p, dt, make_mj)


def run_crosscheck(params: QuadParams | None = None, dt: float = 1e-3, only: list[str] | None = None,
                   model_path=None) -> list[Row]:
    """Run the checks (all, or those named in ``only``) and return their rows. ``model_path``: an
    alternative MJCF for the MuJoCo side (it must carry the names of ``models/quadrotor.xml``)."""
    p = params if params is not None else QuadParams()
    MujocoPlant(p, dt, model_path)  # fail early, before any check runs, on a bad model file

    def make_mj(p_, dt_):
        return MujocoPlant(p_, dt_, model_path)

    rows: list[Row] = []
    for name, fn in CHECKS.items():
        if only and name not in only:
            continue
        rows.extend(fn(p, dt, make_mj))
    return rows


def _fmt(x: float) -> str:
    if x == 0.0:
        return "0"
    if abs(x) >= 1e4 or abs(x) < 1e-3:
        return f"{x:.3e}"
    return f"{x:.5g}"


def format_table(rows: list[Row]) -> str:
    head = ("effect", "quantity", "analytic", "MuJoCo", "deviation", "tolerance", "pass")
    body = []
    for r in rows:
        ok = {True: "PASS", False: "FAIL", None: "info"}[r.passed]
        tol = "—" if r.tolerance is None else _fmt(r.tolerance)
        body.append((r.effect, f"{r.quantity} [{r.unit}]", _fmt(r.analytic), _fmt(r.mujoco), _fmt(r.deviation), tol, ok))
    widths = [max(len(h), *(len(b[i]) for b in body)) for i, h in enumerate(head)]
    widths[1] = min(widths[1], 100)
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths)), "  ".join("-" * w for w in widths)]
    for b in body:
        lines.append("  ".join(c.ljust(w) for c, w in zip(b, widths)))
    return "\n".join(lines)


def rows_to_json(rows: list[Row]) -> list[dict]:
    return [dict(asdict(r), passed=r.passed) for r in rows]

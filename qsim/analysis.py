"""Linearise the whole sampled-data loop on the physics: the discrete closed-loop matrix over one control period.

:func:`linearize` builds, for a scenario, the matrix A of x_{k+1} = F(x_k) about the hover trim at the first
waypoint, where x is the loop's state at the start of a control period:

* the plant's physical state, set and read through the plant protocol (``reset(position, rpy, velocity,
  body_rates, rotor_speeds)`` and ``state``): ζ (3), η (3), ζ̇ (3), ω_B (3), Ω (4). With MuJoCo this is
  MuJoCo's own integration of the rotor bodies, drag, reaction torque and gyroscopic effects, stepped as a run
  steps it (its semi-implicit Euler steps at ``physics_dt``, the zero-order hold of the command over the
  period); with the analytic plant its RK4 of eq. (10);
* the controller's state between samples: what it declares (``get_state()`` / ``set_state(v)``), else the
  ``omega_d_prev`` it declares (Ω_d of the previous sample, which the paper's rotor law differentiates), else
  none (a static law).

Each column of A is a central difference through one period of the real loop (:class:`qsim.ClosedLoop`, the
blocks called through their protocols, so any controller plugin is linearised the same way): a fresh loop at
the trim, one state perturbed by ±h_j, one period flown, the state read back. The reference is the trim's (the
guidance is exogenous: it does not depend on the state), the sensors are not in this loop (the estimator off).

Step sizes: h_j = 1e-6 of the state's scale (1 m, 1 rad, 1 m/s, 1 rad/s, Ω_h for the rotor speeds). The map is
smooth near hover (no saturation, no contact), so the truncation error of a central difference is O(h²) ≈ 1e-12
of the scale, and the round-off error of F (≈ 1e-16 of Ω_h ≈ 6e-14 rad/s) divided by h is ≈ 1e-10: both far
below the digits the eigenvalues are quoted to (:func:`step_study` measures the agreement over h).

:func:`modes` names each eigenvalue from its eigenvector's dominant states (yaw, altitude, lateral, attitude,
motor, controller), with the equivalent continuous damping and time constant.
"""

from __future__ import annotations

import cmath
import dataclasses
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["Linearization", "linearize", "modes", "trim_scenario", "loop_at", "state_of", "STATE_NAMES"]

STATE_NAMES = ("x", "y", "z", "roll", "pitch", "yaw", "vx", "vy", "vz", "p", "q", "r",
               "Omega1", "Omega2", "Omega3", "Omega4")
_GROUP = {"x": "lateral", "y": "lateral", "vx": "lateral", "vy": "lateral", "z": "altitude", "vz": "altitude",
          "roll": "attitude", "pitch": "attitude", "p": "attitude", "q": "attitude", "yaw": "yaw", "r": "yaw",
          "Omega1": "motor", "Omega2": "motor", "Omega3": "motor", "Omega4": "motor"}


@dataclass
class Linearization:
    """x_{k+1} − x* = A (x_k − x*) over one control period ``Ts`` about the trim ``x_trim``."""

    A: np.ndarray
    names: tuple[str, ...]
    scales: np.ndarray  # the state's scale (the perturbation is 1e-6 of it)
    x_trim: np.ndarray
    residual: float  # ‖F(x*) − x*‖ / scale: how close the trim is to an equilibrium of the sampled loop
    Ts: float
    scenario: str

    @property
    def eigenvalues(self) -> np.ndarray:
        return np.linalg.eigvals(self.A)

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(self.eigenvalues)))

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0

    def dominant(self) -> complex:
        ev = self.eigenvalues
        return complex(ev[int(np.argmax(np.abs(ev)))])


def _controller_state(ctrl):
    """(get, set, names) of the controller's declared state between samples, or None for a static law."""
    kind = type(ctrl)
    if callable(getattr(kind, "get_state", None)) and callable(getattr(kind, "set_state", None)):
        n = len(np.asarray(ctrl.get_state(), dtype=float))
        names = tuple(getattr(ctrl, "state_names", ()) or ())
        return ctrl.get_state, ctrl.set_state, names if len(names) == n else tuple(f"ctrl{i}" for i in range(n))
    prop = next((c.__dict__["omega_d_prev"] for c in kind.__mro__ if "omega_d_prev" in c.__dict__), None)
    if isinstance(prop, property) and prop.fset is not None:
        def get():
            v = ctrl.omega_d_prev
            return np.full(4, np.nan) if v is None else np.asarray(v, dtype=float)

        def put(v):
            ctrl.omega_d_prev = tuple(float(a) for a in v)

        return get, put, ("Omega_d1", "Omega_d2", "Omega_d3", "Omega_d4")
    return None


def _check(sc) -> None:
    if sc.estimator:
        raise ValueError("analyze: the estimator's linearisation is not built yet; expected estimator = false "
                         "(--estimator off), got estimator = true")
    if sc.links:
        raise ValueError("analyze: links (delays as shift states) are not built yet; expected no links, got "
                         f"{', '.join(sc.links)}")
    if sc.control_delay_s:
        raise ValueError(f"analyze: expected control_delay_s = 0 (the held command would be a state), got "
                         f"{sc.control_delay_s}")
    if sc.trajectory is not None:
        raise ValueError("analyze: expected the waypoint tracker (a trajectory has no trim), got a trajectory")
    if sc.faults:
        raise ValueError("analyze: expected no faults at the trim, got faults")
    if sc.loop_periods() != (1, 1):
        raise ValueError("analyze: a multi-rate schedule (position_dt, attitude_dt) is not linearised yet; expected "
                         "the position and attitude loops at the control rate")


def trim_scenario(scenario, duration: float | None = None):
    """``scenario`` started at rest at the hover trim of its first waypoint (the reference at rest there), for
    ``duration`` (default ten control periods); a one-line ValueError for what the linearisation cannot take."""
    wp = scenario.waypoints[0]
    sc = dataclasses.replace(scenario, initial_position=tuple(wp[:3]), initial_rpy=(0.0, 0.0, float(wp[3])),
                             initial_velocity=(0.0, 0.0, 0.0), initial_body_rates=(0.0, 0.0, 0.0),
                             duration=duration or 10 * scenario.control_dt, variants=())
    _check(sc)
    return sc


def loop_at(sc, x, seed: int = 0, plant=None):
    """A loop of ``sc`` (a :func:`trim_scenario`) started from the state vector ``x`` (:data:`STATE_NAMES`, then
    the controller's declared state): the plant set through its protocol, the controller's state set, the loop at
    its first control instant."""
    from qsim.closed_loop import ClosedLoop

    loop = ClosedLoop.at_period_start(sc, seed, plant=plant)
    loop.plant.reset(position=x[0:3], rpy=x[3:6], velocity=x[6:9], body_rates=x[9:12],
                     rotor_speeds=np.maximum(x[12:16], 0.0))
    st = _controller_state(loop.controller)
    if st is not None:
        st[1](x[16:])
    return loop.start()


def state_of(loop) -> np.ndarray:
    """The state vector of ``loop`` now: the plant's (:data:`STATE_NAMES`), then the controller's declared state."""
    s = loop.state
    out = np.concatenate([s.position_W, s.rpy, s.velocity_W, s.omega_B, s.rotor_speeds])
    st = _controller_state(loop.controller)
    return out if st is None else np.concatenate([out, np.asarray(st[0](), dtype=float)])


def linearize(scenario, *, seed: int = 0, rel_step: float = 1e-6) -> Linearization:
    """The closed-loop matrix of ``scenario`` (estimator off) about the hover trim at its first waypoint."""
    from qsim.closed_loop import ClosedLoop

    sc = trim_scenario(scenario)
    wp = sc.waypoints[0]
    hover = sc.plant_params().hover_speed
    probe = ClosedLoop.at_period_start(sc, seed)
    plant = probe.plant
    cstate = _controller_state(probe.controller)
    names = STATE_NAMES + (cstate[2] if cstate else ())
    hover_c = sc.controller_params().hover_speed
    c_trim, c_scale = np.zeros(0), np.zeros(0)
    if cstate is not None:  # the controller's state at the trim: after one period from the plant's trim
        probe.start()
        probe.step()
        c_trim = np.asarray(cstate[0](), dtype=float)
        c_scale = np.array([hover_c if n.startswith("Omega_d") else max(1.0, abs(v)) for n, v in zip(cstate[2], c_trim)])
    x_trim = np.array([*wp[:3], 0.0, 0.0, float(wp[3]), 0, 0, 0, 0, 0, 0, *(hover,) * 4, *c_trim], dtype=float)
    scales = np.array([1.0] * 12 + [hover] * 4 + list(c_scale))

    def F(x, periods: int = 1):
        loop = loop_at(sc, x, seed, plant)
        for _ in range(periods):
            if not loop.step():
                raise ValueError(f"analyze: the loop ended in its first periods at the trim ({loop.crash}); expected "
                                 f"a trim the vehicle can hold")
        return state_of(loop)

    f0 = F(x_trim)
    residual = float(np.max(np.abs(f0 - x_trim) / scales))
    if not np.all(np.isfinite(f0)):
        raise ValueError("analyze: the loop's state is not finite one period after the trim; expected a trim the "
                         "vehicle can hold")
    m = len(x_trim)
    A = np.empty((m, m))
    for j in range(m):
        h = rel_step * scales[j]
        e = np.zeros(m)
        e[j] = h
        A[:, j] = (F(x_trim + e) - F(x_trim - e)) / (2 * h)
    again = F(x_trim)
    if not np.array_equal(again, f0):
        raise ValueError("analyze: one period from the same state gave two different results; expected blocks whose "
                         "step is deterministic for the same input")
    # the declared state must be the whole state: two periods flown from a perturbed trim are A² of the
    # perturbation (a state the controller keeps but does not declare would make the second period differ)
    d = np.random.default_rng(0).standard_normal(m) * 10 * rel_step * scales
    two = (F(x_trim + d, 2) - F(x_trim - d, 2)) / 2
    want = A @ (A @ d)
    err = float(np.max(np.abs(two - want) / scales) / max(np.max(np.abs(want) / scales), 1e-300))
    if err > 1e-3:
        raise ValueError(f"analyze: the controller keeps a state between samples it does not declare (two periods "
                         f"from the trim differ from A² by {err:.1e} relative); expected get_state()/set_state(v) or a "
                         f"settable omega_d_prev on {type(probe.controller).__name__}")
    return Linearization(A, names, scales, x_trim, residual, sc.control_dt, scenario.name)


def modes(lin: Linearization) -> list[dict]:
    """Each eigenvalue with its mode: the groups of its eigenvector's dominant states (scaled), the equivalent
    continuous root s = ln(λ)/T_s, damping ζ = −Re s / |s| and time constant τ = −1/Re s (None when Re s ≥ 0)."""
    ev, vec = np.linalg.eig(lin.A)
    out = []
    for i in np.argsort(-np.abs(ev)):
        lam = complex(ev[i])
        v = np.abs(vec[:, i]) / lin.scales  # in the states' own scales (rotor speeds relative to Ω_h)
        w = v / (np.sum(v) or 1.0)
        weight: dict[str, float] = {}
        motor = 0.0
        for name, wi in zip(lin.names, w):
            g = _GROUP.get(name, "motor" if name.startswith("Omega_d") else "controller")
            if g == "motor":
                motor += float(wi)
            else:
                weight[g] = weight.get(g, 0.0) + float(wi)
        # the rotor speeds move a channel: their common mode the altitude, (Ω₄ − Ω₂) roll and (Ω₁ − Ω₃) pitch the
        # attitude, (Ω₁ − Ω₂ + Ω₃ − Ω₄) the yaw (the drag torques): the motor share goes to those channels
        if motor > 0:
            om = [np.real(vec[lin.names.index(f"Omega{j}"), i]) for j in range(1, 5)]
            proj = {"altitude": abs(sum(om)), "attitude": math.hypot(om[3] - om[1], om[0] - om[2]),
                    "yaw": abs(om[0] - om[1] + om[2] - om[3])}
            tot = sum(proj.values()) or 1.0
            for g, c in proj.items():
                weight[g] = weight.get(g, 0.0) + motor * c / tot
        ranked = sorted(weight.items(), key=lambda kv: -kv[1])
        label = ranked[0][0] if ranked[0][1] >= 0.6 or len(ranked) == 1 else f"{ranked[0][0]}/{ranked[1][0]}"
        if motor >= 0.5:
            label += " (rotor speeds)"
        s = cmath.log(lam) / lin.Ts if lam != 0 else complex(-math.inf, 0.0)
        damping = (-s.real / abs(s)) if abs(s) > 0 and math.isfinite(s.real) else None
        tau = (-1.0 / s.real) if s.real < 0 and math.isfinite(s.real) else None
        out.append({"eigenvalue": [lam.real, lam.imag], "magnitude": abs(lam), "mode": label,
                    "alternating": lam.real < 0 and abs(lam.imag) < 1e-12, "weights": dict(ranked),
                    "rotor_share": motor,
                    "s": [s.real, s.imag], "damping": damping, "time_constant_s": tau})
    return out


# ------------------------------------------------------------------------------------------------ loop at a time
_WRAPPED = [0]


def gain_on_motor(scenario, motor: int, gain: float, u_trim: float):
    """``scenario`` with a loop-at-a-time gain on motor ``motor`` (1..4): the voltage the controller commands
    there is applied as u_trim + gain (u − u_trim), the other motors as commanded. The controller is wrapped
    through the controller seam (its protocol, its declared Ω_d state), so the same loop flies on MuJoCo."""
    from qsim.control.api import Capabilities, ControlOutput, register_controller

    inner_cls, inner_settings = scenario.controller_spec()
    i = int(motor) - 1
    if not 0 <= i < 4:
        raise ValueError(f"motor: expected 1..4, got {motor!r}")

    class LoopGain:
        multirate = True

        def __init__(self, params, Ts, settings=None):
            self.inner = inner_cls(params, Ts, inner_settings)
            self._multi = Capabilities.of(self.inner).multirate

        @property
        def omega_d_prev(self):
            return self.inner.omega_d_prev

        @omega_d_prev.setter
        def omega_d_prev(self, value):
            self.inner.omega_d_prev = value

        def step(self, state, ref, run_position=True, run_attitude=True):
            out = self.inner.step(state, ref, run_position, run_attitude) if self._multi else self.inner.step(state, ref)
            u = list(out.u_volts if hasattr(out, "u_volts") else out)
            u[i] = u_trim + gain * (u[i] - u_trim)
            return ControlOutput(tuple(u))

    if callable(getattr(inner_cls, "get_state", None)) and callable(getattr(inner_cls, "set_state", None)):
        LoopGain.get_state = lambda self: self.inner.get_state()
        LoopGain.set_state = lambda self, v: self.inner.set_state(v)
        LoopGain.state_names = property(lambda self: getattr(self.inner, "state_names", ()))
    LoopGain.__name__ = f"LoopGain{motor}"
    _WRAPPED[0] += 1
    name = f"loop-gain-{_WRAPPED[0]}"
    register_controller(name, LoopGain)
    return dataclasses.replace(scenario, controller=name, controller_settings={})


def trim_command(scenario, seed: int = 0) -> np.ndarray:
    """The four voltages the controller commands at the hover trim (one period of the real loop)."""
    from qsim.closed_loop import ClosedLoop

    sc = trim_scenario(scenario)
    loop = ClosedLoop.at_period_start(sc, seed)
    loop.start()
    loop.step()  # a fresh controller at the plant's trim: no error, no Ω_d to differentiate: the trim command
    loop.step()
    return np.array(loop.series["u_volts"][1], dtype=float)


def gain_margins(scenario, motor: int = 1, *, seed: int = 0, k_max: float = 100.0, tol: float = 1e-4) -> dict:
    """Loop-at-a-time gain margin at motor ``motor``: the largest gain above 1 and the smallest below 1 on its
    voltage for which the linearised loop stays stable (bisection on the spectral radius); in dB too."""
    u0 = float(trim_command(scenario, seed)[motor - 1])

    def rho(k):
        return linearize(gain_on_motor(scenario, motor, k, u0), seed=seed).spectral_radius

    if rho(1.0) >= 1.0:
        raise ValueError("analyze: the loop is unstable at gain 1; expected a stable loop for a gain margin")

    def edge(lo, hi):  # stable at lo, unstable at hi
        while abs(hi - lo) > tol * max(1.0, lo):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if rho(mid) < 1.0 else (lo, mid)
        return 0.5 * (lo + hi)

    k = 2.0  # bracket the upper edge by doubling
    while k <= k_max and rho(k) < 1.0:
        k *= 2.0
    up = edge(k / 2.0, k) if k <= k_max else math.inf
    down = edge(1.0, 0.0) if rho(0.0) >= 1.0 else 0.0  # (edge bisects either way: stable end first)
    return {"motor": motor, "u_trim_V": u0, "upper": up, "lower": down,
            "upper_dB": 20 * math.log10(up) if math.isfinite(up) else math.inf,
            "lower_dB": 20 * math.log10(down) if down > 0 else -math.inf}

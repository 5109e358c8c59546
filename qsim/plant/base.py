"""The plant interface shared by the analytic model and the MuJoCo plant."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from qsim.params import QuadParams

__all__ = ["PlantState", "Plant", "Capabilities", "check_reset_args", "steps_per_interval", "whole_steps"]


@dataclass(frozen=True)
class PlantState:
    """True state of the vehicle at time ``t``.

    Attributes (all float64 arrays):
        t: simulation time [s].
        position_W: CoG position ζ in K_E [m], (3,).
        velocity_W: CoG velocity ζ̇ in K_E [m/s], (3,).
        rpy: (Φ, Θ, Ψ) Z-Y-X angles [rad], (3,). Ψ is continuous (unwrapped), it may leave (−π, π].
        rpy_rate: η̇ [rad/s], (3,).
        omega_B: body rates ω = (p, q, r) in K_H [rad/s], (3,).
        rotor_speeds: Ω_i ≥ 0 relative to the frame [rad/s], (4,), rotor numbering of docs/equations.md §2.1.
        specific_force_S: accelerometer reading at the IMU site in K_S, noise-free [m/s²], (3,);
            +g on the up axis at rest.
        quat_WB: attitude quaternion (w, x, y, z), (4,).
    """

    t: float
    position_W: np.ndarray
    velocity_W: np.ndarray
    rpy: np.ndarray
    rpy_rate: np.ndarray
    omega_B: np.ndarray
    rotor_speeds: np.ndarray
    specific_force_S: np.ndarray
    quat_WB: np.ndarray

    @classmethod
    def from_vector(cls, t: float, v: np.ndarray) -> "PlantState":
        """The state whose fields are views into one vector ``v`` (26,): position, velocity, rpy, omega_B,
        rotor_speeds, rpy_rate, specific_force_S, quat_WB, in that order (the plants' hot path: one
        allocation, no per-field checks)."""
        s = object.__new__(cls)
        s.__dict__.update(t=t, position_W=v[0:3], velocity_W=v[3:6], rpy=v[6:9], omega_B=v[9:12],
                          rotor_speeds=v[12:16], rpy_rate=v[16:19], specific_force_S=v[19:22], quat_WB=v[22:26],
                          _vector=v)
        return s

    def truth(self) -> list[float]:
        """position_W, velocity_W, rpy, omega_B, rotor_speeds as one list of 16 floats (a time-series row)."""
        v = self.__dict__.get("_vector")
        if v is not None:
            return v[0:16].tolist()
        return [*self.position_W.tolist(), *self.velocity_W.tolist(), *self.rpy.tolist(), *self.omega_B.tolist(),
                *self.rotor_speeds.tolist()]


@runtime_checkable
class Plant(Protocol):
    """What a scenario, a test or the simulation loop needs from a plant."""

    params: QuadParams
    dt: float  # physics step [s]

    def reset(
        self,
        position=(0.0, 0.0, 0.0),
        rpy=(0.0, 0.0, 0.0),
        velocity=(0.0, 0.0, 0.0),
        body_rates=(0.0, 0.0, 0.0),
        rotor_speeds=None,
    ) -> None:
        """Set the state. ``velocity`` in K_E [m/s], ``body_rates`` in K_H [rad/s];
        ``rotor_speeds`` default to the hover speed Ω_h."""

    def step(self, u_volts, dt: float) -> None:
        """Hold the four motor voltages [V] for ``dt`` seconds (a whole number of physics steps)."""

    def hold(self, u_volts) -> None:
        """Hold the four motor voltages [V] from now on without stepping (state is evaluated with them)."""

    @property
    def state(self) -> PlantState: ...

    @property
    def time(self) -> float: ...


class Capabilities(NamedTuple):
    """The optional parts of the plant protocol a plant declares, read once when a run is built:

    * ``set_aero(aero, seed)`` and ``aero`` (the options in force): the aerodynamics beyond eq. (10) (the MuJoCo
      plant); ``aero_diag``: the row of wind, airspeed, drag force and thrust change it updates in place;
    * ``ground_contact_speed()`` → the frame's speed while it touches another body, else None (a scene with a
      floor);
    * ``data.warning``: MuJoCo's warning counters (``warning.number``, a live array).
    """

    set_aero: Any
    aero: Any
    aero_diag: Any
    ground_contact_speed: Any
    warnings: Any

    @classmethod
    def of(cls, plant) -> "Capabilities":
        w = getattr(getattr(plant, "data", None), "warning", None)
        num = getattr(w, "number", None)
        return cls(getattr(plant, "set_aero", None), getattr(plant, "aero", None), getattr(plant, "aero_diag", None),
                   getattr(plant, "ground_contact_speed", None), num if isinstance(num, np.ndarray) else None)


def check_reset_args(position, rpy, velocity, body_rates, rotor_speeds, hover_speed: float):
    """Validate reset() arguments at the edge; return them as lists of floats."""
    out = []
    for name, value, n in (
        ("position", position, 3),
        ("rpy", rpy, 3),
        ("velocity", velocity, 3),
        ("body_rates", body_rates, 3),
        ("rotor_speeds", [hover_speed] * 4 if rotor_speeds is None else rotor_speeds, 4),
    ):
        arr = np.asarray(value, dtype=float)
        if arr.shape != (n,):
            raise ValueError(f"reset: {name} must have shape ({n},), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"reset: {name} must be finite, got {arr.tolist()}")
        out.append(arr.tolist())
    if min(out[4]) < 0.0:
        raise ValueError(f"reset: rotor_speeds must be non-negative magnitudes, got {out[4]}")
    if abs(out[1][1]) >= math.pi / 2:
        raise ValueError(f"reset: pitch must lie in (−π/2, π/2) (Z-Y-X singularity), got {out[1][1]}")
    return out


def whole_steps(dt: float, h: float) -> int:
    """Number of physics steps of size ``h`` in ``dt``, or −1 when ``dt`` is not a positive whole multiple of ``h``
    (within 1e-9, relative above 1 s). Compiled as well (``qsim._fly``: the compiled loop's plant segments)."""
    n = round(dt / h)
    if n < 1 or abs(n * h - dt) > 1e-9 * (dt if dt > 1.0 else 1.0):
        return -1
    return n


def steps_per_interval(dt: float, h: float) -> int:
    """Number of physics steps of size ``h`` in ``dt``; ``dt`` must be a whole multiple of ``h``."""
    n = whole_steps(dt, h)
    if n < 0:
        raise ValueError(f"step: dt must be a positive whole multiple of the physics step {h} s, got {dt}")
    return n

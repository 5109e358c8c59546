"""Rotor imbalance: the vibration MuJoCo produces, against m_r e Ω² (a cross-check row).

A rotor whose CoM sits a distance e off its spin axis is a point mass m_r circling at radius e: the hinge
must supply the centripetal force m_r e Ω², which acts on the frame as a force of that amplitude rotating at
Ω. Horizontal momentum of the whole vehicle is conserved in open-loop hover (thrust and gravity vertical),
so the frame (everything but the eccentric mass, to first order a rigid body at the origin) accelerates with
amplitude m_r e Ω² / m: m times the spectral amplitude of the frame's horizontal acceleration at the rotor
frequency is the force amplitude. The frame's rotation about the CoG (the force acts at the arm) moves the
origin only to second order in m_r e / (m l).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["imbalance_vibration", "check_rotor_imbalance"]


def imbalance_vibration(p, e: float = 2e-4, rotor: int = 1, T: float = 1.0, dt: float = 1e-3, make_mj=None) -> dict:
    """Open-loop hover at u_h on MuJoCo with rotor ``rotor``'s CoM ``e`` off its axis; the frame's horizontal
    acceleration (free-joint qacc, K_E) sampled every physics step for ``T`` seconds.

    Returns ``omega`` (the rotor's mean speed), ``force`` (m_r e Ω²), ``amplitude`` (m × the amplitude of the
    acceleration at the rotor's own phase, by demodulation with the hinge angle: the spectral line's height),
    ``peak_hz`` (the largest bin of the Hann-windowed spectrum of a_x) and ``rotor_hz`` (Ω/2π)."""
    from qsim.faults.config import parse_faults
    from qsim.faults.plant import FaultyPlant
    from qsim.plant.mujoco_plant import MujocoPlant

    plant = (make_mj or MujocoPlant)(p, dt)
    fp = FaultyPlant(plant, parse_faults({"imbalance": {"rotor": rotor, "offset_m": e}}), [], dt)
    fp.reset()
    u = (p.hover_voltage,) * 4
    n = int(round(T / dt))
    acc = np.empty((n, 2))
    theta = np.empty(n)
    om = np.empty(n)
    d = plant.data
    qadr = plant._rotor_qpos[rotor - 1]
    for k in range(n):
        fp.step(u, dt)
        acc[k] = d.qacc[0:2]
        theta[k] = d.qpos[qadr]
        om[k] = d.qvel[5 + rotor]
    # drop the first 10 % (the start), keep whole revolutions
    k0 = n // 10
    w = float(np.mean(np.abs(om[k0:])))
    revs = int((np.abs(theta[-1] - theta[k0])) / (2 * math.pi))
    k1 = k0 + int(np.searchsorted(np.abs(theta[k0:] - theta[k0]), revs * 2 * math.pi))
    a = acc[k0:k1] - acc[k0:k1].mean(axis=0)
    from qsim.params import SPIN

    ph = np.exp(-1j * float(SPIN[rotor - 1]) * theta[k0:k1])  # the hinge axis is s_i e₃: world angle s_i θ
    # the vibration rotates: a_x + i a_y = A e^{i(θ + φ)}; its amplitude is |mean((a_x + i a_y) e^{−iθ})|
    A = abs(np.mean((a[:, 0] + 1j * a[:, 1]) * ph))
    spec = np.abs(np.fft.rfft(a[:, 0] * np.hanning(len(a))))
    f = np.fft.rfftfreq(len(a), dt)
    m_r = p.rotor.mass
    return {"omega": w, "force": m_r * e * w * w, "amplitude": p.vehicle.m * A, "peak_hz": float(f[np.argmax(spec)]),
            "rotor_hz": w / (2 * math.pi), "bin_hz": float(f[1]), "revolutions": revs}


def check_rotor_imbalance(p, dt: float, make_mj=None) -> list:
    from qsim.crosscheck_rows import rel as _rel
    from qsim.crosscheck_rows import row as _row

    e = 2e-4
    r = imbalance_vibration(p, e, 1, 1.0, dt, make_mj)
    return [
        _row("rotor imbalance", f"vibration force at Ω = {r['omega']:.1f} rad/s, e = {e * 1e3:g} mm: m_r e Ω² vs "
             f"m × frame acceleration at the rotor frequency (relative)", r["force"], r["amplitude"], 0.02, "N",
             "momentum: the frame carries the eccentric mass's centripetal force; 2 %: the frame's rocking and the "
             "hover's slow drift", deviation=_rel(r["force"], r["amplitude"])),
        _row("rotor imbalance", "spectral peak of the frame's x acceleration vs the rotor frequency Ω/2π",
             r["rotor_hz"], r["peak_hz"], r["bin_hz"], "Hz", "one bin of the Hann-windowed spectrum"),
    ]

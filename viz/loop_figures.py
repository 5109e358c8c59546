"""Figures of ``qsim analyze --plots DIR``: the eigenvalues in the unit circle, and the Bode and Nyquist plots of
the loop transfer L(e^{jωT}) at each break that has one (:func:`qsim.analysis.frequency_response`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from viz.marks import safe_name
from viz.plots import _plt, _save

__all__ = ["write_loop_figures"]


def _eigen_figure(lin, title: str):
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 7))
    t = np.linspace(0, 2 * np.pi, 400)
    ax.plot(np.cos(t), np.sin(t), color="0.5", lw=1, label="|λ| = 1")
    ev = lin.eigenvalues
    ax.plot(ev.real, ev.imag, "x", color="#d62728", ms=8, label=f"eigenvalues ({len(ev)})")
    ax.set_aspect("equal")
    r = max(1.1, float(np.max(np.abs(ev))) * 1.05)
    ax.set_xlim(-r, r)
    ax.set_ylim(-r, r)
    ax.set_xlabel("Re λ")
    ax.set_ylabel("Im λ")
    ax.set_title(f"{title}\nspectral radius {lin.spectral_radius:.6f} over T = {lin.Ts * 1e3:g} ms")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left")
    fig.tight_layout()
    return fig


def _bode_nyquist(bl, m: dict, title: str):
    from qsim.analysis import frequency_response

    plt = _plt()
    theta = np.logspace(-4, 0, 2000) * np.pi
    L = frequency_response(bl, theta)
    w = theta / bl.T
    fig, (a_mag, a_ph, a_ny) = plt.subplots(1, 3, figsize=(15, 5))
    a_mag.semilogx(w, 20 * np.log10(np.abs(L)), color="#1f77b4")
    a_mag.axhline(0, color="0.5", lw=1)
    a_mag.set_ylabel("|L| [dB]")
    a_ph.semilogx(w, np.degrees(np.unwrap(np.angle(L))), color="#1f77b4")
    a_ph.axhline(-180, color="0.5", lw=1)
    a_ph.set_ylabel("∠L [deg]")
    for a in (a_mag, a_ph):
        a.set_xlabel("ω [rad/s]")
        a.grid(alpha=0.3, which="both")
        if m.get("crossover_rad_s"):
            a.axvline(m["crossover_rad_s"], color="#d62728", ls="--", lw=1)
    a_mag.set_title("Bode magnitude")
    a_ph.set_title(f"Bode phase (PM {m['phase_margin_deg']:.1f}°)" if m.get("phase_margin_deg") is not None
                   else "Bode phase")
    a_ny.plot(L.real, L.imag, color="#1f77b4", label="L(e^{jωT}), ω > 0")
    a_ny.plot(L.real, -L.imag, color="#1f77b4", ls=":", lw=1, label="ω < 0")
    a_ny.plot([-1], [0], "+", color="#d62728", ms=12, mew=2, label="−1")
    if m.get("disk_margin") is not None:  # the disk margin: no L inside the disk about −1 it defines
        a = m["disk_margin"]
        g = m["disk_gain"]
        lo, hi = -1 / g[0] if g[0] > 0 else -np.inf, -1 / g[1]
        if np.isfinite(lo):
            c, rad = (lo + hi) / 2, (hi - lo) / 2
            t = np.linspace(0, 2 * np.pi, 200)
            a_ny.plot(c + rad * np.cos(t), rad * np.sin(t), color="#ff7f0e", lw=1, label=f"disk margin α = {a:.3f}")
    lim = max(3.0, min(20.0, float(np.percentile(np.abs(L), 60)) * 1.5))
    a_ny.set_xlim(-lim, lim)
    a_ny.set_ylim(-lim, lim)
    a_ny.set_aspect("equal")
    a_ny.grid(alpha=0.3)
    a_ny.set_xlabel("Re L")
    a_ny.set_ylabel("Im L")
    a_ny.set_title("Nyquist")
    a_ny.legend(loc="lower left", fontsize=8)
    fig.suptitle(f"{title}: the loop broken at {bl.where} (sampled every {bl.T * 1e3:g} ms)")
    fig.tight_layout()
    return fig


def write_loop_figures(out_dir, lin, broken: list, margins: list, title: str) -> list[str]:
    """The eigenvalue map and, per break with a loop transfer, its Bode and Nyquist figure, into ``out_dir``."""
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    files: list[str] = []
    _save(_eigen_figure(lin, title), d / f"{safe_name(title)}_eigenvalues.png", files)
    for bl, m in zip(broken, margins):
        if bl.samples != 1 or m.get("phase_margin_deg") is None and m.get("disk_margin") is None:
            continue
        _save(_bode_nyquist(bl, m, title), d / f"{safe_name(title)}_{safe_name(bl.where)}_bode_nyquist.png", files)
    return files

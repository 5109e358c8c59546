"""Report figures (``--plots DIR``) that mirror the paper's, one PNG per figure, headless (Agg).

    fig3_position_attitude[_<variant>].png  ζ vs ζ_d and the waypoint target; η vs (Φ_d, Θ_d, Ψ_d)  (Fig. 3)
    fig4_motors[_<variant>].png             motor voltages u_i and rotor speeds Ω_i (with Ω_i,d)        (Fig. 4)
    fig5_tracking_errors.png                ζ − ζ_d and Ψ − Ψ_d of each variant (compare: full vs simplified) (Fig. 5)
    fig6_path3d.png                         3-D path of each variant with the reference and waypoints  (Fig. 6 / 9)
    estimate_vs_truth[_<variant>].png       ζ̂, η̂ ± 3σ against ζ, η, when the estimator series are finite

Every figure is FIG_SIZE_PX pixels. A figure that cannot be drawn from the runs (Fig. 5 without
variants, the estimate without an estimator) is skipped with the reason in the returned dict.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["write_figures", "FIG_SIZE_PX", "DPI"]

DPI = 100
FIG_SIZE_PX = (1200, 900)  # width, height
_FIGSIZE = (FIG_SIZE_PX[0] / DPI, FIG_SIZE_PX[1] / DPI)

_C = {"truth": "#1f77b4", "reference": "#555555", "target": "#d62728", "estimate": "#ff7f0e", "band": "#ffbb78"}
_ROT = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728")


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path, files: list[str]) -> None:
    fig.savefig(path, dpi=DPI)
    _plt().close(fig)
    files.append(str(path))


def _finite_rows(S, *names) -> np.ndarray:
    ok = np.ones(len(S["t"]), dtype=bool)
    for n in names:
        ok &= np.isfinite(S[n]).reshape(len(ok), -1).all(axis=1)
    return ok


def fig_position_attitude(res, title: str):
    plt = _plt()
    S = res.series
    t = S["t"]
    fig, ax = plt.subplots(3, 2, figsize=_FIGSIZE, sharex=True, layout="constrained")
    for i, a in enumerate("xyz"):
        ax[i, 0].plot(t, S["target"][:, i], color=_C["target"], ls=":", lw=1.2, label="waypoint target")
        ax[i, 0].plot(t, S["ref_position"][:, i], color=_C["reference"], ls="--", lw=1.2, label=f"{a}_d (filtered)")
        ax[i, 0].plot(t, S["position"][:, i], color=_C["truth"], lw=1.5, label=a)
        ax[i, 0].set_ylabel(f"{a} [m]")
    refs = (S["rpy_d"][:, 0], S["rpy_d"][:, 1], S["ref_yaw"])
    for i, (a, sym) in enumerate(zip(("roll", "pitch", "yaw"), ("Φ", "Θ", "Ψ"))):
        ax[i, 1].plot(t, refs[i], color=_C["reference"], ls="--", lw=1.2, label=f"{sym}_d")
        ax[i, 1].plot(t, S["rpy"][:, i], color=_C["truth"], lw=1.5, label=sym)
        ax[i, 1].set_ylabel(f"{a} {sym} [rad]")
    for a in ax.flat:
        a.grid(alpha=0.3)
        a.legend(loc="best", fontsize=8)
    ax[2, 0].set_xlabel("t [s]")
    ax[2, 1].set_xlabel("t [s]")
    fig.suptitle(f"Position and attitude vs reference (cf. paper Fig. 3) — {title}")
    return fig


def fig_motors(res, title: str):
    plt = _plt()
    S = res.series
    t = S["t"]
    fig, ax = plt.subplots(2, 1, figsize=_FIGSIZE, sharex=True, layout="constrained")
    for i in range(4):
        ax[0].plot(t, S["u_volts"][:, i], color=_ROT[i], lw=1.2, label=f"u{i + 1}")
        ax[1].plot(t, S["omega_d"][:, i], color=_ROT[i], ls="--", lw=0.9, label=f"Ω{i + 1},d")
        ax[1].plot(t, S["rotor_speeds"][:, i], color=_ROT[i], lw=1.4, label=f"Ω{i + 1}")
    ax[0].set_ylabel("motor voltage u [V]")
    ax[1].set_ylabel("rotor speed Ω [rad/s]")
    ax[1].set_xlabel("t [s]")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(loc="best", fontsize=8, ncol=4)
    fig.suptitle(f"Motor inputs and rotor speeds (cf. paper Fig. 4) — {title}")
    return fig


def fig_tracking_errors(runs: dict, title: str):
    plt = _plt()
    fig, ax = plt.subplots(4, 1, figsize=_FIGSIZE, sharex=True, layout="constrained")
    for j, (label, res) in enumerate(runs.items()):
        S = res.series
        t = S["t"]
        e = S["position"] - S["ref_position"]
        for i, a in enumerate("xyz"):
            ax[i].plot(t, e[:, i], color=_ROT[j % 4], lw=1.3, label=label)
        ax[3].plot(t, S["rpy"][:, 2] - S["ref_yaw"], color=_ROT[j % 4], lw=1.3, label=label)
    for i, a in enumerate("xyz"):
        ax[i].set_ylabel(f"{a} − {a}_d [m]")
    ax[3].set_ylabel("Ψ − Ψ_d [rad]")
    ax[3].set_xlabel("t [s]")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(loc="best", fontsize=8)
    fig.suptitle(f"Tracking errors against the filtered reference (cf. paper Fig. 5) — {title}")
    return fig


def fig_path3d(runs: dict, title: str):
    plt = _plt()
    fig = plt.figure(figsize=_FIGSIZE, layout="constrained")
    ax = fig.add_subplot(projection="3d")
    first = next(iter(runs.values()))
    sc = first.scenario
    S0 = first.series
    for j, (label, res) in enumerate(runs.items()):
        ax.plot(*res.series["position"].T, color=_ROT[j % 4], lw=1.8, label=f"path ζ ({label})")
    ax.plot(*S0["ref_position"].T, color=_C["reference"], ls="--", lw=1.0, label="reference ζ_d")
    wps = np.array([w[:3] for w in sc.waypoints])
    pts = np.vstack([wps, np.asarray(sc.initial_position)[None, :]] + [r.series["position"] for r in runs.values()])
    pts = pts[np.isfinite(pts).all(axis=1)]
    ax.set_box_aspect(tuple(np.maximum(np.ptp(pts, axis=0), 0.2)))  # metres the same length on every axis
    ax.scatter(*wps.T, color=_C["target"], s=25, label="waypoints", depthshade=False)
    ax.scatter(*np.asarray(sc.initial_position), color="k", s=30, marker="s", label="start", depthshade=False)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(f"3-D path with reference (cf. paper Fig. 6 / 9) — {title}")
    return fig


def fig_estimate(res, title: str):
    plt = _plt()
    S = res.series
    t = S["t"]
    fig, ax = plt.subplots(3, 2, figsize=_FIGSIZE, sharex=True, layout="constrained")
    for i, a in enumerate("xyz"):
        est, std = S["est_position"][:, i], S["ekf2_std"][:, 6 + i]
        ax[i, 0].fill_between(t, est - 3 * std, est + 3 * std, color=_C["band"], alpha=0.6, lw=0, label="± 3σ")
        ax[i, 0].plot(t, S["position"][:, i], color=_C["truth"], lw=1.3, label=f"{a} (truth)")
        ax[i, 0].plot(t, est, color=_C["estimate"], lw=1.0, label=f"{a} estimate")
        ax[i, 0].set_ylabel(f"{a} [m]")
    for i, (a, sym) in enumerate(zip(("roll", "pitch", "yaw"), ("Φ", "Θ", "Ψ"))):
        est, std = S["est_rpy"][:, i], S["ekf1_std"][:, i]
        ax[i, 1].fill_between(t, est - 3 * std, est + 3 * std, color=_C["band"], alpha=0.6, lw=0, label="± 3σ")
        ax[i, 1].plot(t, S["rpy"][:, i], color=_C["truth"], lw=1.3, label=f"{sym} (truth)")
        ax[i, 1].plot(t, est, color=_C["estimate"], lw=1.0, label=f"{sym} estimate")
        ax[i, 1].set_ylabel(f"{a} {sym} [rad]")
    for a in ax.flat:
        a.grid(alpha=0.3)
        a.legend(loc="best", fontsize=8)
    ax[2, 0].set_xlabel("t [s]")
    ax[2, 1].set_xlabel("t [s]")
    fig.suptitle(f"Estimate vs truth with 3σ bands (EKF2 position, EKF1 attitude) — {title}")
    return fig


def write_figures(runs: dict, out_dir: str | Path, name: str | None = None) -> dict:
    """Write the figures of ``runs`` (label → :class:`qsim.sim.Result`, one entry for a plain run) into
    ``out_dir`` (created if missing). Returns ``{"dir", "files", "skipped": {figure: reason}}``."""
    if not runs:
        raise ValueError("runs: expected at least one result, got none")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--plots: expected a folder, got the file {str(out)!r}")
    out.mkdir(parents=True, exist_ok=True)
    many = len(runs) > 1
    title = name or next(iter(runs.values())).scenario.name
    files: list[str] = []
    skipped: dict[str, str] = {}
    for label, res in runs.items():
        sfx = f"_{label}" if many else ""
        sub = f"{title}, {label}" if many else title
        _save(fig_position_attitude(res, sub), out / f"fig3_position_attitude{sfx}.png", files)
        _save(fig_motors(res, sub), out / f"fig4_motors{sfx}.png", files)
        S = res.series
        if _finite_rows(S, "est_position", "ekf2_std", "est_rpy", "ekf1_std").any():
            _save(fig_estimate(res, sub), out / f"estimate_vs_truth{sfx}.png", files)
        else:
            skipped[f"estimate_vs_truth{sfx}.png"] = ("the estimator series are all NaN (this loop ran on the "
                                                      "true state)")
    if many:
        _save(fig_tracking_errors(runs, title), out / "fig5_tracking_errors.png", files)
    else:
        skipped["fig5_tracking_errors.png"] = "needs variants to compare (e.g. qsim run compare: full vs simplified)"
    _save(fig_path3d(runs, title), out / "fig6_path3d.png", files)
    return {"dir": str(out), "files": files, "skipped": skipped}

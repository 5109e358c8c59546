"""Report figures (``--plots DIR``) that mirror the paper's, one PNG per figure, headless (Agg).

    fig3_position_attitude[_<variant>].png  ζ vs ζ_d and the waypoint target; η vs (Φ_d, Θ_d, Ψ_d)  (Fig. 3)
    fig4_motors[_<variant>].png             per motor: u_i and Ω_i (with Ω_i,d), raw under a 0.5 s mean (Fig. 4)
    fig5_tracking_errors.png                ζ − ζ_d and Ψ − Ψ_d of each variant (compare: full vs simplified) (Fig. 5)
    fig6_path3d.png                         3-D path of each variant with the reference and waypoints  (Fig. 6 / 9)
    estimate_vs_truth[_<variant>].png       ζ̂, η̂ ± 3σ against ζ, η, when the estimator series are finite
    estimation_consistency[_<variant>].png  ζ̂ − ζ, η̂ − η per axis in their ±3σ bands; NEES of EKF2/EKF1 vs χ²
    diagnostics[_<variant>][_<page>].png    every series a plugin block declared (qsim.schema), one panel each

Axis labels take their units from the run's declared series (``Result.schema``, qsim.schema), so a series a
controller or estimator plugin declares is drawn with its own name, unit and description without touching viz/.

Every figure is FIG_SIZE_PX pixels (the consistency figure 20 % taller). A figure that cannot be drawn from the runs (Fig. 5 without
variants, the estimate without an estimator) is skipped with the reason in the returned dict.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from qsim.schema import label as _label

__all__ = ["write_figures", "moving_mean", "FIG_SIZE_PX", "DPI", "DIAGNOSTICS_PER_PAGE"]

DIAGNOSTICS_PER_PAGE = 6  # panels of the diagnostics figure; more declared series go on further pages

DPI = 100
FIG_SIZE_PX = (1200, 900)  # width, height
_FIGSIZE = (FIG_SIZE_PX[0] / DPI, FIG_SIZE_PX[1] / DPI)

_C = {"truth": "#1f77b4", "reference": "#555555", "target": "#d62728", "estimate": "#ff7f0e", "band": "#ffbb78"}
_ROT = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728")


def _schema(res) -> dict:
    """The run's declared series (``Result.schema``); a result without one uses the loop's units."""
    return getattr(res, "schema", None) or {}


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
        ax[i, 0].set_ylabel(_label(_schema(res), "position", i, a))
    refs = (S["rpy_d"][:, 0], S["rpy_d"][:, 1], S["ref_yaw"])
    for i, (a, sym) in enumerate(zip(("roll", "pitch", "yaw"), ("Φ", "Θ", "Ψ"))):
        ax[i, 1].plot(t, refs[i], color=_C["reference"], ls="--", lw=1.2, label=f"{sym}_d")
        ax[i, 1].plot(t, S["rpy"][:, i], color=_C["truth"], lw=1.5, label=sym)
        ax[i, 1].set_ylabel(_label(_schema(res), "rpy", i, f"{a} {sym}"))
    for a in ax.flat:
        a.grid(alpha=0.3)
        a.legend(loc="best", fontsize=8)
    ax[2, 0].set_xlabel("t [s]")
    ax[2, 1].set_xlabel("t [s]")
    fig.suptitle(f"Position and attitude vs reference (cf. paper Fig. 3) — {title}")
    return fig


def moving_mean(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving mean over ``n`` samples (odd; shorter at the ends), NaN samples left out of each
    window (a window with none finite is NaN)."""
    x = np.asarray(x, dtype=float)
    n = max(1, int(n) | 1)
    ok = np.isfinite(x)
    c = np.concatenate(([0.0], np.cumsum(np.where(ok, x, 0.0))))
    k = np.concatenate(([0], np.cumsum(ok)))
    i = np.arange(len(x))
    lo, hi = np.clip(i - n // 2, 0, len(x)), np.clip(i + n // 2 + 1, 0, len(x))
    cnt = k[hi] - k[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(cnt > 0, (c[hi] - c[lo]) / np.maximum(cnt, 1), np.nan)


MEAN_WINDOW_S = 0.5  # moving mean of the noisy motor traces


def fig_motors(res, title: str):
    """One row per motor: u_i (left) and Ω_i with Ω_i,d (right), each as a light raw trace under its
    0.5 s moving mean, so four noisy traces do not paint one block of colour. Rows share their y-axes."""
    plt = _plt()
    S = res.series
    t = S["t"]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.01
    n = int(round(MEAN_WINDOW_S / dt))
    fig, ax = plt.subplots(4, 2, figsize=_FIGSIZE, sharex=True, sharey="col", layout="constrained")
    sat = S["saturated"].reshape(len(t), -1).any(axis=1) if "saturated" in S else None
    for i in range(4):
        c = _ROT[i]
        u = S["u_volts"][:, i]
        ax[i, 0].plot(t, u, color=c, lw=0.5, alpha=0.3)
        ax[i, 0].plot(t, moving_mean(u, n), color=c, lw=1.6)
        ax[i, 0].set_ylabel(_label(_schema(res), "u_volts", i, f"u{i + 1}"))
        w = S["rotor_speeds"][:, i]
        ax[i, 1].plot(t, w, color=c, lw=0.5, alpha=0.3)
        ax[i, 1].plot(t, moving_mean(S["omega_d"][:, i], n), color="k", ls="--", lw=1.0)
        ax[i, 1].plot(t, moving_mean(w, n), color=c, lw=1.6)
        ax[i, 1].set_ylabel(_label(_schema(res), "rotor_speeds", i, f"Ω{i + 1}"))
    for a in ax.flat:
        a.grid(alpha=0.3)
    ax[3, 0].set_xlabel("t [s]")
    ax[3, 1].set_xlabel("t [s]")
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color="0.4", lw=0.5, alpha=0.5, label="raw (every control sample)"),
               Line2D([], [], color="0.4", lw=1.6, label=f"moving mean over {MEAN_WINDOW_S:g} s"),
               Line2D([], [], color="k", ls="--", lw=1.0, label="Ω_i,d (commanded), moving mean")]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=9, frameon=False)
    extra = f", saturated in {100 * float(np.mean(sat)):.1f} % of samples" if sat is not None and len(t) else ""
    fig.suptitle(f"Motor voltages and rotor speeds per motor (cf. paper Fig. 4) — {title}{extra}")
    return fig


def _chi2_band(dof: int, p: float = 0.95) -> tuple[float, float]:
    from scipy.stats import chi2

    return float(chi2.ppf((1 - p) / 2, dof)), float(chi2.ppf((1 + p) / 2, dof))


def fig_consistency(res, title: str):
    """What an estimation engineer looks at first: the estimate error of each axis against its ±3σ
    band (EKF2 position, EKF1 attitude), and each filter's NEES against its χ² 95 % band.

    The per-sample NEES of a consistent filter is χ²(n) (n = 9 for EKF2, 6 for EKF1), so about 95 % of
    the samples lie in the band; the moving mean shows a drift, the legend the fraction inside. Each
    error panel gives the fraction of samples inside ±3σ (99.7 % for a consistent Gaussian error).
    """
    plt = _plt()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    from qsim.kinematics import wrap_angle

    S = res.series
    t = S["t"]
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.01
    fig, ax = plt.subplots(4, 2, figsize=(FIG_SIZE_PX[0] / DPI, 1.2 * FIG_SIZE_PX[1] / DPI), sharex=True,
                           layout="constrained")
    cols = (("EKF2 position", "est_position", "position", "ekf2_std", 6, 1e3, "mm", "xyz", "nees_ekf2", 9),
            ("EKF1 attitude", "est_rpy", "rpy", "ekf1_std", 0, 1e3, "mrad", ("Φ", "Θ", "Ψ"), "nees_ekf1", 6))
    for j, (name, est_key, true_key, std_key, off, scale, unit, axes, nees_key, dof) in enumerate(cols):
        for i, a in enumerate(axes):
            e = S[est_key][:, i] - S[true_key][:, i]
            if j == 1:  # attitude errors wrapped into [−π, π)
                e = wrap_angle(e)
            e = e * scale
            s3 = 3 * S[std_key][:, off + i] * scale
            ok = np.isfinite(e) & np.isfinite(s3)
            inside = float(np.mean(np.abs(e[ok]) <= s3[ok])) if ok.any() else float("nan")
            ax[i, j].fill_between(t, -s3, s3, color=_C["band"], alpha=0.55, lw=0)
            ax[i, j].plot(t, e, color=_C["estimate"], lw=0.7)
            ax[i, j].axhline(0.0, color="k", lw=0.6)
            ax[i, j].set_ylabel(f"{name.split()[1]} {a}: error [{unit}]")
            head = f"{name}, " if i == 0 else ""
            ax[i, j].set_title(f"{head}{a}: {100 * inside:.1f} % of samples inside ±3σ (99.7 % if consistent)",
                               fontsize=9)
            if ok.any():  # the steady band, not the first seconds' wide prior, sets the scale
                later = t >= t[0] + 0.1 * (t[-1] - t[0])
                lim = 1.25 * max(float(np.percentile(np.abs(e[ok]), 99.9)),
                                 float(np.percentile(s3[ok & later], 99)) if (ok & later).any() else 0.0)
                if lim > 0:
                    ax[i, j].set_ylim(-lim, lim)
        nees = S[nees_key]
        lo, hi = _chi2_band(dof)
        ok = np.isfinite(nees)
        inside = float(np.mean((nees[ok] >= lo) & (nees[ok] <= hi))) if ok.any() else float("nan")
        a = ax[3, j]
        a.axhspan(lo, hi, color="tab:green", alpha=0.15, lw=0)
        a.plot(t, nees, color="0.5", lw=0.4, alpha=0.5)
        a.plot(t, moving_mean(nees, int(round(2.0 / dt))), color="tab:green", lw=1.6)
        a.axhline(dof, color="tab:green", ls="--", lw=1.0)
        a.set_yscale("log")
        a.set_ylabel(f"NEES {name.split()[0]} ({dof} states)")
        a.set_title(f"{100 * inside:.1f} % in the χ²({dof}) 95 % band [{lo:.2f}, {hi:.2f}]; "
                    f"mean {np.mean(nees[ok]) if ok.any() else float('nan'):.2f} ({dof} expected)", fontsize=9)
        a.set_xlabel("t [s]")
    for a in ax.flat:
        a.grid(alpha=0.3)
    handles = [Line2D([], [], color=_C["estimate"], lw=1.0, label="estimate − truth"),
               Patch(color=_C["band"], alpha=0.55, label="± 3σ (the filter's own covariance)"),
               Line2D([], [], color="0.5", lw=0.6, label="NEES per sample"),
               Line2D([], [], color="tab:green", lw=1.6, label="NEES, 2 s moving mean"),
               Patch(color="tab:green", alpha=0.15, label="χ²(n) 95 % band of one sample"),
               Line2D([], [], color="tab:green", ls="--", lw=1.0, label="n (expected mean)")]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=9, frameon=False)
    fig.suptitle(f"Estimation consistency: errors against ±3σ, NEES against χ² — {title}")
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
    schema = _schema(next(iter(runs.values())))
    for i, a in enumerate("xyz"):
        ax[i].set_ylabel(_label(schema, "position", i, f"{a} − {a}_d"))
    ax[3].set_ylabel(_label(schema, "rpy", 2, "Ψ − Ψ_d"))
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
    ax.set_xlabel(_label(_schema(first), "position", 0, "x"))
    ax.set_ylabel(_label(_schema(first), "position", 1, "y"))
    ax.set_zlabel(_label(_schema(first), "position", 2, "z"))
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
        ax[i, 0].set_ylabel(_label(_schema(res), "est_position", i, a))
    for i, (a, sym) in enumerate(zip(("roll", "pitch", "yaw"), ("Φ", "Θ", "Ψ"))):
        est, std = S["est_rpy"][:, i], S["ekf1_std"][:, i]
        ax[i, 1].fill_between(t, est - 3 * std, est + 3 * std, color=_C["band"], alpha=0.6, lw=0, label="± 3σ")
        ax[i, 1].plot(t, S["rpy"][:, i], color=_C["truth"], lw=1.3, label=f"{sym} (truth)")
        ax[i, 1].plot(t, est, color=_C["estimate"], lw=1.0, label=f"{sym} estimate")
        ax[i, 1].set_ylabel(_label(_schema(res), "est_rpy", i, f"{a} {sym}"))
    for a in ax.flat:
        a.grid(alpha=0.3)
        a.legend(loc="best", fontsize=8)
    ax[2, 0].set_xlabel("t [s]")
    ax[2, 1].set_xlabel("t [s]")
    fig.suptitle(f"Estimate vs truth with 3σ bands (EKF2 position, EKF1 attitude) — {title}")
    return fig


def declared_series(res) -> list:
    """The series of ``res`` that a block other than the loop declared (controller or estimator diagnostics)."""
    return [spec for spec in _schema(res).values() if spec.block != "loop"]


def fig_diagnostics(res, specs: list, title: str):
    """One panel per declared series (each column a line), labelled with its name, unit and description."""
    plt = _plt()
    S = res.series
    t = S["t"]
    fig, ax = plt.subplots(len(specs), 1, figsize=_FIGSIZE, sharex=True, layout="constrained", squeeze=False)
    for a, spec in zip(ax[:, 0], specs):
        v = np.asarray(S[spec.name], dtype=float).reshape(len(t), -1)
        units = spec.column_units()
        for j in range(v.shape[1]):
            ok = np.isfinite(v[:, j])
            style = {"ls": "none", "marker": ".", "ms": 3} if ok.mean() < 0.5 else {"lw": 1.2}  # sparse: points
            a.plot(t[ok], v[ok, j], color=_ROT[j % 4], label=f"{spec.name}[{j}]" if v.shape[1] > 1 else spec.name,
                   **style)
        a.set_ylabel(_label(_schema(res), spec.name, 0, spec.name) if len(set(units)) == 1 else
                     f"{spec.name} [{spec.unit}]")
        a.set_title(f"{spec.description} ({spec.block}{', ' + spec.frame if spec.frame else ''})", fontsize=9)
        a.grid(alpha=0.3)
        if v.shape[1] > 1:
            a.legend(loc="best", fontsize=7, ncol=min(v.shape[1], 5))
    ax[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"Declared diagnostics — {title}")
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
            _save(fig_consistency(res, sub), out / f"estimation_consistency{sfx}.png", files)
        else:
            why = "the estimator series are all NaN (this loop ran on the true state)"
            skipped[f"estimate_vs_truth{sfx}.png"] = why
            skipped[f"estimation_consistency{sfx}.png"] = why
        specs = declared_series(res)
        pages = [specs[i:i + DIAGNOSTICS_PER_PAGE] for i in range(0, len(specs), DIAGNOSTICS_PER_PAGE)]
        for p, page in enumerate(pages):
            psfx = f"_{p + 1}" if len(pages) > 1 else ""
            _save(fig_diagnostics(res, page, sub), out / f"diagnostics{sfx}{psfx}.png", files)
        if not pages:
            skipped[f"diagnostics{sfx}.png"] = "no block declared series of its own (qsim.schema)"
    if many:
        _save(fig_tracking_errors(runs, title), out / "fig5_tracking_errors.png", files)
    else:
        skipped["fig5_tracking_errors.png"] = "needs variants to compare (e.g. qsim run compare: full vs simplified)"
    _save(fig_path3d(runs, title), out / "fig6_path3d.png", files)
    return {"dir": str(out), "files": files, "skipped": skipped}

"""Report figures (``--plots DIR``) that mirror the paper's, one PNG per figure, headless (Agg).

    fig3_position_attitude[_<variant>].png  ζ vs ζ_d and the waypoint target; η vs (Φ_d, Θ_d, Ψ_d)  (Fig. 3)
    fig4_motors[_<variant>].png             per motor: u_i and Ω_i (with Ω_i,d), raw under a 0.5 s mean (Fig. 4)
    fig5_tracking_errors.png                ζ − ζ_d per axis and its norm in mm (tracking_fail_m line), Ψ − Ψ_d, of
                                            the run or each variant overlaid (Fig. 5)
    fig6_path3d.png                         3-D path of each variant with the reference and waypoints  (Fig. 6 / 9)
    estimate_vs_truth[_<variant>].png       ζ̂, ζ̇̂, η̂ against ζ, ζ̇, η, ± 3σ where the estimator gives σ
    estimation_consistency[_<variant>].png  each axis' error in its ±3σ band; each NEES and NIS against its χ² 95 % band
    diagnostics[_<variant>][_<page>].png    bias estimates vs truth, innovations ± 3√S, then every series a block
                                            declared (qsim.schema) that has data, one panel each

The three estimation figures read one view of whichever estimator flew (:func:`viz.estimates.estimator_view`:
the cascade and a protocol estimator take the same path); a panel without data is not drawn, and a figure with
nothing to draw is skipped with the true reason (the estimator off, or an estimator without a covariance).
Legends name the columns from the schema (x, y, z; roll Φ, pitch Θ, yaw Ψ).

Axis labels take their units from the run's declared series (``Result.schema``, qsim.schema), so a series a
controller or estimator plugin declares is drawn with its own name, unit and description without touching viz/.

Every figure is FIG_SIZE_PX pixels (the consistency figure 20 % taller). A figure that cannot be drawn from the runs
(the estimate on the true state) is skipped with the reason in the returned dict, and all of them in one line
(``skipped_line``). Every time plot marks the run's events, variants get distinct (colour, line style) pairs, a
variant flying away is clipped, file names are safe: :mod:`viz.marks`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from qsim.schema import label as _label
from viz.estimates import estimator_view
from viz.marks import flyaways, mark_events, merge_events, run_events, safe_name, unique_names, variant_style

__all__ = ["write_figures", "fig_tracking_errors", "tracking_error", "skipped_line", "fig_estimate", "fig_consistency", "fig_diagnostics", "diagnostic_panels",
           "declared_series", "estimator_view", "moving_mean", "FIG_SIZE_PX", "DPI", "DIAGNOSTICS_PER_PAGE"]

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


def _events(res, events):
    return run_events(res) if events is None else events


def fig_position_attitude(res, title: str, events=None):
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
    mark_events(ax.flat, _events(res, events), label_axes=ax[0])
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


def fig_motors(res, title: str, events=None):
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
    mark_events(ax.flat, _events(res, events), label_axes=ax[0])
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


def _view(res, view):
    return view if view is not None else estimator_view(res)


def _milli(schema, series: str, column: int) -> tuple[float, str]:
    """Errors of a σ-sized quantity in thousandths of the series' unit (m → mm, rad → mrad, m/s → mm/s)."""
    unit = _unit(schema, series, column)
    return (1e3, f"m{unit}") if unit in ("m", "rad", "m/s", "rad/s") else (1.0, unit)


def _unit(schema, series: str, column: int) -> str:
    lab = _label(schema, series, column, "_")
    return lab[3:-1] if lab.startswith("_ [") else ""


def _of(view) -> str:
    """" of the cascade estimator" for a title (nothing for a hand-made result without its scenario)."""
    return f" of the {view.estimator} estimator" if view.estimator not in (None, "estimator") else ""


def _where(q) -> str:
    """ "EKF2 position ζ" of the cascade, "position ζ" of a single estimator."""
    return q.name


def _chi2_panel(a, trace, t, dt: float, p: float = 0.95) -> None:
    """One NEES or NIS trace against its χ²(dof) two-sided ``p`` band (the band's artist labelled with ``p``
    and its bounds), log scale; the title gives the fraction inside and the mean."""
    v = trace.values
    ok = np.isfinite(v)
    band = trace.band(p)
    pts = {"ls": "none", "marker": ".", "ms": 3, "alpha": 0.7} if trace.sparse else {"lw": 0.4, "alpha": 0.5}
    what = "update" if trace.sparse else "sample"
    if band is not None:
        lo, hi = band
        a.axhspan(lo, hi, color="tab:green", alpha=0.15, lw=0,
                  label=f"χ²({trace.dof}) {100 * p:g} % band [{lo:.2f}, {hi:.2f}]")
    a.plot(t[ok], v[ok], color="0.45", label=f"{trace.kind} per {what}", **pts)
    a.plot(t, moving_mean(v, int(round(2.0 / dt))), color="tab:green", lw=1.6, label="2 s moving mean")
    mean = float(np.mean(v[ok])) if ok.any() else float("nan")
    n = f"{int(ok.sum())} updates" if trace.sparse else f"{int(ok.sum())} samples"
    if band is not None:
        a.axhline(trace.dof, color="tab:green", ls="--", lw=1.0, label=f"{trace.dof} (expected mean)")
        inside = float(np.mean((v[ok] >= lo) & (v[ok] <= hi))) if ok.any() else float("nan")
        a.set_title(f"{trace.name}: {100 * inside:.1f} % of {n} in the\nχ²({trace.dof}) {100 * p:g} % band "
                    f"[{lo:.2f}, {hi:.2f}]\nmean {mean:.2f} ({trace.dof} expected)", fontsize=8)
        a.set_ylabel(f"{trace.name} ({trace.dof} {'states' if trace.kind == 'NEES' else 'dof'})")
    else:
        a.set_title(f"{trace.name}: mean {mean:.2f} of {n}\nno band: the run does not record the dof", fontsize=8)
        a.set_ylabel(trace.name)
    if (v[ok] > 0).any():
        a.set_yscale("log")


def fig_consistency(res, title: str, view=None, events=None):
    """What an estimation engineer looks at first: the estimate error of each axis against its ±3σ band, and
    each NEES and NIS against its χ² 95 % band — for any estimator, from :func:`viz.estimates.estimator_view`
    (the cascade: EKF2 position, EKF1 attitude, NEES and NIS of each EKF; a protocol estimator with a
    covariance: position, velocity, attitude and one NEES over (ζ, ζ̇, η), and its NIS). Only what the run has
    is drawn: an estimator without a covariance has no error panels, one without innovations no NIS panel.

    The per-sample NEES of a consistent filter is χ²(n) (n = 9 for EKF2 and for a protocol estimator, 6 for
    EKF1), so about 95 % of the samples lie in the band; the NIS at each update is χ²(m) (m = 3 for each EKF of
    the cascade). The moving mean shows a drift, the title the fraction inside. Each error panel gives the
    fraction of samples inside ±3σ (99.7 % for a consistent Gaussian error).
    """
    plt = _plt()
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    v = _view(res, view)
    schema = _schema(res)
    t = v.t
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 0.01
    qs, traces = v.with_std(), list(v.chi2)
    if not qs and not traces:
        raise ValueError(f"consistency figure: {v.missing('consistency')}")
    fig = plt.figure(figsize=(FIG_SIZE_PX[0] / DPI, 1.2 * FIG_SIZE_PX[1] / DPI), layout="constrained")
    rows = max((q.estimate.shape[1] for q in qs), default=0)
    if qs and traces:
        gs = fig.add_gridspec(2, 1, height_ratios=(rows, 1.25))
        top, bottom = gs[0].subgridspec(rows, len(qs)), gs[1].subgridspec(1, len(traces))
    else:
        top = fig.add_gridspec(rows, len(qs)) if qs else None
        bottom = None if qs else fig.add_gridspec(1, len(traces))
    first = None
    drawn, tops = [], []
    for j, q in enumerate(qs):
        e = q.error
        for i, comp in enumerate(q.components):
            a = fig.add_subplot(top[i, j], sharex=first)
            first = first or a
            drawn.append(a)
            if i == 0:
                tops.append(a)
            scale, unit = _milli(schema, q.series, i)
            ei = e[:, i] * scale
            s3 = 3 * q.std[:, i] * scale
            ok = np.isfinite(ei) & np.isfinite(s3)
            inside = float(np.mean(np.abs(ei[ok]) <= s3[ok])) if ok.any() else float("nan")
            a.fill_between(t, -s3, s3, color=_C["band"], alpha=0.55, lw=0)
            a.plot(t, ei, color=_C["estimate"], lw=0.7)
            a.axhline(0.0, color="k", lw=0.6)
            a.set_ylabel(f"{comp} error [{unit}]" if unit else f"{comp} error")
            head = f"{_where(q)}, " if i == 0 else ""
            a.set_title(f"{head}{comp}: {100 * inside:.1f} % inside ±3σ", fontsize=9)
            if ok.any():  # the steady band, not the first seconds' wide prior, sets the scale
                later = t >= t[0] + 0.1 * (t[-1] - t[0])
                lim = 1.25 * max(float(np.percentile(np.abs(ei[ok]), 99.9)),
                                 float(np.percentile(s3[ok & later], 99)) if (ok & later).any() else 0.0)
                if lim > 0:
                    a.set_ylim(-lim, lim)
            a.grid(alpha=0.3)
            if i == len(q.components) - 1 and not traces:
                a.set_xlabel("t [s]")
    for j, tr in enumerate(traces):
        a = fig.add_subplot(bottom[0, j], sharex=first)
        first = first or a
        drawn.append(a)
        if not qs:
            tops.append(a)
        _chi2_panel(a, tr, t, dt)
        a.grid(alpha=0.3)
        a.set_xlabel("t [s]")
    mark_events(drawn, _events(res, events), label_axes=tops)
    handles = []
    if qs:
        handles += [Line2D([], [], color=_C["estimate"], lw=1.0, label="estimate − truth"),
                    Patch(color=_C["band"], alpha=0.55,
                          label="± 3σ (the filter's own covariance; 99.7 % of the samples inside if consistent)")]
    if traces:
        kinds = " / ".join(dict.fromkeys(tr.kind for tr in traces))
        handles += [Line2D([], [], color="0.45", lw=0.6, marker=".", ms=3, label=f"{kinds} per sample / update"),
                    Line2D([], [], color="tab:green", lw=1.6, label="2 s moving mean")]
        if any(tr.dof is not None for tr in traces):
            handles += [Patch(color="tab:green", alpha=0.15, label="χ²(dof) 95 % band of one sample"),
                        Line2D([], [], color="tab:green", ls="--", lw=1.0, label="dof (expected mean)")]
    fig.legend(handles=handles, loc="outside lower center", ncol=3, fontsize=9, frameon=False)
    parts = (["errors against ±3σ"] if qs else []) + ([" and ".join(dict.fromkeys(tr.kind for tr in traces))
                                                        + " against χ²"] if traces else [])
    fig.suptitle(f"Estimation consistency{_of(v)}: {', '.join(parts)} — {title}")
    return fig


def tracking_error(res) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, ζ − ζ_d [m] per axis, Ψ − Ψ_d [rad]) of one run, NaN where the reference is not yet defined (the
    rows the summary's tracking metrics leave out, qsim.series)."""
    S = res.series
    t = np.asarray(S["t"], dtype=float)
    valid = ~np.isnan(np.asarray(S["ref_yaw"], dtype=float))
    e = np.where(valid[:, None], S["position"] - S["ref_position"], np.nan)
    ey = np.where(valid, S["rpy"][:, 2] - S["ref_yaw"], np.nan)
    return t, e, ey


def _max(x) -> float | None:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.max(x)) if x.size else None


def _first_beyond(t, y, lim):
    """Time and sign of the first sample of ``y`` beyond ±lim (None when it stays inside)."""
    out = np.nonzero(np.isfinite(y) & (np.abs(y) > lim))[0]
    return (float(t[out[0]]), float(np.sign(y[out[0]]))) if len(out) else None


def fig_tracking_errors(runs: dict, title: str, events: dict | None = None):
    """ζ − ζ_d per axis and ‖ζ − ζ_d‖ in mm (with the scenario's ``tracking_fail_m``), and Ψ − Ψ_d, of every
    run overlaid (one run: that run alone), each variant its own (colour, line style), the events marked.

    ‖ζ − ζ_d‖ is on a log axis, so a few millimetres and the fail line (0.5 m) read on one panel. A variant
    that flies away (:func:`viz.marks.flyaways`: its largest error > 10 × the median of the others') does not
    set the linear axes: they are clipped to the other variants' range, the variant is marked "clipped" in the
    legend, with a triangle where it leaves the axes; the log panel shows it whole."""
    plt = _plt()
    fig, ax = plt.subplots(5, 1, figsize=_FIGSIZE, sharex=True, layout="constrained",
                           gridspec_kw={"height_ratios": (1, 1, 1, 1.3, 1)})
    first = next(iter(runs.values()))
    schema = _schema(first)
    data = {label: tracking_error(res) for label, res in runs.items()}
    norms = {label: np.linalg.norm(e, axis=1) for label, (t, e, ey) in data.items()}
    away = flyaways({label: _max(n) for label, n in norms.items()})
    keep = [label for label in runs if label not in away]
    styles = {label: variant_style(j) for j, label in enumerate(runs)}
    scale = 1e3
    # the linear axes' limits: every run's (or, with a fly-away, the others') largest error per axis
    lims = []
    for i in range(3):
        m = [_max(np.abs(data[label][1][:, i])) for label in keep]
        m = [v for v in m if v is not None]
        lims.append(1.15 * max(m) * scale if m and max(m) > 0 else None)
    ylims = [_max(np.abs(data[label][2])) for label in keep]
    ylims = [v for v in ylims if v is not None]
    ylim = 1.15 * max(ylims) * 1e3 if ylims and max(ylims) > 0 else None
    many = len(runs) > 1
    for label, (t, e, ey) in data.items():
        st = styles[label]
        lw = 1.2 if many else 1.0
        name = label
        if label in away:
            name = f"{label} (clipped: max ‖e‖ {_max(norms[label]):.3g} m)"
        for i in range(3):
            ax[i].plot(t, e[:, i] * scale, lw=lw, label=name, **st)
            if label in away and lims[i] is not None:
                hit = _first_beyond(t, e[:, i] * scale, lims[i])
                if hit is not None:
                    ax[i].plot([hit[0]], [0.97 * hit[1] * lims[i]], marker="^" if hit[1] > 0 else "v", ms=7,
                               color=st["color"], ls="none", label="_clipped")
        n = norms[label] * scale
        ok = np.isfinite(n) & (n > 0)
        ax[3].plot(t[ok], n[ok], lw=lw, label=name, **st)
        ax[4].plot(t, ey * 1e3, lw=lw, label=name, **st)
        if label in away and ylim is not None:
            hit = _first_beyond(t, ey * 1e3, ylim)
            if hit is not None:
                ax[4].plot([hit[0]], [0.97 * hit[1] * ylim], marker="^" if hit[1] > 0 else "v", ms=7,
                           color=st["color"], ls="none", label="_clipped")
    for i, lim in enumerate(lims):
        if lim is not None:
            ax[i].set_ylim(-lim, lim)
    if ylim is not None:
        ax[4].set_ylim(-ylim, ylim)
    fail = getattr(first.scenario, "tracking_fail_m", None) if getattr(first, "scenario", None) else None
    if fail:
        ax[3].axhline(fail * scale, color="#d62728", ls="-.", lw=1.3,
                      label=f"tracking_fail_m = {fail * scale:g} mm (tracking failed above)")
    allmax = max([v for v in (_max(n) for n in norms.values()) if v is not None] + [fail or 0.0], default=0.0)
    pos = np.concatenate([n[np.isfinite(n) & (n > 0)] for n in norms.values()]) if norms else np.array([])
    if pos.size and allmax > 0:
        ax[3].set_yscale("log")
        lo = max(float(np.percentile(pos, 5)), allmax * scale * 1e-4)
        ax[3].set_ylim(lo * 0.7, allmax * scale * 2.0)
    for i, a in enumerate("xyz"):
        ax[i].set_ylabel(f"{a} − {a}_d [mm]")
    ax[3].set_ylabel("‖ζ − ζ_d‖ [mm]\n(log)")
    ax[4].set_ylabel("Ψ − Ψ_d [mrad]")
    ax[4].set_xlabel("t [s]")
    for a in ax:
        a.grid(alpha=0.3)
        a.axhline(0.0, color="k", lw=0.5) if a is not ax[3] else None
    per_run = {label: (run_events(res) if events is None else events.get(label, [])) for label, res in runs.items()}
    mark_events(ax, merge_events(per_run), label_axes=ax[:1],
                colors={label: st["color"] for label, st in styles.items()})
    if many:  # the variants under the figure, the fail line on its panel
        fail_h = [h for h, lab in zip(*ax[3].get_legend_handles_labels()) if lab.startswith("tracking_fail_m")]
        if fail_h:
            ax[3].legend(handles=fail_h, loc="lower right", fontsize=8)
        fig.legend(handles=ax[0].get_legend_handles_labels()[0], loc="outside lower center",
                   ncol=min(len(runs), 3), fontsize=8, frameon=False)
    else:
        ax[3].legend(loc="lower right", fontsize=8)
    extra = f"; {len(away)} variant(s) flying away clipped on the linear axes" if away else ""
    fig.suptitle(f"Tracking errors against the filtered reference (cf. paper Fig. 5) — {title}{extra}")
    return fig


def fig_path3d(runs: dict, title: str):
    plt = _plt()
    fig = plt.figure(figsize=_FIGSIZE, layout="constrained")
    ax = fig.add_subplot(projection="3d")
    first = next(iter(runs.values()))
    sc = first.scenario
    S0 = first.series
    away = flyaways({label: _max(np.linalg.norm(tracking_error(res)[1], axis=1)) for label, res in runs.items()})
    for j, (label, res) in enumerate(runs.items()):
        st = variant_style(j)
        name = f"path ζ ({label})" + (" — clipped, flies away" if label in away else "")
        ax.plot(*res.series["position"].T, color=st["color"], ls=st["ls"], lw=1.8, label=name,
                **({"axlim_clip": True} if away else {}))
        crash = [ev for ev in run_events(res) if ev.kind == "crash"]
        if crash:
            P = res.series["position"]
            k = int(np.clip(np.searchsorted(res.series["t"], crash[0].t), 0, len(P) - 1))
            ok = np.nonzero(np.isfinite(P[: k + 1]).all(axis=1))[0]
            if len(ok):
                ax.scatter(*P[ok[-1]], color=st["color"], marker="X", s=60, depthshade=False,
                           label=f"crash ({label})")
    ax.plot(*S0["ref_position"].T, color=_C["reference"], ls="--", lw=1.0, label="reference ζ_d")
    wps = np.array([w[:3] for w in sc.waypoints])
    pts = np.vstack([wps, np.asarray(sc.initial_position)[None, :]]
                    + [r.series["position"] for label, r in runs.items() if label not in away])
    pts = pts[np.isfinite(pts).all(axis=1)]
    if away:  # the others' box: the fly-away leaves it
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        mid, half = (lo + hi) / 2, np.maximum((hi - lo) / 2 * 1.1, 0.1)
        ax.set_xlim(mid[0] - half[0], mid[0] + half[0])
        ax.set_ylim(mid[1] - half[1], mid[1] + half[1])
        ax.set_zlim(mid[2] - half[2], mid[2] + half[2])
    ax.set_box_aspect(tuple(np.maximum(np.ptp(pts, axis=0), 0.2)))  # metres the same length on every axis
    ax.scatter(*wps.T, color=_C["target"], s=25, label="waypoints", depthshade=False)
    ax.scatter(*np.asarray(sc.initial_position), color="k", s=30, marker="s", label="start", depthshade=False)
    ax.set_xlabel(_label(_schema(first), "position", 0, "x"))
    ax.set_ylabel(_label(_schema(first), "position", 1, "y"))
    ax.set_zlabel(_label(_schema(first), "position", 2, "z"))
    ax.legend(loc="upper left", fontsize=8)
    fig.suptitle(f"3-D path with reference (cf. paper Fig. 6 / 9) — {title}")
    return fig


def fig_estimate(res, title: str, view=None, events=None):
    """ζ̂, ζ̇̂, η̂ (those the estimator gives) against the truth, one column each, with ± 3σ when it gives a
    covariance; the columns and legends come from :func:`viz.estimates.estimator_view` and the schema."""
    plt = _plt()
    v = _view(res, view)
    qs = v.kinematic()
    if not qs:
        raise ValueError(f"estimate figure: {v.missing('estimate')}")
    schema = _schema(res)
    t = v.t
    rows = max(q.estimate.shape[1] for q in qs)
    fig, ax = plt.subplots(rows, len(qs), figsize=_FIGSIZE, sharex=True, layout="constrained", squeeze=False)
    for j, q in enumerate(qs):
        for i, comp in enumerate(q.components):
            a = ax[i, j]
            est = q.estimate[:, i]
            if q.std is not None:
                std = q.std[:, i]
                a.fill_between(t, est - 3 * std, est + 3 * std, color=_C["band"], alpha=0.6, lw=0, label="± 3σ")
            a.plot(t, q.truth[:, i], color=_C["truth"], lw=1.3, label=f"{comp} (truth)")
            a.plot(t, est, color=_C["estimate"], lw=1.0, label=f"{comp} estimate")
            a.set_ylabel(_label(schema, q.series, i, comp))
            if i == 0:
                a.set_title(_where(q) + ("" if q.std is not None else " (no σ)"), fontsize=10)
            a.grid(alpha=0.3)
            a.legend(loc="upper left", fontsize=8)
            _error_inset(a, t, q, i)
        for i in range(q.estimate.shape[1], rows):
            ax[i, j].set_visible(False)
        ax[q.estimate.shape[1] - 1, j].set_xlabel("t [s]")
    mark_events([a for a in ax.flat if a.get_visible()], _events(res, events), label_axes=ax[0])
    band = " with 3σ bands" if any(q.std is not None for q in qs) else ", no covariance (no σ)"
    fig.suptitle(f"Estimate vs truth{_of(v)}{band} — {title}")
    return fig


_INSET_SCALE = {"m": (1e3, "mm"), "m/s": (1e3, "mm/s"), "rad": (1e3, "mrad")}


def _error_inset(a, t, q, i) -> None:
    """The estimate's error in a small inset of panel ``a``, at the scale of the error (mm, mm/s, mrad) with its
    ± 3σ band: the band of a few centimetres cannot be seen on the panel's metre-scale axis."""
    if q.error is None or q.key not in ("position", "velocity", "attitude"):
        return
    k, label = _INSET_SCALE[{"position": "m", "velocity": "m/s", "attitude": "rad"}[q.key]]
    err = q.error[:, i] * k
    if not np.isfinite(err).any():
        return
    ins = a.inset_axes([0.62, 0.06, 0.36, 0.34])
    if q.std is not None:
        band = 3 * q.std[:, i] * k
        ins.fill_between(t, -band, band, color=_C["band"], alpha=0.6, lw=0)
    ins.plot(t, err, color=_C["estimate"], lw=0.6)
    ins.axhline(0.0, color=_C["truth"], lw=0.6)
    ins.set_title(f"error [{label}]" + (" in ± 3σ" if q.std is not None else ""), fontsize=6, pad=1)
    ins.tick_params(labelsize=5, pad=1)
    ins.grid(alpha=0.3)


def declared_series(res) -> list:
    """The series of ``res`` that a block other than the loop declared (controller or estimator diagnostics)
    and that have a finite sample (an all-NaN series has no panel)."""
    S = res.series
    return [spec for spec in _schema(res).values()
            if spec.block != "loop" and spec.name in S and np.isfinite(np.asarray(S[spec.name], dtype=float)).any()]


def diagnostic_panels(res, view=None) -> list:
    """The panels of the diagnostics figure: the estimator's bias estimates and innovations (from
    :func:`viz.estimates.estimator_view`, whichever estimator flew), then every declared series with data."""
    v = _view(res, view)
    return [*v.biases(), *v.innovations, *declared_series(res)]


def _panel_series(a, t, S, spec, schema) -> None:
    vals = np.asarray(S[spec.name], dtype=float).reshape(len(t), -1)
    names = spec.component_names()
    units = spec.column_units()
    for j in range(vals.shape[1]):
        ok = np.isfinite(vals[:, j])
        if not ok.any():
            continue
        style = {"ls": "none", "marker": ".", "ms": 3} if ok.mean() < 0.5 else {"lw": 1.2}  # sparse: points
        a.plot(t[ok], vals[ok, j], color=_ROT[j % 4] if vals.shape[1] <= 4 else None, label=names[j], **style)
    a.set_ylabel(_label(schema, spec.name, 0, spec.name) if len(set(units)) == 1 else f"{spec.name} [{spec.unit}]")
    a.set_title(f"{spec.description} ({spec.block}{', ' + spec.frame if spec.frame else ''})", fontsize=9)
    if vals.shape[1] > 1:
        a.legend(loc="best", fontsize=7, ncol=min(vals.shape[1], 5))


def _panel_bias(a, t, q, schema) -> None:
    for i, comp in enumerate(q.components):
        c = _ROT[i % 4]
        est = q.estimate[:, i]
        if q.std is not None:
            a.fill_between(t, est - 3 * q.std[:, i], est + 3 * q.std[:, i], color=c, alpha=0.12, lw=0)
        if q.truth is not None:
            a.plot(t, q.truth[:, i], color=c, ls="--", lw=1.0)
        a.plot(t, est, color=c, lw=1.3, label=comp)
    a.set_ylabel(_label(schema, q.series, 0, q.title))
    extra = ", ± 3σ shaded" if q.std is not None else ""
    a.set_title(f"{_where(q)}: estimate (solid) vs truth (dashed){extra}", fontsize=9)
    a.legend(loc="best", fontsize=7, ncol=len(q.components))


def _panel_innovation(a, t, inn, schema) -> None:
    for i, comp in enumerate(inn.components):
        c = _ROT[i % 4]
        ok = np.isfinite(inn.values[:, i])
        a.plot(t[ok], inn.values[ok, i], color=c, ls="none", marker=".", ms=3, label=comp)
        if inn.std is not None:
            s_ok = np.isfinite(inn.std[:, i])
            a.plot(t[s_ok], 3 * inn.std[s_ok, i], color=c, lw=0.8, ls=":")
            a.plot(t[s_ok], -3 * inn.std[s_ok, i], color=c, lw=0.8, ls=":")
    a.axhline(0.0, color="k", lw=0.6)
    a.set_ylabel(_label(schema, inn.series, 0, "ν"))
    extra = ", ± 3√S dotted" if inn.std is not None else ""
    a.set_title(f"{inn.name}: ν at each update{extra}", fontsize=9)
    a.legend(loc="best", fontsize=7, ncol=len(inn.components))


def fig_diagnostics(res, panels: list, title: str, events=None):
    """One panel per item of ``panels`` (:func:`diagnostic_panels`: a bias estimate, an innovation, or a
    declared series, each column a line named from the schema), labelled with its name, unit and description."""
    from viz.estimates import Innovation, Quantity

    if not panels:
        raise ValueError("diagnostics figure: expected at least one panel")
    plt = _plt()
    S = res.series
    t = np.asarray(S["t"], dtype=float).reshape(-1)
    schema = _schema(res)
    fig, ax = plt.subplots(len(panels), 1, figsize=_FIGSIZE, sharex=True, layout="constrained", squeeze=False)
    for a, item in zip(ax[:, 0], panels):
        if isinstance(item, Quantity):
            _panel_bias(a, t, item, schema)
        elif isinstance(item, Innovation):
            _panel_innovation(a, t, item, schema)
        else:
            _panel_series(a, t, S, item, schema)
        a.grid(alpha=0.3)
    mark_events(ax[:, 0], _events(res, events), label_axes=ax[:1, 0])
    ax[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"Diagnostics — {title}")
    return fig


def skipped_line(entries: list[tuple[str, str | None, str]]) -> str | None:
    """One line for every figure skipped: ``entries`` are (figure stem, variant label or None, reason);
    figures skipped for the same reason are named once, with the number of variants they were skipped for."""
    if not entries:
        return None
    groups: dict[str, dict[str, set]] = {}
    for stem, label, why in entries:
        groups.setdefault(why, {}).setdefault(stem, set()).add(label)
    parts = []
    for why, stems in groups.items():
        names = []
        for stem, labels in stems.items():
            n = len(labels - {None})
            names.append(f"{stem}.png" + (f" ({n} variant{'s' if n > 1 else ''})" if n else ""))
        parts.append(f"{', '.join(names)}: {why}")
    return "skipped " + "; ".join(parts)


def write_figures(runs: dict, out_dir: str | Path, name: str | None = None) -> dict:
    """Write the figures of ``runs`` (label → :class:`qsim.sim.Result`, one entry for a plain run) into
    ``out_dir`` (created if missing). File names are letters, digits, ``-`` and ``_`` (the variant's label
    through :func:`viz.marks.safe_name`). Returns ``{"dir", "files", "skipped": {file name: reason},
    "skipped_line": one line naming every skipped figure (None when none is)}``."""
    if not runs:
        raise ValueError("runs: expected at least one result, got none")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--plots: expected a folder, got the file {str(out)!r}")
    out.mkdir(parents=True, exist_ok=True)
    many = len(runs) > 1
    title = name or next(iter(runs.values())).scenario.name
    safe = unique_names(runs)
    files: list[str] = []
    skipped: dict[str, str] = {}
    entries: list[tuple[str, str | None, str]] = []
    events = {label: run_events(res) for label, res in runs.items()}
    for label, res in runs.items():
        sfx = f"_{safe[label]}" if many else ""
        sub = f"{title}, {label}" if many else title
        ev = events[label]
        _save(fig_position_attitude(res, sub, ev), out / f"fig3_position_attitude{sfx}.png", files)
        _save(fig_motors(res, sub, ev), out / f"fig4_motors{sfx}.png", files)
        view = estimator_view(res)  # one view of whichever estimator flew: every estimation figure reads it
        for stem, key, draw in (("estimate_vs_truth", "estimate", fig_estimate),
                                ("estimation_consistency", "consistency", fig_consistency)):
            why = view.missing(key)
            if why is None:
                _save(draw(res, sub, view, ev), out / f"{stem}{sfx}.png", files)
            else:
                skipped[f"{stem}{sfx}.png"] = why
                entries.append((stem, label if many else None, why))
        panels = diagnostic_panels(res, view)
        pages = [panels[i:i + DIAGNOSTICS_PER_PAGE] for i in range(0, len(panels), DIAGNOSTICS_PER_PAGE)]
        for p, page in enumerate(pages):
            psfx = f"_{p + 1}" if len(pages) > 1 else ""
            _save(fig_diagnostics(res, page, sub, ev), out / f"diagnostics{sfx}{psfx}.png", files)
        if not pages:
            why = view.missing("diagnostics")
            why = ("no block declared series with data (qsim.schema) and the loop ran on the true state (estimator off)"
                   if not view.flew else f"{why}, and no block declared series with data (qsim.schema)")
            skipped[f"diagnostics{sfx}.png"] = why
            entries.append(("diagnostics", label if many else None, why))
    _save(fig_tracking_errors(runs, title, events), out / "fig5_tracking_errors.png", files)
    _save(fig_path3d(runs, title), out / "fig6_path3d.png", files)
    return {"dir": str(out), "files": files, "skipped": skipped, "skipped_line": skipped_line(entries)}

"""What a campaign reports: per-point statistics of the chosen metrics, a table, and figures.

Per point and metric: n (runs with a value), mean, sample standard deviation, the 95 % confidence
interval of the mean (Student t) and the 2.5–97.5 % percentiles of the runs (where 95 % of runs lie).
Booleans count as 0/1 (the mean of ``crashed`` is the crash rate); None and NaN are left out; lists
are not tabulated (they stay in ``results.csv``). Failed runs are counted, not averaged.
"""

from __future__ import annotations

import fnmatch
import math
from pathlib import Path
from typing import Any, Sequence

import numpy as np

__all__ = ["resolve_metrics", "point_stats", "format_table", "write_summary_csv", "write_figures"]


def _scalar(v: Any) -> float | None:
    if isinstance(v, bool):
        return float(v)
    if isinstance(v, (int, float)) and math.isfinite(v):
        return float(v)
    return None


def resolve_metrics(patterns: Sequence[str], rows: Sequence[dict], exclude: Sequence[str] = ()) -> tuple[list[str], list[str]]:
    """Expand names and fnmatch patterns against the scalar metric columns of the ``ok`` rows.
    Returns (metrics, patterns that matched nothing)."""
    from qsim.campaign.store import FIXED_COLUMNS

    skip = set(FIXED_COLUMNS) | set(exclude)
    available: dict[str, None] = {}
    for r in rows:
        if r.get("status") != "ok":
            continue
        for k, v in r.items():
            if k not in skip and _scalar(v) is not None:
                available.setdefault(k, None)
    out: dict[str, None] = {}
    missing = []
    for pat in patterns:
        hits = [pat] if pat in available else sorted(k for k in available if fnmatch.fnmatchcase(k, pat))
        if not hits:
            missing.append(pat)
        for h in hits:
            out.setdefault(h, None)
    return list(out), missing


def point_stats(values: Sequence[Any], band=None) -> dict[str, Any]:
    """Statistics of one metric over the runs of one point."""
    # Student t's quantile from scipy.special (what scipy.stats.t.ppf computes, bit for bit): scipy.stats costs a
    # campaign's process about 0.6 s to import, once, after its last run
    from scipy.special import stdtrit

    x = np.array([v for v in (_scalar(v) for v in values) if v is not None], dtype=float)
    n = len(x)
    out: dict[str, Any] = {"n": n, "mean": None, "std": None, "ci95_lo": None, "ci95_hi": None,
                           "p2_5": None, "p97_5": None, "min": None, "max": None}
    if n == 0:
        return out
    out.update(mean=float(np.mean(x)), p2_5=float(np.percentile(x, 2.5)), p97_5=float(np.percentile(x, 97.5)),
               min=float(np.min(x)), max=float(np.max(x)))
    if n > 1:  # one run has no spread
        std = float(np.std(x, ddof=1))
        half = float(stdtrit(n - 1, 0.975)) * std / math.sqrt(n)
        out.update(std=std, ci95_lo=out["mean"] - half, ci95_hi=out["mean"] + half)
    if band is not None:
        out["in_band"] = float(np.mean((x >= band.lo) & (x <= band.hi)))
    return out


def _band_for(spec, metric: str):
    for pat, band in spec.bands.items():
        if pat == metric or fnmatch.fnmatchcase(metric, pat):
            return band
    return None


def summarize(spec, rows: Sequence[dict], metrics: Sequence[str]) -> list[dict[str, Any]]:
    """One record per (metric, point): the point's swept values, failures and the statistics."""
    by_point: dict[int, list[dict]] = {p.index: [] for p in spec.points}
    for r in rows:
        if r.get("point") in by_point:
            by_point[r["point"]].append(r)
    out = []
    for m in metrics:
        band = _band_for(spec, m)
        for p in spec.points:
            rs = by_point[p.index]
            ok = [r for r in rs if r.get("status") == "ok"]
            rec = {"metric": m, "point": p.index, "label": p.label, **dict(p.values),
                   "runs": len(rs), "failed": len(rs) - len(ok)}
            rec.update(point_stats([r.get(m) for r in ok], band))
            out.append(rec)
    return out


def _g(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "—"
    if v == 0:
        return "0"
    return f"{v:.4g}" if 1e-3 <= abs(v) < 1e5 else f"{v:.3e}"


def format_table(spec, summary: Sequence[dict]) -> str:
    """Per metric, one line per point: n, mean, std, 95 % CI of the mean, 2.5–97.5 % of runs (just the
    value when every point has one run)."""
    lines = []
    width = max([len(p.label) for p in spec.points] + [5])
    metrics = list(dict.fromkeys(rec["metric"] for rec in summary))
    single = all(rec["n"] <= 1 for rec in summary)
    if single:
        head = f"  {'point'.ljust(width)}  {'failed':>6}  {'value':>10}"
    else:
        head = (f"  {'point'.ljust(width)}  {'n':>4}  {'failed':>6}  {'mean':>10}  {'std':>10}  "
                f"{'95% CI of mean':>23}  {'2.5-97.5% of runs':>23}")
    for m in metrics:
        band = _band_for(spec, m)
        lines.append(m + (f"   (band {band.label}: [{_g(band.lo)}, {_g(band.hi)}])" if band else ""))
        lines.append(head + ("  in band" if band else ""))
        for rec in summary:
            if rec["metric"] != m:
                continue
            if single:
                line = f"  {rec['label'].ljust(width)}  {rec['failed']:>6}  {_g(rec['mean']):>10}"
            else:
                ci = f"[{_g(rec['ci95_lo'])}, {_g(rec['ci95_hi'])}]"
                pr = f"[{_g(rec['p2_5'])}, {_g(rec['p97_5'])}]"
                line = (f"  {rec['label'].ljust(width)}  {rec['n']:>4}  {rec['failed']:>6}  {_g(rec['mean']):>10}  "
                        f"{_g(rec['std']):>10}  {ci:>23}  {pr:>23}")
            if band and rec.get("in_band") is not None:
                line += f"  {rec['in_band']:7.1%}"
            lines.append(line)
    return "\n".join(lines)


def write_summary_csv(summary: Sequence[dict], path: str | Path) -> None:
    import csv

    from qsim.campaign.store import encode

    cols: dict[str, None] = {}
    for rec in summary:
        for k in rec:
            cols.setdefault(k, None)
    import io

    from qsim.campaign.store import write_atomic

    buf = io.StringIO(newline="")
    w = csv.writer(buf)
    w.writerow(list(cols))
    for rec in summary:
        w.writerow([encode(rec.get(c)) for c in cols])
    write_atomic(path, buf.getvalue())  # a crash leaves the old summary or the new one, never a part


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


FIGSIZE_IN, FIG_DPI = (9.0, 5.6), 120  # 1080 × 672 px


def _is_bool_metric(ok_rows: Sequence[dict], m: str) -> bool:
    vals = [r.get(m) for r in ok_rows if r.get(m) is not None]
    return bool(vals) and all(isinstance(v, bool) for v in vals)


def chi2_dof(metric: str) -> int | None:
    """The χ² dof of a run-mean NEES or NIS metric of the cascade (``nees_mean_ekf2``: 9 states, ``ekf1``: 6,
    ``nis_mean_ekf1/2``: the 3-dof vision measurement, as :mod:`qsim.campaign.consistency`), else None."""
    from qsim.campaign.consistency import FILTERS, NZ

    for name, n in FILTERS:
        if metric == f"nees_mean_{name}":
            return n
        if metric == f"nis_mean_{name}":
            return NZ
    return None


def mean_band(dof: int, runs: int, p: float = 0.95) -> tuple[float, float]:
    """The two-sided ``p`` band of the mean of ``runs`` independent χ²(dof) values, χ²(runs·dof)/runs: the
    band :mod:`qsim.campaign.consistency` holds the run-averaged NEES to (its ``band_full``)."""
    from scipy.stats import chi2

    q = ((1 - p) / 2, (1 + p) / 2)
    return tuple(float(chi2.ppf(x, runs * dof) / runs) for x in q)


def write_figures(spec, rows: Sequence[dict], summary: Sequence[dict], metrics: Sequence[str],
                  out_dir: str | Path, skipped: dict[str, str] | None = None) -> list[Path]:
    """One PNG per metric: metric vs the first swept key (one series per combination of the others;
    runs as dots, mean ± std, 2.5–97.5 % band), or a histogram when nothing is swept. A yes/no metric
    (``crashed``) is drawn as the fraction of runs. Axes carry names and units
    (:mod:`qsim.campaign.labels`). A metric that is the same in every run (no crash anywhere) gets no
    figure: its reason goes into ``skipped`` (figure name → why) when given; the table still lists it."""
    from matplotlib.figure import Figure  # no pyplot: no GUI backend, no global state

    from qsim.campaign.labels import key_axis, metric_axis, metric_name

    out_dir = Path(out_dir)
    paths = []
    skipped = {} if skipped is None else skipped
    ok = [r for r in rows if r.get("status") == "ok"]
    for m in metrics:
        fname = f"fig_{m}.png"
        values = [v for v in (_scalar(r.get(m)) for r in ok) if v is not None]
        if not values:
            skipped[fname] = f"no run has a value of {m}"
            continue
        if min(values) == max(values):
            skipped[fname] = f"every run has {m} = {_g(values[0])}: nothing to draw"
            continue
        is_bool = _is_bool_metric(ok, m)
        band = _band_for(spec, m)
        dof = chi2_dof(m) if band is None else None  # a run-mean NEES/NIS without a declared band: its χ² one
        if is_bool:
            ylabel, scale = f"fraction of runs: {metric_name(m)}", 1.0
        else:
            ylabel, scale = metric_axis(m, values + ([band.lo, band.hi] if band else []))
        fig = Figure(figsize=FIGSIZE_IN, layout="constrained")
        ax = fig.add_subplot()
        if not spec.dimensions:
            x = np.array(values) * scale
            if is_bool:
                frac = float(np.mean(x))
                ax.bar([0, 1], [1 - frac, frac], color=["tab:blue", "tab:red"], width=0.6)
                ax.set_xticks([0, 1], ["no", "yes"])
                ax.set_xlabel(metric_name(m))
                ax.set_ylabel("fraction of runs")
                ax.set_ylim(0, 1.05)
            else:
                ax.hist(x, bins=max(5, min(40, int(math.sqrt(len(x))) * 2)), color="tab:blue", alpha=0.75)
                lo, hi = np.percentile(x, [2.5, 97.5])
                ax.axvline(float(np.mean(x)), color="k", lw=1.5, label=f"mean {_g(float(np.mean(x)))}")
                ax.axvspan(lo, hi, color="tab:blue", alpha=0.12, label="2.5–97.5 % of runs")
                if band:
                    ax.axvline(band.lo * scale, color="tab:green", ls="--", lw=1.5, label=band.label)
                    ax.axvline(band.hi * scale, color="tab:green", ls="--", lw=1.5)
                if dof:
                    lo2, hi2 = mean_band(dof, len(x))
                    ax.axvspan(lo2 * scale, hi2 * scale, color="tab:green", alpha=0.18, lw=0,
                               label=f"χ²({dof}·N)/N 95 % band of the mean of N = {len(x)} runs "
                                     f"[{lo2:.3g}, {hi2:.3g}]")
                    ax.axvline(dof * scale, color="tab:green", ls="--", lw=1.2, label=f"{dof} (expected mean)")
                ax.set_xlabel(ylabel)
                ax.set_ylabel("runs")
                ax.legend(fontsize=9)
            ax.set_title(f"{spec.name}: {metric_name(m)}, {len(x)} runs", fontsize=11)
        else:
            d0 = spec.dimensions[0]
            xs_all = list({repr(v): v for v in d0.values}.values())  # unique, in order (lists too)
            numeric = all(_is_number(v) for v in xs_all)
            xlabel, xscale = key_axis(d0.key, xs_all if numeric else ())
            pos = ((lambda v: float(v) * xscale) if numeric else
                   (lambda v, _i={repr(v): i for i, v in enumerate(xs_all)}: _i[repr(v)]))
            groups: dict[tuple, list] = {}
            for p in spec.points:
                # list values (e.g. controller_settings.yaw_gains) as tuples, so they can key a group
                gkey = tuple((k, tuple(v) if isinstance(v, list) else v) for k, v in p.values[1:])
                groups.setdefault(gkey, []).append(p)
            recs = {rec["point"]: rec for rec in summary if rec["metric"] == m}
            span = (max(pos(v) for v in xs_all) - min(pos(v) for v in xs_all)) if len(xs_all) > 1 else 1.0
            ng = len(groups)
            for gi, (gkey, pts) in enumerate(groups.items()):
                color = f"C{gi % 10}"
                label = ", ".join(f"{key_axis(k)[0].split(' [')[0]} = {v}" for k, v in gkey) or None
                # side by side when several series share the x positions (dots and bars stay apart)
                shift = (gi - (ng - 1) / 2) * (0.012 * span if numeric else 0.1)
                px = [pos(p.values[0][1]) + shift for p in pts]
                order = np.argsort(px)
                xs = np.array(px)[order]
                rs = [recs[pts[i].index] for i in order]
                mean = np.array([np.nan if r["mean"] is None else r["mean"] for r in rs]) * scale
                if is_bool:
                    n = np.array([r["n"] for r in rs], dtype=float)
                    ax.plot(xs, mean, color=color, marker="o", ms=6, label=label,
                            linestyle="-" if numeric else "none")
                    for x0, f, k in zip(xs, mean, n):
                        ax.annotate(f"{int(round(f * k))}/{int(k)}", (x0, f), textcoords="offset points",
                                    xytext=(0, 7), ha="center", fontsize=8, color=color)
                    continue
                for p, x0 in zip(pts, px):
                    ys = [v * scale for v in (_scalar(r.get(m)) for r in ok if r.get("point") == p.index)
                          if v is not None]
                    jit = 0.004 * span if numeric else 0.03  # spread the dots beside their mean marker
                    ax.scatter(x0 + np.linspace(-jit, jit, len(ys)) if len(ys) > 1 else [x0] * len(ys), ys, s=14,
                               color=color, alpha=0.45, lw=0, zorder=3)
                std = np.array([np.nan if r["std"] is None else r["std"] for r in rs]) * scale
                ax.errorbar(xs, mean, yerr=std, color=color, marker="o", ms=5, capsize=4, label=label,
                            linestyle="-" if numeric else "none", zorder=2)  # no line between categories
                lo = np.array([np.nan if r["p2_5"] is None else r["p2_5"] for r in rs]) * scale
                hi = np.array([np.nan if r["p97_5"] is None else r["p97_5"] for r in rs]) * scale
                if numeric and len(xs) > 1:
                    ax.fill_between(xs, lo, hi, color=color, alpha=0.12, lw=0)
            if band and not is_bool:
                ax.axhline(band.lo * scale, color="tab:green", ls="--", lw=1.5, label=band.label)
                ax.axhline(band.hi * scale, color="tab:green", ls="--", lw=1.5)
            if dof and not is_bool:  # each point's mean over its N runs against χ²(dof·N)/N
                w = 0.04 * span if numeric else 0.3
                for gi, p in enumerate(pt for pts in groups.values() for pt in pts):
                    rec = recs.get(p.index)
                    if not rec or not rec["n"]:
                        continue
                    lo2, hi2 = mean_band(dof, int(rec["n"]))
                    x0 = pos(p.values[0][1])
                    ax.fill_between([x0 - w, x0 + w], lo2 * scale, hi2 * scale, color="tab:green", alpha=0.2, lw=0,
                                    label=f"χ²({dof}·N)/N 95 % band of the mean of a point's N runs"
                                    if gi == 0 else None)
                ax.axhline(dof * scale, color="tab:green", ls="--", lw=1.2, label=f"{dof} (expected mean)")
            if is_bool:
                ax.set_ylim(-0.05, 1.12)
            elif min(values) > 0 and max(values) / min(values) > 100:  # orders of magnitude apart (a failing point)
                ax.set_yscale("log")
            if not numeric:
                ax.set_xticks(range(len(xs_all)), [str(v) for v in xs_all])
            ax.set_xlabel(xlabel)
            ax.set_ylabel(ylabel)
            what = ("fraction of runs per point (count above each point)" if is_bool else
                    "mean ± std per point, shaded 2.5–97.5 % of runs, dots: runs")
            ax.set_title(f"{spec.name}: {metric_name(m)}\n{what}", fontsize=10)
            if any(label for label in ax.get_legend_handles_labels()[1]):
                ax.legend(fontsize=9, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside the axes, off the data
        ax.grid(alpha=0.3)
        path = out_dir / fname
        fig.savefig(path, dpi=FIG_DPI)
        paths.append(path)
    return paths

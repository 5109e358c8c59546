"""Robustness margins: how much of one effect the paper's stack survives (``campaigns/robustness_*.toml``).

A campaign with a ``[margins]`` table sweeps one effect's magnitude (its first ``[[sweep]]`` key) over
``seeds`` seeds per magnitude and reports, per magnitude, whether **every** seed still tracks (no crash and
max ‖ζ − ζ_d‖ ≤ the scenario's ``tracking_fail_m``) and whether the EKFs stay consistent (the verdict of
the campaign's ``[consistency]`` tests: time-wise ANEES / ANIS / whiteness, :mod:`qsim.campaign.consistency`).
The margin is the largest magnitude up to which every magnitude passes (magnitudes in order of severity),
and the first failing magnitude brackets it::

    [margins]
    effect = "steady wind speed"    # the row's name in the margins table
    unit = "m/s"
    magnitude = "norm"              # "value" (a number), "norm" (the length of a list value, e.g. wind.speed)
                                    # or "item:I,J" (value[I][J], e.g. "item:0,2": the first waypoint's height)
    worse = "higher"                # "higher" (default) or "lower" (e.g. hover height: lower is more severe)
    error_metric = "position_max_m" # plotted against the magnitude (default)

Results: ``margins.json`` in the campaign folder (the format below, read by :func:`margins_table`) and
``margin.png`` (the error against the magnitude, every run a dot, the worst run a line, the threshold and
the failure point marked). ``python -m qsim.campaign.margins DIR ...`` prints the Markdown margins table of
several campaign folders (the README's and docs/robustness.md's). Any effect (wind, faults, ...) adds a row
by a campaign with a ``[margins]`` table; nothing here is specific to one effect.

``margins.json``::

    {"format": 1, "campaign": NAME, "effect": ..., "unit": ..., "key": SWEPT KEY, "worse": "higher",
     "scenario": ..., "tracking_fail_m": 0.5, "seeds": [...], "root_seed": 0, "consistency": true,
     "points": [{"magnitude": m, "value": v, "runs": n, "failed_runs": k, "tracked": bool,
                 "tracking_failed_runs": j, "crashed_runs": c, "error_max": e, "error_mean": e,
                 "consistent": bool | null}, ...],
     "tracks_up_to": m | null, "first_tracking_failure": m | null,
     "consistent_up_to": m | null, "first_inconsistent": m | null}
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

__all__ = ["MarginsConfig", "parse_margins", "analyze_margins", "write_margin_figure", "format_margins",
           "margins_table", "FORMAT"]

FORMAT = 1
_KEYS = ("effect", "unit", "magnitude", "worse", "error_metric", "key")


@dataclass(frozen=True)
class MarginsConfig:
    effect: str
    unit: str = ""
    magnitude: str = "value"
    worse: str = "higher"
    error_metric: str = "position_max_m"
    key: str = ""  # the swept key (default: the first)

    def describe(self) -> dict:
        return asdict(self)


def parse_margins(table: Any, swept: Sequence[str], values: Mapping[str, Sequence[Any]] | None = None) -> MarginsConfig:
    """Validate a ``[margins]`` table against the swept keys and (``values``: swept key → its values) every value
    of the swept key, so a setting that does not fit the sweep fails before the first run, not after the last."""
    if not isinstance(table, Mapping):
        raise ValueError(f"margins: expected a table (effect, unit, magnitude, worse, error_metric), got {table!r}")
    for k in table:
        if k not in _KEYS:
            raise ValueError(f"margins: unknown key {k!r}; expected one of {', '.join(_KEYS)}")
    effect = table.get("effect")
    if not isinstance(effect, str) or not effect.strip():
        raise ValueError(f"margins.effect: expected the effect's name (a string), got {effect!r}")
    if not swept:
        raise ValueError("margins: expected a [[sweep]] of the effect's magnitude, got no sweep")
    key = table.get("key", swept[0])
    if key not in swept:
        raise ValueError(f"margins.key: expected one of the swept keys ({', '.join(swept)}), got {key!r}")
    cfg = MarginsConfig(effect=effect, unit=str(table.get("unit", "")), magnitude=table.get("magnitude", "value"),
                        worse=table.get("worse", "higher"), error_metric=table.get("error_metric", "position_max_m"),
                        key=key)
    if cfg.magnitude not in ("value", "norm") and not _item_path(cfg.magnitude):
        raise ValueError(f"margins.magnitude: expected 'value', 'norm' or 'item:I,J' (value[I][J], e.g. a "
                         f"waypoint's height), got {cfg.magnitude!r}")
    if cfg.worse not in ("higher", "lower"):
        raise ValueError(f"margins.worse: expected 'higher' or 'lower', got {cfg.worse!r}")
    if not isinstance(cfg.error_metric, str):
        raise ValueError(f"margins.error_metric: expected a metric name, got {cfg.error_metric!r}")
    from qsim.summary import check_metric_names

    check_metric_names("margins.error_metric", [cfg.error_metric], numeric=True)
    if values is not None and key in values:
        mags = []
        for v in values[key]:
            try:
                m = _magnitude(cfg, v)
            except (TypeError, ValueError, IndexError, KeyError):
                m = None
            if m is None or not math.isfinite(m):
                hint = {"value": "a number", "norm": "a list of numbers"}.get(cfg.magnitude, f"a nested list with "
                                                                               f"{cfg.magnitude[5:]} in it")
                raise ValueError(f"margins.magnitude: expected {hint} for magnitude = {cfg.magnitude!r} from every "
                                 f"value of the swept key {key!r}, got {v!r}")
            mags.append(m)
        if len(set(mags)) < 2:
            raise ValueError(f"margins.key: expected a sweep of at least 2 different magnitudes of {key!r} (a margin "
                             f"brackets a failure between two), got {sorted(set(mags))}")
    return cfg


def _item_path(text: Any) -> tuple[int, ...] | None:
    if not isinstance(text, str) or not text.startswith("item:"):
        return None
    try:
        return tuple(int(i) for i in text[5:].split(","))
    except ValueError:
        return None


def _magnitude(cfg: MarginsConfig, value: Any) -> float:
    if cfg.magnitude == "norm":
        return float(math.sqrt(sum(float(x) ** 2 for x in value)))
    path = _item_path(cfg.magnitude)
    if path:
        for i in path:
            value = value[i]
    return float(value)


def _num(v):
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def analyze_margins(spec, rows: Sequence[dict], verdicts: Sequence[dict] = ()) -> dict:
    """The margins of one campaign (see the module docstring for the format)."""
    cfg: MarginsConfig = spec.margins
    by_point: dict[int, list[dict]] = {p.index: [] for p in spec.points}
    for r in rows:
        if r.get("point") in by_point:
            by_point[r["point"]].append(r)
    consistent = {v.get("point"): v.get("consistent") for v in verdicts}
    pts = []
    for p in spec.points:
        value = dict(p.values)[cfg.key]
        rs = by_point[p.index]
        ok = [r for r in rs if r.get("status") == "ok"]
        errs = [e for e in (_num(r.get(cfg.error_metric)) for r in ok) if e is not None]
        tf = sum(1 for r in ok if r.get("tracking_failed") is True)
        cr = sum(1 for r in ok if r.get("crashed") is True)
        pts.append({
            "magnitude": _magnitude(cfg, value), "value": value, "runs": len(rs), "failed_runs": len(rs) - len(ok),
            "tracked": bool(ok) and len(ok) == len(rs) and tf == 0,
            "tracking_failed_runs": tf, "crashed_runs": cr,
            "error_max": max(errs) if errs else None, "error_mean": sum(errs) / len(errs) if errs else None,
            "errors": errs,
            "consistent": consistent.get(p.index) if verdicts else None,
        })
    pts.sort(key=lambda d: d["magnitude"], reverse=cfg.worse == "lower")
    out = {"format": FORMAT, "campaign": spec.name, "effect": cfg.effect, "unit": cfg.unit, "key": cfg.key,
           "worse": cfg.worse, "error_metric": cfg.error_metric, "scenario": spec.scenario_ref,
           "tracking_fail_m": spec.base.tracking_fail_m, "seeds_per_point": spec.seeds,
           "seeds": sorted({int(r["seed"]) for r in rows if "seed" in r}), "root_seed": spec.root_seed,
           "seed_mode": spec.seed_mode, "consistency": bool(verdicts), "points": pts}
    for name, test in (("tracks", "tracked"), ("consistent", "consistent")):
        up_to, first = None, None
        if name == "consistent" and not verdicts:
            out["consistent_up_to"], out["first_inconsistent"] = None, None
            continue
        for d in pts:
            if d[test]:
                up_to = d["magnitude"]
            else:
                first = d["magnitude"]
                break
        if name == "tracks":
            out["tracks_up_to"], out["first_tracking_failure"] = up_to, first
        else:
            out["consistent_up_to"], out["first_inconsistent"] = up_to, first
    return out


def _g(v) -> str:
    if v is None:
        return "—"
    return f"{v:.3g}"


def format_margins(m: dict) -> str:
    """The campaign's margins as text (printed by ``qsim sweep``)."""
    unit = f" {m['unit']}" if m["unit"] else ""
    lines = [f"margins of {m['effect']} ({m['key']}; worse = {m['worse']}; {m['seeds_per_point']} seeds per magnitude; "
             f"tracking fails above {m['tracking_fail_m']:g} m or on a crash)",
             f"  {'magnitude':>10}  {'tracked':>7}  {'failed/runs':>11}  {'max error [m]':>13}  {'mean error [m]':>14}"
             + ("  consistent" if m["consistency"] else "")]
    for d in m["points"]:
        line = (f"  {_g(d['magnitude']):>10}  {('yes' if d['tracked'] else 'NO'):>7}  "
                f"{d['tracking_failed_runs'] + d['failed_runs']:>5}/{d['runs']:<5}  {_g(d['error_max']):>13}  "
                f"{_g(d['error_mean']):>14}")
        if m["consistency"]:
            line += f"  {'yes' if d['consistent'] else 'NO':>10}"
        lines.append(line)
    lines.append(f"  tracks up to {_g(m['tracks_up_to'])}{unit} (first failure: {_g(m['first_tracking_failure'])}{unit})"
                 + (f"; EKFs consistent up to {_g(m['consistent_up_to'])}{unit} (first inconsistent: "
                    f"{_g(m['first_inconsistent'])}{unit})" if m["consistency"] else ""))
    return "\n".join(lines)


def write_margin_figure(m: dict, out_dir: str | Path) -> Path:
    """``margin.png``: the error metric against the magnitude, the threshold and the failure point."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.2), layout="constrained")
    ax = fig.add_subplot()
    xs = [d["magnitude"] for d in m["points"]]
    for d in m["points"]:
        ax.scatter([d["magnitude"]] * len(d["errors"]), d["errors"], s=10, color="tab:blue", alpha=0.4, lw=0)
    worst = [float("nan") if d["error_max"] is None else d["error_max"] for d in m["points"]]
    ax.plot(xs, worst, color="tab:blue", marker="o", ms=4, label="worst seed")
    ax.axhline(m["tracking_fail_m"], color="tab:red", ls="--", lw=1.2, label=f"tracking_fail_m = {m['tracking_fail_m']:g} m")
    if m["first_tracking_failure"] is not None:
        ax.axvline(m["first_tracking_failure"], color="tab:red", lw=1.5, alpha=0.6,
                   label=f"first failure at {_g(m['first_tracking_failure'])} {m['unit']}")
    for d in m["points"]:
        if not d["tracked"]:
            ax.scatter([d["magnitude"]], [d["error_max"] if d["error_max"] is not None else m["tracking_fail_m"]],
                       marker="x", s=60, color="tab:red", zorder=5)
    if m["consistency"]:
        bad = [d["magnitude"] for d in m["points"] if d["consistent"] is False]
        if bad:
            ax.scatter(bad, [0.0] * len(bad), marker="v", s=40, color="tab:orange", zorder=5,
                       label="EKFs inconsistent (χ² tests)")
    if m["worse"] == "lower":
        ax.invert_xaxis()
    ax.set_xlabel(f"{m['effect']} [{m['unit']}]" if m["unit"] else m["effect"])
    ax.set_ylabel(f"{m['error_metric']} [m]")
    ax.set_yscale("symlog", linthresh=0.01)
    ax.set_title(f"{m['campaign']}: {m['effect']}, {m['seeds_per_point']} seeds per magnitude", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    path = Path(out_dir) / "margin.png"
    fig.savefig(path, dpi=110)
    return path


def margins_table(folders: Sequence[str | Path]) -> str:
    """The Markdown margins table of campaign folders holding ``margins.json`` (one row per effect)."""
    lines = ["| effect | swept | tracks up to | first failure | EKFs consistent up to | first inconsistent | seeds |",
             "|---|---|---|---|---|---|---|"]
    for folder in folders:
        path = Path(folder) / "margins.json"
        if not path.is_file():
            raise ValueError(f"margins: expected {str(path)!r} (run the campaign first)")
        m = json.loads(path.read_text())
        u = f" {m['unit']}" if m["unit"] else ""
        mags = [d["magnitude"] for d in m["points"]]

        def cell(v):
            return "—" if v is None else f"{v:g}{u}"

        first = m["first_tracking_failure"]
        lines.append(
            f"| {m['effect']} | `{m['key']}` {min(mags):g}–{max(mags):g}{u} | "
            f"{cell(m['tracks_up_to'])} | {cell(first) if first is not None else 'none (beyond ' + cell(mags[-1]) + ')'} | "
            f"{cell(m['consistent_up_to']) if m['consistency'] else 'not tested'} | "
            f"{(cell(m['first_inconsistent']) if m['first_inconsistent'] is not None else 'none') if m['consistency'] else '—'} | "
            f"{m['seeds_per_point']} (root {m['root_seed']}) |")
    return "\n".join(lines)


def main(argv=None) -> int:
    import sys

    args = sys.argv[1:] if argv is None else argv
    if not args:
        print("usage: python -m qsim.campaign.margins RESULT_DIR [RESULT_DIR ...]", file=sys.stderr)
        return 2
    try:
        print(margins_table(args))
    except ValueError as exc:
        print(f"qsim: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Controllers compared: campaigns/controllers.toml on point, path and spiral, one table and one figure.

    python campaigns/controllers.py [--out DIR] [--workers N] [--figure PNG] [--table MD]

Prints the table (max and RMS tracking error, saturation, estimator off / on) and writes the figure (default
docs/controllers.png) and the table (default: printed only)."""

from __future__ import annotations

import argparse
import tomllib
from pathlib import Path

HERE = Path(__file__).resolve().parent
SPEC = HERE / "controllers.toml"
TASKS = ("point", "path", "spiral")
LABELS = {"full": "backstepping full", "simplified": "backstepping simplified", "se3": "SE(3)"}


def run(out: str, workers: int | None) -> list[dict]:
    from qsim.campaign import run_campaign
    from qsim.campaign.spec import parse_spec

    rows = []
    for task in TASKS:
        data = tomllib.loads(SPEC.read_text())
        data["scenario"], data["name"] = task, f"controllers_{task}"
        spec = parse_spec(data, base_dir=HERE, source=str(SPEC))
        res = run_campaign(spec, Path(out) / task, workers=workers, force=True, quiet=True, figures=False)
        rows += [{**r, "task": task} for r in res.rows]
    return rows


def table(rows: list[dict]) -> str:
    def mm(v):
        return "—" if v in (None, "") or v != v else f"{1e3 * float(v):.1f}"

    out = ["| task | controller | estimator | max error [mm] | RMS error [mm] | saturated [%] | estimate RMS [mm] |",
           "|---|---|---|---:|---:|---:|---:|"]
    for r in rows:
        crashed = " (crashed)" if str(r.get("crashed")) in ("True", "true", "1") else ""
        sat = float(r["saturation_fraction"]) * 100.0
        out.append(f"| {r['task']} | {LABELS[r['controller']]} | {'on' if str(r['estimator']) in ('True', 'true') else 'off'} "
                   f"| {mm(r['position_max_m'])}{crashed} | {mm(r['position_rms_m'])} | {sat:.1f} | "
                   f"{mm(r.get('est_position_rms_m'))} |")
    return "\n".join(out)


def figure(rows: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    ctrls = list(LABELS)
    w = 0.26
    for ax, est in zip(axes, (False, True)):
        for i, c in enumerate(ctrls):
            vals = []
            for task in TASKS:
                r = [r for r in rows if r["task"] == task and r["controller"] == c
                     and (str(r["estimator"]) in ("True", "true")) == est]
                vals.append(1e3 * float(r[0]["position_max_m"]) if r else np.nan)
            ax.bar(np.arange(len(TASKS)) + (i - 1) * w, vals, w, label=LABELS[c])
        ax.set_xticks(range(len(TASKS)), TASKS)
        ax.set_title(f"estimator {'on' if est else 'off (true state)'}")
        ax.set_yscale("log")
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("max tracking error ‖ζ − ξ_d‖ [mm]")
    axes[0].legend()
    fig.suptitle("Backstepping (Section 4.2) vs geometric SE(3) control on MuJoCo")
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/controllers", help="campaign folder (default results/controllers)")
    ap.add_argument("--workers", type=int, default=None, help="local worker processes (default: all cores)")
    ap.add_argument("--figure", default=str(HERE.parent / "docs" / "controllers.png"), help="output PNG")
    ap.add_argument("--table", default=None, help="also write the table (Markdown) here")
    args = ap.parse_args(argv)
    rows = run(args.out, args.workers)
    text = table(rows)
    print(text)
    if args.table:
        Path(args.table).write_text(text + "\n")
    figure(rows, args.figure)
    return 1 if any(r.get("status") == "error" for r in rows) else 0


if __name__ == "__main__":
    raise SystemExit(main())

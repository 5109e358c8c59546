"""Robustness margins per controller: the robustness campaigns flown by each controller, one table controllers × effects.

    python campaigns/robustness_controllers.py [--out DIR] [--workers N] [--table MD] [--only NAME ...]

For each controller of :data:`CONTROLLERS` and each campaign of :data:`EFFECTS` (``campaigns/robustness_*.toml``:
``path`` for 20 s on both EKFs, the same seeds, overrides and consistency tests as the shipped campaign) the campaign
runs with the controller's overrides, its sweep extended by :data:`EXTRA` (magnitudes beyond the shipped grid, for
the controllers that survive its largest), into ``DIR/CONTROLLER/CAMPAIGN`` (``margins.json`` there). The table
(printed, and written to ``--table``) has one row per controller and per effect the first failing magnitude (the
largest magnitude every seed still tracks within ``tracking_fail_m`` = 0.5 m in parentheses). docs/robustness.md
has the measured table.
"""

from __future__ import annotations

import argparse
import json
import tomllib
from pathlib import Path

HERE = Path(__file__).resolve().parent

# label, overrides (on top of each campaign's)
CONTROLLERS = {
    "backstepping": ("backstepping (full, the paper's)", {"controller": "backstepping"}),
    "integral": ("integral backstepping", {"controller": "backstepping", "controller_settings.variant": "integral"}),
    "se3": ("SE(3)", {"controller": "se3"}),
    "se3_integral": ("SE(3) + integral (k_i = 1 1/s³)", {"controller": "se3", "controller_settings.integral_gain": 1.0}),
    "pd": ("PD example (`examples/pd.py`)", {"controller": "examples.pd:PDController"}),
}
# effect column, campaign
EFFECTS = {
    "steady wind": "robustness_wind",
    "gust": "robustness_gust",
    "turbulence": "robustness_turbulence",
    "rotor drag": "robustness_rotor_drag",
    "payload": "robustness_payload",
    "motor loss": "robustness_motor_loss",
}
# magnitudes appended to the shipped grids
EXTRA = {
    "robustness_wind": [[5.0, 0.0, 0.0], [6.0, 0.0, 0.0], [8.0, 0.0, 0.0]],
    "robustness_payload": [0.4, 0.5, 0.6],
    "robustness_motor_loss": [0.9, 0.85, 0.8],
}


def spec_for(campaign: str, controller: str):
    from qsim.campaign.spec import parse_spec

    path = HERE / f"{campaign}.toml"
    data = tomllib.loads(path.read_text())
    data["name"] = f"{campaign}_{controller}"
    data["overrides"] = {**data.get("overrides", {}), **CONTROLLERS[controller][1]}
    data["sweep"][0]["values"] = list(data["sweep"][0]["values"]) + EXTRA.get(campaign, [])
    return parse_spec(data, base_dir=HERE, source=str(path))


def run(out: Path, workers: int | None, only: list[str]) -> None:
    from qsim.campaign import run_campaign

    for controller in only or CONTROLLERS:
        for campaign in EFFECTS.values():
            dest = out / controller / campaign
            res = run_campaign(spec_for(campaign, controller), dest, workers=workers, force=True, quiet=True,
                               figures=False)
            m = res.margins
            print(f"{controller:14s} {campaign:24s} tracks up to {m['tracks_up_to']}, first failure "
                  f"{m['first_tracking_failure']} ({res.wall_time_s:.0f} s)", flush=True)


def _cell(m: dict) -> str:
    u = f" {m['unit']}" if m["unit"] else ""

    def g(v):
        return f"{v:g}{u}"

    first, up = m["first_tracking_failure"], m["tracks_up_to"]
    mags = [d["magnitude"] for d in m["points"]]
    if first is None:
        return f"none ≤ {g(mags[-1])}"
    return f"**{g(first)}** ({'—' if up is None else g(up)})"


def table(out: Path, only: list[str]) -> str:
    cols = list(EFFECTS)
    lines = ["| controller | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    seeds = {}
    for controller in only or CONTROLLERS:
        cells = []
        for campaign in EFFECTS.values():
            m = json.loads((out / controller / campaign / "margins.json").read_text())
            seeds[campaign] = (m["seeds_per_point"], m["root_seed"], m["seeds"])
            cells.append(_cell(m))
        lines.append(f"| {CONTROLLERS[controller][0]} | " + " | ".join(cells) + " |")
    lines.append("")
    lines.append("Seeds per magnitude (root seed): " + ", ".join(
        f"{e} {seeds[c][0]} ({seeds[c][1]})" for e, c in EFFECTS.items() if c in seeds) + ".")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/robustness_controllers")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--table", default=None, help="also write the Markdown table here")
    ap.add_argument("--only", nargs="*", default=[], choices=list(CONTROLLERS))
    ap.add_argument("--table-only", action="store_true", help="tabulate earlier results, run nothing")
    a = ap.parse_args(argv)
    out = Path(a.out)
    if not a.table_only:
        run(out, a.workers, a.only)
    text = table(out, a.only)
    print(text)
    if a.table:
        Path(a.table).write_text(text + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

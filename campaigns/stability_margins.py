"""The README's table of stability margins: the paper's backstepping, SE(3) and the PD example, estimator off and
on, at the hover trim and at a point of `path`, from `qsim analyze`'s linearisation of the loop on MuJoCo.

    python campaigns/stability_margins.py [--json FILE]

Per row: the loop's spectral radius over its common period, the loop-at-a-time margins at motor 1's voltage (gain;
phase, delay and disk where the loop is sampled once per period there, i.e. estimator off) and at the vision input's
x channel (estimator on: the camera's position, sampled once per common period), and the delay margin of the motor
link (all four voltages delayed; bisection on the linearised loop). Prints a markdown table.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time

PATH_AT = 12.0  # s: path's second leg, climbing and turning (1 m/s)
ROWS = [(c, e, p) for c in ("backstepping", "se3", "examples.pd:PDController") for e in (False, True)
        for p in ("hover", "path")]


def row(controller: str, estimator: bool, point: str) -> dict:
    from qsim.analysis import broken_loop, linearize, link_delay_margin, margins
    from qsim.scenario_lookup import load_scenario

    name, at = ("point", None) if point == "hover" else ("path", PATH_AT)
    sc = load_scenario(name).with_overrides({"controller": controller, "estimator": estimator}, variants=())
    lin = linearize(sc, at=at)
    out = {"controller": controller, "estimator": estimator, "point": point, "rho": lin.spectral_radius,
           "periods": lin.periods, "states": len(lin.names)}
    out["motor1"] = margins(broken_loop(sc, "motor1", at=at, lin=lin))
    if estimator:
        out["vision_x"] = margins(broken_loop(sc, "vision:x", at=at, lin=lin))
    out["motor_link"] = link_delay_margin(sc, at=at)
    return out


def _fmt_gain(m):
    lo = "0" if m["gain_lower"] < 1e-3 else f"{m['gain_lower']:.2f}"
    return f"×{lo} … ×{m['gain_upper']:.2f}"


def _fmt_freq(m):
    if m["phase_margin_deg"] is None:
        return "—"
    return (f"{m['phase_margin_deg']:.0f}°, {m['delay_margin_s'] * 1e3:.0f} ms, α = {m['disk_margin']:.2f}")


def table(rows) -> str:
    lines = ["| controller | estimator | point | ρ (N) | motor 1: gain | motor 1: phase, delay, disk | vision x: gain | "
             "vision x: phase, delay, disk | motor link delay margin |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        v = r.get("vision_x")
        d = r["motor_link"]["delay_margin_s"]
        lines.append(f"| {r['controller'].split(':')[-1]} | {'on' if r['estimator'] else 'off'} | "
                     f"{'hover' if r['point'] == 'hover' else f'path, t = {PATH_AT:g} s'} | {r['rho']:.4f} ({r['periods']}) | "
                     f"{_fmt_gain(r['motor1'])} | {_fmt_freq(r['motor1'])} | {_fmt_gain(v) if v else '—'} | "
                     f"{_fmt_freq(v) if v else '—'} | {'> 500 ms' if math.isinf(d) else f'{d * 1e3:.0f} ms'} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", help="also write the rows as JSON")
    args = ap.parse_args(argv)
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    rows = []
    t0 = time.time()
    for c, e, p in ROWS:
        rows.append(row(c, e, p))
        print(f"  {c} estimator {'on' if e else 'off'} {p}: {time.time() - t0:.0f} s", file=sys.stderr, flush=True)
    print(f"measured {time.strftime('%Y-%m-%d')}, commit {commit or '?'}, mujoco plant, seed 0\n")
    print(table(rows))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1, default=str)
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""The ``qsim`` command line.

User mistakes (bad parameters, a missing or malformed file, an unknown key) print one line,
``qsim: error: ...``, and exit with code 2; no traceback. Set ``QSIM_DEBUG=1`` to see one anyway.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

__all__ = ["main", "main_for", "build_parser", "add_run_args", "scenario_from_args", "view_from_args"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (argparse prints usage first by default)
        self.exit(2, f"qsim: error: {message}\n")


def _params_from_args(args):
    from qsim.params import load_params
    from qsim.values import parse_assignments

    overrides = {key.removeprefix("params."): v for key, v in parse_assignments(args.set or []).items()}
    base = args.params
    toml_file = None
    if base not in ("paper", "coherent"):
        toml_file, base = base, "paper"
    return load_params(base, overrides, toml_file)


def add_run_args(ap: argparse.ArgumentParser) -> None:
    """The options of ``qsim run`` (and of a scenario script's ``main``) after the scenario."""
    ap.add_argument("--duration", type=float, help="simulated time in s (default: the scenario's)")
    ap.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    ap.add_argument("--plant", choices=("mujoco", "analytic"), help="plant (default: the scenario's, mujoco)")
    ap.add_argument("--controller", metavar="NAME",
                    help="controller: backstepping (the paper's; full and simplified name its variants), se3, a "
                         "registered name, or module:Class for your own (e.g. examples.pd:PDController)")
    ap.add_argument("--params", choices=("paper", "coherent"), help="parameter set for plant and controller")
    ap.add_argument("--estimator", metavar="on|off|NAME",
                    help="on: fly on the EKFs fed by the sensors; off: on the true state; NAME: on that estimator "
                         "(cascade, truth, complementary, a registered name or module:Class) (default: the scenario's)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a scenario key, e.g. --set filter_pole=2 --set params.vehicle.m=1.5 "
                         "--set controller_params.rotor.d=2.813e-7 (repeatable)")
    ap.add_argument("--summary", metavar="FILE.json", help="write the summary as JSON")
    ap.add_argument("--profile", action="store_true",
                    help="time each block (plant, sensors, estimator, guidance, controller) per control period")
    ap.add_argument("--precision", choices=("float64", "float32"),
                    help="controller and EKFs in this precision (float32: the summary adds the difference to float64)")
    ap.add_argument("--series-rate", type=float, metavar="HZ",
                    help="long runs: keep (and record) the series at HZ, a whole divisor of the control rate; the "
                         "summary stays exact and memory stays bounded (default: every control sample)")
    ap.add_argument("--quiet", action="store_true", help="print nothing but errors")
    g = ap.add_argument_group("looking at the run (nothing is recorded unless asked)")
    g.add_argument("--record", metavar="FILE.rrd", help="write a rerun recording, headless; open it with: qsim view FILE.rrd (no display needed)")
    g.add_argument("--spawn", action="store_true", help="stream the run to a native rerun viewer (needs a display)")
    g.add_argument("--serve", action="store_true", help="host a rerun web viewer and stream the run to it; Ctrl-C stops it")
    g.add_argument("--bind", default="127.0.0.1", metavar="ADDR",
                   help="address --serve listens on (default 127.0.0.1: this machine only)")
    g.add_argument("--connect", metavar="URL", help="stream the run to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy")
    g.add_argument("--plots", metavar="DIR", help="write the report figures (PNG, cf. the paper's Fig. 3-6) into DIR")
    g.add_argument("--tum", metavar="DIR",
                   help="write the true and estimated trajectories in TUM format (timestamp tx ty tz qx qy qz qw) "
                        "into DIR, e.g. for evo_ape tum DIR/NAME_truth.txt DIR/NAME_estimate.txt")


def scenario_from_args(sc, args):
    """``sc`` with the ``qsim run`` options of ``args`` applied (``--set`` items, then the named options)."""
    from qsim.values import parse_assignments

    ov = parse_assignments(args.set)
    for key in ("duration", "plant", "controller", "params", "estimator", "precision", "series_rate"):
        v = getattr(args, key, None)
        if v is not None:
            ov[key] = v
    if args.seed is not None and args.seed < 0:
        raise ValueError(f"--seed: expected a non-negative integer, got {args.seed}")
    return sc.with_overrides(ov) if ov else sc


def view_from_args(args):
    """The ``--record/--spawn/--serve/--connect/--plots`` options, or None when none is given."""
    if not any(getattr(args, k, None) for k in ("record", "spawn", "serve", "connect", "plots")) \
            and getattr(args, "bind", "127.0.0.1") == "127.0.0.1":
        return None
    from viz.options import ViewOptions

    return ViewOptions.from_args(args)


def _add_param_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--params", default="paper", metavar="paper|coherent|FILE.toml",
                   help="parameter set, or a TOML file of overrides (default: paper)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override one parameter, e.g. --set vehicle.m=1.5 or --set rotor.d=2.813e-7")


def _cmd_crosscheck(args) -> int:
    from qsim.crosscheck import CHECKS, format_table, rows_to_json, run_crosscheck

    from qsim.outputs import check_file_target

    if args.json:
        check_file_target("--json", args.json)
    params = _params_from_args(args)
    for name in args.only or []:
        if name not in CHECKS:
            raise ValueError(f"--only: expected one of {', '.join(CHECKS)}, got {name!r}")
    if not 1e-6 <= args.dt <= 0.1:  # also NaN and inf
        raise ValueError(f"--dt: expected a physics step in [1e-06, 0.1] s, got {args.dt}")
    rows = run_crosscheck(params, args.dt, args.only, args.model)
    print(f"qsim crosscheck: parameter set '{params.name}', physics step {args.dt * 1e3:g} ms")
    print(format_table(rows))
    failed = [r for r in rows if r.passed is False]
    print(f"\n{len(rows) - len(failed)} of {len(rows)} rows pass or are reported"
          + (f"; {len(failed)} FAIL" if failed else ""))
    if args.json:
        Path(args.json).write_text(json.dumps({"params": params.to_dict(), "dt": args.dt, "rows": rows_to_json(rows)},
                                              indent=2, ensure_ascii=False))
        print(f"wrote {args.json}")
    return 1 if failed else 0


def _cmd_bench(args) -> int:
    from qsim.bench import format_bench, run_bench

    from qsim.outputs import check_file_target

    if not 0.01 <= args.seconds <= 3600:  # also NaN and inf; below one control period nothing is timed
        raise ValueError(f"--seconds: expected a duration in [0.01, 3600] s, got {args.seconds}")
    if not 1 <= args.repeats <= 1000:
        raise ValueError(f"--repeats: expected an integer in [1, 1000], got {args.repeats}")
    if args.no_startup and args.startup_only:
        raise ValueError("--no-startup: expected at most one of --no-startup and --startup-only, got both")
    if args.json:
        check_file_target("--json", args.json)
    from qsim.jitcache import announce_compiles

    announce_compiles()  # a cold cache compiles in the warm-up runs, never inside a timed one: say so
    res = run_bench(args.seconds, args.repeats, record=args.record, campaign=args.campaign,
                    startup=not args.no_startup, loops=not args.startup_only)
    print(format_bench(res))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
        print(f"wrote {args.json}")
    return 0


def _cmd_analyze(args) -> int:
    import math

    from qsim.analysis import LeftTrim, PluginCrashed
    from qsim.outputs import check_file_target
    from qsim.scenario_lookup import load_scenario

    if args.json:
        check_file_target("--json", args.json)
    if args.settle is not None and not (math.isfinite(args.settle) and args.settle >= 0):
        raise ValueError(f"--settle: expected a non-negative time [s], got {args.settle}")
    sc = load_scenario(args.scenario)
    args.duration = args.precision = args.series_rate = None
    sc = scenario_from_args(sc, args)
    try:
        return _analyze(args, sc)
    except PluginCrashed as e:  # a plugin's failure is the run's verdict, as in qsim run
        print(f"CRASHED: {str(e).removeprefix('analyze: ')} (while the loop flew for the linearisation)")
        return 1
    except LeftTrim as e:
        print(f"UNSTABLE: {str(e).removeprefix('analyze: ')} (a shorter --settle gives its eigenvalues with the "
              f"estimator's covariances not yet settled)")
        return 1


def _analyze(args, sc) -> int:
    import json
    import math

    from qsim.analysis import VISION_CHANNELS, broken_loop, link_delay_margin, linearize, margins, modes

    lin = linearize(sc, seed=args.seed, at=args.at, settle_s=args.settle)
    ms = modes(lin)
    where = (f"the state at t = {lin.point.k0 * lin.control_dt:g} s of the run (frozen time)" if lin.at is not None
             else "the hover trim at the first waypoint")
    period = (f"one control period (T = {lin.Ts * 1e3:g} ms)" if lin.periods == 1 else
              f"its common period ({lin.periods} control periods, T = {lin.Ts * 1e3:g} ms)")
    print(f"qsim analyze {sc.name}: the closed loop over {period} about {where}, {len(lin.names)} states; "
          f"{'motion over T' if lin.at is not None else 'trim residual'} {lin.residual:.1e}")
    if lin.covariance_change is not None:
        print(f"estimator on: its covariances frozen at t = {lin.point.k0 * lin.control_dt:g} s (relative change over "
              f"the last second {lin.covariance_change:.1e})")
    shown = ms if args.all_modes or len(ms) <= 20 else ms[:20]
    print(f"{'eigenvalue':>26}  {'|λ|':>8}  {'damping':>8}  {'τ [s]':>8}  mode")
    for m in shown:
        re_, im = m["eigenvalue"]
        z = "—" if m["damping"] is None else f"{m['damping']:.3f}"
        tau = "—" if m["time_constant_s"] is None else f"{m['time_constant_s']:.3g}"
        alt = " (alternating)" if m["alternating"] else ""
        print(f"{re_:+12.6f} {im:+12.6f}j  {m['magnitude']:8.5f}  {z:>8}  {tau:>8}  {m['mode']}{alt}")
    if len(shown) < len(ms):
        print(f"... {len(ms) - len(shown)} more (--all-modes, or --json)")
    found, broken = [], []
    if args.margins and lin.stable:
        points = [f"motor{i}" for i in (1, 2, 3, 4)]
        if sc.estimator and "vision" in sc.sensor_configs() and sc.sensor_configs()["vision"].enabled:
            points += [f"vision:{c}" for c in VISION_CHANNELS]
        print("loop-at-a-time margins (the loop broken at one signal, the others closed):")
        for p in points:
            bl = broken_loop(sc, p, seed=args.seed, at=args.at, settle_s=args.settle, lin=lin)
            m = margins(bl)
            broken.append(bl)
            found.append(m)
            print("  " + _margin_line(m))
    delay = None
    if args.delay_margin and lin.stable:
        delay = link_delay_margin(sc, "motors", seed=args.seed, settle_s=args.settle, at=args.at)
        d = delay["delay_margin_s"]
        print(f"delay margin of the motor link (all four voltages delayed): {'beyond ' + format(delay['stable_up_to_s'], 'g') + ' s' if math.isinf(d) else format(d * 1e3, 'g') + ' ms'} "
              f"(the linearised loop with the link's messages as shift states, latency on the {sc.physics_dt * 1e3:g} ms grid)")
    files = []
    if args.plots:
        from viz.loop_figures import write_loop_figures

        files = write_loop_figures(args.plots, lin, broken, found, sc.name)
        print(f"figures: {len(files)} written to {args.plots}")
    lam = lin.dominant()
    verdict = "STABLE" if lin.stable else "UNSTABLE"
    print(f"{verdict}: spectral radius {lin.spectral_radius:.6f} (dominant {lam.real:+.6f}{lam.imag:+.6f}j)")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"scenario": sc.name, "Ts": lin.Ts, "control_dt": lin.control_dt, "periods": lin.periods,
                       "at": lin.at, "states": list(lin.names), "stable": lin.stable,
                       "spectral_radius": lin.spectral_radius, "residual": lin.residual,
                       "covariance_change": lin.covariance_change,
                       "eigenvalues": [m["eigenvalue"] for m in ms], "modes": ms, "margins": found,
                       "motor_link_delay_margin": delay, "figures": files, "A": lin.A.tolist()},
                      f, indent=1, default=_json_number)
        print(f"written to {args.json}")
    return 0 if lin.stable else 1


def _json_number(v):
    """JSON for what json cannot write itself: numpy scalars as numbers, inf as a string."""
    try:
        f = float(v)
    except (TypeError, ValueError):
        return str(v)
    return f if f == f and abs(f) != float("inf") else str(f)


def _margin_line(m: dict) -> str:
    up, lo = m["gain_upper"], m["gain_lower"]
    g = f"gain ×{lo:.3g} … ×{up:.3g}" if up != float("inf") else f"gain ×{lo:.3g} … ∞"
    if lo < 1e-3:
        g = g.replace(f"×{lo:.3g}", "×0")
    parts = [f"{m['where']:<11} {g}"]
    if m["phase_margin_deg"] is not None:
        parts.append(f"phase {m['phase_margin_deg']:.1f}° at {m['crossover_rad_s']:.3g} rad/s")
        parts.append(f"delay {m['delay_margin_s'] * 1e3:.0f} ms")
    if m["disk_margin"] is not None:
        parts.append(f"disk α = {m['disk_margin']:.3f} (×{m['disk_gain'][0]:.2f} … ×{m['disk_gain'][1]:.2f}, "
                     f"±{m['disk_phase_deg']:.1f}°)")
    text = ", ".join(parts)
    if m["note"]:
        text += f" ({m['note'].split(':')[0]}: gain margins only)"
    return text


def _cmd_run(args) -> int:
    from qsim.runner import run_exit_code, run_scenario
    from qsim.scenario_lookup import load_scenario

    sc = scenario_from_args(load_scenario(args.scenario), args)
    if not args.quiet:
        from qsim.jitcache import announce_compiles

        announce_compiles()
    out = run_scenario(sc, seed=args.seed, summary=args.summary, quiet=args.quiet, view=view_from_args(args),
                       profile=args.profile, tum=args.tum)
    return run_exit_code(sc, out)


def _cmd_view(args) -> int:
    from qsim.outputs import check_file_target
    from viz import view

    for flag, target in (("--screenshot", args.screenshot), ("--json", args.json)):
        if target:
            check_file_target(flag, target)
    if args.screenshot is None:
        for flag, given in (("--wait", args.wait is not None), ("--size", args.size is not None),
                            ("--json", args.json is not None)):
            if given:
                raise ValueError(f"{flag}: only used with --screenshot, got {flag} without it")
        if view.has_display():
            return view.open_native(args.file)
        view.serve(args.file, print_url=lambda line: print(line, flush=True))
        return 0
    shown = view.screenshot(args.file, args.screenshot, wait_s=120.0 if args.wait is None else args.wait,
                            size=view.parse_size(args.size or "x".join(map(str, view.DEFAULT_SIZE))),
                            progress=lambda line: print(f"qsim view: {line}", file=sys.stderr, flush=True))
    print(shown.summary())
    print(f"screenshot written to {args.screenshot} ({shown.size[0]}x{shown.size[1]})")
    if args.json:
        Path(args.json).write_text(shown.to_json())
        print(f"wrote {args.json}")
    return 0 if shown.loaded else 1


def _cmd_compile(args) -> int:
    from qsim.jitcache import compile_all

    got = compile_all(progress=lambda line: print(f"qsim compile: {line}", file=sys.stderr, flush=True))
    if got["compiled"]:
        print(f"qsim compile: {got['compiled']} functions compiled in {got['seconds']:.0f} s of compiling, "
              f"{got['wall_s']:.0f} s in all ({got['runs']} short runs of the shipped scenarios); later processes "
              f"load them from the cache")
    else:
        print(f"qsim compile: nothing to compile, the cache is warm ({got['runs']} short runs in {got['wall_s']:.1f} s)")
    return 0


def _cmd_list(args) -> int:
    from qsim.scenario_lookup import list_scenarios

    items = list_scenarios()
    w = max(map(len, items), default=0)
    for name, desc in items.items():
        print(f"{name.ljust(w)}  {desc}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = _Parser(prog="qsim", description="Quadrotor backstepping/EKF testbed on MuJoCo")
    sub = ap.add_subparsers(dest="command", required=True, parser_class=_Parser)

    cc = sub.add_parser("crosscheck", help="analytic model vs MuJoCo, effect by effect")
    _add_param_args(cc)
    cc.add_argument("--dt", type=float, default=1e-3, help="physics step in s (default 0.001)")
    cc.add_argument("--only", action="append", metavar="CHECK", help="run only this check (repeatable)")
    cc.add_argument("--model", default=None, metavar="FILE.xml", help="MJCF file (default models/quadrotor.xml)")
    cc.add_argument("--json", metavar="FILE", help="write the table as JSON")
    cc.set_defaults(func=_cmd_crosscheck)

    r = sub.add_parser("run", help="run a scenario headless and print its metrics summary")
    r.add_argument("scenario", help="built-in name (see qsim list) or a path to a scenario script")
    add_run_args(r)
    r.set_defaults(func=_cmd_run)

    an = sub.add_parser("analyze", help="linearise the closed loop on the physics about the hover trim (or a point of "
                                         "the run): eigenvalues, their modes, and loop-at-a-time margins")
    an.add_argument("scenario", help="built-in name (see qsim list) or a path to a scenario script")
    an.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    an.add_argument("--plant", choices=("mujoco", "analytic"), help="plant (default: the scenario's, mujoco)")
    an.add_argument("--controller", metavar="NAME", help="controller, as for qsim run")
    an.add_argument("--params", choices=("paper", "coherent"), help="parameter set for plant and controller")
    an.add_argument("--estimator", metavar="on|off|NAME", help="estimator, as for qsim run (default: the scenario's)")
    an.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a scenario key")
    an.add_argument("--at", type=float, metavar="T", help="linearise at the state of the run at time T [s] (frozen "
                                                          "time) instead of the hover trim at the first waypoint")
    an.add_argument("--settle", type=float, metavar="S", help="estimator on, at the trim: fly S seconds first so "
                                                              "its covariances settle (default 600)")
    an.add_argument("--json", metavar="FILE", help="write the eigenvalues ([re, im]), modes, margins and the matrix "
                                                   "as JSON")
    an.add_argument("--margins", action="store_true",
                    help="also the loop-at-a-time margins (gain, phase, delay, disk) at each motor voltage and, with "
                         "the estimator on, at each vision channel (a stable loop only)")
    an.add_argument("--delay-margin", action="store_true",
                    help="also the motor link's delay margin: the latency of all four voltages at which the loop "
                         "becomes unstable (bisection on the linearised loop)")
    an.add_argument("--plots", metavar="DIR", help="write the eigenvalue map and, with --margins, Bode and Nyquist "
                                                   "figures into DIR")
    an.add_argument("--all-modes", action="store_true", help="print every mode (default: the 20 slowest)")
    an.set_defaults(func=_cmd_analyze)

    ls = sub.add_parser("list", help="list the built-in scenarios")
    ls.set_defaults(func=_cmd_list)

    from qsim.jitcache import COLD_COMPILE

    co = sub.add_parser("compile", help=f"fill numba's cache once per install ({COLD_COMPILE} cold, a few s warm)",
                        description="Compile every numba kernel the shipped scenarios fly into numba's on-disk "
                                    "cache, so that later commands load them instead of compiling.")
    co.set_defaults(func=_cmd_compile)

    from qsim.campaign.command import add_sweep_args, cmd_sweep

    sw = sub.add_parser("sweep", help="Monte-Carlo runs and parameter sweeps from a TOML spec (all cores or Dask)")
    add_sweep_args(sw)
    sw.set_defaults(func=cmd_sweep)
    v = sub.add_parser("view", help="open a recording in the rerun viewer, or screenshot it headless",
                       description="Open FILE.rrd in the native rerun viewer (with a display), or serve it to a "
                                   "web viewer and print the URL (without one); with --screenshot, open it in "
                                   "headless chromium, wait until the viewer shows all of it, and save the page.")
    v.add_argument("file", metavar="FILE.rrd", help="a recording, e.g. from qsim run ... --record FILE.rrd")
    v.add_argument("--screenshot", metavar="OUT.png",
                   help="save the web viewer's page as a PNG (needs chromium and playwright)")
    v.add_argument("--wait", type=float, metavar="S",
                   help="give up waiting for the viewer after S s (default 120; software rendering on a loaded "
                        "2-core machine took 126 s: give it --wait 600 there)")
    v.add_argument("--size", metavar="WxH", help="browser viewport in px (default 1600x1000)")
    v.add_argument("--json", metavar="FILE",
                   help="with --screenshot: write what the viewer showed (timelines, views, entities) as JSON")
    v.set_defaults(func=_cmd_view)

    b = sub.add_parser("bench", help="throughput benchmark (ratios measured in one run)")
    b.add_argument("--seconds", type=float, default=2.0, help="simulated seconds per repeat (default 2)")
    b.add_argument("--repeats", type=int, default=5, help="repeats; the best is reported (default 5)")
    b.add_argument("--json", metavar="FILE", help="write the figures as JSON")
    b.add_argument("--record", action="store_true",
                   help="also measure what a rerun recording (--record) adds to a run's wall time, and its file size")
    b.add_argument("--campaign", action="store_true",
                   help="add campaign throughput: runs/s with 1 and 2 workers, speed-up, per-run overhead")
    b.add_argument("--no-startup", action="store_true",
                   help="leave out the start-up figures (fresh processes for qsim list and qsim run point)")
    b.add_argument("--startup-only", action="store_true",
                   help="only the start-up figures (qsim list and qsim run point in fresh processes, warm cache)")
    b.set_defaults(func=_cmd_bench)
    return ap


def main(argv: list[str] | None = None) -> int:
    from qsim import interrupts

    interrupts.install()  # SIGTERM is handled like Ctrl-C (exit 143)
    _note_shadowing_clone()
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, OSError) as exc:
        if os.environ.get("QSIM_DEBUG"):
            raise
        msg = " ".join(str(exc).split())
        print(f"qsim: error: {msg}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("qsim: interrupted" + (" (SIGTERM)" if interrupts.received() else ""), file=sys.stderr)
        return interrupts.exit_code()


def _note_shadowing_clone() -> None:
    """A clone named ``qsim`` in the current folder breaks ``import qsim`` for Python started here (not this
    command): say so in one line (:mod:`qsim.shadow`)."""
    from qsim.shadow import shadow_note

    note = shadow_note()
    if note:
        print(note, file=sys.stderr)


def main_for(sc, argv: list[str] | None = None) -> int:
    """``main()`` of a scenario script: the options of ``qsim run`` for this one scenario."""
    from qsim import interrupts
    from qsim.runner import run_exit_code, run_scenario

    interrupts.install()
    ap = _Parser(prog=f"python scenarios/{sc.name}.py", description=sc.description)
    add_run_args(ap)
    args = ap.parse_args(argv)
    try:
        out = run_scenario(scenario_from_args(sc, args), seed=args.seed, summary=args.summary, quiet=args.quiet,
                           view=view_from_args(args), profile=args.profile, tum=args.tum)
    except ValueError as exc:
        if os.environ.get("QSIM_DEBUG"):
            raise
        print(f"qsim: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("qsim: interrupted", file=sys.stderr)
        return interrupts.exit_code()
    return run_exit_code(sc, out)


if __name__ == "__main__":
    sys.exit(main())

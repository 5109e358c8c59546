"""``qsim sweep SPEC.toml``: the command line of a campaign (registered by :mod:`qsim.cli`)."""

from __future__ import annotations

import argparse

__all__ = ["add_sweep_args", "cmd_sweep", "resume_command"]


def add_sweep_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("spec", help="campaign spec (TOML), e.g. campaigns/noise_sweep.toml, or a built-in name such as noise_sweep")
    ap.add_argument("--out", metavar="DIR", help="output folder (default: results/SPEC_NAME)")
    ap.add_argument("--workers", type=int, metavar="N",
                    help="local worker processes (default: all cores; 1 runs in this process)")
    ap.add_argument("--dask", metavar="ADDRESS", help="run on the Dask scheduler at ADDRESS, e.g. tcp://host:8786")
    ap.add_argument("--resume", action="store_true", help="keep the finished runs of DIR/results.csv; run the rest")
    ap.add_argument("--force", action="store_true", help="overwrite an existing DIR/results.csv")
    ap.add_argument("--seeds", type=int, metavar="N", help="seeds per point (overrides the spec's)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a scenario key for every run, e.g. --set duration=5 (repeatable)")
    ap.add_argument("--no-figures", action="store_true", help="skip the figures")
    ap.add_argument("--quiet", action="store_true", help="no progress bar, no table")


def _freeze_at_exit() -> None:
    """At this process's exit, before Python's finalisation: move every object out of the garbage collector's
    reach (``gc.freeze``). The finalisation's collections walk every object a campaign's process holds (numba's,
    MuJoCo's, pandas'), 0.13–0.27 s on the 2-core VM, for memory the process is about to hand back anyway. Exit
    handlers still run (this one runs first), and nothing is frozen while the process lives."""
    import atexit
    import gc

    if not getattr(_freeze_at_exit, "registered", False):
        atexit.register(gc.freeze)
        _freeze_at_exit.registered = True


def cmd_sweep(args) -> int:
    from pathlib import Path

    _freeze_at_exit()

    from qsim.campaign import load_spec, run_campaign
    from qsim.values import parse_assignments

    if args.dask and args.workers is not None:
        raise ValueError(f"--workers: not used with --dask (the cluster has its own workers), got --workers {args.workers}")
    if args.resume and args.force:
        raise ValueError("--resume: expected either --resume or --force, got both")
    overrides = parse_assignments(args.set)
    if args.seeds is not None and args.seeds < 1:
        raise ValueError(f"--seeds: expected a positive integer, got {args.seeds}")
    if not args.dask and (args.workers is None or args.workers > 1):
        from qsim.campaign.backends import default_workers, start_forkserver

        if default_workers() > 1:  # the pool's fork server warms up while this process reads the spec
            start_forkserver()
    spec = load_spec(args.spec, seeds=args.seeds, overrides=overrides)
    out = Path(args.out) if args.out else Path("results") / spec.name
    res = run_campaign(spec, out, workers=args.workers, dask=args.dask, resume=args.resume, force=args.force,
                       quiet=args.quiet, figures=not args.no_figures)
    if res.interrupted:
        import sys

        print(f"interrupted: {len(res.rows)} of {len(spec.runs)} runs done; resume with: "
              f"{resume_command(args, out)}", file=sys.stderr, flush=True)
    return res.exit_code


def resume_command(args, out) -> str:
    """The ``qsim sweep`` command that continues an interrupted sweep: the user's arguments (spec, --workers,
    --dask, --seeds, --set, --no-figures, --quiet), the output folder, and --resume (not --force)."""
    import shlex

    argv = ["qsim", "sweep", args.spec, "--out", str(out)]
    if args.workers is not None:
        argv += ["--workers", str(args.workers)]
    if args.dask:
        argv += ["--dask", args.dask]
    if args.seeds is not None:
        argv += ["--seeds", str(args.seeds)]
    for kv in args.set:
        argv += ["--set", kv]
    if args.quiet:
        argv.append("--quiet")
    if args.no_figures:
        argv.append("--no-figures")
    argv.append("--resume")
    return shlex.join(argv)

"""Running a scenario with its summary: what ``qsim run NAME`` and ``python scenarios/NAME.py`` do once their
arguments are read (:mod:`qsim.cli` reads them).

:func:`run_scenario` flies the scenario and its variants, prints a short table and writes the summary JSON
(also when the flight crashed); :func:`run_exit_code` is the command's exit code. The scenario lookup lives in
:mod:`qsim.scenario_lookup` and the summary fields in :mod:`qsim.summary`; their names are importable from here
too, for the scripts and tests written against this module.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from qsim.scenario import Scenario
from qsim.scenario_lookup import SCENARIO_DIR, list_scenarios, load_scenario
from qsim.summary import SUMMARY_FIELDS, format_summary

__all__ = ["run_scenario", "run_exit_code", "check_before_flying", "flown_by", "verdict_line",
           # re-exported from qsim.scenario_lookup and qsim.summary
           "SCENARIO_DIR", "list_scenarios", "load_scenario", "SUMMARY_FIELDS", "format_summary"]


def run_scenario(sc: Scenario, *, seed: int = 0, summary: str | None = None, quiet: bool = False,
                 view=None, profile: bool = False, tum: str | None = None) -> dict:
    """Run the scenario (and its variants side by side); print and optionally write the summary.
    ``view``: a ``viz.ViewOptions`` (recording and/or figures), None for neither. ``tum``: a folder for the
    true and estimated trajectories in TUM format (:mod:`qsim.tum`), None for none.
    Returns the summary dict. A crashed run is reported, not raised; the recording is closed either way."""
    from qsim.sim import simulate

    runs = sc.runs()
    check_before_flying(runs, summary, view)
    if tum:
        from qsim.outputs import check_dir_target

        check_dir_target("--tum", tum)
    results, events, done = {}, {}, {}
    runs_by_config: dict[str, Any] = {}
    session = None
    if view is not None and view.records:
        from viz.recorder import Session

        # variants go into one recording, each under /<label>/, so the viewer can overlay them
        session = Session(view, name=f"qsim run {sc.name} (seed {seed})",
                          labels=[label for label, _ in runs] if sc.variants else None)
    try:
        for i, (label, variant) in enumerate(runs):
            rec = session.recorder(label if sc.variants else None, i) if session is not None else None
            res = simulate(variant, seed=seed, recorder=rec, profile=profile)
            runs_by_config[_config_key(variant)] = res
            if variant.precision == "float32":
                res.metrics.update(_float64_diff(res, variant, seed, runs_by_config))
            results[label] = res.metrics
            events[label] = [[t, e] for t, e in res.events]
            done[label] = res
    finally:
        if session is not None:
            session.close()
    from qsim.schema import describe

    # every series of each run with its unit, frame and description (qsim.schema): what the recording holds
    out = {"scenario": sc.name, "seed": seed, "config": sc.to_dict(), "metrics": results, "events": events,
           "series": {label: describe(res.schema) for label, res in done.items()}}
    if session is not None:
        out["recording"] = {
            "file": str(Path(view.record).resolve()) if view.record else None,
            "web_viewer": session.server.web_url if session.server is not None else None,
            "connect": view.connect, "spawn": view.spawn,
            "entity_roots": {label: f"/{label}/" for label, _ in runs} if sc.variants else {sc.name: "/"},
            "warning": session.warning,
        }
    if view is not None and view.plots:
        from viz.plots import write_figures

        out["figures"] = write_figures(done, view.plots, sc.name)
    if tum:
        from qsim.tum import write_tum
        from viz.marks import unique_names

        names = unique_names(done)
        paths = {label: write_tum(res, tum, names[label]) for label, res in done.items()}
        out["trajectories"] = {"dir": str(tum), "format": "TUM (timestamp tx ty tz qx qy qz qw)",
                               "files": {label: {"truth": str(a), "estimate": str(b) if b else None}
                                         for label, (a, b) in paths.items()}}
    if summary:
        Path(summary).write_text(json.dumps(out, indent=2, default=float))
    if not quiet:
        print(f"qsim run {sc.name} (seed {seed}, plant {sc.plant}, params {sc.params}, {flown_by(sc, runs)}): "
              f"{sc.description}")
        print(format_summary(results, sc.summary_metrics))
        # the verdicts come last: one PASS/FAIL line per run, then for a crashed run its plugin's own traceback
        # (qsim's frames cut) and the one-line crash, the last line
        verdicts = [(label, m) for label, m in results.items() if m["crashed"]]
        for label, res in done.items():  # the series a controller or estimator plugin declared
            own = [spec for spec in res.schema.values() if spec.block != "loop"]
            if own:
                print(f"declared series [{label}]: " + ", ".join(
                    f"{spec.name} [{spec.unit}]" if spec.unit not in ("", "-") else spec.name for spec in own))
        if profile:
            for label, m in results.items():
                pp = m.get("profile_us", {})
                print(f"per control period [{label}]: " + ", ".join(f"{k} {v:.1f} µs" for k, v in pp.items()))
        rec = out.get("recording")
        if rec and rec["file"]:
            print(f"recording written to {rec['file']} (open it with: qsim view {_quote(rec['file'])}; "
                  f"no display needed)")
        if rec and rec["connect"]:
            print(f"recording streamed to {rec['connect']}")
        if rec and rec["warning"]:
            print(f"recording: {rec['warning']}")
        fig = out.get("figures")
        if fig:
            print(f"figures written to {fig['dir']}: {', '.join(Path(f).name for f in fig['files'])}")
            if fig.get("skipped_line"):  # one line, whatever the number of variants
                print(f"  {fig['skipped_line']}")
        traj = out.get("trajectories")
        if traj:
            none = [label for label, f in traj["files"].items() if f["estimate"] is None]
            print(f"trajectories (TUM) written to {traj['dir']}" + (
                "" if not none else " (truth only: the estimator was off)" if len(none) == len(done)
                else f" (truth only for {', '.join(none)}: the estimator was off)"))
        if summary:
            print(f"summary written to {summary}")
        fail_m = {label: variant.tracking_fail_m for label, variant in runs}
        first = next(iter(results))
        for label, m in results.items():
            expected = sc.sweep_to_failure and bool(sc.variants) and label != first
            print(verdict_line(label, m, fail_m[label], expected_failure=expected))
        failed = [label for label, m in results.items() if m.get("tracking_failed")]
        if sc.variants and failed:
            print(f"first variant whose tracking failed (crash or max error > {sc.tracking_fail_m:g} m): {failed[0]}")
        if sc.sweep_to_failure and sc.variants:
            if results[first].get("tracking_failed"):
                print(f"sweep to failure: the first variant ({first}) failed: exit 1")
            else:
                print(f"sweep to failure: exit 0 while the first variant ({first}) flies; "
                      + ("the later variants' failures above are its result" if failed else "no variant failed"))
        for label, m in verdicts:
            failure = done[label].failure
            if failure is not None:
                from qsim.errors import user_traceback

                tb = user_traceback(failure)
                if tb:
                    print(tb.rstrip(), file=sys.stderr)
                    sys.stderr.flush()
            print(f"CRASH [{label}] at t = {m['crash_time_s']:.2f} s: {m['crash_reason']}")
    if session is not None and session.server is not None:
        _serve_until_interrupted(session, quiet)
    return out


def flown_by(sc: Scenario, runs=None) -> str:
    """What flew, for the run header: ``controller backstepping (full), estimator cascade (EKF1 + EKF2)``; a
    controller or estimator that differs between variants is named per variant."""
    runs = sc.runs() if runs is None else runs
    parts = []
    for what, name in (("controller", _controller_name), ("estimator", _estimator_name)):
        per = {label: name(v) for label, v in runs}
        if len(set(per.values())) == 1:
            parts.append(f"{what} {next(iter(per.values()))}")
        else:
            parts.append(f"{what} per variant: " + ", ".join(f"[{label}] {n}" for label, n in per.items()))
    return "; ".join(parts) if any("per variant" in p for p in parts) else ", ".join(parts)


def _controller_name(sc: Scenario) -> str:
    return f"backstepping ({sc.controller_variant})" if sc.is_backstepping else sc.controller


def _estimator_name(sc: Scenario) -> str:
    if not sc.estimator:
        return "off (the controller sees the true state)"
    return sc.estimator_name + (" (EKF1 + EKF2)" if sc.estimator_name == "cascade" else "")


def _length(x: float) -> str:
    """A length for a verdict: mm below 1 m, m above, 3 significant digits."""
    if x != x:
        return "nan"
    return f"{x * 1e3:.3g} mm" if abs(x) < 1.0 else f"{x:.3g} m"


def verdict_line(label: str, m: dict, fail_m: float, *, expected_failure: bool = False) -> str:
    """One run's verdict: ``PASS [label]: max tracking error 41 mm, 459 mm inside tracking_fail_m = 0.5 m``, or
    ``FAIL [label]: …`` with the amount over the threshold, or the crash time (the CRASH line follows).
    ``expected_failure``: a later variant of a sweep to failure, whose failure is the sweep's result."""
    err = m.get("position_max_m")
    err = float("nan") if err is None else float(err)
    limit = f"tracking_fail_m = {fail_m:g} m"
    tail = " (expected: a sweep to failure measures where the loop fails)" if expected_failure else ""
    if m.get("crash_reason") == "interrupted":
        return f"STOPPED [{label}]: interrupted at t = {m['crash_time_s']:.2f} s, no verdict"
    if m.get("crashed"):
        until = f", max tracking error {_length(err)} until then" if err == err else ""
        return f"FAIL [{label}]: crashed at t = {m['crash_time_s']:.2f} s{until}; the crash is below{tail}"
    if m.get("tracking_failed"):
        return (f"FAIL [{label}]: tracking failed: max tracking error {_length(err)}, over {limit} by "
                f"{_length(err - fail_m)}{tail}")
    return f"PASS [{label}]: max tracking error {_length(err)}, {_length(fail_m - err)} inside {limit}"


def _quote(path: str) -> str:
    import shlex

    return shlex.quote(path)


def check_before_flying(runs, summary: str | None, view) -> None:
    """The output targets can be written and the series of every run (kept until the summary) fit in memory:
    raise ``ValueError`` before anything runs."""
    from qsim.outputs import check_dir_target, check_file_target, check_series_memory

    if summary:
        check_file_target("--summary", summary)
    if view is not None and getattr(view, "record", None):
        check_file_target("--record", view.record)
    if view is not None and getattr(view, "plots", None):
        check_dir_target("--plots", view.plots)
    need = per_s = 0.0
    for _, variant in runs:
        b, p = variant.series_bytes()
        k = 2 if variant.precision == "float32" else 1  # and its float64 twin
        need, per_s = need + k * b, per_s + k * p
    check_series_memory(need, per_s, "this run" if len(runs) == 1 else f"these {len(runs)} runs")


def run_exit_code(sc: Scenario, out: dict) -> int:
    """The exit code of ``qsim run``: 130/143 interrupted (Ctrl-C/SIGTERM), 1 when a run crashed or its
    tracking failed, else 0. A sweep to failure (``sweep_to_failure``: variants from mild to severe) measures
    where the loop fails, so its later variants failing is its result: it exits 1 only when its first
    variant (the baseline) fails."""
    from qsim import interrupts

    ms = list(out["metrics"].values())
    if any(m["crash_reason"] == "interrupted" for m in ms):
        return interrupts.exit_code()
    if sc.sweep_to_failure and sc.variants:
        ms = ms[:1]
    return 1 if any(m["crashed"] or m["tracking_failed"] for m in ms) else 0


def _config_key(sc: Scenario) -> str:
    return json.dumps(sc.to_dict(), sort_keys=True, default=str)


def _float64_diff(res, sc: Scenario, seed: int, runs_by_config: dict) -> dict:
    """The same run in float64 (reused when a variant already flew it): how far float32 took it."""
    import numpy as np

    from qsim.sim import simulate

    ref_sc = sc.with_overrides({"precision": "float64"})
    key = _config_key(ref_sc)
    ref = runs_by_config.get(key)
    if ref is None:
        ref = runs_by_config[key] = simulate(ref_sc, seed=seed)
    m = min(len(res["t"]), len(ref["t"]))

    def maxdiff(name, norm=True):
        d = res[name][:m] - ref[name][:m]
        d = np.linalg.norm(d, axis=1) if norm else np.abs(d)
        d = d[np.isfinite(d)]
        return float(np.max(d)) if d.size else None

    return {"float64_diff_position_max_m": maxdiff("position"),
            "float64_diff_est_position_max_m": maxdiff("est_position"),
            "float64_diff_u_max_V": maxdiff("u_volts", norm=False),
            "float64_diff_position_rms_m": res.metrics["position_rms_m"] - ref.metrics["position_rms_m"]}


def _serve_until_interrupted(session, quiet: bool) -> None:
    import signal
    import time

    def _stop(signum, frame):
        raise KeyboardInterrupt

    if not quiet:
        print(f"web viewer at {session.server.web_url} (listening on {session.server.bind}); Ctrl-C to stop",
              flush=True)
    previous = signal.signal(signal.SIGTERM, _stop)  # `kill` stops the server too, not only Ctrl-C
    try:
        while session.server.proc.poll() is None:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        session.stop_server()

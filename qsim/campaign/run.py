"""``run_campaign``: a spec's runs on a backend, their rows in ``results.csv``, the summary, figures and verdicts
(the package's entry points, exported by :mod:`qsim.campaign`)."""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from qsim.campaign.spec import CampaignSpec, Run, load_spec, parse_spec

__all__ = ["CampaignSpec", "CampaignResult", "load_spec", "parse_spec", "run_campaign", "tasks_for",
           "NONDETERMINISTIC_COLUMNS"]

# columns that measure the machine, not the flight: excluded when comparing tables
NONDETERMINISTIC_COLUMNS = ("wall_time_s", "real_time_factor")


@dataclass
class CampaignResult:
    spec: CampaignSpec
    rows: list[dict[str, Any]]            # one per finished run, sorted by run index
    summary: list[dict[str, Any]]         # one per (metric, point)
    metrics: list[str]                    # the tabulated metrics
    out_dir: Path
    ran: int                              # runs executed now
    reused: int                           # runs taken from an earlier results.csv (--resume)
    failed: int                           # rows with status "error"
    interrupted: bool
    wall_time_s: float
    missing_metrics: list[str] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)
    consistency: list[dict[str, Any]] = field(default_factory=list)  # per point (qsim.campaign.consistency)
    damaged: int = 0                      # records of an earlier results.csv set aside as damaged (--resume)
    margins: dict[str, Any] | None = None  # qsim.campaign.margins (a [margins] table)
    unmatched: int = 0                    # rows of an earlier results.csv of another configuration (--resume)

    @property
    def exit_code(self) -> int:
        from qsim import interrupts

        return interrupts.exit_code() if self.interrupted else (1 if self.failed else 0)


def tasks_for(spec: CampaignSpec, runs: list[Run] | None = None):
    """The tasks of ``runs`` (default: all), each carrying its scenario and, for a custom MJCF file, the file."""
    from qsim.campaign.worker import Task, task_model

    models: dict[str, Any] = {}
    out = []
    lags = spec.consistency.lags if spec.consistency is not None else 0
    for run in spec.runs if runs is None else runs:
        sc = spec.scenario_of(run)
        if lags and sc.series_rate is not None:
            raise ValueError(f"series_rate: a [consistency] campaign needs every control sample's series (NEES, the "
                             f"vision updates' NIS and innovations); expected none, got {sc.series_rate:g} Hz")
        if sc.model not in models:
            models[sc.model] = task_model(sc)
        out.append(Task(run.index, run.run_id, run.seed, sc, models[sc.model], lags))
    return out


# What the end of a campaign imports in this process: scipy.special (the statistics' t quantile), pyarrow and the
# pandas its first array loads (results.parquet), matplotlib for the figures; about 0.5 s on the 2-core VM, and 0.25 s
# more with the figures. With a pool this process only waits while the workers start and run, so a thread imports
# them then instead of after the last run (the workers' start-up is on the other core; during the runs an import
# takes CPU from a worker, about as long as it would have taken at the end, from one core instead of both).
_END_IMPORTS = ("scipy.special", "pyarrow", "pyarrow.parquet", "pandas")
_FIGURE_IMPORTS = ("matplotlib.figure", "matplotlib.backends.backend_agg")


def _prefetch(names):
    """Import ``names`` (those not yet imported; pandas only where pyarrow is installed) in a daemon thread;
    returns the thread. A name that fails to import is left to the code that needs it to report."""
    import importlib
    import importlib.util
    import threading

    def work():
        for name in names:
            if name in sys.modules:
                continue
            try:
                if name == "pandas" and importlib.util.find_spec("pyarrow") is None:
                    continue
                importlib.import_module(name)
            except Exception:
                pass

    th = threading.Thread(target=work, name="qsim-end-imports", daemon=True)
    th.start()
    return th


def _row(spec: CampaignSpec, run: Run, result: dict) -> dict[str, Any]:
    row = {"index": run.index, "point": run.point, "replicate": run.replicate, "seed": run.seed,
           "run_id": run.run_id, "status": result["status"], "error": result.get("error"),
           "traceback": result.get("traceback")}
    row.update(dict(spec.points[run.point].values))
    row.update(result.get("metrics") or {})
    return row


def run_campaign(spec: CampaignSpec, out_dir: str | Path, *, workers: int | None = None, dask=None,
                 resume: bool = False, force: bool = False, quiet: bool = False, figures: bool = True,
                 pool=None) -> CampaignResult:
    """Run ``spec`` into ``out_dir``. ``workers``: local processes (default: all cores; 1 runs in this
    process); ``dask``: a scheduler address or a ``distributed.Client`` (then ``workers`` is unused);
    ``resume``: keep the finished runs of an earlier ``results.csv`` (matched by run ID; failed runs are
    retried); ``force``: start over. Ctrl-C stops with what finished written (``interrupted``)."""
    from qsim.campaign.backends import connect_dask

    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise ValueError(f"--workers: expected a positive integer, got {workers!r}")
    out = Path(out_dir)
    # connect first: an unreachable scheduler is a user error before any file is written
    client, own_client = connect_dask(dask) if dask is not None else (None, False)
    try:
        return _run(spec, out, workers, client, resume, force, quiet, figures, pool)
    finally:
        if own_client:
            client.close()


def _run(spec, out, workers, client, resume, force, quiet, figures, pool) -> CampaignResult:
    from qsim.campaign.backends import default_workers, run_dask, run_in_process, run_local_pool
    from qsim.campaign.report import format_table, resolve_metrics, summarize, write_figures, write_summary_csv
    from qsim.campaign.store import (FIXED_COLUMNS, ResultsFile, read_rows, read_rows_for_resume, write_damaged,
                                     write_parquet)

    from qsim.outputs import check_dir_target, check_series_memory

    if spec.consistency is not None:
        from qsim.campaign.consistency import save_series

    if out.exists() and not out.is_dir():
        raise ValueError(f"--out: expected a directory, got the file {str(out)!r}")
    check_dir_target("--out", out)
    if client is None:
        cores = default_workers()
        if workers is not None and workers > cores:
            print(f"qsim sweep: --workers {workers} capped at the {cores} core(s) this process may use",
                  file=sys.stderr)
            workers = cores
        # each local worker holds one run's series at a time
        n_live = min(workers or cores, len(spec.runs))
        need, per_s = max((p.scenario.series_bytes() for p in spec.points), key=lambda bp: bp[0])
        check_series_memory(need * n_live, per_s, "the longest run" if n_live == 1 else
                            f"{n_live} workers running the longest run", hint=" or fewer --workers")
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / "results.csv"
    done: dict[str, dict] = {}
    damaged = unmatched = 0
    if csv_path.exists():
        if not (resume or force):
            raise ValueError(f"--out: {str(csv_path)!r} already exists; expected --resume (keep finished runs) "
                             f"or --force (start over)")
        if resume:
            try:
                old, bad = read_rows_for_resume(csv_path, spec.runs)
            except OSError as exc:
                raise ValueError(f"--resume: cannot read {str(csv_path)!r} ({exc})") from None
            if bad:  # set aside (never reused) and run again
                write_damaged(out / "results.damaged.csv", bad)
                damaged = len(bad)
                print(f"qsim sweep: --resume: {damaged} damaged record(s) of {csv_path} set aside in "
                      f"{out / 'results.damaged.csv'} (first: line {bad[0][0]}, {bad[0][1]}); their runs run again",
                      file=sys.stderr)
            ids = {r.run_id for r in spec.runs}
            done = {r["run_id"]: r for r in old if r.get("status") == "ok" and r.get("run_id") in ids}
            stale = [r for r in old if r.get("run_id") not in ids]
            if stale:  # kept aside, never deleted: merged with the rows an earlier resume set aside
                side = out / "results.unmatched.csv"
                kept = [r for r in (read_rows(side) if side.exists() else [])
                        if r.get("run_id") not in {s.get("run_id") for s in stale}]
                stale_file = ResultsFile(side, FIXED_COLUMNS)
                stale_file.start(kept + stale)
                stale_file.close()
                unmatched = len(stale)
                print(f"qsim sweep: --resume: {unmatched} row(s) of {csv_path} match no run of this spec (another "
                      f"configuration: a removed point or seed, other settings); kept aside in {side}, not deleted",
                      file=sys.stderr)
    reused, todo = [], []
    for run in spec.runs:
        if run.run_id in done:
            prev = done[run.run_id]
            reused.append({**prev, **{k: v for k, v in _row(spec, run, {"status": "ok"}).items()
                                      if k in ("index", "point", "replicate", "seed", "run_id")}})
        else:
            todo.append(run)
    (out / "campaign.json").write_text(json.dumps(spec.describe(), indent=2, default=repr))

    columns = [*FIXED_COLUMNS, *spec.swept_keys]
    table = ResultsFile(csv_path, columns)
    table.start(reused)
    by_index = {r.index: r for r in spec.runs}
    tasks = tasks_for(spec, todo)
    if client is not None:
        stream = run_dask(tasks, client)
    else:
        n = min(workers or default_workers(), max(1, len(tasks)))
        stream = run_in_process(tasks) if n == 1 and pool is None else run_local_pool(tasks, n, pool=pool)
    prefetch = (_prefetch(_END_IMPORTS + (_FIGURE_IMPORTS if figures else ()))
                if tasks and (client is not None or n > 1 or pool is not None) else None)

    from tqdm import tqdm

    bar = tqdm(total=len(spec.runs), initial=len(reused), unit="run", file=sys.stderr, dynamic_ncols=True,
               disable=quiet or not sys.stderr.isatty(), desc=spec.name)
    failed = sum(1 for r in reused if r.get("status") == "error")
    ran = 0
    interrupted = False
    t0 = time.perf_counter()
    try:
        for res in stream:
            if res["status"] == "interrupted":
                interrupted = True
                break
            row = _row(spec, by_index[res["index"]], res)
            if res.get("series") is not None:  # before the row: a listed row always has its series
                save_series(out / "series", row["run_id"], res["series"])
            table.append(row)
            ran += 1
            if row["status"] == "error":
                failed += 1
                bar.set_postfix(failed=failed)
            bar.update(1)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        stream.close()
        bar.close()
        table.finish()
    wall = time.perf_counter() - t0
    if prefetch is not None:
        prefetch.join()
    rows = table.rows
    write_parquet(rows, table.columns, out / "results.parquet")
    metrics, missing = resolve_metrics(spec.metrics, rows, exclude=spec.swept_keys)
    summary = summarize(spec, rows, metrics)
    write_summary_csv(summary, out / "summary.csv")
    figs = write_figures(spec, rows, summary, metrics, out) if figures else []
    verdicts = []
    if spec.consistency is not None:
        from qsim.campaign.consistency import analyze, to_json, write_consistency_figures

        verdicts = analyze(spec, rows, out)
        (out / "consistency.json").write_text(to_json(verdicts))
        if figures:
            figs += write_consistency_figures(spec, verdicts, out)
        for v in verdicts:
            v.pop("curves", None)
    margins = None
    if spec.margins is not None:
        from qsim.campaign.margins import analyze_margins, write_margin_figure

        margins = analyze_margins(spec, rows, verdicts)
        (out / "margins.json").write_text(json.dumps(margins, indent=2, default=float))
        if figures:
            figs.append(write_margin_figure(margins, out))
    result = CampaignResult(spec, rows, summary, metrics, out, ran, len(reused), failed, interrupted, wall,
                            missing, figs, verdicts, damaged=damaged, margins=margins, unmatched=unmatched)
    if not quiet:
        print(format_report(result, format_table(spec, summary)))
    return result


def format_report(res: CampaignResult, table: str) -> str:
    spec = res.spec
    crashed = sum(1 for r in res.rows if r.get("crashed") is True)
    rate = f", {res.ran / res.wall_time_s:.2f} runs/s" if res.ran and res.wall_time_s > 0 else ""
    lines = [f"qsim sweep {spec.name}: {len(spec.points)} point(s) × {spec.seeds} seed(s) of '{spec.scenario_ref}' "
             f"= {len(spec.runs)} runs",
             f"ran {res.ran} in {res.wall_time_s:.1f} s{rate}; reused {res.reused}"
             + (f" (damaged {res.damaged}, set aside in results.damaged.csv)" if res.damaged else "")
             + (f"; unmatched {res.unmatched} (another configuration, kept in results.unmatched.csv)"
                if res.unmatched else "")
             + f"; failed {res.failed}; "
             f"crashed flights {crashed}" + ("; INTERRUPTED" if res.interrupted else ""),
             table]
    if res.consistency:
        from qsim.campaign.consistency import format_verdict

        lines.append(format_verdict(res.consistency))
    if res.margins is not None:
        from qsim.campaign.margins import format_margins

        lines.append(format_margins(res.margins))
    if res.missing_metrics:
        lines.append(f"note: no runs reported metric(s) {', '.join(res.missing_metrics)}")
    if res.failed:
        first = next(r for r in res.rows if r.get("status") == "error")
        lines.append(f"first failure (run {first['index']}): {first['error']}")
    lines.append(f"results in {res.out_dir}/ (results.csv, summary.csv"
                 + (", consistency.json, series/" if res.consistency else "")
                 + (", margins.json" if res.margins is not None else "")
                 + (f", {len(res.figures)} figure(s)" if res.figures else "") + ")")
    return "\n".join(lines)

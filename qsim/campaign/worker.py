"""What runs on a worker: one simulation per task, with the plant built once per worker and reused.

A :class:`Task` carries everything a run needs (the scenario after overrides, the seed and, for a
custom MJCF file, the file and its includes), so a Dask worker needs qsim installed (the project's wheel,
distribution ``qsim-quadrotor``; not the package index's unrelated ``qsim``) but no checkout.
:func:`run_task` never raises for a failing run: it returns a row with the error type, message and a
short traceback, so one bad run does not stop a campaign.
"""

from __future__ import annotations

import hashlib
import os
import re
import signal
import tempfile
import threading
import time
import traceback
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

from qsim.scenario import Scenario

__all__ = ["Task", "run_task", "run_chunk", "model_bundle", "bundle_digest", "worker_info", "init_worker"]

_INCLUDE = re.compile(rb"""<include\s+file\s*=\s*["']([^"']+)["']""")
_PLANT_CACHE_SIZE = 4  # plants per worker thread (a parameter sweep needs one per parameter set)
_local = threading.local()


@dataclass(frozen=True)
class Task:
    index: int
    run_id: str
    seed: int
    scenario: Scenario
    # custom MJCF only: (file name, ((relative name, content), ...)) of the file and what it includes
    model: tuple[str, tuple[tuple[str, bytes], ...]] | None = None
    # > 0: also return the run's consistency series (qsim.campaign.consistency.run_series) with this many lags
    series_lags: int = 0


def model_bundle(path: str | Path) -> dict[str, bytes]:
    """The MJCF file and the files it ``<include>``s (recursively, relative to the file), by relative name;
    the first entry is the file itself."""
    path = Path(path)
    root = path.parent
    out: dict[str, bytes] = {}
    todo = [path.name]
    while todo:
        name = todo.pop(0)
        if name in out:
            continue
        data = (root / name).read_bytes()
        out[name] = data
        todo += [m.decode() for m in _INCLUDE.findall(data)]
    return out


def bundle_digest(bundle: dict[str, bytes]) -> str:
    h = hashlib.sha256()
    for name in sorted(bundle):
        h.update(name.encode() + b"\0" + hashlib.sha256(bundle[name]).digest())
    return h.hexdigest()


def task_model(sc: Scenario) -> tuple[str, tuple[tuple[str, bytes], ...]] | None:
    """The model payload of a task: None for the built-in models (every install has them)."""
    if sc.model in ("", "scene") or sc.plant != "mujoco":
        return None
    bundle = model_bundle(sc.model)
    return Path(sc.model).name, tuple(bundle.items())


def _model_path(task: Task) -> Path:
    sc = task.scenario
    if task.model is None:
        return Path(sc.model_path())
    name, files = task.model
    bundle = dict(files)
    local = Path(sc.model)
    try:
        if local.is_file() and bundle_digest(model_bundle(local)) == bundle_digest(bundle):
            return local
    except OSError:  # an include missing here: use the copy that travelled with the task
        pass
    folder = Path(tempfile.gettempdir()) / "qsim-models" / bundle_digest(bundle)[:16]
    for rel, data in bundle.items():
        target = folder / rel
        if not target.is_file():
            target.parent.mkdir(parents=True, exist_ok=True)
            tmp = target.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_bytes(data)
            os.replace(tmp, target)
    return folder / name


def _plant(sc: Scenario, model_path: Path):
    """A plant for ``sc`` from this thread's cache: reusable when kind, parameters, step and model match
    (``simulate`` resets it)."""
    from qsim.plant import make_plant

    params = sc.plant_params()
    key = (sc.plant, repr(params), sc.physics_dt, str(model_path) if sc.plant == "mujoco" else "")
    cache = getattr(_local, "plants", None)
    if cache is None:
        cache = _local.plants = OrderedDict()
    plant = cache.get(key)
    if plant is None:
        extra = {"model_path": model_path} if sc.plant == "mujoco" else {}
        plant = make_plant(sc.plant, params, sc.physics_dt, **extra)
        cache[key] = plant
        while len(cache) > _PLANT_CACHE_SIZE:
            cache.popitem(last=False)
    else:
        cache.move_to_end(key)
    return plant


def _traceback_summary(exc: BaseException, frames: int = 4) -> str:
    tb = traceback.extract_tb(exc.__traceback__)[-frames:]
    return " > ".join(f"{Path(f.filename).name}:{f.lineno} {f.name}" for f in tb)


def run_task(task: Task) -> dict:
    """Run one task. Returns ``{"index", "run_id", "seed", "status", "error", "traceback", "metrics"}`` (and
    ``"series"``, the consistency series, when the task asks for them);
    ``status`` is ``"ok"`` (also for a crashed flight), ``"error"`` (the run raised) or ``"interrupted"``
    (Ctrl-C reached the run: not a result)."""
    from qsim.sim import simulate

    row = {"index": task.index, "run_id": task.run_id, "seed": task.seed, "status": "ok", "error": None,
           "traceback": None, "metrics": None}
    try:
        sc = task.scenario
        res = simulate(sc, seed=task.seed, plant=_plant(sc, _model_path(task)))
        row["metrics"] = res.metrics
        if task.series_lags and sc.estimator:
            from qsim.campaign.consistency import scenario_run_series

            row["series"] = scenario_run_series(sc, task.seed, res.series, task.series_lags)
        if res.metrics.get("crash_reason") == "interrupted":
            row["status"] = "interrupted"
    except KeyboardInterrupt:
        row["status"] = "interrupted"
    except Exception as exc:  # recorded, and the campaign goes on
        row["status"] = "error"
        row["error"] = f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:500]
        row["traceback"] = _traceback_summary(exc)
    return row


def run_chunk(tasks: list[Task]) -> tuple[list[dict], float]:
    """Run tasks one after another (a pool's unit of work for short runs): their rows, stopping after an
    interrupted one, and the seconds they took."""
    t0 = time.perf_counter()
    rows = []
    for task in tasks:
        rows.append(run_task(task))
        if rows[-1]["status"] == "interrupted":
            break
    return rows, time.perf_counter() - t0


def init_worker(parent_pid: int | None = None) -> None:
    """Process-pool initializer: Ctrl-C goes to the parent, which stops the campaign; a worker finishes
    (or is stopped with) its run instead of reporting a truncated flight. With ``parent_pid`` (the campaign's
    process), the worker also exits as soon as that process is gone, however it ended (SIGKILL included), so
    no worker outlives its campaign."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if parent_pid is not None:
        threading.Thread(target=_watch_parent, args=(int(parent_pid),), name="qsim-parent-watch", daemon=True).start()


def _parent_gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:  # exists (another user's process would mean the pid was reused: treat as gone)
        return True
    return False


def _watch_parent(pid: int) -> None:
    """Block until process ``pid`` ends (a pidfd turns readable; else poll once a second), then exit at once."""
    import select

    try:
        fd = os.pidfd_open(pid)
    except (AttributeError, OSError):
        fd = None
    if fd is not None:
        select.select([fd], [], [])
    else:
        while not _parent_gone(pid):
            time.sleep(1.0)
    os._exit(1)


def worker_info(_: object = None) -> dict:
    """Where a worker's qsim comes from (to check workers import the same tree), how long setup takes, whether
    the worker was forked from the warmed-up fork server (``preloaded``: :mod:`qsim.campaign.preload` built its
    loop there) and how many plants its cache holds (none before its first run)."""
    import sys

    import qsim

    pre = sys.modules.get("qsim.campaign.preload")
    cached = len(getattr(_local, "plants", None) or ())
    t0 = time.perf_counter()
    from qsim.plant import MujocoPlant

    MujocoPlant()
    return {"qsim_file": qsim.__file__, "qsim_version": qsim.__version__, "pid": os.getpid(),
            "model_load_s": time.perf_counter() - t0, "preloaded": bool(getattr(pre, "WARMED", False)),
            "cached_plants": cached}

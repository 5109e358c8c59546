"""Where runs execute: in this process, on a local process pool, or on a Dask distributed cluster.

Each backend is a generator of result rows (see :func:`qsim.campaign.worker.run_task`) in the order
of completion; the campaign puts them back in run order, so the order never shows in the results.
Closing the generator (Ctrl-C, an error in the caller) cancels what has not started.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
from typing import Iterator, Sequence

from qsim.campaign.worker import Task, init_worker, run_chunk, run_task

__all__ = ["run_in_process", "run_local_pool", "run_dask", "connect_dask", "default_workers", "make_pool",
           "start_forkserver"]


def default_workers() -> int:
    """The cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _lost(task: Task, exc: BaseException) -> dict:
    """A row for a run whose worker failed underneath it (a dead process, a lost Dask worker)."""
    return {"index": task.index, "run_id": task.run_id, "seed": task.seed, "status": "error",
            "error": f"{type(exc).__name__}: {' '.join(str(exc).split())}"[:500] or type(exc).__name__,
            "traceback": "worker failed outside the run", "metrics": None}


def run_in_process(tasks: Sequence[Task]) -> Iterator[dict]:
    for task in tasks:
        row = run_task(task)
        yield row
        if row["status"] == "interrupted":
            return


# One BLAS thread per worker: OpenBLAS's idle threads spin after each threaded call (the reference
# filter's expm at every run start is one), which took half of each core from the other worker.
_WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
# what the fork server imports before it forks the workers (see qsim.campaign.preload); "__main__" as
# multiprocessing's default list has it
_PRELOAD = ["__main__", "qsim.campaign.preload"]


def _ready() -> int:
    return os.getpid()


def _start_method() -> str:
    # forkserver/spawn, not fork: the parent may hold threads (tqdm, Dask) and a MuJoCo model
    return "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"


def start_forkserver() -> bool:
    """Start the fork server of qsim's pools now, without waiting for it (a no-op when it runs already or the
    platform has none): it imports and warms up what a run needs (:mod:`qsim.campaign.preload`) while this
    process goes on, e.g. reading the spec, and every worker is then a fork of it. Returns whether the
    pools fork from a server."""
    if _start_method() != "forkserver":
        return False
    from multiprocessing import forkserver

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(_PRELOAD)
    with _worker_env():  # the environment reaches the server (and so every worker) when it starts
        forkserver.ensure_running()
    return True


@contextlib.contextmanager
def _worker_env():
    """The workers' environment (:data:`_WORKER_ENV`, where ours does not set it) while processes start; ours
    again afterwards."""
    saved = {k: os.environ.get(k) for k in _WORKER_ENV}
    for k, v in _WORKER_ENV.items():
        os.environ.setdefault(k, v)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def make_pool(workers: int):
    """A process pool with its ``workers`` processes started (forks of the warmed-up fork server, or spawned,
    one BLAS thread each)."""
    from concurrent.futures import ProcessPoolExecutor

    start_forkserver()  # (where the platform has one)
    ex = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context(_start_method()),
                             initializer=init_worker, initargs=(os.getpid(),))
    try:
        with _worker_env():  # spawned workers take the environment when they start: start them all now
            for f in [ex.submit(_ready) for _ in range(workers)]:
                f.result()
    except BaseException:
        ex.shutdown(wait=False, cancel_futures=True)
        raise
    return ex


# Short runs travel in chunks: each future costs the parent about 1 ms of CPU (pickling, the pool's threads,
# waking the consumer), which on 2 cores is taken from the workers. The chunk size follows the runs' measured
# duration (about _CHUNK_S of work per chunk, at most _CHUNK_MAX runs), and shrinks towards the end of the
# campaign so that no worker is left with a long tail while the other idles.
_CHUNK_S = 0.1
_CHUNK_MAX = 16


def _chunk_size(run_s: float | None, remaining: int, workers: int) -> int:
    if run_s is None:  # nothing measured yet: one run per future
        return 1
    k = int(_CHUNK_S / max(run_s, 1e-6))
    return max(1, min(k, _CHUNK_MAX, remaining // (4 * workers)))


def run_local_pool(tasks: Sequence[Task], workers: int, pool=None) -> Iterator[dict]:
    """Runs on ``workers`` processes (each keeps its plants between runs); ``pool``: an existing
    executor to reuse (the benchmark keeps one warm). At most two chunks per worker are in flight."""
    from collections import deque
    from concurrent.futures import FIRST_COMPLETED, wait

    own = pool is None
    ex = make_pool(workers) if own else pool
    completed = False
    pending = deque(tasks)
    inflight: dict = {}
    run_s = None  # the mean duration of a run, from the chunks done so far
    done_runs, done_s = 0, 0.0
    try:
        while pending or inflight:
            while pending and len(inflight) < 2 * workers:
                chunk = [pending.popleft() for _ in range(_chunk_size(run_s, len(pending), workers))]
                try:
                    inflight[ex.submit(run_chunk, chunk)] = chunk
                except Exception as exc:  # BrokenProcessPool: the pool is gone, so is every run not yet done
                    for t in chunk:
                        yield _lost(t, exc)
                    while pending:
                        yield _lost(pending.popleft(), exc)
            if not inflight:
                break
            finished, _ = wait(inflight, return_when=FIRST_COMPLETED)
            for fut in finished:
                chunk = inflight.pop(fut)
                try:
                    rows, seconds = fut.result()
                except Exception as exc:  # BrokenProcessPool: a worker died
                    rows, seconds = [_lost(t, exc) for t in chunk], 0.0
                if rows and seconds > 0:
                    done_runs, done_s = done_runs + len(rows), done_s + seconds
                    run_s = done_s / done_runs
                yield from rows
        completed = True
    finally:
        for fut in inflight:
            fut.cancel()
        if own:
            procs = list((getattr(ex, "_processes", None) or {}).values())
            ex.shutdown(wait=False, cancel_futures=True)
            if not completed:  # stopped early (Ctrl-C, SIGTERM, an error): the runs in flight are not results
                for p in procs:
                    try:
                        p.terminate()
                    except (OSError, ValueError):
                        pass
                for p in procs:
                    p.join(timeout=5)


def connect_dask(address):
    """A ``distributed.Client`` for ``address`` (``tcp://host:8786``), or ``address`` itself when it is one.
    Returns (client, whether we own it and must close it)."""
    try:
        from distributed import Client
    except ImportError:
        raise ValueError("--dask: expected dask[distributed] to be installed (pip install 'dask[distributed]', or the "
                         "project's dask extra: pip install -e '.[dask]'), "
                         "got an import error") from None
    if isinstance(address, Client):
        return address, False
    try:
        return Client(address, timeout="20s"), True
    except (OSError, TimeoutError, ValueError) as exc:
        msg = " ".join(str(exc).split())
        raise ValueError(f"--dask: expected a reachable Dask scheduler, got {address!r} ({msg})") from None


def run_dask(tasks: Sequence[Task], client) -> Iterator[dict]:
    """Runs on the Dask cluster behind ``client`` (a ``distributed.Client``); results stream back as they
    complete. Closing the generator cancels what has not run."""
    from distributed import as_completed

    futures = []
    try:
        by_key = {}
        for t in tasks:
            fut = client.submit(run_task, t, key=f"qsim-run-{t.index}-{t.run_id}", pure=False)
            by_key[fut.key] = t
            futures.append(fut)
        for fut in as_completed(futures):
            try:
                yield fut.result()
            except Exception as exc:  # KilledWorker and the like
                yield _lost(by_key[fut.key], exc)
    finally:
        if futures:
            client.cancel(futures)

"""numba's on-disk cache of qsim's compiled code, and a note when a process has to fill it.

Every compiled function in qsim is cached across processes: the ``@njit(cache=True)`` kernels and the
MuJoCo control callback (a ``cfunc(cache=True)`` in ``qsim/plant/_callback.py``). A process with a warm
cache compiles nothing; it still pays numba's own start-up (importing numba and initialising its target;
qsim answers the target's BLAS check without importing ``scipy.linalg``, see ``qsim/_jit.py``), see ``qsim
bench``'s start-up figures.

The cache is cold once per install, and again for a kernel whose source file changed. Filling it takes
tens of seconds (:data:`COLD_COMPILE`, measured with ``NUMBA_CACHE_DIR=$(mktemp -d) qsim compile``);
:func:`announce_compiles` makes the command say so instead of pausing silently; ``qsim compile``
(:func:`compile_all`) fills it at install time, so that no later command (a test suite, a benchmark) compiles.
"""

from __future__ import annotations

import sys
import threading
import time

__all__ = ["announce_compiles", "compile_events", "compile_all", "COLD_COMPILE"]

_STATE = {"listener": None, "first": None, "seconds": 0.0, "count": 0, "on_compiled": None}

# what a cold cache costs, measured: the CLI's note, the README and docs/install.md quote this one number
COLD_COMPILE = "42 s on a 2-core AMD EPYC VM"


def announce_compiles(stream=None) -> None:
    """From now on, print one line to ``stream`` (stderr) when this process starts compiling (a cold cache).
    Idempotent. Imports numba: call it only on paths that fly."""
    if _STATE["listener"] is not None:
        return
    from numba.core import event

    class _Note(event.Listener):
        depth = 0
        t0 = 0.0

        def on_start(self, ev):
            if self.depth == 0:
                self.t0 = time.perf_counter()
                if _STATE["first"] is None:
                    _STATE["first"] = ev.data["dispatcher"].py_func.__qualname__
                    print(f"qsim: compiling kernels with numba (once per install or update; all of them, as qsim "
                          f"compile does: {COLD_COMPILE}); later runs load them from the cache",
                          file=stream if stream is not None else sys.stderr, flush=True)  # stderr now, not at install
            self.depth += 1
            _STATE["count"] += 1

        def on_end(self, ev):
            self.depth -= 1
            if self.depth == 0:
                _STATE["seconds"] += time.perf_counter() - self.t0
                if _STATE["on_compiled"] is not None:
                    _STATE["on_compiled"]()

    _STATE["listener"] = listener = _Note()
    event.register("numba:compile", listener)


def compile_events() -> dict:
    """What :func:`announce_compiles` saw: ``count`` compiles (nested ones included), ``seconds`` spent in
    top-level compiles, ``first`` the first function compiled (None: nothing compiled)."""
    return {k: _STATE[k] for k in ("count", "seconds", "first")}


def _short(v, seconds: float):
    """``v`` flown for its first ``seconds``, or to ``seconds`` past its last fault or gust onset (whose kernels
    must compile too; a setting that could not act in the shortened run would be refused), at most its duration."""
    t = seconds
    if v.faults:
        fc = v.fault_config()
        onsets = [o[0] for o in fc.onsets()]
        if onsets:
            spike = fc.vision.latency_spike_s if fc.vision is not None else 0.0
            t = max(t, max(onsets) + seconds + spike + 0.5)
    if v.wind.get("gust.amplitude"):
        t = max(t, v.aero_settings().gust_onset + seconds)
    return v.with_overrides({"duration": min(v.duration, t)})


def compile_all(seconds: float = 1.0, progress=None, every_s: float = 5.0) -> dict:
    """Fill numba's cache with every compiled function the shipped scenarios fly: each scenario and variant for
    its first ``seconds`` (its whole flight if shorter), in this process, seed 0. Returns ``compiled`` (functions
    compiled, nested ones included: 0 on a warm cache), ``seconds`` spent compiling, ``runs`` flown and
    ``wall_s``. A function only an unusual configuration reaches still compiles on first use, with the note.
    ``progress``: called with one line (functions compiled so far, elapsed time, the scenario being flown) when a
    compile ends at least ``every_s`` after the last line, and after each scenario that compiled something."""
    from qsim.scenario_lookup import list_scenarios, load_scenario
    from qsim.sim import simulate

    announce_compiles()
    before = compile_events()
    t0 = time.perf_counter()
    runs = 0
    names = list(list_scenarios())
    where = {"name": "", "i": 0, "last": t0}

    def line(what: str) -> None:
        done = _STATE["count"] - before["count"]
        where["last"] = time.perf_counter()
        progress(f"{done} functions compiled, {where['last'] - t0:.0f} s elapsed; scenario {where['i']} of "
                 f"{len(names)} ({where['name']}) {what}")

    def on_compiled() -> None:
        if time.perf_counter() - where["last"] >= every_s:
            line("flying")

    _STATE["on_compiled"] = on_compiled if progress is not None else None
    stop = threading.Event()

    def tick() -> None:  # one long compile (many nested functions) still gets its lines
        while not stop.wait(every_s / 5):
            if time.perf_counter() - where["last"] >= every_s and _STATE["count"] > before["count"]:
                line("compiling")

    ticker = threading.Thread(target=tick, daemon=True) if progress is not None else None
    if ticker is not None:
        ticker.start()
    try:
        for i, name in enumerate(names, start=1):
            where.update(name=name, i=i)
            n0 = _STATE["count"]
            for _, v in load_scenario(name).runs():
                simulate(_short(v, seconds), seed=0)
                runs += 1
            if progress is not None and _STATE["count"] > n0:
                line("done")
    finally:
        _STATE["on_compiled"] = None
        stop.set()
        if ticker is not None:
            ticker.join()
    after = compile_events()
    return {"compiled": after["count"] - before["count"], "seconds": after["seconds"] - before["seconds"],
            "runs": runs, "wall_s": time.perf_counter() - t0}

"""numba's on-disk cache of qsim's compiled code, and a note when a process has to fill it.

Every compiled function in qsim is cached across processes: the ``@njit(cache=True)`` kernels and the
MuJoCo control callback (a ``cfunc(cache=True)`` in ``qsim/plant/_callback.py``). A process with a warm
cache compiles nothing; it still pays numba's own start-up (importing numba and initialising its target;
qsim answers the target's BLAS check without importing ``scipy.linalg``, see ``qsim/_jit.py``), see ``qsim
bench``'s start-up figures.

The cache is cold once per install, and again for a kernel whose source file changed. Filling it takes
tens of seconds (measured on the 2-core VM: ``NUMBA_CACHE_DIR=$(mktemp -d) qsim run point --estimator on``);
:func:`announce_compiles` makes the command say so instead of pausing silently; ``qsim compile``
(:func:`compile_all`) fills it at install time, so that no later command (a test suite, a benchmark) compiles.
"""

from __future__ import annotations

import sys
import time

__all__ = ["announce_compiles", "compile_events", "compile_all"]

_STATE = {"listener": None, "first": None, "seconds": 0.0, "count": 0}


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
                    print("qsim: compiling kernels with numba (once per install or update, about 30 s on 2 "
                          "cores; later runs load them from the cache)",
                          file=stream if stream is not None else sys.stderr, flush=True)  # stderr now, not at install
            self.depth += 1
            _STATE["count"] += 1

        def on_end(self, ev):
            self.depth -= 1
            if self.depth == 0:
                _STATE["seconds"] += time.perf_counter() - self.t0

    _STATE["listener"] = listener = _Note()
    event.register("numba:compile", listener)


def compile_events() -> dict:
    """What :func:`announce_compiles` saw: ``count`` compiles (nested ones included), ``seconds`` spent in
    top-level compiles, ``first`` the first function compiled (None: nothing compiled)."""
    return {k: _STATE[k] for k in ("count", "seconds", "first")}


def compile_all(seconds: float = 1.0) -> dict:
    """Fill numba's cache with every compiled function the shipped scenarios fly: each scenario and variant for
    its first ``seconds`` (its whole flight if shorter), in this process, seed 0. Returns ``compiled`` (functions
    compiled, nested ones included: 0 on a warm cache), ``seconds`` spent compiling, ``runs`` flown and
    ``wall_s``. A function only an unusual configuration reaches still compiles on first use, with the note."""
    from qsim.scenario_lookup import list_scenarios, load_scenario
    from qsim.sim import simulate

    announce_compiles()
    before = compile_events()
    t0 = time.perf_counter()
    runs = 0
    for name in list_scenarios():
        for _, v in load_scenario(name).runs():
            simulate(v.with_overrides({"duration": min(v.duration, seconds)}), seed=0)
            runs += 1
    after = compile_events()
    return {"compiled": after["count"] - before["count"], "seconds": after["seconds"] - before["seconds"],
            "runs": runs, "wall_s": time.perf_counter() - t0}

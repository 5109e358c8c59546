"""Imported once by the fork server of a campaign's process pool (:func:`qsim.campaign.backends.start_forkserver`),
before it forks the workers: the imports a run needs (qsim's loop, MuJoCo, numba) and qsim's compiled kernels,
loaded from numba's cache by building one full-stack loop (``path`` with the EKFs, the sensors and the MuJoCo
callback). Each worker is a fork of that server, so it starts with all of it in memory instead of importing
and loading it again (about 0.3–0.4 s of imports and 0.16 s of kernels per worker on the 2-core VM), and the server
does it while the campaign's process reads its spec.

Nothing here touches a run's state: the loop built here is dropped before the fork (no plant stays in a worker's
cache, no plant in the callback's table), and every run builds or resets its own. A warm-up that fails leaves the
workers to import and load lazily, as without this module; it never stops the fork server.
"""

from __future__ import annotations

import gc

# what a worker imports anyway (run_task, run_chunk, init_worker travel by reference to this module)
import qsim.campaign.worker  # noqa: F401

WARMED = False  # whether the warm-up below built its loop (the tests read it in a worker)


def _warm() -> bool:
    try:
        from qsim.closed_loop import ClosedLoop
        from qsim.scenario_lookup import load_scenario
        import qsim.sim  # noqa: F401  (run_task's simulate)

        loop = ClosedLoop(load_scenario("path").with_overrides({"estimator": True, "duration": 0.05}), 0)
        del loop
        return True
    except Exception:  # a broken install, a model that does not load: each worker finds out in its first run
        return False


WARMED = _warm()
gc.collect()
# the server's objects, shared copy-on-write with every worker: out of the workers' garbage collections (which
# would otherwise walk them all, and write to every page they sit on)
gc.freeze()

"""One run of a scenario: :func:`simulate` is a :class:`~qsim.closed_loop.ClosedLoop` stepped to its end.

The loop, its blocks and its sinks live in their own modules: :mod:`qsim.closed_loop` (the loop and the period's
schedule), :mod:`qsim.result` (the series layout, :class:`Result`, the :class:`Recorder` protocol),
:mod:`qsim.checks` (termination predicates, block checks of finished rows), :mod:`qsim.metrics` (the summary),
:mod:`qsim.estimation.seam` (the paper's EKFs at the controller seam). The names below stay importable from here.
"""

from __future__ import annotations

from qsim.checks import CRASH_CONTACT_SPEED
from qsim.closed_loop import ClosedLoop, Period
from qsim.result import COLUMNS, SERIES, Recorder, Result
from qsim.scenario import Scenario

__all__ = ["simulate", "ClosedLoop", "Result", "Recorder", "SERIES", "COLUMNS", "Period", "CRASH_CONTACT_SPEED"]


def simulate(scenario: Scenario, *, seed: int = 0, plant=None, profile: bool = False,
             recorder: Recorder | None = None) -> Result:
    """Run ``scenario`` to its end: ``ClosedLoop(scenario, seed, plant, recorder, profile=profile).run()``.

    ``seed`` seeds every random source (sensors, links, the estimator's sampled initial error, the wind; the
    true-state loop without links has none). ``plant``: optionally a ready plant (otherwise built from the
    scenario's kind and parameters). ``profile``: time each block (plant, sensors (with the sending side of
    links), estimator (with the receiving side), guidance, controller, recorder (with the block checks of
    finished rows)) and report µs per control period in ``metrics["profile_us"]``. ``recorder``: a
    :class:`Recorder` sink, closed exactly once, also after a crash, an interrupt or an exception.
    """
    loop = ClosedLoop(scenario, seed, plant, recorder, profile=profile)
    try:
        return loop.run()
    except KeyboardInterrupt:  # between two periods: the run ends there, as "interrupted"
        loop.interrupt()
        return loop.result()

"""qsim: a MuJoCo-based physics-validation testbed for quadrotor control and state estimation.

The names below are imported on first use (PEP 562), so ``import qsim`` and ``qsim --help`` / ``qsim list``
do not import mujoco, numba, scipy or filterpy (``tests/unit/test_imports.py`` holds that).
"""

from __future__ import annotations

from qsim._lazy import lazy_exports

__version__ = "0.1.0"

# name -> module that defines it
_LAZY = {
    "QuadParams": "qsim.params",
    "VehicleParams": "qsim.params",
    "RotorParams": "qsim.params",
    "ImuMount": "qsim.params",
    "load_params": "qsim.params",
    "AnalyticPlant": "qsim.plant",
    "MujocoPlant": "qsim.plant",
    "Plant": "qsim.plant",
    "PlantState": "qsim.plant",
    "make_plant": "qsim.plant",
    "Scenario": "qsim.scenario",
    "ClosedLoop": "qsim.closed_loop",
    "Result": "qsim.result",
    "Recorder": "qsim.result",
    "load_scenario": "qsim.scenario_lookup",
    "list_scenarios": "qsim.scenario_lookup",
    "register_controller": "qsim.control.api",
    "Controller": "qsim.control.api",
    "ControlOutput": "qsim.control.api",
    "RotorMixer": "qsim.control.api",
    "register_estimator": "qsim.estimation.api",
    "Estimate": "qsim.estimation.api",
}

__all__ = [*_LAZY, "simulate"]

__getattr__, __dir__ = lazy_exports(__name__, _LAZY)


def simulate(scenario, *, seed: int = 0, **kwargs):
    """Run a :class:`Scenario`; see :func:`qsim.sim.simulate`."""
    from qsim.sim import simulate as _simulate

    return _simulate(scenario, seed=seed, **kwargs)

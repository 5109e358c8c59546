"""qsim: a MuJoCo-based physics-validation testbed for quadrotor control and state estimation."""

from qsim.params import ImuMount, QuadParams, RotorParams, VehicleParams, load_params
from qsim.plant import AnalyticPlant, MujocoPlant, Plant, PlantState, make_plant
from qsim.scenario import Scenario

__version__ = "0.1.0"

__all__ = [
    "QuadParams",
    "VehicleParams",
    "RotorParams",
    "ImuMount",
    "load_params",
    "AnalyticPlant",
    "MujocoPlant",
    "Plant",
    "PlantState",
    "make_plant",
    "Scenario",
    "simulate",
]


def simulate(scenario, *, seed: int = 0, **kwargs):
    """Run a :class:`Scenario`; see :func:`qsim.sim.simulate`."""
    from qsim.sim import simulate as _simulate

    return _simulate(scenario, seed=seed, **kwargs)

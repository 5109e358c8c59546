"""qsim: a MuJoCo-based physics-validation testbed for quadrotor control and state estimation."""

from qsim.params import ImuMount, QuadParams, RotorParams, VehicleParams, load_params
from qsim.plant import AnalyticPlant, MujocoPlant, Plant, PlantState, make_plant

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
]

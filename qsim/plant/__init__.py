"""Plants: the paper's analytic model and the MuJoCo multibody vehicle, behind one interface."""

from qsim.plant.analytic import AnalyticPlant, full_dynamics, simplified_dynamics
from qsim.plant.base import Plant, PlantState
from qsim.plant.mujoco_plant import MujocoPlant

__all__ = ["AnalyticPlant", "MujocoPlant", "Plant", "PlantState", "full_dynamics", "simplified_dynamics", "make_plant"]


def make_plant(kind: str, params=None, dt: float = 1e-3, **kwargs) -> Plant:
    """``kind`` is ``"mujoco"`` or ``"analytic"``."""
    if kind == "mujoco":
        return MujocoPlant(params, dt, **kwargs)
    if kind == "analytic":
        return AnalyticPlant(params, dt, **kwargs)
    raise ValueError(f"plant: expected 'mujoco' or 'analytic', got {kind!r}")

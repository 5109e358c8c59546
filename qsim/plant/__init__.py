"""Plants: the paper's analytic model and the MuJoCo multibody vehicle, behind one interface.

The plant classes are imported on first use (PEP 562): ``qsim.plant.base`` (PlantState, used by the
sensors and by scenario validation) loads without mujoco or numba.
"""

from __future__ import annotations

from qsim._lazy import lazy_exports

__all__ = ["AnalyticPlant", "MujocoPlant", "Plant", "PlantState", "full_dynamics", "simplified_dynamics", "make_plant"]

_LAZY = {
    "AnalyticPlant": "qsim.plant.analytic",
    "full_dynamics": "qsim.plant.analytic",
    "simplified_dynamics": "qsim.plant.analytic",
    "Plant": "qsim.plant.base",
    "PlantState": "qsim.plant.base",
    "MujocoPlant": "qsim.plant.mujoco_plant",
}

__getattr__, __dir__ = lazy_exports(__name__, _LAZY)


def make_plant(kind: str, params=None, dt: float = 1e-3, **kwargs):
    """``kind`` is ``"mujoco"`` or ``"analytic"``."""
    if kind == "mujoco":
        from qsim.plant.mujoco_plant import MujocoPlant

        return MujocoPlant(params, dt, **kwargs)
    if kind == "analytic":
        from qsim.plant.analytic import AnalyticPlant

        return AnalyticPlant(params, dt, **kwargs)
    raise ValueError(f"plant: expected 'mujoco' or 'analytic', got {kind!r}")

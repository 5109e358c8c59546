"""State estimation (paper Section 5): EKF1 (attitude, gyro bias), transform (57), EKF2 (velocity,
accelerometer bias, position), in cascade.

Names are imported on first use (PEP 562): ``qsim.estimation.config`` (scenario validation) loads without
numba, and filterpy (the reference filters ``Filterpy*EKF``, ``estimator.impl = "filterpy"``) only when
one of those is asked for.
"""

from __future__ import annotations

import importlib

__all__ = ["AttitudeEKF", "FilterpyAttitudeEKF", "PositionEKF", "FilterpyPositionEKF", "CascadeEstimator",
           "EstimateOutputs", "VisionUpdate", "EstimatorConfig", "accel_transform", "coupling_block", "wrap_pi"]

_LAZY = {
    "AttitudeEKF": "qsim.estimation.attitude",
    "FilterpyAttitudeEKF": "qsim.estimation.reference",
    "CascadeEstimator": "qsim.estimation.cascade",
    "EstimateOutputs": "qsim.estimation.cascade",
    "VisionUpdate": "qsim.estimation.cascade",
    "EstimatorConfig": "qsim.estimation.config",
    "PositionEKF": "qsim.estimation.position",
    "FilterpyPositionEKF": "qsim.estimation.reference",
    "coupling_block": "qsim.estimation.position",
    "accel_transform": "qsim.estimation.transform",
    "wrap_pi": "qsim.numerics",
}


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'qsim.estimation' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__():
    return sorted({*globals(), *__all__})

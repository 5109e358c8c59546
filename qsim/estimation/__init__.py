"""State estimation (paper Section 5): EKF1 (attitude, gyro bias), transform (57), EKF2 (velocity,
accelerometer bias, position), in cascade.

Names are imported on first use (PEP 562): ``qsim.estimation.config`` (scenario validation) loads without
numba, and filterpy (the reference filters ``Filterpy*EKF``, ``estimator.impl = "filterpy"``) only when
one of those is asked for.
"""

from __future__ import annotations

from qsim._lazy import lazy_exports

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

__getattr__, __dir__ = lazy_exports(__name__, _LAZY)

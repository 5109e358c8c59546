"""State estimation (paper Section 5): EKF1 (attitude, gyro bias), transform (57), EKF2 (velocity,
accelerometer bias, position), in cascade: :class:`CascadeEstimator`, one implementation on the compiled
functions of :mod:`qsim.estimation._kernels`; the estimator seam (:mod:`qsim.estimation.api`) for others.

Names are imported on first use (PEP 562): ``qsim.estimation.config`` (scenario validation) loads without
numba. The filterpy reference is a test oracle (``tests/oracles``), not part of the package.
"""

from __future__ import annotations

from qsim._lazy import lazy_exports

__all__ = ["CascadeEstimator", "EstimateOutputs", "VisionUpdate", "EstimatorConfig"]

_LAZY = {
    "CascadeEstimator": "qsim.estimation.cascade",
    "EstimateOutputs": "qsim.estimation.cascade",
    "VisionUpdate": "qsim.estimation.cascade",
    "EstimatorConfig": "qsim.estimation.config",
}

__getattr__, __dir__ = lazy_exports(__name__, _LAZY)

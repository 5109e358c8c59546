"""State estimation (paper Section 5): EKF1 (attitude, gyro bias), transform (57), EKF2 (velocity,
accelerometer bias, position), in cascade."""

from qsim.estimation.attitude import AttitudeEKF, FilterpyAttitudeEKF
from qsim.estimation.cascade import CascadeEstimator, EstimateOutputs, VisionUpdate
from qsim.estimation.config import EstimatorConfig
from qsim.estimation.position import FilterpyPositionEKF, PositionEKF, coupling_block
from qsim.estimation.transform import accel_transform
from qsim.numerics import wrap_pi

__all__ = ["AttitudeEKF", "FilterpyAttitudeEKF", "PositionEKF", "FilterpyPositionEKF", "CascadeEstimator",
           "EstimateOutputs", "VisionUpdate", "EstimatorConfig", "accel_transform", "coupling_block", "wrap_pi"]

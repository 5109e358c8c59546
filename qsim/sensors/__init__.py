"""Sensors (block after the plant): IMU, vision and rotor tachometers, and the suite that schedules them.

docs/equations.md §2.6 gives the models, §0.7 the defaults. Build a suite from a plain config::

    suite = SensorSuite.from_config({"imu": {}, "vision": {"latency_s": 0.04}}, seed=1, plant=plant)
    for m in suite.poll(plant.state):
        ...  # m.name, m.t_measured, m.t_available, m.values
"""

from qsim.sensors.base import (
    SENSORS,
    DelayLine,
    Measurement,
    NormalBlock,
    Sensor,
    SensorConfig,
    check_measurement,
    make_sensor,
    register,
)
from qsim.sensors.imu import Imu, ImuConfig
from qsim.sensors.suite import DEFAULT_BASE_PERIOD_S, SensorSuite, sensor_rng
from qsim.sensors.tachometer import Tachometer, TachometerConfig
from qsim.sensors.vision import Vision, VisionConfig

__all__ = [
    "SENSORS",
    "DelayLine",
    "Measurement",
    "NormalBlock",
    "Sensor",
    "SensorConfig",
    "check_measurement",
    "make_sensor",
    "register",
    "Imu",
    "ImuConfig",
    "Vision",
    "VisionConfig",
    "Tachometer",
    "TachometerConfig",
    "SensorSuite",
    "DEFAULT_BASE_PERIOD_S",
    "sensor_rng",
]

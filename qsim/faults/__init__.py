"""Faults and degradation injected at a time: motors, battery, payload, rotor imbalance, sensors (issue 17).

Configured by a scenario's ``faults`` table (``--set faults.GROUP.FIELD=VALUE``, see :mod:`qsim.faults.config`);
a run with no fault builds none of this. :class:`~qsim.faults.plant.FaultyPlant` wraps the plant,
:func:`~qsim.faults.sensors.install_sensor_faults` wraps the sensors, :func:`~qsim.faults.metrics.fault_metrics`
reports. The χ² innovation gate of the vision updates is ``estimator.vision_gate_prob``. See docs/faults.md.
"""

from qsim.faults.config import GROUPS, FaultConfig, parse_faults

__all__ = ["FaultConfig", "parse_faults", "GROUPS"]

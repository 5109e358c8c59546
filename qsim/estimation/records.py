"""The samples an estimator plugin's ``update(kind, t_measured, sample)`` gets: one named record per kind.

Each record is a ``NamedTuple`` whose fields are the sensor's ``fields`` (its numbers in order, units in the
names), so ``sample.gyro_x_rad_s`` and positional unpacking both work, with properties for the groups:

=================  ==========================================================================================
kind               record and fields [unit], frame
=================  ==========================================================================================
``imu``            :class:`ImuSample`: ``gyro_x_rad_s, gyro_y_rad_s, gyro_z_rad_s`` (ω_s [rad/s]),
                   ``acc_x_m_s2, acc_y_m_s2, acc_z_m_s2`` (specific force a_s [m/s²]), both in the sensor frame
                   K_S; ``.gyro``, ``.accel``
``pose``           :class:`PoseSample`: ``x_m, y_m, z_m`` (ζ [m], K_E), ``roll_rad, pitch_rad, yaw_rad``
                   (η [rad]); ``.position``, ``.rpy``
``rotor_speeds``   :class:`RotorSpeedsSample`: ``omega1_rad_s`` … ``omega4_rad_s`` (Ω_i [rad/s]); ``.omega``
``truth``          :class:`TruthSample`: ζ, ζ̇ (K_E), η, η̇, Ω of the plant at the control instant; ``.position``,
                   ``.velocity``, ``.rpy``, ``.rpy_rate``, ``.rotor_speeds``
any other          a record named after the kind with the custom sensor's ``fields``
=================  ==========================================================================================
"""

from __future__ import annotations

import collections
import functools
from typing import NamedTuple

__all__ = ["ImuSample", "PoseSample", "RotorSpeedsSample", "TruthSample", "record_type", "RECORDS"]


class ImuSample(NamedTuple):
    gyro_x_rad_s: float
    gyro_y_rad_s: float
    gyro_z_rad_s: float
    acc_x_m_s2: float
    acc_y_m_s2: float
    acc_z_m_s2: float

    @property
    def gyro(self) -> tuple:
        """ω_s in K_S [rad/s]."""
        return self[0:3]

    @property
    def accel(self) -> tuple:
        """Specific force a_s in K_S [m/s²]."""
        return self[3:6]


class PoseSample(NamedTuple):
    x_m: float
    y_m: float
    z_m: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float

    @property
    def position(self) -> tuple:
        """ζ in K_E [m]."""
        return self[0:3]

    @property
    def rpy(self) -> tuple:
        """η = (Φ, Θ, Ψ) [rad]."""
        return self[3:6]


class RotorSpeedsSample(NamedTuple):
    omega1_rad_s: float
    omega2_rad_s: float
    omega3_rad_s: float
    omega4_rad_s: float

    @property
    def omega(self) -> tuple:
        """Ω₁…Ω₄ [rad/s]."""
        return tuple(self)


class TruthSample(NamedTuple):
    x_m: float
    y_m: float
    z_m: float
    vx_m_s: float
    vy_m_s: float
    vz_m_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    yaw_rate_rad_s: float
    omega1_rad_s: float
    omega2_rad_s: float
    omega3_rad_s: float
    omega4_rad_s: float

    position = property(lambda self: self[0:3], doc="ζ in K_E [m]")
    velocity = property(lambda self: self[3:6], doc="ζ̇ in K_E [m/s]")
    rpy = property(lambda self: self[6:9], doc="η [rad]")
    rpy_rate = property(lambda self: self[9:12], doc="η̇ [rad/s]")
    rotor_speeds = property(lambda self: self[12:16], doc="Ω [rad/s]")


RECORDS = {"imu": ImuSample, "pose": PoseSample, "rotor_speeds": RotorSpeedsSample, "truth": TruthSample}


@functools.lru_cache(maxsize=None)
def record_type(kind: str, fields: tuple[str, ...]) -> type:
    """The record of ``kind``: the built-in kinds' classes above (when the sensor's fields are theirs), else a
    ``NamedTuple`` named after the kind with the sensor's ``fields``."""
    rec = RECORDS.get(kind)
    if rec is not None and rec._fields == tuple(fields):
        return rec
    name = "".join(p.capitalize() for p in str(kind).replace("-", "_").split("_") if p) + "Sample"
    return collections.namedtuple(name if name.isidentifier() else "SensorSample", fields, rename=True)

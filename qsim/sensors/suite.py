"""SensorSuite: the sensors of one vehicle, their rate scheduling, latency buffers and random streams.

Each sensor gets its own ``numpy.random.Generator`` from ``SeedSequence(seed, spawn_key=(crc32(name),))``:
the stream depends on the suite seed and the sensor's *name* only, so adding, removing or disabling one
sensor leaves every other sensor's measurements unchanged.

:meth:`SensorSuite.poll` is called once per base period (the control sample time T_s = 10 ms by default).
A sensor at rate r samples at the polls whose time t is a whole multiple of 1/r (within ``tol_s``), so
1/r must be a whole multiple of the base period; this is checked at construction.
"""

from __future__ import annotations

import zlib
from collections import Counter
from typing import Any, Iterable, Mapping

import numpy as np

from qsim.plant.base import PlantState
from qsim.sensors.base import SENSORS, DelayLine, Measurement, Sensor, check_measurement, make_sensor
from qsim.sensors.base import due as _due  # the schedule (``sensors._kernels.due`` compiled)

__all__ = ["SensorSuite", "DEFAULT_BASE_PERIOD_S", "sensor_rng"]

DEFAULT_BASE_PERIOD_S = 0.01  # T_s of docs/equations.md §0.5: all three loops run at 10 ms


def sensor_rng(seed: int, name: str) -> np.random.Generator:
    """The generator a suite with ``seed`` gives the sensor called ``name``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(zlib.crc32(name.encode()),)))


class SensorSuite:
    """Sensors polled together.

    Args:
        sensors: sensor instances (names must be unique); order is the order of :meth:`poll`'s output.
        seed: non-negative integer seed of the whole suite.
        base_period_s: time between calls of :meth:`poll` [s].
        tol_s: scheduling tolerance [s] for "t is a whole multiple of 1/rate_hz".

    Attributes:
        rejected: ``Counter`` of malformed measurements (NaN/inf, wrong length) by sensor name; they are
            not returned by :meth:`poll`.
    """

    def __init__(self, sensors: Iterable[Sensor], seed: int = 0, base_period_s: float = DEFAULT_BASE_PERIOD_S,
                 tol_s: float = 1e-6) -> None:
        if not (isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and seed >= 0):
            raise ValueError(f"sensors.seed: expected a non-negative integer, got {seed!r}")
        if not (isinstance(base_period_s, (int, float)) and base_period_s > 0):
            raise ValueError(f"sensors.base_period_s: expected a positive number in s, got {base_period_s!r}")
        self.seed = int(seed)
        self.base_period_s = float(base_period_s)
        self.tol_s = float(tol_s)
        self.sensors: dict[str, Sensor] = {}
        for s in sensors:
            if s.name in self.sensors:
                raise ValueError(f"sensors: duplicate sensor name {s.name!r}")
            period = 1.0 / s.rate_hz
            n = round(period / self.base_period_s)
            if n < 1 or abs(n * self.base_period_s - period) > 1e-9 * period:
                raise ValueError(
                    f"{s.name}.rate_hz: expected a rate whose period is a whole multiple of the base period "
                    f"{self.base_period_s:g} s, got {s.rate_hz:g} Hz (period {period:.6g} s)"
                )
            self.sensors[s.name] = s
        self.rejected: Counter = Counter()
        self.reset()

    @classmethod
    def from_config(cls, config: Mapping[str, Mapping[str, Any]] | None, seed: int = 0, *, plant=None,
                    base_period_s: float = DEFAULT_BASE_PERIOD_S) -> "SensorSuite":
        """Build from ``{"imu": {...}, "vision": {...}, "tachometer": {...}}``. Sensors with
        ``enabled=False`` are left out. ``plant``: bind the sensors to it (IMU mount, MuJoCo gyro)."""
        config = dict(config or {})
        sensors = []
        for name, sub in config.items():
            if name not in SENSORS:
                raise ValueError(f"sensors: unknown sensor {name!r}, expected one of {', '.join(sorted(SENSORS))}")
            if sub is not None and not isinstance(sub, Mapping):
                raise ValueError(f"{name}: expected a table of settings, got {sub!r}")
            s = make_sensor(name, sub)
            if s.config.enabled:
                sensors.append(s)
        suite = cls(sensors, seed, base_period_s)
        if plant is not None:
            suite.bind(plant)
        return suite

    def bind(self, plant) -> None:
        """Give every sensor that wants it the plant (e.g. the IMU's mount and MuJoCo gyro)."""
        for s in self.sensors.values():
            bind = getattr(s, "bind", None)
            if bind is not None:
                bind(plant)

    def reset(self) -> None:
        """Restart every stream from the seed, empty the latency buffers, reset the sensors."""
        self._slots = []
        for name, s in self.sensors.items():
            s.reset()
            rate = float(s.rate_hz)
            self._slots.append([s.measure, sensor_rng(self.seed, name), rate, self.tol_s * rate, s.latency_s > 0.0,
                                DelayLine(self.tol_s), None, len(s.fields), getattr(s, "trusted", False)])
        self.rejected.clear()

    # ---------------------------------------------------------------------------------- linearisation
    # The measurements taken but not yet available (a sensor's latency) are the suite's state: their values, per
    # sensor in suite order, oldest first (qsim.analysis). Their times are not states.
    def get_state(self) -> np.ndarray:
        vals = [v for slot in self._slots for m in slot[5] for v in m.values]
        return np.asarray(vals, dtype=float)

    def set_state(self, x) -> None:
        x = np.asarray(x, dtype=float)
        i = 0
        for slot in self._slots:
            line = slot[5]
            for j, m in enumerate(list(line)):
                n = len(m.values)
                line.replace(j, m._replace(values=tuple(float(a) for a in x[i:i + n])))
                i += n

    @property
    def state_names(self) -> tuple:
        return tuple(f"{m.name}_buffer{j}_{f}" for slot in self._slots for j, m in enumerate(slot[5])
                     for f in range(len(m.values)))

    def tap(self, name: str, fn) -> None:
        """Pass sensor ``name``'s measurements through ``fn(m) -> m`` from now until the next :meth:`reset` (the
        linearisation breaks the loop at the vision input this way: :mod:`qsim.analysis`)."""
        i = list(self.sensors).index(name)
        measure = self._slots[i][0]

        def tapped(state, t, rng):
            m = measure(state, t, rng)
            return None if m is None else fn(m)

        self._slots[i][0] = tapped

    def poll(self, state: PlantState, t: float | None = None) -> list[Measurement]:
        """Measurements available at time ``t`` (default ``state.t``): those sampled now with no latency,
        then those whose ``t_available`` has been reached, per sensor in suite order, in time order."""
        if t is None:
            t = state.t
        out: list[Measurement] = []
        rejected = self.rejected
        due = _due
        for slot in self._slots:
            measure, rng, rate, tol_rate, delayed, line, last_k, size, trusted = slot
            k = due(t, rate, tol_rate, last_k)
            if k >= 0:
                slot[6] = k
                m = measure(state, t, rng)
                # built-in sensors (``trusted``) return Measurements whose ``valid`` flag is the finiteness
                # check; anything else goes through the full check
                if m is not None and ((trusted and m.valid) or check_measurement(m, size, rejected)):
                    if delayed:
                        line.push(m)
                    else:
                        out.append(m)
            if delayed and len(line):
                out.extend(line.pop_ready(t))
        return out

    def pending(self) -> int:
        """Measurements taken but not yet available."""
        return sum(len(slot[5]) for slot in self._slots)

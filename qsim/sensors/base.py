"""Sensor interface, measurement record, configuration validation, registry and block-drawn noise.

A sensor turns the true :class:`~qsim.plant.base.PlantState` into a noisy :class:`Measurement`
(docs/equations.md §2.6 sensor models). Randomness enters only through the ``numpy.random.Generator``
passed to :meth:`Sensor.measure`; :class:`qsim.sensors.suite.SensorSuite` gives each sensor its own.

Configuration is one frozen dataclass per sensor (:class:`SensorConfig` and subclasses). Every field
carries its unit and check in its metadata; a bad value raises a one-line ``ValueError`` such as
``imu.gyro_noise_std: expected a non-negative number in rad/s, got -1``.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections import Counter, deque
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar, Mapping, NamedTuple, Protocol, runtime_checkable

import numpy as np

from qsim.plant.base import PlantState

__all__ = [
    "due",
    "Measurement",
    "Sensor",
    "SensorConfig",
    "ValidatedConfig",
    "cfg",
    "SENSORS",
    "register",
    "make_sensor",
    "NormalBlock",
    "DelayLine",
    "check_measurement",
    "in_outage",
    "dropout_threshold",
    "finite_values",
    "NOISE_BLOCK_ROWS",
]

# Rows of normals drawn per refill. One row holds every normal one sample needs, so a sensor makes one
# rng call per NOISE_BLOCK_ROWS samples instead of one per sample (numpy's per-call overhead dominates a
# single draw; docs/performance.md).
NOISE_BLOCK_ROWS = 1024


class Measurement(NamedTuple):
    """One sample of one sensor.

    Attributes:
        t_measured: time the quantity was sampled [s].
        t_available: ``t_measured + latency_s`` [s]: when the estimator may use it.
        name: sensor name (``"imu"``, ``"vision"``, ...).
        values: the measured numbers as Python floats, in the sensor's ``fields`` order and units.
        valid: False when any value is NaN or infinite (the sensor still reports it; consumers should
            pass samples through :func:`check_measurement`).
    """

    t_measured: float
    t_available: float
    name: str
    values: tuple[float, ...]
    valid: bool = True


@runtime_checkable
class Sensor(Protocol):
    """What the suite needs from a sensor. ``fields`` names the entries of ``values`` (with units). A sensor may
    also have ``kind``: the measurement kind an estimator asks for (``"imu"``, ``"pose"``, ``"rotor_speeds"`` for
    the built-in ones; its name when it has none), see :mod:`qsim.estimation.api`."""

    name: str
    rate_hz: float
    latency_s: float
    fields: tuple[str, ...]

    def measure(self, state: PlantState, t: float, rng: np.random.Generator) -> Measurement | None:
        """Sample at time ``t`` [s]; None when there is no measurement (dropout, outage)."""

    def reset(self) -> None:
        """Return to the initial configuration (initial biases, empty noise buffer)."""


# --------------------------------------------------------------------------------------------------
# configuration

_CHECKS = {
    "bool": "a boolean",
    "positive": "a positive number",
    "nonneg": "a non-negative number",
    "finite": "a finite number",
    "prob": "a probability in [0, 1]",
    "outages": "a list of (start_s, end_s) pairs with 0 <= start_s < end_s",
}


def cfg(default: Any, unit: str, check: str, doc: str, n: int | None = None, choices: tuple[str, ...] = ()):
    """Dataclass field with unit, check and doc metadata. ``n``: length when the value is a vector;
    ``choices``: the allowed strings when ``check == "choice"``."""
    kw = {"default_factory": lambda: default} if isinstance(default, (list, dict)) else {"default": default}
    return field(metadata={"unit": unit, "check": check, "doc": doc, "n": n, "choices": choices}, **kw)


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, (bool, np.bool_)) \
        and math.isfinite(float(x))


def _scalar_ok(x: Any, check: str) -> bool:
    if not _is_number(x):
        return False
    x = float(x)
    return {"positive": x > 0.0, "nonneg": x >= 0.0, "finite": True, "prob": 0.0 <= x <= 1.0}[check]


def _validate_field(prefix: str, f: dataclasses.Field, value: Any) -> Any:
    """Return the normalised value (tuples of floats) or raise ValueError naming the field."""
    check, unit, n = f.metadata["check"], f.metadata["unit"], f.metadata["n"]
    where = f"{prefix}.{f.name}"
    in_unit = f" in {unit}" if unit else ""
    if check == "bool":
        if not isinstance(value, (bool, np.bool_)):
            raise ValueError(f"{where}: expected a boolean, got {value!r}")
        return bool(value)
    if check == "choice":
        choices = f.metadata["choices"]
        if value not in choices:
            raise ValueError(f"{where}: expected one of {', '.join(map(repr, choices))}, got {value!r}")
        return value
    if check == "outages":
        try:
            pairs = [tuple(p) for p in value]
        except TypeError:
            raise ValueError(f"{where}: expected {_CHECKS[check]}{in_unit}, got {value!r}") from None
        out = []
        for p in pairs:
            if not (len(p) == 2 and all(_is_number(v) for v in p) and 0.0 <= float(p[0]) < float(p[1])):
                raise ValueError(f"{where}: expected {_CHECKS[check]}{in_unit}, got {p!r}")
            out.append((float(p[0]), float(p[1])))
        return tuple(sorted(out))
    if n is not None:
        ok = isinstance(value, (list, tuple, np.ndarray)) and len(value) == n and all(_scalar_ok(v, check) for v in value)
        if not ok:
            raise ValueError(f"{where}: expected {n} values, each {_CHECKS[check]}{in_unit}, got {value!r}")
        return tuple(float(v) for v in value)
    if not _scalar_ok(value, check):
        raise ValueError(f"{where}: expected {_CHECKS[check]}{in_unit}, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class ValidatedConfig:
    """A frozen config whose fields are made with :func:`cfg`; values are checked at construction and
    errors name ``<sensor>.<field>``. ``sensor`` is the prefix used in messages and scenario keys."""

    sensor: ClassVar[str] = "config"
    removed: ClassVar[dict[str, str]] = {}  # keys that no longer exist: what to do instead

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            object.__setattr__(self, f.name, _validate_field(self.sensor, f, getattr(self, f.name)))

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any] | None):
        """Build from a plain dict; an unknown key raises ValueError naming it."""
        values = dict(values or {})
        names = [f.name for f in dataclasses.fields(cls)]
        for k in values:
            if k in cls.removed:
                raise ValueError(f"{cls.sensor}.{k}: removed; {cls.removed[k]}")
            if k not in names:
                raise ValueError(f"{cls.sensor}: unknown key {k!r}, expected one of {', '.join(names)}")
        return cls(**values)


@dataclass(frozen=True)
class SensorConfig(ValidatedConfig):
    """Fields every sensor has. Subclasses add their noise and bias fields and set ``sensor``."""

    sensor: ClassVar[str] = "sensor"
    noise_fields: ClassVar[tuple[str, ...]] = ()  # the fields Scenario.noise_scale multiplies

    enabled: bool = cfg(True, "", "bool", "False leaves the sensor out of the suite")
    rate_hz: float = cfg(100.0, "Hz", "positive", "sample rate; 1/rate_hz must be a whole multiple of the suite's base period")
    latency_s: float = cfg(0.0, "s", "nonneg", "a sample taken at t becomes available at t + latency_s")
    dropout_prob: float = cfg(0.0, "", "prob", "probability that a scheduled sample is lost, independently per sample")
    outages: tuple[tuple[float, float], ...] = cfg((), "s", "outages", "intervals [start_s, end_s) without measurements")


def in_outage(outages: tuple[tuple[float, float], ...], t: float) -> bool:
    """True when ``t`` lies in one of the half-open intervals [start_s, end_s)."""
    for start, end in outages:
        if start <= t < end:
            return True
    return False


def dropout_threshold(p: float) -> float:
    """Threshold z_p with P(N(0,1) < z_p) = p: a sample is dropped when its dropout normal is below it.

    Taking the dropout decision from one column of the sensor's normal block (instead of a separate
    uniform draw) keeps the noise of the kept samples identical for every dropout probability."""
    if p <= 0.0:
        return -math.inf
    if p >= 1.0:
        return math.inf
    from statistics import NormalDist  # here, not at import: statistics costs a start-up ~5 ms

    return NormalDist().inv_cdf(p)


def finite_values(vals: tuple[float, ...]) -> bool:
    """True when every value is finite."""
    isf = math.isfinite
    if isf(sum(vals)):  # a finite sum means finite values; a sum can overflow, so otherwise look at each
        return True
    for v in vals:
        if not isf(v):
            return False
    return True


# --------------------------------------------------------------------------------------------------
# registry

SENSORS: dict[str, type] = {}


def register(name: str) -> Callable[[type], type]:
    """Class decorator: ``@register("imu")`` makes ``make_sensor("imu", {...})`` build the class.
    The class needs a ``config_cls`` (a :class:`SensorConfig` subclass) and ``__init__(config)``."""

    def deco(cls: type) -> type:
        if name in SENSORS and SENSORS[name] is not cls:
            raise ValueError(f"sensor registry: name {name!r} is already taken by {SENSORS[name].__name__}")
        SENSORS[name] = cls
        cls.name = name
        return cls

    return deco


def make_sensor(name: str, config: Mapping[str, Any] | SensorConfig | None = None, **kwargs: Any) -> Sensor:
    """Build a registered sensor from a dict (validated) or a config instance. ``kwargs`` go to the class."""
    if name not in SENSORS:
        raise ValueError(f"sensors: unknown sensor {name!r}, expected one of {', '.join(sorted(SENSORS))}")
    cls = SENSORS[name]
    if not isinstance(config, SensorConfig):
        config = cls.config_cls.from_mapping(config)
    elif not isinstance(config, cls.config_cls):
        raise ValueError(f"{name}: expected a {cls.config_cls.__name__}, got {type(config).__name__}")
    return cls(config, **kwargs)


# --------------------------------------------------------------------------------------------------
# noise, delay, guard


def due(t, rate, tol_rate, last):
    """The sampling schedule of a sensor at ``rate``: at t its sample k = round(t·rate) is due when k is not the
    last one taken (``last``; None or NaN before the first) and t lies within ``tol_rate``/rate of k/rate.
    Returns k, or −1 when nothing is due (t ≥ 0, so k ≥ 0)."""
    x = t * rate
    k = round(x)
    if k != last and abs(x - k) <= tol_rate:
        return k
    return -1


class NormalBlock:
    """Standard normals drawn :data:`NOISE_BLOCK_ROWS` rows at a time and handed out as lists of floats.

    ``row(rng)`` returns the next list of ``width`` N(0, 1) floats. The buffer belongs to the generator
    it was filled from: a different generator object discards it. Drawing in blocks is statistically
    identical to drawing per sample (the stream is just read in a different chunking); the values a
    sensor gets depend only on its generator and on how many samples it has taken.
    """

    __slots__ = ("width", "_rows", "_block", "_i", "_rng")

    def __init__(self, width: int) -> None:
        self.width = width
        self.clear()

    def clear(self) -> None:
        self._rows: list[list[float]] = []
        self._block = None
        self._i = 0
        self._rng = None

    def block(self, rng: np.random.Generator) -> tuple[np.ndarray, int]:
        """:meth:`row` for a compiled consumer: the block as an array and the next row's index (the same
        numbers :meth:`row` would hand out; use one of the two on a buffer)."""
        i = self._i
        if rng is not self._rng or i >= NOISE_BLOCK_ROWS or self._block is None:
            self._block = rng.standard_normal((NOISE_BLOCK_ROWS, self.width))
            self._rng = rng
            i = 0
        self._i = i + 1
        return self._block, i

    def row(self, rng: np.random.Generator) -> list[float]:
        i = self._i
        if rng is not self._rng or i >= len(self._rows):
            self._rows = rng.standard_normal((NOISE_BLOCK_ROWS, self.width)).tolist()
            self._rng = rng
            i = 0
        self._i = i + 1
        return self._rows[i]


class DelayLine:
    """FIFO of measurements released once ``t_available <= now`` (within ``tol`` s), in order of
    availability (ties keep insertion order)."""

    def __init__(self, tol: float = 1e-9) -> None:
        self.tol = tol
        self._items: deque[Measurement] = deque()

    def push(self, m: Measurement) -> None:
        items = self._items
        if not items or items[-1].t_available <= m.t_available:
            items.append(m)
        else:  # out-of-order latency (not produced by the built-in sensors): insert sorted
            keys = [x.t_available for x in items]
            items.insert(bisect.bisect_right(keys, m.t_available), m)

    def pop_ready(self, now: float) -> list[Measurement]:
        items, out, limit = self._items, [], now + self.tol
        while items and items[0].t_available <= limit:
            out.append(items.popleft())
        return out

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self):
        """The measurements in line, oldest first."""
        return iter(self._items)

    def replace(self, j: int, m: Measurement) -> None:
        """Put ``m`` in place of the j-th measurement in line (the linearisation sets the values in flight)."""
        self._items[j] = m

    def clear(self) -> None:
        self._items.clear()


def check_measurement(m: Any, expected_len: int, rejected: Counter | None = None) -> bool:
    """True when ``m`` is a :class:`Measurement` with ``expected_len`` finite float values.

    Otherwise returns False and, when given, increments ``rejected[name]`` (``"<malformed>"`` when
    ``m`` has no usable name).
    """
    ok = isinstance(m, Measurement) and isinstance(m.values, tuple) and len(m.values) == expected_len
    if ok:
        try:
            # fast path: a finite sum means finite values; otherwise look at each (a sum can overflow)
            ok = (math.isfinite(sum(m.values)) or all(math.isfinite(v) for v in m.values)) \
                and math.isfinite(m.t_available)
        except TypeError:
            ok = False
    if not ok and rejected is not None:
        name = getattr(m, "name", None)
        rejected[name if isinstance(name, str) else "<malformed>"] += 1
    return ok

"""Links between the blocks (paper Section 8): sensors → controller and controller → motor drivers.

The paper's embedded target lost its time on the wires: serial links adding 20–30 ms, a CAN bus with
8-byte frames and 16 receive buffers, a control step that started before all measurements had arrived.
A :class:`Link` reproduces each effect for one path (``imu``, ``vision``, ``tachometer``: sensor →
controller; ``motors``: controller → motor drivers):

* **latency and jitter**: a message sent at t arrives at t + ``latency_s`` + U(0, ``jitter_s``). An
  unframed (serial) link is a FIFO: a message never overtakes the previous one.
* **CAN framing** (``framing = "can"``): the values are packed as **float32 pairs, one pair per 8-byte
  frame** (little-endian IEEE 754 single precision; an odd count pads the last frame), so they arrive
  rounded to float32 (relative error ≤ 2⁻²⁴). Each frame has its own jitter, is lost with
  ``frame_loss_prob`` and held back by ``reorder_delay_s`` with ``reorder_prob`` (so it arrives after
  frames sent after it).
* **receive buffers**: the receiver's acquisition task empties the CAN controller's ``rx_buffers``
  mailboxes every ``acquisition_period_s``; frames that arrive between two polls beyond the number of
  mailboxes are lost (counted as ``overflow``).
* **integrity gate** (``integrity_gate``, default on): the receiver hands over a measurement set only when
  all its frames have arrived; a newer complete set discards older incomplete ones. Without the gate each
  frame overwrites its slot as it arrives and the receiver hands over whatever the slots hold, which can
  mix frames of different sets (counted as ``mixed``): the failure the paper's gate prevents.

Presets (``--set links.imu=serial``): ``ideal`` (no delay), ``serial`` (20 ms + U(0, 10 ms)), ``can``
(0.2 ms + U(0, 0.1 ms), CAN framing, 16 buffers, gate on). Randomness comes from the generator given to
the link (one per path, from the run's seed).
"""

from __future__ import annotations

import bisect

import math
import struct
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

from qsim.link_rows import (L_ACQ, L_CAP, L_DELIV, L_HELD, L_JIT, L_LAT, L_NF, L_ON, L_P0, L_PEND, L_REJ, L_SENT,
                            L_UI, L_ULEN, draw_free_poll, poll)
from qsim.sensors.base import ValidatedConfig, cfg

__all__ = ["LinkConfig", "Link", "PATHS", "PRESETS", "poll", "pack_frames", "unpack_frames", "make_links",
           "link_config", "check_acquisition"]

PATHS = ("imu", "vision", "tachometer", "motors")
PRESETS: dict[str, dict[str, Any]] = {
    "ideal": {},
    "serial": {"latency_s": 0.02, "jitter_s": 0.01},
    "can": {"latency_s": 2e-4, "jitter_s": 1e-4, "framing": "can"},
}


_STRUCTS: dict[int, struct.Struct] = {}


def _to_float32(v: float) -> float:
    """One value as a CAN frame carries it when ``struct`` cannot pack it: beyond float32's range it is ±inf
    (what a C float conversion, and so an embedded transmitter, gives; ``struct`` raises instead)."""
    try:
        return struct.unpack("<f", struct.pack("<f", v))[0]
    except OverflowError:
        return math.copysign(math.inf, v)


def _pack(st: struct.Struct, values) -> bytes:
    """``st.pack(*values)``, a value beyond float32's range sent as ±inf (see :func:`_to_float32`)."""
    try:
        return st.pack(*values)
    except OverflowError:
        return st.pack(*[_to_float32(v) for v in values])


def _struct(n_floats: int) -> struct.Struct:
    st = _STRUCTS.get(n_floats)
    if st is None:
        st = _STRUCTS[n_floats] = struct.Struct(f"<{n_floats}f")
    return st


def pack_frames(values) -> list[bytes]:
    """CAN payloads (8 bytes each) for ``values``: float32 pairs, the last padded with 0.0 when odd."""
    vals = list(values)
    if len(vals) % 2:
        vals.append(0.0)
    raw = _pack(_struct(len(vals)), vals)
    return [raw[i:i + 8] for i in range(0, len(raw), 8)]


def unpack_frames(frames, n: int) -> tuple[float, ...]:
    """Inverse of :func:`pack_frames`: the first ``n`` values (float32-rounded, as Python floats)."""
    return _struct(2 * len(frames)).unpack(b"".join(frames))[:n]


@dataclass(frozen=True)
class LinkConfig(ValidatedConfig):
    """One path's link. ``--set links.PATH.FIELD=VALUE`` (PATH: imu, vision, tachometer, motors)."""

    sensor = "link"

    latency_s: float = cfg(0.0, "s", "nonneg", "fixed transport delay")
    jitter_s: float = cfg(0.0, "s", "nonneg", "extra delay, uniform in [0, jitter_s], per message (per frame on CAN)")
    loss_prob: float = cfg(0.0, "", "prob", "unframed link: probability that a message is lost")
    framing: str = cfg("none", "", "choice", "'none' (serial: whole messages, FIFO) or 'can' (8-byte frames)",
                       choices=("none", "can"))
    frame_loss_prob: float = cfg(0.0, "", "prob", "CAN: probability that a frame is lost")
    reorder_prob: float = cfg(0.0, "", "prob", "CAN: probability that a frame is held back by reorder_delay_s")
    reorder_delay_s: float = cfg(1e-3, "s", "nonneg", "CAN: how long a reordered frame is held back")
    rx_buffers: float = cfg(16.0, "", "positive", "CAN: receive mailboxes emptied at each acquisition poll")
    acquisition_period_s: float = cfg(1e-3, "s", "positive", "CAN: the receiver polls its mailboxes this often")
    integrity_gate: bool = cfg(True, "", "bool", "CAN: hand over a set only when all its frames have arrived")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.rx_buffers != int(self.rx_buffers):
            raise ValueError(f"link.rx_buffers: expected a whole number of mailboxes, got {self.rx_buffers!r}")

    def max_delay(self, physics_dt: float) -> float:
        """The longest a message can take [s] (latency, jitter, reordering, rounding up to the receiver's
        poll or physics step)."""
        d = self.latency_s + self.jitter_s
        if self.framing == "can":
            return d + (self.reorder_delay_s if self.reorder_prob > 0 else 0.0) + self.acquisition_period_s
        return d + physics_dt

    @property
    def ideal(self) -> bool:
        return (self.latency_s == 0.0 and self.jitter_s == 0.0 and self.loss_prob == 0.0
                and self.framing == "none")


def link_config(path: str, spec: Any) -> LinkConfig:
    """A path's config from a preset name or a table (which may name a ``preset`` to start from).
    Errors name ``links.PATH.FIELD``."""
    if path not in PATHS:
        raise ValueError(f"links: unknown path {path!r}, expected one of {', '.join(PATHS)}")
    if isinstance(spec, str):
        spec = {"preset": spec}
    if not isinstance(spec, Mapping):
        raise ValueError(f"links.{path}: expected a preset name ({', '.join(PRESETS)}) or a table, got {spec!r}")
    spec = dict(spec)
    preset = spec.pop("preset", "ideal")
    if preset not in PRESETS:
        raise ValueError(f"links.{path}.preset: expected one of {', '.join(PRESETS)}, got {preset!r}")
    try:
        return LinkConfig.from_mapping({**PRESETS[preset], **spec})
    except ValueError as exc:
        raise ValueError(str(exc).replace("link.", f"links.{path}.", 1).replace("link:", f"links.{path}:", 1)) from None


def check_acquisition(path: str, config: LinkConfig, physics_dt: float) -> None:
    """A CAN receiver polls on the physics-step grid: its period must be a whole multiple of the step."""
    if config.framing != "can":
        return
    ratio = config.acquisition_period_s / physics_dt
    if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
        raise ValueError(f"links.{path}.acquisition_period_s: expected a whole multiple of the physics step "
                         f"{physics_dt:g} s, got {config.acquisition_period_s:g}")


class Link:
    """One path: ``send`` at the sender, ``receive(t)`` at the receiver (see the module docstring).

    Args:
        name: the path (for counters and messages).
        config: :class:`LinkConfig`.
        rng: this link's generator.
        physics_dt: arrival times are rounded up to this grid (the receiver cannot act between physics
            steps); the CAN acquisition period must be a whole multiple of it.

    Counters: ``sent``, ``delivered``, ``lost`` (messages or frames), ``overflow`` (frames beyond the
    mailboxes), ``stale`` (incomplete sets discarded by a newer complete one), ``mixed`` (ungated sets
    that mixed frames of different messages).
    """

    def __init__(self, name: str, config: LinkConfig, rng: np.random.Generator, physics_dt: float = 1e-3) -> None:
        self.name = name
        self.config = c = config
        self.rng = rng
        self._dt = physics_dt
        self._can = c.framing == "can"
        if self._can:
            check_acquisition(name, c, physics_dt)
            self._acq = c.acquisition_period_s
        # the whole-message fast path: needs every frame to arrive (no loss), in order (no reordering), and
        # the gate's semantics (ungated receivers compose slots frame by frame)
        self._whole = self._can and c.frame_loss_prob == 0.0 and c.reorder_prob == 0.0 and c.integrity_gate
        self._lat, self._jit, self._cap = c.latency_s, c.jitter_s, int(c.rx_buffers)
        self._load: dict[float, int] = {}
        self._formats: dict[int, tuple] = {}  # number of values → (frames, pack, unpack, even)
        self._whole_vals: dict[int, tuple] = {}
        self._inflight: list = []  # sorted by arrival: (arrival, seq, msg_id, index, payload, message)
        self._seq = 0
        self._msg = 0
        self._last_arrival = -math.inf
        self._u: list[float] = []
        self._ui = 0
        # CAN receiver state
        self._parts: dict[int, dict[int, bytes]] = {}  # gated: message id → frames received
        self._meta: dict[int, tuple] = {}  # message id → (t_measured, n values, name, t_sent)
        self._last_complete = -1
        self._slots: dict[int, tuple[int, bytes]] = {}  # ungated: frame index → (message id, payload)
        self._dirty = False
        self.sent = self.delivered = self.lost = self.overflow = self.stale = self.mixed = 0

    def _uniform(self) -> float:
        i = self._ui
        if i >= len(self._u):
            self._u = self.rng.random(512).tolist()
            i = 0
        self._ui = i + 1
        return self._u[i]

    def _ceil(self, t: float) -> float:
        dt = self._dt
        return math.ceil(t / dt - 1e-9) * dt

    # ----------------------------------------------------------------------------------------------
    def send(self, t: float, values, t_measured: float | None = None, sensor: str = "") -> None:
        """Send ``values`` at time ``t`` [s]; ``t_measured`` travels with them (default t)."""
        self.sent += 1
        tm = t if t_measured is None else t_measured
        if self._whole:
            # no frame loss or reordering configured: when every frame of the message reaches the same
            # acquisition poll it is handed over whole at that poll, exactly as frame-by-frame reassembly
            # would (same draws, same arrival, same float32 values), only cheaper
            mid = self._msg
            self._msg = mid + 1
            n = len(values)
            fmt = self._formats.get(n)
            if fmt is None:
                st = _struct(n + n % 2)
                fmt = self._formats[n] = ((n + 1) // 2, st.pack, st.unpack, n % 2 == 0)
            nf = fmt[0]
            acq, jit = self._acq, self._jit
            # every frame at one poll whatever its draw (the common case: latency + jitter within one poll
            # period): the draws are only consumed
            p0 = draw_free_poll(t, self._lat, jit, acq, len(self._u) - self._ui, nf)
            if p0 >= 0.0:
                if jit:
                    self._ui += nf
                same = True
            else:
                base = t + self._lat
                polls = [poll(base + jit * self._uniform(), acq) for _ in range(nf)]
                p0 = polls[0]
                same = all(p == p0 for p in polls)
            if same:
                # book the nf frames in the poll's mailboxes: past polls forgotten, beyond the mailboxes the
                # frame-by-frame path below models the overflow
                load = self._load
                if len(load) > 16:
                    for k in [k for k in load if k < t]:
                        del load[k]
                used = load.get(p0, 0) + nf
                if used <= self._cap:
                    load[p0] = used
                    try:
                        vals = fmt[2](fmt[1](*values)) if fmt[3] else fmt[2](fmt[1](*values, 0.0))[:n]
                    except OverflowError:  # a value beyond float32's range: ±inf (never fused at the receiver)
                        vals = tuple(_to_float32(v) for v in values)
                    self._push(p0, mid, -2, nf, (p0, tm, vals, sensor))
                    return
                polls = [p0] * nf
            frames = pack_frames(values)
            self._meta[mid] = (tm, n, sensor)
            load = self._load
            for i, (fr, arr) in enumerate(zip(frames, polls)):
                load[arr] = load.get(arr, 0) + 1  # these frames use mailboxes too (in send order)
                self._push(arr, mid, i, fr, None)
            return
        c = self.config
        if not self._can:
            if c.loss_prob and self._uniform() < c.loss_prob:
                self.lost += 1
                return
            arr = t + c.latency_s + (c.jitter_s * self._uniform() if c.jitter_s else 0.0)
            arr = max(self._ceil(arr), self._last_arrival)  # FIFO
            self._last_arrival = arr
            self._push(arr, -1, -1, None, (tm, tuple(values), sensor))
            return
        mid = self._msg
        self._msg = mid + 1
        frames = pack_frames(values)
        self._meta[mid] = (tm, len(values), sensor)
        for i, fr in enumerate(frames):
            if c.frame_loss_prob and self._uniform() < c.frame_loss_prob:
                self.lost += 1
                continue
            arr = t + c.latency_s + (c.jitter_s * self._uniform() if c.jitter_s else 0.0)
            if c.reorder_prob and self._uniform() < c.reorder_prob:
                arr += c.reorder_delay_s
            # the acquisition task sees a frame at the first poll at or after its arrival
            arr = poll(arr, self._acq)
            self._push(arr, mid, i, fr, None)

    def _push(self, arr, mid, idx, payload, message) -> None:
        self._seq += 1
        item = (arr, self._seq, mid, idx, payload, message)
        fl = self._inflight
        if not fl or fl[-1][0] <= arr:
            fl.append(item)
        else:
            bisect.insort(fl, item)

    def pending(self) -> int:
        return len(self._inflight)

    # ---------------------------------------------------------------------------------- linearisation
    # The messages in flight are the link's state (a delay is a chain of shift states): their values, oldest
    # first, for the linearisation of the loop (qsim.analysis). Arrival times and counts are not states (they do
    # not depend on the values); CAN framing rounds the values to float32, which finite differences cannot take.
    def get_state(self) -> np.ndarray:
        self._check_linear()
        return np.array([v for it in self._inflight for v in it[5][1]], dtype=float)

    def set_state(self, v) -> None:
        self._check_linear()
        v = np.asarray(v, dtype=float)
        i = 0
        for j, it in enumerate(self._inflight):
            tm, vals, sensor = it[5]
            n = len(vals)
            self._inflight[j] = (*it[:5], (tm, tuple(float(a) for a in v[i:i + n]), sensor))
            i += n

    @property
    def state_names(self) -> tuple:
        return tuple(f"{self.name}_link{j}_{i}" for j, it in enumerate(self._inflight) for i in range(len(it[5][1])))

    def _check_linear(self) -> None:
        if self._can:
            raise ValueError(f"links.{self.name}.framing: expected an unframed link for a linearisation (CAN framing "
                             f"rounds the values to float32), got can")

    def next_arrival(self) -> float | None:
        """Arrival time of the earliest message or frame in flight (None when nothing is)."""
        return self._inflight[0][0] if self._inflight else None

    # ----------------------------------------------------------------------------------------------
    def receive(self, t: float) -> list[tuple[float, float, tuple, str]]:
        """Messages the receiver has at time ``t``: (t_available, t_measured, values, sensor) in order.
        ``t_available`` is when the receiver got them (the arrival, or the poll that completed the set)."""
        fl = self._inflight
        if not fl:
            return []
        it = fl[0]
        limit = t + 1e-9
        if it[0] > limit:
            return []
        if self._can and (len(fl) == 1 or fl[1][0] > limit) and it[3] == -2 and not self._parts \
                and it[2] > self._last_complete:
            # the common case: one whole message, nothing half-received, mailboxes booked at send
            del fl[0]
            self._last_complete = it[2]
            self.delivered += 1
            return [it[5]]
        n = 1
        while n < len(fl) and fl[n][0] <= limit:
            n += 1
        ready = fl[:n]
        del fl[:n]
        if not self._can:
            self.delivered += n
            return [(it[0], it[5][0], it[5][1], it[5][2]) for it in ready]
        return self._receive_frames(ready)

    def _receive_frames(self, ready) -> list:
        c = self.config
        cap = int(c.rx_buffers)
        gate = c.integrity_gate
        out = []
        i = 0
        while i < len(ready):  # one acquisition poll at a time: frames that share an arrival (poll) instant
            poll = ready[i][0]
            j = i
            while j < len(ready) and ready[j][0] == poll:
                j += 1
            batch = ready[i:j]
            if len(batch) > 1:  # mailboxes: frames beyond ``cap`` at one poll are lost (a whole message counts its frames)
                budget, kept = cap, []
                for it in batch:
                    nf = it[4] if it[3] == -2 else 1
                    if nf <= budget:
                        kept.append(it)
                        budget -= nf
                    else:
                        self.overflow += nf
                batch = kept
            touched = []
            for (_, _, mid, idx, payload, message) in batch:
                if idx == -2:  # a whole message (see send): all its frames at once, completed below in order
                    if mid > self._last_complete:
                        self._parts[mid] = dict.fromkeys(range(payload))
                        self._meta[mid] = (message[1], len(message[2]), message[3])
                        self._whole_vals[mid] = message[2]
                        touched.append(mid)
                    continue
                if gate:
                    if mid <= self._last_complete:
                        continue  # a late frame of a set already superseded
                    parts = self._parts.get(mid)
                    if parts is None:
                        parts = self._parts[mid] = {}
                    parts[idx] = payload
                    touched.append(mid)
                else:
                    self._slots[idx] = (mid, payload)
                    self._dirty = True
            if gate:
                if touched:
                    out.extend(self._complete(poll, sorted(set(touched))))
            elif self._dirty:
                out.append(self._compose(poll))
            i = j
        self.delivered += len(out)
        return out

    def _complete(self, poll: float, touched) -> list:
        out = []
        parts_all, meta = self._parts, self._meta
        for mid in touched:
            parts = parts_all.get(mid)
            if parts is None or mid <= self._last_complete:
                continue
            tm, n, sensor = meta[mid]
            if len(parts) == (n + 1) // 2:
                if len(parts_all) > 1:
                    for old in [k for k in parts_all if k < mid]:  # older incomplete sets: superseded
                        del parts_all[old]
                        meta.pop(old, None)
                        self._whole_vals.pop(old, None)
                        self.stale += 1
                del parts_all[mid]
                meta.pop(mid, None)
                self._last_complete = mid
                vals = self._whole_vals.pop(mid, None)
                if vals is None:
                    vals = unpack_frames([parts[k] for k in sorted(parts)], n)
                out.append((poll, tm, vals, sensor))
        if len(meta) > 64:  # sets lost entirely (no frame arrived) and now older than the last complete one
            for old in [k for k in meta if k < self._last_complete and k not in parts_all]:
                del meta[old]
        return out

    def _compose(self, poll: float):
        """Ungated: the slots as they are now (possibly from different sets)."""
        self._dirty = False
        slots = self._slots
        ids = {mid for mid, _ in slots.values()}
        newest = max(ids)
        tm, n, sensor = self._meta.get(newest, (poll, 2 * len(slots), ""))
        nfr = (n + 1) // 2
        if len(slots) < nfr:  # the very first set is not complete yet: nothing meaningful to hand over
            self._dirty = True
            return (poll, tm, None, sensor)
        if len(ids) > 1:
            self.mixed += 1
        for old in [k for k in self._meta if k < min(ids)]:
            del self._meta[old]
        return (poll, tm, unpack_frames([slots[k][1] for k in range(nfr)], n), sensor)

    # ------------------------------------------------------------------------------- the compiled loop
    # A CAN link on its whole-message path is flown by the compiled loop (qsim._fly) as one row of floats (L_*);
    # the row holds at most one message in flight, and the loop hands it over only with nothing in flight.
    @property
    def compiled_ok(self) -> bool:
        """Whether the compiled loop can fly this link: CAN framing on its whole-message path (no frame loss, no
        reordering, the integrity gate on) and at least one mailbox per frame of a 6-value message."""
        return self._whole and self._cap >= 3

    def to_row(self, row: np.ndarray) -> bool:
        """This link's state as the compiled loop reads it (``row``: L_SIZE floats; the uniform draws are only
        counted there, never read); False (and nothing to fly) when a frame or a message is in flight or
        half-received."""
        if self._inflight or self._parts:
            return False
        row[L_LAT], row[L_JIT], row[L_ACQ], row[L_CAP] = self._lat, self._jit, self._acq, self._cap
        row[L_UI], row[L_ULEN], row[L_SENT], row[L_DELIV] = self._ui, len(self._u), self.sent, self.delivered
        row[L_PEND] = row[L_HELD] = row[L_REJ] = 0.0
        row[L_P0] = -math.inf
        row[L_ON] = 1.0
        return True

    def from_row(self, row: np.ndarray) -> tuple[int, int]:
        """Take back the state the compiled loop left in ``row`` (nothing in flight). Returns the messages it held
        (none fresh at a control instant) and rejected (a value not finite) for the receiver's counters."""
        n = int(row[L_SENT]) - self.sent
        if n:
            self._msg += n
            self._seq += n
            self._last_complete = self._msg - 1
            self._load = {float(row[L_P0]): int(row[L_NF])}  # the only poll a later message can still share
            self._ui = int(row[L_UI])
            self.sent = int(row[L_SENT])
        self.delivered = int(row[L_DELIV])
        return int(row[L_HELD]), int(row[L_REJ])

    def counters(self) -> dict[str, int]:
        return {"sent": self.sent, "delivered": self.delivered, "lost": self.lost, "overflow": self.overflow,
                "stale": self.stale, "mixed": self.mixed}


def make_links(spec: Mapping[str, Any] | None, seed: int, physics_dt: float) -> dict[str, Link]:
    """Links for the configured paths (paths not named, or ideal, get none: a direct connection)."""
    from qsim.sensors.suite import sensor_rng

    out = {}
    for path, sub in dict(spec or {}).items():
        c = link_config(path, sub)
        if not c.ideal:
            out[path] = Link(path, c, sensor_rng(seed, f"link:{path}"), physics_dt)
    return out

"""Links (paper Section 8): latency, FIFO, CAN packing, mailboxes, the integrity gate."""

import math
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qsim.links import Link, LinkConfig, link_config, pack_frames, unpack_frames


def _link(**kw) -> Link:
    return Link("imu", LinkConfig(**kw), np.random.default_rng(0), physics_dt=1e-3)


@pytest.mark.parametrize("k", [0, 1, 3, 7])
def test_latency_of_k_periods_delays_by_exactly_k_samples(k):
    """Sent every 10 ms, received at the same 10 ms instants: a latency of k·10 ms hands over, at sample j,
    exactly the message sent at sample j − k (and nothing before sample k)."""
    link = _link(latency_s=k * 0.01)
    got = []
    for j in range(30):
        link.send(j * 0.01, (float(j),))
        got.append([v[0] for _, _, v, _ in link.receive(j * 0.01)])
    for j, vals in enumerate(got):
        assert vals == ([float(j - k)] if j >= k else []), f"sample {j}: got {vals}, latency {k} periods"


def test_serial_link_is_fifo_under_jitter():
    link = _link(latency_s=0.02, jitter_s=0.015)
    for j in range(200):
        link.send(j * 0.005, (float(j),))
    out = link.receive(10.0)
    order = [v[0] for _, _, v, _ in out]
    assert order == sorted(order) and len(order) == 200
    arrivals = [a for a, _, _, _ in out]
    assert all(a2 >= a1 for a1, a2 in zip(arrivals, arrivals[1:]))
    lat = [a - v[0] * 0.005 for a, _, v, _ in out]
    assert min(lat) >= 0.02 - 1e-9 and max(lat) <= 0.02 + 0.015 + 1e-3 + 1e-9  # + one physics step of rounding


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(min_value=-3e38, max_value=3e38, allow_nan=False), min_size=1, max_size=9))
def test_can_pack_unpack_round_trips_to_float32(values):
    """float32 pairs in 8-byte frames: the round trip is exactly float32 rounding (relative error ≤ 2⁻²⁴
    for normal numbers; absolute ≤ 2⁻¹⁵⁰ below the normal range)."""
    frames = pack_frames(values)
    assert len(frames) == (len(values) + 1) // 2 and all(len(f) == 8 for f in frames)
    back = unpack_frames(frames, len(values))
    assert back == tuple(float(np.float32(v)) for v in values)
    for v, b in zip(values, back):
        assert abs(b - v) <= abs(v) * 2.0**-24 + 2.0**-149, (v, b)


def test_can_frame_layout_is_little_endian_float32_pairs():
    assert pack_frames([1.0, -2.5, 3.0]) == [struct.pack("<ff", 1.0, -2.5), struct.pack("<ff", 3.0, 0.0)]


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.0, 0.5), st.floats(0.0, 0.5), st.booleans())
def test_integrity_gate_never_hands_over_a_mixed_set(seed, loss, reorder, jitter):
    """With the gate every set handed over equals one sent set exactly (after float32 rounding), in order,
    whatever the frame loss, reordering and jitter."""
    link = Link("imu", LinkConfig(framing="can", latency_s=2e-4, jitter_s=3e-3 if jitter else 0.0,
                                  frame_loss_prob=loss, reorder_prob=reorder, reorder_delay_s=4e-3),
                np.random.default_rng(seed), physics_dt=1e-3)
    sent = {}
    received = []
    for j in range(60):
        vals = tuple(float(np.float32(j * 10 + i + 0.25)) for i in range(6))
        sent[vals] = j
        link.send(j * 0.01, vals, t_measured=j * 0.01)
        received += link.receive(j * 0.01 + 0.002)
    received += link.receive(1.0)
    idx = []
    for _, tm, vals, _ in received:
        assert vals in sent, f"handed over a set that was never sent: {vals}"
        assert math.isclose(tm, sent[vals] * 0.01), "t_measured does not belong to the values"
        idx.append(sent[vals])
    assert idx == sorted(idx) and len(set(idx)) == len(idx), f"out of order or repeated: {idx}"
    assert link.mixed == 0


def test_without_the_gate_lost_frames_mix_sets():
    link = Link("imu", LinkConfig(framing="can", latency_s=2e-4, frame_loss_prob=0.3, integrity_gate=False),
                np.random.default_rng(1), physics_dt=1e-3)
    sent = set()
    mixed_seen = 0
    for j in range(100):
        vals = tuple(float(j * 10 + i) for i in range(6))
        sent.add(vals)
        link.send(j * 0.01, vals)
        for _, _, v, _ in link.receive(j * 0.01 + 0.002):
            if v is not None and v not in sent:
                mixed_seen += 1
    assert mixed_seen > 0 and link.mixed == mixed_seen, (mixed_seen, link.mixed)


def test_mailboxes_overflow_when_polls_are_too_slow():
    """20 frames arriving before one poll, 16 mailboxes: 4 are lost (10 two-frame sets sent at once)."""
    link = Link("imu", LinkConfig(framing="can", acquisition_period_s=0.01), np.random.default_rng(0), 1e-3)
    for j in range(10):
        link.send(0.0005, (float(j),) * 4)
    out = link.receive(0.01)
    assert link.overflow == 4 and len(out) == 8, (link.overflow, len(out))


def test_link_config_presets_and_errors():
    assert link_config("imu", "serial").latency_s == 0.02
    assert link_config("motors", {"preset": "can", "frame_loss_prob": 0.1}).framing == "can"
    with pytest.raises(ValueError, match=r"links\.imu\.jitter_s: expected a non-negative number in s, got -1"):
        link_config("imu", {"jitter_s": -1})
    with pytest.raises(ValueError, match=r"links\.vision\.rx_buffers: expected a whole number"):
        link_config("vision", {"rx_buffers": 2.5})
    with pytest.raises(ValueError, match="acquisition_period_s: expected a whole multiple of the physics step"):
        Link("imu", LinkConfig(framing="can", acquisition_period_s=1.5e-3), np.random.default_rng(0), 1e-3)


@settings(max_examples=120, deadline=None)
@given(st.integers(0, 10_000), st.one_of(st.just(0.0), st.floats(0.0, 4e-3)), st.integers(1, 16),
       st.sampled_from([0.004, 0.001, 0.0005, 0.0013]), st.sampled_from([0.0, 2e-4, 7e-4]),
       st.lists(st.integers(1, 9), min_size=1, max_size=3), st.sampled_from([1e-3, 2e-3]))
def test_whole_message_fast_path_equals_frame_by_frame_reassembly(seed, jitter, cap, period, latency, sizes, acq):
    """Without loss or reordering the gated CAN link hands messages over whole when all their frames reach
    the same poll (and skips the per-frame poll arithmetic when the largest jitter cannot leave the first
    poll); the result (values, times, counters) and the random draws consumed must equal the frame-by-frame
    model, which is forced here by disabling the fast path, for any jitter (none: no draws), latency, poll
    period, number of mailboxes and message length (odd lengths pad the last frame)."""
    def run(whole: bool):
        link = Link("imu", LinkConfig(framing="can", latency_s=latency, jitter_s=jitter, rx_buffers=float(cap),
                                      acquisition_period_s=acq), np.random.default_rng(seed), physics_dt=1e-3)
        link._whole = whole
        out = []
        for j in range(80):
            n = sizes[j % len(sizes)]
            link.send(j * period, tuple(float(j + i / 8) + 1e-9 * i for i in range(n)), t_measured=j * period)
            if j % 3 == 0:
                out += link.receive(j * period)
        out += link.receive(1.0)
        return out, link.counters(), link._uniform()  # the next draw: both consumed the same number

    fast, slow = run(True), run(False)
    assert fast == slow
    assert fast[1]["delivered"] > 0 or fast[1]["overflow"] > 0, "nothing reached the receiver"


def test_whole_message_fast_path_is_taken_and_rounds_to_float32():
    """The bench's case (CAN preset, sent on the 10 ms grid): every message goes whole, arrives at the next
    1 ms poll, float32-rounded, and the jitter draws are consumed (3 per 6-value message)."""
    link = Link("imu", link_config("imu", "can"), np.random.default_rng(3), physics_dt=1e-3)
    vals = (0.1, -1.0 / 3.0, 2.0, 1e-8, 123.456, -7.0)
    ref = np.random.default_rng(3).random(512)
    for j in range(5):
        t = j * 0.01
        link.send(t, vals, t, "imu")
        assert link._inflight[-1][3] == -2, "not handed over whole"
        got = link.receive(t + 0.002)
        assert len(got) == 1
        t_av, tm, v, name = got[0]
        assert math.isclose(t_av, t + 0.001, abs_tol=1e-12) and tm == t and name == "imu"
        assert v == tuple(float(np.float32(x)) for x in vals) and v != vals
    assert link._uniform() == ref[15], "the frames' jitter draws were not consumed"
    assert link.counters() == {"sent": 5, "delivered": 5, "lost": 0, "overflow": 0, "stale": 0, "mixed": 0}


def _route_reference(direct, received):
    """The seam's routing as a stable sort by (imu, vision, rest; t_measured) of all samples: the calls the
    estimator gets and the tachometer sample the controller keeps."""
    from qsim.sensors.base import Measurement
    from qsim.estimation.seam import _ROUTE_ORDER

    ms = list(direct)
    for name, got in received.items():
        ms += [Measurement(tm, t_av, name, vals) for t_av, tm, vals, _ in got if vals is not None]
    ms.sort(key=_ROUTE_ORDER)
    calls = [(m.name, m.t_measured, m.values) for m in ms if m.name in ("imu", "vision")]
    tach = [m.values for m in ms if m.name == "tachometer"]
    return calls, (tach[-1] if tach else None)


@settings(max_examples=150, deadline=None)
@given(st.data())
def test_link_routing_equals_a_stable_sort_by_route_order(data):
    """_Estimation._route_links groups what the links deliver (and the unlinked paths' samples) instead of
    sorting them all: the estimator must get the same calls in the same order (IMU by time, then vision by
    time; ties keep the delivery order) and the controller the same tachometer sample."""
    from types import SimpleNamespace

    from qsim.sensors.base import Measurement
    from qsim.estimation.seam import _GROUP, CascadeSeam as _Estimation

    times = st.sampled_from([0.0, 0.001, 0.002, 0.003, 0.004])
    paths = data.draw(st.lists(st.sampled_from(["imu", "vision", "tachometer"]), unique=True))
    received = {}
    for name in paths:
        n = 6 if name != "tachometer" else 4
        items = data.draw(st.lists(st.tuples(times, st.booleans()), max_size=4))
        received[name] = [(0.002, tm, None if none else tuple(float(len(received) * 100 + i) + tm for _ in range(n)),
                           name) for i, (tm, none) in enumerate(items)]
    unlinked = [p for p in ("imu", "vision", "tachometer") if p not in paths]
    direct = [Measurement(tm, tm, name, (float(i),) * (6 if name != "tachometer" else 4))
              for i, (name, tm) in enumerate(data.draw(st.lists(st.tuples(st.sampled_from(unlinked or ["imu"]), times),
                                                                  max_size=4 if unlinked else 0)))]
    calls = []
    est = SimpleNamespace(imu_values=lambda t, v: calls.append(("imu", t, v)),
                          vision_values=lambda t, v: calls.append(("vision", t, v)))
    links = {name: SimpleNamespace(receive=lambda tc, got=got: list(got)) for name, got in received.items()}
    seam = SimpleNamespace(est=est, links=links, held=dict.fromkeys(links, 0), omega_meas=None,
                           suite=SimpleNamespace(rejected={}),
                           _routes=[(name, link.receive, _GROUP.get(name)) for name, link in links.items()])
    _Estimation._route_links(seam, list(direct), 0.002)
    want_calls, want_tach = _route_reference(direct, received)
    assert calls == want_calls
    assert seam.omega_meas == want_tach
    for name, got in received.items():
        assert seam.held[name] == (0 if any(v is not None for _, _, v, _ in got) else 1)


_F32_EDGES = [0.0, -0.0, 1e-46, -1e-45, 1.401298464324817e-45, 1.1754942106924411e-38, 1.0 + 2.0 ** -24,
              1.0 + 3 * 2.0 ** -24, 3.4028234663852886e38, 3.4028235677973362e38, 3.4028235677973366e38, 1e39,
              -1e300, math.inf, -math.inf]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.floats(allow_nan=False, width=64), min_size=6, max_size=6))
def test_the_compiled_loops_float32_frames_are_structs(values):
    """The compiled loop over CAN links rounds a message's values as ``qsim._fly.link_send`` does (numba's float32
    conversion, LLVM's fptrunc: IEEE round to nearest, ties to even) and must give the frames ``Link`` packs with
    ``struct`` (C's float conversion), bit for bit: over arbitrary doubles and the edges (subnormals, the halfway
    cases above 1, the largest float32 and the rounding boundary above it, beyond the range: ±inf by Link's
    overflow rule, which ``struct`` itself does not have: it raises)."""
    from qsim import _fly
    from qsim.link_rows import L_SIZE, L_V

    for vals in (values, _F32_EDGES[:6], _F32_EDGES[6:12], _F32_EDGES[9:15]):
        LS = np.zeros((1, L_SIZE))
        _fly.link_send(LS, 0, 0.0, 0.0, np.array(vals, dtype=float), len(vals))
        link = _link(framing="can")
        link.send(0.0, tuple(vals), 0.0, "imu")
        (_, _, got, _), = link.receive(1.0)
        assert np.array_equal(LS[0, L_V:L_V + len(vals)], np.array(got)), vals
        assert got == tuple(float(np.float32(v)) if abs(v) <= 3.4028235677973362e38 else math.copysign(math.inf, v)
                            for v in vals)


def test_a_value_beyond_float32s_range_arrives_as_inf_and_is_not_fused():
    """A finite value beyond float32's largest (and its rounding boundary) goes on the wire as ±inf, as an embedded
    transmitter's float conversion gives it (``struct`` raised OverflowError and ended the run); the seam rejects the
    message (not finite), so the estimator never fuses it."""
    for framing, kw in (("whole", {}), ("frames", {"frame_loss_prob": 1e-12})):
        link = _link(framing="can", **kw)
        link.send(0.0, (1e39, -1e39, 1.0, 2.0), 0.0, "tachometer")
        (_, _, got, _), = link.receive(1.0)
        assert got == (math.inf, -math.inf, 1.0, 2.0), framing
    assert pack_frames([1e39, 0.5]) == [struct.pack("<2f", math.inf, 0.5)]

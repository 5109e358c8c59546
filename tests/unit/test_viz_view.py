"""``qsim view`` without a browser: the viewer-state decoder against messages encoded here from the field
numbers of rerun's viewer_control.proto, what counts as "loaded", the viewport option, and the marker
that finds the processes a view started."""

import os
import subprocess
import sys
import uuid

import pytest

from viz.view import (MARKER, RecordingInfo, _schema_request, decode_entities, decode_state, marked_processes,
                      parse_size, pending)


def varint(v: int) -> bytes:
    v &= (1 << 64) - 1  # int64 on the wire: two's complement in ten bytes when negative
    out = bytearray()
    while True:
        out.append((v & 0x7F) | (0x80 if v > 0x7F else 0))
        v >>= 7
        if not v:
            return bytes(out)


def msg(*fields) -> bytes:
    """A protobuf message from (field number, value): int → varint, str/bytes → length-delimited."""
    out = b""
    for num, v in fields:
        if isinstance(v, int):
            out += varint(num << 3) + varint(v)
        else:
            b = v.encode() if isinstance(v, str) else v
            out += varint(num << 3 | 2) + varint(len(b)) + b
    return out


SID = "Recording:qsim:0087ff8e"


def state_bytes(end_ns: int, views=(("3D", "3-D", "/world"), ("TimeSeries", "x [m]", "/timeseries/position/x")),
                loading=(), start_ns: int = 0, report: str | None = None) -> bytes:
    timeline = msg((1, msg((1, "sim_time"))), (2, 2), (3, msg((1, start_ns), (2, end_ns))))
    recording = msg((1, SID), (2, timeline), (4, "about:recording"))
    v = [msg((1, f"id{i}"), (2, c), (3, n), (4, o), (5, 1),
             *([(6, msg((1, "error"), (2, report)))] if report and i == 0 else []))
         for i, (c, n, o) in enumerate(views)]
    return msg((1, "about:recording"), (2, SID), (3, recording), (4, "rerun+http://127.0.0.1:0"), *((5, x) for x in v),
               (6, "0.41.0"), *((7, msg((1, src), (2, f"Loading {src}…"))) for src in loading))


INFO = RecordingInfo(path="run.rrd", store_ids=(SID,), application_id="qsim",
                     timelines={"sim_time": (0, 2_990_000_000)}, entities=frozenset({"/world", "/events"}),
                     blueprint_views=("3-D", "x [m]"))


def test_decode_state_reads_recording_timeline_views_and_loading():
    s = decode_state(state_bytes(2_990_000_000, loading=("run.rrd",), start_ns=-5, report="no data"))
    assert s.active_store_id == SID and s.viewer_version == "0.41.0"
    (rec,) = s.recordings
    assert rec.store_id == SID
    assert [(t.name, t.start, t.end) for t in rec.timelines] == [("sim_time", -5, 2_990_000_000)]
    assert [(v.view_class, v.name, v.origin, v.visible) for v in s.views] == [
        ("3D", "3-D", "/world", True), ("TimeSeries", "x [m]", "/timeseries/position/x", True)]
    assert s.views[0].reports == ("error: no data",) and s.views[1].reports == ()
    assert s.loading == ("Loading run.rrd…",)


def test_a_timeline_without_data_has_no_range():
    rec = msg((1, SID), (2, msg((1, msg((1, "sim_time"))), (2, 2))))
    (tl,) = decode_state(msg((2, SID), (3, rec))).recordings[0].timelines
    assert (tl.name, tl.start, tl.end) == ("sim_time", None, None)


def test_loaded_only_when_the_whole_file_is_shown():
    assert pending(decode_state(state_bytes(2_990_000_000)), INFO, ["/world", "/events"]) == []
    half = pending(decode_state(state_bytes(1_500_000_000)), INFO)
    assert half == ["timeline sim_time: 0..1500000000 of 0..2990000000"], half
    no_views = pending(decode_state(state_bytes(2_990_000_000, views=())), INFO)
    assert no_views == ["views not shown: 3-D, x [m]"], no_views
    assert pending(decode_state(state_bytes(2_990_000_000, loading=("a",))), INFO) == ["loading Loading a…"]
    missing = pending(decode_state(state_bytes(2_990_000_000)), INFO, ["/world"])
    assert missing == ["1 entities not in the viewer, e.g. /events"], missing
    nothing = pending(decode_state(msg((6, "0.41.0"))), INFO)
    assert nothing[0] == f"recording {SID} not open" and "active recording is None" in nothing[1], nothing


def test_schema_request_and_response():
    req = bytes(_schema_request(100_000))
    assert req == msg((7, msg((3, 100_000)))), req.hex()
    world = msg((1, "/world"), (3, "rerun.archetypes.Transform3D"))
    resp = msg((7, msg((1, SID), (2, world), (2, msg((1, "/events"))))))
    assert decode_entities(resp) == ["/world", "/events"]


@pytest.mark.parametrize("text, size", [("1600x1000", (1600, 1000)), ("800X600", (800, 600))])
def test_parse_size(text, size):
    assert parse_size(text) == size


@pytest.mark.parametrize("text", ["1600", "axb", "100x1000", "1600x5000", "x"])
def test_parse_size_rejects(text):
    with pytest.raises(ValueError, match=r"--size: expected WIDTHxHEIGHT.*got"):
        parse_size(text)


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="needs /proc")
def test_marked_processes_finds_exactly_the_marked_ones():
    token = uuid.uuid4().hex
    code = "import time; time.sleep(60)"
    marked = subprocess.Popen([sys.executable, "-c", code], env=dict(os.environ, **{MARKER: token}))
    other = subprocess.Popen([sys.executable, "-c", code], env=dict(os.environ, **{MARKER: token + "x"}))
    try:
        import time

        for _ in range(50):  # the child's environment is readable once it has exec'd
            if marked_processes(token):
                break
            time.sleep(0.05)
        assert marked_processes(token) == [marked.pid]
    finally:
        for p in (marked, other):
            p.kill()
            p.wait()
    assert marked_processes(token) == []


def test_screenshot_wait_reports_its_progress(monkeypatch):
    """While the viewer loads, the wait says every PROGRESS_S how long it has waited, of how much (--wait), and
    what it waits for; it gives up at the deadline with what is missing."""
    import time

    import viz.view as v

    class Err(Exception):
        pass

    class Page:  # a viewer that never gets ready
        def wait_for_function(self, js, timeout, polling):
            time.sleep(min(timeout / 1e3, 0.05))
            raise Err("timeout")

    monkeypatch.setattr(v, "PROGRESS_S", 0.1)
    lines = []
    t0 = time.monotonic()
    say = v._progress(lines.append, t0, 0.5)
    say("started")
    state, entities, todo = v._poll(Page(), None, t0 + 0.5, Err, progress=say)
    assert state is None and todo == ["the viewer did not start"]
    assert lines[0].endswith("of at most 0.5 s (--wait): started"), lines
    waits = [ln for ln in lines if "still loading" in ln]
    assert 2 <= len(waits) <= 6, lines  # one per PROGRESS_S, not one per poll
    assert v._progress(None, t0, 1.0)("x") is None  # no callback: silent

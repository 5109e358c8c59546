"""``qsim view``: a recording in the rerun viewer, the way a user sees it.

:func:`screenshot` serves the file on loopback (``rerun FILE.rrd --serve-web`` on free ports, in its own
process group), opens the web viewer in headless chromium through playwright (software WebGL), polls
what the viewer itself reports it shows until the file's contents are all there, and saves the page.
The viewer paints everything on one canvas: the page has no text and its accessibility tree is one
node, so "loaded" is read from the viewer's state instead (``WebHandle.viewer_state()`` and the
``get_recording_schema`` viewer-control call of the page's ``window._handle``): the recordings with
their timelines' ranges, the blueprint's views, and the entities in the viewer's store. It is loaded
when every recording of the file is there with its timelines' full ranges, every view of the file's
blueprint is in the viewer's blueprint, and every entity of the file is in the viewer's store; the
screenshot is taken once two consecutive frames are identical.

Every process started here carries a marker in its environment; whatever is still running with it
when :func:`screenshot`, :func:`serve` or :func:`open_native` returns (also after an error, Ctrl-C or
SIGTERM) is stopped.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from collections import Counter
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from urllib.parse import quote

__all__ = ["CHROMIUM_ARGS", "RecordingInfo", "Shown", "ViewerState", "read_recording", "decode_state",
           "pending", "find_chromium", "screenshot", "serve", "open_native", "parse_size", "has_display"]

# what works with Debian's chromium and no GPU: WebGL through SwiftShader, nothing fetched from elsewhere
CHROMIUM_ARGS = ("--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--no-first-run", "--disable-quic")
DEFAULT_SIZE = (1600, 1000)  # viewport in CSS px: the default blueprint's panels stay readable
MARKER = "QSIM_VIEW_SESSION"  # environment variable carried by every process qsim view starts
POLL_S = 0.5


# ------------------------------------------------------------------------------------------------
# what the file holds


@dataclass(frozen=True)
class RecordingInfo:
    """What an .rrd file holds: its recordings' store ids, the time range of every timeline
    (``{name: (start, end)}``, ns or sequence numbers), its entity paths, and the names of the views
    of its blueprint (empty without one)."""

    path: str
    store_ids: tuple[str, ...]
    application_id: str
    timelines: dict[str, tuple[int, int]]
    entities: frozenset[str]
    blueprint_views: tuple[str, ...]


def _store_id(kind: str, app: str, rec: str) -> str:
    # the viewer's form: Kind:application:recording, a colon in the application id escaped
    return f"{kind}:{app.replace(chr(92), chr(92) * 2).replace(':', chr(92) + ':')}:{rec}"


def read_recording(path: str | os.PathLike) -> RecordingInfo:
    """Read ``path`` with rerun's loader; ValueError naming the file when it is not a readable .rrd."""
    import pyarrow.compute as pc
    import rerun as rr

    p = Path(path)
    if p.suffix != ".rrd":
        raise ValueError(f"FILE: expected a rerun recording ending in .rrd, got {str(path)!r}")
    if not p.is_file():
        raise ValueError(f"FILE: expected an existing .rrd file, got {str(path)!r} (no such file)")
    try:
        reader = rr.chunk.RrdReader(p)
        recordings, blueprints = reader.recordings(), reader.blueprints()
        if not recordings:
            raise ValueError(f"FILE: expected a rerun recording with at least one recording in it, "
                             f"got none in {str(path)!r}")
        timelines: dict[str, tuple[int, int]] = {}
        entities: set[str] = set()
        for store in recordings:
            for ch in reader.stream(store=store):
                if ch.entity_path != "/__properties":
                    entities.add(ch.entity_path)
                if ch.is_static:
                    continue
                rb = ch.to_record_batch()
                for f in rb.schema:
                    if (f.metadata or {}).get(b"rerun:kind") == b"index":
                        col = rb.column(f.name).cast("int64")
                        lo, hi = pc.min(col).as_py(), pc.max(col).as_py()
                        if lo is None:
                            continue
                        a, b = timelines.get(f.name, (lo, hi))
                        timelines[f.name] = (min(a, lo), max(b, hi))
        views: list[str] = []
        for store in blueprints[:1]:
            for ch in reader.stream(store=store):
                rb = ch.to_record_batch()
                if "ViewBlueprint:display_name" in rb.schema.names:
                    views += [n for row in rb.column("ViewBlueprint:display_name").to_pylist() if row for n in row]
    except (RuntimeError, OSError) as exc:
        raise ValueError(f"FILE: expected a readable rerun recording (.rrd), got {str(path)!r}: "
                         f"{' '.join(str(exc).split())}") from None
    return RecordingInfo(str(p), tuple(_store_id("Recording", s.application_id, s.recording_id) for s in recordings),
                         recordings[0].application_id, timelines, frozenset(entities), tuple(views))


# ------------------------------------------------------------------------------------------------
# what the viewer shows: its state, protobuf messages of rerun.viewer_control.v1alpha1


def _varint(b: bytes, i: int) -> tuple[int, int]:
    r = s = 0
    while True:
        c = b[i]
        i += 1
        r |= (c & 0x7F) << s
        s += 7
        if c < 0x80:
            return r, i


def _fields(b: bytes):
    """(field number, value) pairs of one protobuf message: int for varints, bytes otherwise."""
    i = 0
    while i < len(b):
        key, i = _varint(b, i)
        num, wire = key >> 3, key & 7
        if wire == 0:
            v, i = _varint(b, i)
        elif wire == 2:
            n, i = _varint(b, i)
            v, i = b[i:i + n], i + n
        elif wire == 1:
            v, i = b[i:i + 8], i + 8
        elif wire == 5:
            v, i = b[i:i + 4], i + 4
        else:
            raise ValueError(f"viewer state: expected a protobuf message, got wire type {wire} at byte {i}")
        yield num, v


def _int64(v: int) -> int:
    return v - (1 << 64) if v >= 1 << 63 else v


@dataclass(frozen=True)
class ViewerTimeline:
    name: str
    start: int | None  # None: no data on it yet
    end: int | None


@dataclass(frozen=True)
class ViewerRecording:
    store_id: str
    timelines: tuple[ViewerTimeline, ...]


@dataclass(frozen=True)
class ViewerView:
    view_class: str  # "3D", "TimeSeries", "TextLog", ...
    name: str
    origin: str
    visible: bool
    reports: tuple[str, ...]  # "error: ..." / "warning: ...": what the view failed to show


@dataclass(frozen=True)
class ViewerState:
    """The viewer's ``GetStateResponse``: the active recording, the open recordings, the views of the
    active blueprint, and the sources still loading."""

    active_store_id: str | None
    recordings: tuple[ViewerRecording, ...]
    views: tuple[ViewerView, ...]
    loading: tuple[str, ...]
    viewer_version: str | None

    def recording(self, store_id: str) -> ViewerRecording | None:
        return next((r for r in self.recordings if r.store_id == store_id), None)


def decode_state(b: bytes) -> ViewerState:
    """``GetStateResponse`` (viewer_control.proto: 2 active_store_id, 3 recordings, 5 views,
    6 viewer_version, 7 loading) from the bytes ``WebHandle.viewer_state()`` returns."""
    active, recs, views, loading, version = None, [], [], [], None
    for num, v in _fields(b):
        if num == 2:
            active = v.decode()
        elif num == 3:  # ViewerRecording: 1 store_id, 2 timelines
            sid, tls = "", []
            for n2, v2 in _fields(v):
                if n2 == 1:
                    sid = v2.decode()
                elif n2 == 2:  # ViewerTimeline: 1 Timeline{1 name}, 3 TimeRange{1 start, 2 end}
                    name, rng = "", None
                    for n3, v3 in _fields(v2):
                        if n3 == 1:
                            name = dict(_fields(v3)).get(1, b"").decode()
                        elif n3 == 3:
                            d = dict(_fields(v3))
                            rng = (_int64(d.get(1, 0)), _int64(d.get(2, 0)))
                    tls.append(ViewerTimeline(name, *(rng or (None, None))))
            recs.append(ViewerRecording(sid, tuple(tls)))
        elif num == 5:  # ViewerView: 2 class, 3 name, 4 origin, 5 visible, 6 reports{1 severity, 2 summary}
            d: dict = {"reports": []}
            for n2, v2 in _fields(v):
                if n2 == 6:
                    r = dict(_fields(v2))
                    d["reports"].append(f"{r.get(1, b'').decode()}: {r.get(2, b'').decode()}")
                else:
                    d[n2] = v2
            views.append(ViewerView(d.get(2, b"").decode(), d.get(3, b"").decode(), d.get(4, b"").decode(),
                                    bool(d.get(5, 0)), tuple(d["reports"])))
        elif num == 6:
            version = v.decode()
        elif num == 7:  # ViewerLoadingSource: 1 name, 2 status
            d = dict(_fields(v))
            loading.append(d.get(2, d.get(1, b"")).decode())
    return ViewerState(active, tuple(recs), tuple(views), tuple(loading), version)


def _schema_request(max_entities: int = 1_000_000) -> list[int]:
    # ViewerControlRequest{7 get_recording_schema: GetRecordingSchemaRequest{3 max_entities}}
    inner = [0x18]
    v = max_entities
    while True:
        inner.append((v & 0x7F) | (0x80 if v > 0x7F else 0))
        v >>= 7
        if not v:
            break
    return [0x3A, len(inner), *inner]


def decode_entities(b: bytes) -> list[str]:
    """Entity paths of a ``ViewerControlResponse`` to ``get_recording_schema`` (field 7:
    GetRecordingSchemaResponse, 2 entities{1 entity_path})."""
    out: list[str] = []
    for num, v in _fields(b):
        if num == 7:
            for n2, v2 in _fields(v):
                if n2 == 2:
                    out.append(dict(_fields(v2)).get(1, b"").decode())
    return out


def pending(state: ViewerState, info: RecordingInfo, entities: list[str] | None = None) -> list[str]:
    """What of ``info`` the viewer does not show yet (empty: all of it)."""
    out = [f"loading {s}" for s in state.loading]
    for sid in info.store_ids:
        rec = state.recording(sid)
        if rec is None:
            out.append(f"recording {sid} not open")
            continue
        have = {t.name: t for t in rec.timelines}
        for name, (start, end) in info.timelines.items():
            t = have.get(name)
            if t is None or t.end is None:
                out.append(f"timeline {name}: no data")
            elif t.start > start or t.end < end:
                out.append(f"timeline {name}: {t.start}..{t.end} of {start}..{end}")
    if state.active_store_id not in info.store_ids:
        out.append(f"active recording is {state.active_store_id}, expected one of {', '.join(info.store_ids)}")
    missing_views = sorted(Counter(info.blueprint_views) - Counter(v.name for v in state.views))
    if missing_views:
        more = f" and {len(missing_views) - 3} more" if len(missing_views) > 3 else ""
        out.append(f"views not shown: {', '.join(missing_views[:3])}{more}")
    if entities is not None:
        gone = info.entities - set(entities)
        if gone:
            out.append(f"{len(gone)} entities not in the viewer, e.g. {sorted(gone)[0]}")
    return out


# ------------------------------------------------------------------------------------------------
# processes


def _free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def marked_processes(token: str, marker: str = MARKER) -> list[int]:
    """PIDs of running processes (not this one, not zombies) whose environment holds ``marker=token``."""
    entry = f"{marker}={token}".encode()
    out = []
    for d in Path("/proc").iterdir() if Path("/proc").is_dir() else ():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            if entry in (d / "environ").read_bytes().split(b"\0"):
                out.append(int(d.name))
        except OSError:  # gone meanwhile, or not ours to read
            pass
    return out


def _stop_marked(token: str, grace_s: float = 3.0) -> None:
    # a safety net: browser.close() and the server's group kill normally leave nothing to find here
    deadline = time.monotonic() + grace_s
    while (pids := marked_processes(token)) and time.monotonic() < deadline:
        time.sleep(0.1)
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass


@contextmanager
def _interruptible():
    """SIGTERM raises KeyboardInterrupt like Ctrl-C, so the cleanup in ``finally`` blocks runs."""
    def _raise(signum, frame):
        raise KeyboardInterrupt

    try:
        previous = signal.signal(signal.SIGTERM, _raise)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def find_chromium() -> str | None:
    """A chromium executable: $QSIM_CHROMIUM, else chromium or chromium-browser on PATH."""
    env = os.environ.get("QSIM_CHROMIUM")
    if env:
        return env if Path(env).is_file() else None
    return shutil.which("chromium") or shutil.which("chromium-browser")


def _require_browser() -> str:
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        raise ValueError("--screenshot: expected the playwright package (pip install 'playwright>=1.40'), "
                         "it is not installed") from None
    exe = find_chromium()
    if exe is None:
        raise ValueError("--screenshot: expected a chromium browser on PATH or in $QSIM_CHROMIUM "
                         "(Debian: apt-get install chromium), found none")
    return exe


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or not sys.platform.startswith("linux")


def parse_size(text: str) -> tuple[int, int]:
    """``WIDTHxHEIGHT`` in CSS px, each 200..4000."""
    w, sep, h = text.lower().partition("x")
    try:
        size = (int(w), int(h))
    except ValueError:
        size = None
    if not sep or size is None or not all(200 <= s <= 4000 for s in size):
        raise ValueError(f"--size: expected WIDTHxHEIGHT in px, each 200..4000, like 1600x1000, got {text!r}")
    return size


# ------------------------------------------------------------------------------------------------
# looking at it


@dataclass
class Shown:
    """What the headless viewer showed: ``loaded`` once nothing was ``pending`` (after ``seconds``)."""

    file: str
    url: str
    loaded: bool
    seconds: float
    pending: list[str]
    application_id: str | None
    active_recording: str | None
    timelines: dict[str, list[int | None]]
    views: list[dict]
    entities: list[str]
    viewer_version: str | None
    screenshot: str
    size: tuple[int, int]
    page_errors: list[str] = field(default_factory=list)  # uncaught exceptions in the page

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2, ensure_ascii=False)

    def summary(self) -> str:
        tl = ", ".join(f"{n} {_fmt_range(n, r)}" for n, r in self.timelines.items()) or "no timelines"
        head = (f"loaded in {self.seconds:.1f} s" if self.loaded
                else f"NOT loaded within {self.seconds:.0f} s ({'; '.join(self.pending)})")
        return (f"qsim view: {self.file}: {head}: application {self.application_id}, {tl}, "
                f"{len(self.entities)} entities, {len(self.views)} views")


def _fmt_range(name: str, r) -> str:
    if r[0] is None:
        return "empty"
    if name.endswith("time"):  # durations and timestamps are in ns
        return f"{r[0] / 1e9:g}..{r[1] / 1e9:g} s"
    return f"{r[0]}..{r[1]}"


_STATE_JS = "() => Array.from(window._handle.viewer_state())"
_CONTROL_JS = "async (req) => Array.from(await window._handle.viewer_control(new Uint8Array(req)))"
_READY_JS = "() => window._handle !== undefined && typeof window._handle.viewer_state === 'function'"
_PANIC_JS = ("() => window._handle !== undefined && window._handle.has_panicked() "
             "? window._handle.panic_message() : null")


def screenshot(path: str | os.PathLike, out: str | os.PathLike, *, wait_s: float = 120.0,
               size: tuple[int, int] = DEFAULT_SIZE, progress=None) -> Shown:
    """Open ``path`` in the web viewer in headless chromium, wait (at most ``wait_s``) until it shows
    all of the file, and save the page as ``out`` (PNG) — also when it does not (``loaded`` False).
    ``progress``: called with one line per stage and, while waiting, every ``PROGRESS_S`` seconds with the
    elapsed time and what the viewer does not show yet (``qsim view --screenshot`` prints them to stderr)."""
    if not wait_s > 0:
        raise ValueError(f"--wait: expected a positive time in s, got {wait_s}")
    if Path(out).suffix.lower() != ".png":
        raise ValueError(f"--screenshot: expected a file name ending in .png, got {str(out)!r}")
    if not Path(out).resolve().parent.is_dir():
        raise ValueError(f"--screenshot: expected an existing folder for the file, "
                         f"got {str(Path(out).resolve().parent)!r}")
    info = read_recording(path)
    chromium = _require_browser()
    from playwright.sync_api import Error as PlaywrightError
    from playwright.sync_api import sync_playwright

    from viz.recorder import WebServer

    token = uuid.uuid4().hex
    marked = {MARKER: token}
    t0 = time.monotonic()
    deadline = t0 + wait_s
    server = None
    say = _progress(progress, t0, wait_s)  # from the browser's start on: a user error before it is one line
    try:
        with _interruptible():
            server = WebServer(grpc_port=_free_port(), web_port=_free_port(), sources=(info.path,), flag="qsim view",
                               env=marked)
            url = f"{server.web_url}&renderer=webgl&persist=0"
            with sync_playwright() as pw:
                try:
                    browser = pw.chromium.launch(executable_path=chromium, args=list(CHROMIUM_ARGS), headless=True,
                                                 env=dict(os.environ, **marked))
                except PlaywrightError as exc:
                    first = next((ln for ln in str(exc).splitlines() if ln.strip()), "")
                    raise ValueError(f"--screenshot: expected {chromium} to start headless, "
                                     f"it did not: {first}") from None
                say("web viewer and headless chromium started; opening the page")
                try:
                    page = browser.new_page(viewport={"width": size[0], "height": size[1]})
                    errors: list[str] = []
                    page.on("pageerror", lambda e: errors.append(" ".join(str(e).split())[:300]))
                    try:
                        page.goto(url, timeout=max(1.0, deadline - time.monotonic()) * 1e3)
                        say("page open; loading the viewer (software rendering: tens of seconds to minutes)")
                        state, entities, todo = _poll(page, info, deadline, PlaywrightError, progress=say)
                    except PlaywrightError as exc:  # the page did not load at all
                        state, entities = None, None
                        todo = [f"the page did not load: {next(iter(str(exc).splitlines()), '')}"]
                    seconds = time.monotonic() - t0  # from starting the server to the viewer showing the file
                    say("the viewer shows all of the file; saving the page" if not todo else
                        f"gave up after --wait {wait_s:g} s ({todo[0]}); saving the page as it is")
                    png = _settled_png(page, deadline) if not todo else page.screenshot()
                    Path(out).write_bytes(png)
                finally:
                    browser.close()
    finally:
        if server is not None:
            server.stop()
        _stop_marked(token)
    return Shown(
        file=str(path), url=url, loaded=not todo, seconds=seconds,
        pending=todo, application_id=state.active_store_id.split(":")[1] if state and state.active_store_id else None,
        active_recording=state.active_store_id if state else None,
        timelines={t.name: [t.start, t.end] for r in (state.recordings if state else ())
                   if r.store_id == state.active_store_id for t in r.timelines},
        views=[asdict(v) for v in (state.views if state else ())], entities=sorted(entities or []),
        viewer_version=state.viewer_version if state else None, screenshot=str(out), size=tuple(size),
        page_errors=errors)


PROGRESS_S = 15.0  # seconds between two progress lines while waiting


def _progress(progress, t0: float, wait_s: float):
    """``say(line, pending=None)``: ``progress`` called with the elapsed time, the --wait budget and the line;
    a line with ``pending`` only every PROGRESS_S seconds."""
    last = [t0]

    def say(line: str, pending=None) -> None:
        if progress is None:
            return
        now = time.monotonic()
        if pending is not None:
            if now - last[0] < PROGRESS_S:
                return
            line = f"{line}: {pending}"
        last[0] = now
        progress(f"{now - t0:.0f} s of at most {wait_s:g} s (--wait): {line}")

    return say


def _poll(page, info: RecordingInfo, deadline: float, error_type, progress=None):
    """Poll the viewer's state until it shows all of ``info`` or ``deadline`` passes: (state, entities,
    what is still missing). ``progress``: a ``say`` of :func:`_progress`, told what is missing while waiting."""
    say = progress or (lambda line, pending=None: None)
    state, entities, todo = None, None, ["the viewer did not start"]
    while True:  # in slices, so that the wait reports its progress
        left = deadline - time.monotonic()
        try:
            page.wait_for_function(_READY_JS, timeout=max(1.0, min(left, PROGRESS_S)) * 1e3, polling=250)
            break
        except error_type:
            if time.monotonic() >= deadline:
                return state, entities, todo
            say("waiting", pending="the viewer is still loading (its WebAssembly and first frame)")
    say("the viewer runs; waiting until it shows all of the file")
    while True:
        panic = page.evaluate(_PANIC_JS)
        if panic:
            return state, entities, [f"the viewer crashed: {' '.join(str(panic).split())[:300]}"]
        state = decode_state(bytes(page.evaluate(_STATE_JS)))
        todo = pending(state, info)
        if not todo:
            try:  # the schema call fails until a recording is active
                entities = decode_entities(bytes(page.evaluate(_CONTROL_JS, _schema_request())))
            except error_type:
                entities = []
            todo = pending(state, info, entities)
        if not todo or time.monotonic() > deadline:
            return state, entities, todo
        say("waiting", pending=f"not shown yet: {todo[0]}" + (f" (and {len(todo) - 1} more)" if len(todo) > 1 else ""))
        time.sleep(POLL_S)


def _settled_png(page, deadline: float) -> bytes:
    """The page once two consecutive screenshots are identical (the plots drawn), or at ``deadline``."""
    last = page.screenshot()
    while time.monotonic() < deadline:
        time.sleep(0.2)
        now = page.screenshot()
        if now == last:
            return now
        last = now
    return last


def serve(path: str | os.PathLike, *, print_url=print) -> None:
    """Serve ``path`` to web viewers on loopback until Ctrl-C (or SIGTERM); print the URL to open."""
    info = read_recording(path)
    from viz.recorder import WebServer

    token = uuid.uuid4().hex
    server = None
    try:
        with _interruptible():
            server = WebServer(grpc_port=_free_port(), web_port=_free_port(), sources=(info.path,), flag="qsim view",
                               env={MARKER: token})
            print_url(f"web viewer for {path} at {server.web_url} (listening on {server.bind}); Ctrl-C to stop")
            try:
                while server.proc.poll() is None:
                    time.sleep(0.5)
            except KeyboardInterrupt:
                pass
    finally:
        if server is not None:
            server.stop()
        _stop_marked(token)


def open_native(path: str | os.PathLike) -> int:
    """The native viewer on ``path`` until its window is closed (or Ctrl-C); its exit code."""
    info = read_recording(path)
    from viz.recorder import die_with_parent, rerun_cli

    token = uuid.uuid4().hex
    env = dict(os.environ, RERUN_ANALYTICS=os.environ.get("RERUN_ANALYTICS", "0"), **{MARKER: token})
    proc = subprocess.Popen([rerun_cli(), info.path], stdin=subprocess.DEVNULL, env=env, start_new_session=True,
                            preexec_fn=die_with_parent())
    try:
        with _interruptible():
            return proc.wait()
    except KeyboardInterrupt:
        return 0
    finally:
        for sig in (signal.SIGTERM, signal.SIGKILL):
            if proc.poll() is not None:
                break
            try:
                os.killpg(proc.pid, sig)  # its own group: the viewer and anything it started
                proc.wait(timeout=5)
            except (ProcessLookupError, subprocess.TimeoutExpired):
                pass
        _stop_marked(token)

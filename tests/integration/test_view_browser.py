"""The recording in the real rerun viewer: ``qsim view FILE.rrd --screenshot`` opens a 3 s point run in
headless chromium, and the test asserts on what the viewer reports it shows (the recording's
application id, timeline range and entities, the default blueprint's views by class, name and origin,
no view reporting an error) and on the screenshot (not blank, the truth colour drawn). The same checker
fails on a recording without the blueprint and on one with nothing logged (marker ``slow``). ``qsim view`` leaves no
process behind, also when interrupted. One-line errors for user mistakes need no browser.

Browser tests are marked ``browser`` and skip where playwright or chromium is absent.
"""

import os
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path
from urllib.parse import parse_qs, unquote, urlsplit

import numpy as np
import pytest

pytest.importorskip("rerun")

import rerun.blueprint as rrb  # noqa: E402

from qsim.runner import load_scenario  # noqa: E402
from qsim.sim import simulate  # noqa: E402
from viz import layout as L  # noqa: E402
from viz.blueprint import build_blueprint  # noqa: E402
from viz.options import ViewOptions  # noqa: E402
from viz.recorder import Session  # noqa: E402
from viz.view import find_chromium  # noqa: E402

try:
    import playwright.sync_api  # noqa: F401

    _NO_BROWSER = (None if find_chromium()
                   else "no chromium on PATH or in $QSIM_CHROMIUM (Debian: apt-get install chromium)")
except ImportError:
    _NO_BROWSER = "playwright is not installed (pip install 'playwright>=1.40')"

needs_browser = [pytest.mark.browser,
                 pytest.mark.skipif(_NO_BROWSER is not None, reason=f"browser test skipped: {_NO_BROWSER}")]

DURATION_S = 3.0
SIZE = (1600, 1000)
TRUTH_RGB = L.COLORS["truth"]
MIN_TRUTH_PX = 300     # the 3 s point run draws ~1000 px of truth colour (trail, x/y/z series, legend)
MIN_GRAY_STD = 10.0    # a blank or single-colour page has 0; the viewer's page ~30
TOKEN_VAR = "QSIM_TEST_VIEW_TOKEN"


def cli(*args, env=None, **kw):
    return subprocess.run([sys.executable, "-m", "qsim.cli", *args], capture_output=True, text=True,
                          timeout=kw.pop("timeout", 300), env=env, **kw)


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    """``full``: a 3 s point run; ``no_blueprint``: the same without the blueprint; ``empty``: a
    recording (with the blueprint) in which nothing was logged. Each with the run's last sample time."""
    import viz.recorder as R

    d = tmp_path_factory.mktemp("view")
    sc = load_scenario("point").with_overrides({"duration": DURATION_S})
    out = {}
    with Session(ViewOptions(record=str(d / "full.rrd")), name="qsim run point") as s:
        res = simulate(sc, recorder=s.recorder())
    out["full"] = (d / "full.rrd", float(res["t"][-1]))
    real = R.build_blueprint
    R.build_blueprint = lambda labels=None: None  # set_sinks(default_blueprint=None): no blueprint store
    try:
        with Session(ViewOptions(record=str(d / "no_blueprint.rrd")), name="qsim run point") as s:
            simulate(sc, recorder=s.recorder())
    finally:
        R.build_blueprint = real
    out["no_blueprint"] = (d / "no_blueprint.rrd", float(res["t"][-1]))
    with Session(ViewOptions(record=str(d / "empty.rrd")), name="nothing logged"):
        pass
    out["empty"] = (d / "empty.rrd", None)
    return out


def blueprint_views() -> list[tuple[str, str, str]]:
    """(class, name, origin) of every view of the default one-run blueprint, from viz.blueprint."""
    def walk(c):
        for x in getattr(c, "contents", None) or []:
            if isinstance(x, rrb.View):
                yield x.class_identifier, x.name, x.origin
            else:
                yield from walk(x)

    return list(walk(build_blueprint(None).root_container))


def what_is_wrong(shown: dict, t_end_s: float | None) -> list[str]:
    """Every way the page differs from a 3 s point run in the default blueprint (empty: none)."""
    from PIL import Image

    bad = []
    if not shown["loaded"]:
        bad.append(f"not loaded: {shown['pending']}")
    if shown["application_id"] != "qsim":
        bad.append(f"application id {shown['application_id']!r}, expected 'qsim'")
    tl = shown["timelines"].get(L.TIMELINE)
    want = None if t_end_s is None else [0, round(t_end_s * 1e9)]
    if tl is None or tl[0] is None:
        bad.append(f"no {L.TIMELINE} data in the viewer; timelines {shown['timelines']}")
    elif want is None or abs(tl[0] - want[0]) > 1e6 or abs(tl[1] - want[1]) > 1e6:
        bad.append(f"{L.TIMELINE} spans {tl} ns, expected {want}")
    for e in ("/" + L.QUADROTOR, "/world/trails/truth", "/world/trails/reference", "/" + L.REFERENCE_PATH,
              "/" + L.WAYPOINTS, "/timeseries/position/x/truth", "/timeseries/motors/voltage", "/" + L.EVENTS):
        if e not in shown["entities"]:
            bad.append(f"entity {e} not in the viewer")
    have = {(v["view_class"], v["name"], v["origin"]) for v in shown["views"]}
    for v in blueprint_views():
        if v not in have:
            bad.append(f"view {v} not in the viewer's blueprint")
    for v in shown["views"]:
        for r in v["reports"]:
            if r.startswith("error"):
                bad.append(f"view {v['name']!r} reports {r}")
    img = np.asarray(Image.open(shown["screenshot"]).convert("RGB"), dtype=int)
    if img.shape[:2] != (SIZE[1], SIZE[0]):
        bad.append(f"screenshot is {img.shape[1]}x{img.shape[0]} px, expected {SIZE[0]}x{SIZE[1]}")
    gray_std = float(img.mean(axis=2).std())
    if gray_std < MIN_GRAY_STD:
        bad.append(f"screenshot is blank: gray std {gray_std:.1f} < {MIN_GRAY_STD}")
    truth_px = int((np.abs(img - np.array(TRUTH_RGB)).max(axis=2) <= 16).sum())
    if truth_px < MIN_TRUTH_PX:
        bad.append(f"screenshot shows {truth_px} px of the truth colour {TRUTH_RGB}, expected >= {MIN_TRUTH_PX}")
    return bad


def _proc_stat(pid: str) -> tuple[int, int, str] | None:
    """(parent pid, start time in clock ticks, state) of a process, None once it is gone."""
    try:
        rest = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return int(rest[1]), int(rest[19]), rest[0]


class ProcessWatch:
    """Every process seen, while it runs, under ``root`` (by parent chain) or with TOKEN_VAR=``token``
    in its environment (the chromium zygote's children rewrite theirs, daemons leave the tree, so both),
    sampled every 0.1 s in a thread, their command lines read at each sample. :meth:`left` lists those still
    alive afterwards."""

    def __init__(self, root: int, token: str) -> None:
        import threading

        self.root, self.entry = root, f"{TOKEN_VAR}={token}".encode()
        self.seen: dict[tuple[int, int], str] = {}  # the latest command line of each process
        self.texts: set[str] = set()  # every command line seen
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _sample(self) -> None:
        procs = {}
        for d in Path("/proc").iterdir():
            if d.name.isdigit() and int(d.name) != os.getpid() and (st := _proc_stat(d.name)) is not None:
                procs[int(d.name)] = st
        for pid, (ppid, start, state) in procs.items():
            ours, p, hops = False, pid, 0
            while p > 1 and hops < 64 and not ours:
                ours, p, hops = p == self.root, procs.get(p, (0,))[0], hops + 1
            if not ours:
                try:
                    ours = self.entry in Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
                except OSError:
                    pass
            if ours and pid != self.root:
                # read at every sample: a process seen between its fork and its exec still shows its parent's
                # command line (or none), so a first read alone can miss what it runs (the --serve-web process
                # was missed so, twice under load); every command line it showed is kept for has()
                try:
                    cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
                except OSError:
                    cmd = "?" if (pid, start) not in self.seen else ""
                if cmd or (pid, start) not in self.seen:
                    self.seen[(pid, start)] = cmd[:160]
                    self.texts.add(cmd)

    def _run(self) -> None:
        while not self._stop.is_set():
            self._sample()
            self._stop.wait(0.1)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join()

    def has(self, text: str) -> bool:
        return any(text in c for c in list(self.texts))

    def left(self) -> list[str]:
        """Seen processes still alive (same pid and start time, not a zombie)."""
        out = []
        for (pid, start), cmd in self.seen.items():
            st = _proc_stat(str(pid))
            if st is not None and st[1] == start and st[2] != "Z":
                out.append(f"{pid}: {cmd}")
        return out


def run_watched(args: list[str], token: str, **kw) -> tuple[subprocess.Popen, ProcessWatch]:
    p = subprocess.Popen([sys.executable, "-m", "qsim.cli", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=dict(os.environ, **{TOKEN_VAR: token}), **kw)
    return p, ProcessWatch(p.pid, token)


def listening(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.2):
            return True
    except OSError:
        return False


def ports_of(url: str) -> tuple[int, int]:
    web = urlsplit(url).port
    grpc = urlsplit(unquote(parse_qs(urlsplit(url).query)["url"][0])).port
    return web, grpc


# ------------------------------------------------------------------------------------------------
# without a browser


@pytest.mark.parametrize("make, extra, words", [
    (None, [], ["expected an existing .rrd file", "missing.rrd"]),
    ("text", [], ["expected a rerun recording ending in .rrd", "notes.txt"]),
    ("garbage", [], ["expected a readable rerun recording", "garbage.rrd"]),
    ("full", ["--wait", "5"], ["--wait", "only used with --screenshot"]),
    ("full", ["--screenshot", "OUT.png", "--wait", "0"], ["--wait", "positive", "0"]),
    ("full", ["--screenshot", "OUT.png", "--size", "wide"], ["--size", "WIDTHxHEIGHT", "'wide'"]),
    ("full", ["--screenshot", "OUT.jpg"], ["--screenshot", ".png", "out.jpg"]),
    ("full", ["--screenshot", "OUT.png", "--chromium-missing"], ["expected a chromium browser", "found none"]),
    ("full", ["--screenshot", "OUT.png", "--playwright-missing"], ["expected the playwright package"]),
    pytest.param("full", ["--screenshot", "OUT.png", "--chromium-broken"], ["expected /bin/false to start headless"],
                 marks=pytest.mark.skipif(_NO_BROWSER is not None and "playwright" in _NO_BROWSER,
                                          reason="needs playwright")),
])
def test_view_user_errors_exit_2_with_one_line(recordings, tmp_path, make, extra, words):
    files = {None: tmp_path / "missing.rrd", "text": tmp_path / "notes.txt", "garbage": tmp_path / "garbage.rrd",
             "full": recordings["full"][0]}
    f = files[make]
    if make == "text":
        f.write_text("not a recording")
    if make == "garbage":
        f.write_bytes(b"RRF2 but nothing after it")
    env = dict(os.environ)
    args = [a.replace("OUT", str(tmp_path / "out")) for a in extra
            if not a.startswith(("--chromium-", "--playwright-"))]
    if "--chromium-missing" in extra:
        env["QSIM_CHROMIUM"] = str(tmp_path / "no-such-chromium")
    if "--chromium-broken" in extra:
        env["QSIM_CHROMIUM"] = "/bin/false"  # exits at once: playwright's launch fails
    if "--playwright-missing" in extra:
        code = ("import sys; sys.modules['playwright'] = None; sys.modules['playwright.sync_api'] = None; "
                "from qsim.cli import main; sys.exit(main(sys.argv[1:]))")
        r = subprocess.run([sys.executable, "-c", code, "view", str(f), *args], capture_output=True, text=True,
                           timeout=120, env=env)
    else:
        r = cli("view", str(f), *args, env=env)
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("qsim: error: ") and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert not (tmp_path / "out.png").exists()


def test_view_without_a_display_serves_the_file_until_ctrl_c(recordings):
    from urllib.request import urlopen

    path, _ = recordings["full"]
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    token = uuid.uuid4().hex
    p = subprocess.Popen([sys.executable, "-m", "qsim.cli", "view", str(path)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, env=dict(env, **{TOKEN_VAR: token}), start_new_session=True)
    watch = ProcessWatch(p.pid, token)
    try:
        line = p.stdout.readline()
        assert "web viewer for" in line and "Ctrl-C to stop" in line, (line, p.poll())
        url = next(w for w in line.split() if w.startswith("http://"))
        web, grpc = ports_of(url)
        assert urlsplit(url).hostname == "127.0.0.1" and listening(grpc), url
        with urlopen(f"http://127.0.0.1:{web}/", timeout=10) as r:
            assert b"re_viewer" in r.read(), "the web viewer's page does not load its wasm app"
        deadline = time.monotonic() + 10
        while not watch.has("--serve-web") and time.monotonic() < deadline:  # the watch has sampled it
            time.sleep(0.05)
        os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        watch.stop()
    assert p.returncode == 0 and "Traceback" not in err, (p.returncode, err)
    assert watch.has("--serve-web") and watch.left() == [], watch.seen
    assert not listening(web) and not listening(grpc)


# ------------------------------------------------------------------------------------------------
# in the browser


@pytest.mark.parametrize("kind", [pytest.param("full", marks=needs_browser)])
def test_view_shows_the_run_in_the_default_blueprint_and_leaves_nothing_running(recordings, tmp_path, kind):
    path, t_end = recordings[kind]
    out, report = tmp_path / "shot.png", tmp_path / "shown.json"
    t0 = time.monotonic()
    p, watch = run_watched(["view", str(path), "--screenshot", str(out), "--json", str(report), "--wait", "100"],
                           uuid.uuid4().hex)
    try:
        stdout, stderr = p.communicate(timeout=300)
    finally:
        watch.stop()
    took = time.monotonic() - t0
    assert p.returncode == 0, (p.returncode, stdout, stderr)
    import json

    shown = json.loads(report.read_text())
    assert what_is_wrong(shown, t_end) == [], stdout
    assert watch.has("chromium") and watch.has("--type=renderer") and watch.has("--serve-web"), watch.seen
    left = watch.left()
    assert left == [], (f"qsim view returned after {took:.0f} s; of {len(watch.seen)} processes, "
                        f"{len(left)} are left: {left}")
    web, grpc = ports_of(shown["url"])
    assert not listening(web) and not listening(grpc), f"ports {web}/{grpc} still listening"
    assert "loaded in" in stdout and str(out) in stdout, stdout


# marker slow: two more viewer sessions (each 15-40 s of headless chromium with software WebGL, a fifth of the
# default suite's time) that check the checker, not qsim; .ci/run runs them (python -m pytest -m slow)
@pytest.mark.parametrize("kind, expected", [
    pytest.param("no_blueprint", "view ('3D', '3-D', '/world') not in the viewer's blueprint",
                 marks=[*needs_browser, pytest.mark.slow]),
    pytest.param("empty", f"no {L.TIMELINE} data in the viewer", marks=[*needs_browser, pytest.mark.slow]),
])
def test_the_check_fails_without_the_blueprint_or_without_data(recordings, tmp_path, kind, expected):
    from viz.view import screenshot

    path, t_end = recordings[kind]
    shown = screenshot(path, tmp_path / "shot.png", wait_s=100, size=SIZE)
    import dataclasses

    bad = what_is_wrong(dataclasses.asdict(shown), t_end)
    assert shown.loaded, shown.pending  # the viewer showed the whole file: what is missing is in the file
    assert any(expected in b for b in bad), bad
    if kind == "empty":
        assert any("truth colour" in b for b in bad), bad  # and nothing drawn


# The view run by a launcher that holds it, once its poll of the viewer returns, with the page open and
# connected, until a signal arrives: the signal can never come too late. Without the hold, a view that
# finished loading between two polls of the test (seen on CI with a 22 s load) left nothing to interrupt.
HOLD = """
import pathlib, sys, time
import viz.view as v
real = v._poll
def held(*a, **k):
    out = real(*a, **k)
    tmp = pathlib.Path(sys.argv[1] + ".tmp")
    tmp.write_text(repr(out[2]))  # what was still pending: [] when loaded
    tmp.replace(sys.argv[1])  # whole when the test sees it
    while True:
        time.sleep(0.05)
v._poll = held
from qsim.cli import main
sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.parametrize("how, when", [
    pytest.param("SIGINT to the group (Ctrl-C)", "connected", marks=needs_browser),  # the page shows the file
    pytest.param("SIGTERM to qsim", "chromium", marks=needs_browser),  # the browser is starting
])
def test_an_interrupted_view_leaves_nothing_running(recordings, tmp_path, how, when):
    path, _ = recordings["full"]
    held = tmp_path / "held"
    token = uuid.uuid4().hex
    p = subprocess.Popen([sys.executable, "-c", HOLD, str(held), "view", str(path), "--screenshot",
                          str(tmp_path / "s.png"), "--wait", "200"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, env=dict(os.environ, **{TOKEN_VAR: token}),
                         start_new_session=True)  # its own group, as a shell's foreground job is
    watch = ProcessWatch(p.pid, token)
    try:
        deadline = time.monotonic() + 240  # a guard only: the launcher holds the view until the signal
        while not (held.exists() if when == "connected" else watch.has(when)):
            assert p.poll() is None, p.communicate()
            assert time.monotonic() < deadline, f"no process with {when!r} within 240 s"
            time.sleep(0.1)
        if when == "connected":
            assert held.read_text() == "[]", held.read_text()  # the page showed the whole file, and stays open
        if how.startswith("SIGINT"):
            os.killpg(p.pid, signal.SIGINT)
        else:
            p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        watch.stop()
    assert p.returncode == 130, (p.returncode, err)
    assert "Traceback" not in err, err
    left = watch.left()
    assert left == [], f"after {how}: of {len(watch.seen)} processes, {len(left)} are left: {left}"
    assert not (tmp_path / "s.png").exists()

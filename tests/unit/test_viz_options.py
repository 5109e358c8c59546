"""Run options of ``qsim run`` for recordings and figures: defaults (``--serve`` on loopback), one-line
errors, and the web server started on free ports listens on loopback only."""

import argparse
import socket
import subprocess
import sys

import pytest

from qsim.cli import add_run_args, view_from_args
from viz.options import DEFAULT_BIND, ViewOptions


def parse(*argv):
    ap = argparse.ArgumentParser()
    add_run_args(ap)
    return ap.parse_args(list(argv))


def test_serve_binds_loopback_by_default():
    args = parse("--serve")
    assert args.bind == "127.0.0.1"
    assert view_from_args(args).bind == "127.0.0.1" == DEFAULT_BIND
    assert ViewOptions(serve=True).bind == "127.0.0.1"


def test_web_server_command_uses_the_bind_address():
    from viz.recorder import web_server_command

    cmd = web_server_command()
    assert cmd[cmd.index("--bind") + 1] == "127.0.0.1", cmd
    cmd = web_server_command("0.0.0.0", 1234, 5678)
    assert cmd[cmd.index("--bind") + 1] == "0.0.0.0" and "1234" in cmd and "5678" in cmd, cmd


def test_no_options_no_view():
    assert view_from_args(parse()) is None
    v = view_from_args(parse("--plots", "figs"))
    assert v is not None and not v.records and v.plots == "figs"


@pytest.mark.parametrize("kw, words", [
    ({"record": "run.txt"}, ["--record", ".rrd", "run.txt"]),
    ({"record": "/no/such/dir/run.rrd"}, ["--record", "existing folder"]),
    ({"spawn": True, "serve": True}, ["--serve", "at most one", "--spawn"]),
    ({"connect": "http://localhost:9876"}, ["--connect", "rerun+http://", "http://localhost:9876"]),
    ({"bind": "0.0.0.0"}, ["--bind", "--serve", "0.0.0.0"]),
])
def test_bad_options_name_the_option(kw, words):
    with pytest.raises(ValueError) as exc:
        ViewOptions(**kw)
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg


def test_cli_bad_record_name_is_one_line_exit_2():
    r = subprocess.run([sys.executable, "-m", "qsim.cli", "run", "point", "--record", "x.txt"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("qsim: error: --record"), r.stderr


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _other_address() -> str | None:
    """A non-loopback address of this machine, if it has one."""
    try:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.connect(("192.0.2.1", 9))  # TEST-NET-1: no packet is sent for a UDP connect
            ip = s.getsockname()[0]
    except OSError:
        return None
    return None if ip.startswith("127.") else ip


@pytest.fixture(scope="module")
def web_server():
    from viz.recorder import WebServer

    try:
        server = WebServer(grpc_port=_free_port(), web_port=_free_port())
    except ValueError as exc:
        pytest.skip(f"rerun web viewer unavailable here: {exc}")
    yield server
    server.stop()
    assert server.proc.poll() is not None
    from viz.recorder import _port_open

    assert not _port_open("127.0.0.1", server.grpc_port), "the web viewer still listens after stop()"


def test_web_server_listens_on_loopback_only(web_server):
    from viz.recorder import _port_open

    g, w = web_server.grpc_port, web_server.web_port
    assert _port_open("127.0.0.1", g) and _port_open("127.0.0.1", w)
    other = _other_address()
    if other is not None:
        assert not _port_open(other, g), f"gRPC port reachable on {other}"
        assert not _port_open(other, w), f"web port reachable on {other}"
    assert web_server.web_url.startswith(f"http://127.0.0.1:{w}/?url=rerun%2Bhttp"), web_server.web_url


def test_connect_streams_a_run_to_a_listening_viewer(web_server):
    from qsim.runner import load_scenario, run_scenario

    sc = load_scenario("point").with_overrides({"duration": 0.5})
    out = run_scenario(sc, quiet=True, view=ViewOptions(connect=web_server.grpc_url))
    assert out["recording"]["connect"] == web_server.grpc_url and out["recording"]["warning"] is None, out["recording"]
    assert web_server.proc.poll() is None, "the viewer should still be running"


def test_connect_to_nothing_is_a_user_error():
    from viz.recorder import Session

    with pytest.raises(ValueError, match="--connect: expected a rerun viewer listening"):
        Session(ViewOptions(connect=f"rerun+http://127.0.0.1:{_free_port()}/proxy"))

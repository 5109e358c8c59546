"""A qsim process killed outright (SIGKILL: no cleanup runs) leaves no rerun viewer server behind."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

pytest.importorskip("rerun")


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(") ")[-1][0] != "Z"  # a zombie has died
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_sigkilled_parent_takes_its_web_viewer_server_with_it(tmp_path):
    child = textwrap.dedent("""
        import sys, time
        from viz.recorder import WebServer
        from viz.view import _free_port
        s = WebServer(grpc_port=_free_port(), web_port=_free_port(), timeout_s=60)
        print(s.proc.pid, flush=True)
        time.sleep(600)
    """)
    p = subprocess.Popen([sys.executable, "-c", child], stdout=subprocess.PIPE, text=True, cwd=os.getcwd())
    server = None
    try:
        server = int(p.stdout.readline())
        assert _alive(server), "the rerun server did not start"
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
        deadline = time.monotonic() + 10
        while _alive(server) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(server), f"rerun server {server} outlived its SIGKILLed parent {p.pid}"
    finally:
        if p.poll() is None:
            p.kill()
        if server is not None and _alive(server):
            os.kill(server, signal.SIGKILL)

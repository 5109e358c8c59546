"""SIGTERM is handled like Ctrl-C (stop, write what is done, exit 143); no process outlives a killed sweep.

Each case runs qsim in a child process whose driver sends the signal at a known point of the work (after the
recorder's n-th flush, after the campaign's n-th row), so the test does not depend on timing.
"""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

RERUN_CLI = Path(sys.executable).parent / "rerun"


def _driver(tmp_path, body: str, argv: list[str]) -> subprocess.Popen:
    script = tmp_path / "driver.py"
    script.write_text(textwrap.dedent(body) + textwrap.dedent(f"""
        if __name__ == "__main__":
            from qsim import cli
            sys.exit(cli.main({argv!r}))
    """))
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, cwd=tmp_path)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie (not reaped yet) is gone
        return Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def _wait_gone(pids, timeout=15.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout and any(_alive(p) for p in pids):
        time.sleep(0.2)
    return [p for p in pids if _alive(p)]


def test_sigterm_during_run_record_writes_summary_and_a_valid_recording(tmp_path):
    rrd, summary = tmp_path / "r.rrd", tmp_path / "s.json"
    body = """
        import os, signal, sys
        import viz.recorder as R
        real = R.RerunRecorder.flush
        calls = [0]
        def flush(self, k0, k1, events):
            real(self, k0, k1, events)
            calls[0] += 1
            if calls[0] == 3:  # in the loop, 3 flushes (1500 rows) done
                os.kill(os.getpid(), signal.SIGTERM)
        R.RerunRecorder.flush = flush
    """
    p = _driver(tmp_path, body, ["run", "point", "--plant", "analytic", "--quiet", "--record", str(rrd),
                                 "--summary", str(summary)])
    out, err = p.communicate(timeout=600)
    assert p.returncode == 143, (p.returncode, out, err)
    m = json.loads(summary.read_text())["metrics"]["point"]
    assert m["crash_reason"] == "interrupted" and not m["crashed"], m
    assert 14.9 <= m["sim_time_s"] < 30.0, m["sim_time_s"]  # stopped at the third flush (row 1500), before the end
    if RERUN_CLI.exists():
        v = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
        assert v.returncode == 0, v.stdout + v.stderr
    from viz.view import read_recording

    info = read_recording(rrd)
    t_max = max(hi for _, hi in info.timelines.values()) / 1e9
    # every row up to the interrupt is in the recording (none lost since the last flush)
    assert abs(t_max - m["sim_time_s"]) < 0.011, (t_max, m["sim_time_s"])


SWEEP_SPEC = 'scenario = "point"\nseeds = 12\n[overrides]\nduration = 2.0\nplant = "analytic"\n'

SWEEP_DRIVER = """
    import json, os, signal, sys, multiprocessing.forkserver as fs
    import qsim.campaign.backends as B
    import qsim.campaign.store as S
    pools = []
    real_pool = B.make_pool
    def make_pool(n):
        ex = real_pool(n)
        pools.append(ex)
        return ex
    B.make_pool = make_pool
    real_append = S.ResultsFile.append
    def append(self, row):
        real_append(self, row)
        if len(self.rows) == 2:
            pids = [p.pid for ex in pools for p in ex._processes.values()]
            server = getattr(fs._forkserver, "_forkserver_pid", None)
            with open("pids.json", "w") as fh:
                json.dump({"workers": pids, "forkserver": server, "main": os.getpid()}, fh)
            os.kill(os.getpid(), signal.SIG)
    S.ResultsFile.append = append
"""


@pytest.mark.parametrize("sig, code", [("SIGTERM", 143), ("SIGKILL", -9)])
def test_sweep_signal_keeps_rows_and_leaves_no_process(tmp_path, sig, code):
    spec = tmp_path / "spec.toml"
    spec.write_text(SWEEP_SPEC)
    p = _driver(tmp_path, SWEEP_DRIVER.replace("signal.SIG)", f"signal.{sig})"),
                ["sweep", str(spec), "--out", str(tmp_path / "out"), "--workers", "2", "--quiet", "--no-figures"])
    out, err = p.communicate(timeout=600)
    assert p.returncode == code, (p.returncode, out, err)
    pids = json.loads((tmp_path / "pids.json").read_text())
    assert len(pids["workers"]) == 2, pids
    left = _wait_gone(pids["workers"] + ([pids["forkserver"]] if pids["forkserver"] else []))
    assert left == [], f"processes left after {sig} of the sweep: {left} of {pids}"
    lines = (tmp_path / "out" / "results.csv").read_text().splitlines()
    assert len(lines) - 1 >= 2, lines  # the header and at least the two rows finished before the signal
    assert len(lines) - 1 < 12, f"{sig} did not stop the sweep: {len(lines) - 1} rows"
    if sig == "SIGTERM":  # the sweep says how to continue: the user's own command with --resume
        import shlex

        want = shlex.join(["qsim", "sweep", str(spec), "--out", str(tmp_path / "out"), "--workers", "2", "--quiet",
                           "--no-figures", "--resume"])
        (line,) = [ln for ln in err.splitlines() if ln.startswith("interrupted: ")]
        assert line == f"interrupted: {len(lines) - 1} of 12 runs done; resume with: {want}", line
        from qsim import cli

        assert cli.main(shlex.split(want)[1:]) == 0
        assert len((tmp_path / "out" / "results.csv").read_text().splitlines()) - 1 == 12

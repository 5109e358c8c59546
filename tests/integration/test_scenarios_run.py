"""Every scenario script runs headless (as `python scenarios/NAME.py`) for a short duration, and bad
scenario input gives one-line errors with exit code 2."""

import subprocess
import sys
from pathlib import Path

import pytest

from qsim.runner import SCENARIO_DIR, list_scenarios

SCRIPTS = sorted(p for p in SCENARIO_DIR.glob("*.py") if not p.name.startswith("_"))
# a short run in which every shipped fault and gust acts (1 s is refused there: the onset would be after the end)
DURATION = {"motor_fault": "6.5", "outliers": "5.5", "payload": "4.5", "wind": "15.5"}


def run(*args, **kw):
    return subprocess.run([*args], capture_output=True, text=True, timeout=300, **kw)


@pytest.fixture(scope="module")
def script_runs(tmp_path_factory):
    """Every script run as ``python scenarios/NAME.py --duration 1 --summary FILE`` (or just past its faults' onsets:
    :data:`DURATION`), two processes at a time
    where there are two cores (each is a fresh interpreter; most of its time is start-up): {script: (return
    code, stdout, stderr, summary file)}."""
    import os
    from concurrent.futures import ThreadPoolExecutor

    d = tmp_path_factory.mktemp("scripts")

    def one(script):
        out = d / f"{script.stem}.json"
        r = run(sys.executable, str(script), "--duration", DURATION.get(script.stem, "1"), "--summary", str(out))
        return script, (r.returncode, r.stdout, r.stderr, out)

    workers = max(1, min(2, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1))
    with ThreadPoolExecutor(max_workers=workers) as ex:
        return dict(ex.map(one, SCRIPTS))


@pytest.mark.parametrize("script", SCRIPTS, ids=[p.stem for p in SCRIPTS])
def test_script_runs_headless(script, script_runs):
    code, stdout, stderr, out = script_runs[script]
    assert code == 0, stderr
    assert "position_rms_m" in stdout and out.exists(), (stdout, out)


def test_list_names_every_script():
    assert set(list_scenarios()) == {p.stem for p in SCRIPTS} >= {"point", "compare", "path", "spiral"}


def test_run_accepts_a_script_path(tmp_path):
    script = tmp_path / "hop.py"
    script.write_text(
        "from qsim import Scenario\nSCENARIO = Scenario(name='hop', waypoints=((0, 0, 0.2, 0),), duration=2.0)\n"
    )
    r = run(sys.executable, "-m", "qsim.cli", "run", str(script), "--plant", "analytic")
    assert r.returncode == 0, r.stderr
    assert "hop" in r.stdout


@pytest.mark.parametrize(
    "args, words",
    [
        (["run", "nowhere"], ["unknown name", "'nowhere'", "point"]),
        (["run", "point", "--set", "warp=9"], ["unknown key", "'warp'"]),
        (["run", "point", "--set", "duration=fast"], ["duration", "number", "fast"]),
        (["run", "point", "--set", "waypoints=[]"], ["waypoints", "at least one"]),
        (["run", "point", "--set", "waypoints=[[1, 2, nan, 0]]"], ["waypoints[0]", "finite"]),
        (["run", "point", "--set", "params.vehicle.m=-2"], ["vehicle.m", "positive"]),
        (["run", "point", "--set", "control_dt=0.0015"], ["control_dt", "whole multiple"]),
        (["run", "point", "--set", "noequals"], ["KEY=VALUE"]),
        (["run", "missing.py"], ["expected an existing scenario script"]),
        (["run", "point", "--set", "model=\"nowhere.xml\""], ["model", "expected an existing MJCF file", "nowhere.xml"]),
        (["run", "path", "--set", "sensors.vision.latency_s=-0.1"], ["vision.latency_s", "non-negative", "-0.1"]),
        (["run", "path", "--set", "sensors.sonar.rate_hz=10"], ["unknown sensor", "'sonar'"]),
        (["run", "path", "--set", "sensors.imu.gyro_noise=1"], ["imu", "unknown key", "'gyro_noise'"]),
        (["run", "path", "--set", "noise_scale=-1"], ["noise_scale", "non-negative"]),
        (["run", "path", "--set", "estimator.impl=\"gpu\""], ["estimator.impl", "removed", "tests/oracles"]),
        (["run", "path", "--set", "estimator.replay_window_s=\"x\""], ["estimator.replay_window_s", "'x'"]),
        (["run", "path", "--set", "sensors.vision.rate_hz=30"], ["vision.rate_hz", "whole multiple"]),
        (["run", "path", "--estimator", "maybe"], ["estimator", "unknown estimator", "'maybe'", "on, off"]),
        (["run", "path", "--controller", "fancy"], ["controller", "unknown controller", "'fancy'", "se3"]),
        (["run", "path", "--controller", "se3", "--set", "controller_settings.gains.A_xi1=[1, 1, 1]"],
         ["controller_settings", "'gains.A_xi1'", "SE3Controller"]),
        (["run", "point", "--set", "trajectory.kind=spline"], ["trajectory.kind", "minsnap", "'spline'"]),
        (["run", "figure8", "--set", "trajectory.period=-2"], ["trajectory.period", "positive", "-2"]),
        (["run", "point", "--set", "trajectory.kind=circle", "--set", "trajectory.laps=[1]"], ["trajectory.laps"]),
    ],
)
def test_bad_scenario_input_exit_2_one_line(args, words):
    r = run(sys.executable, "-m", "qsim.cli", *args)
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], lines[0]

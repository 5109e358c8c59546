"""The command line: exit codes, one-line errors, JSON output."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from qsim import cli
from qsim.crosscheck import Row


def run(*args):
    return subprocess.run([sys.executable, "-m", "qsim.cli", *args], capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize(
    "args, words",
    [
        (["crosscheck", "--set", "vehicle.m=-1"], ["vehicle.m", "positive", "-1"]),
        (["crosscheck", "--set", "vehicle.nope=1"], ["unknown key", "nope"]),
        (["crosscheck", "--set", "vehicle.Ix=0"], ["vehicle.Ix", "positive"]),
        (["crosscheck", "--params", "missing.toml"], ["expected an existing TOML file", "missing.toml"]),
        (["crosscheck", "--model", "missing.xml"], ["expected an existing MJCF file", "missing.xml"]),
        (["crosscheck", "--only", "warp"], ["--only", "warp"]),
        (["frobnicate"], ["invalid choice"]),
    ],
)
def test_user_errors_exit_2_with_one_line(args, words):
    r = run(*args)
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], lines[0]


def test_malformed_toml_exits_2(tmp_path):
    f = tmp_path / "p.toml"
    f.write_text("[vehicle\nm=")
    r = run("crosscheck", "--params", str(f))
    assert r.returncode == 2 and "malformed TOML" in r.stderr, r.stderr


def test_crosscheck_json_and_exit_code(tmp_path):
    out = tmp_path / "cc.json"
    r = run("crosscheck", "--only", "hover", "--only", "gyroscopic", "--json", str(out))
    assert r.returncode == 0, r.stdout + r.stderr
    assert "effect" in r.stdout and "PASS" in r.stdout
    data = json.loads(out.read_text())
    assert {row["effect"] for row in data["rows"]} == {"hover", "gyroscopic"}
    assert all(row["passed"] for row in data["rows"])


def test_crosscheck_exits_1_when_a_row_fails(monkeypatch, capsys):
    bad = Row("hover", "forced failure", 0.0, 1.0, 1.0, 0.5, "m", "test")
    monkeypatch.setattr("qsim.crosscheck.run_crosscheck", lambda *a, **k: [bad])
    assert cli.main(["crosscheck"]) == 1
    assert "FAIL" in capsys.readouterr().out


def test_bench_writes_json(tmp_path):
    out = tmp_path / "bench.json"
    r = run("bench", "--seconds", "0.05", "--repeats", "1", "--no-startup", "--json", str(out))
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert "startup" not in data, "--no-startup still measured the start-up"
    ph = data["physics"]
    assert ph["bare_mj_step_us"] > 0 and ph["plant_step_us"] > 0
    assert ph["plant_overhead_ratio"] == pytest.approx(ph["plant_step_us"] / ph["bare_mj_step_us"])


@pytest.mark.slow  # about ten fresh interpreters, each importing mujoco (and numba)
def test_bench_startup_figures(tmp_path):
    out = tmp_path / "bench.json"
    r = run("bench", "--startup-only", "--repeats", "1", "--json", str(out))
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert "physics" not in data, "--startup-only measured the loops too"
    st = data["startup"]  # fresh processes: the run's start-up is its wall time minus the loop's
    assert 0 < st["run_point_startup_s"] < st["qsim_run_point_s"], st
    assert st["run_point_startup_s"] + st["run_point_flight_s"] <= st["qsim_run_point_s"] + 1e-9, st
    assert st["run_startup_ratio"] == pytest.approx(st["run_point_startup_s"] / st["import_numpy_mujoco_numba_s"])
    assert st["list_ratio"] == pytest.approx(st["qsim_list_s"] / st["import_numpy_mujoco_s"])
    assert "start-up" in r.stdout and "qsim list" in r.stdout, r.stdout[-2000:]


def test_a_clone_named_qsim_shadows_the_package_and_the_command_says_so(tmp_path):
    """`cd ~ && git clone … qsim && python -c "import qsim; qsim.Scenario"`: Python imports the clone's root as an
    empty namespace package (the AttributeError the README explains); the qsim command, unaffected, names the
    clone in one line."""
    import shutil

    repo = Path(__file__).resolve().parents[2]
    clone = tmp_path / "qsim"
    clone.mkdir()
    shutil.copy(repo / "pyproject.toml", clone / "pyproject.toml")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}  # as a user's shell has it
    r = subprocess.run([sys.executable, "-c", "import qsim; print(qsim.__file__); qsim.Scenario"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=60, env=env)
    if r.stdout.strip() == "None":  # an editable install (a meta-path finder, consulted after the folders)
        assert r.returncode == 1 and "AttributeError: module 'qsim' has no attribute 'Scenario'" in r.stderr, r.stderr
    else:  # a regular install in site-packages is a package, which wins over a namespace folder
        assert r.returncode == 0 and str(tmp_path) not in r.stdout, (r.stdout, r.stderr)
    # the console script puts its own folder first; emulate it with the repository first on sys.path
    cmd = f"import sys; sys.path.insert(0, {str(repo)!r}); from qsim.cli import main; sys.exit(main(['list']))"
    r = subprocess.run([sys.executable, "-c", cmd], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "point" in r.stdout, (r.stdout, r.stderr)
    (note,) = r.stderr.splitlines()
    assert note.startswith(f"qsim: note: {clone} is a clone of qsim") and "another folder" in note, note
    # a folder named qsim that is not a clone, or the package itself, gets no note
    (clone / "pyproject.toml").write_text("[project]\nname = 'other'\n")
    r = subprocess.run([sys.executable, "-c", cmd], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    r = subprocess.run([sys.executable, "-c", cmd], cwd=repo, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stderr == "", r.stderr

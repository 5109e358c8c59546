"""``qsim run ... --tum DIR``: the true and estimated trajectories in TUM format; evo's APE without alignment
(``evo_ape tum truth.txt estimate.txt``, translation part) has the summary's ``est_position_rms_m`` as RMSE."""

import json
import os
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from qsim.kinematics import quat_from_rpy
from qsim.tum import read_tum


def _run(tmp_path, *extra):
    r = subprocess.run([sys.executable, "-m", "qsim.cli", "run", "path", "--duration", "4", "--tum",
                        str(tmp_path / "tum"), "--summary", str(tmp_path / "s.json"), *extra],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return r.stdout, json.loads((tmp_path / "s.json").read_text())


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tum")
    return tmp, *_run(tmp, "--estimator", "on")


def test_tum_files_hold_the_rows_of_est_position_rms(flown):
    tmp, stdout, summary = flown
    assert f"trajectories (TUM) written to {tmp / 'tum'}" in stdout, stdout
    files = summary["trajectories"]["files"]["path"]
    truth, est = read_tum(files["truth"]), read_tum(files["estimate"])
    assert truth.shape == est.shape and truth.shape[1] == 8
    assert np.array_equal(truth[:, 0], est[:, 0]), "the same control samples"
    rms = float(np.sqrt(np.mean(np.sum((est[:, 1:4] - truth[:, 1:4]) ** 2, axis=1))))
    assert rms == pytest.approx(summary["metrics"]["path"]["est_position_rms_m"], abs=1e-9)
    assert np.allclose(np.linalg.norm(truth[:, 4:8], axis=1), 1.0), "unit quaternions"


def test_tum_quaternion_order():
    from qsim.tum import tum_rows

    row = tum_rows([0.5], [[1.0, 2.0, 3.0]], [[0.1, -0.2, 0.3]])[0]
    w, x, y, z = quat_from_rpy((0.1, -0.2, 0.3))
    assert list(row) == pytest.approx([0.5, 1.0, 2.0, 3.0, x, y, z, w]), "TUM: qx qy qz qw"


@pytest.mark.skipif(shutil.which("evo_ape") is None, reason="evo is not installed (pip install evo: the test extra)")
def test_evo_ape_without_alignment_gives_est_position_rms(flown, tmp_path):
    tmp, _, summary = flown
    files = summary["trajectories"]["files"]["path"]
    zpath = tmp_path / "ape.zip"
    env = {**os.environ, "MPLBACKEND": "Agg", "HOME": str(tmp_path)}  # evo keeps its settings in ~/.evo
    r = subprocess.run(["evo_ape", "tum", files["truth"], files["estimate"], "--save_results", str(zpath),
                        "--no_warnings"], capture_output=True, text=True, timeout=300, env=env)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "(not aligned)" in r.stdout, r.stdout
    with zipfile.ZipFile(zpath) as z:
        stats = json.loads(z.read("stats.json"))
    assert stats["rmse"] == pytest.approx(summary["metrics"]["path"]["est_position_rms_m"], abs=1e-6)
    printed = float(next(line.split()[1] for line in r.stdout.splitlines() if line.strip().startswith("rmse")))
    assert printed == pytest.approx(stats["rmse"], abs=1e-6)


def test_estimator_off_writes_the_truth_only(tmp_path):
    stdout, summary = _run(tmp_path, "--estimator", "off")
    assert "(truth only: the estimator was off)" in stdout, stdout
    files = summary["trajectories"]["files"]["path"]
    assert files["estimate"] is None and read_tum(files["truth"]).shape[1] == 8
    assert sorted(p.name for p in (tmp_path / "tum").iterdir()) == ["path_truth.txt"]

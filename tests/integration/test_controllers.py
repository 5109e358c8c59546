"""Other controllers on MuJoCo: the SE(3) baseline (qsim.control.se3) and the example cascaded PD controller
(examples/pd.py, flown through the CLI as the README says) on the paper's flights."""

import json
from pathlib import Path

import pytest

from qsim import simulate
from qsim.cli import main
from qsim.runner import load_scenario

ROOT = Path(__file__).resolve().parents[2]


def _fly(name, **ov):
    sc = load_scenario(name).with_overrides(ov, variants=())
    return simulate(sc).metrics


@pytest.mark.parametrize("name, duration, max_err", [  # on the true state; within 3× of backstepping full's
    ("point", 30.0, 0.015),  # backstepping full: 4.0 mm (SE(3) measured 5.9)
    pytest.param("path", 60.0, 0.025, marks=pytest.mark.slow),  # 8.3 mm (12.2)
    pytest.param("spiral", 150.0, 0.015, marks=pytest.mark.slow),  # 3.4 mm (4.9)
])
def test_se3_flies_the_paper_flights_on_mujoco(name, duration, max_err):
    m = _fly(name, controller="se3", duration=duration, estimator=False)
    assert not m["crashed"] and m["waypoints_reached"] == m["waypoints_total"], m
    assert m["position_max_m"] < max_err and m["final_position_error_m"] < 0.02, (
        name, m["position_max_m"], m["final_position_error_m"])


def test_se3_flies_point_on_the_estimator():
    m = _fly("point", controller="se3", estimator=True, duration=20.0)
    assert not m["crashed"] and m["position_max_m"] < 0.1 and m["est_position_rms_m"] < 0.05, m  # full: 49 mm, 13 mm


@pytest.mark.parametrize("name, duration, max_err", [
    ("point", 20.0, 0.02),
    pytest.param("path", 60.0, 0.2, marks=pytest.mark.slow),
])
def test_example_pd_controller_flies_through_the_cli(name, duration, max_err, tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)  # examples.pd is found from the checkout (the working directory)
    out = tmp_path / "s.json"
    rc = main(["run", name, "--controller", "examples.pd:PDController", "--estimator", "off", "--duration", str(duration),
               "--summary", str(out), "--quiet"])
    m = next(iter(json.loads(out.read_text())["metrics"].values()))
    assert rc == 0, (rc, m)
    assert not m["crashed"] and m["waypoints_reached"] == m["waypoints_total"], m
    assert m["position_max_m"] < max_err and m["final_position_error_m"] < 0.02, (
        m["position_max_m"], m["final_position_error_m"])

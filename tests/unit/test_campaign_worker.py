"""The worker: a reused plant gives the runs a fresh one does; errors are rows; the model file travels."""

import shutil
import tempfile

from qsim.campaign import NONDETERMINISTIC_COLUMNS
from qsim.campaign.worker import Task, _plant, model_bundle, run_task, task_model
from qsim.plant.mujoco_plant import DEFAULT_MODEL, SCENE_MODEL
from qsim.runner import load_scenario
from qsim.sim import simulate


def flight(m):
    return {k: v for k, v in m.items() if k not in NONDETERMINISTIC_COLUMNS}


def test_a_reused_plant_flies_like_a_fresh_one():
    a = load_scenario("point").with_overrides({"duration": 1.0})
    b = load_scenario("path").with_overrides({"duration": 1.0, "initial_position": [0.3, -0.2, 0.5],
                                              "initial_rpy": [0.1, -0.1, 0.4]})
    fresh = flight(simulate(a, seed=3).metrics)
    path = a.model_path()
    plant = _plant(a, path)
    assert _plant(b, path) is plant, "same parameters, step and model: the plant is reused"
    assert _plant(a.with_overrides({"params.vehicle.m": 1.5}), path) is not plant
    first = run_task(Task(0, "x", 3, a))
    run_task(Task(1, "y", 3, b))  # leaves the plant somewhere else, spinning differently
    again = run_task(Task(2, "x", 3, a))
    assert first["status"] == again["status"] == "ok"
    assert flight(first["metrics"]) == fresh and flight(again["metrics"]) == fresh, (fresh, again["metrics"])


def test_a_raising_run_is_a_row_with_its_error():
    # 4 rotors of 0.2 kg at l = 0.23 m pass the parameter checks but leave the frame a negative inertia
    sc = load_scenario("point").with_overrides({"duration": 1.0, "params.rotor.mass": 0.2})
    row = run_task(Task(5, "id", 1, sc))
    assert row["status"] == "error" and row["metrics"] is None, row
    assert row["error"].startswith("ValueError: vehicle.I: expected an inertia"), row["error"]
    assert "mujoco_plant.py" in row["traceback"] and "\n" not in row["traceback"], row["traceback"]
    assert (row["index"], row["run_id"], row["seed"]) == (5, "id", 1)


def test_a_crashed_flight_is_a_result():
    sc = load_scenario("point").with_overrides({"duration": 1.0, "initial_rpy": [1.7, 0.0, 0.0]})
    row = run_task(Task(0, "id", 0, sc))
    assert row["status"] == "ok" and row["metrics"]["crashed"] is True, row
    assert "tilt" in row["metrics"]["crash_reason"], row["metrics"]["crash_reason"]


def test_a_custom_model_travels_with_the_task(tmp_path, monkeypatch):
    src = tmp_path / "mine"
    src.mkdir()
    shutil.copy(SCENE_MODEL, src / "world.xml")
    shutil.copy(DEFAULT_MODEL, src / "quadrotor.xml")  # world.xml includes it
    sc = load_scenario("point").with_overrides({"duration": 1.0, "model": str(src / "world.xml")})
    task = Task(0, "id", 0, sc, task_model(sc))
    assert sorted(dict(task.model[1])) == ["quadrotor.xml", "world.xml"], task.model[0]
    assert dict(task.model[1]) == model_bundle(src / "world.xml")
    shutil.rmtree(src)  # a worker on another machine does not have the file
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "worker-tmp"))
    (tmp_path / "worker-tmp").mkdir()
    row = run_task(task)
    assert row["status"] == "ok", row
    builtin = load_scenario("point").with_overrides({"duration": 1.0, "model": "scene"})
    assert flight(row["metrics"]) == flight(simulate(builtin).metrics)
    assert list((tmp_path / "worker-tmp" / "qsim-models").glob("*/world.xml")), "the copy was not materialized"

"""A user's plugin that fails gives a verdict: crashed with the reason, summary and recording written, the plugin's
own traceback frames (qsim's cut) and the one-line verdict last, exit 1; a plugin that cannot be imported or built
is bad input (one line naming file:line, exit 2). Never a clipped command, never exit 0 with a non-finite one."""

from __future__ import annotations

import json
import os
import re
import textwrap

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import qsim
from qsim.cli import main
from qsim.scenario_lookup import load_scenario
from tests.plugins import misbehave

CTRL = "tests.plugins.misbehave:Controller"
EST = "tests.plugins.misbehave:Estimator"
# a frame of qsim's own package (not any path with a "qsim" directory in it: a checkout is often named so)
QSIM_FRAME = re.compile(r'File "' + re.escape(os.path.dirname(os.path.abspath(qsim.__file__))) + r'[/\\][^"]*\.py"')


def _run(capsys, *args):
    code = main(["run", "point", "--duration", "0.5", *args])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize("what", ["nan", "inf", "-inf", "one_nan", "array_nan"])
def test_a_non_finite_command_ends_the_run_as_crashed_never_clipped(what, capsys, tmp_path):
    misbehave.PLAN.update(what=what, t0=0.2)
    code, out, err = _run(capsys, "--controller", CTRL, "--summary", str(tmp_path / "s.json"))
    m = json.loads((tmp_path / "s.json").read_text())["metrics"]["point"]
    assert code == 1 and m["crashed"], (code, m["crash_reason"])
    assert m["crash_reason"].startswith("controller Controller returned non-finite voltages"), m["crash_reason"]
    assert m["crash_time_s"] == pytest.approx(0.2), m["crash_time_s"]
    assert out.rstrip().splitlines()[-1].startswith("CRASH [point] at t = 0.20 s: controller Controller returned")


@pytest.mark.parametrize("what", ["none", "str", "short", "long", "2x2", "nested", "dict", "complex", "object"])
def test_a_command_of_the_wrong_type_or_shape_is_a_crash_naming_what_it_was(what, capsys):
    misbehave.PLAN.update(what=what, t0=0.1)
    code, out, err = _run(capsys, "--controller", CTRL)
    assert code == 1
    last = out.rstrip().splitlines()[-1]
    assert "controller Controller returned" in last and "at t = 0.100 s" in last, last
    assert "expected 4 motor voltages" in last, last


def test_an_exception_in_step_shows_the_plugins_frames_then_the_verdict_last(capsys, tmp_path):
    misbehave.PLAN.update(what="raise_value", t0=0.25)
    code, out, err = _run(capsys, "--controller", CTRL, "--summary", str(tmp_path / "s.json"))
    assert code == 1  # not 2: a ValueError of the user's code while flying is a crash, not bad input
    assert "misbehave.py" in err and "planned raise_value" in err, err
    assert not QSIM_FRAME.search(err), err
    last = out.rstrip().splitlines()[-1]
    assert last == "CRASH [point] at t = 0.25 s: controller Controller raised ValueError: planned raise_value " \
                   "at t = 0.250 at t = 0.250 s", last
    assert (tmp_path / "s.json").exists()


def test_the_recording_is_closed_with_the_rows_before_the_failure():
    class Rec:
        chunk_rows = 10

        def __init__(self):
            self.flushed, self.ended = [], []

        def begin(self, sc, series, params):
            self.series = series

        def flush(self, k0, k1, events):
            self.flushed.append((k0, k1))

        def end(self, result):
            self.ended.append(result)

    misbehave.PLAN.update(what="raise_runtime", t0=0.33)
    sc = load_scenario("point").with_overrides({"duration": 1.0, "controller": CTRL}, variants=())
    rec = Rec()
    res = qsim.simulate(sc, recorder=rec)
    assert res.metrics["crashed"] and "RuntimeError" in res.metrics["crash_reason"]
    assert len(rec.ended) == 1 and rec.ended[0] is res
    assert rec.flushed[-1][1] == len(res.series["t"]) == 34  # rows 0..33, the crash row last
    assert isinstance(res.failure, RuntimeError)


@pytest.mark.parametrize("what, expect", [
    ("nan", "estimator Estimator returned a non-finite position_W"),
    ("short", "estimator Estimator returned an Estimate whose position_W is tuple"),
    ("none", "estimator Estimator returned NoneType None"),
    ("raise_key", "estimator Estimator raised KeyError"),
])
def test_an_estimator_that_fails_is_a_crash_naming_it(what, expect, capsys):
    misbehave.PLAN.update(what=what, t0=0.2)
    code, out, err = _run(capsys, "--estimator", EST)
    assert code == 1
    assert expect in out.rstrip().splitlines()[-1], out
    assert not QSIM_FRAME.search(err), err


def test_an_estimator_asking_for_a_kind_no_sensor_gives_is_bad_input(capsys, tmp_path):
    (tmp_path / "mine.py").write_text(textwrap.dedent("""
        class Mine:
            kinds = ("imu", "vision")
            def __init__(self, params, settings, initial, rng): pass
            def update(self, kind, t, sample): pass
            def estimate(self, t): pass
    """))
    code, out, err = _run(capsys, "--estimator", f"{tmp_path / 'mine.py'}:Mine")
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "'vision'" in err and "did you mean 'pose'" in err and "imu, pose, rotor_speeds, truth" in err, err
    code, out, err = _run(capsys, "--estimator", f"{tmp_path / 'mine.py'}:Mine", "--set",
                          "sensors.vision.enabled=false")
    assert code == 2 and "'vision'" in err


@pytest.mark.parametrize("source, where, what", [
    ("def broken(:\n    pass\n", ":1", "SyntaxError"),
    ("import math\nraise RuntimeError('at import')\n", ":2", "RuntimeError"),
    ("import no_such_module_here\n", ":1", "ModuleNotFoundError"),
    ("class C:\n    def __init__(self, params, Ts, settings):\n        raise ValueError('no gains')\n"
     "    def step(self, s, r):\n        return (0.0,) * 4\n", ":3", "ValueError"),
])
def test_a_plugin_that_cannot_load_or_build_is_one_line_exit_2_naming_file_and_line(source, where, what, capsys,
                                                                                        tmp_path):
    path = tmp_path / "plug.py"
    path.write_text(source)
    code, out, err = _run(capsys, "--controller", f"{path}:C")
    assert code == 2, (code, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and f"{path}{where}" in lines[0] and what in lines[0], lines


def test_campaign_rows_record_the_verdict(tmp_path, capsys):
    spec = tmp_path / "bad.toml"
    spec.write_text(textwrap.dedent(f"""
        name = "bad"
        scenario = "point"
        seeds = 1
        metrics = ["crashed", "position_max_m"]
        overrides = {{ duration = 0.5 }}
        [[sweep]]
        key = "controller"
        values = ["backstepping", "{CTRL}"]
    """))
    misbehave.PLAN.update(what="inf", t0=0.1)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out"), "--workers", "1"]) == 0
    import csv

    rows = {r["controller"]: r for r in csv.DictReader((tmp_path / "out" / "results.csv").open())}
    assert rows["backstepping"]["crashed"] == "false"
    assert rows[CTRL]["crashed"] == "true" and rows[CTRL]["status"] == "ok"
    assert rows[CTRL]["crash_reason"].startswith("controller Controller returned non-finite voltages")


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(block=st.sampled_from(["controller", "estimator"]), what=st.sampled_from(misbehave.ALL),
       t0=st.floats(0.0, 0.45))
def test_random_misbehaviour_never_shows_qsims_frames_nor_exits_0(block, what, t0, capsys):
    """Any misbehaviour at any time (types, shapes, non-finite values, exceptions): exit 1 with a verdict naming
    the plugin last, never a traceback from qsim's frames, never exit 0."""
    misbehave.PLAN.update(what=what, t0=t0)
    flag = ("--controller", CTRL) if block == "controller" else ("--estimator", EST)
    code, out, err = _run(capsys, *flag)
    assert code == 1, (block, what, t0, code, err)
    assert not QSIM_FRAME.search(err), err
    last = out.rstrip().splitlines()[-1]
    assert last.startswith("CRASH [point]") and f"{block} {block.capitalize()} " in last, last

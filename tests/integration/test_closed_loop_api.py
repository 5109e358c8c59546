"""qsim.ClosedLoop: the one loop, driven from outside one control period at a time.

The equality test flies every shipped scenario and variant (and the seam configurations the shipped scenarios
do not cover: other estimators, controllers, long-run mode) twice: once through ``simulate`` and once by a
caller that steps a ClosedLoop, reads its views between periods and resets it; every series must be equal bit for
bit (NaN equal to NaN).
"""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest

import qsim
from qsim.runner import load_scenario
from tests.oracles.series_snapshot import compare, configurations, snapshot

ROOT = Path(__file__).resolve().parents[2]


def _stepped(sc, seed):
    loop = qsim.ClosedLoop(sc, seed=seed)
    steps = 0
    while loop.step():
        steps += 1
        assert loop.k == steps and loop.t == pytest.approx(steps * sc.control_dt)
        assert loop.estimate is not None and loop.state is not None
    assert loop.done and not loop.step()  # an ended run stays ended
    return loop.result()


def test_stepping_from_outside_equals_simulate_bit_for_bit():
    a = snapshot(duration=2.0)
    b = snapshot(_stepped, duration=2.0)
    assert len(a) > 2000  # every shipped scenario's variants, all their series
    diff = compare(a, b)
    assert not diff, diff[:20]


def test_reset_flies_the_same_run_again_and_a_new_seed_another():
    sc = dataclasses.replace(load_scenario("path"), duration=1.0)
    loop = qsim.ClosedLoop(sc, seed=3)
    first = loop.run()
    loop.reset()
    again = loop.run()
    for key in first.series:
        assert np.array_equal(first.series[key], again.series[key], equal_nan=True), key
    other = loop.reset(seed=4).run()
    assert not np.array_equal(first.series["est_position"], other.series["est_position"])
    fresh = qsim.simulate(sc, seed=4)
    for key in fresh.series:
        assert np.array_equal(fresh.series[key], other.series[key], equal_nan=True), key


def test_result_before_the_end_is_what_flew_so_far():
    sc = dataclasses.replace(load_scenario("point"), duration=2.0)
    loop = qsim.ClosedLoop(sc)
    for _ in range(50):
        loop.step()
    part = loop.result()
    assert len(part.series["t"]) == 50 and part.series["t"][-1] == pytest.approx(0.49)
    assert part.metrics["sim_time_s"] == pytest.approx(0.5, abs=0.011)
    full = loop.run()
    assert len(full.series["t"]) == 200
    assert np.array_equal(full.series["position"][:50], part.series["position"])


def test_a_crash_ends_stepping_with_the_verdict():
    sc = load_scenario("point").with_overrides({"initial_body_rates": [40.0, 0.0, 0.0], "duration": 2.0}, variants=())
    loop = qsim.ClosedLoop(sc)
    while loop.step():
        pass
    res = loop.result()
    assert res.metrics["crashed"] and "tilt" in res.metrics["crash_reason"], res.metrics["crash_reason"]
    assert loop.crash is not None


# the loop's modules: none may name a built-in block (the paper's controller, estimator, or guidance)
LOOP_MODULES = ("qsim/closed_loop.py", "qsim/sim.py", "qsim/checks.py", "qsim/control/loop.py",
                "qsim/estimation/loop.py", "qsim/metrics.py", "qsim/result.py")
BUILTIN_NAMES = ("backstepping", "cascade", "se3", "complementary", "pathtracker", "path_tracker")


@pytest.mark.parametrize("path", LOOP_MODULES)
def test_the_loop_names_no_built_in_block(path):
    """Names and strings of the loop's code (docstrings and comments aside) never name a built-in block: the
    paper's blocks plug in like any plugin."""
    tree = ast.parse((ROOT / path).read_text())
    found = []
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.ClassDef, ast.Module, ast.AsyncFunctionDef)) and node.body \
                and isinstance(node.body[0], ast.Expr) and isinstance(node.body[0].value, ast.Constant):
            node.body[0].value.value = ""  # docstring
        words = []
        if isinstance(node, ast.Name):
            words = [node.id]
        elif isinstance(node, ast.Attribute):
            words = [node.attr]
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            words = [node.value]
        elif isinstance(node, (ast.Import, ast.ImportFrom)):
            words = [a.name for a in node.names] + [getattr(node, "module", "") or ""]
        for w in words:
            if any(b in w.lower() for b in BUILTIN_NAMES):
                found.append((getattr(node, "lineno", "?"), w))
    assert not found, f"{path} names built-in blocks: {found}"


def test_reading_the_state_between_periods_does_not_change_the_run():
    """MuJoCo's Ψ is unwrapped against the previous read: a second read at the same time once moved Ψ by an ulp
    (row 57 of ``integrity``'s gated variant differed by 4.4e-16 rad when a caller looked at ``state``)."""
    sc = dataclasses.replace(load_scenario("point"), duration=0.5)
    loop = qsim.ClosedLoop(sc)
    while not loop.done:
        a, b = loop.state, loop.state
        assert a.rpy.tobytes() == b.rpy.tobytes()
        loop.step()
    plain = qsim.simulate(sc)
    assert np.array_equal(plain.series["rpy"], loop.result().series["rpy"])


def _cut(sc, seed, set_back: bool):
    """A caller that stops the loop at every 37th period's start (fly_to), reads every block's declared state there
    (qsim.analysis's cut) and, with ``set_back``, sets it again unchanged, and goes on."""
    from qsim.analysis import set_state_vector, state_vector

    loop = qsim.ClosedLoop(sc, seed=seed)
    k = 37
    while k < loop.n:
        loop.fly_to(k)
        try:
            x, _ = state_vector(loop)
        except ValueError:  # a block that cannot be linearised (float32, CAN): only the cut itself
            x = None
        if set_back and x is not None:
            set_state_vector(loop, x)
        k += 37
    return loop.run()


@pytest.mark.parametrize("name", ["point", "path", "latency", "figure8"])
def test_a_loop_cut_at_period_starts_flies_the_same_run(name):
    """fly_to stops before a control instant, reading the blocks' states there does not touch them, and the loop
    goes on: every series equal bit for bit. Setting them back through the blocks' protocols changes the run only
    at round-off: the plant's reset takes η and rebuilds MuJoCo's quaternion from it (and restarts its solver's
    warm start), measured 1.5e-15 m over 1.5 s of point; held to 1e-12 of each series' scale."""
    sc = dataclasses.replace(load_scenario(name), duration=1.5, variants=())
    a = qsim.simulate(sc, seed=2)
    b = _cut(sc, 2, set_back=False)
    for key in a.series:
        assert np.array_equal(a.series[key], b.series[key], equal_nan=True), key
    c = _cut(sc, 2, set_back=True)
    for key in ("position", "rpy", "velocity", "omega_B"):
        assert np.max(np.abs(a.series[key] - c.series[key])) < 1e-12 * max(1.0, np.max(np.abs(a.series[key]))), key
    assert np.max(np.abs(a.series["rotor_speeds"] - c.series["rotor_speeds"])) < 1e-12 * 1e3


def test_fly_to_refuses_the_past_and_the_end():
    loop = qsim.ClosedLoop(dataclasses.replace(load_scenario("point"), duration=0.2), seed=0)
    loop.fly_to(5)
    assert loop.k == 5 and loop.step() and loop.k == 6
    with pytest.raises(ValueError, match="fly_to: expected a period at or after"):
        loop.fly_to(3)
    with pytest.raises(ValueError, match="before period 50"):
        loop.fly_to(50)

"""qsim compile shows its progress: a line per scenario that compiled something, and while one compile runs
long, a line every few seconds (functions compiled so far, elapsed time, the scenario)."""

import time

import qsim.jitcache as jc


def test_compile_all_reports_functions_done_and_elapsed(monkeypatch):
    import qsim.scenario_lookup as lookup
    import qsim.sim as sim
    from qsim import Scenario

    sc = Scenario(name="x", waypoints=[(0, 0, 1, 0)], duration=1.0, plant="analytic")
    monkeypatch.setattr(lookup, "list_scenarios", lambda: {"a": "", "b": "", "c": ""})
    monkeypatch.setattr(lookup, "load_scenario", lambda name: sc)
    monkeypatch.setattr(jc, "announce_compiles", lambda: None)

    def simulate(v, seed=0):  # scenario a compiles for a while, b nothing, c a little
        name = names.pop(0)
        if name == "a":
            for _ in range(6):
                time.sleep(0.05)
                jc._STATE["count"] += 1
        elif name == "c":
            jc._STATE["count"] += 2

    names = ["a", "b", "c"]
    monkeypatch.setattr(sim, "simulate", simulate)
    lines = []
    got = jc.compile_all(progress=lines.append, every_s=0.1)
    assert got["compiled"] == 8 and got["runs"] == 3
    assert lines[-1].startswith("8 functions compiled, 0 s elapsed; scenario 3 of 3 (c) done"), lines
    assert any("scenario 1 of 3 (a) compiling" in ln for ln in lines), lines  # the ticker, inside scenario a
    assert not any("(b) done" in ln for ln in lines), lines  # nothing compiled there: no line
    assert jc._STATE["on_compiled"] is None


def test_every_shipped_run_qsim_compile_flies_is_valid_and_reaches_its_onsets():
    """qsim compile flies each shipped scenario and variant for a second, or a second past its last fault or gust
    onset: every such shortened run must validate (a fault whose onset the short run leaves out would be refused,
    and `qsim compile` is CI's first step), and it must reach the onsets (their code compiles too)."""
    from qsim.scenario_lookup import list_scenarios, load_scenario

    for name in list_scenarios():
        for label, v in load_scenario(name).runs():
            short = jc._short(v, 1.0)  # validates (a one-line ValueError otherwise)
            if v.faults and v.fault_config().onsets():
                assert short.duration > max(o[0] for o in v.fault_config().onsets()), (name, label)

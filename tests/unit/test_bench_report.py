"""``qsim bench`` reports when and where it measured, and marks every target met or missed.

No timing is asserted here (speed is what ``qsim bench`` measures, never a test): the checks run on
hand-made result dictionaries whose verdicts are known.
"""

import json
import math
import os

from qsim.bench import check_targets, format_bench, machine_facts


def _res(plant_ratio, rtf, speedup=None):
    res = {
        "machine": machine_facts(),
        "physics": {"physics_step_s": 1e-3, "simulated_s": 1.0, "bare_mj_step_us": 3.0, "plant_step_us": 3.0 * plant_ratio,
                    "plant_real_time_factor": 300.0, "plant_overhead_ratio": plant_ratio, "target_ratio_max": 3.0},
        "full_stack": {"scenario": "path", "simulated_s": 5.0, "links": "direct", "real_time_factor": rtf,
                       "target_real_time_factor": 100.0, "per_period_us": {"plant": 40.0}},
    }
    if speedup is not None:
        res["campaign"] = {"scenario": "point", "simulated_s": 2.0, "runs": 40, "cores": 2, "in_process_runs_per_s": 5.0,
                           "one_worker_runs_per_s": 5.0, "two_workers_runs_per_s": 5.0 * speedup,
                           "speedup_2_vs_1": speedup, "speedup_2_vs_in_process": speedup, "target_speedup_min": 1.8,
                           "simulation_ms_per_run": 100.0, "simulation_ms_per_run_in_process": 100.0,
                           "simulation_ms_per_run_2_workers": 110.0, "per_run_overhead_ms": 2.0, "pool_start_s": 3.0,
                           "model_load_ms": 5.0}
    res["targets"] = check_targets(res)
    return res


def test_machine_facts_name_the_machine_and_the_date():
    m = machine_facts()
    assert m["cores"] == os.cpu_count(), f"cores {m['cores']} vs os.cpu_count() {os.cpu_count()}"
    for key in ("cpu", "mujoco", "numpy", "python", "date_utc"):
        assert isinstance(m[key], str) and m[key], f"machine fact {key!r} is empty: {m[key]!r}"
    assert len(m["date_utc"]) == 16 and m["date_utc"][4] == "-", f"date_utc {m['date_utc']!r}, expected YYYY-MM-DD HH:MM"
    json.dumps(m)  # stored by --json
    text = format_bench(_res(0.8, 150.0))
    first = text.splitlines()[0]
    for fact in (m["cpu"], f"{m['cores']} cores", f"mujoco {m['mujoco']}", m["date_utc"][:10]):
        assert fact in first, f"{fact!r} missing from the first line {first!r}"


def test_targets_met_and_missed():
    good = _res(0.8, 150.0, speedup=1.9)
    assert [(t["name"], t["met"]) for t in good["targets"]] == [
        ("physics.plant_overhead_ratio", True), ("full_stack.real_time_factor", True),
        ("campaign.speedup_2_vs_in_process", True)], good["targets"]
    text = format_bench(good)
    assert "MISSED" not in text and text.count(": met") == 3 and "targets: 3 of 3 met" in text, text

    bad = _res(3.5, 99.0, speedup=1.2)  # each one past its target (≤ 3, ≥ 100, ≥ 1.8)
    assert not any(t["met"] for t in bad["targets"]), bad["targets"]
    text = format_bench(bad)
    assert text.count("MISSED") == 3 and "targets: 0 of 3 met" in text, text
    # the bounds themselves count as met
    edge = _res(3.0, 100.0, speedup=1.8)
    assert all(t["met"] for t in edge["targets"]), edge["targets"]


def _startup(list_s, run_startup_s):
    return {"import_numpy_mujoco_s": 0.5, "qsim_list_s": list_s, "import_numpy_mujoco_numba_s": 0.7,
            "numba_floor_s": 1.2, "qsim_run_point_s": run_startup_s + 0.8, "run_point_startup_s": run_startup_s,
            "run_point_flight_s": 0.8, "repeats": 3, "warmup_s": 2.0, "warmup_compiled": False,
            "startup_over_flight": run_startup_s / 0.8, "list_ratio": list_s / 0.5,
            "run_startup_ratio": run_startup_s / 0.7, "numba_floor_ratio": 1.2 / 0.7, "target_ratio_max": 1.5}


def test_startup_targets_met_and_missed():
    """qsim list against 1.5 × (import numpy, mujoco) = 0.75 s; the run's start-up against 1.5 × 0.7 s = 1.05 s;
    a Monte-Carlo section nested in the campaign one is checked too."""
    res = {"startup": _startup(0.6, 1.2)}
    res["campaign"] = _res(0.8, 150.0, speedup=1.9)["campaign"]
    res["campaign"]["montecarlo_path"] = {"runs": 100, "in_process_s": 50.0, "two_workers_s": 30.0,
                                          "speedup_2_vs_in_process": 50.0 / 30.0, "target_speedup_min": 1.8}
    verdicts = {t["name"]: t["met"] for t in check_targets(res)}
    assert verdicts == {"startup.list_ratio": True, "startup.run_startup_ratio": False,
                        "campaign.speedup_2_vs_in_process": True,
                        "campaign.montecarlo_path.speedup_2_vs_in_process": False}, verdicts
    res["targets"] = check_targets(res)
    text = format_bench(res)
    assert "ratio 1.20 (target ≤ 1.5: met)" in text and "ratio 1.71 (target ≤ 1.5: MISSED)" in text, text
    assert "start-up / flight 1.50" in text and "speed-up 1.67× (target ≥ 1.8: MISSED)" in text, text


def test_the_machine_ceiling_line_says_how_much_of_it_the_pool_reaches():
    """Two independent processes took 0.25 s against 0.45 s alone: ceiling 1.80×; a pool at 1.62× reaches 90 % of
    it. The ceiling is information, not a target: the verdicts are unchanged by it."""
    res = _res(0.8, 150.0, speedup=1.62)
    res["campaign"]["machine_ceiling"] = {"runs": 40, "alone_s": 0.45, "pair_s": 0.25, "ceiling_2_vs_1": 0.45 / 0.25}
    before = [t["met"] for t in res["targets"]]
    res["targets"] = check_targets(res)
    assert [t["met"] for t in res["targets"]] == before
    text = format_bench(res)
    assert "machine ceiling             1.80×" in text and "20 runs each against one with 40: 0.25 s vs 0.45 s" in text, text
    assert "2 workers reach 90% of it" in text, text


def test_physics_floor_and_ceiling_ratios():
    """Issue 31's ratios: the plant steps at 2.5 µs/step, so one 10 ms period's physics is 25 µs; a true-state loop at
    350× real time spends 1e4 / 350 = 28.57 µs a period (1.143 × the floor, met at ≤ 1.15), a full stack at 250×
    40 µs (1.6 ×, missed at ≤ 1.5), over CAN at 200× 50 µs (2.0 ×, met at the bound ≤ 2.0); 2 workers at 1.71× over
    one process against a ceiling of 1.8× reach 95 % (met at the bound), montecarlo_path at 1.6× 88.9 % (missed)."""
    from qsim.bench import add_ratios

    res = _res(0.8, 250.0, speedup=1.71)
    res["physics"]["plant_step_us"] = 2.5
    res["closed_loop"] = {"scenario": "point", "simulated_s": 10.0, "control_dt_s": 0.01, "real_time_factor": 350.0,
                          "per_period_us": {"plant": 25.0}}
    res["full_stack"]["control_dt_s"] = 0.01
    res["full_stack_can"] = dict(res["full_stack"], links="can", real_time_factor=200.0)
    res["campaign"]["machine_ceiling"] = {"runs": 40, "alone_s": 0.45, "pair_s": 0.25, "ceiling_2_vs_1": 1.8}
    res["campaign"]["montecarlo_path"] = {"runs": 100, "in_process_s": 48.0, "two_workers_s": 30.0,
                                          "speedup_2_vs_in_process": 1.6, "target_speedup_min": 1.8}
    add_ratios(res)
    cl, fs, can = res["closed_loop"], res["full_stack"], res["full_stack_can"]
    assert math.isclose(cl["physics_period_us"], 25.0) and math.isclose(cl["period_us"], 1e4 / 350.0), cl
    assert math.isclose(cl["physics_floor_ratio"], 1e4 / 350.0 / 25.0), cl
    assert math.isclose(fs["physics_floor_ratio"], 1.6) and math.isclose(can["physics_floor_ratio"], 2.0), (fs, can)
    assert math.isclose(res["campaign"]["ceiling_fraction"], 1.71 / 1.8), res["campaign"]
    assert math.isclose(res["campaign"]["montecarlo_path"]["ceiling_fraction"], 1.6 / 1.8), res["campaign"]
    res["targets"] = check_targets(res)
    verdicts = {t["name"]: t["met"] for t in res["targets"]}
    assert {k: v for k, v in verdicts.items() if "floor" in k or "ceiling" in k} == {
        "closed_loop.physics_floor_ratio": True, "full_stack.physics_floor_ratio": False,
        "full_stack_can.physics_floor_ratio": True, "campaign.ceiling_fraction": True,
        "campaign.montecarlo_path.ceiling_fraction": False}, verdicts
    text = format_bench(res)
    assert "28.6 µs = 1.14 × its plant steps (25.0 µs)   (target ≤ 1.15: met)" in text, text
    assert "40.0 µs = 1.60 × its plant steps (25.0 µs)   (target ≤ 1.5: MISSED)" in text, text
    assert "50.0 µs = 2.00 × its plant steps (25.0 µs)   (target ≤ 2: met)" in text, text
    assert "2 workers reach 95% of it (target ≥ 95%: met))" in text, text
    assert "89% of the machine ceiling (target ≥ 95%: MISSED)" in text, text


def test_a_loop_sections_own_plant_timing_is_its_floor():
    """A loop section timed with ``MujocoPlant.step`` beside its runs (``plant_step_us``, qsim.bench._loop_figures)
    takes that as its floor, not the physics section's: at 2.0 µs/step a 10 ms period's physics is 20 µs, so 200×
    real time (50 µs a period) is 2.5 ×, where the physics section's 2.5 µs/step would make it 2.0 ×; the line
    names the timing it used."""
    from qsim.bench import add_ratios

    res = _res(0.8, 250.0)
    res["physics"]["plant_step_us"] = 2.5
    res["full_stack_can"] = dict(res["full_stack"], links="can", real_time_factor=200.0, control_dt_s=0.01,
                                 plant_step_us=2.0)
    add_ratios(res)
    can = res["full_stack_can"]
    assert math.isclose(can["physics_period_us"], 20.0) and math.isclose(can["physics_floor_ratio"], 2.5), can
    text = format_bench(res)
    assert "50.0 µs = 2.50 × its plant steps (20.0 µs, 2.00 µs/step timed beside its runs)   (target ≤ 2: MISSED)" \
        in text, text


def test_montecarlo_line_says_it_is_the_best_of_interleaved_repeats():
    """montecarlo_path end to end is measured twice per worker count (interleaved): the line reports the best of
    each and says so; a section of one measurement each (an older JSON) says nothing of repeats."""
    res = _res(0.8, 150.0, speedup=1.9)
    res["campaign"]["montecarlo_path"] = {"runs": 100, "in_process_s": 24.0, "two_workers_s": 13.0,
                                          "in_process_walls_s": [25.5, 24.0], "two_workers_walls_s": [13.0, 15.2],
                                          "speedup_2_vs_in_process": 24.0 / 13.0, "target_speedup_min": 1.8}
    text = format_bench(res)
    assert "qsim sweep end to end, best of 2 each): 24.0 s with --workers 1" in text, text
    assert "13.0 s with --workers 2: speed-up 1.85×" in text, text
    for k in ("in_process_walls_s", "two_workers_walls_s"):
        del res["campaign"]["montecarlo_path"][k]
    assert "qsim sweep end to end): 24.0 s" in format_bench(res)

"""``qsim bench`` reports when and where it measured, and marks every target met or missed.

No timing is asserted here (speed is what ``qsim bench`` measures, never a test): the checks run on
hand-made result dictionaries whose verdicts are known.
"""

import json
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
                           "speedup_2_vs_1": speedup, "target_speedup_min": 1.8, "simulation_ms_per_run": 100.0,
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
        ("campaign.speedup_2_vs_1", True)], good["targets"]
    text = format_bench(good)
    assert "MISSED" not in text and text.count(": met") == 3 and "targets: 3 of 3 met" in text, text

    bad = _res(3.5, 99.0, speedup=1.2)  # each one past its target (≤ 3, ≥ 100, ≥ 1.8)
    assert not any(t["met"] for t in bad["targets"]), bad["targets"]
    text = format_bench(bad)
    assert text.count("MISSED") == 3 and "targets: 0 of 3 met" in text, text
    # the bounds themselves count as met
    edge = _res(3.0, 100.0, speedup=1.8)
    assert all(t["met"] for t in edge["targets"]), edge["targets"]

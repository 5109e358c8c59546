"""``qsim bench``: throughput figures measured in one run, reported as ratios.

Wall-clock figures on a shared machine are noisy, so each figure is the best of several repeats and
every comparison is a ratio of two figures taken in the same run.
"""

from __future__ import annotations

import copy
import datetime
import os
import platform
import time

import mujoco

from qsim.params import QuadParams
from qsim.plant.mujoco_plant import MujocoPlant

__all__ = ["machine_facts", "add_ratios", "check_targets", "bench_physics", "bench_closed_loop", "bench_full_stack", "bench_record", "bench_campaign",
           "bench_startup", "run_bench", "format_bench", "format_campaign", "format_startup"]


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_facts() -> dict:
    """What a figure needs to be read later: when and where it was measured (CPU model, cores, the load
    on them, mujoco/numpy/numba/python versions)."""
    import numpy

    try:
        import numba
        numba_version = numba.__version__
    except ImportError:  # the loop falls back to the Python kernels
        numba_version = None
    try:
        load = [round(x, 2) for x in os.getloadavg()]
    except OSError:
        load = None
    return {
        "date_utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M"),
        "cpu": _cpu_model(), "cores": os.cpu_count(), "load_avg_1_5_15min": load,
        "mujoco": mujoco.__version__, "numpy": numpy.__version__, "numba": numba_version,
        "python": platform.python_version(), "platform": platform.platform(),
    }


def format_machine(m: dict) -> str:
    load = m.get("load_avg_1_5_15min")
    load_txt = f", load {load[0]:g}/{load[1]:g}/{load[2]:g} (1/5/15 min)" if load else ""
    return (f"measured {m['date_utc']} UTC on {m['cpu']}, {m['cores']} cores{load_txt}; mujoco {m['mujoco']}, "
            f"numpy {m['numpy']}, numba {m['numba']}, python {m['python']}")


# (section, value key, target key, "max" | "min", what): each target qsim bench reports as met or missed
_TARGETS = (
    ("physics", "plant_overhead_ratio", "target_ratio_max", "max", "MujocoPlant.step / bare mj_step"),
    ("full_stack", "real_time_factor", "target_real_time_factor", "min", "full stack real-time factor"),
    ("full_stack_can", "real_time_factor", "target_real_time_factor", "min", "full stack over CAN real-time factor"),
    ("record", "record_overhead_ratio", "target_ratio_max", "max", "recorded / plain wall time"),
    ("campaign", "speedup_2_vs_in_process", "target_speedup_min", "min", "campaign speed-up, 2 workers vs in-process"),
    ("campaign.montecarlo_path", "speedup_2_vs_in_process", "target_speedup_min", "min",
     "montecarlo_path speed-up, 2 workers vs in-process"),
    ("closed_loop", "physics_floor_ratio", "target_physics_floor_ratio_max", "max",
     "true-state loop per period / its plant steps"),
    ("full_stack", "physics_floor_ratio", "target_physics_floor_ratio_max", "max",
     "full stack per period / its plant steps"),
    ("full_stack_can", "physics_floor_ratio", "target_physics_floor_ratio_max", "max",
     "full stack over CAN per period / its plant steps"),
    ("campaign", "ceiling_fraction", "target_ceiling_fraction_min", "min", "campaign 2 workers / machine ceiling"),
    ("campaign.montecarlo_path", "ceiling_fraction", "target_ceiling_fraction_min", "min",
     "montecarlo_path 2 workers / machine ceiling"),
    ("startup", "list_ratio", "target_ratio_max", "max", "qsim list / import numpy, mujoco"),
    ("startup", "run_startup_ratio", "target_ratio_max", "max", "qsim run point start-up / import numpy, mujoco, numba"),
)


# issue 31: the loops against the physics floor (the plant's own steps of one control period, as MujocoPlant.step
# costs them in the same run) and the 2-worker campaigns against the machine's ceiling (two independent processes)
FLOOR_TARGETS = {"closed_loop": 1.15, "full_stack": 1.5, "full_stack_can": 2.0}
CEILING_FRACTION_MIN = 0.95


def add_ratios(res: dict) -> dict:
    """The ratios of issue 31, from figures of the same run, written into ``res``'s sections (and returned):

    - each loop section (true-state loop, full stack, full stack over CAN): ``period_us`` = µs of wall time per
      control period (Ts · 10⁶ / real-time factor), ``physics_period_us`` = the plant's steps of one period
      (Ts / physics step × ``MujocoPlant.step`` µs/step: the section's own ``plant_step_us``, measured beside its
      runs, or the physics section's), ``physics_floor_ratio`` their ratio, against
      ``target_physics_floor_ratio_max``;
    - the campaign section and its ``montecarlo_path``: ``ceiling_fraction`` = the 2-worker speed-up over one
      process / the machine ceiling (``ceiling_2_vs_1``), against ``target_ceiling_fraction_min``."""
    ph = res.get("physics")
    for key, target in FLOOR_TARGETS.items():
        sec = res.get(key)
        if not sec or not ph or not sec.get("real_time_factor"):
            continue
        Ts = float(sec.get("control_dt_s", 0.01))
        steps = Ts / float(ph["physics_step_s"])
        sec["period_us"] = Ts * 1e6 / float(sec["real_time_factor"])
        sec["physics_period_us"] = steps * float(sec.get("plant_step_us") or ph["plant_step_us"])
        sec["physics_floor_ratio"] = sec["period_us"] / sec["physics_period_us"]
        sec["target_physics_floor_ratio_max"] = target
    c = res.get("campaign")
    ce = (c or {}).get("machine_ceiling")
    if ce and ce.get("ceiling_2_vs_1"):
        for sec in (c, c.get("montecarlo_path")):
            if sec and "speedup_2_vs_in_process" in sec:
                sec["ceiling_fraction"] = float(sec["speedup_2_vs_in_process"]) / float(ce["ceiling_2_vs_1"])
                sec["target_ceiling_fraction_min"] = CEILING_FRACTION_MIN
    return res


def check_targets(res: dict) -> list[dict]:
    """Every target of the sections present in ``res``: value, target and whether it was met."""
    out = []
    for section, key, tkey, kind, what in _TARGETS:
        sec = res
        for part in section.split("."):  # "campaign.montecarlo_path": a section inside a section
            sec = sec.get(part) if isinstance(sec, dict) else None
        if not sec or key not in sec or tkey not in sec:
            continue
        v, target = float(sec[key]), float(sec[tkey])
        met = v <= target if kind == "max" else v >= target
        out.append({"name": f"{section}.{key}", "what": what, "value": v, "target": target,
                    "kind": kind, "met": bool(met)})
    return out


def _mark(sec: dict, key: str, tkey: str, kind: str) -> str:
    met = sec[key] <= sec[tkey] if kind == "max" else sec[key] >= sec[tkey]
    return "met" if met else "MISSED"


def _best(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _plant_run(seconds: float, params: QuadParams | None = None):
    """``(plant, run, steps)``: ``run()`` flies ``MujocoPlant.step`` at the hover voltage for ``seconds`` from a reset
    (10 ms per call, the forces every 1 ms step), ``steps`` physics steps."""
    plant = MujocoPlant(params)
    p = plant.params
    n_periods = int(round(seconds / 0.01))
    u = [p.hover_voltage] * 4

    def run_plant():
        plant.reset(position=(0.0, 0.0, 1.0))
        for _ in range(n_periods):
            plant.step(u, 0.01)

    return plant, run_plant, n_periods * int(round(0.01 / plant.dt))


def bench_physics(seconds: float = 2.0, repeats: int = 5, params: QuadParams | None = None) -> dict:
    """Physics only: ``MujocoPlant.step`` (forces every 1 ms step) vs a bare ``mj_step`` loop on the
    same model as loaded (all stages on, no forces). Returns µs per physics step for both and their ratio."""
    plant, run_plant, n_steps = _plant_run(seconds, params)
    p = plant.params

    m = copy.copy(plant.model)  # the model as loaded: the plant switches stages off while it steps
    m.opt.disableflags = plant._flags_fwd
    d = mujoco.MjData(m)

    def run_bare():
        mujoco.mj_resetData(m, d)
        d.qvel[6:10] = p.hover_speed
        step = mujoco.mj_step
        for _ in range(n_steps):
            step(m, d)

    run_plant()
    run_bare()  # warm-up
    t_plant = _best(run_plant, repeats)
    t_bare = _best(run_bare, repeats)
    us_plant = t_plant / n_steps * 1e6
    us_bare = t_bare / n_steps * 1e6
    return {
        "physics_step_s": plant.dt,
        "simulated_s": seconds,
        "bare_mj_step_us": us_bare,
        "plant_step_us": us_plant,
        "plant_overhead_ratio": us_plant / us_bare,
        "plant_real_time_factor": 1e6 * plant.dt / us_plant,
        "target_ratio_max": 3.0,
    }


def bench_closed_loop(seconds: float = 10.0, repeats: int = 3) -> dict:
    """Closed loop on the true state (MuJoCo 1 kHz, controller and guidance 100 Hz), the ``point``
    scenario: real-time factor of ``simulate`` as users run it, and (from a separate profiled run)
    the cost per control period of each block."""
    from qsim.scenario_lookup import load_scenario

    sc = load_scenario("point").with_overrides({"duration": float(seconds)})
    rtf, prof, step_us = _loop_figures(sc, repeats)
    return {"scenario": "point", "simulated_s": seconds, "control_dt_s": sc.control_dt, "real_time_factor": rtf,
            "per_period_us": prof, "plant_step_us": step_us}


def _loop_figures(sc, repeats: int) -> tuple[float, dict, float]:
    """After a warm-up run: the best real-time factor of plain runs, the per-block costs of the profiled run with the
    smallest total, and ``MujocoPlant.step``'s µs per step measured beside them (best of 2 s runs interleaved with
    the plain runs: the loop and its floor timed in the same moments, so that the VM's speed drifting between the
    bench's sections does not enter their ratio)."""
    from qsim.sim import simulate

    _, run_plant, n_steps = _plant_run(2.0)
    simulate(sc)
    run_plant()
    rtf, t_plant = 0.0, float("inf")
    for _ in range(repeats):
        t_plant = min(t_plant, _best(run_plant, 2))  # (its second run warm, as the physics section times it)
        rtf = max(rtf, simulate(sc).metrics["real_time_factor"])
    prof = min((simulate(sc, profile=True).metrics["profile_us"] for _ in range(repeats)), key=lambda d: d["total"])
    return rtf, prof, t_plant / n_steps * 1e6


def bench_full_stack(seconds: float = 10.0, repeats: int = 3, links: str | None = None) -> dict:
    """The full stack: MuJoCo 1 kHz, IMU 100 Hz, vision 25 Hz, tachometers, both EKFs, guidance and
    controller at 100 Hz (the ``path`` scenario with the estimator, Table 4 noise). Real-time factor of the
    plain run (best of ``repeats``) and µs per control period of each block from a profiled run.
    ``links="can"``: every path over a CAN link (framing, gate) with the control step 2 ms after sampling."""
    from qsim.scenario_lookup import load_scenario

    ov = {"duration": float(seconds), "estimator": True}
    if links:
        ov.update({f"links.{p}": links for p in ("imu", "vision", "tachometer", "motors")})
        ov["control_delay_s"] = 0.002
    sc = load_scenario("path").with_overrides(ov)
    rtf, prof, step_us = _loop_figures(sc, repeats)
    return {"scenario": "path", "links": links or "direct", "simulated_s": seconds, "control_dt_s": sc.control_dt,
            "real_time_factor": rtf, "plant_step_us": step_us,
            "target_real_time_factor": 100.0, "per_period_us": prof}


def bench_record(seconds: float = 30.0, repeats: int = 3, scenario: str = "path") -> dict:
    """``--record`` cost: wall time of one run of ``scenario`` writing a rerun file (opening the
    recording, the run, closing the file) vs the same run unrecorded; best of ``repeats`` each,
    interleaved. Also the file size per simulated minute."""
    import tempfile
    from pathlib import Path

    from qsim.scenario_lookup import load_scenario
    from qsim.sim import simulate
    from viz.options import ViewOptions
    from viz.recorder import Session

    sc = load_scenario(scenario).with_overrides({"duration": float(seconds)})
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.rrd"

        def plain():
            simulate(sc)

        def recorded():
            with Session(ViewOptions(record=str(path))) as session:
                simulate(sc, recorder=session.recorder())

        plain()
        recorded()  # warm-up: imports, the MJCF geometry cache
        t_plain = t_rec = float("inf")
        for _ in range(repeats):
            t_plain = min(t_plain, _best(plain, 1))
            t_rec = min(t_rec, _best(recorded, 1))
        size = path.stat().st_size
    return {
        "scenario": scenario,
        "simulated_s": seconds,
        "plain_wall_s": t_plain,
        "recorded_wall_s": t_rec,
        "record_overhead_ratio": t_rec / t_plain,
        "rrd_bytes": size,
        "rrd_MB_per_simulated_minute": size / 1e6 * 60.0 / seconds,
        "target_ratio_max": 1.3,
    }


def run_bench(seconds: float = 2.0, repeats: int = 5, record: bool = False,
              campaign: bool = False, startup: bool = True, loops: bool = True) -> dict:
    if not loops:  # --startup-only
        res = {"machine": machine_facts(), "startup": bench_startup(repeats)}
        add_ratios(res)
        res["targets"] = check_targets(res)
        return res
    res = {
        "machine": machine_facts(),
        "physics": bench_physics(seconds, repeats),
        "closed_loop": bench_closed_loop(max(5.0, 5 * seconds), repeats),
        "full_stack": bench_full_stack(max(5.0, 5 * seconds), repeats),
        "full_stack_can": bench_full_stack(max(5.0, 5 * seconds), repeats, links="can"),
    }
    if startup:
        res["startup"] = bench_startup(repeats)
    if record:
        res["record"] = bench_record(max(10.0, 15 * seconds), max(3, repeats))
    if campaign:
        res["campaign"] = bench_campaign(max(2.0, seconds))
    add_ratios(res)
    res["targets"] = check_targets(res)
    return res


def _format_floor(sec: dict) -> str:
    """The line of a loop section's physics-floor ratio (empty without it)."""
    if "physics_floor_ratio" not in sec:
        return ""
    beside = f", {sec['plant_step_us']:.2f} µs/step timed beside its runs" if sec.get("plant_step_us") else ""
    return (f"  per period              {sec['period_us']:8.1f} µs = {sec['physics_floor_ratio']:.2f} × its plant steps "
            f"({sec['physics_period_us']:.1f} µs{beside})   (target ≤ {sec['target_physics_floor_ratio_max']:g}: "
            f"{_mark(sec, 'physics_floor_ratio', 'target_physics_floor_ratio_max', 'max')})")


def _format_ceiling(sec: dict) -> str:
    if "ceiling_fraction" not in sec:
        return ""
    return (f" (target ≥ {sec['target_ceiling_fraction_min']:.0%}: "
            f"{_mark(sec, 'ceiling_fraction', 'target_ceiling_fraction_min', 'min')})")


def format_bench(res: dict) -> str:
    lines = [format_machine(res["machine"])] if "machine" in res else []
    ph = res.get("physics")
    if ph is None:  # --startup-only
        lines += [format_startup(res["startup"])] if res.get("startup") else []
        lines += [format_campaign(res["campaign"])] if res.get("campaign") else []
        return "\n".join(lines + [_format_targets(res)])
    lines += [
        f"physics only (step {ph['physics_step_s'] * 1e3:g} ms, {ph['simulated_s']:g} s simulated, best of repeats)",
        f"  bare mj_step loop       {ph['bare_mj_step_us']:8.2f} µs/step",
        f"  MujocoPlant.step        {ph['plant_step_us']:8.2f} µs/step   ({ph['plant_real_time_factor']:.0f}× real time)",
        f"  ratio plant / bare      {ph['plant_overhead_ratio']:8.2f}        (target ≤ {ph['target_ratio_max']:g}: {_mark(ph, 'plant_overhead_ratio', 'target_ratio_max', 'max')})",
    ]
    cl = res.get("closed_loop")
    if cl:
        pp = cl["per_period_us"]
        lines += [
            f"closed loop on true state ({cl['scenario']}, {cl['simulated_s']:g} s, MuJoCo 1 kHz, control 100 Hz)",
            f"  real-time factor        {cl['real_time_factor']:8.1f}×",
            _format_floor(cl),
            "  per control period (profiled run, block by block; an unprofiled run flies them in one compiled call): "
            + ", ".join(f"{k} {v:.1f} µs" for k, v in pp.items()),
        ]
    for key in ("full_stack", "full_stack_can"):
        fs = res.get(key)
        if not fs:
            continue
        pp = fs["per_period_us"]
        lines += [
            f"full stack, {fs.get('links', 'direct')} links ({fs['scenario']}, {fs['simulated_s']:g} s: MuJoCo 1 kHz, "
            "IMU 100 Hz, vision 25 Hz, EKF1 + EKF2, control 100 Hz)",
            f"  real-time factor        {fs['real_time_factor']:8.1f}×   (target ≥ {fs['target_real_time_factor']:g}×: {_mark(fs, 'real_time_factor', 'target_real_time_factor', 'min')})",
            _format_floor(fs),
            "  per control period (profiled run, block by block; an unprofiled run flies them in one compiled call): "
            + ", ".join(f"{k} {v:.1f} µs" for k, v in pp.items()),
        ]
    if res.get("startup"):
        lines.append(format_startup(res["startup"]))
    rc = res.get("record")
    if rc:
        lines += [
            f"recording (--record, {rc['scenario']}, {rc['simulated_s']:g} s, best of repeats)",
            f"  without / with          {rc['plain_wall_s']:8.3f} s / {rc['recorded_wall_s']:.3f} s",
            f"  ratio recorded / plain  {rc['record_overhead_ratio']:8.2f}        (target ≤ {rc['target_ratio_max']:g}: {_mark(rc, 'record_overhead_ratio', 'target_ratio_max', 'max')})",
            f"  .rrd size               {rc['rrd_MB_per_simulated_minute']:8.2f} MB per simulated minute",
        ]
    if res.get("campaign"):
        lines.append(format_campaign(res["campaign"]))
    lines.append(_format_targets(res))
    return "\n".join(line for line in lines if line)


def _format_targets(res: dict) -> str:
    targets = res.get("targets")
    if not targets:
        return ""
    missed = [x["what"] for x in targets if not x["met"]]
    return (f"targets: {len(targets) - len(missed)} of {len(targets)} met"
            + (f"; missed: {', '.join(missed)}" if missed else ""))


# runs of the campaign bench and of its machine ceiling: with the compiled loop a 2 s point run costs about 4 ms, so
# 40 runs (the count before) took 0.1-0.2 s, and four quiet runs of the bench read ceilings of 1.56-1.93 from
# windows that short; 160 runs take 0.4-0.8 s
CAMPAIGN_RUNS = 160


def bench_campaign(seconds: float = 2.0, runs: int = CAMPAIGN_RUNS, repeats: int = 2, montecarlo: bool = True,
                   mc_repeats: int = 2) -> dict:
    """Campaign throughput: runs per second of the ``point`` scenario (``seconds`` simulated per run) in one
    process (the baseline a user has without workers, ``qsim sweep --workers 1``: the runs one after another,
    measured in a fresh warm process, as :func:`bench_ceiling`'s ``alone``, so that what this benchmark's own
    process has done before, a large heap for the garbage collector among it, does not slow the baseline), on
    a warm pool of 1 worker and of 2 workers; the speed-up of 2 workers over the in-process loop (target ≥ 1.8
    on 2 cores) and over 1 worker; the machine's ceiling (two independent processes). ``montecarlo``: also the
    built-in ``montecarlo_path`` campaign (100 runs of the 45 s ``path`` flight with the EKFs) end to end with
    ``--workers 1`` and ``--workers 2``, ``mc_repeats`` times each, interleaved; the best of each (and every wall).

    Overheads: ``per_run_overhead_ms`` is what a run costs a 1-worker pool beyond its simulation
    (pickling, IPC, plant lookup, the results row); ``pool_start_s`` is starting 2 workers until each answers
    (forks of the fork server once it has imported qsim, MuJoCo and numba and loaded the kernels, see
    :mod:`qsim.campaign.preload`) and has loaded the model once (``model_load_ms``, paid once per worker).
    """
    import tempfile

    from qsim.campaign import load_spec, parse_spec, run_campaign
    from qsim.campaign.backends import default_workers, make_pool
    from qsim.campaign.worker import worker_info

    spec = parse_spec({"name": "bench", "scenario": "point", "seeds": int(runs),
                       "overrides": {"duration": float(seconds)}, "metrics": ["position_rms_m"]})

    def rate(pool, sp=spec, reps=repeats) -> tuple[float, float]:
        best, sim = 0.0, 0.0
        for _ in range(reps):
            with tempfile.TemporaryDirectory() as out:
                res = run_campaign(sp, out, workers=1, pool=pool, quiet=True, figures=False)
            if res.ran / res.wall_time_s > best:
                best = res.ran / res.wall_time_s
                sim = sum(r["wall_time_s"] for r in res.rows) / len(res.rows)
        return best, sim

    warm = parse_spec({"name": "warm", "scenario": "point", "seeds": 4, "overrides": {"duration": 0.1},
                       "metrics": ["position_rms_m"]})
    # the ceiling (and the in-process rate) on the same runs, best of repeats + 1 (see CAMPAIGN_RUNS)
    ceiling = bench_ceiling(seconds, runs, repeats + 1)
    in_process = ceiling["runs"] / ceiling["alone_s"]
    sim_s, cpu_in_process = ceiling["alone_sim_s_per_run"], ceiling["alone_cpu_s_per_run"]
    t0 = time.perf_counter()
    pool2 = make_pool(2)
    infos = [f.result() for f in [pool2.submit(worker_info) for _ in range(2)]]
    pool_start = time.perf_counter() - t0
    # warm pools: each worker has loaded numba's kernels (≈ 2 s, once per worker) before the timed runs
    rate(pool2, sp=warm, reps=1)
    with make_pool(1) as pool1:
        pool1.submit(worker_info).result()
        rate(pool1, sp=warm, reps=1)
        one, sim_1 = rate(pool1)
    with pool2:
        pids = [p.pid for p in (getattr(pool2, "_processes", None) or {}).values()]
        w0, c0 = sum(_proc_cpu_s(p) for p in pids), time.process_time()
        two, sim_2 = rate(pool2)
        cpu_parent = (time.process_time() - c0) / (repeats * runs)
        cpu_worker = (sum(_proc_cpu_s(p) for p in pids) - w0) / (repeats * runs)
    out = {
        "scenario": "point", "simulated_s": seconds, "runs": runs, "cores": default_workers(),
        "in_process_runs_per_s": in_process, "one_worker_runs_per_s": one, "two_workers_runs_per_s": two,
        "speedup_2_vs_in_process": two / in_process, "speedup_2_vs_1": two / one, "target_speedup_min": 1.8,
        "simulation_ms_per_run_in_process": sim_s * 1e3,
        "simulation_ms_per_run": sim_1 * 1e3,
        # with 2 workers: above the 1-worker figure when the cores are shared with something else
        "simulation_ms_per_run_2_workers": sim_2 * 1e3,
        "per_run_overhead_ms": (1.0 / one - sim_1) * 1e3,
        "pool_start_s": pool_start,
        "model_load_ms": max(i["model_load_s"] for i in infos) * 1e3,
        # CPU time per run (less sensitive to other jobs on the cores than wall time): in this process, in a
        # worker of the 2-worker pool, and what the campaign's process spends per run meanwhile; the speed-up
        # 2 otherwise idle cores would give: 2 cores / (worker + parent CPU per run) against the in-process loop
        "cpu_ms_per_run_in_process": cpu_in_process * 1e3,
        "cpu_ms_per_run_worker": cpu_worker * 1e3 if cpu_worker > 0 else None,
        "cpu_ms_per_run_parent": cpu_parent * 1e3,
        "cpu_bound_speedup_2_vs_in_process": (2.0 * cpu_in_process / (cpu_worker + cpu_parent)
                                              if cpu_worker > 0 else None),
    }
    if montecarlo:  # as a user runs it: qsim sweep in a fresh process, start-up and pool start included
        import os
        import sys
        from pathlib import Path

        env = dict(os.environ)
        root = str(Path(__file__).resolve().parents[1])
        env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        walls: dict[int, list[float]] = {1: [], 2: []}
        with tempfile.TemporaryDirectory() as tmp:
            for rep in range(max(1, mc_repeats)):  # interleaved, so that a busy spell hits both alike
                for w in (1, 2):
                    wall, _, _ = _wall([sys.executable, "-c", _QSIM, "sweep", "montecarlo_path", "--workers", str(w),
                                        "--out", f"{tmp}/w{w}-{rep}", "--quiet", "--no-figures"], env)
                    walls[w].append(wall)
        runs_mc = len(load_spec("montecarlo_path").runs)
        one_s, two_s = min(walls[1]), min(walls[2])
        out["montecarlo_path"] = {"runs": runs_mc, "in_process_s": one_s, "two_workers_s": two_s,
                                  "in_process_walls_s": walls[1], "two_workers_walls_s": walls[2],
                                  "speedup_2_vs_in_process": one_s / two_s, "target_speedup_min": 1.8}
    out["machine_ceiling"] = {k: ceiling[k] for k in ("runs", "alone_s", "pair_s", "ceiling_2_vs_1")}
    return out


# Two processes that share nothing, each running its half of the runs in-process (warm, started together on a
# signal): no pool, no transfer, no parent. What two runs at once cost on this machine's two cores (a shared
# L3 and memory bus, or a host that gives the second core less) is the ceiling of any campaign scheduler.
_CEILING_CHILD = r"""
import sys, time, tempfile
from qsim.campaign import parse_spec, run_campaign
seconds, runs, first = float(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
def spec(n, s0):
    return parse_spec({"name": "ceiling", "scenario": "point", "seeds": n, "root_seed": s0,
                       "overrides": {"duration": seconds}, "metrics": ["position_rms_m"]})
with tempfile.TemporaryDirectory() as out:
    run_campaign(spec(4, 10_000 + first), out + "/warm", workers=1, quiet=True, figures=False)
    print("ready", flush=True)
    sys.stdin.readline()
    t0, c0 = time.perf_counter(), time.process_time()
    res = run_campaign(spec(runs, first), out + "/run", workers=1, quiet=True, figures=False)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(wall, cpu / runs, sum(r["wall_time_s"] for r in res.rows) / runs, flush=True)
"""


def bench_ceiling(seconds: float = 2.0, runs: int = 40, repeats: int = 2) -> dict:
    """The speed-up two independent processes reach over one: ``runs`` runs of ``point`` in one warm process
    (``alone_s``) against two warm processes started together with ``runs / 2`` each (``pair_s``, until both are
    done); ``ceiling_2_vs_1`` = alone_s / pair_s, best of ``repeats``. A pool of 2 workers cannot beat it. Also
    the lone process's CPU and simulation seconds per run (of its best repeat)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")

    def together(counts: list[tuple[int, int]]) -> list[list[float]]:
        procs = [subprocess.Popen([sys.executable, "-c", _CEILING_CHILD, str(seconds), str(n), str(first)],
                                  stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=env)
                 for n, first in counts]
        try:
            for p in procs:
                if p.stdout.readline().strip() != "ready":
                    raise RuntimeError("bench: a ceiling process did not start")
            for p in procs:
                p.stdin.write("go\n")
                p.stdin.flush()
            return [[float(v) for v in p.stdout.readline().split()] for p in procs]
        finally:
            for p in procs:
                try:
                    p.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    p.kill()

    half = max(1, runs // 2)
    alone, pair = [float("inf"), 0.0, 0.0], float("inf")
    for _ in range(max(1, repeats)):
        alone = min(alone, together([(2 * half, 0)])[0])
        pair = min(pair, max(r[0] for r in together([(half, 0), (half, half)])))
    return {"runs": 2 * half, "alone_s": alone[0], "pair_s": pair, "ceiling_2_vs_1": alone[0] / pair,
            "alone_cpu_s_per_run": alone[1], "alone_sim_s_per_run": alone[2]}


def _proc_cpu_s(pid: int) -> float:
    """CPU seconds (user + system) process ``pid`` has used so far (Linux /proc; 0 elsewhere)."""
    import os

    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return 0.0


def format_campaign(c: dict) -> str:
    lines = [
        f"campaign ({c['scenario']}, {c['simulated_s']:g} s simulated per run, {c['runs']} runs, warm pools, "
        f"{c['cores']} cores here)",
        f"  in one process          {c['in_process_runs_per_s']:8.1f} runs/s   (a fresh warm process, --workers 1; simulation "
        f"{c['simulation_ms_per_run_in_process']:.1f} ms/run)",
        f"  1 worker                {c['one_worker_runs_per_s']:8.1f} runs/s",
        f"  2 workers               {c['two_workers_runs_per_s']:8.1f} runs/s   speed-up over one process "
        f"{c['speedup_2_vs_in_process']:.2f}× (target ≥ {c['target_speedup_min']:g} on 2 cores: "
        f"{_mark(c, 'speedup_2_vs_in_process', 'target_speedup_min', 'min')}); over 1 worker "
        f"{c['speedup_2_vs_1']:.2f}× (simulation {c['simulation_ms_per_run_2_workers']:.1f} ms/run vs "
        f"{c['simulation_ms_per_run']:.1f} with 1)",
        f"  per-run overhead        {c['per_run_overhead_ms']:8.2f} ms       (1 worker, beyond "
        f"{c['simulation_ms_per_run']:.1f} ms of simulation)",
        f"  pool start, 2 workers   {c['pool_start_s']:8.2f} s        (the fork server's imports and kernels, forks, model load "
        f"{c['model_load_ms']:.1f} ms; once per campaign)",
    ]
    if c.get("cpu_bound_speedup_2_vs_in_process"):
        lines.append(
            f"  CPU time per run        {c['cpu_ms_per_run_in_process']:8.1f} ms in one process, "
            f"{c['cpu_ms_per_run_worker']:.1f} ms in a worker + {c['cpu_ms_per_run_parent']:.1f} ms in the campaign's "
            f"process: on 2 idle cores 2 workers would give {c['cpu_bound_speedup_2_vs_in_process']:.2f}× the "
            f"in-process loop")
    ce = c.get("machine_ceiling")
    if ce:
        lines.append(
            f"  machine ceiling         {ce['ceiling_2_vs_1']:8.2f}×       (two independent processes with "
            f"{ce['runs'] // 2} runs each against one with {ce['runs']}: {ce['pair_s']:.2f} s vs {ce['alone_s']:.2f} s; "
            f"2 workers reach {c['speedup_2_vs_in_process'] / ce['ceiling_2_vs_1']:.0%} of it{_format_ceiling(c)})")
    mc = c.get("montecarlo_path")
    if mc:
        lines.append(
            f"  montecarlo_path ({mc['runs']} runs, qsim sweep end to end"
            + (f", best of {len(mc['in_process_walls_s'])} each" if len(mc.get("in_process_walls_s", ())) > 1 else "")
            + f"): {mc['in_process_s']:.1f} s with --workers 1 "
            f"(in one process), {mc['two_workers_s']:.1f} s with --workers 2: speed-up "
            f"{mc['speedup_2_vs_in_process']:.2f}× (target ≥ {mc['target_speedup_min']:g}: "
            f"{_mark(mc, 'speedup_2_vs_in_process', 'target_speedup_min', 'min')})"
            + (f"; {mc['ceiling_fraction']:.0%} of the machine ceiling{_format_ceiling(mc)}"
               if "ceiling_fraction" in mc else ""))
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------------
# Start-up: what a user waits for besides the flight. Each figure is a fresh interpreter's wall time
# (best of repeats, the commands interleaved so a busy spell hits them alike), warm numba cache.

_QSIM = "import sys; from qsim.cli import main; sys.exit(main())"  # what the ``qsim`` console script runs
# numba's fixed cost with a warm cache: the imports plus numba's target initialisation on loading the
# first cached kernel (its typing and lowering registries; qsim/_jit.py keeps its BLAS check from importing
# scipy.linalg); qsim cannot go below this floor
_NUMBA_FLOOR = ("import numpy as np, mujoco, numba; from qsim.plant._kernels import forces; "
                "forces(np.zeros(11), np.zeros(10), np.zeros(4), np.zeros(14), np.zeros(10), np.zeros(4))")


def _wall(cmd: list[str], env: dict) -> tuple[float, str, str]:
    import subprocess

    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=900)
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(f"bench: {' '.join(cmd[-3:])} exited {out.returncode}: {out.stderr.strip()[-500:]}")
    return wall, out.stdout, out.stderr


def bench_startup(repeats: int = 5) -> dict:
    """Start-up with a warm cache, in fresh processes: ``qsim list`` against ``python -c "import numpy,
    mujoco"``, and the start-up of ``qsim run point`` (its wall time minus the loop's ``wall_time_s``: process
    start to the first physics step, plus writing the summary and exit) against ``python -c "import numpy,
    mujoco, numba"``; targets ≤ 1.5 × each. Also numba's floor (those imports and loading one cached kernel)
    and the ratio start-up / flight for ``point``. A warm-up run first fills the cache if it is cold, and
    says so (``warmup_compiled``), so no compile lands inside a measurement."""
    import json
    import os
    import sys
    import tempfile
    from pathlib import Path

    py = sys.executable
    env = dict(os.environ)
    # as an install runs: with Python's bytecode cache (a session that sets PYTHONDONTWRITEBYTECODE would
    # otherwise compile qsim's sources in every process, about 0.1-0.3 s)
    no_pyc = env.pop("PYTHONDONTWRITEBYTECODE", None) is not None
    root = str(Path(__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    with tempfile.TemporaryDirectory() as tmp:
        summary = str(Path(tmp) / "point.json")
        run = [py, "-c", _QSIM, "run", "point", "--summary", summary]
        cmds = {
            "import_numpy_mujoco_s": [py, "-c", "import numpy, mujoco"],
            "qsim_list_s": [py, "-c", _QSIM, "list"],
            "import_numpy_mujoco_numba_s": [py, "-c", "import numpy, mujoco, numba"],
            "numba_floor_s": [py, "-c", _NUMBA_FLOOR],
            "qsim_run_point_s": run,
        }
        t0 = time.perf_counter()  # the warm-up: compiles only on a cold cache (the note goes to stderr)
        _, _, err = _wall([py, "-c", _QSIM, "run", "point", "--estimator", "on", "--duration", "0.5"], env)
        _wall(cmds["numba_floor_s"], env)
        warmup_s = time.perf_counter() - t0
        best = {k: float("inf") for k in cmds}
        flight = float("inf")
        for _ in range(max(1, repeats)):
            for key, cmd in cmds.items():
                wall, _, _ = _wall(cmd, env)
                if key == "qsim_run_point_s":
                    loop = json.loads(Path(summary).read_text())["metrics"]["point"]["wall_time_s"]
                    if wall - loop < best.get("run_point_startup_s", float("inf")):
                        best["run_point_startup_s"], flight = wall - loop, loop
                best[key] = min(best[key], wall)
    res = dict(best)
    res.update({
        "repeats": max(1, repeats),
        "warmup_s": warmup_s,
        "warmup_compiled": "compiling kernels" in err,
        "unset_PYTHONDONTWRITEBYTECODE": no_pyc,
        "run_point_flight_s": flight,
        "startup_over_flight": best["run_point_startup_s"] / flight,
        "list_ratio": best["qsim_list_s"] / best["import_numpy_mujoco_s"],
        "run_startup_ratio": best["run_point_startup_s"] / best["import_numpy_mujoco_numba_s"],
        "numba_floor_ratio": best["numba_floor_s"] / best["import_numpy_mujoco_numba_s"],
        "target_ratio_max": 1.5,
    })
    return res


def format_startup(st: dict) -> str:
    def verdict(ratio: float) -> str:
        return "met" if ratio <= st["target_ratio_max"] else "MISSED"

    note = (f"; the warm-up compiled the kernels first ({st['warmup_s']:.0f} s, once per install)"
            if st["warmup_compiled"] else "")
    if st.get("unset_PYTHONDONTWRITEBYTECODE"):
        note += "; PYTHONDONTWRITEBYTECODE unset for them"
    return "\n".join([
        f"start-up (fresh processes, warm numba cache, best of {st['repeats']}{note})",
        f"  python -c 'import numpy, mujoco'         {st['import_numpy_mujoco_s']:6.2f} s",
        f"  qsim list                                {st['qsim_list_s']:6.2f} s   ratio {st['list_ratio']:.2f} "
        f"(target ≤ {st['target_ratio_max']:g}: {verdict(st['list_ratio'])})",
        f"  python -c 'import numpy, mujoco, numba'  {st['import_numpy_mujoco_numba_s']:6.2f} s",
        f"  qsim run point: start-up                 {st['run_point_startup_s']:6.2f} s   ratio "
        f"{st['run_startup_ratio']:.2f} (target ≤ {st['target_ratio_max']:g}: {verdict(st['run_startup_ratio'])}); "
        f"wall {st['qsim_run_point_s']:.2f} s",
        f"  qsim run point: flight (wall_time_s)     {st['run_point_flight_s']:6.2f} s   start-up / flight "
        f"{st['startup_over_flight']:.2f}",
        f"  numba floor (imports + first cached kernel) {st['numba_floor_s']:5.2f} s   ratio "
        f"{st['numba_floor_ratio']:.2f} to the numba imports: numba's own share of the start-up",
    ])

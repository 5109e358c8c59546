"""Campaigns end to end: identical tables on every backend, --resume, failures, Ctrl-C, the CLI, shipped specs."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import qsim
from qsim.campaign import NONDETERMINISTIC_COLUMNS, load_spec, parse_spec, run_campaign
from qsim.campaign.store import read_rows
from qsim.runner import load_scenario

ROOT = Path(__file__).resolve().parents[2]
CAMPAIGNS = ROOT / "campaigns"


def _accepts(key, value) -> bool:
    try:
        load_scenario("point").with_overrides({key: value})
        return True
    except ValueError:
        return False


HAS_ESTIMATOR = _accepts("estimator", True)


def table(rows):
    return [{k: v for k, v in r.items() if k not in NONDETERMINISTIC_COLUMNS} for r in rows]


def cli(*args, **kw):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, "-m", "qsim.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=300, env=env, **kw)


@pytest.mark.slow  # three backends, a Dask LocalCluster among them
def test_in_process_two_workers_and_dask_give_identical_tables(tmp_path):
    distributed = pytest.importorskip("distributed")
    from qsim.campaign.backends import make_pool
    from qsim.campaign.worker import worker_info

    overrides = {"duration": 2.0, **({"estimator": True} if HAS_ESTIMATOR else {})}
    spec = load_spec(CAMPAIGNS / "full_vs_simplified.toml", seeds=3, overrides=overrides)
    one = run_campaign(spec, tmp_path / "one", workers=1, quiet=True, figures=False)
    two = run_campaign(spec, tmp_path / "two", workers=2, quiet=True, figures=False)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        infos = client.run(worker_info)
        # by address, as `qsim sweep --dask tcp://...` does: the campaign opens and closes its own client
        dsk = run_campaign(spec, tmp_path / "dask", dask=cluster.scheduler_address, quiet=True, figures=False)
    assert len(one.rows) == 6 and all(r["status"] == "ok" for r in one.rows), one.rows
    assert table(two.rows) == table(one.rows), "2 workers differ from 1"
    assert table(dsk.rows) == table(one.rows), "Dask differs from 1 worker"
    # the equality is not trivial: the points fly differently and every row has its run's seed
    full, simp = ([r["position_rms_m"] for r in one.rows if r["controller"] == c] for c in ("full", "simplified"))
    assert not set(full) & set(simp), (full, simp)
    assert [r["seed"] for r in dsk.rows] == [r.seed for r in spec.runs]
    if HAS_ESTIMATOR:  # with noisy sensors the replicates differ, so a seed mix-up would show
        assert len(set(full)) == 3, full
    # the workers imported this tree, not another installed qsim
    assert {i["qsim_file"] for i in infos.values()} == {qsim.__file__}, infos
    with make_pool(2) as pool:
        files = {pool.submit(worker_info).result()["qsim_file"] for _ in range(2)}
    assert files == {qsim.__file__}, files


def _small_spec(**kw):
    data = {"scenario": "point", "seeds": 2, "overrides": {"duration": 1.0},
            "sweep": [{"key": "filter_pole", "values": [0.5, 1.0, 2.0]}]}
    data.update(kw)
    return parse_spec(data)


def test_resume_skips_finished_runs_and_retries_failed_ones(tmp_path):
    spec = _small_spec()
    full = run_campaign(spec, tmp_path / "full", workers=1, quiet=True, figures=False)
    # an interrupted campaign: runs 0, 1 and 3 finished, run 3 with an error
    out = tmp_path / "partial"
    out.mkdir()
    lines = (tmp_path / "full" / "results.csv").read_text().splitlines(keepends=True)
    header, data = lines[0], lines[1:]
    bad = data[3].replace(",ok,,,", ",error,RuntimeError: boom,x.py:1 f,", 1)
    assert bad != data[3]
    (out / "results.csv").write_text(header + data[0] + data[1] + bad)
    with pytest.raises(ValueError, match="already exists; expected --resume"):
        run_campaign(spec, out, workers=1, quiet=True, figures=False)
    res = run_campaign(spec, out, workers=2, resume=True, quiet=True, figures=False)
    assert (res.reused, res.ran, res.failed) == (2, 4, 0), (res.reused, res.ran, res.failed)
    assert table(res.rows) == table(full.rows)
    # the reused rows kept their recorded wall time: they were not run again
    assert [r["wall_time_s"] for r in res.rows[:2]] == [r["wall_time_s"] for r in full.rows[:2]]
    assert table(read_rows(out / "results.csv")) == table(full.rows)
    again = run_campaign(spec, out, workers=1, resume=True, quiet=True, figures=False)
    assert (again.reused, again.ran) == (6, 0)
    # another configuration matches nothing: everything runs, the old rows are set aside
    longer = _small_spec(overrides={"duration": 2.0})
    other = run_campaign(longer, out, workers=1, resume=True, quiet=True, figures=False)
    assert (other.reused, other.ran) == (0, 6)
    assert len(read_rows(out / "results.unmatched.csv")) == 6


def test_a_failing_run_is_recorded_and_the_others_finish(tmp_path):
    f = tmp_path / "fail.toml"
    # 4 rotors of 0.2 kg leave the MuJoCo frame a negative inertia: the plant raises at build
    f.write_text('scenario = "point"\nseeds = 2\n[overrides]\nduration = 1.0\n'
                 '[[sweep]]\nkey = "params.rotor.mass"\nvalues = [0.03, 0.2, 0.04]\n')
    r = cli("sweep", f, "--out", tmp_path / "out", "--workers", "2", "--no-figures")
    assert r.returncode == 1, r.stdout + r.stderr
    assert "failed 2" in r.stdout and "vehicle.I" in r.stdout, r.stdout
    rows = read_rows(tmp_path / "out" / "results.csv")
    status = [(row["params.rotor.mass"], row["status"]) for row in rows]
    assert status == [(0.03, "ok")] * 2 + [(0.2, "error")] * 2 + [(0.04, "ok")] * 2, status
    err = rows[2]
    assert err["error"].startswith("ValueError: vehicle.I") and "mujoco_plant.py" in err["traceback"], err
    assert err["position_rms_m"] is None and isinstance(rows[5]["position_rms_m"], float)


def test_a_crashed_flight_is_a_result_not_a_failure(tmp_path):
    spec = parse_spec({"scenario": "point", "overrides": {"duration": 1.0},
                       "sweep": [{"key": "initial_rpy", "values": [[0.0, 0.0, 0.0], [1.7, 0.0, 0.0]]}]})
    res = run_campaign(spec, tmp_path, workers=1, quiet=True, figures=False)
    assert res.exit_code == 0 and res.failed == 0
    assert [(r["status"], r["crashed"]) for r in res.rows] == [("ok", False), ("ok", True)], res.rows
    crashed = next(s for s in res.summary if s["metric"] == "crashed" and s["point"] == 1)
    assert crashed["mean"] == 1.0, crashed


@pytest.mark.parametrize("spec_text, args, words", [
    ('scenario = "point"\n[[sweep]]\nkey = "params.vehicle.mass"\nvalues = [1.0]\n', [], ["mass", "unknown"]),
    ('scenario = "point"\n[[sweep]]\nkey = "filter_pole"\nvalues = []\n', [], ["filter_pole", "non-empty"]),
    ('scenario = "point"\n[[sweep]]\nkey = "filter_pole"\nnormal = [1.0, -0.1]\ncount = 3\n', [],
     ["filter_pole", "normal", "std > 0"]),
    ('scenario = "point"\n', ["--workers", "0"], ["--workers", "positive", "0"]),
    ('scenario = "point"\n', ["--set", "durashun=2"], ["durashun", "unknown key"]),
    ('scenario = "point"\n', ["--dask", "tcp://127.0.0.1:1", "--workers", "2"], ["--workers", "--dask"]),
])
def test_cli_user_errors_exit_2_with_one_line_and_run_nothing(tmp_path, spec_text, args, words):
    f = tmp_path / "s.toml"
    f.write_text(spec_text)
    r = cli("sweep", f, "--out", tmp_path / "out", *args)
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("qsim: error: ") and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert not (tmp_path / "out" / "results.csv").exists()


def test_cli_sweep_writes_table_summary_and_figures(tmp_path):
    out = tmp_path / "out"
    r = cli("sweep", CAMPAIGNS / "full_vs_simplified.toml", "--out", out, "--set", "duration=2", "--workers", "2")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "controller=simplified" in r.stdout and "position_rms_m" in r.stdout, r.stdout
    summary = read_rows(out / "summary.csv")
    rows = read_rows(out / "results.csv")
    by_ctrl = {row["controller"]: row["position_rms_m"] for row in rows}
    means = {s["controller"]: s["mean"] for s in summary if s["metric"] == "position_rms_m"}
    assert means == by_ctrl, (means, by_ctrl)  # one seed per point: the mean is the run
    assert (out / "fig_position_rms_m.png").stat().st_size > 5000
    assert (out / "campaign.json").is_file()
    try:
        import pyarrow.parquet as pq
    except ImportError:
        assert not (out / "results.parquet").exists()
    else:
        assert pq.read_table(out / "results.parquet").num_rows == 2


def test_monte_carlo_without_sweep_gives_a_histogram(tmp_path):
    # on the estimator, so the seeds differ (identical runs get no figure: nothing to draw)
    spec = parse_spec({"scenario": "point", "seeds": 3, "overrides": {"duration": 1.0, "estimator": True},
                       "metrics": ["position_rms_m"], "bands": {"position_rms_m": {"interval": [0.0, 1.0]}}})
    res = run_campaign(spec, tmp_path, workers=1, quiet=True)
    assert [p.name for p in res.figures] == ["fig_position_rms_m.png"], res.figures
    rec = res.summary[0]
    assert rec["n"] == 3 and rec["in_band"] == 1.0, rec


@pytest.mark.parametrize("workers", [1, 2])
def test_ctrl_c_keeps_what_finished_and_resume_completes(tmp_path, workers):
    f = tmp_path / "long.toml"
    f.write_text('scenario = "point"\nseeds = 24\n[overrides]\nduration = 6.0\n')
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MPLBACKEND": "Agg"}
    proc = subprocess.Popen([sys.executable, "-m", "qsim.cli", "sweep", str(f), "--out", str(out), "--quiet",
                             "--no-figures", "--workers", str(workers)], env=env, start_new_session=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    csv_path = out / "results.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if csv_path.exists() and len(csv_path.read_text().splitlines()) >= 4:  # header + 3 runs
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does: the whole process group
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (proc.returncode, err)
    rows = read_rows(csv_path)
    assert 3 <= len(rows) < 24, len(rows)
    assert all(r["status"] == "ok" and r["crash_reason"] is None for r in rows), rows
    assert all(r["sim_time_s"] == 6.0 for r in rows), [r["sim_time_s"] for r in rows]  # no truncated flight
    assert [r["index"] for r in rows] == sorted(r["index"] for r in rows)
    spec = load_spec(f)
    res = run_campaign(spec, out, workers=2, resume=True, quiet=True, figures=False)
    assert (res.reused, res.reused + res.ran, res.failed) == (len(rows), 24, 0)


@pytest.mark.parametrize("path", sorted(CAMPAIGNS.glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_specs_validate(path):
    expected_runs = {"montecarlo_path": 100, "noise_sweep": 30, "latency_sweep": 50, "full_vs_simplified": 2,
                     "paper_vs_coherent": 2, "filter_pole_sweep": 12, "yaw_stability": 60,
                     # the fault margins (issue 17): 7 magnitudes (6 with the gate) × 5 seeds
                     "robustness_motor_loss": 35, "robustness_payload": 35, "robustness_imbalance": 35,
                     "robustness_outliers": 35, "robustness_outliers_gated": 30,
                     # the physics margins (issue 16): 8 magnitudes (7 hover heights) × 10 seeds
                     "robustness_wind": 80, "robustness_gust": 80, "robustness_turbulence": 80,
                     "robustness_rotor_drag": 80, "robustness_ground": 70,
                     # consistency (issue 20): 3 tunings × 50 seeds; controllers (issue 15): 3 × estimator on/off
                     "consistency": 150, "controllers": 6,
                     # consistency block by block (issue 30): 2 attitude-coupling models × 50 seeds, path and figure8
                     "consistency_coupling": 100, "consistency_figure8": 100}
    spec = load_spec(path)
    assert spec.name == path.stem
    assert len(spec.runs) == expected_runs[path.stem], len(spec.runs)

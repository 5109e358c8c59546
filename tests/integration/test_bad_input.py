"""Bad input ends in one line naming the option or field, exit 2, before anything runs; the API names the field.

Each case is a kind of bad input a careful user tried (docs/reliability.md lists them and how each ends).
"""

import json
import math

import numpy as np
import pytest

from qsim import Scenario, cli, load_params, simulate

BAD_RUN = [
    # (argv after "run", words the one line must contain)
    (["point", "--duration", "1e9"], ["duration", "TiB of series", "per simulated second", "memory is available"]),
    (["point", "--duration", "0.001"], ["duration", "at least one control period"]),
    (["point", "--duration", "1e-9"], ["duration", "at least one control period"]),
    (["point", "--duration", "nan"], ["duration", "nan"]),
    (["point", "--duration", "inf"], ["duration", "inf"]),
    (["point", "--duration", "-3"], ["duration", "positive"]),
    (["point", "--set", "waypoints=[[1e308,0,1,0]]"], ["waypoints[0][0]", "within ±100000 m"]),
    (["point", "--set", "waypoints=[[0,0,1,1e9]]"], ["waypoints[0][3]", "yaw within ±1000 rad"]),
    (["point", "--set", "waypoints=[]"], ["waypoints", "at least one"]),
    (["point", "--set", "waypoints=[[0,0,1]]"], ["waypoints[0]", "4 numbers"]),
    (["point", "--set", "initial_position=[0,-2e5,0]"], ["initial_position[1]", "100000"]),
    (["point", "--set", "initial_rpy=[4,0,0]"], ["initial_rpy", "±π"]),
    (["point", "--set", "initial_rpy=[0,0,1e9]"], ["initial_rpy[2]", "1000 rad"]),
    (["point", "--set", "initial_velocity=[1e3,0,0]"], ["initial_velocity", "100 m/s"]),
    (["point", "--set", "initial_body_rates=[0,0,1e4]"], ["initial_body_rates", "100 rad/s"]),
    (["point", "--set", "params.vehicle.m=1e6"], ["vehicle.m", "1000 kg"]),
    (["point", "--set", "params.vehicle.m=0"], ["vehicle.m", "positive"]),
    (["point", "--set", "params.vehicle.g=1e4"], ["vehicle.g", "100"]),
    (["point", "--set", "params.vehicle.l=50"], ["vehicle.l", "10 m"]),
    (["point", "--set", "params.rotor.u_max=1e9"], ["rotor.u_max", "1000 V"]),
    (["point", "--set", "controller_params.vehicle.Ix=1e9"], ["vehicle.Ix", "1000"]),
    (["point", "--set", "filter_pole=1e308"], ["filter_pole", "1000] rad/s"]),
    (["point", "--set", "physics_dt=1"], ["physics_dt", "0.1"]),
    (["point", "--set", "control_dt=10"], ["control_dt", "1"]),
    (["point", "--set", "noise_scale=1e9"], ["noise_scale", "non-negative number up to 1000"]),
    (["point", "--set", "tracking_fail_m=inf"], ["tracking_fail_m", "positive"]),
    (["path", "--set", "sensors.vision.latency_s=100"], ["sensors.vision.latency_s", "less than the run's duration"]),
    (["path", "--set", "links.imu.latency_s=61"], ["links.imu.latency_s", "less than the run's duration"]),
    (["point", "--record", "/proc/x.rrd"], ["--record", "write"]),
    (["point", "--record", "/no/such/dir/x.rrd"], ["--record", "existing folder"]),
    (["point", "--summary", "/proc/s.json"], ["--summary", "write"]),
    (["point", "--summary", "/no/such/dir/s.json"], ["--summary", "existing folder"]),
    (["point", "--plots", "/proc/figs"], ["--plots", "write"]),
    (["point", "--seed", "-1"], ["--seed", "non-negative"]),
]


def _main(argv, capsys):
    code = cli.main(argv)
    err = capsys.readouterr().err
    return code, [ln for ln in err.splitlines() if ln.strip()]


@pytest.mark.parametrize("argv, words", BAD_RUN, ids=[" ".join(a) for a, _ in BAD_RUN])
def test_bad_run_input_exits_2_with_one_line(argv, words, capsys, monkeypatch):
    # nothing may fly: a simulate call would mean the check came too late
    monkeypatch.setattr("qsim.sim.simulate", lambda *a, **k: pytest.fail(f"flew with bad input {argv}"))
    code, lines = _main(["run", *argv], capsys)
    assert code == 2 and len(lines) == 1, (code, lines)
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_summary_target_is_checked_before_flying(tmp_path, capsys, monkeypatch):
    """A folder given as --summary is refused before the run, not after it."""
    monkeypatch.setattr("qsim.sim.simulate", lambda *a, **k: pytest.fail("flew before checking --summary"))
    code, lines = _main(["run", "point", "--summary", str(tmp_path)], capsys)
    assert code == 2 and "--summary" in lines[0] and "folder" in lines[0], lines


BAD_OTHER = [
    (["bench", "--seconds", "1e-9"], ["--seconds"]),
    (["bench", "--seconds", "nan"], ["--seconds"]),
    (["bench", "--repeats", "0"], ["--repeats"]),
    (["bench", "--json", "/proc/b.json"], ["--json", "write"]),
    (["crosscheck", "--json", "/proc/c.json"], ["--json", "write"]),
    (["crosscheck", "--dt", "0"], ["--dt"]),
    (["crosscheck", "--dt", "inf"], ["--dt"]),
]


@pytest.mark.parametrize("argv, words", BAD_OTHER, ids=[" ".join(a) for a, _ in BAD_OTHER])
def test_bad_bench_and_crosscheck_input(argv, words, capsys, monkeypatch):
    monkeypatch.setattr("qsim.bench.run_bench", lambda *a, **k: pytest.fail("benchmarked with bad input"))
    monkeypatch.setattr("qsim.crosscheck.run_crosscheck", lambda *a, **k: pytest.fail("cross-checked with bad input"))
    code, lines = _main(argv, capsys)
    assert code == 2 and len(lines) == 1, (code, lines)
    for w in words:
        assert w in lines[0], (w, lines[0])


def _spec(tmp_path, text):
    f = tmp_path / "spec.toml"
    f.write_text(text)
    return str(f)


@pytest.mark.parametrize("text, words", [
    ('scenario = "point"\n[[sweep]]\nkey = "filter_pole"\nvalues = [%s]\n[[sweep]]\nkey = "dpsi0"\nvalues = [%s]\n'
     % ((",".join(str(0.5 + i * 1e-4) for i in range(2000)),) * 2), ["2000 × 2000 = 4000000 point(s)", "at most"]),
    ('scenario = "point"\nseeds = 1000000000\n', ["1000000000 runs", "at most 100000 points and 1000000 runs"]),
    ('scenario = "point"\n[[sweep]]\nkey = "filter_pole"\nuniform = [0.5, 2.0]\ncount = 1000000000\n',
     ["count", "at most 1000000 draws"]),
    ('scenario = "point"\nseeds = 2\n[overrides]\nduration = 1e9\n', ["duration", "TiB of series"]),
])
def test_campaigns_that_cannot_be_built_exit_2_at_once(tmp_path, capsys, text, words):
    code, lines = _main(["sweep", _spec(tmp_path, text), "--out", str(tmp_path / "out"), "--workers", "1"], capsys)
    assert code == 2 and len(lines) == 1, (code, lines)
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert not (tmp_path / "out" / "results.csv").exists()


def test_sweep_out_must_be_writable(tmp_path, capsys):
    code, lines = _main(["sweep", _spec(tmp_path, 'scenario = "point"\n'), "--out", "/proc/qsim-out"], capsys)
    assert code == 2 and "--out" in lines[0], lines


# -- the API ---------------------------------------------------------------------------------------------------

def test_numpy_arrays_and_scalars_are_accepted():
    a = Scenario(name="a", waypoints=[(1.0, 0.0, 1.0, 0.5)], duration=2.0, initial_position=(0.0, 0.0, 0.0),
                 filter_pole=2.0, control_dt=0.01, tracking_fail_m=0.5, noise_scale=1.0)
    b = Scenario(name="a", waypoints=np.array([[1.0, 0.0, 1.0, 0.5]]), duration=np.int64(2),
                 initial_position=np.zeros(3, dtype=np.float32), filter_pole=np.float32(2.0),
                 control_dt=np.float64(0.01), tracking_fail_m=np.float32(0.5), noise_scale=np.int32(1))
    assert a.to_dict() == b.to_dict(), (a.to_dict(), b.to_dict())
    c = a.with_overrides({"duration": np.float64(3.0), "waypoints": np.array([[0.0, 1.0, 1.0, 0.0]]),
                          "params.vehicle.m": np.float32(1.5)})
    assert c.duration == 3.0 and c.waypoints == ((0.0, 1.0, 1.0, 0.0),) and c.plant_params().vehicle.m == 1.5, c
    p = load_params("paper", {"vehicle.Kt": np.array([0.2, 0.2, 0.3]), "rotor.u_max": np.float32(20.0)})
    assert p.vehicle.Kt == (0.2, 0.2, pytest.approx(0.3)) and p.rotor.u_max == 20.0, p


@pytest.mark.parametrize("kw, field", [
    ({"waypoints": "abc"}, "waypoints"), ({"waypoints": [(0, 0, "x", 0)]}, "waypoints[0]"),
    ({"waypoints": {"a": 1}}, "waypoints"), ({"duration": "5"}, "duration"), ({"duration": True}, "duration"),
    ({"duration": np.bool_(True)}, "duration"), ({"initial_position": 3.0}, "initial_position"),
    ({"initial_rpy": [0, 0]}, "initial_rpy"), ({"plant": 3}, "plant"), ({"name": 5}, "name"),
    ({"param_overrides": [1, 2]}, "param_overrides"), ({"estimator_settings": 3}, "estimator_settings"),
    ({"variants": "ab"}, "variants"), ({"variants": [("a", 3)]}, "variants"), ({"summary_metrics": "abc"},
                                                                               "summary_metrics"),
    ({"tilt_limit_deg": "x"}, "tilt_limit_deg"), ({"estimator": 1}, "estimator"), ({"sensors": 3}, "sensors"),
    ({"links": 4}, "links"), ({"control_delay_s": "0"}, "control_delay_s"), ({"filter_pole": None}, "filter_pole"),
])
def test_scenario_type_errors_name_the_field(kw, field):
    args = {"name": "a", "waypoints": [(0.0, 0.0, 1.0, 0.0)], "duration": 1.0, **kw}
    with pytest.raises((ValueError, TypeError)) as e:
        Scenario(**args)
    assert str(e.value).startswith(field + ":") or str(e.value).startswith(field + "["), (field, str(e.value))


def test_api_type_errors_name_the_argument():
    sc = Scenario(name="a", waypoints=[(0.0, 0.0, 1.0, 0.0)], duration=1.0)
    with pytest.raises(TypeError, match="^scenario: expected a qsim.Scenario, got str"):
        simulate("point")
    with pytest.raises(ValueError, match="^seed:"):
        simulate(sc, seed="1")
    with pytest.raises(TypeError, match="^recorder:"):
        simulate(sc, recorder=object())
    with pytest.raises(ValueError, match="^overrides:"):
        sc.with_overrides([("duration", 2.0)])
    with pytest.raises(ValueError, match="^params overrides:"):
        load_params("paper", [("vehicle.m", 1.5)])
    with pytest.raises(ValueError, match="^params:"):
        load_params(3)
    with pytest.raises(ValueError, match="^parameter file:"):
        load_params("paper", None, 42)
    with pytest.raises(ValueError, match="^vehicle.m:"):
        load_params("paper", {"vehicle.m": "heavy"})


def test_memory_estimate_is_the_series_size():
    """The estimate is the loop's preallocated block (its float64 series columns per control sample, plus the
    estimator's covariance ring of 1000 rows × 120), and it refuses what does not fit."""
    from qsim.outputs import format_bytes
    from qsim.sim import SERIES

    width = sum(SERIES.values())
    sc = Scenario(name="a", waypoints=[(0.0, 0.0, 1.0, 0.0)], duration=3600.0)
    need, per_s = sc.series_bytes()
    assert per_s == 8 * width * 100 and need == per_s * 3600, (need, per_s, width)
    need_e, per_e = sc.with_overrides({"estimator": True}).series_bytes()
    assert per_e == per_s and need_e == need + 8 * 120 * 1000, (need_e, per_e)  # + the covariance ring
    res = simulate(Scenario(name="a", waypoints=[(0.0, 0.0, 1.0, 0.0)], duration=1.0, plant="analytic"))
    block = res["t"]
    while block.base is not None:
        block = block.base
    assert block.nbytes == 8 * width * 100, (block.nbytes, width)  # 1 s = 100 rows of the block
    with pytest.raises(ValueError) as e:
        sc.check_memory(available=2**27)
    assert f"would need {format_bytes(need)} of series ({format_bytes(per_s)} per simulated second) but 128 MiB" \
        in str(e.value), str(e.value)
    sc.check_memory(available=2**30)  # fits


def test_summary_written_by_a_run_is_json(tmp_path, capsys):
    out = tmp_path / "s.json"
    assert cli.main(["run", "point", "--plant", "analytic", "--duration", "0.5", "--quiet", "--summary", str(out)]) == 0
    m = json.loads(out.read_text())["metrics"]["point"]
    assert m["crashed"] is False and math.isfinite(m["position_rms_m"]), m


def test_workers_above_the_core_count_are_capped(tmp_path, capsys):
    from qsim.campaign.backends import default_workers

    spec = _spec(tmp_path, 'scenario = "point"\n[overrides]\nduration = 0.05\nplant = "analytic"\n')
    code = cli.main(["sweep", spec, "--out", str(tmp_path / "o"), "--workers", "999", "--quiet", "--no-figures"])
    err = capsys.readouterr().err
    assert code == 0, err
    assert f"--workers 999 capped at the {default_workers()} core(s)" in err, err

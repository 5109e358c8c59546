"""Every way a run can go bad ends in a verdict: non-finite values, MuJoCo warnings and resets, tracking failure.

The loop checks finished rows in blocks (qsim.result.CHECK_ROWS) and the plant's clock every period; a bad row
ends the run as crashed with the reason and the time of the first bad row, and the series ends with that row.
"""

import subprocess
import sys
import textwrap

import numpy as np
import pytest

import qsim.sim as sim
from qsim.estimation.seam import CascadeSeam
from qsim import Scenario, simulate
from qsim.plant.analytic import AnalyticPlant
from qsim.runner import run_exit_code

SHORT = Scenario(name="short", waypoints=[(0.0, 0.0, 1.0, 0.0)], duration=2.0, plant="analytic")


def _poisoned_fused(column: str, row: int, monkeypatch):
    """make_fused_step whose row ``row`` gets NaN in ``column`` (a reference or a command column)."""
    import qsim.control.fused as fused

    real = fused.make_fused_step

    def make(filt, ctrl, B, col):
        f = real(filt, ctrl, B, col)
        c0 = sim.COLUMNS[column][0]

        def step(x, target, k, rp, ra):
            u = f(x, target, k, rp, ra)
            if k == row:
                B[k, c0] = np.nan
            return u
        return step

    monkeypatch.setattr(fused, "make_fused_step", make)  # what Backstepping.make_fused_step calls


@pytest.mark.parametrize("column, what", [("ref_velocity", "reference"), ("target", "reference"),
                                          ("u_volts", "command"), ("torques", "command")])
@pytest.mark.parametrize("row", [0, 37, 49, 50, 123, 199])
def test_non_finite_row_ends_the_run_at_that_row(monkeypatch, column, what, row):
    _poisoned_fused(column, row, monkeypatch)
    res = simulate(SHORT)
    m = res.metrics
    assert m["crashed"] and m["crash_reason"] == f"{what} is not finite (NaN or inf)", m["crash_reason"]
    assert m["crash_time_s"] == pytest.approx(row * 0.01, abs=1e-12), (m["crash_time_s"], row)
    assert len(res["t"]) == row + 1, (len(res["t"]), row)
    assert m["tracking_failed"], m


def test_non_finite_estimate_ends_the_run(monkeypatch):
    real = CascadeSeam.consume

    def consume(self, k, tc, om):
        x = real(self, k, tc, om)
        if k == 77:
            self.B[k, sim.COLUMNS["est_position"][0] + 1] = np.inf
        return x

    monkeypatch.setattr(CascadeSeam, "consume", consume)
    res = simulate(SHORT.with_overrides({"estimator": True}), seed=1)
    m = res.metrics
    assert m["crash_reason"] == "estimate is not finite (NaN or inf)" and m["crash_time_s"] == pytest.approx(0.77), m
    assert len(res["t"]) == 78


class _NanPlant(AnalyticPlant):
    """An analytic plant whose state turns NaN after t_bad (what a diverging integrator does)."""

    t_bad = 1.234

    @property
    def state(self):
        s = super().state
        if s.t > self.t_bad:
            s.position_W[1] = np.nan
        return s


def test_non_finite_state_is_a_crash_at_its_period():
    from qsim.params import QuadParams

    plant = _NanPlant(QuadParams(), dt=1e-3)
    m = simulate(SHORT, plant=plant).metrics
    assert m["crashed"] and "state is not finite" in m["crash_reason"], m["crash_reason"]
    assert m["crash_time_s"] == pytest.approx(1.24), m["crash_time_s"]  # the first control instant after 1.234 s


class _WarnedPlant(AnalyticPlant):
    """An analytic plant that carries MuJoCo-like warning counters and raises warning 1 (CONTACTFULL) after t_warn."""

    t_warn = 0.73

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.data = type("D", (), {})()
        self.data.warning = type("W", (), {})()
        self.data.warning.number = np.zeros(7, dtype=np.int32)
        self.data.time = 0.0

    def step(self, u, dt):
        super().step(u, dt)
        self.data.time = self.state.t
        if self.state.t > self.t_warn:
            self.data.warning.number[1] = 1


def test_a_mujoco_warning_without_reset_ends_the_run_within_its_block():
    from qsim.params import QuadParams

    res = simulate(SHORT, plant=_WarnedPlant(QuadParams(), dt=1e-3))
    m = res.metrics
    assert m["crashed"] and "MuJoCo warning mjWARN_CONTACTFULL × 1" in m["crash_reason"], m["crash_reason"]
    # raised during period 73 → seen at the first block check after it (rows 50…99): the block's last row
    assert m["crash_time_s"] == pytest.approx(0.99) and len(res["t"]) == 100, (m["crash_time_s"], len(res["t"]))


def test_mujoco_reset_is_a_crash_at_the_reset():
    """Body drag of 1e7 N s/m at a 10 ms physics step makes qacc blow up; MuJoCo resets the simulation and
    carries on from qpos0 (the vehicle reappears at the origin at rest). The run must end at that instant."""
    sc = Scenario(name="unstable", waypoints=[(0.0, 0.0, 1.0, 0.0)], duration=2.0, physics_dt=0.01,
                  param_overrides={"vehicle.Kt": [1e7, 1e7, 1e7]})
    res = simulate(sc)
    m = res.metrics
    assert m["crashed"] and "mjWARN_BADQACC" in m["crash_reason"] and "reset" in m["crash_reason"], m
    t = m["crash_time_s"]
    assert 0.0 < t < 0.5, t
    # the rows before the reset are the flight: finite, and none is the reset state (at rest at the origin)
    assert np.all(np.isfinite(res["position"][:-1])), res["position"]
    assert len(res["t"]) == int(round(t / 0.01)) + 1, (len(res["t"]), t)


def test_default_runs_pass_the_checks():
    for sc in (SHORT, SHORT.with_overrides({"estimator": True}), SHORT.with_overrides({"plant": "mujoco"})):
        m = simulate(sc, seed=2).metrics
        assert not m["crashed"] and m["crash_reason"] is None and m["sim_time_s"] == pytest.approx(2.0), m


def _out(*failed):
    return {"metrics": {f"v{i}": {"crash_reason": None, "crashed": False, "tracking_failed": f}
                        for i, f in enumerate(failed)}}


@pytest.mark.parametrize("sweep, failed, code", [
    (False, (False,), 0), (False, (True,), 1), (False, (False, True), 1),
    (True, (False, True, True), 0), (True, (True, False), 1), (True, (False, False), 0),
])
def test_exit_code_table(sweep, failed, code):
    variants = tuple((f"v{i}", {}) for i in range(len(failed))) if len(failed) > 1 else ()
    sc = Scenario(name="x", waypoints=[(0, 0, 1, 0)], duration=1.0, variants=variants, sweep_to_failure=sweep)
    assert run_exit_code(sc, _out(*failed)) == code, (sweep, failed)


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "qsim.cli", *args], capture_output=True, text=True, timeout=300,
                          cwd=cwd)


def test_tracking_failed_exits_1_and_says_so():
    r = _cli("run", "point", "--plant", "analytic", "--duration", "1", "--set", "tracking_fail_m=1e-6")
    assert r.returncode == 1, (r.returncode, r.stdout, r.stderr)
    last = r.stdout.rstrip().splitlines()[-1]
    assert last.startswith("FAIL [point]: tracking failed: max tracking error ") and "over tracking_fail_m = 1e-06 m by" \
        in last and "Traceback" not in r.stderr, r.stdout


@pytest.mark.parametrize("order, code", [(("ok", "fails"), 0), (("fails", "ok"), 1)])
def test_sweep_to_failure_exit(tmp_path, order, code):
    ov = {"ok": {}, "fails": {"tracking_fail_m": 1e-6}}
    script = tmp_path / "sweep.py"
    script.write_text(textwrap.dedent(f"""
        from qsim import Scenario
        SCENARIO = Scenario(name="sweep", waypoints=[(0, 0, 1, 0)], duration=1.0, plant="analytic",
                            sweep_to_failure=True, variants={tuple((n, ov[n]) for n in order)!r})
    """))
    r = _cli("run", str(script))
    assert r.returncode == code, (r.returncode, r.stdout, r.stderr)
    assert "sweep to failure" in r.stdout and "first variant whose tracking failed" in r.stdout, r.stdout
    # one verdict line per variant; only a later variant's failure is the expected one
    lines = r.stdout.splitlines()
    for i, name in enumerate(order):
        (line,) = [ln for ln in lines if ln.startswith((f"PASS [{name}]: ", f"FAIL [{name}]: "))]
        assert line.startswith("PASS" if name == "ok" else "FAIL"), line
        assert ("expected" in line) == (name == "fails" and i > 0), line


def test_header_names_what_flew_and_each_run_has_a_verdict_with_its_margin():
    r = _cli("run", "point", "--plant", "analytic", "--duration", "2", "--estimator", "on")
    assert r.returncode == 0, (r.returncode, r.stdout, r.stderr)
    lines = r.stdout.rstrip().splitlines()
    assert "controller backstepping (full), estimator cascade (EKF1 + EKF2)" in lines[0], lines[0]
    last = lines[-1]
    assert last.startswith("PASS [point]: max tracking error ") and " mm inside tracking_fail_m = 0.5 m" in last, last
    r = _cli("run", "controllers", "--plant", "analytic", "--duration", "1")
    head = r.stdout.splitlines()[0]
    assert "controller per variant: [full] backstepping (full), [simplified] backstepping (simplified), [se3] se3" \
        in head and "estimator off" in head, head
    assert [ln.split("]")[0] for ln in r.stdout.splitlines() if ln.startswith(("PASS", "FAIL"))] == \
        ["PASS [full", "PASS [simplified", "PASS [se3"], r.stdout


@pytest.mark.parametrize("m, fail_m, expected, want", [
    ({"position_max_m": 0.041, "tracking_failed": False, "crashed": False}, 0.5, False,
     "PASS [a]: max tracking error 41 mm, 459 mm inside tracking_fail_m = 0.5 m"),
    ({"position_max_m": 0.62, "tracking_failed": True, "crashed": False}, 0.5, False,
     "FAIL [a]: tracking failed: max tracking error 620 mm, over tracking_fail_m = 0.5 m by 120 mm"),
    ({"position_max_m": 2.5, "tracking_failed": True, "crashed": False}, 0.5, True,
     "FAIL [a]: tracking failed: max tracking error 2.5 m, over tracking_fail_m = 0.5 m by 2 m "
     "(expected: a sweep to failure measures where the loop fails)"),
    ({"position_max_m": 0.01, "tracking_failed": True, "crashed": True, "crash_time_s": 0.2,
      "crash_reason": "x"}, 0.5, False,
     "FAIL [a]: crashed at t = 0.20 s, max tracking error 10 mm until then; the crash is below"),
])
def test_verdict_line(m, fail_m, expected, want):
    from qsim.runner import verdict_line

    assert verdict_line("a", m, fail_m, expected_failure=expected) == want


@pytest.mark.parametrize("t_bad", [None, 0.995, 1.2345])
def test_covariance_ring_gives_the_series_of_a_whole_block(monkeypatch, t_bad):
    """The estimator's covariances live in a ring of COV_RING_ROWS rows reduced to σ and NEES as it fills; the
    series equal those of one block for the whole run, bit for bit, also when a crash row falls just past a
    full ring (t_bad = 0.995 s: the crash row is row 100) or inside one. The ring has 100 rows here (the shipped
    1000 is 10 s of flight; the reduction does not depend on the size), so 2.5 s of flight fill it twice and a
    half, as 25 s do with 1000."""
    from qsim.params import QuadParams

    sc = SHORT.with_overrides({"estimator": True, "duration": 2.5})

    def run(ring):
        monkeypatch.setattr("qsim.estimation.seam.COV_RING_ROWS", ring)
        plant = None
        if t_bad is not None:
            plant = _NanPlant(QuadParams(), dt=1e-3)
            plant.t_bad = t_bad
        return simulate(sc, seed=4, plant=plant)

    a, b = run(100), run(10**9)
    assert a.metrics["crash_reason"] == b.metrics["crash_reason"], (a.metrics["crash_reason"], b.metrics["crash_reason"])
    if t_bad is not None:
        assert a.metrics["crashed"] and len(a["t"]) < 250, (a.metrics["crash_reason"], len(a["t"]))
    else:
        assert len(a["t"]) > 200, len(a["t"])  # more than two full rings
    for key in a.series:
        assert np.array_equal(a[key], b[key], equal_nan=True), key
    for key in ("nees_mean_ekf1", "nees_mean_ekf2", "est_position_rms_m"):
        assert a.metrics[key] == b.metrics[key], (key, a.metrics[key], b.metrics[key])
    assert np.isfinite(a["nees_ekf2"][:90]).all() and np.isfinite(a["ekf1_std"][:90]).all()

"""Recordings read back with rerun's own loader (``rerun.chunk.RrdReader``): entity paths, sample
counts and values against the simulation's arrays; the blueprint in the file; ``rerun rrd verify``;
recordings of crashed and aborted runs; figures; and that a plain run does not touch rerun."""

import json
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

rr = pytest.importorskip("rerun")

from qsim.plant.mujoco_plant import MujocoPlant  # noqa: E402
from qsim.kinematics import R_t  # noqa: E402
from qsim.runner import load_scenario, run_scenario  # noqa: E402
from qsim.sim import simulate  # noqa: E402
from viz import layout as L  # noqa: E402
from viz.options import ViewOptions  # noqa: E402
from viz.plots import FIG_SIZE_PX  # noqa: E402
from viz.recorder import Session  # noqa: E402

RERUN_CLI = Path(sys.executable).parent / "rerun"


def read_rrd(path):
    """entity path → {"static": {component: pylist}, "t_ns": int64 array, component: arrow array (time-sorted)}."""
    out: dict[str, dict] = {}
    for ch in rr.chunk.RrdReader(path).stream():
        rb = ch.to_record_batch()
        e = out.setdefault(ch.entity_path, {"static": {}, "parts": []})
        comps = [n for n in rb.schema.names if ":" in n and not n.startswith("rerun.")]
        if ch.is_static:
            for c in comps:
                e["static"][c] = rb.column(c).to_pylist()[-1]  # the batch logged last
        elif L.TIMELINE in rb.schema.names:
            e["parts"].append(rb)
    for e in out.values():
        parts = e.pop("parts")
        if not parts:
            continue
        t = np.concatenate([p.column(L.TIMELINE).cast(pa.int64()).to_numpy() for p in parts])
        order = np.argsort(t, kind="stable")
        e["t_ns"] = t[order]
        names = {n for p in parts for n in p.schema.names if ":" in n and not n.startswith("rerun.")}
        for n in names:
            cols = [p.column(n) if n in p.schema.names else pa.nulls(p.num_rows) for p in parts]
            e[n] = pa.concat_arrays([c.cast(cols[0].type) if c.type != cols[0].type else c for c in cols]).take(
                pa.array(order))
    return out


def one(e, comp) -> list:
    """The single instance of ``comp`` in each row (components are stored as one batch per row)."""
    rows = e[comp].to_pylist()
    assert all(len(r) == 1 for r in rows), f"{comp}: expected one instance per row"
    return [r[0] for r in rows]


def scalars(e) -> np.ndarray:
    col = e["Scalars:scalars"]
    n = len(col)
    return col.flatten().to_numpy(zero_copy_only=False).reshape(n, -1)


@pytest.fixture(scope="module")
def point_run(tmp_path_factory):
    """A 3 s point run recorded with small chunks (several flushes), and what was read back."""
    sc = load_scenario("point").with_overrides({"duration": 3.0})
    path = tmp_path_factory.mktemp("rec") / "point.rrd"
    with Session(ViewOptions(record=str(path)), name="test") as session:
        res = simulate(sc, recorder=session.recorder(chunk_rows=70))
    return sc, res, path, read_rrd(path)


def test_expected_entities_exist(point_run):
    _, _, _, data = point_run
    expected = {"/" + p for p in (L.WORLD, L.AXES, L.FLOOR, L.WAYPOINTS, L.REFERENCE_PATH, L.QUADROTOR, L.ROTORS,
                                  L.EVENTS, "world/trails/truth", "world/trails/reference",
                                  "timeseries/position/x/truth", "timeseries/attitude/yaw/reference",
                                  "timeseries/rotors/speed", "timeseries/motors/voltage", "timeseries/forces/torques")}
    missing = expected - set(data)
    assert not missing, f"missing entities {sorted(missing)}"


def test_time_series_match_the_simulation(point_run):
    """Every series entity has one sample per row with finite values, at t, equal to the arrays."""
    _, res, _, data = point_run
    S = res.series
    n = len(S["t"])
    t_ns = np.rint(S["t"] * 1e9).astype(np.int64)
    checked = 0
    for s in L.SCALARS:
        expect = s.values(S, slice(0, n))
        ok = np.isfinite(expect).all(axis=1)
        key = "/" + s.path
        if not ok.any():
            assert key not in data or "Scalars:scalars" not in data[key], f"{key}: all-NaN series was logged"
            continue
        e = data[key]
        got = scalars(e)
        assert got.shape == (int(ok.sum()), len(s.cols) if s.kind != "norm" else 1), (key, got.shape, ok.sum())
        np.testing.assert_array_equal(e["t_ns"], t_ns[ok], err_msg=key)
        np.testing.assert_allclose(got, expect[ok], rtol=1e-6, atol=1e-7, err_msg=key)
        checked += 1
    assert checked >= 25, f"only {checked} series entities had data"
    # independent spot checks against the raw arrays (not through the layout table)
    np.testing.assert_allclose(scalars(data["/timeseries/position/z/truth"])[:, 0], S["position"][:, 2], rtol=1e-6)
    np.testing.assert_allclose(scalars(data["/timeseries/motors/voltage"]), S["u_volts"], rtol=1e-6)
    band = scalars(data["/timeseries/tracking_error/position_norm"])[:, 0]
    np.testing.assert_allclose(band, np.linalg.norm(S["position"] - S["ref_position"], axis=1), rtol=1e-6, atol=1e-9)


def _stock_recording(path, series, label=None, variant_index=0):
    """The per-step entities of a run written with rerun's own archetype API, one ``send_columns`` call
    per entity (and ``log`` for the styles): the oracle the recorder's record batches must equal."""
    from viz.geometry import quat_xyzw_from_rpy
    from viz.recorder import _VARIANT_COLORS

    S, root = series, L.root_of(label)
    rec = rr.RecordingStream("qsim-oracle", recording_id="oracle")
    rec.set_sinks(rr.FileSink(str(path)))
    t = S["t"]
    tc = lambda tt: rr.TimeColumn(L.TIMELINE, duration=np.rint(tt * 1e9).astype(np.int64).astype("timedelta64[ns]"))
    for s in L.SCALARS:
        v = s.values(S, slice(0, len(t)))
        ok = np.isfinite(v).all(axis=1) & np.isfinite(t)
        if not ok.any():
            continue
        names, colors = list(s.names), list(s.colors)
        if label:
            names = [f"{n} ({label})" for n in names]
            if s.path.startswith("timeseries/tracking_error/") and len(colors) == 1:
                colors = [_VARIANT_COLORS[variant_index % len(_VARIANT_COLORS)]]
        rec.log(root + s.path, rr.SeriesLines(names=names, colors=colors), static=True)
        rec.send_columns(root + s.path, indexes=[tc(t[ok])], columns=rr.Scalars.columns(scalars=v[ok]))
    pos, rpy = S["position"], S["rpy"]
    ok = np.isfinite(pos).all(axis=1) & np.isfinite(rpy).all(axis=1) & np.isfinite(t)
    rec.send_columns(root + L.QUADROTOR, indexes=[tc(t[ok])], columns=rr.Transform3D.columns(
        translation=pos[ok], quaternion=quat_xyzw_from_rpy(rpy[ok])))
    for entity, name in L.TRAILS.items():
        a = S[name]
        seg = np.stack([a[:-1], a[1:]], axis=1)
        ok = np.isfinite(seg).all(axis=(1, 2)) & np.isfinite(t[1:])
        if ok.any():
            rec.send_columns(root + entity, indexes=[tc(t[1:][ok])], columns=rr.LineStrips3D.columns(strips=seg[ok]))
    rec.flush()
    rec.disconnect()


def _content(path, entities):
    """entity → {(static, component): (archetype, component type, arrow type, values in (time, row) order)}."""
    parts: dict = {}
    for ch in rr.chunk.RrdReader(path).stream():
        if ch.entity_path not in entities:
            continue
        rb = ch.to_record_batch()
        t = rb.column(L.TIMELINE).cast(pa.int64()).to_pylist() if not ch.is_static else [None] * rb.num_rows
        for f in rb.schema:
            md = f.metadata or {}
            if md.get(b"rerun:kind") != b"data":
                continue
            key = (ch.entity_path, ch.is_static, f.name)
            desc = (md.get(b"rerun:archetype"), md.get(b"rerun:component_type"), str(f.type))
            rows = list(zip(t, rb.column(f.name).to_pylist()))
            if key in parts:
                assert parts[key][0] == desc, (key, parts[key][0], desc)
                parts[key][1].extend(rows)
            else:
                parts[key] = (desc, rows)
    return {k: (d, sorted(r, key=lambda x: -1 if x[0] is None else x[0]) if not k[1] else r[-1:])
            for k, (d, r) in parts.items()}


@pytest.mark.parametrize("label", [None, "full"])
def test_recording_equals_rerun_archetype_api(tmp_path, label):
    """The record batches the recorder sends are rerun's own archetype columns: per entity the same
    components (archetype, component type, Arrow type), times and values, exactly, as one
    ``send_columns``/``log`` call per entity gives: estimator on (entities whose rows differ: the
    innovations only at vision updates), small chunks (many flushes), and a variant's names/colours."""
    sc = load_scenario("point").with_overrides({"duration": 2.0, "estimator": True})
    ours = tmp_path / "ours.rrd"
    with Session(ViewOptions(record=str(ours)), labels=[label] if label else None) as session:
        res = simulate(sc, recorder=session.recorder(label, index=1, chunk_rows=37))
    oracle = tmp_path / "oracle.rrd"
    _stock_recording(oracle, res.series, label, variant_index=1)
    root = "/" + L.root_of(label)
    entities = {root + s.path for s in L.SCALARS} | {root + p for p in L.TRAILS} | {root + L.QUADROTOR}
    got, want = _content(ours, entities), _content(oracle, entities)
    # the static styles of the vehicle and the trails (logged in begin) are not per step: not in the oracle
    got = {k: v for k, v in got.items() if not k[1] or k[2].startswith("SeriesLines:")}
    assert sorted(got) == sorted(want)
    partial = 0
    for k in want:
        assert got[k][0] == want[k][0], (k, got[k][0], want[k][0])
        assert got[k][1] == want[k][1], k
        partial += not k[1] and 0 < len(want[k][1]) < len(res.series["t"]) - 1
    assert len(want) > 150 and partial >= 6, (len(want), partial)  # innovations, their std, NIS


def test_vehicle_transform_is_position_and_attitude(point_run):
    _, res, _, data = point_run
    S = res.series
    e = data["/" + L.QUADROTOR]
    n = len(S["t"])
    assert len(e["t_ns"]) == n, (len(e["t_ns"]), n)
    tr = np.array(one(e, "Transform3D:translation"))
    np.testing.assert_allclose(tr, S["position"], rtol=1e-6, atol=1e-7)
    q = np.array(one(e, "Transform3D:quaternion"))  # rerun: (x, y, z, w)
    for k in (0, n // 2, n - 1):
        x, y, z, w = q[k]
        R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        np.testing.assert_allclose(R, R_t(S["rpy"][k]), atol=1e-6, err_msg=f"row {k}")


def test_trail_segments_join_consecutive_samples(point_run):
    _, res, _, data = point_run
    P = res.series["position"]
    e = data["/world/trails/truth"]
    strips = one(e, "LineStrips3D:strips")
    assert len(strips) == len(P) - 1, (len(strips), len(P))
    seg = np.array(strips[10][0]), np.array(strips[10][1])
    np.testing.assert_allclose(seg[0], P[10], rtol=1e-6)
    np.testing.assert_allclose(seg[1], P[11], rtol=1e-6)


def test_static_world_has_waypoints_and_spin_coloured_rotors(point_run):
    sc, _, _, data = point_run
    wp = np.array(data["/" + L.WAYPOINTS]["static"]["Points3D:positions"])
    np.testing.assert_allclose(wp, [sc.initial_position] + [w[:3] for w in sc.waypoints])
    rot = data["/" + L.ROTORS]["static"]
    centers = np.array(rot["Cylinders3D:centers"])
    np.testing.assert_allclose(centers, [[0.23, 0, 0], [0, -0.23, 0], [-0.23, 0, 0], [0, 0.23, 0]], atol=1e-9)
    colors = rot["Cylinders3D:colors"]
    assert colors[0] == colors[2] and colors[1] == colors[3] and colors[0] != colors[1], colors


def test_events_on_the_timeline(tmp_path):
    """A 1-waypoint hop that is reached: the waypoint event is logged at the time the loop reports it."""
    sc = load_scenario("point").with_overrides({"duration": 12.0, "waypoints": [[0.0, 0.0, 0.05, 0.0]]})
    path = tmp_path / "hop.rrd"
    with Session(ViewOptions(record=str(path))) as session:
        res = simulate(sc, recorder=session.recorder())
    reached = [(t, e) for t, e in res.events if "waypoint" in e]
    assert reached, f"the hop should reach its waypoint; events {res.events}"
    e = read_rrd(path)["/" + L.EVENTS]
    texts = one(e, "TextLog:text")
    i = texts.index(reached[0][1])
    assert e["t_ns"][i] == round(reached[0][0] * 1e9), (e["t_ns"][i], reached[0][0])
    assert any(tx.startswith("end:") for tx in texts), texts


def test_no_component_is_both_static_and_temporal(point_run):
    """In rerun, static data of a component hides that component's temporal data on the same entity."""
    _, _, path, _ = point_run
    static, temporal = {}, {}
    for ch in rr.chunk.RrdReader(path).stream():
        comps = {n for n in ch.to_record_batch().schema.names if ":" in n and not n.startswith("rerun.")}
        (static if ch.is_static else temporal).setdefault(ch.entity_path, set()).update(comps)
    clash = {e: sorted(static[e] & temporal[e]) for e in static.keys() & temporal.keys() if static[e] & temporal[e]}
    assert not clash, clash


def test_blueprint_is_in_the_file(point_run):
    _, _, path, _ = point_run
    reader = rr.chunk.RrdReader(path)
    bps = reader.blueprints()
    assert len(bps) == 1 and bps[0].application_id == "qsim", bps
    origins = set()
    for ch in reader.stream(store=bps[0]):
        rb = ch.to_record_batch()
        if "ViewBlueprint:space_origin" in rb.schema.names:
            origins.update(o for row in rb.column("ViewBlueprint:space_origin").to_pylist() for o in row)
    for o in ("/world", "/timeseries/position/x", "/timeseries/motors/voltage", "/events"):
        assert o in origins, f"no view on {o}; views: {sorted(origins)}"


def test_rrd_verify_accepts_the_recording(point_run):
    _, _, path, _ = point_run
    if not RERUN_CLI.is_file():
        pytest.skip("no rerun CLI next to this Python")
    help_ = subprocess.run([str(RERUN_CLI), "rrd", "--help"], capture_output=True, text=True, timeout=60)
    if "verify" not in help_.stdout:
        pytest.skip("this rerun CLI has no `rrd verify`")
    r = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout + r.stderr


def test_crashed_run_still_yields_a_readable_recording(tmp_path):
    """Upside down at the start: the loop stops at the first sample (tilt > 90°)."""
    sc = load_scenario("point").with_overrides({"duration": 2.0, "initial_rpy": [2.0, 0.0, 0.0]})
    path = tmp_path / "crash.rrd"
    out = run_scenario(sc, quiet=True, view=ViewOptions(record=str(path)))
    m = out["metrics"]["point"]
    assert m["crashed"] and "tilt" in m["crash_reason"], m
    data = read_rrd(path)
    assert len(data["/timeseries/position/x/truth"]["t_ns"]) == 1
    assert "/timeseries/position/x/reference" not in data or "t_ns" not in data["/timeseries/position/x/reference"]
    texts = one(data["/" + L.EVENTS], "TextLog:text")
    assert any(tx.startswith("crash: tilt") for tx in texts), texts
    assert out["recording"]["file"] == str(path.resolve())


class _FailingPlant(MujocoPlant):
    """Raises on its ``at``-th step, i.e. during control sample k = at − 1, after rows 0..at − 1 are filled."""

    def __init__(self, *a, at=150, **kw):
        super().__init__(*a, **kw)
        self.calls, self.at = 0, at

    def step(self, u, dt):
        self.calls += 1
        if self.calls == self.at:
            raise RuntimeError("plant failure (test)")
        return super().step(u, dt)


@pytest.mark.parametrize("duration, at, chunk_rows", [(5.0, 150, 100), (30.0, 1750, None)])
def test_aborted_run_closes_the_recording_with_the_rows_it_had(tmp_path, duration, at, chunk_rows):
    """Sent at every flush (chunk_rows=100), and a file-only recording's default, which holds flushed
    rows back (here rows 0..1499 were flushed, none sent yet): either way all filled rows are in the file."""
    sc = load_scenario("point").with_overrides({"duration": duration})
    path = tmp_path / "abort.rrd"
    kw = {"chunk_rows": chunk_rows} if chunk_rows else {}
    with pytest.raises(RuntimeError, match="plant failure"):
        with Session(ViewOptions(record=str(path))) as session:
            simulate(sc, plant=_FailingPlant(sc.plant_params(), at=at), recorder=session.recorder(**kw))
    data = read_rrd(path)
    t = data["/timeseries/position/x/truth"]["t_ns"]
    assert len(t) == at and t[-1] == (at - 1) * 10_000_000, (len(t), t[-1])
    np.testing.assert_array_equal(np.diff(t), 10_000_000)
    assert len(data["/world/trails/truth"]["t_ns"]) == at - 1
    texts = one(data["/" + L.EVENTS], "TextLog:text")
    assert "run aborted by an exception" in texts, texts
    if RERUN_CLI.is_file():
        r = subprocess.run([str(RERUN_CLI), "rrd", "verify", str(path)], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stdout + r.stderr


def test_file_only_recording_is_sent_in_batches_with_a_short_last_one(tmp_path):
    """A file-only session's recorder is flushed every FILE_CHUNK_ROWS rows and sends batches of at
    most FILE_BATCH_ROWS rows, the last at most one flush: the file holds the same as one sent at
    every flush of 1000 rows, in fewer, larger chunks."""
    from viz.recorder import FILE_BATCH_ROWS, FILE_CHUNK_ROWS

    sc = load_scenario("point").with_overrides({"duration": 60.0, "estimator": True})
    a, b = tmp_path / "batched.rrd", tmp_path / "every_flush.rrd"
    with Session(ViewOptions(record=str(a))) as session:
        rec = session.recorder()
        assert (rec.chunk_rows, rec.batch_rows) == (FILE_CHUNK_ROWS, FILE_BATCH_ROWS)
        res = simulate(sc, recorder=rec)
    with Session(ViewOptions(record=str(b))) as session:
        rec = session.recorder(chunk_rows=1000)
        assert rec.batch_rows == 1000
        with pytest.raises(ValueError, match="batch_rows"):
            session.recorder(chunk_rows=1000, batch_rows=999)
        simulate(sc, recorder=rec)
    n = len(res.series["t"])
    sizes = [ch.num_rows for ch in rr.chunk.RrdReader(a).stream()
             if ch.entity_path == "/timeseries/position/x/truth" and not ch.is_static]
    assert sum(sizes) == n == 6000 and max(sizes) <= FILE_BATCH_ROWS and sizes[-1] <= FILE_CHUNK_ROWS, sizes
    assert len(sizes) < n // 1000, sizes
    entities = {"/" + s.path for s in L.SCALARS} | {"/" + p for p in L.TRAILS} | {"/" + L.QUADROTOR, "/" + L.EVENTS}
    got, want = _content(a, entities), _content(b, entities)
    assert sorted(got) == sorted(want)
    for k in want:
        assert got[k] == want[k], k


def test_variants_are_recorded_under_their_labels(tmp_path):
    sc = load_scenario("compare").with_overrides({"duration": 1.0})
    path = tmp_path / "cmp.rrd"
    out = run_scenario(sc, quiet=True, view=ViewOptions(record=str(path)))
    data = read_rrd(path)
    for label in ("full", "simplified"):
        e = data[f"/{label}/timeseries/position/x/truth"]
        assert len(e["t_ns"]) == 100, (label, len(e["t_ns"]))
        assert f"/{label}/world/quadrotor" in data
    assert out["recording"]["entity_roots"] == {"full": "/full/", "simplified": "/simplified/"}
    a = scalars(data["/full/timeseries/tracking_error/position_norm"])
    b = scalars(data["/simplified/timeseries/tracking_error/position_norm"])
    assert not np.allclose(a, b), "full and simplified should track differently"


def _png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    return struct.unpack(">II", head[16:24])


def test_plots_writes_the_figures(tmp_path):
    sc = load_scenario("compare").with_overrides({"duration": 2.0})
    out = run_scenario(sc, quiet=True, view=ViewOptions(plots=str(tmp_path / "figs")))
    fig = out["figures"]
    names = sorted(Path(f).name for f in fig["files"])
    assert names == sorted(["fig3_position_attitude_full.png", "fig3_position_attitude_simplified.png",
                            "fig4_motors_full.png", "fig4_motors_simplified.png", "fig5_tracking_errors.png",
                            "fig6_path3d.png"]), names
    for f in fig["files"]:
        p = Path(f)
        assert p.stat().st_size > 10_000, (p, p.stat().st_size)
        assert _png_size(p) == FIG_SIZE_PX, (p, _png_size(p))
    assert "ran on the true state" in fig["skipped"]["estimate_vs_truth_full.png"], fig["skipped"]
    assert "recording" not in out


def test_cli_record_and_summary(tmp_path):
    rrd, js = tmp_path / "path.rrd", tmp_path / "s.json"
    r = subprocess.run([sys.executable, "-m", "qsim.cli", "run", "path", "--duration", "2", "--record", str(rrd),
                        "--summary", str(js)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert f"recording written to {rrd.resolve()}" in r.stdout, r.stdout
    assert json.loads(js.read_text())["recording"]["file"] == str(rrd.resolve())
    assert len(read_rrd(rrd)["/timeseries/position/y/truth"]["t_ns"]) == 200


def test_plain_run_does_not_import_rerun():
    code = ("import sys; from qsim.runner import load_scenario, run_scenario; "
            "run_scenario(load_scenario('point').with_overrides({'duration': 0.5}), quiet=True); "
            "print('rerun' in sys.modules, 'matplotlib' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["False", "False"], r.stdout


def test_bench_record_reports_ratio_and_size():
    """Structure only: speed is judged by running `qsim bench --record`, not by a timed test."""
    from qsim.bench import bench_record, format_bench

    res = bench_record(seconds=1.0, repeats=1, scenario="point")
    assert res["plain_wall_s"] > 0 and res["recorded_wall_s"] > 0 and res["rrd_bytes"] > 10_000, res
    assert res["rrd_MB_per_simulated_minute"] == pytest.approx(res["rrd_bytes"] / 1e6 * 60.0), res
    assert "ratio recorded / plain" in format_bench({"physics": {"physics_step_s": 1e-3, "simulated_s": 1,
                                                                  "bare_mj_step_us": 1, "plant_step_us": 1,
                                                                  "plant_real_time_factor": 1,
                                                                  "plant_overhead_ratio": 1,
                                                                  "target_ratio_max": 3}, "record": res})


def test_a_controllers_declared_diagnostics_are_recorded_with_their_unit(tmp_path):
    """The SE(3) controller declares se3_attitude_error (3, "-", K_H): it is in Result.schema with its columns and
    unit, and the recording has timeseries/plugins/se3_attitude_error equal to the series, with no viz/ change."""
    sc = load_scenario("point").with_overrides({"duration": 1.0, "controller": "se3"}, variants=())
    path = tmp_path / "se3.rrd"
    with Session(ViewOptions(record=str(path)), name="test") as session:
        res = simulate(sc, recorder=session.recorder(chunk_rows=40))
    spec = res.schema["se3_attitude_error"]
    assert (spec.width, spec.frame, spec.block) == (3, "K_H", "plugin"), spec
    assert res.schema["position"].unit == "m" and res.schema["position"].block == "loop", res.schema["position"]
    e = read_rrd(path)["/timeseries/plugins/se3_attitude_error"]
    got = scalars(e)
    want = res.series["se3_attitude_error"]
    assert got.shape == want.shape and np.array_equal(got, want), (got.shape, want.shape)
    assert e["static"]["SeriesLines:names"][0] == "se3_attitude_error[0] [-, K_H]", e["static"]

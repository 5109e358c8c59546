"""Recording a run to rerun: a :class:`Session` owns the sinks, a :class:`RerunRecorder` per run logs it.

:class:`RerunRecorder` implements ``qsim.sim.Recorder``: ``begin`` logs the static world and the
vehicle, ``flush(k0, k1, events)`` sends rows [k0, k1) of the preallocated series (the time series,
the vehicle transform and the trail segments) as Arrow record batches, one per set of rows logged
(most entities log all rows), each column tagged with its entity path, archetype and component,
which rerun turns into one chunk per entity: the chunks one ``send_columns`` call per entity would
make, at a fraction of the cost. A file-only recording holds flushed rows back and sends them in
batches of up to ``FILE_BATCH_ROWS``. ``end`` logs what is left and the outcome. Entity paths are in
:mod:`viz.layout`.

A :class:`Session` opens one recording stream with any of: a file (``record``), a spawned native
viewer (``spawn``), a web viewer served on ``bind`` (``serve``), or a running viewer (``connect``), and
sends the blueprint with it. ``Session.close()`` flushes and finalises the file (footer), also after a
crash; use it as a context manager.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pyarrow as pa
import rerun as rr
from rerun.chunk import Chunk

from viz import layout as L
from viz.blueprint import build_blueprint
from viz.geometry import quat_xyzw_from_rpy, vehicle_geoms, wxyz_to_xyzw
from viz.options import DEFAULT_BIND, DEFAULT_GRPC_PORT, DEFAULT_WEB_PORT, ViewOptions

__all__ = ["RerunRecorder", "Session", "WebServer", "web_server_command", "rerun_cli", "SaturationEvents",
           "VisionDropoutEvents",
           "APPLICATION_ID"]

APPLICATION_ID = "qsim"
FLUSH_TIMEOUT_S = 30.0
CHUNK_ROWS = 1000  # rows per flush with a viewer watching: 10 s of flight at 100 Hz, sent as they come
# A file-only recording (nobody watches it live) is flushed every FILE_CHUNK_ROWS rows but sent in
# batches of up to FILE_BATCH_ROWS rows: each send costs ~20 µs per entity in rerun whatever its size,
# and the file's close waits for the encoding of the last send, so the rows are held back (they are
# in the run's arrays anyway) and sent once the next flush would overflow a batch or be the last one.
# 4096 rows is rerun's own chunk-store compaction limit (RERUN_CHUNK_MAX_ROWS): the viewer merges
# smaller chunks up to that size when it loads a file.
FILE_CHUNK_ROWS = 500
FILE_BATCH_ROWS = 4096

_VARIANT_COLORS = ((31, 119, 180), (214, 39, 40), (44, 160, 44), (148, 103, 189), (140, 86, 75))


def _ns(t: np.ndarray) -> np.ndarray:
    # rounding, not truncation: k·0.01 s · 1e9 is not always an integer in floating point
    return np.rint(np.asarray(t, dtype=float) * 1e9).astype(np.int64).astype("timedelta64[ns]")


def _time(t: np.ndarray) -> rr.TimeColumn:
    return rr.TimeColumn(L.TIMELINE, duration=_ns(t))


# Arrow columns as rerun stores them: (archetype, component, component type, Arrow type), with the
# entity path in each field's metadata, so one record batch can carry many entities (rerun's
# Chunk.from_record_batch makes one chunk per entity path).
_F32 = pa.field("item", pa.float32(), nullable=False)
_POINT3 = pa.list_(_F32, 3)
_POINT3_LIST = pa.list_(pa.field("item", _POINT3, nullable=False))  # a strip: its points
_SCALARS = ("rerun.archetypes.Scalars", "Scalars:scalars", "rerun.components.Scalar", pa.list_(pa.float64()))
_TRANSLATION = ("rerun.archetypes.Transform3D", "Transform3D:translation", "rerun.components.Translation3D",
                pa.list_(_POINT3))
_QUATERNION = ("rerun.archetypes.Transform3D", "Transform3D:quaternion", "rerun.components.RotationQuat",
               pa.list_(pa.list_(_F32, 4)))
_STRIPS = ("rerun.archetypes.LineStrips3D", "LineStrips3D:strips", "rerun.components.LineStrip3D",
           pa.list_(_POINT3_LIST))
_SERIES_NAMES = ("rerun.archetypes.SeriesLines", "SeriesLines:names", "rerun.components.Name", pa.list_(pa.utf8()))
_SERIES_COLORS = ("rerun.archetypes.SeriesLines", "SeriesLines:colors", "rerun.components.Color",
                  pa.list_(pa.uint32()))
_TIME_FIELD = pa.field(L.TIMELINE, pa.duration("ns"), nullable=False,
                       metadata={b"rerun:kind": b"index", b"rerun:index_name": L.TIMELINE.encode()})


def _field(entity: str, archetype: str, component: str, component_type: str, type_: pa.DataType) -> pa.Field:
    return pa.field(f"/{entity}:{component}", type_, metadata={
        b"rerun:kind": b"data", b"rerun:entity_path": ("/" + entity).encode(), b"rerun:archetype": archetype.encode(),
        b"rerun:component": component.encode(), b"rerun:component_type": component_type.encode()})


def _lists(values: pa.Array, k: int, type_: pa.DataType) -> pa.ListArray:
    """Rows of ``k`` consecutive items of ``values``."""
    m = len(values) // k
    return pa.ListArray.from_arrays(pa.array(np.arange(0, m * k + 1, k, dtype=np.int32)), values, type=type_)


def _vec3(a: np.ndarray) -> pa.FixedSizeListArray:
    return _fixed(a, _POINT3)


def _vec4(a: np.ndarray) -> pa.FixedSizeListArray:
    return _fixed(a, pa.list_(_F32, 4))


def _fixed(a: np.ndarray, type_: pa.DataType) -> pa.FixedSizeListArray:
    """float32 rows of ``a`` (as rerun's archetypes convert float64 input)."""
    return pa.FixedSizeListArray.from_arrays(pa.array(np.ascontiguousarray(a, dtype=np.float32).reshape(-1)), type=type_)


# ------------------------------------------------------------------------------------------------
# derived events (pure, fed chunk by chunk)


class SaturationEvents:
    """Text events from the ``saturated`` flag: one when saturation starts and one when it has been
    off for ``hold_s`` (so a flag toggling every sample gives one episode, not hundreds)."""

    def __init__(self, hold_s: float = 0.1) -> None:
        self.hold_s = hold_s
        self.on_since: float | None = None
        self.last_on: float | None = None

    def feed(self, t: np.ndarray, sat: np.ndarray) -> list[tuple[float, str, str]]:
        with np.errstate(invalid="ignore"):
            if self.on_since is None and not np.any(sat > 0.5):
                return []  # off throughout: nothing starts, nothing ends
        out = []
        for ti, s in zip(t, sat):
            if not math.isfinite(s):
                continue
            if s > 0.5:
                if self.on_since is None:
                    self.on_since = float(ti)
                    out.append((float(ti), "saturation: a motor voltage is at its limit", "WARN"))
                self.last_on = float(ti)
            elif self.on_since is not None and ti - self.last_on >= self.hold_s - 1e-9:
                out.append((float(ti), f"saturation ended after {self.last_on - self.on_since + 0.0:.2f} s", "INFO"))
                self.on_since = None
        return out


class VisionDropoutEvents:
    """Text events from ``vision_fused``: a gap between fused samples longer than ``factor`` times the
    shortest gap seen so far (the camera period, as the loop sees it) is a dropout."""

    def __init__(self, factor: float = 2.5) -> None:
        self.factor = factor
        self.last: float | None = None
        self.period: float | None = None

    def feed(self, t: np.ndarray, fused: np.ndarray) -> list[tuple[float, str, str]]:
        out = []
        with np.errstate(invalid="ignore"):
            idx = np.nonzero(fused > 0.5)[0]
        for i in idx:
            ti = float(t[i])
            if self.last is not None:
                gap = ti - self.last
                if self.period is not None and gap > self.factor * self.period:
                    missed = int(round(gap / self.period)) - 1
                    out.append((self.last + self.period,
                                f"vision dropout: {missed} frame(s) missed, {gap:.2f} s without a vision update", "WARN"))
                if gap > 0 and (self.period is None or gap < self.period):
                    self.period = gap
            self.last = ti
        return out


def _level(text: str) -> str:
    if text.startswith("crash") or text.startswith("run aborted"):
        return "ERROR"
    if "interrupted" in text or "dropout" in text or "saturat" in text or text.startswith(("fault:", "battery:")):
        return "WARN"
    return "INFO"


# ------------------------------------------------------------------------------------------------


class RerunRecorder:
    """Logs one run under ``root_of(label)`` of ``stream`` (see :mod:`viz.layout`).

    ``variant_index`` colours the run's tracking-error lines so variants overlaid in the ``compare``
    tab can be told apart. ``chunk_rows``: rows per flush (the loop calls ``flush`` that often).
    ``batch_rows``: at most this many rows per send (default ``chunk_rows``: every flush is sent
    at once); larger, the flushed rows are held back until the next flush would make the batch
    longer than ``batch_rows`` or would be the run's last, so the last send is at most one flush.
    """

    def __init__(self, stream: rr.RecordingStream, label: str | None = None, *, variant_index: int = 0,
                 chunk_rows: int = CHUNK_ROWS, batch_rows: int | None = None, model_path=None) -> None:
        if isinstance(chunk_rows, bool) or not isinstance(chunk_rows, int) or chunk_rows < 1:
            raise ValueError(f"chunk_rows: expected a positive integer, got {chunk_rows!r}")
        if batch_rows is None:
            batch_rows = chunk_rows
        if isinstance(batch_rows, bool) or not isinstance(batch_rows, int) or batch_rows < chunk_rows:
            raise ValueError(f"batch_rows: expected an integer ≥ chunk_rows ({chunk_rows}), got {batch_rows!r}")
        self.stream = stream
        self.label = label
        self.root = L.root_of(label)
        self.variant_index = variant_index
        self.chunk_rows = chunk_rows
        self.batch_rows = batch_rows
        self.model_path = model_path
        self.S: dict[str, np.ndarray] | None = None
        self.flushed = 0          # rows [0, flushed) are logged
        self.pending = 0          # rows [flushed, pending) are flushed by the loop, not sent yet
        self.n_events = 0         # events[:n_events] are logged
        self.samples: dict[str, int] = {}  # entity path → rows logged (for the summary and the tests)
        self.ended = False
        self._sat = SaturationEvents()
        self._vision = VisionDropoutEvents()

    # -- Recorder protocol -------------------------------------------------------------------------
    def set_schema(self, schema: dict) -> None:
        """The run's declared series (``qsim.schema``), given before :meth:`begin`: the series a plugin declares are
        logged under ``timeseries/plugins/NAME`` with their names and units."""
        self.schema = schema

    def begin(self, scenario, series: dict[str, np.ndarray], params) -> None:
        self.S = series
        self.scenario = scenario
        rec, p = self.stream, self.root
        rec.log(p + L.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log(p + L.AXES, rr.Arrows3D(vectors=np.eye(3) * 0.5, colors=[L.COLORS["x"], L.COLORS["y"], L.COLORS["z"]],
                                        labels=["x", "y", "z"], radii=0.008), static=True)
        start = np.asarray(scenario.initial_position, dtype=float)
        wps = np.asarray([w[:3] for w in scenario.waypoints], dtype=float)
        pts = np.vstack([start, wps])
        rec.log(p + L.FLOOR, rr.LineStrips3D(_grid(pts), colors=(170, 170, 170), radii=0.002), static=True)
        labels = ["start"] + [f"{i + 1} (Ψ {w[3]:.2f} rad)" for i, w in enumerate(scenario.waypoints)]
        rec.log(p + L.WAYPOINTS, rr.Points3D(pts, radii=0.03, colors=[(40, 40, 40)] + [(214, 39, 40)] * len(wps),
                                             labels=labels, show_labels=len(pts) <= 12), static=True)
        rec.log(p + L.REFERENCE_PATH, rr.LineStrips3D([pts], colors=(214, 39, 40), radii=0.004), static=True)
        self._log_vehicle(scenario)
        self._plan()
        for path, series_name in L.TRAILS.items():
            role = path.rsplit("/", 1)[1]
            rec.log(p + path, rr.LineStrips3D.from_fields(colors=L.COLORS[role], radii=0.006), static=True)
        # on the timeline, not static: static data of a component hides all its temporal data in rerun
        rec.send_columns(p + L.EVENTS, indexes=[_time(np.array([0.0]))], columns=rr.TextLog.columns(
            text=[f"run {self.label or scenario.name}: scenario {scenario.name}, plant {scenario.plant}, "
                  f"controller {scenario.controller}"], level=["INFO"]))

    def flush(self, k0: int, k1: int, events) -> None:
        if self.S is None or k1 <= k0:
            return
        self.pending = max(self.pending, k1)
        rows_left = len(self.S["t"]) - self.pending
        if self.pending - self.flushed + self.chunk_rows > self.batch_rows or rows_left <= self.chunk_rows:
            self._send_pending()
        self._send_events(events)

    def end(self, result) -> None:
        if self.ended:
            return
        self.ended = True
        if self.S is None:
            return
        t = self.S["t"]
        if result is None:
            # aborted by an exception: log the rows filled since the last flush too (rows fill in order)
            filled = np.nonzero(np.isfinite(t[self.pending:]))[0]
            if len(filled):
                self.pending += int(filled[-1]) + 1
        self._send_pending()
        if result is None:
            t_end = float(t[self.flushed - 1]) if self.flushed else 0.0
            self.stream.send_columns(self.root + L.EVENTS, indexes=[_time(np.array([t_end]))],
                                     columns=rr.TextLog.columns(text=["run aborted by an exception"], level=["ERROR"]))
        else:
            self._send_events(result.events)
            m = result.metrics
            text = (f"end: {m['sim_time_s']:.2f} s simulated, waypoints {m['waypoints_reached']}/{m['waypoints_total']}, "
                    f"position RMS {m['position_rms_m']:.4g} m")
            t_end = float(t[self.flushed - 1]) if self.flushed else 0.0
            self.stream.send_columns(self.root + L.EVENTS, indexes=[_time(np.array([t_end]))],
                                     columns=rr.TextLog.columns(text=[text], level=["INFO"]))

    # -- logging ---------------------------------------------------------------------------------------
    def _send_pending(self) -> None:
        if self.pending > self.flushed:
            self._send(self.flushed, self.pending)
            self.flushed = self.pending

    def _log_vehicle(self, scenario) -> None:
        path = scenario.model_path() if scenario.plant == "mujoco" else None
        geoms = vehicle_geoms(self.model_path or path)
        rec, p = self.stream, self.root
        frame = [g for g in geoms if not g.rotor]
        rotors = [g for g in geoms if g.rotor]
        boxes = [g for g in frame if g.kind == "box"]
        if boxes:
            rec.log(p + L.FRAME_GEOMS + "/boxes", rr.Boxes3D(
                half_sizes=[g.size for g in boxes], centers=[g.pos_B for g in boxes],
                quaternions=wxyz_to_xyzw([g.quat_wxyz for g in boxes]), colors=[g.rgba for g in boxes],
                fill_mode="solid", labels=[g.name for g in boxes], show_labels=False), static=True)
        cyl = [g for g in frame if g.kind == "cylinder"]
        if cyl:
            rec.log(p + L.FRAME_GEOMS + "/cylinders", rr.Cylinders3D(
                lengths=[2 * g.size[1] for g in cyl], radii=[g.size[0] for g in cyl], centers=[g.pos_B for g in cyl],
                quaternions=wxyz_to_xyzw([g.quat_wxyz for g in cyl]), colors=[g.rgba for g in cyl],
                fill_mode="solid"), static=True)
        caps = [g for g in frame if g.kind == "capsule"]
        if caps:
            # rerun's capsule runs from its translation along its local +z; MuJoCo's is centred on pos
            from qsim.kinematics import R_from_quat

            ends = [np.asarray(g.pos_B) - R_from_quat(g.quat_wxyz)[:, 2] * g.size[1] for g in caps]
            rec.log(p + L.FRAME_GEOMS + "/capsules", rr.Capsules3D(
                lengths=[2 * g.size[1] for g in caps], radii=[g.size[0] for g in caps], translations=ends,
                quaternions=wxyz_to_xyzw([g.quat_wxyz for g in caps]), colors=[g.rgba for g in caps]), static=True)
        if rotors:
            from qsim.params import SPIN

            rec.log(p + L.ROTORS, rr.Cylinders3D(
                lengths=[max(2 * g.size[1], 0.004) for g in rotors], radii=[g.size[0] for g in rotors],
                centers=[g.pos_B for g in rotors], quaternions=wxyz_to_xyzw([g.quat_wxyz for g in rotors]),
                colors=[g.rgba for g in rotors], fill_mode="solid",
                labels=[f"{g.rotor} {'CCW' if SPIN[g.rotor - 1] > 0 else 'CW'}" for g in rotors]), static=True)
        rec.log(p + L.QUADROTOR, rr.TransformAxes3D(0.15), static=True)

    def _plan(self) -> None:
        """Per-entity Arrow fields (entity path, archetype, component, type), made once per run."""
        p = self.root
        scalars = L.SCALARS + plugin_scalars(getattr(self, "schema", None), self.S)
        self._gather = L.Gather(scalars)
        self._scalar_fields = [_field(p + s.path, *_SCALARS) for s in scalars]
        self._pose_fields = (_field(p + L.QUADROTOR, *_TRANSLATION), _field(p + L.QUADROTOR, *_QUATERNION))
        self._trail_plan = [(path, name, _field(p + path, *_STRIPS)) for path, name in L.TRAILS.items()]

    def _style(self, s: L.Scalar) -> tuple[tuple[pa.Field, pa.Array], tuple[pa.Field, pa.Array]]:
        """The entity's static SeriesLines (names, colours) as two one-row columns; sent with the
        entity's first samples, so entities that never get data (the estimator's series on the
        true-state loop) have none."""
        colors, names = s.colors, s.names
        if self.label:
            names = tuple(f"{n} ({self.label})" for n in names)
            if s.path.startswith("timeseries/tracking_error/") and len(colors) == 1:
                colors = (_VARIANT_COLORS[self.variant_index % len(_VARIANT_COLORS)],)
        e = self.root + s.path
        packed = [(r << 24) | (g << 16) | (b << 8) | 0xFF for r, g, b in colors]  # rerun's Color: 0xRRGGBBAA
        return ((_field(e, *_SERIES_NAMES), pa.array([names], _SERIES_NAMES[3])),
                (_field(e, *_SERIES_COLORS), pa.array([packed], _SERIES_COLORS[3])))

    def _send(self, k0: int, k1: int) -> None:
        """Rows [k0, k1): every entity's finite samples, in one record batch per set of logged rows
        (most entities log all rows), which rerun splits into one chunk per entity."""
        S = self.S
        rows = slice(k0, k1)
        t = S["t"][rows]
        n = len(t)
        tfin = np.isfinite(t)
        t_ns = _ns(np.where(tfin, t, 0.0))  # rows with a non-finite time are not logged
        batches: dict[bytes | None, tuple[np.ndarray, list]] = {}  # rows logged → (mask, [(field, column)])
        offsets: dict[tuple[int, int], pa.Array] = {}

        def add(path: str, ok: np.ndarray, m: int, cols: list) -> None:
            key = None if m == n else ok.tobytes()
            batch = batches.get(key)
            if batch is None:
                batch = batches[key] = (ok, [])
            batch[1].extend(cols)
            self.samples[path] = self.samples.get(path, 0) + m

        # the time series, all values at once: (values, rows); an entity logs the rows where all its values are finite
        gather = self._gather
        V = gather.values(S, rows)
        ok_all = gather.finite(V) & tfin  # (entities, rows)
        counts = np.count_nonzero(ok_all, axis=1)
        styles = []
        for i in np.flatnonzero(counts):
            s, j0, k, ok, m = gather.scalars[i], gather.starts[i], int(gather.widths[i]), ok_all[i], int(counts[i])
            v = V[j0] if k == 1 else V[j0:j0 + k].T  # (rows,) or (rows, k)
            if m < n:
                v = v[ok]
            o = offsets.get((m, k))
            if o is None:
                o = offsets[(m, k)] = pa.array(np.arange(0, m * k + 1, k, dtype=np.int32))
            if s.path not in self.samples:
                styles.extend(self._style(s))
            add(s.path, ok, m, [(self._scalar_fields[i],
                                 pa.ListArray.from_arrays(o, pa.array(np.ascontiguousarray(v).reshape(-1))))])
        # vehicle pose
        pos, rpy = S["position"][rows], S["rpy"][rows]
        ok = np.isfinite(pos).all(axis=1) & np.isfinite(rpy).all(axis=1) & tfin
        m = int(np.count_nonzero(ok))
        if m:
            ft, fq = self._pose_fields
            add(L.QUADROTOR, ok, m, [(ft, _lists(_vec3(pos[ok]), 1, ft.type)),  # quaternion (x, y, z, w):
                                     (fq, _lists(_vec4(quat_xyzw_from_rpy(rpy[ok])), 1, fq.type))])
        # trails: at row k the segment from sample k − 1 to sample k (the first sample has none)
        lo = max(k0 - 1, 0)
        for path, name, fld in self._trail_plan:
            a = S[name][lo:k1]
            seg = np.stack([a[:-1], a[1:]], axis=1)  # (m, 2, 3), the segments ending at rows lo+1 … k1−1
            ok = np.isfinite(seg).all(axis=(1, 2))
            if k0 == 0:
                ok = np.concatenate([[False], ok])
                seg = np.concatenate([np.zeros((1, 2, 3)), seg])
            ok &= tfin
            m = int(np.count_nonzero(ok))
            if m:
                add(path, ok, m, [(fld, _lists(_lists(_vec3(seg[ok].reshape(-1, 3)), 2, _POINT3_LIST), 1, fld.type))])
        rec = self.stream
        if styles:
            batch = pa.RecordBatch.from_arrays([a for _, a in styles], schema=pa.schema([f for f, _ in styles]))
            rr.send_chunks(Chunk.from_record_batch(batch, index=None), recording=rec)
        for key, (ok, cols) in batches.items():
            tt = t_ns if key is None else t_ns[ok]
            batch = pa.RecordBatch.from_arrays([pa.array(tt, pa.duration("ns"))] + [a for _, a in cols],
                                               schema=pa.schema([_TIME_FIELD] + [f for f, _ in cols]))
            rr.send_chunks(Chunk.from_record_batch(batch), recording=rec)
        # derived events
        ev = self._sat.feed(t, S["saturated"][rows]) + self._vision.feed(t, S["vision_fused"][rows])
        if ev:
            ev.sort(key=lambda e: e[0])
            rec.send_columns(self.root + L.EVENTS, indexes=[_time(np.array([e[0] for e in ev]))],
                             columns=rr.TextLog.columns(text=[e[1] for e in ev], level=[e[2] for e in ev]))

    def _send_events(self, events) -> None:
        new = list(events[self.n_events:])
        if not new:
            return
        self.n_events = len(events)
        rec = self.stream
        rec.send_columns(self.root + L.EVENTS, indexes=[_time(np.array([e[0] for e in new], dtype=float))],
                         columns=rr.TextLog.columns(text=[e[1] for e in new], level=[_level(e[1]) for e in new]))


def _grid(pts: np.ndarray, spacing: float = 0.5, margin: float = 1.0) -> list[np.ndarray]:
    """Floor lines on z = 0 covering the points' x-y extent plus ``margin`` [m], every ``spacing`` [m]."""
    lo = np.floor((pts[:, :2].min(axis=0) - margin) / spacing) * spacing
    hi = np.ceil((pts[:, :2].max(axis=0) + margin) / spacing) * spacing
    xs = np.arange(lo[0], hi[0] + 1e-9, spacing)
    ys = np.arange(lo[1], hi[1] + 1e-9, spacing)
    lines = [np.array([[x, lo[1], 0.0], [x, hi[1], 0.0]]) for x in xs]
    lines += [np.array([[lo[0], y, 0.0], [hi[0], y, 0.0]]) for y in ys]
    return lines


# ------------------------------------------------------------------------------------------------
# sinks


def web_server_command(bind: str = DEFAULT_BIND, grpc_port: int = DEFAULT_GRPC_PORT,
                       web_port: int = DEFAULT_WEB_PORT, sources: tuple[str, ...] = ()) -> list[str]:
    """The ``rerun`` command that hosts the web viewer and its gRPC server, both on ``bind``, serving
    ``sources`` (.rrd files) to every viewer that connects, then whatever SDKs stream to it.

    The SDK's own ``serve_web_viewer`` listens on every interface and has no address argument, so
    ``--serve`` runs the CLI, which takes ``--bind``, and streams to it as a client.
    """
    try:
        socket.getaddrinfo(bind, None)
    except (socket.gaierror, UnicodeError):
        raise ValueError(f"--bind: expected an IP address or host name to listen on, got {bind!r}") from None
    return [rerun_cli(), *map(str, sources), "--serve-web", "--bind", bind, "--port", str(grpc_port),
            "--web-viewer-port", str(web_port)]


def rerun_cli() -> str:
    """The rerun binary that came with rerun-sdk, else the ``rerun`` beside this Python, else on PATH;
    ValueError when there is none."""
    # the binary itself, not the `rerun` console script: that wrapper runs the binary as its own child,
    # which would outlive a terminated wrapper
    try:
        import rerun_cli as package

        exe = Path(package.__file__).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
        if exe.is_file():
            return str(exe)
    except ImportError:
        pass
    beside = Path(sys.executable).parent / "rerun"  # this environment's console script before PATH's
    found = str(beside) if beside.is_file() else shutil.which("rerun")
    if found is None:
        raise ValueError("expected the rerun command line (from rerun-sdk) beside this Python or on PATH, found none")
    return found


_PRCTL = None


def die_with_parent():
    """A ``preexec_fn`` for viewer children: Linux's PR_SET_PDEATHSIG makes the kernel SIGKILL the child when
    the process that started it dies, however it dies (SIGKILL, a crash), so a killed ``qsim`` never leaves
    a rerun server or viewer behind (their own session keeps Ctrl-C in the terminal away from them). Returns
    None where prctl is not available (the child is then only stopped by ``stop``)."""
    global _PRCTL
    if _PRCTL is None:
        try:
            import ctypes

            _PRCTL = ctypes.CDLL(None, use_errno=True).prctl  # looked up before the fork, not in the child
        except (OSError, AttributeError):
            _PRCTL = False
    if not _PRCTL:
        return None
    prctl, parent = _PRCTL, os.getpid()

    def _child() -> None:
        prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG
        if os.getppid() != parent:  # the parent died between fork and prctl
            os._exit(1)

    return _child


class WebServer:
    """A ``rerun --serve-web`` child process (web viewer + gRPC server on ``bind``), ours to stop."""

    def __init__(self, bind: str = DEFAULT_BIND, grpc_port: int = DEFAULT_GRPC_PORT, web_port: int = DEFAULT_WEB_PORT,
                 timeout_s: float = 15.0, *, sources: tuple[str, ...] = (), flag: str = "--serve",
                 env: dict[str, str] | None = None) -> None:
        """``sources``: .rrd files to serve; ``flag``: the option named in errors; ``env``: extra
        environment variables for the server process."""
        self.bind, self.grpc_port, self.web_port = bind, grpc_port, web_port
        cmd = web_server_command(bind, grpc_port, web_port, sources)
        env = dict(os.environ, RERUN_ANALYTICS=os.environ.get("RERUN_ANALYTICS", "0"), **(env or {}))
        # its own process group: Ctrl-C in the terminal reaches qsim, which then stops the server (and
        # anything the server started) through the group
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL, env=env, start_new_session=True,
                                     preexec_fn=die_with_parent())
        host = "127.0.0.1" if bind in ("0.0.0.0", "::") else bind
        self.host = host
        deadline = time.monotonic() + timeout_s
        while not (_port_open(host, grpc_port) and _port_open(host, web_port)):
            if self.proc.poll() is not None:
                raise ValueError(f"{flag}: the rerun web viewer exited (code {self.proc.returncode}); "
                                 f"expected it to listen on {bind}:{grpc_port} and {bind}:{web_port} (ports in use?)")
            if time.monotonic() > deadline:
                self.stop()
                raise ValueError(f"{flag}: expected the rerun web viewer to listen on {bind}:{grpc_port} and "
                                 f"{bind}:{web_port} within {timeout_s:g} s, it did not")
            time.sleep(0.05)

    @property
    def grpc_url(self) -> str:
        return f"rerun+http://{_url_host(self.host)}:{self.grpc_port}/proxy"

    @property
    def web_url(self) -> str:
        from urllib.parse import quote

        return f"http://{_url_host(self.host)}:{self.web_port}/?url={quote(self.grpc_url, safe='')}"

    def stop(self) -> None:
        if self.proc.poll() is not None:
            return
        self._signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self._signal(signal.SIGKILL)
            self.proc.wait()

    def _signal(self, sig) -> None:
        try:
            if hasattr(os, "killpg"):
                os.killpg(self.proc.pid, sig)  # the group is the one Popen made for this process
            else:
                self.proc.send_signal(sig)
        except ProcessLookupError:
            pass


def _url_host(h: str) -> str:
    return f"[{h}]" if ":" in h else h


def _check_listening(url: str) -> None:
    from urllib.parse import urlsplit

    u = urlsplit(url)
    port = u.port or {"rerun+http": 80, "rerun+https": 443, "rerun": 443}.get(u.scheme)
    if u.hostname and port and not _port_open(u.hostname, port):
        raise ValueError(f"--connect: expected a rerun viewer listening at {url}, nothing answers on "
                         f"{u.hostname}:{port} (start one with: rerun)")


def _port_open(host: str, port: int) -> bool:
    try:
        with socket.create_connection((host, port), timeout=0.2):
            return True
    except OSError:
        return False


class Session:
    """One rerun recording stream and its sinks; :meth:`recorder` gives a recorder per run.

    ``labels``: the variants' labels (their entities go under ``/<label>/``), or None for one run.
    """

    def __init__(self, options: ViewOptions, *, name: str = "qsim", labels: list[str] | None = None) -> None:
        self.options = options
        self.labels = list(labels) if labels else None
        self.blueprint = build_blueprint(self.labels)
        self.server: WebServer | None = None
        self.stream = rr.RecordingStream(APPLICATION_ID, recording_id=uuid.uuid4())
        self.closed = False
        self.warning: str | None = None
        sinks = []
        o = options
        if o.record:
            sinks.append(rr.FileSink(str(o.record)))
        if o.spawn:
            if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
                raise ValueError("--spawn: expected a display (DISPLAY or WAYLAND_DISPLAY is not set); "
                                 "use --record FILE.rrd or --serve instead")
            self.stream.spawn(connect=False, port=o.grpc_port)
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{o.grpc_port}/proxy"))
        if o.serve:
            self.server = WebServer(o.bind, o.grpc_port, o.web_port)
            sinks.append(rr.GrpcSink(self.server.grpc_url))
        if o.connect:
            _check_listening(o.connect)
            sinks.append(rr.GrpcSink(o.connect))
        self.stream.set_sinks(*sinks, default_blueprint=self.blueprint)
        self.stream.send_recording_name(name)

    def recorder(self, label: str | None = None, index: int = 0, **kw) -> RerunRecorder:
        if self.labels and label not in self.labels:
            raise ValueError(f"label: expected one of {', '.join(self.labels)}, got {label!r}")
        o = self.options
        if "chunk_rows" not in kw and not (o.spawn or o.serve or o.connect):
            kw.update(chunk_rows=FILE_CHUNK_ROWS, batch_rows=FILE_BATCH_ROWS)  # a file only: batches
        return RerunRecorder(self.stream, label if self.labels else None, variant_index=index, **kw)

    def close(self) -> None:
        """Flush everything and finalise the file (footer); idempotent. A served web viewer keeps
        running until :meth:`stop_server`."""
        if self.closed:
            return
        self.closed = True
        try:
            # bounded: a viewer that went away must not hang the run (the file sink is flushed anyway)
            self.stream.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except RuntimeError as exc:
            self.warning = " ".join(str(exc).split())
        self.stream.disconnect()

    def stop_server(self) -> None:
        if self.server is not None:
            self.server.stop()

    def __enter__(self) -> "Session":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def plugin_scalars(schema, S) -> tuple:
    """Entities for the declared series that are not the loop's own (``qsim.schema``; block != "loop"):
    ``timeseries/plugins/NAME`` with one line per column, named with the declared unit and frame (the series lines' names)."""
    if not schema:
        return ()
    palette = (L.COLORS["x"], L.COLORS["y"], L.COLORS["z"], L.COLORS["rotor4"])
    out = []
    for name, spec in schema.items():
        if spec.block == "loop" or name not in S:
            continue
        w = int(spec.width)
        unit = ", ".join(u for u in (spec.unit, spec.frame) if u)
        tag = f" [{unit}]" if unit else ""
        names = tuple(f"{name}[{i}]{tag}" for i in range(w)) if w > 1 else (f"{name}{tag}",)
        colors = tuple(palette[i % len(palette)] for i in range(w))
        out.append(L.scalar(f"timeseries/plugins/{name}", name, range(w), names, colors, unit))
    return tuple(out)

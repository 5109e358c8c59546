"""Entity layout of a qsim recording: which simulation series goes to which rerun entity.

One run is one subtree. Without variants its root is ``/``; with variants (``compare``: full vs
simplified) each variant is recorded under ``/<label>/`` in the same recording, so the viewer can
overlay them. Paths below are relative to that root.

    world                                   static  ViewCoordinates RIGHT_HAND_Z_UP (K_E, z up)
    world/axes                              static  Arrows3D x (red), y (green), z (blue), 0.5 m
    world/floor                             static  LineStrips3D grid on z = 0, 0.5 m spacing
    world/waypoints                         static  Points3D: the start pose and the waypoints, labelled
    world/reference_path                    static  LineStrips3D start → waypoint 1 → … (the legs flown)
    world/quadrotor                         per step Transform3D: ζ (position) and R_t(η) (attitude)
    world/quadrotor/frame                   static  Boxes3D / Cylinders3D / Capsules3D: the MJCF frame geoms
    world/quadrotor/rotors                  static  Cylinders3D: the rotor discs, coloured by spin direction
    world/trails/{truth,reference,estimate} per step LineStrips3D: one segment per step, from the previous
                                                     sample to this one (the 3-D view shows all segments
                                                     up to the time cursor, which draws the trail)
    timeseries/...                          per step Scalars (one chunk per entity per send, viz.recorder):
        position/{x,y,z}/{truth,reference,target,estimate,estimate_plus_3sigma,estimate_minus_3sigma}  [m]
        velocity/{x,y,z}/{truth,reference,estimate}  [m/s]       reference_acceleration  [m/s²]
        attitude/{roll,pitch,yaw}/{truth,reference,estimate,estimate_±3sigma} (+ yaw/target)  [rad]
        tracking_error/{position,position_norm,yaw}  [m, m, rad]    body_rates  [rad/s]
        rotors/{speed,speed_desired}  [rad/s]    motors/voltage  [V]    forces/{lift,torques}  [N, N m]
        estimator/innovation/{ekf1,ekf2}  [rad, m]    estimator/nis/{ekf1,ekf2}
        biases/{gyro,accel}/{x,y,z}/{truth,estimate,estimate_±3sigma}  [rad/s, m/s²]
        flags/{saturated,vision_fused}
    events                                  TextLog: waypoint reached, saturation, vision dropout, crash

Time is the duration timeline ``sim_time`` (the series ``t``, in s). Samples whose values are not
finite (the estimator series before the EKF runs, innovations between vision updates, the reference
on the last row of a crashed run) are not logged, so a plotted line has gaps rather than NaNs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["TIMELINE", "WORLD", "QUADROTOR", "FRAME_GEOMS", "ROTORS", "AXES", "FLOOR", "WAYPOINTS",
           "REFERENCE_PATH", "TRAILS", "EVENTS", "SCALARS", "Scalar", "scalar", "root_of", "COLORS", "Gather"]

TIMELINE = "sim_time"

WORLD = "world"
AXES = "world/axes"
FLOOR = "world/floor"
WAYPOINTS = "world/waypoints"
REFERENCE_PATH = "world/reference_path"
QUADROTOR = "world/quadrotor"
FRAME_GEOMS = "world/quadrotor/frame"
ROTORS = "world/quadrotor/rotors"
# trail entity: the (n, 3) series it draws
TRAILS = {
    "world/trails/truth": "position",
    "world/trails/reference": "ref_position",
    "world/trails/estimate": "est_position",
}
EVENTS = "events"

# one colour per role, so truth/reference/estimate read the same in every panel and in the 3-D view
COLORS = {
    "truth": (31, 119, 180),
    "reference": (110, 110, 110),
    "estimate": (255, 127, 14),
    "band": (255, 187, 120),
    "x": (214, 39, 40),
    "y": (44, 160, 44),
    "z": (31, 119, 180),
    "rotor1": (31, 119, 180),
    "rotor2": (255, 127, 14),
    "rotor3": (44, 160, 44),
    "rotor4": (214, 39, 40),
}


def root_of(label: str | None) -> str:
    """Entity-path prefix of a run: ``""`` for a single run, ``"<label>/"`` for a variant."""
    if not label:
        return ""
    return label.strip("/") + "/"


@dataclass(frozen=True)
class Scalar:
    """One time-series entity: ``values(S, rows)`` → (len(rows), k) float array from the series dict.

    ``kind``: ``"col"`` (columns ``cols`` of ``series``), ``"band"`` (``series[cols] + sign·3·std[std_cols]``),
    ``"diff"`` (``series[cols] − minus[minus_cols]``), ``"norm"`` (‖``series[cols] − minus[minus_cols]``‖).
    """

    path: str
    series: str
    cols: tuple[int, ...]
    names: tuple[str, ...]
    colors: tuple[tuple[int, int, int], ...]
    unit: str
    kind: str = "col"
    other: str = ""  # the std series of a band, or the subtrahend of a diff/norm
    other_cols: tuple[int, ...] = ()
    sign: float = 0.0

    @property
    def sources(self) -> tuple[str, ...]:
        return (self.series, self.other) if self.other else (self.series,)

    def values(self, S: dict[str, np.ndarray], rows: slice) -> np.ndarray:
        a = _cols(S[self.series][rows], self.cols)
        if self.kind == "col":
            return a
        b = _cols(S[self.other][rows], self.other_cols)
        if self.kind == "band":
            return a + self.sign * 3.0 * b
        if self.kind == "diff":
            return a - b
        if self.kind == "norm":
            return np.sqrt(np.sum((a - b) ** 2, axis=1, keepdims=True))
        raise ValueError(f"Scalar.kind: expected col, band, diff or norm, got {self.kind!r}")


def _cols(a: np.ndarray, cols: tuple[int, ...]) -> np.ndarray:
    if a.ndim == 1:
        return a[:, None]
    return a[:, list(cols)]


def scalar(path, series, cols, names, colors, unit, **kw) -> Scalar:
    return Scalar(path, series, tuple(cols), tuple(names), tuple(tuple(c) for c in colors), unit, **kw)


def _triplet(group: str, labels: tuple[str, str, str], unit: str, truth: str, ref, est: str | None,
             std: tuple[str, int] | None) -> list[Scalar]:
    """``timeseries/<group>/<axis>/{truth,reference,estimate,estimate_plus_3sigma,estimate_minus_3sigma}``.
    ``ref``: a series name, or per axis (series, column) pairs, or None."""
    out = []
    for i, ax in enumerate(labels):
        base = f"timeseries/{group}/{ax}"
        out.append(scalar(f"{base}/truth", truth, (i,), ("truth",), (COLORS["truth"],), unit))
        if ref is not None:
            rs, rc = (ref, i) if isinstance(ref, str) else ref[i]
            out.append(scalar(f"{base}/reference", rs, (rc,), ("reference",), (COLORS["reference"],), unit))
        if est is not None:
            out.append(scalar(f"{base}/estimate", est, (i,), ("estimate",), (COLORS["estimate"],), unit))
            if std is not None:
                for sign, word in ((+1.0, "plus"), (-1.0, "minus")):
                    out.append(scalar(f"{base}/estimate_{word}_3sigma", est, (i,), (f"estimate {'+' if sign > 0 else '−'} 3σ",),
                                      (COLORS["band"],), unit, kind="band", other=std[0],
                                      other_cols=(std[1] + i,), sign=sign))
    return out


XYZ = ("x", "y", "z")
RPY = ("roll", "pitch", "yaw")
_AX = (COLORS["x"], COLORS["y"], COLORS["z"])
_ROT = (COLORS["rotor1"], COLORS["rotor2"], COLORS["rotor3"], COLORS["rotor4"])


def _scalars() -> tuple[Scalar, ...]:
    s: list[Scalar] = []
    # position ζ vs ζ_d (reference filter output) vs ζ̂ ± 3σ (EKF2 position std: ekf2_std[6:9])
    s += _triplet("position", XYZ, "m", "position", "ref_position", "est_position", ("ekf2_std", 6))
    # velocity in K_E; EKF2's velocity std is in K_H, so no band here
    s += _triplet("velocity", XYZ, "m/s", "velocity", "ref_velocity", "est_velocity", None)
    # attitude η vs (Φ_d, Θ_d) from the position loop and Ψ_d, vs η̂ ± 3σ (EKF1 attitude std: ekf1_std[0:3])
    s += _triplet("attitude", RPY, "rad", "rpy", (("rpy_d", 0), ("rpy_d", 1), ("ref_yaw", 0)), "est_rpy",
                  ("ekf1_std", 0))
    # the waypoint the tracker aims at (eq. (62)-(63)): a step signal, before the reference filter
    s += [scalar(f"timeseries/position/{a}/target", "target", (i,), ("waypoint target",), (COLORS["x"],), "m")
          for i, a in enumerate(XYZ)]
    s.append(scalar("timeseries/attitude/yaw/target", "target", (3,), ("waypoint target",), (COLORS["x"],), "rad"))
    s += [
        scalar("timeseries/reference_acceleration", "ref_acceleration", (0, 1, 2), ("ẍ_d", "ÿ_d", "z̈_d"), _AX, "m/s²"),
        scalar("timeseries/tracking_error/position", "position", (0, 1, 2), ("x", "y", "z"), _AX, "m",
               kind="diff", other="ref_position", other_cols=(0, 1, 2)),
        scalar("timeseries/tracking_error/position_norm", "position", (0, 1, 2), ("‖ζ − ζ_d‖",), (COLORS["truth"],),
               "m", kind="norm", other="ref_position", other_cols=(0, 1, 2)),
        scalar("timeseries/tracking_error/yaw", "rpy", (2,), ("Ψ − Ψ_d",), (COLORS["truth"],), "rad",
               kind="diff", other="ref_yaw", other_cols=(0,)),
        scalar("timeseries/body_rates", "omega_B", (0, 1, 2), ("p", "q", "r"), _AX, "rad/s"),
        scalar("timeseries/rotors/speed", "rotor_speeds", (0, 1, 2, 3), ("Ω1", "Ω2", "Ω3", "Ω4"), _ROT, "rad/s"),
        scalar("timeseries/rotors/speed_desired", "omega_d", (0, 1, 2, 3), ("Ω1,d", "Ω2,d", "Ω3,d", "Ω4,d"), _ROT,
               "rad/s"),
        scalar("timeseries/motors/voltage", "u_volts", (0, 1, 2, 3), ("u1", "u2", "u3", "u4"), _ROT, "V"),
        scalar("timeseries/forces/lift", "lift", (0,), ("f",), (COLORS["truth"],), "N"),
        scalar("timeseries/forces/torques", "torques", (0, 1, 2), ("τ_Φ", "τ_Θ", "τ_Ψ"), _AX, "N m"),
        scalar("timeseries/estimator/innovation/ekf1", "ekf1_innovation", (0, 1, 2), RPY, _AX, "rad"),
        scalar("timeseries/estimator/innovation/ekf2", "ekf2_innovation", (0, 1, 2), XYZ, _AX, "m"),
        scalar("timeseries/estimator/innovation_std/ekf1", "ekf1_innovation_std", (0, 1, 2), RPY, _AX, "rad"),
        scalar("timeseries/estimator/innovation_std/ekf2", "ekf2_innovation_std", (0, 1, 2), XYZ, _AX, "m"),
        scalar("timeseries/estimator/nis/ekf1", "ekf1_nis", (0,), ("NIS EKF1",), (COLORS["x"],), ""),
        scalar("timeseries/estimator/nis/ekf2", "ekf2_nis", (0,), ("NIS EKF2",), (COLORS["z"],), ""),
        scalar("timeseries/estimator/nees/ekf1", "nees_ekf1", (0,), ("NEES EKF1",), (COLORS["x"],), ""),
        scalar("timeseries/estimator/nees/ekf2", "nees_ekf2", (0,), ("NEES EKF2",), (COLORS["z"],), ""),
    ]
    # each 3-state block: its NEES (3 when consistent) and the diagonal of its covariance block (variances)
    for block, unit, color in (("attitude", "rad²", "x"), ("gyro_bias", "rad²/s²", "y"), ("velocity", "m²/s²", "z"),
                               ("accel_bias", "m²/s⁴", "x"), ("position", "m²", "y")):
        s += [scalar(f"timeseries/estimator/nees_block/{block}", f"nees_{block}", (0,), (f"NEES {block}",),
                     (COLORS[color],), ""),
              scalar(f"timeseries/estimator/variance/{block}", f"cov_{block}", (0, 4, 8), ("σ²₁", "σ²₂", "σ²₃"), _AX,
                     unit)]
    # biases: true (from the IMU model) vs estimated ± 3σ (EKF1 gyro bias std ekf1_std[3:6], EKF2 accel bias ekf2_std[3:6])
    s += _triplet("biases/gyro", XYZ, "rad/s", "gyro_bias", None, "est_gyro_bias", ("ekf1_std", 3))
    s += _triplet("biases/accel", XYZ, "m/s²", "accel_bias", None, "est_accel_bias", ("ekf2_std", 3))
    s += [
        scalar("timeseries/flags/saturated", "saturated", (0,), ("voltage saturated",), (COLORS["x"],), ""),
        scalar("timeseries/flags/vision_fused", "vision_fused", (0,), ("vision fused",), (COLORS["z"],), ""),
        # aerodynamics beyond eq. (10) (qsim.plant.aero; no samples when every option is off)
        scalar("timeseries/aero/wind", "wind", (0, 1, 2), ("w_x", "w_y", "w_z"), _AX, "m/s"),
        scalar("timeseries/aero/airspeed", "airspeed", (0,), ("‖ζ̇ − w‖",), (COLORS["truth"],), "m/s"),
        scalar("timeseries/aero/drag_force", "drag_force", (0, 1, 2), ("F_x", "F_y", "F_z"), _AX, "N"),
        scalar("timeseries/aero/thrust_change", "thrust_change", (0,), ("Σ ΔT_i",), (COLORS["truth"],), "N"),
    ]
    return tuple(s)


SCALARS: tuple[Scalar, ...] = _scalars()


class Gather:
    """The values of many :class:`Scalar` entities for a row range in one (K, n) array, entity ``i``'s
    ``widths[i]`` values in rows ``starts[i]:starts[i] + widths[i]`` (one row of the array per value, so
    a one-value entity's samples are contiguous).

    One numpy operation per (kind, series, other series) rather than per entity, and bit for bit each
    ``Scalar.values`` (the same operations on the same numbers); ``norm`` entities are computed by
    ``Scalar.values`` itself.
    """

    def __init__(self, scalars: tuple[Scalar, ...] | list[Scalar]) -> None:
        self.scalars = tuple(scalars)
        self.widths = np.array([1 if s.kind == "norm" else len(s.cols) for s in self.scalars], dtype=np.intp)
        self.starts = np.concatenate([[0], np.cumsum(self.widths)[:-1]]).astype(np.intp)
        self.size = int(self.widths.sum())
        self._wide = np.flatnonzero(self.widths > 1)
        groups: dict[tuple, list] = {}
        self._norms: list[tuple[int, Scalar]] = []
        for s, j0 in zip(self.scalars, self.starts):
            if s.kind == "norm":
                self._norms.append((int(j0), s))
                continue
            if s.kind not in ("col", "band", "diff"):
                raise ValueError(f"Scalar.kind: expected col, band, diff or norm, got {s.kind!r}")
            g = groups.setdefault((s.kind, s.series, s.other), [[], [], [], []])  # dest, cols, other cols, coef
            g[0] += range(j0, j0 + len(s.cols))
            g[1] += s.cols
            g[2] += s.other_cols if s.kind != "col" else ()
            g[3] += [s.sign * 3.0] * len(s.cols)  # the band's factor, as Scalar.values forms it
        self._ops = [(kind, series, other, np.array(d, dtype=np.intp), np.array(c, dtype=np.intp),
                      np.array(oc, dtype=np.intp), np.array(f, dtype=float)[:, None])
                     for (kind, series, other), (d, c, oc, f) in groups.items()]

    def values(self, S: dict[str, np.ndarray], rows: slice) -> np.ndarray:
        """(size, n) float64: row ``starts[i] + c`` is value ``c`` of entity ``i`` on ``rows``."""
        n = len(S["t"][rows])
        out = np.empty((self.size, n))
        for kind, series, other, dest, cols, other_cols, factor in self._ops:
            a = _rows_first(S[series][rows], cols)
            if kind == "col":
                out[dest] = a
            else:
                b = _rows_first(S[other][rows], other_cols)
                out[dest] = a + factor * b if kind == "band" else a - b
        for j0, s in self._norms:
            out[j0] = s.values(S, rows)[:, 0]
        return out

    def finite(self, V: np.ndarray) -> np.ndarray:
        """(entities, n) bool: all of entity ``i``'s values finite, from ``values``' array ``V``."""
        F = np.isfinite(V)
        ok = F[self.starts]
        for i in self._wide:
            j0 = self.starts[i]
            ok[i] &= F[j0 + 1:j0 + self.widths[i]].all(axis=0)
        return ok


def _rows_first(a: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Columns ``cols`` of ``a`` as rows (a 1-D series is its own single column, as in ``_cols``)."""
    if a.ndim == 1:
        return np.broadcast_to(a, (len(cols), len(a)))
    return a.T[cols]

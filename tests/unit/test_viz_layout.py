"""viz pure parts: the layout table against SERIES, derived values, quaternions, vehicle geometry, and
the events derived from the saturation and vision flags."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from qsim.params import SPIN, QuadParams
from qsim.kinematics import R_t
from qsim.sim import SERIES
from viz import layout as L
from viz.geometry import quat_xyzw_from_rpy, vehicle_geoms, wxyz_to_xyzw


def test_every_scalar_entity_names_real_series_and_columns():
    for s in L.SCALARS:
        for name, cols in ((s.series, s.cols), (s.other, s.other_cols)):
            if not name:
                continue
            assert name in SERIES, f"{s.path}: unknown series {name!r}"
            assert all(0 <= c < SERIES[name] for c in cols), f"{s.path}: columns {cols} of {name} ({SERIES[name]})"
        width = 1 if s.kind == "norm" else len(s.cols)
        assert len(s.names) == width == len(s.colors), (s.path, s.names, s.colors)


def test_entity_paths_are_unique_and_not_nested_in_each_other():
    paths = [s.path for s in L.SCALARS] + list(L.TRAILS) + [L.QUADROTOR, L.EVENTS]
    assert len(paths) == len(set(paths)), "duplicate entity paths"
    scalar_paths = [s.path for s in L.SCALARS]
    for a in scalar_paths:
        assert not any(b.startswith(a + "/") for b in scalar_paths), f"{a} has a series entity below it"


def test_every_measured_series_is_logged():
    logged = {s.series for s in L.SCALARS} | {s.other for s in L.SCALARS} | set(L.TRAILS.values())
    unlogged = set(SERIES) - logged - {"t"}  # t is the timeline
    assert not unlogged, f"series without an entity: {sorted(unlogged)}"


def _series(n=4):
    S = {k: np.full((n, c), np.nan) if c > 1 else np.full(n, np.nan) for k, c in SERIES.items()}
    return S


def test_band_is_estimate_plus_minus_three_sigma():
    S = _series()
    S["est_position"][:] = [1.0, 2.0, 3.0]
    S["ekf2_std"][:] = np.arange(9) * 0.01  # position std is columns 6..8: 0.06, 0.07, 0.08
    by_path = {s.path: s for s in L.SCALARS}
    up = by_path["timeseries/position/z/estimate_plus_3sigma"].values(S, slice(0, 4))
    lo = by_path["timeseries/position/z/estimate_minus_3sigma"].values(S, slice(0, 4))
    np.testing.assert_allclose(up[:, 0], 3.0 + 3 * 0.08)
    np.testing.assert_allclose(lo[:, 0], 3.0 - 3 * 0.08)
    S["est_rpy"][:] = [0.1, 0.2, 0.3]
    S["ekf1_std"][:] = [0.01, 0.02, 0.03, 9.0, 9.0, 9.0]  # attitude std is columns 0..2
    att = by_path["timeseries/attitude/pitch/estimate_plus_3sigma"].values(S, slice(0, 4))
    np.testing.assert_allclose(att[:, 0], 0.2 + 0.06)


def test_tracking_error_and_its_norm():
    S = _series(2)
    S["position"][:] = [[1.0, 2.0, 2.0], [0.0, 0.0, 0.0]]
    S["ref_position"][:] = [[0.0, 0.0, 0.0], [0.0, 3.0, 4.0]]
    by_path = {s.path: s for s in L.SCALARS}
    np.testing.assert_allclose(by_path["timeseries/tracking_error/position_norm"].values(S, slice(0, 2))[:, 0],
                               [3.0, 5.0])
    np.testing.assert_allclose(by_path["timeseries/tracking_error/position"].values(S, slice(1, 2)),
                               [[0.0, -3.0, -4.0]])


def _random_series(n, seed):
    rng = np.random.default_rng(seed)
    S = {}
    for k, c in SERIES.items():
        a = rng.standard_normal((n, c)) * 10.0 ** rng.integers(-3, 4, size=(n, c))
        a[rng.random((n, c)) < 0.1] = np.nan
        a[rng.random((n, c)) < 0.02] = np.inf
        a[rng.random((n, c)) < 0.02] = -0.0
        S[k] = a[:, 0] if c == 1 else a
    return S


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gather_is_each_entitys_values_bit_for_bit(seed):
    """Gather computes all entities' values per (kind, series); each entity's rows must be exactly its
    Scalar.values (NaN, inf and signed zeros included), in the table's order and widths."""
    S = _random_series(57, seed)
    g = L.Gather(L.SCALARS)
    for rows in (slice(0, 57), slice(13, 40), slice(56, 57)):
        V = g.values(S, rows)
        assert V.shape == (sum(1 if s.kind == "norm" else len(s.cols) for s in L.SCALARS), rows.stop - rows.start)
        for s, j0, k in zip(g.scalars, g.starts, g.widths):
            want = s.values(S, rows)
            got = V[j0:j0 + k].T
            assert got.shape == want.shape, s.path
            assert got.tobytes() == np.ascontiguousarray(want).tobytes(), s.path
        ok = g.finite(V)
        for i, s in enumerate(g.scalars):
            np.testing.assert_array_equal(ok[i], np.isfinite(s.values(S, rows)).all(axis=1), err_msg=s.path)
        assert 0 < ok.sum() < ok.size


def test_gather_widths_and_starts_tile_the_array():
    g = L.Gather(L.SCALARS)
    assert list(g.widths) == [1 if s.kind == "norm" else len(s.cols) for s in L.SCALARS]
    assert g.starts[0] == 0 and all(g.starts[1:] == g.starts[:-1] + g.widths[:-1])
    assert g.size == g.starts[-1] + g.widths[-1]
    with pytest.raises(ValueError, match="kind"):
        L.Gather([L.scalar("x", "t", (0,), ("x",), ((0, 0, 0),), "", kind="sum")])


def test_root_of_labels():
    assert L.root_of(None) == "" and L.root_of("") == ""
    assert L.root_of("full") == "full/"


angles = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(angles, st.floats(min_value=-1.5, max_value=1.5), angles)
def test_quaternion_rotates_like_R_t(phi, theta, psi):
    x, y, z, w = quat_xyzw_from_rpy(np.array([[phi, theta, psi]]))[0]
    assert math.isclose(x * x + y * y + z * z + w * w, 1.0, rel_tol=1e-12)
    R = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    np.testing.assert_allclose(R, R_t((phi, theta, psi)), atol=1e-12)


def test_yaw_quarter_turn_in_rerun_order():
    # 90° about z: (x, y, z, w) = (0, 0, sin 45°, cos 45°)
    np.testing.assert_allclose(quat_xyzw_from_rpy(np.array([[0.0, 0.0, math.pi / 2]]))[0],
                               [0, 0, math.sqrt(0.5), math.sqrt(0.5)], atol=1e-15)
    np.testing.assert_array_equal(wxyz_to_xyzw([1.0, 2.0, 3.0, 4.0]), [2.0, 3.0, 4.0, 1.0])


def test_vehicle_geometry_follows_the_conventions():
    """README: rotor 1 front (+l, 0, 0), 2 right (0, −l, 0), 3 rear, 4 left; 1 and 3 CCW, 2 and 4 CW."""
    l = QuadParams().vehicle.l
    geoms = vehicle_geoms()
    rotors = sorted((g for g in geoms if g.rotor), key=lambda g: g.rotor)
    assert [g.rotor for g in rotors] == [1, 2, 3, 4]
    np.testing.assert_allclose([g.pos_B for g in rotors], [[l, 0, 0], [0, -l, 0], [-l, 0, 0], [0, l, 0]], atol=1e-12)
    assert all(g.kind == "cylinder" for g in rotors)
    by_spin = {}
    for g in rotors:
        by_spin.setdefault(SPIN[g.rotor - 1], set()).add(g.rgba)
    assert len(by_spin[1]) == 1 and len(by_spin[-1]) == 1 and by_spin[1] != by_spin[-1], by_spin
    arms = [g for g in geoms if not g.rotor and g.kind == "box"]
    assert max(max(g.size[:2]) for g in arms) == pytest.approx(l), [g.size for g in arms]


def test_saturation_events_debounced():
    from viz.recorder import SaturationEvents

    t = np.arange(40) * 0.01
    sat = np.zeros(40)
    sat[5:8] = 1
    sat[9] = 1          # a one-sample gap: the same episode
    sat[30:] = 1        # a second episode, still on at the end
    ev = SaturationEvents(hold_s=0.1)
    out = ev.feed(t[:20], sat[:20]) + ev.feed(t[20:], sat[20:])
    starts = [e for e in out if e[1].startswith("saturation:")]
    ends = [e for e in out if e[1].startswith("saturation ended")]
    assert [round(e[0], 2) for e in starts] == [0.05, 0.30], out
    assert [round(e[0], 2) for e in ends] == [0.19], out  # 0.1 s after the last saturated sample (0.09)
    assert "0.04 s" in ends[0][1], ends


class _SaturationReference:
    """SaturationEvents' rule sample by sample (no shortcut for chunks that are off throughout)."""

    def __init__(self, hold_s=0.1):
        self.hold_s, self.on_since, self.last_on = hold_s, None, None

    def feed(self, t, sat):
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


@settings(max_examples=80, deadline=None)
@given(st.lists(st.sampled_from([0.0, 1.0, float("nan")]), min_size=1, max_size=120),
       st.lists(st.integers(min_value=1, max_value=40), min_size=1, max_size=10))
def test_saturation_events_equal_the_sample_by_sample_rule(flags, cuts):
    from viz.recorder import SaturationEvents

    sat = np.array(flags)
    t = np.arange(len(sat)) * 0.01
    ev, ref = SaturationEvents(), _SaturationReference()
    out, want, k = [], [], 0
    for c in cuts * 20:
        if k >= len(t):
            break
        out += ev.feed(t[k:k + c], sat[k:k + c])
        want += ref.feed(t[k:k + c], sat[k:k + c])
        k += c
    assert out == want


def test_vision_dropout_events():
    from viz.recorder import VisionDropoutEvents

    t = np.arange(100) * 0.01
    fused = np.zeros(100)
    fused[0:40:4] = 1    # 25 Hz: every 4th control sample ... up to 0.36 s
    fused[60:100:4] = 1  # resumes at 0.60 s: 0.24 s gap, 5 frames missed
    ev = VisionDropoutEvents()
    out = ev.feed(t[:50], fused[:50]) + ev.feed(t[50:], fused[50:])
    assert len(out) == 1, out
    assert out[0][0] == pytest.approx(0.40) and "5 frame(s) missed" in out[0][1], out
    assert VisionDropoutEvents().feed(t, np.full(100, np.nan)) == []

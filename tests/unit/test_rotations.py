"""Rotation conventions: Z-Y-X angles, quaternion order (w, x, y, z), R_r and its corrected inverse."""

import math
import re
from pathlib import Path

import mujoco
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from qsim.kinematics import (R_from_quat, R_r, R_r_dot, R_r_inv, R_t, R_t_batch, quat_from_rpy, rpy_from_quat,
                             rpy_from_R, wrap, wrap_angle)

angles = st.tuples(
    st.floats(-math.pi + 1e-6, math.pi - 1e-6),
    st.floats(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3),
    st.floats(-math.pi + 1e-6, math.pi - 1e-6),
)


def _Rx(a):
    return np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])


def _Ry(a):
    return np.array([[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]])


def _Rz(a):
    return np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])


@given(angles)
def test_R_t_is_Rz_Ry_Rx(rpy):
    np.testing.assert_allclose(R_t(rpy), _Rz(rpy[2]) @ _Ry(rpy[1]) @ _Rx(rpy[0]), atol=1e-12)


@given(angles)
def test_quaternion_is_w_x_y_z_as_mujoco(rpy):
    q = quat_from_rpy(rpy)
    assert abs(np.linalg.norm(q) - 1.0) < 1e-12
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, q)  # MuJoCo reads (w, x, y, z)
    np.testing.assert_allclose(mat.reshape(3, 3), R_t(rpy), atol=1e-12)
    np.testing.assert_allclose(R_from_quat(q), R_t(rpy), atol=1e-12)


@given(angles)
def test_rpy_quat_round_trip(rpy):
    back = rpy_from_quat(quat_from_rpy(rpy))
    np.testing.assert_allclose(R_t(back), R_t(rpy), atol=1e-9)
    if abs(rpy[1]) < math.pi / 2 - 1e-2:  # away from the gimbal singularity the angles themselves come back
        np.testing.assert_allclose(back, rpy, atol=1e-8)
    np.testing.assert_allclose(rpy_from_R(R_t(rpy)), back, atol=1e-9)


@given(angles)
def test_R_r_inverse_corrected(rpy):
    np.testing.assert_allclose(R_r_inv(rpy) @ R_r(rpy), np.eye(3), atol=1e-9)
    printed = R_r_inv(rpy).copy()
    printed[0, 2] = math.sin(rpy[0]) * math.tan(rpy[1])  # eq. (4) as printed (erratum E1)
    if abs(math.sin(rpy[0]) - math.cos(rpy[0])) * abs(math.tan(rpy[1])) > 1e-3:
        assert not np.allclose(printed @ R_r(rpy), np.eye(3), atol=1e-6)


@settings(max_examples=50)
@given(angles, st.tuples(*[st.floats(-3, 3)] * 3))
def test_R_r_dot_is_time_derivative(rpy, rates):
    h = 1e-6
    a = np.array(rpy)
    r = np.array(rates)
    num = (R_r(a + h * r) - R_r(a - h * r)) / (2 * h)
    np.testing.assert_allclose(R_r_dot(a, r), num, atol=1e-6)


def test_body_rates_from_euler_rates_numerically():
    """ω = R_r η̇ (eq. (2)): the skew part of R_tᵀ Ṙ_t equals [ω×]."""
    rpy = np.array([0.3, -0.4, 1.2])
    deta = np.array([0.5, -0.2, 0.7])
    h = 1e-6
    Rdot = (R_t(rpy + h * deta) - R_t(rpy - h * deta)) / (2 * h)
    W = R_t(rpy).T @ Rdot
    w = np.array([W[2, 1], W[0, 2], W[1, 0]])
    np.testing.assert_allclose(w, R_r(rpy) @ deta, atol=1e-8)


def test_wrap_angle():
    """One convention: [−π, π), (a + π) mod 2π − π (floor modulo)."""
    assert wrap_angle(math.pi) == -math.pi
    assert wrap_angle(-math.pi) == -math.pi
    assert wrap_angle(0.0) == 0.0
    assert abs(wrap_angle(3 * math.pi / 2) + math.pi / 2) < 1e-15
    assert abs(wrap_angle(0.1 + 4 * math.pi) - 0.1) < 1e-12
    assert abs(wrap_angle(-0.1 - 4 * math.pi) + 0.1) < 1e-12
    assert isinstance(wrap_angle(np.float32(1.0)), float) and isinstance(wrap_angle(3), float)


def test_wrap_is_one_expression_for_floats_arrays_and_the_compiled_kernel():
    """The compiled :func:`wrap`, :func:`wrap_angle` on floats and on arrays, and Python's own
    ``(a + π) % 2π − π`` agree bit for bit; float32 stays float32; every result lies in [−π, π)."""
    rng = np.random.default_rng(0)
    a = np.concatenate([rng.normal(0.0, 1.0, 500), rng.normal(0.0, 50.0, 500), rng.uniform(-1e4, 1e4, 200),
                        [0.0, -0.0, math.pi, -math.pi, 3 * math.pi, -3 * math.pi, np.nextafter(math.pi, 0.0)]])
    ref = np.array([(x + math.pi) % (2.0 * math.pi) - math.pi for x in a.tolist()])
    arr = wrap_angle(a)
    assert arr.dtype == np.float64 and arr.shape == a.shape
    assert np.array_equal(arr, ref)
    assert np.array_equal(np.array([wrap_angle(x) for x in a]), ref)
    assert np.array_equal(np.array([wrap(float(x)) for x in a]), ref)  # compiled (or interpreted) kernel
    assert np.all((arr >= -math.pi) & (arr < math.pi))
    a32 = a.astype(np.float32)
    w32 = wrap_angle(a32)
    assert w32.dtype == np.float32
    assert np.array_equal(np.array([wrap(x) for x in a32], dtype=np.float32), w32)
    assert np.array_equal(wrap_angle(a[:1200].reshape(3, -1)), arr[:1200].reshape(3, -1))


def test_R_t_batch_equals_R_t_row_by_row():
    rng = np.random.default_rng(1)
    rpy = rng.normal(0.0, 2.0, (200, 3))
    B = R_t_batch(rpy)
    assert B.shape == (200, 3, 3)
    np.testing.assert_allclose(B, np.array([R_t(r) for r in rpy]), rtol=0, atol=2e-16)
    assert R_t_batch(rpy[0]).shape == (3, 3) and R_t_batch(rpy.reshape(4, 50, 3)).shape == (4, 50, 3, 3)
    assert np.array_equal(R_t_batch(rpy.reshape(4, 50, 3)).reshape(200, 3, 3), B)
    for bad in (np.zeros((5, 2)), 1.0):
        try:
            R_t_batch(bad)
        except ValueError as e:
            assert "(..., 3)" in str(e)
        else:
            raise AssertionError(f"R_t_batch accepted shape {np.shape(bad)}")


# what a copy of angle wrapping or of eq. (1) looks like in the source
_WRAP = re.compile(r"%\s*\(?\s*2(?:\.0)?\s*\*\s*(?:math|np)\.pi|\bfmod\(|math\.remainder\(|np\.(?:mod|remainder)\(")
_RT = re.compile(r"\bct \* cp\b|\bsf \* st \* cp\b|1\.0 - 2\.0 \* \(qy \* qy \+ qz \* qz\)")
_COPIES_KNOWN: set = set()  # files allowed to hold a copy for a while (none now)


def test_R_t_and_angle_wrapping_are_written_once():
    """Angle wrapping and eq. (1) live in ``qsim/kinematics.py`` only (``wrap``/``wrap_angle``, ``rt_entries``/
    ``unit_quat_rt_entries``/``R_t_batch``); every other module under ``qsim/`` and ``viz/`` calls them."""
    root = Path(__file__).resolve().parents[2]
    found = {}
    for path in sorted([*(root / "qsim").rglob("*.py"), *(root / "viz").rglob("*.py")]):
        rel = path.relative_to(root).as_posix()
        if rel == "qsim/kinematics.py":
            continue
        code = "\n".join(line.split("#")[0] for line in path.read_text().splitlines())  # comments may cite them
        hits = [m.group(0) for rx in (_WRAP, _RT) for m in rx.finditer(code)]
        if hits:
            found[rel] = hits
    new = {f: h for f, h in found.items() if f not in _COPIES_KNOWN}
    assert not new, f"a copy of angle wrapping or R_t outside qsim/kinematics.py: {new}"
    stale = _COPIES_KNOWN - set(found)
    assert not stale, f"no copy left in {sorted(stale)}: delete it from _COPIES_KNOWN"

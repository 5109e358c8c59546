"""Rotation conventions: Z-Y-X angles, quaternion order (w, x, y, z), R_r and its corrected inverse."""

import math

import mujoco
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from qsim.kinematics import R_from_quat, R_r, R_r_dot, R_r_inv, R_t, quat_from_rpy, rpy_from_quat, rpy_from_R, wrap_angle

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
    assert wrap_angle(math.pi) == math.pi
    assert abs(wrap_angle(-math.pi) - math.pi) < 1e-15
    assert abs(wrap_angle(3 * math.pi / 2) + math.pi / 2) < 1e-15
    assert abs(wrap_angle(0.1 + 4 * math.pi) - 0.1) < 1e-12

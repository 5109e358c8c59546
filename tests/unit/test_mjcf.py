"""The MJCF vehicle: names, rotor numbering and spins, composite mass and inertia, force mapping,
sensors, and a warning-free run under random voltages."""

import math

import mujoco
import numpy as np
import pytest

from qsim import MujocoPlant, QuadParams, load_params
from qsim.params import ROTOR_POSITIONS_UNIT, SPIN
from qsim.plant.mujoco_plant import DEFAULT_MODEL, SCENE_MODEL, load_model
from qsim.kinematics import R_t


def composite(model, data):
    """Total mass, CoM and inertia about the CoM in K_H (frame body axes), from MuJoCo's bodies."""
    mujoco.mj_forward(model, data)
    frame = model.body("frame").id
    R_frame = data.xmat[frame].reshape(3, 3)
    bodies = [b for b in range(1, model.nbody)]
    m = sum(model.body_mass[b] for b in bodies)
    com = sum(model.body_mass[b] * data.xipos[b] for b in bodies) / m
    I = np.zeros((3, 3))
    for b in bodies:
        R = data.ximat[b].reshape(3, 3)
        Ib = R @ np.diag(model.body_inertia[b]) @ R.T
        r = data.xipos[b] - com
        I += Ib + model.body_mass[b] * (r @ r * np.eye(3) - np.outer(r, r))
    return m, com, R_frame.T @ I @ R_frame


def test_every_element_is_named():
    m = load_model(DEFAULT_MODEL)
    for kind, count in (
        (mujoco.mjtObj.mjOBJ_BODY, m.nbody),
        (mujoco.mjtObj.mjOBJ_JOINT, m.njnt),
        (mujoco.mjtObj.mjOBJ_GEOM, m.ngeom),
        (mujoco.mjtObj.mjOBJ_SITE, m.nsite),
        (mujoco.mjtObj.mjOBJ_ACTUATOR, m.nu),
        (mujoco.mjtObj.mjOBJ_SENSOR, m.nsensor),
    ):
        for i in range(1 if kind == mujoco.mjtObj.mjOBJ_BODY else 0, count):
            assert mujoco.mj_id2name(m, kind, i), f"unnamed {kind.name} #{i}"


def test_xml_as_written_matches_table2():
    """The raw file (before MujocoPlant rewrites it) already describes the Table 2 vehicle."""
    model = mujoco.MjModel.from_xml_path(str(DEFAULT_MODEL))
    data = mujoco.MjData(model)
    m, com, I = composite(model, data)
    assert m == pytest.approx(1.4, abs=1e-12), m
    np.testing.assert_allclose(com, 0.0, atol=1e-12)
    np.testing.assert_allclose(I, np.diag([0.0132, 0.0132, 0.0233]), atol=1e-9, err_msg=str(I))
    for i in range(4):
        b = model.body(f"rotor{i + 1}").id
        assert model.body_inertia[b][2] == pytest.approx(5.626e-5, rel=1e-12)
        np.testing.assert_allclose(model.body_pos[b], 0.23 * np.array(ROTOR_POSITIONS_UNIT[i]), atol=1e-12)
    p = QuadParams()
    imu = model.site("imu").id
    np.testing.assert_allclose(model.site_pos[imu], p.imu.position_B, atol=1e-12)
    R_site = np.zeros(9)
    mujoco.mju_quat2Mat(R_site, model.site_quat[imu])
    np.testing.assert_allclose(R_site.reshape(3, 3), R_t(p.imu.rpy), atol=1e-7)
    np.testing.assert_allclose(model.opt.gravity, (0, 0, -9.81))
    assert model.opt.timestep == 1e-3


def test_rotor_numbering_and_spin_directions():
    """Rotor 1 front (+x), 2 right (−y), 3 rear, 4 left; 1 and 3 CCW seen from above (axis +z)."""
    model = load_model(DEFAULT_MODEL)
    expected = {1: (1, 0, 0), 2: (0, -1, 0), 3: (-1, 0, 0), 4: (0, 1, 0)}
    for i in range(1, 5):
        b = model.body(f"rotor{i}").id
        np.testing.assert_allclose(model.body_pos[b] / 0.23, expected[i], atol=1e-12)
        axis = model.jnt_axis[model.joint(f"rotor{i}").id]
        np.testing.assert_allclose(axis, (0, 0, SPIN[i - 1]), atol=1e-12)
    assert SPIN == (1, -1, 1, -1)


def test_overridden_params_are_written_into_the_model():
    p = load_params(overrides={"vehicle.m": 1.6, "vehicle.l": 0.25, "vehicle.Iz": 0.026, "rotor.Ir": 5.9e-5})
    plant = MujocoPlant(p)
    m, com, I = composite(plant.model, plant.data)
    assert m == pytest.approx(1.6, abs=1e-12)
    np.testing.assert_allclose(com, plant.data.xpos[plant.model.body("frame").id], atol=1e-12)
    np.testing.assert_allclose(I, np.diag([0.0132, 0.0132, 0.026]), atol=1e-12)
    assert plant.model.body_pos[plant.model.body("rotor2").id][1] == pytest.approx(-0.25)


def test_scene_has_floor_and_the_same_vehicle():
    plant = MujocoPlant(model_path=SCENE_MODEL)
    assert plant.model.geom("floor").id >= 0
    m, _, I = composite(plant.model, plant.data)
    assert m == pytest.approx(1.4) and I[2, 2] == pytest.approx(0.0233)


def test_generalised_forces_equal_mj_applyFT_on_the_rotor_bodies():
    """The scalar force code (qfrc + ctrl) equals thrust and drag torque applied as Cartesian
    wrenches on each rotor body, body drag on the frame, and the motor torque as a joint torque."""
    p = QuadParams()
    plant = MujocoPlant(p)
    om = [450.0, 430.0, 445.0, 437.0]
    plant.reset(position=(0.2, 0.1, 1.0), rpy=(0.2, -0.3, 0.9), velocity=(0.5, -0.4, 0.3),
                body_rates=(0.3, -0.2, 0.5), rotor_speeds=om)
    u = [17.0, 17.5, 16.8, 17.3]
    plant.hold(u)  # with the default kernel ("callback") every forward pass recomputes the forces from the held u
    plant._forces(plant._qpos, plant._qvel, plant._uarr, plant._carr, plant._qfrc, plant._ctrl)
    m, d = plant.model, plant.data
    mujoco.mj_forward(m, d)
    qfrc = np.zeros(m.nv)
    R = d.xmat[m.body("frame").id].reshape(3, 3)
    b, dd, Ir = p.rotor.b, p.rotor.d, p.rotor.Ir
    for i in range(4):
        body = m.body(f"rotor{i + 1}").id
        axis_W = R @ np.array([0, 0, SPIN[i]])
        F = R @ np.array([0, 0, b * om[i] ** 2])
        T = -dd * om[i] ** 2 * axis_W
        mujoco.mj_applyFT(m, d, F, T, d.xpos[body], body, qfrc)
    v_B = R.T @ d.qvel[0:3]
    w_B = d.qvel[3:6]
    mujoco.mj_applyFT(m, d, R @ (-np.array(p.vehicle.Kt) * v_B), R @ (-np.array(p.vehicle.Kr) * w_B),
                      d.xpos[m.body("frame").id], m.body("frame").id, qfrc)
    np.testing.assert_allclose(d.qfrc_applied, qfrc, atol=1e-12)
    r = p.rotor
    tau = [Ir * (r.k_u * u[i] - r.k_omega0 - r.k_omega1 * om[i] - r.k_omega2 * om[i] ** 2) + dd * om[i] ** 2
           for i in range(4)]
    np.testing.assert_allclose(d.actuator_force, tau, atol=1e-12)
    np.testing.assert_allclose(d.qfrc_actuator[6:10], tau, atol=1e-12)


def test_sensors_frames_and_quaternion_order():
    p = QuadParams()
    plant = MujocoPlant(p)
    rpy = (0.2, -0.1, 0.7)
    plant.reset(rpy=rpy, body_rates=(0.3, -0.2, 0.1))
    s = plant.state
    d, m = plant.data, plant.model
    q = d.sensordata[m.sensor_adr[m.sensor("frame_quat").id]:][:4]
    np.testing.assert_allclose(q, s.quat_WB, atol=1e-12)  # (w, x, y, z)
    np.testing.assert_allclose(s.rpy, rpy, atol=1e-12)
    A_s = R_t(p.imu.rpy)
    gyro = d.sensordata[m.sensor_adr[m.sensor("gyro").id]:][:3]
    np.testing.assert_allclose(gyro, A_s.T @ s.omega_B, atol=1e-12)


def test_one_second_of_random_voltages_raises_no_warnings():
    rng = np.random.default_rng(7)
    plant = MujocoPlant()
    plant.reset(position=(0, 0, 1))
    for _ in range(100):
        plant.step(plant.params.hover_voltage + rng.uniform(-1.0, 1.0, 4), 0.01)
    s = plant.state
    assert plant.warnings() == {}, plant.warnings()
    assert np.all(np.isfinite(s.position_W)) and np.all(s.rotor_speeds > 0)


def test_bad_model_files(tmp_path):
    with pytest.raises(ValueError, match="expected an existing MJCF file"):
        MujocoPlant(model_path=tmp_path / "none.xml")
    bad = tmp_path / "bad.xml"
    bad.write_text("<mujoco><worldbod")
    with pytest.raises(ValueError, match="could not load"):
        MujocoPlant(model_path=bad)
    empty = tmp_path / "empty.xml"
    empty.write_text("<mujoco><worldbody/></mujoco>")
    with pytest.raises(ValueError, match="body named 'frame'"):
        MujocoPlant(model_path=empty)


def test_step_validates_dt():
    plant = MujocoPlant()
    with pytest.raises(ValueError, match="whole multiple"):
        plant.step([17.0] * 4, 0.0015)
    with pytest.raises(ValueError, match="rotor_speeds"):
        plant.reset(rotor_speeds=[1.0, 2.0])


def _fly(plant, us, read_state=True):
    plant.reset(position=(0, 0, 1), rpy=(0.2, -0.1, 0.3), velocity=(0.5, 0.1, -0.2), body_rates=(1, 2, -1),
                rotor_speeds=(430.0, 0.0, 450.0, 440.0))
    states = []
    for u in us:
        plant.step(u, 0.01)
        if read_state:
            states.append(plant.state)
    return states


def test_the_three_stepping_modes_fly_the_same_trajectory():
    """The force function inside MuJoCo's step loop ("callback", the default), called compiled from a Python
    loop ("numba") and interpreted ("python", the same source run as Python): 300 control periods of flight end
    in the same state, in free space and with the floor (IEEE arithmetic without fastmath: bit-identical)."""
    from qsim import _jit
    from qsim.plant.mujoco_plant import SCENE_MODEL, MujocoPlant

    rng = np.random.default_rng(5)
    us = [tuple(17.2 + rng.uniform(-3.0, 3.0, 4)) for _ in range(300)]
    for model in (None, SCENE_MODEL):
        plants = {k: MujocoPlant(kernel=k, model_path=model) for k in ("callback", "numba", "python")}
        want = "python" if _jit.jit_disabled() else "callback"  # interpreted: every mode runs the Python loop
        assert plants["callback"].kernel == want and plants["python"].kernel == "python"
        runs = {k: _fly(p, us) for k, p in plants.items()}
        for k in ("numba", "python"):
            for sa, sb in zip(runs["callback"], runs[k]):
                for f in ("position_W", "velocity_W", "rpy", "rpy_rate", "omega_B", "rotor_speeds",
                          "specific_force_S", "quat_WB"):
                    assert np.array_equal(getattr(sa, f), getattr(sb, f)), (model, k, sa.t, f)


def test_state_vector_against_the_reset_pose_and_the_euler_rate_relation():
    """``_kernels.state_vector`` on random poses: the angles of the reset (through MuJoCo's quaternion) within
    1e-12, ω_B as set, R_r(η) η̇ = ω_B (so η̇ = R_r⁻¹ ω with the E1 entry), the accelerometer as MuJoCo's sensor,
    and the yaw on the branch nearest the previous yaw."""
    from qsim.kinematics import R_r
    from qsim.plant import _kernels
    from qsim.plant.mujoco_plant import MujocoPlant

    plant = MujocoPlant()
    rng = np.random.default_rng(11)
    for _ in range(300):
        rpy = (rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(-3.1, 3.1))
        w = 3.0 * rng.normal(size=3)
        plant.reset(position=rng.normal(size=3), rpy=rpy, velocity=rng.normal(size=3), body_rates=w)
        plant.forward()
        yaw_prev = rng.uniform(-30.0, 30.0)
        v = np.empty(26)
        yaw = _kernels.state_vector(plant._qpos, plant._qvel, plant._sensordata, plant._acc_adr, yaw_prev, v)
        assert np.allclose(v[6:8], rpy[:2], atol=1e-12, rtol=0), (v[6:8], rpy)
        k = (yaw - rpy[2]) / (2 * math.pi)
        assert abs(k - round(k)) < 1e-11 and abs(yaw - yaw_prev) <= math.pi, (yaw, rpy[2], yaw_prev)
        assert v[8] == yaw and np.array_equal(v[9:12], plant._qvel[3:6]) and np.allclose(v[9:12], w, atol=1e-12)
        err = np.max(np.abs(R_r(v[6:9]) @ v[16:19] - w))
        assert err < 1e-9 * (1 + np.max(np.abs(v[16:19]))), f"R_r η̇ − ω = {err:.3g}"
        assert np.array_equal(v[19:22], plant._sensordata[plant._acc_adr:plant._acc_adr + 3])


def test_stages_switched_off_while_stepping_leave_the_trajectory_unchanged():
    """The plant steps with sensors off (and, on a model that cannot have constraints, the constraint solver
    off): the same trajectory, sensors included, as stepping with every stage on."""
    from qsim.plant.mujoco_plant import SCENE_MODEL, MujocoPlant

    rng = np.random.default_rng(2)
    us = [tuple(17.2 + rng.uniform(-1.0, 1.0, 4)) for _ in range(200)]
    for model, free in ((None, True), (SCENE_MODEL, False)):
        fast, full = MujocoPlant(model_path=model), MujocoPlant(model_path=model)
        assert fast.constraint_free is free and full.constraint_free is free
        full._flags_step = full._flags_fwd  # every stage on
        for sa, sb in zip(_fly(fast, us), _fly(full, us)):
            assert np.array_equal(sa.position_W, sb.position_W) and np.array_equal(sa.rpy, sb.rpy)
            assert np.array_equal(sa.specific_force_S, sb.specific_force_S)
        off = mujoco.mjtDisableBit
        assert fast._flags_step & int(off.mjDSBL_SENSOR)
        assert bool(fast._flags_step & int(off.mjDSBL_CONSTRAINT)) is free


def test_kinematic_state_reads_leave_the_trajectory_of_state_reads():
    """``kinematic_state`` (no forward pass, what the true-state loop reads) between the steps: the trajectory of
    reading ``state`` there, bit for bit, and every field of ``state`` but the accelerometer (NaN: not evaluated),
    the continuous yaw included (300 periods turning past ±π), in every stepping mode."""
    from qsim.plant.mujoco_plant import MujocoPlant

    rng = np.random.default_rng(7)
    us = [tuple((17.2 + np.tile(rng.uniform(-1.0, 1.0, 2), 2)).tolist()) for _ in range(300)]  # 1, 3 vs 2, 4: yaw
    for kernel in ("callback", "numba", "python"):
        a, b = MujocoPlant(kernel=kernel), MujocoPlant(kernel=kernel)
        for p in (a, b):
            p.reset(position=(0.0, 0.0, 1.0), rpy=(0.0, 0.0, 3.0), body_rates=(0.0, 0.0, 2.0))
        for u in us:
            a.step(u, 0.01)
            b.step(u, 0.01)
            sa, sb = a.state, b.kinematic_state()
            assert np.isnan(sb.specific_force_S).all() and sa.t == sb.t
            for f in ("position_W", "velocity_W", "rpy", "rpy_rate", "omega_B", "rotor_speeds", "quat_WB"):
                assert np.array_equal(getattr(sa, f), getattr(sb, f)), (kernel, sa.t, f)
        assert abs(sa.rpy[2]) > math.pi + 0.1, sa.rpy  # the yaw left (−π, π]: its continuation is checked
        # read_row: the same vector as a list, and the row's state columns (t, ζ, ζ̇, η, ω_B, Ω) written
        c = MujocoPlant(kernel=kernel)
        c.reset(position=(0.0, 0.0, 1.0), rpy=(0.0, 0.0, 3.0), body_rates=(0.0, 0.0, 2.0))
        block = np.full((4, 20), -1.0)
        for j, u in enumerate(us):
            c.step(u, 0.01)
            ts, v = c.read_row(0.01 * (j + 1), block, j % 4)
            assert ts == c.time and isinstance(v, list) and len(v) == 26
        assert np.array_equal(np.array(v), sb._vector, equal_nan=True), kernel
        assert block[j % 4, 0:17].tolist() == [0.01 * (j + 1), *sb.truth()] and (block[:, 17:] == -1.0).all()
        with pytest.raises(IndexError):
            c.read_row(0.0, block, 4)
        # state_row: state (forward pass, accelerometer included) and the row in one call
        s2, v2 = a.state_row(0.5, block, 1)
        assert np.array_equal(s2._vector, sa._vector) and v2 == sa._vector.tolist(), kernel
        assert block[1, 0:17].tolist() == [0.5, *sa.truth()]


def test_control_callback_acts_only_on_registered_plants():
    """MuJoCo's control callback is process-global: another MjData of the same model, stepped while qsim's
    callback is installed, gets no forces (it falls as a bare model does); a collected plant leaves the
    callback's table; with a foreign callback installed a new plant steps with the Python loop instead,
    on the same trajectory."""
    import ctypes
    import gc

    from qsim.plant import _kernels
    from qsim.plant.mujoco_plant import MujocoPlant

    from qsim import _jit

    if not _kernels.AVAILABLE or _jit.jit_disabled():
        pytest.skip("the callback is compiled code (numba missing or NUMBA_DISABLE_JIT=1)")
    plant = MujocoPlant()
    assert plant.kernel == "callback" and mujoco.get_mjcb_control() is plant._cb
    m = plant.model
    d = mujoco.MjData(m)
    d.qvel[6:10] = 400.0
    mujoco.mj_step(m, d, 100)
    assert not d.qfrc_applied.any() and not d.ctrl.any()
    np.testing.assert_allclose(d.qvel[2], -9.81 * 0.1, rtol=1e-9)  # free fall, no thrust

    row_data = int(plant.data._address)
    assert row_data in _kernels._REGISTRY[:, 1]
    del plant
    gc.collect()
    assert row_data not in _kernels._REGISTRY[:, 1]

    rng = np.random.default_rng(8)
    us = [tuple(17.2 + rng.uniform(-1.0, 1.0, 4)) for _ in range(50)]
    ref = _fly(MujocoPlant(), us)
    saved = mujoco.get_mjcb_control()
    foreign = []
    try:
        # a native-signature callback (MuJoCo's Python-object callbacks fail while a model compiles)
        hook = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_void_p)(lambda m, d: foreign.append(1))
        mujoco.set_mjcb_control(hook)
        other = MujocoPlant()
        assert other.kernel == "numba" and other._cb is None
        got = _fly(other, us)
    finally:
        mujoco.set_mjcb_control(saved)
    assert foreign, "the foreign callback was not called"
    assert all(np.array_equal(a.position_W, b.position_W) for a, b in zip(ref, got))


def test_held_voltages_are_clipped_as_python_clips_them():
    """``hold``'s compiled clipping gives ``min(u_max, max(u_min, float(v)))`` bit for bit, NaN and signed zeros
    included, for tuples, lists and arrays; malformed commands fail as the Python clipping does."""
    from qsim.plant.mujoco_plant import MujocoPlant

    for kernel in ("callback", "python"):
        p = MujocoPlant(kernel=kernel)
        lo, hi = p._ulim
        cases = [(1.0, -3.0, 30.0, float("nan")), (lo, hi, -0.0, 0.0), [5, 6, 7, 8], np.array([1.5, 2.5, 25.0, -1.0]),
                 (np.float32(1.1), True, 3, "4.5")]
        for u in cases:
            p.hold(u)
            want = [min(hi, max(lo, float(v))) for v in u]
            assert p._uarr.tolist() == want and [math.copysign(1, v) for v in p._uarr] == \
                [math.copysign(1, v) for v in want], (kernel, u, p._uarr)
        for bad in ((1.0, 2.0, 3.0), (1.0,) * 5, ("x",) * 4):
            with pytest.raises(ValueError):
                p.hold(bad)

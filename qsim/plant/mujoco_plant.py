"""The MuJoCo plant: the MJCF quadrotor with four spinning rotor bodies (``models/quadrotor.xml``).

Every physics step, from MuJoCo's own state, the plant writes:

* thrust b·Ω_i² along z_B at rotor i (generalised force on the free joint);
* the propeller's aerodynamic drag torque d·Ω_i² on rotor body i, opposing its spin (free joint + hinge);
* the motor torque between frame and rotor, τ_i = I_r(k_u u_i − k_Ω,0 − k_Ω,1 Ω_i − k_Ω,2 Ω_i²) + d·Ω_i²,
  through rotor i's actuator (docs/equations.md §0.3), so the frame's yaw reaction arises through the joint
  and the rotor speed obeys eq. (14) for either parameter set;
* linear body drag F_a = −K_t v_B at the CoG and T_a = −K_r ω_B.

The gyroscopic effect is never added: it comes from MuJoCo's dynamics of the spinning rotor bodies.

The force code is ``qsim.plant._kernels.forces`` (one source) on cached views of MuJoCo's arrays: with
``kernel="callback"`` (the default) it runs inside MuJoCo's own step loop as its control callback, and
:meth:`MujocoPlant.step` is a single ``mj_step(model, data, nstep)``; ``kernel="numba"`` calls it compiled
from a Python loop, ``kernel="python"`` runs the same function interpreted. The callback is process-global
but acts only on the plants registered with it (the table of ``_kernels``, :func:`install_callback`); when another control callback is
installed the plant uses the Python loop. All three give bit-identical trajectories (tested); the costs are
in docs/performance.md. Free-joint generalised forces:
translational part in K_E at the frame origin (the CoG), rotational part in K_H.

While stepping, the plant switches off the stages nothing reads between two state reads: the sensors
(:attr:`MujocoPlant.state` evaluates them again), and, on a model that can have no constraint at all (the
free-space vehicle; not ``scene.xml`` with its floor), the constraint solver. The trajectory is
bit-identical (tested). So ``data.sensordata`` is current only after :meth:`forward` or :attr:`state`.
"""

from __future__ import annotations

import math
import weakref
from pathlib import Path

import mujoco
import numpy as np

from qsim._resources import data_dir, model_file
from qsim.params import ROTOR_POSITIONS_UNIT, SPIN, QuadParams
from qsim import _jit
from qsim.plant import _kernels
from qsim.plant.base import PlantState, check_reset_args, steps_per_interval
from qsim.kinematics import quat_from_rpy

__all__ = ["MujocoPlant", "DEFAULT_MODEL", "SCENE_MODEL", "apply_params_to_model", "load_model"]

MODEL_DIR = data_dir("models")  # the checkout's models/, or the wheel's package data
DEFAULT_MODEL, SCENE_MODEL = model_file(""), model_file("scene")

KERNELS = ("callback", "numba", "python")
_get_callback = mujoco.get_mjcb_control

ROTOR_NAMES = ("rotor1", "rotor2", "rotor3", "rotor4")
MOTOR_NAMES = ("motor1", "motor2", "motor3", "motor4")


# qsim's MuJoCo control callback (``_callback.control``, reading the plant table of ``_kernels``), installed
# once per process by the first plant with kernel="callback"
_CALLBACK = None  # the ctypes function object handed to MuJoCo (kept alive here)
_FAILED = False


def _build_callback():
    """The compiled callback's ctypes function object, compiled once per install and then loaded from numba's
    cache (``cfunc(cache=True)``; about 2 s to compile cold, milliseconds to load).

    The callback must not bake this process's registry address into its machine code (a cached copy would
    point at another process's memory). It reads the registry through an external symbol instead: the code
    declares ``qsim_mjcb_control_registry`` and the JIT linker resolves it, in each process, to the address
    registered with ``llvmlite.binding.add_symbol`` (in ``_callback``) before the code is compiled or loaded."""
    from qsim.plant import _callback  # registers the symbol, then compiles or loads the cfunc

    return _callback.control.ctypes


def install_callback():
    """Install qsim's control callback if no other is installed. Returns the installed ctypes function
    object, or None when it cannot be used (numba missing, the compile failed, another callback is there)."""
    global _CALLBACK, _FAILED

    with _kernels._LOCK:
        if _CALLBACK is None and not _FAILED and _kernels.AVAILABLE:
            try:
                _CALLBACK = _build_callback()
            except Exception:  # pragma: no cover - a numba/LLVM problem: fall back to the Python loop
                _FAILED = True
        if _CALLBACK is None:
            return None
        current = mujoco.get_mjcb_control()
        if current is None:
            mujoco.set_mjcb_control(_CALLBACK)
            return _CALLBACK
        return _CALLBACK if current is _CALLBACK else None


def _wrong_length(u):
    raise ValueError(f"u_volts: expected 4 voltages, got {len(u)}")


def load_model(path: str | Path | None = None) -> mujoco.MjModel:
    """Load and check an MJCF file; errors name the file and what is missing."""
    path = Path(path) if path is not None else DEFAULT_MODEL
    if not path.is_file():
        raise ValueError(f"model file: expected an existing MJCF file, got {str(path)!r}")
    try:
        model = mujoco.MjModel.from_xml_path(str(path))
    except ValueError as exc:  # MuJoCo's XML errors
        msg = str(exc).strip().splitlines()
        raise ValueError(f"model file {str(path)!r}: MuJoCo could not load it ({' '.join(msg)[:300]})") from None
    for kind, names in (
        (mujoco.mjtObj.mjOBJ_BODY, ("frame",) + ROTOR_NAMES),
        (mujoco.mjtObj.mjOBJ_JOINT, ("root",) + ROTOR_NAMES),
        (mujoco.mjtObj.mjOBJ_ACTUATOR, MOTOR_NAMES),
        (mujoco.mjtObj.mjOBJ_SITE, ("imu",)),
        (mujoco.mjtObj.mjOBJ_SENSOR, ("accelerometer", "gyro")),
    ):
        for name in names:
            if mujoco.mj_name2id(model, kind, name) < 0:
                raise ValueError(f"model file {str(path)!r}: expected a {kind.name[6:].lower()} named {name!r}")
    if model.jnt_type[model.joint("root").id] != mujoco.mjtJoint.mjJNT_FREE:
        raise ValueError(f"model file {str(path)!r}: joint 'root' must be a free joint")
    return model


def apply_params_to_model(model: mujoco.MjModel, p: QuadParams) -> None:
    """Rewrite the vehicle's masses, inertias, arm length, IMU mount and gravity from ``p``.

    The frame body takes whatever the rotors do not: m_frame = m − 4 m_r and
    I_frame = I − Σ_i (I_rotor,i + m_r (|r_i|² E − r_i r_iᵀ)), so the composite is exactly ``p``.
    """
    v, r = p.vehicle, p.rotor
    l, mr = v.l, r.mass
    frame = model.body("frame").id
    m_frame = v.m - 4.0 * mr
    # rotors 2, 4 lie on the y axis (distance l from x); 1, 3 on the x axis.
    I_frame = (
        v.Ix - 4.0 * r.I_perp - 2.0 * mr * l * l,
        v.Iy - 4.0 * r.I_perp - 2.0 * mr * l * l,
        v.Iz - 4.0 * r.Ir - 4.0 * mr * l * l,
    )
    if min(I_frame) <= 0.0 or I_frame[0] + I_frame[1] < I_frame[2] or I_frame[0] + I_frame[2] < I_frame[1]:
        raise ValueError(
            f"vehicle.I: expected an inertia that leaves a physical frame after the rotors "
            f"(4 × {mr} kg at l = {l} m) are taken out, got frame inertia {tuple(round(i, 6) for i in I_frame)}"
        )
    model.body_mass[frame] = m_frame
    model.body_inertia[frame] = I_frame
    model.body_ipos[frame] = 0.0
    model.body_iquat[frame] = (1.0, 0.0, 0.0, 0.0)
    for i, name in enumerate(ROTOR_NAMES):
        b = model.body(name).id
        model.body_pos[b] = [l * c for c in ROTOR_POSITIONS_UNIT[i]]
        model.body_mass[b] = mr
        model.body_inertia[b] = (r.I_perp, r.I_perp, r.Ir)
        model.body_ipos[b] = 0.0
        model.body_iquat[b] = (1.0, 0.0, 0.0, 0.0)
        model.jnt_axis[model.joint(name).id] = (0.0, 0.0, float(SPIN[i]))
    imu = model.site("imu").id
    model.site_pos[imu] = p.imu.position_B
    model.site_quat[imu] = quat_from_rpy(p.imu.rpy)
    model.opt.gravity[:] = (0.0, 0.0, -v.g)


def _constraint_free(m: mujoco.MjModel) -> bool:
    """True when no constraint can ever arise in ``m``: no equality, tendon, joint limit or friction loss,
    and every geom that can collide belongs to one body (MuJoCo never collides a body with itself)."""
    if m.neq or m.ntendon or m.jnt_limited.any() or m.dof_frictionloss.any():
        return False
    colliding = {int(m.geom_bodyid[g]) for g in range(m.ngeom) if m.geom_contype[g] or m.geom_conaffinity[g]}
    return len(colliding) <= 1


class MujocoPlant:
    """The MJCF quadrotor in MuJoCo behind the :class:`qsim.plant.base.Plant` interface.

    Args:
        params: vehicle parameters (default Table 2, ``paper`` set); written into the model at load.
        dt: physics step [s] (default 1 ms).
        model_path: MJCF file (default ``models/quadrotor.xml``; ``models/scene.xml`` adds a floor).

    Voltages passed to :meth:`step` are clipped to [u_min, u_max] of the parameters (the driver's limits).
    """

    def __init__(self, params: QuadParams | None = None, dt: float = 1e-3, model_path: str | Path | None = None,
                 kernel: str = "callback", aero=None, seed: int = 0):
        self.params = params if params is not None else QuadParams()
        if not (isinstance(dt, (int, float)) and dt > 0 and math.isfinite(dt)):
            raise ValueError(f"MujocoPlant: dt must be a positive number of seconds, got {dt!r}")
        self.model_path = Path(model_path) if model_path is not None else DEFAULT_MODEL
        self.model = load_model(self.model_path)
        apply_params_to_model(self.model, self.params)
        self.model.opt.timestep = float(dt)
        self.dt = float(dt)
        self.data = mujoco.MjData(self.model)
        mujoco.mj_setConst(self.model, self.data)

        m = self.model
        self._rotor_dof = [int(m.jnt_dofadr[m.joint(n).id]) for n in ROTOR_NAMES]
        self._rotor_qpos = [int(m.jnt_qposadr[m.joint(n).id]) for n in ROTOR_NAMES]
        if self._rotor_dof != [6, 7, 8, 9] or m.nv != 10:
            raise ValueError(
                f"model file {str(self.model_path)!r}: expected the free joint then rotor1..4 as dofs 0..9, "
                f"got rotor dofs {self._rotor_dof} of nv={m.nv}"
            )
        self._actuator = [m.actuator(n).id for n in MOTOR_NAMES]
        if self._actuator != [0, 1, 2, 3]:
            raise ValueError(f"model file {str(self.model_path)!r}: expected actuators motor1..4 first, in order")
        acc = m.sensor("accelerometer")
        self._acc_adr = int(m.sensor_adr[acc.id])
        self._gyro_adr = int(m.sensor_adr[m.sensor("gyro").id])

        # Cached views: MjData's arrays keep their memory for the life of the data object.
        self._qpos = self.data.qpos
        self._qvel = self.data.qvel
        self._qfrc = self.data.qfrc_applied
        self._ctrl = self.data.ctrl
        self._sensordata = self.data.sensordata
        v, r = self.params.vehicle, self.params.rotor
        self._c = (
            r.b, r.d, v.l * r.b, r.Ir, r.k_u, r.k_omega0, r.k_omega1, r.k_omega2,
            *v.Kt, *v.Kr,
        )
        self._ulim = (r.u_min, r.u_max)
        self._carr = np.array(self._c, dtype=float)
        self._uarr = np.zeros(4)
        if kernel not in KERNELS:
            raise ValueError(f"MujocoPlant.kernel: expected one of {', '.join(KERNELS)}, got {kernel!r}")
        self.kernel = kernel if _kernels.AVAILABLE and not _jit.jit_disabled() else "python"
        interpreted = self.kernel == "python"
        # compiled: the entry points of their one signature (loaded once per process; no per-call type
        # resolution, and no first call through numba's typeof, which imports numpy.ma, ~14 ms of start-up)
        self._forces = (getattr(_kernels.forces, "py_func", _kernels.forces) if interpreted
                        else _jit.entry(_kernels.forces, _kernels.forces_signature()))
        self._state_row = (getattr(_kernels.state_row, "py_func", _kernels.state_row) if interpreted
                           else _jit.entry(_kernels.state_row, _kernels.state_row_signature()))
        # state_vector through state_row (one compiled entry): a read without a block row writes this scratch row
        self._vec, self._row1 = np.empty(26), np.empty((1, 17))  # read_row's and kinematic_vector's scratch
        if interpreted:  # the compiled entry takes exactly four numbers; so does its interpreted stand-in
            hold4 = getattr(_kernels.hold4, "py_func", _kernels.hold4)
            self._hold4 = lambda u, lo, hi, out: hold4(u, lo, hi, out) if len(u) == 4 else _wrong_length(u)
        else:
            self._hold4 = _jit.entry(_kernels.hold4, _kernels.hold4_signature())
        # aerodynamics beyond eq. (10) (qsim.plant.aero), off unless a setting is on (see set_aero)
        self.aero = None
        self.aero_diag = None
        self._cb_unregister = None
        if aero is not None and aero.active:
            self._configure_aero(aero, seed)
            if self.kernel == "callback":
                self.kernel = "numba"
        # Stages whose results nothing reads between two state reads are switched off while stepping;
        # both leave the trajectory bit-identical (tested): sensors (evaluated again by ``forward`` when the
        # state is read), and the constraint solver when the model cannot have a constraint at all (no
        # possible contact pair, equality, joint limit, friction loss or tendon: the free-space vehicle).
        dsbl = mujoco.mjtDisableBit
        self._flags_fwd = int(m.opt.disableflags)
        self.constraint_free = _constraint_free(m)
        self._flags_step = self._flags_fwd | int(dsbl.mjDSBL_SENSOR)
        if self.constraint_free:
            self._flags_step |= int(dsbl.mjDSBL_CONSTRAINT)
        self._flags_now = self._flags_fwd
        self._opt = m.opt  # the model's options (a view): the stages are switched through it
        self._cb = None
        self._views = None  # views of data.time and opt.disableflags for compiled loops (fly_args)
        self.reset()
        if self.kernel == "callback":
            self._cb = install_callback()
            row = _kernels.register(m, self.data, self._qpos, self._qvel, self._qfrc, self._ctrl, self._uarr,
                                    self._carr) if self._cb is not None else None
            if row is None:  # another control callback is installed, or the table is full
                self.kernel, self._cb = "numba", None
            else:
                self._cb_unregister = weakref.finalize(self, _kernels.unregister, row, int(self.data._address))
        if self.kernel != "python":  # compile or load the kernels now, not inside the first timed step
            self._forces(self._qpos, self._qvel, self._uarr, self._carr, self._qfrc, self._ctrl)
            self._state_row(self._qpos, self._qvel, self._sensordata, self._acc_adr, 0.0, np.empty(26), 0.0,
                            np.zeros((1, 17)), 0)

    def _configure_aero(self, aero, seed: int) -> None:
        from qsim.plant import _aero_kernels
        from qsim.plant.aero import WindField

        v, r = self.params.vehicle, self.params.rotor
        interpreted = self.kernel == "python"
        kd, kz = aero.coefficients(r.b)
        self.aero = aero
        self._aero_f = (_aero_kernels.aero_forces if not interpreted
                        else getattr(_aero_kernels.aero_forces, "py_func", _aero_kernels.aero_forces))
        self._aero_step = (_jit.entry(_aero_kernels.forces_with_aero, _aero_kernels.signature())
                           if not interpreted else _aero_kernels.forces_with_aero_py)
        self._aero_c = np.array([kd, kz, 1.0 if aero.ground_effect else 0.0, aero.rotor_radius, v.l, *v.Kt, r.b,
                                 aero.lift_coefficient()], dtype=float)
        self.aero_diag = np.full(_aero_kernels.DIAG_WIDTH, np.nan)
        self._wind = WindField(aero, self.dt, seed) if aero.has_wind else None
        self._wbuf = np.zeros((0 if self._wind is not None else 1, 3))
        self._wpos = 0

    def set_aero(self, aero, seed: int = 0) -> None:
        """Switch the aerodynamic options (an :class:`~qsim.plant.aero.AeroSettings`, or None for eq. (10)
        alone) and the wind's seed; takes effect from the next :meth:`reset`. A plant that used the in-step
        callback leaves it (the aerodynamic forces are added in the Python step loop) and keeps the
        compiled loop afterwards (the same trajectories, tested)."""
        if aero is None or not aero.active:
            self.aero = self.aero_diag = None
            return
        if self._cb is not None:
            if self._cb_unregister is not None:
                self._cb_unregister()
            self._cb, self.kernel = None, "numba"
        self._configure_aero(aero, seed)

    # ----------------------------------------------------------------------------------------------
    def reset(self, position=(0.0, 0.0, 0.0), rpy=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0),
              body_rates=(0.0, 0.0, 0.0), rotor_speeds=None) -> None:
        pos, eta, vel, w, om = check_reset_args(position, rpy, velocity, body_rates, rotor_speeds, self.params.hover_speed)
        mujoco.mj_resetData(self.model, self.data)
        self._qpos[0:3] = pos
        self._qpos[3:7] = quat_from_rpy(eta)
        self._qvel[0:3] = vel
        self._qvel[3:6] = w
        self._qvel[6:10] = om
        self._yaw = eta[2]
        self._uarr[:] = [self.params.hover_voltage] * 4
        self._u_src = None
        self._fresh = False
        if self.aero is not None:
            if self._wind is not None:
                self._wind.reset(float(self._qpos[2]))
            self._wbuf = np.zeros((0 if self._wind is not None else 1, 3))
            self._wpos = 0

    _WIND_BLOCK = 4096  # wind samples generated at a time
    _WIND_BLOCK_HEIGHT = 16  # ... when the turbulence follows the vehicle's height (its scales lag ≤ 16 steps)

    def _wind_rows(self, n: int):
        """Rows [k, k + n] of the wind (k = physics steps taken): the samples of the next n steps and the one
        after; k advances by n. Without wind (rotor drag or ground effect alone) a zero wind."""
        if self._wind is None:
            return self._wbuf[np.zeros(n + 1, dtype=np.intp)]
        if self._wpos + n + 1 > len(self._wbuf):
            if self._wind.follows_height:  # the turbulence's scales at the vehicle's height: a short block now
                need = self._wpos + n + 1 - len(self._wbuf)
                more = self._wind.block(max(self._WIND_BLOCK_HEIGHT, need), float(self._qpos[2]))
            else:
                more = self._wind.block(max(self._WIND_BLOCK, n + 1))
            self._wbuf = np.concatenate([self._wbuf[self._wpos:], more])
            self._wpos = 0
        rows = self._wbuf[self._wpos:self._wpos + n + 1]
        self._wpos += n
        return rows

    def _wind_now(self):
        """The wind sample at the current physics step (K_E)."""
        return self._wind_rows(0)[0]

    def _step_aero(self, n: int) -> None:
        m, d, mj_step = self.model, self.data, mujoco.mj_step
        W = self._wind_rows(n)
        f, a, diag = self._aero_step, self._aero_c, self.aero_diag
        qpos, qvel, qfrc, u, c, ctrl = self._qpos, self._qvel, self._qfrc, self._uarr, self._carr, self._ctrl
        for j in range(n):
            f(qpos, qvel, u, c, a, W[j], qfrc, ctrl, diag)
            mj_step(m, d)

    @property
    def time(self) -> float:
        return float(self.data.time)

    @time.setter
    def time(self, t: float) -> None:
        """Set the clock (after :meth:`reset`, which restarts it at 0: the linearisation sets a state mid-run)."""
        self.data.time = float(t)

    @property
    def held_voltages(self) -> tuple:
        """The voltages the motors hold now (clipped to the driver's limits; :meth:`hold` sets them): what the
        accelerometer's acceleration is evaluated with until the next step."""
        return tuple(self._u)

    def step(self, u_volts, dt: float) -> None:
        n = steps_per_interval(dt, self.dt)
        self.hold(u_volts)
        if self._flags_now != self._flags_step:
            self._opt.disableflags = self._flags_now = self._flags_step
        if self.aero is not None:
            self._step_aero(n)
        elif self._cb is not None and _get_callback() is self._cb:
            mujoco.mj_step(self.model, self.data, n)  # the forces are written in MuJoCo's step loop (see _kernels)
        else:
            self._python_steps(n)
        self._fresh = False

    def _python_steps(self, n: int) -> None:
        """``n`` physics steps with the force function called from Python before each (no callback); n = −1: the
        forces and MuJoCo's forward pass at the current state. What :meth:`step` runs without the callback, and
        what a compiled loop's steps are interpreted (``plant._step``)."""
        f, qpos, qvel, u, c, qfrc, ctrl = (self._forces, self._qpos, self._qvel, self._uarr, self._carr, self._qfrc,
                                           self._ctrl)
        m, d = self.model, self.data
        if n < 0:
            f(qpos, qvel, u, c, qfrc, ctrl)
            mujoco.mj_forward(m, d)
        mj_step = mujoco.mj_step
        for _ in range(n):
            f(qpos, qvel, u, c, qfrc, ctrl)
            mj_step(m, d)

    def fly_args(self, dt: float):
        """What a compiled loop needs to step this plant itself (``qsim._fly``), or None where its steps cannot be
        called from compiled code: the forces are not written by the installed control callback (another
        callback, aerodynamics), a constraint can arise (a MuJoCo error could then be raised inside the step), or
        the clock or the stage flags are not found. Interpreted (``NUMBA_DISABLE_JIT=1``) the step is this plant's
        Python loop (``plant._step``). The tuple: model and data addresses, physics steps per ``dt``, qpos, qvel,
        sensordata, the accelerometer's address in it, the NaN stand-in of a kinematic read, the held voltages,
        their bounds, views of the clock and of the stage flags, the flags of a step and of a forward pass (as
        :meth:`step` and :meth:`forward` switch them), the state vector :meth:`read_row` fills. Call
        :meth:`before_compiled` first and :meth:`after_compiled` after."""
        from qsim.plant import _step

        if (self.aero is not None or not self.constraint_free or not _step.AVAILABLE
                or type(self).step is not MujocoPlant.step or type(self).hold is not MujocoPlant.hold):
            return None  # (a subclass that steps otherwise steps through its own step)
        interpreted = _jit.jit_disabled()
        if not interpreted and (self._cb is None or _get_callback() is not self._cb):
            return None
        if self._views is None:
            self._views = (_step.time_view(self.data), _step.flags_view(self.model))
        clock, flags = self._views
        if clock is None or flags is None:
            return None
        d = int(self.data._address)
        if interpreted and d not in _step._PY_STEPS:
            _step.register(d, weakref.WeakMethod(self._python_steps))
            weakref.finalize(self, _step.unregister, d)
        lo, hi = self._ulim
        return (int(self.model._address), d, steps_per_interval(dt, self.dt), self._qpos, self._qvel,
                self._sensordata, self._acc_adr, self._NAN3, self._uarr, float(lo), float(hi), clock, flags,
                self._flags_step, self._flags_fwd, self._vec)

    def before_compiled(self) -> float:
        """Before a compiled loop steps the plant: the continuous Ψ the state read continues (what
        ``state_row`` takes)."""
        return self._yaw

    def after_compiled(self, yaw: float, fresh: bool) -> None:
        """After a compiled loop stepped the plant and read its state (``yaw``: its continuous Ψ; ``fresh``: it
        ended with a forward pass at the current state, the stages of a forward pass on)."""
        self._yaw = float(yaw)
        self._u_src = None
        self._fresh = fresh
        self._flags_now = self._flags_fwd if fresh else self._flags_step

    def forward(self) -> None:
        """Evaluate forces, accelerations and sensors at the current state and held voltages."""
        if not self._fresh:
            m = self.model
            if self._flags_now != self._flags_fwd:
                self._opt.disableflags = self._flags_now = self._flags_fwd
            if self._cb is None or _get_callback() is not self._cb:
                self._forces(self._qpos, self._qvel, self._uarr, self._carr, self._qfrc, self._ctrl)
            if self.aero is not None:
                self._aero_f(self._qpos, self._qvel, self._aero_c, self._wind_now(), self._qfrc, self.aero_diag)
            mujoco.mj_forward(m, self.data)
            self._fresh = True

    def hold(self, u_volts) -> None:
        """Hold these voltages (clipped to the driver's limits) without stepping; :attr:`state`
        (accelerometer) is evaluated with them."""
        if u_volts is self._u_src:  # the same (immutable) command again: already clipped and held
            self._fresh = False
            return
        lo, hi = self._ulim
        try:  # four numbers: one compiled call (the same clipping)
            self._hold4(u_volts if type(u_volts) is tuple else tuple(u_volts), lo, hi, self._uarr)
        except (TypeError, ValueError, IndexError):  # anything else: the clipping in Python (and its errors)
            self._uarr[:] = [min(hi, max(lo, float(v))) for v in u_volts]
        self._u_src = u_volts if isinstance(u_volts, tuple) else None
        self._fresh = False

    @property
    def _u(self) -> list:
        """The held voltages as a list of floats (``_uarr``'s clipped values)."""
        return self._uarr.tolist()

    def accelerations(self, u_volts) -> np.ndarray:
        """Generalised accelerations qacc (10,) at the current state with ``u_volts`` held from now on:
        free joint (linear in K_E, angular in K_H), then the four rotor hinges [rad/s²]."""
        self.hold(u_volts)
        self.forward()
        return self.data.qacc.copy()

    @property
    def state(self) -> PlantState:
        self.forward()
        v = np.empty(26)
        self._yaw = float(self._state_row(self._qpos, self._qvel, self._sensordata, self._acc_adr, self._yaw, v, 0.0,
                                          self._row1, 0))
        return PlantState.from_vector(float(self.data.time), v)

    def kinematic_state(self) -> PlantState:
        """The state :attr:`state` gives, without MuJoCo's forward pass: ``specific_force_S`` is NaN (the
        accelerometer is not evaluated), every other field is :attr:`state`'s (they are read from qpos and qvel
        alone, Ψ continued alike). What a loop that samples no sensor reads (the true-state loop): the next
        :meth:`step` evaluates its own forward pass from the same qpos, qvel and voltages, so the trajectory is the
        one with :attr:`state` reads (tested), one pass per read cheaper. The aerodynamic diagnostics and a
        floor's contacts are evaluated by :meth:`forward` only: a loop that reads them reads :attr:`state`."""
        v = np.empty(26)
        self._yaw = float(self._state_row(self._qpos, self._qvel, self._NAN3, 0, self._yaw, v, 0.0, self._row1, 0))
        return PlantState.from_vector(float(self.data.time), v)

    def kinematic_vector(self) -> list:
        """:meth:`kinematic_state`'s vector (the 26 fields of ``PlantState.from_vector``) as a list of floats."""
        v = self._vec
        self._yaw = float(self._state_row(self._qpos, self._qvel, self._NAN3, 0, self._yaw, v, 0.0, self._row1, 0))
        return v.tolist()

    def read_row(self, t: float, block: np.ndarray, r: int) -> tuple[float, list]:
        """:meth:`kinematic_vector`, and in the same compiled call row ``r`` of a result block (C-contiguous
        float64) gets its state columns: ``block[r, 0:17]`` = t, ζ, ζ̇, (Φ, Θ, Ψ), ω_B, Ω. Returns (the plant's
        clock, the vector as a list)."""
        v = self._vec
        self._yaw = float(self._state_row(self._qpos, self._qvel, self._NAN3, 0, self._yaw, v, t, block, r))
        return float(self.data.time), v.tolist()

    def state_row(self, t: float, block: np.ndarray, r: int) -> tuple[PlantState, list]:
        """:attr:`state` and, in the same compiled call, row ``r`` of a result block (C-contiguous float64) gets
        its state columns (as :meth:`read_row`). Returns (the state, its vector as a list of floats)."""
        self.forward()
        v = np.empty(26)
        self._yaw = float(self._state_row(self._qpos, self._qvel, self._sensordata, self._acc_adr, self._yaw, v, t,
                                          block, r))
        return PlantState.from_vector(float(self.data.time), v), v.tolist()

    _NAN3 = np.full(3, np.nan)  # the accelerometer kinematic_state gives (not evaluated)

    def ground_contact_speed(self) -> float | None:
        """Speed [m/s] of the frame while any of its geoms touches another body (a floor), else None.
        Reads the contacts of the last evaluated state."""
        if self.data.ncon == 0:
            return None
        v = self._qvel
        return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])

    def warnings(self) -> dict[str, int]:
        """MuJoCo warnings raised since the last reset, by name (empty when there were none)."""
        out = {}
        for i, w in enumerate(self.data.warning):
            if w.number:
                out[mujoco.mjtWarning(i).name] = int(w.number)
        return out

"""One call per control sample for the reference filter and the controller, writing the sample's row.

:func:`make_fused_step` binds a :class:`~qsim.guidance.ReferenceFilter` (channels x, y, z, Ψ), a
:class:`~qsim.control.Backstepping` and a results block, and returns ``fused(x, target, k, run_position,
run_attitude) -> u_volts`` doing exactly

    ref = filt.reference_step(target)
    cmd = ctrl.step(x, ref, run_position, run_attitude)
    block[k, col:col + ROW_WIDTH] = (*ref.pos, *ref.vel, *ref.acc, ref.yaw, *target, *cmd.u_volts, *cmd.omega_d,
                                     cmd.f, *cmd.T, *cmd.rpy_d, 1.0 if any(cmd.saturated) else 0.0)
    return cmd.u_volts

with the controller's state (Ω_d of the previous sample, holds, counters) and the filter's state updated as
by those calls. When the controller runs ``law.step`` (no overridden law) and the filter has 4 channels this
is one compiled call of :func:`fused`, which chains the same compiled functions; otherwise it is those lines.
"""

from __future__ import annotations

import numpy as np

from qsim import _jit
from qsim._jit import kernel
from qsim.control import law
from qsim.control.layout import step_signature
from qsim.guidance.reference_filter import outputs4, step4

__all__ = ["make_fused_step", "fused", "ROW_WIDTH"]

# columns written: ref position (3), velocity (3), acceleration (3), yaw (1), target (4), u_volts (4),
# omega_d (4), lift (1), torques (3), rpy_d (3), saturated (1)
ROW_WIDTH = 30


@kernel
def fused(w, n, fx, fc, block, k, col, run_position, run_attitude,
          px, py, pz, vx, vy, vz, phi, th, psi, dphi, dth, dpsi, o1, o2, o3, o4, r0, r1, r2, r3):
    """Reference from the filter's outputs, filter step with r, controller step (``law.step``); row k of
    ``block`` gets the ROW_WIDTH columns from ``col``. Returns (u_volts, Ω_d)."""
    if k < 0 or k >= block.shape[0] or col < 0 or col + ROW_WIDTH > block.shape[1]:
        raise IndexError("fused: row or columns outside the block")
    y, yd, ydd = outputs4(fx, fc)
    step4(fx, fc, r0, r1, r2, r3)
    u, od, f, T, rpy_d, _, _, sat = law.step(
        w, n, run_position, run_attitude, px, py, pz, vx, vy, vz, phi, th, psi, dphi, dth, dpsi, o1, o2, o3, o4,
        y[0], y[1], y[2], yd[0], yd[1], yd[2], ydd[0], ydd[1], ydd[2], y[3], yd[3], ydd[3])
    row = block[k]
    row[col], row[col + 1], row[col + 2] = y[0], y[1], y[2]
    row[col + 3], row[col + 4], row[col + 5] = yd[0], yd[1], yd[2]
    row[col + 6], row[col + 7], row[col + 8] = ydd[0], ydd[1], ydd[2]
    row[col + 9] = y[3]
    row[col + 10], row[col + 11], row[col + 12], row[col + 13] = r0, r1, r2, r3
    row[col + 14], row[col + 15], row[col + 16], row[col + 17] = u[0], u[1], u[2], u[3]
    row[col + 18], row[col + 19], row[col + 20], row[col + 21] = od[0], od[1], od[2], od[3]
    row[col + 22] = f
    row[col + 23], row[col + 24], row[col + 25] = T[0], T[1], T[2]
    row[col + 26], row[col + 27], row[col + 28] = rpy_d[0], rpy_d[1], rpy_d[2]
    row[col + 29] = 1.0 if sat[0] or sat[1] or sat[2] or sat[3] else 0.0
    return u, od


def _signature(dtype) -> tuple:
    from numba import types

    s = step_signature(dtype)
    mat, arr = types.float64[:, ::1], types.float64[::1]
    return s[:2] + (mat, arr, mat, types.intp, types.intp) + s[2:4] + (types.float64,) * 20


_ENTRIES: dict = {}  # controller dtype → the entry point (its signature's numba types are built once)


def _entry(dtype):
    e = _ENTRIES.get(dtype)
    if e is None:
        e = _ENTRIES[dtype] = _jit.entry(fused, _signature(dtype))
    return e


def make_fused_step(filt, ctrl, block, col: int):
    """``fused(x, target, k, run_position, run_attitude) -> u_volts`` (see the module docstring).

    ``block``: a C-contiguous float64 array (rows, ≥ col + ROW_WIDTH) that receives row ``k``'s columns
    [col, col + ROW_WIDTH); ``x``: a :class:`~qsim.control.ControlInput`; ``target``: 4 floats (x, y, z, Ψ),
    the filter's input r_k; ``k``: the row. Compiled (or loaded) here."""
    if not isinstance(col, int) or col < 0 or block.ndim != 2 or block.shape[1] < col + ROW_WIDTH:
        raise ValueError(f"make_fused_step: expected a (rows, >= {col} + {ROW_WIDTH}) block and a column >= 0, "
                         f"got shape {getattr(block, 'shape', None)} and column {col!r}")
    one_call = (filt.impl == "fast" and ctrl.impl == "fast" and isinstance(block, np.ndarray)
                and block.dtype == np.float64 and block.flags.c_contiguous)
    if one_call:
        w, n, fx, fc = ctrl._w, ctrl._n, filt._x, filt._c
        kern = fused if _jit.jit_disabled() else _entry(w.dtype)

        def fused_step(x, target, k, run_position, run_attitude):
            u, ctrl._odp = kern(w, n, fx, fc, block, k, col, run_position, run_attitude, *x.position_W,
                                *x.velocity_W, *x.rpy, *x.rpy_rate, *x.rotor_speeds, *target)
            return u

        # what a compiled loop calls fused() with itself (qsim._fly): the controller's state, the filter's, the block,
        # the first column, and the setter of Ω_d of the previous sample (what this closure sets after each call)
        def keep(od):
            ctrl._odp = od

        fused_step.parts = (w, n, fx, fc, block, col, keep)
        return fused_step

    if hasattr(filt, "load"):
        filt.load()  # its compiled calls now, not in the first step

    def fused_step_composed(x, target, k, run_position, run_attitude):
        ref = filt.reference_step(target) if filt.impl != "python" else None  # the filter or a trajectory
        if ref is None:
            from qsim.guidance.reference import Reference
            ref = Reference.from_filter(filt.outputs())
            filt.step(target)
        cmd = ctrl.step(x, ref, run_position, run_attitude)
        block[k, col:col + ROW_WIDTH] = (*ref.pos, *ref.vel, *ref.acc, ref.yaw, *target, *cmd.u_volts, *cmd.omega_d,
                                         cmd.f, *cmd.T, *cmd.rpy_d, 1.0 if any(cmd.saturated) else 0.0)
        return cmd.u_volts

    return fused_step_composed

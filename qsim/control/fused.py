"""One call per control sample for the reference filter and the controller, writing the sample's row.

:func:`make_fused_step` binds a :class:`~qsim.guidance.ReferenceFilter` (channels x, y, z, Ψ), a
:class:`~qsim.control.Backstepping` and a results block, and returns ``fused(x, target, k, run_position,
run_attitude) -> u_volts`` doing exactly

    ref = Reference.from_filter(filt.outputs()); filt.step(target)
    cmd = ctrl.step(x, ref, run_position, run_attitude)
    block[k, col:col + ROW_WIDTH] = (*ref.pos, *ref.vel, *ref.acc, ref.yaw, *target, *cmd.u_volts, *cmd.omega_d,
                                     cmd.f, *cmd.T, *cmd.rpy_d, 1.0 if any(cmd.saturated) else 0.0)
    return cmd.u_volts

with the controller's state (Ω_d of the previous sample, holds, counters) and the filter's state updated as
by those calls. When the filter and the controller both run their compiled paths (float64, ``impl="fast"``)
this is one call of the kernel ``fused`` of ``qsim/control/_kernels.py``, bit-identical to the lines above
(``tests/unit/test_control_kernel.py``); otherwise (float32, ``impl="python"``) it is those lines.
"""

from __future__ import annotations

import numpy as np

from qsim.control import _kernels
from qsim.control._kernels import ROW_WIDTH
from qsim.control.backstepping import Backstepping, Reference

__all__ = ["make_fused_step", "ROW_WIDTH"]


def make_fused_step(filt, ctrl: Backstepping, block, col: int):
    """``fused(x, target, k, run_position, run_attitude) -> u_volts`` (see the module docstring).

    ``block``: a C-contiguous float64 array (rows, ≥ col + ROW_WIDTH) that receives row ``k``'s columns
    [col, col + ROW_WIDTH); ``x``: a :class:`~qsim.control.ControlInput`; ``target``: 4 floats (x, y, z, Ψ),
    the filter's input r_k; ``k``: the row. Compiled (and warmed) here when the filter and the controller
    both run their compiled paths and ``block`` is a C-contiguous float64 2-D array."""
    if not isinstance(col, int) or col < 0 or block.ndim != 2 or block.shape[1] < col + ROW_WIDTH:
        raise ValueError(f"make_fused_step: expected a (rows, >= {col} + {ROW_WIDTH}) block and a column >= 0, "
                         f"got shape {getattr(block, 'shape', None)} and column {col!r}")
    fast = (_kernels.AVAILABLE and filt.impl == "fast" and ctrl.impl == "fast" and isinstance(block, np.ndarray)
            and block.dtype == np.float64 and block.flags.c_contiguous)
    if fast:
        kern = _kernels.compiled("fused")
        w, fx, fc = ctrl._w, filt._x, filt._c

        def fused_step(x, target, k, run_position, run_attitude):
            u, ctrl._odp = kern(w, fx, fc, block, k, col, run_position, run_attitude, *x.position_W,
                                *x.velocity_W, *x.rpy, *x.rpy_rate, *x.rotor_speeds, *target)
            return u

        return fused_step

    def fused_step_python(x, target, k, run_position, run_attitude):
        ref = Reference.from_filter(filt.outputs())
        filt.step(target)
        cmd = ctrl.step(x, ref, run_position, run_attitude)
        block[k, col:col + ROW_WIDTH] = (*ref.pos, *ref.vel, *ref.acc, ref.yaw, *target, *cmd.u_volts, *cmd.omega_d,
                                         cmd.f, *cmd.T, *cmd.rpy_d, 1.0 if any(cmd.saturated) else 0.0)
        return cmd.u_volts

    return fused_step_python

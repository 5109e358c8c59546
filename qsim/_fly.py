"""The true-state loop's control periods in one compiled call: :func:`fly_true` (``ClosedLoop``'s fast path).

On the true state (no sensors, no estimator, no link, no acquisition window) the paper's loop is, per control
period from the control instant of sample k (docs/equations.md §2.5.7): the path tracker's switch (62)-(63) on
the state, the reference filter and the backstepping controller (``qsim.control.fused.fused``: row k's reference
and command columns), the voltages held (the drivers' clipping, ``plant._kernels.hold4``), the physics over the
period (``mj_step`` n times, the forces in MuJoCo's control callback: ``plant._step.mj_step_n``), then row k + 1's
state read and written (``plant._kernels.state_row``) and the termination predicates on it
(``checks.state_verdict``). :func:`fly_true` chains exactly those compiled functions, so an edit of any of them
changes what it flies; ``ClosedLoop`` takes it only for the blocks it is built from (the built-in MuJoCo plant,
path tracker, reference filter and controller, float64) and flies every other loop, plugins included, block by
block through the same seam. The series are bit-identical to the block-by-block loop's (tested), interpreted
(``NUMBA_DISABLE_JIT=1``) as compiled.

It stops at the start of period ``k_end`` (the plant at t_k, not yet read: the loop then checks the finished rows,
reads the plant and forms the controller input as the block-by-block loop does) or at a row whose state meets a
termination predicate (the loop names the reason). The plant's ground contact is not evaluated: the fast path
flies only a model on which no contact can arise (``MujocoPlant.constraint_free``).
"""

from __future__ import annotations

import numpy as np

from qsim._jit import kernel
from qsim.checks import state_verdict
from qsim.control.fused import fused
from qsim.guidance.path_tracker import switch
from qsim.plant._kernels import hold4, state_row
from qsim.plant._step import mj_forward, mj_step_n

__all__ = ["fly_true", "fly_true_signature", "STOPPED", "VERDICT", "OBSERVED"]

STOPPED, VERDICT, OBSERVED = 0, 1, 2  # fly_true's status: at the start of period k_end / at a row meeting a
# predicate / at a row read for the sensors


@kernel
def fly_true(m, d, nstep, qpos, qvel, sens, acc_adr, nan3, uarr, lo, hi, clock, flags, flags_step, flags_fwd, vec,
             yaw, sensors, x, w, n, fx, fc, block, col, base, k, k_end, n_pos, n_att, Ts, clock_tol,
             wp, lam_seg, dzeta0, dpsi0, st, events, out):
    """Control periods k, k + 1, … from the control instant of sample k (``x``: the controller's input, 16
    floats: ζ, ζ̇, η, η̇, Ω) to the start of period ``k_end`` (> k), or to the first row meeting a termination
    predicate, or (``sensors``) to the next row read.

    Physics: the MjModel/MjData at addresses ``m``, ``d``, ``nstep`` steps per period, ``qpos``/``qvel`` their
    views, ``uarr`` the voltages the plant holds (clipped to [lo, hi]), ``clock`` a view of the plant's time,
    ``flags`` of its stage flags (``flags_step`` while stepping, ``flags_fwd`` for a forward pass). Each row's
    state goes to ``vec`` (``state_row``'s 26 fields; ``yaw``: the continuous Ψ it continues): with ``sensors``
    after a forward pass (the accelerometer at ``acc_adr`` of ``sens``), and the call then stops (OBSERVED: the
    sensors and the estimator form the next input); else kinematically (``nan3``) and the state is the next
    input. Controller and filter: ``w``, ``n``, ``fx``, ``fc`` (``fused``'s), the rows go to ``block`` (row =
    sample − ``base``), command columns from ``col``; the position and attitude loops run when k % ``n_pos``
    (``n_att``) is 0. Tracker: waypoints ``wp``, ``lam_seg``, thresholds, state ``st`` (``switch``'s).
    ``events`` (≥ one row per waypoint, 2 columns) receives (sample, waypoint) of each switch. ``out`` (11,)
    receives the last command u (4), its Ω_d (4), the continuous Ψ, the number of events and 1.0 when the
    plant ended with a forward pass (else 0.0).

    Returns (sample, status): (k_end, STOPPED), or (the row's sample, VERDICT or OBSERVED) with ``vec`` that
    row's state vector."""
    ne = 0
    status = STOPPED
    u = (0.0, 0.0, 0.0, 0.0)
    od = (0.0, 0.0, 0.0, 0.0)
    fresh = 0.0
    while True:
        i = switch(wp, lam_seg, dzeta0, dpsi0, st, x[0], x[1], x[2], x[8])
        if st[3] >= 0.0:
            events[ne, 0] = k
            events[ne, 1] = st[3]
            ne += 1
        u, od = fused(w, n, fx, fc, block, k - base, col, k % n_pos == 0, k % n_att == 0,
                      x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9], x[10], x[11],
                      x[12], x[13], x[14], x[15], wp[i, 0], wp[i, 1], wp[i, 2], wp[i, 3])
        hold4(u, lo, hi, uarr)
        flags[0] = flags_step
        mj_step_n(m, d, nstep)
        k += 1
        if k >= k_end:
            break
        t = k * Ts
        if sensors:
            flags[0] = flags_fwd
            mj_forward(m, d)
            fresh = 1.0
            yaw = state_row(qpos, qvel, sens, acc_adr, yaw, vec, t, block, k - base)
        else:
            yaw = state_row(qpos, qvel, nan3, 0, yaw, vec, t, block, k - base)
        if state_verdict(clock[0], t, clock_tol, vec[0], vec[1], vec[2], vec[3], vec[4], vec[5], vec[6], vec[7],
                         vec[8]) != 0:
            status = VERDICT
            break
        if sensors:
            status = OBSERVED
            break
        for j in range(9):  # the true state is the next input (ControlInput's fields of the state vector)
            x[j] = vec[j]
        for j in range(3):
            x[9 + j] = vec[16 + j]
        for j in range(4):
            x[12 + j] = vec[12 + j]
    for j in range(4):
        out[j] = u[j]
        out[4 + j] = od[j]
    out[8] = yaw
    out[9] = ne
    out[10] = fresh if status != STOPPED else 0.0
    return k, status


def fly_true_signature() -> tuple:
    """The argument types of :func:`fly_true` (for ``qsim._jit.entry``): a float64 controller."""
    from numba import types

    from qsim.control.layout import step_signature

    f, i, v, mat = types.float64, types.intp, types.float64[::1], types.float64[:, ::1]
    w, n = step_signature(np.float64)[:2]
    return ((types.int64, types.int64, i, v, v, v, types.int64, v, v, f, f, v, types.int32[::1], types.int32,
             types.int32, v, f, types.boolean, v)
            + (w, n, mat, v, mat, i, i, i, i, i, i, f, f)
            + (mat, v, f, f, v, mat, v))

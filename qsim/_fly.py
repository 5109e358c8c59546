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

import math

import numpy as np

from qsim._jit import kernel
from qsim.checks import state_verdict
from qsim.control.fused import fused
from qsim.estimation._kernels import fuse, imu_record, imu_step, interval, record
from qsim.guidance.path_tracker import switch
from qsim.link_rows import (L_ACQ, L_CAP, L_DELIV, L_HELD, L_JIT, L_LAT, L_NF, L_ON, L_P0, L_PEND, L_REJ, L_SENT,
                            L_TM, L_UI, L_ULEN, L_V)
from qsim import _jit, link_rows
from qsim.plant._kernels import hold4, state_row
from qsim.plant._step import mj_forward, mj_step_n
from qsim.plant.base import whole_steps
from qsim.sensors._kernels import B_OUT, due, imu_sample, tachometer_sample, vision_sample

__all__ = ["fly_true", "fly_sensors", "fly_links", "fly_true_signature", "cascade_instant", "link_instant", "STOPPED",
           "VERDICT", "OBSERVED", "PERIOD"]

if _jit.AVAILABLE:  # link_rows' functions compiled where a kernel calls them (the module itself imports no numba)
    from numba.extending import overload

    @overload(link_rows.poll)
    def _poll(t: float, acq: float):  # (the parameters as poll declares them: numba compares them)
        return link_rows.poll

draw_free_poll = kernel(link_rows.draw_free_poll)

STOPPED, VERDICT, OBSERVED, PERIOD = 0, 1, 2, 3  # fly_true's status: at the start of period k_end / at a row
# meeting a predicate / at a row read for the sensors / (fly_links) at a control instant whose period the blocks fly
GO = -1  # next_row: the row is read and meets no predicate (the loop goes on)


@kernel
def command(x, w, n, fx, fc, block, col, base, k, n_pos, n_att, wp, lam_seg, dzeta0, dpsi0, st, events, ne):
    """Sample k's command from its control instant (``x``: the controller's input): the tracker's switch (an event
    goes to ``events`` row ``ne``), the filter and the controller (row k − ``base`` of ``block``). Returns (u, Ω_d,
    the number of events)."""
    i = switch(wp, lam_seg, dzeta0, dpsi0, st, x[0], x[1], x[2], x[8])
    if st[3] >= 0.0:
        events[ne, 0] = k
        events[ne, 1] = st[3]
        ne += 1
    u, od = fused(w, n, fx, fc, block, k - base, col, k % n_pos == 0, k % n_att == 0,
                  x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9], x[10], x[11],
                  x[12], x[13], x[14], x[15], wp[i, 0], wp[i, 1], wp[i, 2], wp[i, 3])
    return u, od, ne


@kernel
def period(m, d, nstep, uarr, lo, hi, flags, flags_step, x, w, n, fx, fc, block, col, base, k, n_pos, n_att,
           wp, lam_seg, dzeta0, dpsi0, st, events, ne):
    """The rest of period k from its control instant: the command (:func:`command`), the drivers' clipping, the
    physics over the period. Returns (u, Ω_d, the number of events)."""
    u, od, ne = command(x, w, n, fx, fc, block, col, base, k, n_pos, n_att, wp, lam_seg, dzeta0, dpsi0, st, events,
                        ne)
    hold4(u, lo, hi, uarr)
    flags[0] = flags_step
    mj_step_n(m, d, nstep)
    return u, od, ne


@kernel
def read(qpos, qvel, sens, acc_adr, yaw, vec, t, block, r, clock, clock_tol):
    """Row r's state read into ``vec`` and ``block`` (``state_row``) and whether it meets a termination predicate
    (``state_verdict``). Returns (the continuous Ψ, that verdict)."""
    yaw = state_row(qpos, qvel, sens, acc_adr, yaw, vec, t, block, r)
    return yaw, state_verdict(clock[0], t, clock_tol, vec[0], vec[1], vec[2], vec[3], vec[4], vec[5], vec[6],
                              vec[7], vec[8]) != 0


@kernel
def next_row(m, d, flags, flags_fwd, qpos, qvel, sens, acc_adr, nan3, yaw, vec, block, base, k, k_end, Ts, clock,
             clock_tol, forward):
    """After period k: k + 1, and unless that is ``k_end`` (the plant at t_k_end, not read) row k + 1 read
    (:func:`read`; ``forward``: after a forward pass, the sensors' accelerometer at ``acc_adr`` of ``sens``, the
    stages ``flags_fwd``; else kinematically, the accelerometer ``nan3``). Returns (k + 1, the continuous Ψ,
    STOPPED at k_end, VERDICT at a row meeting a termination predicate, else GO)."""
    k += 1
    if k >= k_end:
        return k, yaw, STOPPED
    if forward:
        flags[0] = flags_fwd
        mj_forward(m, d)
        yaw, bad = read(qpos, qvel, sens, acc_adr, yaw, vec, k * Ts, block, k - base, clock, clock_tol)
    else:
        yaw, bad = read(qpos, qvel, nan3, 0, yaw, vec, k * Ts, block, k - base, clock, clock_tol)
    return k, yaw, VERDICT if bad else GO


@kernel
def finish(out, u, od, yaw, ne, fresh):
    """``out`` = the last command u (4), its Ω_d (4), the continuous Ψ, the number of events, whether the plant
    ended with a forward pass."""
    for j in range(4):
        out[j] = u[j]
        out[4 + j] = od[j]
    out[8] = yaw
    out[9] = ne
    out[10] = fresh


@kernel
def fly_true(m, d, nstep, qpos, qvel, sens, acc_adr, nan3, uarr, lo, hi, clock, flags, flags_step, flags_fwd, vec,
             yaw, x, w, n, fx, fc, block, col, base, k, k_end, n_pos, n_att, Ts, clock_tol,
             wp, lam_seg, dzeta0, dpsi0, st, events, out):
    """Control periods k, k + 1, … of the true-state loop from the control instant of sample k (``x``: the
    controller's input, 16 floats: ζ, ζ̇, η, η̇, Ω) to the start of period ``k_end`` (> k), or to the first row
    meeting a termination predicate.

    Physics: the MjModel/MjData at addresses ``m``, ``d``, ``nstep`` steps per period, ``qpos``/``qvel`` their
    views, ``uarr`` the voltages the plant holds (clipped to [lo, hi]), ``clock`` a view of the plant's time,
    ``flags`` of its stage flags (``flags_step`` while stepping). Each row's state goes to ``vec``
    (``state_row``'s 26 fields, read kinematically: the accelerometer ``nan3``; ``yaw``: the continuous Ψ it
    continues) and is the next input. Controller and filter: ``w``, ``n``, ``fx``, ``fc`` (``fused``'s), the
    rows go to ``block`` (row = sample − ``base``), command columns from ``col``; the position and attitude
    loops run when k % ``n_pos`` (``n_att``) is 0. Tracker: waypoints ``wp``, ``lam_seg``, thresholds, state
    ``st`` (``switch``'s). ``events`` (≥ one row per waypoint, 2 columns) receives (sample, waypoint) of each
    switch. ``out`` (11,): see :func:`finish`. (``sens``, ``acc_adr``, ``flags_fwd``: as :func:`fly_sensors`
    takes them, not read.)

    Returns (sample, status): (k_end, STOPPED), or (the row's sample, VERDICT) with ``vec`` that row's state."""
    ne = 0
    status = STOPPED
    u = od = (0.0, 0.0, 0.0, 0.0)
    while True:
        u, od, ne = period(m, d, nstep, uarr, lo, hi, flags, flags_step, x, w, n, fx, fc, block, col, base, k,
                           n_pos, n_att, wp, lam_seg, dzeta0, dpsi0, st, events, ne)
        k, yaw, status = next_row(m, d, flags, flags_fwd, qpos, qvel, sens, acc_adr, nan3, yaw, vec, block, base, k,
                                  k_end, Ts, clock, clock_tol, False)
        if status != GO:
            break
        for j in range(9):  # the true state is the next input (ControlInput's fields of the state vector)
            x[j] = vec[j]
        for j in range(3):
            x[9 + j] = vec[16 + j]
        for j in range(4):
            x[12 + j] = vec[12 + j]
    finish(out, u, od, yaw, ne, 0.0)
    return k, status


@kernel
def fly_sensors(m, d, nstep, qpos, qvel, sens, acc_adr, nan3, uarr, lo, hi, clock, flags, flags_step, flags_fwd,
                vec, yaw, x, w, n, fx, fc, block, col, base, k, k_end, n_pos, n_att, Ts, clock_tol,
                wp, lam_seg, dzeta0, dpsi0, st, events, out,
                cascade, srate, stol, slast, srole, gyro_adr, nz_i, bi, dz_i, nz_t, dz_t, c_t, nz_v, dz_v, c_v,
                idx, X, C, S, R, OUT, Bv, H, seam_base, e0, u0, bk, tout, vout):
    """:func:`fly_true` with the sensors and an estimator: each row is read after a forward pass (the
    accelerometer at ``acc_adr`` of ``sens``, the stages ``flags_fwd``), and the call stops there (OBSERVED:
    the sensors and the estimator form the next input), unless ``cascade`` and the instant is one the cascade
    seam's one-call path takes, which :func:`cascade_instant` does here (the rest of the arguments); ``x`` is
    then its input and the periods go on. ``out[10]`` is 1.0 when the call stopped at a row read (the plant at
    its forward pass). Returns (k_end, STOPPED), or (the row's sample, VERDICT or OBSERVED).

    (Its loop starts as :func:`fly_true`'s; they are two kernels so that a true-state run loads 0.18 MB of
    machine code, not the 0.64 MB this one takes with the cascade's instant inlined: 20 ms of start-up.)"""
    ne = 0
    status = STOPPED
    u = od = (0.0, 0.0, 0.0, 0.0)
    while True:
        u, od, ne = period(m, d, nstep, uarr, lo, hi, flags, flags_step, x, w, n, fx, fc, block, col, base, k,
                           n_pos, n_att, wp, lam_seg, dzeta0, dpsi0, st, events, ne)
        k, yaw, status = next_row(m, d, flags, flags_fwd, qpos, qvel, sens, acc_adr, nan3, yaw, vec, block, base, k,
                                  k_end, Ts, clock, clock_tol, True)
        if status != GO:
            break
        t = k * Ts
        if not (cascade and cascade_instant(t, k - base - seam_base, vec, sens, gyro_adr, srate, stol, slast, srole,
                                            nz_i, bi, dz_i, nz_t, dz_t, c_t, nz_v, dz_v, c_v, idx, X, C, S, R, OUT,
                                            Bv, H, e0, u0, bk, od, x, tout, vout)):
            status = OBSERVED
            break
    finish(out, u, od, yaw, ne, 0.0 if status == STOPPED else 1.0)
    return k, status


# bk, the cascade's bookkeeping between instants (CascadeSeam.compiled_instant reads and writes it)
BK_HAS_LAST, BK_LAST_T, BK_LAST_V = 0, 1, 2  # the newest IMU sample: (t, six readings)
BK_HAS_TP, BK_TP, BK_SAMPLES, BK_UPDATES = 8, 9, 10, 11  # T of the previous sample, samples, vision updates
BK_HAS_LU, BK_LU_T, BK_SEEN = 12, 13, 14  # the time of the newest fusion, the updates the ring row has seen
BK_HAS_OM, BK_OM, BK_HOVER, BK_USE_ODP, BK_REJECTED = 15, 16, 20, 24, 25  # Ω_m, the hover speed, counts
BK_RN, BK_HLEN, BK_RN0 = 26, 27, 28  # with the replay history (link_instant): the ring's next counter, the
# history's entries, the ring's counter when the call began (a call adds fewer entries than the ring has rows)
BK_SIZE = 29
# HIST, the replay history's entries as link_instant keeps them (row: ring counter % ring rows): t, the IMU
# sample's six readings, T_prev after it, the number of vision samples fused at it, then each (t_measured, ζ, η)
HI_T, HI_V, HI_TP, HI_NV, HI_VIS, HI_MAXVIS = 0, 1, 7, 8, 9, 3
HI_SIZE = HI_VIS + 7 * HI_MAXVIS


@kernel
def due_alone(t, r, vec, sens, gyro_adr, srate, stol, slast, srole, nz_i, nz_t, nz_v, idx, H):
    """Which sensors are due at t when the cascade's instant can be taken in the call (:func:`cascade_instant`,
    :func:`link_instant`): the IMU first (``sensors._kernels.due`` of slot j's rate, tolerance and last sample
    ``slast[j]``; ``srole``: 0 IMU, 1 camera, 2 tachometer, −1 another sensor), the camera and the tachometer at
    most besides it, their noise rows at hand (``idx``: the next row of the IMU's, the tachometer's and the
    camera's blocks), finite inputs (a reading that would not be finite: the blocks count it), a free row ``r``
    of the covariance ring ``H``. Returns −1 when the instant is the blocks', else 2 × (the camera due) + (the
    tachometer due)."""
    imu_due, tach_due, vis_due = False, False, False
    for j in range(srate.shape[0]):
        if due(t, srate[j], stol[j], slast[j]) >= 0:
            role = srole[j]
            if role < 0 or (role > 0 and not imu_due):  # another sensor, or the IMU not the first due
                return -1
            if role == 0:
                imu_due = True
            elif role == 1:
                vis_due = True
            else:
                tach_due = True
    if not imu_due or r >= H.shape[0] or idx[0] >= nz_i.shape[0]:
        return -1
    if (tach_due and idx[1] >= nz_t.shape[0]) or (vis_due and idx[2] >= nz_v.shape[0]):
        return -1
    chk = sens[gyro_adr] + sens[gyro_adr + 1] + sens[gyro_adr + 2] + vec[19] + vec[20] + vec[21]
    if tach_due:
        chk += vec[12] + vec[13] + vec[14] + vec[15]
    if vis_due:
        chk += vec[0] + vec[1] + vec[2] + vec[6] + vec[7] + vec[8]
    if not math.isfinite(chk):
        return -1
    return (2 if vis_due else 0) + (1 if tach_due else 0)


@kernel
def take_due(t, srate, stol, slast):
    """The due slots' samples taken at t (``slast[j]``: the sample's index, as the poll records it)."""
    for j in range(srate.shape[0]):
        kk = due(t, srate[j], stol[j], slast[j])
        if kk >= 0:
            slast[j] = kk


@kernel
def control_input(x, OUT, bk, od):
    """``x`` = the controller's input after an instant: the estimator's outputs, then Ω_m (the tachometer's last
    sample), or the previous Ω_d ``od`` where the loop hands it, or the hover speed."""
    for j in range(12):
        x[j] = OUT[j]
    for j in range(4):
        if bk[BK_HAS_OM] != 0.0:
            x[12 + j] = bk[BK_OM + j]
        elif bk[BK_USE_ODP] != 0.0:
            x[12 + j] = od[j]
        else:
            x[12 + j] = bk[BK_HOVER + j]


@kernel
def cascade_instant(t, r, vec, sens, gyro_adr, srate, stol, slast, srole, nz_i, bi, dz_i, nz_t, dz_t, c_t,
                    nz_v, dz_v, c_v, idx, X, C, S, R, OUT, Bv, H, e0, u0, bk, od, x, tout, vout):
    """The control instant at t of the cascade seam's one-call path (``CascadeSeam._due_alone`` and
    ``_consume_one_call``: the IMU due, the tachometer and the camera at most besides it), done here when every
    sample it takes is at hand: the sensors' schedule (``sensors._kernels.due`` of slot j's rate, tolerance and
    last sample ``slast[j]``; ``srole``: 0 IMU, 1 camera, 2 tachometer, −1 another sensor), their noise rows
    (``idx``: the next row of the IMU's, the tachometer's and the camera's blocks), finite inputs, a free row
    ``r`` in the covariance ring (``H``). Then the tachometer's and the camera's samples
    (``sensors._kernels``), the IMU's with the predict, the frame's fusion and the row (``imu_record``) and the
    bookkeeping of ``bk`` (``BK_*``); ``x`` becomes the controller's input (the estimator's outputs, Ω_m or the
    previous Ω_d ``od`` or the hover speed). Returns False, having changed nothing, when the instant is left to
    the blocks."""
    if bk[BK_HAS_LAST] != 0.0 and not t > bk[BK_LAST_T]:
        return False
    due_now = due_alone(t, r, vec, sens, gyro_adr, srate, stol, slast, srole, nz_i, nz_t, nz_v, idx, H)
    if due_now < 0:
        return False
    tach_due, vis_due = due_now % 2 == 1, due_now >= 2
    take_due(t, srate, stol, slast)  # the instant is taken: the due slots' samples are taken
    if tach_due:
        if tachometer_sample(nz_t, idx[1], dz_t, False, vec[12], vec[13], vec[14], vec[15], c_t, tout):
            bk[BK_HAS_OM] = 1.0
            for j in range(4):
                bk[BK_OM + j] = tout[j]
        idx[1] += 1
    frame = False
    if vis_due:
        frame = vision_sample(nz_v, idx[2], dz_v, False, vec[0], vec[1], vec[2], vec[6], vec[7], vec[8], c_v, vout)
        idx[2] += 1
    has_last = bk[BK_HAS_LAST] != 0.0
    T, Tp1 = 0.0, 1.0
    if has_last:
        T, Tp1 = interval(t - bk[BK_LAST_T], bk[BK_HAS_TP] != 0.0, bk[BK_TP])
    last = (bk[BK_LAST_V], bk[BK_LAST_V + 1], bk[BK_LAST_V + 2], bk[BK_LAST_V + 3], bk[BK_LAST_V + 4],
            bk[BK_LAST_V + 5]) if has_last else (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    pos, att = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    if frame:
        bk[BK_UPDATES] += 1.0
        bk[BK_HAS_LU] = 1.0
        bk[BK_LU_T] = t
        pos, att = (vout[0], vout[1], vout[2]), (vout[3], vout[4], vout[5])
    fused = bk[BK_UPDATES] != bk[BK_SEEN]
    bk[BK_SEEN] = bk[BK_UPDATES]
    code, vals = imu_record(sens, gyro_adr, vec[19:22], nz_i, idx[0], bi, dz_i, False, X, C, S, last, has_last, T,
                            Tp1, R, frame, pos, att, OUT, Bv, r, e0, H, fused, u0)
    idx[0] += 1
    if code == 1:
        if has_last:
            bk[BK_HAS_TP] = 1.0
            bk[BK_TP] = T
        bk[BK_HAS_LAST] = 1.0
        bk[BK_LAST_T] = t
        for j in range(6):
            bk[BK_LAST_V + j] = vals[j]
        bk[BK_SAMPLES] += 1.0
    elif code == 2:
        bk[BK_REJECTED] += 1.0
    control_input(x, OUT, bk, od)
    return True


# the physics steps of h in dt as MujocoPlant.step counts them, or −1 where it would raise (the blocks then fly the
# instant and raise its error)
steps = kernel(whole_steps)


@kernel
def link_open(LS, j, t, nf, by):
    """The poll at which a message of ``nf`` frames sent at t on link row j (``qsim.link_rows.L_*``) arrives whole, when
    ``Link.send`` would take its whole-message path for it with no draw of its own: nothing in flight, every
    frame's poll the same whatever its jitter draw, the draws at hand in the link's buffer, the mailboxes enough;
    and it arrives by ``by``. Else −1 (the blocks send it)."""
    if LS[j, L_PEND] != 0.0:
        return -1.0
    p0 = draw_free_poll(t, LS[j, L_LAT], LS[j, L_JIT], LS[j, L_ACQ], LS[j, L_ULEN] - LS[j, L_UI], nf)
    if p0 < 0.0 or nf > LS[j, L_CAP] or p0 > by + 1e-9:
        return -1.0
    return p0


@kernel
def link_send(LS, j, p0, tm, src, nv):
    """``Link.send``'s whole-message path on row j for a message :func:`link_open` gave the poll ``p0``: its
    frames' jitter draws consumed (not read: every one leaves the frame at p0), the values ``src[0:nv]`` rounded to
    float32 as the frames carry them (IEEE round to nearest, ±inf beyond the range, as ``struct`` with
    ``Link``'s overflow rule)."""
    nf = (nv + 1) // 2
    if LS[j, L_JIT] != 0.0:
        LS[j, L_UI] += nf
    LS[j, L_SENT] += 1.0
    LS[j, L_PEND] = 1.0
    LS[j, L_P0] = p0
    LS[j, L_TM] = tm
    LS[j, L_NF] = nf
    for i in range(nv):
        LS[j, L_V + i] = np.float32(src[i])


@kernel
def link_take(LS, j, t, nv):
    """``Link.receive(t)`` on row j: whether a message arrived by t (then delivered) and its values are finite
    (one that is not is counted rejected; either way, no message counts held, as the cascade seam routes them)."""
    if LS[j, L_ON] == 0.0:
        return False
    if LS[j, L_PEND] != 0.0 and LS[j, L_P0] <= t + 1e-9:
        LS[j, L_PEND] = 0.0
        LS[j, L_DELIV] += 1.0
        ok = True
        for i in range(nv):
            if not math.isfinite(LS[j, L_V + i]):
                ok = False
        if ok:
            return True
        LS[j, L_REJ] += 1.0
    LS[j, L_HELD] += 1.0
    return False


@kernel
def fly_links(m, d, nstep, qpos, qvel, sens, acc_adr, nan3, uarr, lo, hi, clock, flags, flags_step, flags_fwd,
              vec, yaw, x, w, n, fx, fc, block, col, base, k, k_end, n_pos, n_att, Ts, clock_tol,
              wp, lam_seg, dzeta0, dpsi0, st, events, out,
              cascade, srate, stol, slast, srole, gyro_adr, nz_i, bi, dz_i, nz_t, dz_t, c_t, nz_v, dz_v, c_v,
              idx, X, C, S, R, OUT, Bv, H, seam_base, e0, u0, bk, tout, vout,
              LS, uh, ub, cd, h, replay, lim, HIST):
    """:func:`fly_sensors` over CAN links with an acquisition window (the control instant ``cd`` after the row's
    time): the paper's cascade, each sensor path a CAN link on its whole-message path (``LS`` rows 0-2: IMU,
    camera, tachometer; ``qsim.link_rows.L_*``), the motor link row 3 (or none: L_ON 0). Per period from the control
    instant t + cd of sample k: the command (:func:`command`), sent on the motor link (:func:`link_send`), the
    plant with the voltages it holds (``uh``: the last command delivered) to its arrival, then with it to the
    period's end (``ClosedLoop``'s ``_advance``); row k + 1 read; its instant (:func:`link_instant`: the samples
    sent at the row's time, the plant through the window, what arrived routed to the cascade at the control
    instant). It stops where the blocks must fly: at the start of period ``k_end`` (STOPPED), a row meeting a
    predicate (VERDICT), a row whose instant :func:`link_instant` does not take (OBSERVED), or a control instant
    whose command the motor link cannot send on its whole-message path (PERIOD: the instant done, ``x`` its input,
    the period the blocks'). ``out[0:4]`` is the voltages held, ``ub`` scratch (4)."""
    ne = 0
    status = STOPPED
    od = (0.0, 0.0, 0.0, 0.0)
    ml = LS[3, L_ON] != 0.0
    while True:
        tc = k * Ts + cd  # the loop's t + off, the period's end t0 + (Ts - off) (_advance)
        t1 = tc + (Ts - cd)
        p0, n1 = tc, 0
        if ml:
            p0 = link_open(LS, 3, tc, 2, t1)
            if p0 < 0.0:
                status = PERIOD
                break
            if p0 > tc + 1e-9:
                n1 = steps(p0 - tc, h)
        n2 = steps(t1 - p0, h) if t1 - p0 > 1e-9 else 0
        if n1 < 0 or n2 < 0:
            status = PERIOD
            break
        u, od, ne = command(x, w, n, fx, fc, block, col, base, k, n_pos, n_att, wp, lam_seg, dzeta0, dpsi0, st,
                            events, ne)
        for j in range(4):
            ub[j] = u[j]
        flags[0] = flags_step
        if ml:
            link_send(LS, 3, p0, tc, ub, 4)
            mj_step_n(m, d, n1)  # the voltages held until the command arrives
            link_take(LS, 3, p0, 0)
            for j in range(4):
                uh[j] = LS[3, L_V + j]
        else:
            for j in range(4):
                uh[j] = ub[j]
        hold4((uh[0], uh[1], uh[2], uh[3]), lo, hi, uarr)
        mj_step_n(m, d, n2)
        k, yaw, status = next_row(m, d, flags, flags_fwd, qpos, qvel, sens, acc_adr, nan3, yaw, vec, block, base, k,
                                  k_end, Ts, clock, clock_tol, True)
        if status != GO:
            break
        t = k * Ts
        if not link_instant(t, k - base - seam_base, t + cd, vec, sens, gyro_adr, srate, stol, slast, srole,
                            nz_i, bi, dz_i, nz_t, dz_t, c_t, nz_v, dz_v, c_v, idx, X, C, S, R, OUT, Bv, H, e0, u0,
                            bk, od, x, tout, vout, m, d, flags, flags_step, h, LS, replay, lim, HIST):
            status = OBSERVED
            break
    finish(out, (uh[0], uh[1], uh[2], uh[3]), od, yaw, ne, 1.0 if status == VERDICT or status == OBSERVED else 0.0)
    return k, status


@kernel
def link_instant(t, r, tc, vec, sens, gyro_adr, srate, stol, slast, srole, nz_i, bi, dz_i, nz_t, dz_t, c_t,
                 nz_v, dz_v, c_v, idx, X, C, S, R, OUT, Bv, H, e0, u0, bk, od, x, tout, vout, m, d, flags,
                 flags_step, h, LS, replay, lim, HIST):
    """The instant of row r at t over CAN links, as the blocks fly it (``CascadeSeam.sample`` at t, the plant
    through the acquisition window to ``tc``, ``CascadeSeam.consume`` at tc), done here when every step is one
    this call can take: the IMU due (the camera and the tachometer at most besides it), their noise rows at hand,
    finite inputs, a newer IMU sample than the last, a free row of the covariance ring, room in the replay
    history (``replay``: its entries in ``HIST``, ``bk[BK_RN]``, ``bk[BK_HLEN]``, the window ``lim``), and each
    sample's link able to take it whole and deliver it by tc (:func:`link_open`). Then the samples (the
    ``sensors._kernels`` of :func:`cascade_instant`) are sent, the plant steps to tc, and what arrived goes to the
    cascade in route order, as ``CascadeEstimator.imu_values`` and ``vision_values`` take it (the predict with the
    ring's slot, the fusion, the history), the tachometer's speeds to the controller; the row
    (``_kernels.record``) and the controller's input ``x``. Returns False, having changed nothing, when the
    instant is left to the blocks."""
    if bk[BK_HAS_LAST] == 0.0 or not t > bk[BK_LAST_T]:
        return False
    due_now = due_alone(t, r, vec, sens, gyro_adr, srate, stol, slast, srole, nz_i, nz_t, nz_v, idx, H)
    if due_now < 0:
        return False
    tach_due, vis_due = due_now % 2 == 1, due_now >= 2
    n_pre = steps(tc - t, h)  # the acquisition window (_advance from t + 0.0)
    cap = R.shape[0]
    if n_pre < 0 or (replay and (bk[BK_HLEN] >= cap or bk[BK_RN] - bk[BK_RN0] >= cap - 1)):
        return False
    if replay and vis_due and bk[BK_HLEN] > 0.0 and HIST[int(bk[BK_RN] - 1.0) % cap, HI_NV] >= HI_MAXVIS:
        return False
    p_i = link_open(LS, 0, t, 3, tc)
    p_v = link_open(LS, 1, t, 3, tc) if vis_due else 0.0
    p_t = link_open(LS, 2, t, 2, tc) if tach_due else 0.0
    if p_i < 0.0 or p_v < 0.0 or p_t < 0.0:
        return False
    # taken: the samples at t (the poll), sent on their links
    take_due(t, srate, stol, slast)
    if tach_due:
        if tachometer_sample(nz_t, idx[1], dz_t, False, vec[12], vec[13], vec[14], vec[15], c_t, tout):
            link_send(LS, 2, p_t, t, tout, 4)
        idx[1] += 1
    if vis_due:
        if vision_sample(nz_v, idx[2], dz_v, False, vec[0], vec[1], vec[2], vec[6], vec[7], vec[8], c_v, vout):
            link_send(LS, 1, p_v, t, vout, 6)
        idx[2] += 1
    extra = (bi[0], bi[1], bi[2], bi[3], bi[4], bi[5])  # the row's true biases: the IMU's before its sample
    code = imu_sample(sens, gyro_adr, vec[19:22], nz_i, idx[0], bi, dz_i, False)
    idx[0] += 1
    if code == 1:
        link_send(LS, 0, p_i, t, bi[B_OUT:B_OUT + 6], 6)
    elif code == 2:
        bk[BK_REJECTED] += 1.0
    # the plant through the acquisition window, the voltages it holds
    flags[0] = flags_step
    mj_step_n(m, d, n_pre)
    # at the control instant: what arrived, in route order (IMU, camera, tachometer)
    if link_take(LS, 0, tc, 6):
        T, Tp1 = interval(t - bk[BK_LAST_T], bk[BK_HAS_TP] != 0.0, bk[BK_TP])
        last = (bk[BK_LAST_V], bk[BK_LAST_V + 1], bk[BK_LAST_V + 2], bk[BK_LAST_V + 3], bk[BK_LAST_V + 4],
                bk[BK_LAST_V + 5])
        slot = -1
        if replay:
            slot = int(bk[BK_RN]) % cap
            bk[BK_RN] += 1.0
        imu_step(X, C, S, last, T, Tp1, R, slot)
        bk[BK_HAS_TP] = 1.0
        bk[BK_TP] = T
        bk[BK_LAST_T] = t
        for j in range(6):
            bk[BK_LAST_V + j] = LS[0, L_V + j]
        bk[BK_SAMPLES] += 1.0
        if replay:  # the history's new entry; entries older than the window dropped
            HIST[slot, HI_T] = t
            for j in range(6):
                HIST[slot, HI_V + j] = LS[0, L_V + j]
            HIST[slot, HI_TP] = T
            HIST[slot, HI_NV] = 0.0
            bk[BK_HLEN] += 1.0
            rn = int(bk[BK_RN])
            while t - HIST[(rn - int(bk[BK_HLEN])) % cap, HI_T] > lim:
                bk[BK_HLEN] -= 1.0
    if link_take(LS, 1, tc, 6):  # measured at t, not before the newest IMU sample: fused now
        pos = (LS[1, L_V], LS[1, L_V + 1], LS[1, L_V + 2])
        att = (LS[1, L_V + 3], LS[1, L_V + 4], LS[1, L_V + 5])
        fuse(X, C, S, pos, att)
        bk[BK_UPDATES] += 1.0
        bk[BK_HAS_LU] = 1.0
        bk[BK_LU_T] = t
        if replay and bk[BK_HLEN] > 0.0:  # kept with the newest entry, whose state is now the fused one
            j = int(bk[BK_RN] - 1.0) % cap
            c0 = HI_VIS + 7 * int(HIST[j, HI_NV])
            HIST[j, c0] = t
            for i in range(6):
                HIST[j, c0 + 1 + i] = LS[1, L_V + i]
            HIST[j, HI_NV] += 1.0
            for i in range(X.shape[0]):
                R[j, i] = X[i]
    if link_take(LS, 2, tc, 4):
        bk[BK_HAS_OM] = 1.0
        for j in range(4):
            bk[BK_OM + j] = LS[2, L_V + j]
    fused = bk[BK_UPDATES] != bk[BK_SEEN]
    bk[BK_SEEN] = bk[BK_UPDATES]
    g = (bk[BK_LAST_V], bk[BK_LAST_V + 1], bk[BK_LAST_V + 2], bk[BK_LAST_V + 3], bk[BK_LAST_V + 4], bk[BK_LAST_V + 5])
    record(X, C, S, g, True, OUT, Bv, r, e0, extra, H, fused, u0)
    control_input(x, OUT, bk, od)
    return True


def fly_true_signature(sensors: bool = False, links: bool = False) -> tuple:
    """The argument types of :func:`fly_true` (``sensors``: of :func:`fly_sensors`; ``links``: of
    :func:`fly_links`), for ``qsim._jit.entry``: a float64 controller."""
    from numba import types

    from qsim.control.layout import step_signature

    f, i, v, mat = types.float64, types.intp, types.float64[::1], types.float64[:, ::1]
    w, n = step_signature(np.float64)[:2]
    i64 = types.int64
    common = ((i64, i64, i, v, v, v, i64, v, v, f, f, v, types.int32[::1], types.int32, types.int32, v, f, v)
              + (w, n, mat, v, mat, i, i, i, i, i, i, f, f)
              + (mat, v, f, f, v, mat, v))
    if not sensors and not links:
        return common
    common += ((types.boolean, v, v, v, types.int64[::1], i64, mat, v, f, mat, f, v, mat, f, v, types.int64[::1])
               + (v, v, v, mat, v, mat, mat, i, i64, i64, v, v, v))
    if not links:
        return common
    return common + (mat, v, v, f, f, types.boolean, f, mat)


def no_instant() -> tuple:
    """:func:`fly_sensors`'s cascade arguments for a loop whose estimation block takes no compiled instant
    (``cascade`` False; never read)."""
    z1, z2, zi = np.zeros(1), np.zeros((1, 1)), np.zeros(1, dtype=np.int64)
    return (False, z1, z1, z1, zi, 0, z2, z1, 0.0, z2, 0.0, z1, z2, 0.0, z1, zi,
            z1, z1, z1, z2, z1, z2, z2, 0, 0, 0, z1, z1, z1)

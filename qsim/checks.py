"""The run's checks, as sinks of the loop's rows: the termination predicates on the state at each control sample
(:func:`termination`), the block check of finished rows (finite values, no MuJoCo warning: :class:`BlockCheck`), and
:class:`Rows`, which checks finished rows in blocks before they go to the recorder (and, in long-run mode, to the
reduction)."""

from __future__ import annotations

import math

import numpy as np

from qsim._jit import kernel
from qsim.result import CHECK_ROWS, COLUMNS
from qsim.scenario import Scenario

__all__ = ["CRASH_CONTACT_SPEED", "BlockCheck", "PlantEnd", "Rows", "termination", "state_verdict"]

CRASH_CONTACT_SPEED = 0.5  # m/s: touching the floor faster than this is a crash, not a landing

_TRUTH_END = COLUMNS["rotor_speeds"][1]  # t … rotor_speeds
_LOOP_END = COLUMNS["saturated"][1]  # … reference, command
_EST0 = COLUMNS["est_position"][0]
_CMD0 = COLUMNS["u_volts"][0]
# the columns every finished row must have finite, checked in blocks (one numpy call per CHECK_ROWS rows):
# (what, first column, end column); the estimates only when the estimator flies
_FINITE = (("state", 1, _TRUTH_END), ("reference", _TRUTH_END, _CMD0), ("command", _CMD0, _LOOP_END))
# MuJoCo warnings after which it reset the simulation (mj_resetData: the state jumps back to qpos0, time to 0)
_RESET_WARNINGS = ("mjWARN_BADQPOS", "mjWARN_BADQVEL", "mjWARN_BADQACC")


class Rows:
    """The finished rows: checked in blocks of :data:`CHECK_ROWS` (finite values, no MuJoCo warning:
    :class:`BlockCheck`) before they go to the recorder in its chunks (the estimator's σ and NEES filled first).

    Long-run mode (``long_run``, :class:`qsim.series.LongRun`): the block ``B`` is a working block; when it is full
    its rows are reduced (summary accumulators, kept rows, the recorder) and it starts over: block row r is then
    sample :attr:`base` + r. Row counts here (``k1``, ``checked``, ``flushed``, the verdict's row) are samples."""

    def __init__(self, check: "BlockCheck", recorder, est, S: dict, events: list, n: int, long_run=None,
                 B: np.ndarray | None = None) -> None:
        self.check, self.recorder, self.est, self.S, self.events, self.n = check, recorder, est, S, events, n
        self.checked = self.flushed = 0  # rows [0, checked) passed the check; [0, flushed) are recorded
        self.chunk = max(1, int(recorder.chunk_rows)) if recorder is not None and long_run is None else n + 1
        self.long_run, self.B, self.base = long_run, B, 0
        self.block_end = long_run.rows if long_run is not None else n + 1  # the sample after the block's last row
        self.due = min(CHECK_ROWS, self.chunk, self.block_end)  # the row count at which end_block is next called

    def end_block(self, k1: int):
        """Rows [0, k1) are done: the verdict on the unchecked ones (None or ``((t, reason), row)``), and the rows
        recorded when a chunk is due (long-run mode: the working block reduced when full). Sets :attr:`due`."""
        b = self.base
        bad = self.check(self.checked - b, k1 - b)
        if bad is not None:  # the verdict names the first bad row of the block: the series ends there
            self.checked = bad[1] + b
            return bad[0], bad[1] + b
        self.checked = k1
        if self.recorder is not None and k1 - self.flushed >= self.chunk:  # never record an unchecked row
            if self.est is not None:
                self.est.fill(self.flushed, k1, self.S)
            self.recorder.flush(self.flushed, k1, self.events)
            self.flushed = k1
        if k1 == self.block_end:  # long-run mode: reduce the working block, then it starts over
            lr = self.long_run
            lr.reduce(self.S, b, k1 - b, self.est, self.recorder, self.events)
            self.base = self.check.base = lr.row0[0] = k1
            self.block_end = k1 + lr.rows
            lr.restart(self.B, self.est)
        self.due = min(self.checked + CHECK_ROWS, self.flushed + self.chunk, self.block_end)
        return None

    def finish(self, k: int, crash):
        """After the loop (row ``k``, ``crash`` or None): check the rows after the last block; (rows, crash)."""
        n, b = self.n, self.base
        done = min(k, n) if crash is not None else n  # complete rows (all before a crash row or an interrupt)
        if done > self.checked:
            bad = self.check(self.checked - b, done - b)
            if bad is not None:
                crash, k = bad[0], bad[1] + b
        m = k + 1 if crash is not None and k < n else n
        if self.long_run is not None:  # the working block's last rows
            self.long_run.reduce(self.S, b, m - b, self.est, None, self.events)
        elif self.est is not None:
            self.est.fill(self.flushed, m, self.S)
        return m, crash


class PlantEnd(str):
    """The reason the plant itself ends the run (e.g. ``"battery empty at t = 12.34 s (...)"``): what the plant's
    contact callable returns in place of a speed once it can fly no more (:class:`qsim.faults.plant.FaultyPlant`)."""

    __slots__ = ()


def termination(check: "BlockCheck", sc: Scenario, contact):
    """The run's termination predicates on the state at a control sample, built once per run:
    ``terminated(ts, truth, t)`` (``ts``: the state's own clock, ``truth``: position, velocity, rpy, ... as floats) is
    the crash ``(t, reason)`` of the first that holds, None while none does. In
    order: a non-finite state, a tilt beyond 90°, MuJoCo having reset the simulation (its clock fell behind the
    loop's by more than half a physics step), ground contact faster than :data:`CRASH_CONTACT_SPEED` (``contact``: the
    plant's contact speed, or None; it may return a :class:`PlantEnd` instead: the plant ended the run, e.g. its
    battery is empty, and that is the reason). (Rows with a non-finite reference, command or estimate, and MuJoCo warnings,
    are :class:`BlockCheck`'s.) A closure: a plain function call per sample."""
    # the MuJoCo plant's clock runs with the loop's (to round-off); it falls behind only when MuJoCo reset
    clock_tol = 0.5 * sc.physics_dt if check.warn is not None else math.inf
    verdict = getattr(state_verdict, "py_func", state_verdict)  # the same source, interpreted (floats in, no boxing)

    def terminated(ts: float, truth, t: float):
        code = verdict(ts, t, clock_tol, *truth[0:9])
        if code:
            if code == NOT_FINITE:
                return (t, "state is not finite (NaN or inf)")
            if code == TILT:
                cos_tilt = math.cos(truth[6]) * math.cos(truth[7])
                return (t, f"tilt {math.degrees(math.acos(max(-1.0, cos_tilt))):.0f}° beyond 90°")
            return check.reset(t, ts)  # CLOCK: MuJoCo reset the simulation (its clock restarted) in the last period
        if contact is not None:
            speed = contact()
            if speed is not None:
                if speed.__class__ is PlantEnd:
                    return (t, str(speed))
                if speed > CRASH_CONTACT_SPEED:
                    return (t, f"ground contact at {speed:.2f} m/s")
        return None

    terminated.clock_tol = clock_tol  # what a compiled loop passes state_verdict (qsim._fly)
    return terminated


NOT_FINITE, TILT, CLOCK = 1, 2, 3  # state_verdict's codes (0: none holds)


@kernel
def state_verdict(ts, t, clock_tol, px, py, pz, vx, vy, vz, phi, th, psi):
    """The first termination predicate on the state at a control sample that holds, as a code: NOT_FINITE (a
    position, velocity or attitude value is NaN or inf: they propagate through the sum), TILT (beyond 90°:
    cos Φ cos Θ < 0), CLOCK (the plant's clock ``ts`` fell behind the loop's ``t`` by more than ``clock_tol``:
    MuJoCo reset the simulation), else 0. The one source of :func:`termination`'s predicates on the state and of
    the compiled loop's (``qsim._fly``)."""
    if not math.isfinite(0.0 + px + py + pz + vx + vy + vz + phi + th + psi):
        return NOT_FINITE
    if math.cos(phi) * math.cos(th) < 0.0:
        return TILT
    if ts < t - clock_tol:
        return CLOCK
    return 0


class BlockCheck:
    """The verdict on finished rows [k0, k1): None when every state, reference, command (and estimate) value
    is finite and MuJoCo raised no warning, else ``((t, reason), row)`` for the first bad row (the row the
    series ends with). One numpy call per block; the rows are checked before they are flushed to a recorder."""

    def __init__(self, B: np.ndarray, estimator: int, warn, plant, Ts: float, full_command: bool = True) -> None:
        """``estimator``: how many estimate columns from est_position must be finite (15 for the cascade: ζ̂, ζ̇̂,
        η̂, b̂_ω, b̂_a; 9 for an estimator of qsim.estimation.api; 0 on the true state)."""
        self.B, self.warn, self.plant, self.Ts = B, warn, plant, Ts
        # another controller than the paper's need not give Ω_d, f, T, η_d (NaN): only its voltages are checked
        finite = _FINITE if full_command else _FINITE[:2] + (("command", _CMD0, _CMD0 + 4),)
        self.groups = finite + ((("estimate", _EST0, _EST0 + int(estimator)),) if estimator else ())
        self.c1 = _LOOP_END if full_command else _CMD0 + 4
        self.est = estimator
        self.base = 0  # the sample of block row 0 (the loop's long-run mode moves it on)

    def __call__(self, k0: int, k1: int):
        B = self.B
        finite = np.isfinite(B[k0:k1, 1:self.c1]).all()
        if self.est:
            finite = finite and np.isfinite(B[k0:k1, _EST0:_EST0 + self.est]).all()
        bad = None
        if not finite:
            for what, c0, c1 in self.groups:
                rows = np.nonzero(~np.isfinite(B[k0:k1, c0:c1]).all(axis=1))[0]
                if len(rows) and (bad is None or k0 + rows[0] < bad[1]):
                    bad = ((float(B[k0 + rows[0], 0]), f"{what} is not finite (NaN or inf)"), int(k0 + rows[0]))
        if self.warn is not None and self.warn.any():
            w = self._warning(k0, k1)
            if bad is None or w[1] < bad[1]:
                bad = w
        return bad

    def _warning(self, k0: int, k1: int):
        import mujoco

        raised = {mujoco.mjtWarning(i).name: int(c) for i, c in enumerate(self.warn) if c}
        text = ", ".join(f"{name} × {c}" for name, c in raised.items())
        resets = [name for name in raised if name in _RESET_WARNINGS]
        Ts, b = self.Ts, self.base
        K0, K1 = k0 + b, k1 + b  # the samples of block rows k0, k1
        if resets:  # MuJoCo reset the simulation: its clock restarted then (the loop's clock check missed it
            # only when that was the period's first physics step)
            t_reset = min(max(K1 * Ts - float(self.plant.data.time), K0 * Ts), K1 * Ts)
            row = min(K1 - 1, max(K0, int(math.floor(t_reset / Ts + 1e-9)))) - b
            return ((t_reset, self._reset_text(text, t_reset)), row)
        return (((K1 - 1) * Ts, f"MuJoCo warning {text} between t = {K0 * Ts:.2f} and {K1 * Ts:.2f} s"), k1 - 1)

    @staticmethod
    def _reset_text(text: str, t_reset: float) -> str:
        return (f"MuJoCo warning {text or 'none counted'} at t = {t_reset:.3f} s: the simulation went unstable "
                f"(NaN, inf or huge value) and MuJoCo reset it")

    def reset(self, t: float, plant_t: float):
        """The crash of a row whose plant clock (``plant_t``) fell behind the loop's ``t``: MuJoCo reset."""
        import mujoco

        w = self.warn if self.warn is not None else ()
        text = ", ".join(f"{mujoco.mjtWarning(i).name} × {int(c)}" for i, c in enumerate(w) if c)
        return (t - plant_t, self._reset_text(text, t - plant_t))

"""The controller block of the loop: build the scenario's controller, and its per-sample step.

:func:`make_controller` builds the scenario's controller (:mod:`qsim.control.api`); :func:`make_control_step`
returns ``step(x, target, k, run_position, run_attitude) -> u_volts`` that writes the row's reference and command
columns (the layout of :func:`qsim.control.fused.make_fused_step`) and the controller's declared diagnostics.
A controller that declares ``make_fused_step`` (the paper's) keeps its one-call fast path.
"""

from __future__ import annotations

import math

from qsim.control.api import Capabilities, ControlOutput, State
from qsim.control.fused import ROW_WIDTH
from qsim.errors import PluginFailure, describe_value, where

__all__ = ["make_controller", "make_control_step", "controller_series"]

_NAN4 = (math.nan,) * 4
_NAN3 = (math.nan,) * 3


def make_controller(sc, params):
    """The scenario's controller with the controller's nominal ``params``."""
    cls, settings = sc.controller_spec()
    try:
        return cls(params, sc.control_dt, settings)
    except Exception as e:  # the plugin cannot be built: bad input, before anything flies
        at = where(e)
        raise ValueError(f"controller: {cls.__name__}(...) failed{' at ' + at if at else ''}: "
                         f"{type(e).__name__}: {e}") from None


def controller_series(ctrl) -> dict:
    """The diagnostics ``ctrl`` declares: ``{name: (width, unit, frame, description)}`` (validated)."""
    out = {}
    caps = ctrl if isinstance(ctrl, Capabilities) else Capabilities.of(ctrl)
    for name, spec in caps.series.items():
        width = spec[0] if isinstance(spec, (tuple, list)) else spec
        if not isinstance(name, str) or not name or isinstance(width, bool) or not isinstance(width, int) or width < 1:
            raise ValueError(f"controller series: expected name: (width >= 1, unit, frame, description), "
                             f"got {name!r}: {spec!r}")
        spec = tuple(spec) if isinstance(spec, (tuple, list)) else (width,)
        out[name] = (width, *(tuple(spec[1:]) + ("", "", "", ()))[:4])  # unit, frame, description, column names
    return out


def voltages(u, name: str, t: float) -> tuple:
    """The four motor voltages a controller returned, as floats; :class:`~qsim.errors.PluginFailure` (the run's
    verdict, never a clipped value) when they are not 4 finite real numbers."""
    isf = math.isfinite
    try:
        if isinstance(u, (str, bytes)) or len(u) != 4:
            raise TypeError
        v = tuple(float(a) for a in u)
        if any(isinstance(a, (bool, str, bytes, complex)) for a in u):
            raise TypeError
    except (TypeError, ValueError):
        raise PluginFailure(f"controller {name} returned {describe_value(u)} at t = {t:.3f} s, expected 4 motor "
                            f"voltages [V] (or a ControlOutput)") from None
    if not (isf(v[0]) and isf(v[1]) and isf(v[2]) and isf(v[3])):
        raise PluginFailure(f"controller {name} returned non-finite voltages {v} at t = {t:.3f} s") from None
    return v


def make_control_step(ctrl, filt, block, col: int, columns: dict, Ts: float, t_offset: float, params, row0=None,
                      caps: Capabilities | None = None):
    """``step(x, target, k, run_position, run_attitude) -> u_volts`` for any controller (see the module
    docstring); ``k`` is the block's row. ``columns``: the result's column ranges (for the declared diagnostics);
    ``t_offset``: the control instant's offset in the period (the acquisition window); ``params``: the nominal
    model (voltage bounds); ``row0``: a one-item list, the control sample of block row 0 (0 when None; the
    loop's long-run mode moves it on as its working block restarts); ``caps``: what the controller declares
    (:class:`~qsim.control.api.Capabilities`, read here when not given)."""
    caps = caps if caps is not None else Capabilities.of(ctrl)
    if caps.fused is not None:
        return caps.fused(filt, block, col)
    from qsim.control import Reference

    u_min, u_max = params.rotor.u_min, params.rotor.u_max
    multirate = caps.multirate
    diag = [(name, *columns[name]) for name in controller_series(caps)]
    from_input = State.from_input
    fast_filter = filt.impl != "python"  # a reference with reference_step (the 4-channel filter, a trajectory)
    if hasattr(filt, "load"):
        filt.load()  # its compiled calls now, not in the first step
    row0 = [0] if row0 is None else row0

    name = type(ctrl).__name__

    def step(x, target, k, run_position, run_attitude):
        if fast_filter:
            ref = filt.reference_step(target)
        else:
            ref = Reference.from_filter(filt.outputs())
            filt.step(target)
        t = (row0[0] + k) * Ts + t_offset
        s = from_input(x, t)
        try:
            out = ctrl.step(s, ref, run_position, run_attitude) if multirate else ctrl.step(s, ref)
        except Exception as e:  # the plugin's own failure: the run's verdict, with its traceback kept
            raise PluginFailure(f"controller {name} raised {type(e).__name__}: {e} at t = {t:.3f} s", e) from e
        full = isinstance(out, ControlOutput)
        u = voltages(out.u_volts if full else out, name, t)
        uc = tuple(min(u_max, max(u_min, v)) for v in u)  # the drivers' range
        sat = out.saturated if full else None
        if sat is None:
            sat = uc != u
        elif not isinstance(sat, bool):
            sat = any(sat)
        od, f, T, rd = (out.omega_d, out.lift, out.torques, out.rpy_d) if full else (None, None, None, None)
        try:
            block[k, col:col + ROW_WIDTH] = (*ref.pos, *ref.vel, *ref.acc, ref.yaw, *target, *uc,
                                             *(_NAN4 if od is None else od), math.nan if f is None else f,
                                             *(_NAN3 if T is None else T), *(_NAN3 if rd is None else rd),
                                             1.0 if sat else 0.0)
            if diag:
                d = (out.diagnostics if full else None) or {}
                for key, c0, c1 in diag:
                    v = d.get(key)
                    if v is not None:
                        block[k, c0:c1] = v
        except (TypeError, ValueError) as e:
            raise PluginFailure(f"controller {name} returned a ControlOutput that does not fit its series "
                                f"(omega_d 4, lift 1, torques 3, rpy_d 3, declared diagnostics: {e}) at "
                                f"t = {t:.3f} s") from None
        return uc

    return step

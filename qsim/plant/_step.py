"""MuJoCo's physics step called from compiled code: :func:`mj_step_n` (``n`` calls of ``mj_step(m, d)``).

A compiled loop (``qsim._fly``) flies whole control periods without coming back to Python, so it must step the
physics itself. Compiled, :func:`mj_step_n` calls the C function ``mj_step`` of the MuJoCo library the Python
bindings loaded (the same instance: the same control callback, the same warnings), through an external symbol
that the JIT linker resolves in each process to that function's address (``llvmlite.binding.add_symbol``, done
on import here), as ``qsim.plant._callback`` reads its table: no address is baked into the machine code, so
numba's on-disk cache serves every process. The step is the bindings' own: ``mujoco.mj_step(m, d, nstep=n)``
runs the same C call n times (bit-identical trajectories, tested). Interpreted (``NUMBA_DISABLE_JIT=1``) the
function steps the plant registered under the data's address (:func:`register`) through its Python loop.

A MuJoCo error inside ``mj_step`` (``mju_error``) cannot be raised through compiled frames; the plant uses this
path only where ``mj_step`` issues warnings at most: a model without constraints, whose step allocates the same
memory at every state (see ``MujocoPlant.compiled_step``).

:func:`mj_forward` is ``mj_forward(m, d)`` alike. :func:`time_view` and :func:`flags_view` give one-element arrays
over ``mjData.time`` and ``mjModel.opt.disableflags`` (the bindings expose them as Python numbers only), found by
their values at run time (two probe values, one match), so compiled code reads the clock and switches the stages.
"""

from __future__ import annotations

import ctypes
import glob
import os

import numpy as np

from qsim import _jit

__all__ = ["AVAILABLE", "mj_step_n", "mj_forward", "register", "unregister", "time_view", "flags_view"]

_SYMBOL, _FORWARD = "qsim_mj_step", "qsim_mj_forward"
_PY_STEPS: dict = {}  # data address → (a weak reference to) the plant's Python steps (interpreted mj_step_n)


def _library() -> tuple[int, int] | None:
    """The addresses of ``mj_step`` and ``mj_forward`` in the MuJoCo library the bindings loaded, or None."""
    import mujoco

    for path in sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*"))):
        try:
            lib = ctypes.CDLL(path)  # already loaded by the bindings: the same instance
            return (int(ctypes.cast(lib.mj_step, ctypes.c_void_p).value),
                    int(ctypes.cast(lib.mj_forward, ctypes.c_void_p).value))
        except (OSError, AttributeError):
            continue
    return None


_ADDRESS = _library() if _jit.AVAILABLE and not _jit.jit_disabled() else None
AVAILABLE = _ADDRESS is not None or _jit.jit_disabled()

if _ADDRESS is not None:
    import llvmlite.binding as ll

    ll.add_symbol(_SYMBOL, _ADDRESS[0])
    ll.add_symbol(_FORWARD, _ADDRESS[1])


def register(data_address: int, step) -> None:
    """``step()(n)``: the Python stand-in (``step`` a weak reference to it, so the plant can go) of ``n`` physics
    steps of the plant whose MjData is at ``data_address``, and of its forward pass for n = −1 (what interpreted
    :func:`mj_step_n` and :func:`mj_forward` call)."""
    _PY_STEPS[int(data_address)] = step


def unregister(data_address: int) -> None:
    _PY_STEPS.pop(int(data_address), None)


def mj_step_n(m: int, d: int, n: int) -> None:
    """``n`` physics steps of the MjData at address ``d`` (its MjModel at ``m``): ``mj_step(m, d)`` n times.
    Interpreted: the registered plant's step."""
    _PY_STEPS[d]()(n)


def mj_forward(m: int, d: int) -> None:
    """``mj_forward(m, d)`` of the MjData at address ``d``. Interpreted: the registered plant's forward pass."""
    _PY_STEPS[d]()(-1)


if _ADDRESS is not None:
    from llvmlite import ir
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic, overload

    def _void_call(symbol: str):
        """An intrinsic ``call(m, d)``: ``symbol((mjModel*) m, (mjData*) d)`` through the external symbol."""

        @intrinsic
        def call(typingctx, m, d):
            def codegen(context, builder, signature, args):
                vp = ir.IntType(8).as_pointer()
                fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(ir.VoidType(), [vp, vp]), symbol)
                builder.call(fn, [builder.inttoptr(args[0], vp), builder.inttoptr(args[1], vp)])
                return context.get_dummy_value()

            return types.void(types.int64, types.int64), codegen

        return call

    _mj_step, _mj_forward = _void_call(_SYMBOL), _void_call(_FORWARD)

    @overload(mj_step_n, inline="always")
    def _mj_step_n(m, d, n):
        def impl(m, d, n):
            for _ in range(n):
                _mj_step(m, d)

        return impl

    @overload(mj_forward, inline="always")
    def _mj_forward_ov(m, d):
        def impl(m, d):
            _mj_forward(m, d)

        return impl


_WINDOW = 1024  # bytes searched after the anchor: the clock lies 388 bytes after mjData's warning counters and
# mjData ends about 2.3 kB after them (the energy, then its ~240 array pointers); the flags lie 224 bytes after
# mjOption's gravity, with mjVisual, mjStatistic and mjModel's pointers after it (mujoco 4.2). A 4 KiB window read
# past the end of mjData: a segmentation fault when the struct ends a mapping (seen once, in a clean-clone CI).


def _field_view(owner, name: str, anchor: np.ndarray, ctype, probes) -> np.ndarray | None:
    """A one-element array over the scalar field ``owner.<name>`` (live), found in the :data:`_WINDOW` bytes after
    ``anchor`` (an array view of a field before it in the same struct) as the one element equal to each probe
    value in turn; None when it is not found. The field's value is restored."""
    start = int(anchor.ctypes.data)
    size = ctypes.sizeof(ctype)
    window = np.frombuffer((ctype * (_WINDOW // size)).from_address(start - start % size), dtype=np.dtype(ctype))
    v0 = getattr(owner, name)
    try:
        hits = None
        for probe in probes:
            setattr(owner, name, probe)
            found = set(np.nonzero(window == probe)[0].tolist())
            hits = found if hits is None else hits & found
    finally:
        setattr(owner, name, v0)
    if len(hits) != 1:
        return None
    i = hits.pop()
    view = window[i:i + 1]
    return view if view[0] == v0 else None


def time_view(data) -> np.ndarray | None:
    """A float64 array of one element over ``data.time`` (it reads and writes the clock), or None: the clock
    lies after the warning counters (and the timers) in mjData."""
    w = getattr(getattr(data, "warning", None), "number", None)
    return None if w is None else _field_view(data, "time", w, ctypes.c_double, (1234.56789012345, -9876.54321))


def flags_view(model) -> np.ndarray | None:
    """An int32 array of one element over ``model.opt.disableflags`` (the stages a step skips), or None: the
    flags lie after the gravity vector in mjOption."""
    return _field_view(model.opt, "disableflags", model.opt.gravity, ctypes.c_int32, (0x5A5A1, 0x3C3C2))

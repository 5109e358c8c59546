"""Compiled (numba) hot path of :class:`qsim.guidance.ReferenceFilter` with 4 channels (x, y, z, Ψ), float64.

The state is a (4, N) float64 array; ``c`` packs the constants: ``c[0] = p_W``, ``c[1] = p_W²``, then A_d
(N × N, row-major) and B_d (N). The arithmetic is that of the Python reference in ``reference_filter.py``
in the same order (the row sums of x ← A_d x + B_d r from left to right over the lower triangle, the
derivative outputs as written in ``ReferenceFilter.outputs``), compiled without fastmath, so the results
are bit-identical; ``tests/unit/test_reference_filter.py`` holds them so.

The target comes in as four scalars (a tuple or a list would cost far more to unbox).
"""

from __future__ import annotations

try:
    from numba import njit, types
except ImportError:  # pragma: no cover
    njit = None

__all__ = ["AVAILABLE", "compiled"]


def _advance(x, c, r0, r1, r2, r3):
    """x ← A_d x + B_d r for the 4 channels, in place."""
    N = x.shape[1]
    b0 = 2 + N * N
    for ch in range(4):
        rc = r0 if ch == 0 else r1 if ch == 1 else r2 if ch == 2 else r3
        for i in range(N - 1, -1, -1):  # row i reads x[ch, :i+1], which rows above i have not written yet
            a0 = 2 + i * N
            acc = c[a0] * x[ch, 0]
            for j in range(1, i + 1):
                acc = acc + c[a0 + j] * x[ch, j]
            x[ch, i] = acc + c[b0 + i] * rc


def _outputs(x, c):
    """(y, ẏ, ÿ), one 4-tuple each, of the current state."""
    n = x.shape[1] - 1
    p, p2 = c[0], c[1]
    y0, y1, y2, y3 = x[0, n], x[1, n], x[2, n], x[3, n]
    d0 = p * (x[0, n - 1] - x[0, n])
    d1 = p * (x[1, n - 1] - x[1, n])
    d2 = p * (x[2, n - 1] - x[2, n])
    d3 = p * (x[3, n - 1] - x[3, n])
    a0 = p2 * (x[0, n - 2] - 2.0 * x[0, n - 1] + x[0, n])
    a1 = p2 * (x[1, n - 2] - 2.0 * x[1, n - 1] + x[1, n])
    a2 = p2 * (x[2, n - 2] - 2.0 * x[2, n - 1] + x[2, n])
    a3 = p2 * (x[3, n - 2] - 2.0 * x[3, n - 1] + x[3, n])
    return (y0, y1, y2, y3), (d0, d1, d2, d3), (a0, a1, a2, a3)


def _step(x, c, r0, r1, r2, r3):
    _advance(x, c, r0, r1, r2, r3)


def _reference_step(x, c, r0, r1, r2, r3):
    """The outputs of the current state in the order of :class:`qsim.control.Reference` (ξ_d, ξ̇_d, ξ̈_d as
    3-tuples, then Ψ_d, Ψ̇_d, Ψ̈_d), then advance the state with the target r."""
    y, yd, ydd = _outputs(x, c)
    _advance(x, c, r0, r1, r2, r3)
    return (y[0], y[1], y[2]), (yd[0], yd[1], yd[2]), (ydd[0], ydd[1], ydd[2]), y[3], yd[3], ydd[3]


AVAILABLE = njit is not None
if AVAILABLE:
    _jit = njit(cache=True, error_model="numpy")
    _advance = _jit(_advance)
    _outputs = _jit(_outputs)
    step, outputs, reference_step = _jit(_step), _outputs, _jit(_reference_step)
_ENTRIES: list = []


def compiled():
    """Entry points ``(outputs, step, reference_step)`` for the one signature each (float64 arrays, float64
    scalars), compiled or loaded from numba's cache once per process; calling them skips the dispatcher's
    type resolution."""
    if not _ENTRIES:
        x, c = types.float64[:, ::1], types.float64[::1]
        r = (types.float64,) * 4
        _ENTRIES.extend((outputs.compile((x, c)), step.compile((x, c) + r), reference_step.compile((x, c) + r)))
    return tuple(_ENTRIES)

"""Reference smoothing filter W(s) of eq. (64), exactly ZOH-discretised, with derivative outputs.

Per channel (x, y, z, Ψ by default)

    W(s) = γ p_Wⁿ⁺¹ / ((s + γ p_W)(s + p_W)ⁿ),       W(0) = 1 (E26; the paper's |p_s| is p_W here, E28)

in the cascade form of docs/equations.md §2.5.2, N = n + 1 states per channel:

    ẋ₀ = γ p_W (r − x₀),   ẋ_i = p_W (x_{i−1} − x_i)  (i = 1..n)
    y = x_n,   ẏ = p_W (x_{n−1} − x_n),   ÿ = p_W² (x_{n−2} − 2 x_{n−1} + x_n)

ẏ and ÿ are exact functions of the state (relative degree n + 1 ≥ 3), not numerical derivatives.
State index 0 is the fast section fed by r, index n is the output y. The discrete matrices
``[[A_d, B_d], [0, 1]] = expm([[A, B], [0, 0]] T_s)`` are computed once; A_d is lower-triangular.

Order of use at sample k (docs/equations.md §2.5.7 step 5): read :meth:`ReferenceFilter.outputs` (from x_k),
then call :meth:`ReferenceFilter.step` with the current target r_k, which gives x_{k+1}.
Yaw must be fed as a continuous (unwrapped) angle; the path tracker provides one.
"""

from __future__ import annotations

import functools
import math
from numbers import Integral

import numpy as np

from qsim import _jit
from qsim._jit import kernel
from qsim.guidance.reference import NO_HIGHER, Reference

__all__ = ["ReferenceFilter", "continuous_matrices", "zoh_matrices", "advance_channel", "channel_outputs"]

_new_tuple = tuple.__new__


# --- the filter's equations, compiled; x: state (channels, N), c = (p_W, p_W², A_d row-major (N × N), B_d (N))

@kernel
def advance_channel(x, c, ch, rc):
    """x[ch] ← A_d x[ch] + B_d r (exact ZOH of the cascade), in place; row sums from left to right over the
    lower triangle, rows from the last up (row i reads x[ch, :i+1], which rows above i have not written)."""
    N = x.shape[1]
    b0 = 2 + N * N
    for i in range(N - 1, -1, -1):
        a0 = 2 + i * N
        acc = c[a0] * x[ch, 0]
        for j in range(1, i + 1):
            acc = acc + c[a0 + j] * x[ch, j]
        x[ch, i] = acc + c[b0 + i] * rc


@kernel
def channel_outputs(x, c, ch):
    """(y, ẏ, ÿ) of channel ch: y = x_n, ẏ = p_W (x_{n−1} − x_n), ÿ = p_W² (x_{n−2} − 2 x_{n−1} + x_n)."""
    n = x.shape[1] - 1
    return (x[ch, n], c[0] * (x[ch, n - 1] - x[ch, n]),
            c[1] * (x[ch, n - 2] - 2.0 * x[ch, n - 1] + x[ch, n]))


@kernel
def outputs4(x, c):
    """(y, ẏ, ÿ), one 4-tuple each, of a 4-channel filter."""
    y0, d0, a0 = channel_outputs(x, c, 0)
    y1, d1, a1 = channel_outputs(x, c, 1)
    y2, d2, a2 = channel_outputs(x, c, 2)
    y3, d3, a3 = channel_outputs(x, c, 3)
    return (y0, y1, y2, y3), (d0, d1, d2, d3), (a0, a1, a2, a3)


@kernel
def step4(x, c, r0, r1, r2, r3):
    """Advance the 4 channels with the targets r."""
    advance_channel(x, c, 0, r0)
    advance_channel(x, c, 1, r1)
    advance_channel(x, c, 2, r2)
    advance_channel(x, c, 3, r3)


@kernel
def reference_step4(x, c, r0, r1, r2, r3):
    """The outputs in the order of :class:`qsim.control.Reference` (ξ_d, ξ̇_d, ξ̈_d as 3-tuples, then Ψ_d, Ψ̇_d,
    Ψ̈_d), then advance the state with the target r."""
    y, yd, ydd = outputs4(x, c)
    step4(x, c, r0, r1, r2, r3)
    return (y[0], y[1], y[2]), (yd[0], yd[1], yd[2]), (ydd[0], ydd[1], ydd[2]), y[3], yd[3], ydd[3]


@functools.lru_cache(maxsize=1)  # once per process: building numba types costs ~1 ms per run of a campaign
def _signatures():
    from numba import types

    mat, arr, f8 = types.float64[:, ::1], types.float64[::1], types.float64
    return {"outputs4": (mat, arr), "step4": (mat, arr) + (f8,) * 4, "reference_step4": (mat, arr) + (f8,) * 4}


def _positive(name: str, value, unit: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"ReferenceFilter: {name} expected a positive finite number [{unit}], got {value!r}")
    return float(value)


def _count(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral) or value < minimum:
        raise ValueError(f"ReferenceFilter: {name} expected an integer >= {minimum}, got {value!r}")
    return int(value)


def continuous_matrices(n: int, gamma: float, p_w: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, B) of the cascade form of one channel, shapes (n+1, n+1) and (n+1,)."""
    N = n + 1
    A = np.zeros((N, N))
    B = np.zeros(N)
    A[0, 0] = -gamma * p_w
    B[0] = gamma * p_w
    for i in range(1, N):
        A[i, i - 1] = p_w
        A[i, i] = -p_w
    return A, B


@functools.lru_cache(maxsize=64)
def zoh_matrices(n: int, gamma: float, p_w: float, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """(A_d, B_d) of one channel, ``[[A_d, B_d], [0, 1]] = expm([[A, B], [0, 0]] T_s)`` (read-only arrays).

    Computed once per process and parameter set: every run of a campaign builds a filter, and expm's BLAS
    calls wake OpenBLAS threads that then spin for milliseconds on the other core (measured: about as much
    CPU as the run itself, in the process that runs them). And once per install: scipy's expm is kept on
    disk (:func:`_zoh_cached`), so a run does not import ``scipy.linalg`` (about 0.5 s, a fifth of ``qsim run
    point``'s start-up; numba's BLAS check no longer imports it either, see ``qsim/_jit.py``).
    """
    N = n + 1
    stored = _zoh_cached(n, gamma, p_w, Ts)
    if stored is None:
        stored = _zoh_expm(n, gamma, p_w, Ts)
        _zoh_store(n, gamma, p_w, Ts, stored)
    A_d = np.tril(stored[:, :N])  # exactly lower-triangular in exact arithmetic; drop round-off above
    B_d = stored[:, N].copy()
    A_d.setflags(write=False)
    B_d.setflags(write=False)
    return A_d, B_d


def _zoh_expm(n: int, gamma: float, p_w: float, Ts: float) -> np.ndarray:
    """The first N rows of expm([[A, B], [0, 0]] T_s), shape (N, N + 1): scipy's expm (the reference; a
    replacement would change A_d, B_d in the last bits and with them every series)."""
    from scipy.linalg import expm

    N = n + 1
    A, B = continuous_matrices(n, gamma, p_w)
    M = np.zeros((N + 1, N + 1))
    M[:N, :N] = A
    M[:N, N] = B
    return np.ascontiguousarray(expm(M * Ts)[:N])


def _zoh_file(n: int, gamma: float, p_w: float, Ts: float) -> str:
    """Where :func:`_zoh_expm`'s result for these parameters is kept: beside numba's cache, named by the
    parameters' exact bits and the versions of scipy and numpy that computed it."""
    import hashlib
    import os

    import scipy  # the package only (its submodules load lazily): for the version

    key = repr((n, float(gamma).hex(), float(p_w).hex(), float(Ts).hex(), scipy.__version__, np.__version__))
    name = "zoh-" + hashlib.sha256(key.encode()).hexdigest()[:24] + ".npy"
    folder = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                              "__pycache__")
    return os.path.join(folder, name)


def _zoh_cached(n: int, gamma: float, p_w: float, Ts: float) -> np.ndarray | None:
    try:
        stored = np.load(_zoh_file(n, gamma, p_w, Ts), allow_pickle=False)
    except (OSError, ValueError):
        return None
    ok = stored.shape == (n + 1, n + 2) and stored.dtype == np.float64 and bool(np.isfinite(stored).all())
    return stored if ok else None


def _zoh_store(n: int, gamma: float, p_w: float, Ts: float, stored: np.ndarray) -> None:
    """Keep ``stored`` for the next process (written whole or not at all; a read-only install keeps nothing)."""
    import os
    import tempfile

    path = _zoh_file(n, gamma, p_w, Ts)
    tmp = None
    try:
        os.makedirs(os.path.dirname(path), exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), suffix=".tmp")
        with os.fdopen(fd, "wb") as f:
            np.save(f, stored, allow_pickle=False)
        os.replace(tmp, path)
    except OSError:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)


class ReferenceFilter:
    """``channels`` independent copies of W(s), advanced at a fixed sample time.

    Args:
        n: number of repeated poles at −p_W (integer ≥ 2, so that ÿ is a state output). Paper: 5.
        gamma: ratio of the fast pole to p_W (> 0). Paper: 3.
        p_w: the pole p_W [rad/s] (> 0). Not given in the paper; default 1 (docs/equations.md §0.5).
            The response time scales as 1/p_W (50 % at 5.01 s, 99 % at 11.98 s for p_W = 1).
        Ts: sample time [s] (> 0).
        channels: number of channels (integer ≥ 1); 4 for (x, y, z, Ψ).

    The state is a (channels, N) float64 array; :meth:`outputs`, :meth:`step` and :meth:`reference_step` are
    the compiled functions above (with 4 channels one call each; otherwise one per channel).

    Attributes:
        A_d (N, N), B_d (N,): the exact ZOH matrices of one channel (read-only numpy copies).

    Every state starts at 0; call :meth:`reset` with the initial reference before use.
    """

    def __init__(self, n: int = 5, gamma: float = 3.0, p_w: float = 1.0, Ts: float = 0.01, channels: int = 4) -> None:
        self.n = _count("n", n, 2)
        self.gamma = _positive("gamma", gamma, "-")
        self.p_w = _positive("p_w", p_w, "rad/s")
        self.Ts = _positive("Ts", Ts, "s")
        self.channels = _count("channels", channels, 1)
        N = self.n + 1
        A_d, B_d = zoh_matrices(self.n, self.gamma, self.p_w, self.Ts)
        self.A_d, self.B_d = A_d, B_d
        self._c = np.concatenate(([self.p_w, self.p_w * self.p_w], A_d.ravel(), B_d))
        self._x = np.zeros((self.channels, N))
        self._fast = self.channels == 4
        if self._fast:  # loaded from the cache on first use (the fused step never uses them), or by load()
            self._k_outputs = lambda *a: (self.load(), self._k_outputs(*a))[1]
            self._k_step = lambda *a: (self.load(), self._k_step(*a))[1]
            self._k_reference_step = lambda *a: (self.load(), self._k_reference_step(*a))[1]
            self._loaded = False

    def load(self) -> None:
        """Compile or load from the cache the three compiled calls of :meth:`outputs`, :meth:`step` and
        :meth:`reference_step` now (a loop calls this before its first step, so no step pays it). Without it
        the first call loads them. ``qsim run``'s stock controller steps the filter inside its fused step and
        never calls them: not loading them saves three cached-kernel loads (23-29 ms measured) of start-up."""
        if not self._fast or self._loaded:
            return
        sig = _signatures() if not _jit.jit_disabled() else {}
        self._k_outputs, self._k_step, self._k_reference_step = (
            _jit.entry(f, sig.get(name)) for name, f in
            (("outputs4", outputs4), ("step4", step4), ("reference_step4", reference_step4)))
        self._loaded = True

    @property
    def impl(self) -> str:
        """``"fast"`` (4 channels: one compiled call per method) or ``"python"`` (one call per channel)."""
        return "fast" if self._fast else "python"

    def reset(self, r0) -> None:
        """Set every state of channel c to ``r0[c]`` (the filter at rest at r0)."""
        try:
            vals = [float(v) for v in r0]
        except (TypeError, ValueError):
            vals = []
        if len(vals) != self.channels or not all(math.isfinite(v) for v in vals):
            raise ValueError(f"ReferenceFilter.reset: r0 expected {self.channels} finite numbers, got {r0!r}")
        self._x[:] = np.array(vals)[:, None]

    def outputs(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """(y, ẏ, ÿ) of the current state, one float per channel in each tuple."""
        if self._fast:
            return self._k_outputs(self._x, self._c)
        y, yd, ydd = zip(*(channel_outputs(self._x, self._c, ch) for ch in range(self.channels)))
        return y, yd, ydd

    def step(self, r) -> None:
        """Advance one sample with input ``r`` (``channels`` floats, held over the sample): x ← A_d x + B_d r.

        Not validated (hot path): ``r`` must hold ``channels`` floats; extra entries are ignored.
        """
        if self._fast:
            self._k_step(self._x, self._c, r[0], r[1], r[2], r[3])
        else:
            for ch in range(self.channels):
                advance_channel(self._x, self._c, ch, float(r[ch]))

    def reference_step(self, r) -> Reference:
        """:meth:`outputs` as a :class:`~qsim.control.Reference` (channels x, y, z, Ψ), then :meth:`step` with
        ``r``: the same as ``Reference.from_filter(self.outputs()); self.step(r)`` in one call.

        Not validated (hot path): 4 channels; ``r`` must hold 4 floats."""
        return _new_tuple(Reference, self._k_reference_step(self._x, self._c, r[0], r[1], r[2], r[3]) + NO_HIGHER)

    @property
    def state(self) -> list[list[float]]:
        """Copy of the state, one list of N = n + 1 floats per channel (index 0 fed by r, index n = y)."""
        return self._x.tolist()

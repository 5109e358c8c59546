"""Reference smoothing filter W(s) of eq. (64), exactly ZOH-discretised, with derivative outputs.

Per channel (x, y, z, Ψ by default)

    W(s) = γ p_Wⁿ⁺¹ / ((s + γ p_W)(s + p_W)ⁿ),       W(0) = 1 (E26; the paper's |p_s| is p_W here, E28)

in the cascade form of EQUATIONS.md §2.5.2, N = n + 1 states per channel:

    ẋ₀ = γ p_W (r − x₀),   ẋ_i = p_W (x_{i−1} − x_i)  (i = 1..n)
    y = x_n,   ẏ = p_W (x_{n−1} − x_n),   ÿ = p_W² (x_{n−2} − 2 x_{n−1} + x_n)

ẏ and ÿ are exact functions of the state (relative degree n + 1 ≥ 3), not numerical derivatives.
State index 0 is the fast section fed by r, index n is the output y. The discrete matrices
``[[A_d, B_d], [0, 1]] = expm([[A, B], [0, 0]] T_s)`` are computed once; A_d is lower-triangular.

Order of use at sample k (EQUATIONS.md §2.5.7 step 5): read :meth:`ReferenceFilter.outputs` (from x_k),
then call :meth:`ReferenceFilter.step` with the current target r_k, which gives x_{k+1}.
Yaw must be fed as a continuous (unwrapped) angle; the path tracker provides one.
"""

from __future__ import annotations

import math
from numbers import Integral

import numpy as np

from qsim.control import _kernels
from qsim.control.backstepping import Reference

__all__ = ["ReferenceFilter", "continuous_matrices"]

IMPLS = ("fast", "python")
_new_tuple = tuple.__new__


def _make_step(rows: tuple[tuple[float, ...], ...], b: tuple[float, ...]):
    """Build ``step(xs, r)`` with A_d and B_d unrolled as literals.

    The unrolled form is 4x faster than a loop over the rows (≈ 2 µs instead of 8 µs for 4 channels,
    n = 5); ``repr`` of a float round-trips exactly, so the coefficients are A_d and B_d to the bit.
    The old states are read into locals first, so the in-place row updates do not interfere.
    """
    N = len(b)
    unpack = ", ".join(f"x{j}" for j in range(N))
    lines = ["def step(xs, r):", "    for x, rc in zip(xs, r):", f"        {unpack}, = x"]
    for i in reversed(range(N)):
        terms = [f"{rows[i][j]!r} * x{j}" for j in range(i + 1)] + [f"{b[i]!r} * rc"]
        lines.append(f"        x[{i}] = " + " + ".join(terms))
    namespace: dict = {}
    exec("\n".join(lines), namespace)  # noqa: S102 - the source is built only from float literals above
    return namespace["step"]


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


class ReferenceFilter:
    """``channels`` independent copies of W(s), advanced at a fixed sample time.

    Args:
        n: number of repeated poles at −p_W (integer ≥ 2, so that ÿ is a state output). Paper: 5.
        gamma: ratio of the fast pole to p_W (> 0). Paper: 3.
        p_w: the pole p_W [rad/s] (> 0). Not given in the paper; default 1 (EQUATIONS.md §0.5).
            The response time scales as 1/p_W (50 % at 5.01 s, 99 % at 11.98 s for p_W = 1).
        Ts: sample time [s] (> 0).
        channels: number of channels (integer ≥ 1); 4 for (x, y, z, Ψ).
        impl: ``"fast"`` (default): with 4 channels and numba, the state is a (4, N) float64 array and
            :meth:`outputs`, :meth:`step` and :meth:`reference_step` are compiled kernels
            (``qsim/control/_kernels.py``), bit-identical to ``"python"`` (unrolled Python on lists; any
            number of channels).

    Attributes:
        A_d (N, N), B_d (N,): the exact ZOH matrices of one channel (read-only numpy copies).

    Every state starts at 0; call :meth:`reset` with the initial reference before use.
    """

    def __init__(self, n: int = 5, gamma: float = 3.0, p_w: float = 1.0, Ts: float = 0.01, channels: int = 4,
                 *, impl: str = "fast") -> None:
        if impl not in IMPLS:
            raise ValueError(f"ReferenceFilter: impl expected one of {', '.join(IMPLS)}, got {impl!r}")
        self.n = _count("n", n, 2)
        self.gamma = _positive("gamma", gamma, "-")
        self.p_w = _positive("p_w", p_w, "rad/s")
        self.Ts = _positive("Ts", Ts, "s")
        self.channels = _count("channels", channels, 1)
        N = self.n + 1
        A, B = continuous_matrices(self.n, self.gamma, self.p_w)
        M = np.zeros((N + 1, N + 1))
        M[:N, :N] = A
        M[:N, N] = B
        # scipy.linalg: imported here, not with the module. It costs a run nothing extra: numba's target
        # initialisation (the first compiled kernel a process loads) imports scipy.linalg itself (its BLAS
        # check), so a replacement for expm would save no start-up time and would change A_d, B_d in the last
        # bits (and with them every series).
        from scipy.linalg import expm

        Md = expm(M * self.Ts)
        A_d = np.tril(Md[:N, :N])  # exactly lower-triangular in exact arithmetic; drop round-off above
        B_d = Md[:N, N].copy()
        A_d.setflags(write=False)
        B_d.setflags(write=False)
        self.A_d, self.B_d = A_d, B_d
        rows = tuple(tuple(float(a) for a in A_d[i, : i + 1]) for i in range(N))
        self._step = _make_step(rows, tuple(float(v) for v in B_d))
        self._fast = impl == "fast" and self.channels == 4 and _kernels.AVAILABLE
        if self._fast:
            # compiled or loaded from the cache here, not in the first step
            self._k_outputs, self._k_step, self._k_reference_step = (
                _kernels.compiled(name) for name in ("filter_outputs", "filter_step", "filter_reference_step"))
            self._c = np.concatenate(([self.p_w, self.p_w * self.p_w], A_d.ravel(), B_d))
            self._x = np.zeros((self.channels, N))
        else:
            self._x = [[0.0] * N for _ in range(self.channels)]

    @property
    def impl(self) -> str:
        """``"fast"`` (compiled kernels on a float64 array) or ``"python"``."""
        return "fast" if self._fast else "python"

    def reset(self, r0) -> None:
        """Set every state of channel c to ``r0[c]`` (the filter at rest at r0)."""
        try:
            vals = [float(v) for v in r0]
        except (TypeError, ValueError):
            vals = []
        if len(vals) != self.channels or not all(math.isfinite(v) for v in vals):
            raise ValueError(f"ReferenceFilter.reset: r0 expected {self.channels} finite numbers, got {r0!r}")
        N = self.n + 1
        if self._fast:
            self._x[:] = np.array(vals)[:, None]
        else:
            self._x = [[v] * N for v in vals]

    def outputs(self) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """(y, ẏ, ÿ) of the current state, one float per channel in each tuple."""
        if self._fast:
            return self._k_outputs(self._x, self._c)
        n, p = self.n, self.p_w
        p2 = p * p
        xs = self._x
        y = tuple(x[n] for x in xs)
        yd = tuple(p * (x[n - 1] - x[n]) for x in xs)
        ydd = tuple(p2 * (x[n - 2] - 2.0 * x[n - 1] + x[n]) for x in xs)
        return y, yd, ydd

    def step(self, r) -> None:
        """Advance one sample with input ``r`` (``channels`` floats, held over the sample): x ← A_d x + B_d r.

        Not validated (hot path): ``r`` must hold ``channels`` floats; extra entries are ignored.
        """
        if self._fast:
            self._k_step(self._x, self._c, r[0], r[1], r[2], r[3])
        else:
            self._step(self._x, r)

    def reference_step(self, r) -> Reference:
        """:meth:`outputs` as a :class:`~qsim.control.Reference` (channels x, y, z, Ψ), then :meth:`step` with
        ``r``: the same as ``Reference.from_filter(self.outputs()); self.step(r)`` in one call.

        Not validated (hot path): 4 channels; ``r`` must hold 4 floats."""
        if self._fast:
            return _new_tuple(Reference, self._k_reference_step(self._x, self._c, r[0], r[1], r[2], r[3]))
        ref = Reference.from_filter(self.outputs())
        self._step(self._x, r)
        return ref

    @property
    def state(self) -> list[list[float]]:
        """Copy of the state, one list of N = n + 1 floats per channel (index 0 fed by r, index n = y)."""
        if self._fast:
            return self._x.tolist()
        return [list(x) for x in self._x]

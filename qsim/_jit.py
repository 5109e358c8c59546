"""The one decorator for qsim's compiled functions: ``kernel`` = numba ``njit(cache=True)``, no fastmath.

Each equation lives in one plain Python function decorated with :func:`kernel`; numba compiles it (and
inlines it into its callers) and, with ``NUMBA_DISABLE_JIT=1``, the same function runs interpreted. No
fastmath and no FMA contraction: the IEEE results do not depend on whether a function is compiled.

Cache freshness across files: numba's on-disk cache checks only the source file of the function it compiled,
not the files of the functions that function calls, so an edit of, say, ``qsim/kinematics.py`` would leave a
cached controller with the old kinematics. qsim's compiled functions therefore carry one source stamp, the
hash of every file in :data:`KERNEL_FILES` (and of its own file): an edit of any of them recompiles all of
them (once), and a cached function never runs stale code. A new file with compiled functions that others call
belongs in that list (``tests/unit/test_single_source.py`` checks it).

:func:`like` gives a literal the float type of a value, so one function serves float64 and float32
(numba types a bare literal ``2.0`` as float64 and would promote a float32 expression with it).
"""

from __future__ import annotations

import functools
import hashlib
import os

import numpy as np

__all__ = ["kernel", "like", "cast", "single", "entry", "AVAILABLE", "KERNEL_FILES", "jit_disabled", "LIGHT_LOAD"]

_ROOT = os.path.dirname(os.path.abspath(__file__))
# every file of qsim holding compiled functions (relative to the package)
KERNEL_FILES = (
    "_jit.py",
    "checks.py",  # the termination predicates on the state (state_verdict)
    "_fly.py",  # the true-state loop in one compiled call
    "link_rows.py",  # the CAN receiver's poll and a link's row, compiled in the loop over CAN links
    "kinematics.py",
    "control/layout.py",
    "control/law.py",
    "control/fused.py",
    "guidance/reference_filter.py",
    "guidance/path_tracker.py",
    "estimation/_kernels.py",
    "plant/_kernels.py",
    "plant/_aero_kernels.py",
    "plant/_callback.py",  # the MuJoCo control callback (a cfunc calling plant/_kernels.forces)
    "plant/_step.py",  # mj_step called from compiled code
    "plant/base.py",  # a plant step's count (whole_steps), compiled in the loop over CAN links
    "sensors/_kernels.py",
    "sensors/base.py",  # the sampling schedule (due), compiled in sensors/_kernels
)

try:
    import numba
    from numba.core import caching as _caching
    from numba.extending import overload
except ImportError:  # pragma: no cover - numba is a dependency
    numba = None

AVAILABLE = numba is not None


def _light_blas_check() -> bool:
    """Let numba's BLAS check pass without importing all of ``scipy.linalg`` (about 0.5 s per process).

    numba's full target refresh (before a compile, or a cache load of a function qsim does not own; qsim's own
    cached functions load without it, see ``_light_load``) imports ``numba.np.arraymath``, whose module-level
    ``_check_blas()`` runs ``import scipy.linalg.cython_blas``: the whole ``scipy.linalg`` package (through
    scipy's array-API layer, which touches ``numpy.f2py``), about 0.5 s. qsim's kernels call no BLAS. So
    arraymath is imported here with ``ensure_blas`` answering from the presence of scipy's ``cython_blas``
    extension file, then ``ensure_blas`` is put back: compiling a function that does use BLAS still calls the
    real one (it imports scipy.linalg and checks the LAPACK integer width), and the BLAS calls themselves find
    ``scipy.linalg.cython_blas`` at run time as before. Returns whether the light check was used; on anything
    unexpected (another numba layout, no scipy) it does nothing and numba checks as it always did.
    """
    import importlib.util
    import sys

    if "numba.np.arraymath" in sys.modules or "scipy.linalg" in sys.modules or jit_disabled():
        return False
    try:
        from numba.np import linalg as _nplinalg

        real = _nplinalg.ensure_blas
        spec = importlib.util.find_spec("scipy")
        folder = os.path.join(os.path.dirname(spec.origin), "linalg")
        if not any(f.startswith("cython_blas.") and f.endswith((".so", ".pyd")) for f in os.listdir(folder)):
            return False
    except Exception:  # noqa: BLE001 - any surprise: leave numba's own check alone
        return False

    def ensure_blas():  # what _check_blas asks: is a BLAS there (ImportError if not)
        return None

    _nplinalg.ensure_blas = ensure_blas
    try:
        import numba.np.arraymath as _arraymath  # runs _check_blas() with the light ensure_blas
    except Exception:  # noqa: BLE001
        return False
    finally:
        _nplinalg.ensure_blas = real
    if getattr(_arraymath, "ensure_blas", None) is ensure_blas:  # its `from numba.np.linalg import ensure_blas`
        _arraymath.ensure_blas = real
    return bool(getattr(_arraymath, "_HAVE_BLAS", False))


def jit_disabled() -> bool:
    """True when numba runs every kernel as Python (``NUMBA_DISABLE_JIT=1``) or is missing."""
    return numba is None or bool(numba.config.DISABLE_JIT)


@functools.lru_cache(maxsize=1)  # once per process (every cached function asks; the files do not change under it)
def _stamp() -> bytes:
    h = hashlib.sha256()
    for rel in KERNEL_FILES:
        path = os.path.join(_ROOT, rel)
        h.update(rel.encode())
        try:
            with open(path, "rb") as f:
                h.update(f.read())
        except OSError:
            h.update(b"<missing>")
    return h.digest()


if AVAILABLE:
    def _locator(base):
        class Locator(base):
            """``base`` for qsim's files, with one source stamp over all of :data:`KERNEL_FILES`."""

            @classmethod
            def from_function(cls, py_func, py_file):
                if not os.path.abspath(py_file).startswith(_ROOT + os.sep):
                    return None
                return super().from_function(py_func, py_file)

            def get_source_stamp(self):
                return _stamp() + super().get_source_stamp()  # its own file too, listed or not

        Locator.__name__ = Locator.__qualname__ = "Qsim" + base.__name__
        return Locator

    _bases = [c for c in _caching.CacheImpl._locator_classes
              if c.__name__ in ("UserProvidedCacheLocator", "InTreeCacheLocator", "UserWideCacheLocator")]
    if not any(c.__name__.startswith("Qsim") for c in _caching.CacheImpl._locator_classes):
        _caching.CacheImpl._locator_classes[0:0] = [_locator(b) for b in _bases]

    def _light_load(real):
        """numba's ``Cache.load_overload`` without the full target refresh for qsim's own cached functions.

        numba refreshes its CPU target before every cache load: it imports and installs every typing and lowering
        registry (arrays, unicode, linalg, random, typed containers, …), about 0.2 s of the first load, more
        than a third of a warm ``qsim run``'s start-up beyond the imports. Loading cached machine code needs
        none of it: it needs the code generator (made with the context) and the symbols the code links to:
        numba's C helpers and Python's exception objects (put in place when the context is made), the NRT
        runtime (``rtsys.initialize``, done here) and, for code that hashes, the hash secret
        (``numba.cpython.hashing``, imported here when the machine code names it; about 30 ms otherwise spent
        on every start). A function qsim does not own is loaded as numba always does. On a cache miss nothing was
        loaded, and the compile that follows refreshes the target itself (numba's compiler refreshes both
        contexts before every compile), after the light BLAS check.
        """
        from numba.core.runtime import rtsys

        def load_overload(self, sig, target_context):
            if not (isinstance(self._impl.locator, _QSIM_LOCATORS)
                    and type(target_context).__name__ == "CPUContext"):
                return real(self, sig, target_context)
            rtsys.initialize(target_context)
            with self._guard_against_spurious_io_errors():
                if not self._enabled:
                    return None
                data = self._cache_file.load(self._index_key(sig, target_context.codegen()))
                if data is None:
                    _light_blas_check()  # the compile about to start imports numba.np.arraymath
                    return None
                if _HASH_SECRET in _object_code(data):
                    import numba.cpython.hashing  # noqa: F401 - it defines the _numba_hashsecret_* symbols
                return self._impl.rebuild(target_context, data)
            return None  # the guard swallowed an I/O error: compile

        load_overload.__doc__ = _light_load.__doc__
        load_overload.qsim_light, load_overload.real = True, real
        return load_overload

    _HASH_SECRET = b"_numba_hashsecret_"

    def _object_code(data) -> bytes:
        """The machine code of a cached compile result (its library, serialised as object code), or
        ``_HASH_SECRET`` itself when the payload has another layout (so the symbols are put in place)."""
        try:
            name, kind, (obj, _bitcode) = data[0]
            return obj if kind == "object" and isinstance(obj, bytes) else _HASH_SECRET
        except (TypeError, ValueError, IndexError):
            return _HASH_SECRET

    _QSIM_LOCATORS = tuple(c for c in _caching.CacheImpl._locator_classes if c.__name__.startswith("Qsim"))
    LIGHT_LOAD = all(hasattr(_caching.Cache, a) for a in ("_index_key", "_guard_against_spurious_io_errors"))
    if LIGHT_LOAD and not getattr(_caching.Cache.load_overload, "qsim_light", False):
        _caching.Cache.load_overload = _light_load(_caching.Cache.load_overload)
    kernel = numba.njit(cache=True, error_model="numpy")
else:  # pragma: no cover
    LIGHT_LOAD = False

    def kernel(func):
        return func


def like(x, value):
    """``value`` in the float type of ``x`` (float64 for a Python float): a typed literal for dtype-generic
    kernels. Compiled, it is a constant of that type."""
    return np.float32(value) if isinstance(x, np.float32) else float(value)


if AVAILABLE:
    @overload(like, inline="always")
    def _like(x, value):
        if isinstance(x, numba.types.Float) and x.bitwidth == 32:
            return lambda x, value: np.float32(value)
        return lambda x, value: np.float64(value)


def cast(x, value):
    """``value`` converted to float32 when ``x`` is float32, otherwise ``value`` itself: a kernel's scalar inputs
    (Python floats from the sensors) brought to the precision of its state, so a float32 state computes in
    float32 and a float64 one sees its inputs untouched. Compiled, a conversion or nothing."""
    return np.float32(value) if isinstance(x, np.float32) else value


if AVAILABLE:
    @overload(cast, inline="always")
    def _cast(x, value):
        if isinstance(x, numba.types.Float) and x.bitwidth == 32:
            return lambda x, value: np.float32(value)
        return lambda x, value: value


def single(x) -> bool:
    """True when ``x`` is a float32 (compiled: a constant of the specialisation), for the few steps a float32
    specialisation does differently (they say why)."""
    return isinstance(x, np.float32)


if AVAILABLE:
    @overload(single, inline="always")
    def _single(x):
        if isinstance(x, numba.types.Float) and x.bitwidth == 32:
            return lambda x: True
        return lambda x: False


_ENTRIES: dict = {}


def entry(func, signature: tuple):
    """The compiled entry point of ``func`` for one signature (argument types), compiled or loaded from the
    cache once per process; calling it skips the dispatcher's type resolution. Interpreted (JIT disabled):
    ``func`` itself."""
    if jit_disabled() or not hasattr(func, "compile"):
        return func
    key = (func, signature)
    e = _ENTRIES.get(key)
    if e is None:
        e = _ENTRIES[key] = func.compile(signature)
    return e


# --- math functions that keep the float type of their argument, compiled and interpreted alike (numba's math.*
# already returns float32 for float32; Python's math.* returns a Python float)

def _typed(fn):
    def typed(x):
        return type(x)(fn(x)) if isinstance(x, np.float32) else fn(x)

    typed.__name__ = typed.__qualname__ = fn.__name__
    typed.__doc__ = f"math.{fn.__name__} in the float type of its argument (float32 stays float32)."
    if AVAILABLE:
        overload(typed, inline="always")(lambda x: (lambda x: fn(x)))
    return typed


import math as _math  # noqa: E402

sin, cos, tan, asin, sqrt, exp = (_typed(f) for f in (_math.sin, _math.cos, _math.tan, _math.asin, _math.sqrt,
                                                      _math.exp))

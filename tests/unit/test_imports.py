"""What the light commands import: ``qsim --help``, ``qsim list``, ``qsim run --help`` and argument errors load
none of filterpy, scipy, numba, matplotlib, rerun or mujoco; a run imports neither filterpy nor scipy.stats,
and a warm run not scipy.linalg either.

Each case runs in a fresh interpreter (``sys.modules`` of this pytest process is full of everything) and
reports the top-level packages it ended up with.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numba
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]

# the packages a light command must not load (numpy is allowed: scenario validation uses it)
HEAVY = ("filterpy", "scipy", "numba", "llvmlite", "matplotlib", "rerun", "mujoco", "tqdm", "dask", "pyarrow")

_PROBE = r"""
import contextlib, io, json, sys
from qsim.cli import main
code = None
with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
    try:
        code = main(sys.argv[1:])
    except SystemExit as exc:
        code = exc.code
print(json.dumps({"code": code, "modules": sorted(sys.modules)}))
"""


def _modules_after(*argv: str) -> tuple[int, set[str]]:
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run([sys.executable, "-c", _PROBE, *argv], capture_output=True, text=True, env=env,
                         cwd=ROOT, timeout=300)
    assert out.returncode == 0, f"probe for {argv} failed: {out.stderr[-2000:]}"
    res = json.loads(out.stdout.strip().splitlines()[-1])
    return res["code"], set(res["modules"])


@pytest.mark.parametrize("argv, code", [
    (("list",), 0),
    (("--help",), 0),
    (("run", "--help"), 0),
    (("sweep", "--help"), 0),
    (("run", "no_such_scenario"), 2),
    (("run", "point", "--set", "no_such_key=1"), 2),
    (("run", "point", "--duration", "-1"), 2),
])
def test_light_commands_import_no_heavy_package(argv, code):
    got, modules = _modules_after(*argv)
    assert got == code, f"qsim {' '.join(argv)}: exit code {got}, expected {code}"
    heavy = sorted({m.split(".")[0] for m in modules} & set(HEAVY))
    assert not heavy, f"qsim {' '.join(argv)} imported {heavy} (expected none of {HEAVY})"


def test_import_qsim_is_light_and_names_resolve_lazily():
    probe = ("import sys, json, qsim; before = sorted(sys.modules); s = qsim.Scenario; "
             "print(json.dumps([before, s.__module__]))")
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env, cwd=ROOT,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    before, where = json.loads(out.stdout)
    heavy = sorted({m.split(".")[0] for m in before} & set(HEAVY + ("numpy",)))
    assert not heavy, f"import qsim imported {heavy}"
    assert where == "qsim.scenario", f"qsim.Scenario resolved to a class from {where!r}"


def test_a_run_with_the_estimator_imports_neither_filterpy_nor_scipy_stats_nor_scipy_linalg(tmp_path):
    """The default run path (estimator on, compiled kernels) flies without the filterpy reference, and a warm
    run without ``scipy.linalg`` (about 0.5 s of start-up): numba's BLAS check is answered without it
    (``qsim/_jit.py``) and the reference filter's expm is read from its on-disk copy. The first probe fills
    the caches (a cold numba compile or the first expm imports scipy.linalg, once); the second is asserted."""
    argv = ("run", "point", "--estimator", "on", "--duration", "0.2", "--quiet")
    for _ in range(2):
        got, modules = _modules_after(*argv)
        assert got == 0, f"qsim run point exited {got}"
    bad = sorted(m for m in modules if m.split(".")[0] in ("filterpy", "matplotlib", "rerun")
                 or m.startswith(("scipy.stats", "scipy.linalg")))
    assert not bad, f"qsim run point imported {bad[:10]}"
    assert "numba" in modules and "mujoco" in modules, "the probe did not run the compiled MuJoCo loop"


_BLAS_PROBE = r"""
import json, sys
import numpy as np
import qsim._jit as J
import numba
light = J._light_blas_check()  # what a cache miss of a qsim function runs before the compile
import numba.np.arraymath as am, numba.np.linalg as nl
before = "scipy.linalg" in sys.modules
@numba.njit
def f(a, b):
    return np.dot(a, b)
a = np.array([[4.0, 1.0, 0.5], [1.0, 3.0, 0.2], [0.5, 0.2, 2.0]]); b = np.arange(9.0).reshape(3, 3)
d = f(a, b)
print(json.dumps({"light": light, "scipy_linalg_before": before, "have_blas": am._HAVE_BLAS,
                  "restored": nl.ensure_blas.__module__ == "numba.np.linalg" and am.ensure_blas is nl.ensure_blas,
                  "dot_err": float(np.abs(d - a @ b).max())}))
"""


def test_light_blas_check_leaves_numba_blas_working():
    """The light BLAS check (``qsim/_jit.py``) skips importing scipy.linalg at numba's target initialisation
    and puts numba's own ``ensure_blas`` back: a function compiled afterwards with np.dot (BLAS dgemm through
    scipy's cython_blas, found at run time) gives numpy's product to 1e-12."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    env.pop("NUMBA_DISABLE_JIT", None)
    out = subprocess.run([sys.executable, "-c", _BLAS_PROBE], capture_output=True, text=True, env=env, cwd=ROOT,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["light"] and not res["scipy_linalg_before"], f"the light check was not used: {res}"
    assert res["have_blas"] and res["restored"], f"numba's BLAS state after the light check: {res}"
    assert res["dot_err"] < 1e-12, f"BLAS result off: {res}"


_LIGHT_PROBE = r"""
import contextlib, io, json, sys
import numpy as np
import numba
from numba.core import caching
import qsim._jit as J
if sys.argv[1] == "full":  # numba's own load, with the full target refresh
    caching.Cache.load_overload = caching.Cache.load_overload.real
from qsim.cli import main
with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
    code = main(["run", "path", "--estimator", "on", "--duration", "2", "--quiet", "--summary", sys.argv[2]])
refreshed = "numba.np.arraymath" in sys.modules  # imported by the full refresh only
other = None
if sys.argv[1] == "light":
    # after the light loads: a function qsim does not own, compiled in the same process (the compiler refreshes
    # the target itself), using arrays, BLAS and a string
    @numba.njit
    def f(a):
        return np.dot(a, a)[0, 0] + len("abc")
    other = f(np.array([[1.0, 2.0], [3.0, 4.0]]))
print(json.dumps({"code": code, "refreshed": refreshed, "light": J.LIGHT_LOAD, "other": other}))
"""


def test_qsim_kernels_load_without_numbas_full_refresh_and_fly_the_same():
    """qsim's cached functions load without numba's full target refresh (``_jit._light_load``: about 0.2 s of
    a warm start-up): a warm ``qsim run path`` with the estimator never imports the lowering registries the
    refresh installs, its summary equals a run loaded numba's own way (wall times aside), and a function
    compiled afterwards in the same process (arrays, BLAS, a string) gives its closed form (1·1 + 2·3 + 3 = 10). A symbol missing from the light load would abort the process (LLVM cannot resolve it)
    instead of passing."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    env.pop("NUMBA_DISABLE_JIT", None)
    got = {}
    for how in ("warm-up", "light", "full"):  # the first fills the cache if this checkout's is cold
        summary = Path(os.environ.get("TMPDIR", "/tmp")) / f"qsim-light-{os.getpid()}-{how}.json"
        out = subprocess.run([sys.executable, "-c", _LIGHT_PROBE, how,
                              str(summary)], capture_output=True, text=True, env=env, cwd=ROOT, timeout=900)
        assert out.returncode == 0, f"{how}: exit {out.returncode}: {out.stderr[-2000:]}"
        res = json.loads(out.stdout.strip().splitlines()[-1])
        metrics = json.loads(summary.read_text())["metrics"]
        summary.unlink()
        for m in metrics.values():
            m.pop("wall_time_s", None)
            m.pop("real_time_factor", None)
        got[how] = (res, metrics)
    (light, m_light), (full, m_full) = got["light"], got["full"]
    assert light["code"] == 0 and full["code"] == 0, (light, full)
    assert light["light"] and not light["refreshed"], f"the warm run did numba's full refresh: {light}"
    assert full["refreshed"], f"the reference run did not refresh: is the probe's switch working? {full}"
    assert light["other"] == 10.0, light
    assert m_light == m_full, "the light load flew a different run"


def test_the_light_load_reads_the_machine_code_of_a_cached_kernel():
    """The light load decides whether to put the hash-secret symbols in place from the cached machine code: for
    a cached qsim kernel it finds the object code (an ELF object on Linux) and no hash secret in it; a payload
    of another layout is answered with the secret itself, so the symbols are put in place rather than missed."""
    from numba.core.registry import cpu_target

    import qsim._jit as J
    from qsim.plant import _kernels as K

    if J.jit_disabled():
        pytest.skip("interpreted: nothing is cached")
    K.forces.compile(K.forces.signatures[0] if K.forces.signatures else
                     tuple(numba.typeof(np.zeros(n)) for n in (11, 10, 4, 14, 10, 4)))
    sig = K.forces.signatures[0]
    cache = K.forces._cache
    data = cache._cache_file.load(cache._index_key(sig, cpu_target.target_context.codegen()))
    assert data is not None, "forces is not in the cache"
    obj = J._object_code(data)
    assert obj[:4] == b"\x7fELF" or sys.platform != "linux", obj[:16]
    assert J._HASH_SECRET not in obj
    assert J._object_code((("lib", "bitcode", b"BC"), None)) == J._HASH_SECRET
    assert J._object_code(None) == J._HASH_SECRET


_WARM_PROBE = r"""
import json, sys
from numba.core import event
with event.install_recorder("numba:compile") as rec:
    from qsim.cli import main
    code = main(["run", "point", "--estimator", "on", "--duration", "0.2", "--quiet"])
from qsim.plant import _callback, mujoco_plant
compiled = sorted({e.data["dispatcher"].py_func.__qualname__ for _, e in rec.buffer if e.is_start})
print(json.dumps({"code": code, "compiled": compiled, "callback_cache_hits": _callback.control.cache_hits,
                  "callback_installed": mujoco_plant._CALLBACK is not None}))
"""


@pytest.mark.slow  # the first process fills an empty cache: a cold compile, about 30-60 s
def test_a_warm_process_compiles_nothing(tmp_path):
    """numba's cache serves every compiled function, the MuJoCo control callback (a cfunc) included: the
    second process on the same cache (a fresh NUMBA_CACHE_DIR, so the first one compiles) compiles nothing
    and loads the callback from the cache. This is what makes a warm ``qsim run`` start without compiling."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    runs = []
    for _ in range(2):
        out = subprocess.run([sys.executable, "-c", _WARM_PROBE], capture_output=True, text=True, env=env, cwd=ROOT,
                             timeout=900)
        assert out.returncode == 0, out.stderr[-2000:]
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    cold, warm = runs
    assert cold["code"] == 0 and warm["code"] == 0, f"exit codes {cold['code']}, {warm['code']}"
    assert cold["compiled"], "the first process on an empty cache compiled nothing (is the recorder working?)"
    assert cold["callback_installed"] and cold["callback_cache_hits"] == 0, f"cold process: {cold}"
    assert warm["compiled"] == [], f"a warm process compiled {warm['compiled']}"
    assert warm["callback_installed"] and warm["callback_cache_hits"] == 1, \
        f"the control callback was not loaded from the cache: {warm}"


@pytest.mark.slow  # a cold compile of every kernel, 42 s on 2 cores (qsim.jitcache.COLD_COMPILE)
def test_qsim_compile_fills_the_cache_for_every_shipped_scenario(tmp_path):
    """``qsim compile`` on an empty cache compiles (the README's install step, so a test suite or a benchmark
    never does); run again, it flies every shipped scenario and variant once more and compiles nothing, which is
    what "the cache serves them all" means."""
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
           "NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    env.pop("NUMBA_DISABLE_JIT", None)
    outs = [subprocess.run([sys.executable, "-m", "qsim.cli", "compile"], capture_output=True, text=True, env=env,
                           cwd=ROOT, timeout=900) for _ in range(2)]
    for o in outs:
        assert o.returncode == 0, o.stderr[-2000:]
    cold, warm = outs[0].stdout, outs[1].stdout
    import re

    m = re.search(r"qsim compile: (\d+) functions compiled", cold)
    assert m and int(m.group(1)) > 20 and "compiling kernels" in outs[0].stderr, (cold, outs[0].stderr[-500:])
    # it shows its progress: functions done and the elapsed time, as it goes
    steps = re.findall(r"^qsim compile: (\d+) functions compiled, (\d+) s elapsed; scenario \d+ of \d+ ", outs[0].stderr,
                       flags=re.M)
    assert len(steps) >= 2 and [int(n) for n, _ in steps] == sorted(int(n) for n, _ in steps), outs[0].stderr[-2000:]
    assert "nothing to compile, the cache is warm" in warm and "compiling" not in outs[1].stderr, (warm, outs[1].stderr)

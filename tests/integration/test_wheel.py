"""The wheel works without the checkout: built from this repository, installed into a fresh virtual
environment, ``qsim list`` finds every scenario and ``qsim run point`` flies, from an unrelated folder.

The fresh environment gets the wheel with ``--no-deps`` and sees the heavy dependencies (mujoco, numpy,
numba, ...) of the environment running the tests through a ``.pth`` line, so nothing is downloaded but
the build backend (setuptools, wheel). ``.pth`` files inside that borrowed folder are not processed, so an
editable install of qsim there does not leak in; the test checks that the ``qsim`` it ran is the wheel's.
Marked ``slow`` (about half a minute: a build, an install, a cold numba compile).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import sysconfig
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCENARIOS = sorted(p.stem for p in (ROOT / "scenarios").glob("*.py") if not p.name.startswith("_"))
CAMPAIGNS = sorted(p.stem for p in (ROOT / "campaigns").glob("*.toml"))

pytestmark = pytest.mark.slow


def _run(cmd, cwd, env, timeout=600):
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert r.returncode == 0, f"{' '.join(map(str, cmd))} exited {r.returncode}:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    base = tmp_path_factory.mktemp("wheel")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    dist = base / "dist"
    _run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "-w", str(dist), str(ROOT)], base, env)
    wheels = list(dist.glob("qsim_quadrotor-*.whl"))
    assert len(wheels) == 1, f"expected one qsim_quadrotor wheel, got {[w.name for w in dist.iterdir()]}"

    target = base / "venv"
    venv.EnvBuilder(with_pip=False).create(target)
    py = target / "bin" / "python"
    site = Path(subprocess.check_output([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                                        text=True, env=env).strip())
    # the dependencies of the environment that runs the tests (not its qsim: see the module docstring)
    (site / "_deps_from_test_env.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    _run([sys.executable, "-m", "pip", "--python", str(py), "install", "-q", "--no-deps", "--no-index",
          str(wheels[0])], base, env)
    elsewhere = base / "elsewhere"
    elsewhere.mkdir()
    env["PATH"] = f"{target / 'bin'}{os.pathsep}{env.get('PATH', '')}"
    env["MPLBACKEND"] = "Agg"
    return {"venv": target, "site": site, "cwd": elsewhere, "env": env, "wheel": wheels[0]}


def test_wheel_carries_models_scenarios_and_campaigns(installed):
    import zipfile

    names = set(zipfile.ZipFile(installed["wheel"]).namelist())
    want = {f"qsim/_data/models/{p.name}" for p in (ROOT / "models").glob("*.xml")}
    want |= {f"qsim/_data/scenarios/{s}.py" for s in SCENARIOS} | {f"qsim/_data/campaigns/{c}.toml" for c in CAMPAIGNS}
    assert want <= names, f"missing from the wheel: {sorted(want - names)}"
    assert not any(n.startswith("qsim/_data/campaigns/figures") for n in names), "the README's images are not package data"


def test_installed_qsim_is_the_wheel_and_finds_its_data(installed):
    code = ("import json, qsim; from qsim._resources import data_dir; "
            "print(json.dumps({'qsim': qsim.__file__, 'models': str(data_dir('models')), "
            "'scenarios': str(data_dir('scenarios'))}))")
    r = _run([str(installed["venv"] / "bin" / "python"), "-c", code], installed["cwd"], installed["env"])
    got = json.loads(r.stdout)
    site = str(installed["site"])
    for key in ("qsim", "models", "scenarios"):
        assert got[key].startswith(site), f"{key} resolved to {got[key]}, expected inside the fresh venv's {site}"


def test_qsim_list_from_an_unrelated_folder(installed):
    r = _run(["qsim", "list"], installed["cwd"], installed["env"])
    listed = {ln.split()[0] for ln in r.stdout.splitlines() if ln.strip()}
    assert set(SCENARIOS) <= listed, f"qsim list from the wheel shows {sorted(listed)}, expected {SCENARIOS}"


def test_qsim_run_point_from_an_unrelated_folder(installed):
    out = installed["cwd"] / "point.json"
    _run(["qsim", "run", "point", "--duration", "2", "--quiet", "--summary", str(out)], installed["cwd"],
         installed["env"])
    s = json.loads(out.read_text())["metrics"]["point"]
    assert s["sim_time_s"] == pytest.approx(2.0, abs=0.011), f"flew {s['sim_time_s']} s, expected 2 s"
    assert s["crashed"] is False, f"the 2 s point run crashed: {s.get('crash_reason')}"
    # 2 s into the point task (target 1.2 m away) the vehicle has left hover and tracks the smoothed reference
    assert 0 < s["position_max_m"] < 0.05, f"max tracking error {s['position_max_m']} m, expected in (0, 0.05) m"


def test_builtin_campaign_spec_by_name_from_an_unrelated_folder(installed):
    code = "from qsim.campaign import load_spec; s = load_spec('noise_sweep'); print(s.name, len(s.points))"
    r = _run([str(installed["venv"] / "bin" / "python"), "-c", code], installed["cwd"], installed["env"])
    assert r.stdout.split() == ["noise_sweep", "3"], f"load_spec('noise_sweep') from the wheel gave {r.stdout!r}"

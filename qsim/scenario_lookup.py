"""Finding scenarios: the built-in scenario scripts by name, or a scenario script by path.

A scenario script is a Python file with a module-level ``SCENARIO = qsim.Scenario(...)``; the built-in ones
are ``scenarios/NAME.py`` (the checkout's folder, or the wheel's package data: :func:`qsim._resources.data_dir`).
Library code (campaigns, ``qsim compile``, the benchmark) and the command line both look scenarios up here.
Light: only the standard library and :mod:`qsim.scenario` are imported.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

from qsim._resources import data_dir
from qsim.scenario import Scenario

__all__ = ["SCENARIO_DIR", "list_scenarios", "load_scenario"]

SCENARIO_DIR = data_dir("scenarios")  # the checkout's scenarios/, or the wheel's package data


def list_scenarios() -> dict[str, str]:
    """Built-in scenario names → one-line description (read from the scripts' SCENARIO)."""
    out = {}
    for path in sorted(SCENARIO_DIR.glob("*.py")):
        if path.name.startswith("_"):
            continue
        try:
            out[path.stem] = _load_script(path).description
        except Exception as exc:  # a broken script should not hide the others
            out[path.stem] = f"(cannot load: {exc})"
    return out


def _load_script(path: Path) -> Scenario:
    spec = importlib.util.spec_from_file_location(f"qsim_scenario_{path.stem}", path)
    if spec is None or spec.loader is None:
        raise ValueError(f"scenario: cannot import {str(path)!r}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    sc = getattr(module, "SCENARIO", None)
    if not isinstance(sc, Scenario):
        raise ValueError(f"scenario script {str(path)!r}: expected a module-level SCENARIO = qsim.Scenario(...)")
    return sc


def load_scenario(name_or_path: str) -> Scenario:
    """A built-in name (``point``) or a path to a scenario script (``my/flight.py``)."""
    p = Path(name_or_path)
    if p.suffix == ".py":
        if not p.is_file():
            raise ValueError(f"scenario: expected an existing scenario script, got {name_or_path!r}")
        return _load_script(p)
    path = SCENARIO_DIR / f"{name_or_path}.py"
    if not path.is_file() or name_or_path.startswith("_"):
        names = ", ".join(sorted(list_scenarios()))
        raise ValueError(f"scenario: unknown name {name_or_path!r}; expected one of {names} or a path to a .py script")
    return _load_script(path)

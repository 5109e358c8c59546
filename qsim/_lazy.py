"""PEP 562 lazy exports for qsim's packages: names imported from their modules on first use.

``import qsim``, ``qsim --help`` and ``qsim list`` must not import mujoco, numba, scipy or filterpy
(``tests/unit/test_imports.py``), so a package lists ``name → module`` and imports the module only when the
name is looked up; the value is then kept in the package, so later lookups skip ``__getattr__``.
"""

from __future__ import annotations

import importlib
import sys

__all__ = ["lazy_exports"]


def lazy_exports(package: str, table: dict[str, str]):
    """``(__getattr__, __dir__)`` for the package named ``package``, serving the names of ``table``."""

    def __getattr__(name: str):
        module = table.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module), name)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__():
        mod = sys.modules[package]
        return sorted({*vars(mod), *getattr(mod, "__all__", ())})

    return __getattr__, __dir__

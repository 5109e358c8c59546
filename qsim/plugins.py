"""Named plugin classes of one kind (controllers, estimators): one registry type for both.

A name resolves, in this order, to a built-in (an import path, loaded on first use), a class registered at
run time (``qsim.register_controller`` / ``qsim.register_estimator``), an installed package's entry point in
the kind's group, or ``module:Class`` / ``path/file.py:Class`` for code outside any package. Every failure
is a one-line ``ValueError`` that names the field (``controller`` or ``estimator``).
"""

from __future__ import annotations

import importlib
import os
import sys
from typing import Callable

__all__ = ["Registry", "load"]


def _import(mod: str):
    """``mod`` imported; a path ``dir/file.py`` is loaded from the file, and a module not found on ``sys.path`` is
    looked for in the working directory too (``--controller examples.pd:PDController`` from a checkout)."""
    if mod.endswith(".py") or os.sep in mod or "/" in mod:
        from importlib import util as ilu

        path = os.path.abspath(mod)
        name = "qsim_user_" + os.path.splitext(os.path.basename(path))[0]
        if name in sys.modules:
            return sys.modules[name]
        spec = ilu.spec_from_file_location(name, path)
        if spec is None or not os.path.isfile(path):
            raise ImportError(f"no file {mod!r}")
        module = ilu.module_from_spec(spec)
        sys.modules[name] = module
        try:
            spec.loader.exec_module(module)
        except BaseException:
            del sys.modules[name]  # a later load tries the file again, not the half-run module
            raise
        return module
    try:
        return importlib.import_module(mod)
    except ModuleNotFoundError as e:
        cwd = os.getcwd()
        if e.name != mod.split(".")[0] or cwd in sys.path or "" in sys.path:
            raise
        sys.path.append(cwd)
        return importlib.import_module(mod)


def load(spec: str, what: str):
    """The object ``module:attr.attr`` names; a one-line ValueError naming ``what`` otherwise."""
    mod, _, attr = spec.rpartition(":")
    try:
        obj = _import(mod)
        for part in attr.split("."):
            obj = getattr(obj, part)
    except (ImportError, AttributeError) as e:
        from qsim.errors import where

        at = where(e)
        raise ValueError(f"{what}: cannot load {spec!r} ({type(e).__name__}{' at ' + at if at else ''}: {e})") \
            from None
    except Exception as e:  # the module itself fails: a syntax error, an exception at import
        from qsim.errors import where

        at = where(e)
        msg = e.msg if isinstance(e, SyntaxError) else str(e)
        raise ValueError(f"{what}: cannot load {spec!r}: {type(e).__name__} at {at or '?'}: {msg}") from None
    return obj


class Registry:
    """The classes of one plugin kind.

    ``what``: the field name in errors (``"controller"``); ``group``: the entry-point group; ``builtin``:
    name → import path; ``fits``: whether a class is usable, with ``needs`` saying what it must have;
    ``aliases``: extra names for built-ins (``full`` → ``backstepping``); ``reserved``: names that mean
    something else (``on``/``off`` for estimators); ``also``: the other accepted words, for the error text.
    """

    def __init__(self, what: str, group: str, builtin: dict[str, str], fits: Callable[[type], bool], needs: str, *,
                 aliases: dict[str, str] | None = None, reserved: tuple[str, ...] = (), also: str = "") -> None:
        self.what, self.group, self.builtin, self.fits, self.needs = what, group, builtin, fits, needs
        self.aliases, self.reserved, self.also = dict(aliases or {}), reserved, also
        self.registered: dict[str, type] = {}

    def entry_points(self) -> dict:
        from importlib.metadata import entry_points

        return {ep.name: ep for ep in entry_points(group=self.group)}

    def register(self, name: str, cls: type | None = None):
        """Register ``cls`` under ``name``; usable as a decorator ``@register("name")``."""
        fn = f"register_{self.what}"
        if not isinstance(name, str) or not name or ":" in name or name.lower() in self.reserved:
            extra = f" (not {'/'.join(self.reserved)})" if self.reserved else ""
            raise ValueError(f"{fn}: expected a name without ':'{extra}, got {name!r}")

        def deco(c: type) -> type:
            if not self.fits(c):
                raise ValueError(f"{fn}: {c!r} needs {self.needs}")
            taken = name in self.builtin or name in self.aliases
            if taken or (name in self.registered and self.registered[name] is not c):
                raise ValueError(f"{fn}: name {name!r} is already taken")
            self.registered[name] = c
            return c

        return deco(cls) if cls is not None else deco

    def names(self) -> list[str]:
        """Every name the field accepts (besides ``module:Class``)."""
        return sorted({*self.builtin, *self.registered, *self.entry_points(), *self.aliases})

    def get(self, name: str) -> type:
        """The class behind ``name``; a one-line ValueError naming the field otherwise."""
        what = self.what
        if not isinstance(name, str) or not name:
            raise ValueError(f"{what}: expected {'an' if what[0] in 'aeiou' else 'a'} {what} name or module:Class, "
                             f"got {name!r}")
        name = self.aliases.get(name, name)
        if name in self.registered:
            return self.registered[name]  # checked by register()
        if name in self.builtin:  # a built-in passes the same check as any plugin
            cls = load(self.builtin[name], what)
        elif ":" in name:
            cls = load(name, what)
        else:
            eps = self.entry_points()
            if name not in eps:
                raise ValueError(f"{what}: unknown {what} {name!r}, expected {self.also}one of "
                                 f"{', '.join(self.names())} or module:Class")
            cls = eps[name].load()
        if not isinstance(cls, type) or not self.fits(cls):
            raise ValueError(f"{what}: expected a class with {self.needs}, got {cls!r} for {name!r}")
        return cls

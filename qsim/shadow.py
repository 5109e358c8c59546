"""A clone of this project in a folder named ``qsim`` shadows the package for Python started beside it.

``cd ~ && git clone … qsim && python -c "import qsim; qsim.Scenario"`` fails with ``AttributeError: module
'qsim' has no attribute 'Scenario'``: Python looks in the current folder first, finds ``~/qsim`` (the clone's
root, which has no ``__init__.py``) and imports it as an empty namespace package, so the installed package
(``~/qsim/qsim``) is never reached; ``qsim.__file__`` is then None. No code of the package runs in that case,
so the package cannot say so itself. The ``qsim`` command is not affected (its script puts its own folder
first), so it checks the folder it was started in and prints one line (:func:`shadow_note`): run Python from
another folder, or clone into a folder with another name (``git clone … qsim-quadrotor``).
"""

from __future__ import annotations

import os

__all__ = ["shadowing_clone", "shadow_note"]


def shadowing_clone(folder: str | os.PathLike | None = None) -> str | None:
    """The path of ``FOLDER/qsim`` when it is a clone of this project (its ``pyproject.toml`` names
    ``qsim-quadrotor``) that ``import qsim`` in Python started in ``folder`` would find instead of the package
    (it has no ``__init__.py``); None otherwise. ``folder``: default the current folder."""
    root = os.path.join(os.fspath(folder) if folder is not None else os.getcwd(), "qsim")
    if not os.path.isdir(root) or os.path.exists(os.path.join(root, "__init__.py")):
        return None
    try:
        with open(os.path.join(root, "pyproject.toml"), encoding="utf-8") as fh:
            text = fh.read(4096)
    except OSError:
        return None
    return root if "qsim-quadrotor" in text else None


def shadow_note(folder: str | os.PathLike | None = None) -> str | None:
    """One line for a shadowing clone (:func:`shadowing_clone`), None when there is none."""
    root = shadowing_clone(folder)
    if root is None:
        return None
    return (f"qsim: note: {root} is a clone of qsim: Python started in {os.path.dirname(root)} imports that folder "
            f"as an empty package (AttributeError: module 'qsim' has no attribute 'Scenario'); run Python from "
            f"another folder, or rename the clone (e.g. qsim-quadrotor)")

"""Where the data that ships with qsim lives: the MJCF models, the scenario scripts, the campaign specs.

In the repository they stay at the top level (``models/``, ``scenarios/``, ``campaigns/``), where one edits
them and where ``python scenarios/NAME.py`` runs them. A wheel carries the same folders as package data
in ``qsim/_data/`` (``setup.py`` maps them there), read through :mod:`importlib.resources`. The installed
package data wins when it exists (a wheel); otherwise, in a checkout or an editable install, the
checkout's folders are used. Only the standard library is imported here.
"""

from __future__ import annotations

import importlib.resources
from pathlib import Path

__all__ = ["data_dir", "model_file", "KINDS", "MODELS"]

KINDS = ("models", "scenarios", "campaigns")
MODELS = {"": "quadrotor.xml", "scene": "scene.xml"}  # the shipped MJCF files by a scenario's ``model`` key

_CHECKOUT = Path(__file__).resolve().parents[1]


def data_dir(kind: str) -> Path:
    """The folder of ``kind`` (one of :data:`KINDS`) as a real directory path (MuJoCo opens files by
    path and resolves ``<include>`` relative to them)."""
    if kind not in KINDS:
        raise ValueError(f"data kind: expected one of {', '.join(KINDS)}, got {kind!r}")
    packaged = importlib.resources.files("qsim").joinpath("_data", kind)
    if packaged.is_dir():
        # installed from a wheel: always a plain directory (wheels are unpacked, never imported from a zip)
        return Path(str(packaged))
    return _CHECKOUT / kind


def model_file(key: str) -> Path:
    """The shipped MJCF file of a scenario's ``model`` key (:data:`MODELS`: ``""`` the free-space vehicle,
    ``"scene"`` with a floor), without importing MuJoCo."""
    return data_dir("models") / MODELS[key]

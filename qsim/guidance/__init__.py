"""Guidance: the path tracker (eq. (62)-(63)), the reference smoothing filter W(s) (eq. (64)), the flat-output
trajectories (:mod:`qsim.guidance.trajectory`) and the :class:`Reference` they hand the controller.

Names are imported on first use (PEP 562): scenario validation loads ``qsim.guidance.trajectory`` (a scenario with
a ``trajectory`` key, e.g. ``qsim list`` reading ``figure8``) without numba.
"""

from __future__ import annotations

from qsim._lazy import lazy_exports

__all__ = ["PathTracker", "ReferenceFilter", "Reference", "prepend_start"]

_LAZY = {
    "PathTracker": "qsim.guidance.path_tracker",
    "prepend_start": "qsim.guidance.path_tracker",
    "ReferenceFilter": "qsim.guidance.reference_filter",
    "Reference": "qsim.guidance.reference",
}

__getattr__, __dir__ = lazy_exports(__name__, _LAZY)

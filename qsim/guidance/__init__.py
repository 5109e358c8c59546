"""Guidance: the path tracker (eq. (62)-(63)) and the reference smoothing filter W(s) (eq. (64))."""

from qsim.guidance.path_tracker import PathTracker, prepend_start
from qsim.guidance.reference_filter import ReferenceFilter

__all__ = ["PathTracker", "ReferenceFilter", "prepend_start"]

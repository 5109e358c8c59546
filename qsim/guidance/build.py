"""The guidance block of the loop, built from the scenario: the target selector and the reference it feeds.

:func:`make_guidance` returns ``(tracker, reference)``: the path tracker (62)-(63) that picks the target from the
state, and the reference generator the controller reads each control sample (the smoothing filter W(s) of
eq. (64)). The loop calls ``tracker.update(position, yaw) -> target`` and then the reference's
``reference_step(target) -> Reference`` (or ``outputs()`` then ``step(target)``).
"""

from __future__ import annotations

from qsim.guidance.path_tracker import PathTracker
from qsim.guidance.reference_filter import ReferenceFilter

__all__ = ["make_guidance"]


def make_guidance(sc) -> tuple[PathTracker, ReferenceFilter]:
    """The path tracker (62)-(63) and the reference filter, started at the initial position and yaw."""
    yaw0 = sc.initial_rpy[2]
    tracker = PathTracker.from_start(sc.initial_position, yaw0, sc.waypoints, dzeta0=sc.dzeta0, dpsi0=sc.dpsi0)
    filt = ReferenceFilter(p_w=sc.filter_pole, Ts=sc.control_dt, channels=4)
    filt.reset((*sc.initial_position, yaw0))
    return tracker, filt

"""The guidance block of the loop, built from the scenario: the target selector and the reference it feeds.

:func:`make_guidance` returns ``(tracker, reference)``. The loop calls ``tracker.update(position, yaw) -> target``
and then the reference's ``reference_step(target) -> Reference`` once per control sample (or, for the reference
filter, ``outputs()`` then ``step(target)``). Two implementations, chosen by the scenario's ``trajectory`` key:

- none (the default): the paper's path tracker (62)-(63), which picks the target from the state, and the
  smoothing filter W(s) of eq. (64);
- a trajectory table: :class:`~qsim.guidance.trajectory.TrajectoryTracker` (the trajectory's pose at t_k as the
  target, the waypoints passed counted by time) and :class:`~qsim.guidance.trajectory.TrajectoryReference` (the
  flat outputs at t_k = k T_s, jerk and snap included), see :mod:`qsim.guidance.trajectory`.
"""

from __future__ import annotations

from qsim.guidance.path_tracker import PathTracker
from qsim.guidance.reference_filter import ReferenceFilter

__all__ = ["make_guidance"]


def make_guidance(sc):
    """``(tracker, reference)`` started at the initial position and yaw: the path tracker (62)-(63) and the
    reference filter, or the scenario's trajectory (``sc.trajectory``)."""
    yaw0 = sc.initial_rpy[2]
    spec = getattr(sc, "trajectory", None)
    if spec is not None:
        from qsim.guidance.trajectory import (TrajectoryReference, TrajectoryTracker, build_trajectory,
                                              trajectory_spec)

        traj, points = build_trajectory(trajectory_spec(spec, len(sc.waypoints)), sc.initial_position, yaw0,
                                        sc.waypoints)
        return TrajectoryTracker(traj, points, sc.control_dt), TrajectoryReference(traj, sc.control_dt)
    tracker = PathTracker.from_start(sc.initial_position, yaw0, sc.waypoints, dzeta0=sc.dzeta0, dpsi0=sc.dpsi0)
    filt = ReferenceFilter(p_w=sc.filter_pole, Ts=sc.control_dt, channels=4)
    filt.reset((*sc.initial_position, yaw0))
    return tracker, filt

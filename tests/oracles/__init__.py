"""Test oracles and harnesses: code the tests compare qsim against, never a runtime path of qsim.

* ``filterpy_ekf``: EKF1 and EKF2 as ``filterpy.kalman.ExtendedKalmanFilter`` subclasses, their F and Q built
  in numpy from the equations (independent of qsim's kernels);
* ``cascade``: the cascade's step order (Fig. 2, docs/equations.md §2.6: ω̂ → β̂ → a_t → coupling → both
  predictions; vision at its measurement time with IMU replay; the outputs) written once more in plain Python
  and numpy around the filterpy filters: the oracle of ``qsim.estimation.cascade.CascadeEstimator``, which
  runs the one compiled implementation, and, through the estimator seam, of a whole closed-loop flight;
* ``filters``: per-filter harnesses that drive qsim's compiled EKF1 and EKF2 functions on their own arrays,
  for tests of one filter in isolation (closed-form steady states, Riccati recursions).

``tests/conftest.py`` puts ``tests/`` on ``sys.path``, so tests import them as ``oracles.…``.
"""

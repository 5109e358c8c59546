"""The true and estimated trajectories of a run in TUM format (``qsim run NAME --tum DIR``), for trajectory
tools such as evo (``evo_ape tum truth.txt estimate.txt``).

Each line is ``timestamp tx ty tz qx qy qz qw``: the control sample's time [s], the position ζ (K_E) [m] and
the attitude as the unit quaternion of R_t(Φ, Θ, Ψ) (:func:`qsim.kinematics.quat_from_rpy`, reordered to
TUM's x y z w). The rows are those the summary's ``est_position_rms_m`` is computed over (qsim.series: every
kept series row where ζ̂ − ζ is finite), written in both files and with 17 significant digits, so evo's APE
without alignment (translation part) has RMSE = ``est_position_rms_m``. With the estimator off only the truth
is written (every row with a finite position). With ``--series-rate`` the series (and so the files) are
decimated while the summary stays exact: the RMSE then differs from the summary's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["write_tum", "read_tum", "tum_rows"]

_FMT = "%.17g"


def _quats(rpy: np.ndarray) -> np.ndarray:
    """(qx, qy, qz, qw) per row of Φ, Θ, Ψ."""
    from qsim.kinematics import quat_from_rpy

    q = np.array([quat_from_rpy(r) for r in rpy]).reshape(-1, 4)  # w, x, y, z
    return q[:, [1, 2, 3, 0]]


def tum_rows(t, position, rpy) -> np.ndarray:
    """The TUM table (timestamp tx ty tz qx qy qz qw) of the given rows."""
    t = np.asarray(t, dtype=float).reshape(-1, 1)
    return np.hstack([t, np.asarray(position, dtype=float), _quats(np.asarray(rpy, dtype=float))])


def _estimated(res) -> bool:
    S = res.series
    return "est_position" in S and bool(np.isfinite(np.asarray(S["est_position"], dtype=float)).any())


def write_tum(result, out_dir: str | Path, label: str) -> tuple[Path, Path | None]:
    """Write ``<label>_truth.txt`` and ``<label>_estimate.txt`` (TUM format) into ``out_dir`` (created if
    missing); ``label`` goes through :func:`viz.marks.safe_name`. Returns (truth path, estimate path), the
    estimate None when no estimator flew (the truth alone is written)."""
    from viz.marks import safe_name

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    S = result.series
    t = np.asarray(S["t"], dtype=float)
    pos, rpy = np.asarray(S["position"], dtype=float), np.asarray(S["rpy"], dtype=float)
    name = safe_name(label)
    truth_path, est_path = out / f"{name}_truth.txt", None
    head = "# timestamp tx ty tz qx qy qz qw"
    if _estimated(result):
        est, erpy = np.asarray(S["est_position"], dtype=float), np.asarray(S["est_rpy"], dtype=float)
        rows = np.all(np.isfinite(est - pos), axis=1)  # the rows of est_position_rms_m (qsim.series._SumSq)
        rows &= np.all(np.isfinite(rpy), axis=1) & np.all(np.isfinite(erpy), axis=1)
        est_path = out / f"{name}_estimate.txt"
        np.savetxt(est_path, tum_rows(t[rows], est[rows], erpy[rows]), fmt=_FMT, header=head[2:])
    else:
        rows = np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(rpy), axis=1)
    np.savetxt(truth_path, tum_rows(t[rows], pos[rows], rpy[rows]), fmt=_FMT, header=head[2:])
    return truth_path, est_path


def read_tum(path: str | Path) -> np.ndarray:
    """The rows of a TUM file (N × 8)."""
    return np.loadtxt(path, comments="#", ndmin=2)

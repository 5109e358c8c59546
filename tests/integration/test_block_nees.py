"""The estimator's covariance block by block in the outputs, and the NEES of each block: a user can compute any
block NEES from Result.series alone, and gets the same numbers as the loop's series and summary."""

from __future__ import annotations

import numpy as np
import pytest

import qsim
from qsim.kinematics import R_t_batch, wrap_angle
from qsim.scenario_lookup import load_scenario


@pytest.fixture(scope="module")
def path_run():
    sc = load_scenario("path").with_overrides({"duration": 4.0}, variants=())
    return qsim.simulate(sc, seed=2)


def _nees(P, e):
    ok = np.isfinite(e).all(axis=1) & np.isfinite(P).all(axis=(1, 2))
    out = np.full(len(e), np.nan)
    out[ok] = [float(x @ np.linalg.solve(p, x)) for p, x in zip(P[ok], e[ok])]
    return out


def test_each_block_nees_follows_from_the_outputs_alone(path_run):
    S = path_run.series
    att = S["est_rpy"] - S["rpy"]
    att[:, 2] = wrap_angle(att[:, 2])
    # EKF2 estimates v in K_H: v̂_H = R_t(η̂)ᵀ ζ̇̂ and the truth R_t(η)ᵀ ζ̇, both from the outputs
    v_hat = np.einsum("nji,nj->ni", R_t_batch(S["est_rpy"]), S["est_velocity"])
    v_true = np.einsum("nji,nj->ni", R_t_batch(S["rpy"]), S["velocity"])
    errors = {"attitude": att, "gyro_bias": S["est_gyro_bias"] - S["gyro_bias"], "velocity": v_hat - v_true,
              "accel_bias": S["est_accel_bias"] - S["accel_bias"], "position": S["est_position"] - S["position"]}
    for block, e in errors.items():
        P = S[f"cov_{block}"].reshape(-1, 3, 3)
        assert np.isfinite(P).all() and np.allclose(P, P.transpose(0, 2, 1)), block
        mine, theirs = _nees(P, e), S[f"nees_{block}"]
        assert np.isfinite(theirs).all(), block
        np.testing.assert_allclose(mine, theirs, rtol=1e-7, err_msg=block)
        assert path_run.metrics[f"nees_mean_{block}"] == pytest.approx(float(np.mean(theirs)), rel=1e-12)


def test_the_blocks_are_the_filters_diagonal_blocks(path_run):
    """√diag of each block is the filter's σ series (EKF1: η, gyro bias; EKF2: v, accel bias, ζ)."""
    S = path_run.series
    for block, std, i0 in (("attitude", "ekf1_std", 0), ("gyro_bias", "ekf1_std", 3), ("velocity", "ekf2_std", 0),
                           ("accel_bias", "ekf2_std", 3), ("position", "ekf2_std", 6)):
        d = np.sqrt(np.diagonal(S[f"cov_{block}"].reshape(-1, 3, 3), axis1=1, axis2=2))
        np.testing.assert_allclose(d, S[std][:, i0:i0 + 3], rtol=1e-12, err_msg=block)


def test_the_full_nees_is_not_the_sum_of_the_blocks(path_run):
    """Each block NEES is its own test: the 9-state NEES of EKF2 weighs the cross-covariances too, so it differs
    from the sum of its three blocks (what lets block errors cancel in it)."""
    S = path_run.series
    total = S["nees_velocity"] + S["nees_accel_bias"] + S["nees_position"]
    assert np.nanmax(np.abs(total - S["nees_ekf2"]) / S["nees_ekf2"]) > 1e-3


def test_true_state_runs_have_no_covariance():
    r = qsim.simulate(load_scenario("point").with_overrides({"duration": 1.0}, variants=()))
    assert np.isnan(r.series["cov_position"]).all() and r.metrics["nees_mean_position"] is None


class _FixedCovariance:
    """The truth, with a fixed covariance (ζ, ζ̇, η): a plugin that gives covariance()."""

    kinds = ("truth",)
    P = np.diag([0.01, 0.02, 0.03, 0.1, 0.2, 0.3, 1e-3, 2e-3, 3e-3]) + 1e-4

    def __init__(self, params, settings, initial, rng):
        self.x = None

    def update(self, kind, t, sample):
        self.x = sample

    def estimate(self, t):
        x = self.x
        return qsim.Estimate(tuple(v + 0.05 for v in x.position), x.velocity, x.rpy, x.rpy_rate)

    def covariance(self):
        return self.P


def test_a_plugins_covariance_and_block_nees_are_in_the_outputs():
    qsim.register_estimator("fixed-covariance-test", _FixedCovariance)
    r = qsim.simulate(load_scenario("point").with_overrides({"duration": 1.0, "estimator": "fixed-covariance-test"},
                                                             variants=()))
    S = r.series
    np.testing.assert_array_equal(S["est_cov"], np.broadcast_to(_FixedCovariance.P.reshape(81), S["est_cov"].shape))
    want = float(np.full(3, 0.05) @ np.linalg.solve(_FixedCovariance.P[:3, :3], np.full(3, 0.05)))
    np.testing.assert_allclose(S["nees_position"], want, rtol=1e-9)  # a 5 cm offset on each axis, P's ζ block
    np.testing.assert_allclose(S["nees_velocity"], 0.0, atol=1e-20)
    assert r.metrics["nees_mean_position"] == pytest.approx(want, rel=1e-9)

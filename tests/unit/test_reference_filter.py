"""ReferenceFilter: W(s) of eq. (64), exact ZOH, checked against the closed-form numbers of docs/equations.md §4.

State indexing: x[0] is the fast section (pole −γ p_W) fed by the input r, x[n] is the output y;
A_d[i, j] is row i (the state being updated), column j.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from qsim.guidance import ReferenceFilter

TS = 0.01


def step_response(t_end: float, p_w: float = 1.0):
    """Unit step from rest at 0; returns times t_k = k T_s and y, ẏ, ÿ read from x_k."""
    flt = ReferenceFilter(p_w=p_w, Ts=TS, channels=1)
    flt.reset([0.0])
    n = int(round(t_end / TS))
    y, yd, ydd = np.empty(n + 1), np.empty(n + 1), np.empty(n + 1)
    for k in range(n + 1):
        (y[k],), (yd[k],), (ydd[k],) = flt.outputs()
        flt.step([1.0])
    return np.arange(n + 1) * TS, y, yd, ydd


def test_zoh_matrix_entries_p1_ts10ms():
    flt = ReferenceFilter(n=5, gamma=3.0, p_w=1.0, Ts=0.01)
    A, B = flt.A_d, flt.B_d
    for (i, j), want in {(0, 0): 0.970445534, (1, 1): 0.990049834, (1, 0): 0.009802150}.items():
        assert abs(A[i, j] - want) < 5e-10, f"A_d[{i},{j}] = {A[i, j]:.10f}, expected {want}"
    assert abs(B[0] - 0.029554466) < 5e-10, f"B_d[0] = {B[0]:.10f}, expected 0.029554466"
    # closed forms: e^{−γ p T_s} for the fast section, e^{−p T_s} on the rest of the diagonal
    assert abs(A[0, 0] - math.exp(-0.03)) < 1e-15, f"A_d[0,0] = {A[0, 0]!r}, expected e^-0.03 = {math.exp(-0.03)!r}"
    for i in range(1, 6):
        assert abs(A[i, i] - math.exp(-0.01)) < 1e-15, f"A_d[{i},{i}] = {A[i, i]!r}, expected {math.exp(-0.01)!r}"
    assert np.all(np.triu(A, 1) == 0.0), f"A_d must be lower-triangular, upper part max {np.abs(np.triu(A, 1)).max()}"
    assert A.shape == (6, 6) and B.shape == (6,), f"shapes {A.shape}, {B.shape}, expected (6, 6), (6,)"


def test_discrete_dc_gain_is_one_per_row():
    flt = ReferenceFilter()
    row_sums = flt.A_d.sum(axis=1) + flt.B_d
    assert np.max(np.abs(row_sums - 1.0)) < 1e-14, f"A_d·1 + B_d = {row_sums}, expected all 1 (DC gain 1)"


@pytest.mark.parametrize(
    "t, want", [(1.0, 0.001384), (3.0, 0.136509), (5.0, 0.498234), (8.0, 0.877713), (12.0, 0.990137)]
)
def test_unit_step_response_values(t, want):
    ts, y, _, _ = step_response(12.0)
    k = int(round(t / TS))
    assert abs(ts[k] - t) < 1e-12
    assert abs(y[k] - want) < 6e-7, f"y({t}) = {y[k]:.7f}, expected {want}"


def test_unit_step_velocity_peak_acceleration_and_no_overshoot():
    ts, y, yd, ydd = step_response(60.0)
    k = int(np.argmax(yd))
    assert abs(yd[k] - 0.192515) < 1e-6, f"max ẏ = {yd[k]:.7f}, expected 0.192515"
    assert abs(ts[k] - 4.3528) <= TS / 2 + 1e-9, f"max ẏ at {ts[k]:.4f} s, expected 4.3528 s (±T_s/2)"
    amax = np.max(np.abs(ydd))
    assert abs(amax - 0.085593) < 2e-6, f"max |ÿ| = {amax:.7f}, expected 0.085593"
    assert np.all(np.diff(y) >= -1e-15) and y.max() <= 1.0 + 1e-12, f"overshoot: max y = {y.max()!r}"
    assert abs(y[-1] - 1.0) < 1e-9, f"y(60) = {y[-1]!r}, expected 1 (DC gain) within 1e-9"
    assert abs(yd[-1]) < 1e-9 and abs(ydd[-1]) < 1e-9, f"ẏ(60) = {yd[-1]!r}, ÿ(60) = {ydd[-1]!r}, expected 0"


def test_time_scales_as_one_over_p_w():
    ts, y, _, _ = step_response(3.0, p_w=2.0)
    k = int(round(2.5 / TS))
    assert abs(y[k] - 0.498234) < 6e-7, f"p_W = 2: y(2.5) = {y[k]:.7f}, expected y(5) of p_W = 1 = 0.498234"


def test_derivative_outputs_match_numerical_derivatives():
    ts, y, yd, ydd = step_response(20.0)
    num_yd = (y[2:] - y[:-2]) / (2 * TS)
    num_ydd = (yd[2:] - yd[:-2]) / (2 * TS)
    err_v = np.max(np.abs(num_yd - yd[1:-1]))
    err_a = np.max(np.abs(num_ydd - ydd[1:-1]))
    # central differences are O(T_s²): |y'''| < 0.1 s⁻³ here, so the error is below ~2e-6
    assert err_v < 5e-6, f"max |ẏ − Δy/Δt| = {err_v:.2e}, expected < 5e-6"
    assert err_a < 5e-6, f"max |ÿ − Δẏ/Δt| = {err_a:.2e}, expected < 5e-6"


def test_reset_is_rest_and_constant_input_holds():
    flt = ReferenceFilter()
    r0 = [1.5, -2.0, 0.8, 7.0]
    flt.reset(r0)
    for _ in range(500):
        flt.step(r0)
    y, yd, ydd = flt.outputs()
    for c in range(4):
        assert abs(y[c] - r0[c]) < 1e-12, f"channel {c}: y = {y[c]!r}, expected {r0[c]} (at rest)"
        assert abs(yd[c]) < 1e-12 and abs(ydd[c]) < 1e-12, f"channel {c}: ẏ = {yd[c]!r}, ÿ = {ydd[c]!r}, expected 0"


def test_fast_step_equals_matrix_form_channels_independent():
    rng = np.random.default_rng(0)
    flt = ReferenceFilter(n=5, gamma=3.0, p_w=0.7, Ts=0.01, channels=4)
    flt.reset([0.3, -1.0, 2.0, 0.1])
    X = np.array(flt.state).T  # (N, channels)
    for _ in range(300):
        r = rng.normal(size=4)
        flt.step(r.tolist())
        X = flt.A_d @ X + np.outer(flt.B_d, r)
    err = np.max(np.abs(np.array(flt.state).T - X))
    assert err < 1e-12, f"scalar step vs A_d x + B_d r: max difference {err:.2e}, expected < 1e-12"


@pytest.mark.parametrize(
    "kwargs, name",
    [({"p_w": 0.0}, "p_w"), ({"p_w": -1.0}, "p_w"), ({"Ts": 0.0}, "Ts"), ({"Ts": math.nan}, "Ts"),
     ({"n": 1}, "n"), ({"n": 2.5}, "n"), ({"gamma": 0.0}, "gamma"), ({"channels": 0}, "channels")],
)
def test_constructor_validation(kwargs, name):
    with pytest.raises(ValueError, match=name) as exc:
        ReferenceFilter(**kwargs)
    assert "expected" in str(exc.value) and "got" in str(exc.value), f"message {exc.value!s} lacks expected/got"


def test_reset_validation():
    flt = ReferenceFilter()
    with pytest.raises(ValueError, match="r0"):
        flt.reset([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="r0"):
        flt.reset([0.0, 0.0, math.nan, 0.0])


def test_zoh_matrices_from_disk_equal_scipy_expm_bit_for_bit(tmp_path, monkeypatch):
    """The on-disk copy of expm (so a run need not import scipy.linalg) holds scipy's result exactly; a missing
    or damaged copy is computed again and rewritten."""
    from scipy.linalg import expm

    import qsim.guidance.reference_filter as RF

    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    n, gamma, p_w, Ts = 5, 3.0, 0.7, 0.01
    A, B = RF.continuous_matrices(n, gamma, p_w)
    M = np.zeros((n + 2, n + 2))
    M[: n + 1, : n + 1], M[: n + 1, n + 1] = A, B
    Md = expm(M * Ts)
    want_A, want_B = np.tril(Md[: n + 1, : n + 1]), Md[: n + 1, n + 1]
    path = RF._zoh_file(n, gamma, p_w, Ts)
    assert path.startswith(str(tmp_path)) and RF._zoh_cached(n, gamma, p_w, Ts) is None, path
    for how in ("computed", "read back", "damaged file"):
        if how == "damaged file":
            with open(path, "wb") as f:
                f.write(b"not an array")
        RF.zoh_matrices.cache_clear()
        A_d, B_d = RF.zoh_matrices(n, gamma, p_w, Ts)
        assert np.array_equal(A_d, want_A) and np.array_equal(B_d, want_B), \
            (how, float(np.abs(A_d - want_A).max()), float(np.abs(B_d - want_B).max()))
        stored = RF._zoh_cached(n, gamma, p_w, Ts)
        assert stored is not None and np.array_equal(stored[:, n + 1], want_B), how
    RF.zoh_matrices.cache_clear()


def test_compiled_calls_load_on_first_use_or_on_load_with_the_same_results():
    """A 4-channel filter loads its compiled calls on first use (the fused step never uses them) or when
    load() asks; either way the same outputs, bit for bit."""
    lazy, eager = ReferenceFilter(p_w=1.3), ReferenceFilter(p_w=1.3)
    assert not lazy._loaded and not eager._loaded
    eager.load()
    assert eager._loaded
    for f in (lazy, eager):
        f.reset([0.1, -0.2, 0.3, 0.4])
    got = []
    for f in (lazy, eager):
        seq = [f.reference_step((1.0, 2.0, 3.0, 0.5)), f.outputs()]
        f.step((1.0, 2.0, 3.0, 0.5))
        seq.append(f.state)
        got.append(seq)
    assert lazy._loaded and got[0] == got[1], got

"""Parameters: Table 2 defaults, derived closed-form numbers (docs/equations.md §3–4), validation."""

import math

import pytest

from qsim import QuadParams, load_params


def test_table2_defaults():
    p = QuadParams()
    v, r = p.vehicle, p.rotor
    assert (v.m, v.l, v.Ix, v.Iy, v.Iz) == (1.4, 0.23, 1.32e-2, 1.32e-2, 2.33e-2)
    assert v.Kt == (0.1, 0.1, 0.15) and v.Kr == (0.1, 0.1, 0.15)
    assert (r.b, r.d, r.Ir) == (1.759e-5, 1.759e-6, 5.626e-5)
    assert (r.k_omega0, r.k_omega1, r.k_omega2, r.k_u) == (94.37, 3.02, 0.005, 139.44)
    assert p.name == "paper"


def test_hover_numbers_match_equations_md():
    p = QuadParams()
    assert p.hover_speed == pytest.approx(441.810, abs=5e-4), p.hover_speed
    assert p.hover_voltage == pytest.approx(17.2448, abs=5e-5), p.hover_voltage
    assert p.rotor.b * p.hover_speed**2 == pytest.approx(3.4335, abs=5e-5)


def test_coherent_set_uses_rotor_inertia_times_k_omega2():
    paper, coherent = load_params("paper"), load_params("coherent")
    assert coherent.rotor.d == pytest.approx(2.813e-7, rel=1e-12), coherent.rotor.d
    assert paper.rotor.d / coherent.rotor.d == pytest.approx(6.253, abs=5e-4)
    # hover speed and voltage do not depend on d
    assert coherent.hover_voltage == pytest.approx(paper.hover_voltage, rel=1e-15)
    # d follows an overridden I_r unless d itself is given
    assert load_params("coherent", {"rotor.Ir": 5.9e-5}).rotor.d == pytest.approx(5.9e-5 * 0.005)
    assert load_params("coherent", {"rotor.d": 1e-6}).rotor.d == 1e-6


def test_overrides_nested_dotted_and_toml(tmp_path):
    assert load_params(overrides={"vehicle": {"m": 1.5}}).vehicle.m == 1.5
    assert load_params(overrides={"vehicle.Kt": [0.2, 0.2, 0.3]}).vehicle.Kt == (0.2, 0.2, 0.3)
    f = tmp_path / "p.toml"
    f.write_text('base = "coherent"\n[vehicle]\nm = 1.6\n[rotor]\nu_max = 20\n')
    p = load_params(toml_file=f)
    assert (p.name, p.vehicle.m, p.rotor.u_max) == ("coherent", 1.6, 20.0)
    assert p.rotor.d == pytest.approx(p.rotor.Ir * p.rotor.k_omega2)


@pytest.mark.parametrize(
    "overrides, words",
    [
        ({"vehicle.m": -1.0}, ["vehicle.m", "positive", "-1.0"]),
        ({"vehicle.Iz": 0.0}, ["vehicle.Iz", "positive", "0.0"]),
        ({"vehicle.Ix": -0.01}, ["vehicle.Ix", "positive"]),
        ({"vehicle.mass": 1.0}, ["unknown key", "'mass'"]),
        ({"engine.m": 1.0}, ["unknown group", "'engine'"]),
        ({"rotor.d": -1e-6}, ["rotor.d", "non-negative"]),
        ({"rotor.b": "x"}, ["rotor.b", "number", "'x'"]),
        ({"rotor.b": float("nan")}, ["rotor.b", "finite"]),
        ({"vehicle.Kt": [0.1, 0.1]}, ["vehicle.Kt", "3 numbers"]),
        ({"vehicle.Iz": 0.05}, ["triangle"]),
        ({"rotor.u_max": -1.0}, ["rotor.u_max", "u_min"]),
    ],
)
def test_bad_values_name_field_expected_and_received(overrides, words):
    with pytest.raises(ValueError) as exc:
        load_params(overrides=overrides)
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg, msg


def test_bad_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[vehicle\nm = ")
    with pytest.raises(ValueError, match="malformed TOML"):
        load_params(toml_file=bad)
    with pytest.raises(ValueError, match="expected an existing TOML file"):
        load_params(toml_file=tmp_path / "missing.toml")
    with pytest.raises(ValueError, match="expected one of paper, coherent"):
        load_params("fancy")


def test_params_are_frozen_and_separate_objects():
    plant = load_params()
    ctrl = plant.replace(vehicle={"m": 1.5})
    assert plant.vehicle.m == 1.4 and ctrl.vehicle.m == 1.5
    with pytest.raises(Exception):
        plant.vehicle.m = 2.0  # type: ignore[misc]
    assert math.isclose(ctrl.hover_speed, math.sqrt(1.5 * 9.81 / (4 * 1.759e-5)))

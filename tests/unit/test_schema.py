"""The declared result schema (qsim.schema): per-column units, labels, and the figures and summary reading them."""

import json

import numpy as np
import pytest

from qsim.schema import LOOP, SeriesSpec, column_units, describe, label, result_schema


@pytest.mark.parametrize("unit, width, expected", [
    ("m", 3, ("m", "m", "m")),
    ("m, m, m, rad", 4, ("m", "m", "m", "rad")),
    ("m/s, m/s², m", 9, ("m/s",) * 3 + ("m/s²",) * 3 + ("m",) * 3),
    ("", 2, ("", "")),
])
def test_column_units_one_per_column_or_per_equal_group(unit, width, expected):
    assert column_units(unit, width) == expected


def test_a_unit_string_that_fits_no_rule_is_an_error_naming_the_series():
    with pytest.raises(ValueError, match=r"my_diag: unit 'm, rad' has 2 parts for 3 columns"):
        column_units("m, rad", 3, "my_diag")
    with pytest.raises(ValueError, match="series 'bad'"):
        result_schema({"t": (0, 1), "bad": (1, 4)}, {"bad": (3, "m, rad", "", "")})


def test_every_loop_series_has_units_for_its_columns():
    from qsim.sim import SERIES

    assert set(LOOP) == set(SERIES), set(LOOP) ^ set(SERIES)
    for name, width in SERIES.items():
        assert len(column_units(LOOP[name][0], width, name)) == width, name


def test_label_takes_the_columns_unit_and_leaves_dimensionless_bare():
    schema = result_schema({"target": (0, 4), "d": (4, 5)}, {"d": (1, "-", "", "a ratio")})
    assert label(schema, "target", 1, "y") == "y [m]" and label(schema, "target", 3, "Ψ") == "Ψ [rad]"
    assert label(schema, "d") == "d"
    assert label({}, "rotor_speeds", 2, "Ω3") == "Ω3 [rad/s]"  # a result without a schema: the loop's units


def _point_run(**ov):
    from qsim.runner import load_scenario
    from qsim.sim import simulate

    return simulate(load_scenario("point").with_overrides({"duration": 0.3, **ov}), seed=0)


def test_the_figures_take_their_units_from_the_schema():
    """Change a unit in the run's schema and the figure's axis label follows (nothing in viz/ names it)."""
    from viz.plots import fig_motors, fig_position_attitude

    res = _point_run()
    res.schema["position"] = res.schema["position"]._replace(unit="ft")
    res.schema["u_volts"] = res.schema["u_volts"]._replace(unit="kV")
    fig = fig_position_attitude(res, "t")
    assert [a.get_ylabel() for a in fig.axes[0::2]] == ["x [ft]", "y [ft]", "z [ft]"], [a.get_ylabel() for a in fig.axes]
    fig2 = fig_motors(res, "t")
    assert fig2.axes[0].get_ylabel() == "u1 [kV]", fig2.axes[0].get_ylabel()



def test_a_plugins_declared_series_reach_the_figures_and_the_summary(tmp_path, capsys):
    from qsim.runner import load_scenario, run_scenario
    from viz.options import ViewOptions

    sc = load_scenario("point").with_overrides({"duration": 0.5, "controller": "se3"})
    out = run_scenario(sc, seed=0, summary=str(tmp_path / "s.json"), view=ViewOptions(plots=str(tmp_path / "f")))
    text = capsys.readouterr().out
    assert "declared series [point]: se3_attitude_error, se3_rate_error [rad/s]" in text, text
    assert str(tmp_path / "f" / "diagnostics.png") in out["figures"]["files"], out["figures"]
    written = json.loads((tmp_path / "s.json").read_text())["series"]["point"]
    assert written["se3_rate_error"]["units"] == ["rad/s"] * 3 and written["se3_rate_error"]["block"] == "plugin"
    assert written["position"]["unit"] == "m" and written["position"]["frame"] == "K_E"
    c0, c1 = written["se3_rate_error"]["columns"]
    assert c1 - c0 == 3


def test_the_diagnostics_figure_draws_each_declared_series_with_its_unit():
    from viz.plots import declared_series, fig_diagnostics

    res = _point_run(controller="se3")
    specs = declared_series(res)
    assert [s.name for s in specs] == ["se3_attitude_error", "se3_rate_error"], specs
    fig = fig_diagnostics(res, specs, "t")
    assert [a.get_ylabel() for a in fig.axes] == ["se3_attitude_error", "se3_rate_error [rad/s]"]
    line = fig.axes[1].get_lines()[0]
    assert np.array_equal(line.get_ydata(), res.series["se3_rate_error"][:, 0]), "the panel draws the series itself"


def test_describe_is_plain_data():
    spec = SeriesSpec("x", 2, "m, s", "K_E", "doc", (3, 5), "plugin")
    d = describe({"x": spec})
    assert json.loads(json.dumps(d)) == {"x": {"width": 2, "unit": "m, s", "units": ["m", "s"], "frame": "K_E",
                                               "description": "doc", "columns": [3, 5], "block": "plugin",
                                               "components": ["x[0]", "x[1]"]}}


def test_column_names_come_from_the_schema_for_legends():
    """The loop's series name their columns (COMPONENTS), a declared series may name its own (a fifth element),
    and a series without names gets name[j]."""
    from qsim.schema import components

    schema = result_schema({"est_position": (0, 3), "rpy": (3, 6), "est_std": (6, 15), "d": (15, 17),
                            "e": (17, 19), "u": (19, 20)},
                           {"est_std": (9, "m, m/s, rad", "K_E", "σ"), "d": (2, "-", "", "a pair", ("left", "right")),
                            "e": (2, "-", "", "no names"), "u": (1, "-", "", "one")})
    assert components(schema, "est_position") == ("x", "y", "z")
    assert components(schema, "rpy") == ("roll Φ", "pitch Θ", "yaw Ψ")
    assert components(schema, "est_std")[3:6] == ("ẋ", "ẏ", "ż") and len(components(schema, "est_std")) == 9
    assert components(schema, "d") == ("left", "right")
    assert components(schema, "e") == ("e[0]", "e[1]") and components(schema, "u") == ("u",)
    assert components({}, "ekf2_innovation", 3) == ("x", "y", "z"), "a result without a schema: the loop's names"
    with pytest.raises(ValueError, match=r"series 'd': expected 2 column names"):
        result_schema({"d": (0, 2)}, {"d": (2, "-", "", "a pair", ("only one",))})

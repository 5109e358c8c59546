"""Campaign specs: the run list, the seeds, the random draws, run IDs and up-front validation."""

import math

import numpy as np
import pytest

from qsim.campaign.spec import load_spec, parse_spec


def spec(**kw):
    data = {"scenario": "point", "overrides": {"duration": 1.0}}
    data.update(kw)
    return parse_spec(data)


def test_grid_is_the_cartesian_product_first_dimension_slowest():
    s = spec(seeds=2, sweep=[{"key": "controller", "values": ["full", "simplified"]},
                             {"key": "filter_pole", "values": [0.5, 1.0, 2.0]}])
    assert len(s.points) == 6 and len(s.runs) == 12, (len(s.points), len(s.runs))
    got = [dict(p.values) for p in s.points]
    assert got[:3] == [{"controller": "full", "filter_pole": v} for v in (0.5, 1.0, 2.0)], got
    assert got[3]["controller"] == "simplified", got
    # each point's scenario carries its values on top of the overrides
    sc = s.points[4].scenario
    assert (sc.controller, sc.filter_pole, sc.duration) == ("simplified", 1.0, 1.0), sc
    # point-major, seed-minor
    assert [(r.index, r.point, r.replicate) for r in s.runs[:4]] == [(0, 0, 0), (1, 0, 1), (2, 1, 0), (3, 1, 1)]


def test_no_sweep_is_one_point_of_the_base_scenario_without_variants():
    s = parse_spec({"scenario": "compare", "seeds": 3})  # compare has two variants
    assert len(s.points) == 1 and s.points[0].label == "base" and len(s.runs) == 3
    assert s.base.variants == (), s.base.variants


def test_common_seeds_are_shared_across_points_and_distinct_across_replicates():
    s = spec(seeds=4, sweep=[{"key": "filter_pole", "values": [0.5, 1.0, 2.0]}])
    by_point = [[r.seed for r in s.runs if r.point == p.index] for p in s.points]
    assert by_point[0] == by_point[1] == by_point[2], by_point
    assert len(set(by_point[0])) == 4, by_point[0]
    # adding points does not change the seeds (they depend on the replicate only)
    s2 = spec(seeds=4, sweep=[{"key": "filter_pole", "values": [0.5, 1.0, 2.0, 3.0, 4.0]}])
    assert [r.seed for r in s2.runs if r.point == 0] == by_point[0]
    # another root seed gives other seeds
    s3 = spec(seeds=4, root_seed=1, sweep=[{"key": "filter_pole", "values": [0.5]}])
    assert not set(r.seed for r in s3.runs) & set(by_point[0])


def test_independent_seeds_differ_for_every_run():
    s = spec(seeds=3, seed_mode="independent", sweep=[{"key": "filter_pole", "values": [0.5, 1.0]}])
    seeds = [r.seed for r in s.runs]
    assert len(set(seeds)) == 6, seeds
    assert all(isinstance(x, int) and 0 <= x < 2**32 for x in seeds), seeds


def test_seeds_follow_numpy_seedsequence_spawn():
    # the documented contract: replicate r gets SeedSequence(root).spawn(seeds)[r]
    s = spec(seeds=3, root_seed=42)
    children = np.random.SeedSequence(42).spawn(3)
    assert [r.seed for r in s.runs] == [int(c.generate_state(1)[0]) for c in children]


def test_uniform_draws_lie_in_range_and_are_reproducible():
    dim = {"key": "params.vehicle.m", "uniform": [1.3, 1.5], "count": 50}
    a = spec(sweep=[dim])
    vals = [p.scenario.plant_params().vehicle.m for p in a.points]
    assert len(vals) == 50 and all(1.3 <= v < 1.5 for v in vals), (min(vals), max(vals))
    assert len(set(vals)) == 50, "draws repeat"
    b = spec(sweep=[dim])
    assert [dict(p.values) for p in a.points] == [dict(p.values) for p in b.points]
    c = spec(sweep=[dim], root_seed=7)
    assert [dict(p.values) for p in a.points] != [dict(p.values) for p in c.points]


def test_adding_a_dimension_leaves_the_other_dimensions_draws_alone():
    d0 = {"key": "params.vehicle.m", "normal": [1.4, 0.02], "count": 3}
    one = spec(sweep=[d0])
    two = spec(sweep=[d0, {"key": "filter_pole", "uniform": [0.5, 2.0], "count": 2}])
    assert one.dimensions[0].values == two.dimensions[0].values


def test_normal_draws_have_the_asked_mean_and_std():
    n = 2000
    s = spec(sweep=[{"key": "filter_pole", "normal": [3.0, 0.2], "count": n}])
    x = np.array(s.dimensions[0].values)
    # 4.5-sigma bounds on the sample mean and the sample std (false-alarm rate < 1e-5)
    assert abs(x.mean() - 3.0) < 4.5 * 0.2 / math.sqrt(n), x.mean()
    assert abs(x.std(ddof=1) - 0.2) < 4.5 * 0.2 / math.sqrt(2 * (n - 1)), x.std(ddof=1)


def test_choice_draws_from_the_list():
    s = spec(sweep=[{"key": "controller", "choice": ["full", "simplified"], "count": 40}])
    vals = [v for (_, v), in (p.values for p in s.points)]
    assert set(vals) == {"full", "simplified"}, vals  # P(one missing in 40 fair draws) = 2^-39


def test_run_id_depends_on_the_configuration_not_on_the_position():
    a = spec(seeds=1, sweep=[{"key": "filter_pole", "values": [0.5, 1.0]}])
    b = spec(seeds=1, sweep=[{"key": "filter_pole", "values": [2.0, 1.0, 0.5]}])
    ids_a = {dict(a.points[r.point].values)["filter_pole"]: r.run_id for r in a.runs}
    ids_b = {dict(b.points[r.point].values)["filter_pole"]: r.run_id for r in b.runs}
    assert ids_a[0.5] == ids_b[0.5] and ids_a[1.0] == ids_b[1.0], (ids_a, ids_b)
    assert len(set(ids_b.values())) == 3, ids_b
    # another seed, another id
    c = spec(seeds=1, root_seed=5, sweep=[{"key": "filter_pole", "values": [0.5]}])
    assert c.runs[0].run_id != ids_a[0.5]


def test_nested_override_tables_become_dotted_keys():
    s = parse_spec({"scenario": "point", "overrides": {"duration": 1.0, "params": {"vehicle": {"m": 1.5}}}})
    assert s.base.plant_params().vehicle.m == 1.5, s.base.param_overrides


def test_load_spec_resolves_a_script_relative_to_the_spec_and_applies_cli_overrides(tmp_path):
    (tmp_path / "hop.py").write_text(
        "from qsim import Scenario\nSCENARIO = Scenario(name='hop', waypoints=[(0, 0, 0.5, 0)], duration=2.0)\n")
    (tmp_path / "c.toml").write_text('scenario = "hop.py"\nseeds = 2\n[overrides]\nfilter_pole = 2.0\n')
    s = load_spec(tmp_path / "c.toml", seeds=5, overrides={"duration": 1.0})
    assert s.name == "c" and s.base.name == "hop" and len(s.runs) == 5
    assert (s.base.duration, s.base.filter_pole) == (1.0, 2.0)


@pytest.mark.parametrize("data, words", [
    ({"seeds": 3, "sedd": 1}, ["sedd", "unknown key"]),
    ({"seeds": 0}, ["seeds", "positive integer", "0"]),
    ({"seed_mode": "paired"}, ["seed_mode", "paired"]),
    ({"metrics": []}, ["metrics", "non-empty"]),
    ({"overrides": {"duratoin": 2}}, ["duratoin", "unknown key"]),
    ({"overrides": {"seed": 2}}, ["overrides.seed", "root_seed"]),
    ({"sweep": [{"key": "params.vehicle.mass", "values": [1.0]}]}, ["mass"]),
    ({"sweep": [{"key": "filter_pole", "values": []}]}, ["filter_pole", "values", "non-empty", "[]"]),
    ({"sweep": [{"key": "filter_pole", "values": [1.0, -1.0]}]}, ["filter_pole", "-1.0", "positive"]),
    ({"sweep": [{"key": "controller", "values": ["full", "fancy"]}]}, ["controller", "fancy"]),
    ({"sweep": [{"key": "filter_pole", "uniform": [2.0, 1.0], "count": 3}]}, ["filter_pole", "uniform", "low < high"]),
    ({"sweep": [{"key": "filter_pole", "uniform": [1.0], "count": 3}]}, ["filter_pole", "uniform", "2 numbers"]),
    ({"sweep": [{"key": "filter_pole", "normal": [1.0, 0.0], "count": 3}]}, ["filter_pole", "normal", "std > 0"]),
    ({"sweep": [{"key": "filter_pole", "normal": [1.0, 0.1]}]}, ["filter_pole", "count", "none"]),
    ({"sweep": [{"key": "filter_pole", "normal": [1.0, 0.1], "count": 0}]}, ["filter_pole", "count", "positive"]),
    ({"sweep": [{"key": "filter_pole", "values": [1.0], "count": 3}]}, ["filter_pole", "count", "grid"]),
    ({"sweep": [{"key": "filter_pole", "values": [1.0], "uniform": [0, 1]}]}, ["filter_pole", "exactly one"]),
    ({"sweep": [{"key": "filter_pole", "gamma": [1.0]}]}, ["gamma", "unknown field"]),
    ({"sweep": [{"key": "seed", "values": [1, 2]}]}, ["seed", "cannot be swept"]),
    ({"sweep": [{"key": "filter_pole", "values": [1.0]}, {"key": "filter_pole", "values": [2.0]}]},
     ["filter_pole", "twice"]),
    ({"sweep": [{"values": [1.0]}]}, ["sweep[0].key"]),
    ({"bands": {"nees": {"chi2_dof": 0}}}, ["bands.nees.chi2_dof", "positive"]),
    ({"bands": {"nees": {"interval": [2.0, 1.0]}}}, ["bands.nees.interval", "lo < hi"]),
])
def test_bad_specs_raise_one_line_naming_the_key(data, words):
    with pytest.raises(ValueError) as ei:
        spec(**data)
    msg = str(ei.value)
    assert "\n" not in msg, msg
    for w in words:
        assert w in msg, (w, msg)


def test_bad_scenario_and_missing_file():
    with pytest.raises(ValueError, match="unknown name 'nowhere'"):
        parse_spec({"scenario": "nowhere"})
    with pytest.raises(ValueError, match="scenario: expected"):
        parse_spec({"seeds": 2})
    with pytest.raises(ValueError, match="expected an existing TOML file"):
        load_spec("no/such/spec.toml")


def test_malformed_toml(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("scenario = \n")
    with pytest.raises(ValueError, match="malformed TOML"):
        load_spec(f)


def test_chi2_band_matches_the_tables():
    # χ²(3): 2.5 % and 97.5 % quantiles 0.2158 and 9.348; χ²(30)/10: 16.791/10 and 46.979/10
    s = spec(bands={"a": {"chi2_dof": 3}, "b": {"chi2_dof": 3, "samples": 10}, "c": {"interval": [0.5, 2.0]}})
    a, b, c = s.bands["a"], s.bands["b"], s.bands["c"]
    assert (round(a.lo, 4), round(a.hi, 3)) == (0.2158, 9.348), (a.lo, a.hi)
    assert (round(b.lo, 4), round(b.hi, 4)) == (1.6791, 4.6979), (b.lo, b.hi)
    assert (c.lo, c.hi) == (0.5, 2.0)


def test_builtin_spec_by_name():
    """`qsim sweep noise_sweep` is `campaigns/noise_sweep.toml` (also from a wheel, where the file is
    package data); an unknown name lists the built-in ones."""
    from pathlib import Path

    from qsim.campaign.spec import builtin_specs

    root = Path(__file__).resolve().parents[2] / "campaigns"
    names = builtin_specs()
    assert set(names) == {p.stem for p in root.glob("*.toml")}, sorted(names)
    s = load_spec("noise_sweep")
    assert s.name == "noise_sweep" and [p.values[0][1] for p in s.points] == [0.0, 1.0, 3.0], s.points
    with pytest.raises(ValueError, match=r"built-in campaign \(.*noise_sweep.*\), got 'nope'"):
        load_spec("nope")

"""The robustness-margins format (qsim.campaign.margins): spec parsing, the margin from synthetic rows, the table."""

import json

import pytest

from qsim.campaign.margins import analyze_margins, format_margins, margins_table, write_margin_figure
from qsim.campaign.spec import parse_spec

BASE = {"name": "m", "scenario": "point", "seeds": 2, "overrides": {"duration": 1.0}}


def _spec(sweep, margins):
    return parse_spec({**BASE, "sweep": [sweep], "margins": margins})


def _rows(spec, failing: dict, errors: dict):
    """rows per run: point p fails tracking on the replicates in failing[p]; its error is errors[p]."""
    rows = []
    for run in spec.runs:
        bad = run.replicate in failing.get(run.point, ())
        rows.append({"index": run.index, "point": run.point, "replicate": run.replicate, "seed": run.seed,
                     "run_id": run.run_id, "status": "ok", "tracking_failed": bad, "crashed": False,
                     "position_max_m": errors[run.point] + 0.01 * run.replicate})
    return rows


def test_the_margin_is_the_last_magnitude_before_the_first_failure():
    spec = _spec({"key": "wind.speed", "values": [[0, 0, 0], [3, 4, 0], [1, 0, 0], [6, 8, 0]]},
                 {"effect": "steady wind", "unit": "m/s", "magnitude": "norm"})
    # severity order by |w|: 0, 1, 5, 10; the 5 m/s point fails on one seed, 10 passes again (not a margin)
    rows = _rows(spec, failing={1: (1,)}, errors={0: 0.1, 1: 0.6, 2: 0.2, 3: 0.3})
    m = analyze_margins(spec, rows)
    assert [d["magnitude"] for d in m["points"]] == [0.0, 1.0, 5.0, 10.0], m["points"]
    assert m["tracks_up_to"] == 1.0 and m["first_tracking_failure"] == 5.0, (m["tracks_up_to"], m["first_tracking_failure"])
    assert m["consistent_up_to"] is None and m["consistency"] is False
    assert m["points"][2]["tracking_failed_runs"] == 1 and m["points"][2]["error_max"] == pytest.approx(0.61)
    assert len(m["seeds"]) == 2, m["seeds"]
    assert "tracks up to 1 m/s (first failure: 5 m/s)" in format_margins(m), format_margins(m)


def test_lower_is_worse_and_consistency_verdicts():
    spec = _spec({"key": "waypoints", "values": [[[0, 0, 0.5, 0]], [[0, 0, 0.1, 0]], [[0, 0, 0.3, 0]]]},
                 {"effect": "hover height", "unit": "m", "magnitude": "item:0,2", "worse": "lower"})
    rows = _rows(spec, failing={}, errors={0: 0.1, 1: 0.2, 2: 0.1})
    verdicts = [{"point": 0, "consistent": True}, {"point": 1, "consistent": False}, {"point": 2, "consistent": True}]
    m = analyze_margins(spec, rows, verdicts)
    assert [d["magnitude"] for d in m["points"]] == [0.5, 0.3, 0.1], m["points"]
    assert m["tracks_up_to"] == 0.1 and m["first_tracking_failure"] is None
    assert m["consistent_up_to"] == 0.3 and m["first_inconsistent"] == 0.1, m


def test_errored_runs_do_not_count_as_tracked():
    spec = _spec({"key": "aero.rotor_drag", "values": [0.0, 1.0]}, {"effect": "rotor drag"})
    rows = _rows(spec, failing={}, errors={0: 0.1, 1: 0.1})
    rows[-1]["status"] = "error"
    m = analyze_margins(spec, rows)
    assert m["tracks_up_to"] == 0.0 and m["first_tracking_failure"] == 1.0, m


@pytest.mark.parametrize("table, text", [
    ({"unit": "m/s"}, "margins.effect: expected the effect's name"),
    ({"effect": "x", "magnitude": "size"}, "margins.magnitude: expected 'value', 'norm' or 'item:I,J'"),
    ({"effect": "x", "worse": "up"}, "margins.worse: expected 'higher' or 'lower'"),
    ({"effect": "x", "key": "noise_scale"}, "margins.key: expected one of the swept keys"),
    ({"effect": "x", "colour": 1}, "margins: unknown key 'colour'"),
])
def test_bad_margins_tables_name_the_field(table, text):
    with pytest.raises(ValueError, match=text.replace("(", r"\(").replace(")", r"\)")):
        _spec({"key": "aero.rotor_drag", "values": [0.0, 1.0]}, table)


def test_table_and_figure(tmp_path):
    spec = _spec({"key": "aero.rotor_drag", "values": [0.0, 2.0, 4.0]}, {"effect": "rotor drag", "unit": "×"})
    m = analyze_margins(spec, _rows(spec, failing={2: (0, 1)}, errors={0: 0.1, 1: 0.2, 2: 0.7}))
    (tmp_path / "margins.json").write_text(json.dumps(m))
    table = margins_table([tmp_path])
    assert "| rotor drag | `aero.rotor_drag` 0–4 × | 2 × | 4 × | not tested |" in table, table
    assert write_margin_figure(m, tmp_path).is_file()
    with pytest.raises(ValueError, match="margins.json"):
        margins_table([tmp_path / "missing"])

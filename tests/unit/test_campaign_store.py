"""results.csv: cells round-trip, the header widens, the final file is sorted; Parquet is optional."""

import csv
import math
import sys

import pytest
from hypothesis import given
from hypothesis import strategies as st

from qsim.campaign.store import ResultsFile, decode, encode, read_rows, write_parquet


@given(st.floats(allow_nan=False))
def test_floats_round_trip_exactly(x):
    assert decode(encode(x)) == x and isinstance(decode(encode(x)), float), (x, encode(x))


@pytest.mark.parametrize("v", [0, -3, 2**40, True, False, None, [1.5, -2.0, 3e-9], [], {"a": 1.0},
                               "tilt 95° beyond 90°", "full"])
def test_other_values_round_trip(v):
    assert decode(encode(v)) == v and type(decode(encode(v))) is type(v), (v, encode(v))


def test_nan_and_inf_round_trip():
    assert math.isnan(decode(encode(float("nan"))))
    assert decode(encode(float("inf"))) == float("inf") and decode(encode(float("-inf"))) == float("-inf")


def test_new_columns_widen_the_file_and_rows_read_back(tmp_path):
    path = tmp_path / "results.csv"
    f = ResultsFile(path, ["index", "status"])
    f.start()
    f.append({"index": 2, "status": "error", "error": "ValueError: x"})
    f.append({"index": 0, "status": "ok", "position_rms_m": 0.25, "crashed": False})
    # appended rows are on disk before finish (flushed per row)
    with open(path, newline="") as fh:
        on_disk = list(csv.DictReader(fh))
    assert [r["index"] for r in on_disk] == ["2", "0"], on_disk
    f.append({"index": 1, "status": "ok", "position_rms_m": 0.5, "crashed": True})
    f.finish()
    rows = read_rows(path)
    assert [r["index"] for r in rows] == [0, 1, 2], rows
    assert rows[0] == {"index": 0, "status": "ok", "error": None, "position_rms_m": 0.25, "crashed": False}, rows[0]
    assert rows[2]["position_rms_m"] is None and rows[2]["error"] == "ValueError: x", rows[2]


def test_parquet_is_skipped_without_pyarrow(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # makes `import pyarrow` raise ImportError
    assert write_parquet([{"a": 1.0}], ["a"], tmp_path / "r.parquet") is False
    assert not (tmp_path / "r.parquet").exists()


def test_parquet_with_pyarrow(tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    rows = [{"index": 0, "x": 1.5, "v": [1.0, 2.0], "crashed": False, "reason": None},
            {"index": 1, "x": None, "v": [], "crashed": True, "reason": "tilt"}]
    assert write_parquet(rows, ["index", "x", "v", "crashed", "reason"], tmp_path / "r.parquet")
    t = pq.read_table(tmp_path / "r.parquet").to_pydict()
    assert t == {"index": [0, 1], "x": [1.5, None], "v": ["[1.0, 2.0]", "[]"], "crashed": [False, True],
                 "reason": [None, "tilt"]}, t

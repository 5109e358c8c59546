"""`qsim sweep --resume` after damage: damaged records are set aside, counted and re-run, never reused.

One clean campaign is run once; each case damages a copy of its results.csv the way a crash, a disk or a
hand edit can, resumes, and checks the reused/re-run counts, the side file and that the final table equals
the clean one (the machine-timing columns aside).
"""

import csv
import shutil

import pytest

from qsim.campaign import NONDETERMINISTIC_COLUMNS, parse_spec, run_campaign
from qsim.campaign.store import read_rows


def table(rows):
    return [{k: v for k, v in r.items() if k not in NONDETERMINISTIC_COLUMNS} for r in rows]


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    spec = parse_spec({"scenario": "point", "seeds": 2, "overrides": {"duration": 0.3, "plant": "analytic"},
                       "sweep": [{"key": "filter_pole", "values": [0.5, 1.0, 2.0]}]})
    out = tmp_path_factory.mktemp("clean")
    res = run_campaign(spec, out, workers=1, quiet=True, figures=False)
    return spec, out, res


def _damage(text: str, case: str) -> str:
    lines = text.splitlines(keepends=True)
    header, data = lines[0], lines[1:]
    cols = next(csv.reader([header]))
    last = data[-1].rstrip("\r\n")
    cells = next(csv.reader([last]))
    if case == "cut inside a field":
        i = cols.index("position_rms_m")
        cut = len(",".join(cells[:i])) + 1 + max(1, len(cells[i]) // 2)
        return header + "".join(data[:-1]) + last[:cut]
    if case == "cut inside the run id":
        i = cols.index("run_id")
        cut = len(",".join(cells[:i])) + 1 + 7
        return header + "".join(data[:-1]) + last[:cut]
    if case == "cut after the status":
        i = cols.index("status")
        return header + "".join(data[:-1]) + ",".join(cells[:i + 1]) + ","
    if case == "cut, with its line end":  # a cut line that a later append ended: fewer fields
        i = cols.index("status")
        return header + "".join(data[:-1]) + ",".join(cells[:i + 3]) + "\r\n"
    if case == "extra fields":
        return header + data[0] + data[1].rstrip("\r\n") + ",1,2,3\r\n" + "".join(data[2:])
    if case == "NUL bytes":
        return header + data[0] + data[1][:20] + "\0\0\0\0" + data[1][24:] + "".join(data[2:])
    if case == "renamed header":
        return header.replace("run_id", "run", 1) + "".join(data)
    if case == "a number column holds text":
        i = cols.index("position_rms_m")
        c = next(csv.reader([data[2]]))
        c[i] = "0.0x1"
        return header + data[0] + data[1] + ",".join(c) + "\r\n" + "".join(data[3:])
    if case == "a true/false column holds a number":
        i = cols.index("crashed")
        c = next(csv.reader([data[2]]))
        c[i] = "0"
        return header + data[0] + data[1] + ",".join(c) + "\r\n" + "".join(data[3:])
    if case == "the seed does not match the run":
        i = cols.index("seed")
        c = next(csv.reader([data[2]]))
        c[i] = str(int(c[i]) + 1)
        return header + data[0] + data[1] + ",".join(c) + "\r\n" + "".join(data[3:])
    raise AssertionError(case)


CASES = {  # case: damaged records (all records for a bad header)
    "cut inside a field": 1, "cut inside the run id": 1, "cut after the status": 1, "cut, with its line end": 1,
    "extra fields": 1, "NUL bytes": 1, "renamed header": 7, "a number column holds text": 1,
    "a true/false column holds a number": 1, "the seed does not match the run": 1,
}


@pytest.mark.parametrize("case", list(CASES))
def test_resume_after_damage(clean, tmp_path, case, capsys):
    spec, clean_out, full = clean
    out = tmp_path / "out"
    shutil.copytree(clean_out, out)
    text = (clean_out / "results.csv").read_bytes().decode("utf-8")
    (out / "results.csv").write_bytes(_damage(text, case).encode("utf-8"))
    res = run_campaign(spec, out, workers=1, resume=True, quiet=True, figures=False)
    n = len(spec.runs)
    n_bad = CASES[case]
    rerun = n if case == "renamed header" else n_bad
    assert res.damaged == n_bad and res.ran == rerun and res.reused == n - rerun, (case, res.damaged, res.ran, res.reused)
    assert table(res.rows) == table(full.rows), case
    assert table(read_rows(out / "results.csv")) == table(full.rows), case
    side = read_rows(out / "results.damaged.csv")
    assert len(side) == n_bad and all(r["reason"] for r in side), side
    assert "set aside" in capsys.readouterr().err


def test_a_crash_can_only_cut_the_last_line(clean):
    """Every row is written whole with its line end; the file of a finished campaign ends with one, and each
    prefix cut at a byte boundary loses at most the record it cuts."""
    from qsim.campaign.store import read_rows_for_resume

    spec, out, _ = clean
    raw = (out / "results.csv").read_bytes()
    assert raw.endswith(b"\r\n"), raw[-20:]
    ends = [i + 2 for i in range(len(raw) - 1) if raw[i:i + 2] == b"\r\n"]
    for cut in range(ends[0], len(raw) + 1, 7):
        p = out.parent / "cut.csv"
        p.write_bytes(raw[:cut])
        rows, bad = read_rows_for_resume(p, spec.runs)
        whole = sum(1 for e in ends[1:] if e <= cut)
        assert len(rows) == whole and len(bad) <= 1, (cut, len(rows), whole, bad)


def _spec(seeds, poles=(0.5, 1.0, 2.0)):
    return parse_spec({"scenario": "point", "seeds": seeds, "overrides": {"duration": 0.3, "plant": "analytic"},
                       "sweep": [{"key": "filter_pole", "values": list(poles)}]})


def test_resume_matches_rows_by_run_id_new_seeds_and_removed_points(tmp_path, monkeypatch, capsys):
    """3 seeds run, then 4: only the 3 new runs fly (their positions in the run list moved, their IDs did not),
    nothing is called damaged; then a point removed: its rows are unmatched, kept aside and said so in one
    line, and nothing flies."""
    import qsim.campaign.backends as B

    out = tmp_path / "out"
    run_campaign(_spec(3), out, workers=1, quiet=True, figures=False)
    capsys.readouterr()
    flown = []
    real = B.run_task
    monkeypatch.setattr(B, "run_task", lambda task: flown.append(task.run_id) or real(task))
    spec4 = _spec(4)
    res = run_campaign(spec4, out, workers=1, resume=True, quiet=True, figures=False)
    assert len(flown) == 3 and res.ran == 3 and res.reused == 9 and res.damaged == 0, (len(flown), res.ran)
    assert set(flown) == {r.run_id for r in spec4.runs if r.replicate == 3}
    assert not (out / "results.damaged.csv").exists()
    err = capsys.readouterr().err
    assert "damaged" not in err and "unmatched" not in err and "match no run" not in err, err
    fresh = run_campaign(spec4, tmp_path / "fresh", workers=1, quiet=True, figures=False)
    assert table(res.rows) == table(fresh.rows)

    flown.clear()
    spec2 = _spec(4, poles=(0.5, 2.0))  # the point filter_pole = 1.0 removed
    res = run_campaign(spec2, out, workers=1, resume=True, quiet=True, figures=False)
    assert flown == [] and res.ran == 0 and res.reused == 8 and res.damaged == 0 and res.unmatched == 4
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and "4 row(s)" in err[0] and "match no run" in err[0] and "kept aside" in err[0] \
        and "not deleted" in err[0] and "damaged" not in err[0], err
    side = read_rows(out / "results.unmatched.csv")
    assert sorted(r["run_id"] for r in side) == sorted(r.run_id for r in spec4.runs if r.point == 1)
    assert not (out / "results.damaged.csv").exists()
    # the points come back: their rows are still in the side file, and a later resume keeps them there
    res = run_campaign(_spec(3, poles=(0.5,)), out, workers=1, resume=True, quiet=True, figures=False)
    assert res.unmatched == 5 and len(read_rows(out / "results.unmatched.csv")) == 9

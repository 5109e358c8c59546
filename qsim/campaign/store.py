"""The results table: ``results.csv``, one row per run, appended and flushed as runs finish.

Cells: numbers in Python's round-trip form, ``true``/``false``, empty for None, JSON for lists and
dicts, text otherwise; :func:`decode` reads them back. When a row brings a column the file does not have
yet (an error row comes before the first metrics, or a point with the estimator on adds its metrics),
the file is rewritten with the wider header (atomically), then appending goes on.
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path
from typing import Any, Iterable

__all__ = ["ResultsFile", "encode", "decode", "read_rows", "read_rows_for_resume", "write_damaged", "write_parquet",
           "FIXED_COLUMNS", "write_atomic"]

FIXED_COLUMNS = ("index", "point", "replicate", "seed", "run_id", "status", "error", "traceback")


def encode(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple, dict)):
        return json.dumps(v, default=float)
    return str(v)


def decode(s: str) -> Any:
    if s == "":
        return None
    if s in ("true", "false"):
        return s == "true"
    try:
        return int(s)
    except ValueError:
        pass
    try:
        f = float(s)
        if math.isfinite(f) or s.lower() in ("nan", "inf", "-inf"):
            return f
    except ValueError:
        pass
    if s[0] in "[{":
        try:
            return json.loads(s)
        except json.JSONDecodeError:
            pass
    return s


# columns whose type is known whatever the file holds
_INT_COLUMNS = ("index", "point", "replicate", "seed")
_BOOL_COLUMNS = ("crashed", "tracking_failed")


def _kind(v: Any) -> str:
    if isinstance(v, bool):
        return "bool"
    if isinstance(v, (int, float)):
        return "number"
    return type(v).__name__


def read_rows_for_resume(path: str | Path, runs) -> tuple[list[dict[str, Any]], list[tuple[int, str, str]]]:
    """The trustworthy rows of a ``results.csv`` that may be damaged, and the damaged records.

    ``runs``: the campaign's :class:`~qsim.campaign.spec.Run` objects. A record is damaged (and never reused)
    when the file's header is not a results header (all records then), it is the last record and the file
    does not end with a newline (a cut last line: the writer ends every row with one), it holds a NUL byte,
    it has a different number of fields than the header, its run_id is not 16 hex digits (a cut ID), its
    seed does not match its run's, its status is not ok/error, or a value does not parse as its column's type
    (a number column holding text, a true/false column holding anything else). Rows are matched to runs by
    run ID alone: index, point and replicate are positions in the run list, which move when seeds or points are
    added (the caller renumbers a reused row). Records of run IDs the campaign does not have (another
    configuration: a removed point, fewer seeds, other overrides) are returned as rows, for the caller to set
    aside as unmatched. Returns (rows, [(line number, reason, raw text)])."""
    import io

    raw = Path(path).read_bytes()
    text = raw.decode("utf-8", errors="replace")
    physical = text.splitlines(keepends=True)
    damaged: list[tuple[int, str, str]] = []
    if not physical:
        return [], []
    header = next(csv.reader([physical[0].replace("\0", "")]), [])
    if "\0" in physical[0] or len(set(header)) != len(header) or not set(FIXED_COLUMNS) <= set(header) \
            or any(not h for h in header):
        return [], [(i + 1, "the header is not a results.csv header", ln.rstrip("\r\n"))
                    for i, ln in enumerate(physical)]
    by_id = {r.run_id: r for r in runs}
    by_index = {r.index: r for r in runs}
    records = []
    for i, ln in enumerate(physical[1:], start=2):
        body = ln.rstrip("\r\n")
        if not body:
            continue
        if not ln.endswith("\n"):
            damaged.append((i, "cut: the last line has no line end", body))
            continue
        if "\0" in ln:
            damaged.append((i, "NUL bytes", body.replace("\0", "\\0")))
            continue
        try:
            cells = next(csv.reader(io.StringIO(body), strict=True))
        except (csv.Error, StopIteration) as exc:
            damaged.append((i, f"not CSV ({exc})", body))
            continue
        if len(cells) != len(header):
            damaged.append((i, f"{len(cells)} fields, the header has {len(header)}", body))
            continue
        records.append((i, body, {k: decode(v) for k, v in zip(header, cells)}))
    # the type of each column: the kind most of its values have (numbers, true/false, text)
    kinds: dict[str, str] = {}
    for c in header:
        counts: dict[str, int] = {}
        for _, _, r in records:
            if r[c] is not None:
                counts[_kind(r[c])] = counts.get(_kind(r[c]), 0) + 1
        if counts:
            kinds[c] = max(counts, key=counts.get)
    for c in _INT_COLUMNS:
        kinds[c] = "number"
    for c in _BOOL_COLUMNS:
        if c in header:
            kinds[c] = "bool"
    rows = []
    for i, body, r in records:
        why = None
        rid = r.get("run_id")
        run = by_id.get(rid) if isinstance(rid, str) else None
        if r.get("status") not in ("ok", "error"):
            why = f"status {r.get('status')!r} is not ok or error"
        elif any(not isinstance(r.get(c), int) or isinstance(r.get(c), bool) for c in _INT_COLUMNS):
            why = "index, point, replicate or seed is not an integer"
        elif not (isinstance(rid, str) and len(rid) == 16 and all(ch in "0123456789abcdef" for ch in rid)):
            why = f"run_id {rid!r} is not a run ID (16 hex digits)"
        elif run is None:
            pass  # a well-formed ID of another configuration: the caller sets it aside as unmatched
        elif r["seed"] != run.seed:  # the seed is part of the run ID; index, point, replicate are only positions
            why = "the seed does not match the run ID"
        if why is None and r["status"] == "ok":
            for c, v in r.items():
                if c in ("error", "traceback", "run_id", "status") or v is None:
                    continue
                k = _kind(v)
                if c in kinds and k != kinds[c]:
                    why = f"{c} = {v!r} does not parse as its column's type ({kinds[c]})"
                    break
            if why is None and any(r.get(c) is None for c in _BOOL_COLUMNS if c in header):
                why = "an ok run without crashed/tracking_failed"
        if why is None:
            rows.append(r)
        else:
            damaged.append((i, why, body))
    damaged.sort()
    return rows, damaged


def write_damaged(path: str | Path, damaged: list[tuple[int, str, str]]) -> None:
    """The damaged records of a results.csv, set aside: line number, reason and the raw text (appended to
    earlier ones)."""
    p = Path(path)
    new = not p.exists()
    with open(p, "a", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        if new:
            w.writerow(["line", "reason", "text"])
        for i, why, body in damaged:
            w.writerow([i, why, body])
        fh.flush()
        os.fsync(fh.fileno())


def read_rows(path: str | Path) -> list[dict[str, Any]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: decode(v) for k, v in r.items()} for r in csv.DictReader(fh)]


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def write_atomic(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file, fsync and rename: a reader sees the old file or the
    new one, never a part."""
    p = Path(path)
    tmp = p.with_name(p.name + ".tmp")
    with open(tmp, "w", newline="", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, p)
    _fsync_dir(p.parent)


class ResultsFile:
    """Append rows to a CSV, flushing each; widen the header by rewriting when new columns appear.

    Crash safety: a row is written whole with its line end and flushed, so a crash (SIGKILL, power) can only
    cut the last line, which :func:`read_rows_for_resume` then recognises by its missing line end; rewrites
    (wider header, the sorted final table) go to a temporary file, fsynced, then renamed over the old one."""

    def __init__(self, path: str | Path, columns: Iterable[str]):
        self.path = Path(path)
        self.columns = list(columns)
        self.rows: list[dict[str, Any]] = []
        self._fh = None

    def start(self, rows: Iterable[dict[str, Any]] = ()) -> None:
        """(Re)write the file with ``rows`` and keep it open for appending."""
        self.rows = list(rows)
        for r in self.rows:
            self._widen(r)
        self._rewrite()

    def _widen(self, row: dict[str, Any]) -> bool:
        new = [k for k in row if k not in self.columns]
        self.columns += new
        return bool(new)

    def _rewrite(self) -> None:
        if self._fh is not None:
            self._fh.close()
        tmp = self.path.with_suffix(".csv.tmp")
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(self.columns)
            for r in self.rows:
                w.writerow([encode(r.get(c)) for c in self.columns])
            fh.flush()
            os.fsync(fh.fileno())  # the new file is on disk before it replaces the old one
        os.replace(tmp, self.path)
        _fsync_dir(self.path.parent)
        self._fh = open(self.path, "a", newline="", encoding="utf-8")
        self._writer = csv.writer(self._fh)

    def append(self, row: dict[str, Any]) -> None:
        self.rows.append(row)
        if self._widen(row):
            self._rewrite()
        else:
            self._writer.writerow([encode(row.get(c)) for c in self.columns])
            self._fh.flush()

    def finish(self, key=lambda r: r["index"]) -> None:
        """Rewrite sorted (the final file does not depend on the order of completion), fsync and close."""
        self.rows.sort(key=key)
        self._rewrite()
        self.close()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None


def write_parquet(rows: list[dict[str, Any]], columns: list[str], path: str | Path) -> bool:
    """``results.parquet`` next to the CSV when pyarrow is installed; lists and dicts as JSON text.
    Returns False (and writes nothing) without pyarrow."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        return False
    data = {}
    for c in columns:
        vals = [r.get(c) for r in rows]
        if any(isinstance(v, (list, tuple, dict)) for v in vals):
            vals = [None if v is None else json.dumps(v, default=float) for v in vals]
        elif any(isinstance(v, str) for v in vals):
            vals = [None if v is None else str(v) for v in vals]
        elif any(isinstance(v, float) for v in vals) and not all(isinstance(v, bool) or v is None for v in vals):
            vals = [None if v is None else float(v) for v in vals]
        data[c] = vals
    pq.write_table(pa.table(data), str(path))
    return True

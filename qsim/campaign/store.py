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

__all__ = ["ResultsFile", "encode", "decode", "read_rows", "write_parquet", "FIXED_COLUMNS"]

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


def read_rows(path: str | Path) -> list[dict[str, Any]]:
    with open(path, newline="", encoding="utf-8") as fh:
        return [{k: decode(v) for k, v in r.items()} for r in csv.DictReader(fh)]


class ResultsFile:
    """Append rows to a CSV, flushing each; widen the header by rewriting when new columns appear."""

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
        os.replace(tmp, self.path)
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
        """Rewrite sorted (the final file does not depend on the order of completion) and close."""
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

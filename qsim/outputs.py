"""Checks made before any work starts: output targets that can be written, runs that fit in memory.

A long run must never be thrown away at the end because its ``--summary``, ``--plots``, ``--record`` or
``--json`` target cannot be written, or fail after minutes because its series cannot be allocated. Each check
raises ``ValueError`` naming the option (one line, exit 2 from the CLI). Light: no numpy, no MuJoCo.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["check_file_target", "check_dir_target", "available_memory", "format_bytes", "check_series_memory",
           "ROW_COLUMNS", "EST_ROW_COLUMNS", "WORKING_ROWS"]

# float64 columns per control sample the loop keeps: qsim.sim's series block (qsim.sim asserts it matches its
# layout); the estimator's covariances (Σ of EKF1 and EKF2, v̂_H: 120 columns) live in a ring of a fixed size
ROW_COLUMNS = 158
EST_ROW_COLUMNS = 120
EST_RING_BYTES = 8 * EST_ROW_COLUMNS * 1000
WORKING_ROWS = 1000  # rows of the loop's working block in long-run mode (series_rate; qsim.series)


def _probe(folder: Path) -> str | None:
    """None when a file can be created in ``folder``, else why not."""
    try:
        fd, name = tempfile.mkstemp(prefix=".qsim-probe-", dir=folder)
    except OSError as exc:
        return exc.strerror or type(exc).__name__
    os.close(fd)
    os.unlink(name)
    return None


def check_file_target(flag: str, path) -> None:
    """``path`` can be written as a file: not a folder, in an existing folder we can create files in (and
    writable if it exists)."""
    p = Path(os.fspath(path))
    if p.is_dir():
        raise ValueError(f"{flag}: expected a file name, got the folder {str(p)!r}")
    parent = p.resolve().parent
    if not parent.is_dir():
        raise ValueError(f"{flag}: expected an existing folder for the file, got {str(parent)!r}")
    why = _probe(parent)
    if why is not None:
        raise ValueError(f"{flag}: expected a folder we can write to, got {str(parent)!r} ({why})")
    if p.exists() and not os.access(p, os.W_OK):
        raise ValueError(f"{flag}: expected a writable file, got the read-only {str(p)!r}")


def check_dir_target(flag: str, path) -> None:
    """``path`` is a folder we can write to, or can be created (its nearest existing parent is writable)."""
    p = Path(os.fspath(path)).resolve()
    if p.exists() and not p.is_dir():
        raise ValueError(f"{flag}: expected a folder, got the file {str(p)!r}")
    q = p
    while not q.exists():
        q = q.parent
    if not q.is_dir():
        raise ValueError(f"{flag}: expected a folder, but {str(q)!r} is a file")
    why = _probe(q)
    if why is not None:
        raise ValueError(f"{flag}: expected a folder we can write to, got {str(q)!r} ({why})")


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (MemAvailable on Linux), None when unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def format_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB", "TiB", "PiB", "EiB"):
        if abs(n) < 1024 or unit == "EiB":
            return f"{n:.3g} {unit}" if unit != "B" else f"{int(n)} B"
        n /= 1024
    return f"{n:.3g} EiB"


def check_series_memory(need: float, per_second: float, what: str = "this run", available: int | None = None,
                        hint: str = "") -> None:
    """Raise when ``need`` bytes of series exceed the memory available (a size estimate, not a guess)."""
    avail = available_memory() if available is None else available
    if avail is not None and need > avail:
        raise ValueError(f"duration: {what} would need {format_bytes(need)} of series ({format_bytes(per_second)} "
                         f"per simulated second) but {format_bytes(avail)} of memory is available; expected a "
                         f"shorter duration{hint}")

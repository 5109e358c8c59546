"""Campaign specs: a TOML file → a validated, deterministic list of runs.

A spec names a base scenario, overrides applied to every run, the swept dimensions and the number of
seeds per point::

    name = "noise_sweep"
    scenario = "path"                  # built-in name, or a script path relative to this file
    seeds = 20                         # runs per point
    root_seed = 0
    metrics = ["position_rms_m", "position_max_m", "crashed"]   # tabulated and plotted (fnmatch patterns)

    [overrides]                        # any key of Scenario.with_overrides; nested tables become dotted keys
    duration = 45.0

    [[sweep]]
    key = "noise_scale"
    values = [0.0, 1.0, 3.0]           # a grid ...

    [[sweep]]
    key = "params.vehicle.m"
    normal = [1.4, 0.05]               # ... or random draws: uniform = [lo, hi], normal = [mean, std],
    count = 5                          #     choice = [a, b, ...], each with a count

A ``[consistency]`` table (``lags``, ``confidence``, ``alpha``) keeps each run's NEES/NIS series and
reports the time-wise ANEES / ANIS and innovation-whiteness tests per point with a verdict
(:mod:`qsim.campaign.consistency`).

The points are the Cartesian product of the dimensions (the first dimension varies slowest); the
runs are the points × seeds, point-major. Every point is validated through
:meth:`~qsim.scenario.Scenario.with_overrides` before anything runs, so the key list is the
scenario's own, not a copy.

Seeds: replicate r of every point gets ``SeedSequence(root_seed).spawn(seeds)[r]`` (``seed_mode =
"common"``, the default: common random numbers, so points are compared on the same noise) or run i
gets ``SeedSequence(root_seed).spawn(n_runs)[i]`` (``"independent"``). Random draws of dimension j
come from ``default_rng(SeedSequence([root_seed, 1, j]))``, so adding a dimension changes no other
dimension's draws. Nothing depends on the backend, the worker count or the completion order.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from qsim._tables import dotted
from qsim.scenario import Scenario

__all__ = ["CampaignSpec", "Dimension", "Point", "Run", "builtin_specs", "load_spec", "parse_spec", "run_id", "DEFAULT_METRICS",
           "DISTRIBUTIONS"]

DEFAULT_METRICS = ("position_rms_m", "position_max_m", "yaw_rms_rad", "final_position_error_m", "crashed")
DISTRIBUTIONS = ("values", "uniform", "normal", "choice")
MAX_POINTS = 100_000  # points of one campaign (each is a validated scenario)
MAX_RUNS = 1_000_000  # points × seeds
_TOP_KEYS = ("name", "description", "scenario", "seeds", "root_seed", "seed_mode", "metrics", "overrides",
             "sweep", "bands", "consistency", "margins")
# keys a campaign controls itself; sweeping them would make no sense or break the run list
_RESERVED = {"seed": "use 'seeds' (runs per point) and 'root_seed'",
             "variants": "a campaign runs the base scenario; sweep 'controller', 'params', ... instead"}


@dataclass(frozen=True)
class Dimension:
    """One swept key: ``kind`` is how its values were given, ``values`` the resolved grid or draws."""

    key: str
    kind: str
    values: tuple


@dataclass(frozen=True)
class Point:
    """One combination of swept values and the validated scenario it gives."""

    index: int
    values: tuple[tuple[str, Any], ...]
    scenario: Scenario

    @property
    def label(self) -> str:
        return ", ".join(f"{k}={_short(v)}" for k, v in self.values) or "base"


@dataclass(frozen=True)
class Run:
    """One simulation: ``index`` in the run list (point-major, seed-minor), its point, replicate and seed.
    ``run_id`` hashes the full configuration (scenario after overrides, seed, model file, qsim version)."""

    index: int
    point: int
    replicate: int
    seed: int
    run_id: str


@dataclass(frozen=True)
class Band:
    """A reference interval drawn on a metric's figures and counted in the table (e.g. a χ² band)."""

    lo: float
    hi: float
    label: str


@dataclass(frozen=True)
class CampaignSpec:
    name: str
    description: str
    source: str                       # the spec file ("" when parsed from a dict)
    scenario_ref: str                 # as written in the spec
    base: Scenario                    # base scenario with the overrides applied, variants dropped
    overrides: Mapping[str, Any]
    dimensions: tuple[Dimension, ...]
    seeds: int
    root_seed: int
    seed_mode: str
    metrics: tuple[str, ...]
    bands: Mapping[str, Band]
    points: tuple[Point, ...]
    runs: tuple[Run, ...]
    # [consistency]: keep the runs' NEES/NIS series and report the tests of qsim.campaign.consistency
    consistency: Any = None
    # [margins]: the effect's robustness margins (qsim.campaign.margins)
    margins: Any = None

    @property
    def swept_keys(self) -> tuple[str, ...]:
        return tuple(d.key for d in self.dimensions)

    def scenario_of(self, run: Run) -> Scenario:
        return self.points[run.point].scenario

    def describe(self) -> dict:
        """JSON-able summary written next to the results (``campaign.json``)."""
        return {
            "name": self.name, "description": self.description, "source": self.source,
            "scenario": self.scenario_ref, "overrides": dict(self.overrides), "seeds": self.seeds,
            "root_seed": self.root_seed, "seed_mode": self.seed_mode, "metrics": list(self.metrics),
            "dimensions": [{"key": d.key, "kind": d.kind, "values": list(d.values)} for d in self.dimensions],
            "points": [{"point": p.index, "label": p.label, "values": dict(p.values)} for p in self.points],
            "runs": len(self.runs),
            "consistency": self.consistency.describe() if self.consistency is not None else None,
            "margins": self.margins.describe() if self.margins is not None else None,
        }


def _short(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)


def load_spec(path: str | Path, *, seeds: int | None = None, overrides: Mapping[str, Any] | None = None) -> CampaignSpec:
    """Read and validate a spec file. ``seeds`` and ``overrides`` (``qsim sweep --seeds/--set``) replace
    or extend the file's."""
    p = Path(path)
    if not p.is_file():
        builtin = builtin_specs()
        if str(path) in builtin:  # a built-in name (also when installed from a wheel, without the checkout)
            p = builtin[str(path)]
        else:
            raise ValueError(f"spec: expected an existing TOML file or a built-in campaign "
                             f"({', '.join(sorted(builtin))}), got {str(path)!r}")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"spec {str(p)!r}: malformed TOML ({exc})") from None
    data.setdefault("name", p.stem)
    if seeds is not None:
        data["seeds"] = seeds
    if overrides:
        data["overrides"] = {**dotted(data.get("overrides", {}) or {}), **dict(overrides)}
    return parse_spec(data, base_dir=p.parent, source=str(p))


def builtin_specs() -> dict[str, Path]:
    """The campaign specs that ship with qsim (``campaigns/*.toml``): name → file."""
    from qsim._resources import data_dir

    return {f.stem: f for f in sorted(data_dir("campaigns").glob("*.toml"))}


def _int(name: str, v: Any, lo: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        what = "a positive integer" if lo == 1 else "a non-negative integer"
        raise ValueError(f"{name}: expected {what}, got {v!r}")
    return v


def _resolve_scenario(ref: Any, base_dir: Path | None) -> Scenario:
    from qsim.scenario_lookup import load_scenario

    if not isinstance(ref, str) or not ref:
        raise ValueError(f"scenario: expected a built-in scenario name or a script path, got {ref!r}")
    if ref.endswith(".py") and base_dir is not None and not Path(ref).is_absolute():
        ref = str(base_dir / ref)
    return load_scenario(ref)


def _numbers(name: str, v: Any, n: int) -> tuple[float, ...]:
    if not isinstance(v, list) or len(v) != n or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in v):
        raise ValueError(f"{name}: expected a list of {n} numbers, got {v!r}")
    if not all(math.isfinite(x) for x in v):
        raise ValueError(f"{name}: expected finite numbers, got {v!r}")
    return tuple(float(x) for x in v)


def _dimension(j: int, table: Any, root_seed: int) -> Dimension:
    where = f"sweep[{j}]"
    if not isinstance(table, dict):
        raise ValueError(f"{where}: expected a table with 'key' and one of {', '.join(DISTRIBUTIONS)}, got {table!r}")
    unknown = set(table) - {"key", "count", *DISTRIBUTIONS}
    if unknown:
        raise ValueError(f"{where}: unknown field {sorted(unknown)[0]!r}; expected key, count and one of "
                         f"{', '.join(DISTRIBUTIONS)}")
    key = table.get("key")
    if not isinstance(key, str) or not key:
        raise ValueError(f"{where}.key: expected a scenario key such as 'duration' or 'params.vehicle.m', got {key!r}")
    where = f"sweep[{j}] ({key})"
    if key in _RESERVED:
        raise ValueError(f"{where}: {key!r} cannot be swept; {_RESERVED[key]}")
    kinds = [k for k in DISTRIBUTIONS if k in table]
    if len(kinds) != 1:
        raise ValueError(f"{where}: expected exactly one of {', '.join(DISTRIBUTIONS)}, got "
                         f"{', '.join(kinds) if kinds else 'none'}")
    kind = kinds[0]
    spec = table[kind]
    if kind == "values":
        if "count" in table:
            raise ValueError(f"{where}.count: a grid ('values') takes no count, got count = {table['count']!r}")
        if not isinstance(spec, list) or not spec:
            raise ValueError(f"{where}.values: expected a non-empty list, got {spec!r}")
        return Dimension(key, kind, tuple(spec))
    if "count" not in table:
        raise ValueError(f"{where}.count: expected a positive integer number of draws for '{kind}', got none")
    count = _int(f"{where}.count", table["count"], 1)
    if count > MAX_RUNS:
        raise ValueError(f"{where}.count: expected at most {MAX_RUNS} draws, got {count}")
    rng = np.random.default_rng(np.random.SeedSequence([root_seed, 1, j]))
    if kind == "uniform":
        lo, hi = _numbers(f"{where}.uniform", spec, 2)
        if not lo < hi:
            raise ValueError(f"{where}.uniform: expected [low, high] with low < high, got {spec!r}")
        draws = tuple(float(x) for x in rng.uniform(lo, hi, count))
    elif kind == "normal":
        mean, std = _numbers(f"{where}.normal", spec, 2)
        if not std > 0:
            raise ValueError(f"{where}.normal: expected [mean, std] with std > 0, got {spec!r}")
        draws = tuple(float(x) for x in rng.normal(mean, std, count))
    else:
        if not isinstance(spec, list) or not spec:
            raise ValueError(f"{where}.choice: expected a non-empty list to draw from, got {spec!r}")
        draws = tuple(spec[int(i)] for i in rng.integers(0, len(spec), count))
    return Dimension(key, kind, draws)


def _band(metric: str, table: Any) -> Band:
    where = f"bands.{metric}"
    if not isinstance(table, dict):
        raise ValueError(f"{where}: expected a table with interval = [lo, hi] or chi2_dof (and samples, "
                         f"confidence), got {table!r}")
    unknown = set(table) - {"interval", "chi2_dof", "samples", "confidence"}
    if unknown:
        raise ValueError(f"{where}: unknown field {sorted(unknown)[0]!r}; expected interval or chi2_dof, samples, "
                         f"confidence")
    if "interval" in table:
        if set(table) != {"interval"}:
            raise ValueError(f"{where}: expected either interval or chi2_dof, got both")
        lo, hi = _numbers(f"{where}.interval", table["interval"], 2)
        if not lo < hi:
            raise ValueError(f"{where}.interval: expected [lo, hi] with lo < hi, got {table['interval']!r}")
        return Band(lo, hi, f"[{lo:g}, {hi:g}]")
    if "chi2_dof" not in table:
        raise ValueError(f"{where}: expected interval = [lo, hi] or chi2_dof = N, got neither")
    from scipy.stats import chi2

    dof = _int(f"{where}.chi2_dof", table["chi2_dof"], 1)
    k = _int(f"{where}.samples", table.get("samples", 1), 1)
    conf = table.get("confidence", 0.95)
    if isinstance(conf, bool) or not isinstance(conf, (int, float)) or not 0.0 < conf < 1.0:
        raise ValueError(f"{where}.confidence: expected a number in (0, 1), got {conf!r}")
    # the mean of k independent χ²(dof) values is χ²(k·dof)/k
    lo, hi = (float(chi2.ppf(q, k * dof) / k) for q in ((1 - conf) / 2, (1 + conf) / 2))
    return Band(lo, hi, f"χ²({dof}) {conf:.0%} band" + (f", mean of {k}" if k > 1 else ""))


def parse_spec(data: Mapping[str, Any], *, base_dir: Path | None = None, source: str = "") -> CampaignSpec:
    """Validate a spec given as a dict (the parsed TOML). Raises ``ValueError`` naming the key."""
    unknown = set(data) - set(_TOP_KEYS)
    if unknown:
        raise ValueError(f"spec: unknown key {sorted(unknown)[0]!r}; expected {', '.join(_TOP_KEYS)}")
    name = data.get("name", "campaign")
    if not isinstance(name, str) or not name or any(c in name for c in "/\\"):
        raise ValueError(f"name: expected a non-empty name without slashes, got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ValueError(f"description: expected a string, got {description!r}")
    if "scenario" not in data:
        raise ValueError("scenario: expected a built-in scenario name or a script path, got none")
    scenario_ref = data["scenario"]
    seeds = _int("seeds", data.get("seeds", 1), 1)
    root_seed = _int("root_seed", data.get("root_seed", 0), 0)
    seed_mode = data.get("seed_mode", "common")
    if seed_mode not in ("common", "independent"):
        raise ValueError(f"seed_mode: expected 'common' or 'independent', got {seed_mode!r}")
    metrics = data.get("metrics", list(DEFAULT_METRICS))
    if not isinstance(metrics, list) or not metrics or not all(isinstance(m, str) and m for m in metrics):
        raise ValueError(f"metrics: expected a non-empty list of metric names, got {metrics!r}")
    from qsim.summary import check_metric_names

    check_metric_names("metrics", metrics, patterns=True)
    overrides = data.get("overrides", {}) or {}
    if not isinstance(overrides, dict):
        raise ValueError(f"overrides: expected a table of scenario keys, got {overrides!r}")
    overrides = dotted(overrides)
    for key in overrides:
        if key in _RESERVED:
            raise ValueError(f"overrides.{key}: not allowed here; {_RESERVED[key]}")
    sweeps = data.get("sweep", [])
    if not isinstance(sweeps, list):
        raise ValueError(f"sweep: expected an array of tables ([[sweep]]), got {sweeps!r}")
    bands_in = data.get("bands", {}) or {}
    if not isinstance(bands_in, dict):
        raise ValueError(f"bands: expected a table of metric = {{...}}, got {bands_in!r}")
    bands = {m: _band(m, t) for m, t in bands_in.items()}
    consistency = None
    if "consistency" in data:
        from qsim.campaign.consistency import parse_consistency

        consistency = parse_consistency(data["consistency"])

    scenario = _resolve_scenario(scenario_ref, base_dir)
    try:
        base = scenario.with_overrides(overrides, variants=())
    except ValueError as exc:
        raise ValueError(f"overrides: {str(exc).removeprefix('--set: ')}") from None
    dims = tuple(_dimension(j, t, root_seed) for j, t in enumerate(sweeps))
    seen = set()
    for d in dims:
        if d.key in seen:
            raise ValueError(f"sweep: key {d.key!r} is swept twice; expected each key once")
        seen.add(d.key)
    margins = None
    if "margins" in data:  # before any point is built: a [margins] table that does not fit the sweep fails first
        from qsim.campaign.margins import parse_margins

        margins = parse_margins(data["margins"], [d.key for d in dims], {d.key: d.values for d in dims})

    n_points = math.prod(len(d.values) for d in dims)
    if n_points > MAX_POINTS or n_points * seeds > MAX_RUNS:  # counted before any is built (that alone would hang)
        shape = " × ".join(str(len(d.values)) for d in dims) or "1"
        raise ValueError(f"sweep: {shape} = {n_points} point(s) × {seeds} seed(s) = {n_points * seeds} runs; expected "
                         f"at most {MAX_POINTS} points and {MAX_RUNS} runs (split the campaign)")
    points = []
    for i, combo in enumerate(itertools.product(*(d.values for d in dims))):
        values = tuple((d.key, v) for d, v in zip(dims, combo))
        try:
            sc = base.with_overrides(dict(values), variants=())
        except ValueError as exc:
            shown = ", ".join(f"{k}={v!r}" for k, v in values)
            raise ValueError(f"sweep point {shown}: {str(exc).removeprefix('--set: ')}") from None
        points.append(Point(i, values, sc))

    n_runs = len(points) * seeds
    root = np.random.SeedSequence(root_seed)
    children = root.spawn(seeds if seed_mode == "common" else n_runs)
    seed_ints = [int(c.generate_state(1)[0]) for c in children]
    digests = _model_digests({p.scenario.model_path() for p in points})
    runs = []
    for p in points:
        model_sha = digests[str(p.scenario.model_path())]
        for r in range(seeds):
            i = p.index * seeds + r
            seed = seed_ints[r] if seed_mode == "common" else seed_ints[i]
            runs.append(Run(i, p.index, r, seed, run_id(p.scenario, seed, model_sha)))
    return CampaignSpec(name, description, source, scenario_ref, base, overrides, dims, seeds, root_seed,
                        seed_mode, tuple(metrics), bands, tuple(points), tuple(runs), consistency, margins)


def _model_digests(paths) -> dict[str, str]:
    from qsim.campaign.worker import bundle_digest, model_bundle

    return {str(p): bundle_digest(model_bundle(p)) for p in paths}


def run_id(scenario: Scenario, seed: int, model_sha256: str) -> str:
    """Hash of everything that determines a run: the scenario after overrides, the seed, the MJCF file's
    content and the qsim version (16 hex digits)."""
    from qsim import __version__

    doc = {"qsim": __version__, "scenario": scenario.to_dict(), "seed": int(seed), "model_sha256": model_sha256}
    text = json.dumps(doc, sort_keys=True, default=repr, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]

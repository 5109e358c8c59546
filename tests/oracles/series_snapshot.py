"""Every shipped scenario and variant (and a few seam configurations), flown short: the series-equality harness.

:func:`configurations` lists ``(key, Scenario)`` for every built-in scenario's variants at ``duration`` seconds
plus configurations the shipped scenarios do not cover (other estimators and controllers, long-run mode);
:func:`snapshot` flies each with ``fly(scenario, seed)`` (default :func:`qsim.simulate`) and returns
``{key/series: array}``; :func:`compare` lists the series that differ (bit for bit, NaN equal to NaN).

As a script: ``python -m tests.oracles.series_snapshot OUT.npz`` writes the snapshot, ``--compare A.npz`` compares.
"""

from __future__ import annotations

import dataclasses
import sys

import numpy as np


def shortened(sc, duration: float):
    """``sc`` flown for at most ``duration`` s, without the faults and the gust whose onset that leaves after the end
    (a setting that cannot act is refused: they never acted in the short run, so its series are those they had)."""
    d = min(duration, sc.duration)
    faults = {k: v for k, v in sc.faults.items()
              if not (isinstance(v, dict) and k != "battery" and float(v.get("time_s", 0.0)) >= d)}
    if set(faults) <= {"threshold_m"}:
        faults = {}
    wind = dict(sc.wind)
    if wind.get("gust.amplitude") and sc.aero_settings().gust_onset >= d:
        wind = {k: v for k, v in wind.items() if not k.startswith("gust.")}
    return dataclasses.replace(sc, duration=d, faults=faults, wind=wind)


def configurations(duration: float = 4.0) -> list:
    from qsim.runner import list_scenarios, load_scenario

    out = []
    for name in sorted(list_scenarios()):
        sc = load_scenario(name)
        for label, v in sc.runs():
            out.append((f"{name}[{label}]", shortened(v, duration)))
    base = load_scenario("path")
    short = dataclasses.replace(base, duration=min(duration, base.duration))
    out += [
        ("seam[complementary]", dataclasses.replace(short, estimator=True, estimator_name="complementary")),
        ("seam[truth]", dataclasses.replace(short, estimator=True, estimator_name="truth")),
        ("seam[se3]", dataclasses.replace(short, controller="se3")),
        ("seam[pd]", dataclasses.replace(short, controller="examples.pd:PDController")),
        ("seam[series_rate]", dataclasses.replace(short, series_rate=10.0)),
    ]
    return out


def snapshot(fly=None, duration: float = 4.0, seed: int = 0) -> dict:
    if fly is None:
        from qsim import simulate

        def fly(sc, seed):
            return simulate(sc, seed=seed)

    out = {}
    for key, sc in configurations(duration):
        res = fly(sc, seed)
        for name, arr in res.series.items():
            out[f"{key}/{name}"] = np.asarray(arr)
    return out


def compare(a: dict, b: dict) -> list[str]:
    bad = sorted(set(a) ^ set(b))
    for key in sorted(set(a) & set(b)):
        x, y = a[key], b[key]
        if x.shape != y.shape or not np.array_equal(x, y, equal_nan=True):
            bad.append(key)
    return bad


if __name__ == "__main__":
    if sys.argv[1] == "--compare":
        a, b = dict(np.load(sys.argv[2])), dict(np.load(sys.argv[3]))
        diff = compare(a, b)
        print(f"{len(a)} series vs {len(b)}: {len(diff)} differ", *diff[:40], sep="\n")
        sys.exit(1 if diff else 0)
    snap = snapshot()
    np.savez(sys.argv[1], **snap)
    print(f"{len(snap)} series written to {sys.argv[1]}")

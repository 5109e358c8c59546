"""The power of the consistency verdict: which mis-tunings of the filters' assumed noise it detects.

Each case is `campaigns/consistency.toml` (path, 45 s, 50 seeds, the "state" coupling model, zero true biases,
a sampled initial error) with the filters' assumed noise changed while the simulated sensors stay at Table 4:
the vision R (both EKFs), the gyro Q (white noise and bias walk of EKF1), the accelerometer Q (EKF2's), all of Q
(both filters, the position walk too) and an overall scale (all of Q and R), each variance × 1.41 and ÷ 1.41
(std × or ÷ √1.41), and for the accelerometer Q a ladder upwards. A case is **detected** when the verdict is
inconsistent (the six tests) or a block's ANEES fails. Over root seeds 1, 2, 3:

    python campaigns/consistency_power.py [--roots 1 2 3] [--workers 2] [--out results/consistency_power]

prints, per case, in how many seed sets the verdict detected it (docs/consistency.md, "Power"). With
``--ekf1-whiteness`` it flies only the nominal pair, the gyro Q and the vision R × and ÷ 1.41, and prints per seed set
EKF1's whiteness without the camera noise (the verdict's test: Hotelling's p-value) beside the draws-dominated one it
replaced (the fraction of the 60 lags inside; docs/consistency.md, "EKF1's whiteness and the seeds").
"""

from __future__ import annotations

import argparse
import math
import sys
import tomllib
from pathlib import Path
from typing import Sequence

HERE = Path(__file__).resolve().parent
# the filters' assumed process noise (qsim.estimation.config defaults)
Q = {"gyro_noise_std": 0.02, "gyro_bias_walk_std": 5e-4, "accel_noise_std": 0.01, "accel_bias_walk_std": 2e-3,
     "position_walk_std": 2.5e-3}


def cases(ladder: bool = True) -> dict[str, dict]:
    """name → the estimator overrides of a mis-tuned filter pair (the variance × factor)."""
    out = {"nominal": {}}
    for tag, v in (("× 1.41", 1.41), ("÷ 1.41", 1 / 1.41)):
        f = math.sqrt(v)
        out[f"vision R {tag}"] = {"estimator.vision_noise_scale": f}
        out[f"gyro Q {tag}"] = {f"estimator.{k}": Q[k] * f for k in ("gyro_noise_std", "gyro_bias_walk_std")}
        out[f"accel Q {tag}"] = {f"estimator.{k}": Q[k] * f for k in ("accel_noise_std", "accel_bias_walk_std")}
        out[f"all Q {tag}"] = {f"estimator.{k}": q * f for k, q in Q.items()}
        out[f"scale {tag}"] = {**{f"estimator.{k}": q * f for k, q in Q.items()}, "estimator.vision_noise_scale": f}
    if ladder:
        for v in (2.0, 4.0):
            out[f"accel Q × {v:g}"] = {f"estimator.{k}": Q[k] * math.sqrt(v)
                                       for k in ("accel_noise_std", "accel_bias_walk_std")}
    return out


def spec_for(overrides: dict, root_seed: int, seeds: int = 50):
    """campaigns/consistency.toml with ``overrides`` on its base and no sweep: one point."""
    from qsim.campaign.spec import parse_spec

    doc = tomllib.loads((HERE / "consistency.toml").read_text())
    doc.pop("sweep", None)
    doc.update(name="consistency_power", root_seed=root_seed, seeds=seeds)
    doc["overrides"] = {**doc["overrides"], **overrides}
    return parse_spec(doc, base_dir=HERE)


def detected(overrides: dict, root_seed: int, out: Path, workers: int = 2, seeds: int = 50) -> dict:
    """The verdict of one case: ``detected`` (inconsistent, or a block failed) and the tests that failed."""
    from qsim.campaign.run import run_campaign

    res = run_campaign(spec_for(overrides, root_seed, seeds), out, workers=workers, quiet=True, figures=False)
    from qsim.campaign.consistency import verdict_tests

    v = res.consistency[0]
    failed = [f"{f} {k}" for f, k, t in verdict_tests(v) if not t["passed"]]
    failed += [f"block {b}" for b, t in v.get("blocks", {}).items() if not t["passed"]]
    e1 = v["tests"]["ekf1"]
    return {"detected": bool(failed), "failed": failed, "ekf1_whiteness": e1["whiteness"],
            "ekf1_noise_whiteness": e1.get("noise_whiteness")}


EKF1_CASES = ("nominal", "gyro Q × 1.41", "gyro Q ÷ 1.41", "vision R × 1.41", "vision R ÷ 1.41")


def ekf1_whiteness_line(name: str, hits: Sequence[dict]) -> str:
    """One row of the EKF1-whiteness table: per seed set, the noise-removed test's p-value and outcome, the
    draws-dominated test's fraction inside and outcome."""
    cells = []
    for h in hits:
        n, w = h["ekf1_noise_whiteness"], h["ekf1_whiteness"]
        cells.append(f"p = {n['p_value']:.2g} {'pass' if n['passed'] else 'FAIL'} | "
                     f"{w['fraction']:.1%} {'pass' if w['passed'] else 'FAIL'}")
    new = sum(not h["ekf1_noise_whiteness"]["passed"] for h in hits)
    old = sum(not h["ekf1_whiteness"]["passed"] for h in hits)
    return f"{name:<16} detected: new {new} of {len(hits)}, old {old} of {len(hits)}   " + "; ".join(cells)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--roots", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="results/consistency_power")
    ap.add_argument("--ekf1-whiteness", action="store_true", help="EKF1's whiteness, new against old, only")
    a = ap.parse_args(argv)
    table = {}
    if a.ekf1_whiteness:
        all_cases = cases(ladder=False)
        for name in EKF1_CASES:
            hits = [detected(all_cases[name], r, Path(a.out) / f"{name}_{r}".replace(" ", "_"), a.workers)
                    for r in a.roots]
            print(ekf1_whiteness_line(name, hits), flush=True)
        return 0
    for name, ov in cases().items():
        hits = [detected(ov, r, Path(a.out) / f"{name}_{r}".replace(" ", "_"), a.workers) for r in a.roots]
        table[name] = hits
        print(f"{name:<16} detected in {sum(h['detected'] for h in hits)} of {len(hits)} seed sets  "
              + "; ".join(", ".join(h["failed"]) or "all pass" for h in hits), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

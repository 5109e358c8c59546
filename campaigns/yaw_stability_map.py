"""Stability map of the yaw loop: the measured outcome of campaigns/yaw_stability.toml on MuJoCo against the
boundary |λ| = 1 that the generic linearisation of the whole loop predicts (qsim.analysis: the spectral radius
of the sampled-data loop on MuJoCo, as `qsim analyze` gives it).

    python campaigns/yaw_stability_map.py [--out DIR] [--workers N] [--figure PNG]

Runs (or, with --resume, completes) the campaign, prints each point's predicted and measured outcome and
writes the figure (default docs/yaw_stability_map.png). Exit 1 when a prediction disagrees with a run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
SPEC = HERE / "yaw_stability.toml"
BASE_GAINS = (12.0, 8.0)  # Table 3's (a_η1, a_η2) for Ψ


def predicted_modulus(d: float, yaw_gains, law: str = "paper") -> float:
    """The spectral radius of the whole loop (point, MuJoCo, true state) for the paper set with drag coefficient
    ``d`` and the yaw gains, linearised at its hover trim (qsim.analysis.linearize)."""
    from qsim.analysis import linearize
    from qsim.scenario_lookup import load_scenario

    sc = load_scenario("point").with_overrides({"estimator": False, "params.rotor.d": d,
                                                "controller_settings.yaw_gains": list(yaw_gains),
                                                "controller_settings.yaw_allocation": law}, variants=())
    return linearize(sc).spectral_radius


def diverged(row: dict) -> bool:
    """A run diverged when its motors saturated or its tracking failed (the stable runs never saturate)."""
    return bool(row["tracking_failed"]) or float(row["saturation_fraction"]) > 0.0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/yaw_stability", help="campaign folder (default results/yaw_stability)")
    ap.add_argument("--workers", type=int, default=None, help="local worker processes (default: all cores)")
    ap.add_argument("--resume", action="store_true", help="keep the finished runs of OUT/results.csv")
    ap.add_argument("--figure", default=str(HERE.parent / "docs" / "yaw_stability_map.png"), help="output PNG")
    ap.add_argument("--grid", type=int, nargs=2, default=(32, 24), metavar=("ND", "NS"),
                    help="points of the predicted map over d and the gain scale (default 32 24)")
    args = ap.parse_args(argv)

    from qsim.campaign import load_spec, run_campaign

    spec = load_spec(SPEC)
    res = run_campaign(spec, args.out, workers=args.workers, resume=args.resume, force=not args.resume,
                       quiet=True, figures=False)
    pts = []
    for row in res.rows:
        p = spec.points[int(row["point"])]
        values = dict(p.values)
        d, g = float(values["params.rotor.d"]), tuple(values["controller_settings.yaw_gains"])
        pts.append((d, g[0] / BASE_GAINS[0], g, predicted_modulus(d, g), diverged(row), row))
    bad = [q for q in pts if (q[3] > 1.0) != q[4]]
    print(f"{'d [N m s²]':>11} {'(a_η1, a_η2)':>14} {'|λ| predicted':>14} {'predicted':>10} {'measured':>10}")
    for d, s, g, lam, div, _ in pts:
        print(f"{d:11.4g} {str(g):>14} {lam:14.4f} {'diverges' if lam > 1 else 'flies':>10} "
              f"{'diverges' if div else 'flies':>10}{'   <- disagree' if (lam > 1) != div else ''}")
    print(f"{len(pts) - len(bad)} of {len(pts)} runs agree with the predicted boundary")

    from matplotlib.figure import Figure

    ds = np.geomspace(1.5e-7, 3.0e-6, args.grid[0])  # ≈ 0.35 s per linearisation
    ss = np.geomspace(0.1, 1.8, args.grid[1])
    lam = np.array([[predicted_modulus(d, (BASE_GAINS[0] * s, BASE_GAINS[1] * s)) for d in ds] for s in ss])
    fig = Figure(figsize=(7.2, 4.8), layout="constrained")
    ax = fig.add_subplot()
    cs = ax.contourf(ds, ss, np.log10(lam), levels=np.linspace(-0.02, 0.8, 42), cmap="RdYlGn_r", extend="both")
    fig.colorbar(cs, ax=ax, label="log₁₀ |λ| of the dominant eigenvalue (predicted)")
    ax.contour(ds, ss, lam, levels=[1.0], colors="k", linewidths=2)
    ax.plot([], [], "k-", lw=2, label="predicted boundary |λ| = 1")
    fl = [q for q in pts if not q[4]]
    dv = [q for q in pts if q[4]]
    ax.scatter([q[0] for q in fl], [q[1] for q in fl], marker="o", s=50, facecolor="white", edgecolor="tab:green",
               lw=2, label="MuJoCo: flies", zorder=3)
    ax.scatter([q[0] for q in dv], [q[1] for q in dv], marker="x", s=60, color="tab:red", lw=2,
               label="MuJoCo: diverges (motors saturate)", zorder=3)
    for d, name in ((2.813e-7, "coherent"), (1.759e-6, "paper")):
        ax.axvline(d, color="0.3", ls=":", lw=1)
        ax.text(d * 1.04, 0.105, f"{name} set", fontsize=8, rotation=90, va="bottom", ha="left")
    ax.axhline(1.0, color="0.3", ls=":", lw=1)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_yticks([0.125, 0.25, 0.5, 0.75, 1.0, 1.5], ["0.125", "0.25", "0.5", "0.75", "1", "1.5"])
    ax.set_yticks([], minor=True)
    ax.set_xticks([2e-7, 5e-7, 1e-6, 2e-6], ["2e-7", "5e-7", "1e-6", "2e-6"])
    ax.set_xticks([], minor=True)
    ax.set_xlabel("drag-torque coefficient d [N m s²]")
    ax.set_ylabel("yaw gain scale s, (a_η1,Ψ, a_η2,Ψ) = s·(12, 8)")
    ax.set_title("Yaw loop with the paper's rotor law (T_s = 10 ms): the whole loop linearised vs MuJoCo runs", fontsize=10)
    fig.legend(fontsize=8, loc="outside lower center", ncol=3)
    Path(args.figure).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.figure, dpi=110)
    print(f"wrote {args.figure}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())

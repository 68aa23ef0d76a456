"""Constraint horizon against a disturbance: cost and safety (Monte Carlo)
=======================================================================

How the constraint horizon M trades cost against safety under a disturbance::

    python examples/disturbance_monte_carlo.py            # writes examples/out/disturbance_monte_carlo.png
    python examples/disturbance_monte_carlo.py --out results/ --workers 1 --runs 20

Runs the sweep ``examples/sweep_disturbance.toml``: the paper's double integrator (built-in
scenario ``paper``, N = 20) from the paper's start, for M in {1, 2, 3, 4, 6, 10, 19}, with a
Gaussian velocity disturbance (0.07 m/s per step on vx and vy, chosen by chmpc) and one
closed loop of 150 steps per seed (100 seeds).  The store (``disturbance_monte_carlo.db`` in
the output folder) makes a rerun resume; the seed is part of each point's key.  For every M
the figure shows

* the fraction of safe loops (every true state satisfies both barriers and the velocity
  constraint, and the loop ran to its end) and the fraction stopped by an infeasible QP, with
  95% Wilson intervals;
* the mean closed-loop cost J of the loops that ran to the end (95% interval of the mean) and
  the nominal J (no disturbance, until convergence), for comparison;
* the solver's median time per solve (the price of a longer constraint horizon).

The certificates of Theorem 1 do not apply to these loops (they are not nominal), so none is
computed.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from pathlib import Path

import numpy as np

from chmpc import simulate
from chmpc.studies.run import run_sweep
from chmpc.studies.spec import load_sweep_spec
from chmpc.studies.store import ResultStore

# The folder of this file (the docs' gallery runs the script there, without __file__).
HERE = Path(__file__).resolve().parent if "__file__" in globals() else Path.cwd()
SPEC = HERE / "sweep_disturbance.toml"


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The 95% Wilson score interval of a fraction k / n."""
    if n == 0:
        return (math.nan, math.nan)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (c - h, c + h)


def summarise(db: Path) -> list[dict]:
    """Per M: loops, safe, stopped, mean J (loops that ran to the end) and solve time."""
    with ResultStore.open_existing(db) as store:
        results = store.results()
        solve_s = {t["key"]: t["solve_seconds"] for t in store.timings()}
    rows = []
    for M in sorted({r.M for r in results}):
        rs = [r for r in results if r.M == M]
        ran = [r for r in rs if r.status in ("ok", "max_steps")]
        J = np.array([r.J for r in ran])
        per_solve = [solve_s[r.key] / r.T for r in rs if r.T]
        rows.append(
            {
                "M": M,
                "loops": len(rs),
                "safe": sum(bool(r.safe) for r in ran),
                "stopped": sum(r.status == "infeasible" for r in rs),
                "J_mean": float(J.mean()) if J.size else math.nan,
                "J_half": float(1.96 * J.std(ddof=1) / math.sqrt(J.size)) if J.size > 1 else 0.0,
                "solve_us": float(np.median(per_solve) * 1e6),
            }
        )
    return rows


def figure(rows: list[dict], nominal: dict[int, float], path: Path, title: str) -> Path:
    """Three panels against M: safety, cost, solve time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    Ms = np.array([r["M"] for r in rows])
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2), layout="constrained")
    ax = axes[0]
    for key, label, style in (
        ("safe", "safe loops", "o-"),
        ("stopped", "stopped: QP infeasible", "s--"),
    ):
        frac = np.array([r[key] / r["loops"] for r in rows])
        lo, hi = np.array([wilson(r[key], r["loops"]) for r in rows]).T
        yerr = np.clip([frac - lo, hi - frac], 0.0, None)  # rounding at 0 and 1
        ax.errorbar(Ms, frac, yerr=yerr, fmt=style, capsize=3, label=label)
    ax.set_ylim(-0.03, 1.03)
    ax.set_xscale("log")
    ax.set_xticks(Ms, [str(m) for m in Ms])
    ax.set_xlabel("constraint horizon M")
    ax.set_ylabel("fraction of loops")
    ax.set_title(f"safety over {rows[0]['loops']} seeds per M")
    ax.legend(fontsize=8)
    ax = axes[1]
    ax.errorbar(
        Ms,
        [r["J_mean"] for r in rows],
        yerr=[r["J_half"] for r in rows],
        fmt="o-",
        capsize=3,
        label="disturbed: mean J of the loops that ran to the end",
    )
    ax.plot(Ms, [nominal[m] for m in Ms], "k^--", label="nominal J (no disturbance)")
    ax.set_xscale("log")
    ax.set_xticks(Ms, [str(m) for m in Ms])
    ax.set_xlabel("constraint horizon M")
    ax.set_ylabel("closed-loop cost J")
    ax.set_title("cost")
    ax.legend(fontsize=8)
    ax = axes[2]
    ax.plot(Ms, [r["solve_us"] for r in rows], "o-")
    ax.set_xscale("log")
    ax.set_xticks(Ms, [str(m) for m in Ms])
    ax.set_xlabel("constraint horizon M")
    ax.set_ylabel("median time per solve (us)")
    ax.set_title("solver time (DAQP)")
    fig.suptitle(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    return path  # the figure stays open: a notebook or the docs' gallery shows it


def main(argv=None) -> None:
    p = argparse.ArgumentParser(
        description="Constraint horizon against a disturbance: cost and safety (Monte Carlo)"
    )
    p.add_argument("--out", default=str(HERE / "out"))
    p.add_argument("--workers", type=int, default=None, help="default: one per core")
    p.add_argument("--runs", type=int, default=None, help="seeds per M (default: the spec's)")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    spec = load_sweep_spec(SPEC)
    name = "disturbance_monte_carlo"
    if args.runs is not None:  # another sweep: its own store
        spec = dataclasses.replace(spec, seeds=tuple(range(args.runs)))
        name += f"_runs{args.runs}"
    db = out / f"{name}.db"
    rep = run_sweep(spec, db, workers=args.workers, progress=False)
    rows = summarise(db)
    sc = spec.scenario.scenario
    nominal = {r["M"]: simulate(sc.controller(20, r["M"]), sc.x0, 1000, sc.tol).J for r in rows}
    path = figure(
        rows,
        nominal,
        out / f"{name}.png",
        "paper's double integrator, N = 20, velocity disturbance 0.07 m/s per step:"
        " safety and cost against the constraint horizon",
    )
    print(
        f"{rep.points_computed} loops computed, {rep.points_done_before} already in {db}"
        f" ({rep.seconds:.1f} s)"
    )
    print(
        f"{'M':>3s} {'safe':>6s} {'stopped':>8s} {'mean J (ran)':>13s} {'nominal J':>10s} {'solve':>8s}"
    )
    for r in rows:
        print(
            f"{r['M']:3d} {r['safe'] / r['loops']:6.2f} {r['stopped'] / r['loops']:8.2f}"
            f" {r['J_mean']:8.1f} ± {r['J_half']:4.1f} {nominal[r['M']]:10.1f}"
            f" {r['solve_us']:6.1f}us"
        )
    print(f"wrote {path}")


if __name__ == "__main__":
    main()

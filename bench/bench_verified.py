"""Scale of the verified set certificates (issue 21): both routes, time, counts and gap against N, M.

    python bench/bench_verified.py              # prints the table
    python bench/bench_verified.py --write-doc  # and writes it into docs/verified.md

Each case runs :func:`chmpc.certificates.verified.verify_set` once per route (single process)
on a box of starts, the explicit MPC's critical regions (``route="explicit"``, rows without a
coverage proof fall back to branch and bound: "rows explicit" counts those that did not) and
branch and bound over simplices (``route="simplices"``); the verified alpha stands against the
sampled estimate from the largest entries met.  The counts and times cover every row of every
``M'`` tried; "regions" is the most critical regions of one tail in an explicit row.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import sys
import time
from pathlib import Path

import numpy as np

from chmpc import (
    AffineCBF,
    ConstraintHorizonMPC,
    Constraints,
    InputBox,
    LinearSystem,
    QuadraticCost,
    double_integrator,
)
from chmpc.certificates.verified import verify_set
from chmpc.scenarios.loader import load_scenario

DOC = Path(__file__).resolve().parent.parent / "docs" / "verified.md"
BEGIN = "<!-- scale: written by `python bench/bench_verified.py --write-doc` -->"
END = "<!-- end of the scale table -->"


def _box(w: float, n: int) -> np.ndarray:
    return np.array(np.meshgrid(*[[-w, w]] * n)).reshape(n, -1).T


def _di(N: int, M: int):
    cons = Constraints(
        inputs=InputBox([-1.0], [1.0]),
        barriers=[AffineCBF(c=[1.0, 0.0], d=1.0, gamma=0.5, name="h")],
    )
    return ConstraintHorizonMPC(
        double_integrator(1, dt=0.2), QuadraticCost(Q=[1.0, 1.0], R=[1.0]), cons, N=N, M=M
    )


def _random(nx: int, seed: int):
    """A seeded random ``nx``-state, 1-input problem for the scale table.

    Spectral radius 0.9-1.05, ``Q = I + 0.5 G'G``, ``R = 1``, inputs in [-1, 1] and one affine
    CBF ``c'x + 1 >= 0`` with a random unit ``c``.
    """

    def make(N: int, M: int):
        rng = np.random.default_rng(9000 + 10 * nx + seed)
        A = rng.normal(size=(nx, nx))
        A *= rng.uniform(0.9, 1.05) / max(abs(np.linalg.eigvals(A)))
        B = rng.normal(size=(nx, 1))
        G = rng.normal(size=(nx, nx))
        c = rng.normal(size=nx)
        cons = Constraints(
            inputs=InputBox([-1.0], [1.0]),
            barriers=[AffineCBF(c=c / np.linalg.norm(c), d=1.0, gamma=0.5, name="h")],
        )
        cost = QuadraticCost(Q=np.eye(nx) + 0.5 * G.T @ G, R=[1.0])
        return ConstraintHorizonMPC(LinearSystem(A, B, dt=1.0), cost, cons, N=N, M=M)

    return make


CASES = [
    (
        "double integrator 1-D",
        lambda N, M: _di(N, M),
        0.5,
        [(4, 2), (8, 3), (15, 5), (30, 10)],
        ("explicit", "simplices"),
    ),
    (
        "paper-certificate",
        lambda N, M: load_scenario("paper-certificate").controller(N, M),
        0.03,
        [(3, 1), (4, 2), (5, 2), (6, 3)],
        ("explicit", "simplices"),
    ),
    (
        "paper-certificate",
        lambda N, M: load_scenario("paper-certificate").controller(N, M),
        0.03,
        [(8, 4), (10, 5)],
        ("explicit",),
    ),
    *[
        (
            f"random {nx}-state (seed {seed})",
            _random(nx, seed),
            0.4,
            [(6, 2)],
            ("explicit", "simplices"),
        )
        for nx in (2, 3, 4)
        for seed in (0, 1)
    ],
]


def _regions(c) -> str:
    """The most critical regions of one tail over the explicit rows (``-`` where none)."""
    counts = [k for r in c.rows if r.route == "explicit" for k in r.regions]
    return str(max(counts)) if counts else "-"


def run(budget: int, rtol: float) -> list[str]:
    rows = [
        "| problem | n_x | N | M | route | M' | guaranteed | alpha (verified) | alpha (sampled) |"
        " rows explicit | regions (largest tail) | simplices | solves | time (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, make, w, grid, routes in CASES:
        for N, M in grid:
            ctrl = make(N, M)
            for route in routes:
                t = time.perf_counter()
                c = verify_set(
                    ctrl, _box(w, ctrl.problem.n_x), rtol=rtol, max_simplices=budget, route=route
                )
                dt = time.perf_counter() - t
                f = lambda v: "n/a" if v is None else f"{v:.5g}"  # noqa: E731
                n_exp = sum(r.route == "explicit" for r in c.rows)
                rows.append(
                    f"| {name} (S = box {w:g}) | {ctrl.problem.n_x} | {N} | {M} | {route} |"
                    f" {c.M_eff} | {'yes' if c.guaranteed else 'no: ' + c.reason} | {f(c.alpha)} |"
                    f" {f(c.sampled_alpha)} | {n_exp}/{len(c.rows)} | {_regions(c)} |"
                    f" {sum(r.simplices for r in c.rows)} | {c.solves} | {dt:.1f} |"
                )
                print(rows[-1], flush=True)
    return rows


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--budget", type=int, default=5000, help="simplices per row")
    p.add_argument("--rtol", type=float, default=1e-2)
    p.add_argument("--write-doc", action="store_true")
    a = p.parse_args()
    rows = run(a.budget, a.rtol)
    head = (
        f"Measured by `python bench/bench_verified.py --write-doc` (budget {a.budget} simplices"
        f" per row, rtol {a.rtol:g}, one process, {os.cpu_count()} cores, load average"
        f" {os.getloadavg()[0]:.2f} at the end, Python {platform.python_version()}):"
    )
    text = "\n".join([BEGIN, head, "", *rows, END])
    if a.write_doc:
        doc = DOC.read_text()
        new = re.sub(re.escape(BEGIN) + ".*?" + re.escape(END), lambda _: text, doc, flags=re.S)
        DOC.write_text(new)
        print(f"wrote {DOC}", file=sys.stderr)


if __name__ == "__main__":
    main()

"""Scale of the verified set certificates (issue 21): time, simplices and gap against N and M.

    python bench/bench_verified.py              # prints the table
    python bench/bench_verified.py --write-doc  # and writes it into docs/verified.md

Each case runs :func:`chmpc.certificates.verified.verify_set` once (single process) on a box of
starts; "gap" is the verified alpha against the sampled estimate from the largest entries met.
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


CASES = [
    ("double integrator 1-D", lambda N, M: _di(N, M), 0.5, [(4, 2), (8, 3), (15, 5), (30, 10)]),
    (
        "paper-certificate",
        lambda N, M: load_scenario("paper-certificate").controller(N, M),
        0.03,
        [(3, 1), (4, 2)],
    ),
]


def run(budget: int, rtol: float) -> list[str]:
    rows = [
        "| problem | n_x | N | M | M' | guaranteed | alpha (verified) | alpha (sampled) |"
        " simplices | solves | time (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, make, w, grid in CASES:
        for N, M in grid:
            ctrl = make(N, M)
            t = time.perf_counter()
            c = verify_set(ctrl, _box(w, ctrl.problem.n_x), rtol=rtol, max_simplices=budget)
            dt = time.perf_counter() - t
            f = lambda v: "n/a" if v is None else f"{v:.5g}"  # noqa: E731
            rows.append(
                f"| {name} (S = box {w:g}) | {ctrl.problem.n_x} | {N} | {M} | {c.M_eff} |"
                f" {'yes' if c.guaranteed else 'no: ' + c.reason} | {f(c.alpha)} |"
                f" {f(c.sampled_alpha)} | {sum(r.simplices for r in c.rows)} | {c.solves} |"
                f" {dt:.1f} |"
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
        f" per row, rtol {a.rtol:g}, one process, {os.cpu_count()} cores, Python"
        f" {platform.python_version()}):"
    )
    text = "\n".join([BEGIN, head, "", *rows, END])
    if a.write_doc:
        doc = DOC.read_text()
        new = re.sub(re.escape(BEGIN) + ".*?" + re.escape(END), lambda _: text, doc, flags=re.S)
        DOC.write_text(new)
        print(f"wrote {DOC}", file=sys.stderr)


if __name__ == "__main__":
    main()

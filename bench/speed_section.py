"""Regenerate the README's "Solvers and speed" section from the benchmarks' JSON output.

Reproduce (from the repository root)::

    python bench/bench_solve.py --N 6 20 80 --repeats 5 --json solve.json
    python bench/bench_throughput.py --repeats 5 --json throughput.json
    python bench/speed_section.py solve.json throughput.json      # rewrites README.md

The section runs from its heading to the next ``## `` heading; everything else in the README
is left as it is.  Every number in it comes from the two files, and each issue-12 target says
whether that run met it.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"
HEADING = "## Solvers and speed"


def _us(v: float) -> str:
    return f"{v:.1f} µs" if v < 100 else f"{v:.0f} µs"


def render(solve: dict, thr: dict) -> str:
    hz = solve["horizons"]
    env = solve["env"]
    rows = []
    for N, h in hz.items():
        m, r = h["methods"], h["ratios"]

        def cell(name, ratio=None, m=m, r=r):
            if name not in m:
                return "–"
            out = _us(m[name]["median_us"])
            if ratio and ratio in r:
                out += f" ({r[ratio]['median']:.2f}x)"
            return out

        rows.append(
            f"| {N} | {cell('sim_daqp', 'sim_daqp/bare_loop_daqp')} | {cell('bare_loop_daqp')}"
            f" | {cell('sim_qpmad', 'sim_qpmad/bare_loop_qpmad')} | {cell('bare_loop_qpmad')}"
            f" | {cell('ctrl_daqp', 'ctrl_daqp/bare_daqp')} | {cell('bare_daqp')}"
            f" | {cell('osqp_direct', 'osqp_direct/ctrl_daqp')}"
            f" | {cell('cvxpy_clarabel', 'cvxpy_clarabel/ctrl_daqp')} |"
        )
    targets = [
        f"* {label}: {v['ratio']:.2f}x, **{'met' if v['met'] else 'not met'}**"
        for label, v in solve["targets"].items()
        if label.startswith("simulate step")
    ]
    sw, an = thr["sweep"], thr["analyze"]
    kept = ""

    def verdict(key: str) -> str:
        return f"target 2x **{'met' if an.get(key) else 'not met'}**"

    if "cached_wall_s" in an:  # a fresh controller of a problem analysed before (kept sets)
        kept += (
            f"; a fresh controller of a problem analysed before (its tails from the kept set)"
            f" {1e3 * an['cached_wall_s']:.1f} ms, {an['cached_ratio']:.2f}x"
            f" ({verdict('cached_met')})"
        )
    if "kept_wall_s" in an:  # a controller analysed before: its tail controllers are kept
        kept += (
            f"; with a controller analysed before (its tail controllers kept, as in a sweep"
            f" task) {1e3 * an['kept_wall_s']:.1f} ms, {an['kept_us_per_solve']:.1f} µs per solve,"
            f" {an['kept_ratio']:.2f}x ({verdict('kept_met')})"
        )
    own = ", ".join(
        f"{h['methods']['sim_daqp']['median_us'] - h['methods']['bare_loop_daqp']['median_us']:.1f}"
        for h in hz.values()
    )
    ns = ", ".join(hz)
    qd = ", ".join(
        f"{h['ratios']['bare_qpmad/bare_daqp']['median']:.2f}x"
        for h in hz.values()
        if "bare_qpmad/bare_daqp" in h["ratios"]
    )
    feat = _features(solve)
    load = " ".join(f"{v:.2f}" for v in env.get("load_average", []))
    tload = " ".join(f"{v:.2f}" for v in thr["load_before"])
    turns = f" --turns {thr['turns']}" if "turns" in thr else ""
    return f"""{HEADING}

The controller builds its QP once.  Every solve forms the solver's data (linear term and
right-hand sides) with one product, calls the solver through its bound, lowest-overhead entry
(warm-started from the previous working set) and checks the solution against the constraints
(`constraint_violation` when it fails, whatever the solver options; `docs/solvers.md`).  A
closed loop of `simulate` runs on a lean path: per step the solver call, the check, and one
product that advances the model, gives the stage cost and the next step's data; records go to
preallocated buffers and the typed result is built once per loop (`chmpc.linear.kernel`).
Backends: `daqp` (dual active-set, exact infeasibility flags), `qpmad` (optional
`chmpc[qpmad]`), `osqp` and `piqp` (sparse formulation).  By default (`solver=None`, and for
scenario files that name no solver) chmpc uses DAQP on the condensed QP, and PIQP on the
sparse QP beyond 600 condensed variables; a horizon that cannot fit in memory is an error naming `N`
before anything is built.

Measured in one run on this project's 2-core machine ({env.get("cpu", "CPU")}, load average
{load} at the start), paper scenario, M = 5, medians over {solve["args"]["repeats"] or 5}
repeats, ratios within each repeat (`python bench/bench_solve.py --N 6 20 80 --repeats 5`;
per step and per call):

| N | simulate step, daqp | bare DAQP loop | simulate step, qpmad | bare qpmad loop | `solve(x)`, daqp | bare DAQP call | OSQP sparse | CVXPY + Clarabel |
|---|---|---|---|---|---|---|---|---|
{chr(10).join(rows)}

Issue 12's targets (one closed-loop step within 1.3x of the bare solver call):

{chr(10).join(targets)}

chmpc's own work per step, the difference of the first two columns (the solution check, the
advance product and stage cost, the records, and the loop's set-up and result spread over its
steps), is {own} µs at N = {ns}; where the bare call takes only a few µs that is what keeps
the ratio above 1.3x (the profile, before and after, is in `bench/README.md`).

Many solves (`python bench/bench_throughput.py --repeats {thr.get("repeats", 5)}{turns}`, load average {tload} at the start):

* sweep `examples/sweep_paper.toml`, serial: {sw["loops"]} closed loops, {sw["solves"]} QP
  solves in {sw["wall_s"]:.2f} s, {sw["solves_per_s"]:.0f} solves/s end to end; a bare DAQP
  loop over the same states makes {sw["bare_solves_per_s"]:.0f}/s: {sw["ratio"]:.2f}x (target
  1.5x, **{"met" if sw["met"] else "not met"}**).
* `analyze` on `paper-certificate` (N = 20, M = 10): {an["solves"]} QP solves,
  {an["solves_per_step"]:.1f} per closed-loop step, {1e3 * an["wall_s"]:.1f} ms with a fresh
  controller of a problem not analysed before:
  {an["us_per_solve"]:.1f} µs per solve against {an["bare_us_per_solve"]:.1f} µs for a bare
  replay of the same solves, {an["ratio"]:.1f}x (target 2x, **{"met" if an["met"] else "not met"}**:
  most of its time is not in solves, see `bench/README.md`){kept}.

{feat}`solver="qpmad"` is the faster backend per call (its bare call is {qd} of DAQP's at N = {ns});
DAQP stays the default for its explicit infeasibility flags, iteration limits and working-set
warm start (`docs/solvers.md`).

"""


def _features(solve: dict) -> str:
    """Issue 11's paragraph: the solve with tracking and input rates on against without them."""
    h = solve["horizons"].get("20")
    if not h or "ctrl_daqp+feat/ctrl_daqp" not in h["ratios"]:
        return ""
    r, m = h["ratios"], h["methods"]
    box = r["ctrl_daqp+feat/ctrl_daqp"]["median"]
    qp = r.get("ctrl_qpmad+feat/ctrl_qpmad", {}).get("median")
    w = r.get("ctrl_daqp+ratew/ctrl_daqp", {}).get("median")
    parts = [f"daqp {box:.2f}x"] + ([f"qpmad {qp:.2f}x"] if qp else [])
    weight = f"; with the rate weight and no rate box, {w:.2f}x" if w else ""
    met = box <= 1.5 and (qp is None or qp <= 1.5)
    return (
        "With tracking and input rates on (issue 11: a set-point for the positions, the rate"
        " weight and a rate box, which adds 4N general rows), `solve(x)` at N = 20 takes"
        f" {_us(m['ctrl_daqp+feat']['median_us'])} with daqp: {', '.join(parts)} of its time"
        f" without them (target 1.5x, **{'met' if met else 'not met'}**){weight}.\n\n"
    )


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print(__doc__)
        return 2
    solve = json.loads(Path(argv[0]).read_text())
    thr = json.loads(Path(argv[1]).read_text())
    text = README.read_text()
    start = text.index(HEADING)
    end = text.index("\n## ", start + len(HEADING)) + 1
    README.write_text(text[:start] + render(solve, thr) + text[end:])
    print(f"rewrote the section '{HEADING[3:]}' of {README}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

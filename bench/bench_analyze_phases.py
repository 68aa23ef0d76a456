"""Where a kept controller's ``analyze`` call goes: its phases and the work outside the solves.

Reproduce (from the repository root; ``PYTHONPATH`` picks the tree, so two trees can be compared
in one session)::

    python bench/bench_analyze_phases.py                          # paper-certificate (20, 10)
    python bench/bench_analyze_phases.py paper tracking --calls 60
    PYTHONPATH=/tmp/base/src python bench/bench_analyze_phases.py  # another tree, same script
    python bench/bench_analyze_phases.py --count-calls paper-certificate paper tracking

``analyze(controller, loop)`` on a controller analysed before (its tail controllers kept), the
loop from the scenario's start; the garbage collector off.  Each phase is timed by wrapping the
function ``analyze`` calls (those a tree does not have are left out): the proof set
(``evaluate_proof_set``) with, inside it, the (7a) solve batches (``_numerators_7a``), the
``(N-1)``-step plans (``_plans_of_checked``, or ``plan_many`` in a tree without it) and single solves (``ConstraintHorizonMPC.solve``: the
proof set's ``V_N(x(T))``, the own-loop check and the bracket); then the candidates, the
per-step alphas, the assembly, the bracket, the a-posteriori bound and the checks (and, inside
the proof set, its ratio pass, ``RatioEvaluator.ratio_codes``).  Reported:
the whole call (25th percentile and minimum over ``--calls``), each phase's minimum, and the
**non-solve work**, the whole call less the solve batches, the plans and the single solves
(25th percentile and minimum over the calls).
"""

from __future__ import annotations

import argparse
import gc
import sys
import time

import chmpc.certificates.analysis as an
import chmpc.certificates.proof_set as ps
from chmpc.certificates.beta import RatioEvaluator
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.scenarios.loader import load_scenario
from chmpc.simulation.closed_loop import simulate

HORIZONS = {"paper-certificate": (20, 10), "paper": (20, 5), "tracking": (20, 5)}
PHASES = [
    "evaluate_proof_set", "proof_candidates", "proof_step_alphas", "proof_step_alpha_matrix",
    "assemble_certificate", "optimality_bracket", "a_posteriori_bound", "check_own_loop",
    "_checked_call", "certificate_scope",
]  # fmt: skip
# the plans: the lean path where the tree has it (_plans_of_checked), else plan_many
_PLANS = "_plans_of_checked" if hasattr(ConstraintHorizonMPC, "_plans_of_checked") else "plan_many"
SOLVES = {"7a batches": (ps, "_numerators_7a"), "plans": (ConstraintHorizonMPC, _PLANS),
          "single solves": (ConstraintHorizonMPC, "solve")}  # fmt: skip
INSIDE = {"ratio pass": (RatioEvaluator, "ratio_codes")}
"""Parts of the proof set's own work (timed, not subtracted)."""


def _wrap(owner, name: str, key: str, acc: dict) -> None:
    f = getattr(owner, name, None)
    if f is None:
        return

    def timed(*a, **k):
        t0 = time.perf_counter()
        try:
            return f(*a, **k)
        finally:
            acc[key] = acc.get(key, 0.0) + time.perf_counter() - t0

    setattr(owner, name, timed)


def measure(name: str, calls: int, acc: dict) -> None:
    """Print the phases of ``calls`` kept calls of ``analyze`` on scenario ``name``."""
    N, M = HORIZONS[name]
    sc = load_scenario(name)
    ctrl = sc.controller(N, M, "daqp")
    loop = simulate(ctrl, sc.x0, sc.max_steps, sc.tol)
    for _ in range(5):
        an.analyze(ctrl, loop)
    gc.collect()
    gc.disable()
    runs = []
    for _ in range(calls):
        acc.clear()
        t0 = time.perf_counter()
        an.analyze(ctrl, loop)
        runs.append((time.perf_counter() - t0, dict(acc)))
    gc.enable()
    totals = sorted(t for t, _ in runs)
    rest = sorted(t - sum(d.get(k, 0.0) for k in SOLVES) for t, d in runs)
    q = calls // 4
    print(f"{name} (N = {N}, M = {M}), {calls} kept calls of analyze, {sys.executable}")
    print(f"  whole call: {totals[q] * 1e3:.3f} ms (25th percentile), min {totals[0] * 1e3:.3f}")
    for key in sorted({k for _, d in runs for k in d}, key=lambda k: -runs[0][1].get(k, 0)):
        low = min(d.get(key, 0.0) for _, d in runs)
        print(f"    {key:<26} min {low * 1e3:.3f} ms")
    print(f"  non-solve work: {rest[q] * 1e3:.3f} ms (25th percentile), min {rest[0] * 1e3:.3f}")


def count_calls(name: str, calls: int = 10) -> None:
    """Print the Python-level calls of a kept ``analyze`` call outside ``chmpc/linear/``.

    Every call and C call ``sys.setprofile`` reports, attributed to the innermost ``chmpc``
    frame; those under ``chmpc/linear/`` (the solves) are left out.
    """
    N, M = HORIZONS[name]
    sc = load_scenario(name)
    ctrl = sc.controller(N, M, "daqp")
    loop = simulate(ctrl, sc.x0, sc.max_steps, sc.tol)
    an.analyze(ctrl, loop)
    count = {"linear": 0, "other": 0}

    def hook(frame, event, arg):
        if event not in ("call", "c_call"):
            return
        f = frame if event == "c_call" else frame.f_back
        while f is not None and "/chmpc/" not in f.f_code.co_filename:
            f = f.f_back
        inside = f is not None and "/chmpc/linear/" in f.f_code.co_filename
        count["linear" if inside else "other"] += 1

    sys.setprofile(hook)
    for _ in range(calls):
        an.analyze(ctrl, loop)
    sys.setprofile(None)
    print(f"{name}: {count['other'] / calls:.0f} Python-level calls per kept call outside"
          f" chmpc/linear/ ({count['linear'] / calls:.0f} inside)")  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenarios", nargs="*", help=f"of {', '.join(HORIZONS)} (default the first)")
    ap.add_argument("--calls", type=int, default=40, help="timed calls (default 40)")
    ap.add_argument("--count-calls", action="store_true", help="count calls instead of timing")
    args = ap.parse_args()
    if args.count_calls:
        for name in args.scenarios or ["paper-certificate"]:
            count_calls(name)
        return
    acc: dict[str, float] = {}  # seconds per phase of the call being timed
    for phase in PHASES:
        _wrap(an, phase, phase, acc)
    for key, (owner, fname) in {**SOLVES, **INSIDE}.items():
        _wrap(owner, fname, key, acc)
    for name in args.scenarios or ["paper-certificate"]:
        if name not in HORIZONS:
            raise SystemExit(f"scenario: expected one of {', '.join(HORIZONS)}, got {name!r}")
        measure(name, args.calls, acc)


if __name__ == "__main__":
    main()

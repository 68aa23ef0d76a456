"""In-process A/B of one change: a kept ``analyze`` with an attribute of chmpc as it is (new)
and replaced (old), in turns within one process.

Reproduce (from the repository root)::

    python bench/ab_inprocess.py chmpc.linear.check:CondensedCheck.codes_from \\
        "lambda self, *a, **k: None"                       # what the solution check costs
    python bench/ab_inprocess.py chmpc.model.fingerprint:_kept_digest "lambda obj: None" \\
        --case cached                                      # kept digests, fresh controllers

``TARGET`` is ``module:attribute.path``; ``OLD`` a Python expression evaluated with ``orig``
(the attribute as it is) and ``owner`` (the object that holds it), giving the replacement,
e.g. a no-op to measure what a part costs, or the former code path.  Both variants run
``analyze`` on ``paper-certificate`` (N = 20, M = 10) as ``bench_throughput.py``'s cases do
(``kept``: the same controller analysed before; ``cached``: a fresh controller of a problem
analysed before), garbage collector off, alternating which goes first; reported are the
medians and the median of the per-turn ratios new/old (the first 10 turns discarded).  Two
trees cannot be compared this way (see ``ab_trees.py``); one attribute of one tree can, without
the drift between processes that dominates a 2-core machine.
"""

from __future__ import annotations

import argparse
import importlib
import os
import statistics
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import bench_throughput as bt  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "target", help="module:attribute.path, e.g. chmpc.linear.check:CondensedCheck.codes_from"
    )
    ap.add_argument("old", help="the replacement, a Python expression of orig and owner")
    ap.add_argument("--turns", type=int, default=300)
    ap.add_argument("--case", choices=["kept", "cached"], default="kept")
    args = ap.parse_args(argv)
    mod, _, path = args.target.partition(":")
    owner = importlib.import_module(mod)
    *parents, name = path.split(".")
    for p in parents:
        owner = getattr(owner, p)
    orig = getattr(owner, name)
    old = eval(args.old, {"orig": orig, "owner": owner})  # noqa: S307 - a benchmark's own argument
    _, _, _, _, _, an_kept, an_cached = bt.analyze_case()
    run = an_cached if args.case == "cached" else an_kept
    res: dict[str, list] = {"new": [], "old": []}
    try:
        for r in range(args.turns):
            order = [("new", orig), ("old", old)] if r % 2 else [("old", old), ("new", orig)]
            for label, value in order:
                setattr(owner, name, value)
                res[label].append(run()[0])
    finally:
        setattr(owner, name, orig)
    ratios = [a / b for a, b in zip(res["new"][10:], res["old"][10:], strict=True)]
    med = statistics.median
    print(
        f"{args.target} ({args.case} analyze, {args.turns} turns, load {os.getloadavg()[0]:.2f}):"
        f" new {1e3 * med(res['new']):.3f} ms, old {1e3 * med(res['old']):.3f} ms,"
        f" new/old {med(ratios):.4f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Count, per random family of the property test, which certificates apply and hold.

Reproduce (from the repository root; about 6 minutes per 3000 seeds and family on 2 cores)::

    python bench/certificate_counts.py --seeds 3000 --json counts.json
    python bench/certificate_counts.py --from-json counts.json --write-doc   # docs/theory.md

For each family of ``tests/test_certificates.py`` and seeds ``0 .. seeds-1``: the loops that
ran, how many Theorem 1 certifies in the paper's form (one beta), how many with one bound per
inequality, how many only the latter certifies, and how many claimed certificates failed their
conclusion (``alpha J <= V_N(x0)`` and the decrease at every step, recomputed from the loop).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))

from test_certificates import FAMILIES, _loop, _VN_final  # noqa: E402

from chmpc.certificates import analyze  # noqa: E402
from chmpc.reports.doc_numbers import replace_block


def _holds(res, alpha: float, VT: float, steps=None) -> bool:
    V = np.append(res.values, VT)
    slack = 1e-9 * (1.0 + np.abs(V[:-1]))
    a = alpha if steps is None else steps
    ok = np.isfinite(V).all() and bool((V[:-1] - V[1:] >= a * res.stage_costs - slack).all())
    return ok and alpha * res.J <= res.open_loop_value + 1e-9 * (1.0 + res.open_loop_value)


PAGE = Path(__file__).resolve().parent.parent / "docs" / "theory.md"
BEGIN = "<!-- counts: written by `python bench/certificate_counts.py --write-doc` -->"
END = "<!-- end of the counts written by the benchmark -->"


def _write_doc(doc: dict) -> None:
    rows = [
        f"| {fam} | {c['loops']} | {c['paper']} | {c['sharp']} | {c['sharp_only']} |"
        f" {c['paper_only']} | {c['violations']} |"
        for fam, c in doc["families"].items()
    ]
    total = sum(c["loops"] for c in doc["families"].values())
    block = (
        f"{BEGIN}\n"
        f"Seeds 0 .. {doc['seeds'] - 1} of each family of the property test ({total} closed loops;"
        " the other seeds give a problem that is infeasible at x0); `paper`: Theorem 1 in the"
        " paper's form (proof set) certifies the loop, `sharp`: one bound per inequality does,"
        " `violations`: claimed certificates whose conclusion failed (either form):\n\n"
        "| family | loops | paper | sharp | sharp only | paper only | violations |\n"
        "|---|---|---|---|---|---|---|\n" + "\n".join(rows) + f"\n{END}"
    )
    PAGE.write_text(replace_block(PAGE.read_text(), block, BEGIN, END))
    print(f"wrote the counts into {PAGE}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=300)
    ap.add_argument("--json", metavar="FILE")
    ap.add_argument("--from-json", metavar="FILE", help="counts of an earlier run (no new run)")
    ap.add_argument("--write-doc", action="store_true", help="write the table into docs/theory.md")
    ap.add_argument("--families", nargs="+", metavar="NAME", help="only these (default: all)")
    ap.add_argument("--merge", metavar="FILE", help="keep the other families of this JSON")
    args = ap.parse_args()
    if args.from_json:
        doc = json.loads(Path(args.from_json).read_text())
        if args.write_doc:
            _write_doc(doc)
        return
    out = {}
    for family, kw in FAMILIES.items():
        if args.families and family not in args.families:
            continue
        c = dict(loops=0, paper=0, sharp=0, sharp_only=0, paper_only=0, violations=0)
        for seed in range(args.seeds):
            case = _loop(seed, **kw)
            if case is None:
                continue
            _, ctrl, res = case
            c["loops"] += 1
            cert = analyze(ctrl, res, bracket=False, a_posteriori=False)
            sharp = cert.per_inequality
            VT = _VN_final(ctrl, res)
            if cert.theorem_applies:
                c["paper"] += 1
                c["violations"] += not _holds(res, cert.alpha, VT)
            if sharp.applies:
                c["sharp"] += 1
                c["violations"] += not _holds(res, sharp.alpha, VT, sharp.step_alpha)
            c["sharp_only"] += sharp.applies and not cert.theorem_applies
            c["paper_only"] += cert.theorem_applies and not sharp.applies
        out[family] = c
        print(f"{family:22s} " + " ".join(f"{k} {v}" for k, v in c.items()), flush=True)
    if args.merge:
        old = json.loads(Path(args.merge).read_text())
        if old["seeds"] != args.seeds:
            sys.exit(f"--merge: {args.merge} has {old['seeds']} seeds, this run {args.seeds}")
        out = {**{k: v for k, v in old["families"].items() if k not in out}, **out}
        out = {k: out[k] for k in FAMILIES if k in out}
    doc = {"seeds": args.seeds, "families": out}
    if args.json:
        Path(args.json).write_text(json.dumps(doc, indent=1))
    if args.write_doc:
        _write_doc(doc)
    if any(c["violations"] for c in out.values()):
        sys.exit(1)


if __name__ == "__main__":
    main()

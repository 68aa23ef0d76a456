"""Count, per random family of the property test, which certificates apply and hold.

Reproduce (from the repository root; about 6 minutes per 3000 seeds and family on 2 cores)::

    python bench/certificate_counts.py --seeds 3000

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


def _holds(res, alpha: float, VT: float, steps=None) -> bool:
    V = np.append(res.values, VT)
    slack = 1e-9 * (1.0 + np.abs(V[:-1]))
    a = alpha if steps is None else steps
    ok = np.isfinite(V).all() and bool((V[:-1] - V[1:] >= a * res.stage_costs - slack).all())
    return ok and alpha * res.J <= res.open_loop_value + 1e-9 * (1.0 + res.open_loop_value)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=300)
    ap.add_argument("--json", metavar="FILE")
    args = ap.parse_args()
    out = {}
    for family, kw in FAMILIES.items():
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
    if args.json:
        Path(args.json).write_text(json.dumps({"seeds": args.seeds, "families": out}, indent=1))
    if any(c["violations"] for c in out.values()):
        sys.exit(1)


if __name__ == "__main__":
    main()

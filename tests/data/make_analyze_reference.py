"""Write ``analyze_reference.json.gz``: every field of ``analyze`` / ``analyze_states`` results.

The cases (:data:`CASES`: the built-in scenarios at several ``(N, M)``, each sample set, and
Theorem 1 over the loop's states) are run by the tree that writes the file; the test
``tests/test_analysis_reference.py`` runs them again and compares every field (issue 22,
item 2: the restructured ``analyze`` must give the same numbers).  Run from the repository
root with this tree's ``src`` on ``PYTHONPATH``::

    PYTHONPATH=src python tests/data/make_analyze_reference.py
"""

from __future__ import annotations

import dataclasses
import enum
import gzip
import json
import math
import sys
from pathlib import Path

import numpy as np

OUT = Path(__file__).with_name("analyze_reference.json.gz")

#: (scenario, N, M, sample sets); ``"states"`` is ``analyze_states`` over the loop's states.
CASES = (
    ("paper-certificate", 20, 10, ("proof", "predicted", "trajectory", "states")),
    ("paper-certificate", 13, 5, ("proof", "predicted", "trajectory", "states")),
    ("paper-certificate", 8, 8, ("proof", "trajectory")),
    ("paper", 20, 5, ("proof", "predicted", "trajectory", "states")),
    ("paper", 13, 1, ("proof", "trajectory", "states")),
    ("paper-terminal", 13, 3, ("proof", "predicted", "trajectory", "states")),
    ("paper-fit", 13, 4, ("proof", "trajectory", "states")),
    ("tracking", 20, 5, ("proof",)),
    ("tracking", 10, 10, ("proof",)),
)


def fingerprint(obj):
    """A JSON-ready copy of ``obj``: dataclasses by field, arrays with their shape and dtype.

    NaN and infinities become the strings ``"nan"``, ``"inf"``, ``"-inf"``; enums their value.
    """
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {
            "__type__": type(obj).__name__,
            **{f.name: fingerprint(getattr(obj, f.name)) for f in dataclasses.fields(obj)},
        }
    if isinstance(obj, np.ndarray):
        kind = "object" if obj.dtype == object else str(obj.dtype)
        return {"__array__": kind, "shape": list(obj.shape), "data": fingerprint(obj.tolist())}
    if isinstance(obj, enum.Enum):
        return fingerprint(obj.value)
    if isinstance(obj, dict):
        return {str(k): fingerprint(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [fingerprint(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else str(v)
    if obj is None or isinstance(obj, str):
        return obj
    return repr(obj)


def run_cases():
    """``{"scenario N M samples": fingerprint}`` of every case (fresh controllers)."""
    from chmpc.certificates.analysis import analyze, analyze_states
    from chmpc.scenarios.loader import load_scenario
    from chmpc.simulation.closed_loop import simulate

    out = {}
    for name, N, M, sets in CASES:
        sc = load_scenario(name)
        loop = simulate(sc.controller(N, M), sc.x0, sc.max_steps, sc.tol)
        for samples in sets:
            ctrl = sc.controller(N, M)
            if samples == "states":
                cert = analyze_states(ctrl, loop.states[: loop.T])
            else:
                cert = analyze(ctrl, loop, samples=samples)
            out[f"{name} {N} {M} {samples}"] = fingerprint(cert)
    return out


def main() -> int:
    doc = run_cases()
    with gzip.open(OUT, "wt", encoding="utf-8") as fh:
        json.dump(doc, fh, sort_keys=True)
    print(f"wrote {OUT} ({len(doc)} cases)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())

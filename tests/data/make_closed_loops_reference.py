"""Write ``closed_loops_reference.json.gz`` from a capture (see ``capture_closed_loops.py``).

One closed loop per (problem, solver, policy) of the capture, the shortest; loops of up to
``FULL_T`` steps are stored in full, longer ones by their first and last states and sums.
"""

from __future__ import annotations

import collections
import gzip
import hashlib
import json
import pickle
import sys
from pathlib import Path

import numpy as np

FULL_T = 40
OUT = Path(__file__).with_name("closed_loops_reference.json.gz")


def _arr(a):
    return None if a is None else np.asarray(a, float).tolist()


def _num(v):
    return None if v is None else float(v)


def _problem(p: dict) -> dict:
    return {
        "A": _arr(p["A"]),
        "B": _arr(p["B"]),
        "dt": p["dt"],
        "Q": _arr(p["Q"]),
        "R": _arr(p["R"]),
        "P": _arr(p["P"]),
        "box": None if p["box"] is None else [_arr(p["box"][0]), _arr(p["box"][1])],
        "input_polytopes": [[_arr(G), _arr(g), name] for G, g, name in p["input_polytopes"]],
        "state_polytopes": [[_arr(H), _arr(h), nm, hor] for H, h, nm, hor in p["state_polytopes"]],
        "barriers": [[_arr(c), d, g, nm, hor] for c, d, g, nm, hor in p["barriers"]],
        "N": p["N"],
        "M": p["M"],
    }


def _result(r: dict) -> dict:
    res = {k: r[k] for k in ("status", "T", "converged")}
    res.update(
        J=_num(r["J"]),
        open_loop_value=_num(r["open_loop_value"]),
        min_barrier=_num(r["min_barrier"]),
        max_state_violation=_num(r["max_state_violation"]),
        statuses=list(r["statuses"]),
        iterations_total=int(np.sum(r["iterations"])),
        failure=None
        if r["failure"] is None
        else {"step": int(r["failure"]["step"]), "status": str(r["failure"]["status"])},
    )
    X, U, V, L = r["states"], r["inputs"], r["values"], r["stage_costs"]
    if r["T"] <= FULL_T:
        res.update(
            states=_arr(X),
            inputs=_arr(U),
            values=[float(v) if np.isfinite(v) else None for v in V],
            stage_costs=_arr(L),
        )
    else:
        res.update(
            first_states=_arr(X[:5]),
            last_states=_arr(X[-5:]),
            first_inputs=_arr(U[:5]),
            last_inputs=_arr(U[-5:]),
            inputs_sum=_arr(U.sum(axis=0)),
            inputs_abs_sum=_arr(np.abs(U).sum(axis=0)),
            values_sum=float(np.nansum(V)),
            stage_costs_sum=float(np.sum(L)),
        )
    return res


def main(capture: str) -> None:
    with open(capture, "rb") as fh:
        records = pickle.load(fh)  # noqa: S301 - our own capture file
    groups = collections.defaultdict(list)
    for key, d in records.items():
        digest = hashlib.sha1(pickle.dumps(d["problem"])).hexdigest()
        groups[(digest, d["solver"], d["on_infeasible"])].append(key)
    loops = []
    for g in sorted(groups):
        key = min(groups[g], key=lambda k: (records[k].get("result", {}).get("T", -1), k))
        d = records[key]
        doc = {
            "problem": _problem(d["problem"]),
            "solver": d["solver"],
            "x0": _arr(d["x0"]),
            "max_steps": d["max_steps"],
            "tol": d["tol"],
            "on_infeasible": d["on_infeasible"],
        }
        if "error" in d:
            doc["error"] = d["error"][0]
        else:
            doc["result"] = _result(d["result"])
        loops.append(doc)
    blob = {"source": "chmpc 748d7ac, the closed loops of its test suite", "loops": loops}
    with gzip.open(OUT, "wb", compresslevel=9) as fh:
        fh.write(json.dumps(blob, separators=(",", ":")).encode())


if __name__ == "__main__":
    main(sys.argv[1])

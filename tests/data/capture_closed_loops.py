"""pytest plugin that records every ``simulate`` call on a ConstraintHorizonMPC (provenance).

How ``closed_loops_reference.json.gz`` was made (issue 12: results must equal those of the path
before the lean closed loop): at commit 748d7ac,

    PYTHONPATH=tests/data python -m pytest -q -p capture_closed_loops   # writes CAPTURE_OUT
    python tests/data/make_closed_loops_reference.py CAPTURE_OUT

Each recorded call is re-run on a freshly built controller (so that the reference does not
depend on an earlier warm start) and stored with its problem, arguments and result.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import sys

import numpy as np

RECORDS: dict = {}
OUT = os.environ.get("CAPTURE_OUT", "closed_loops_capture.pkl")


def _problem_doc(p) -> dict:
    s, c, k = p.system, p.cost, p.constraints
    return {
        "A": np.array(s.A),
        "B": np.array(s.B),
        "dt": s.dt,
        "Q": np.array(c.Q),
        "R": np.array(c.R),
        "P": None if c.P is None else np.array(c.P),
        "box": None if k.inputs is None else (np.array(k.inputs.lower), np.array(k.inputs.upper)),
        "input_polytopes": [(np.array(q.G), np.array(q.g), q.name) for q in k.input_polytopes],
        "state_polytopes": [
            (np.array(q.H), np.array(q.h), q.name, q.horizon) for q in k.state_polytopes
        ],
        "barriers": [
            (np.array(b.c), float(b.d), float(b.gamma), b.name, b.horizon) for b in k.barriers
        ],
        "N": p.N,
        "M": p.M,
    }


def _result_doc(r) -> dict:
    keys = ("states", "inputs", "stage_costs", "J", "values", "iterations", "min_barrier")
    doc = {k: getattr(r, k) for k in keys}
    doc.update(
        statuses=tuple(str(s) for s in r.statuses),
        max_state_violation=r.max_state_violation,
        converged=r.converged,
        T=r.T,
        status=r.status,
        open_loop_value=r.open_loop_value,
        failure=None
        if r.failure is None
        else {"step": r.failure["step"], "status": str(r.failure["status"])},
    )
    return doc


def pytest_configure(config):
    import chmpc.simulation.closed_loop as cl
    from chmpc.linear.controller import ConstraintHorizonMPC

    orig = cl.simulate

    def wrapper(controller, x0, max_steps=200, tol=cl.DEFAULT_TOL, on_infeasible="raise"):
        if isinstance(controller, ConstraintHorizonMPC):
            doc = {
                "problem": _problem_doc(controller.problem),
                "solver": controller.solver,
                "options": dict(controller.solver_options),
                "x0": np.array(x0, dtype=float),
                "max_steps": max_steps,
                "tol": tol,
                "on_infeasible": str(on_infeasible),
            }
            key = hashlib.sha1(pickle.dumps(doc)).hexdigest()
            if key not in RECORDS:
                fresh = ConstraintHorizonMPC.from_problem(
                    controller.problem, controller.solver, controller.solver_options
                )
                try:
                    doc["result"] = _result_doc(orig(fresh, x0, max_steps, tol, on_infeasible))
                except Exception as exc:  # noqa: BLE001 - recorded as the expected outcome
                    doc["error"] = (type(exc).__name__, str(exc))
                RECORDS[key] = doc
        return orig(controller, x0, max_steps, tol, on_infeasible)

    for name, mod in list(sys.modules.items()):
        if name.startswith("chmpc") and getattr(mod, "simulate", None) is orig:
            mod.simulate = wrapper


def pytest_unconfigure(config):
    with open(OUT, "wb") as fh:
        pickle.dump(RECORDS, fh)

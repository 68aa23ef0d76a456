"""Sweep points that are nominal closed loops of one controller, in one ``simulate_many`` call."""

from __future__ import annotations

import math
import time

import numpy as np

from chmpc.errors import ChmpcError
from chmpc.simulation.batch import simulate_many
from chmpc.studies.records import PointResult, PointTiming

__all__ = ["batch_points"]


def batch_points(ctrl, points: list, t0: float) -> list[tuple[PointResult, PointTiming]] | None:
    """The results of ``points`` (``(key, idx, params)``: one controller, closed loops only).

    Each point's result is the one the worker's point-by-point path gives (``simulate`` with
    ``on_infeasible="stop"`` on the reset controller); a point's wall time is the batch's time
    since ``t0`` shared out in proportion to its solves.  ``None`` when the points differ in
    ``max_steps`` or ``tol`` or the batch raises a chmpc error (a start the controller
    rejects): the worker then computes them one by one, each with its own error.
    """
    p0 = points[0][2]
    if any(p["max_steps"] != p0["max_steps"] or p["tol"] != p0["tol"] for _, _, p in points):
        return None
    X0 = np.array([p["x0"] for _, _, p in points], dtype=float)
    try:
        b = simulate_many(ctrl, X0, p0["max_steps"], p0["tol"], "stop", trajectories=False)
    except ChmpcError:
        return None
    wall = time.perf_counter() - t0
    share = b.solves / max(1, int(b.solves.sum()))
    out = []
    for i, (key, idx, params) in enumerate(points):
        res = PointResult(
            key=key,
            idx=idx,
            N=params["N"],
            M=params["M"],
            gamma=params["gamma"],
            x0=tuple(params["x0"]),
            seed=params.get("seed"),
            status=str(b.status[i]),
            converged=bool(b.converged[i]),
            T=int(b.T[i]),
            J=_finite(b.J[i]),
            V_N0=_finite(b.V_N0[i]),
            min_barrier=_finite(b.min_barrier[i]),
            max_state_violation=_finite(b.max_state_violation[i]),
            safe=bool(b.safe[i]),
            failure_step=None if b.failure_step[i] < 0 else int(b.failure_step[i]),
            iterations=int(b.iterations[i]),
            solves=int(b.solves[i]),
        )
        out.append((res, PointTiming(key, wall * float(share[i]), float(b.solve_seconds[i]))))
    return out


def _finite(v: float) -> float | None:
    v = float(v)
    return None if math.isnan(v) else v

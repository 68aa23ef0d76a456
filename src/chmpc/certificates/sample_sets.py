"""Theorem 1 over the closed-loop states (``"trajectory"``) and the predicted ones (``"predicted"``).

Every condition is checked at every state of the set (:mod:`chmpc.certificates.candidates`):
over the closed-loop states alone that is the paper's *estimate*; with the states of the
optimal ``(N-1)``-step predictions from every ``x(k+1)`` added it is a certificate (a
superset of the proof's inequalities, see :mod:`chmpc.certificates.proof_set`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chmpc.certificates.beta import RatioEvaluator, ValueTable
from chmpc.certificates.candidates import Candidate, table_candidates
from chmpc.certificates.value_functions import ValueFunctionEvaluator
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.simulation.result import ClosedLoopResult

__all__ = ["SampleSetResult", "evaluate_sample_set", "predicted_states"]


@dataclass
class SampleSetResult:
    """The candidates of a table sample set and what :func:`analyze` adds to its certificate.

    Attributes
    ----------
    cands : list of Candidate
    solves : int
    extra : dict
        ``beta_trajectory``, ``beta_argmax_set`` and, for ``"predicted"``, ``predicted_states``.
    tags : list of int
        For ``"predicted"``: ``j`` of each predicted state ``z_j`` (``x(T)`` is ``z_0``).
    """

    cands: list[Candidate]
    solves: int
    extra: dict[str, Any] = field(default_factory=dict)
    tags: list[int] = field(default_factory=list)


def evaluate_sample_set(
    controller,
    closed_loop,
    ev: ValueFunctionEvaluator,
    ratios: RatioEvaluator,
    Ms: tuple[int, ...],
    samples: str,
) -> SampleSetResult:
    """Every condition at the closed-loop states (``"trajectory"``), and the predicted ones.

    Parameters
    ----------
    controller, closed_loop
        The loop and its controller.
    ev : ValueFunctionEvaluator
    ratios : RatioEvaluator
    Ms : tuple of int
        The admissible ``M'`` (ascending).
    samples : {"trajectory", "predicted"}

    Returns
    -------
    SampleSetResult
    """
    N, T, M_max = controller.N, closed_loop.T, max(Ms)
    ns = tuple(range(N - M_max, N + 1))
    X = closed_loop.states[:T]
    traj = ValueTable.build(ev, X, ns, closed_loop.values, closed_loop.inputs)
    solves = traj.solves
    names = [f"x({k})" for k in range(T)]
    tcands = table_candidates(traj, ratios, Ms, N, names=names)
    extra: dict[str, Any] = {"beta_trajectory": max(tcands, key=lambda c: (c.score, c.M)).beta}
    if samples == "trajectory":
        extra["beta_argmax_set"] = "trajectory"
        return SampleSetResult(tcands, solves, extra)
    Z, ok = predicted_states(controller, closed_loop, ev, M_max)
    solves += T if M_max >= 2 else 0
    # the predicted states tagged with j (x(T) is z_0 of the last step)
    per = max(M_max - 1, 0)
    tags = [0] + [j for _ in range(T) for j in range(1, per + 1)] if ok else [0] * len(Z)
    ztab = ValueTable.build(ev, Z, ns)
    solves += ztab.solves
    btab = traj.stacked(ztab)
    bnames = names + [
        f"x({T})" if i == 0 else f"predicted state z_{tags[i]} (#{i})" for i in range(len(Z))
    ]
    tag_arr = np.asarray(tags, dtype=int)
    cols = [
        np.concatenate([np.arange(T), T + np.flatnonzero(tag_arr <= Mp - 1)]).astype(int)
        for Mp in Ms
    ]
    cands = table_candidates(btab, ratios, Ms, N, cols, bnames)
    if not ok:
        for c in cands:
            c.failed += 1
    extra["beta_argmax_set"] = "predicted"
    extra["predicted_states"] = Z
    return SampleSetResult(cands, solves, extra, tags)


def predicted_states(
    controller: ConstraintHorizonMPC,
    closed_loop: ClosedLoopResult,
    evaluator: ValueFunctionEvaluator | None = None,
    M: int | None = None,
) -> tuple[np.ndarray, bool]:
    """The states of the optimal ``(N-1)``-step predictions from every ``x(k+1)``.

    Returns ``z_1 .. z_{M-1}`` of the prediction from ``x(k+1)`` for every step ``k`` and
    ``x(T)``, and whether every prediction was solved (``M`` defaults to the problem's).
    """
    ev = evaluator or ValueFunctionEvaluator(controller)
    N, T = controller.N, closed_loop.T
    M = controller.M if M is None else M
    out = [closed_loop.states[T]] if T else []
    ok = True
    if M >= 2 and N >= 2:
        tail = ev.tail(N - 1)
        for k in range(T):
            sol = tail.solve(closed_loop.states[k + 1])
            if not sol.ok:
                ok = False
                continue
            out.extend(sol.states[1:M])
    Z = np.array(out, dtype=float).reshape(len(out), controller.problem.n_x)
    return Z, ok

"""The states and inequalities the proof of Theorem 1 uses along one closed loop.

For the closed-loop step ``k`` (state ``x(k)``, applied input ``u(k) = mu_N(x(k))``), Lemma 1
needs ``V_N(x(k+1)) - V_{N-1}(x(k+1)) <= (1 - alpha) l(x(k), u(k))``.  The proof gets it from

* (7b) with ``n = N`` at ``x(k)``;
* Lemma 2 at ``x(k+1)``, whose induction runs down the optimal ``(N-1)``-step prediction
  ``z_0 = x(k+1), z_1, ..`` from ``x(k+1)`` (by the principle of optimality
  ``z_{j+1} = f(z_j, mu_{N-1-j}(z_j))``): (7b) with ``n = N-1-j`` at ``z_j`` for
  ``j = 0 .. M'-2``, and (7a) with ``Ñ' = N - M'`` at ``z_{M'-1}``.

Nothing else.  Along the prediction the values need no further solve:
``V_{N-1-j}(z_j)`` is the prediction's own cost from ``z_j`` on and ``mu_{N-1-j}(z_j)`` its
``j``-th input; only the numerator ``V_{Ñ'+1}(z_{M'-1})`` of (7a) takes a solve.  So one step
costs ``1 + M'_max - 1`` solves for all admissible ``M' = 1 .. M'_max`` at once (plus
``V_N(x(T))`` once).

**Input rates** (``docs/theory.md``, Theorem 1 on the augmented state): the value functions
are of ``s = (x, u(-1))``.  The loop's states are ``(x(k), u(k-1))``, the predictions start at
``(x(k+1), u(k))``, the ``j``-th predicted state is ``(z_j, w_{j-1})`` and its stage cost has
the rate term against ``w_{j-1}``; the solves take ``u_prev`` state by state.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any, NamedTuple

import numpy as np

from chmpc.certificates.beta import FAILED, RatioEvaluator
from chmpc.certificates.rowwise import quad_forms
from chmpc.certificates.value_functions import ValueFunctionEvaluator, stage_cost_of
from chmpc.control.status import STATUS_OF_CODE, SolveStatus
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.linear.lean_group import LeanGroup
from chmpc.model.cost import QuadraticCost, StageCost

__all__ = ["ProofSetData", "evaluate_proof_set"]

_OPTIMAL = SolveStatus.OPTIMAL


@dataclass
class ProofSetData:
    """The ratios ``numerator / denominator - 1`` of every inequality the proof uses.

    Attributes
    ----------
    T, M_max : int
    loop_7b : ndarray (T,)
        (7b) with ``n = N`` at ``x(k)``.
    pred_7b : ndarray (T, max(M_max - 1, 0))
        Column ``j``: (7b) with ``n = N-1-j`` at ``z_j`` of step ``k``.
    pred_7a : ndarray (T, M_max)
        Column ``M' - 1``: (7a) with ``Ñ' = N - M'`` at ``z_{M'-1}`` of step ``k``.
    how_loop, how_7b, how_7a : ndarrays of int8
        How each entry was evaluated: indices into :data:`chmpc.certificates.beta.HOW`.
    Z : ndarray (T, M_max, n_x)
        ``z_0 .. z_{M_max-1}`` of every step (NaN where the prediction failed).
    V_N_final : float
        ``V_N(x(T))`` (``inf`` when that solve failed).
    solves : int
    failures : list of dict
        ``{"step", "what"}`` of every failed solve.
    """

    T: int
    M_max: int
    loop_7b: np.ndarray
    pred_7b: np.ndarray
    pred_7a: np.ndarray
    how_loop: np.ndarray
    how_7b: np.ndarray
    how_7a: np.ndarray
    Z: np.ndarray
    V_N_final: float
    solves: int
    failures: list[dict] = field(default_factory=list)


def _stage_costs(cost, Z: np.ndarray, W: np.ndarray, Wprev: np.ndarray | None = None) -> np.ndarray:
    """``l(z_i, w_i)`` for arrays of states (..., n) and inputs (..., m) (``Wprev``: rates)."""
    if hasattr(cost, "stage_many"):
        shape = Z.shape[:-1]
        flat = [Z.reshape(-1, Z.shape[-1]), W.reshape(-1, W.shape[-1])]
        if Wprev is not None:
            flat.append(Wprev.reshape(-1, Wprev.shape[-1]))
        return _stage_many(cost, *flat).reshape(shape)
    out = np.empty(Z.shape[:-1])
    for idx in np.ndindex(*Z.shape[:-1]):
        out[idx] = cost.stage(Z[idx], W[idx])
    return out


def _stage_many(cost, X: np.ndarray, U: np.ndarray, U_prev: np.ndarray | None = None):
    """``cost.stage_many(X, U, U_prev)``, its formula with the forms of :func:`quad_forms`.

    For :class:`QuadraticCost` and :class:`StageCost` (the same numbers: the tests hold both
    against their ``stage_many`` to the bit); any other cost through its own method.
    """
    kind = type(cost)
    if kind is QuadraticCost:
        return quad_forms(X, cost.Q, X) + quad_forms(U, cost.R, U)
    if kind is not StageCost or (cost.S is not None and U_prev is None):
        return cost.stage_many(X, U, U_prev) if U_prev is not None else cost.stage_many(X, U)
    E, Wd = X - cost.x_s, U - cost.u_s
    out = quad_forms(E, cost.Q, E) + 2.0 * quad_forms(E, cost.N, Wd) + quad_forms(Wd, cost.R, Wd)
    if cost.S is not None:
        dU = U - U_prev
        out = out + quad_forms(dU, cost.S, dU)
    return out


class _Batch(NamedTuple):
    status: tuple
    value: np.ndarray
    inputs: np.ndarray
    states: np.ndarray


def _solve_each(ctrl, X: np.ndarray, U_prev: np.ndarray) -> _Batch:
    """Solve at each row of ``X`` with its own ``u(-1)`` (input rates): values and statuses."""
    sols = [ctrl.solve(x, u_prev=up) for x, up in zip(X, U_prev, strict=True)]
    value = np.array([s.value if s.ok else np.nan for s in sols], dtype=float)
    return _Batch(tuple(s.status for s in sols), value, np.zeros(0), np.zeros(0))


def _plans_from(ctrl, X: np.ndarray, U_prev: np.ndarray, N: int, n: int, m: int) -> _Batch:
    """The ``(N-1)``-step plans from each ``(x(k+1), u(k))``: states (T, N, n), inputs (T, N-1, m)."""
    T = X.shape[0]
    states, inputs = np.full((T, N, n), np.nan), np.full((T, N - 1, m), np.nan)
    status, value = [], np.full(T, np.nan)
    for k in range(T):
        sol = ctrl.solve(X[k], u_prev=U_prev[k])
        status.append(sol.status)
        if sol.ok:
            value[k] = sol.value
            states[k] = np.asarray(sol.states, dtype=float)[:N]
            inputs[k] = np.asarray(sol.inputs, dtype=float).reshape(N - 1, m)
    return _Batch(tuple(status), value, inputs, states)


def _terminal_costs(cost, Z: np.ndarray) -> np.ndarray:
    """The terminal cost at each row of ``Z`` (K, n): ``(z - x_s)'P(z - x_s)`` for quadratic costs."""
    P = getattr(cost, "P", None)
    if hasattr(cost, "stage_many"):  # a QuadraticCost or a StageCost (about its target x_s)
        if P is None:
            return np.zeros(Z.shape[0])
        E = Z - getattr(cost, "x_s", 0.0)
        return np.einsum("ki,ij,kj->k", E, P, E)
    return np.array([cost.terminal(z) for z in Z])


def _tail_values(tail, Z: np.ndarray, W: np.ndarray | None, P=None) -> tuple[np.ndarray, Any]:
    """``V`` of ``tail`` at the rows of ``Z`` (with rates at ``u(-1) = W``) and the statuses.

    The statuses are indexed by row (``None`` where every solve was optimal on the lean
    path).  Predicted states are valid by construction: the lean path takes them unchecked
    (``P``: their rows ``[1; z]``; NumPy's invalid-value warnings silenced by the caller).
    """
    lean = isinstance(tail, ConstraintHorizonMPC)
    if W is not None:  # V_{Ñ'+1}(z_{M'-1}, w_{M'-2}): in one batch, or state by state
        batch = tail.solve_many(Z, u_prev=W) if lean else _solve_each(tail, Z, W)
        return batch.value, batch.status
    if lean and (out := tail._values_of_checked(Z, P, quiet=False)) is not None:
        codes, v = out
        return v, None if codes is None else [STATUS_OF_CODE[c] for c in codes.tolist()]
    batch = tail.solve_many(Z)
    return batch.value, batch.status


def _numerators_7a(ev, zs, ws, values, steps, M_max: int, failures: list) -> tuple[np.ndarray, int]:
    """``V_{Ñ'+1}(z_{M'-1})`` for every ``M' <= M_max`` (columns), one pass per ``M'``.

    ``M' = 1`` is ``V_N(x(k+1))`` from the loop; the others are solved in the loop's order (so
    that the warm starts stay useful), with rates state by state.  Failed solves are ``inf``
    and recorded in ``failures``.  Returns the numerators and the solves spent.  Without rates
    the passes run in :func:`_numerators_plain`.
    """
    N = ev.problem.N
    rates = bool(getattr(ev.problem, "has_rates", False))
    K = zs.shape[0]
    nums = np.empty((K, M_max))
    nums[:, 0] = values[steps + 1]
    if M_max < 2:
        return nums, 0
    statuses: dict[int, Any] = {}
    with np.errstate(invalid="ignore"):
        if rates:
            for Mp in range(2, M_max + 1):
                v, status = _tail_values(ev.tail(N - Mp + 1), zs[:, Mp - 1], ws[:, Mp - 2])
                nums[:, Mp - 1] = v
                if status is not None:
                    statuses[Mp] = status
        else:
            _numerators_plain(ev, zs, nums, statuses)
    if not np.isfinite(nums[:, 1:]).all():  # failed solves (NaN values): inf, and recorded
        for Mp in range(2, M_max + 1):
            bad = ~np.isfinite(nums[:, Mp - 1])
            nums[bad, Mp - 1] = np.inf
            status = statuses.get(Mp)
            for i in np.flatnonzero(bad):
                why = "not finite" if status is None else status[i]
                failures.append(
                    {"step": int(steps[i]), "what": f"V_{N - Mp + 1}(z_{Mp - 1}) ({why})"}
                )
    return nums, K * (M_max - 1)


def _numerators_plain(ev, zs: np.ndarray, nums: np.ndarray, statuses: dict) -> None:
    """:func:`_numerators_7a`'s passes ``M' >= 2`` without rates, into ``nums`` (in place).

    The states of every pass, ``Zj[M' - 2] = z_{M'-1}``, and their rows ``[1; z]`` are laid
    out once (contiguous per pass).  A lean tail leaves ``V = fval + z'Y z`` to this pass
    (:meth:`~chmpc.linear.controller.ConstraintHorizonMPC._fvals_of_checked`): the quadratic
    terms of all those passes are formed in one pass at the end, the numbers of forming them
    batch by batch.  Statuses of passes with a failed solve go to ``statuses`` by ``M'``.
    """
    N = ev.problem.N
    K, M_max, n = zs.shape[0], nums.shape[1], zs.shape[2]
    Zj = np.ascontiguousarray(zs[:, 1:M_max].transpose(1, 0, 2))
    P = np.empty((M_max - 1, K, 1 + n))
    P[:, :, 0] = 1.0
    P[:, :, 1:] = Zj
    YX = np.empty((M_max - 1, K, n))
    group = _lean_group(ev, K, M_max)
    if group is not None:  # every pass lean: one solution check for all of them
        fv = np.empty((M_max - 1, K))
        for j, codes in enumerate(group.run(P, Zj, YX, fv)):
            if codes is not None:
                statuses[j + 2] = [STATUS_OF_CODE[c] for c in codes.tolist()]
        nums[:, 1:] = fv.T
        nums[:, 1:] += np.einsum("tki,tki->tk", Zj, YX).T
        return
    split = []  # the passes whose values wait for z'Y z
    for Mp in range(2, M_max + 1):
        tail, j = ev.tail(N - Mp + 1), Mp - 2
        out = None
        if isinstance(tail, ConstraintHorizonMPC):
            out = tail._fvals_of_checked(Zj[j], P[j], YX[j])
        if out is not None:
            codes, nums[:, Mp - 1] = out
            split.append(j)
            status = None if codes is None else [STATUS_OF_CODE[c] for c in codes.tolist()]
        else:
            nums[:, Mp - 1], status = _tail_values(tail, Zj[j], None, P[j])
        if status is not None:
            statuses[Mp] = status
    if len(split) == M_max - 1:  # every pass: one pass over all of them
        nums[:, 1:] += np.einsum("tki,tki->tk", Zj, YX).T
    else:
        for j in split:
            nums[:, j + 1] += np.einsum("ki,ki->k", Zj[j], YX[j])


def _lean_group(ev, K: int, M_max: int) -> LeanGroup | None:
    """The passes' tails ``N - 1 .. N - M_max + 1`` as one group (:meth:`~ValueFunctionEvaluator.lean_group`)."""
    if M_max < 2:
        return None
    N = ev.problem.N
    return ev.lean_group(tuple(N - Mp + 1 for Mp in range(2, M_max + 1)), K)


def evaluate_proof_set(
    ev: ValueFunctionEvaluator,
    closed_loop,
    M_max: int,
    ratios: RatioEvaluator,
) -> ProofSetData:
    """Evaluate every inequality of the proof set along ``closed_loop`` for ``M' <= M_max``.

    The predictions from ``x(1) .. x(T)`` are solved in one pass of the ``(N-1)``-step tail
    controller (``plan_many``), and the numerators of (7a) in one pass per ``M'``
    (``solve_many``), each in the loop's order so that the warm starts stay useful; the
    ratios of every entry, all steps and horizons, are formed in one pass
    (:meth:`~chmpc.certificates.beta.RatioEvaluator.ratio_codes`).

    Parameters
    ----------
    ev : ValueFunctionEvaluator
        Of the controller that ran the loop.
    closed_loop : ClosedLoopResult
    M_max : int
        The largest admissible ``M'`` (>= 1), see :mod:`chmpc.certificates.horizons`.
    ratios : RatioEvaluator

    Returns
    -------
    ProofSetData
    """
    prob = ev.problem
    N, n_x = prob.N, prob.n_x
    T = closed_loop.T
    X = np.asarray(closed_loop.states, dtype=float)
    U = np.asarray(closed_loop.inputs, dtype=float)
    rates = bool(getattr(prob, "has_rates", False))
    failures: list[dict] = []
    # V_N(x(T)): the last successor's value (7a with M' = 1 at the last step, a posteriori)
    V_N_final = _final_value(ev, X, U, T, rates, failures)
    values = np.empty(T + 1)  # V_N(x(0)) .. V_N(x(T))
    values[:T], values[T] = np.asarray(closed_loop.values, dtype=float)[:T], V_N_final
    plans = _predictions(ev, X, U, T, rates)  # the (N-1)-step predictions from x(1) .. x(T)
    solves = (1 + T) if T else 0
    ok, K = _optimal_plans(plans, T)
    for k in np.flatnonzero(~ok).tolist() if K < T else ():
        failures.append({"step": k, "what": f"V_{N - 1}(x({k + 1})) ({plans.status[k]})"})
    Z = np.full((T, M_max, n_x), np.nan) if K < T else None
    ent = _Entries(T, K, N, M_max, n_x)
    ent.put_loop(X[:T], values[:T], np.asarray(closed_loop.stage_costs, dtype=float)[:T])
    if K:
        # z_0 .. z_{N-1}, w_0 .. w_{N-2} (copies where some plan failed, else views of this
        # pass's own arrays)
        zs, ws = (
            (plans.states[:, :N], plans.inputs)
            if K == T
            else (plans.states[ok, :N], plans.inputs[ok])
        )
        # with rates, w_{j-1} of each predicted state (w_{-1} = u(k), the input before z_0)
        wprev = np.concatenate([U[:T][ok][:, None, :], ws[:, :-1]], axis=1) if rates else None
        stage, tail = _prediction_costs(stage_cost_of(prob), zs, ws, wprev)
        if Z is None:  # every prediction solved (zs is this pass's own copy)
            Z = zs[:, :M_max]
        else:
            Z[ok] = zs[:, :M_max]
        steps = np.arange(T) if K == T else np.flatnonzero(ok)
        nums, n_solves = _numerators_7a(ev, zs, ws, values, steps, M_max, failures)
        solves += n_solves
        ent.put_predictions(zs, stage, tail, nums)
    if Z is None:  # T = 0
        Z = np.full((T, M_max, n_x), np.nan)
    v, h = ratios.ratio_codes(*ent.arrays())
    return ProofSetData(
        T, M_max, *_unpacked(v, h, ok, T, K, M_max), Z, float(V_N_final), solves, failures
    )


def _optimal_plans(plans, T: int) -> tuple[np.ndarray, int]:
    """Which plans are optimal (a boolean per step) and how many (``status`` ``None``: all)."""
    if not T:
        return np.zeros(0, bool), 0
    if plans.status is None:
        return np.ones(T, bool), T
    ok = np.array([s is _OPTIMAL for s in plans.status], dtype=bool)
    return ok, int(np.count_nonzero(ok))


def _final_value(ev, X: np.ndarray, U: np.ndarray, T: int, rates: bool, failures: list) -> float:
    """``V_N(x(T))`` (with rates at ``(x(T), u(T-1))``); ``inf`` and a failure where it fails."""
    if not T:
        return np.inf
    sol = ev.tail(ev.problem.N).solve(X[T], **({"u_prev": U[T - 1]} if rates else {}))
    if sol.ok:
        return float(sol.value)
    failures.append({"step": T, "what": f"V_N(x({T})) ({sol.status})"})
    return np.inf


def _predictions(ev, X: np.ndarray, U: np.ndarray, T: int, rates: bool):
    """The ``(N-1)``-step plans from ``x(1) .. x(T)`` (with rates from ``(x(k+1), u(k))``)."""
    if not T:
        return None
    N, tail = ev.problem.N, ev.tail(ev.problem.N - 1)
    if rates and not isinstance(tail, ConstraintHorizonMPC):
        return _plans_from(tail, X[1 : T + 1], U[:T], N, ev.problem.n_x, ev.problem.n_u)
    if rates:  # one u(-1) per state: u(k) before x(k+1)
        return tail.plan_many(X[1 : T + 1], u_prev=U[:T])
    if isinstance(tail, ConstraintHorizonMPC) and (out := tail._plans_of_checked(X[1 : T + 1])):
        codes, value, inputs, states = out  # status None: every plan optimal
        status = None if codes is None else tuple(STATUS_OF_CODE[c] for c in codes.tolist())
        return _Batch(status, value, inputs, states)
    return tail.plan_many(X[1 : T + 1])


def _prediction_costs(cost, zs, ws, wprev) -> tuple[np.ndarray, np.ndarray]:
    """Stage costs ``l(z_j, w_j)`` (K, N-1) and ``V_{N-1-j}(z_j)`` (K, N) along the plans."""
    N = zs.shape[1]
    stage = _stage_costs(cost, zs[:, : N - 1], ws, wprev)
    tail = np.cumsum(stage[:, ::-1], axis=1)[:, ::-1] + _terminal_costs(cost, zs[:, N - 1])[:, None]
    return stage, tail


@lru_cache(maxsize=256)
def _layout(T: int, K: int, N: int, M_max: int) -> tuple[np.ndarray, np.ndarray]:
    """``(is_7a, n)`` of the entries in :class:`_Entries`' order (read-only, kept per shape)."""
    J = M_max - 1
    ns = np.concatenate(
        [np.full(T, N), np.tile(N - 1 - np.arange(J), K), np.tile(N - np.arange(1, M_max + 1), K)]
    )
    is_7a = np.zeros(ns.size, dtype=bool)
    is_7a[T + K * J :] = True
    for a in (ns, is_7a):
        a.setflags(write=False)
    return is_7a, ns


class _Entries:
    """Every entry of the proof set, written in place in the order of one ratio pass.

    (7b) with ``n = N`` at ``x(k)`` (``T``); (7b) with ``n = N-1-j`` at ``z_j``, ``j < M_max - 1``
    (``K (M_max - 1)``, step by step); (7a) with ``Ñ' = N - M'`` at ``z_{M'-1}`` (``K M_max``).
    Without predictions (``K = 0``) only the first.
    """

    def __init__(self, T: int, K: int, N: int, M_max: int, n_x: int):
        self.T, self.K, self.M, self.J = T, K, M_max, M_max - 1
        self.layout = (T, K, N, M_max) if K else (T, 0, N, M_max)
        S = T + K * (2 * M_max - 1)
        self.X, self.num, self.den = np.empty((S, n_x)), np.empty(S), np.empty(S)

    def put_loop(self, X, values, stage) -> None:
        T = self.T
        self.X[:T], self.num[:T], self.den[:T] = X, values, stage

    def put_predictions(self, zs, stage, tail, nums) -> None:
        T, K, J, M = self.T, self.K, self.J, self.M
        b, a = slice(T, T + K * J), slice(T + K * J, T + K * (J + M))
        n_x = self.X.shape[1]
        self.X[b].reshape(K, J, n_x)[:] = zs[:, :J]
        self.X[a].reshape(K, M, n_x)[:] = zs[:, :M]
        self.num[b].reshape(K, J)[:], self.den[b].reshape(K, J)[:] = tail[:, :J], stage[:, :J]
        self.num[a].reshape(K, M)[:], self.den[a].reshape(K, M)[:] = nums, tail[:, :M]

    def arrays(self) -> tuple:
        """The arguments of :meth:`RatioEvaluator.ratio_codes`."""
        return (*_layout(*self.layout), self.X, self.num, self.den)


def _unpacked(v, h, ok, T: int, K: int, M_max: int) -> tuple:
    """``loop_7b, pred_7b, pred_7a, how_loop, how_7b, how_7a`` from one pass's values and codes.

    Steps whose prediction failed get ``inf`` and :data:`FAILED` in the prediction's entries.
    """
    J = M_max - 1
    i, j = T, T + K * J
    if K == T:  # every prediction solved: the rows as they come
        return (
            v[:T], v[i:j].reshape(T, J), v[j:].reshape(T, M_max),
            h[:T], h[i:j].reshape(T, J), h[j:].reshape(T, M_max),
        )  # fmt: skip
    pred_7b, pred_7a = np.full((T, J), np.inf), np.full((T, M_max), np.inf)
    how_7b = np.full(pred_7b.shape, FAILED, dtype=np.int8)
    how_7a = np.full(pred_7a.shape, FAILED, dtype=np.int8)
    if K:
        pred_7b[ok], how_7b[ok] = v[i:j].reshape(K, J), h[i:j].reshape(K, J)
        pred_7a[ok], how_7a[ok] = v[j:].reshape(K, M_max), h[j:].reshape(K, M_max)
    return v[:T], pred_7b, pred_7a, h[:T], how_7b, how_7a

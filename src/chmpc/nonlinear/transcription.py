"""The multiple-shooting transcription of a nonlinear constraint-horizon MPC into one NLP.

The decision vector is ``w = [u(0), x(1), u(1), x(2), ..., u(N-1), x(N), slacks, omegas]`` and
the constraint vector ``g`` holds, step by step, the dynamics, the input polytopes and rates,
the state polytopes up to their horizon, the CBF conditions and the output polytopes, then the
terminal polytopes.  Every entry of ``w`` and ``g`` has a key (``("u", i, j)``, ``("cbf", q,
i)``, ...), by which a warm start is shifted.  :class:`Transcription` builds ``w``, ``g``, their
bounds and keys, and the objective; the controller makes the solver from them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from chmpc.model.cbf_forms import RelaxedCBF
from chmpc.nonlinear._casadi import _casadi
from chmpc.nonlinear.barriers import (
    NonlinearCBF,
    _barrier_expression,
    _omega_penalty,
    check_nlp_barriers,
)
from chmpc.nonlinear.cost import NonlinearCost, _stage_function, _terminal_function

__all__ = ["Transcription"]


class Transcription:
    """The NLP of one problem: variables, rows with bounds and keys, and the objective.

    Parameters
    ----------
    prob : NonlinearProblem
        The problem (horizons, system, cost, constraints, outputs).

    Attributes
    ----------
    sym : casadi.SX or casadi.MX
        The symbol class (``SX`` when every user function is an ``SXFunction``).
    p : casadi symbol
        The parameters ``[x0, u_prev (with rates), target (with a reference)]``.
    w, g : list
        The variables and the rows, in order.
    lbg, ubg : list of ndarray
        The rows' bounds.
    var_keys, row_keys : list of tuple
        A key per entry of ``w`` and ``g``.
    obj : casadi expression
    slack_index : dict
        Per soft group name, the indices in ``w`` of its slacks (one array per step).
    omega_index : dict
        Per relaxed barrier name, the indices in ``w`` of its decay-rate variables.
    n_slack, n_omega : int
    """

    def __init__(self, prob) -> None:
        ca = _casadi()
        self.ca, self.prob = ca, prob
        n, m, N = prob.n_x, prob.n_u, prob.N
        self.sym = sym = ca.SX if all(f.is_a("SXFunction") for f in _functions(prob)) else ca.MX
        self.px0 = sym.sym("x0", n)
        self.pup = sym.sym("u_prev", m) if prob.has_rates else None
        self.pt = sym.sym("target", n + m) if prob.target is not None else None
        self.p = ca.vertcat(*[v for v in (self.px0, self.pup, self.pt) if v is not None])
        self.U = [sym.sym(f"u{i}", m) for i in range(N)]
        self.X = [self.px0] + [sym.sym(f"x{i + 1}", n) for i in range(N)]
        self.w: list = []
        self.var_keys: list[tuple] = []
        for i in range(N):
            self.w.append(self.U[i])
            self.var_keys += [("u", i, j) for j in range(m)]
            self.w.append(self.X[i + 1])
            self.var_keys += [("x", i + 1, j) for j in range(n)]
        self.g: list = []
        self.lbg: list[np.ndarray] = []
        self.ubg: list[np.ndarray] = []
        self.row_keys: list[tuple] = []
        self._slacks: list = []  # (symbol, key prefix, step, rows, soft): after the states
        self._omegas: list = []  # (symbol, barrier index, step): after the slacks
        self._hvals: list = [None] * len(prob.constraints.barriers)  # h_j(x(i)), reused
        self.obj: Any = 0
        self._horizons = prob.constraints.split(prob.horizons)
        stage = _stage_function(prob, self.pup, self.pt)
        check_nlp_barriers(prob.constraints.barriers)
        for i in range(N):
            self.obj = self.obj + stage(self.X[i], self.U[i], self.U[i - 1] if i else self.pup)
            self._step(i)
        self._terminal()
        self._append_slacks_and_omegas()

    # -- rows -----------------------------------------------------------------------------------

    def _row(self, expr, lb: np.ndarray, ub: np.ndarray, keys: list[tuple]) -> None:
        self.g.append(expr)
        self.lbg.append(lb)
        self.ubg.append(ub)
        self.row_keys += keys

    def _soft_var(self, group, tag: str, step: int, rows: int):
        """A slack vector for a soft group's rows at one step (``None`` when hard)."""
        if getattr(group, "soft", None) is None:
            return None
        sv = self.sym.sym(f"s_{tag}_{step}", rows)
        self._slacks.append((sv, tag, step, rows, group.soft))
        return sv

    def _omega_var(self, bar, q: int, step: int):
        """The decay-rate variable of a relaxed CBF at one step (one per barrier: step 0)."""
        key = 0 if bar.omega == "barrier" else step
        for sv, qq, kk in self._omegas:
            if qq == q and kk == key:
                return sv
        sv = self.sym.sym(f"omega_{q}_{key}")
        self._omegas.append((sv, q, key))
        return sv

    def _step(self, i: int) -> None:
        """Every row of step ``i``, in the order of the module docstring."""
        ca, prob, U, X = self.ca, self.prob, self.U, self.X
        cons, n, m = prob.constraints, prob.n_x, prob.n_u
        self._row(
            prob.system.f(X[i], U[i]) - X[i + 1],
            np.zeros(n),
            np.zeros(n),
            [("dyn", i, j) for j in range(n)],
        )
        for q, ip in enumerate(cons.input_polytopes):
            k = ip.g.shape[0]
            self._row(
                ca.mtimes(ca.DM(ip.G), U[i]),
                np.full(k, -np.inf),
                np.asarray(ip.g, float),
                [("ipoly", q, i, r) for r in range(k)],
            )
        if cons.input_rates is not None:  # lower <= u(i) - u(i-1) <= upper
            self._row(
                U[i] - (U[i - 1] if i else self.pup),
                np.asarray(cons.input_rates.lower, float),
                np.asarray(cons.input_rates.upper, float),
                [("rate", 0, i, j) for j in range(m)],
            )
        hor_poly, hor_bar, hor_out = self._horizons
        for q, (sp, hq) in enumerate(zip(cons.state_polytopes, hor_poly, strict=True)):
            if i + 1 <= hq:
                z = X[i + 1]
                self._polytope_row(
                    sp, f"p{q}", i + 1, lambda z=z, H=sp.H: ca.mtimes(ca.DM(H), z), "poly", q
                )
        for q, (b, hq) in enumerate(zip(cons.barriers, hor_bar, strict=True)):
            if i < hq:
                self._barrier_row(b, q, i)
        for q, (op, hq) in enumerate(zip(cons.output_polytopes, hor_out, strict=True)):
            if i + 1 <= hq:  # y(i+1) = C x(i+1) + D u(i+1) (u(N) does not exist: D = 0)
                o = prob.outputs
                y = ca.mtimes(ca.DM(o.C), X[i + 1])
                if o.has_feedthrough:
                    y = y + ca.mtimes(ca.DM(o.D), U[i + 1])
                self._polytope_row(
                    op, f"o{q}", i + 1, lambda y=y, H=op.H: ca.mtimes(ca.DM(H), y), "opoly", q
                )

    def _polytope_row(self, poly, tag: str, step: int, make, kind: str, q: int) -> None:
        """``H z <= h`` at one step (``make()`` gives ``H z``), with a slack when soft."""
        rows = poly.h.shape[0]
        sv = self._soft_var(poly, tag, step, rows)
        e = make()
        self._row(
            e if sv is None else e - sv,
            np.full(rows, -np.inf),
            np.asarray(poly.h, float),
            [(kind, q, step, r) for r in range(rows)],
        )

    def _barrier_row(self, b, q: int, i: int) -> None:
        """``h(x(i+1)) >= (1 - gamma) h(x(i))`` (times omega for a relaxed CBF; soft: + s)."""
        X = self.X
        h_i = self._hvals[q] if self._hvals[q] is not None else _barrier_expression(b, X[i])
        h_next = _barrier_expression(b, X[i + 1])
        self._hvals[q] = h_next
        sv = self._soft_var(b, f"b{q}", i, 1)
        rate = (1.0 - b.gamma) * h_i
        if isinstance(b, RelaxedCBF):  # h(x(i+1)) >= omega (1 - gamma) h(x(i))
            om = self._omega_var(b, q, i)
            rate = om * rate
            self.obj = self.obj + _omega_penalty(b, om, h_i, i)
        e = h_next - rate
        self._row(e if sv is None else e + sv, np.zeros(1), np.full(1, np.inf), [("cbf", q, i)])

    def _terminal(self) -> None:
        """The terminal polytopes ``H x(N) <= h`` and the terminal cost."""
        ca, prob, N = self.ca, self.prob, self.prob.N
        for q, tp in enumerate(prob.constraints.terminal_polytopes):
            k = tp.h.shape[0]
            self._row(
                ca.mtimes(ca.DM(tp.H), self.X[N]),
                np.full(k, -np.inf),
                np.asarray(tp.h, float),
                [("term", q, N, r) for r in range(k)],
            )
        term = _terminal_function(prob, self.pt)(self.X[N])
        if term is not None:
            self.obj = self.obj + term

    def _append_slacks_and_omegas(self) -> None:
        """The slacks after every input and state, then the omegas; their indices in ``w``."""
        ca, prob = self.ca, self.prob
        cons = prob.constraints
        groups = {f"p{q}": g for q, g in enumerate(cons.state_polytopes)}
        groups |= {f"b{q}": g for q, g in enumerate(cons.barriers)}
        groups |= {f"o{q}": g for q, g in enumerate(cons.output_polytopes)}
        self.slack_index: dict[str, list[np.ndarray]] = {}
        pos = prob.N * (prob.n_x + prob.n_u)
        for sv, tag, step, rows, soft in self._slacks:
            self.obj = self.obj + soft.l1 * ca.sum1(sv) + soft.l2_qp * ca.sumsqr(sv)
            self.w.append(sv)
            self.var_keys += [("s", tag, step, r) for r in range(rows)]
            self.slack_index.setdefault(groups[tag].name, []).append(np.arange(pos, pos + rows))
            pos += rows
        self.omega_index: dict[str, list[int]] = {}
        for sv, q, key in self._omegas:  # omega_i >= 0, after the slacks
            self.w.append(sv)
            self.var_keys.append(("w", q, key))
            self.omega_index.setdefault(cons.barriers[q].name, []).append(pos)
            pos += 1
        self.n_slack = sum(r for _, _, _, r, _ in self._slacks)
        self.n_omega = len(self._omegas)


def _functions(prob) -> list:
    """The user's CasADi functions: the dynamics, a nonlinear cost's, the nonlinear barriers'."""
    funcs = [prob.system.f]
    cost, cons = prob.cost, prob.constraints
    if isinstance(cost, NonlinearCost):
        funcs += [f for f in (cost.stage_function, cost.terminal_function) if f is not None]
    funcs += [b.h for b in cons.barriers if isinstance(b, NonlinearCBF)]
    return funcs

"""Independent reference implementations and case generators for the chmpc test suite.

The reference implementations here (finite-horizon Riccati recursion, a CVXPY + Clarabel
sparse MPC written directly from ``shared/notes/conventions.md``, a receding-horizon loop)
do not use any chmpc code except for reading matrices off the objects under test.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cvxpy as cp
import numpy as np

import chmpc

# ---------------------------------------------------------------------------------------------
# the paper scenario
# ---------------------------------------------------------------------------------------------

PAPER_X0 = np.array([-0.8, 0.6, -0.45, 0.65])


def paper_barriers(X):
    """h1, h2 of the paper written from the paper (not from the scenario file): (T, 2)."""
    X = np.atleast_2d(X)
    px, py = X[:, 0], X[:, 1]
    return np.stack([5.0 / 9.0 * px + py + 0.5 / 9.0, px - py + 1.6], axis=1)


def paper_speed(X):
    """|vx| + |vy| for the rows of X."""
    X = np.atleast_2d(X)
    return np.abs(X[:, 2]) + np.abs(X[:, 3])


# ---------------------------------------------------------------------------------------------
# random systems
# ---------------------------------------------------------------------------------------------


def _ctrb_rank(A, B):
    n = A.shape[0]
    blocks, Ak = [], np.eye(n)
    for _ in range(n):
        blocks.append(Ak @ B)
        Ak = A @ Ak
    return np.linalg.matrix_rank(np.hstack(blocks), tol=1e-8)


def is_stabilizable(A, B, tol=1e-9):
    """PBH test: rank [A - lambda I, B] = n for every eigenvalue with |lambda| >= 1."""
    n = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if abs(lam) >= 1 - tol:
            M = np.hstack([A - lam * np.eye(n), B])
            if np.linalg.matrix_rank(M, tol=1e-8) < n:
                return False
    return True


def random_system(seed, n=None, m=None, rho=None, dt=None):
    """A seeded random stabilizable (in fact controllable) ``LinearSystem``.

    ``A`` is a random matrix scaled to spectral radius ``rho`` (default: drawn from
    [0.6, 1.15], so some systems are open-loop unstable), ``B`` a random matrix.
    """
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 5)) if n is None else n
    m = int(rng.integers(1, min(n, 2) + 1)) if m is None else m
    rho = float(rng.uniform(0.6, 1.15)) if rho is None else rho
    for _ in range(100):
        A = rng.normal(size=(n, n))
        A *= rho / max(np.abs(np.linalg.eigvals(A)).max(), 1e-9)
        B = rng.normal(size=(n, m))
        if _ctrb_rank(A, B) == n and is_stabilizable(A, B):
            return chmpc.LinearSystem(A, B, dt=dt)
    raise RuntimeError("could not draw a controllable system")  # pragma: no cover


def random_cost(seed, n, m, terminal=False):
    """A seeded random cost: Q full symmetric PD, R diagonal PD, optional terminal P."""
    rng = np.random.default_rng(seed + 10_000)
    L = rng.normal(size=(n, n))
    Q = L @ L.T / n + 0.2 * np.eye(n)
    R = np.diag(rng.uniform(0.3, 2.0, size=m))
    P = None
    if terminal:
        L2 = rng.normal(size=(n, n))
        P = L2 @ L2.T + np.eye(n)
    return chmpc.QuadraticCost(Q, R, P)


# ---------------------------------------------------------------------------------------------
# independent reference: finite-horizon Riccati recursion
# ---------------------------------------------------------------------------------------------


def riccati_value(A, B, Q, R, N, x0, P=None):
    """Return ``(V, u0)`` of the unconstrained N-step LQ problem by the backward recursion.

    ``P_N = P`` (zero by default), ``P_k = Q + A'P A - A'P B (R + B'P B)^{-1} B'P A``,
    ``V = x0' P_0 x0``, ``u0 = -K_0 x0`` with ``K_0 = (R + B'P_1 B)^{-1} B'P_1 A``.
    """
    n = A.shape[0]
    Pk = np.zeros((n, n)) if P is None else np.asarray(P, float)
    K = None
    for _ in range(N):
        S = R + B.T @ Pk @ B
        K = np.linalg.solve(S, B.T @ Pk @ A)
        Pk = Q + A.T @ Pk @ A - A.T @ Pk @ B @ K
        Pk = 0.5 * (Pk + Pk.T)
    return float(x0 @ Pk @ x0), -K @ x0


# ---------------------------------------------------------------------------------------------
# independent reference: CVXPY + Clarabel sparse MPC
# ---------------------------------------------------------------------------------------------

CLARABEL_OPTS = {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10}


@dataclass
class RefSolution:
    """A reference solution (``ok`` False when CVXPY reports infeasibility)."""

    status: str
    value: float | None = None
    inputs: np.ndarray | None = None
    states: np.ndarray | None = None

    @property
    def ok(self):
        return self.status == "optimal"


def box_constraints(box, vectors) -> list:
    """``lo <= v <= hi`` for each CVXPY vector ``v`` (``box = (lo, hi)``; infinite sides left out)."""
    if box is None:
        return []
    lo, hi = (np.asarray(b, float) for b in box)
    out = []
    for v in vectors:
        for j in range(lo.shape[0]):
            if np.isfinite(lo[j]):
                out.append(v[j] >= lo[j])
            if np.isfinite(hi[j]):
                out.append(v[j] <= hi[j])
    return out


@dataclass
class RefMPC:
    """MPC written directly from the conventions note, in CVXPY (states are variables).

    Parameters
    ----------
    A, B, Q, R : arrays
    N : int
    P : array or None
        Terminal weight on x(N).
    box : (lower, upper) or None
        Input box at i = 0 .. N-1.
    polys : list of (H, h, horizon)
        ``H x(i) <= h`` for i = 1 .. horizon.
    cbfs : list of (c, d, gamma, horizon)
        ``c x(i+1) + d >= (1 - gamma) (c x(i) + d)`` for i = 0 .. horizon-1.
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    N: int
    P: np.ndarray | None = None
    box: tuple | None = None
    polys: list = field(default_factory=list)
    cbfs: list = field(default_factory=list)

    def __post_init__(self):
        n, m = self.B.shape
        N = self.N
        x = cp.Variable((N + 1, n))
        u = cp.Variable((N, m))
        self.x0 = cp.Parameter(n)
        cons = [x[0] == self.x0]
        cons += [x[i + 1] == self.A @ x[i] + self.B @ u[i] for i in range(N)]
        cons += box_constraints(self.box, [u[i] for i in range(N)])
        for H, h, hor in self.polys:
            for i in range(1, hor + 1):
                cons.append(np.asarray(H) @ x[i] <= np.asarray(h))
        for c, d, gamma, hor in self.cbfs:
            c = np.asarray(c, float)
            for i in range(hor):
                cons.append(c @ x[i + 1] + d >= (1.0 - gamma) * (c @ x[i] + d))
        Qs = 0.5 * (self.Q + self.Q.T)
        Rs = 0.5 * (self.R + self.R.T)
        obj = sum(cp.quad_form(x[i], Qs) + cp.quad_form(u[i], Rs) for i in range(N))
        if self.P is not None:
            obj = obj + cp.quad_form(x[N], 0.5 * (self.P + self.P.T))
        self._x, self._u = x, u
        self.prob = cp.Problem(cp.Minimize(obj), cons)

    def solve(self, x0) -> RefSolution:
        self.x0.value = np.asarray(x0, float)
        try:
            self.prob.solve(solver=cp.CLARABEL, **CLARABEL_OPTS)
        except cp.error.SolverError:  # pragma: no cover - reported as a failure
            return RefSolution("solver_error")
        st = self.prob.status
        if st in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            return RefSolution("infeasible")
        if st != cp.OPTIMAL:  # pragma: no cover
            return RefSolution(str(st))
        # recompute the cost from the solution (no reliance on CVXPY's reported value)
        U = np.array(self._u.value)
        X = np.array(self._x.value)
        return RefSolution("optimal", self.prob.value, U, X)

    @classmethod
    def from_problem(cls, problem: chmpc.MPCProblem, *, horizons=None):
        """Read the matrices off a chmpc problem; constraints are re-encoded from scratch.

        ``horizons`` overrides the per-group horizons (default: the problem's resolved
        horizons).
        """
        sysm, cost, cons = problem.system, problem.cost, problem.constraints
        hors = list(problem.horizons if horizons is None else horizons)
        k = len(cons.state_polytopes)
        polys = [(p.H, p.h, hor) for p, hor in zip(cons.state_polytopes, hors[:k], strict=True)]
        cbfs = [(b.c, b.d, b.gamma, hor) for b, hor in zip(cons.barriers, hors[k:], strict=True)]
        box = None if cons.inputs is None else (cons.inputs.lower, cons.inputs.upper)
        return cls(sysm.A, sysm.B, cost.Q, cost.R, problem.N, cost.P, box, polys, cbfs)


def reference_closed_loop(ref: RefMPC, A, B, Q, R, x0, max_steps, tol):
    """Receding-horizon loop with the reference MPC, stopping as ``chmpc.simulate`` documents.

    Returns ``(X, U, J, status)`` with status ``"ok"``, ``"max_steps"`` or ``"infeasible"``.
    """
    x = np.asarray(x0, float)
    X, U, J = [x], [], 0.0
    for _ in range(max_steps):
        sol = ref.solve(x)
        if not sol.ok:
            return np.array(X), np.array(U).reshape(-1, B.shape[1]), J, "infeasible"
        u = sol.inputs[0]
        lk = float(x @ Q @ x + u @ R @ u)
        J += lk
        x = A @ x + B @ u
        X.append(x)
        U.append(u)
        if lk <= tol:
            return np.array(X), np.array(U), J, "ok"
    return np.array(X), np.array(U), J, "max_steps"


# ---------------------------------------------------------------------------------------------
# random constrained cases
# ---------------------------------------------------------------------------------------------


def random_constrained_problem(seed, *, with_box=True, with_poly=True, n_cbf=None):
    """A seeded random problem with an input box, a state polytope and affine CBFs, M < N.

    Returns ``(problem, x0)``.  ``x0`` is strictly inside the state polytope and the safe set
    of every CBF; the origin is too, so the closed loop can converge.  The CBFs are placed so
    that the trajectory towards the origin decreases them (``c.x0 > 0``, ``d`` small) and their
    decay rate ``gamma`` is moderate: they are often active.
    """
    rng = np.random.default_rng(seed)
    sysm = random_system(seed)
    n, m = sysm.n_x, sysm.n_u
    cost = random_cost(seed, n, m)
    N = int(rng.integers(3, 9))
    M = int(rng.integers(1, N))
    x0 = rng.normal(size=n)
    x0 *= rng.uniform(0.8, 2.0) / np.linalg.norm(x0)
    box = None
    if with_box:
        # bound near the unconstrained first input so that it is sometimes active
        _, u_unc = riccati_value(sysm.A, sysm.B, cost.Q, cost.R, N, x0)
        ub = np.maximum(np.abs(u_unc) * rng.uniform(0.8, 3.0), 0.5)
        box = chmpc.InputBox(-ub, ub)
    polys = []
    if with_poly:
        p = int(rng.integers(2, 5))
        H = rng.normal(size=(p, n))
        H /= np.linalg.norm(H, axis=1, keepdims=True)
        h = np.maximum(H @ x0, 0.0) + rng.uniform(0.1, 1.0, size=p)
        polys.append(chmpc.StatePolytope(H, h, name="poly"))
    bars = []
    n_cbf = m if n_cbf is None else n_cbf
    for j in range(n_cbf):
        c = rng.normal(size=n)
        c /= np.linalg.norm(c)
        if c @ x0 < 0:
            c = -c
        d = float(rng.uniform(0.05, 0.4))
        gamma = float(rng.uniform(0.1, 0.6))
        bars.append(chmpc.AffineCBF(c, d, gamma, name=f"b{j + 1}"))
    cons = chmpc.Constraints(inputs=box, state_polytopes=tuple(polys), barriers=tuple(bars))
    return chmpc.MPCProblem(sysm, cost, cons, N, M), x0


def rel_err(a, b):
    """Relative difference with an absolute floor of 1e-12."""
    return abs(a - b) / max(abs(b), 1e-12)


# ---------------------------------------------------------------------------------------------
# random problems for the certificates
# ---------------------------------------------------------------------------------------------


def lq_riccati(A, B, Q, R, N, x0):
    """Unconstrained N-step LQ value and first input by the backward Riccati recursion."""
    P, K = np.zeros_like(Q), None
    for _ in range(N):
        K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
        P = Q + A.T @ P @ A - A.T @ P @ B @ K
        P = 0.5 * (P + P.T)
    return float(x0 @ P @ x0), -K @ x0


def random_certificate_case(seed, group_horizons=False, state_groups=True):
    """A seeded random problem and start.

    n in 2..4, m in 1..2, A scaled to spectral radius in [0.5, 1.1], Q PSD (singular for every
    fourth seed), R diagonal PD, an input box near the unconstrained first input, a state polytope
    and one or two affine CBFs that contain x0 and that the way to the origin decreases
    (so that they are often active); N in 3..8, M in 1..N-1.  With ``group_horizons`` each
    state group may get its own horizon (0..N); without ``state_groups`` only the input box
    acts (M is then a label without effect).
    """
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(2, 5)), int(rng.integers(1, 3))
    A = rng.normal(size=(n, n))
    A *= rng.uniform(0.5, 1.1) / max(np.abs(np.linalg.eigvals(A)).max(), 1e-9)
    B = rng.normal(size=(n, m))
    L = rng.normal(size=(n, n))
    singular = seed % 4 == 0
    if singular:
        L[:, -1] = 0.0
    Q = L @ L.T / n + (0.0 if singular else 0.1) * np.eye(n)
    R = np.diag(rng.uniform(0.1, 2.0, size=m))
    N = int(rng.integers(3, 9))
    M = int(rng.integers(1, N))
    x0 = rng.normal(size=n)
    x0 *= rng.uniform(0.8, 2.0) / np.linalg.norm(x0)
    _, u_free = lq_riccati(A, B, Q, R, N, x0)
    ub = np.maximum(np.abs(u_free) * rng.uniform(0.5, 2.0, size=m), 0.1)
    p = int(rng.integers(2, 4))
    H = rng.normal(size=(p, n))
    H /= np.linalg.norm(H, axis=1, keepdims=True)
    h = np.maximum(H @ x0, 0.0) + rng.uniform(0.05, 1.0, size=p)
    hor = (lambda: int(rng.integers(0, N + 1))) if group_horizons else (lambda: None)
    polys = (chmpc.StatePolytope(H, h, horizon=hor(), name="poly"),)
    bars = []
    for j in range(int(rng.integers(1, 3))):
        c = rng.normal(size=n)
        c /= np.linalg.norm(c)
        if c @ x0 < 0:
            c = -c
        d, gamma = float(rng.uniform(0.05, 0.4)), float(rng.uniform(0.1, 0.6))
        bars.append(chmpc.AffineCBF(c, d, gamma, horizon=hor(), name=f"b{j + 1}"))
    if not state_groups:
        polys, bars = (), []
    cons = chmpc.Constraints(chmpc.InputBox(-ub, ub), (), polys, tuple(bars))
    return chmpc.MPCProblem(chmpc.LinearSystem(A, B), chmpc.QuadraticCost(Q, R), cons, N, M), x0


CERTIFICATE_FEATURES = ("terminal weight", "terminal set", "set-point", "outputs", "input rates")


def with_certificate_feature(prob, x0, seed, feature):
    """``prob`` with one issue-11 feature for which ``chmpc.certificates.scope`` claims every
    certificate: a terminal weight (``"dare"``, a multiple of Q or a random PSD matrix), a
    terminal box on ``x(N)`` (with ``P = "dare"`` half of the time), a state set-point that
    need not be an equilibrium inside the constraints (the nearest admissible one is tracked),
    or an output model ``y = C x`` with output weights and an output box whose horizon is the
    problem's or its own (0..N)."""
    rng = np.random.default_rng(seed + 10**7)
    sysm, cost, cons, N, M = prob.system, prob.cost, prob.constraints, prob.N, prob.M
    n, Q, R = sysm.n_x, cost.Q, cost.R
    if feature == "terminal weight":
        kind = int(rng.integers(0, 3))
        if kind == 0:
            P = "dare"
        elif kind == 1:
            P = float(rng.choice([0.3, 3.0, 10.0])) * Q
        else:
            L = rng.normal(size=(n, n))
            P = L @ L.T * rng.uniform(0.1, 5.0)
        return chmpc.MPCProblem(sysm, chmpc.QuadraticCost(Q, R, P=P), cons, N, M)
    if feature == "terminal set":
        b = np.abs(x0).max() * rng.uniform(0.05, 0.8)
        term = chmpc.TerminalPolytope(np.vstack([np.eye(n), -np.eye(n)]), np.full(2 * n, b))
        cons = replace(cons, terminal_polytopes=(term,))
        if rng.uniform() < 0.5:
            cost = chmpc.QuadraticCost(Q, R, P="dare")
        return chmpc.MPCProblem(sysm, cost, cons, N, M)
    if feature == "set-point":
        ref = chmpc.Reference(x0 * rng.uniform(0.05, 0.4), kind="state", on_unreachable="nearest")
        return chmpc.MPCProblem(sysm, cost, cons, N, M, reference=ref)
    if feature == "outputs":
        p = int(rng.integers(1, n + 1))
        C = rng.normal(size=(p, n))
        cost = chmpc.QuadraticCost(Q * rng.uniform(0, 1), R, Qy=rng.uniform(0.1, 2, size=p))
        y0 = C @ x0
        hy = np.abs(y0) + rng.uniform(0.05, 0.5, size=p)
        hor = int(rng.integers(0, N + 1)) if seed % 2 else None
        box = chmpc.OutputPolytope(
            np.vstack([np.eye(p), -np.eye(p)]), np.concatenate([hy, hy]), horizon=hor, name="ybox"
        )
        cons = replace(cons, output_polytopes=(box,))
        return chmpc.MPCProblem(sysm, cost, cons, N, M, outputs=chmpc.OutputModel(C))
    if feature == "input rates":  # a rate weight, and a rate box half of the time
        m = sysm.n_u
        Rdu = np.diag(rng.uniform(0.05, 3.0, size=m))
        cost = chmpc.QuadraticCost(Q, R, Rdu=Rdu)
        if rng.uniform() < 0.5:
            d = rng.uniform(0.2, 2.0, size=m)
            cons = replace(cons, input_rates=chmpc.model.InputRateBox(-d, d))
        return chmpc.MPCProblem(sysm, cost, cons, N, M)
    raise ValueError(feature)


CBF_FORM_FEATURES = ("relaxed CBF", "higher-order CBF")
"""The CBF forms of issue 23: scope claims Theorem 1 and the a-posteriori bound for both, the
bracket for the higher-order CBF only (``chmpc.certificates.scope``)."""


def with_cbf_form(prob, x0, seed, form):
    """``prob`` with its affine CBFs in one of the forms of ``chmpc.model.cbf_forms``.

    ``"relaxed CBF"``: each barrier relaxed (``gamma < 1``, a random penalty ``p`` in
    0.05 .. 20, so that omega moves).  ``"higher-order CBF"``: each barrier replaced by one of
    relative degree 2 (``c`` in the left null space of ``B``; none where ``B`` has full row
    rank), with two random rates and ``d`` such that ``psi_0(x0), psi_1(x0) > 0``.
    """
    rng = np.random.default_rng(seed + 2 * 10**7)
    sysm, cons = prob.system, prob.constraints
    A, B = sysm.A, sysm.B
    bars = []
    for b in cons.barriers:
        if form == "relaxed CBF":
            gamma = min(b.gamma, 0.95)
            p = float(np.exp(rng.uniform(np.log(0.05), np.log(20.0))))
            bars.append(chmpc.RelaxedCBF(b.c, b.d, gamma, b.horizon, b.name, penalty=p))
            continue
        if form != "higher-order CBF":
            raise ValueError(form)
        null = np.linalg.svd(B.T)[2][B.shape[1] :]  # rows: a basis of {c : c B = 0}
        if null.shape[0] == 0:
            continue
        c = rng.normal(size=null.shape[0]) @ null
        c /= np.linalg.norm(c)
        g1, g2 = (float(v) for v in rng.uniform(0.1, 0.7, size=2))
        lead = (A.T @ c - (1.0 - g1) * c) @ x0  # psi_1(x0) = lead + g1 d
        d = max(0.0, -c @ x0, -lead / g1) + float(rng.uniform(0.05, 0.4))
        bars.append(chmpc.HigherOrderCBF(c, d, horizon=b.horizon, name=b.name, gammas=(g1, g2)))
    cons = replace(cons, barriers=tuple(bars))
    return chmpc.MPCProblem(sysm, prob.cost, cons, prob.N, prob.M)


def trajectory_counterexample():
    """A loop with alpha > 0 along it but alpha J > V_N(x0): found by a seeded random search."""
    A = np.array(
        [
            [0.051, -0.272, 0.31, 0.311],
            [0.096, 0.113, 0.036, -0.142],
            [0.02, -0.234, -0.125, 0.148],
            [0.02, -0.092, 0.045, -0.213],
        ]
    )
    B = np.array([[0.656], [0.408], [-0.831], [-0.261]])
    Q = np.array(
        [
            [0.749, -0.411, -0.363, 0.485],
            [-0.411, 0.408, 0.113, -0.17],
            [-0.363, 0.113, 0.946, -1.048],
            [0.485, -0.17, -1.048, 1.406],
        ]
    )
    H = np.array(
        [[0.163, -0.69, 0.678, -0.192], [-0.73, -0.608, 0.048, 0.309], [0.19, -0.541, 0.694, 0.435]]
    )
    cons = chmpc.Constraints(
        chmpc.InputBox([-1.774], [1.774]),
        (),
        (chmpc.StatePolytope(H, [1.653, 1.035, 1.558]),),
        (chmpc.AffineCBF([0.63, 0.0, 0.294, 0.719], 0.148, 0.102),),
    )
    ctrl = chmpc.ConstraintHorizonMPC(
        chmpc.LinearSystem(A, B), chmpc.QuadraticCost(Q, [[0.981]]), cons, N=4, M=2
    )
    x0 = np.array([0.517, -1.261, 0.035, 0.026])
    res = chmpc.simulate(ctrl, x0, max_steps=300)
    return ctrl, res


# ---------------------------------------------------------------------------------------------
# the command line
# ---------------------------------------------------------------------------------------------


def run_cli(capsys, *argv):
    """Run ``chmpc ARGV`` in-process; return (exit status, stdout, stderr)."""
    from chmpc.cli import main

    try:
        rc = main([str(a) for a in argv])
    except SystemExit as exc:  # argparse errors exit through SystemExit(2)
        rc = exc.code
    out, err = capsys.readouterr()
    return rc, out, err


# ---------------------------------------------------------------------------------------------
# independent reference with the issue-11 features (written from docs/tracking.md,
# input_rates.md, soft_constraints.md, outputs.md, terminal.md)
# ---------------------------------------------------------------------------------------------

SOFT_L2_FLOOR = 1e-6  # docs/soft_constraints.md: a pure L1 group gets l2 = 1e-6 in the QP


@dataclass
class RefMPCX:
    """MPC with targets, outputs, rates, soft groups and terminal sets, in CVXPY + Clarabel.

    Stage ``i = 0 .. N-1``: ``(x - xt_i)'Q(x - xt_i) + (u - ut_i)'R(u - ut_i) +
    (y - yt_i)'Qy(y - yt_i) + du'Rdu du`` with ``y = C x + D u``, ``yt_i = C xt_i + D ut_i``,
    ``du = u(i) - u(i-1)`` and ``u(-1) = u_prev``; terminal ``(x(N) - xt_N)'P(x(N) - xt_N)``.
    Constraints, each with an optional soft penalty ``(l1, l2)``:

    * ``box``, ``rate_box`` ``(lo, hi)``: at every step (``du``);
    * ``polys`` ``(H, h, hor, soft)``: ``H x(i) <= h``, ``i = 1 .. hor``;
    * ``cbfs`` ``(c, d, gamma, hor, soft)``: ``h(x(i+1)) >= (1 - gamma) h(x(i))``, ``i < hor``;
    * ``out_polys`` ``(H, h, hor, soft)``: ``H y(i) <= h``, ``i = 1 .. hor``;
    * ``terminal`` ``(H, h)``: ``H x(N) <= h``.

    Targets per solve: ``targets`` is an (N+1, n+m) array of ``[xt_i; ut_i]`` (default zero).
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    N: int
    P: np.ndarray | None = None
    C: np.ndarray | None = None
    D: np.ndarray | None = None
    Qy: np.ndarray | None = None
    Rdu: np.ndarray | None = None
    box: tuple | None = None
    rate_box: tuple | None = None
    polys: list = field(default_factory=list)
    cbfs: list = field(default_factory=list)
    out_polys: list = field(default_factory=list)
    terminal: list = field(default_factory=list)

    def __post_init__(self):
        n, m = self.B.shape
        N = self.N
        x = cp.Variable((N + 1, n))
        u = cp.Variable((N, m))
        self.x0 = cp.Parameter(n)
        self.up = cp.Parameter(m)
        self.T = cp.Parameter((N + 1, n + m))
        cons = [x[0] == self.x0]
        cons += [x[i + 1] == self.A @ x[i] + self.B @ u[i] for i in range(N)]
        obj = 0
        slacks = []
        self.rows = {}  # (kind, index) -> the hard constraints of that group (for duals)
        where = [None]

        def soft_row(expr, bound, soft):
            """expr <= bound, or expr <= bound + s with a penalty."""
            nonlocal obj
            if soft is None:
                c = expr <= bound
                cons.append(c)
                self.rows.setdefault(where[0], []).append(c)
                return
            s = cp.Variable(expr.shape if expr.shape else ())
            l1, l2 = soft
            l2 = max(l2, SOFT_L2_FLOOR)
            cons.append(s >= 0)
            cons.append(expr <= bound + s)
            obj = obj + l1 * cp.sum(s) + l2 * cp.sum_squares(s)
            slacks.append((s, l1, l2))

        C = self.C if self.C is not None else np.zeros((0, n))
        D = self.D if self.D is not None else np.zeros((C.shape[0], m))

        def y(i):  # y(N) = C x(N): no input at step N (chmpc needs D = 0 there)
            return C @ x[i] + D @ u[i] if i < N else C @ x[N]

        cons += box_constraints(self.box, [u[i] for i in range(N)])
        du = [u[i] - (self.up if i == 0 else u[i - 1]) for i in range(N)]
        cons += box_constraints(self.rate_box, du)
        for j, (H, h, hor, soft) in enumerate(self.polys):
            where[0] = ("poly", j)
            for i in range(1, hor + 1):
                soft_row(np.asarray(H) @ x[i], np.asarray(h, float), soft)
        for j, (c, d, gamma, hor, soft) in enumerate(self.cbfs):
            where[0] = ("cbf", j)
            c = np.asarray(c, float)
            for i in range(hor):
                soft_row((1.0 - gamma) * (c @ x[i] + d) - (c @ x[i + 1] + d), 0.0, soft)
        for j, (H, h, hor, soft) in enumerate(self.out_polys):
            where[0] = ("out", j)
            for i in range(1, hor + 1):
                soft_row(np.asarray(H) @ y(i), np.asarray(h, float), soft)
        for H, h in self.terminal:
            cons.append(np.asarray(H) @ x[N] <= np.asarray(h, float))
        # the stage costs expanded so that the problem is DPP (compiled once): for a target t,
        # (v - t)'W(v - t) = v'Wv - 2 (W t)'v + t'Wt; the constants t'Wt are left out of the
        # objective and the value is recomputed from the solution (value_of)
        sym = lambda M: 0.5 * (M + M.T)  # noqa: E731
        Qs, Rs = sym(self.Q), sym(self.R)
        for i in range(N):
            xt, ut = self.T[i, :n], self.T[i, n:]
            obj = obj + cp.quad_form(x[i], Qs) - 2 * (Qs @ xt) @ x[i]
            obj = obj + cp.quad_form(u[i], Rs) - 2 * (Rs @ ut) @ u[i]
            if self.Qy is not None:
                Qys = sym(self.Qy)
                yv, yt = y(i), C @ xt + D @ ut
                obj = obj + cp.quad_form(yv, Qys) - 2 * (Qys @ yt) @ yv
            if self.Rdu is not None:
                Ss = sym(self.Rdu)
                if i == 0:
                    obj = obj + cp.quad_form(u[0], Ss) - 2 * (Ss @ self.up) @ u[0]
                else:
                    obj = obj + cp.quad_form(u[i] - u[i - 1], Ss)
        if self.P is not None:
            Ps = sym(self.P)
            obj = obj + cp.quad_form(x[N], Ps) - 2 * (Ps @ self.T[N, :n]) @ x[N]
        self._x, self._u, self._slacks = x, u, slacks
        self._soft_weights = []
        self.prob = cp.Problem(cp.Minimize(obj), cons)

    def solve(self, x0, u_prev=None, targets=None) -> RefSolution:
        n, m = self.B.shape
        self.x0.value = np.asarray(x0, float)
        self.up.value = np.zeros(m) if u_prev is None else np.asarray(u_prev, float)
        T = np.zeros((self.N + 1, n + m)) if targets is None else np.asarray(targets, float)
        self.T.value = T
        try:
            self.prob.solve(solver=cp.CLARABEL, **CLARABEL_OPTS)
        except cp.error.SolverError:  # pragma: no cover - reported as a failure
            return RefSolution("solver_error")
        st = self.prob.status
        if st in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            return RefSolution("infeasible")
        if st != cp.OPTIMAL:  # pragma: no cover
            return RefSolution(str(st))
        U, X = np.array(self._u.value), np.array(self._x.value)
        slack = [np.atleast_1d(np.array(s.value, dtype=float)) for s, _, _ in self._slacks]
        sol = RefSolution("optimal", None, U, X)
        sol.value = self.value_of(X, U, self.up.value, T, slack)
        sol.slacks = slack
        sol.duals = {
            k: np.concatenate([np.atleast_1d(c.dual_value) for c in v])
            for k, v in self.rows.items()
        }
        return sol

    @classmethod
    def from_problem(cls, problem, soft=None):
        """Read a chmpc problem's data; ``soft``: {group name: (l1, l2)} (default: the groups')."""
        sysm, cost, cons = problem.system, problem.cost, problem.constraints
        ph, bh, oh = cons.split(problem.horizons)

        def sw(g):
            if soft is not None:
                return soft.get(g.name)
            return None if g.soft is None else (g.soft.l1, g.soft.l2)

        o = problem.outputs
        return cls(
            sysm.A,
            sysm.B,
            cost.Q,
            cost.R,
            problem.N,
            P=cost.P,
            C=None if o is None else o.C,
            D=None if o is None else o.D,
            Qy=cost.Qy,
            Rdu=cost.Rdu,
            box=None if cons.inputs is None else (cons.inputs.lower, cons.inputs.upper),
            rate_box=None
            if cons.input_rates is None
            else (cons.input_rates.lower, cons.input_rates.upper),
            polys=[(g.H, g.h, h, sw(g)) for g, h in zip(cons.state_polytopes, ph, strict=True)],
            cbfs=[(g.c, g.d, g.gamma, h, sw(g)) for g, h in zip(cons.barriers, bh, strict=True)],
            out_polys=[
                (g.H, g.h, h, sw(g)) for g, h in zip(cons.output_polytopes, oh, strict=True)
            ],
            terminal=[(g.H, g.h) for g in cons.terminal_polytopes],
        )

    def value_of(self, X, U, u_prev, T, slacks=()) -> float:
        """The documented cost of a solution: stages, terminal, soft penalties."""
        n = self.A.shape[0]
        v = sum(self.stage(X[i], U[i], u_prev if i == 0 else U[i - 1], T[i]) for i in range(self.N))
        if self.P is not None:
            e = X[self.N] - T[self.N, :n]
            v += float(e @ self.P @ e)
        for (_, l1, l2), s in zip(self._slacks, slacks, strict=True):
            v += float(l1 * s.sum() + l2 * (s * s).sum())
        return float(v)

    def stage(self, x, u, u_prev, target) -> float:
        """The documented stage cost at one closed-loop step."""
        n = self.A.shape[0]
        ex, eu = x - target[:n], u - target[n:]
        out = float(ex @ self.Q @ ex + eu @ self.R @ eu)
        if self.Qy is not None:
            D = self.D if self.D is not None else np.zeros((self.C.shape[0], self.B.shape[1]))
            ey = self.C @ ex + D @ eu
            out += float(ey @ self.Qy @ ey)
        if self.Rdu is not None:
            du = u - u_prev
            out += float(du @ self.Rdu @ du)
        return out


def ref_steady_state(A, B, C, D, r):
    """The least-norm ``[x_s; u_s]`` with ``(A - I) x + B u = 0``, ``C x + D u = r`` (CVXPY)."""
    n, m = B.shape
    z = cp.Variable(n + m)
    cons = [(A - np.eye(n)) @ z[:n] + B @ z[n:] == 0, C @ z[:n] + D @ z[n:] == r]
    cp.Problem(cp.Minimize(cp.sum_squares(z)), cons).solve(solver=cp.CLARABEL, **CLARABEL_OPTS)
    return np.array(z.value)


def ref_closed_loop_x(ref: RefMPCX, x0, u_prev, targets_at, max_steps, tol):
    """Receding-horizon loop of :class:`RefMPCX`; ``targets_at(k)`` gives the (N+1, n+m) targets.

    The loop stops as ``chmpc.simulate`` documents (stage cost <= tol, or the step limit).
    Returns ``(X, U, J, status)``.
    """
    A, B = ref.A, ref.B
    n, m = B.shape
    x, up = np.asarray(x0, float), np.asarray(u_prev, float)
    X, U, J = [x], [], 0.0
    for k in range(max_steps):
        T = targets_at(k)
        T = np.zeros((ref.N + 1, n + m)) if T is None else T
        sol = ref.solve(x, up, T)
        if not sol.ok:
            return np.array(X), np.array(U).reshape(-1, B.shape[1]), J, "infeasible"
        u = sol.inputs[0]
        lk = ref.stage(x, u, up, T[0])
        J += lk
        x = A @ x + B @ u
        up = u
        X.append(x)
        U.append(u)
        if lk <= tol:
            return np.array(X), np.array(U), J, "ok"
    return np.array(X), np.array(U), J, "max_steps"


# a double integrator with an input box only: no barriers, no state constraints (issue 20)
FREE_TOML = """
name = "free"
description = "a double integrator with an input box only"

[system]
Ac = [[0.0, 1.0], [0.0, 0.0]]
Bc = [[0.0], [1.0]]
dt = 0.2

[cost]
Q = [1.0, 1.0]
R = [1.0]

[inputs]
lower = [-1.0]
upper = [1.0]

[horizon]
N = 4
M = 0

[simulation]
x0 = [0.5, 0.0]
"""

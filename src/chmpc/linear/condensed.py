"""The condensed (state-eliminated) QP of a linear constraint-horizon MPC, built once.

Decision variable ``z = [U; s]`` with ``U = [u(0); ..; u(N-1)]`` and the slacks ``s`` of the
soft groups (none by default), ``min 0.5 z'Hz + (Fp theta)'z`` subject to ``lb <= z <= ub``
and ``G z <= Ep theta``; the true cost is ``0.5 z'Hz + (Fp theta)'z + theta'Yp theta``.  The
parameter vector is ``theta = [1; x0; u_prev; rho]``: ``u_prev = u(-1)`` only with input rates,
``rho`` only with a reference (a set-point's target pair ``[x_s; u_s]``, or the previewed
trajectory ``r(k) .. r(k+N)``).  Without them ``theta = [1; x0]``, ``Fp = [0, F]``,
``Ep = [w, E]`` and ``Yp = diag(0, Y)``: ``min 0.5 U'HU + (F x0)'U`` s.t. ``G U <= w + E x0``.
Dense: for active-set solvers.  Everything that does not depend on ``theta`` is precomputed,
so that a solve forms one matrix-vector product.

The Hessian is built by the backward recursion of the cost-to-go weights
(``S_{N-1} = P``, ``S_j = Q + A'S_{j+1}A``, then ``H_jk = 2 B'S_j A^{j-k} B`` for ``j >= k``),
in ``O(N^2 m^2 n)`` operations and without the ``(N+1)n``-square block-diagonal weight, so
that long horizons cost what their Hessian costs.  Output weights enter as ``Q + C'QyC``,
``R + D'QyD`` and the cross weight ``C'QyD`` (a Toeplitz part of ``H``); the rate weight as a
block-tridiagonal part; the linear maps of the targets by the adjoint recursion
``L_{N-1} = a_N``, ``L_k = a_{k+1} + A' L_{k+1}`` (``f_k = b_k + B' L_k``).  The prediction
matrices ``Phi`` and ``Gamma`` are built only when something asks for them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chmpc._validation import no_overflow
from chmpc.errors import ConfigurationError
from chmpc.model.cbf_forms import RelaxedCBF, cbf_condition
from chmpc.model.problem import MPCProblem

__all__ = [
    "prediction_matrices",
    "CondensedQP",
    "SoftBlock",
    "OmegaBlock",
    "omega_blocks",
    "condensed_bytes",
    "soft_blocks",
    "theta_layout",
]

# predict() uses the stored prediction matrices up to this many entries, a recursion beyond
_PREDICTION_MATRIX_ENTRIES = 4_000_000


def prediction_matrices(A: np.ndarray, B: np.ndarray, N: int) -> tuple[np.ndarray, np.ndarray]:
    """Return ``Phi`` ((N+1)n x n) and ``Gamma`` ((N+1)n x Nm) with ``X = Phi x0 + Gamma U``.

    ``X`` stacks ``x(0) .. x(N)``; block row ``i`` of ``Gamma`` is
    ``[A^{i-1} B, .., A B, B, 0, .., 0]``.
    """
    n, m = B.shape
    Phi = np.zeros(((N + 1) * n, n))
    Gamma = np.zeros(((N + 1) * n, N * m))
    Phi[:n] = np.eye(n)
    for i in range(1, N + 1):
        Phi[i * n : (i + 1) * n] = A @ Phi[(i - 1) * n : i * n]
        Gamma[i * n : (i + 1) * n, : (i - 1) * m] = A @ Gamma[(i - 1) * n : i * n, : (i - 1) * m]
        Gamma[i * n : (i + 1) * n, (i - 1) * m : i * m] = B
    return Phi, Gamma


def condensed_bytes(
    n_x: int, n_u: int, N: int, n_rows: int = 0, n_theta: int | None = None, n_slack: int = 0
) -> int:
    """Estimated memory of a condensed QP with a dense backend, in bytes (before building it).

    Three dense ``nv x nv`` matrices (the Hessian, the solver's copy and its factor, with
    ``nv = N m + n_slack``), three copies of the general rows (chmpc's, the solver's and the
    solution check) and the maps of ``theta`` (``n_theta`` columns, default ``1 + n_x``), plus
    the ``O(N n^2)`` recursion data.  Used to refuse a horizon that cannot fit and to choose
    the sparse formulation for long horizons (``chmpc.linear.sizes``).
    """
    nv = N * n_u + n_slack
    nt = 1 + n_x if n_theta is None else n_theta
    return 8 * (
        3 * nv * nv + 3 * n_rows * (nv + nt) + 2 * nv * nt + nt * nt + 4 * N * n_x * (n_x + n_u)
    )


@dataclass(frozen=True)
class ThetaLayout:
    """Where the parts of ``theta = [1; x0; u_prev; rho]`` lie (slices into theta)."""

    n_x: int
    n_up: int
    n_rho: int
    rho_blocks: int  # 0: no reference, 1: a set-point's target pair, N+1: a trajectory
    block: int  # entries per rho block

    @property
    def size(self) -> int:
        """Length of theta."""
        return 1 + self.n_x + self.n_up + self.n_rho

    @property
    def x(self) -> slice:
        """The measured state."""
        return slice(1, 1 + self.n_x)

    @property
    def up(self) -> slice:
        """``u(-1)`` (empty without input rates)."""
        return slice(1 + self.n_x, 1 + self.n_x + self.n_up)

    @property
    def rho(self) -> slice:
        """The reference part (empty without a reference)."""
        return slice(1 + self.n_x + self.n_up, self.size)

    @property
    def plain(self) -> bool:
        """Whether theta is ``[1; x0]`` only."""
        return self.n_up == 0 and self.n_rho == 0

    def theta(self, x0: np.ndarray, u_prev: np.ndarray | None = None, rho=None) -> np.ndarray:
        """``[1; x0; u_prev; rho]`` (``u_prev`` and ``rho`` only where the layout has them)."""
        th = np.empty(self.size)
        th[0] = 1.0
        th[self.x] = x0
        if self.n_up:
            th[self.up] = 0.0 if u_prev is None else u_prev
        if self.n_rho:
            if rho is None:
                raise ConfigurationError("rho: this QP has a reference part in theta; pass it")
            th[self.rho] = rho
        return th


def theta_layout(problem: MPCProblem) -> ThetaLayout:
    """The layout of ``theta`` for ``problem`` (see :class:`ThetaLayout`)."""
    n, m, N = problem.n_x, problem.n_u, problem.N
    n_up = m if problem.has_rates else 0
    if problem.reference is None:
        return ThetaLayout(n, n_up, 0, 0, 0)
    if problem.time_varying:
        p = problem.reference.n_r
        return ThetaLayout(n, n_up, (N + 1) * p, N + 1, p)
    return ThetaLayout(n, n_up, n + m, 1, n + m)


@dataclass(frozen=True)
class SoftBlock:
    """The slacks of one soft group in ``z``: ``z[start : start + steps * rows]``.

    Row ``r`` at the ``j``-th constrained step (``steps[j]``, the predicted index of the
    constrained state or, for a CBF, of the condition) has slack index
    ``start + j * rows + r``.
    """

    name: str
    start: int
    steps: tuple[int, ...]
    rows: int
    l1: float
    l2: float

    @property
    def size(self) -> int:
        """Number of slacks."""
        return len(self.steps) * self.rows

    def of(self, z: np.ndarray) -> np.ndarray:
        """The slacks in ``z`` as a (steps, rows) array."""
        return np.asarray(z[self.start : self.start + self.size]).reshape(
            len(self.steps), self.rows
        )


@dataclass(frozen=True, eq=False)
class _Rows:
    """General inequality rows ``G U <= w + E x0 (+ Eup u_prev) (- slack)`` and their labels."""

    G: np.ndarray
    w: np.ndarray
    E: np.ndarray
    labels: tuple[tuple[str, int], ...]
    Eup: np.ndarray | None = None
    soft: tuple[tuple[int, int], ...] = ()  # (first row, rows) of each soft group
    omega: tuple[tuple[int, int], ...] = ()  # (first row, rows) of each relaxed CBF


def soft_blocks(problem: MPCProblem, start: int) -> tuple[SoftBlock, ...]:
    """The :class:`SoftBlock` of every soft group, the first slack at index ``start`` of ``z``.

    Order: soft state polytopes, barriers, output polytopes (as ``Constraints.state_groups``),
    each group step by step, then row by row; groups without a constrained step have none.
    """
    cons = problem.constraints
    ph, bh, oh = cons.split(problem.horizons)
    out = []
    groups = (
        [(g, range(1, h + 1), g.H.shape[0]) for g, h in zip(cons.state_polytopes, ph, strict=True)]
        + [(g, range(h), 1) for g, h in zip(cons.barriers, bh, strict=True)]
        + [
            (g, range(1, h + 1), g.H.shape[0])
            for g, h in zip(cons.output_polytopes, oh, strict=True)
        ]
    )
    for g, steps, rows in groups:
        if g.soft is None or not len(steps):
            continue
        blk = SoftBlock(g.name, start, tuple(steps), rows, g.soft.l1, g.soft.l2_qp)
        out.append(blk)
        start += blk.size
    return tuple(out)


@dataclass(frozen=True)
class OmegaBlock:
    """The lifted decay-rate variables of one relaxed CBF in ``z`` (``docs/cbf_forms.md``).

    ``z[start + j] = s_j = omega_j (1 - gamma) h(x(j))`` for the constrained steps
    ``j = 0 .. steps - 1``; the condition is ``h(x(j+1)) >= s_j``, ``s_j >= 0``, with the cost
    ``penalty (s_j - (1 - gamma) h(x(j)))^2``.
    """

    name: str
    start: int
    steps: int
    gamma: float
    penalty: float

    def of(self, z: np.ndarray) -> np.ndarray:
        """The lifted variables ``s_j`` in ``z``."""
        return np.asarray(z[self.start : self.start + self.steps])


def omega_blocks(problem, start: int) -> tuple[OmegaBlock, ...]:
    """The :class:`OmegaBlock` of every relaxed CBF with a constrained step, from ``z[start]``.

    Raises
    ------
    ConfigurationError
        For a relaxed CBF the QP cannot carry: ``omega="barrier"`` or ``penalty_form="omega"``
        (bilinear in ``omega`` and the predicted ``h(x(i))``; the NLP path solves those).
    """
    cons = problem.constraints
    _, bh, _ = cons.split(problem.horizons)
    out = []
    for bar, hor in zip(cons.barriers, bh, strict=True):
        if not isinstance(bar, RelaxedCBF):
            continue
        if not bar.convex:
            raise ConfigurationError(
                f"{bar.name}: omega={bar.omega!r} with penalty_form={bar.penalty_form!r} makes"
                " omega h(x(i)) bilinear in the decision variables; the QP path carries one"
                " lifted omega per step with penalty_form='scaled' (use NonlinearMPC for this"
                " form)"
            )
        if hor:
            out.append(OmegaBlock(bar.name, start, hor, bar.gamma, bar.penalty))
            start += hor
    return tuple(out)


class CondensedQP:
    """The condensed (state-eliminated) QP of an :class:`~chmpc.model.problem.MPCProblem`.

    Parameters
    ----------
    problem : MPCProblem

    Attributes
    ----------
    H : ndarray (nv, nv)
        Hessian over ``z = [U; s]``; positive definite (``R + D'QyD + Rdu`` is, and each slack
        has a positive quadratic weight).
    F : ndarray (Nm, n)
        The ``x0`` part of the linear term (``f = F x0`` without rates, reference or slacks).
    Y : ndarray (n, n)
        The ``x0`` part of the constant term.
    Fp : ndarray (nv, n_theta)
        Linear term ``f = Fp @ theta``.
    Ep : ndarray (rows, n_theta)
        Right-hand sides ``G z <= Ep @ theta``.
    Yp : ndarray (n_theta, n_theta)
        Constant term ``theta' Yp theta`` of the cost.
    layout : ThetaLayout
        Where ``x0``, ``u_prev`` and the reference lie in ``theta``.
    lb, ub : ndarray (nv,) or None
        Simple bounds on ``z``: the input box on ``U`` (``-inf``/``inf`` without one) and
        ``s >= 0``; ``None`` without input box and slacks.
    G, w, E : ndarrays
        General rows ``G z <= w + E x0 (+ ...)`` (input polytopes, input rates, state and
        output polytopes, CBF conditions, terminal polytopes); ``w`` and ``E`` are the constant
        and ``x0`` columns of ``Ep``.
    row_labels : tuple of (str, int)
        For each general row, the group name and the predicted step it constrains.
    soft_blocks : tuple of SoftBlock
        The slacks of each soft group in ``z``.
    n_var, n_inputs : int
        ``len(z)`` and ``N m``.
    Phi, Gamma : ndarray
        The prediction matrices (:func:`prediction_matrices`), built on first access.

    Raises
    ------
    ConfigurationError
        When the prediction over ``N`` steps overflows (``A`` with large entries or
        eigenvalues): the message names ``A`` and ``N``.
    """

    @no_overflow("problem")
    def __init__(self, problem: MPCProblem):
        self.problem = problem
        sysm, cost, cons = problem.system, problem.cost, problem.constraints
        A, B, N = sysm.A, sysm.B, problem.N
        n, m = sysm.n_x, sysm.n_u
        self.n_inputs = nu = N * m
        self.layout = lay = theta_layout(problem)
        Qe, Re, Ne = problem.weights
        self._Phi_Gamma: tuple[np.ndarray, np.ndarray] | None = None
        with np.errstate(over="ignore", invalid="ignore"):
            # A^k B (k = 0 .. N-1), stacked as [A^{N-1}B, .., AB, B]: block row j of the Hessian
            # and row i of Gamma are slices of it.
            AkB = np.empty((N, n, m))
            Apow = np.empty((N + 1, n, n))
            AkB[0], Apow[0] = B, np.eye(n)
            for k in range(1, N):
                AkB[k] = A @ AkB[k - 1]
            for k in range(1, N + 1):
                Apow[k] = A @ Apow[k - 1]
            rev = np.ascontiguousarray(AkB[::-1].transpose(1, 0, 2).reshape(n, nu))
            # cost-to-go weights S_j = sum_{i > j} (A^{i-1-j})' Q_i A^{i-1-j}
            Qn = np.zeros((n, n)) if cost.P is None else cost.P
            S = np.empty((N, n, n))
            S[N - 1] = Qn
            for j in range(N - 2, -1, -1):
                S[j] = Qe + A.T @ S[j + 1] @ A
            BtS = np.einsum("im,jin->jmn", B, S)  # B' S_j
            H = np.empty((nu, nu))
            R2 = 2.0 * Re
            for j in range(N):
                r0, r1 = j * m, (j + 1) * m
                row = 2.0 * (BtS[j] @ rev[:, (N - 1 - j) * m :])  # blocks (j, 0 .. j)
                H[r0:r1, :r0] = row[:, :r0]
                H[:r0, r0:r1] = row[:, :r0].T  # mirrored: H is exactly symmetric
                D = row[:, r0:]
                H[r0:r1, r0:r1] = 0.5 * (D + D.T) + R2
            F = 2.0 * np.einsum("jmn,jnk->jmk", BtS, Apow[1:]).reshape(nu, n)
            Y = Qe + (A.T @ S[0] @ A if N >= 1 else 0.0)
            Y = 0.5 * (Y + Y.T)
            self._AkB, self._Apow, self._rev = AkB, Apow, rev
            if np.any(Ne):
                self._add_cross(H, F, Ne)
            if cost.Rdu is not None:
                self._add_rates(H, cost.Rdu)
            rows = self._general_rows(problem)
            Fr, Yr = self._reference_maps(Qe, Re, Ne) if lay.n_rho else (None, None)
        for name, arr in (("H", H), ("F", F), ("Y", Y), ("G", rows.G), ("E", rows.E)):
            if not np.isfinite(arr).all():
                raise ConfigurationError(
                    f"A: the prediction over N = {N} steps overflows (the condensed QP's {name} "
                    "has non-finite entries: A has too large entries or eigenvalues for this "
                    "horizon); rescale the model or shorten N"
                )
        self.soft_blocks = soft_blocks(problem, nu)
        ns = sum(b.size for b in self.soft_blocks)
        self.omega_blocks = omega_blocks(problem, nu + ns)
        ne = ns + sum(b.steps for b in self.omega_blocks)  # slacks and lifted omegas
        self.n_var = nv = nu + ne
        self.F, self.Y = F, Y
        if ne:  # slacks: their weights, and -1 in their rows; omegas: +1 in theirs
            Hs = np.zeros((nv, nv))
            Hs[:nu, :nu] = H
            if ns:
                l2 = np.concatenate([np.full(b.size, 2.0 * b.l2) for b in self.soft_blocks])
                Hs[nu : nu + ns, nu : nu + ns] = np.diag(l2)
            H = Hs
            G = np.zeros((rows.G.shape[0], nv))
            G[:, :nu] = rows.G
            col = nu
            for sign, marks in ((-1.0, rows.soft), (1.0, rows.omega)):
                for first, count in marks:
                    G[first : first + count, col : col + count] = sign * np.eye(count)
                    col += count
        else:
            G = rows.G
        self.H = H
        self._theta_maps(F, Y, rows, Fr, Yr)
        if self.omega_blocks:
            self._add_omega_cost()
        if cons.inputs is not None or ne:
            lo = np.full(nu, -np.inf) if cons.inputs is None else np.tile(cons.inputs.lower, N)
            hi = np.full(nu, np.inf) if cons.inputs is None else np.tile(cons.inputs.upper, N)
            self.lb = np.concatenate([lo, np.zeros(ne)]) if ne else lo
            self.ub = np.concatenate([hi, np.full(ne, np.inf)]) if ne else hi
        else:
            self.lb = self.ub = None
        self.G, self.w, self.E, self.row_labels = G, rows.w, rows.E, rows.labels

    # ------------------------------------------------------------------ feature terms
    def _add_cross(self, H: np.ndarray, F: np.ndarray, Ne: np.ndarray) -> None:
        """The cross weight ``2 x(i)'Ne u(i)``: Toeplitz blocks of ``H`` and ``2 Ne'A^i`` in ``F``."""
        N, m = self.problem.N, self.problem.n_u
        AkB, Apow = self._AkB, self._Apow
        T = 2.0 * np.einsum("lnm,nk->lmk", AkB, Ne)  # lag l = i - 1 - k: 2 (A^l B)' Ne
        H4 = H.reshape(N, m, N, m)  # a view: block (k, i) is H4[k, :, i, :]
        for k in range(N - 1):
            H4[k, :, k + 1 :, :] += T[: N - 1 - k].transpose(1, 0, 2)
            H4[k + 1 :, :, k, :] += T[: N - 1 - k].transpose(0, 2, 1)
        F += 2.0 * np.einsum("nm,ink->imk", Ne, Apow[:N]).reshape(N * m, -1)

    def _add_rates(self, H: np.ndarray, S: np.ndarray) -> None:
        """The rate weight ``sum (u(i) - u(i-1))'S(u(i) - u(i-1))``: block-tridiagonal in ``H``."""
        N, m = self.problem.N, self.problem.n_u
        for i in range(N):
            d = slice(i * m, (i + 1) * m)
            H[d, d] += (4.0 if i < N - 1 else 2.0) * S
            if i:
                o = slice((i - 1) * m, i * m)
                H[d, o] -= 2.0 * S
                H[o, d] -= 2.0 * S

    def _reference_maps(self, Qe, Re, Ne) -> tuple[np.ndarray, np.ndarray]:
        """Linear-term map ``(Nm, n_rho)`` and constant-term blocks of the reference part.

        Returns ``(Fr, Yr)`` with ``Yr = (Y_x_rho (n, n_rho), Y_rho_rho (n_rho, n_rho))``.
        """
        prob, lay = self.problem, self.layout
        N, n, m = prob.N, prob.n_x, prob.n_u
        P = prob.cost.P
        t = n + m
        Mq = -2.0 * np.hstack([Qe, Ne])  # state gradient per target pair, stages i < N
        Mu = -2.0 * np.hstack([Ne.T, Re])  # input gradient per target pair
        MN = -2.0 * np.hstack([P, np.zeros((n, m))]) if P is not None else np.zeros((n, t))
        W = np.block([[Qe, Ne], [Ne.T, Re]])
        WN = np.zeros((t, t))
        if P is not None:
            WN[:n, :n] = P
        AkB, Apow = self._AkB, self._Apow
        if lay.rho_blocks == 1:  # a set-point: one target pair at every stage
            L = np.empty((N, n, t))  # L_k = sum_{i > k} (A')^{i-1-k} M_i
            L[N - 1] = MN
            for k in range(N - 2, -1, -1):
                L[k] = Mq + self.problem.system.A.T @ L[k + 1]
            Fr = (np.einsum("nm,knt->kmt", self.problem.system.B, L) + Mu).reshape(N * m, t)
            # theta'Yp theta has 2 x0' Yx t: Yx = -sum (A^i)'[Qe, Ne] - (A^N)'[P, 0] = Mq / 2 ..
            Yx = 0.5 * (np.einsum("inj,nt->jt", Apow[:N], Mq) + Apow[N].T @ MN)
            Yrr = N * W + WN
            return Fr, (Yx, 0.5 * (Yrr + Yrr.T))
        # a trajectory: target pair i = Tm r_i at stage i = 0 .. N
        Tm = prob.target_map
        p = Tm.shape[1]
        F4 = np.zeros((N, m, N + 1, t))
        G = np.einsum("lnm,nt->lmt", AkB, Mq)  # (A^l B)' Mq, lag l = i - 1 - k
        GT = np.einsum("lnm,nt->lmt", AkB, MN)  # (A^l B)' MN, lag N - 1 - k
        for k in range(N):
            if k + 1 < N:
                F4[k, :, k + 1 : N, :] = G[: N - 1 - k].transpose(1, 0, 2)
            F4[k, :, N, :] = GT[N - 1 - k]
            F4[k, :, k, :] += Mu
        Fr = np.einsum("kmit,tp->kmip", F4, Tm).reshape(N * m, (N + 1) * p)
        Yx = np.zeros((n, N + 1, p))
        for i in range(N):
            Yx[:, i, :] = 0.5 * (Apow[i].T @ Mq) @ Tm
        Yx[:, N, :] = 0.5 * (Apow[N].T @ MN) @ Tm
        Yrr = np.zeros((N + 1, p, N + 1, p))
        TWT, TWNT = Tm.T @ W @ Tm, Tm.T @ WN @ Tm
        for i in range(N):
            Yrr[i, :, i, :] = TWT
        Yrr[N, :, N, :] = TWNT
        Yrr = Yrr.reshape((N + 1) * p, (N + 1) * p)
        return Fr, (Yx.reshape(n, (N + 1) * p), 0.5 * (Yrr + Yrr.T))

    def _theta_maps(self, F, Y, rows: _Rows, Fr, Yr) -> None:
        """``Fp``, ``Ep``, ``Yp`` over ``theta = [1; x0; u_prev; rho]``."""
        lay, nv, nu = self.layout, self.n_var, self.n_inputs
        nt, r = lay.size, rows.G.shape[0]
        Fp = np.zeros((nv, nt))
        Fp[:nu, lay.x] = F
        Ep = np.zeros((r, nt))
        Ep[:, 0], Ep[:, lay.x] = rows.w, rows.E
        Yp = np.zeros((nt, nt))
        Yp[lay.x, lay.x] = Y
        prob = self.problem
        if lay.n_up:
            if prob.cost.Rdu is not None:
                m = prob.n_u
                Fp[:m, lay.up] = -2.0 * prob.cost.Rdu
                Yp[lay.up, lay.up] = prob.cost.Rdu
            if rows.Eup is not None:
                Ep[:, lay.up] = rows.Eup
        if lay.n_rho:
            Fp[:nu, lay.rho] = Fr
            Yx, Yrr = Yr
            Yp[lay.x, lay.rho] = Yx
            Yp[lay.rho, lay.x] = Yx.T
            Yp[lay.rho, lay.rho] = Yrr
        col = nu
        for b in self.soft_blocks:  # the L1 weights: constant linear terms
            Fp[col : col + b.size, 0] = b.l1
            col += b.size
        self.Fp, self.Ep, self.Yp = Fp, Ep, Yp

    def _add_omega_cost(self) -> None:
        """``p (s_i - (1 - gamma) h(x(i)))^2`` of each lifted omega into ``H``, ``Fp``, ``Yp``.

        With ``a_z'z + a_t'theta = s_i - (1 - gamma)(c x(i) + d)``: ``H += 2p a_z a_z'``,
        ``Fp += 2p a_z a_t'``, ``Yp += p a_t a_t'``.
        """
        lay, cons = self.layout, self.problem.constraints
        bars = {b.name: b for b in cons.barriers}
        for blk in self.omega_blocks:
            bar = bars[blk.name]
            keep, p = 1.0 - blk.gamma, blk.penalty
            cR = bar.c[None, :] @ self._rev
            for i in range(blk.steps):
                a_z = np.zeros(self.n_var)
                a_z[: self.n_inputs] = -keep * self._gamma_rows(bar.c[None, :], i, cR)[0]
                a_z[blk.start + i] = 1.0
                a_t = np.zeros(lay.size)
                a_t[0] = -keep * bar.d
                a_t[lay.x] = -keep * (bar.c @ self._Apow[i])
                self.H += 2.0 * p * np.outer(a_z, a_z)
                self.Fp += 2.0 * p * np.outer(a_z, a_t)
                self.Yp += p * np.outer(a_t, a_t)

    def omegas(self, z: np.ndarray, x0: np.ndarray) -> dict[str, np.ndarray]:
        """``omega_i = s_i / ((1 - gamma) h(x(i)))`` of each relaxed CBF (NaN where h(x(i)) = 0)."""
        X = self.predict(x0, z)
        bars = {b.name: b for b in self.problem.constraints.barriers}
        out = {}
        for blk in self.omega_blocks:
            h = np.asarray(bars[blk.name].value(X[: blk.steps]), dtype=float)
            den = (1.0 - blk.gamma) * h
            with np.errstate(divide="ignore", invalid="ignore"):
                out[blk.name] = np.where(np.abs(den) > 1e-12, blk.of(z) / den, np.nan)
        return out

    def _gamma_rows(self, C: np.ndarray, i: int, CR: np.ndarray) -> np.ndarray:
        """``C @ Gamma_i`` (``x(i)``'s block row of ``Gamma``) from ``CR = C @ [A^{N-1}B .. B]``."""
        out = np.zeros((C.shape[0], self.n_inputs))
        if i:
            m = self.problem.n_u
            out[:, : i * m] = CR[:, (self.problem.N - i) * m :]
        return out

    def _general_rows(self, problem: MPCProblem) -> _Rows:
        cons, N = problem.constraints, problem.N
        n, m = problem.n_x, problem.n_u
        nv = N * m
        Apow, rev = self._Apow, self._rev
        G_parts, w_parts, E_parts, labels = [], [], [], []
        soft: list[tuple[int, int]] = []
        omega: list[tuple[int, int]] = []  # (first row, rows) of each relaxed CBF

        def mark(group, count: int) -> None:  # after its rows: where a soft group's rows lie
            if getattr(group, "soft", None) is not None and count:
                soft.append((sum(len(w) for w in w_parts) - count, count))

        for poly in cons.input_polytopes:
            p = poly.G.shape[0]
            Gp = np.zeros((N * p, nv))
            for i in range(N):
                Gp[i * p : (i + 1) * p, i * m : (i + 1) * m] = poly.G
            G_parts.append(Gp)
            w_parts.append(np.tile(poly.g, N))
            E_parts.append(np.zeros((N * p, n)))
            labels += [(poly.name, i) for i in range(N) for _ in range(p)]
        up_rows = self._rate_rows(cons, G_parts, w_parts, E_parts, labels)
        ph, bh, oh = cons.split(problem.horizons)
        for poly, hor in zip(cons.state_polytopes, ph, strict=True):
            HR = poly.H @ rev
            for i in range(1, hor + 1):  # H x(i) <= h
                G_parts.append(self._gamma_rows(poly.H, i, HR))
                w_parts.append(poly.h)
                E_parts.append(-poly.H @ Apow[i])
                labels += [(poly.name, i)] * poly.H.shape[0]
            mark(poly, hor * poly.H.shape[0])
        A, B = problem.system.A, problem.system.B
        for bar, hor in zip(cons.barriers, bh, strict=True):
            cv, dv, gamma = cbf_condition(bar, A, B)  # psi_{r-1} of a higher-order CBF
            relaxed = isinstance(bar, RelaxedCBF)
            # relaxed: -(c x(i+1)) + s_i <= d (the +1 of s_i is put in by __init__)
            keep = 0.0 if relaxed else 1.0 - gamma
            c = cv[None, :]
            cR = c @ rev
            cA = np.einsum("j,ijk->ik", cv, Apow[: hor + 1])  # c A^i, i = 0 .. hor
            Gb = np.empty((hor, nv))
            for i in range(hor):
                # -(c x(i+1)) + (1 - gamma) c x(i) <= gamma d
                Gb[i] = -self._gamma_rows(c, i + 1, cR)[0] + keep * self._gamma_rows(c, i, cR)[0]
            if relaxed and hor:
                omega.append((sum(len(w) for w in w_parts), hor))
            G_parts.append(Gb)
            w_parts.append(np.full(hor, dv if relaxed else gamma * dv))
            E_parts.append(cA[1 : hor + 1] - keep * cA[:hor])
            labels += [(bar.name, i) for i in range(hor)]
            mark(bar, hor)
        if cons.output_polytopes:
            C = problem.outputs.C
            D = problem.outputs.D_matrix(m)
            feedthrough = bool(np.any(D))  # then hor <= N - 1 (MPCProblem checks it)
        for poly, hor in zip(cons.output_polytopes, oh, strict=True):
            HC, HD = poly.H @ C, poly.H @ D
            HCR = HC @ rev
            for i in range(1, hor + 1):  # H (C x(i) + D u(i)) <= h
                Gi = self._gamma_rows(HC, i, HCR)
                if feedthrough:  # u(i) exists for i <= N - 1 only; with D = 0, hor may be N
                    Gi[:, i * m : (i + 1) * m] += HD
                G_parts.append(Gi)
                w_parts.append(poly.h)
                E_parts.append(-HC @ Apow[i])
                labels += [(poly.name, i)] * poly.H.shape[0]
            mark(poly, hor * poly.H.shape[0])
        for term in cons.terminal_polytopes:  # H x(N) <= h
            G_parts.append(self._gamma_rows(term.H, N, term.H @ rev))
            w_parts.append(term.h)
            E_parts.append(-term.H @ Apow[N])
            labels += [(term.name, N)] * term.H.shape[0]
        if G_parts:
            G, w, E = np.vstack(G_parts), np.concatenate(w_parts), np.vstack(E_parts)
        else:
            G, w, E = np.zeros((0, nv)), np.zeros(0), np.zeros((0, n))
        Eup = None
        if up_rows is not None:
            Eup = np.zeros((G.shape[0], m))
            first, block = up_rows
            Eup[first : first + block.shape[0]] = block
        return _Rows(G, w, E, tuple(labels), Eup, tuple(soft), tuple(omega))

    def _rate_rows(self, cons, G_parts, w_parts, E_parts, labels):
        """Rows of the input-rate box: ``+-(u(i) - u(i-1)) <= bound`` (``u(-1)`` in the bound)."""
        box = cons.input_rates
        if box is None:
            return None
        N, n, m = self.problem.N, self.problem.n_x, self.problem.n_u
        nv = N * m
        rows, rhs, up, lab = [], [], [], []
        for i in range(N):
            for j in range(m):
                for sign, bound in ((1.0, box.upper[j]), (-1.0, -box.lower[j])):
                    if not np.isfinite(bound):
                        continue
                    g = np.zeros(nv)
                    g[i * m + j] = sign
                    e = np.zeros(m)
                    if i:
                        g[(i - 1) * m + j] = -sign
                    else:
                        e[j] = sign  # sign * (u(0) - u(-1)) <= bound: u(-1) to the right
                    rows.append(g)
                    rhs.append(bound)
                    up.append(e)
                    lab.append(("input_rates", i))
        if not rows:
            return None
        first = sum(len(w) for w in w_parts)
        G_parts.append(np.array(rows))
        w_parts.append(np.array(rhs, dtype=float))
        E_parts.append(np.zeros((len(rows), n)))
        labels += lab
        return first, np.array(up)

    @property
    def n_rows(self) -> int:
        """Number of general inequality rows."""
        return self.G.shape[0]

    # ------------------------------------------------------------------ parameters
    def theta(self, x0: np.ndarray, u_prev: np.ndarray | None = None, rho=None) -> np.ndarray:
        """``theta = [1; x0; u_prev; rho]`` (``u_prev`` and ``rho`` only where the layout has them)."""
        return self.layout.theta(x0, u_prev, rho)

    def _prediction(self) -> tuple[np.ndarray, np.ndarray]:
        if self._Phi_Gamma is None:
            sysm = self.problem.system
            self._Phi_Gamma = prediction_matrices(sysm.A, sysm.B, self.problem.N)
        return self._Phi_Gamma

    @property
    def Phi(self) -> np.ndarray:
        """``Phi`` of :func:`prediction_matrices` (built on first access)."""
        return self._prediction()[0]

    @property
    def Gamma(self) -> np.ndarray:
        """``Gamma`` of :func:`prediction_matrices` (built on first access)."""
        return self._prediction()[1]

    def value(self, x0: np.ndarray, U: np.ndarray, theta: np.ndarray | None = None) -> float:
        """The true cost of ``z = [U; s]`` (flat) from ``x0``, constant included.

        ``theta`` defaults to ``[1; x0]`` (only valid without rates and reference).
        """
        if theta is None:
            theta = self.theta(x0) if self.layout.plain else None
            if theta is None:
                raise ConfigurationError("theta: this QP depends on u_prev or a reference")
        z = np.asarray(U, dtype=float)
        return float(0.5 * z @ self.H @ z + (self.Fp @ theta) @ z + theta @ self.Yp @ theta)

    def predict(self, x0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Return the predicted states ``x(0) .. x(N)`` as an (N+1, n) array (``U``: inputs or z)."""
        N, n = self.problem.N, self.problem.n_x
        U = np.asarray(U)[: self.n_inputs]
        if (N + 1) * n * self.n_inputs <= _PREDICTION_MATRIX_ENTRIES:
            Phi, Gamma = self._prediction()
            return (Phi @ x0 + Gamma @ U).reshape(N + 1, n)
        A, B = self.problem.system.A, self.problem.system.B
        X = np.empty((N + 1, n))
        X[0] = x0
        Um = U.reshape(N, self.problem.n_u)
        for i in range(N):
            X[i + 1] = A @ X[i] + B @ Um[i]
        return X

    def predict_many(self, X0: np.ndarray, U: np.ndarray) -> np.ndarray:
        """:meth:`predict` for the rows of ``X0`` (K, n) and ``U`` (K, >= Nm; inputs or z)."""
        N, n, m = self.problem.N, self.problem.n_x, self.problem.n_u
        K = X0.shape[0]
        U = np.asarray(U)[:, : self.n_inputs]
        if (N + 1) * n * self.n_inputs <= _PREDICTION_MATRIX_ENTRIES:
            Phi, Gamma = self._prediction()
            return (X0 @ Phi.T + U @ Gamma.T).reshape(K, N + 1, n)
        A, B = self.problem.system.A, self.problem.system.B
        out = np.empty((K, N + 1, n))
        out[:, 0] = X0
        Um = U.reshape(K, N, m)
        for i in range(N):
            out[:, i + 1] = out[:, i] @ A.T + Um[:, i] @ B.T
        return out

    def slacks(self, z: np.ndarray) -> dict[str, np.ndarray]:
        """The slacks of each soft group in ``z``: name -> (steps, rows) array."""
        return {b.name: b.of(z) for b in self.soft_blocks}

    def max_violation(self, x0: np.ndarray, U: np.ndarray, theta: np.ndarray | None = None):
        """Largest violation of any constraint by ``z`` at ``x0`` (<= 0 means feasible)."""
        theta = self.theta(x0) if theta is None else theta
        viol = [-np.inf]
        if self.n_rows:
            viol.append(float((self.G @ U - self.Ep @ theta).max()))
        if self.lb is not None:
            with np.errstate(invalid="ignore"):
                viol.append(float(np.nan_to_num(self.lb - U, nan=-np.inf).max()))
                viol.append(float(np.nan_to_num(U - self.ub, nan=-np.inf).max()))
        return max(viol)

"""The partially constrained MPC problem (paper, eq. 2) and its tail problems (eqs. 4-5).

An :class:`MPCProblem` fixes the system, cost, constraints, prediction horizon ``N`` and
constraint horizon ``M``, and resolves the horizon of every state group.  Its
:meth:`~MPCProblem.tail` gives the ``n``-step problem whose value is ``V_n`` in the
conventions note: input constraints at all ``n`` steps, and each state group on its first
``max(0, n - (N - M_g))`` successor states (a terminal polytope stays on the last state, the
reference and its steady state stay the same).

Optional pieces (issue 11): an output model ``y = C x + D u``, a reference (a set-point,
whose steady state the problem computes, or a trajectory), output and rate weights and
``P = "dare"`` in the cost, output and terminal polytopes, an input-rate box and soft groups
in the constraints.  :attr:`MPCProblem.stage_cost` is the stage cost the problem minimises.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np

from chmpc._validation import as_int, as_vector
from chmpc.errors import ConfigurationError
from chmpc.model.cbf_forms import check_barrier_forms
from chmpc.model.constraints import Constraints
from chmpc.model.cost import QuadraticCost, StageCost
from chmpc.model.outputs import OutputModel
from chmpc.model.reference import (
    Reference,
    ReferenceTrajectory,
    SteadyState,
    steady_state,
    target_map,
)
from chmpc.model.systems import LinearSystem
from chmpc.model.terminal import dare_weight

__all__ = [
    "CONVENTIONS",
    "MPCProblem",
    "ProblemBase",
    "chmpc_horizon",
    "resolve_horizons",
    "shift_horizons",
]


def resolve_horizons(N, M, groups) -> tuple[int, int, tuple[int, ...]]:
    """Validate ``N >= 1`` and ``0 <= M <= N`` and resolve each state group's horizon.

    A group without its own ``horizon`` takes ``M``; every horizon must lie in ``0 .. N``.
    ``M = None`` means ``M = N``.  Returns ``(N, M, horizons)``.
    """
    N = as_int("N", N, 1)
    M = N if M is None else as_int("M", M)
    if not 0 <= M <= N:
        raise ConfigurationError(
            f"M: the constraint horizon must satisfy 0 <= M <= N = {N}, got {M}"
        )
    horizons = []
    for g in groups:
        h = M if g.horizon is None else g.horizon
        if not 0 <= h <= N:
            raise ConfigurationError(
                f"{g.name}.horizon: must satisfy 0 <= horizon <= N = {N}, got {h}"
            )
        horizons.append(h)
    return N, M, tuple(horizons)


#: The index conventions a constraint horizon can be given in (``docs/theory.md``).
CONVENTIONS = ("chmpc", "paper")


def chmpc_horizon(N, M, convention: str = "chmpc", groups=()) -> int | None:
    """The constraint horizon in chmpc's convention of an ``M`` given in ``convention``.

    ``"chmpc"``: ``M`` constrains ``x(1) .. x(M)`` (the CBF conditions ``i = 0 .. M-1``).
    ``"paper"``: the paper's problem (4) read literally: ``M`` is the paper's ``N - Ñ`` and the
    conditions hold for ``j = 0 .. N - Ñ``, one step more, so chmpc's ``M`` is
    ``min(M + 1, N)``.  Per-group horizons are always in chmpc's convention, so a group with
    its own horizon is refused under ``"paper"`` (``groups``: the state groups).
    """
    if convention not in CONVENTIONS:
        raise ConfigurationError(
            f"convention: expected 'chmpc' or 'paper', got {convention!r}"
        )
    if convention == "chmpc" or M is None:
        return M
    N = as_int("N", N, 1)
    M = as_int("M", M)
    if not 0 <= M <= N:
        raise ConfigurationError(
            f"M: the paper's N - Ñ must satisfy 0 <= N - Ñ <= N = {N}, got {M}"
        )
    own = [g.name for g in groups if getattr(g, "horizon", None) is not None]
    if own:
        raise ConfigurationError(
            f"{own[0]}.horizon: per-group horizons are in chmpc's convention; with convention"
            " 'paper' give the problem's N - Ñ only"
        )
    return min(M + 1, N)


def shift_horizons(constraints, horizons, shift: int):
    """The constraints of a tail problem ``shift`` steps shorter (conventions note).

    Each state group with resolved horizon ``M_g`` (``horizons``, in the order of
    ``constraints.state_groups``) keeps ``max(0, M_g - shift)`` constrained successor states;
    every other constraint (inputs, input rates, terminal polytopes) stays as it is.  Works for
    the linear and the nonlinear constraint containers (dataclasses with ``split``).
    """
    c = constraints
    new_h = [max(0, h - shift) for h in horizons]
    ph, bh, oh = c.split(new_h)
    polys = tuple(replace(g, horizon=h) for g, h in zip(c.state_polytopes, ph, strict=True))
    bars = tuple(replace(g, horizon=h) for g, h in zip(c.barriers, bh, strict=True))
    outs = tuple(replace(g, horizon=h) for g, h in zip(c.output_polytopes, oh, strict=True))
    return replace(c, state_polytopes=polys, barriers=bars, output_polytopes=outs)


class ProblemBase:
    """What every constraint-horizon problem shares (linear and nonlinear).

    Needs the dataclass fields ``system``, ``cost``, ``constraints``, ``N``, ``M`` and the
    resolved group ``horizons``.  Fields named in ``_RESOLVED`` are computed from the others and
    recomputed by :meth:`with_horizons` (a tail problem keeps them).
    """

    _RESOLVED: tuple[str, ...] = ()

    @property
    def n_x(self) -> int:
        """State dimension."""
        return self.system.n_x

    @property
    def n_u(self) -> int:
        """Input dimension."""
        return self.system.n_u

    @property
    def N_tilde(self) -> int:
        """The paper's ``Ñ = N - M``: the number of unconstrained final steps."""
        return self.N - self.M

    def with_horizons(self, N: int | None = None, M: int | None = None) -> ProblemBase:
        """Return the same problem with another ``N`` and/or ``M`` (group horizons kept)."""
        N = self.N if N is None else N
        M = (self.M if N == self.N else min(self.M, N)) if M is None else M
        return replace(self, N=N, M=M, **dict.fromkeys(self._RESOLVED))

    def tail(self, n: int) -> ProblemBase:
        """Return the ``n``-step problem that defines ``V_n`` (conventions note).

        Parameters
        ----------
        n : int
            Number of steps, ``1 <= n <= N``.

        Returns
        -------
        same type as this problem
            Horizon ``n``; each state group with horizon ``M_g`` applies on its first
            ``max(0, n - (N - M_g))`` successor states.  ``tail(N)`` is this problem.
        """
        n = as_int("n", n, 1)
        if n > self.N:
            raise ConfigurationError(f"n: a tail problem needs 1 <= n <= N = {self.N}, got {n}")
        if n == self.N:
            return self
        shift = self.N - n
        cons = shift_horizons(self.constraints, self.horizons, shift)
        return replace(self, constraints=cons, N=n, M=max(0, self.M - shift))

    @property
    def n_y(self) -> int | None:
        """Number of outputs (``None`` without an output model)."""
        outputs = getattr(self, "outputs", None)
        return None if outputs is None else outputs.n_y

    @property
    def reference_kind(self) -> str | None:
        """``"output"`` or ``"state"`` (``None`` without a reference)."""
        return reference_kind(getattr(self, "reference", None), getattr(self, "outputs", None))


@dataclass(frozen=True, eq=False)
class MPCProblem(ProblemBase):
    """A constraint-horizon MPC problem.

    Parameters
    ----------
    system : LinearSystem
    cost : QuadraticCost
    constraints : Constraints, optional
    N : int
        Prediction horizon (>= 1).
    M : int, optional
        Constraint horizon, ``0 <= M <= N`` (the paper's ``N - Ñ``); defaults to ``N``.
    outputs : OutputModel, optional
        ``y = C x + D u`` (for output weights, output polytopes and output references).
    reference : Reference or ReferenceTrajectory, optional
        A set-point or a trajectory to track (``docs/tracking.md``); default: the origin.
    target : SteadyState, optional
        The steady state of a set-point; computed from ``reference`` when not given (tail
        problems inherit it, so that every ``V_n`` tracks the same target).

    Attributes
    ----------
    horizons : tuple of int
        The resolved constraint horizon of each state group, in the order of
        :attr:`Constraints.state_groups` (state polytopes, barriers, output polytopes).
    """

    system: LinearSystem
    cost: QuadraticCost
    constraints: Constraints = field(default_factory=Constraints)
    N: int = 10
    M: int | None = None
    outputs: OutputModel | None = None
    reference: Reference | ReferenceTrajectory | None = None
    target: SteadyState | None = None
    horizons: tuple[int, ...] = field(init=False)

    _RESOLVED = ("target",)

    def __post_init__(self) -> None:
        if not isinstance(self.system, LinearSystem):
            raise ConfigurationError(
                f"system: expected LinearSystem, got {type(self.system).__name__}"
            )
        if not isinstance(self.cost, QuadraticCost):
            raise ConfigurationError(
                f"cost: expected QuadraticCost, got {type(self.cost).__name__}"
            )
        constraints = Constraints() if self.constraints is None else self.constraints
        if not isinstance(constraints, Constraints):
            raise ConfigurationError(
                f"constraints: expected Constraints, got {type(constraints).__name__}"
            )
        n_x, n_u = self.system.n_x, self.system.n_u
        if self.cost.n_x != n_x:
            raise ConfigurationError(
                f"Q: is {self.cost.n_x}x{self.cost.n_x}, the system has {n_x} states"
            )
        if self.cost.n_u != n_u:
            raise ConfigurationError(
                f"R: is {self.cost.n_u}x{self.cost.n_u}, the system has {n_u} inputs"
            )
        outputs = check_outputs(self.outputs, self.cost, n_x, n_u)
        constraints.check_dimensions(n_x, n_u, None if outputs is None else outputs.n_y)
        check_barrier_forms(constraints, self.system.A, self.system.B)
        N, M, horizons = resolve_horizons(self.N, self.M, constraints.state_groups)
        check_feedthrough_horizons(constraints, horizons, outputs, N)
        object.__setattr__(self, "constraints", constraints)
        object.__setattr__(self, "N", N)
        object.__setattr__(self, "M", M)
        object.__setattr__(self, "horizons", tuple(horizons))
        object.__setattr__(self, "outputs", outputs)
        check_input_weight(self.cost, outputs, n_u)
        if self.cost.unresolved:
            Qe, Re, Ne = self.weights
            check_dare_input_weight(self.cost, Re)
            P = dare_weight(self.system.A, self.system.B, Qe, Re, Ne)
            P.setflags(write=False)
            object.__setattr__(self, "cost", replace(self.cost, P=P, terminal_rule="dare"))
        object.__setattr__(self, "reference", check_reference(self.reference, outputs, n_x))
        if isinstance(self.reference, Reference):
            target = self.target
            if target is None:
                target = steady_state(self, self.reference, self.reference_kind)
            else:
                target = check_target(target, self.system)
            object.__setattr__(self, "target", target)
        elif self.target is not None:
            raise ConfigurationError("target: a steady state needs a set-point reference")

    @cached_property
    def weights(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(Q + C'QyC, R + D'QyD, C'QyD)``: the stage weights with the output weight folded in."""
        return effective_weights(self.cost, self.outputs, self.n_u)

    @property
    def time_varying(self) -> bool:
        """Whether the reference is a trajectory (the problem changes with the step ``k``)."""
        return isinstance(self.reference, ReferenceTrajectory)

    @property
    def has_rates(self) -> bool:
        """Whether ``u(-1)`` enters the problem (a rate weight or an input-rate box)."""
        return self.cost.Rdu is not None or self.constraints.input_rates is not None

    @cached_property
    def target_map(self) -> np.ndarray | None:
        """``[x_t; u_t] = target_map @ r`` of a reference trajectory (``None`` otherwise)."""
        if not self.time_varying:
            return None
        o = self.outputs
        return target_map(
            self.system.A,
            self.system.B,
            self.reference_kind,
            None if o is None else o.C,
            None if o is None else o.D_matrix(self.n_u),
        )

    @property
    def stage_cost(self) -> StageCost:
        """The stage cost this problem minimises, about its target (see :class:`StageCost`).

        Raises
        ------
        ConfigurationError
            For a reference trajectory: its stage cost changes with the step ``k``.
        """
        if self.time_varying:
            raise ConfigurationError(
                "reference: a trajectory's stage cost changes with the step k (no single l(x, u))"
            )
        return stage_cost_about(self)

    @property
    def features(self) -> tuple[str, ...]:
        """The optional pieces this problem uses (for messages and reports)."""
        out = []
        if self.reference is not None:
            out.append("reference trajectory" if self.time_varying else "set-point")
        if self.has_rates:
            out.append("input rates")
        if self.constraints.soft_groups:
            out.append("soft constraints")
        if self.outputs is not None:
            out.append("outputs")
        if self.constraints.terminal_polytopes:
            out.append("terminal polytope")
        if self.cost.P is not None:
            out.append("terminal weight" + (" (dare)" if self.cost.terminal_rule else ""))
        return tuple(out)


# ------------------------------------------------------------------------------------------
# checks shared with the nonlinear problem
# ------------------------------------------------------------------------------------------


def stage_cost_about(problem, target: SteadyState | None = None) -> StageCost:
    """The :class:`StageCost` of a problem with a QuadraticCost, about ``target`` (its own)."""
    t = problem.target if target is None else target
    Qe, Re, Ne = problem.weights
    xs = np.zeros(problem.n_x) if t is None else t.x_s
    us = np.zeros(problem.n_u) if t is None else t.u_s
    return StageCost(Qe, Re, Ne, problem.cost.Rdu, problem.cost.P, xs, us)


def check_outputs(outputs, cost, n_x: int, n_u: int) -> OutputModel | None:
    """Validate the output model against the system and the output weight ``Qy``."""
    if outputs is not None and not isinstance(outputs, OutputModel):
        raise ConfigurationError(f"outputs: expected OutputModel, got {type(outputs).__name__}")
    if outputs is not None:
        outputs.check_dimensions(n_x, n_u)
    Qy = getattr(cost, "Qy", None)
    if Qy is not None:
        if outputs is None:
            raise ConfigurationError("Qy: an output weight needs an output model (outputs=...)")
        if Qy.shape[0] != outputs.n_y:
            raise ConfigurationError(
                f"Qy: is {Qy.shape[0]}x{Qy.shape[0]}, the output model has {outputs.n_y} outputs"
            )
    return outputs


def check_feedthrough_horizons(constraints, horizons, outputs, N: int) -> None:
    """With a feedthrough ``D != 0``, ``y(M_g)`` needs ``u(M_g)``: require ``M_g <= N - 1``."""
    if outputs is None or not outputs.has_feedthrough:
        return
    _, _, oh = constraints.split(horizons)
    for g, h in zip(constraints.output_polytopes, oh, strict=True):
        if h >= N:
            raise ConfigurationError(
                f"{g.name}.horizon: with a feedthrough D != 0 the output y(i) = C x(i) + D u(i)"
                f" needs the input u(i), which exists for i <= N - 1 = {N - 1}; the horizon is"
                f" {h}"
            )


def check_input_weight(cost, outputs, n_u: int) -> None:
    """A semidefinite ``R`` needs ``R + D'QyD + Rdu`` positive definite (a definite QP)."""
    if not isinstance(cost, QuadraticCost) or not cost.has_extensions:
        return
    _, Re, _ = effective_weights(cost, outputs, n_u)
    tot = Re + (0.0 if cost.Rdu is None else cost.Rdu)
    eig = np.linalg.eigvalsh(0.5 * (tot + tot.T))
    scale = max(1.0, float(np.abs(tot).max()))
    if eig.min() <= 1e-12 * scale * n_u:
        raise ConfigurationError(
            "R: is only positive semidefinite and R + D'QyD + Rdu is singular (smallest"
            f" eigenvalue {eig.min():.3g}): some input is not penalised, so the QP has no unique"
            " solution; make R, the output weight or the rate weight Rdu definite there"
        )


def check_dare_input_weight(cost, Re: np.ndarray) -> None:
    """``P = "dare"`` is the cost-to-go of ``l`` without the rate term: ``R + D'QyD`` must be definite."""
    eig = np.linalg.eigvalsh(0.5 * (Re + Re.T))
    if eig.min() <= 1e-12 * max(1.0, float(np.abs(Re).max())):
        why = (
            " (the DARE leaves out the rate weight Rdu, which would make the cost-to-go depend"
            " on u(N-1) as well)"
            if getattr(cost, "Rdu", None) is not None
            else ""
        )
        raise ConfigurationError(
            f"P: 'dare' needs the input weight R + D'QyD positive definite{why}; give P as a"
            " matrix instead"
        )


def effective_weights(cost, outputs, n_u: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Q + C'QyC, R + D'QyD, C'QyD)`` of a quadratic cost and an output model."""
    Q, R = cost.Q, cost.R
    N = np.zeros((Q.shape[0], n_u))
    Qy = getattr(cost, "Qy", None)
    if Qy is None or outputs is None:
        return Q, R, N
    C, D = outputs.C, outputs.D_matrix(n_u)
    Qe = Q + C.T @ Qy @ C
    Re = R + D.T @ Qy @ D
    Ne = C.T @ Qy @ D
    return 0.5 * (Qe + Qe.T), 0.5 * (Re + Re.T), Ne


def reference_kind(reference, outputs) -> str | None:
    """The kind of ``reference``: its own, else ``"output"`` with an output model, else ``"state"``."""
    if reference is None:
        return None
    if reference.kind is not None:
        return reference.kind
    return "output" if outputs is not None else "state"


def check_reference(reference, outputs, n_x: int):
    """Validate a reference's type and dimension against the outputs or the state."""
    if reference is None:
        return None
    if not isinstance(reference, (Reference, ReferenceTrajectory)):
        raise ConfigurationError(
            "reference: expected Reference (a set-point) or ReferenceTrajectory, got"
            f" {type(reference).__name__}"
        )
    kind = reference_kind(reference, outputs)
    n_r = reference.n_r
    key = "reference.target" if isinstance(reference, Reference) else "reference.trajectory"
    if kind == "output":
        if outputs is None:
            raise ConfigurationError(
                f"{key}: an output reference needs an output model (outputs=...)"
            )
        if n_r != outputs.n_y:
            raise ConfigurationError(
                f"{key}: has length {n_r}, the output model has {outputs.n_y} outputs"
            )
    elif n_r != n_x:
        raise ConfigurationError(f"{key}: has length {n_r}, the system has {n_x} states")
    return reference


def check_target(target, system) -> SteadyState:
    """A given steady state: the right sizes and an equilibrium of the model."""
    if not isinstance(target, SteadyState):
        raise ConfigurationError(f"target: expected SteadyState, got {type(target).__name__}")
    xs = as_vector("target.x_s", target.x_s, system.n_x)
    us = as_vector("target.u_s", target.u_s, system.n_u)
    if hasattr(system, "A"):
        res = float(np.abs(system.A @ xs + system.B @ us - xs).max())
        if res > 1e-8 * max(1.0, float(np.abs(xs).max()), float(np.abs(us).max())):
            raise ConfigurationError(
                f"target: (x_s, u_s) is not an equilibrium of the model (|A x_s + B u_s - x_s|"
                f" = {res:.3g})"
            )
    return target

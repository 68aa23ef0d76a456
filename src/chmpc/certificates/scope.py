"""Which certificates chmpc claims for a problem with the issue-11 features, and why not.

What stays valid (``docs/theory.md``, "Certificates and the MPC features"):

* **terminal weight** ``P`` (a matrix or ``"dare"``) and **terminal polytopes**: every tail
  problem keeps them (``V_0(x) = x'Px``, infinite outside the terminal set), so Bellman's
  recursion and the proof's suboptimality step hold; all three certificates apply (the
  bracket drops both, which only lowers ``V_N^full``);
* **set-points** (an equilibrium ``(x_s, u_s)`` of the model): in the deviation coordinates
  ``x - x_s``, ``u - u_s`` the problem is a regulation problem with ``l >= 0`` and
  ``l(x_s, u_s) = 0``; all three apply, with the stage cost of ``MPCProblem.stage_cost``;
* **outputs** and output weights: ``l`` gains ``(y - y_s)'Qy(y - y_s) >= 0`` (a cross term
  when ``D != 0``); output polytopes with ``D = 0`` are state polytopes ``H C x <= h``.

What chmpc does not claim (this module's reasons, tested):

* **soft groups**: the certificates are for hard constraints only (a soft group may be
  violated at a price): none is claimed;
* **input rates**: ``V_N`` is a function of ``(x, u(-1))``; Theorem 1 holds on that augmented
  state (``docs/theory.md``) and is claimed along a loop with the proof's sample set, which is
  evaluated there (:mod:`chmpc.certificates.proof_set`); over states alone (``analyze_states``,
  ``certify-set``) and with the predicted or trajectory samples it is not evaluated
  (:data:`RATES_NEED_THE_PROOF_SET`).  The a-posteriori bound (values along the loop, ``V_N``
  at ``(x(T), u(T-1))``) and the bracket (from ``(x(0), u(-1))``) are claimed too;
* **reference trajectories**: the problem changes with the step ``k``; Theorem 1 is for a
  time-invariant problem, and a loop that follows a moving reference has no finite
  infinite-horizon cost: none is claimed;
* **relaxed CBFs** (:class:`~chmpc.model.cbf_forms.RelaxedCBF`, ``docs/theory.md``, "The
  CBF forms"): the decay-rate variable of a step is an extra input of that step, its penalty
  an extra stage cost (``l~ = l + penalty >= l``) that every ``V_n`` contains.  Theorem 1 is
  claimed (it bounds ``J~ >= J``; the certificates' ``l`` leaves the penalty out, which only
  makes beta larger), and the a-posteriori bound (arithmetic on the values, ``V_N >= 0``); the
  bracket is not: ``V_inf`` then counts the penalty and the loop's ``J`` does not, so
  ``V_inf(x0) <= J`` is not shown.  With ``omega="barrier"`` (one omega for all of a barrier's
  steps, the NLP path) no step owns the omega: the proof's suboptimality step (first input of
  the ``n``-step optimum, then the ``n``-step optimum from its successor) would need two omegas
  in one barrier, so Theorem 1 is not claimed either;
* **higher-order CBFs** are the affine condition on ``psi_{r-1}`` (an :class:`AffineCBF` of
  another ``c, d``): every certificate applies;
* **output polytopes with a feedthrough** ``D != 0``: ``y(i)`` involves the planned ``u(i)``,
  so the tail problem started at ``x(1)`` does not keep the constraint the longer problem
  put on ``(x(1), u(1))``: the suboptimality step of the proof fails, and the loop's own
  outputs ``y(k)`` are not constrained (the bracket's ``V_inf``).  The a-posteriori bound
  still applies.
"""

from __future__ import annotations

from dataclasses import dataclass

from chmpc.certificates.horizons import AdmissibleHorizons, admissible_horizons
from chmpc.model.cbf_forms import RelaxedCBF

__all__ = [
    "RATES_NEED_THE_PROOF_SET",
    "CertificateScope",
    "certificate_scope",
    "theorem1_horizons",
]


@dataclass(frozen=True)
class CertificateScope:
    """Why a certificate is not claimed for a problem (empty: it is).

    Attributes
    ----------
    theorem1, a_posteriori, bracket : str
    """

    theorem1: str = ""
    a_posteriori: str = ""
    bracket: str = ""

    @property
    def any_refused(self) -> bool:
        """Whether some certificate is not claimed."""
        return bool(self.theorem1 or self.a_posteriori or self.bracket)


def _names(groups) -> str:
    return ", ".join(f"'{g.name}'" for g in groups)


def certificate_scope(problem) -> CertificateScope:
    """The certificates chmpc claims for ``problem`` (linear or nonlinear), see the module doc."""
    cons = problem.constraints
    soft = tuple(getattr(cons, "soft_groups", ()))
    if soft:
        why = (
            f"soft constraint group(s) {_names(soft)}: chmpc's certificates apply to hard"
            " constraints only (a soft group may be violated at a price, so the problem is not"
            " the one the certificates are about); none is claimed"
        )
        return CertificateScope(why, why, why)
    if getattr(problem, "time_varying", False):
        why = (
            "a reference trajectory makes the problem change with the step k (V_N depends on"
            " k); Theorem 1 is for a time-invariant problem, and a loop that follows a moving"
            " reference has no finite infinite-horizon cost; none is claimed"
        )
        return CertificateScope(why, why, why)
    thm = brk = ""
    relaxed = [b for b in getattr(cons, "barriers", ()) if isinstance(b, RelaxedCBF)]
    if relaxed:
        brk = (
            f"relaxed CBF(s) {_names(relaxed)}: V_inf counts the decay-rate penalty and the"
            " loop's cost J does not, so V_inf(x0) <= J is not shown; the bracket is not"
            " claimed"
        )
    shared = [b for b in relaxed if b.omega == "barrier"]
    if shared:
        thm = (
            f"relaxed CBF(s) {_names(shared)} with omega='barrier': one omega for all steps is"
            " no input of one step, so the proof's suboptimality step (the n-step optimum's first"
            " input, then the n-step optimum from its successor) would need two omegas in one"
            " barrier; Theorem 1 is not claimed"
        )
    outputs = getattr(problem, "outputs", None)
    if outputs is not None and outputs.has_feedthrough:
        groups = getattr(cons, "output_polytopes", ())
        _, _, oh = cons.split(problem.horizons)
        active = [g for g, h in zip(groups, oh, strict=True) if h >= 1]
        if active:
            why = (
                f"output polytope(s) {_names(active)} with a feedthrough D != 0: y(i) involves"
                " the planned input u(i), so the tail problem from x(1) does not keep the"
                " constraint on (x(1), u(1)) (the proof's suboptimality step fails) and the"
                " loop's outputs y(k) are not constrained"
            )
            thm = thm or why + "; Theorem 1 is not claimed"
            brk = brk or why + "; the bracket is not claimed"
    return CertificateScope(thm, "", brk)


#: Why Theorem 1 over states (``analyze_states``, ``certify-set``, ``samples="predicted"`` and
#: ``"trajectory"``) is not evaluated with input rates.
RATES_NEED_THE_PROOF_SET = (
    "input rates: the value functions are of (x, u(-1)), and chmpc evaluates them on the"
    " augmented state along a closed loop's proof set only (samples='proof'); over states"
    " alone, or with the predicted or trajectory samples, Theorem 1 is not evaluated"
)


def theorem1_horizons(problem, augmented: bool = False) -> AdmissibleHorizons:
    """The admissible ``M'`` of Theorem 1 for ``problem``: none where the scope excludes it.

    ``augmented``: the caller evaluates the value functions on ``(x, u(-1))`` (the proof set
    along a loop); without it a problem with input rates has no admissible ``M'``.
    """
    scope = certificate_scope(problem)
    if scope.theorem1:
        return AdmissibleHorizons(problem.N, problem.M, 0, scope.theorem1)
    if getattr(problem, "has_rates", False) and not augmented:
        return AdmissibleHorizons(problem.N, problem.M, 0, RATES_NEED_THE_PROOF_SET)
    return admissible_horizons(problem)

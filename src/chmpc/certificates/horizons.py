"""Which constraint horizons ``M' = N - Ñ'`` Theorem 1 may be applied with, for a given problem.

The proof of Theorem 1 (Lemma 2's induction) uses the suboptimality step
``V_{n+1}(x) <= l(x, mu_n(x)) + V_n(f(x, mu_n(x)))`` for ``n = Ñ'+1 .. N-1``.  It holds when every
state group that the ``(n+1)``-step problem imposes on its first successor state is also imposed
on it by the ``n``-step problem, i.e. for every group with horizon ``M_g >= 1``: ``n != N - M_g``.
So the theorem holds with ``Ñ'`` whenever every group with ``M_g >= 1`` has ``M_g >= M'``; the
proof never uses that ``V_Ñ'`` is unconstrained, so a group with a longer horizon may be active
in ``V_Ñ'``.  Together with ``Ñ' >= 1`` (condition 7a compares with ``V_Ñ'``):

    ``1 <= M' <= min(N - 1, min over groups with M_g >= 1 of M_g)``,

and ``M' <= M`` when no group has ``M_g >= 1`` (conventions note: for ``M = 0`` the theorem is
not applied).  With one horizon for every group this is ``1 <= M' <= min(M, N - 1)``: ``M = N``
is certified with ``M' <= N - 1`` (``Ñ' = 1`` at ``M' = N - 1``).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["AdmissibleHorizons", "admissible_horizons"]


@dataclass(frozen=True)
class AdmissibleHorizons:
    """The constraint horizons ``M'`` Theorem 1 may use for one problem, and why.

    Attributes
    ----------
    N, M : int
        The problem's horizons.
    M_max : int
        The largest admissible ``M'`` (0: none is admissible).
    reason : str
        Why ``M_max`` is what it is (which bound is active), in words.
    """

    N: int
    M: int
    M_max: int
    reason: str

    @property
    def values(self) -> tuple[int, ...]:
        """The admissible ``M' = 1 .. M_max``."""
        return tuple(range(1, self.M_max + 1))

    @property
    def applicable(self) -> bool:
        """Whether any ``M'`` is admissible."""
        return self.M_max >= 1


def admissible_horizons(problem) -> AdmissibleHorizons:
    """The admissible ``M'`` of a (linear or nonlinear) problem with resolved group ``horizons``.

    Parameters
    ----------
    problem : MPCProblem or NonlinearProblem

    Returns
    -------
    AdmissibleHorizons
    """
    N, M = problem.N, problem.M
    names = [g.name for g in problem.constraints.state_groups]
    active = [(h, name) for h, name in zip(problem.horizons, names, strict=True) if h >= 1]
    if N < 2:
        return AdmissibleHorizons(N, M, 0, f"Theorem 1 needs N >= 2 (N = {N})")
    if not active:
        if M < 1:
            return AdmissibleHorizons(
                N, M, 0, "M = 0: no constraint horizon, Theorem 1 is not applied"
            )
        M_max = min(M, N - 1)
        why = "M' <= N - 1" if M_max == N - 1 else "M' <= M"
        return AdmissibleHorizons(N, M, M_max, f"no state group is active; {why}")
    h_min, g_min = min(active)
    M_max = min(N - 1, h_min)
    if M_max == N - 1 and h_min >= N - 1:
        why = f"M' <= N - 1 = {N - 1} (Ñ' >= 1)"
        if M == N:
            why += "; M = N is certified with Ñ' >= 1"
    elif len({h for h, _ in active}) > 1 or h_min != M:
        why = f"per-group horizons: group '{g_min}' has horizon {h_min}, so M' <= {h_min}"
    else:
        why = f"M' <= M = {M}"
    return AdmissibleHorizons(N, M, M_max, why)

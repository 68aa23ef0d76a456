"""The discrete-time CBF forms of the MPC-DCBF literature: relaxed decay rates, higher order.

Both are affine barriers ``h(x) = c.x + d`` (subclasses of :class:`AffineCBF`, so they sit in
``Constraints.barriers`` with their own ``horizon`` and are reported by the value of ``h``),
imposed on the constraint horizon with the index convention of ``docs/theory.md``: the
condition of step ``i`` couples ``x(i)`` and ``x(i+1)``, ``i = 0 .. M_g - 1``.

* :class:`RelaxedCBF`: ``h(x(i+1)) >= omega_i (1 - gamma) h(x(i))`` with a decision variable
  ``omega_i >= 0`` per step (``omega="step"``) or one per barrier (``omega="barrier"``),
  penalised in the cost.  ``penalty_form="scaled"`` (both paths) penalises
  ``p ((1 - gamma) h(x(i)))^2 (omega_i - 1)^2``: with the lifted variable
  ``s_i = omega_i (1 - gamma) h(x(i))`` the condition is ``h(x(i+1)) >= s_i``, ``s_i >= 0``, and
  the penalty ``p (s_i - (1 - gamma) h(x(i)))^2`` is a convex quadratic, so the QP path carries
  an omega at every constrained step.  ``penalty_form="omega"`` penalises ``p (omega_i - 1)^2``
  with ``omega_i`` itself a variable (bilinear: the NLP path only), as does
  ``omega="barrier"``.  Safety: ``h(x(i+1)) >= 0`` whenever ``h(x(i)) >= 0`` (``docs/cbf_forms.md``).
* :class:`HigherOrderCBF`: for a barrier of relative degree ``r >= 2`` (``h(x(i+1))`` does not
  depend on ``u(i)``), the cascade ``psi_0 = h``,
  ``psi_j(x) = psi_{j-1}(A x + B u) - (1 - gamma_j) psi_{j-1}(x)``, ``j = 1 .. r - 1``, is affine
  in ``x`` alone while ``c_{j-1} B = 0``; the MPC imposes
  ``psi_{r-1}(x(i+1)) >= (1 - gamma_r) psi_{r-1}(x(i))``, i.e. ``psi_r >= 0``, an affine
  DCBF condition on ``psi_{r-1}`` (:func:`cbf_condition`).  ``h`` stays ``>= 0`` along a loop
  that keeps it when ``psi_j(x(0)) >= 0`` for ``j = 0 .. r - 1`` (:meth:`HigherOrderCBF.admissible`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chmpc._validation import as_scalar
from chmpc.errors import ConfigurationError
from chmpc.model.constraints import AffineCBF

__all__ = [
    "RelaxedCBF",
    "HigherOrderCBF",
    "cbf_condition",
    "relaxed_barriers",
    "check_barrier_forms",
    "OMEGA_MODES",
    "PENALTY_FORMS",
]

#: ``omega`` of a :class:`RelaxedCBF`: one decision variable per step, or one per barrier.
OMEGA_MODES = ("step", "barrier")
#: ``penalty_form`` of a :class:`RelaxedCBF` (see the module docstring).
PENALTY_FORMS = ("scaled", "omega")


@dataclass(frozen=True, eq=False)
class RelaxedCBF(AffineCBF):
    """An affine DCBF with a relaxed decay rate: ``h(x(i+1)) >= omega_i (1 - gamma) h(x(i))``.

    Parameters
    ----------
    c, d, gamma, horizon, name :
        As for :class:`AffineCBF` (``gamma < 1``: with ``gamma = 1`` there is nothing to relax).
    penalty : float
        ``p > 0``, the weight of the decay-rate penalty.
    omega : {"step", "barrier"}
        One ``omega_i`` per constrained step, or one ``omega`` for all of this barrier's steps
        (the NLP path only).
    penalty_form : {"scaled", "omega"}
        ``"scaled"``: ``p ((1 - gamma) h(x(i)))^2 (omega_i - 1)^2`` (convex; QP and NLP);
        ``"omega"``: ``p (omega_i - 1)^2`` (bilinear; the NLP path only).
    """

    penalty: float = 1.0
    omega: str = "step"
    penalty_form: str = "scaled"

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.soft is not None:
            raise ConfigurationError(
                f"{self.name}.soft: a relaxed CBF is already relaxed by its omega; it cannot be"
                " soft as well"
            )
        if self.gamma >= 1.0:
            raise ConfigurationError(
                f"{self.name}.gamma: a relaxed CBF needs gamma < 1 (with gamma = 1 the"
                " condition h(x(i+1)) >= 0 has no decay rate to relax)"
            )
        p = as_scalar(f"{self.name}.penalty", self.penalty)
        if not p > 0.0:
            raise ConfigurationError(f"{self.name}.penalty: must be > 0, got {p}")
        object.__setattr__(self, "penalty", p)
        if self.omega not in OMEGA_MODES:
            raise ConfigurationError(
                f"{self.name}.omega: expected 'step' or 'barrier', got {self.omega!r}"
            )
        if self.penalty_form not in PENALTY_FORMS:
            raise ConfigurationError(
                f"{self.name}.penalty_form: expected 'scaled' or 'omega', got {self.penalty_form!r}"
            )

    @property
    def convex(self) -> bool:
        """Whether the condition and its penalty are a convex QP (one lifted omega per step)."""
        return self.omega == "step" and self.penalty_form == "scaled"


@dataclass(frozen=True, eq=False)
class HigherOrderCBF(AffineCBF):
    """A higher-order affine DCBF for a barrier ``h(x) = c.x + d`` of relative degree ``>= r``.

    Parameters
    ----------
    c, d, horizon, name, soft :
        As for :class:`AffineCBF`.
    gammas : sequence of float
        ``gamma_1 .. gamma_r`` (``r = len(gammas) >= 2``), each in ``(0, 1]``; ``gamma`` is set
        to ``gamma_r``, the rate of the condition the MPC imposes on ``psi_{r-1}``.
    """

    gamma: float = 1.0
    gammas: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        try:
            gammas = tuple(as_scalar(f"{self.name}.gammas", g) for g in self.gammas)
        except TypeError:
            raise ConfigurationError(
                f"{self.name}.gammas: expected a sequence of decay rates, got"
                f" {type(self.gammas).__name__}"
            ) from None
        if len(gammas) < 2:
            raise ConfigurationError(
                f"{self.name}.gammas: a higher-order CBF needs r >= 2 decay rates (one per"
                f" level of the cascade), got {len(gammas)}; use AffineCBF for r = 1"
            )
        for j, g in enumerate(gammas, 1):
            if not 0.0 < g <= 1.0:
                raise ConfigurationError(
                    f"{self.name}.gammas: gamma_{j} must satisfy 0 < gamma <= 1, got {g}"
                )
        object.__setattr__(self, "gammas", gammas)
        object.__setattr__(self, "gamma", gammas[-1])
        super().__post_init__()

    @property
    def order(self) -> int:
        """``r``, the number of levels of the cascade."""
        return len(self.gammas)

    def cascade(self, A: np.ndarray, B: np.ndarray) -> list[tuple[np.ndarray, float]]:
        """``(c_j, d_j)`` of ``psi_j(x) = c_j.x + d_j`` for ``j = 0 .. r - 1``.

        ``c_j = (A' - (1 - gamma_j) I) c_{j-1}``, ``d_j = gamma_j d_{j-1}``.

        Raises
        ------
        ConfigurationError
            When ``c_{j-1} B != 0`` for some ``j <= r - 1``: then ``psi_j`` depends on the input
            and the barrier's relative degree is below ``r``.
        """
        A, B = np.asarray(A, float), np.asarray(B, float)
        out = [(self.c.copy(), float(self.d))]
        scale = max(1.0, float(np.abs(B).max(initial=0.0)))
        for j in range(1, self.order):
            c, d = out[-1]
            cB = c @ B
            if np.abs(cB).max(initial=0.0) > 1e-10 * scale * max(1.0, np.abs(c).max()):
                raise ConfigurationError(
                    f"{self.name}: psi_{j - 1} depends on the input at the next step"
                    f" (c_{j - 1} B = {np.array2string(cB, precision=3)}), so the relative degree"
                    f" is {j} < r = {self.order}; use {j} decay rate(s) (r = 1: AffineCBF)"
                )
            keep = 1.0 - self.gammas[j - 1]
            out.append((A.T @ c - keep * c, self.gammas[j - 1] * d))
        return out

    def psi_values(self, A: np.ndarray, B: np.ndarray, X: np.ndarray) -> np.ndarray:
        """``psi_0 .. psi_{r-1}`` at the rows of ``X``: an array (T, r) (or (r,) for one state)."""
        X = np.asarray(X, dtype=float)
        vals = [X @ c + d for c, d in self.cascade(A, B)]
        return np.stack(vals, axis=-1)

    def admissible(self, A: np.ndarray, B: np.ndarray, x0: np.ndarray, tol: float = 0.0) -> bool:
        """Whether ``psi_j(x0) >= -tol`` for ``j = 0 .. r - 1`` (where the cascade keeps h >= 0)."""
        return bool((self.psi_values(A, B, x0) >= -tol).all())


def cbf_condition(bar: AffineCBF, A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, float, float]:
    """``(c, d, gamma)`` of the affine condition ``g(x(i+1)) >= (1 - gamma) g(x(i))`` imposed.

    ``g = h`` for an :class:`AffineCBF` (and the fixed-rate part of a :class:`RelaxedCBF`),
    ``g = psi_{r-1}`` with ``gamma = gamma_r`` for a :class:`HigherOrderCBF`.
    """
    if isinstance(bar, HigherOrderCBF):
        c, d = bar.cascade(A, B)[-1]
        return c, d, bar.gamma
    return bar.c, bar.d, bar.gamma


def relaxed_barriers(constraints) -> tuple[RelaxedCBF, ...]:
    """The :class:`RelaxedCBF` groups of a constraints container."""
    return tuple(b for b in constraints.barriers if isinstance(b, RelaxedCBF))


def check_barrier_forms(constraints, A: np.ndarray, B: np.ndarray) -> None:
    """Raise :class:`ConfigurationError` where a higher-order CBF's relative degree is too low."""
    for b in constraints.barriers:
        if isinstance(b, HigherOrderCBF):
            b.cascade(A, B)

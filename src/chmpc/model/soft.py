"""Soft constraints: the penalty of a state, output or barrier group that may be violated.

A soft group gets one slack ``s >= 0`` per row and predicted step: its rows read
``a'z <= b + s`` and the cost gains ``l1 * s + l2 * s**2`` per slack.  With ``l1`` above the
exact-penalty threshold (the largest multiplier of the group's rows in the hard problem) the
soft problem has the hard problem's solution whenever the hard problem is feasible; the
quadratic term alone (``l1 = 0``) never is exact.  See ``docs/soft_constraints.md``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from chmpc._validation import as_scalar
from chmpc.errors import ConfigurationError

__all__ = ["SOFT_L2_MIN", "Soft", "as_soft"]

#: A soft group with ``l2 = 0`` (a pure L1 penalty) is given this quadratic weight in the QP,
#: so that the QP's Hessian stays positive definite.  At a solution with ``s = 0`` its gradient
#: is zero, so the exact-penalty property is unchanged; where a slack is used, it moves the
#: solution by a relative ``O(SOFT_L2_MIN * s / l1)``.
SOFT_L2_MIN = 1e-6


@dataclass(frozen=True)
class Soft:
    """The penalty of a soft constraint group: ``l1 * s + l2 * s**2`` per slack ``s >= 0``.

    Parameters
    ----------
    l1 : float
        Weight of the linear (exact) penalty, ``>= 0``.
    l2 : float
        Weight of the quadratic penalty, ``>= 0``.  At least one of the two must be positive.

    Notes
    -----
    The QP uses ``max(l2, SOFT_L2_MIN)`` (see :data:`SOFT_L2_MIN`) as the quadratic weight.
    """

    l1: float = 0.0
    l2: float = 0.0

    def __post_init__(self) -> None:
        self.check("soft")

    def check(self, where: str) -> Soft:
        """Validate the weights; errors name ``where`` (e.g. ``"velocity.soft"``)."""
        l1 = as_scalar(f"{where}.l1", self.l1)
        l2 = as_scalar(f"{where}.l2", self.l2)
        for key, v in (("l1", l1), ("l2", l2)):
            if v < 0:
                raise ConfigurationError(f"{where}.{key}: must be >= 0, got {v}")
        if l1 == 0 and l2 == 0:
            raise ConfigurationError(
                f"{where}: a soft group needs a positive weight (l1 > 0 and/or l2 > 0); with both"
                " zero a violation would cost nothing"
            )
        object.__setattr__(self, "l1", l1)
        object.__setattr__(self, "l2", l2)
        return self

    @property
    def l2_qp(self) -> float:
        """The quadratic weight the QP uses: ``max(l2, SOFT_L2_MIN)``."""
        return max(self.l2, SOFT_L2_MIN)

    def penalty(self, s: float) -> float:
        """``l1 * s + l2 * s**2`` for a slack ``s >= 0`` (the user's weights)."""
        return self.l1 * s + self.l2 * s * s

    def to_dict(self) -> dict[str, float]:
        """``{"l1": .., "l2": ..}``."""
        return {"l1": self.l1, "l2": self.l2}


def as_soft(value: Any, where: str) -> Soft | None:
    """``None``, a :class:`Soft`, or a dict ``{"l1": .., "l2": ..}`` as a checked :class:`Soft`."""
    if value is None:
        return None
    if isinstance(value, Soft):
        return value.check(where)
    if isinstance(value, dict):
        unknown = sorted(set(value) - {"l1", "l2"})
        if unknown:
            raise ConfigurationError(f"{where}.{unknown[0]}: unknown key (allowed: l1, l2)")
        soft = object.__new__(Soft)  # checked below, with errors that name ``where``
        object.__setattr__(soft, "l1", value.get("l1", 0.0))
        object.__setattr__(soft, "l2", value.get("l2", 0.0))
        return soft.check(where)
    raise ConfigurationError(
        f"{where}: expected Soft(l1=.., l2=..) or a dict of l1, l2, got {type(value).__name__}"
    )

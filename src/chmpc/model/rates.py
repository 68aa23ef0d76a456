"""Input rates ``du(i) = u(i) - u(i-1)``: box constraints at every step (an input-type constraint).

``u(-1)`` is the input applied before the measured state: part of the controller's state
(``ConstraintHorizonMPC.u_prev``, see ``docs/input_rates.md``).  The rate penalty is
``QuadraticCost.Rdu``; the box :class:`InputRateBox` holds at every predicted step
``i = 0 .. N-1``, the first one against ``u(-1)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from chmpc._validation import as_vector
from chmpc.errors import ConfigurationError
from chmpc.model.systems import bounded_vector

__all__ = ["InputRateBox", "as_u_prev"]


@dataclass(frozen=True, eq=False)
class InputRateBox:
    """Elementwise bounds ``lower <= u(i) - u(i-1) <= upper`` at every step ``i = 0 .. N-1``.

    Parameters
    ----------
    lower, upper : array_like, shape (m,)
        Bounds on the change of each input per step; ``-inf`` / ``inf`` leave a component
        unbounded.  ``lower <= 0 <= upper`` is required (an input must be able to stay put).
    """

    lower: np.ndarray
    upper: np.ndarray

    def __post_init__(self) -> None:
        lo = as_vector("input_rates.lower", self.lower, allow_inf=True)
        hi = as_vector("input_rates.upper", self.upper, len(lo), allow_inf=True)
        for i in range(len(lo)):
            if lo[i] > 0:
                raise ConfigurationError(
                    f"input_rates.lower: entry {i} is {lo[i]} > 0 (the input could never stay put)"
                )
            if hi[i] < 0:
                raise ConfigurationError(
                    f"input_rates.upper: entry {i} is {hi[i]} < 0 (the input could never stay put)"
                )
        lo.setflags(write=False)
        hi.setflags(write=False)
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    @property
    def n_u(self) -> int:
        """Input dimension."""
        return self.lower.shape[0]


def as_u_prev(value, m: int) -> np.ndarray:
    """``u(-1)`` as a finite vector of ``m`` inputs, bounded as states are (``1e100``)."""
    return bounded_vector("u_prev", value, m)

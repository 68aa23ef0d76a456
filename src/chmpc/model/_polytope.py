"""What the polytope groups share: ``H z <= h``, checked once (internal)."""

from __future__ import annotations

import numpy as np

from chmpc._validation import as_int, as_matrix, as_name, as_vector
from chmpc.model.soft import as_soft

__all__ = ["HalfSpaces", "frozen"]


def frozen(arr: np.ndarray) -> np.ndarray:
    """``arr``, read-only."""
    arr.setflags(write=False)
    return arr


class HalfSpaces:
    """Mixin of the frozen polytope dataclasses (``H``, ``h``, ``name``; ``horizon``, ``soft``).

    ``_check()`` validates and freezes ``H`` and ``h`` (errors name ``<name>.H``), the optional
    group horizon and the soft penalty (when the class has those fields).
    """

    def _check(self) -> None:
        as_name(f"{type(self).__name__}.name", self.name)
        H = as_matrix(f"{self.name}.H", self.H)
        h = as_vector(f"{self.name}.h", self.h, H.shape[0])
        object.__setattr__(self, "H", frozen(H))
        object.__setattr__(self, "h", frozen(h))
        if getattr(self, "horizon", None) is not None:
            object.__setattr__(self, "horizon", as_int(f"{self.name}.horizon", self.horizon, 0))
        if hasattr(self, "soft"):
            object.__setattr__(self, "soft", as_soft(self.soft, f"{self.name}.soft"))

    def violation(self, Z: np.ndarray) -> np.ndarray:
        """Largest violation ``max(H z - h)`` for each row of ``Z`` (<= 0 means inside)."""
        return (np.atleast_2d(Z) @ self.H.T - self.h).max(axis=1)

"""The :class:`Controller` protocol: what a closed loop needs of a controller."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

from chmpc.model.constraints import Constraints
from chmpc.model.cost import QuadraticCost
from chmpc.model.systems import LinearSystem

__all__ = ["Controller"]


@runtime_checkable
class Controller(Protocol):
    """What :func:`simulate` needs of a controller (every chmpc controller provides it)."""

    system: LinearSystem
    cost: QuadraticCost
    constraints: Constraints
    name: str

    def solve(self, x) -> Any:
        """Return an object with ``status``, ``ok``, ``u``, ``inputs``, ``value``, ``solve_time``, ``iterations``."""

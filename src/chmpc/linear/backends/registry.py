"""The backends by name (:data:`SOLVERS`) and :func:`make_backend`.

* ``"daqp"`` (default): DAQP, a dual active-set solver, on the condensed QP.
* ``"qpmad"``: qpmad (Goldfarb-Idnani) on the condensed QP (optional ``pyqpmad``).
* ``"osqp"``: OSQP on the sparse QP, for cross-checks.
* ``"piqp"``: PIQP (interior point) on the sparse QP, for long horizons (the default beyond
  :data:`~chmpc.linear.sizes.CONDENSED_MAX_VARIABLES`).

The default was chosen by measurement (``bench/bench_solve.py``; numbers in the README).
"""

from __future__ import annotations

from typing import Any

from chmpc.errors import ConfigurationError
from chmpc.linear.backends.base import Backend
from chmpc.linear.backends.daqp import DAQPBackend
from chmpc.linear.backends.osqp import OSQPBackend
from chmpc.linear.backends.piqp import PIQPBackend
from chmpc.linear.backends.qpmad import QPMADBackend
from chmpc.model.problem import MPCProblem

__all__ = ["DEFAULT_SOLVER", "SOLVERS", "make_backend"]

DEFAULT_SOLVER = "daqp"
SOLVERS: dict[str, type[Backend]] = {
    "daqp": DAQPBackend,
    "qpmad": QPMADBackend,
    "osqp": OSQPBackend,
    "piqp": PIQPBackend,
}


def make_backend(name: str, problem: MPCProblem, options: dict[str, Any] | None = None) -> Backend:
    """Return a backend by name, set up for ``problem``.

    Parameters
    ----------
    name : str
        One of :data:`SOLVERS` (``"daqp"``, ``"qpmad"``, ``"osqp"``, ``"piqp"``).
    problem : MPCProblem
    options : dict, optional
        Solver settings; unknown keys raise :class:`ConfigurationError`.

    Returns
    -------
    Backend
    """
    if not isinstance(name, str) or name not in SOLVERS:  # str first: [..] is unhashable
        raise ConfigurationError(
            f"solver: unknown solver {name!r} (choose from {', '.join(sorted(SOLVERS))})"
        )
    return SOLVERS[name](problem, options)

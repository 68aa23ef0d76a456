"""How big a QP a horizon makes, which formulation a long horizon gets, and what cannot fit.

Before anything is built, the size of the problem is estimated from ``N``, ``n``, ``m`` and
the number of constraint rows:

* with ``solver=None`` (the default of :class:`~chmpc.linear.controller.ConstraintHorizonMPC`)
  the condensed QP and DAQP are used up to :data:`CONDENSED_MAX_VARIABLES` decision
  variables (``N m``), the sparse QP and PIQP beyond (the controller's ``solver_note`` says so;
  :data:`LONG_HORIZON_SOLVER`, chosen by ``bench/bench_long_solvers.py``);
  an explicitly chosen solver is always used; a problem with a relaxed CBF keeps the
  condensed QP (the sparse one does not carry its lifted omegas);
* a horizon whose estimated memory exceeds the machine's physical memory is a
  :class:`~chmpc.errors.ConfigurationError` that names ``N``, raised before any allocation.
"""

from __future__ import annotations

import os

from chmpc.errors import ConfigurationError
from chmpc.linear.backends.registry import DEFAULT_SOLVER, SOLVERS
from chmpc.linear.condensed import condensed_bytes, theta_layout
from chmpc.linear.sparse import sparse_bytes
from chmpc.model.cbf_forms import RelaxedCBF
from chmpc.model.problem import MPCProblem

__all__ = [
    "CONDENSED_MAX_VARIABLES",
    "LONG_HORIZON_SOLVER",
    "SPARSE_SOLVERS",
    "choose_solver",
    "memory_limit",
]

#: With ``solver=None``, problems with more decision variables ``N m`` use the sparse QP.
#: Measured (``python bench/bench_long_solvers.py --crossover``, paper, M = 5, a 200-step loop
#: with the build): DAQP on the condensed QP 1.20 s and PIQP on the sparse QP 1.27 s at
#: N = 300 (600 variables), 3.42 s and 1.59 s at N = 400, 28.8 s and 2.4 s at N = 800.
CONDENSED_MAX_VARIABLES = 600

#: The backends that solve the sparse QP (the others solve the condensed QP).
SPARSE_SOLVERS = frozenset({"osqp", "piqp"})

#: The backend of ``solver=None`` beyond :data:`CONDENSED_MAX_VARIABLES`: PIQP's interior
#: point took 9-11 iterations at every N from 1e3 to 1e5 (time linear in N), OSQP's ADMM
#: thousands (``python bench/bench_long_solvers.py``, docs/solvers.md).
LONG_HORIZON_SOLVER = "piqp"

_FALLBACK_MEMORY = 8 * 2**30


def memory_limit() -> int:
    """The physical memory of this machine in bytes (8 GiB when the system does not say)."""
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, OSError, ValueError):  # pragma: no cover - platform dependent
        return _FALLBACK_MEMORY


def _rows(problem: MPCProblem) -> tuple[int, int, int]:
    """General rows of the condensed QP, constraint rows per step of the sparse QP, and slacks."""
    cons, N = problem.constraints, problem.N
    ph, bh, oh = cons.split(problem.horizons)
    per_step = sum(p.G.shape[0] for p in cons.input_polytopes)
    if cons.input_rates is not None:
        per_step += 2 * problem.n_u
    rows = N * per_step
    slacks = 0
    for poly, hor in zip(cons.state_polytopes + cons.output_polytopes, ph + oh, strict=True):
        rows += hor * poly.H.shape[0]
        per_step += poly.H.shape[0]
        slacks += hor * poly.H.shape[0] if poly.soft is not None else 0
    for bar, hor in zip(cons.barriers, bh, strict=True):
        rows += hor
        per_step += 1
        # a soft barrier's slacks, a relaxed one's lifted omegas (both one per step)
        slacks += hor if bar.soft is not None or isinstance(bar, RelaxedCBF) else 0
    rows += sum(t.H.shape[0] for t in cons.terminal_polytopes)
    return rows, per_step, slacks


def _gib(b: int) -> str:
    return f"{b / 2**30:.3g} GiB" if b >= 2**30 else f"{b / 2**20:.3g} MiB"


def choose_solver(problem: MPCProblem, solver: str | None, options: dict | None) -> tuple[str, str]:
    """Return ``(solver name, note)`` for ``problem``; raise when it cannot fit in memory.

    Parameters
    ----------
    problem : MPCProblem
    solver : str or None
        ``None``: chmpc chooses (the default solver, or the sparse one for long horizons, see
        the module docstring).  Options without a solver name are the default solver's.
    options : dict or None

    Returns
    -------
    (str, str)
        The backend name and a note for the user (empty unless chmpc switched formulations).

    Raises
    ------
    ConfigurationError
        Unknown solver, or a horizon that needs more memory than the machine has (names N).
    """
    if solver is not None and (not isinstance(solver, str) or solver not in SOLVERS):
        raise ConfigurationError(
            f"solver: unknown solver {solver!r} (choose from {', '.join(sorted(SOLVERS))})"
        )
    N, n, m = problem.N, problem.n_x, problem.n_u
    rows, per_step, slacks = _rows(problem)
    n_var = N * m + slacks
    note = ""
    if solver is None:
        solver = DEFAULT_SOLVER
        relaxed = any(isinstance(b, RelaxedCBF) for b in problem.constraints.barriers)
        if n_var > CONDENSED_MAX_VARIABLES and not options and not relaxed:
            solver = LONG_HORIZON_SOLVER
            note = (
                f"solver {solver} (sparse QP) chosen for N = {N}: the condensed QP would have "
                f"{n_var} variables (> {CONDENSED_MAX_VARIABLES}); pass a solver to override"
            )
    n_theta = theta_layout(problem).size
    need = (
        sparse_bytes(n, m, N, per_step)
        if solver in SPARSE_SOLVERS
        else condensed_bytes(n, m, N, rows, n_theta, slacks)
    )
    limit = memory_limit()
    if need > limit:
        form = "sparse" if solver in SPARSE_SOLVERS else "condensed"
        hint = (
            ""
            if solver in SPARSE_SOLVERS
            else f"; the sparse formulation (solver '{LONG_HORIZON_SOLVER}') needs far less"
        )
        raise ConfigurationError(
            f"N: a horizon of {N} steps needs about {_gib(need)} of memory for the {form} QP "
            f"with solver '{solver}', more than this machine's {_gib(limit)}{hint}"
        )
    return solver, note

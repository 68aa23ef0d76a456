"""The interface of a QP solver backend and the checks of its options.

A backend is set up once for an :class:`~chmpc.model.problem.MPCProblem` and then solves it
for a sequence of measured states ``x0``, warm-starting from the previous solve.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from chmpc._validation import as_int, as_scalar
from chmpc.control.status import STATUS_OF_CODE, SolveStatus
from chmpc.errors import ConfigurationError
from chmpc.linear.check import CHECK_TOL, CondensedCheck
from chmpc.linear.condensed import CondensedQP
from chmpc.model.problem import MPCProblem

__all__ = ["BackendResult", "OptionSpec", "Backend", "BoundSolve"]

_BIG = 1e30  # DAQP's notion of an infinite bound


class BackendResult(NamedTuple):
    """Raw result of a backend solve: the flat input sequence or ``None``.

    ``fval`` is ``0.5 U'HU + f'U`` of the condensed QP when the backend reports it (else None).
    """

    status: SolveStatus
    U: np.ndarray | None
    iterations: int
    raw_status: str
    fval: float | None = None
    z: np.ndarray | None = None  # the whole solution of a sparse backend (inputs and states)


OptionSpec = Callable[[str, Any], Any]

#: ``() -> (code, fval, iterations, text)``: a condensed backend's bound solve (``bind``).
BoundSolve = Callable[[], tuple[int, float | None, int, str]]


def _real(lower: float | None = None, upper: float | None = None, *, strict: bool = False):
    """Spec of a finite real option, ``>= lower`` (``> lower`` if strict) and ``< upper``."""

    def check(key: str, value: Any) -> float:
        v = as_scalar(key, value)
        if lower is not None and (v <= lower if strict else v < lower):
            raise ConfigurationError(f"{key}: must be {'>' if strict else '>='} {lower}, got {v}")
        if upper is not None and v >= upper:
            raise ConfigurationError(f"{key}: must be < {upper}, got {v}")
        return v

    return check


def _integer(minimum: int | None = None, maximum: int | None = None, *, bools: bool = False):
    """Spec of an integer option in ``[minimum, maximum]`` (booleans only if ``bools``)."""

    def check(key: str, value: Any) -> int:
        if bools and isinstance(value, (bool, np.bool_)):
            return int(value)
        v = as_int(key, value, minimum)
        if maximum is not None and v > maximum:
            raise ConfigurationError(f"{key}: must be <= {maximum}, got {v}")
        return v

    return check


def _flag(key: str, value: Any) -> bool:
    """Spec of an on/off option: a boolean (or the integer 0 or 1)."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)) and value in (0, 1):
        return bool(value)
    raise ConfigurationError(f"{key}: expected a boolean, got {value!r}")


class Backend(ABC):
    """A QP solver set up for one MPC problem.

    Subclasses implement :meth:`solve`; ``options`` are solver settings checked against
    :attr:`option_specs` (name -> check of type and range), so that a misspelt option or a
    value of the wrong type is an error that names the option, not a silent no-op or an
    error from inside the solver library.  :attr:`option_names` is the set of spec names.
    """

    name: str = ""
    option_specs: dict[str, OptionSpec] = {}
    option_names: frozenset[str] = frozenset()
    defaults: dict[str, Any] = {}

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        cls.option_names = frozenset(cls.option_specs)

    def __init__(self, problem: MPCProblem, options: dict[str, Any] | None = None):
        options = dict(options or {})
        unknown = sorted(set(options) - self.option_names)
        if unknown:
            raise ConfigurationError(
                f"solver_options: unknown option(s) {', '.join(unknown)} for solver '{self.name}'"
                f" (known: {', '.join(sorted(self.option_names))})"
            )
        options = self.check_options(options)
        self.problem = problem
        self.options = {**self.defaults, **options}

    @classmethod
    def check_options(cls, options: dict[str, Any], where: str = "solver_options") -> dict:
        """Return ``options`` with each value checked and converted by its spec.

        Every name must be in :attr:`option_names`; a bad value raises
        :class:`ConfigurationError` naming ``"{where}.{name}"``.
        """
        return {k: cls.option_specs[k](f"{where}.{k}", v) for k, v in options.items()}

    @abstractmethod
    def solve(self, x0: np.ndarray) -> BackendResult:
        """Solve the problem at measured state ``x0``."""

    def reset(self) -> None:  # noqa: B027 - optional hook
        """Forget any warm-start information."""


class _CondensedBackend(Backend):
    """Shared set-up of the backends that solve the condensed QP (DAQP, qpmad).

    The solver reads one *data vector* (its linear term and right-hand sides, in its own
    layout) that is ``data_map @ theta``, one product: :attr:`data_map` has one row per entry
    and the columns of ``theta = [1; x0; u_prev; rho]`` (``[1; x0]`` without input rates and
    reference, see :class:`~chmpc.linear.condensed.ThetaLayout`).
    :meth:`bind` returns the solver's lowest-overhead call over two buffers that the caller
    owns: it reads the data vector and writes the solution ``U`` in place.  chmpc's lean path
    (:mod:`chmpc.linear.kernel`) owns those buffers and checks every solution;
    :meth:`solve` is the plain one-state entry (own buffers, same check).

    Attributes
    ----------
    data_map : ndarray (d, n_theta)
    f_slice : slice
        Where the linear term ``f = F x0`` lies in the data vector.
    check : CondensedCheck
        The solution check (:mod:`chmpc.linear.check`).
    """

    data_map: np.ndarray
    f_slice: slice
    reports_fval: bool = False  # whether the bound solve returns 0.5 U'HU + f'U

    def __init__(self, problem: MPCProblem, options=None, qp: CondensedQP | None = None):
        super().__init__(problem, options)
        self.qp = qp if qp is not None and qp.problem is problem else CondensedQP(problem)
        self.check = CondensedCheck(self.qp)
        self._own: tuple | None = None

    @abstractmethod
    def bind(self, data: np.ndarray, z: np.ndarray) -> BoundSolve:
        """The lowest-overhead solve over the buffers ``data`` (read) and ``z`` (written).

        The returned callable takes no argument and returns ``(code, fval, iterations, text)``:
        ``code`` indexes :data:`~chmpc.control.status.STATUS_OF_CODE` (0: optimal, ``z`` holds
        the solution, not yet checked), ``fval`` is ``0.5 U'HU + f'U`` when the solver
        reports it (else ``None``) and ``text`` the solver's own status
        (``Solution.raw_status``).
        """

    def bind_rows(self):
        """A loop that solves at every row of a data matrix, or ``None`` (not offered).

        ``loop(D, timed=True, counts=True, views=None) -> (codes, fvals, Z, iterations, times)``
        (``views``: the rows' ``f`` and ``bupper`` views where the caller made them): row ``k``
        of ``D`` (one data vector per row, in the layout of :attr:`data_map`) is solved with the
        warm start of row ``k - 1``; ``Z[k]`` is its solution and ``fvals[k]`` the solver's
        objective value (both zero where the solve failed); ``times`` is the wall time of each
        solver call, ``None`` when ``timed`` is false, ``iterations`` ``None`` when ``counts``
        is false, and ``codes`` (the solver's status codes) ``None`` where every solve
        succeeded.  The numbers are those of :meth:`bind`'s
        call over the same data, row by row; where this is ``None`` the kernel copies each row
        into the bound call's buffer instead.
        """
        return None

    def bind_parts(self, data: np.ndarray, z: np.ndarray):
        """:meth:`bind`'s call in parts for a loop that makes it inline; ``None``: not offered.

        See :meth:`chmpc.linear.backends.daqp.DAQPBackend.bind_parts`.
        """
        return None

    def solve(self, x0: np.ndarray, theta: np.ndarray | None = None) -> BackendResult:
        """Solve at the measured state ``x0`` (warm-started); the solution is checked.

        ``theta``: the whole parameter vector (default ``[1; x0]``, without rates and reference).
        """
        if self._own is None:
            p = np.zeros(self.data_map.shape[1])
            p[0] = 1.0
            data, z = self.data_map @ p, np.zeros(self.qp.n_var)
            self._own = (p, data, z, self.bind(data, z))
        p, data, z, run = self._own
        if theta is None:
            p[1 : 1 + x0.shape[0]] = x0
        else:
            p[:] = theta
        np.dot(self.data_map, p, out=data)
        code, fval, iterations, text = run()
        if code == 0:
            viol = self.check.violation(p[1:], z)
            if not viol <= CHECK_TOL:
                code = 3 if viol != viol else 4  # NaN: a numerical error
                text += f" (solution check: scaled violation {viol:.3g} > {CHECK_TOL:g})"
        if code:
            self.reset()  # no warm start from a failed solve
            return BackendResult(STATUS_OF_CODE[code], None, iterations, text)
        return BackendResult(SolveStatus.OPTIMAL, z.copy(), iterations, text, fval)


def _finite(v) -> bool:
    return v is not None and bool(np.isfinite(v).all())

"""Nonlinear systems, nonlinear CBFs and the constraint-horizon NMPC (CasADi + IPOPT).

The nonlinear counterpart of :mod:`chmpc.systems`, :mod:`chmpc.constraints`,
:mod:`chmpc.problem` and :mod:`chmpc.controller`, with the same index conventions
(``docs/theory.md``, ``shared/notes/conventions.md``):

* inputs ``u(0|k) .. u(N-1|k)``, stage cost summed over ``i = 0 .. N-1`` (no terminal cost
  unless one is given);
* input constraints at every step ``i = 0 .. N-1``;
* a state polytope on the successor states ``x(1|k) .. x(M_g|k)``;
* a CBF (affine or nonlinear) imposes ``h(x(i+1|k)) >= (1 - gamma) h(x(i|k))`` for
  ``i = 0 .. M_g - 1``, so the first condition involves the measured state;
* every state group has its own horizon ``M_g`` (``None``: the problem's ``M``), and the
  ``n``-step tail problem that defines ``V_n`` keeps each group on its first
  ``max(0, n - (N - M_g))`` successor states.

Classes
-------
NonlinearSystem
    Discrete dynamics ``x+ = f(x, u)`` from a CasADi function or expression, or from
    continuous dynamics with a stated integrator (``"rk4"`` or ``"euler"`` with substeps).
NonlinearCost
    A general CasADi stage (and terminal) cost; :class:`~chmpc.cost.QuadraticCost` is the
    default and works unchanged.
NonlinearCBF
    A barrier ``h(x)`` given as a CasADi function or expression.
NonlinearConstraints
    Input box and polytopes, state polytopes, affine and nonlinear CBFs.
NonlinearProblem
    System, cost, constraints, ``N``, ``M``; :meth:`NonlinearProblem.tail` as in the core.
NonlinearMPC
    The controller: one NLP (multiple shooting, states as variables, ``x(0)`` a parameter)
    built once and solved by IPOPT through CasADi ``nlpsol``, warm-started from the shifted
    previous solution.  It plugs into :func:`chmpc.simulate` and :mod:`chmpc.analysis`.

IPOPT status mapping (:attr:`NonlinearMPC.STATUS_MAP`)
------------------------------------------------------
``Solve_Succeeded`` -> ``OPTIMAL``; ``Solved_To_Acceptable_Level`` -> ``OPTIMAL`` with
``info["acceptable"] = True`` (chmpc tightens ``acceptable_constr_viol_tol`` to ``1e-6``, so an
acceptable point satisfies every constraint, CBFs included, to ``1e-6``; the option
``accept_acceptable=False`` maps it to ``NUMERICAL_ERROR`` instead);
``Infeasible_Problem_Detected`` -> ``INFEASIBLE``; ``Maximum_Iterations_Exceeded``,
``Maximum_CpuTime_Exceeded`` and ``Maximum_WallTime_Exceeded`` -> ``MAX_ITER`` (a budget ran
out); every other status, an exception inside the solver call, or a non-finite result ->
``NUMERICAL_ERROR``.  A failed solve never returns an input: ``u``, ``inputs``, ``states`` and
``value`` are ``None`` and the closed loop's policy decides.
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._validation import as_int, as_matrix, as_scalar, as_vector
from .constraints import AffineCBF, Constraints, InputBox, InputPolytope, StatePolytope
from .controller import MPCControllerBase, Solution
from .cost import QuadraticCost
from .errors import ConfigurationError
from .problem import MPCProblem, ProblemBase, resolve_horizons
from .solvers import SolveStatus
from .systems import LinearSystem

__all__ = [
    "NonlinearSystem",
    "NonlinearCost",
    "NonlinearCBF",
    "NonlinearConstraints",
    "NonlinearProblem",
    "NonlinearMPC",
    "IPOPT_DEFAULTS",
]


def _casadi():
    """Import CasADi, or raise a ConfigurationError that says how to install it."""
    try:
        import casadi
    except ImportError:  # pragma: no cover - depends on the environment
        raise ConfigurationError(
            "casadi: the nonlinear extension needs CasADi (pip install 'chmpc[nonlinear]')"
        ) from None
    return casadi


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


def _is_symbolic(ca, v) -> bool:
    return isinstance(v, (ca.SX, ca.MX))


def _as_function(
    name: str,
    value,
    in_sizes: Sequence[int | None],
    out_size: int | None,
    *,
    in_names: Sequence[str],
    symbols: Sequence | None = None,
):
    """Turn a CasADi Function, an expression (with its symbols) or a callable into a Function.

    The result takes column vectors of the given sizes and returns one column of
    ``out_size`` rows.  An MX function that can be expanded is expanded to SX (faster
    evaluation, and the NLP can then be built in SX).
    """
    ca = _casadi()
    if isinstance(value, ca.Function):
        fn = value
    elif _is_symbolic(ca, value):
        if symbols is None or any(s is None for s in symbols):
            raise ConfigurationError(
                f"{name}: a CasADi expression needs its symbols ({', '.join(in_names)})"
            )
        try:
            fn = ca.Function(_fname(name), list(symbols), [value], list(in_names), ["out"])
        except RuntimeError as exc:
            raise ConfigurationError(
                f"{name}: could not build a function of {', '.join(in_names)} ({_first_line(exc)})"
            ) from None
    elif callable(value):
        if any(s is None for s in in_sizes):
            raise ConfigurationError(
                f"{name}: a Python callable needs the dimensions"
                f" ({' and '.join('n_' + n for n in in_names)})"
            )
        syms = [ca.SX.sym(n, int(s)) for n, s in zip(in_names, in_sizes, strict=True)]
        try:
            out = value(*syms)
            out = ca.vertcat(*out) if isinstance(out, (list, tuple)) else ca.SX(out)
            fn = ca.Function(_fname(name), syms, [out], list(in_names), ["out"])
        except Exception as exc:  # the user's code, evaluated on symbols
            raise ConfigurationError(
                f"{name}: calling it on CasADi symbols failed ({type(exc).__name__}:"
                f" {_first_line(exc)}); write it with casadi operations (ca.sin, ca.vertcat, ...)"
            ) from None
    else:
        raise ConfigurationError(
            f"{name}: expected a casadi.Function, a CasADi expression or a callable,"
            f" got {type(value).__name__}"
        )
    if fn.n_in() != len(in_names) or fn.n_out() < 1:
        raise ConfigurationError(
            f"{name}: expected a function of {len(in_names)} argument(s)"
            f" ({', '.join(in_names)}) with one output, got {fn.n_in()} input(s) and"
            f" {fn.n_out()} output(s)"
        )
    for k, (nm, size) in enumerate(zip(in_names, in_sizes, strict=True)):
        sz = fn.size_in(k)
        if sz[1] != 1 and sz[0] != 1:
            raise ConfigurationError(f"{name}: argument {nm} must be a vector, got shape {sz}")
        numel = sz[0] * sz[1]
        if size is not None and numel != size:
            raise ConfigurationError(f"{name}: argument {nm} has size {numel}, expected {size}")
    so = fn.size_out(0)
    if so[0] != 1 and so[1] != 1:
        raise ConfigurationError(f"{name}: its output must be a vector, got shape {so}")
    if out_size is not None and so[0] * so[1] != out_size:
        raise ConfigurationError(
            f"{name}: its output has size {so[0] * so[1]}, expected {out_size}"
        )
    if fn.is_a("MXFunction"):
        try:
            fn = fn.expand()
        except RuntimeError:  # not expandable (e.g. an embedded integrator): keep MX
            pass
    return fn


def _fname(name: str) -> str:
    """A valid CasADi function name made from a label (letters, digits, single underscores)."""
    out = re.sub(r"_+", "_", re.sub(r"[^A-Za-z0-9]", "_", name)).strip("_")
    return out if out[:1].isalpha() else f"f_{out}".rstrip("_")


def _iterations(stats: dict) -> int:
    """IPOPT's iteration count, checked against its iteration log.

    When IPOPT stops before iterating (e.g. ``Invalid_Option``) CasADi's ``iter_count`` is
    uninitialised; the log (``stats["iterations"]``, one entry per iterate) is then empty.
    """
    log = stats.get("iterations") or {}
    n_log = len(log.get("obj", ()) or ())
    try:
        it = int(stats.get("iter_count", 0))
    except (TypeError, ValueError):
        it = -1
    if 0 <= it <= max(n_log, 1) and (n_log or it == 0):
        return it
    return max(n_log - 1, 0)


def _eval_time(stats: dict) -> float:
    """Seconds IPOPT spent in CasADi's function evaluations (``t_wall_nlp_*``)."""
    return float(sum(v for k, v in stats.items() if k.startswith("t_wall_nlp_") and v == v))


def _casadi_error(exc: BaseException) -> str:
    """The informative lines of a CasADi error (no source paths, no option suggestions)."""
    keep = []
    for line in str(exc).splitlines():
        line = re.sub(r"^\.\.\./\S+:\d+: ", "", line.strip())
        if not line or line.startswith(("Error calling", "Did you mean", ">", "Use print_options")):
            continue
        keep.append(line)
    return "; ".join(keep[:2]) or type(exc).__name__


def _first_line(exc: BaseException) -> str:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[-1] if lines else type(exc).__name__


def _in_sizes(fn) -> list[int]:
    return [fn.size_in(k)[0] * fn.size_in(k)[1] for k in range(fn.n_in())]


def _check_state(n_x: int, x, name: str) -> np.ndarray:
    if (
        type(x) is np.ndarray
        and x.dtype == np.float64
        and x.shape == (n_x,)
        and math.isfinite(x.sum())
    ):
        return x.copy()
    return as_vector(name, x, n_x)


# ---------------------------------------------------------------------------------------------
# systems
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class NonlinearSystem:
    """A discrete-time system ``x(k+1) = f(x(k), u(k))`` given in CasADi.

    Parameters
    ----------
    f : casadi.Function or callable
        The discrete dynamics: a ``casadi.Function`` of ``(x, u)`` with one output of size
        ``n_x``, or a Python callable ``f(x, u)`` written with CasADi operations (then
        ``n_x`` and ``n_u`` are required).  For an expression use :meth:`from_expression`;
        for continuous dynamics :meth:`from_continuous`.
    n_x, n_u : int, optional
        State and input dimensions (read off a ``casadi.Function``).
    dt : float, optional
        Sampling time in seconds (plots, reports; the integrator of
        :meth:`from_continuous` uses it).
    discretization : str
        How ``f`` was obtained, e.g. ``"discrete"``, ``"rk4, 4 substeps of dt/4"``,
        ``"linear"``; kept for reports.

    Attributes
    ----------
    f : casadi.Function
        The discrete dynamics ``(x, u) -> x+`` (an MX function is expanded to SX if it can be).
    A, B : ndarray or None
        The matrices of a system built by :meth:`linear` (``None`` otherwise); :meth:`step`
        then uses them directly.

    Notes
    -----
    The target is the origin, as in the paper: ``f(0, 0) = 0`` is assumed (write the goal of a
    vehicle as the origin of shifted coordinates).  :meth:`step` evaluates ``f`` numerically;
    the NLP of :class:`NonlinearMPC` uses the very same function, so predictions and the
    nominal closed loop agree.
    """

    f: Any
    n_x: int | None = None
    n_u: int | None = None
    dt: float | None = None
    discretization: str = "discrete"
    A: np.ndarray | None = field(init=False, default=None, repr=False)
    B: np.ndarray | None = field(init=False, default=None, repr=False)

    def __post_init__(self) -> None:
        n_x = None if self.n_x is None else as_int("n_x", self.n_x, 1)
        n_u = None if self.n_u is None else as_int("n_u", self.n_u, 1)
        fn = _as_function("f", self.f, [n_x, n_u], n_x, in_names=("x", "u"))
        sizes = _in_sizes(fn)
        n_x, n_u = sizes[0], sizes[1]
        so = fn.size_out(0)
        if so[0] * so[1] != n_x:
            raise ConfigurationError(
                f"f: its output has size {so[0] * so[1]}, the state has size {n_x}"
            )
        if n_u < 1:
            raise ConfigurationError("f: the system needs at least one input")
        dt = None if self.dt is None else as_scalar("dt", self.dt)
        if dt is not None and dt <= 0:
            raise ConfigurationError(f"dt: must be positive, got {dt}")
        object.__setattr__(self, "f", fn)
        object.__setattr__(self, "n_x", n_x)
        object.__setattr__(self, "n_u", n_u)
        object.__setattr__(self, "dt", dt)

    # -- constructors ------------------------------------------------------------------------

    @classmethod
    def from_expression(cls, x, u, expr, dt: float | None = None) -> NonlinearSystem:
        """Build from CasADi symbols ``x``, ``u`` and the expression of ``x+`` in them.

        Parameters
        ----------
        x, u : casadi.SX or casadi.MX
            Column-vector symbols of the state and the input.
        expr : casadi.SX or casadi.MX
            ``x+ = f(x, u)``.
        dt : float, optional
            Sampling time.

        Returns
        -------
        NonlinearSystem
        """
        fn = _as_function("f", expr, [None, None], None, in_names=("x", "u"), symbols=(x, u))
        return cls(fn, dt=dt)

    @classmethod
    def from_continuous(
        cls,
        fc,
        dt: float,
        *,
        n_x: int | None = None,
        n_u: int | None = None,
        integrator: str = "rk4",
        substeps: int = 1,
    ) -> NonlinearSystem:
        """Discretise ``dx/dt = fc(x, u)`` under a zero-order hold with a fixed-step integrator.

        Parameters
        ----------
        fc : casadi.Function or callable
            Continuous dynamics ``(x, u) -> dx/dt`` (a callable needs ``n_x`` and ``n_u``).
        dt : float
            Sampling time (> 0); the input is held constant over it.
        n_x, n_u : int, optional
            Dimensions (required for a callable).
        integrator : {"rk4", "euler"}
            Classical 4th-order Runge-Kutta (default) or explicit Euler.
        substeps : int
            Integrator steps per sampling interval (>= 1), each of length ``dt / substeps``.

        Returns
        -------
        NonlinearSystem
            ``discretization`` states the integrator, e.g. ``"rk4, 4 substeps of dt/4"``.
        """
        ca = _casadi()
        dt = as_scalar("dt", dt)
        if dt <= 0:
            raise ConfigurationError(f"dt: must be positive, got {dt}")
        substeps = as_int("substeps", substeps, 1)
        if integrator not in ("rk4", "euler"):
            raise ConfigurationError(
                f"integrator: unknown integrator {integrator!r} (choose 'rk4' or 'euler')"
            )
        n_x = None if n_x is None else as_int("n_x", n_x, 1)
        n_u = None if n_u is None else as_int("n_u", n_u, 1)
        fcf = _as_function("fc", fc, [n_x, n_u], n_x, in_names=("x", "u"))
        n_x, n_u = _in_sizes(fcf)
        x = ca.SX.sym("x", n_x)
        u = ca.SX.sym("u", n_u)
        h = dt / substeps
        z = x
        for _ in range(substeps):
            if integrator == "euler":
                z = z + h * fcf(z, u)
            else:
                k1 = fcf(z, u)
                k2 = fcf(z + h / 2 * k1, u)
                k3 = fcf(z + h / 2 * k2, u)
                k4 = fcf(z + h * k3, u)
                z = z + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        fn = ca.Function("f", [x, u], [z], ["x", "u"], ["out"])
        plural = "substep" if substeps == 1 else "substeps"
        return cls(fn, dt=dt, discretization=f"{integrator}, {substeps} {plural} of dt/{substeps}")

    @classmethod
    def linear(cls, A, B=None, dt: float | None = None) -> NonlinearSystem:
        """The linear system ``x+ = A x + B u`` as a :class:`NonlinearSystem`.

        Parameters
        ----------
        A : array_like (n, n) or LinearSystem
            State matrix, or a :class:`~chmpc.systems.LinearSystem` (then ``B``, ``dt`` are
            taken from it).
        B : array_like (n, m), optional
        dt : float, optional

        Returns
        -------
        NonlinearSystem
            With ``A`` and ``B`` kept as attributes.
        """
        ca = _casadi()
        if isinstance(A, LinearSystem):
            A, B, dt = A.A, A.B, A.dt if dt is None else dt
        elif B is None:
            raise ConfigurationError("B: missing (give A and B, or a LinearSystem)")
        A = as_matrix("A", A)
        if A.shape[0] != A.shape[1]:
            raise ConfigurationError(f"A: must be square, got shape {A.shape[0]}x{A.shape[1]}")
        B = as_matrix("B", B, (A.shape[0], None))
        x = ca.SX.sym("x", A.shape[0])
        u = ca.SX.sym("u", B.shape[1])
        fn = ca.Function("f", [x, u], [ca.mtimes(ca.DM(A), x) + ca.mtimes(ca.DM(B), u)])
        out = cls(fn, dt=dt, discretization="linear")
        # kept for a fast numeric step (the NLP uses ``f``, which is the same map)
        object.__setattr__(out, "A", _frozen(A.copy()))
        object.__setattr__(out, "B", _frozen(B.copy()))
        return out

    # -- evaluation --------------------------------------------------------------------------

    def step(self, x, u) -> np.ndarray:
        """Return the successor state ``f(x, u)`` as a float vector."""
        if self.A is not None:
            return self.A @ x + self.B @ u
        return np.asarray(self.f(x, u), dtype=float).reshape(self.n_x)

    def check_state(self, x, name: str = "x0") -> np.ndarray:
        """Return ``x`` as a finite state vector of this system, or raise naming ``name``."""
        return _check_state(self.n_x, x, name)

    def linearize(self, x=None, u=None) -> LinearSystem:
        """The Jacobian linearisation ``A = df/dx``, ``B = df/du`` at ``(x, u)`` (default the origin)."""
        ca = _casadi()
        x = np.zeros(self.n_x) if x is None else as_vector("x", x, self.n_x)
        u = np.zeros(self.n_u) if u is None else as_vector("u", u, self.n_u)
        xs = ca.SX.sym("x", self.n_x)
        us = ca.SX.sym("u", self.n_u)
        y = self.f(xs, us)
        jac = ca.Function("linearization", [xs, us], [ca.jacobian(y, xs), ca.jacobian(y, us)])
        A, B = jac(x, u)
        return LinearSystem(np.array(A, dtype=float), np.array(B, dtype=float), dt=self.dt)

    def __repr__(self) -> str:
        dt = "" if self.dt is None else f", dt={self.dt:g}"
        return f"NonlinearSystem(n_x={self.n_x}, n_u={self.n_u}{dt}, {self.discretization})"


# ---------------------------------------------------------------------------------------------
# costs
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class NonlinearCost:
    """A general stage cost ``l(x, u)`` with an optional terminal cost ``l_f(x(N))``.

    Parameters
    ----------
    stage : casadi.Function or callable
        ``(x, u) -> scalar``; a callable is written with CasADi operations and needs ``n_x``
        and ``n_u``.  The theory assumes ``l >= 0`` with ``l(0, 0) = 0``.
    terminal : casadi.Function or callable, optional
        ``x -> scalar`` on ``x(N)``; none by default, as in the paper.
    n_x, n_u : int, optional
        Dimensions (read off a ``casadi.Function``).
    """

    stage_function: Any
    terminal_function: Any = None
    n_x: int | None = None
    n_u: int | None = None

    def __post_init__(self) -> None:
        n_x = None if self.n_x is None else as_int("n_x", self.n_x, 1)
        n_u = None if self.n_u is None else as_int("n_u", self.n_u, 1)
        fn = _as_function("stage", self.stage_function, [n_x, n_u], 1, in_names=("x", "u"))
        n_x, n_u = _in_sizes(fn)
        term = None
        if self.terminal_function is not None:
            term = _as_function("terminal", self.terminal_function, [n_x], 1, in_names=("x",))
        object.__setattr__(self, "stage_function", fn)
        object.__setattr__(self, "terminal_function", term)
        object.__setattr__(self, "n_x", n_x)
        object.__setattr__(self, "n_u", n_u)

    def stage(self, x, u) -> float:
        """Return ``l(x, u)``."""
        return float(self.stage_function(x, u))

    def terminal(self, x) -> float:
        """Return the terminal cost (zero without one)."""
        return 0.0 if self.terminal_function is None else float(self.terminal_function(x))


def _stage_expression(cost, x, u):
    """Symbolic stage cost of a QuadraticCost or NonlinearCost."""
    ca = _casadi()
    if isinstance(cost, QuadraticCost):
        return ca.dot(x, ca.mtimes(ca.DM(cost.Q), x)) + ca.dot(u, ca.mtimes(ca.DM(cost.R), u))
    return cost.stage_function(x, u)


def _terminal_expression(cost, x):
    """Symbolic terminal cost, or None without one."""
    ca = _casadi()
    if isinstance(cost, QuadraticCost):
        return None if cost.P is None else ca.dot(x, ca.mtimes(ca.DM(cost.P), x))
    return None if cost.terminal_function is None else cost.terminal_function(x)


# ---------------------------------------------------------------------------------------------
# barriers and constraints
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class NonlinearCBF:
    """A discrete-time control barrier function ``h(x)`` given in CasADi.

    The safe set is ``{x : h(x) >= 0}``; on the constraint horizon the MPC imposes
    ``h(x(i+1)) >= (1 - gamma) h(x(i))`` for ``i = 0 .. horizon-1`` (as for
    :class:`~chmpc.constraints.AffineCBF`).

    Parameters
    ----------
    h : casadi.Function, CasADi expression or callable
        A ``casadi.Function`` of ``x`` with a scalar output; an expression in the symbol ``x``
        (pass ``x=``); or a callable ``h(x)`` written with CasADi operations (pass ``n_x``).
    gamma : float
        Decay rate, ``0 < gamma <= 1`` (``gamma = 1`` is the distance constraint ``h >= 0``).
    horizon : int, optional
        This barrier's own constraint horizon; ``None`` uses the problem's ``M``.
    name : str
        Label used in messages and results.
    x : casadi.SX or casadi.MX, optional
        The state symbol of an expression ``h``.
    n_x : int, optional
        State dimension, for a callable ``h``.

    Examples
    --------
    >>> import casadi as ca
    >>> from chmpc.nonlinear import NonlinearCBF
    >>> x = ca.SX.sym("x", 4)
    >>> obstacle = NonlinearCBF((x[0] - 1) ** 2 + x[1] ** 2 - 0.25, 0.5, x=x, name="obs")
    >>> round(obstacle.value([1.0, 0.0, 0.0, 0.0]), 6)
    -0.25
    """

    h: Any
    gamma: float
    horizon: int | None = None
    name: str = "h"
    x: Any = field(default=None, repr=False)
    n_x: int | None = None
    depends_on: tuple[int, ...] = field(init=False, default=())

    def __post_init__(self) -> None:
        ca = _casadi()
        n_x = None if self.n_x is None else as_int(f"{self.name}.n_x", self.n_x, 1)
        fn = _as_function(f"{self.name}.h", self.h, [n_x], 1, in_names=("x",), symbols=(self.x,))
        (n_x,) = _in_sizes(fn)
        gamma = as_scalar(f"{self.name}.gamma", self.gamma)
        if not 0.0 < gamma <= 1.0:
            raise ConfigurationError(f"{self.name}.gamma: must satisfy 0 < gamma <= 1, got {gamma}")
        if self.horizon is not None:
            object.__setattr__(self, "horizon", as_int(f"{self.name}.horizon", self.horizon, 0))
        xs = ca.SX.sym("x", n_x) if fn.is_a("SXFunction") else ca.MX.sym("x", n_x)
        cols = ca.jacobian(fn(xs), xs).sparsity().get_col()
        object.__setattr__(self, "h", fn)
        object.__setattr__(self, "x", None)
        object.__setattr__(self, "n_x", n_x)
        object.__setattr__(self, "gamma", gamma)
        object.__setattr__(self, "depends_on", tuple(sorted(set(int(c) for c in cols))))

    @classmethod
    def circle(
        cls,
        center,
        radius: float,
        gamma: float,
        *,
        n_x: int,
        indices: tuple[int, int] = (0, 1),
        horizon: int | None = None,
        name: str = "obstacle",
    ) -> NonlinearCBF:
        """A circular obstacle ``h(x) = (x_i - c_1)^2 + (x_j - c_2)^2 - r^2``.

        Parameters
        ----------
        center : array_like (2,)
            Centre in the coordinates ``indices``.
        radius : float
            Radius (> 0).
        gamma : float
            Decay rate, ``0 < gamma <= 1``.
        n_x : int
            State dimension.
        indices : (int, int)
            Which state coordinates are the plane (default the first two).
        horizon : int, optional
        name : str

        Returns
        -------
        NonlinearCBF
        """
        ca = _casadi()
        c = as_vector(f"{name}.center", center, 2)
        r = as_scalar(f"{name}.radius", radius)
        if r <= 0:
            raise ConfigurationError(f"{name}.radius: must be positive, got {r}")
        n_x = as_int("n_x", n_x, 1)
        i, j = (as_int(f"{name}.indices", k, 0) for k in indices)
        if max(i, j) >= n_x or i == j:
            raise ConfigurationError(
                f"{name}.indices: need two different coordinates below n_x = {n_x}, got {indices}"
            )
        x = ca.SX.sym("x", n_x)
        expr = (x[i] - c[0]) ** 2 + (x[j] - c[1]) ** 2 - r**2
        return cls(expr, gamma, horizon=horizon, name=name, x=x)

    def expression(self, x):
        """``h`` applied to a CasADi symbol or expression ``x``."""
        return self.h(x)

    def value(self, X) -> np.ndarray | float:
        """Evaluate ``h`` at a state (float) or at the rows of a (T, n) array."""
        X = np.asarray(X, dtype=float)
        if X.ndim == 1:
            return float(self.h(X))
        if X.shape[0] == 0:
            return np.zeros(0)
        return np.asarray(self.h(X.T), dtype=float).reshape(X.shape[0])


Barrier = AffineCBF | NonlinearCBF


def _barrier_expression(b: Barrier, x):
    ca = _casadi()
    if isinstance(b, AffineCBF):
        return ca.dot(ca.DM(b.c), x) + b.d
    return b.h(x)


@dataclass(frozen=True, eq=False)
class NonlinearConstraints:
    """The constraints of a nonlinear MPC problem, grouped so that each group has its own horizon.

    Parameters
    ----------
    inputs : InputBox, optional
        Input bounds at every step (variable bounds of the NLP).
    input_polytopes : sequence of InputPolytope
        ``G u <= g`` at every step.
    state_polytopes : sequence of StatePolytope
        ``H x <= h`` on ``x(1) .. x(M_g)``.
    barriers : sequence of AffineCBF or NonlinearCBF
        CBF conditions on the constraint horizon, in this order (results name them).
    """

    inputs: InputBox | None = None
    input_polytopes: tuple[InputPolytope, ...] = field(default_factory=tuple)
    state_polytopes: tuple[StatePolytope, ...] = field(default_factory=tuple)
    barriers: tuple[Barrier, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        for attr, kinds in (
            ("input_polytopes", (InputPolytope,)),
            ("state_polytopes", (StatePolytope,)),
            ("barriers", (AffineCBF, NonlinearCBF)),
        ):
            groups = tuple(getattr(self, attr))
            for g in groups:
                if not isinstance(g, kinds):
                    want = " or ".join(k.__name__ for k in kinds)
                    raise ConfigurationError(f"{attr}: expected {want}, got {type(g).__name__}")
            object.__setattr__(self, attr, groups)
        if self.inputs is not None and not isinstance(self.inputs, InputBox):
            raise ConfigurationError(f"inputs: expected InputBox, got {type(self.inputs).__name__}")
        names = [b.name for b in self.barriers]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ConfigurationError(f"barriers: duplicate name {dup[0]!r}")

    @classmethod
    def from_constraints(cls, constraints: Constraints | None) -> NonlinearConstraints:
        """The same groups as a core :class:`~chmpc.constraints.Constraints`."""
        if constraints is None:
            return cls()
        if isinstance(constraints, NonlinearConstraints):
            return constraints
        if not isinstance(constraints, Constraints):
            raise ConfigurationError(
                f"constraints: expected Constraints or NonlinearConstraints, got {type(constraints).__name__}"
            )
        c = constraints
        return cls(c.inputs, c.input_polytopes, c.state_polytopes, c.barriers)

    @property
    def state_groups(self) -> tuple[StatePolytope | Barrier, ...]:
        """State polytopes then barriers: the groups that a constraint horizon applies to."""
        return self.state_polytopes + self.barriers

    def check_dimensions(self, n_x: int, n_u: int) -> None:
        """Raise :class:`ConfigurationError` if any group does not fit an (n_x, n_u) system."""
        Constraints(self.inputs, self.input_polytopes, self.state_polytopes).check_dimensions(
            n_x, n_u
        )
        for b in self.barriers:
            if b.n_x != n_x:
                what = "c: has length" if isinstance(b, AffineCBF) else "h: takes a state of size"
                raise ConfigurationError(f"{b.name}.{what} {b.n_x}, the system has {n_x} states")

    def barrier_values(self, X) -> np.ndarray:
        """Values of every barrier at the rows of ``X``: an array of shape (T, n_barriers)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        if not self.barriers:
            return np.zeros((X.shape[0], 0))
        cols = [np.asarray(b.value(X), dtype=float).reshape(X.shape[0]) for b in self.barriers]
        return np.stack(cols, axis=1)

    def state_violation(self, X) -> np.ndarray:
        """Largest state-polytope violation at each row of ``X`` (<= 0 means inside all)."""
        X = np.atleast_2d(X)
        if not self.state_polytopes:
            return np.full(X.shape[0], -np.inf)
        return np.max([s.violation(X) for s in self.state_polytopes], axis=0)


# ---------------------------------------------------------------------------------------------
# problems
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class NonlinearProblem(ProblemBase):
    """A constraint-horizon NMPC problem (the nonlinear :class:`~chmpc.problem.MPCProblem`).

    Parameters
    ----------
    system : NonlinearSystem or LinearSystem
        A ``LinearSystem`` is wrapped by :meth:`NonlinearSystem.linear`.
    cost : QuadraticCost or NonlinearCost
    constraints : NonlinearConstraints or Constraints, optional
        Core ``Constraints`` are taken over group by group.
    N : int
        Prediction horizon (>= 1).
    M : int, optional
        Constraint horizon, ``0 <= M <= N``; defaults to ``N``.

    Attributes
    ----------
    horizons : tuple of int
        The resolved constraint horizon of each state group (polytopes first, then barriers).
    """

    system: NonlinearSystem
    cost: QuadraticCost | NonlinearCost
    constraints: NonlinearConstraints = field(default_factory=NonlinearConstraints)
    N: int = 10
    M: int | None = None
    horizons: tuple[int, ...] = field(init=False)

    def __post_init__(self) -> None:
        system = self.system
        if isinstance(system, LinearSystem):
            system = NonlinearSystem.linear(system)
        if not isinstance(system, NonlinearSystem):
            raise ConfigurationError(
                f"system: expected NonlinearSystem or LinearSystem, got {type(system).__name__}"
            )
        if not isinstance(self.cost, (QuadraticCost, NonlinearCost)):
            raise ConfigurationError(
                f"cost: expected QuadraticCost or NonlinearCost, got {type(self.cost).__name__}"
            )
        constraints = NonlinearConstraints.from_constraints(self.constraints)
        n_x, n_u = system.n_x, system.n_u
        cname = ("Q", "R") if isinstance(self.cost, QuadraticCost) else ("stage", "stage")
        if self.cost.n_x != n_x:
            raise ConfigurationError(
                f"{cname[0]}: the cost takes {self.cost.n_x} states, the system has {n_x}"
            )
        if self.cost.n_u != n_u:
            raise ConfigurationError(
                f"{cname[1]}: the cost takes {self.cost.n_u} inputs, the system has {n_u}"
            )
        constraints.check_dimensions(n_x, n_u)
        N, M, horizons = resolve_horizons(self.N, self.M, constraints.state_groups)
        object.__setattr__(self, "system", system)
        object.__setattr__(self, "constraints", constraints)
        object.__setattr__(self, "N", N)
        object.__setattr__(self, "M", M)
        object.__setattr__(self, "horizons", tuple(horizons))

    @classmethod
    def from_linear(cls, problem: MPCProblem) -> NonlinearProblem:
        """The same problem as a core :class:`~chmpc.problem.MPCProblem` (for cross-checks)."""
        if not isinstance(problem, MPCProblem):
            raise ConfigurationError(f"problem: expected MPCProblem, got {type(problem).__name__}")
        return cls(
            NonlinearSystem.linear(problem.system),
            problem.cost,
            NonlinearConstraints.from_constraints(problem.constraints),
            problem.N,
            problem.M,
        )


# ---------------------------------------------------------------------------------------------
# the controller
# ---------------------------------------------------------------------------------------------

IPOPT_DEFAULTS: dict[str, Any] = {
    "print_level": 0,
    "sb": "yes",
    "tol": 1e-8,
    "acceptable_constr_viol_tol": 1e-6,
    "honor_original_bounds": "yes",
    "max_iter": 1000,
    "linear_solver": "mumps",
}
"""IPOPT options that chmpc sets (a user's ``solver_options`` override them)."""

_WARM_STARTS = ("shift", "previous", "cold")


@dataclass(frozen=True)
class NLPInfo:
    """Size and build cost of the NLP of a :class:`NonlinearMPC`.

    Attributes
    ----------
    n_variables : int
        ``N (n_u + n_x)`` (inputs and the predicted states ``x(1) .. x(N)``).
    n_constraints : int
        Rows of ``g``: the dynamics, the state polytopes and CBFs on their horizons, and the
        input polytopes.
    n_parameters : int
        ``n_x`` (the measured state).
    build_time : float
        Seconds spent building the expressions and the IPOPT instance(s) (derivatives
        included).
    symbolic : str
        ``"SX"`` or ``"MX"``.
    warm_build_time : float or None
        Of ``build_time``, the seconds spent on the second IPOPT instance
        (``warm_start_init_point="yes"``) that warm-started solves use (``None`` without).
    """

    n_variables: int
    n_constraints: int
    n_parameters: int
    build_time: float
    symbolic: str
    warm_build_time: float | None = None


class NonlinearMPC(MPCControllerBase):
    """Constraint-horizon NMPC: prediction horizon ``N``, constraint horizon ``M``, IPOPT.

    The NLP is built once (multiple shooting: variables ``u(0), x(1), u(1), .., x(N)``, the
    measured state a parameter; constraints ordered step by step so that the KKT matrix is
    banded) and each :meth:`solve` only calls the solver.  The initial guess is the previous
    solution shifted by ``s`` steps, where ``s`` is the index of the previously predicted state
    nearest to the new ``x`` (``s = 1`` in a nominal closed loop, ``s = 0`` for a repeated
    state); the input ``u(N-1)`` is repeated and the prediction extended by ``f``.  The
    multipliers are shifted alike, and a warm-started solve goes to a second IPOPT instance
    with ``warm_start_init_point="yes"`` (built with the first, so that no solve in a loop
    pays for it), so that IPOPT starts from the shifted primal-dual point; in the examples'
    closed loops this about halves the median number of IPOPT iterations.
    The first solve, and every solve after a failed one, starts from the zero-input rollout
    of ``f`` (the zero input projected on the input box).  A solve that fails from a warm
    start is retried once from that cold start (a warm start can lead IPOPT to a point of
    local infeasibility of a feasible problem); ``info["retried_cold"]`` says so.

    Parameters
    ----------
    system : NonlinearSystem or LinearSystem
    cost : QuadraticCost or NonlinearCost
    constraints : NonlinearConstraints or Constraints, optional
    N : int
        Prediction horizon, ``N >= 1``.
    M : int, optional
        Constraint horizon, ``0 <= M <= N`` (default ``N``).
    solver : str
        ``"ipopt"`` (the only NLP solver).
    solver_options : dict, optional
        IPOPT options by their IPOPT names (``"tol"``, ``"max_iter"``, ``"linear_solver"``,
        ...; an ``"ipopt."`` prefix is accepted), over :data:`IPOPT_DEFAULTS`; unknown or
        invalid ones raise :class:`ConfigurationError`.  chmpc's own keys:
        ``accept_acceptable`` (bool, default True: ``Solved_To_Acceptable_Level`` counts as
        optimal), ``warm_start`` (``"shift"`` default, ``"previous"``: the unshifted previous
        solution, ``"cold"``: always the zero-input rollout), ``warm_start_duals`` (bool,
        default True: warm-started solves use the multipliers, see above; False, or setting
        IPOPT's ``warm_start_init_point`` yourself, uses one IPOPT instance for every solve),
        ``retry_cold`` (bool, default True) and ``nlpsol`` (a dict of further CasADi
        ``nlpsol`` options, e.g. ``{"jit": True}``).  A ``linear_solver`` that is not installed
        shows at the first solve, as ``NUMERICAL_ERROR`` with ``raw_status`` ``Invalid_Option``.

    Examples
    --------
    >>> import casadi as ca
    >>> from chmpc import QuadraticCost
    >>> from chmpc.nonlinear import NonlinearMPC, NonlinearSystem
    >>> sys = NonlinearSystem(lambda x, u: x + 0.1 * ca.sin(x) + 0.1 * u, n_x=1, n_u=1)
    >>> mpc = NonlinearMPC(sys, QuadraticCost([1.0], [0.1]), N=10)
    >>> sol = mpc.solve([1.0])
    >>> sol.ok
    True
    """

    STATUS_MAP: dict[str, SolveStatus] = {
        "Solve_Succeeded": SolveStatus.OPTIMAL,
        "Solved_To_Acceptable_Level": SolveStatus.OPTIMAL,
        "Infeasible_Problem_Detected": SolveStatus.INFEASIBLE,
        "Maximum_Iterations_Exceeded": SolveStatus.MAX_ITER,
        "Maximum_CpuTime_Exceeded": SolveStatus.MAX_ITER,
        "Maximum_WallTime_Exceeded": SolveStatus.MAX_ITER,
    }
    """IPOPT return status -> :class:`SolveStatus` (anything else: ``NUMERICAL_ERROR``)."""

    def __init__(
        self,
        system: NonlinearSystem | LinearSystem,
        cost: QuadraticCost | NonlinearCost,
        constraints: NonlinearConstraints | Constraints | None = None,
        N: int = 10,
        M: int | None = None,
        solver: str = "ipopt",
        solver_options: dict[str, Any] | None = None,
    ):
        problem = NonlinearProblem(system, cost, constraints, N, M)
        self._init(problem, solver, solver_options)

    @classmethod
    def from_problem(
        cls,
        problem: NonlinearProblem | MPCProblem,
        solver: str = "ipopt",
        solver_options: dict[str, Any] | None = None,
    ) -> NonlinearMPC:
        """Build a controller for an existing problem (a core ``MPCProblem`` is converted)."""
        if isinstance(problem, MPCProblem):
            problem = NonlinearProblem.from_linear(problem)
        if not isinstance(problem, NonlinearProblem):
            raise ConfigurationError(
                f"problem: expected NonlinearProblem, got {type(problem).__name__}"
            )
        self = cls.__new__(cls)
        self._init(problem, solver, solver_options)
        return self

    # -- set-up ------------------------------------------------------------------------------

    def _init(self, problem: NonlinearProblem, solver: str, solver_options) -> None:
        if solver != "ipopt":
            raise ConfigurationError(
                f"solver: unknown NLP solver {solver!r} (NonlinearMPC supports 'ipopt')"
            )
        if solver_options is not None and not isinstance(solver_options, dict):
            raise ConfigurationError(
                f"solver_options: expected a dict, got {type(solver_options).__name__}"
            )
        self.problem = problem
        self.solver = solver
        self.solver_options = dict(solver_options or {})
        opts = dict(self.solver_options)
        accept = opts.pop("accept_acceptable", True)
        if not isinstance(accept, bool):
            raise ConfigurationError(
                f"solver_options.accept_acceptable: expected a boolean, got {accept!r}"
            )
        warm = opts.pop("warm_start", "shift")
        if warm not in _WARM_STARTS:
            raise ConfigurationError(
                f"solver_options.warm_start: expected one of {', '.join(_WARM_STARTS)}, got {warm!r}"
            )
        warm_duals = opts.pop("warm_start_duals", True)
        if not isinstance(warm_duals, bool):
            raise ConfigurationError(
                f"solver_options.warm_start_duals: expected a boolean, got {warm_duals!r}"
            )
        retry = opts.pop("retry_cold", True)
        if not isinstance(retry, bool):
            raise ConfigurationError(
                f"solver_options.retry_cold: expected a boolean, got {retry!r}"
            )
        extra = opts.pop("nlpsol", {}) or {}
        if not isinstance(extra, dict):
            raise ConfigurationError(
                f"solver_options.nlpsol: expected a dict of CasADi options, got {type(extra).__name__}"
            )
        ipopt = dict(IPOPT_DEFAULTS)
        for k, v in opts.items():
            if not isinstance(k, str):
                raise ConfigurationError(f"solver_options: option names must be strings, got {k!r}")
            ipopt[k.removeprefix("ipopt.")] = v
        self._accept_acceptable = accept
        self._retry_cold = retry
        # a user who sets IPOPT's warm_start_init_point decides for every solve
        self._warm_duals = warm_duals and "warm_start_init_point" not in ipopt
        self._warm = warm
        self._ipopt_options = ipopt
        self._nlpsol_extra = dict(extra)
        self._build()
        self._prev: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._shift_maps: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self.last_stats: dict[str, Any] = {}

    def _build(self) -> None:
        ca = _casadi()
        t0 = time.perf_counter()
        prob = self.problem
        sysm, cost, cons = prob.system, prob.cost, prob.constraints
        n, m, N = prob.n_x, prob.n_u, prob.N
        funcs = [sysm.f]
        if isinstance(cost, NonlinearCost):
            funcs += [f for f in (cost.stage_function, cost.terminal_function) if f is not None]
        funcs += [b.h for b in cons.barriers if isinstance(b, NonlinearCBF)]
        sym = ca.SX if all(f.is_a("SXFunction") for f in funcs) else ca.MX
        p = sym.sym("x0", n)
        U = [sym.sym(f"u{i}", m) for i in range(N)]
        X = [p] + [sym.sym(f"x{i + 1}", n) for i in range(N)]
        w: list = []
        var_keys: list[tuple] = []
        for i in range(N):
            w.append(U[i])
            var_keys += [("u", i, j) for j in range(m)]
            w.append(X[i + 1])
            var_keys += [("x", i + 1, j) for j in range(n)]
        k_poly = len(cons.state_polytopes)
        hor_poly, hor_bar = prob.horizons[:k_poly], prob.horizons[k_poly:]
        bars = cons.barriers
        hvals = [None] * len(bars)  # h_j(x(i)) of the previous step, reused for the next row
        g: list = []
        lbg: list[np.ndarray] = []
        ubg: list[np.ndarray] = []
        row_keys: list[tuple] = []
        obj = 0
        for i in range(N):
            obj = obj + _stage_expression(cost, X[i], U[i])
            g.append(sysm.f(X[i], U[i]) - X[i + 1])
            lbg.append(np.zeros(n))
            ubg.append(np.zeros(n))
            row_keys += [("dyn", i, j) for j in range(n)]
            for q, ip in enumerate(cons.input_polytopes):
                g.append(ca.mtimes(ca.DM(ip.G), U[i]))
                lbg.append(np.full(ip.g.shape[0], -np.inf))
                ubg.append(np.asarray(ip.g, float))
                row_keys += [("ipoly", q, i, r) for r in range(ip.g.shape[0])]
            for q, (sp, hq) in enumerate(zip(cons.state_polytopes, hor_poly, strict=True)):
                if i + 1 <= hq:
                    g.append(ca.mtimes(ca.DM(sp.H), X[i + 1]))
                    lbg.append(np.full(sp.h.shape[0], -np.inf))
                    ubg.append(np.asarray(sp.h, float))
                    row_keys += [("poly", q, i + 1, r) for r in range(sp.h.shape[0])]
            for q, (b, hq) in enumerate(zip(bars, hor_bar, strict=True)):
                if i < hq:
                    h_i = hvals[q] if hvals[q] is not None else _barrier_expression(b, X[i])
                    h_next = _barrier_expression(b, X[i + 1])
                    hvals[q] = h_next
                    g.append(h_next - (1.0 - b.gamma) * h_i)
                    lbg.append(np.zeros(1))
                    ubg.append(np.full(1, np.inf))
                    row_keys.append(("cbf", q, i))
        term = _terminal_expression(cost, X[N])
        if term is not None:
            obj = obj + term
        wv = ca.vertcat(*w)
        gv = ca.vertcat(*g) if g else sym(0, 1)
        nlp = {"x": wv, "p": p, "f": obj, "g": gv}
        opts: dict[str, Any] = {
            "ipopt": dict(self._ipopt_options),
            "print_time": False,
            "record_time": True,
            "error_on_fail": False,
        }
        if sym is ca.MX:
            opts["expand"] = True
        opts.update(self._nlpsol_extra)
        self._nlp, self._nlpsol_opts = nlp, opts
        self._solver = self._make_solver(opts)
        t_cold = time.perf_counter()
        self._warm_solver = None
        if self._warm_duals:  # built now, so that no solve in a loop pays for it
            wopts = dict(opts)
            wopts["ipopt"] = {**opts["ipopt"], "warm_start_init_point": "yes"}
            self._warm_solver = self._make_solver(wopts)
        t_warm = time.perf_counter() - t_cold if self._warm_duals else None
        nv = int(wv.shape[0])
        self._nv = nv
        self._ng = int(gv.shape[0])
        self._lbg = np.concatenate(lbg) if lbg else np.zeros(0)
        self._ubg = np.concatenate(ubg) if ubg else np.zeros(0)
        lbx, ubx = np.full(nv, -np.inf), np.full(nv, np.inf)
        stride = n + m
        self._idx_u = (np.arange(N)[:, None] * stride + np.arange(m)[None, :]).astype(np.intp)
        self._idx_x = (np.arange(N)[:, None] * stride + m + np.arange(n)[None, :]).astype(np.intp)
        box = cons.inputs
        if box is not None:
            lbx[self._idx_u] = box.lower
            ubx[self._idx_u] = box.upper
            self._u_cold = np.clip(np.zeros(m), box.lower, box.upper)
        else:
            self._u_cold = np.zeros(m)
        self._lbx, self._ubx = lbx, ubx
        # the constant bounds as DM once: CasADi converts every NumPy argument on every call
        self._bounds_dm = {
            "lbx": ca.DM(lbx),
            "ubx": ca.DM(ubx),
            "lbg": ca.DM(self._lbg),
            "ubg": ca.DM(self._ubg),
        }
        self._var_keys = var_keys
        self._row_keys = row_keys
        self.nlp_info = NLPInfo(
            nv, self._ng, n, time.perf_counter() - t0, "SX" if sym is ca.SX else "MX", t_warm
        )

    def _make_solver(self, opts: dict):
        ca = _casadi()
        try:
            return ca.nlpsol("chmpc_nmpc", "ipopt", self._nlp, opts)
        except RuntimeError as exc:
            given = ", ".join(f"{k}={v!r}" for k, v in self.solver_options.items()) or "none"
            raise ConfigurationError(
                f"solver_options: IPOPT / CasADi rejected the options ({_casadi_error(exc)};"
                f" options given: {given})"
            ) from None

    def _solver_for(self, warm: bool):
        """The IPOPT instance for a cold or a warm-started solve."""
        return self._warm_solver if warm and self._warm_solver is not None else self._solver

    # -- accessors ---------------------------------------------------------------------------

    @property
    def name(self) -> str:
        """Short label, e.g. ``"NMPC-CBF N=20 M=5"``."""
        return f"NMPC-CBF N={self.N} M={self.M}"

    # -- warm start --------------------------------------------------------------------------

    def _shift_map(self, s: int) -> tuple[np.ndarray, np.ndarray]:
        """Index maps ``new -> old`` of the variables and rows for a shift by ``s`` steps (-1: none)."""
        if s not in self._shift_maps:
            vpos = {k: i for i, k in enumerate(self._var_keys)}
            rpos = {k: i for i, k in enumerate(self._row_keys)}

            def moved(key: tuple) -> tuple:
                kind = key[0]
                if kind in ("u", "x", "dyn"):
                    return (kind, key[1] + s, *key[2:])
                return (kind, key[1], key[2] + s, *key[3:])

            vm = np.array([vpos.get(moved(k), -1) for k in self._var_keys], dtype=np.intp)
            rm = np.array([rpos.get(moved(k), -1) for k in self._row_keys], dtype=np.intp)
            self._shift_maps[s] = (vm, rm)
        return self._shift_maps[s]

    def _rollout(self, x: np.ndarray, U: np.ndarray) -> np.ndarray:
        X = np.empty((U.shape[0] + 1, x.shape[0]))
        X[0] = x
        step = self.system.step
        for i in range(U.shape[0]):
            X[i + 1] = step(X[i], U[i])
        return X

    def _initial_guess(
        self, x: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, str]:
        N = self.N
        prev = self._prev
        w0 = np.empty(self._nv)
        if prev is None or self._warm == "cold":
            U = np.tile(self._u_cold, (N, 1))
            X = self._rollout(x, U)
            if not np.isfinite(X).all():
                X = np.tile(x, (N + 1, 1))
            w0[self._idx_u], w0[self._idx_x] = U, X[1:]
            return w0, None, None, "cold"
        w_prev, lx_prev, lg_prev, X_prev, U_prev = prev
        if self._warm == "previous":
            s = 0
        else:
            d = X_prev - x
            s = int(np.argmin(np.einsum("ij,ij->i", d, d)))
        if s == 0:
            return w_prev.copy(), lx_prev, lg_prev, "previous"
        U = np.empty_like(U_prev)
        X = np.empty_like(X_prev)
        keep = N - s  # inputs/states that move forward
        U[:keep] = U_prev[s:]
        U[keep:] = U_prev[-1]
        X[: keep + 1] = X_prev[s:]
        step = self.system.step
        for i in range(keep, N):
            X[i + 1] = step(X[i], U[i])
        if not np.isfinite(X).all():
            X[keep + 1 :] = X[keep]
        w0[self._idx_u], w0[self._idx_x] = U, X[1:]
        vm, rm = self._shift_map(s)
        lx = np.where(vm >= 0, lx_prev[np.maximum(vm, 0)], 0.0)
        lg = np.where(rm >= 0, lg_prev[np.maximum(rm, 0)], 0.0)
        return w0, lx, lg, f"shift {s}"

    def reset(self) -> None:
        """Forget the warm start (the next solve starts from the zero-input rollout)."""
        self._prev = None

    # -- solve -------------------------------------------------------------------------------

    def solve(self, x) -> Solution:
        """Solve the NMPC problem at state ``x``.

        Parameters
        ----------
        x : array_like, shape (n,)
            Measured state (finite).

        Returns
        -------
        Solution
            ``status`` from IPOPT's return status (see :attr:`STATUS_MAP`); when optimal the
            first input, the inputs, the predicted states ``x(0) .. x(N)`` and ``V_N(x)``
            (the true cost ``sum l(x(i), u(i))`` plus the terminal cost, if any).  ``info`` has
            ``ipopt_status``, ``ipopt_iterations``, ``t_ipopt`` (CasADi's ``t_wall_total``:
            time inside the solver, function evaluations included), ``t_eval`` (of which in
            CasADi's function evaluations), ``t_call`` (the whole ``nlpsol`` call, argument
            conversion and IPOPT's per-call set-up included), ``warm_start`` (``"cold"``, ``"previous"`` or
            ``"shift s"``), ``retried_cold`` and ``acceptable``.  ``solve_time`` is the wall
            time of the whole call.
        """
        x = self.system.check_state(x, "x")
        t0 = time.perf_counter()
        w0, lx0, lg0, how = self._initial_guess(x)
        t_call = time.perf_counter()
        res, raw, stats = self._call(x, w0, lx0, lg0)
        t_call = time.perf_counter() - t_call
        iters = _iterations(stats)
        t_ipopt = float(stats.get("t_wall_total", 0.0) or 0.0)
        t_eval = _eval_time(stats)
        retried = False
        if self._retry_cold and how != "cold" and self._status_of(raw) is not SolveStatus.OPTIMAL:
            # a warm start can lead IPOPT to a point of local infeasibility; retry once cold
            self._prev = None
            w0, lx0, lg0, _ = self._initial_guess(x)
            t1 = time.perf_counter()
            res, raw2, stats = self._call(x, w0, lx0, lg0)
            t_call += time.perf_counter() - t1
            raw = f"{raw2} (retried cold after {raw})"
            iters += _iterations(stats)
            t_ipopt += float(stats.get("t_wall_total", 0.0) or 0.0)
            t_eval += _eval_time(stats)
            retried = True
            status_raw = raw2
        else:
            status_raw = raw
        self.last_stats = stats
        info = {
            "ipopt_status": status_raw,
            "ipopt_iterations": iters,
            "t_ipopt": t_ipopt,
            "t_eval": t_eval,
            "t_call": t_call,
            "warm_start": how,
            "retried_cold": retried,
            "acceptable": status_raw == "Solved_To_Acceptable_Level",
        }
        status = self._status_of(status_raw)
        if status is SolveStatus.OPTIMAL:
            wopt = np.asarray(res["x"], dtype=float).reshape(-1)
            fval = float(res["f"])
            if not (math.isfinite(fval) and np.isfinite(wopt).all()):
                status, raw = SolveStatus.NUMERICAL_ERROR, raw + " (non-finite solution)"
        if status is not SolveStatus.OPTIMAL:
            self._prev = None
            elapsed = time.perf_counter() - t0
            return Solution(status, None, None, None, None, iters, elapsed, self.solver, raw, info)
        U = wopt[self._idx_u]
        X = np.empty((self.N + 1, self.problem.n_x))
        X[0] = x
        X[1:] = wopt[self._idx_x]
        lam_x = np.asarray(res["lam_x"], dtype=float).reshape(-1)
        lam_g = np.asarray(res["lam_g"], dtype=float).reshape(-1)
        if not (np.isfinite(lam_x).all() and np.isfinite(lam_g).all()):
            lam_x, lam_g = np.zeros_like(lam_x), np.zeros_like(lam_g)
        self._prev = (wopt, lam_x, lam_g, X, U)
        elapsed = time.perf_counter() - t0
        return Solution(
            SolveStatus.OPTIMAL, U[0].copy(), U, X, fval, iters, elapsed, self.solver, raw, info
        )

    def _status_of(self, raw: str) -> SolveStatus:
        status = self.STATUS_MAP.get(raw, SolveStatus.NUMERICAL_ERROR)
        if raw == "Solved_To_Acceptable_Level" and not self._accept_acceptable:
            return SolveStatus.NUMERICAL_ERROR
        return status

    def _call(self, x, w0, lx0, lg0) -> tuple[dict | None, str, dict]:
        """One IPOPT call; returns ``(result or None, return status or error text, stats)``.

        With multipliers (a warm start) the call goes to the warm-start IPOPT instance.
        """
        solver = self._solver_for(lx0 is not None)
        args: dict[str, Any] = {"x0": w0, "p": x, **self._bounds_dm}
        if lx0 is not None:
            args["lam_x0"] = lx0
            args["lam_g0"] = lg0
        try:
            res = solver.call(args)
        except Exception as exc:  # CasADi raises RuntimeError; never let a solve crash the loop
            return None, f"{type(exc).__name__}: {_first_line(exc)}", {}
        stats = solver.stats()
        return res, str(stats.get("return_status", "unknown")), stats

    # -- analysis hooks ----------------------------------------------------------------------

    def tail_controller(self, n: int) -> NonlinearMPC:
        """A new controller for the ``n``-step tail problem that defines ``V_n`` (same solver settings)."""
        return NonlinearMPC.from_problem(self.problem.tail(n), self.solver, self.solver_options)

    def with_solver(
        self, solver: str = "ipopt", solver_options: dict[str, Any] | None = None
    ) -> NonlinearMPC:
        """The same problem with other solver settings."""
        return NonlinearMPC.from_problem(self.problem, solver, solver_options)

    def with_horizons(self, N: int | None = None, M: int | None = None) -> NonlinearMPC:
        """The same controller settings for another ``N`` and/or ``M``."""
        return NonlinearMPC.from_problem(
            self.problem.with_horizons(N, M), self.solver, self.solver_options
        )

    def __repr__(self) -> str:
        return f"NonlinearMPC(N={self.N}, M={self.M}, solver={self.solver!r}, {self.system!r})"

"""Nonlinear discrete-time systems ``x(k+1) = f(x(k), u(k))`` given in CasADi.

From a CasADi function or expression, or from continuous dynamics with a stated integrator
(``"rk4"`` or ``"euler"`` with substeps).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chmpc._validation import as_int, as_matrix, as_scalar, as_vector
from chmpc.errors import ConfigurationError
from chmpc.model.systems import LinearSystem
from chmpc.nonlinear._casadi import _as_function, _casadi, _in_sizes

__all__ = ["NonlinearSystem"]


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


def _check_state(n_x: int, x, name: str) -> np.ndarray:
    if (
        type(x) is np.ndarray
        and x.dtype == np.float64
        and x.shape == (n_x,)
        and math.isfinite(x.sum())
    ):
        return x.copy()
    return as_vector(name, x, n_x)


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
            State matrix, or a :class:`~chmpc.model.systems.LinearSystem` (then ``B``, ``dt`` are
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

"""Discrete-time system models ``x(k+1) = f(x(k), u(k))`` (paper, eq. 1).

For now: linear time-invariant systems ``x+ = A x + B u``, built directly, from continuous
dynamics by exact zero-order hold, or from a python-control ``StateSpace``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import expm

from chmpc._validation import as_matrix, as_scalar, as_vector
from chmpc.errors import ConfigurationError

__all__ = ["MAX_STATE_MAGNITUDE", "LinearSystem", "bounded_vector", "double_integrator"]

#: States with an entry beyond this magnitude are rejected: the QP's products and the stage
#: cost of such a state would overflow double precision.
MAX_STATE_MAGNITUDE = 1e100


@dataclass(frozen=True, eq=False)
class LinearSystem:
    """A discrete-time linear system ``x(k+1) = A x(k) + B u(k)``.

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix.
    B : array_like, shape (n, m)
        Input matrix.
    dt : float, optional
        Sampling time in seconds, kept for plots and reports (not used by the dynamics).
    state_names, input_names : sequence of str, optional
        Names for results and figures (default: none given; results then say ``x1 ..``,
        ``u1 ..``).

    Raises
    ------
    ConfigurationError
        If the matrices are not finite or their shapes do not match.
    """

    A: np.ndarray
    B: np.ndarray
    dt: float | None = None
    n_x: int = field(init=False)
    n_u: int = field(init=False)
    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        A = as_matrix("A", self.A)
        if A.shape[0] != A.shape[1]:
            raise ConfigurationError(f"A: must be square, got shape {A.shape[0]}x{A.shape[1]}")
        B = as_matrix("B", self.B, (A.shape[0], None))
        if B.shape[1] < 1:
            raise ConfigurationError("B: the system needs at least one input")
        dt = None if self.dt is None else as_scalar("dt", self.dt)
        if dt is not None and dt <= 0:
            raise ConfigurationError(f"dt: must be positive, got {dt}")
        A.setflags(write=False)
        B.setflags(write=False)
        object.__setattr__(self, "A", A)
        object.__setattr__(self, "B", B)
        object.__setattr__(self, "dt", dt)
        object.__setattr__(self, "n_x", A.shape[0])
        object.__setattr__(self, "n_u", B.shape[1])
        object.__setattr__(self, "state_names", _names(self.state_names, A.shape[0], "state_names"))
        object.__setattr__(self, "input_names", _names(self.input_names, B.shape[1], "input_names"))

    @classmethod
    def from_continuous(cls, Ac, Bc, dt: float) -> LinearSystem:
        """Discretise ``dx/dt = Ac x + Bc u`` exactly under a zero-order hold.

        Parameters
        ----------
        Ac : array_like, shape (n, n)
            Continuous-time state matrix.
        Bc : array_like, shape (n, m)
            Continuous-time input matrix.
        dt : float
            Sampling time (> 0).

        Returns
        -------
        LinearSystem
            ``A = exp(Ac dt)``, ``B = int_0^dt exp(Ac s) ds Bc``, from one matrix exponential
            of the augmented matrix ``[[Ac, Bc], [0, 0]] dt``.
        """
        Ac = as_matrix("Ac", Ac)
        if Ac.shape[0] != Ac.shape[1]:
            raise ConfigurationError(f"Ac: must be square, got shape {Ac.shape}")
        Bc = as_matrix("Bc", Bc, (Ac.shape[0], None))
        dt = as_scalar("dt", dt)
        if dt <= 0:
            raise ConfigurationError(f"dt: must be positive, got {dt}")
        n, m = Bc.shape
        aug = np.zeros((n + m, n + m))
        aug[:n, :n] = Ac
        aug[:n, n:] = Bc
        with np.errstate(all="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # overflow inside expm: reported below, once
            phi = expm(aug * dt)
        if not np.isfinite(phi).all():
            rate = float(np.abs(np.linalg.eigvals(Ac)).max()) if np.isfinite(Ac).all() else math.inf
            raise ConfigurationError(
                f"Ac: exp(Ac dt) overflows double precision (largest |eigenvalue| of Ac times dt"
                f" = {rate * dt:.3g}); rescale the model or shorten dt"
            )
        return cls(phi[:n, :n], phi[:n, n:], dt=dt)

    @classmethod
    def from_statespace(cls, sys, dt: float | None = None) -> LinearSystem:
        """Build from a python-control ``StateSpace`` (continuous ones need ``dt``).

        Parameters
        ----------
        sys : control.StateSpace
            A discrete-time system (``sys.dt > 0``) is taken as it is; a continuous one
            (``sys.dt == 0``) is discretised by exact zero-order hold with ``dt``.
        dt : float, optional
            Sampling time for a continuous-time system.

        Returns
        -------
        LinearSystem
        """
        try:
            A, B, sys_dt = np.asarray(sys.A), np.asarray(sys.B), sys.dt
        except AttributeError:
            raise ConfigurationError("sys: expected a python-control StateSpace") from None
        if sys_dt is None or sys_dt is True:
            raise ConfigurationError(
                "sys: its sampling time is unspecified; pass a StateSpace with dt"
            )
        if sys_dt == 0:
            if dt is None:
                raise ConfigurationError(
                    "dt: a continuous-time StateSpace needs a sampling time dt"
                )
            return cls.from_continuous(A, B, dt)
        if dt is not None and not np.isclose(dt, sys_dt):
            raise ConfigurationError(
                f"dt: {dt} differs from the StateSpace's sampling time {sys_dt}"
            )
        return cls(A, B, dt=float(sys_dt))

    def step(self, x, u) -> np.ndarray:
        """Return the successor state ``A x + B u``."""
        return self.A @ x + self.B @ u

    def check_state(self, x, name: str = "x0") -> np.ndarray:
        """Return ``x`` as a finite state vector of this system, or raise naming ``name``.

        Entries beyond :data:`MAX_STATE_MAGNITUDE` (``1e100``) in magnitude are rejected.  A
        float64 vector of the right length takes a fast path that never warns: up to 64
        states it works on Python floats (a finite sum means no NaN or inf, then the smallest
        and largest entry are compared with the bound), beyond that on ``np.abs(x).max()``.
        """
        if type(x) is np.ndarray and x.dtype == np.float64 and x.shape == (self.n_x,):
            if self.n_x <= 64:
                xs = x.tolist()
                if (
                    math.isfinite(sum(xs))
                    and -MAX_STATE_MAGNITUDE <= min(xs)
                    and max(xs) <= MAX_STATE_MAGNITUDE
                ):
                    return x.copy()
            elif float(np.abs(x).max()) <= MAX_STATE_MAGNITUDE:
                return x.copy()
        return bounded_vector(name, x, self.n_x)

    def __repr__(self) -> str:
        dt = "" if self.dt is None else f", dt={self.dt:g}"
        return f"LinearSystem(n_x={self.n_x}, n_u={self.n_u}{dt})"


def bounded_vector(name: str, value, n: int) -> np.ndarray:
    """``value`` as a finite vector of ``n`` entries, each at most :data:`MAX_STATE_MAGNITUDE`."""
    x = as_vector(name, value, n)
    big = float(np.abs(x).max(initial=0.0))
    if big > MAX_STATE_MAGNITUDE:
        raise ConfigurationError(
            f"{name}: an entry of magnitude {big:.3g} is beyond {MAX_STATE_MAGNITUDE:g} "
            "(rescale the model: the QP's products would overflow)"
        )
    return x


def _names(value, size: int, key: str) -> tuple[str, ...]:
    """``()`` or ``size`` non-empty strings."""
    if value is None or (not isinstance(value, str) and len(value) == 0):
        return ()
    if isinstance(value, str):
        raise ConfigurationError(f"{key}: expected a sequence of {size} strings, got a string")
    names = tuple(value)
    if len(names) != size or not all(isinstance(v, str) and v.strip() for v in names):
        raise ConfigurationError(f"{key}: expected {size} non-empty strings, got {value!r}")
    dup = sorted({v for v in names if names.count(v) > 1})
    if dup:  # they name CSV columns and figure axes
        raise ConfigurationError(f"{key}: the name {dup[0]!r} appears twice; names must differ")
    return names


def double_integrator(dims: int = 2, dt: float = 0.2) -> LinearSystem:
    """A ``dims``-axis double integrator with exact zero-order hold.

    The state is ``[p_1..p_dims, v_1..v_dims]`` and the input the accelerations
    ``[a_1..a_dims]``, as in Section IV of the paper (``dims = 2``).

    Parameters
    ----------
    dims : int
        Number of axes (>= 1).
    dt : float
        Sampling time (> 0).

    Returns
    -------
    LinearSystem
    """
    if isinstance(dims, bool) or not isinstance(dims, int) or dims < 1:
        raise ConfigurationError(f"dims: must be a positive integer, got {dims!r}")
    eye, zero = np.eye(dims), np.zeros((dims, dims))
    Ac = np.block([[zero, eye], [zero, zero]])
    Bc = np.vstack([zero, eye])
    return LinearSystem.from_continuous(Ac, Bc, dt)

"""Additive noise models: process disturbances ``w(k)`` and measurement noise ``v(k)``.

A closed loop with uncertainty (:func:`chmpc.simulation.simulate` with ``disturbance`` or
``measurement_noise``) runs

    ``y(k) = x(k) + v(k)``                  (what the controller sees)
    ``x(k+1) = f_plant(x(k), u(k)) + w(k)``  (what happens)

and every model here serves as either ``w`` or ``v``:

* :class:`GaussianNoise` -- ``N(mean, cov)``, with a covariance matrix, a vector of variances
  or a vector of standard deviations;
* :class:`UniformNoise` -- uniform in the box ``lower <= w <= upper``;
* :class:`NoiseSequence` -- a given realisation (one row per step);
* :class:`NoiseFunction` -- a callable ``fn(k, x, u, rng)``.

Every random draw comes from a ``numpy.random.Generator`` that the loop seeds, so a loop is
reproducible from its seed.  The random models draw a whole realisation at once
(:meth:`AdditiveNoise.realize`); the first rows do not depend on how many are drawn.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from chmpc._validation import as_float_array, as_vector, check_psd, weight_matrix
from chmpc.errors import ConfigurationError
from chmpc.model.systems import MAX_STATE_MAGNITUDE

__all__ = [
    "AdditiveNoise",
    "GaussianNoise",
    "NoiseFunction",
    "NoiseSequence",
    "UniformNoise",
    "as_noise",
]


class AdditiveNoise(ABC):
    """An additive noise model (a disturbance ``w(k)`` or a measurement noise ``v(k)``).

    Attributes
    ----------
    n : int or None
        Its dimension (``None``: not known before the first draw, a :class:`NoiseFunction`).
    kind : str
        ``"gaussian"``, ``"uniform"``, ``"sequence"`` or ``"function"``.
    """

    n: int | None
    kind: str = ""

    @abstractmethod
    def realize(self, rng: np.random.Generator, count: int, name: str) -> np.ndarray | None:
        """A realisation of ``count`` draws, shape ``(count, n)``; ``None`` if drawn per step.

        Parameters
        ----------
        rng : numpy.random.Generator
            The loop's seeded generator for this noise.
        count : int
            How many draws the loop may need.
        name : str
            Named in errors (``"disturbance"``, ``"measurement_noise"``).
        """

    def draw(self, k: int, x: np.ndarray, u: np.ndarray | None, rng: np.random.Generator):
        """One draw at step ``k`` (only models whose :meth:`realize` returns ``None``)."""
        raise NotImplementedError  # pragma: no cover - every model either realises or draws

    @abstractmethod
    def describe(self) -> dict[str, Any]:
        """A JSON-ready description (``kind`` and the parameters)."""


def _vector_or_none(name: str, value) -> np.ndarray | None:
    return None if value is None else as_vector(name, value)


@dataclass(frozen=True, eq=False)
class GaussianNoise(AdditiveNoise):
    """Gaussian noise ``N(mean, cov)``, independent from step to step.

    Give exactly one of ``cov`` and ``std``.

    Parameters
    ----------
    cov : array_like, optional
        The covariance: a symmetric positive semidefinite matrix ``(n, n)``, or a vector of
        ``n`` variances (a diagonal covariance).
    std : array_like, optional
        A vector of ``n`` standard deviations (``>= 0``): ``cov = diag(std**2)``.
    mean : array_like, optional
        The mean (default zero).

    Raises
    ------
    ConfigurationError
        Naming ``cov``, ``std`` or ``mean``: a negative variance or standard deviation, a
        covariance that is not symmetric positive semidefinite, NaN or inf, or lengths that
        do not agree.
    """

    cov: Any = None
    std: Any = None
    mean: Any = None
    n: int = field(init=False)
    kind = "gaussian"

    def __post_init__(self) -> None:
        if (self.cov is None) == (self.std is None):
            raise ConfigurationError("cov: give exactly one of cov and std")
        diag = None
        if self.std is not None:
            std = as_vector("std", self.std)
            if (std < 0).any():
                raise ConfigurationError(
                    f"std: standard deviations must be >= 0, got {float(std.min()):g}"
                )
            if (std > MAX_STATE_MAGNITUDE).any():  # its square would overflow, and so would x
                raise ConfigurationError(
                    f"std: standard deviations must be at most {MAX_STATE_MAGNITUDE:g} (the"
                    f" largest state chmpc accepts), got {float(std.max()):g}"
                )
            cov, diag = np.diag(std**2), std
        else:
            raw = as_float_array("cov", self.cov)
            if raw.ndim == 0:
                raise ConfigurationError(
                    "cov: expected a matrix (n, n) or a vector of n variances, got a scalar"
                )
            if raw.ndim == 1:
                var = as_vector("cov", raw)
                if (var < 0).any():
                    raise ConfigurationError(
                        f"cov: variances must be >= 0, got {float(var.min()):g}"
                    )
                cov, diag = np.diag(var), np.sqrt(var)
            else:
                cov = check_psd("cov", weight_matrix("cov", raw, raw.shape[0]), definite=False)
                if np.array_equal(cov, np.diag(np.diag(cov))):
                    diag = np.sqrt(np.maximum(np.diag(cov), 0.0))
        n = cov.shape[0]
        if n < 1:
            raise ConfigurationError("cov: is empty")
        mean = np.zeros(n) if self.mean is None else as_vector("mean", self.mean, n)
        for arr in (cov, mean):
            arr.setflags(write=False)
        object.__setattr__(self, "cov", cov)
        object.__setattr__(self, "std", None if diag is None else _frozen(diag))
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "n", n)

    def realize(self, rng: np.random.Generator, count: int, name: str) -> np.ndarray:
        """``count`` independent draws, shape ``(count, n)`` (see :class:`AdditiveNoise`)."""
        if self.std is not None:  # diagonal: mean + std * z
            return self.mean + self.std * rng.standard_normal((count, self.n))
        try:
            np.linalg.cholesky(self.cov)
            method = "cholesky"
        except np.linalg.LinAlgError:  # singular (semidefinite) covariance
            method = "eigh"
        return rng.multivariate_normal(
            self.mean, self.cov, size=count, method=method, check_valid="ignore"
        )

    def describe(self) -> dict[str, Any]:
        """``{"kind": "gaussian", "mean": ..., "cov": ...}``."""
        return {"kind": self.kind, "mean": self.mean.tolist(), "cov": self.cov.tolist()}


@dataclass(frozen=True, eq=False)
class UniformNoise(AdditiveNoise):
    """Noise uniform in the box ``lower <= w <= upper``, independent from step to step.

    Give ``lower`` and ``upper``, or ``bound`` for the symmetric box ``-bound <= w <= bound``.

    Parameters
    ----------
    lower, upper : array_like, optional
        Finite vectors of length ``n`` with ``lower <= upper`` (equal entries: a constant).
    bound : array_like, optional
        A vector of ``n`` half-widths (``>= 0``).

    Raises
    ------
    ConfigurationError
        Naming ``lower``, ``upper`` or ``bound``.
    """

    lower: Any = None
    upper: Any = None
    bound: Any = None
    n: int = field(init=False)
    kind = "uniform"

    def __post_init__(self) -> None:
        if self.bound is not None:
            if self.lower is not None or self.upper is not None:
                raise ConfigurationError("bound: give either bound or lower and upper, not both")
            b = as_vector("bound", self.bound)
            if (b < 0).any():
                raise ConfigurationError(f"bound: half-widths must be >= 0, got {float(b.min()):g}")
            lo, hi = -b, b.copy()
        else:
            for key in ("lower", "upper"):
                if getattr(self, key) is None:
                    raise ConfigurationError(f"{key}: missing (give lower and upper, or bound)")
            lo = as_vector("lower", self.lower)
            hi = as_vector("upper", self.upper, lo.size)
            bad = np.flatnonzero(lo > hi)
            if bad.size:
                i = int(bad[0])
                raise ConfigurationError(f"upper: entry {i} ({hi[i]:g}) is below lower ({lo[i]:g})")
        if lo.size < 1:
            raise ConfigurationError("lower: is empty")
        object.__setattr__(self, "lower", _frozen(lo))
        object.__setattr__(self, "upper", _frozen(hi))
        object.__setattr__(self, "bound", None)
        object.__setattr__(self, "n", lo.size)

    def realize(self, rng: np.random.Generator, count: int, name: str) -> np.ndarray:
        """``count`` independent draws, shape ``(count, n)``."""
        return rng.uniform(self.lower, self.upper, size=(count, self.n))

    def describe(self) -> dict[str, Any]:
        """``{"kind": "uniform", "lower": ..., "upper": ...}``."""
        return {"kind": self.kind, "lower": self.lower.tolist(), "upper": self.upper.tolist()}


@dataclass(frozen=True, eq=False)
class NoiseSequence(AdditiveNoise):
    """A given realisation: row ``k`` is the noise at step ``k``.

    Parameters
    ----------
    values : array_like, shape (K, n)
        Finite.  A loop needs a row per step it may take: ``max_steps`` rows as a
        disturbance, ``max_steps + 1`` as measurement noise (one per state ``x(0) .. x(T)``).
    """

    values: Any
    n: int = field(init=False)
    kind = "sequence"

    def __post_init__(self) -> None:
        arr = as_float_array("values", self.values)
        if arr.ndim != 2 or arr.shape[0] < 1 or arr.shape[1] < 1:
            raise ConfigurationError(
                f"values: expected a non-empty array of shape (steps, n), got shape {arr.shape}"
            )
        if not np.isfinite(arr).all():
            raise ConfigurationError("values: contains NaN or inf")
        object.__setattr__(self, "values", _frozen(arr))
        object.__setattr__(self, "n", arr.shape[1])

    def realize(self, rng: np.random.Generator, count: int, name: str) -> np.ndarray:
        """The first ``count`` rows (the rng is not used)."""
        K = self.values.shape[0]
        if K < count:
            raise ConfigurationError(
                f"{name}: the sequence has {K} rows, the loop needs {count} (one per step it may"
                " take; give more rows or lower max_steps)"
            )
        return self.values[:count]

    def describe(self) -> dict[str, Any]:
        """``{"kind": "sequence", "rows": K}``."""
        return {"kind": self.kind, "rows": int(self.values.shape[0])}


@dataclass(frozen=True, eq=False)
class NoiseFunction(AdditiveNoise):
    """Noise from a callable, drawn step by step.

    Parameters
    ----------
    fn : callable ``fn(k, x, u, rng) -> array (n,)``
        ``k`` the step, ``x`` the true state ``x(k)``, ``u`` the applied input ``u(k)`` (``None``
        for measurement noise: it is drawn before the input is known), ``rng`` the loop's
        seeded ``numpy.random.Generator`` for this noise.  Each draw is checked (length ``n``,
        finite).
    n : int, optional
        The dimension (default: the state's).
    name : str, optional
        A label for results (default: the callable's name).
    """

    fn: Callable[..., Any]
    n: int | None = None
    name: str = ""
    kind = "function"

    def __post_init__(self) -> None:
        if not callable(self.fn):
            raise ConfigurationError(f"fn: expected a callable, got {type(self.fn).__name__}")
        if self.n is not None and (
            isinstance(self.n, bool) or not isinstance(self.n, int) or self.n < 1
        ):
            raise ConfigurationError(f"n: expected a positive integer, got {self.n!r}")
        if not self.name:
            object.__setattr__(self, "name", getattr(self.fn, "__name__", type(self.fn).__name__))

    def realize(self, rng: np.random.Generator, count: int, name: str) -> None:
        """``None``: a function is drawn step by step (:meth:`draw`)."""
        return None

    def draw(self, k: int, x: np.ndarray, u: np.ndarray | None, rng: np.random.Generator):
        """``fn(k, x, u, rng)`` as it is (the loop checks it)."""
        return self.fn(k, x, u, rng)

    def describe(self) -> dict[str, Any]:
        """``{"kind": "function", "name": ...}``."""
        return {"kind": self.kind, "name": self.name}


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


def as_noise(value, n: int, name: str) -> AdditiveNoise | None:
    """``value`` as a noise model of dimension ``n``, or ``None``.

    Parameters
    ----------
    value : AdditiveNoise, array_like (K, n), callable or None
        A model; an array is a :class:`NoiseSequence`; a callable ``fn(k, x, u, rng)`` a
        :class:`NoiseFunction`.
    n : int
        The state dimension.
    name : str
        Named in errors (``"disturbance"``, ``"measurement_noise"``).

    Raises
    ------
    ConfigurationError
        Naming ``name``: a model of another dimension or something that is not a model.
    """
    if value is None:
        return None
    if isinstance(value, AdditiveNoise):
        model = value
    elif callable(value):
        model = NoiseFunction(value)
    elif isinstance(value, (list, tuple, np.ndarray)):
        try:
            model = NoiseSequence(value)
        except ConfigurationError as exc:
            raise ConfigurationError(f"{name}: {str(exc).removeprefix('values: ')}") from None
    else:
        raise ConfigurationError(
            f"{name}: expected a noise model (GaussianNoise, UniformNoise, NoiseSequence,"
            f" NoiseFunction), an array (steps, n) or a callable fn(k, x, u, rng), got"
            f" {type(value).__name__}"
        )
    if model.n is not None and model.n != n:
        raise ConfigurationError(f"{name}: has dimension {model.n}, the system has {n} states")
    return model

"""Small helpers that turn user input into checked float arrays (internal)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from chmpc.errors import ConfigurationError


def as_float_array(name: str, value, what: str = "matrix") -> np.ndarray:
    """Return ``value`` as a float array, or raise a :class:`ConfigurationError` naming ``name``.

    A ragged or non-numeric value is reported as such, not as numpy's bare ValueError.
    """
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigurationError(f"{name}: not a numeric {what} ({exc})") from None


def as_matrix(name: str, value, shape: tuple[int | None, int | None] = (None, None)) -> np.ndarray:
    """Return ``value`` as a finite 2-D float array, checking its shape.

    ``None`` in ``shape`` means "any size".  Scalars and 1-D input are *not* promoted, so a
    wrong shape is reported instead of silently reinterpreted.
    """
    arr = as_float_array(name, value)
    if arr.ndim != 2:
        raise ConfigurationError(
            f"{name}: expected a 2-D matrix, got an array of shape {arr.shape}"
        )
    _check_shape(name, arr.shape, shape)
    _check_finite(name, arr)
    return arr


def as_vector(
    name: str, value, length: int | None = None, *, allow_inf: bool = False
) -> np.ndarray:
    """Return ``value`` as a 1-D float array of the given length (scalars are length 1)."""
    arr = as_float_array(name, value, "vector")
    if arr.ndim == 0:
        arr = arr.reshape(1)
    if arr.ndim != 1:
        raise ConfigurationError(f"{name}: expected a vector, got an array of shape {arr.shape}")
    if length is not None and arr.shape[0] != length:
        raise ConfigurationError(f"{name}: expected length {length}, got length {arr.shape[0]}")
    if allow_inf:
        if np.isnan(arr).any():
            raise ConfigurationError(f"{name}: contains NaN")
    else:
        _check_finite(name, arr)
    return arr


def as_scalar(name: str, value) -> float:
    """Return ``value`` as a finite float (a string or a boolean is refused, as in scenario files)."""
    if isinstance(value, bool):
        raise ConfigurationError(f"{name}: expected a number, got a boolean")
    if isinstance(value, (str, bytes)):
        raise ConfigurationError(f"{name}: expected a number, got the string {value!r}")
    if isinstance(value, complex) or np.iscomplexobj(value):
        raise ConfigurationError(f"{name}: expected a real number, got {value!r}")
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ConfigurationError(f"{name}: expected a number, got {value!r}") from None
    if not np.isfinite(out):
        raise ConfigurationError(f"{name}: must be finite, got {out}")
    return out


def as_int(name: str, value, minimum: int | None = None) -> int:
    """Return ``value`` as an int: an ``int`` or a NumPy integer, not a float nor a boolean.

    As strict as the scenario files (``M = 5.0`` is refused there, and so here).
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ConfigurationError(f"{name}: expected an integer, got {value!r}")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ConfigurationError(f"{name}: must be >= {minimum}, got {value}")
    return value


def check_psd(name: str, mat: np.ndarray, *, definite: bool) -> np.ndarray:
    """Check that ``mat`` is square, symmetric and positive (semi)definite; return it symmetrised."""
    if mat.shape[0] != mat.shape[1]:
        raise ConfigurationError(f"{name}: must be square, got shape {mat.shape}")
    top = float(np.abs(mat).max(initial=0.0))
    if top > MAX_WEIGHT:
        raise ConfigurationError(
            f"{name}: entries must be at most {MAX_WEIGHT:g} in magnitude, got {top:.3g} (the"
            " QP's products of weights would overflow)"
        )
    scale = max(1.0, top)
    if not np.allclose(mat, mat.T, rtol=1e-10, atol=1e-12 * scale):
        raise ConfigurationError(f"{name}: must be symmetric")
    sym = 0.5 * (mat + mat.T)
    eig = np.linalg.eigvalsh(sym) if sym.size else np.zeros(0)
    tol = 1e-12 * scale * max(1, sym.shape[0])
    if definite and (eig.size == 0 or eig.min() <= tol):
        raise ConfigurationError(
            f"{name}: must be positive definite (smallest eigenvalue {eig.min():.3g})"
        )
    if not definite and eig.size and eig.min() < -tol:
        raise ConfigurationError(
            f"{name}: must be positive semidefinite (smallest eigenvalue {eig.min():.3g})"
        )
    return sym


def weight_matrix(name: str, value, size: int) -> np.ndarray:
    """Accept a flat list as a diagonal or a nested list as a full weight matrix."""
    arr = value if isinstance(value, np.ndarray) else as_float_array(name, value)
    if np.ndim(arr) == 0:
        arr = np.full(size, float(arr))
    if np.ndim(arr) == 1:
        return np.diag(as_vector(name, arr, size))
    return as_matrix(name, arr, (size, size))


def _check_shape(name: str, actual: Sequence[int], expected: Sequence[int | None]) -> None:
    for axis, (a, e) in enumerate(zip(actual, expected, strict=True)):
        if e is not None and a != e:
            want = "x".join("?" if s is None else str(s) for s in expected)
            got = "x".join(str(s) for s in actual)
            raise ConfigurationError(f"{name}: expected shape {want}, got {got} (axis {axis})")


def _check_finite(name: str, arr: np.ndarray) -> None:
    if np.isnan(arr).any():
        raise ConfigurationError(f"{name}: contains NaN")
    if not np.isfinite(arr).all():
        raise ConfigurationError(f"{name}: contains inf")


def finite_or_none(v) -> float | None:
    """``float(v)``, or ``None`` when ``v`` is ``None``, NaN or infinite (for JSON and summaries).

    Where nothing was measured (or a value is not finite) chmpc reports ``None`` / ``null``,
    never NaN.
    """
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None


def as_name(where: str, value) -> str:
    """Return ``value`` as a group or variable name: a non-empty string (``5``, ``None`` refused)."""
    if not isinstance(value, str) or not value.strip():
        raise ConfigurationError(f"{where}: expected a non-empty string, got {value!r}")
    return value


#: The largest magnitude of a weight entry (``Q``, ``R``, ``P``, ...): the QP sums products
#: of weights, states and inputs, which must stay finite in double precision.
MAX_WEIGHT = 1e150


def no_overflow(what: str):
    """Decorator: a floating-point overflow inside the call is a ``ConfigurationError``.

    Forming a QP multiplies the model's matrices up to the horizon (``A^N``) and the weights;
    where that overflows double precision the problem cannot be solved, and the error says so
    instead of warning and failing later.
    """
    import functools

    def wrap(fn):
        @functools.wraps(fn)
        def inner(*args, **kwargs):
            with np.errstate(over="raise"):
                try:
                    return fn(*args, **kwargs)
                except FloatingPointError:
                    raise ConfigurationError(
                        f"{what}: its numbers overflow double precision while it is formed (the"
                        " model's powers A^N or the weights are too large); scale the problem or"
                        " shorten the horizon"
                    ) from None

        return inner

    return wrap


def fmt(v: float | None, spec: str = ".6g") -> str:
    """Format a number for the text summaries (``n/a`` for ``None``)."""
    return "n/a" if v is None else format(v, spec)


def short_number(value: float | None) -> str:
    """A number as a repr shows it: six significant digits, ``None`` as is."""
    return "None" if value is None else format(value, ".6g")


class Summary(str):
    """The text table of a result (what the CLI prints for it), as returned by ``summary()``.

    A ``str`` in every respect; its ``repr`` is the text itself, so that an interactive
    session shows the table, not one long quoted line.
    """

    __slots__ = ()

    def __repr__(self) -> str:
        """The text itself (without a trailing newline)."""
        return str(self).rstrip("\n")


def duration(seconds: float | None) -> str:
    """A measured time in a unit that reads well: ``812.4 us``, ``14.3 ms``, ``2.51 s``.

    Parameters
    ----------
    seconds : float or None
        The time; ``None`` or a value that is not finite: nothing was measured.

    Returns
    -------
    str
        ``"-"`` where nothing was measured; microseconds below 1 ms, milliseconds below
        1 s, seconds above.
    """
    if seconds is None or not math.isfinite(seconds):
        return "-"
    if seconds < 1e-3:
        return f"{seconds * 1e6:.1f} us"
    if seconds < 1.0:
        return f"{seconds * 1e3:.1f} ms"
    return f"{seconds:.3g} s"


def did_you_mean(word: str, choices: Sequence[str]) -> str:
    """``" (did you mean 'paper'?)"`` for a misspelt ``word``, or ``""`` where none is close.

    Parameters
    ----------
    word : str
        What the user wrote.
    choices : sequence of str
        What is allowed.

    Returns
    -------
    str
        The closest choice by :func:`difflib.get_close_matches` (ratio >= 0.6), as a clause
        to append to an error message; ``""`` when none is close or ``word`` is a choice.
    """
    import difflib

    if word in choices:
        return ""
    close = difflib.get_close_matches(str(word), [str(c) for c in choices], n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""

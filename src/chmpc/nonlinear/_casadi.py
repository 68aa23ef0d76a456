"""CasADi helpers of the nonlinear path: the lazy import, functions from expressions, names and error texts."""

from __future__ import annotations

import re
from collections.abc import Sequence

from chmpc.errors import ConfigurationError

__all__ = []


def _casadi():
    """Import CasADi, or raise a ConfigurationError that says how to install it."""
    try:
        import casadi
    except ImportError:  # pragma: no cover - depends on the environment
        raise ConfigurationError(
            "casadi: the nonlinear extension needs CasADi (pip install 'chmpc[nonlinear]')"
        ) from None
    return casadi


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

"""What the certificates keep between calls: tail controllers shared by equal problems.

A certificate of a linear controller solves the tail problems ``V_1 .. V_N``; building their
condensed QPs and solvers (about 1.2-1.7 ms each at ``N = 20``) is most of an ``analyze`` call
on a fresh controller.  The tails, the Riccati maps near the origin and the bracket's fully
constrained problem are kept in a *kept set*, a dict per controller content:

* the key is :func:`~chmpc.model.fingerprint.content_key` of everything a
  :class:`~chmpc.linear.controller.ConstraintHorizonMPC` builds its tails from: its problem
  (system, cost, constraints, terminal ingredients, outputs, reference and target, ``N``, ``M``,
  the groups' horizons; arrays by dtype, shape and bytes), the solver, its options and
  ``u(-1)``.  A fresh controller of a problem certified before in the same thread finds the
  tails built then; a controller that differs in any datum gets a kept set of its own.
  Controllers of other classes (subclasses included, whose extra state the key would not see)
  and problems that are not plain data keep their set on the controller object, as before;
* every thread has its own kept sets (a study's threads never share a solver), at most
  :data:`DEFAULT_SIZE` of them, the least recently used dropped first;
* the evaluator that uses a kept tail resets it first (a cold start, as a new controller's) and
  holds it while it lives: another evaluator that asks for that tail meanwhile builds its own
  (:meth:`chmpc.certificates.ValueFunctionEvaluator.tail`), so results never depend on what
  was kept.

Turn it off with ``set_tail_cache(False)`` or the environment variable
``CHMPC_TAIL_CACHE=0`` (then each controller keeps its own tails, the behaviour before);
``CHMPC_TAIL_CACHE_SIZE`` sets the bound.
"""

from __future__ import annotations

import os
import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from chmpc.errors import ConfigurationError
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.model.fingerprint import content_key

__all__ = [
    "DEFAULT_SIZE",
    "TailCacheInfo",
    "clear_tail_cache",
    "kept_set",
    "set_tail_cache",
    "tail_cache_info",
]

#: Kept sets per thread by default (one per distinct controller content).  At N = 20 a set of
#: ``paper-certificate`` (12 tails, the Riccati maps, the bracket's controller) holds about
#: 0.5 MB (``bench/README.md``); its size grows like ``N^3`` (the tails' Hessians).
DEFAULT_SIZE = 32


def _env_enabled() -> bool:
    return os.environ.get("CHMPC_TAIL_CACHE", "1").strip().lower() not in (
        "0",
        "false",
        "no",
        "off",
    )


def _env_size() -> int:
    raw = os.environ.get("CHMPC_TAIL_CACHE_SIZE", "")
    try:
        size = int(raw) if raw.strip() else DEFAULT_SIZE
    except ValueError:
        raise ConfigurationError(
            f"CHMPC_TAIL_CACHE_SIZE: expected a whole number, got {raw!r}"
        ) from None
    if size < 1:
        raise ConfigurationError(f"CHMPC_TAIL_CACHE_SIZE: must be >= 1, got {size}")
    return size


class _State:
    enabled: bool | None = None  # None: read the environment on first use
    size: int | None = None
    local = threading.local()


@dataclass(frozen=True)
class TailCacheInfo:
    """The state of this thread's kept sets.

    Attributes
    ----------
    enabled : bool
    size : int
        The bound (kept sets per thread).
    entries : int
        Kept sets held by this thread now.
    hits, misses : int
        Look-ups of this thread that found a kept set / made a new one.
    """

    enabled: bool
    size: int
    entries: int
    hits: int
    misses: int


def _enabled() -> bool:
    if _State.enabled is None:
        _State.enabled = _env_enabled()
    return _State.enabled


def _size() -> int:
    if _State.size is None:
        _State.size = _env_size()
    return _State.size


def _sets() -> OrderedDict:
    loc = _State.local
    sets = getattr(loc, "sets", None)
    if sets is None:
        sets = loc.sets = OrderedDict()
        loc.hits = loc.misses = 0
    return sets


def set_tail_cache(enabled: bool | None = None, size: int | None = None) -> None:
    """Turn the shared kept sets on or off, or change their bound (all threads).

    Parameters
    ----------
    enabled : bool, optional
        ``False``: every controller keeps its own tails (nothing shared between controllers);
        the kept sets of this thread are dropped.  ``None`` leaves it as it is.
    size : int, optional
        Kept sets per thread (>= 1); the least recently used beyond it are dropped at the next
        look-up.
    """
    if enabled is not None:
        if not isinstance(enabled, bool | np.bool_):
            raise ConfigurationError(f"enabled: expected True or False, got {enabled!r}")
        _State.enabled = bool(enabled)
        if not enabled:
            clear_tail_cache()
    if size is not None:
        if isinstance(size, bool) or not isinstance(size, int | np.integer) or size < 1:
            raise ConfigurationError(f"size: expected a whole number >= 1, got {size!r}")
        _State.size = int(size)


def clear_tail_cache() -> None:
    """Drop this thread's kept sets (controllers keep working; their tails are built anew)."""
    _sets().clear()


def tail_cache_info() -> TailCacheInfo:
    """The bound, the entries and the hit counts of this thread's kept sets."""
    sets = _sets()
    loc = _State.local
    return TailCacheInfo(_enabled(), _size(), len(sets), loc.hits, loc.misses)


def _controller_key(controller) -> bytes | None:
    """The content key of a ``ConstraintHorizonMPC`` (memoized on it while its data are the same)."""
    d = controller.__dict__
    memo = d.get("_content_key")
    problem, solver, options = controller.problem, controller.solver, controller.solver_options
    up = controller.u_prev0
    if (
        memo is not None
        and memo[0] is problem
        and memo[1] == solver
        and memo[2] == options
        and np.array_equal(memo[3], up)
        and memo[3].dtype == up.dtype
    ):
        return memo[4]
    key = content_key("ConstraintHorizonMPC", problem, solver, options, up)
    d["_content_key"] = (problem, solver, dict(options), np.array(up), key)
    return key


def kept_set(controller) -> dict | None:
    """The kept set of ``controller``: a dict shared by equal controllers of this thread.

    ``None`` when nothing can be kept (a controller without an instance dict).  Controllers
    that cannot be shared by content (see the module docstring), or all of them while the
    cache is off, get a dict on the controller itself.
    """
    if type(controller) is ConstraintHorizonMPC and _enabled():
        key = _controller_key(controller)
        if key is not None:
            sets = _sets()
            loc = _State.local
            kept = sets.get(key)
            if kept is None:
                loc.misses += 1
                kept = sets[key] = {}
                size = _size()
                while len(sets) > size:
                    sets.popitem(last=False)
            else:
                loc.hits += 1
                sets.move_to_end(key)
            return kept
    own = getattr(controller, "_tail_cache", None)
    if own is None:
        try:
            own = controller.__dict__.setdefault("_tail_cache", {})
        except AttributeError:  # no instance dict (slots): build tails anew each time
            return None
    return own

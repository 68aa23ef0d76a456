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
  Controllers of other classes (subclasses included, whose extra state the key would not see,
  unless their class body sets ``_tails_by_content = True``: a subclass that adds no state,
  like the sweep worker's) and problems that are not plain data keep their set on the
  controller object, as before;
* every thread has its own kept sets (a study's threads never share a solver), at most
  :data:`DEFAULT_SIZE` of them holding at most :data:`DEFAULT_BYTES` (estimated, see
  :func:`estimated_bytes`), the least recently used dropped first;
* the evaluator that uses a kept tail resets it first (a cold start, as a new controller's) and
  holds it while it lives: another evaluator that asks for that tail meanwhile builds its own
  (:meth:`chmpc.certificates.ValueFunctionEvaluator.tail`), so results never depend on what
  was kept.

Tails are also shared across *different* controllers: ``problem.tail(n)`` of ``(N, M)`` is the
horizon-``n`` problem with state constraints on ``max(0, M - (N - n))`` steps, so the ``n``-step
tails of every ``(N, M)`` with the same ``N - M`` (and of every ``M <= N - n``) are the same
problem.  On a
miss in its kept set, :meth:`~chmpc.certificates.ValueFunctionEvaluator.tail` asks
:func:`tail_slot` for the tail by the *tail problem's* content (the key of the tail problem,
the solver, its options and ``u(-1)``), in a second LRU per thread of at most
:data:`DEFAULT_TAILS` tail controllers and :data:`DEFAULT_TAIL_BYTES` estimated bytes, and
keeps a tail it builds there too (:meth:`TailSlot.keep`).  The same rules hold: only
plain-data problems of controllers that share by content and build their tails as
``ConstraintHorizonMPC.tail_controller`` does, only tails of the exact class; a reused tail is
reset and held by its evaluator, a held one is never handed to another live evaluator.  A
tail can be in a kept set and in this LRU at once (the same object): the memory both hold is
at most the sum of their bounds.  Two costs are kept off the tails that no other controller
asks for: the content key is formed only once a kept tail has the same *signature* (horizon,
constraint horizons, dimensions, solver; ``_TailStore``), and a tail's estimated bytes
count from the time a kept set holding it is measured (one walk for both).

Turn it off with ``set_tail_cache(False)`` or the environment variable
``CHMPC_TAIL_CACHE=0`` (then each controller keeps its own tails, the behaviour before);
``CHMPC_TAIL_CACHE_SIZE`` and ``CHMPC_TAIL_CACHE_BYTES`` set the bounds of the kept sets,
``CHMPC_TAIL_CACHE_TAILS`` and ``CHMPC_TAIL_CACHE_TAIL_BYTES`` those of the tails by content.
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
    "DEFAULT_BYTES",
    "DEFAULT_SIZE",
    "DEFAULT_TAILS",
    "DEFAULT_TAIL_BYTES",
    "KeptSet",
    "TailCacheInfo",
    "TailSlot",
    "clear_tail_cache",
    "estimated_bytes",
    "kept_set",
    "set_tail_cache",
    "tail_cache_info",
    "tail_slot",
]

#: Kept sets per thread by default (one per distinct controller content).  What one set of
#: ``paper-certificate`` (the tails, the Riccati maps, the bracket's controller) adds to the
#: process at N = 20, 50, 100: ``python bench/bench_tail_cache.py`` (``bench/README.md``).
DEFAULT_SIZE = 32

#: Estimated bytes of the kept sets of one thread, by default (:func:`estimated_bytes`).
DEFAULT_BYTES = 256 * 2**20

#: Tail controllers per thread kept by the content of their tail problem, by default.  The
#: certificates of one Fig. 2 grid (N = 20, M = 1 .. 19) use 209 distinct tails; a sweep over
#: N = 16 .. 20 finds its shared tails with 256 (0.69x the time of analyze without them) but
#: not with 128 (1.0x); the full reproduction, which shares none, took 4.5% longer with 512
#: and 1.7% with 128 (one run each, ``bench/README.md``; the tails kept alive are the likely
#: cost, e.g. the garbage collector's walks, not measured).
DEFAULT_TAILS = 256

#: Estimated bytes of those tail controllers of one thread, by default.
DEFAULT_TAIL_BYTES = 256 * 2**20

#: :func:`estimated_bytes` counts the NumPy arrays a kept set reaches, times this: the solvers'
#: own copies and the Python objects.
_OVERHEAD = 1.5


def _env_enabled() -> bool:
    return os.environ.get("CHMPC_TAIL_CACHE", "1").strip().lower() not in (
        "0",
        "false",
        "no",
        "off",
    )


def _env_int(name: str, default: int) -> int:
    raw = os.environ.get(name, "")
    try:
        value = int(raw) if raw.strip() else default
    except ValueError:
        raise ConfigurationError(f"{name}: expected a whole number, got {raw!r}") from None
    if value < 1:
        raise ConfigurationError(f"{name}: must be >= 1, got {value}")
    return value


def _env_tails() -> int:
    return _env_int("CHMPC_TAIL_CACHE_TAILS", DEFAULT_TAILS)


def _env_tail_bytes() -> int:
    return _env_int("CHMPC_TAIL_CACHE_TAIL_BYTES", DEFAULT_TAIL_BYTES)


def _env_size() -> int:
    return _env_int("CHMPC_TAIL_CACHE_SIZE", DEFAULT_SIZE)


def _env_bytes() -> int:
    return _env_int("CHMPC_TAIL_CACHE_BYTES", DEFAULT_BYTES)


class KeptSet(dict):
    """A kept set: a dict that knows when its estimated size must be measured again."""

    __slots__ = ("nbytes",)

    def __init__(self):
        super().__init__()
        self.nbytes: int | None = None

    def __setitem__(self, key, value) -> None:
        super().__setitem__(key, value)
        self.nbytes = None


def _tail_bytes(tail) -> int | None:
    """The estimated bytes of a tail controller once a kept set holding it was measured."""
    arrays = tail.__dict__.get("_estimated_arrays")
    return None if arrays is None else int(_OVERHEAD * sum(nbytes for _, nbytes in arrays))


def _walk_arrays(obj, seen: set, depth: int, out: list) -> None:
    """Append ``(array, nbytes)`` of every base array ``obj`` reaches that ``seen`` does not hold.

    A ``ConstraintHorizonMPC`` is walked once: the arrays found through it then are kept on it
    (``_estimated_arrays``, holding the arrays so that no other takes one's id), and a later
    walk counts those it has not seen; the tails by content take their estimates from there.
    """
    if depth > 16 or id(obj) in seen:
        return
    seen.add(id(obj))
    if type(obj) is ConstraintHorizonMPC:
        d = obj.__dict__
        arrays = d.get("_estimated_arrays")
        if arrays is None:
            start = len(out)
            _walk_arrays(d, seen, depth + 1, out)
            d["_estimated_arrays"] = out[start:]
        else:
            for a, nbytes in arrays:
                if id(a) not in seen:
                    seen.add(id(a))
                    out.append((a, nbytes))
        return
    if isinstance(obj, np.ndarray):
        base = obj
        while isinstance(base.base, np.ndarray):
            base = base.base
        if base is not obj:
            if id(base) in seen:
                return
            seen.add(id(base))
        out.append((base, base.nbytes))
        return
    if isinstance(obj, dict):
        for v in obj.values():
            _walk_arrays(v, seen, depth + 1, out)
    elif isinstance(obj, list | tuple):
        for v in obj:
            _walk_arrays(v, seen, depth + 1, out)
    else:
        d = getattr(obj, "__dict__", None)
        if isinstance(d, dict) and not isinstance(obj, type):
            _walk_arrays(d, seen, depth + 1, out)


def _array_bytes(obj, seen: set, depth: int) -> int:
    out: list[tuple[np.ndarray, int]] = []
    _walk_arrays(obj, seen, depth, out)
    return sum(nbytes for _, nbytes in out)


def estimated_bytes(kept: dict) -> int:
    """The memory a kept set holds, estimated: its NumPy arrays (each counted once) times 1.5.

    The factor stands for the solvers' own copies of the QP data and the Python objects
    (``python bench/bench_tail_cache.py`` compares the estimate with the growth of the
    process per kept set).
    """
    return int(_OVERHEAD * _array_bytes(kept, set(), 0))


class _State:
    enabled: bool | None = None  # None: read the environment on first use
    size: int | None = None
    max_bytes: int | None = None
    tails: int | None = None
    tail_bytes: int | None = None
    local = threading.local()


@dataclass(frozen=True)
class TailCacheInfo:
    """The state of this thread's kept sets.

    Attributes
    ----------
    enabled : bool
    size : int
        The bound (kept sets per thread).
    max_bytes : int
        The bound on their estimated bytes (:func:`estimated_bytes`).
    entries : int
        Kept sets held by this thread now.
    nbytes : int
        Their estimated bytes, as last measured (when a new set was made).
    hits, misses : int
        Look-ups of this thread that found a kept set / made a new one.
    tails, tail_bytes : int
        The bounds of the tails kept by the content of their tail problem (count, estimated
        bytes).
    tail_entries, tail_nbytes : int
        Those tails held by this thread now, and their estimated bytes as last measured.
    tail_hits, tail_misses : int
        Look-ups by tail content (on a miss in a kept set) that found a tail / found none.
    """

    enabled: bool
    size: int
    max_bytes: int
    entries: int
    nbytes: int
    hits: int
    misses: int
    tails: int = DEFAULT_TAILS
    tail_bytes: int = DEFAULT_TAIL_BYTES
    tail_entries: int = 0
    tail_nbytes: int = 0
    tail_hits: int = 0
    tail_misses: int = 0


def _setting(name: str):
    """``_State.<name>``, read from the environment on first use (``set_tail_cache`` sets it)."""
    value = getattr(_State, name)
    if value is None:
        value = _FROM_ENV[name]()
        setattr(_State, name, value)
    return value


#: Where each setting comes from when ``set_tail_cache`` has not set it.
_FROM_ENV = {
    "enabled": _env_enabled,
    "size": _env_size,
    "max_bytes": _env_bytes,
    "tails": _env_tails,
    "tail_bytes": _env_tail_bytes,
}


def _enabled() -> bool:
    return _setting("enabled")


def _sets() -> OrderedDict:
    loc = _State.local
    sets = getattr(loc, "sets", None)
    if sets is None:
        sets = loc.sets = OrderedDict()
        loc.hits = loc.misses = 0
    return sets


class _TailStore:
    """The tails by content of one thread.

    ``entries``: key -> ``[tail, estimated bytes or None, signature]``, least recently used
    first.  The key is the tail's content key, or ``("pending", id(tail))`` while no other
    tail of its *signature* (horizon, constraint horizons, dimensions, solver: what equal
    tail problems must share) was asked for: the content key (tens of microseconds) is formed
    only where a tail could be shared, so that a grid whose tails are all different (Fig. 2's
    N = 20, M = 1 .. 19) does not pay for it.  ``pending``: signature -> pending keys;
    ``keyed``: signature -> number of entries under a content key.
    """

    __slots__ = ("entries", "hits", "keyed", "misses", "nbytes", "pending", "unmeasured")

    def __init__(self):
        self.entries: OrderedDict = OrderedDict()
        self.pending: dict[tuple, list] = {}
        self.keyed: dict[tuple, int] = {}
        self.unmeasured: list[list] = []  # entries whose tails were not measured yet
        self.nbytes = 0  # the estimated bytes of the measured entries
        self.hits = self.misses = 0

    def clear(self) -> None:
        self.entries.clear()
        self.pending.clear()
        self.keyed.clear()
        self.unmeasured.clear()
        self.nbytes = 0

    def add(self, key, tail, sig: tuple) -> None:
        entry = self.entries[key] = [tail, None, sig]
        self.unmeasured.append(entry)
        if isinstance(key, tuple):
            self.pending.setdefault(sig, []).append(key)
        else:
            self.keyed[sig] = self.keyed.get(sig, 0) + 1

    def measure(self) -> None:
        """Count the tails measured since (by the walk of a kept set holding them)."""
        left = []
        for entry in self.unmeasured:
            if entry[1] is None:
                entry[1] = _tail_bytes(entry[0])
                if entry[1] is None:
                    left.append(entry)
                    continue
                self.nbytes += entry[1]
        self.unmeasured = left

    def drop_oldest(self) -> None:
        key, entry = self.entries.popitem(last=False)
        if entry[1] is None:
            entry[1] = 0  # not counted: no longer to be measured
        else:
            self.nbytes -= entry[1]
        sig = entry[2]
        if isinstance(key, tuple):
            keys = self.pending[sig]
            keys.remove(key)
            if not keys:
                del self.pending[sig]
        else:
            self.keyed[sig] -= 1
            if not self.keyed[sig]:
                del self.keyed[sig]

    def resolve(self, sig: tuple) -> None:
        """Give the pending tails of ``sig`` their content keys (another of ``sig`` is asked for)."""
        for key in self.pending.pop(sig, ()):
            entry = self.entries.pop(key)
            tail = entry[0]
            full = content_key(
                "ConstraintHorizonMPC.tail",
                tail.problem,
                tail.solver,
                tail.solver_options,
                tail.u_prev0,
            )
            if full is not None and full not in self.entries:
                self.entries[full] = entry
                self.keyed[sig] = self.keyed.get(sig, 0) + 1
            elif entry[1] is None:  # dropped: not to be measured
                entry[1] = 0
            else:
                self.nbytes -= entry[1]


def _tails() -> _TailStore:
    """The tails by content of this thread."""
    loc = _State.local
    store = getattr(loc, "tails", None)
    if store is None:
        store = loc.tails = _TailStore()
    return store


def _whole(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ConfigurationError(f"{name}: expected a whole number >= 1, got {value!r}")
    return int(value)


def set_tail_cache(
    enabled: bool | None = None,
    size: int | None = None,
    max_bytes: int | None = None,
    tails: int | None = None,
    tail_bytes: int | None = None,
) -> None:
    """Turn the shared kept sets on or off, or change their bounds (all threads).

    Parameters
    ----------
    enabled : bool, optional
        ``False``: every controller keeps its own tails (nothing shared between controllers);
        the kept sets of this thread are dropped.  ``None`` leaves it as it is.
    size : int, optional
        Kept sets per thread (>= 1); the least recently used beyond it are dropped when the
        next new set is made.
    max_bytes : int, optional
        Estimated bytes of the kept sets per thread (>= 1, :func:`estimated_bytes`); the least
        recently used are dropped, when a new set is made, until the others fit (the newest
        is always kept).
    tails : int, optional
        Tail controllers per thread kept by the content of their tail problem (>= 1); the
        least recently used beyond it are dropped when the next new tail is kept.
    tail_bytes : int, optional
        Their estimated bytes per thread (>= 1), enforced in the same way.
    """
    if enabled is not None:
        if not isinstance(enabled, bool | np.bool_):
            raise ConfigurationError(f"enabled: expected True or False, got {enabled!r}")
        _State.enabled = bool(enabled)
        if not enabled:
            clear_tail_cache()
    if size is not None:
        _State.size = _whole("size", size)
    if max_bytes is not None:
        _State.max_bytes = _whole("max_bytes", max_bytes)
    if tails is not None:
        _State.tails = _whole("tails", tails)
    if tail_bytes is not None:
        _State.tail_bytes = _whole("tail_bytes", tail_bytes)


def clear_tail_cache() -> None:
    """Drop this thread's kept sets and tails (controllers keep working; tails are built anew)."""
    _sets().clear()
    _tails().clear()


def tail_cache_info() -> TailCacheInfo:
    """The bounds, the entries and the hit counts of this thread's kept sets and tails."""
    sets, tails = _sets(), _tails()
    loc = _State.local
    nbytes = sum(k.nbytes or 0 for k in sets.values())
    tail_nbytes = tails.nbytes
    return TailCacheInfo(
        _enabled(),
        _setting("size"),
        _setting("max_bytes"),
        len(sets),
        nbytes,
        loc.hits,
        loc.misses,
        _setting("tails"),
        _setting("tail_bytes"),
        len(tails.entries),
        tail_nbytes,
        tails.hits,
        tails.misses,
    )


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
        and memo[3] == (up.dtype.str, up.shape, up.tobytes())
    ):
        return memo[4]
    nodes: dict = {}  # the digests of the problem's parts, for the keys of its tails
    key = content_key("ConstraintHorizonMPC", problem, solver, options, up, memo=nodes)
    d["_content_key"] = (
        problem,
        solver,
        dict(options),
        (up.dtype.str, up.shape, up.tobytes()),
        key,
        nodes,
    )
    return key


def _make_room(sets: OrderedDict) -> None:
    """Drop the least recently used kept sets until one more fits both bounds."""
    for kept in sets.values():
        if kept.nbytes is None:
            kept.nbytes = estimated_bytes(kept)
    size, budget = _setting("size"), _setting("max_bytes")
    total = sum(k.nbytes for k in sets.values())
    while sets and (len(sets) >= size or total > budget):
        _, old = sets.popitem(last=False)
        total -= old.nbytes


def _shares_by_content(cls: type) -> bool:
    """Whether controllers of ``cls`` may share kept sets by content.

    ``ConstraintHorizonMPC`` itself, and a subclass whose own class body says so
    (``_tails_by_content = True``; a subclass does not inherit the claim).
    """
    return cls is ConstraintHorizonMPC or (
        issubclass(cls, ConstraintHorizonMPC) and cls.__dict__.get("_tails_by_content") is True
    )


def kept_set(controller) -> dict | None:
    """The kept set of ``controller``: a dict shared by equal controllers of this thread.

    ``None`` when nothing can be kept (a controller without an instance dict).  Controllers
    that cannot be shared by content (see the module docstring), or all of them while the
    cache is off, get a dict on the controller itself.
    """
    if _shares_by_content(type(controller)) and _enabled():
        key = _controller_key(controller)
        if key is not None:
            sets = _sets()
            loc = _State.local
            kept = sets.get(key)
            if kept is None:
                loc.misses += 1
                _make_room(sets)
                kept = sets[key] = KeptSet()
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


class TailSlot:
    """The place of one tail controller among this thread's tails by content (:func:`tail_slot`).

    Attributes
    ----------
    key : bytes or None
        The content key of the tail problem, the solver, its options and ``u(-1)``; ``None``
        where no kept tail has the tail's signature (then none can have its content, and the
        key is formed later, if ever another tail of that signature is asked for).
    tail : ConstraintHorizonMPC or None
        The kept tail controller of that content, ``None`` if none is kept.  It may be held by
        a live evaluator: the caller checks.
    """

    __slots__ = ("_controller", "_n", "_problem", "_sig", "key", "tail")

    def __init__(self, controller, n: int, sig: tuple, key, problem, tail):
        self._controller, self._n, self._sig = controller, n, sig
        self.key, self._problem, self.tail = key, problem, tail

    def build(self) -> ConstraintHorizonMPC:
        """A new tail controller: ``controller.tail_controller(n)`` (the tail problem reused)."""
        c, problem = self._controller, self._problem
        if problem is None or problem is c.problem:  # n = N: the controller's QP is shared
            return c.tail_controller(self._n)
        return ConstraintHorizonMPC.from_problem(problem, c.solver, c.solver_options, c.u_prev0)

    def keep(self, tail) -> None:
        """Keep ``tail`` (built by :meth:`build`) under this slot's key, within the bounds."""
        if type(tail) is not ConstraintHorizonMPC or not _enabled():
            return
        store = _tails()
        _make_tail_room(store)
        store.add(("pending", id(tail)) if self.key is None else self.key, tail, self._sig)


def _builds_plain_tails(controller) -> bool:
    """Whether ``controller``'s tails are ``ConstraintHorizonMPC.from_problem`` of its tails."""
    cls = type(controller)
    return (
        _shares_by_content(cls)
        and getattr(cls, "tail_controller", None) is ConstraintHorizonMPC.tail_controller
    )


def _signature(controller, n: int) -> tuple:
    """What the ``n``-step tail problem of ``controller`` shares with every equal tail problem.

    Its horizon ``n``, its constraint horizon and each group's (``max(0, M_g - (N - n))``),
    the dimensions and the solver: functions of the tail's content alone.
    """
    p = controller.problem
    shift = p.N - n
    hs = tuple(max(0, h - shift) for h in p.horizons)
    return (n, max(0, p.M - shift), hs, p.n_x, p.n_u, controller.solver)


def tail_slot(controller, n: int) -> TailSlot | None:
    """The ``n``-step tail of ``controller`` among this thread's tails kept by content.

    ``None`` where tails are not shared by content: the cache is off, the controller is not a
    ``ConstraintHorizonMPC`` that shares by content (or builds its tails its own way), or its
    problem is not plain data.  Otherwise a :class:`TailSlot` with the kept tail, if any (a
    hit makes it the most recently used).
    """
    if not _enabled() or not _builds_plain_tails(controller):
        return None
    if _controller_key(controller) is None:  # the parent is not plain data: nor is its tail
        return None
    store = _tails()
    sig = _signature(controller, n)
    if sig not in store.pending and sig not in store.keyed:  # no kept tail can be equal
        store.misses += 1
        return TailSlot(controller, n, sig, None, None, None)
    store.resolve(sig)
    # the parts the tail shares with the parent (its system, cost, the groups' arrays) are
    # not hashed again; a copy of the memo, so that it does not grow with the tails
    nodes = dict(controller.__dict__["_content_key"][5])
    problem = controller.problem.tail(n)
    key = content_key(
        "ConstraintHorizonMPC.tail",
        problem,
        controller.solver,
        controller.solver_options,
        controller.u_prev0,
        memo=nodes,
    )
    if key is None:
        return None
    entry = store.entries.get(key)
    if entry is None:
        store.misses += 1
        return TailSlot(controller, n, sig, key, problem, None)
    store.hits += 1
    store.entries.move_to_end(key)
    return TailSlot(controller, n, sig, key, problem, entry[0])


def _make_tail_room(store: _TailStore) -> None:
    """Drop the least recently used tails until one more fits both bounds.

    A tail counts its estimated bytes from the time a kept set holding it was measured (when
    the next kept set was made, :func:`_make_room`): the walk that measures the kept set
    measures its tails, so that no tail is walked twice.  Until then it counts 0, as the
    newest kept set does.
    """
    store.measure()
    size, budget = _setting("tails"), _setting("tail_bytes")
    while store.entries and (len(store.entries) >= size or store.nbytes > budget):
        store.drop_oldest()

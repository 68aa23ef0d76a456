"""Content fingerprints of model data: equal digests for equal data, whatever the objects.

:func:`content_key` hashes what defines a problem (every array by dtype, shape and bytes, every
scalar by its type and exact value, every dataclass by its class and all its fields, in order)
so that two problems built separately from the same numbers have the same key, and a change of
any datum (one entry of one array, a horizon, an option) gives another key.  It is what lets a
cache share work between equal problems (:mod:`chmpc.certificates.kept`).  Anything it cannot
read as plain data (a function, an arbitrary object) makes the key ``None``: such data are never
shared.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import struct
import weakref

import numpy as np

__all__ = ["content_key"]

_MAX_DEPTH = 64


class _Opaque(Exception):
    """Raised inside the walk for data that cannot be fingerprinted."""


_TAGS: dict[type, bytes] = {}
_FIELDS: dict[type, tuple[tuple[str, bytes], ...]] = {}


def _tag(obj) -> bytes:
    t = type(obj)
    tag = _TAGS.get(t)
    if tag is None:
        tag = _TAGS[t] = f"{t.__module__}.{t.__qualname__}".encode()
    return tag


def _fields(obj) -> tuple[tuple[str, bytes], ...]:
    """``(name, b"name=")`` of a dataclass's fields, in order (per class, found once)."""
    t = type(obj)
    names = _FIELDS.get(t)
    if names is None:
        names = _FIELDS[t] = tuple(
            (f.name, f.name.encode() + b"=") for f in dataclasses.fields(obj)
        )
    return names


#: The digests of frozen dataclass instances of immutable content, by ``id``, with a weak
#: reference that tells the instance itself from a later object of the same ``id`` (an entry
#: leaves with its instance).  Copies are other instances: they are hashed anew.
_KEPT: dict[int, tuple[weakref.ref, bytes]] = {}


def _keep(obj, digest: bytes) -> None:
    key = id(obj)
    try:
        ref = weakref.ref(obj, lambda _r, key=key: _forget(key, _r))
    except TypeError:  # no weak references (slots): not kept
        return
    _KEPT[key] = (ref, digest)


def _forget(key: int, ref) -> None:
    entry = _KEPT.get(key)
    if entry is not None and entry[0] is ref:
        del _KEPT[key]


def _kept_digest(obj) -> bytes | None:
    entry = _KEPT.get(id(obj))
    if entry is not None and entry[0]() is obj:
        return entry[1]
    return None


def _frozen_array(a: np.ndarray) -> bool:
    """Whether no one can change ``a`` in place: it and every array it views are read-only."""
    while isinstance(a, np.ndarray):
        if a.flags.writeable:
            return False
        a = a.base
    return a is None or isinstance(a, bytes)


def _dataclass_digest(obj, depth: int, memo: dict | None, ro: list | None = None) -> bytes:
    """The digest of a dataclass instance: its class and every field, in order.

    A frozen instance whose content cannot change (read-only arrays, frozen dataclasses,
    tuples and scalars all the way down: the model's objects) has its digest kept while it
    lives (:data:`_KEPT`), so that a new problem built from the same system, cost and
    constraints hashes only what is new.  ``ro``: the caller's flag, cleared where this instance's content can change.
    """
    kept = _kept_digest(obj)
    if kept is not None:
        return kept
    if memo is not None:
        hit = memo.get(id(obj))
        if hit is not None and hit[0] is obj:
            if ro is not None and not hit[2]:
                ro[0] = False
            return hit[1]
    params = getattr(type(obj), "__dataclass_params__", None)
    mine = [bool(params is not None and params.frozen)]
    sub = hashlib.blake2b(digest_size=32)
    sub.update(b"d" + _tag(obj) + b":")
    for name, label in _fields(obj):
        sub.update(label)
        _feed(sub, getattr(obj, name), depth + 1, memo, mine)
    out = sub.digest()
    if mine[0]:
        _keep(obj, out)
    if ro is not None and not mine[0]:
        ro[0] = False
    if memo is not None:
        memo[id(obj)] = (obj, out, mine[0])
    return out


def _feed(h, obj, depth: int, memo: dict | None = None, ro: list | None = None) -> None:
    """Feed ``obj`` to ``h``; ``ro`` (a one-item list) is cleared where it can change in place."""
    if depth > _MAX_DEPTH:
        raise _Opaque
    if obj is None:
        h.update(b"N;")
        return
    t = type(obj)
    if t is float:  # the common exact types first (the same bytes as the general cases)
        h.update(b"f" + _tag(obj) + b":" + struct.pack("<d", obj))
    elif t is int:
        h.update(b"i" + _tag(obj) + b":" + str(obj).encode() + b";")
    elif t is str:
        data = obj.encode("utf-8", "surrogatepass")
        h.update(b"s" + str(len(data)).encode() + b":" + data)
    elif t is bool or isinstance(obj, np.bool_):
        h.update(b"b1;" if obj else b"b0;")
    elif isinstance(obj, int | np.integer):
        h.update(b"i" + _tag(obj) + b":" + str(int(obj)).encode() + b";")
    elif isinstance(obj, float | np.floating):
        h.update(b"f" + _tag(obj) + b":" + struct.pack("<d", float(obj)))
    elif isinstance(obj, complex | np.complexfloating):
        h.update(b"c" + _tag(obj) + b":" + struct.pack("<dd", obj.real, obj.imag))
    elif isinstance(obj, str):
        data = obj.encode("utf-8", "surrogatepass")
        h.update(b"s" + str(len(data)).encode() + b":" + data)
    elif isinstance(obj, bytes):
        h.update(b"y" + str(len(obj)).encode() + b":" + obj)
    elif isinstance(obj, np.ndarray):
        if obj.dtype.hasobject:
            raise _Opaque
        if ro is not None and ro[0] and not _frozen_array(obj):
            ro[0] = False
        h.update(b"a" + _tag(obj) + obj.dtype.str.encode() + repr(obj.shape).encode() + b":")
        h.update(np.ascontiguousarray(obj).tobytes())
    elif isinstance(obj, enum.Enum):
        h.update(b"e" + _tag(obj) + b":" + obj.name.encode() + b";")
    elif isinstance(obj, tuple | list):
        if ro is not None and type(obj) is not tuple:  # a list (or a subclass) can change
            ro[0] = False
        h.update(b"(" + _tag(obj) + str(len(obj)).encode() + b":")
        for item in obj:
            _feed(h, item, depth + 1, memo, ro)
        h.update(b")")
    elif isinstance(obj, dict):
        keys = list(obj)
        if not all(type(k) is str for k in keys):
            raise _Opaque
        if ro is not None:
            ro[0] = False
        h.update(b"{" + _tag(obj) + str(len(keys)).encode() + b":")
        for k in sorted(keys):
            _feed(h, k, depth + 1, memo, ro)
            _feed(h, obj[k], depth + 1, memo, ro)
        h.update(b"}")
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        h.update(b"D" + _dataclass_digest(obj, depth, memo, ro))
    else:  # a function, an object of unknown make-up: not plain data
        raise _Opaque


def content_key(*parts, memo: dict | None = None) -> bytes | None:
    """A digest of the content of ``parts``, or ``None`` if some part is not plain data.

    Parameters
    ----------
    *parts
        Arrays (any non-object dtype), scalars, strings, enums, tuples / lists / dicts with
        string keys of these, and dataclass instances whose fields are these (e.g. an
        :class:`~chmpc.model.problem.MPCProblem`, with its system, cost and constraints).
    memo : dict, optional
        Digests of dataclass instances by object, filled and read here: a dataclass instance
        met again (the *same object*, e.g. the system a tail problem shares with its parent)
        is not walked again.  A dataclass is hashed by its digest either way, so the key does
        not depend on the memo; the memo holds the objects, and takes each to hold the content
        it had when it was hashed (the model's objects are frozen; their arrays must not be
        changed in place while a memo holds them, as for any cache keyed by this function).

    Returns
    -------
    bytes or None
        A 32-byte BLAKE2b digest: equal for equal content (arrays equal in dtype, shape and
        every byte, scalars of the same type and value, the same classes), different for any
        difference (up to hash collisions).  ``None`` when a part holds anything else (a
        function, an object array, an object that is not a dataclass).
    """
    h = hashlib.blake2b(digest_size=32)
    try:
        for part in parts:
            _feed(h, part, 0, memo)
    except _Opaque:
        return None
    return h.digest()

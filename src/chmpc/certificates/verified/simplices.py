"""Simplices that cover a box, with a chosen point (the origin) as a vertex of each that meets it.

:func:`cover_box` triangulates a box as cones from a point of it over the Kuhn triangulations
of its facets (``2 d (d-1)!`` simplices in ``d`` dimensions), so that the region near the
origin, where the ratios of Assumption 1 are ``0/0``, is reached through simplices with the
origin as a vertex (bounded there by the closed forms of :mod:`chmpc.certificates.near_origin`).
:func:`bisect` halves a simplex across its longest edge.
"""

from __future__ import annotations

import itertools

import numpy as np

__all__ = ["cover_box", "bisect", "kuhn", "split_at_apex"]


def kuhn(lo: np.ndarray, hi: np.ndarray) -> list[np.ndarray]:
    """Kuhn's triangulation of the box ``[lo, hi]`` (``k!`` simplices, vertices as columns).

    Coordinates with ``lo == hi`` are fixed (a face of a larger box).
    """
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    free = [i for i in range(lo.size) if hi[i] > lo[i]]
    out = []
    for perm in itertools.permutations(free):
        v = lo.copy()
        cols = [v.copy()]
        for i in perm:
            v[i] = hi[i]
            cols.append(v.copy())
        out.append(np.array(cols).T)
    return out


def cover_box(lo: np.ndarray, hi: np.ndarray, apex: np.ndarray | None = None) -> list[np.ndarray]:
    """Simplices whose union is the box ``[lo, hi]``.

    Parameters
    ----------
    lo, hi : ndarray (d,)
    apex : ndarray (d,), optional
        A point of the box (default: the origin where the box contains it) that is a vertex of
        every simplex: cones from it over the Kuhn triangulations of the facets that do not
        contain it.  Without an apex in the box, Kuhn's triangulation of the box.

    Returns
    -------
    list of ndarray (d, d+1)
    """
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    d = lo.size
    if apex is None:
        apex = np.zeros(d)
    apex = np.asarray(apex, dtype=float)
    if not (np.all(lo <= apex) and np.all(apex <= hi)):
        return kuhn(lo, hi)
    out = []
    for i in range(d):
        for side in (lo, hi):
            if side[i] == apex[i]:
                continue  # the apex lies on this facet: its cone is flat
            flo, fhi = lo.copy(), hi.copy()
            flo[i] = fhi[i] = side[i]
            for face in kuhn(flo, fhi):
                out.append(np.hstack([apex[:, None], face]))
    return out


def bisect(V: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Halve the simplex ``V`` (d, d+1) across its longest edge.

    Returns
    -------
    tuple
        The two halves and the new vertex (the edge's midpoint).
    """
    k = V.shape[1]
    best, pair = -1.0, (0, 1)
    for i in range(k):
        for j in range(i + 1, k):
            e = float(np.sum((V[:, i] - V[:, j]) ** 2))
            if e > best:
                best, pair = e, (i, j)
    i, j = pair
    mid = 0.5 * (V[:, i] + V[:, j])
    a, b = V.copy(), V.copy()
    a[:, j] = mid
    b[:, i] = mid
    return a, b, mid


def split_at_apex(V: np.ndarray, t: float) -> list[np.ndarray]:
    """Split a simplex whose first vertex is the origin at the fraction ``t`` of its edges.

    Returns the inner simplex ``conv(0, t v_1 .. t v_d)`` first, then the ``d`` simplices
    ``conv(t v_1 .. t v_k, v_k .. v_d)`` (``k = 1 .. d``) of the truncated cone between the
    faces ``t V`` and ``V`` (the staircase triangulation of a prism).
    """
    top = V[:, 1:]
    low = t * top
    d = top.shape[1]
    out = [np.hstack([V[:, :1], low])]
    for k in range(1, d + 1):
        out.append(np.hstack([low[:, :k], top[:, k - 1 :]]))
    return out

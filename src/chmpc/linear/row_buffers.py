"""Per-thread data buffers of small solve batches, with their row views made once.

A batch hands the solver each row's ``bupper`` and ``f`` as views of the data matrix.  Making
two views per row costs about as much as a tenth of DAQP's own call; a batch of at most
:data:`MAX_ROWS` rows therefore forms its data product into a kept buffer of its shape, whose
row views were made when the buffer was, and reads the views from there.

The buffers are per thread (a batch never runs inside another in one thread) and keyed by the
data layout ``(width, m, d)``; at most :data:`MAX_BUFFERS` are kept (least recently used
first out), so their memory is bounded: ``MAX_BUFFERS * MAX_ROWS * width`` floats.  Nothing a
batch returns refers to a buffer: the next batch of the same layout overwrites it.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from typing import NamedTuple

import numpy as np

__all__ = ["MAX_BUFFERS", "MAX_ROWS", "RowBuffer", "row_buffer"]

#: The largest batch that uses a kept buffer (a longer one makes its views as it goes).
MAX_ROWS = 64

#: How many layouts' buffers a thread keeps.
MAX_BUFFERS = 64


class RowBuffer(NamedTuple):
    """A kept data buffer (``MAX_ROWS`` x width) and the views of its rows' parts."""

    data: np.ndarray
    f_rows: list
    bupper_rows: list


class _Kept(threading.local):
    def __init__(self) -> None:
        self.by_layout: OrderedDict[tuple[int, int, int], RowBuffer] = OrderedDict()


_KEPT = _Kept()


def row_buffer(width: int, m: int, d: int) -> RowBuffer:
    """The kept buffer of rows ``[bupper (m); f (d - m); the rest]`` of ``width`` entries.

    Made on first use in the thread; ``f_rows[k]`` and ``bupper_rows[k]`` view row ``k``'s
    parts (``bupper_rows`` holds ``None`` where ``m = 0``).
    """
    key = (width, m, d)
    kept = _KEPT.by_layout
    buf = kept.get(key)
    if buf is not None:
        kept.move_to_end(key)
        return buf
    data = np.empty((MAX_ROWS, width))
    f_rows = list(data[:, m:d])
    bupper_rows = list(data[:, :m]) if m else [None] * MAX_ROWS
    buf = kept[key] = RowBuffer(data, f_rows, bupper_rows)
    if len(kept) > MAX_BUFFERS:
        kept.popitem(last=False)
    return buf

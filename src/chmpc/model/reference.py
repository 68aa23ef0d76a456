"""Reference tracking: constant set-points and reference trajectories, and their steady states.

A reference gives a target for the outputs ``y = C x + D u`` (``kind="output"``) or for the
state (``kind="state"``).  The MPC penalises the deviation from a *target pair* ``(x_t, u_t)``
at every stage: ``l = (x - x_t)'Q(x - x_t) + (u - u_t)'R(u - u_t) + (y - y_t)'Qy(y - y_t) + ..``
with ``y_t = C x_t + D u_t``.  Barriers and polytopes stay in absolute coordinates.

* :class:`Reference` (a set-point ``r``): ``(x_t, u_t) = (x_s, u_s)``, the steady state with
  ``[A - I, B; C, D] [x_s; u_s] = [0; r]`` (``C = I, D = 0`` for a state target), the one of
  least norm when there are several.  When none reaches ``r`` exactly or it violates a
  constraint, that is an error naming ``reference.target``, unless
  ``on_unreachable="nearest"``: then the admissible steady state closest to ``r`` (a small QP)
  is tracked and :attr:`SteadyState.note` says so.
* :class:`ReferenceTrajectory` (``r(k)``: an array or a callable of the step ``k``), previewed
  over the horizon: stage ``i`` of the solve at time ``k`` has the targets of ``r(k + i)``,
  ``i = 0 .. N`` (``N``: the terminal weight's).  The targets are the least-squares steady
  state of each ``r(k + i)`` (a linear map, :func:`target_map`); for a state trajectory
  ``x_t = r(k + i)`` exactly and ``u_t`` is the least-squares input that holds it.  Beyond the
  end of an array its last row is held.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg as sla

from chmpc._validation import as_float_array, as_vector
from chmpc.errors import ConfigurationError

__all__ = [
    "KINDS",
    "Reference",
    "ReferenceTrajectory",
    "SteadyState",
    "steady_state",
    "target_map",
]

KINDS = ("output", "state")
_POLICIES = ("error", "nearest")
#: A set-point counts as reached when the steady state's output (or state) is within
#: ``REACH_TOL * max(1, |r|)`` of it.
REACH_TOL = 1e-9


def _kind(kind: Any, where: str) -> str | None:
    if kind is None:
        return None
    if kind not in KINDS:
        raise ConfigurationError(f"{where}.kind: expected 'output' or 'state', got {kind!r}")
    return kind


@dataclass(frozen=True, eq=False)
class Reference:
    """A constant set-point ``r`` for the outputs or the state.

    Parameters
    ----------
    target : array_like, shape (p,) or (n,)
        The set-point.
    kind : {"output", "state"}, optional
        What ``target`` is for; default ``"output"`` when the problem has an output model,
        else ``"state"``.
    on_unreachable : {"error", "nearest"}
        What to do when no admissible steady state reaches ``target``: raise
        :class:`~chmpc.errors.ConfigurationError` (default), or track the admissible steady
        state nearest to it (``SteadyState.note`` says so, and results report the offset).
    """

    target: np.ndarray
    kind: str | None = None
    on_unreachable: str = "error"

    def __post_init__(self) -> None:
        r = as_vector("reference.target", self.target)
        r.setflags(write=False)
        object.__setattr__(self, "target", r)
        object.__setattr__(self, "kind", _kind(self.kind, "reference"))
        if self.on_unreachable not in _POLICIES:
            raise ConfigurationError(
                "reference.on_unreachable: expected 'error' or 'nearest', got"
                f" {self.on_unreachable!r}"
            )

    @property
    def n_r(self) -> int:
        """Dimension of the set-point."""
        return self.target.shape[0]

    @property
    def time_varying(self) -> bool:
        """``False``: a set-point."""
        return False

    def at(self, k: int = 0) -> np.ndarray:
        """The set-point (the same at every step)."""
        return self.target


@dataclass(frozen=True, eq=False)
class ReferenceTrajectory:
    """A reference ``r(k)`` that changes with the step ``k``, previewed over the horizon.

    Parameters
    ----------
    values : array_like (K, p) or callable
        Row ``k`` is ``r(k)`` (beyond the last row the last one is held), or a function of
        the integer step ``k >= 0`` returning ``r(k)``.
    kind : {"output", "state"}, optional
        As for :class:`Reference`.
    n_r : int, optional
        The dimension of ``r`` for a callable (default: read off ``values(0)``).
    """

    values: Any
    kind: str | None = None
    n_r: int | None = None
    _rows: np.ndarray | None = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "kind", _kind(self.kind, "reference"))
        if callable(self.values):
            r0 = self._call(0)
            if self.n_r is not None and self.n_r != r0.shape[0]:
                raise ConfigurationError(
                    f"reference(0): has length {r0.shape[0]}, expected n_r = {self.n_r}"
                )
            object.__setattr__(self, "n_r", r0.shape[0])
            return
        rows = as_float_array("reference.trajectory", self.values, "array")
        if rows.ndim == 1:
            rows = rows[:, None]
        if rows.ndim != 2 or rows.shape[0] < 1 or rows.shape[1] < 1:
            raise ConfigurationError(
                "reference.trajectory: expected an array of shape (K, p) with K >= 1, got"
                f" shape {rows.shape}"
            )
        if not np.isfinite(rows).all():
            k = int(np.argwhere(~np.isfinite(rows))[0, 0])
            raise ConfigurationError(f"reference.trajectory[{k}]: contains NaN or inf")
        rows = np.ascontiguousarray(rows)
        rows.setflags(write=False)
        object.__setattr__(self, "_rows", rows)
        object.__setattr__(self, "n_r", rows.shape[1])

    @property
    def time_varying(self) -> bool:
        """``True``: a trajectory."""
        return True

    def _call(self, k: int) -> np.ndarray:
        try:
            out = self.values(k)
        except Exception as exc:  # a user function: report it as a configuration error
            raise ConfigurationError(
                f"reference({k}): raised {type(exc).__name__}: {exc}"
            ) from None
        r = as_vector(f"reference({k})", out)
        if self.n_r is not None and r.shape[0] != self.n_r:
            raise ConfigurationError(
                f"reference({k}): has length {r.shape[0]}, expected {self.n_r}"
            )
        return r

    def at(self, k: int) -> np.ndarray:
        """``r(k)`` (``k >= 0``)."""
        if self._rows is not None:
            return self._rows[min(k, self._rows.shape[0] - 1)]
        return self._call(int(k))

    def stack(self, start: int, count: int) -> np.ndarray:
        """``r(start) .. r(start + count - 1)`` as a (count, n_r) array."""
        if self._rows is not None:
            idx = np.minimum(np.arange(start, start + count), self._rows.shape[0] - 1)
            return self._rows[idx]
        out = np.empty((count, self.n_r))
        for i in range(count):
            out[i] = self._call(start + i)
        return out


@dataclass(frozen=True)
class SteadyState:
    """The target pair of a set-point: ``x_s = A x_s + B u_s`` with output ``y_s``.

    Attributes
    ----------
    x_s, u_s : ndarray
    y_s : ndarray
        ``C x_s + D u_s`` (output targets) or ``x_s`` (state targets).
    target : ndarray
        The requested set-point ``r``.
    exact : bool
        Whether ``y_s = r`` (to :data:`REACH_TOL`) and every constraint holds at it.
    offset : float
        ``|y_s - r|``.
    note : str
        Empty when exact; else what was tracked instead, and why.
    """

    x_s: np.ndarray
    u_s: np.ndarray
    y_s: np.ndarray
    target: np.ndarray
    exact: bool
    offset: float
    note: str = ""

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict."""
        return {
            "x_s": self.x_s.tolist(),
            "u_s": self.u_s.tolist(),
            "y_s": self.y_s.tolist(),
            "target": self.target.tolist(),
            "exact": self.exact,
            "offset": self.offset,
            "note": self.note,
        }


def _selection(kind: str, n: int, m: int, C, D) -> np.ndarray:
    """``T`` with ``T [x; u]`` the quantity the reference is for."""
    if kind == "state":
        return np.hstack([np.eye(n), np.zeros((n, m))])
    return np.hstack([C, D])


def _equilibria(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """An orthonormal basis ``Z`` of the equilibria ``(A - I) x + B u = 0`` (columns ``[x; u]``)."""
    n = A.shape[0]
    return sla.null_space(np.hstack([A - np.eye(n), B]))


def target_map(A, B, kind: str, C=None, D=None) -> np.ndarray:
    """The linear map ``[x_t; u_t] = T_map r`` of a reference trajectory ((n + m) x n_r).

    Output references: the least-squares (least-norm) steady state of ``r``.  State
    references: ``x_t = r`` and ``u_t`` the least-squares (least-norm) solution of
    ``B u = (I - A) r``.
    """
    n, m = B.shape
    if kind == "state":
        Bp = np.linalg.pinv(B)
        return np.vstack([np.eye(n), Bp @ (np.eye(n) - A)])
    Z = _equilibria(A, B)
    if Z.shape[1] == 0:
        return np.zeros((n + m, C.shape[0]))
    T = _selection(kind, n, m, C, D)
    return Z @ np.linalg.pinv(T @ Z)


@dataclass(frozen=True)
class _Row:
    name: str
    a: np.ndarray  # over [x; u]
    b: float


def _admissible_rows(problem) -> list[_Row]:
    """The constraints a steady state must satisfy: every group the MPC enforces, as rows."""
    cons, n, m = problem.constraints, problem.n_x, problem.n_u
    rows: list[_Row] = []

    def add(name: str, ax: np.ndarray | None, au: np.ndarray | None, b: float) -> None:
        a = np.zeros(n + m)
        if ax is not None:
            a[:n] = ax
        if au is not None:
            a[n:] = au
        rows.append(_Row(name, a, float(b)))

    box = cons.inputs
    if box is not None:
        for j in range(m):
            e = np.eye(m)[j]
            if math.isfinite(box.upper[j]):
                add("inputs.upper", None, e, box.upper[j])
            if math.isfinite(box.lower[j]):
                add("inputs.lower", None, -e, -box.lower[j])
    for poly in cons.input_polytopes:
        for r in range(poly.G.shape[0]):
            add(poly.name, None, poly.G[r], poly.g[r])
    groups = cons.state_groups
    for g, hor in zip(groups, problem.horizons, strict=True):
        if hor < 1:
            continue  # never enforced
        kind = type(g).__name__
        if kind == "StatePolytope":
            for r in range(g.H.shape[0]):
                add(g.name, g.H[r], None, g.h[r])
        elif kind == "AffineCBF":  # h(x_s) >= (1 - gamma) h(x_s)  <=>  h(x_s) >= 0
            add(g.name, -g.c, None, g.d)
        elif kind == "OutputPolytope":
            C, D = problem.outputs.C, problem.outputs.D_matrix(m)
            for r in range(g.H.shape[0]):
                add(g.name, g.H[r] @ C, g.H[r] @ D, g.h[r])
    for t in cons.terminal_polytopes:
        for r in range(t.H.shape[0]):
            add(t.name, t.H[r], None, t.h[r])
    return rows


def _violations(rows: Sequence[_Row], z: np.ndarray) -> list[tuple[str, float]]:
    out: dict[str, float] = {}
    for row in rows:
        v = float(row.a @ z - row.b)
        if v > REACH_TOL * max(1.0, abs(row.b), float(np.abs(row.a).max(initial=0.0))):
            out[row.name] = max(out.get(row.name, 0.0), v)
    return sorted(out.items())


def _fmt(v: np.ndarray) -> str:
    return np.array2string(np.asarray(v, float), precision=6, separator=", ")


def steady_state(problem, reference: Reference, kind: str) -> SteadyState:
    """The steady state ``(x_s, u_s)`` a set-point asks for (see the module docstring).

    Parameters
    ----------
    problem
        A linear problem whose constraints, horizons, system and outputs are set.
    reference : Reference
    kind : {"output", "state"}

    Returns
    -------
    SteadyState

    Raises
    ------
    ConfigurationError
        Naming ``reference.target`` when no admissible steady state reaches the set-point
        and ``on_unreachable="error"``, or when there is no admissible steady state at all.
    """
    A, B = problem.system.A, problem.system.B
    n, m = B.shape
    C = problem.outputs.C if problem.outputs is not None else None
    D = problem.outputs.D_matrix(m) if problem.outputs is not None else None
    T = _selection(kind, n, m, C, D)
    r = reference.target
    Z = _equilibria(A, B)
    TZ = T @ Z
    w = np.linalg.lstsq(TZ, r, rcond=None)[0] if Z.shape[1] else np.zeros(0)
    z = _clean(Z @ w)
    offset = float(np.linalg.norm(T @ z - r))
    reached = offset <= REACH_TOL * max(1.0, float(np.linalg.norm(r)))
    rows = _admissible_rows(problem)
    bad = _violations(rows, z)
    what = "output" if kind == "output" else "state"
    if reached and not bad:
        return SteadyState(z[:n], z[n:], T @ z, r.copy(), True, offset)
    if not reached:
        why = (
            f"no steady state reaches the {what} target {_fmt(r)} (the closest one has"
            f" {what} {_fmt(T @ z)}, offset {offset:.3g})"
        )
    else:
        why = f"the steady state of the {what} target {_fmt(r)} violates " + ", ".join(
            f"'{name}' (by {v:.3g})" for name, v in bad
        )
    if reference.on_unreachable == "error":
        raise ConfigurationError(
            f"reference.target: {why}; pass on_unreachable='nearest' to track the admissible"
            " steady state nearest to it"
        )
    z = _nearest(TZ, Z, r, rows)
    z = None if z is None else _clean(z)
    if z is None:
        raise ConfigurationError(
            f"reference.target: {why}, and no steady state satisfies every constraint"
        )
    y = T @ z
    offset = float(np.linalg.norm(y - r))
    note = f"{why}; tracking the admissible steady state nearest to it: {what} {_fmt(y)}"
    return SteadyState(z[:n], z[n:], y, r.copy(), False, offset, note)


def _clean(z: np.ndarray) -> np.ndarray:
    """``z`` with entries below ``1e-14 max(1, |z|_inf)`` (rounding in the null space) set to 0."""
    z = np.array(z, dtype=float)
    z[np.abs(z) < 1e-14 * max(1.0, float(np.abs(z).max(initial=0.0)))] = 0.0
    return z


def _nearest(TZ: np.ndarray, Z: np.ndarray, r: np.ndarray, rows: Sequence[_Row]):
    """``Z w`` minimising ``|TZ w - r|^2`` (+ a tiny ``|w|^2``) over the admissible rows."""
    import daqp

    q = Z.shape[1]
    if q == 0:
        z = np.zeros(Z.shape[0])
        return z if not _violations(rows, z) else None
    scale = max(1.0, float(np.abs(TZ).max(initial=0.0)) ** 2)
    H = 2.0 * (TZ.T @ TZ + 1e-10 * scale * np.eye(q))
    f = -2.0 * TZ.T @ r
    if rows:
        Ac = np.array([row.a for row in rows]) @ Z
        bu = np.array([row.b for row in rows])
    else:
        Ac, bu = np.zeros((0, q)), np.zeros(0)
    bl = np.full(bu.shape[0], -1e30)
    w, _, flag, _ = daqp.solve(
        np.ascontiguousarray(H), f, np.ascontiguousarray(Ac), bu, bl, primal_tol=1e-10
    )
    if flag < 1:
        return None
    z = Z @ np.asarray(w, float)
    return z if not _violations(rows, z) else None


ReferenceLike = Reference | ReferenceTrajectory
RefFunction = Callable[[int], Any]

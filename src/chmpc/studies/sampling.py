"""Seeded sampling of states in the safe set ``{H x <= h} ∩ {c.x + d >= 0}``.

The safe set of a scenario is the intersection of its state polytopes and of the safe sets
``{x : c.x + d >= margin}`` of its affine barriers.  :class:`SafeSet` restricts it to some
chosen coordinates (the others are fixed, e.g. positions with zero velocity), adds an
optional box on the chosen coordinates (needed where the set is unbounded, as the position
wedge of the paper's example), and draws seeded samples:

* ``"hit-and-run"`` -- a Markov chain started at the Chebyshev centre; each step picks a
  uniformly random direction and a uniform point on the chord through the set.  After a
  burn-in, every ``thin``-th state is kept.  Asymptotically uniform; cheap in any dimension.
* ``"rejection"`` -- uniform points in the bounding box, kept if inside.  Exactly uniform;
  slow where the set fills little of its box.

Both are deterministic for a seed (``numpy.random.default_rng(seed)``) and have the *prefix
property*: the first ``K`` samples of ``sample(K2, seed)`` for ``K2 >= K`` are
``sample(K, seed)``, so the certificate over ``K`` samples is computed over nested sets.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy.optimize import linprog

from chmpc._validation import did_you_mean
from chmpc.errors import ConfigurationError
from chmpc.model.cbf_forms import HigherOrderCBF
from chmpc.model.constraints import Constraints

__all__ = ["SafeSet", "METHODS", "resolve_coordinates", "grid_states"]

METHODS = ("hit-and-run", "rejection")
_REJECTION_BATCH = 1024
_REJECTION_MAX_DRAWS = 10_000_000


def resolve_coordinates(coords, names: Sequence[str], key: str = "coordinates") -> tuple[int, ...]:
    """Turn coordinate names or indices into a tuple of distinct indices.

    Parameters
    ----------
    coords : sequence of str or int, or None
        Names (from ``names``) or 0-based indices; ``None`` means every coordinate.
    names : sequence of str
        The state names.
    key : str
        Used in error messages.

    Returns
    -------
    tuple of int
    """
    n = len(names)
    if coords is None:
        return tuple(range(n))
    if isinstance(coords, (str, int)):
        coords = [coords]
    out = []
    for c in coords:
        if isinstance(c, bool):
            raise ConfigurationError(f"{key}: expected state names or indices, got {c!r}")
        if isinstance(c, (int, np.integer)):
            i = int(c)
            if not 0 <= i < n:
                raise ConfigurationError(f"{key}: index {i} out of range 0..{n - 1}")
        elif isinstance(c, str):
            if c in names:
                i = list(names).index(c)
            elif c.isdigit() and int(c) < n:
                i = int(c)
            else:
                raise ConfigurationError(
                    f"{key}: unknown state {c!r}{did_you_mean(c, list(names))}"
                    f" (states: {', '.join(names)})"
                )
        else:
            raise ConfigurationError(f"{key}: expected state names or indices, got {c!r}")
        if i in out:
            raise ConfigurationError(f"{key}: coordinate {names[i]!r} given twice")
        out.append(i)
    if not out:
        raise ConfigurationError(f"{key}: give at least one coordinate")
    return tuple(out)


def grid_states(base: np.ndarray, coords: Sequence[int], axes: Sequence[np.ndarray]) -> np.ndarray:
    """States on a grid over ``coords`` (the other coordinates from ``base``).

    The first coordinate varies slowest (``numpy.meshgrid(..., indexing="ij")`` order).

    Returns
    -------
    ndarray (prod(len(a) for a in axes), n)
    """
    base = np.asarray(base, dtype=float)
    mesh = np.meshgrid(*[np.asarray(a, dtype=float) for a in axes], indexing="ij")
    X = np.tile(base, (mesh[0].size, 1))
    for c, m in zip(coords, mesh, strict=True):
        X[:, c] = m.ravel()
    return X


class SafeSet:
    """The safe set of a set of constraints, restricted to chosen coordinates.

    The set is ``{x : H x <= h for every state polytope, c.x + d >= margin for every
    barrier, lower <= x[coords] <= upper, x[others] = base[others]}``.

    Parameters
    ----------
    constraints : Constraints
        Their state polytopes and barriers define the set (input constraints play no part).
    n_x : int
        State dimension.
    coords : sequence of int, optional
        The coordinates that vary (default all).
    base : array_like (n_x,), optional
        Values of the fixed coordinates (default zeros); its entries at ``coords`` are ignored.
    lower, upper : array_like (len(coords),), optional
        A box on the varying coordinates (``-inf``/``inf`` entries: no bound).  Needed in the
        directions where the set is unbounded.
    margin : float
        Keep ``c.x + d >= margin`` (default 0: the closed safe set).
    state_names : sequence of str, optional
        Used in messages.
    default_bound : float, optional
        Where the set is unbounded and no bound is given, use ``-default_bound`` /
        ``default_bound`` instead of raising.
    system : LinearSystem, optional
        With it, a :class:`~chmpc.model.cbf_forms.HigherOrderCBF` also keeps
        ``psi_j(x) >= margin`` for ``j = 1 .. r - 1`` (the starts from which its cascade keeps
        ``h >= 0``); without it only ``h >= margin``.

    Raises
    ------
    ConfigurationError
        If the set is empty, has an empty interior in the varying coordinates, or is
        unbounded where no box bound is given (the message names ``lower``/``upper``).
    """

    def __init__(
        self,
        constraints: Constraints,
        n_x: int,
        coords: Sequence[int] | None = None,
        base=None,
        lower=None,
        upper=None,
        margin: float = 0.0,
        state_names: Sequence[str] | None = None,
        default_bound: float | None = None,
        system=None,
    ):
        if not isinstance(constraints, Constraints):
            raise ConfigurationError(
                f"constraints: expected Constraints, got {type(constraints).__name__}"
            )
        self.n_x = int(n_x)
        names = tuple(state_names) if state_names else tuple(f"x{i + 1}" for i in range(n_x))
        self.state_names = names
        self.coords = resolve_coordinates(list(coords) if coords is not None else None, names)
        d = len(self.coords)
        base_arr = np.zeros(n_x) if base is None else np.array(base, dtype=float)
        if base_arr.shape != (n_x,) or not np.isfinite(base_arr).all():
            raise ConfigurationError(f"base: expected {n_x} finite numbers, got {base!r}")
        base_arr[list(self.coords)] = 0.0
        self.base = base_arr
        self.margin = float(margin)
        self.default_bound = None if default_bound is None else float(default_bound)
        self.lower = self._bound(lower, -np.inf, "lower", d)
        self.upper = self._bound(upper, np.inf, "upper", d)
        bad = np.nonzero(self.lower > self.upper)[0]
        if bad.size:
            i = int(bad[0])
            raise ConfigurationError(
                f"lower: bound of {names[self.coords[i]]} exceeds its upper bound"
            )

        # full-state rows A x <= b
        rows, rhs, labels = [], [], []
        for poly in constraints.state_polytopes:
            rows.append(poly.H)
            rhs.append(poly.h)
            labels += [poly.name] * poly.H.shape[0]
        for bar in constraints.barriers:
            # psi_0 = h, and with the system a higher-order CBF's psi_1 .. psi_{r-1} as well
            levels = [(bar.c, bar.d)]
            if system is not None and isinstance(bar, HigherOrderCBF):
                levels = bar.cascade(system.A, system.B)
            for j, (c, d) in enumerate(levels):
                rows.append(-np.asarray(c)[None, :])
                rhs.append(np.array([d - self.margin]))
                labels.append(bar.name if j == 0 else f"{bar.name} (psi_{j})")
        if rows:
            A = np.vstack(rows)
            b = np.concatenate(rhs)
        else:
            A, b = np.zeros((0, n_x)), np.zeros(0)
        self._A_full, self._b_full = A, b
        cidx = list(self.coords)
        others = [i for i in range(n_x) if i not in self.coords]
        As = A[:, cidx]
        bs = b - A[:, others] @ self.base[others]
        zero = np.all(np.abs(As) < 1e-14, axis=1)
        if (bs[zero] < 0).any():
            j = int(np.nonzero(zero & (bs < 0))[0][0])
            raise ConfigurationError(
                f"base: the fixed coordinates violate {labels[j]} (the safe set is empty)"
            )
        As, bs = As[~zero], bs[~zero]
        self._A0, self._b0 = As, bs
        self._set_box()
        self.box_lower, self.box_upper = self._extent()
        self.center, self.radius = self._chebyshev()

    def _set_box(self) -> None:
        d = self.dim
        eye = np.eye(d)
        fin_lo, fin_hi = np.isfinite(self.lower), np.isfinite(self.upper)
        self._A = np.vstack([self._A0, eye[fin_hi], -eye[fin_lo]])
        self._b = np.concatenate([self._b0, self.upper[fin_hi], -self.lower[fin_lo]])

    @staticmethod
    def _bound(v, default: float, key: str, d: int) -> np.ndarray:
        if v is None:
            return np.full(d, default)
        arr = np.array(v, dtype=float).reshape(-1)
        if arr.size == 1 and d > 1:
            arr = np.full(d, arr[0])
        if arr.shape != (d,) or np.isnan(arr).any():
            raise ConfigurationError(f"{key}: expected {d} numbers (one per coordinate)")
        return arr

    @classmethod
    def from_scenario(
        cls,
        scenario,
        coords=None,
        base=None,
        lower=None,
        upper=None,
        margin: float = 0.0,
        default_bound: float | None = None,
    ) -> SafeSet:
        """The safe set of a :class:`~chmpc.scenarios.Scenario` (coordinates by name or index)."""
        idx = resolve_coordinates(coords, scenario.state_names or _default_names(scenario))
        return cls(
            scenario.problem.constraints,
            scenario.problem.n_x,
            idx,
            base,
            lower,
            upper,
            margin,
            scenario.state_names,
            default_bound,
        )

    @property
    def dim(self) -> int:
        """Number of varying coordinates."""
        return len(self.coords)

    def _extent(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.dim
        lo, hi = self.lower.copy(), self.upper.copy()
        for i in range(d):
            for sign, arr in ((1.0, lo), (-1.0, hi)):
                if np.isfinite(arr[i]):
                    continue
                cost = np.zeros(d)
                cost[i] = sign  # minimise x_i (sign 1) or -x_i
                res = linprog(cost, A_ub=self._A, b_ub=self._b, bounds=[(None, None)] * d)
                if res.status == 2:
                    raise ConfigurationError(
                        "the safe set is empty (no state satisfies every constraint)"
                    )
                if res.status == 3 and self.default_bound is not None:
                    # unbounded: use the default bound on this side
                    (self.lower if sign > 0 else self.upper)[i] = -sign * self.default_bound
                    self._set_box()
                    arr[i] = -sign * self.default_bound
                    continue
                if res.status == 3:
                    key, article = ("lower", "a") if sign > 0 else ("upper", "an")
                    raise ConfigurationError(
                        f"{key}: the safe set is unbounded in {self.state_names[self.coords[i]]};"
                        f" give {article} {key} bound for it"
                    )
                if res.status != 0:
                    raise ConfigurationError(f"the safe set: linear program failed ({res.message})")
                arr[i] = float(res.x[i])
        return lo, hi

    def _chebyshev(self) -> tuple[np.ndarray, float]:
        d = self.dim
        norms = np.linalg.norm(self._A, axis=1)
        cost = np.zeros(d + 1)
        cost[-1] = -1.0
        A = np.hstack([self._A, norms[:, None]])
        bounds = [(None, None)] * d + [(0.0, None)]
        res = linprog(cost, A_ub=A, b_ub=self._b, bounds=bounds)
        if res.status != 0 or res.x[-1] <= 1e-12:
            raise ConfigurationError(
                "the safe set has an empty interior in the coordinates "
                + ", ".join(self.state_names[i] for i in self.coords)
            )
        return res.x[:d], float(res.x[-1])

    def full(self, S: np.ndarray) -> np.ndarray:
        """Full states from points ``S`` (K, dim) of the varying coordinates."""
        S = np.atleast_2d(np.asarray(S, dtype=float))
        X = np.tile(self.base, (S.shape[0], 1))
        X[:, list(self.coords)] = S
        return X

    def contains(self, X, tol: float = 1e-9) -> np.ndarray:
        """Whether each row of ``X`` (full states) lies in the set (to ``tol``)."""
        X = np.atleast_2d(np.asarray(X, dtype=float))
        others = [i for i in range(self.n_x) if i not in self.coords]
        ok = np.all(np.abs(X[:, others] - self.base[others]) <= tol, axis=1)
        if self._A_full.shape[0]:
            ok &= np.all(X @ self._A_full.T - self._b_full <= tol, axis=1)
        S = X[:, list(self.coords)]
        ok &= np.all(S >= self.lower - tol, axis=1) & np.all(S <= self.upper + tol, axis=1)
        return ok

    def sample(
        self,
        K: int,
        seed: int = 0,
        method: str = "hit-and-run",
        burn_in: int | None = None,
        thin: int | None = None,
    ) -> np.ndarray:
        """Draw ``K`` seeded samples (full states, shape (K, n_x)).

        Parameters
        ----------
        K : int
            Number of samples (>= 0).
        seed : int
            Seed of ``numpy.random.default_rng``.
        method : {"hit-and-run", "rejection"}
        burn_in, thin : int, optional
            Hit-and-run only: steps discarded at the start (default ``100 * dim``) and steps
            between kept samples (default ``5 * dim``).

        Returns
        -------
        ndarray (K, n_x)
            The first ``K`` samples do not depend on how many are requested.
        """
        if isinstance(K, bool) or not isinstance(K, (int, np.integer)) or K < 0:
            raise ConfigurationError(f"K: expected a non-negative integer, got {K!r}")
        if method not in METHODS:
            raise ConfigurationError(
                f"method: unknown sampling method {method!r} (choose {' or '.join(METHODS)})"
            )
        rng = np.random.default_rng(seed)
        if method == "rejection":
            S = self._rejection(int(K), rng)
        else:
            d = self.dim
            S = self._hit_and_run(
                int(K),
                rng,
                100 * d if burn_in is None else int(burn_in),
                5 * d if thin is None else max(1, int(thin)),
            )
        return self.full(S)

    def _rejection(self, K: int, rng: np.random.Generator) -> np.ndarray:
        lo, hi = self.box_lower, self.box_upper
        out: list[np.ndarray] = []
        got, drawn = 0, 0
        while got < K:
            U = lo + (hi - lo) * rng.random((_REJECTION_BATCH, self.dim))
            drawn += _REJECTION_BATCH
            inside = np.all(U @ self._A.T <= self._b, axis=1)
            keep = U[inside]
            out.append(keep)
            got += keep.shape[0]
            if drawn >= _REJECTION_MAX_DRAWS and got < K:
                raise ConfigurationError(
                    f"method: rejection sampling kept only {got} of {drawn} draws; use hit-and-run"
                )
        S = np.vstack(out)[:K] if out else np.zeros((0, self.dim))
        return S.reshape(K, self.dim)

    def _hit_and_run(self, K: int, rng: np.random.Generator, burn_in: int, thin: int) -> np.ndarray:
        """The chain from :attr:`center`: a direction and a point on its chord per step.

        Per step ``d ~ N(0, I)`` normalised, then ``u ~ U(0, 1)`` for the point
        ``x + (tmin + u (tmax - tmin)) d`` (kept only where it satisfies every row, so that
        rounding at a vertex cannot leave the set).  ``A x`` of the current point is the
        product that accepted it (the same numbers as forming it again).
        """
        A, b = self._A, self._b
        x = self.center.copy()
        Ax = A @ x
        out = np.empty((K, self.dim))
        total = burn_in + K * thin
        kept = 0
        normal, uniform, dim, sqrt = rng.standard_normal, rng.random, self.dim, math.sqrt
        inf, maximum = np.inf, np.maximum
        with np.errstate(divide="ignore", invalid="ignore"):  # rows parallel to d: not read
            for step in range(1, total + 1):
                d = normal(dim)
                d /= sqrt(d.dot(d))  # numpy.linalg.norm's own formula for a vector
                Ad = A @ d
                r = maximum(b - Ax, 0.0)
                r /= Ad
                tmax = r.min(where=Ad > 1e-15, initial=inf)
                tmin = r.max(where=Ad < -1e-15, initial=-inf)
                x_new = x + (tmin + uniform() * (tmax - tmin)) * d
                Ax_new = A @ x_new
                if (Ax_new <= b).all():  # rounding at a vertex: stay put (keeps the chain inside)
                    x, Ax = x_new, Ax_new
                if step > burn_in and (step - burn_in) % thin == 0:
                    out[kept] = x
                    kept += 1
        return out


def _default_names(scenario) -> tuple[str, ...]:
    return tuple(f"x{i + 1}" for i in range(scenario.problem.n_x))

"""Sweeps: many closed loops and certificates over horizons, decay rates and initial states.

A sweep is the product of *settings* ``(N, M, gamma)`` and *initial states*; each pair is a
*point*.  For every point chmpc runs the closed loop (``on_infeasible="stop"``: an infeasible
start is a result, not a crash) and, if asked, the certificate along it and the beta at the
initial state alone (for certificates over sets).  See ``docs/sweeps.md``.

Pipeline:

1. :func:`load_sweep_spec` reads and validates a TOML spec (errors name the key);
   :meth:`SweepSpec.build` makes one in code.
2. :func:`plan_sweep` resolves it into points, each keyed by the sha256 of a canonical JSON
   of the scenario content and the point's parameters; the sweep's hash is that of its keys.
3. :func:`run_sweep` skips the keys already in the store, cuts the rest into *tasks* (chunks
   of consecutive points), runs them serially, on a local process pool (default: all cores)
   or on a Dask cluster, and commits each finished task to the store when it arrives.

**Determinism.**  A worker builds each controller once per task and calls ``reset()`` before
every closed loop and every certificate (the tail controllers of the analysis too), so a
point's result is bit for bit the result of fresh controllers: it depends neither on the
executor nor on the chunking, nor on which other points shared the task.  Sampled initial
states come from the spec's seed.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import math
import multiprocessing
import os
import signal
import sys
import threading
import time
import tomllib
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from .controller import ConstraintHorizonMPC
from .errors import ChmpcError, ConfigurationError, ScenarioError
from .store import SCHEMA, PointResult, PointTiming, ResultStore, TaskRecord, worker_id

__all__ = [
    "SweepSpec",
    "ComputeOptions",
    "ScenarioRef",
    "SweepPoint",
    "SweepPlan",
    "SweepReport",
    "load_sweep_spec",
    "sweep_spec_from_dict",
    "resolve_scenario",
    "plan_sweep",
    "make_tasks",
    "run_chunk",
    "run_sweep",
    "default_chunk",
    "default_workers",
    "SPEC_VERSION",
    "SweepController",
    "SweepInterrupted",
]

SPEC_VERSION = 1
_TRACE_ENV = "CHMPC_SWEEP_TRACE"
_MAX_CHUNK = 500

# ------------------------------------------------------------------------------------------
# the spec
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ScenarioRef:
    """A scenario together with the content that identifies it.

    Attributes
    ----------
    name : str
        The scenario's name.
    source : str
        File path or ``"builtin:NAME"``.
    doc : dict
        The parsed TOML document (what workers rebuild the scenario from).
    digest : str
        sha256 of a canonical JSON of ``doc`` (comments and layout do not count).
    scenario : Scenario
    """

    name: str
    source: str
    doc: dict
    digest: str
    scenario: Any


def _canonical(doc: Any) -> str:
    return json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=True, default=str)


def _sha(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


def resolve_scenario(spec: str | Path, base_dir: str | Path | None = None) -> ScenarioRef:
    """Load a scenario by built-in name or path, keeping its parsed document and digest.

    Parameters
    ----------
    spec : str or Path
        A built-in name (``chmpc scenarios``) or a ``.toml`` path.
    base_dir : str or Path, optional
        Relative paths are looked up here first (the folder of a sweep spec), then in the
        current folder.

    Raises
    ------
    ScenarioError
        If there is no such file or built-in scenario, or the file fails validation.
    """
    from .scenario import builtin_scenario_text, scenario_from_dict

    text_spec = str(spec)
    path = Path(text_spec)
    if path.suffix == ".py":
        raise ScenarioError(
            f"scenario: {text_spec}: sweeps take TOML scenarios (their content is hashed into"
            " the keys and sent to the workers); a Python scenario is not supported here"
        )
    candidates = []
    if base_dir is not None and not path.is_absolute():
        candidates.append(Path(base_dir) / path)
    candidates.append(path)
    found = next((p for p in candidates if p.is_file()), None)
    if found is not None:
        text, source = found.read_text(), str(found)
    elif path.suffix == ".toml" or os.sep in text_spec:
        raise ScenarioError(f"scenario: file not found: {text_spec}")
    else:
        text, source = builtin_scenario_text(text_spec)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"scenario: {source} is not valid TOML ({exc})") from None
    sc = scenario_from_dict(doc, source=source)
    return ScenarioRef(sc.name, source, doc, _sha(_canonical(doc)), sc)


@dataclass(frozen=True)
class ComputeOptions:
    """What is computed at every point.

    Attributes
    ----------
    closed_loop : bool
        Run the closed loop (J, T, status, smallest barrier value, ...).
    certificate : bool
        Theorem 1's certificate along the closed loop (:func:`chmpc.analysis.analyze`);
        needs ``closed_loop``.
    certificate_samples : {"predicted", "trajectory"}
        States beta is taken over (see ``docs/theory.md``).
    state_certificate : bool
        The beta-matrix entries at the initial state alone
        (:func:`chmpc.analysis.analyze_states`): the beta over a set of initial states is the
        largest of these.
    max_steps : int or None
        Step limit (default: the scenario's).
    solver : str or None
        QP solver (default: the scenario's).
    """

    closed_loop: bool = True
    certificate: bool = False
    certificate_samples: str = "predicted"
    state_certificate: bool = False
    max_steps: int | None = None
    solver: str | None = None

    def __post_init__(self) -> None:
        if self.certificate and not self.closed_loop:
            raise ConfigurationError(
                "compute.certificate: the certificate along a closed loop needs"
                " compute.closed_loop = true"
            )
        if self.certificate_samples not in ("predicted", "trajectory"):
            raise ConfigurationError(
                f"compute.certificate_samples: expected 'predicted' or 'trajectory',"
                f" got {self.certificate_samples!r}"
            )
        if not (self.closed_loop or self.state_certificate):
            raise ConfigurationError(
                "compute: nothing to compute (set closed_loop or state_certificate to true)"
            )
        if self.max_steps is not None and (
            isinstance(self.max_steps, bool)
            or not isinstance(self.max_steps, int)
            or self.max_steps < 1
        ):
            raise ConfigurationError(
                f"compute.max_steps: expected a positive integer, got {self.max_steps!r}"
            )


@dataclass(frozen=True, eq=False)
class SweepSpec:
    """A validated sweep: scenario, settings, initial states and what to compute.

    Attributes
    ----------
    name, description : str
    scenario : ScenarioRef
    N, M : tuple of int
        Every ``(N, M)`` with ``M <= N`` is swept (the others are skipped and counted).
    gamma : tuple of (float or None)
        CBF decay rates (``None``: the scenario's own).
    x0s : ndarray (K, n)
        The initial states, in order.
    compute : ComputeOptions
    seed : int
        Seed of the sampled initial states.
    doc : dict
        The spec document (for the store's ``meta`` table).
    source : str
    """

    name: str
    description: str
    scenario: ScenarioRef
    N: tuple[int, ...]
    M: tuple[int, ...]
    gamma: tuple[float | None, ...]
    x0s: np.ndarray
    compute: ComputeOptions
    seed: int = 0
    doc: dict = field(default_factory=dict)
    source: str = "<code>"

    @classmethod
    def build(
        cls,
        scenario: str | Path | ScenarioRef,
        N: Sequence[int] | int | None = None,
        M: Sequence[int] | int | None = None,
        x0s=None,
        gamma: Sequence[float | None] | float | None = None,
        compute: ComputeOptions | None = None,
        name: str = "sweep",
        description: str = "",
        seed: int = 0,
    ) -> SweepSpec:
        """Make a spec in code.

        Parameters
        ----------
        scenario : str, Path or ScenarioRef
            Built-in name or file.
        N, M : int or sequence of int, optional
            Default: the scenario's.
        x0s : array_like (K, n), optional
            Initial states (default: the scenario's ``x0``).
        gamma : float or sequence, optional
            Default: the scenario's own.
        compute : ComputeOptions, optional
        name, description : str
        seed : int
            Recorded (the states are given already).
        """
        ref = scenario if isinstance(scenario, ScenarioRef) else resolve_scenario(scenario)
        sc = ref.scenario

        def seq(v, default):
            if v is None:
                return (default,)
            return tuple(v) if isinstance(v, (list, tuple, np.ndarray)) else (v,)

        Ns = tuple(int(n) for n in seq(N, sc.problem.N))
        Ms = tuple(int(m) for m in seq(M, sc.problem.M))
        gs = tuple(None if g is None else float(g) for g in seq(gamma, None))
        if x0s is None:
            if sc.x0 is None:
                raise ConfigurationError(f"x0s: scenario '{sc.name}' gives no initial state")
            x0s = sc.x0[None, :]
        X = np.array(x0s, dtype=float)
        X = X.reshape(1, -1) if X.ndim == 1 else X
        spec = cls(
            name,
            description,
            ref,
            Ns,
            Ms,
            gs,
            X,
            compute or ComputeOptions(),
            int(seed),
            {"built_in_code": True, "N": list(Ns), "M": list(Ms)},
        )
        spec.validate()
        return spec

    def validate(self) -> None:
        """Check the settings and states against the scenario (errors name the key)."""
        n = self.scenario.scenario.problem.n_x
        if self.x0s.ndim != 2 or self.x0s.shape[1] != n:
            raise ConfigurationError(
                f"initial_states: expected states of length {n}, got an array of shape {self.x0s.shape}"
            )
        if not np.isfinite(self.x0s).all():
            raise ConfigurationError("initial_states: contains NaN or inf")
        if self.x0s.shape[0] == 0:
            raise ConfigurationError("initial_states: no initial state")
        for key, vals in (("grid.N", self.N), ("grid.M", self.M)):
            if not vals:
                raise ConfigurationError(f"{key}: empty")
        for v in self.N:
            if v < 1:
                raise ConfigurationError(f"grid.N: prediction horizons must be >= 1, got {v}")
        for v in self.M:
            if v < 0:
                raise ConfigurationError(f"grid.M: constraint horizons must be >= 0, got {v}")
        for g in self.gamma:
            if g is not None and not 0.0 < g <= 1.0:
                raise ConfigurationError(f"grid.gamma: must satisfy 0 < gamma <= 1, got {g}")
        if not self.settings():
            raise ConfigurationError(
                f"grid.M: no (N, M) pair with M <= N (N in {list(self.N)}, M in {list(self.M)})"
            )
        solver = self.compute.solver
        if solver is not None:
            from .solvers import SOLVERS

            if solver not in SOLVERS:
                raise ConfigurationError(
                    f"compute.solver: unknown solver {solver!r} (choose from {', '.join(sorted(SOLVERS))})"
                )
        sc = self.scenario.scenario
        for N, M, g in self.settings():
            try:
                _problem(sc, N, M, g)
            except ConfigurationError as exc:
                raise ConfigurationError(
                    f"grid: the setting N={N}, M={M}, gamma={g}: {exc}"
                ) from None

    def settings(self) -> list[tuple[int, int, float | None]]:
        """The swept ``(N, M, gamma)`` with ``M <= N``, in order (N slowest, gamma fastest)."""
        return [(N, M, g) for N in self.N for M in self.M if M <= N for g in self.gamma]

    def skipped_pairs(self) -> list[tuple[int, int]]:
        """The ``(N, M)`` pairs that are skipped because ``M > N``."""
        return [(N, M) for N in self.N for M in self.M if M > N]


def load_sweep_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep spec (TOML).

    Raises
    ------
    ConfigurationError
        Naming the file and the offending key (:class:`ScenarioError` for the scenario).
    """
    p = Path(path)
    if not p.is_file():
        raise ConfigurationError(f"sweep spec: file not found: {path}")
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigurationError(f"{path}: not valid TOML ({exc})") from None
    return sweep_spec_from_dict(data, source=str(p), base_dir=p.parent)


_TOP = {"version", "name", "description", "seed", "scenario", "grid", "initial_states", "compute"}
_GRID = {"N", "M", "gamma"}
_COMPUTE = {
    "closed_loop",
    "certificate",
    "certificate_samples",
    "state_certificate",
    "max_steps",
    "solver",
}
_STATE_KEYS = {
    "scenario": {"kind"},
    "list": {"kind", "states"},
    "grid": {"kind", "coordinates", "base", "axes", "safe_only"},
    "samples": {
        "kind",
        "K",
        "method",
        "coordinates",
        "base",
        "lower",
        "upper",
        "margin",
        "seed",
        "burn_in",
        "thin",
    },
}


def sweep_spec_from_dict(
    data: dict[str, Any], source: str = "<dict>", base_dir: str | Path | None = None
) -> SweepSpec:
    """Validate a parsed sweep spec document (see ``docs/sweeps.md``).

    Parameters
    ----------
    data : dict
        The parsed TOML.
    source : str
        Named in messages.
    base_dir : str or Path, optional
        Where a relative scenario path is looked up first.

    Returns
    -------
    SweepSpec

    Raises
    ------
    ConfigurationError
        ``"SOURCE: KEY: what is wrong"``.
    """
    try:
        return _parse_spec(data, source, base_dir)
    except ScenarioError as exc:
        msg = str(exc)
        raise ScenarioError(msg if msg.startswith(source) else f"{source}: {msg}") from None
    except ConfigurationError as exc:
        msg = str(exc)
        raise ConfigurationError(msg if msg.startswith(source) else f"{source}: {msg}") from None


def _keys(table: Any, allowed: set[str], where: str) -> dict:
    if not isinstance(table, dict):
        raise ConfigurationError(f"{where}: expected a table, got {type(table).__name__}")
    bad = sorted(set(table) - allowed)
    if bad:
        key = f"{where}.{bad[0]}" if where else bad[0]
        raise ConfigurationError(f"{key}: unknown key (allowed here: {', '.join(sorted(allowed))})")
    return table


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _values(v: Any, key: str, integer: bool) -> list:
    """A list, a scalar or a range table ``{start, stop, step}`` / ``{start, stop, num}``."""
    what = "integers" if integer else "numbers"
    if isinstance(v, dict):
        _keys(v, {"start", "stop", "step", "num"}, key)
        for k in ("start", "stop"):
            if k not in v:
                raise ConfigurationError(
                    f"{key}.{k}: missing (a range is {{start, stop, step}} or {{start, stop, num}})"
                )
            if not _is_num(v[k]):
                raise ConfigurationError(f"{key}.{k}: expected a number, got {v[k]!r}")
        if ("step" in v) == ("num" in v):
            raise ConfigurationError(f"{key}: give exactly one of step and num")
        start, stop = v["start"], v["stop"]
        if "num" in v:
            num = v["num"]
            if isinstance(num, bool) or not isinstance(num, int) or num < 1:
                raise ConfigurationError(f"{key}.num: expected a positive integer, got {num!r}")
            out = [float(x) for x in np.linspace(start, stop, num)]
        else:
            step = v["step"]
            if not _is_num(step) or step == 0:
                raise ConfigurationError(f"{key}.step: expected a non-zero number, got {step!r}")
            count = (stop - start) / step
            if count < -1e-9:
                raise ConfigurationError(f"{key}: step {step} does not lead from {start} to {stop}")
            n = int(math.floor(count + 1e-9)) + 1
            out = [start + i * step for i in range(n)]
            if not all(isinstance(x, int) for x in (start, stop, step)):
                out = [float(x) for x in out]
    elif isinstance(v, list):
        out = v
    elif _is_num(v):
        out = [v]
    else:
        raise ConfigurationError(
            f"{key}: expected a list of {what}, a number or a range table, got {v!r}"
        )
    if not out:
        raise ConfigurationError(f"{key}: empty")
    for x in out:
        if not _is_num(x):
            raise ConfigurationError(f"{key}: expected {what}, got {x!r}")
        if integer and not (isinstance(x, int) or float(x).is_integer()):
            raise ConfigurationError(f"{key}: expected integers, got {x!r}")
    return [int(x) for x in out] if integer else [float(x) for x in out]


def _bool(v: Any, key: str) -> bool:
    if not isinstance(v, bool):
        raise ConfigurationError(f"{key}: expected true or false, got {v!r}")
    return v


def _int(v: Any, key: str, minimum: int | None = None) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigurationError(f"{key}: expected an integer, got {v!r}")
    if minimum is not None and v < minimum:
        raise ConfigurationError(f"{key}: must be >= {minimum}, got {v}")
    return v


def _vector(v: Any, key: str, n: int | None = None) -> list[float]:
    if not isinstance(v, list) or not all(_is_num(x) for x in v):
        raise ConfigurationError(f"{key}: expected a list of numbers, got {v!r}")
    if n is not None and len(v) != n:
        raise ConfigurationError(f"{key}: expected {n} numbers, got {len(v)}")
    return [float(x) for x in v]


def _parse_spec(data: dict[str, Any], source: str, base_dir) -> SweepSpec:
    _keys(data, _TOP, "")
    version = data.get("version", SPEC_VERSION)
    if version != SPEC_VERSION:
        raise ConfigurationError(
            f"version: unsupported sweep spec version {version!r} (this chmpc reads {SPEC_VERSION})"
        )
    name = data.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise ConfigurationError(f"name: expected a string, got {name!r}")
    description = data.get("description", "")
    if not isinstance(description, str):
        raise ConfigurationError(f"description: expected a string, got {description!r}")
    seed = _int(data.get("seed", 0), "seed", 0)

    if "scenario" not in data:
        raise ConfigurationError("scenario: missing (a built-in name or a file)")
    scd = data["scenario"]
    if isinstance(scd, str):
        sc_spec = scd
    else:
        _keys(scd, {"name", "file"}, "scenario")
        if ("name" in scd) == ("file" in scd):
            raise ConfigurationError("scenario: give exactly one of name (built-in) and file")
        sc_spec = scd.get("name", scd.get("file"))
        if not isinstance(sc_spec, str):
            raise ConfigurationError(f"scenario: expected a string, got {sc_spec!r}")
    ref = resolve_scenario(sc_spec, base_dir)
    sc = ref.scenario
    n = sc.problem.n_x
    names = sc.state_names or tuple(f"x{i + 1}" for i in range(n))

    grid = _keys(data.get("grid", {}), _GRID, "grid")
    Ns = _values(grid["N"], "grid.N", True) if "N" in grid else [sc.problem.N]
    Ms = _values(grid["M"], "grid.M", True) if "M" in grid else [sc.problem.M]
    gammas: list[float | None] = (
        list(_values(grid["gamma"], "grid.gamma", False)) if "gamma" in grid else [None]
    )

    comp = _keys(data.get("compute", {}), _COMPUTE, "compute")
    kw: dict[str, Any] = {}
    for k in ("closed_loop", "certificate", "state_certificate"):
        if k in comp:
            kw[k] = _bool(comp[k], f"compute.{k}")
    if "certificate_samples" in comp:
        kw["certificate_samples"] = comp["certificate_samples"]
    if "max_steps" in comp:
        kw["max_steps"] = _int(comp["max_steps"], "compute.max_steps", 1)
    if "solver" in comp:
        if not isinstance(comp["solver"], str):
            raise ConfigurationError(f"compute.solver: expected a string, got {comp['solver']!r}")
        kw["solver"] = comp["solver"]
    compute = ComputeOptions(**kw)

    blocks = data.get("initial_states", {"kind": "scenario"})
    if isinstance(blocks, dict):
        blocks = [blocks]
        where = ["initial_states"]
    elif isinstance(blocks, list):
        where = [f"initial_states[{i}]" for i in range(len(blocks))]
    else:
        raise ConfigurationError("initial_states: expected a table or an array of tables")
    if not blocks:
        raise ConfigurationError("initial_states: empty")
    parts = [_states_block(b, w, sc, names, seed) for b, w in zip(blocks, where, strict=True)]
    X = np.vstack(parts)

    spec = SweepSpec(
        name,
        description,
        ref,
        tuple(Ns),
        tuple(Ms),
        tuple(gammas),
        X,
        compute,
        seed,
        json.loads(_canonical(data)),
        source,
    )
    spec.validate()
    return spec


def _states_block(b: Any, where: str, sc, names: Sequence[str], seed: int) -> np.ndarray:
    from .sampling import SafeSet, grid_states, resolve_coordinates

    if not isinstance(b, dict):
        raise ConfigurationError(f"{where}: expected a table")
    kind = b.get("kind", "scenario")
    if kind not in _STATE_KEYS:
        raise ConfigurationError(
            f"{where}.kind: unknown kind {kind!r} (choose scenario, list, grid or samples)"
        )
    _keys(b, _STATE_KEYS[kind], where)
    n = sc.problem.n_x
    if kind == "scenario":
        if sc.x0 is None:
            raise ConfigurationError(f"{where}.kind: scenario '{sc.name}' gives no x0")
        return sc.x0[None, :].copy()
    if kind == "list":
        if "states" not in b:
            raise ConfigurationError(f"{where}.states: missing")
        rows = b["states"]
        if not isinstance(rows, list) or not rows:
            raise ConfigurationError(f"{where}.states: expected a non-empty list of states")
        return np.array([_vector(r, f"{where}.states[{i}]", n) for i, r in enumerate(rows)])
    coords_raw = b.get("coordinates", list(names[:2]) if kind == "grid" else None)
    coords = resolve_coordinates(coords_raw, names, f"{where}.coordinates")
    base = np.array(_vector(b["base"], f"{where}.base", n)) if "base" in b else np.zeros(n)
    if kind == "grid":
        if "axes" not in b:
            raise ConfigurationError(f"{where}.axes: missing (one list or range per coordinate)")
        axes = b["axes"]
        if not isinstance(axes, list) or len(axes) != len(coords):
            raise ConfigurationError(
                f"{where}.axes: expected {len(coords)} entries (one per coordinate)"
            )
        vals = [_values(a, f"{where}.axes[{i}]", False) for i, a in enumerate(axes)]
        X = grid_states(base, coords, vals)
        if _bool(b.get("safe_only", False), f"{where}.safe_only"):
            cons = sc.problem.constraints
            keep = np.ones(X.shape[0], dtype=bool)
            if cons.barriers:
                keep &= cons.barrier_values(X).min(axis=1) >= 0
            if cons.state_polytopes:
                keep &= cons.state_violation(X) <= 0
            X = X[keep]
            if X.shape[0] == 0:
                raise ConfigurationError(f"{where}.safe_only: no grid point lies in the safe set")
        return X
    # samples
    if "K" not in b:
        raise ConfigurationError(f"{where}.K: missing (the number of samples)")
    K = _int(b["K"], f"{where}.K", 1)
    method = b.get("method", "hit-and-run")
    d = len(coords)
    lower = _bound(b, "lower", where, d)
    upper = _bound(b, "upper", where, d)
    margin = b.get("margin", 0.0)
    if not _is_num(margin):
        raise ConfigurationError(f"{where}.margin: expected a number, got {margin!r}")
    try:
        ss = SafeSet(sc.problem.constraints, n, coords, base, lower, upper, float(margin), names)
        return ss.sample(
            K,
            _int(b.get("seed", seed), f"{where}.seed", 0),
            method,
            _int(b["burn_in"], f"{where}.burn_in", 0) if "burn_in" in b else None,
            _int(b["thin"], f"{where}.thin", 1) if "thin" in b else None,
        )
    except ConfigurationError as exc:
        msg = str(exc)
        raise ConfigurationError(
            f"{where}.{msg}" if msg.split(":")[0] in _STATE_KEYS["samples"] else f"{where}: {msg}"
        ) from None


def _bound(b: dict, k: str, where: str, d: int) -> list[float] | None:
    if k not in b:
        return None
    v = b[k]
    if _is_num(v):
        return [float(v)] * d
    return _vector(v, f"{where}.{k}", d)


# ------------------------------------------------------------------------------------------
# planning
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SweepPoint:
    """One point of a sweep: its key, position and parameters (a JSON-ready dict)."""

    key: str
    idx: int
    params: dict


@dataclass(frozen=True, eq=False)
class SweepPlan:
    """A sweep resolved into points.

    Attributes
    ----------
    spec : SweepSpec
    points : list of SweepPoint
        In the sweep's order; duplicates (same key) are dropped.
    spec_hash : str
        sha256 of the ordered keys: a store belongs to exactly one plan.
    duplicates : int
        Points dropped because an earlier point has the same key.
    """

    spec: SweepSpec
    points: list[SweepPoint]
    spec_hash: str
    duplicates: int = 0

    def meta(self) -> dict[str, Any]:
        """What the store's ``meta`` table records about the sweep."""
        sp, ref = self.spec, self.spec.scenario
        sc = ref.scenario
        names = list(sc.state_names or [f"x{i + 1}" for i in range(sc.problem.n_x)])
        return {
            "name": sp.name,
            "description": sp.description,
            "scenario": ref.name,
            "scenario_source": ref.source,
            "scenario_digest": ref.digest,
            "points": str(len(self.points)),
            "settings": _canonical([list(s) for s in sp.settings()]),
            "state_names": _canonical(names),
            "spec": _canonical(sp.doc),
            "seed": str(sp.seed),
        }


def plan_sweep(spec: SweepSpec) -> SweepPlan:
    """Resolve a spec into keyed points (settings slowest, initial states fastest)."""
    sc = spec.scenario.scenario
    c = spec.compute
    common = {
        "max_steps": int(c.max_steps if c.max_steps is not None else sc.max_steps),
        "tol": float(sc.tol),
        "solver": c.solver or sc.solver,
        "solver_options": dict(sc.solver_options if c.solver is None else {}),
        "on_infeasible": "stop",
        "closed_loop": c.closed_loop,
        "certificate": c.certificate,
        "certificate_samples": c.certificate_samples,
        "state_certificate": c.state_certificate,
    }
    x0s = [[float(v) for v in x] for x in spec.x0s]
    points: list[SweepPoint] = []
    seen: set[str] = set()
    dup = 0
    for N, M, g in spec.settings():
        for x0 in x0s:
            params = {"N": N, "M": M, "gamma": g, "x0": x0, **common}
            key = _sha(
                _canonical({"scenario": spec.scenario.digest, "params": params, "schema": SCHEMA})
            )
            if key in seen:
                dup += 1
                continue
            seen.add(key)
            points.append(SweepPoint(key, len(points), params))
    spec_hash = _sha("\n".join(p.key for p in points))
    return SweepPlan(spec, points, spec_hash, dup)


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def default_chunk(pending: int, workers: int) -> int:
    """Points per task: about 20 tasks per worker, at most 500 points per task."""
    return max(1, min(_MAX_CHUNK, math.ceil(pending / (20 * max(1, workers)))))


def make_tasks(points: Sequence[SweepPoint], chunk: int) -> list[list[SweepPoint]]:
    """Cut points into tasks of ``chunk`` consecutive points (same settings stay together)."""
    if chunk < 1:
        raise ConfigurationError(f"--chunk: must be >= 1, got {chunk}")
    return [list(points[i : i + chunk]) for i in range(0, len(points), chunk)]


# ------------------------------------------------------------------------------------------
# the worker side
# ------------------------------------------------------------------------------------------

_SCENARIO_CACHE: dict[str, Any] = {}


def _problem(sc, N: int, M: int, gamma: float | None):
    from .problem import MPCProblem

    prob = sc.problem.with_horizons(N, M)
    if gamma is not None:
        from .baselines import with_gamma

        prob = MPCProblem(prob.system, prob.cost, with_gamma(prob.constraints, gamma), N, M)
    return prob


class SweepController(ConstraintHorizonMPC):
    """A controller that builds its tail controllers once and resets them on every use.

    The analysis asks for each tail controller once per call (and reuses it over that
    call's states), so every certificate starts from cold solvers, exactly as with freshly
    built controllers, while the QPs are built once per task.
    """

    def tail_controller(self, n: int) -> ConstraintHorizonMPC:
        """The ``n``-step tail controller, built on first use and reset on every call."""
        cache = self.__dict__.setdefault("_tail_cache", {})
        ctrl = cache.get(n)
        if ctrl is None:
            ctrl = ConstraintHorizonMPC.from_problem(
                self.problem.tail(n), self.solver, self.solver_options
            )
            cache[n] = ctrl
        ctrl.reset()
        return ctrl


def _scenario_from_payload(payload: dict):
    digest = payload["scenario_digest"]
    sc = _SCENARIO_CACHE.get(digest)
    if sc is None:
        from .scenario import scenario_from_dict

        sc = scenario_from_dict(payload["scenario_doc"], source=payload["scenario_source"])
        _SCENARIO_CACHE[digest] = sc
    return sc


def run_chunk(payload: dict) -> TaskRecord:
    """Compute the points of one task (this runs in a worker; it never touches the store).

    Parameters
    ----------
    payload : dict
        ``scenario_doc``, ``scenario_source``, ``scenario_digest``, ``points`` (a list of
        ``(key, idx, params)``) and ``trace`` (a file to append each computed key to, or
        ``None``).

    Returns
    -------
    TaskRecord
    """
    t0 = time.perf_counter()
    started = time.time()
    sc = _scenario_from_payload(payload)
    controllers: dict[tuple, Any] = {}
    build = 0.0
    results, timings = [], []
    trace = payload.get("trace")
    for key, idx, params in payload["points"]:
        tp = time.perf_counter()
        ckey = (
            params["N"],
            params["M"],
            params["gamma"],
            params["solver"],
            _canonical(params["solver_options"]),
        )
        ctrl = controllers.get(ckey)
        if ctrl is None:
            tb = time.perf_counter()
            ctrl = SweepController.from_problem(
                _problem(sc, params["N"], params["M"], params["gamma"]),
                params["solver"],
                params["solver_options"],
            )
            controllers[ckey] = ctrl
            build += time.perf_counter() - tb
        res, solve_s = _compute_point(ctrl, key, idx, params)
        results.append(res)
        timings.append(PointTiming(key, time.perf_counter() - tp, solve_s))
        if trace:
            with open(trace, "a") as fh:
                fh.write(key + "\n")
    return TaskRecord(
        results, timings, worker_id(), time.perf_counter() - t0, build, started, time.time()
    )


def _finite(v) -> float | None:
    if v is None:
        return None
    v = float(v)
    return None if math.isnan(v) else v


def _compute_point(ctrl, key: str, idx: int, params: dict) -> tuple[PointResult, float]:
    from .analysis import analyze, analyze_states
    from .closed_loop import simulate

    x0 = np.array(params["x0"], dtype=float)
    base = {
        "key": key,
        "idx": idx,
        "N": params["N"],
        "M": params["M"],
        "gamma": params["gamma"],
        "x0": tuple(params["x0"]),
    }
    out: dict[str, Any] = {}
    solves = 0
    solve_s = 0.0
    try:
        VN0 = None
        if params["closed_loop"]:
            ctrl.reset()
            res = simulate(ctrl, x0, params["max_steps"], params["tol"], "stop")
            solves += res.T + (1 if res.failure is not None else 0)
            solve_s = float(res.solve_times.sum())
            VN0 = res.open_loop_value
            out.update(
                status=res.status,
                converged=res.converged,
                T=res.T,
                J=_finite(res.J),
                V_N0=_finite(res.open_loop_value),
                min_barrier=_finite(res.min_barrier),
                max_state_violation=_finite(res.max_state_violation),
                failure_step=None if res.failure is None else int(res.failure["step"]),
                iterations=int(res.iterations.sum()),
            )
            if params["certificate"]:
                cert = analyze(ctrl, res, samples=params["certificate_samples"])
                solves += cert.solves
                out.update(
                    cert_beta=_finite(cert.beta),
                    cert_alpha=_finite(cert.alpha),
                    cert_bound=_finite(cert.bound),
                    cert_beta_trajectory=_finite(cert.beta_trajectory),
                    cert_theorem_applies=cert.theorem_applies,
                    cert_alpha_J_le_VN=cert.alpha_J_le_VN,
                    cert_stability_M=cert.stability_constraint_horizon,
                    cert_bound_reason=cert.bound_reason,
                )
        if params["state_certificate"]:
            if not params["closed_loop"]:
                ctrl.reset()
                sol = ctrl.solve(x0)
                solves += 1
                VN0 = sol.value if sol.ok else None
            cert = analyze_states(ctrl, x0[None, :])
            solves += cert.solves
            out.update(
                state_beta=_finite(cert.beta),
                state_beta_row=None if cert.beta_argmax is None else int(cert.beta_argmax[0]),
                state_VN=_finite(VN0),
                state_values_computed=bool(cert.hypotheses.get("values computed", False)),
                state_excluded=len(cert.excluded),
            )
    except ChmpcError as exc:
        out = {"status": "error", "error": " ".join(str(exc).split())}
    return PointResult(**base, **out, solves=solves), solve_s


def _ping() -> str:
    return worker_id()


def _worker_init(parent: int) -> None:
    """Process-pool worker set-up: leave Ctrl-C to the main process; exit if it dies."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while True:
            time.sleep(1.0)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, daemon=True, name="chmpc-parent-watch").start()


# ------------------------------------------------------------------------------------------
# executors
# ------------------------------------------------------------------------------------------


class _Executor:
    """Runs payloads and yields ``(task index, TaskRecord)`` as tasks finish."""

    name = "serial"
    workers = 1

    def start(self) -> None:
        """Start the workers (and wait until they are up)."""

    def run(self, payloads: Iterable[tuple[int, dict]]) -> Iterator[tuple[int, TaskRecord]]:
        """Yield results in the order they finish."""
        for i, p in payloads:
            yield i, run_chunk(p)

    def close(self, cancel: bool = False) -> None:
        """Stop the workers (``cancel``: do not wait for running tasks)."""


class _ProcessExecutor(_Executor):
    name = "process pool"

    def __init__(self, workers: int):
        self.workers = workers
        self._pool: cf.ProcessPoolExecutor | None = None

    def start(self) -> None:
        ctx = multiprocessing.get_context("spawn")
        self._pool = cf.ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=ctx,
            initializer=_worker_init,
            initargs=(os.getpid(),),
        )
        futs = [self._pool.submit(_ping) for _ in range(self.workers)]
        for f in futs:
            f.result()

    def run(self, payloads):
        assert self._pool is not None
        it = iter(payloads)
        inflight: dict[cf.Future, int] = {}
        window = 2 * self.workers
        for i, p in it:
            inflight[self._pool.submit(run_chunk, p)] = i
            if len(inflight) >= window:
                break
        while inflight:
            done, _ = cf.wait(inflight, return_when=cf.FIRST_COMPLETED)
            for f in done:
                i = inflight.pop(f)
                rec = f.result()
                nxt = next(it, None)
                if nxt is not None:
                    inflight[self._pool.submit(run_chunk, nxt[1])] = nxt[0]
                yield i, rec

    def close(self, cancel: bool = False) -> None:
        pool, self._pool = self._pool, None
        if pool is None:
            return
        if cancel:
            procs = list(getattr(pool, "_processes", {}).values())
            pool.shutdown(wait=False, cancel_futures=True)
            for p in procs:  # the workers this executor started
                if p.is_alive():
                    p.terminate()
            for p in procs:
                p.join(timeout=5)
        else:
            pool.shutdown(wait=True)


class _DaskExecutor(_Executor):
    name = "dask"

    def __init__(self, address: str, workers: int | None, processes: bool = True):
        self.address = address
        self.workers = workers or default_workers()
        self.processes = processes
        self._client = None
        self._cluster = None

    def start(self) -> None:
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise ConfigurationError(
                "--dask: needs the distributed package (pip install 'dask[distributed]')"
            ) from None
        import logging

        if self.address == "local":
            self.name = "dask LocalCluster"
            self._cluster = LocalCluster(
                n_workers=self.workers,
                threads_per_worker=1,
                processes=self.processes,
                dashboard_address=None,
                silence_logs=logging.ERROR,
            )
            self._client = Client(self._cluster)
        else:
            self.name = f"dask {self.address}"
            try:
                self._client = Client(self.address, timeout="15s")
            except (OSError, TimeoutError) as exc:
                raise ChmpcError(
                    f"--dask: cannot connect to the scheduler at {self.address} ({exc})"
                ) from None
            try:
                self._client.wait_for_workers(1, timeout=60)
            except TimeoutError:
                self.close()
                raise ChmpcError(
                    f"--dask: the scheduler at {self.address} has no workers (start some with"
                    f" 'dask worker {self.address}')"
                ) from None
            self.workers = max(1, sum(self._client.nthreads().values()))
        # import chmpc on every worker now, so that the first tasks do not pay for it
        self._client.run(_ping)

    def run(self, payloads):
        from distributed import as_completed

        client = self._client
        it = iter(payloads)
        futs = {}
        window = 2 * max(1, self.workers)
        for i, p in it:
            futs[client.submit(run_chunk, p, pure=False)] = i
            if len(futs) >= window:
                break
        ac = as_completed(list(futs))
        self._futures = futs
        for f in ac:
            i = futs.pop(f)
            rec = f.result()
            nxt = next(it, None)
            if nxt is not None:
                nf = client.submit(run_chunk, nxt[1], pure=False)
                futs[nf] = nxt[0]
                ac.add(nf)
            yield i, rec

    def close(self, cancel: bool = False) -> None:
        client, cluster = self._client, self._cluster
        self._client = self._cluster = None
        if client is not None:
            if cancel:
                try:
                    client.cancel(list(getattr(self, "_futures", {})))
                except Exception:  # noqa: BLE001 - best effort while shutting down
                    pass
            client.close()
        if cluster is not None:
            cluster.close()


# ------------------------------------------------------------------------------------------
# running
# ------------------------------------------------------------------------------------------


class SweepInterrupted(KeyboardInterrupt):
    """Raised by :func:`run_sweep` on Ctrl-C, after the store recorded what had arrived.

    Attributes
    ----------
    report : SweepReport
        What the run did until it was interrupted.
    """

    def __init__(self, report: SweepReport | None = None):
        super().__init__("sweep interrupted")
        self.report = report


@dataclass
class SweepReport:
    """What a run of :func:`run_sweep` did.

    Attributes
    ----------
    name : str
    db : str
        The store (``":memory:"`` without ``--db``).
    executor : str
    workers, chunk, tasks : int
    points_total : int
        Points of the sweep.
    points_done_before : int
        Already in the store (skipped: resume).
    points_computed : int
        Computed and committed by this run.
    skipped_pairs : list of (int, int)
        ``(N, M)`` pairs left out because ``M > N``.
    status_counts : dict
        Of the points computed in this run.
    closed_loops, solves : int
        Computed in this run.
    seconds : float
        Wall time of the run (start-up included).
    startup_seconds : float
        Starting the workers.
    loop_seconds : float
        From the first submitted task to the last committed one.
    compute_seconds : float
        Sum of the tasks' wall times inside the workers.
    overhead_per_task : float or None
        ``(loop_seconds * workers - compute_seconds) / tasks``: scheduling, transfer, commits
        and idle workers, per task.
    overhead_fraction : float or None
        ``overhead_per_task`` over the mean task time.
    interrupted : bool
    results : list of PointResult
        All results in sweep order (with ``keep_results=True``).
    duplicates : int
        Points left out because an earlier point of the sweep has the same key.
    """

    name: str
    db: str
    executor: str
    workers: int
    chunk: int
    tasks: int
    points_total: int
    points_done_before: int
    points_computed: int
    skipped_pairs: list[tuple[int, int]]
    status_counts: dict[str, int]
    closed_loops: int
    solves: int
    seconds: float
    startup_seconds: float
    loop_seconds: float
    compute_seconds: float
    overhead_per_task: float | None
    overhead_fraction: float | None
    interrupted: bool = False
    results: list[PointResult] = field(default_factory=list)
    duplicates: int = 0

    @property
    def closed_loops_per_second(self) -> float | None:
        """Closed loops per second of ``loop_seconds``."""
        return self.closed_loops / self.loop_seconds if self.loop_seconds > 0 else None

    @property
    def solves_per_second(self) -> float | None:
        """QP solves per second of ``loop_seconds``."""
        return self.solves / self.loop_seconds if self.loop_seconds > 0 else None

    def format(self) -> str:
        """The short summary printed at the end of ``chmpc sweep``."""
        st = ", ".join(f"{k} {v}" for k, v in sorted(self.status_counts.items())) or "-"
        lines = [
            f"sweep {self.name!r}: {self.points_total} points;"
            f" {self.points_done_before} already in the store, {self.points_computed} computed"
            + (" (interrupted: rerun the same command to resume)" if self.interrupted else ""),
        ]
        if self.tasks == 0:
            lines.append("  nothing to compute: every point is in the store")
        else:
            lines += [
                f"  {self.executor}, {self.workers} worker(s), {self.tasks} task(s) of <= {self.chunk}"
                f" points; {self.seconds:.2f} s (start-up {self.startup_seconds:.2f} s)",
                f"  status of the computed points: {st}",
            ]
        if self.loop_seconds > 0 and self.points_computed:
            cl = self.closed_loops_per_second or 0.0
            sps = self.solves_per_second or 0.0
            lines.append(
                f"  {self.closed_loops} closed loops ({cl:.1f}/s), {self.solves} QP solves"
                f" ({sps:.0f}/s)"
            )
        if self.overhead_per_task is not None and self.overhead_fraction is not None:
            lines.append(
                f"  per-task overhead {self.overhead_per_task * 1e3:.2f} ms"
                f" ({100 * self.overhead_fraction:.1f}% of the mean task time)"
            )
        if self.skipped_pairs:
            pairs = ", ".join(f"({n}, {m})" for n, m in self.skipped_pairs)
            lines.append(f"  skipped (N, M) with M > N: {pairs}")
        if self.duplicates:
            lines.append(
                f"  left out {self.duplicates} duplicate point(s) (same key as an earlier one)"
            )
        lines.append(f"  store: {self.db}")
        return "\n".join(lines) + "\n"


def _executor(
    dask: str | None, workers: int | None, n_tasks: int, dask_processes: bool
) -> _Executor:
    if workers is not None and workers < 1:
        raise ConfigurationError(f"--workers: must be >= 1, got {workers}")
    if dask:
        return _DaskExecutor(dask, workers, dask_processes)
    w = default_workers() if workers is None else workers
    w = min(w, max(1, n_tasks))
    if w <= 1:
        return _Executor()
    return _ProcessExecutor(w)


def run_sweep(
    spec: SweepSpec | SweepPlan,
    db: str | Path | None = None,
    *,
    dask: str | None = None,
    workers: int | None = None,
    chunk: int | None = None,
    progress: bool = True,
    stream: TextIO | None = None,
    keep_results: bool = False,
    dask_processes: bool = True,
) -> SweepReport:
    """Run a sweep, committing each finished task to the store; skip what is stored already.

    Parameters
    ----------
    spec : SweepSpec or SweepPlan
    db : str or Path, optional
        The SQLite store (created if missing).  ``None``: an in-memory store (nothing is kept
        after the call except ``results`` with ``keep_results``).
    dask : str, optional
        A scheduler address (``tcp://host:8786``) or ``"local"`` (start a
        ``distributed.LocalCluster``).  Default: a local process pool.
    workers : int, optional
        Process-pool or LocalCluster workers (default: all cores); ``1`` without ``dask`` runs
        serially in this process.
    chunk : int, optional
        Points per task (default :func:`default_chunk`).  Does not change any result.
    progress : bool
        A tqdm progress bar with ETA on ``stream``.
    stream : text file, optional
        Where the progress bar goes (default standard error).
    keep_results : bool
        Return every stored result in ``SweepReport.results``.
    dask_processes : bool
        LocalCluster with worker processes (default) or threads in this process.

    Returns
    -------
    SweepReport

    Raises
    ------
    StoreError
        If ``db`` is not a chmpc store or belongs to another sweep.
    SweepInterrupted
        (a ``KeyboardInterrupt``) on Ctrl-C, after committing what had arrived; the store
        records the run as interrupted.
    """
    from tqdm import tqdm

    t_start = time.perf_counter()
    plan = spec if isinstance(spec, SweepPlan) else plan_sweep(spec)
    sp = plan.spec
    store = ResultStore.open(":memory:" if db is None else db, plan.spec_hash, plan.meta())
    try:
        done = store.done_keys()
        pending = [p for p in plan.points if p.key not in done]
        n_before = len(plan.points) - len(pending)
        w_guess = 1 if (workers == 1 and not dask) else (workers or default_workers())
        size = chunk if chunk is not None else default_chunk(len(pending), w_guess)
        tasks = make_tasks(pending, size)
        ex = _executor(dask, workers, len(tasks), dask_processes)
        ref = sp.scenario
        trace = os.environ.get(_TRACE_ENV) or None

        def payloads():
            for i, t in enumerate(tasks):
                yield (
                    i,
                    {
                        "scenario_doc": ref.doc,
                        "scenario_source": ref.source,
                        "scenario_digest": ref.digest,
                        "points": [(p.key, p.idx, p.params) for p in t],
                        "trace": trace,
                    },
                )

        counts: dict[str, int] = {}
        computed = closed = solves = 0
        compute_s = 0.0
        startup = loop = 0.0
        interrupted = False
        status = "interrupted"
        run = None
        bar = tqdm(
            total=len(pending),
            unit="pt",
            desc=sp.name,
            file=stream or sys.stderr,
            disable=not progress or not pending,
            smoothing=0.05,
            mininterval=0.5,
            dynamic_ncols=True,
        )
        t1 = time.perf_counter()

        def report() -> SweepReport:
            lp = loop
            over = frac = None
            n_done = len(done_tasks)
            if n_done and lp > 0:
                over = max(0.0, lp * ex.workers - compute_s) / n_done
                mean = compute_s / n_done
                frac = over / mean if mean > 0 else None
            return SweepReport(
                sp.name,
                ":memory:" if db is None else str(db),
                ex.name,
                ex.workers,
                size,
                len(tasks),
                len(plan.points),
                n_before,
                computed,
                sp.skipped_pairs(),
                counts,
                closed,
                solves,
                time.perf_counter() - t_start,
                startup,
                lp,
                compute_s,
                over,
                frac,
                interrupted,
                duplicates=plan.duplicates,
            )

        done_tasks: list[int] = []
        try:
            if tasks:
                t0 = time.perf_counter()
                ex.start()
                startup = time.perf_counter() - t0
                run = store.start_run(ex.name, ex.workers, size, len(pending))
                t1 = time.perf_counter()
                for i, rec in ex.run(payloads()):
                    computed += store.add_task(rec, run, i)
                    done_tasks.append(i)
                    compute_s += rec.compute_seconds
                    for r in rec.results:
                        s = r.status or "no closed loop"
                        counts[s] = counts.get(s, 0) + 1
                        closed += r.status is not None and r.status != "error"
                        solves += r.solves
                    bar.update(len(rec.results))
                    bar.set_postfix_str(
                        ", ".join(f"{k} {v}" for k, v in sorted(counts.items())), refresh=False
                    )
                loop = time.perf_counter() - t1
            status = "complete"
        except KeyboardInterrupt:
            interrupted = True
            loop = time.perf_counter() - t1 if run is not None else 0.0
            bar.close()
            ex.close(cancel=True)
            if run is not None:
                store.finish_run(run, "interrupted")
                run = None
            raise SweepInterrupted(report()) from None
        finally:
            bar.close()
            ex.close(cancel=status != "complete")
            if run is not None:
                store.finish_run(run, status)
        rep = report()
        if keep_results:
            rep.results = store.results()
        return rep
    finally:
        store.close()


def results_by_key(results: Iterable[PointResult]) -> dict[str, PointResult]:
    """Index results by key."""
    return {r.key: r for r in results}


def with_compute(spec: SweepSpec, **changes: Any) -> SweepSpec:
    """The same spec with other :class:`ComputeOptions` fields."""
    return replace(spec, compute=replace(spec.compute, **changes))

"""Sweep specs: TOML files (or code) that fix the settings ``(N, M, gamma)``, the initial states and what to compute."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from chmpc._validation import did_you_mean
from chmpc.errors import ConfigurationError, ScenarioError
from chmpc.scenarios.toml_file import read_toml_file
from chmpc.scenarios.uncertainty import UNCERTAINTY_SECTIONS, Uncertainty, parse_uncertainty
from chmpc.studies.scenario_ref import ScenarioRef, _canonical, resolve_scenario
from chmpc.studies.worker import _problem

__all__ = [
    "MAX_POINTS",
    "check_count",
    "max_points",
    "SPEC_VERSION",
    "SPEC_VERSIONS",
    "ComputeOptions",
    "SweepSpec",
    "load_sweep_spec",
    "sweep_spec_from_dict",
    "with_compute",
]

SPEC_VERSION = 2
SPEC_VERSIONS = (1, 2)


@dataclass(frozen=True)
class ComputeOptions:
    """What is computed at every point.

    Attributes
    ----------
    closed_loop : bool
        Run the closed loop (J, T, status, smallest barrier value, ...).
    certificate : bool
        Theorem 1's certificate along the closed loop (:func:`chmpc.certificates.analyze`);
        needs ``closed_loop``.
    certificate_samples : {"proof", "predicted", "trajectory"}
        What Theorem 1's beta is taken over (see ``docs/theory.md``): the proof's own
        inequalities (default, a certificate), the closed-loop and predicted states (a
        certificate) or the closed-loop states only (the paper's estimate).
    state_certificate : bool
        The beta-matrix entries at the initial state alone
        (:func:`chmpc.certificates.analyze_states`): the beta over a set of initial states is the
        largest of these.
    max_steps : int or None
        Step limit (default: the scenario's).
    solver : str or None
        QP solver (default: the scenario's).
    """

    closed_loop: bool = True
    certificate: bool = False
    certificate_samples: str = "proof"
    state_certificate: bool = False
    max_steps: int | None = None
    solver: str | None = None

    def __post_init__(self) -> None:
        if self.certificate and not self.closed_loop:
            raise ConfigurationError(
                "compute.certificate: the certificate along a closed loop needs"
                " compute.closed_loop = true"
            )
        if self.certificate_samples not in ("proof", "predicted", "trajectory"):
            raise ConfigurationError(
                f"compute.certificate_samples: expected 'proof', 'predicted' or 'trajectory',"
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
        Seed of the sampled initial states (and of the closed loops of a sweep with a random
        disturbance or measurement noise but no ``seeds``: see :meth:`loop_seeds`).
    doc : dict
        The spec document (for the store's ``meta`` table).
    source : str
    seeds : tuple of int
        ``[monte_carlo]``: one point per seed (and setting and initial state); empty: none.
    uncertainty_doc : dict
        The spec's own ``[plant]``, ``[disturbance]`` and ``[measurement_noise]`` tables
        (they replace the scenario's tables of the same name; part of every point's key).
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
    seeds: tuple[int, ...] = ()
    uncertainty_doc: dict = field(default_factory=dict)

    def uncertainty(self) -> Uncertainty:
        """The loops' plant, disturbance and measurement noise (the spec's over the scenario's)."""
        sc = self.scenario.scenario
        base = Uncertainty(sc.plant, sc.disturbance, sc.measurement_noise)
        own = parse_uncertainty(self.uncertainty_doc, sc.problem.system, ConfigurationError)
        return own.over(base)

    def loop_seeds(self) -> tuple[int | None, ...]:
        """The seeds of each (setting, initial state): ``seeds``, else one, else ``(None,)``.

        A sweep whose loops draw random numbers but that names no ``seeds`` runs each point
        once with the scenario's ``simulation.seed`` (else the spec's ``seed``); a nominal
        sweep, or one on another plant alone, has no seed (``None``).
        """
        if self.seeds:
            return self.seeds
        if self.uncertainty().random:
            sc = self.scenario.scenario
            return (sc.seed if sc.seed is not None else self.seed,)
        return (None,)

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
        seeds: Sequence[int] | None = None,
        uncertainty: dict | None = None,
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
            Recorded (the states are given already); the loops' seed when they draw random
            numbers and ``seeds`` is not given.
        seeds : sequence of int, optional
            Monte Carlo: one point per seed.
        uncertainty : dict, optional
            ``{"plant": {...}, "disturbance": {...}, "measurement_noise": {...}}`` as in a
            spec file (tables replacing the scenario's).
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
            seeds=tuple(_seed_list(list(seeds), "seeds")) if seeds is not None else (),
            uncertainty_doc=_uncertainty_doc(_plain_tables(uncertainty or {})),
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
            from chmpc.linear.backends.registry import SOLVERS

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
        self._validate_uncertainty()

    def _validate_uncertainty(self) -> None:
        """Monte Carlo needs something random; certificates need the nominal loop."""
        unc = self.uncertainty()
        if self.seeds and not unc.random:
            raise ConfigurationError(
                "monte_carlo.seeds: the seeds change nothing: neither the spec nor the scenario"
                " gives a random [disturbance] or [measurement_noise]"
            )
        if not unc.nominal and self.compute.certificate:
            raise ConfigurationError(
                "compute.certificate: the certificates hold for the nominal closed loop only;"
                " this sweep's loops run with a plant, a disturbance or measurement noise (set"
                " certificate = false, or certify in a sweep without them)"
            )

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
    if p.is_dir():
        raise ConfigurationError(f"sweep spec: {path} is a folder, expected a sweep spec file")
    if not p.is_file():
        raise ConfigurationError(f"sweep spec: file not found: {path}")
    data = read_toml_file(p, ConfigurationError, "sweep spec")
    return sweep_spec_from_dict(data, source=str(p), base_dir=p.parent)


#: The most points (closed loops, samples, seeds, values of a range) one sweep may ask for:
#: at the paper's speed about two hours on two cores.  The environment variable
#: ``CHMPC_MAX_POINTS`` lifts it; a larger study is split into several sweeps.
MAX_POINTS = 1_000_000


def max_points() -> int:
    """:data:`MAX_POINTS`, or ``CHMPC_MAX_POINTS`` where it is set."""
    import os

    return int(os.environ.get("CHMPC_MAX_POINTS", MAX_POINTS))


def check_count(key: str, count: float, what: str = "points") -> None:
    """Raise naming ``key`` when ``count`` exceeds :func:`max_points` (before anything is built)."""
    limit = max_points()
    if count > limit:
        raise ConfigurationError(
            f"{key}: {count:.3g} {what}, more than the {limit} one sweep runs (set"
            " CHMPC_MAX_POINTS to allow more, or split the study)"
        )


_TOP = {
    "version",
    "name",
    "description",
    "seed",
    "scenario",
    "grid",
    "initial_states",
    "compute",
    "monte_carlo",
    *UNCERTAINTY_SECTIONS,
}
_V2_KEYS = ("monte_carlo", *UNCERTAINTY_SECTIONS)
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
        raise ConfigurationError(
            f"{key}: unknown key{did_you_mean(bad[0], sorted(allowed))}"
            f" (allowed here: {', '.join(sorted(allowed))})"
        )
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
            check_count(f"{key}.num", num, "values")
            out = [float(x) for x in np.linspace(start, stop, num)]
        else:
            step = v["step"]
            if not _is_num(step) or step == 0:
                raise ConfigurationError(f"{key}.step: expected a non-zero number, got {step!r}")
            count = (stop - start) / step
            if count < -1e-9:
                raise ConfigurationError(f"{key}: step {step} does not lead from {start} to {stop}")
            check_count(key, math.floor(count + 1e-9) + 1, "values")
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


#: Tables of a scenario file that a sweep spec never has (a scenario file given as a spec).
_SCENARIO_TABLES = ("system", "cost", "inputs", "barriers", "state_constraints", "horizon")

SPEC_EXAMPLE = (
    "[scenario] file = 'my-scenario.toml'; [grid] N = [6, 13], M = [1, 3];"
    " [[initial_states]] kind = 'scenario'"
)
"""What a minimal sweep spec holds, in one line (the error of a scenario file given as one)."""


def _not_a_scenario_file(data: dict[str, Any], source: str) -> None:
    """Raise saying that a sweep spec is expected where ``data`` is a scenario file."""
    found = [t for t in _SCENARIO_TABLES if t in data]
    if found and "grid" not in data:
        raise ConfigurationError(
            f"{source} is a scenario file ([{found[0]}]), not a sweep spec: chmpc sweep runs a"
            f" sweep spec that names the scenario and the grid, e.g. {SPEC_EXAMPLE}; see"
            " examples/sweep_paper.toml and docs/sweeps.md"
        )


def _parse_spec(data: dict[str, Any], source: str, base_dir) -> SweepSpec:
    _not_a_scenario_file(data, source)
    _keys(data, _TOP, "")
    _spec_version(data)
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
        seeds=_monte_carlo(data.get("monte_carlo")),
        uncertainty_doc=_uncertainty_doc(data),
    )
    spec.validate()
    return spec


def _spec_version(data: dict[str, Any]) -> int:
    """The spec's version (default 1); ``[monte_carlo]`` and the uncertainty tables need 2."""
    version = data.get("version", 1)
    if isinstance(version, bool) or version not in SPEC_VERSIONS:
        raise ConfigurationError(
            f"version: unsupported sweep spec version {version!r} (this chmpc reads"
            f" {', '.join(map(str, SPEC_VERSIONS))})"
        )
    newer = [k for k in _V2_KEYS if k in data]
    if version < 2 and newer:
        raise ConfigurationError(
            f"{newer[0]}: needs sweep spec version 2 (put version = 2 at the top of the file)"
        )
    return version


def _seed_list(values: list, key: str) -> list[int]:
    if not values:
        raise ConfigurationError(f"{key}: empty")
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v < 2**63:
            raise ConfigurationError(f"{key}: expected integers in [0, 2^63), got {v!r}")
        out.append(int(v))
    if len(set(out)) != len(out):
        raise ConfigurationError(f"{key}: a seed is repeated (each seed is one point)")
    return out


def _monte_carlo(table: Any) -> tuple[int, ...]:
    """``[monte_carlo]``: ``seeds`` (a list or range table) or ``runs`` (seeds 0 .. runs-1)."""
    if table is None:
        return ()
    _keys(table, {"seeds", "runs"}, "monte_carlo")
    if ("seeds" in table) == ("runs" in table):
        raise ConfigurationError("monte_carlo: give exactly one of seeds and runs")
    if "runs" in table:
        runs = _int(table["runs"], "monte_carlo.runs", 1)
        check_count("monte_carlo.runs", runs, "runs")
        return tuple(range(runs))
    v = table["seeds"]
    if isinstance(v, dict):
        v = _values(v, "monte_carlo.seeds", True)
    elif not isinstance(v, list):
        raise ConfigurationError(
            f"monte_carlo.seeds: expected a list of integers or a range table, got {v!r}"
        )
    return tuple(_seed_list(v, "monte_carlo.seeds"))


def _plain_tables(tables: dict[str, Any]) -> dict[str, Any]:
    """``uncertainty`` of :meth:`SweepSpec.build` as TOML-like tables (arrays as lists)."""
    if not isinstance(tables, dict):
        raise ConfigurationError(f"uncertainty: expected a dict of tables, got {tables!r}")
    bad = sorted(set(tables) - set(UNCERTAINTY_SECTIONS))
    if bad:
        raise ConfigurationError(
            f"uncertainty.{bad[0]}: unknown table (allowed: {', '.join(UNCERTAINTY_SECTIONS)})"
        )
    return json.loads(json.dumps(tables, default=lambda v: np.asarray(v).tolist()))


def _uncertainty_doc(data: dict[str, Any]) -> dict[str, Any]:
    """The spec's own uncertainty tables (canonical JSON types), keyed by their names."""
    return json.loads(_canonical({k: data[k] for k in UNCERTAINTY_SECTIONS if k in data}))


def _states_block(b: Any, where: str, sc, names: Sequence[str], seed: int) -> np.ndarray:
    from chmpc.studies.sampling import SafeSet, grid_states, resolve_coordinates

    if not isinstance(b, dict):
        raise ConfigurationError(f"{where}: expected a table")
    kind = b.get("kind", "scenario")
    if not isinstance(kind, str) or kind not in _STATE_KEYS:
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
    check_count(f"{where}.K", K, "samples")
    method = b.get("method", "hit-and-run")
    d = len(coords)
    lower = _bound(b, "lower", where, d)
    upper = _bound(b, "upper", where, d)
    margin = b.get("margin", 0.0)
    if not _is_num(margin):
        raise ConfigurationError(f"{where}.margin: expected a number, got {margin!r}")
    try:
        ss = SafeSet(
            sc.problem.constraints,
            n,
            coords,
            base,
            lower,
            upper,
            float(margin),
            names,
            system=sc.problem.system if hasattr(sc.problem.system, "A") else None,
        )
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


def with_compute(spec: SweepSpec, **changes: Any) -> SweepSpec:
    """The same spec with other :class:`ComputeOptions` fields."""
    return replace(spec, compute=replace(spec.compute, **changes))

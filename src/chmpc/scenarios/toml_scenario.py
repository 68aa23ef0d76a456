"""TOML scenario files (schema versions 1 and 2): every key validated, errors name the key."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from chmpc.errors import ConfigurationError, ScenarioError
from chmpc.linear.backends.registry import DEFAULT_SOLVER, SOLVERS
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.model.constraints import AffineCBF, Constraints, InputBox, InputPolytope, StatePolytope
from chmpc.model.cost import QuadraticCost
from chmpc.model.disturbance import AdditiveNoise
from chmpc.model.problem import MPCProblem
from chmpc.model.systems import LinearSystem
from chmpc.scenarios.runner import ScenarioRunner
from chmpc.scenarios.tables import _array, _named, _number, _typed, linear_system
from chmpc.scenarios.uncertainty import UNCERTAINTY_SECTIONS, parse_uncertainty
from chmpc.simulation.closed_loop import DEFAULT_TOL, InfeasiblePolicy

__all__ = ["SCHEMA_VERSION", "SCHEMA_VERSIONS", "Scenario", "scenario_from_dict"]

SCHEMA_VERSION = 2
SCHEMA_VERSIONS = (1, 2)
_TOP = {
    *UNCERTAINTY_SECTIONS,
    "version",
    "name",
    "description",
    "system",
    "cost",
    "inputs",
    "input_polytopes",
    "state_constraints",
    "barriers",
    "horizon",
    "simulation",
    "solver",
}


_SECTIONS: dict[str, set[str]] = {
    "system": {
        "A",
        "B",
        "Ac",
        "Bc",
        "dt",
        "state_names",
        "input_names",
        "state_units",
        "input_units",
    },
    "cost": {"Q", "R", "P"},
    "inputs": {"lower", "upper"},
    "input_polytopes": {"name", "G", "g"},
    "state_constraints": {"name", "H", "h", "horizon"},
    "barriers": {"name", "c", "d", "gamma", "horizon"},
    "horizon": {"N", "M"},
    "simulation": {"x0", "max_steps", "tol", "on_infeasible", "seed"},
    "solver": {"name", "options"},
}


_REQUIRED = ("system", "cost", "horizon")


@dataclass(frozen=True, eq=False)
class Scenario(ScenarioRunner):
    """A validated scenario: everything needed to build and run a controller.

    Attributes
    ----------
    name, description : str
    problem : MPCProblem
        System, cost, constraints and the default horizons ``N``, ``M``.
    x0 : ndarray or None
        Initial state of the simulation (``None`` if the file gives none).
    max_steps : int
    tol : float
        Convergence tolerance on the stage cost.
    on_infeasible : str
        Infeasibility policy of the closed loop.
    solver : str
    solver_options : dict
    state_names, input_names : tuple of str
    source : str
        File path or ``"builtin:NAME"``.
    state_units, input_units : tuple of str
        Units of the states and inputs for axis labels (``"m"``, ``"m/s"``; empty: none given).
    plant : LinearSystem or None
        The true dynamics of the closed loop (``[plant]``; ``None``: the model).
    disturbance, measurement_noise : AdditiveNoise or None
        ``[disturbance]`` and ``[measurement_noise]`` (see :mod:`chmpc.model.disturbance`).
    seed : int or None
        ``simulation.seed``: the seed of the closed loop's random draws.
    """

    name: str
    description: str
    problem: MPCProblem
    x0: np.ndarray | None
    max_steps: int = 200
    tol: float = DEFAULT_TOL
    on_infeasible: str = "raise"
    solver: str = DEFAULT_SOLVER
    solver_options: dict = field(default_factory=dict)
    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    source: str = ""
    state_units: tuple[str, ...] = ()
    input_units: tuple[str, ...] = ()
    plant: LinearSystem | None = None
    disturbance: AdditiveNoise | None = None
    measurement_noise: AdditiveNoise | None = None
    seed: int | None = None

    @property
    def system(self) -> LinearSystem:
        """The scenario's system."""
        return self.problem.system

    def make_problem(self, N: int | None = None, M: int | None = None) -> MPCProblem:
        """The scenario's problem with optional other horizons (``M`` defaults to the file's, capped at ``N``)."""
        return self.problem.with_horizons(N, M)

    def controller(
        self,
        N: int | None = None,
        M: int | None = None,
        solver: str | None = None,
        solver_options: dict | None = None,
    ) -> ConstraintHorizonMPC:
        """Build the constraint-horizon MPC of this scenario."""
        opts = (
            self.solver_options
            if solver is None and solver_options is None
            else (solver_options or {})
        )
        return ConstraintHorizonMPC.from_problem(
            self.make_problem(N, M), solver or self.solver, opts
        )


def scenario_from_dict(data: dict[str, Any], source: str = "<dict>") -> Scenario:
    """Validate a parsed scenario document and build the :class:`Scenario`.

    Parameters
    ----------
    data : dict
        The parsed TOML document.
    source : str
        Where it came from (used in messages).

    Returns
    -------
    Scenario
    """
    try:
        return _build(data, source)
    except ScenarioError:
        raise
    except ConfigurationError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


def _check_keys(table: Any, allowed: set[str], where: str) -> dict:
    if not isinstance(table, dict):
        raise ScenarioError(f"{where}: expected a table, got {type(table).__name__}")
    unknown = sorted(set(table) - allowed)
    if unknown:
        key = f"{where}.{unknown[0]}" if where else unknown[0]
        raise ScenarioError(f"{key}: unknown key (allowed here: {', '.join(sorted(allowed))})")
    return table


def _label(value: Any, key: str) -> str:
    """A name used in labels, results and file names: a non-empty string."""
    _typed(value, key, (str,), "a string")
    if not value.strip():
        raise ScenarioError(f"{key}: expected a non-empty string")
    return value


def _schema_version(data: dict[str, Any]) -> int:
    """The file's schema version (default 1); the keys of version 2 need ``version = 2``."""
    version = data.get("version", 1)
    if isinstance(version, bool) or not isinstance(version, int):  # True == 1 == 1.0
        raise ScenarioError(
            f"version: expected the integer 1 or 2, got {type(version).__name__} {version!r}"
        )
    if version not in SCHEMA_VERSIONS:
        raise ScenarioError(
            f"version: unsupported schema version {version!r} (this chmpc reads"
            f" {', '.join(map(str, SCHEMA_VERSIONS))})"
        )
    if version < 2:
        sim = data.get("simulation")
        newer = [k for k in UNCERTAINTY_SECTIONS if k in data]
        newer += ["simulation.seed"] if isinstance(sim, dict) and "seed" in sim else []
        if newer:
            raise ScenarioError(
                f"{newer[0]}: needs schema version 2 (put version = 2 at the top of the file)"
            )
    return version


def _build(data: dict[str, Any], source: str) -> Scenario:
    _check_keys(data, _TOP, "")
    _schema_version(data)
    for req in _REQUIRED:
        if req not in data:
            raise ScenarioError(f"{req}: missing required table [{req}]")
    for sec, allowed in _SECTIONS.items():
        if sec not in data:
            continue
        if sec in ("input_polytopes", "state_constraints", "barriers"):
            _typed(data[sec], sec, (list,), f"an array of tables [[{sec}]]")
            for i, item in enumerate(data[sec]):
                _check_keys(item, allowed, f"{sec}[{i}]")
        else:
            _check_keys(data[sec], allowed, sec)

    name = _label(data.get("name", Path(source).stem), "name")
    description = str(_typed(data.get("description", ""), "description", (str,), "a string"))

    sysd = data["system"]
    system = linear_system(sysd, "system")
    n, m = system.n_x, system.n_u
    state_names = _names(sysd.get("state_names"), n, "system.state_names", "x")
    input_names = _names(sysd.get("input_names"), m, "system.input_names", "u")
    state_units = _names(sysd.get("state_units"), n, "system.state_units", None)
    input_units = _names(sysd.get("input_units"), m, "system.input_units", None)

    costd = data["cost"]
    for k in ("Q", "R"):
        if k not in costd:
            raise ScenarioError(f"cost.{k}: missing")
    cost = _named(
        "cost",
        lambda: QuadraticCost(
            _array(costd["Q"], "cost.Q"),
            _array(costd["R"], "cost.R"),
            _array(costd["P"], "cost.P") if "P" in costd else None,
        ),
    )
    # Dimensions are checked per section here, so that a mismatch names its own key (the
    # same checks in MPCProblem would be reported under [horizon]).
    if cost.n_x != n:
        raise ScenarioError(f"cost.Q: is {cost.n_x}x{cost.n_x}, the system has {n} states")
    if cost.n_u != m:
        raise ScenarioError(f"cost.R: is {cost.n_u}x{cost.n_u}, the system has {m} inputs")

    box = None
    if "inputs" in data:
        ind = data["inputs"]
        lo = _array(ind["lower"], "inputs.lower") if "lower" in ind else None
        hi = _array(ind["upper"], "inputs.upper") if "upper" in ind else None
        # an omitted side is unbounded, with the length of the given side (or m)
        size = len(lo) if lo is not None else len(hi) if hi is not None else m
        lo = [-np.inf] * size if lo is None else lo
        hi = [np.inf] * size if hi is None else hi
        box = _named("inputs", lambda: InputBox(lo, hi))
        if box.n_u != m:
            key = "inputs.lower" if "lower" in ind else "inputs.upper"
            raise ScenarioError(f"{key}: has length {box.n_u}, the system has {m} inputs")
    ipolys = tuple(
        _named(
            f"input_polytopes[{i}]",
            lambda t=t, i=i: InputPolytope(
                _array(_req(t, "G", f"input_polytopes[{i}]"), f"input_polytopes[{i}].G"),
                _array(_req(t, "g", f"input_polytopes[{i}]"), f"input_polytopes[{i}].g"),
                name=_label(t.get("name", f"input_polytope{i + 1}"), f"input_polytopes[{i}].name"),
            ),
        )
        for i, t in enumerate(data.get("input_polytopes", []))
    )
    spolys = tuple(
        _named(
            f"state_constraints[{i}]",
            lambda t=t, i=i: StatePolytope(
                _array(_req(t, "H", f"state_constraints[{i}]"), f"state_constraints[{i}].H"),
                _array(_req(t, "h", f"state_constraints[{i}]"), f"state_constraints[{i}].h"),
                horizon=_int_or_none(t.get("horizon"), f"state_constraints[{i}].horizon"),
                name=_label(t.get("name", f"state{i + 1}"), f"state_constraints[{i}].name"),
            ),
        )
        for i, t in enumerate(data.get("state_constraints", []))
    )
    bars = tuple(
        _named(
            f"barriers[{i}]",
            lambda t=t, i=i: AffineCBF(
                _array(_req(t, "c", f"barriers[{i}]"), f"barriers[{i}].c"),
                _number(_req(t, "d", f"barriers[{i}]"), f"barriers[{i}].d"),
                _number(_req(t, "gamma", f"barriers[{i}]"), f"barriers[{i}].gamma"),
                horizon=_int_or_none(t.get("horizon"), f"barriers[{i}].horizon"),
                name=_label(t.get("name", f"h{i + 1}"), f"barriers[{i}].name"),
            ),
        )
        for i, t in enumerate(data.get("barriers", []))
    )
    groups = [
        (f"input_polytopes[{i}]", Constraints(input_polytopes=(g,))) for i, g in enumerate(ipolys)
    ]
    groups += [
        (f"state_constraints[{i}]", Constraints(state_polytopes=(g,))) for i, g in enumerate(spolys)
    ]
    groups += [(f"barriers[{i}]", Constraints(barriers=(g,))) for i, g in enumerate(bars)]
    for where, one in groups:
        _named(where, lambda one=one: one.check_dimensions(n, m))
    constraints = Constraints(box, ipolys, spolys, bars)

    hor = data["horizon"]
    if "N" not in hor:
        raise ScenarioError("horizon.N: missing")
    N = _int_or_none(hor["N"], "horizon.N")
    M = _int_or_none(hor.get("M"), "horizon.M")
    problem = _named("horizon", lambda: MPCProblem(system, cost, constraints, N, M))

    simd = data.get("simulation", {})
    x0 = None
    if "x0" in simd:
        x0 = _named(
            "simulation", lambda: system.check_state(_array(simd["x0"], "simulation.x0"), "x0")
        )
    max_steps = _int_or_none(simd.get("max_steps", 200), "simulation.max_steps")
    if max_steps < 1:
        raise ScenarioError(f"simulation.max_steps: must be >= 1, got {max_steps}")
    tol = _number(simd.get("tol", DEFAULT_TOL), "simulation.tol")
    if tol <= 0:
        raise ScenarioError(f"simulation.tol: must be positive, got {tol}")
    policy = str(
        _typed(simd.get("on_infeasible", "raise"), "simulation.on_infeasible", (str,), "a string")
    )
    if policy not in {p.value for p in InfeasiblePolicy}:
        raise ScenarioError(
            f"simulation.on_infeasible: unknown policy {policy!r} (raise, stop or shifted)"
        )

    seed = _int_or_none(simd.get("seed"), "simulation.seed")
    if seed is not None and seed < 0:
        raise ScenarioError(f"simulation.seed: must be >= 0, got {seed}")
    uncertain = parse_uncertainty(data, system)

    solvd = data.get("solver", {})
    solver = str(_typed(solvd.get("name", DEFAULT_SOLVER), "solver.name", (str,), "a string"))
    if solver not in SOLVERS:
        raise ScenarioError(
            f"solver.name: unknown solver {solver!r} (choose from {', '.join(sorted(SOLVERS))})"
        )
    options = dict(_typed(solvd.get("options", {}), "solver.options", (dict,), "a table"))
    allowed = SOLVERS[solver].option_names
    bad = sorted(set(options) - allowed)
    if bad:
        raise ScenarioError(f"solver.options.{bad[0]}: unknown option for solver '{solver}'")
    try:
        options = SOLVERS[solver].check_options(options, "solver.options")
    except ConfigurationError as exc:
        raise ScenarioError(str(exc)) from None

    return Scenario(
        name,
        description,
        problem,
        x0,
        max_steps,
        tol,
        policy,
        solver,
        options,
        state_names,
        input_names,
        source,
        state_units,
        input_units,
        uncertain.plant,
        uncertain.disturbance,
        uncertain.measurement_noise,
        seed,
    )


def _req(table: dict, key: str, where: str) -> Any:
    if key not in table:
        raise ScenarioError(f"{where}.{key}: missing")
    return table[key]


def _int_or_none(value: Any, key: str) -> int | None:
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, int):
        raise ScenarioError(f"{key}: expected an integer, got {value!r}")
    return int(value)


def _names(value: Any, size: int, key: str, prefix: str | None) -> tuple[str, ...]:
    """Names (default ``prefix1 ..``) or, with ``prefix=None``, units (default: none)."""
    if value is None:
        return () if prefix is None else tuple(f"{prefix}{i + 1}" for i in range(size))
    _typed(value, key, (list,), "an array of strings")
    if len(value) != size or not all(isinstance(v, str) for v in value):
        raise ScenarioError(f"{key}: expected {size} strings")
    return tuple(value)

"""TOML scenario files (schema version 2; version 1 still read): every key validated.

Errors name the key.  Version 2 adds outputs, references, output and rate weights,
``P = "dare"``, input-rate boxes, output and terminal polytopes, soft groups,
``simulation.u_prev`` (issue 11, sections 1-3, 5, 6), and ``[plant]``, ``[disturbance]``,
``[measurement_noise]`` and ``simulation.seed`` (section 4) (:data:`V2_KEYS`); a file that
says ``version = 1`` may not use them.  A file without ``version`` is read as the latest
version (version 2 contains version 1).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from chmpc._validation import as_vector, did_you_mean
from chmpc.errors import ConfigurationError, ScenarioError
from chmpc.linear.backends.registry import DEFAULT_SOLVER, SOLVERS
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.model.cbf_forms import HigherOrderCBF, RelaxedCBF, check_barrier_forms
from chmpc.model.constraints import AffineCBF, Constraints, InputBox, InputPolytope, StatePolytope
from chmpc.model.cost import QuadraticCost
from chmpc.model.disturbance import AdditiveNoise
from chmpc.model.outputs import OutputModel, OutputPolytope
from chmpc.model.problem import MPCProblem, chmpc_horizon
from chmpc.model.rates import InputRateBox
from chmpc.model.reference import Reference, ReferenceTrajectory
from chmpc.model.soft import as_soft
from chmpc.model.systems import LinearSystem
from chmpc.model.terminal import TerminalPolytope
from chmpc.scenarios.runner import ScenarioRunner
from chmpc.scenarios.tables import _array, _named, _number, _typed, linear_system
from chmpc.scenarios.uncertainty import UNCERTAINTY_SECTIONS, parse_uncertainty
from chmpc.simulation.closed_loop import DEFAULT_TOL, InfeasiblePolicy

__all__ = ["SCHEMA_VERSION", "SCHEMA_VERSIONS", "V2_KEYS", "Scenario", "scenario_from_dict"]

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


# -- schema version 2, issue 11 (MPC features): new tables and new keys of version-1 tables --
_V2_TOP = {
    "outputs",
    "reference",
    "input_rates",
    "output_constraints",
    "terminal_constraints",
    *UNCERTAINTY_SECTIONS,  # section 4: [plant], [disturbance], [measurement_noise]
}
_V2_SECTIONS: dict[str, set[str]] = {
    "outputs": {"C", "D", "names", "units"},
    "reference": {"target", "trajectory", "kind", "on_unreachable"},
    "input_rates": {"lower", "upper"},
    "output_constraints": {"name", "H", "h", "horizon", "soft"},
    "terminal_constraints": {"name", "H", "h"},
}
_V2_KEYS_OF: dict[str, set[str]] = {
    "cost": {"Qy", "Rdu"},
    "state_constraints": {"soft"},
    "barriers": {"soft", "form", "gammas", "penalty", "omega", "penalty_form"},
    "simulation": {"u_prev", "seed"},
    "horizon": {"convention"},
}
#: Every key that version 2 added (``table.key`` or a table's name).
V2_KEYS = frozenset(_V2_TOP | {f"{t}.{k}" for t, ks in _V2_KEYS_OF.items() for k in ks})
_TOP |= _V2_TOP
_SECTIONS.update(_V2_SECTIONS)
for _t, _ks in _V2_KEYS_OF.items():
    _SECTIONS[_t] = _SECTIONS[_t] | _ks
_ARRAYS_OF_TABLES = (
    "input_polytopes",
    "state_constraints",
    "barriers",
    "output_constraints",
    "terminal_constraints",
)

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
        The QP backend named by ``[solver] name`` (the default solver's name otherwise).
    solver_options : dict
    solver_named : bool
        Whether the file names a solver.  If it does not, :meth:`controller` lets chmpc choose
        (DAQP on the condensed QP, or OSQP on the sparse QP for a long horizon, see
        :mod:`chmpc.linear.sizes`).
    state_names, input_names : tuple of str
    source : str
        File path or ``"builtin:NAME"``.
    state_units, input_units : tuple of str
        Units of the states and inputs for axis labels (``"m"``, ``"m/s"``; empty: none given).
    u_prev : ndarray or None
        ``u(-1)`` of the simulation's first step (input rates; ``None``: the controller's
        default, the target input).
    version : int
        The schema version the file was read as.
    plant : LinearSystem or None
        The true dynamics of the closed loop (``[plant]``; ``None``: the model).
    disturbance, measurement_noise : AdditiveNoise or None
        ``[disturbance]`` and ``[measurement_noise]`` (see :mod:`chmpc.model.disturbance`).
    seed : int or None
        ``simulation.seed``: the seed of the closed loop's random draws.
    convention : str
        ``[horizon] convention``: ``"chmpc"`` (default) or ``"paper"``, how the file's ``M``
        and the ``M`` given to :meth:`controller` and :meth:`simulate` are read.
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
    u_prev: np.ndarray | None = None
    version: int = SCHEMA_VERSION
    plant: LinearSystem | None = None
    disturbance: AdditiveNoise | None = None
    measurement_noise: AdditiveNoise | None = None
    seed: int | None = None
    solver_named: bool = True
    convention: str = "chmpc"

    @property
    def output_names(self) -> tuple[str, ...]:
        """The output names (empty without an output model)."""
        o = self.problem.outputs
        return () if o is None else tuple(o.names)

    @property
    def output_units(self) -> tuple[str, ...]:
        """The output units (empty where none are given)."""
        o = self.problem.outputs
        return () if o is None else tuple(o.units)

    @property
    def system(self) -> LinearSystem:
        """The scenario's system."""
        return self.problem.system

    def make_problem(self, N: int | None = None, M: int | None = None) -> MPCProblem:
        """The scenario's problem with optional other horizons (``M`` defaults to the file's, capped at ``N``).

        ``M`` is read in the scenario's :attr:`convention`: under ``"paper"`` it is the
        paper's ``N - Ñ`` and the problem gets chmpc's ``min(M + 1, N)``
        (:func:`chmpc.model.problem.chmpc_horizon`).
        """
        if M is not None and self.convention != "chmpc":
            M = chmpc_horizon(self.problem.N if N is None else N, M, self.convention)
        return self.problem.with_horizons(N, M)

    def paper_M(self, M_chmpc: int | None) -> int | None:
        """The paper's ``N - Ñ`` of chmpc's ``M`` under the ``"paper"`` convention (else ``M``)."""
        if self.convention != "paper" or M_chmpc is None:
            return M_chmpc
        return M_chmpc - 1

    def controller(
        self,
        N: int | None = None,
        M: int | None = None,
        solver: str | None = None,
        solver_options: dict | None = None,
    ) -> ConstraintHorizonMPC:
        """Build the constraint-horizon MPC of this scenario.

        ``solver=None`` takes the file's solver; where the file names none, chmpc chooses by
        the horizon's size (:func:`chmpc.linear.sizes.choose_solver`, the controller's
        ``solver_note`` says when it switched).
        """
        opts = (
            self.solver_options
            if solver is None and solver_options is None
            else (solver_options or {})
        )
        return ConstraintHorizonMPC.from_problem(
            self.make_problem(N, M), self.qp_solver(solver), opts, self.u_prev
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
        raise ScenarioError(
            f"{key}: unknown key{did_you_mean(unknown[0], sorted(allowed))}"
            f" (allowed here: {', '.join(sorted(allowed))})"
        )
    return table


def _label(value: Any, key: str) -> str:
    """A name used in labels, results and file names: a non-empty string."""
    _typed(value, key, (str,), "a string")
    if not value.strip():
        raise ScenarioError(f"{key}: expected a non-empty string")
    return value


def _build(data: dict[str, Any], source: str) -> Scenario:
    version = _check_tables(data)
    name = _label(data.get("name", Path(source).stem), "name")
    description = str(_typed(data.get("description", ""), "description", (str,), "a string"))
    system, state_names, input_names, state_units, input_units = _system(data["system"])
    n, m = system.n_x, system.n_u
    cost = _cost(data["cost"], n, m)
    constraints, outputs, bars = _constraints(data, n, m)

    hor = data["horizon"]
    if "N" not in hor:
        raise ScenarioError("horizon.N: missing")
    N = _int_or_none(hor["N"], "horizon.N")
    M = _int_or_none(hor.get("M"), "horizon.M")
    convention = _typed(hor.get("convention", "chmpc"), "horizon.convention", (str,), "a string")
    M = _named("horizon", lambda: chmpc_horizon(N, M, convention, constraints.state_groups))
    reference = _reference(data)
    for i, g in enumerate(bars):  # a higher-order barrier's relative degree, on (A, B)
        _named(
            f"barriers[{i}]",
            lambda g=g: check_barrier_forms(Constraints(barriers=(g,)), system.A, system.B),
        )
    problem = _problem(system, cost, constraints, N, M, outputs, reference)

    simd = data.get("simulation", {})
    x0, u_prev, max_steps, tol, policy = _simulation(simd, system)
    seed = _int_or_none(simd.get("seed"), "simulation.seed")
    if seed is not None and seed < 0:
        raise ScenarioError(f"simulation.seed: must be >= 0, got {seed}")
    uncertain = parse_uncertainty(data, system)
    solvd = data.get("solver", {})
    solver, options = _solver(solvd)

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
        u_prev,
        version,
        uncertain.plant,
        uncertain.disturbance,
        uncertain.measurement_noise,
        seed,
        solver_named="name" in solvd,
        convention=convention,
    )


def _check_tables(data: dict[str, Any]) -> int:
    """Every table and key known, the required ones present; the schema version."""
    _check_keys(data, _TOP, "")
    version = _version(data)
    for req in _REQUIRED:
        if req not in data:
            raise ScenarioError(f"{req}: missing required table [{req}]")
    for sec, allowed in _SECTIONS.items():
        if sec not in data:
            continue
        if sec in _ARRAYS_OF_TABLES:
            _typed(data[sec], sec, (list,), f"an array of tables [[{sec}]]")
            if not data[sec]:  # arrays are never empty (docs/scenarios.md)
                raise ScenarioError(f"{sec}: an empty array; leave the key out for none")
            for i, item in enumerate(data[sec]):
                _check_keys(item, allowed, f"{sec}[{i}]")
        else:
            _check_keys(data[sec], allowed, sec)
    if version == 1:
        _only_v1(data)
    return version


def _system(sysd: dict[str, Any]):
    """The ``[system]`` table: the system with its names, and the state and input units."""
    system = linear_system(sysd, "system")
    n, m = system.n_x, system.n_u
    state_names = _names(sysd.get("state_names"), n, "system.state_names", "x")
    input_names = _names(sysd.get("input_names"), m, "system.input_names", "u")
    state_units = _names(sysd.get("state_units"), n, "system.state_units", None)
    input_units = _names(sysd.get("input_units"), m, "system.input_units", None)
    system = replace(system, state_names=state_names, input_names=input_names)
    return system, state_names, input_names, state_units, input_units


def _cost(costd: dict[str, Any], n: int, m: int) -> QuadraticCost:
    """The ``[cost]`` table, its dimensions checked against the system's."""
    for k in ("Q", "R"):
        if k not in costd:
            raise ScenarioError(f"cost.{k}: missing")
    cost = _named(
        "cost",
        lambda: QuadraticCost(
            _array(costd["Q"], "cost.Q"),
            _array(costd["R"], "cost.R"),
            _terminal_weight(costd),
            _array(costd["Qy"], "cost.Qy") if "Qy" in costd else None,
            _array(costd["Rdu"], "cost.Rdu") if "Rdu" in costd else None,
        ),
    )
    # Dimensions are checked per section here, so that a mismatch names its own key (the
    # same checks in MPCProblem would be reported under [horizon]).
    if cost.n_x != n:
        raise ScenarioError(f"cost.Q: is {cost.n_x}x{cost.n_x}, the system has {n} states")
    if cost.n_u != m:
        raise ScenarioError(f"cost.R: is {cost.n_u}x{cost.n_u}, the system has {m} inputs")
    return cost


def _constraints(data: dict[str, Any], n: int, m: int):
    """Every constraint table: the constraints, the outputs, and the barriers."""
    box = _bounds(data, "inputs", InputBox, m)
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
                soft=_soft(t, f"state_constraints[{i}]"),
            ),
        )
        for i, t in enumerate(data.get("state_constraints", []))
    )
    bars = tuple(
        _named(f"barriers[{i}]", lambda t=t, i=i: _barrier(t, f"barriers[{i}]", i))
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
    outputs = _outputs(data, n, m)
    v2 = _v2_constraints(data, n, m, outputs)
    # (two soft groups of one name: an error that names the group)
    constraints = _named("", lambda: Constraints(box, ipolys, spolys, bars, **v2))
    return constraints, outputs, bars


def _simulation(simd: dict[str, Any], system):
    """The ``[simulation]`` table: ``x0``, ``u_prev``, ``max_steps``, ``tol`` and the policy."""
    m = system.n_u
    x0 = None
    if "x0" in simd:
        x0 = _named(
            "simulation", lambda: system.check_state(_array(simd["x0"], "simulation.x0"), "x0")
        )
    u_prev = None
    if "u_prev" in simd:
        u_prev = _named(
            "simulation",
            lambda: as_vector("u_prev", _array(simd["u_prev"], "simulation.u_prev"), m),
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
    return x0, u_prev, max_steps, tol, policy


def _solver(solvd: dict[str, Any]) -> tuple[str, dict]:
    """The ``[solver]`` table: the solver's name and its checked options."""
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
    return solver, options


# ------------------------------------------------------------------------------------------
# schema version 2 (issue 11: outputs, references, rates, soft and terminal constraints)
# ------------------------------------------------------------------------------------------


def _version(data: dict) -> int:
    version = data.get("version", SCHEMA_VERSION)
    if isinstance(version, bool) or not isinstance(version, int):  # True == 1 == 1.0
        raise ScenarioError(
            f"version: expected the integer 1 or {SCHEMA_VERSION}, got {type(version).__name__}"
            f" {version!r}"
        )
    if version not in SCHEMA_VERSIONS:
        raise ScenarioError(
            f"version: unsupported schema version {version!r} (this chmpc reads"
            f" {', '.join(map(str, SCHEMA_VERSIONS))})"
        )
    return version


def _only_v1(data: dict) -> None:
    """A file that says ``version = 1`` uses no key of version 2."""
    for key in sorted(_V2_TOP):
        if key in data:
            raise ScenarioError(f"{key}: needs version = 2 (this file says version = 1)")
    for table, keys in sorted(_V2_KEYS_OF.items()):
        items = data.get(table)
        if items is None:
            continue
        rows = items if isinstance(items, list) else [items]
        for i, item in enumerate(rows):
            for k in sorted(keys & set(item)):
                where = f"{table}[{i}].{k}" if isinstance(items, list) else f"{table}.{k}"
                raise ScenarioError(f"{where}: needs version = 2 (this file says version = 1)")


def _terminal_weight(costd: dict):
    if "P" not in costd:
        return None
    P = costd["P"]
    if isinstance(P, str):
        if P != "dare":
            raise ScenarioError(f"cost.P: expected a matrix, a diagonal or 'dare', got {P!r}")
        return P
    return _array(P, "cost.P")


#: ``form`` of a ``[[barriers]]`` table (version 2, ``docs/cbf_forms.md``).
BARRIER_FORMS = ("dcbf", "relaxed", "higher_order")


def _barrier(t: dict, where: str, i: int) -> AffineCBF:
    """One ``[[barriers]]`` table: an AffineCBF, a RelaxedCBF or a HigherOrderCBF (``form``)."""
    form = _typed(t.get("form", "dcbf"), f"{where}.form", (str,), "a string")
    if form not in BARRIER_FORMS:
        raise ScenarioError(
            f"{where}.form: expected one of {', '.join(BARRIER_FORMS)}, got {form!r}"
        )
    own = {"relaxed": ("penalty", "omega", "penalty_form"), "higher_order": ("gammas",)}
    for other, keys in own.items():
        bad = [k for k in keys if k in t and other != form]
        if bad:
            raise ScenarioError(f"{where}.{bad[0]}: only for form = '{other}'")
    common = dict(
        horizon=_int_or_none(t.get("horizon"), f"{where}.horizon"),
        name=_label(t.get("name", f"h{i + 1}"), f"{where}.name"),
    )
    c = _array(_req(t, "c", where), f"{where}.c")
    d = _number(_req(t, "d", where), f"{where}.d")
    if form == "higher_order":
        if "gamma" in t:
            raise ScenarioError(f"{where}.gamma: a higher-order barrier takes gammas = [...]")
        gammas = _array(_req(t, "gammas", where), f"{where}.gammas")
        soft = _soft(t, where)
        return HigherOrderCBF(c, d, gammas=tuple(gammas), soft=soft, **common)
    gamma = _number(_req(t, "gamma", where), f"{where}.gamma")
    if form == "relaxed":
        opts = {
            k: _typed(t[k], f"{where}.{k}", (str,), "a string")
            for k in ("omega", "penalty_form")
            if k in t
        }
        if "penalty" in t:
            opts["penalty"] = _number(t["penalty"], f"{where}.penalty")
        return RelaxedCBF(c, d, gamma, soft=_soft(t, where), **common, **opts)
    return AffineCBF(c, d, gamma, soft=_soft(t, where), **common)


def _soft(table: dict, where: str):
    if "soft" not in table:
        return None
    soft = _typed(table["soft"], f"{where}.soft", (dict,), "a table {l1 = .., l2 = ..}")
    for k, v in soft.items():
        if k in ("l1", "l2"):
            _number(v, f"{where}.soft.{k}")
    return _named(f"{where}.soft", lambda: as_soft(soft, f"{where}.soft"))


def _outputs(data: dict, n: int, m: int) -> OutputModel | None:
    if "outputs" not in data:
        return None
    od = data["outputs"]
    if "C" not in od:
        raise ScenarioError("outputs.C: missing")
    C = _array(od["C"], "outputs.C")
    D = _array(od["D"], "outputs.D") if "D" in od else None
    p = len(C)
    names = _names(od.get("names"), p, "outputs.names", "y")
    units = _names(od.get("units"), p, "outputs.units", None)
    out = _named("outputs", lambda: OutputModel(C, D, names, units))
    _named("outputs", lambda: out.check_dimensions(n, m))
    return out


def _v2_constraints(data: dict, n: int, m: int, outputs) -> dict[str, Any]:
    """The version-2 constraint groups as keyword arguments of :class:`Constraints`."""
    out: dict[str, Any] = {}
    if "input_rates" in data:
        out["input_rates"] = _bounds(data, "input_rates", InputRateBox, m)
    opolys = []
    for i, t in enumerate(data.get("output_constraints", [])):
        where = f"output_constraints[{i}]"
        g = _named(
            where,
            lambda t=t, where=where, i=i: OutputPolytope(
                _array(_req(t, "H", where), f"{where}.H"),
                _array(_req(t, "h", where), f"{where}.h"),
                horizon=_int_or_none(t.get("horizon"), f"{where}.horizon"),
                name=_label(t.get("name", f"output{i + 1}"), f"{where}.name"),
                soft=_soft(t, where),
            ),
        )
        if outputs is None:
            raise ScenarioError(f"{where}: an output constraint needs an [outputs] table")
        if g.n_y != outputs.n_y:
            raise ScenarioError(
                f"{where}.H: has {g.n_y} columns, [outputs] has {outputs.n_y} outputs"
            )
        opolys.append(g)
    out["output_polytopes"] = tuple(opolys)
    terms = []
    for i, t in enumerate(data.get("terminal_constraints", [])):
        where = f"terminal_constraints[{i}]"
        g = _named(
            where,
            lambda t=t, where=where, i=i: TerminalPolytope(
                _array(_req(t, "H", where), f"{where}.H"),
                _array(_req(t, "h", where), f"{where}.h"),
                name=_label(t.get("name", f"terminal{i + 1}"), f"{where}.name"),
            ),
        )
        if g.n_x != n:
            raise ScenarioError(f"{where}.H: has {g.n_x} columns, the system has {n} states")
        terms.append(g)
    out["terminal_polytopes"] = tuple(terms)
    return out


def _reference(data: dict):
    if "reference" not in data:
        return None
    rd = data["reference"]
    has_t, has_r = "target" in rd, "trajectory" in rd
    if has_t == has_r:
        raise ScenarioError(
            "reference: give either target (a set-point) or trajectory (rows r(0), r(1), ..),"
            " not both"
            if has_t
            else "reference.target: missing (or give reference.trajectory)"
        )
    kind = rd.get("kind")
    if kind is not None:
        _typed(kind, "reference.kind", (str,), "a string")
    if has_t:
        policy = _typed(
            rd.get("on_unreachable", "error"), "reference.on_unreachable", (str,), "a string"
        )
        target = _array(rd["target"], "reference.target")
        return _named("reference", lambda: Reference(target, kind, policy))
    if "on_unreachable" in rd:
        raise ScenarioError(
            "reference.on_unreachable: applies to a set-point (target), not to a trajectory"
        )
    rows = _array(rd["trajectory"], "reference.trajectory")
    return _named("reference", lambda: ReferenceTrajectory(rows, kind))


def _problem(system, cost, constraints, N, M, outputs, reference) -> MPCProblem:
    """The problem; an error names its scenario key (``cost.P``, ``reference.target``, ..)."""
    try:
        return MPCProblem(system, cost, constraints, N, M, outputs=outputs, reference=reference)
    except ScenarioError:
        raise
    except ConfigurationError as exc:
        msg = str(exc)
        head = msg.split(":", 1)[0]
        if head.startswith(("reference.", "outputs.", "cost.")):
            raise ScenarioError(msg) from None
        if head in ("Qy", "Rdu", "R", "P", "Q"):
            raise ScenarioError(f"cost.{msg}") from None
        raise ScenarioError(msg if msg.startswith("horizon") else f"horizon.{msg}") from None


def _bounds(data: dict, table: str, kind, m: int):
    """``[inputs]`` or ``[input_rates]``: ``lower``/``upper``, an omitted side unbounded."""
    if table not in data:
        return None
    t = data[table]
    lo = _array(t["lower"], f"{table}.lower") if "lower" in t else None
    hi = _array(t["upper"], f"{table}.upper") if "upper" in t else None
    # an omitted side is unbounded, with the length of the given side (or m)
    size = len(lo) if lo is not None else len(hi) if hi is not None else m
    lo = [-np.inf] * size if lo is None else lo
    hi = [np.inf] * size if hi is None else hi
    box = _named(table, lambda: kind(lo, hi))
    if box.n_u != m:
        key = f"{table}.lower" if "lower" in t else f"{table}.upper"
        raise ScenarioError(f"{key}: has length {box.n_u}, the system has {m} inputs")
    return box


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

"""Python scenario files: a ``scenario()`` function that returns a :class:`PythonScenario`."""

from __future__ import annotations

import hashlib
import importlib.util
import sys
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from chmpc._validation import as_int, as_scalar, did_you_mean
from chmpc.errors import ConfigurationError, ScenarioError
from chmpc.linear.backends.registry import DEFAULT_SOLVER
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.model.disturbance import as_noise
from chmpc.model.problem import MPCProblem
from chmpc.nonlinear.controller import NonlinearMPC
from chmpc.nonlinear.problem import NonlinearProblem
from chmpc.scenarios.runner import ScenarioRunner
from chmpc.scenarios.toml_scenario import Scenario
from chmpc.simulation.closed_loop import DEFAULT_TOL, InfeasiblePolicy
from chmpc.simulation.uncertain import as_plant

__all__ = ["PythonScenario", "load_python_scenario"]


@dataclass(frozen=True, eq=False)
class PythonScenario(ScenarioRunner):
    """A scenario defined in Python: a (non)linear problem and a simulation set-up.

    Parameters
    ----------
    name : str
    problem : NonlinearProblem or MPCProblem
        System, cost, constraints and the default horizons ``N``, ``M``.  A
        ``NonlinearProblem`` is controlled by :class:`~chmpc.nonlinear.NonlinearMPC`, an
        ``MPCProblem`` by :class:`~chmpc.linear.controller.ConstraintHorizonMPC`.
    x0 : array_like, optional
        Initial state of the simulation.
    description : str
    max_steps : int
        Step limit of the closed loop.
    tol : float
        Convergence tolerance on the stage cost.
    on_infeasible : {"raise", "stop", "shifted"}
        Policy of the closed loop for a failed solve.
    solver : str, optional
        ``"ipopt"`` for a ``NonlinearProblem`` (default), a QP backend for an ``MPCProblem``
        (default: chmpc chooses, DAQP or, for a long horizon, OSQP on the sparse QP; the
        attribute then reads ``"daqp"`` and :attr:`solver_named` is false).
    solver_options : dict
        Solver settings (see :class:`~chmpc.nonlinear.NonlinearMPC`).
    state_names, input_names : sequence of str, optional
        Defaults ``x1 ..``, ``u1 ..``.
    state_units, input_units : sequence of str, optional
        Units for axis labels (default: none).
    source : str
        The file it was loaded from (set by :func:`load_python_scenario`).
    extras : dict
        Anything else the file wants to carry (e.g. obstacle geometry for its figure).
    plant : LinearSystem, NonlinearSystem or callable ``f(x, u)``, optional
        The true dynamics of the closed loop (default: the problem's system).
    disturbance, measurement_noise : AdditiveNoise, array or callable, optional
        As in :func:`~chmpc.simulation.simulate` (see :mod:`chmpc.model.disturbance`).
    seed : int, optional
        The seed of the closed loop's random draws.

    Attributes
    ----------
    solver_named : bool
        Set from ``solver``: whether the file chose the solver (read only, not a parameter).
    """

    name: str
    problem: NonlinearProblem | MPCProblem
    x0: np.ndarray | None = None
    description: str = ""
    max_steps: int = 200
    tol: float = DEFAULT_TOL
    on_infeasible: str = "raise"
    solver: str | None = None
    solver_options: dict = field(default_factory=dict)
    state_names: tuple[str, ...] = ()
    input_names: tuple[str, ...] = ()
    source: str = ""
    extras: dict = field(default_factory=dict)
    state_units: tuple[str, ...] = ()
    input_units: tuple[str, ...] = ()
    plant: Any = None
    disturbance: Any = None
    measurement_noise: Any = None
    seed: int | None = None
    solver_named: bool = field(default=False, init=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigurationError(f"name: expected a non-empty string, got {self.name!r}")
        if not isinstance(self.description, str):
            raise ConfigurationError("description: expected a string")
        prob = self.problem
        if not isinstance(prob, (NonlinearProblem, MPCProblem)):
            raise ConfigurationError(
                f"problem: expected NonlinearProblem or MPCProblem, got {type(prob).__name__}"
            )
        n, m = prob.n_x, prob.n_u
        x0 = None if self.x0 is None else prob.system.check_state(self.x0, "x0")
        max_steps = as_int("max_steps", self.max_steps, 1)
        tol = as_scalar("tol", self.tol)
        if tol <= 0:
            raise ConfigurationError(f"tol: must be positive, got {tol}")
        try:
            policy = InfeasiblePolicy(self.on_infeasible).value
        except ValueError:
            raise ConfigurationError(
                f"on_infeasible: unknown policy {self.on_infeasible!r} (raise, stop or shifted)"
            ) from None
        nonlinear = isinstance(prob, NonlinearProblem)
        object.__setattr__(self, "solver_named", self.solver is not None)
        solver = self.solver or ("ipopt" if nonlinear else DEFAULT_SOLVER)
        if not isinstance(solver, str):
            raise ConfigurationError(f"solver: expected a string, got {solver!r}")
        if not isinstance(self.solver_options, dict):
            raise ConfigurationError("solver_options: expected a dict")
        sn = _names(self.state_names, n, "state_names", "x")
        un = _names(self.input_names, m, "input_names", "u")
        su = _units(self.state_units, n, "state_units")
        uu = _units(self.input_units, m, "input_units")
        object.__setattr__(self, "x0", x0)
        object.__setattr__(self, "max_steps", max_steps)
        object.__setattr__(self, "tol", tol)
        object.__setattr__(self, "on_infeasible", policy)
        object.__setattr__(self, "solver", solver)
        object.__setattr__(self, "solver_options", dict(self.solver_options))
        object.__setattr__(self, "state_names", sn)
        object.__setattr__(self, "input_names", un)
        object.__setattr__(self, "state_units", su)
        object.__setattr__(self, "input_units", uu)
        object.__setattr__(self, "extras", dict(self.extras or {}))
        as_plant(self.plant, prob.system)  # checked here; the loop uses the object as given
        for key in ("disturbance", "measurement_noise"):
            object.__setattr__(self, key, as_noise(getattr(self, key), n, key))
        if self.seed is not None:
            object.__setattr__(self, "seed", as_int("seed", self.seed, 0))

    @property
    def system(self):
        """The scenario's system."""
        return self.problem.system

    def make_problem(self, N: int | None = None, M: int | None = None):
        """The scenario's problem with optional other horizons (``M`` capped at ``N``)."""
        return self.problem.with_horizons(N, M)

    def controller(
        self,
        N: int | None = None,
        M: int | None = None,
        solver: str | None = None,
        solver_options: dict | None = None,
    ) -> NonlinearMPC | ConstraintHorizonMPC:
        """Build the controller of this scenario (NMPC for a nonlinear problem)."""
        opts = (
            self.solver_options
            if solver is None and solver_options is None
            else (solver_options or {})
        )
        prob = self.make_problem(N, M)
        if isinstance(prob, NonlinearProblem):
            return NonlinearMPC.from_problem(prob, solver or self.solver, opts)
        return ConstraintHorizonMPC.from_problem(prob, self.qp_solver(solver), opts)


def _names(value, size: int, key: str, prefix: str) -> tuple[str, ...]:
    if value is None or len(value) == 0:
        return tuple(f"{prefix}{i + 1}" for i in range(size))
    names = tuple(value)
    if len(names) != size or not all(isinstance(v, str) for v in names):
        raise ConfigurationError(f"{key}: expected {size} strings, got {value!r}")
    return names


def _units(value, size: int, key: str) -> tuple[str, ...]:
    if value is None or len(value) == 0:
        return ()
    return _names(value, size, key, "")


def load_python_scenario(path: str | Path) -> PythonScenario | Scenario:
    """Import a Python scenario file and return what its ``scenario()`` gives.

    Parameters
    ----------
    path : str or Path
        A ``.py`` file that defines ``scenario()``.  While it is imported, its folder is on
        ``sys.path`` (so it can import modules next to it).

    Returns
    -------
    PythonScenario or Scenario
        ``scenario()`` may return a :class:`PythonScenario`, a dict of its fields, or a core
        :class:`~chmpc.scenarios.Scenario`; ``source`` is set to the path when it is empty.

    Raises
    ------
    ScenarioError
        If the file is missing, fails to import, has no ``scenario()``, or ``scenario()``
        fails or returns something else (the message names the file).
    """
    p = Path(path)
    src = str(p)
    module = _import_file(p)
    out = _call_scenario(module, src)
    if isinstance(out, (PythonScenario, Scenario)):
        if not out.source:
            object.__setattr__(out, "source", src)
        return out
    raise ScenarioError(
        f"scenario: {src}: scenario() returned {type(out).__name__}; expected a PythonScenario,"
        " a dict of its fields, or a Scenario"
    )


def _import_file(p: Path):
    """Import the scenario file as a module of its own, its folder on ``sys.path`` meanwhile."""
    src = str(p)
    if p.suffix != ".py":
        raise ScenarioError(f"scenario: {src} is not a Python file (.py)")
    if p.is_dir():
        raise ScenarioError(f"scenario: {src} is a folder, expected a Python scenario file")
    if not p.is_file():
        raise ScenarioError(f"scenario: file not found: {src}")
    digest = hashlib.sha1(str(p.resolve()).encode()).hexdigest()[:10]
    modname = f"chmpc_pyscenario_{p.stem.replace('-', '_')}_{digest}"
    spec = importlib.util.spec_from_file_location(modname, p)
    if spec is None or spec.loader is None:  # pragma: no cover - defensive
        raise ScenarioError(f"scenario: cannot import {src}")
    module = importlib.util.module_from_spec(spec)
    folder = str(p.resolve().parent)
    sys.modules[modname] = module
    sys.path.insert(0, folder)
    try:
        spec.loader.exec_module(module)
    except ScenarioError:
        raise
    except SystemExit as exc:  # a scenario file must not end chmpc (it exited 0 silently)
        sys.modules.pop(modname, None)
        raise ScenarioError(
            f"scenario: importing {src} called sys.exit({exc.code!r}); a scenario file must"
            " define scenario() and not exit"
        ) from None
    except Exception as exc:
        sys.modules.pop(modname, None)
        raise ScenarioError(
            f"scenario: importing {src} failed ({type(exc).__name__}: {_oneline(exc)})"
            + _install_hint(exc)
        ) from exc
    finally:
        try:
            sys.path.remove(folder)
        except ValueError:  # pragma: no cover - the module removed it itself
            pass
    return module


def _call_scenario(module, src: str) -> Any:
    """What the module's ``scenario()`` returns (a dict made a :class:`PythonScenario`)."""
    make = getattr(module, "scenario", None)
    if not callable(make):
        raise ScenarioError(f"scenario: {src} defines no function scenario()")
    try:
        out: Any = make()
        if isinstance(out, dict):
            known = {f.name for f in fields(PythonScenario)}
            unknown = sorted(set(out) - known)
            if unknown:
                raise ConfigurationError(
                    f"{unknown[0]}: unknown key{did_you_mean(unknown[0], sorted(known))}"
                    f" (allowed: {', '.join(sorted(known))})"
                )
            out = PythonScenario(**out)
    except ScenarioError:
        raise
    except SystemExit as exc:
        raise ScenarioError(
            f"scenario: {src}: scenario() called sys.exit({exc.code!r}); it must return a scenario"
        ) from None
    except ConfigurationError as exc:
        raise ScenarioError(f"{src}: {_oneline(exc)}") from None
    except Exception as exc:
        raise ScenarioError(
            f"scenario: {src}: scenario() failed ({type(exc).__name__}: {_oneline(exc)})"
        ) from exc
    return out


_EXTRAS = {
    "casadi": "nonlinear",
    "pyqpmad": "qpmad",
    "dask": "dask",
    "distributed": "dask",
    "pandas": "parquet",
    "pyarrow": "parquet",
}
"""Modules a scenario file may import and the chmpc extra that installs each."""


def _install_hint(exc: BaseException) -> str:
    """``"; install it with pip install 'chmpc[nonlinear]'"`` for a missing optional module."""
    if not isinstance(exc, ModuleNotFoundError) or not exc.name:
        return ""
    top = exc.name.split(".")[0]
    return f"; install it with: pip install 'chmpc[{_EXTRAS[top]}]'" if top in _EXTRAS else ""


def _oneline(exc: BaseException) -> str:
    return " ".join(str(exc).split())

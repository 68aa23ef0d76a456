"""The worker side of a sweep: compute the points of one task (never touches the store)."""

from __future__ import annotations

import json
import math
import time
from typing import Any

import numpy as np

from chmpc.errors import ChmpcError
from chmpc.linear.controller import ConstraintHorizonMPC
from chmpc.studies.batch_points import batch_points
from chmpc.studies.records import PointResult, PointTiming, TaskRecord
from chmpc.studies.scenario_ref import _canonical
from chmpc.studies.store import append_trace, worker_id

__all__ = ["SweepController", "run_chunk"]

_TRACE_ENV = "CHMPC_SWEEP_TRACE"
_SCENARIO_CACHE: dict[str, Any] = {}
_UNCERTAINTY_CACHE: dict[tuple, Any] = {}  # (scenario digest, canonical doc) -> parsed


def _problem(sc, N: int, M: int, gamma: float | None):
    from dataclasses import replace

    prob = sc.problem.with_horizons(N, M)
    if gamma is not None:  # (replace keeps outputs, the reference and its target)
        from chmpc.baselines.mpc_variants import with_gamma

        prob = replace(prob, constraints=with_gamma(prob.constraints, gamma))
    return prob


class SweepController(ConstraintHorizonMPC):
    """The controller of a sweep task: kept by the worker process and reset before every use.

    Its tail controllers are kept on it by the certificates' evaluator and reset on every
    certificate (:meth:`chmpc.certificates.ValueFunctionEvaluator.tail`), so every certificate
    starts from cold solvers, exactly as with freshly built controllers, while the QPs are
    built once per task.  It adds no state to ``ConstraintHorizonMPC``, so its certificates
    share kept tails with every controller of equal content (:mod:`chmpc.certificates.kept`).
    """

    _tails_by_content = True


#: Controllers kept per worker process, across tasks: (scenario digest, controller key) ->
#: SweepController, at most this many (the oldest goes first).  Every use resets them (the
#: closed loop's controller, and each certificate its tail controllers), so a kept controller
#: gives the results of a fresh one, and its tail QPs are built once per process, not per task.
#: A sweep's points come setting by setting, so a few suffice; each can hold a condensed QP
#: and its tail controllers (hundreds of MB at N = 1000), hence no more.
MAX_KEPT_CONTROLLERS = 4
_CONTROLLER_CACHE: dict[str, dict[tuple, Any]] = {}


def _controllers_of(digest: str) -> dict[tuple, Any]:
    """The kept controllers of one scenario (the other scenarios' are dropped)."""
    if digest not in _CONTROLLER_CACHE:
        _CONTROLLER_CACHE.clear()
        _CONTROLLER_CACHE[digest] = {}
    return _CONTROLLER_CACHE[digest]


def _keep(controllers: dict, ckey: tuple, ctrl) -> None:
    while len(controllers) >= MAX_KEPT_CONTROLLERS:
        controllers.pop(next(iter(controllers)))
    controllers[ckey] = ctrl


def _scenario_from_payload(payload: dict):
    digest = payload["scenario_digest"]
    sc = _SCENARIO_CACHE.get(digest)
    if sc is None:
        from chmpc.scenarios.toml_scenario import scenario_from_dict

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
    controllers = _controllers_of(payload["scenario_digest"])
    build = 0.0
    results, timings = [], []
    trace = payload.get("trace")
    points = payload["points"]
    i = 0
    while i < len(points):
        key, idx, params = points[i]
        tp = time.perf_counter()
        ckey = _controller_key(params)
        ctrl = controllers.get(ckey)
        if ctrl is None:
            tb = time.perf_counter()
            ctrl = SweepController.from_problem(
                _problem(sc, params["N"], params["M"], params["gamma"]),
                params["solver"],
                params["solver_options"],
                getattr(sc, "u_prev", None),
            )
            _keep(controllers, ckey, ctrl)
            build += time.perf_counter() - tb
        run = _nominal_run(points, i, ckey, sc, payload["scenario_digest"])
        done = batch_points(ctrl, run, tp) if len(run) > 1 else None  # one simulate_many call
        if done is None:
            res, solve_s = _compute_point(ctrl, key, idx, params, sc, payload["scenario_digest"])
            done = [(res, PointTiming(key, time.perf_counter() - tp, solve_s))]
            run = run[:1]
        for res, timing in done:
            results.append(res)
            timings.append(timing)
            if trace:
                append_trace(trace, res.key)
        i += len(run)
    return TaskRecord(
        results, timings, worker_id(), time.perf_counter() - t0, build, started, time.time()
    )


def _controller_key(params: dict) -> tuple:
    """The points with one key share one controller in a task."""
    return (
        params["N"],
        params["M"],
        params["gamma"],
        params["solver"],
        _canonical(params["solver_options"]),
    )


def _nominal_run(points: list, i: int, ckey: tuple, sc, digest: str) -> list:
    """The points from ``i`` on that one :func:`batch_points` call can compute.

    Consecutive points of one controller that ask for the nominal closed loop alone (no
    certificate, no plant, disturbance or measurement noise); at least point ``i`` itself.
    """
    run = []
    for key, idx, params in points[i:]:
        if not (_controller_key(params) == ckey and _loop_only(params, sc, digest)):
            break
        run.append((key, idx, params))
    return run or [points[i]]


def _loop_only(params: dict, sc, digest: str) -> bool:
    if not params["closed_loop"] or params["certificate"] or params["state_certificate"]:
        return False
    try:
        unc = _loop_uncertainty(params, sc, digest)
    except ChmpcError:
        return False  # the point reports its error itself
    return not (set(unc) - {"seed"})


def _finite(v) -> float | None:
    if v is None:
        return None
    v = float(v)
    return None if math.isnan(v) else v


def _loop_uncertainty(params: dict, sc, digest: str) -> dict:
    """The point's plant, disturbance, measurement noise and seed (keywords of ``simulate``).

    The scenario's own tables (the worker's scenario), replaced by the spec's
    (``params["uncertainty"]``, parsed once per worker process).
    """
    from chmpc.errors import ConfigurationError
    from chmpc.scenarios.uncertainty import Uncertainty, parse_uncertainty

    doc = params.get("uncertainty")
    unc = Uncertainty(
        getattr(sc, "plant", None),
        getattr(sc, "disturbance", None),
        getattr(sc, "measurement_noise", None),
    )
    if doc:
        ck = _canonical(doc)
        own = _UNCERTAINTY_CACHE.get((digest, ck))
        if own is None:
            own = parse_uncertainty(doc, sc.problem.system, ConfigurationError)
            _UNCERTAINTY_CACHE[(digest, ck)] = own
        unc = own.over(unc)
    return unc.simulate_kwargs(params.get("seed"))


def _compute_point(
    ctrl, key: str, idx: int, params: dict, sc, digest: str
) -> tuple[PointResult, float]:
    from chmpc.certificates.analysis import analyze, analyze_states
    from chmpc.simulation.closed_loop import simulate

    x0 = np.array(params["x0"], dtype=float)
    base = {
        "key": key,
        "idx": idx,
        "N": params["N"],
        "M": params["M"],
        "gamma": params["gamma"],
        "x0": tuple(params["x0"]),
        "seed": params.get("seed"),
    }
    out: dict[str, Any] = {}
    solves = 0
    solve_s = 0.0
    try:
        VN0 = None
        if params["closed_loop"]:
            ctrl.reset()
            res = simulate(
                ctrl,
                x0,
                params["max_steps"],
                params["tol"],
                "stop",
                **_loop_uncertainty(params, sc, digest),
            )
            solves += res.T + (1 if res.failure is not None else 0)
            solve_s = float(res.solve_times.sum())
            VN0 = res.open_loop_value
            out.update(_loop_fields(res))
            if params["certificate"]:
                cert = analyze(ctrl, res, samples=params["certificate_samples"])
                solves += cert.solves
                out.update(_certificate_fields(cert))
        if params["state_certificate"]:
            if not params["closed_loop"]:
                ctrl.reset()
                sol = ctrl.solve(x0)
                solves += 1
                VN0 = sol.value if sol.ok else None
            cert = analyze_states(ctrl, x0[None, :])
            solves += cert.solves
            out.update(_state_certificate_fields(cert, VN0))
    except ChmpcError as exc:
        out = {"status": "error", "error": " ".join(str(exc).split())}
    return PointResult(**base, **out, solves=solves), solve_s


def _loop_fields(res) -> dict[str, Any]:
    """The closed loop's columns of a point."""
    return dict(
        status=res.status,
        converged=res.converged,
        T=res.T,
        J=_finite(res.J),
        V_N0=_finite(res.open_loop_value),
        min_barrier=_finite(res.min_barrier),
        max_state_violation=_finite(res.max_state_violation),
        safe=res.safe,
        failure_step=None if res.failure is None else int(res.failure["step"]),
        iterations=int(res.iterations.sum()),
    )


def _certificate_fields(cert) -> dict[str, Any]:
    """The closed loop's certificate columns (Theorem 1, the sharp form, a posteriori, bracket)."""
    out: dict[str, Any] = dict(
        cert_beta=_finite(cert.beta),
        cert_alpha=_finite(cert.alpha),
        cert_bound=_finite(cert.bound),
        cert_beta_trajectory=_finite(cert.beta_trajectory),
        cert_theorem_applies=cert.theorem_applies,
        cert_alpha_J_le_VN=cert.alpha_J_le_VN,
        cert_stability_M=cert.stability_constraint_horizon,
        cert_bound_reason=cert.bound_reason,
        cert_samples=cert.samples,
        cert_M_eff=cert.M_eff,
        cert_uncovered=cert.uncovered,
    )
    sharp = cert.per_inequality
    if sharp is not None:
        out.update(
            cert_sharp_alpha=_finite(sharp.alpha),
            cert_sharp_bound=_finite(sharp.bound),
            cert_sharp_M_eff=sharp.M_eff,
        )
    post, brk = cert.a_posteriori, cert.bracket
    if post is not None:
        out.update(post_alpha=_finite(post.alpha), post_bound=_finite(post.bound))
    if brk is not None:
        ratio = brk.ratio if brk.applies else None  # a bound only where it applies
        out.update(full_V=_finite(brk.V_full), full_ratio=_finite(ratio))
    return out


def _state_certificate_fields(cert, VN0) -> dict[str, Any]:
    """The columns of the certificate at the start alone (``analyze_states``)."""
    return dict(
        state_beta=_finite(cert.beta),
        state_beta_row=None if cert.beta_argmax is None else int(cert.beta_argmax[0]),
        state_VN=_finite(VN0),
        state_values_computed=bool(cert.hypotheses.get("values computed", False)),
        state_excluded=len(cert.excluded),
        state_uncovered=cert.uncovered,
        state_entries=_entries_json(cert.extras.get("entries")),
    )


def _entries_json(entries: dict | None) -> str | None:
    """The entries of one state as JSON (``null`` uncovered, ``"inf"`` failed)."""
    if entries is None:
        return None

    def enc(v: float):
        if v != v:
            return None
        return "inf" if v == float("inf") else float(v)

    return json.dumps(
        {kind: {str(n): enc(v[0]) for n, v in rows.items()} for kind, rows in entries.items()},
        sort_keys=True,
    )

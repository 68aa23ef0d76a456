"""The kept sets of tail controllers (issue 22, item 2): shared by content, never otherwise.

Ground truth: a tail controller is shared between two controllers only when every datum that
defines their problems is the same (the fingerprint of :mod:`chmpc.model.fingerprint`); a
certificate computed with kept tails equals, bit for bit, the one computed with the cache off
(every tail built anew), also after the kept tails were warmed on another closed loop; threads
never share a kept set; an evaluator never uses a tail another live evaluator holds.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import threading
from pathlib import Path

import numpy as np
import pytest
from helpers import random_constrained_problem
from hypothesis import given, settings
from hypothesis import strategies as st

from chmpc import ConstraintHorizonMPC
from chmpc.certificates.analysis import analyze
from chmpc.certificates.kept import (
    DEFAULT_BYTES,
    DEFAULT_SIZE,
    clear_tail_cache,
    estimated_bytes,
    kept_set,
    set_tail_cache,
    tail_cache_info,
)
from chmpc.certificates.value_functions import ValueFunctionEvaluator, kept_controllers
from chmpc.errors import ConfigurationError
from chmpc.model.fingerprint import content_key
from chmpc.scenarios.loader import load_scenario
from chmpc.simulation.closed_loop import simulate
from chmpc.studies.worker import SweepController

_spec = importlib.util.spec_from_file_location(
    "make_analyze_reference", Path(__file__).parent / "data" / "make_analyze_reference.py"
)
maker = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(maker)


@pytest.fixture(autouse=True)
def _fresh_cache():
    """Each test starts with an empty cache, on, at the default bound, and leaves it so."""
    set_tail_cache(True, DEFAULT_SIZE, DEFAULT_BYTES)
    clear_tail_cache()
    yield
    set_tail_cache(True, DEFAULT_SIZE, DEFAULT_BYTES)
    clear_tail_cache()


def _tail_of(problem, n, solver="daqp", options=None):
    """Tail ``n`` as a fresh controller of ``problem`` gets it (the evaluator then dropped)."""
    ev = ValueFunctionEvaluator(ConstraintHorizonMPC.from_problem(problem, solver, options))
    return ev.tail(n)


def _copy(problem):
    """The same content in new objects (every array copied)."""

    def walk(obj):
        if isinstance(obj, np.ndarray):
            return obj.copy()
        if isinstance(obj, tuple):
            return tuple(walk(v) for v in obj)
        if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
            kw = {f.name: walk(getattr(obj, f.name)) for f in dataclasses.fields(obj) if f.init}
            return type(obj)(**kw)
        return obj

    return walk(problem)


# (path to an array in the problem, whether to move a diagonal entry: symmetric weights)
ARRAYS = [
    (("system", "A"), False),
    (("system", "B"), False),
    (("cost", "Q"), True),
    (("cost", "R"), True),
    (("constraints", "inputs", "upper"), False),
    (("constraints", "inputs", "lower"), False),
    (("constraints", "state_polytopes", 0, "H"), False),
    (("constraints", "state_polytopes", 0, "h"), False),
    (("constraints", "barriers", 0, "c"), False),
]


def _perturbed(problem, path, diagonal, pick: int, up: bool):
    """``problem`` with one entry of the array at ``path`` moved by one ulp."""

    def rebuild(obj, rest):
        if not rest:
            a = np.array(obj, dtype=float)
            flat = np.arange(a.shape[0]) * (a.shape[0] + 1) if diagonal else np.arange(a.size)
            i = int(flat[pick % len(flat)])
            a.flat[i] = np.nextafter(a.flat[i], np.inf if up else -np.inf)
            return a
        head, *tail = rest
        if isinstance(head, int):
            items = list(obj)
            items[head] = rebuild(items[head], tail)
            return tuple(items)
        return dataclasses.replace(obj, **{head: rebuild(getattr(obj, head), tail)})

    return rebuild(problem, list(path))


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 30),
    which=st.integers(0, len(ARRAYS) - 1),
    pick=st.integers(0, 50),
    up=st.booleans(),
)
def test_one_entry_moved_by_one_ulp_is_another_tail(seed, which, pick, up):
    clear_tail_cache()
    prob, _ = random_constrained_problem(seed)
    path, diagonal = ARRAYS[which]
    other = _perturbed(prob, path, diagonal, pick, up)
    n = prob.N
    first = _tail_of(prob, n)
    assert _tail_of(_copy(prob), n) is first  # same content, other objects: shared
    moved = _tail_of(other, n)
    assert moved is not first
    assert content_key(other) != content_key(prob)
    assert moved.problem is other  # built from the perturbed problem itself
    assert tail_cache_info().entries == 2


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 30), field=st.sampled_from(["N", "M", "solver", "options", "d"]))
def test_any_other_datum_is_another_tail(seed, field):
    clear_tail_cache()
    prob, _ = random_constrained_problem(seed)
    first = _tail_of(prob, 1)
    solver, options, other = "daqp", None, prob
    if field == "N":
        other = dataclasses.replace(prob, N=prob.N + 1)
    elif field == "M":
        other = dataclasses.replace(prob, M=prob.M + 1 if prob.M < prob.N else prob.M - 1)
    elif field == "solver":
        solver = "qpmad"
    elif field == "options":
        options = {"primal_tol": 1e-7}
    else:  # a scalar of a barrier
        bar = prob.constraints.barriers[0]
        bars = (dataclasses.replace(bar, d=np.nextafter(bar.d, 1.0)),)
        other = dataclasses.replace(
            prob, constraints=dataclasses.replace(prob.constraints, barriers=bars)
        )
    assert _tail_of(other, 1, solver, options) is not first


def test_fingerprint_refuses_what_is_not_plain_data():
    assert content_key(np.zeros(3)) == content_key(np.zeros(3))
    assert content_key(np.zeros(3)) != content_key(np.zeros((3, 1)))  # shape
    assert content_key(np.zeros(3)) != content_key(np.zeros(3, dtype=np.float32))  # dtype
    assert content_key(1) != content_key(1.0)  # type
    assert content_key((1, 2)) != content_key([1, 2])
    assert content_key(0.0) != content_key(-0.0)

    class Sub(np.ndarray):
        pass

    assert content_key(np.eye(2)) != content_key(np.eye(2).view(Sub))  # an array subclass
    assert content_key(lambda x: x) is None
    assert content_key(np.array([object()])) is None
    assert content_key({"a": 1}) == content_key({"a": 1})
    assert content_key({1: 1}) is None


@pytest.fixture(scope="module")
def certificate_case():
    sc = load_scenario("paper-certificate")
    loop = simulate(sc.controller(20, 10), sc.x0, sc.max_steps, sc.tol)
    other = simulate(sc.controller(20, 10), 0.6 * sc.x0, sc.max_steps, sc.tol)
    return sc, loop, other


def _doc(cert) -> str:
    return json.dumps(maker.fingerprint(cert))  # floats by repr: equal strings, equal bits


@pytest.mark.parametrize("samples", ["proof", "predicted", "trajectory"])
def test_kept_tails_give_the_certificate_of_new_ones_bit_for_bit(certificate_case, samples):
    sc, loop, other = certificate_case
    set_tail_cache(False)
    off = _doc(analyze(sc.controller(20, 10), loop, samples=samples))
    set_tail_cache(True)
    analyze(sc.controller(20, 10), other, samples=samples)  # tails warmed on another loop
    hits = tail_cache_info().hits
    on = _doc(analyze(sc.controller(20, 10), loop, samples=samples))  # a fresh controller
    assert tail_cache_info().hits > hits
    assert on == off


def test_off_keeps_tails_on_the_controller(certificate_case):
    sc, loop, _ = certificate_case
    set_tail_cache(False)
    a, b = sc.controller(20, 10), sc.controller(20, 10)
    assert kept_controllers(a) is a.__dict__["_tail_cache"]
    assert kept_controllers(a) is not kept_controllers(b)
    assert tail_cache_info().entries == 0
    set_tail_cache(True)
    assert kept_controllers(a) is kept_controllers(b)


def test_a_subclass_keeps_its_own(certificate_case):
    sc, _, _ = certificate_case

    class Mine(ConstraintHorizonMPC):
        pass

    class Plain(ConstraintHorizonMPC):
        _tails_by_content = True  # no state of its own: it says so

    class Inherits(Plain):  # the claim is not inherited
        pass

    prob = sc.controller(20, 10).problem
    a, b = Mine.from_problem(prob, "daqp"), Mine.from_problem(prob, "daqp")
    assert kept_set(a) is not kept_set(b)
    c, d = Inherits.from_problem(prob, "daqp"), Inherits.from_problem(prob, "daqp")
    assert kept_set(c) is not kept_set(d)
    shared = kept_set(ConstraintHorizonMPC.from_problem(prob, "daqp"))
    assert kept_set(Plain.from_problem(prob, "daqp")) is shared
    assert kept_set(SweepController.from_problem(prob, "daqp")) is shared


def test_a_live_evaluator_keeps_its_tail(certificate_case):
    sc, loop, _ = certificate_case
    X = loop.states[: loop.T]
    set_tail_cache(False)  # the values of tails built anew
    ref = ValueFunctionEvaluator(sc.controller(20, 10))
    ref_first, ref_rest = (ref.evaluate_many(Y, (12,)).V for Y in (X[:5], X[5:]))
    set_tail_cache(True)
    ev1 = ValueFunctionEvaluator(sc.controller(20, 10))
    ev2 = ValueFunctionEvaluator(sc.controller(20, 10))
    t1 = ev1.tail(12)
    first = ev1.evaluate_many(X[:5], (12,)).V
    assert ev2.tail(12) is not t1  # ev1 holds the kept one: ev2 builds its own
    ev2.evaluate_many(X[::-1], (12,))  # solves of ev2 in between
    rest = ev1.evaluate_many(X[5:], (12,)).V  # ev1 goes on from its own warm start
    assert first.tobytes() == ref_first.tobytes()
    assert rest.tobytes() == ref_rest.tobytes()
    del ev1
    assert ValueFunctionEvaluator(sc.controller(20, 10)).tail(12) is t1  # free once ev1 is gone


def test_a_kept_tail_starts_cold(certificate_case):
    """Reused, a tail is reset: its first solve takes the iterations of a new solver's."""
    sc, loop, _ = certificate_case
    x = loop.states[0]
    for n in (12, 20):
        cold = ValueFunctionEvaluator(sc.controller(20, 10)).tail(n)
        first = cold.solve(x).iterations
        assert cold.solve(x).iterations < first  # warm from x itself: the test can tell
        again = ValueFunctionEvaluator(sc.controller(20, 10)).tail(n)
        assert again is cold
        assert again.solve(x).iterations == first


def test_threads_have_their_own_kept_sets(certificate_case):
    sc, loop, _ = certificate_case
    main = kept_controllers(sc.controller(20, 10))
    seen = {}

    def work(i):
        ctrl = sc.controller(20, 10)
        seen[i] = (kept_controllers(ctrl), _doc(analyze(ctrl, loop)))

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert seen[0][0] is not seen[1][0] and main is not seen[0][0]
    assert seen[0][1] == seen[1][1] == _doc(analyze(sc.controller(20, 10), loop))


def test_the_bound_drops_the_least_recently_used():
    set_tail_cache(size=2)
    probs = [random_constrained_problem(s)[0] for s in (1, 2, 3)]
    ctrls = [ConstraintHorizonMPC.from_problem(p, "daqp") for p in probs]
    kept = [kept_controllers(c) for c in ctrls[:2]]
    kept_controllers(ctrls[0])  # used again: the most recent
    kept_controllers(ctrls[2])
    assert tail_cache_info().entries == 2
    assert kept_controllers(ctrls[0]) is kept[0]
    assert kept_controllers(ctrls[1]) is not kept[1]  # dropped, a new one


def test_the_byte_bound_drops_the_least_recently_used():
    probs = [random_constrained_problem(s)[0] for s in (1, 2, 3)]
    tails = [_tail_of(p, p.N) for p in probs[:2]]
    info = tail_cache_info()
    assert info.entries == 2 and info.nbytes > 0  # the first set measured when the second came
    # looked up, the second set is the most recent
    one = estimated_bytes(kept_controllers(ConstraintHorizonMPC.from_problem(probs[1], "daqp")))
    qp = tails[1].qp
    assert one >= qp.H.nbytes + qp.G.nbytes  # at least the tail's Hessian and rows
    set_tail_cache(max_bytes=one)  # room for the second set, plus the newest
    _tail_of(probs[2], 1)
    assert tail_cache_info().entries == 2
    assert _tail_of(probs[1], probs[1].N) is tails[1]  # kept
    assert _tail_of(probs[0], probs[0].N) is not tails[0]  # dropped


def test_bad_settings_name_the_problem(monkeypatch):
    with pytest.raises(ConfigurationError, match="size"):
        set_tail_cache(size=0)
    with pytest.raises(ConfigurationError, match="enabled"):
        set_tail_cache("yes")
    with pytest.raises(ConfigurationError, match="max_bytes"):
        set_tail_cache(max_bytes=-1)
    from chmpc.certificates import kept

    monkeypatch.setenv("CHMPC_TAIL_CACHE_SIZE", "many")
    with pytest.raises(ConfigurationError, match="CHMPC_TAIL_CACHE_SIZE"):
        kept._env_size()
    monkeypatch.setenv("CHMPC_TAIL_CACHE", "0")
    assert not kept._env_enabled()
    monkeypatch.setenv("CHMPC_TAIL_CACHE", "1")
    assert kept._env_enabled()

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
    DEFAULT_TAIL_BYTES,
    DEFAULT_TAILS,
    clear_tail_cache,
    estimated_bytes,
    kept_set,
    set_tail_cache,
    tail_cache_info,
    tail_slot,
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
    set_tail_cache(True, DEFAULT_SIZE, DEFAULT_BYTES, DEFAULT_TAILS, DEFAULT_TAIL_BYTES)
    clear_tail_cache()
    yield
    set_tail_cache(True, DEFAULT_SIZE, DEFAULT_BYTES, DEFAULT_TAILS, DEFAULT_TAIL_BYTES)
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


#: One entry of one of the problem's arrays (``ARRAYS``), moved by one ulp up or down.
_ONE_ENTRY_MOVED = {
    "seed": st.integers(0, 30),
    "which": st.integers(0, len(ARRAYS) - 1),
    "pick": st.integers(0, 50),
    "up": st.booleans(),
}


@settings(max_examples=40, deadline=None)
@given(**_ONE_ENTRY_MOVED)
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
    """Another datum of the controller: another N-step tail (the tails by content see it too)."""
    clear_tail_cache()
    prob, _ = random_constrained_problem(seed)
    n = prob.N  # of (N + 1, M) the N-step tail has other horizons; of (N, M') it is (N, M')
    first = _tail_of(prob, n)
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
    assert _tail_of(other, n, solver, options) is not first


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


def test_fingerprint_keeps_digests_only_of_content_that_cannot_change():
    """A frozen model object of read-only arrays has its digest kept while it lives (a new
    problem of the same parts hashes only what is new); the key is that of hashing afresh; an
    object whose content can change (a writeable array or a read-only view of one, a list, a
    non-frozen dataclass inside) is hashed each time, so that changing it in place changes its
    key; a copy is another object, hashed anew; an entry leaves with its object."""
    import copy
    import gc

    from chmpc.model import fingerprint as fp

    def kept(obj):
        return fp._kept_digest(obj) is not None

    prob, _ = random_constrained_problem(3)
    key = content_key(prob)
    assert kept(prob) and kept(prob.system) and not prob.system.A.flags.writeable
    again = dataclasses.replace(prob, N=prob.N)  # a new problem of the same parts
    assert not kept(again)
    assert content_key(again) == key
    twin = copy.deepcopy(prob)  # other objects: hashed afresh, the same key
    assert not kept(twin.system)
    assert content_key(twin) == key

    @dataclasses.dataclass(frozen=True, eq=False)
    class Holder:
        a: np.ndarray
        items: tuple = ()

    w = Holder(np.zeros(3))  # a writeable array: not kept, and a change is seen
    k0 = content_key(w)
    assert not kept(w)
    w.a[0] = 1.0
    assert content_key(w) != k0
    ro = np.zeros(3)
    ro.setflags(write=False)
    view = np.zeros(3)[:]  # a read-only view of a writeable base: it can change
    view.setflags(write=False)
    for holder, keeps in ((Holder(ro), True), (Holder(view), False), (Holder(ro, ([1],)), False)):
        content_key(holder)
        assert kept(holder) is keeps

    @dataclasses.dataclass(eq=False)
    class Loose:
        a: float

    outer = Holder(ro, (Loose(1.0),))
    k1 = content_key(outer)
    assert not kept(outer)
    outer.items[0].a = 2.0
    assert content_key(outer) != k1
    held = Holder(ro)
    content_key(held)
    deep = copy.deepcopy(held)  # its array is a writeable copy: a change is seen
    deep.a[1] = 5.0
    assert content_key(deep) != content_key(held)
    hid = id(held)
    assert hid in fp._KEPT
    del held
    gc.collect()
    entry = fp._KEPT.get(hid)
    assert entry is None or entry[0]() is not None  # gone, or another live object's
    assert all(ref() is not None for ref, _ in fp._KEPT.values())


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


def _built_anew(controller, X, n: int) -> tuple:
    """``V_n`` over ``X[:5]`` and then ``X[5:]`` from tails built anew (the cache off meanwhile)."""
    set_tail_cache(False)
    ref = ValueFunctionEvaluator(controller)
    out = tuple(ref.evaluate_many(Y, (n,)).V for Y in (X[:5], X[5:]))
    set_tail_cache(True)
    return out


def test_a_live_evaluator_keeps_its_tail(certificate_case):
    sc, loop, _ = certificate_case
    X = loop.states[: loop.T]
    ref_first, ref_rest = _built_anew(sc.controller(20, 10), X, 12)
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
    # room for the second set, plus the newest; one tail by content (the newest): a dropped
    # kept set's tails are not found there either
    set_tail_cache(max_bytes=one, tails=1)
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


# ------------------------------------------------------------------------------------------
# tails shared across parents: by the content of the tail problem (issue 22, item 2)
# ------------------------------------------------------------------------------------------


def _tail_horizon(N: int, M: int, n: int) -> int:
    """The constraint horizon of the n-step tail of (N, M) (conventions note), from the theory."""
    return max(0, M - (N - n))


def _values(tail, X) -> bytes:
    """The values, inputs and statuses of ``tail`` solving the rows of X from a cold start."""
    tail.reset()
    batch = tail.solve_many(X)
    return batch.value.tobytes() + batch.u.tobytes() + repr(batch.status).encode()


@pytest.mark.parametrize(("a", "b", "n"), [((20, 3), (19, 2), 15), ((20, 1), (20, 2), 5)])
def test_equal_tails_of_other_parents_are_shared(certificate_case, a, b, n):
    sc, loop, _ = certificate_case
    assert _tail_horizon(*a, n) == _tail_horizon(*b, n)
    first = ValueFunctionEvaluator(sc.controller(*a)).tail(n)
    hits = tail_cache_info().tail_hits
    ctrl = sc.controller(*b)
    shared = ValueFunctionEvaluator(ctrl).tail(n)
    assert shared is first and tail_cache_info().tail_hits == hits + 1
    X = loop.states[: loop.T]
    set_tail_cache(False)
    assert _values(shared, X) == _values(ctrl.tail_controller(n), X)  # what b would build


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 30),
    NA=st.integers(2, 8),
    NB=st.integers(2, 8),
    fa=st.floats(0, 1),
    fb=st.floats(0, 1),
    fn=st.floats(0, 1),
)
def test_a_tail_is_shared_exactly_when_the_tail_problems_agree(seed, NA, NB, fa, fb, fn):
    clear_tail_cache()
    prob, x0 = random_constrained_problem(seed)
    MA, MB = round(fa * NA), round(fb * NB)
    n = 1 + round(fn * (min(NA, NB) - 1))
    A = dataclasses.replace(prob, N=NA, M=MA)
    B = dataclasses.replace(prob, N=NB, M=MB)
    ta, tb = _tail_of(A, n), _tail_of(B, n)
    same = _tail_horizon(NA, MA, n) == _tail_horizon(NB, MB, n)
    if ta is tb:  # sound: only the same tail problem
        assert same and (n < min(NA, NB) or (NA == NB and MA == MB))
    if same and n < min(NA, NB) or (NA == NB and MA == MB):
        assert ta is tb  # and shared wherever it is the same (a parent's own problem, n = N,
        # keeps its groups' horizons unresolved, so n = N of one parent only is not looked for)
    X = np.vstack([x0, 0.5 * x0, -0.25 * x0])
    built = ConstraintHorizonMPC.from_problem(B.tail(n), "daqp")  # b's tail built anew
    assert _values(tb, X) == _values(built, X)


@settings(max_examples=30, deadline=None)
@given(**_ONE_ENTRY_MOVED)
def test_a_tail_one_ulp_away_in_another_parent_is_not_shared(seed, which, pick, up):
    clear_tail_cache()
    prob, _ = random_constrained_problem(seed)
    path, diagonal = ARRAYS[which]
    N, M, n = prob.N, prob.M, prob.N - 1  # (N + 1, M + 1) has the same n-step tail
    longer = dataclasses.replace(prob, N=N + 1, M=M + 1)
    first = _tail_of(prob, n)
    assert _tail_of(_copy(longer), n) is first
    moved = _tail_of(_perturbed(longer, path, diagonal, pick, up), n)
    assert moved is not first
    assert content_key(moved.problem) != content_key(first.problem)


def test_a_tail_held_by_a_live_evaluator_of_another_parent_is_not_taken(certificate_case):
    sc, loop, _ = certificate_case
    X = loop.states[: loop.T]
    ref_first, ref_rest = _built_anew(sc.controller(20, 3), X, 15)
    ev1 = ValueFunctionEvaluator(sc.controller(20, 3))
    ev2 = ValueFunctionEvaluator(sc.controller(19, 2))  # the same 15-step tail
    t1 = ev1.tail(15)
    first = ev1.evaluate_many(X[:5], (15,)).V
    hits = tail_cache_info().tail_hits
    t2 = ev2.tail(15)
    assert tail_cache_info().tail_hits == hits + 1  # found, but held by ev1
    assert t2 is not t1
    ev2.evaluate_many(X[::-1], (15,))  # solves of ev2 in between
    rest = ev1.evaluate_many(X[5:], (15,)).V
    assert first.tobytes() == ref_first.tobytes()
    assert rest.tobytes() == ref_rest.tobytes()
    del ev1
    # (19, 2) keeps its own in its kept set; a third parent finds t1, free now
    assert ValueFunctionEvaluator(sc.controller(18, 1)).tail(15) is t1


def test_a_grid_of_certificates_is_that_of_tails_built_anew(certificate_case):
    """Certificates of (N, M) over a grid with shared tails equal those with the cache off."""
    sc = certificate_case[0]
    grid = [(N, M) for N in (10, 12) for M in range(1, N)]
    loops = {g: simulate(sc.controller(*g), sc.x0, sc.max_steps, sc.tol) for g in grid}
    set_tail_cache(False)
    off = {g: analyze(sc.controller(*g), loops[g]) for g in grid}
    set_tail_cache(True, size=1)  # one kept set: every parent's tails come by content
    for g in grid:  # every shared tail warmed on other loops first
        analyze(sc.controller(*g), simulate(sc.controller(*g), 0.6 * sc.x0, 200, sc.tol))
    before = tail_cache_info()
    for g in grid:
        on = analyze(sc.controller(*g), loops[g])
        assert on.to_dict() == off[g].to_dict(), g
        assert _doc(on) == _doc(off[g]), g
    after = tail_cache_info()
    assert after.tail_misses == before.tail_misses  # every tail was a kept one, reset
    assert after.tail_hits >= before.tail_hits + 5 * len(grid)


def test_tails_by_content_keep_their_bounds(certificate_case):
    sc = certificate_case[0]
    set_tail_cache(tails=3)
    misses = tail_cache_info().tail_misses
    for n in range(1, 8):
        _tail_of(sc.controller(12, 6).problem, n)
    info = tail_cache_info()
    assert info.tails == 3 and info.tail_entries == 3 and info.tail_misses == misses + 7
    clear_tail_cache()
    set_tail_cache(tails=DEFAULT_TAILS, tail_bytes=1, size=1)  # room for the newest only
    first = _tail_of(sc.controller(12, 6).problem, 5)
    # a tail counts once its kept set is measured: when the next kept set is made
    for N in (13, 14, 15):
        _tail_of(sc.controller(N, N - 6).problem, 1)
    info = tail_cache_info()
    assert info.tail_bytes == 1 and info.tail_entries <= 2  # the newest, not yet measured
    assert _tail_of(sc.controller(13, 7).problem, 5) is not first  # the same content, rebuilt
    set_tail_cache(tail_bytes=DEFAULT_TAIL_BYTES)
    again = _tail_of(sc.controller(14, 8).problem, 5)
    assert _tail_of(sc.controller(15, 9).problem, 5) is again  # found again under the bound


def test_tails_by_content_follow_the_switch_and_the_class(certificate_case):
    sc = certificate_case[0]
    set_tail_cache(False)
    assert tail_slot(sc.controller(20, 3), 15) is None
    a = ValueFunctionEvaluator(sc.controller(20, 3)).tail(15)
    assert ValueFunctionEvaluator(sc.controller(19, 2)).tail(15) is not a
    assert tail_cache_info().tail_entries == 0
    set_tail_cache(True)

    class Mine(ConstraintHorizonMPC):
        pass

    class Own(ConstraintHorizonMPC):
        _tails_by_content = True

        def tail_controller(self, n):  # builds its tails its own way: not shared by content
            return super().tail_controller(n)

    prob = sc.controller(20, 3).problem
    assert tail_slot(Mine.from_problem(prob, "daqp"), 15) is None
    assert tail_slot(Own.from_problem(prob, "daqp"), 15) is None
    assert tail_slot(SweepController.from_problem(prob, "daqp"), 15) is not None
    t = ValueFunctionEvaluator(ConstraintHorizonMPC.from_problem(prob, "daqp")).tail(15)
    other = sc.controller(19, 2).problem
    assert ValueFunctionEvaluator(SweepController.from_problem(other, "daqp")).tail(15) is t


def test_bad_tail_bounds_name_the_problem(monkeypatch):
    with pytest.raises(ConfigurationError, match="tails"):
        set_tail_cache(tails=0)
    with pytest.raises(ConfigurationError, match="tail_bytes"):
        set_tail_cache(tail_bytes=2.5)
    from chmpc.certificates import kept

    monkeypatch.setenv("CHMPC_TAIL_CACHE_TAILS", "-3")
    with pytest.raises(ConfigurationError, match="CHMPC_TAIL_CACHE_TAILS"):
        kept._env_tails()
    monkeypatch.setenv("CHMPC_TAIL_CACHE_TAIL_BYTES", "lots")
    with pytest.raises(ConfigurationError, match="CHMPC_TAIL_CACHE_TAIL_BYTES"):
        kept._env_tail_bytes()


def test_a_tail_of_another_parent_starts_cold(certificate_case):
    """Taken by content, a tail is reset: its first solve takes a new solver's iterations."""
    sc, loop, _ = certificate_case
    x = loop.states[0]
    set_tail_cache(size=1)  # (19, 2) must not find the tail in a kept set of its own
    warm = ValueFunctionEvaluator(sc.controller(20, 3)).tail(15)
    first = warm.solve(x).iterations
    assert warm.solve(x).iterations < first  # warm from x itself: the test can tell
    again = ValueFunctionEvaluator(sc.controller(19, 2)).tail(15)
    assert again is warm
    assert again.solve(x).iterations == first

"""``analyze`` and ``analyze_states`` give the numbers of the tree before issue 22, item 2.

Ground truth: every field of the certificates (beta matrices, how each entry was evaluated,
candidates, per-inequality, a-posteriori and bracket parts) of the cases of
``data/make_analyze_reference.py`` as the code before the restructuring computed them
(``data/analyze_reference.json.gz``, written by that script at 01a0c8c).  Numbers must agree
to ``RTOL`` relative (``ATOL`` near zero), everything else exactly; on the machine that wrote
the file they agree bit for bit (the tolerances are for another machine's BLAS).
"""

from __future__ import annotations

import gzip
import importlib.util
import json
import math
from pathlib import Path

import pytest

DATA = Path(__file__).parent / "data"
REFERENCE = DATA / "analyze_reference.json.gz"
RTOL, ATOL = 1e-12, 1e-15

_spec = importlib.util.spec_from_file_location(
    "make_analyze_reference", DATA / "make_analyze_reference.py"
)
maker = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(maker)


def _diffs(a, b, path="", out=None):
    """Every place where ``a`` and ``b`` differ beyond the tolerances: ``[(path, a, b)]``."""
    out = [] if out is None else out
    if isinstance(a, float) and isinstance(b, (float, int)) and not isinstance(b, bool):
        if not (a == b or abs(a - b) <= RTOL * max(abs(a), abs(b)) + ATOL):
            out.append((path, a, b))
    elif isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            out.append((path + " keys", sorted(a), sorted(b)))
        for k in a.keys() & b.keys():
            _diffs(a[k], b[k], f"{path}.{k}", out)
    elif isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            out.append((path + " length", len(a), len(b)))
        for i, (u, v) in enumerate(zip(a, b, strict=False)):
            _diffs(u, v, f"{path}[{i}]", out)
    elif a != b or type(a) is not type(b):
        out.append((path, a, b))
    return out


@pytest.fixture(scope="module")
def reference():
    with gzip.open(REFERENCE, "rt", encoding="utf-8") as fh:
        return json.load(fh)


@pytest.fixture(scope="module")
def current():
    return maker.run_cases()


def test_every_case_is_stored(reference, current):
    assert sorted(reference) == sorted(current)
    assert len(current) == sum(len(c[3]) for c in maker.CASES)


@pytest.mark.parametrize("key", [f"{n} {N} {M} {s}" for n, N, M, sets in maker.CASES for s in sets])
def test_certificate_matches_the_reference(reference, current, key):
    ref, now = reference[key], current[key]
    # the comparison sees the matrices: they are stored and non-trivial
    assert ref["beta_matrix"]["shape"][1] > 0
    assert ref["solves"] > 0
    diffs = _diffs(now, ref)
    assert not diffs, f"{len(diffs)} differences, first: {diffs[:5]}"


def test_the_comparison_sees_a_changed_entry(reference):
    """The comparison is not vacuous: one entry moved by 1e-11 relative is a difference."""
    doc = json.loads(json.dumps(reference["paper-certificate 20 10 proof"]))
    data = doc["beta_matrix"]["data"]
    r, c = next((r, c) for r, row in enumerate(data) for c, v in enumerate(row)
                if isinstance(v, float) and v != 0.0 and math.isfinite(v))  # fmt: skip
    data[r][c] *= 1 + 1e-11
    assert _diffs(doc, reference["paper-certificate 20 10 proof"])
    data[r][c] = reference["paper-certificate 20 10 proof"]["beta_matrix"]["data"][r][c]
    assert not _diffs(doc, reference["paper-certificate 20 10 proof"])


@pytest.mark.parametrize("name,N,M", [("paper-certificate", 20, 10), ("tracking", 20, 5)])
def test_a_kept_controller_gives_the_reference(reference, name, N, M):
    """Analysed a second time (its tail controllers kept and reset): the same certificate."""
    from chmpc.certificates.analysis import analyze
    from chmpc.scenarios.loader import load_scenario
    from chmpc.simulation.closed_loop import simulate

    sc = load_scenario(name)
    ctrl = sc.controller(N, M)
    loop = simulate(ctrl, sc.x0, sc.max_steps, sc.tol)
    analyze(ctrl, loop, samples="trajectory" if name == "paper-certificate" else "proof")
    from chmpc.certificates.value_functions import kept_controllers

    assert any(isinstance(k, int) for k in kept_controllers(ctrl))  # kept
    again = maker.fingerprint(analyze(ctrl, loop))
    diffs = _diffs(again, reference[f"{name} {N} {M} proof"])
    assert not diffs, diffs[:5]
    # a fresh controller of the same problem: the kept tails of the first (issue 22, item 2)
    fresh = maker.fingerprint(analyze(sc.controller(N, M), loop))
    diffs = _diffs(fresh, reference[f"{name} {N} {M} proof"])
    assert not diffs, diffs[:5]

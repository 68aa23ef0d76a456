"""Fuzzing the scenario schema: every mutated scenario loads and runs, or is a one-line chmpc error.

The strategies walk the built-in scenario documents (and a feature-rich one), so a key added to
the schema is fuzzed without anyone writing a case for it: a value anywhere is replaced by
junk of every TOML type (huge and non-finite numbers, strings with control or CJK characters,
empty and nested arrays, tables), a key is removed, or an unknown key is added.  Whatever
happens, the loader and a short closed loop either succeed or raise a ``ChmpcError`` whose
message is one line; any other exception, and any RuntimeWarning (an overflow on the way to
an error), fails the test.  ``CHMPC_FUZZ_EXAMPLES`` sets the number of mutations per document
(default 120; 3000 before a release).
"""

from __future__ import annotations

import copy
import os
import warnings
from importlib import resources

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from chmpc.errors import ChmpcError
from chmpc.scenarios.toml_file import parse_toml
from chmpc.scenarios.toml_scenario import scenario_from_dict

EXAMPLES = int(os.environ.get("CHMPC_FUZZ_EXAMPLES", "120"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

FEATURES = """
version = 2
name = "features"
[system]
A = [[1.0, 0.1], [0.0, 1.0]]
B = [[0.005], [0.1]]
state_names = ["p", "v"]
input_names = ["a"]
[cost]
Q = [1.0, 0.1]
R = [0.1]
Rdu = [0.5]
P = "dare"
[inputs]
lower = [-1.0]
upper = [1.0]
[input_rates]
lower = [-0.5]
upper = [0.5]
[[state_constraints]]
name = "wall"
H = [[1.0, 0.0]]
h = [2.0]
horizon = 3
[[barriers]]
name = "floor"
c = [1.0, 0.0]
d = 1.5
gamma = 0.5
soft = { weight = 100.0, norm = "l1" }
[outputs]
C = [[1.0, 0.0]]
names = ["height"]
[reference]
kind = "output"
target = [0.2]
[horizon]
N = 8
M = 4
[simulation]
x0 = [1.0, 0.0]
max_steps = 50
[disturbance]
kind = "gaussian"
std = [0.001, 0.0]
[measurement_noise]
kind = "uniform"
bound = [0.001, 0.0]
"""


def _documents() -> dict[str, dict]:
    docs = {}
    data = resources.files("chmpc.scenarios") / "data"
    for name in ("paper", "paper-certificate", "paper-terminal", "tracking"):
        docs[name] = parse_toml((data / f"{name}.toml").read_text(), f"{name}.toml")
    docs["features"] = parse_toml(FEATURES, "features.toml")
    return docs


DOCS = _documents()


def _paths(node, prefix=()) -> list[tuple]:
    """Every key and array index of a document, as paths (tables and arrays included)."""
    out = []
    if isinstance(node, dict):
        for k, v in node.items():
            out.append(prefix + (k,))
            out += _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out.append(prefix + (i,))
            out += _paths(v, prefix + (i,))
    return out


_scalars = st.one_of(
    st.integers(min_value=-(10**20), max_value=10**20),
    st.sampled_from([0, 1, -1, 2**63, 10**12]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e308, -1e308, 1.7e308, 1e-320, 0.5, -0.0]),
    st.booleans(),
    st.text(max_size=8),
    st.sampled_from(["", "\x00", "a\tb", "名前", "../..", "dare", "gaussian", "h1"]),
)
junk = st.recursive(
    _scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=6), inner, max_size=3)
    ),
    max_leaves=8,
)


def _set(doc, path, value):
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value


def _delete(doc, path):
    node = doc
    for k in path[:-1]:
        node = node[k]
    if isinstance(node, dict):
        del node[path[-1]]
    else:
        node.pop(path[-1])


@st.composite
def mutations(draw, doc):
    new = copy.deepcopy(doc)
    paths = _paths(new)
    kind = draw(st.sampled_from(["replace", "replace", "replace", "delete", "add"]))
    path = draw(st.sampled_from(paths))
    if kind == "replace":
        _set(new, path, draw(junk))
    elif kind == "delete":
        _delete(new, path)
    else:
        tables = [()] + [p for p in paths if isinstance(_get(new, p), dict)]
        where = draw(st.sampled_from(tables))
        _set(new, where + (draw(st.text(min_size=1, max_size=6)),), draw(junk))
    return new


def _get(doc, path):
    node = doc
    for k in path:
        node = node[k]
    return node


def _exercise(doc) -> None:
    sc = scenario_from_dict(doc, "<fuzz>")
    N = sc.problem.N
    if N > 30:  # long horizons are valid input; their speed is not what is fuzzed here
        return
    res = sc.simulate(max_steps=3, on_infeasible="stop")
    res.to_dict()


@pytest.mark.parametrize("name", sorted(DOCS))
@FUZZ
@given(data=st.data())
def test_a_mutated_scenario_runs_or_is_a_one_line_error(name, data):
    doc = data.draw(mutations(DOCS[name]))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        try:
            _exercise(doc)
        except ChmpcError as exc:
            message = str(exc)
            assert message and "\n" not in message.strip(), message

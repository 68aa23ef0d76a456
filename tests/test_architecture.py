"""The package layout's rules, checked on the import graph (standard ``ast``, no imports run).

The wings of ``chmpc`` form layers; a module may import its own wing and the wings of lower
layers only (``LAYERS``).  Further rules: nothing below the CLI imports it; only ``reports``
and ``cli`` draw figures, and only they and the sweep store write files; no module imports the
top-level package ``chmpc`` (its ``__init__`` only re-exports); no import cycles, counting
imports inside functions too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "chmpc"

LAYERS: list[set[str]] = [
    {"errors", "_version"},
    {"_validation"},
    {"model"},
    {"control"},
    {"linear", "nonlinear"},
    {"simulation"},
    {"certificates", "scenarios"},
    {"baselines"},
    {"studies"},
    {"reports"},
    {"cli"},
]
"""Each wing's layer; an import may only go to the same wing or a wing of a lower layer."""

WRITERS = {"reports", "cli"}
"""Wings that may write files and draw figures (besides ``chmpc.studies.store``)."""
STORE = "chmpc.studies.store"
WRITE_CALLS = {"write_text", "write_bytes", "savefig", "mkdir", "touch", "to_csv", "to_parquet"}


def _module_name(path: Path) -> str:
    rel = path.relative_to(SRC.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


MODULES = {_module_name(p): p for p in sorted(SRC.rglob("*.py"))}


def _resolve(name: str) -> str | None:
    """The chmpc module an imported dotted name refers to (a submodule or its package)."""
    while name:
        if name in MODULES:
            return name
        name = name.rpartition(".")[0]
    return None


HOOKS = {"plot", "to_pandas", "to_dataframe"}
"""Presentation hooks: a result's methods that draw it or make a DataFrame of it."""
HOOK_TARGETS = {"chmpc.reports.plotting", "chmpc.reports.frames"}
"""The only modules a hook may import, and only inside its body (at call time)."""


def _hook_imports(tree: ast.AST) -> set[int]:
    """The ``id`` of every import statement inside the body of a presentation hook."""
    return {
        id(node)
        for fn in ast.walk(tree)
        if isinstance(fn, ast.FunctionDef) and fn.name in HOOKS
        for node in ast.walk(fn)
        if isinstance(node, ast.Import | ast.ImportFrom)
    }


HOOK_EDGES: dict[str, list[tuple[str, int]]] = {}
"""Per module, the imports of its presentation hooks (left out of the layer and cycle checks)."""


def _imports(mod: str) -> list[tuple[str, int]]:
    """Every chmpc module that ``mod`` imports (at any depth), with the line.

    A result's ``plot()`` / ``to_pandas()`` may import :data:`HOOK_TARGETS` inside its body:
    the one way up the layers (the figure and table code lives in ``reports``, the results
    below it).  Those imports go to :data:`HOOK_EDGES`, not into the graph.
    """
    tree = ast.parse(MODULES[mod].read_text())
    is_pkg = MODULES[mod].name == "__init__.py"
    hooks = _hook_imports(tree)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name == "chmpc" or a.name.startswith("chmpc."):
                    out.append((_resolve(a.name), node.lineno, node))
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = mod.split(".") if is_pkg else mod.split(".")[:-1]
                base = base[: len(base) - (node.level - 1)]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if not (target == "chmpc" or target.startswith("chmpc.")):
                continue
            for a in node.names:  # "from pkg import submodule" imports the submodule
                sub = f"{target}.{a.name}"
                out.append((sub if sub in MODULES else _resolve(target), node.lineno, node))
    found = [(t, line, id(n)) for t, line, n in out if t is not None]
    HOOK_EDGES[mod] = [(t, line) for t, line, n in found if n in hooks and t in HOOK_TARGETS]
    return [(t, line) for t, line, n in found if not (n in hooks and t in HOOK_TARGETS)]


GRAPH = {m: _imports(m) for m in MODULES}


def _wing(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else ""


def _layer(wing: str) -> int:
    for i, layer in enumerate(LAYERS):
        if wing in layer:
            return i
    raise AssertionError(f"wing {wing!r} is in no layer of LAYERS: add it there")


def test_every_wing_has_a_layer():
    for mod in MODULES:
        if mod != "chmpc":
            _layer(_wing(mod))


def test_no_flat_modules_left():
    flat = {m for m in MODULES if m.count(".") == 1 and MODULES[m].name != "__init__.py"}
    assert flat == {"chmpc.errors", "chmpc._validation", "chmpc._version"}


def test_imports_go_down_the_layers():
    bad = []
    for mod, imports in GRAPH.items():
        if mod == "chmpc":
            continue
        w = _wing(mod)
        for target, line in imports:
            if target == "chmpc":
                bad.append(f"{mod}:{line} imports the top-level package chmpc")
                continue
            tw = _wing(target)
            if tw == w:
                continue
            if _layer(tw) >= _layer(w):
                bad.append(f"{mod}:{line} imports {target} (layer {_layer(tw)} >= {_layer(w)})")
    assert not bad, "\n".join(bad)


def test_presentation_hooks_import_only_their_modules():
    """The hooks' way up is narrow: a hook imports plotting/frames only, and those never the CLI."""
    hooked = {m for m, edges in HOOK_EDGES.items() if edges}
    assert "chmpc.simulation.result" in hooked  # the check sees them
    for mod in HOOK_TARGETS:
        assert all(_wing(t) != "cli" for t, _ in GRAPH[mod]), mod
    for mod in hooked:
        tree = ast.parse(MODULES[mod].read_text())
        hooks = _hook_imports(tree)
        for node in ast.walk(tree):  # nothing else of reports is imported by a hook
            if id(node) in hooks and isinstance(node, ast.ImportFrom) and node.module:
                if node.module.startswith("chmpc.reports"):
                    assert node.module in HOOK_TARGETS, f"{mod}:{node.lineno}"


def test_model_imports_only_errors_and_validation():
    for mod, imports in GRAPH.items():
        if _wing(mod) == "model":
            for target, line in imports:
                assert _wing(target) in {"model", "errors", "_validation"}, f"{mod}:{line}"


def test_nothing_below_the_cli_imports_it():
    for mod, imports in GRAPH.items():
        if _wing(mod) != "cli" and mod != "chmpc":
            assert all(_wing(t) != "cli" for t, _ in imports), mod


def _cycle() -> list[str] | None:
    color: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        color[m] = 1
        stack.append(m)
        for t, _ in GRAPH[m]:
            if t == m or t == "chmpc":
                continue
            if color.get(t) == 1:
                return stack[stack.index(t) :] + [t]
            if t not in color and (found := visit(t)):
                return found
        stack.pop()
        color[m] = 2
        return None

    for m in GRAPH:
        if m not in color and (found := visit(m)):
            return found
    return None


def test_no_import_cycles():
    cycle = _cycle()
    assert cycle is None, " -> ".join(cycle)


def test_cycle_detector_finds_a_cycle(monkeypatch):
    monkeypatch.setitem(GRAPH, "chmpc.model.cost", [("chmpc.model.systems", 1)])
    monkeypatch.setitem(GRAPH, "chmpc.model.systems", [("chmpc.model.cost", 1)])
    assert _cycle() is not None


def _writes_or_draws(mod: str) -> list[str]:
    tree = ast.parse(MODULES[mod].read_text())
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import | ast.ImportFrom):
            names = (
                [a.name for a in node.names]
                if isinstance(node, ast.Import)
                else [node.module or ""]
            )
            found += [
                f"line {node.lineno}: imports {n}" for n in names if n.startswith("matplotlib")
            ]
        elif isinstance(node, ast.Call):
            f = node.func
            name = (
                f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
            )
            if name in WRITE_CALLS:
                found.append(f"line {node.lineno}: calls {name}")
            if name == "open" and len(node.args) >= 2:
                mode = node.args[1]
                if isinstance(mode, ast.Constant) and any(c in str(mode.value) for c in "wax+"):
                    found.append(f"line {node.lineno}: opens a file for writing")
            if name in ("dump",) and isinstance(f, ast.Attribute):
                found.append(f"line {node.lineno}: calls {ast.unparse(f)}")
    return found


@pytest.mark.parametrize(
    "mod", sorted(m for m in MODULES if _wing(m) not in WRITERS and m != STORE)
)
def test_only_reports_cli_and_the_store_write_files_or_draw(mod):
    assert _writes_or_draws(mod) == []


def test_the_write_check_sees_writes():
    assert _writes_or_draws("chmpc.reports.files")
    assert _writes_or_draws("chmpc.reports.figures")

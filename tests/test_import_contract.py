"""The import contract of kitti_io, vpcnet and harness (issue 32 step 6), read with ``ast`` from every module,
top-level and function-level imports alike (``if TYPE_CHECKING:`` blocks left out: they never run):

- no cycle in the module graph;
- the package layers harness -> vpcnet -> kitti_io: kitti_io imports neither, vpcnet does not import harness;
- no module takes a private name (one leading underscore, not a dunder) of another project module, neither by
  ``from X import _name`` nor as ``X._name`` (a package's ``__init__`` counts as a module of its own);
- harness is in wings (:data:`WINGS`): every module of harness sits in one, and a wing imports only itself and the
  wings of a lower layer (two wings on one layer import neither); the old flat module paths (``harness/stats.py``
  and the like, :func:`_old_paths`) only alias a wing's module, and nothing in the packages imports them.

tests/, bench/ and scripts/ are not parsed: tests may test private helpers.
"""
from __future__ import annotations

import ast
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("kitti_io", "vpcnet", "harness")
LAYER = {"kitti_io": 0, "vpcnet": 1, "harness": 2}  # a package may import only packages of a lower layer
# harness's wings, in the pipeline's order: a wing may import only itself and wings of a lower layer
WINGS = {"metrics": 0, "runs": 1, "geometry": 1, "inputs": 2, "completion": 2, "reports": 3, "protocols": 4, "cli": 5}


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


@dataclass
class _Module:
    name: str
    path: Path
    # (imported module, line, function-level) for every import, parent packages of the target included
    imports: list[tuple[str, int, bool]] = field(default_factory=list)
    # (line, "module._name") for each private name of another module this one takes
    privates: list[tuple[int, str]] = field(default_factory=list)

    @property
    def where(self) -> str:
        return str(self.path.relative_to(REPO))


@cache
def _module_files() -> dict[str, Path]:
    mods = {}
    for pkg in PACKAGES:
        for f in sorted((REPO / pkg).rglob("*.py")):
            parts = f.relative_to(REPO).with_suffix("").parts
            mods[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return mods


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    return {id(n) for b in ast.walk(tree) if isinstance(b, ast.If) and "TYPE_CHECKING" in ast.unparse(b.test)
            for n in ast.walk(b)}


def _function_level_nodes(tree: ast.AST) -> set[int]:
    return {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            for n in ast.walk(f)}


def _dotted(node: ast.AST) -> list[str] | None:
    """``a.b.c`` as ["a", "b", "c"]; None when the chain does not start at a plain name."""
    parts = []
    while isinstance(node, ast.Attribute):
        parts.append(node.attr)
        node = node.value
    if not isinstance(node, ast.Name):
        return None
    return [node.id] + parts[::-1]


@cache
def _parse(name: str) -> _Module:
    path = _module_files()[name]
    return _scan(_Module(name, path), path.read_text(), set(_module_files()))


def _scan(mod: _Module, source: str, mods: set[str]) -> _Module:
    """``mod`` with the imports and private names of ``source`` (the module ``mod.name`` among ``mods``)."""
    name, path = mod.name, mod.path
    tops = {m.split(".")[0] for m in mods}  # the project's packages
    tree = ast.parse(source, filename=str(path))
    skip = _type_checking_nodes(tree)
    deferred = _function_level_nodes(tree)
    pkg = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    bound: dict[str, str] = {}  # a local name -> the project module it is bound to (any scope)

    def add(target: str, line: int, fn: bool) -> None:
        # importing a.b.c runs a.b.c and the packages above it; a module's own packages are already running
        t = target
        while True:
            if t in mods and t != name and not name.startswith(t + "."):
                mod.imports.append((t, line, fn))
            if "." not in t:
                break
            t = t.rsplit(".", 1)[0]

    for node in ast.walk(tree):
        if id(node) in skip or not isinstance(node, (ast.Import, ast.ImportFrom)):
            continue
        fn = id(node) in deferred
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] not in tops:
                    continue
                add(a.name, node.lineno, fn)
                if a.asname:
                    bound[a.asname] = a.name
                else:
                    bound[a.name.split(".")[0]] = a.name.split(".")[0]
            continue
        base = node.module or ""
        if node.level:
            up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
            base = ".".join(up + ([node.module] if node.module else []))
        if base.split(".")[0] not in tops:
            continue
        for a in node.names:
            sub = f"{base}.{a.name}"
            if sub in mods:  # a submodule
                add(sub, node.lineno, fn)
                bound[a.asname or a.name] = sub
            else:
                add(base, node.lineno, fn)
                if _private(a.name) and base != name:
                    mod.privates.append((node.lineno, f"{base}.{a.name}"))

    for node in ast.walk(tree):
        chain = _dotted(node) if isinstance(node, ast.Attribute) else None
        if not chain or chain[0] not in bound:
            continue
        target = bound[chain[0]]
        for attr in chain[1:]:
            if f"{target}.{attr}" in mods:
                target = f"{target}.{attr}"
                continue
            if _private(attr) and target != name:
                mod.privates.append((node.lineno, f"{target}.{attr}"))
            break
    mod.privates = sorted(set(mod.privates))
    return mod


def _graph() -> dict[str, dict[str, list[tuple[int, bool]]]]:
    """importer -> imported -> [(line, function-level)]."""
    graph: dict[str, dict[str, list[tuple[int, bool]]]] = {}
    for name in _module_files():
        edges = graph.setdefault(name, {})
        for target, line, fn in _parse(name).imports:
            edges.setdefault(target, []).append((line, fn))
    return graph


def _strongly_connected(graph) -> list[list[str]]:
    """Tarjan's components with more than one module (or a module importing itself)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1 or v in graph.get(v, ()):
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _cycles(graph, comp: list[str], limit: int = 50) -> list[list[str]]:
    """The elementary cycles inside one component, each from its smallest module (at most ``limit``)."""
    members = set(comp)
    found: list[list[str]] = []

    def walk(start: str, v: str, path: list[str]) -> None:
        for w in sorted(graph.get(v, ())):
            if len(found) >= limit or w not in members or w < start:
                continue
            if w == start:
                found.append(path + [start])
            elif w not in path:
                walk(start, w, path + [w])

    for start in comp:
        walk(start, start, [start])
    return found


def _edge_text(graph, a: str, b: str) -> str:
    sites = sorted(set(graph[a][b]))
    return ", ".join(f"line {line}{' (in a function)' if fn else ''}" for line, fn in sites)


def test_every_package_module_is_parsed():
    mods = _module_files()
    assert {"kitti_io.sim.cache", "vpcnet.model", "harness.cli", "harness"} <= set(mods)
    # the parser sees function-level imports: harness.cli defers its subcommands' imports
    assert any(fn for _, _, fn in _parse("harness.cli").imports)


def test_the_module_graph_has_no_cycle():
    graph = _graph()
    problems = []
    for comp in _strongly_connected(graph):
        for cyc in _cycles(graph, comp):
            steps = [f"{a} -> {b} ({_edge_text(graph, a, b)})" for a, b in zip(cyc, cyc[1:])]
            problems.append(" -> ".join(cyc) + "\n      " + "\n      ".join(steps))
    assert not problems, f"{len(problems)} import cycle(s):\n  " + "\n  ".join(problems)


def test_the_packages_import_down_the_layers_only():
    graph = _graph()
    upward = [f"{a} imports {b} ({_edge_text(graph, a, b)})" for a, targets in sorted(graph.items())
              for b in sorted(targets) if LAYER[b.split(".")[0]] > LAYER[a.split(".")[0]]]
    assert not upward, "imports against the layer order harness -> vpcnet -> kitti_io:\n  " + "\n  ".join(upward)


def test_no_module_takes_a_private_name_of_another():
    crossings = [f"{_parse(n).where}:{line} takes {what}" for n in _module_files() for line, what in _parse(n).privates]
    assert not crossings, f"{len(crossings)} private name(s) taken from another module:\n  " + "\n  ".join(crossings)


def test_the_checks_catch_what_they_look_for():
    """The checks on made-up modules: both spellings of a private name are caught (relative imports resolved,
    dunders and a module's own names left alone), function-level imports count, TYPE_CHECKING ones do not, and
    a cycle is reported as its chain."""
    mods = {"p", "p.a", "p.b", "p.sub", "p.sub.c"}
    source = "\n".join([
        "from typing import TYPE_CHECKING",
        "import p.b",
        "from . import sub as s",
        "from .b import _hidden, __version__, shown",
        "from .a import _mine",
        "if TYPE_CHECKING:",
        "    from .sub import _typing_only",
        "def f():",
        "    from .sub.c import _deferred",
        "    return p.b._x, s.c._y, s.__doc__",
    ])
    mod = _scan(_Module("p.a", REPO / "p" / "a.py"), source, mods)
    assert mod.privates == [(4, "p.b._hidden"), (9, "p.sub.c._deferred"), (10, "p.b._x"), (10, "p.sub.c._y")]
    assert sorted({(t, fn) for t, _, fn in mod.imports}) == [
        ("p.b", False), ("p.sub", False), ("p.sub", True), ("p.sub.c", True)]
    graph = {"p.a": {"p.b": [(1, True)]}, "p.b": {"p.c": [(2, False)]}, "p.c": {"p.a": [(3, True)]}, "p.d": {}}
    comps = _strongly_connected(graph)
    assert comps == [["p.a", "p.b", "p.c"]]
    assert _cycles(graph, comps[0]) == [["p.a", "p.b", "p.c", "p.a"]]
    assert _private("_read") and not _private("__all__") and not _private("read")


def _wing(name: str) -> str | None:
    parts = name.split(".")
    return parts[1] if parts[0] == "harness" and len(parts) > 1 and parts[1] in WINGS else None


def _old_paths() -> set[str]:
    """The top-level harness modules that alias a wing's module for one release (issue 32 step 8)."""
    return {n for n, f in _module_files().items() if n.count(".") == 1 and n.startswith("harness.")
            and _wing(n) is None and "sys.modules[__name__] = " in f.read_text()}


def test_every_harness_module_is_in_a_wing():
    loose = sorted(n for n in _module_files() if n.startswith("harness.") and _wing(n) is None
                   and n not in _old_paths())
    assert not loose, f"harness modules in no wing of {sorted(WINGS)}: {loose}"
    assert {_wing(n) for n in _module_files() if _wing(n)} == set(WINGS)


def test_the_wings_import_down_their_layers_only():
    graph = _graph()
    upward = [f"{a} imports {b} ({_edge_text(graph, a, b)})" for a, targets in sorted(graph.items())
              for b in sorted(targets) if _wing(a) and _wing(b) and _wing(a) != _wing(b)
              and WINGS[_wing(b)] >= WINGS[_wing(a)]]
    assert not upward, "imports against the wing order " + " < ".join(WINGS) + ":\n  " + "\n  ".join(upward)


def test_nothing_imports_an_old_path_and_each_aliases_one_module():
    graph = _graph()
    old = _old_paths()
    users = [f"{a} imports {b}" for a, targets in sorted(graph.items()) for b in targets if b in old]
    assert not users, "the packages import old flat paths:\n  " + "\n  ".join(users)
    for name in sorted(old):
        targets = [t for t, _, _ in _parse(name).imports if t != "harness"]
        assert len({t for t in targets if _wing(t) and t.count(".") == 2}) == 1, (name, targets)


def test_an_old_path_is_the_wing_module_itself():
    import importlib

    for name in sorted(_old_paths()):
        target = next(t for t, _, _ in _parse(name).imports if _wing(t) and t.count(".") == 2)
        assert importlib.import_module(name) is importlib.import_module(target), name
    import harness.inputs
    import harness.inputs.crops

    assert harness.inputs.load_crops is harness.inputs.crops.load_crops  # the old harness.inputs names


def test_the_wing_checks_catch_an_upward_import():
    assert _wing("harness.metrics.stats") == "metrics" and _wing("harness.stats") is None
    assert _wing("vpcnet.model") is None and _wing("harness") is None
    assert WINGS["metrics"] < WINGS["reports"] < WINGS["protocols"] < WINGS["cli"]

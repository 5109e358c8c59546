"""Layering of ``qsim/``, read from the source (no module is imported): the module import graph has no circle,
and the library never imports the CLI layer.

**The graph.** Every ``.py`` file under ``qsim/`` is a node (a package is its ``__init__``). Every import
statement is an edge, wherever it is written: module level, inside a function, a method or an ``if`` (a
function-local import is how this package defers heavy imports, and it closes a circle just the same when the
function runs). An edge goes to the module the statement names:

* ``import qsim.a.b`` → ``qsim.a.b``;
* ``from qsim.a import b`` (or ``from . import b``, relative imports resolved) → ``qsim.a.b`` when ``b`` is a
  submodule, else the lazy module that serves ``b`` when ``qsim.a`` is a package exporting ``b`` through
  ``qsim._lazy.lazy_exports`` (the import really runs that module), else ``qsim.a`` itself.

Loading ``qsim.a.b`` also runs the ``__init__`` of ``qsim`` and ``qsim.a``; those implied edges are *not* in
the graph: Python puts a package in ``sys.modules`` before its ``__init__`` finishes, a submodule never sees a
half-built parent as a circle, and counting them would make every package that imports its own submodules a
circle by construction. An ``__init__`` that imports its submodules is the edge package → submodule, which is
in the graph.

**The CLI layer** (:data:`CLI_LAYER`) is the front end of the commands: ``qsim.cli`` (the argparse parsers,
``main``, the scenario scripts' ``main_for``), ``qsim.campaign.command`` (the ``qsim sweep`` parser) and
``qsim.runner`` (what ``qsim run`` does after parsing: the printed table, the exit code, serving the viewer).
Only these use argparse. Everything else under ``qsim/`` is the library and never imports them: the scenario
lookup (``qsim.scenario_lookup``), ``--set`` values (``qsim.values``) and the summary fields (``qsim.summary``)
are library modules. The CLI layer may import anything, but no circle either.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PKG = ROOT / "qsim"

# the command-line layer (see the module docstring); the library never imports it
CLI_LAYER = frozenset({"qsim.cli", "qsim.runner", "qsim.campaign.command"})

# Import circles known and owned elsewhere, allowed until their owner breaks them (then delete the entry; the
# set is meant to end empty). Each entry is the frozenset of the modules of one strongly connected component.
KNOWN: set = set()  # circles owned elsewhere, allowed for a while (none now)


def _module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _sources(pkg: Path = PKG) -> dict[str, tuple[Path, ast.Module]]:
    return {_module_name(p, pkg.parent): (p, ast.parse(p.read_text(), filename=str(p)))
            for p in sorted(pkg.rglob("*.py"))}


def _lazy_table(tree: ast.Module) -> dict[str, str]:
    """``name → module`` of a package's ``lazy_exports(__name__, {...})`` (a dict literal, or a module-level name
    bound to one)."""
    assigned = {t.id: node.value for node in tree.body if isinstance(node, ast.Assign)
                for t in node.targets if isinstance(t, ast.Name)}
    out: dict[str, str] = {}
    for node in ast.walk(tree):
        if (isinstance(node, ast.Call) and getattr(node.func, "id", None) == "lazy_exports"
                and len(node.args) == 2):
            table = node.args[1]
            if isinstance(table, ast.Name):
                table = assigned.get(table.id)
            if isinstance(table, ast.Dict):
                out.update({k.value: v.value for k, v in zip(table.keys, table.values)
                            if isinstance(k, ast.Constant) and isinstance(v, ast.Constant)})
    return out


def import_graph(pkg: Path = PKG) -> dict[str, set[str]]:
    """``module → {modules of the package it imports}`` over every import statement of every module under
    ``pkg`` (``qsim/``); imports of other packages are left out."""
    src = _sources(pkg)
    modules = set(src)
    packages = {m for m, (p, _) in src.items() if p.name == "__init__.py"}
    lazy = {m: _lazy_table(src[m][1]) for m in packages}

    def known(name: str) -> str | None:  # the longest prefix of ``name`` that is a qsim module
        parts = name.split(".")
        for i in range(len(parts), 0, -1):
            if ".".join(parts[:i]) in modules:
                return ".".join(parts[:i])
        return None

    graph: dict[str, set[str]] = {m: set() for m in modules}
    for mod, (path, tree) in src.items():
        here = mod if mod in packages else mod.rpartition(".")[0]  # the package relative imports start from
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                targets = [known(a.name) for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = here.split(".")[: len(here.split(".")) - node.level + 1]
                    base = ".".join(base + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                targets = []
                for a in node.names:
                    sub = f"{base}.{a.name}"
                    if sub in modules:
                        targets.append(sub)
                    elif a.name in lazy.get(base, {}):
                        targets.append(known(lazy[base][a.name]))
                    else:
                        targets.append(known(base))
            else:
                continue
            graph[mod].update(t for t in targets if t is not None and t != mod)
    return graph


def strongly_connected(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan's algorithm), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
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
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _a_cycle(graph: dict[str, set[str]], comp: list[str]) -> list[str]:
    """One circle through the component's first module, as ``[a, b, …, a]`` (breadth-first, so the shortest)."""
    start, members = comp[0], set(comp)
    prev = {start: None}
    queue = [start]
    while queue:
        v = queue.pop(0)
        for w in sorted(graph[v] & members):
            if w == start:
                path = [v]
                while prev[path[-1]] is not None:
                    path.append(prev[path[-1]])
                return [*reversed(path), start]
            if w not in prev:
                prev[w] = v
                queue.append(w)
    return comp


def test_the_graph_reader_resolves_every_form_of_import(tmp_path):
    """A small package with each form: module level and function-local, ``import a.b``, ``from a import
    submodule``, ``from a import name`` (the package itself), a lazily exported name (its module), relative
    imports, and an import of another package (not an edge)."""
    files = {
        "pk/__init__.py": "from pk._lazy import lazy_exports\n"
                          "__getattr__, __dir__ = lazy_exports(__name__, {'Thing': 'pk.deep.thing'})\n",
        "pk/_lazy.py": "",
        "pk/a.py": "import os\nimport pk.sub.b\n\ndef f():\n    from pk import c\n    from pk import Thing\n",
        "pk/c.py": "from pk import VERSION\nfrom .sub import b as bee\nfrom . import a\n",
        "pk/sub/__init__.py": "from .b import x\n",
        "pk/sub/b.py": "from .. import c\nx = 1\n",
        "pk/deep/__init__.py": "",
        "pk/deep/thing.py": "class C:\n    def m(self):\n        from ..sub.b import x\n",
    }
    for name, text in files.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(text)
    g = import_graph(tmp_path / "pk")
    assert g == {
        "pk": {"pk._lazy"},
        "pk._lazy": set(),
        "pk.a": {"pk.sub.b", "pk.c", "pk.deep.thing"},
        "pk.c": {"pk", "pk.sub.b", "pk.a"},
        "pk.sub": {"pk.sub.b"},
        "pk.sub.b": {"pk.c"},
        "pk.deep": set(),
        "pk.deep.thing": {"pk.sub.b"},
    }, g
    comp = ["pk.a", "pk.c", "pk.deep.thing", "pk.sub.b"]  # a → c → a, a → sub.b → c, a → deep.thing → sub.b
    assert strongly_connected(g) == [comp]
    assert _a_cycle(g, comp) == ["pk.a", "pk.c", "pk.a"]  # the shortest circle through the first module


def test_the_graph_of_qsim_sees_function_local_and_lazy_imports():
    g = import_graph()
    assert len(g) > 60, f"only {len(g)} modules found under qsim/"
    assert "qsim.runner" in g["qsim.cli"], sorted(g["qsim.cli"])  # function-local, in _cmd_run
    assert "qsim.interrupts" in g["qsim.cli"], sorted(g["qsim.cli"])  # ``from qsim import interrupts``
    # ``from qsim.plant import MujocoPlant`` (lazy) is an import of qsim.plant.mujoco_plant
    assert {"qsim.plant.mujoco_plant", "qsim.plant"} <= g["qsim.campaign.worker"], sorted(g["qsim.campaign.worker"])
    assert all(m.startswith("qsim") for targets in g.values() for m in targets)


def test_no_import_circle_in_qsim():
    g = import_graph()
    comps = strongly_connected(g)
    new = [c for c in comps if frozenset(c) not in KNOWN]
    msg = "\n".join(f"  {' -> '.join(_a_cycle(g, c))}   (component: {', '.join(c)})" for c in new)
    assert not new, f"import circles in qsim/ (each line one circle; break it or, if owned elsewhere, list it " \
                    f"in KNOWN):\n{msg}"
    stale = KNOWN - {frozenset(c) for c in comps}
    assert not stale, f"KNOWN lists circles that are gone, delete them: {[sorted(s) for s in stale]}"


def test_the_library_never_imports_the_cli_layer():
    g = import_graph()
    assert CLI_LAYER <= set(g), f"CLI_LAYER names missing modules: {sorted(CLI_LAYER - set(g))}"
    bad = sorted(f"{m} -> {t}" for m, targets in g.items() if m not in CLI_LAYER for t in targets & CLI_LAYER)
    assert not bad, f"library modules import the CLI layer: {bad}"


def test_only_the_cli_layer_uses_argparse():
    users = sorted(m for m, (p, tree) in _sources().items()
                   if any(isinstance(n, (ast.Import, ast.ImportFrom)) and "argparse" in
                          ([a.name for a in n.names] if isinstance(n, ast.Import) else [n.module])
                          for n in ast.walk(tree)))
    assert set(users) <= CLI_LAYER, f"argparse imported outside the CLI layer: {sorted(set(users) - CLI_LAYER)}"

"""The import graph of flockzoo is acyclic: data flows one way between modules.

The graph is read from the source with ``ast``: an edge A -> B for every ``import`` / ``from``
statement in A that names flockzoo module B (``from pkg import sub`` names ``pkg.sub``).
Imports under ``if TYPE_CHECKING:`` are not edges (they never run). Imports inside functions
("lazy" imports) are edges too: a cycle that is only held open by a lazy import is still a
cycle. The few lazy edges that do close a cycle today are listed in ``KNOWN_LAZY_CYCLE_EDGES``
with the reason; anything else that closes a cycle fails the test.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import flockzoo

PACKAGE = Path(flockzoo.__file__).parent

KNOWN_LAZY_CYCLE_EDGES: dict[tuple[str, str], str] = {}


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = ["flockzoo", *path.relative_to(PACKAGE).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _is_type_checking(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def _edges(modules: dict[str, Path]) -> tuple[set[tuple[str, str]], set[tuple[str, str]]]:
    """(top-level edges, lazy edges) between flockzoo modules."""
    top: set[tuple[str, str]] = set()
    lazy: set[tuple[str, str]] = set()

    def visit(module: str, package: str, node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if _is_type_checking(child):
                continue
            names: list[str] = []
            if isinstance(child, ast.Import):
                names = [alias.name for alias in child.names]
            elif isinstance(child, ast.ImportFrom):
                base = child.module or ""
                if child.level:
                    parts = package.split(".")[: len(package.split(".")) - child.level + 1]
                    base = ".".join([*parts, *([child.module] if child.module else [])])
                names = [
                    f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base
                    for alias in child.names
                ]
            for name in names:
                if name in modules and name != module:
                    (lazy if in_function else top).add((module, name))
            nested = in_function or isinstance(
                child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda
            )
            visit(module, package, child, nested)

    for module, path in modules.items():
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        visit(module, package, ast.parse(path.read_text(), str(path)), False)
    return top, lazy


def _cycle(edges: set[tuple[str, str]]) -> list[str] | None:
    """One cycle of the directed graph, or None."""
    graph: dict[str, list[str]] = {}
    for a, b in sorted(edges):
        graph.setdefault(a, []).append(b)
    state: dict[str, int] = {}  # 1 on the stack, 2 done
    stack: list[str] = []

    def dfs(v: str) -> list[str] | None:
        state[v] = 1
        stack.append(v)
        for w in graph.get(v, []):
            if state.get(w) == 1:
                return [*stack[stack.index(w) :], w]
            if w not in state and (found := dfs(w)):
                return found
        stack.pop()
        state[v] = 2
        return None

    for v in sorted(graph):
        if v not in state and (found := dfs(v)):
            return found
    return None


def test_module_level_imports_are_acyclic():
    top, _ = _edges(_modules())
    assert len(top) > 50  # the graph was actually read
    assert _cycle(top) is None, " -> ".join(_cycle(top) or [])


def test_no_cycle_through_lazy_imports_except_the_documented_ones():
    top, lazy = _edges(_modules())
    allowed = set(KNOWN_LAZY_CYCLE_EDGES)
    assert allowed <= lazy, f"stale KNOWN_LAZY_CYCLE_EDGES: {sorted(allowed - lazy)}"
    cycle = _cycle((top | lazy) - allowed)
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_the_two_former_cycles_have_leaf_modules():
    top, lazy = _edges(_modules())
    everything = top | lazy
    for a, b in [
        ("flockzoo.evaluation.distributed", "flockzoo.evaluation.sweep"),
        ("flockzoo.evaluation.cells", "flockzoo.evaluation.sweep"),
        ("flockzoo.evaluation.cells", "flockzoo.evaluation.distributed"),
        ("flockzoo.training.distributed", "flockzoo.training.builders"),
        ("flockzoo.training.envs", "flockzoo.training.builders"),
        ("flockzoo.training.envs", "flockzoo.training.distributed"),
    ]:
        assert (a, b) not in everything, f"{a} imports {b}"


@pytest.mark.slow
def test_every_module_imports_in_a_fresh_interpreter():
    """Every module imports, whatever came first: a fresh interpreter imports them all in
    name order and another in reverse order (one interpreter per module would be slow); a
    module whose optional third-party dependency is absent is skipped."""
    modules = sorted(_modules())
    script = (
        "import importlib, sys\n"
        f"for name in {modules!r}:\n"
        "    try:\n"
        "        importlib.import_module(name)\n"
        "    except ImportError as error:\n"
        "        missing = getattr(error, 'name', None) or ''\n"
        "        if missing.startswith('flockzoo') or 'partially initialized' in str(error):\n"
        "            raise\n"
        "        print('skipped', name, error, file=sys.stderr)\n"
        "print('ok')\n"
    )
    for order in (script, script.replace(f"{modules!r}", f"{modules[::-1]!r}")):
        done = subprocess.run(
            [sys.executable, "-c", order], capture_output=True, text=True, timeout=240
        )
        assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-3000:]


def _is_private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _private_uses(module: str, package: str, tree: ast.AST, modules: set[str]) -> list[str]:
    """Every use in `module` of an underscore-prefixed name that another flockzoo module
    defines: `from flockzoo.x import _name`, and `x._name` on a name bound to module x.

    A private *module* (`from flockzoo.sim import _lidar_kernels`) is not a private name: its
    owner imports it, and the names it exports carry no underscore.
    """
    found: list[str] = []
    bound: dict[str, str] = {}  # local name -> the flockzoo module it is bound to

    def absolute(node: ast.ImportFrom) -> str:
        if not node.level:
            return node.module or ""
        parts = package.split(".")[: len(package.split(".")) - node.level + 1]
        return ".".join([*parts, *([node.module] if node.module else [])])

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "flockzoo":
                    if alias.asname:
                        bound[alias.asname] = alias.name
                    else:
                        bound["flockzoo"] = "flockzoo"
        elif isinstance(node, ast.ImportFrom):
            base = absolute(node)
            if base.split(".")[0] != "flockzoo":
                continue
            for alias in node.names:
                target = f"{base}.{alias.name}"
                if target in modules:
                    bound[alias.asname or alias.name] = target
                elif _is_private(alias.name) and base != module:
                    found.append(f"{module}:{node.lineno} imports {alias.name} from {base}")

    def dotted(node: ast.AST) -> str | None:
        if isinstance(node, ast.Name):
            return bound.get(node.id)
        if isinstance(node, ast.Attribute) and (head := dotted(node.value)):
            return f"{head}.{node.attr}"
        return None

    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and _is_private(node.attr):
            owner = dotted(node.value)
            if owner in modules and owner != module and f"{owner}.{node.attr}" not in modules:
                found.append(f"{module}:{node.lineno} uses {owner}.{node.attr}")
    return found


def test_no_module_uses_another_modules_private_names():
    """An underscore name is private to the module that defines it: no other flockzoo module
    imports it or reaches it as an attribute (a kernel that two modules need gets a public
    name in its own module)."""
    modules = _modules()
    names = set(modules)
    found = []
    for module, path in modules.items():
        package = module if path.name == "__init__.py" else module.rpartition(".")[0]
        found += _private_uses(module, package, ast.parse(path.read_text(), str(path)), names)
    assert not found, "\n".join(found)


def test_the_private_name_check_sees_each_form():
    names = {"flockzoo", "flockzoo.sim", "flockzoo.sim.path", "flockzoo.sim._lidar_kernels"}
    source = (
        "import flockzoo.sim.path\n"
        "import flockzoo.sim.path as p\n"
        "from flockzoo.sim import path, _lidar_kernels\n"
        "from flockzoo.sim.path import _kernel, public\n"
        "from .path import _relative\n"
        "p._a, path._b, flockzoo.sim.path._c, _lidar_kernels.fine, path.__doc__\n"
    )
    found = _private_uses("flockzoo.sim.world", "flockzoo.sim", ast.parse(source), names)
    assert [line.split(" ", 1)[1] for line in found] == [
        "imports _kernel from flockzoo.sim.path",
        "imports _relative from flockzoo.sim.path",
        "uses flockzoo.sim.path._a",
        "uses flockzoo.sim.path._b",
        "uses flockzoo.sim.path._c",
    ]


def test_building_a_map_never_reaches_the_stepping_core():
    """`flockzoo.sim.build` makes the map a `BatchedFlock` steps on; nothing it imports,
    directly or through others, leads back to `flockzoo.batched`."""
    top, lazy = _edges(_modules())
    graph: dict[str, set[str]] = {}
    for a, b in top | lazy:
        graph.setdefault(a, set()).add(b)
    seen, todo = set(), ["flockzoo.sim.build"]
    while todo:
        for nxt in graph.get(todo.pop(), ()):
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    assert "flockzoo.batched" not in seen
    assert "flockzoo.sim.build" in graph.get("flockzoo.batched", set())

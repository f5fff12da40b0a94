"""The import rules of inspect_cli/ as a test, from the source (imports inside functions included).

Imports point one way (cli -> pipeline -> stages -> camera/geometry/io); a lazy import that hides a cycle
is still a cycle. No stage imports the simulator or test code.
"""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "inspect_cli"
# The simulator is a stage of its own; only the commands that simulate and the demo may call it.
MAY_IMPORT_SIMULATOR = ("inspect_cli.simulate", "inspect_cli.cli", "inspect_cli.pipeline")


def _modules() -> dict[str, Path]:
    mods = {}
    for f in PKG.rglob("*.py"):
        parts = list(f.relative_to(PKG.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        mods[".".join(parts)] = f
    return mods


def _resolve(name: str, mods: dict[str, Path]) -> str | None:
    """The module of ours that ``import name`` loads (a name inside a module resolves to that module)."""
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


def import_graph() -> dict[str, set[str]]:
    """Module -> the modules of inspect_cli it imports anywhere in its source (parent packages not implied)."""
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, f in mods.items():
        is_pkg = f.name == "__init__.py"
        for node in ast.walk(ast.parse(f.read_text(), str(f))):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = mod.split(".")
                    base = base[: len(base) - node.level + (1 if is_pkg else 0)]
                    prefix = ".".join(base + ([node.module] if node.module else []))
                else:
                    prefix = node.module or ""
                # `from pkg import sub` loads pkg.sub when sub is a module, else a name in pkg.
                targets = [f"{prefix}.{a.name}" for a in node.names]
            for t in targets:
                if t.split(".")[0] == "tests":
                    graph[mod].add("tests")
                r = _resolve(t, mods)
                if r and r != mod:
                    graph[mod].add(r)
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle as a list of modules (first == last), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m: str) -> list[str] | None:
        state[m] = 1
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                return stack[stack.index(n) :] + [n]
            if n not in state and (c := visit(n)):
                return c
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (c := visit(m)):
            return c
    return None


def test_find_cycle_finds_a_lazy_cycle():
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert find_cycle(g) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_graph_sees_imports_inside_functions():
    g = import_graph()
    # pipeline imports its stages inside functions only; the graph must still see them.
    assert "inspect_cli.survey.run" in g["inspect_cli.pipeline"]


def test_no_import_cycle():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle or [])


def test_no_stage_imports_the_simulator_or_tests():
    bad = []
    for mod, deps in import_graph().items():
        if "tests" in deps:
            bad.append(f"{mod} imports tests")
        if not mod.startswith(MAY_IMPORT_SIMULATOR):
            bad += [f"{mod} imports {d}" for d in deps if d.startswith("inspect_cli.simulate")]
    assert not bad, "; ".join(bad)


def test_the_cli_does_not_import_dask():
    """`inspect --help` stays fast and works without the cluster extra: Dask is imported only for --scheduler."""
    import subprocess
    import sys

    code = (
        "import sys, inspect_cli.cli.main\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')]\n"
        "print(' '.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""

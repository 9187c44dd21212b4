"""The shape of the tree: no import cycles, dependencies pointing one way."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: source folder -> the package it ships as (pyproject's package-dir)
PACKAGES = {"nomj": "nomj", "controllers": "nomj.controllers", "eval": "nomj.eval", "scenes": "nomj.scenes"}


def modules() -> dict[str, Path]:
    out = {}
    for folder, pkg in PACKAGES.items():
        for path in (ROOT / folder).rglob("*.py"):
            rel = path.relative_to(ROOT / folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            out[".".join([pkg, *parts])] = path
    return out


def is_package(path: Path) -> bool:
    return path.name == "__init__.py"


def imports(name: str, path: Path, known: set[str]) -> set[str]:
    """Every nomj module ``name`` imports, at module level or inside a function (a lazy import
    that closes a cycle is still a cycle)."""
    package = name if is_package(path) else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # `from pkg import submodule` imports the submodule; `from pkg import name`, the package
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod for a in node.names]
        else:
            continue
        for t in targets:
            while t and t not in known:
                t = t.rpartition(".")[0]
            if t and t != name:
                found.add(t)
    return found


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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

    for v in graph:
        if v not in index:
            visit(v)
    return out


def graph() -> dict[str, set[str]]:
    mods = modules()
    known = set(mods)
    g = {}
    for name, path in mods.items():
        # a package's __init__ that imports its own submodules depends on them: importing the
        # package runs them, so a submodule's import of a module that imports the package is a cycle
        g[name] = imports(name, path, known)
    return g


def test_the_cycle_finder_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_the_import_walker_resolves_relative_and_lazy_imports(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("from .spec import X\n\ndef f():\n    from nomj.problems import make\n    import nomj.sim.scene\n")
    known = {"nomj.eval.spec", "nomj.problems", "nomj.sim", "nomj.sim.scene", "nomj.eval.m"}
    assert imports("nomj.eval.m", src, known) == {"nomj.eval.spec", "nomj.problems", "nomj.sim.scene"}


def test_a_package_depends_on_the_submodules_its_init_imports():
    """Importing a package runs its __init__, so its imports of its own submodules are edges: a
    submodule importing a module that imports the package is a cycle the graph must see."""
    g = graph()
    assert "nomj.problems.registry" in g["nomj.problems"]
    assert "nomj.problems.bumps" in g["nomj.problems"]


def test_no_module_imports_one_that_imports_it_back():
    found = cycles(graph())
    assert not found, "import cycles: " + "; ".join(" <-> ".join(c) for c in found)


def test_dependencies_point_one_way():
    """problems -> operators/solvers -> planners -> controllers, sim -> eval -> the front ends (the
    CLI, the Gym envs: nomj.envs and the RL wrapper and its training on it, nomj.rl): nothing
    imports the evaluation layer or a front end from below it, and the problems import none of the
    layers above them."""
    order = ["nomj.problems", "nomj.operators", "nomj.solvers", "nomj.planners", "nomj.controllers", "nomj.sim"]
    front = ("nomj.cli", "nomj.envs", "nomj.rl", "nomj.__main__")

    def is_front(m: str) -> bool:  # a front end's package (nomj.cli) and its every module
        return any(m == f or m.startswith(f + ".") for f in front)

    g = graph()
    assert len(g) > 40 and "nomj.problems" in g["nomj.solvers"]  # the walk sees the tree
    bad = []
    for name, deps in g.items():
        if name.startswith("nomj.eval") or is_front(name):
            continue
        for d in deps:
            if d.startswith("nomj.eval") or is_front(d):
                bad.append(f"{name} -> {d}")
        if name.startswith("nomj.problems"):
            bad += [f"{name} -> {d}" for d in deps if any(d.startswith(o) for o in order[1:])]
    assert not bad, "imports against the layering: " + ", ".join(sorted(bad))


def test_the_api_types_sit_below_the_controllers():
    """One door: nomj's controllers and the step loop take their types from nomj.api.types, which
    imports no controller or evaluation code and not the door itself (nomj.api builds controllers);
    of the sim it reads only the robot's model (nomj.sim.scene, nomj.sim.tracking), lazily."""
    g, mods = graph(), modules()
    loop = {"nomj.sim.simulation", "nomj.sim.driver", "nomj.sim.handoff", "nomj.sim.runfolder"}
    for name in [n for n in g if n.startswith("nomj.controllers.")]:
        assert not g[name] & loop, f"{name} reaches into the step loop: {sorted(g[name] & loop)}"
        if "Action(" in mods[name].read_text():  # a controller that answers: its types from the door
            assert "nomj.api.types" in g[name], name
    bad = [d for d in g["nomj.api.types"] if d.startswith(("nomj.controllers", "nomj.eval", "nomj.api"))]
    bad += [
        d for d in g["nomj.api.types"] if d.startswith("nomj.sim") and d not in ("nomj.sim.scene", "nomj.sim.tracking")
    ]
    assert not bad, bad

"""The package's floors: every import of a multion module points down (docs/architecture.md, the layout).

core <- sim, agents, losses, metrics <- train <- experiments <- cli. ``agents`` may import
``sim`` types; ``sim``, ``agents``, ``losses`` and ``metrics`` may import each other's registries
but never a floor above them. Imports inside functions count the same as module-level ones.
"""

from __future__ import annotations

import ast
import warnings
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "multion"

#: Floor of each top-level part; a module may import parts on its own floor or below.
FLOORS = {
    "core": 0,
    "pretrained": 0,  # data (weights files and their index): imports nothing of multion
    "sim": 1,
    "agents": 1,
    "losses": 1,
    "metrics": 1,
    "train": 2,
    "experiments": 3,
    "cli": 4,
}
#: Modules directly in multion/ (the package's own ``__init__`` and ``__main__``).
TOP_LEVEL = {"__init__": 0, "__main__": 4}
MAX_LINES = 650


def _part(module: str) -> str:
    """``multion.sim.envs.env`` -> ``sim``; ``multion`` -> ``__init__``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _floor(part: str) -> int:
    if part in FLOORS:
        return FLOORS[part]
    return TOP_LEVEL[part]


def _module_name(path: Path, package: Path = PACKAGE) -> str:
    rel = path.relative_to(package.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__" and len(parts) > 1:
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path, package: Path = PACKAGE):
    """(line, imported multion module) for every import statement of ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    me = _module_name(path, package)
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.split(".")[0] == "multion":
                    yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against this module's package
                base = me.split(".")
                if path.name != "__init__.py":
                    base = base[:-1]
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.split(".")[0] == "multion":
                if mod == "multion":  # from multion import sim
                    for alias in node.names:
                        yield node.lineno, f"multion.{alias.name}"
                else:
                    yield node.lineno, mod


def _package_files():
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def test_the_walk_sees_the_package():
    files = _package_files()
    assert len(files) > 40
    parts = {_part(_module_name(p)) for p in files}
    assert set(FLOORS) <= parts, f"missing parts: {set(FLOORS) - parts}"


def test_imports_point_down_only():
    upward = []
    for path in _package_files():
        me = _module_name(path)
        mine = _floor(_part(me))
        for line, target in _imports(path):
            theirs = _floor(_part(target))
            if theirs > mine:
                upward.append(f"{path.relative_to(PACKAGE.parent)}:{line} imports {target} (floor {theirs} > {mine})")
    assert not upward, "imports that point up:\n" + "\n".join(upward)


#: Inside ``multion.sim``: the world (its own modules and ``render``) at the bottom, then the
#: episodes, the task and the envs (multion/sim/__init__.py).
SIM_FLOORS = {"episodes": 1, "task": 2, "envs": 3}


def _sim_floor(module: str):
    """Floor of a ``multion.sim`` module inside sim (0: the world), None outside sim."""
    parts = module.split(".")
    if parts[:2] != ["multion", "sim"]:
        return None
    return SIM_FLOORS.get(parts[2], 0) if len(parts) > 2 else 0


def _upward_in_sim(package: Path = PACKAGE):
    found = []
    for path in sorted(p for p in package.rglob("*.py") if "__pycache__" not in p.parts):
        mine = _sim_floor(_module_name(path, package))
        if mine is None:
            continue
        for line, target in _imports(path, package):
            theirs = _sim_floor(target)
            if theirs is not None and theirs > mine:
                found.append(
                    f"{path.relative_to(package.parent)}:{line} imports {target} (sim floor {theirs} > {mine})"
                )
    return found


def test_inside_sim_imports_point_down_only():
    """The world never imports the episodes, the task or the envs; episodes never the task; the
    task never the envs."""
    assert _upward_in_sim() == []


def test_the_sim_check_sees_the_world_importing_the_task(tmp_path):
    fake = tmp_path / "multion"
    (fake / "sim" / "task").mkdir(parents=True)
    (fake / "sim" / "navigation.py").write_text("def f():\n    from multion.sim.task.oracle import OracleMaps\n")
    (fake / "sim" / "task" / "oracle.py").write_text("from multion.sim.envs.env import make_vector_env\n")
    (fake / "sim" / "task" / "labels.py").write_text("from multion.sim.episodes.episode import Episode\n")
    assert _upward_in_sim(fake) == [
        "multion/sim/navigation.py:2 imports multion.sim.task.oracle (sim floor 2 > 0)",
        "multion/sim/task/oracle.py:1 imports multion.sim.envs.env (sim floor 3 > 2)",
    ]


def test_the_check_catches_upward_imports(tmp_path):
    """The walk itself: a core module importing the trainer inside a function, and a relative
    import from sim up into cli, are both seen with their floors."""
    fake = tmp_path / "multion"
    (fake / "core").mkdir(parents=True)
    (fake / "sim").mkdir()
    bad = fake / "core" / "bad.py"
    bad.write_text("import os\n\ndef f():\n    from multion.train.trainer import Trainer\n")
    rel = fake / "sim" / "rel.py"
    rel.write_text("from ..cli import schema\n")
    assert list(_imports(bad, fake)) == [(4, "multion.train.trainer")]
    assert list(_imports(rel, fake)) == [(1, "multion.cli")]
    assert _floor(_part("multion.train.trainer")) > _floor(_part(_module_name(bad, fake)))
    assert _floor(_part("multion.cli")) > _floor(_part(_module_name(rel, fake)))


def test_long_modules_are_named():
    """A module over MAX_LINES is a hint, not a rule: it is named in a warning, and split where a
    concept ends (docs/architecture.md), never to fit a line count."""
    long = {
        str(p.relative_to(PACKAGE.parent)): n
        for p in _package_files()
        if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES
    }
    for name, n in sorted(long.items()):
        warnings.warn(f"{name} has {n} lines (over {MAX_LINES}): does it hold more than one concept?", stacklevel=1)


def _import_graph(package: Path = PACKAGE):
    """``{module: {multion modules it imports}}`` (imports inside functions included; an import of
    ``multion.a.b.name`` counts as one of the module ``multion.a.b``)."""
    files = sorted(p for p in package.rglob("*.py") if "__pycache__" not in p.parts)
    mods = {_module_name(p, package): p for p in files}
    graph = {m: set() for m in mods}
    for m, p in mods.items():
        for imp in _imported_modules(p, package):
            while imp and imp not in mods:
                imp = imp.rpartition(".")[0]
            if imp and imp != m:
                graph[m].add(imp)
    return graph


def _imported_modules(path: Path, package: Path):
    """``_imports`` with ``from package import module`` read as an import of ``package.module``."""
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    names = {}  # line -> imported names of a from-import
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            names.setdefault(node.lineno, []).extend(a.name for a in node.names)
    for line, mod in _imports(path, package):
        yield mod
        for n in names.get(line, []):
            yield f"{mod}.{n}"


def _cycles(graph):
    """The import circles of ``graph``: its strongly connected components of more than one module."""
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v):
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
                found.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_two_modules_import_each_other():
    """No import circle, through function-level imports too: two modules that need each other are
    one concept cut in the wrong place (docs/architecture.md, rule 15)."""
    assert _cycles(_import_graph()) == []


def test_the_cycle_check_sees_a_circle(tmp_path):
    fake = tmp_path / "multion"
    (fake / "sim").mkdir(parents=True)
    (fake / "__init__.py").write_text("")
    (fake / "sim" / "__init__.py").write_text("")
    (fake / "sim" / "a.py").write_text("from multion.sim.b import x\n")
    (fake / "sim" / "b.py").write_text("def f():\n    from multion.sim import c\n")
    (fake / "sim" / "c.py").write_text("from .a import y\n")
    assert _cycles(_import_graph(fake)) == [["multion.sim.a", "multion.sim.b", "multion.sim.c"]]


def _private_imports(package: Path = PACKAGE):
    """``path:line imports module._name`` for every private name one module takes from another."""
    found = []
    for path in sorted(p for p in package.rglob("*.py") if "__pycache__" not in p.parts):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "multion":
                for alias in node.names:
                    if alias.name.startswith("_") and not alias.name.startswith("__"):
                        where = f"{path.relative_to(package.parent)}:{node.lineno}"
                        found.append(f"{where} imports {node.module}.{alias.name}")
    return found


def test_no_module_imports_another_modules_private_names():
    """A private name another module needs is part of an interface: make it public, or the two
    modules are one concept (docs/architecture.md, rule 15)."""
    assert _private_imports() == []


def test_the_private_import_check_sees_one(tmp_path):
    fake = tmp_path / "multion"
    fake.mkdir()
    (fake / "a.py").write_text("def _helper():\n    pass\n")
    (fake / "b.py").write_text("from multion.a import _helper, __version__\n")
    assert _private_imports(fake) == ["multion/b.py:1 imports multion.a._helper"]

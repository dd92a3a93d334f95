"""The layout of the code, checked from its import statements (read with :mod:`ast`, nothing
is executed except where a check imports a module on purpose).

* no import cycle among the ``wmrjax`` modules: neither with the module-level imports
  (what runs at import time) nor with every import, including those inside functions (a
  lazy import still makes two modules depend on each other);
* the library never imports the programs (``tuning``), nor do the notebooks;
* ``argparse`` only in the command-line part (``wmrjax/cli``) and the program
  ``wmrjax/simulate.py``;
* no private name (``_x``) imported from another module; a private module ``pkg/_m.py`` is
  imported only from inside ``pkg``;
* the folders a newcomer looks for exist and hold what their names say;
* the flat import paths of before 0.2 still work, with a ``DeprecationWarning``;
* no program imports another program (``tuning/*.py`` with a ``main``).

``from pkg import name`` counts as importing ``pkg.name`` when that is a submodule, else as
importing ``pkg``. Importing ``a.b.c`` runs ``a/__init__`` and ``a/b/__init__`` too, but those
are not counted as edges: every module would otherwise sit in a cycle with ``wmrjax/__init__``.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import importlib
import json
import sys
import warnings
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = "wmrjax"

#: Modules of the library that may import argparse: the command-line part and the program.
ARGPARSE_ALLOWED = ("wmrjax.cli", "wmrjax.simulate")

#: (importer, third-party module) pairs allowed to reach into a private module.
#: wmrjax.runtime.cpu_codegen must know whether JAX's backends have started (XLA reads
#: XLA_FLAGS once, when they start): only jax._src.xla_bridge.backends_are_initialized
#: tells without starting them (jax.extend.backend has backends(), which starts them).
PRIVATE_THIRD_PARTY_ALLOWED = {("wmrjax.runtime.cpu_codegen", "jax._src")}

#: Folder or module -> public names a newcomer expects there (defined in that folder).
LANDMARKS = {
    "wmrjax.plant.dynamics": ("state_derivative", "accelerations", "mass_matrix"),
    "wmrjax.plant.params": ("RobotParams",),
    "wmrjax.plant.actuators": ("Actuators",),
    "wmrjax.plant.paths": ("read_path_csv", "check_path"),
    "wmrjax.robots": ("Robot", "load_robot", "robot_reference", "robot_gains"),
    "wmrjax.plant.reference": ("paper_reference", "get_reference"),
    "wmrjax.sensing": ("Sensing", "SensorSuite", "Encoders", "Gyro", "PositionFix", "EKF",
                       "AlphaBeta", "PassThrough"),
    "wmrjax.sim.rollout": ("rollout", "rk4_step", "make_time_grid"),
    "wmrjax.controllers": ("get_controller", "CONTROLLERS", "FeedbackLinearization",
                           "SlidingModeController", "FuzzySlidingModeController"),
    "wmrjax.fuzzy.engine": ("MamdaniEngine",),
    "wmrjax.uncertainty.scenarios": ("Scenario", "get_scenario"),
    "wmrjax.montecarlo": ("evaluate", "ensemble_rollout"),
    "wmrjax.tune": ("tune", "TuneConfig", "pareto_front"),
    "wmrjax.tune.pareto": ("pareto_front", "ParetoResult"),
    "wmrjax.plots.pareto": ("pareto_figure",),
    "wmrjax.analysis.metrics": ("summarise",),
    "wmrjax.io.tables": ("trajectory_table", "write_trajectory_csv"),
    "wmrjax.plots.trajectory": ("plot_trajectory",),
}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


@functools.cache
def modules(package: str = LIBRARY) -> dict[str, Path]:
    """Every module of ``package`` (a folder under the repository root) by dotted name."""
    return {_module_name(p): p for p in sorted((ROOT / package).rglob("*.py"))
            if "__pycache__" not in p.parts}


@dataclasses.dataclass(frozen=True)
class Import:
    """One imported thing: ``target`` is the module it resolves to, ``name`` the name taken
    from it (``None`` for ``import x``), ``lazy`` whether the statement is inside a function."""

    importer: str
    target: str
    name: str | None
    line: int
    lazy: bool
    where: str

    def __str__(self) -> str:
        what = f"from {self.target} import {self.name}" if self.name else f"import {self.target}"
        return f"{self.where}:{self.line}: {what}" + (" (in a function)" if self.lazy else "")


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


def _base_of_relative(importer: str, is_package: bool, level: int, module: str | None) -> str:
    parts = importer.split(".")
    if not is_package:
        parts = parts[:-1]
    if level > 1:
        parts = parts[: len(parts) - (level - 1)]
    return ".".join([*parts, *([module] if module else [])])


def parse_imports(tree: ast.AST, importer: str, where: str, is_package: bool = False,
                  known: frozenset[str] = frozenset()) -> list[Import]:
    """Every import statement of ``tree`` (also in functions and classes; not under
    ``if TYPE_CHECKING``). A ``from`` name is resolved to a submodule when ``known`` (the
    modules of the repository) holds ``module.name``."""
    out: list[Import] = []

    def visit(node: ast.AST, lazy: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child.test):
                for sub in child.orelse:
                    visit_stmt(sub, lazy)
                continue
            visit_stmt(child, lazy)

    def visit_stmt(child: ast.AST, lazy: bool) -> None:
        if isinstance(child, ast.Import):
            for alias in child.names:
                out.append(Import(importer, alias.name, None, child.lineno, lazy, where))
        elif isinstance(child, ast.ImportFrom):
            base = (_base_of_relative(importer, is_package, child.level, child.module)
                    if child.level else child.module or "")
            for alias in child.names:
                sub = f"{base}.{alias.name}"
                if sub in known:
                    out.append(Import(importer, sub, None, child.lineno, lazy, where))
                else:
                    out.append(Import(importer, base, alias.name, child.lineno, lazy, where))
        else:
            inner = lazy or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef,
                                               ast.Lambda))
            visit(child, inner)

    visit(tree, False)
    return out


@functools.cache
def library_imports() -> tuple[Import, ...]:
    known = frozenset(modules(LIBRARY)) | frozenset(modules("tuning"))
    found: list[Import] = []
    for name, path in modules(LIBRARY).items():
        tree = ast.parse(path.read_text(), str(path))
        found += parse_imports(tree, name, str(path.relative_to(ROOT)),
                               path.name == "__init__.py", known)
    return tuple(found)


def statements(found: list[Import], note: dict[Import, str] | None = None) -> list[str]:
    """One line per import statement (the names it takes joined), for assert messages."""
    grouped: dict[tuple[str, int, str], list[Import]] = {}
    for e in found:
        grouped.setdefault((e.where, e.line, e.target), []).append(e)
    lines = []
    for (where, line, target), group in grouped.items():
        names = [e.name for e in group if e.name]
        what = f"from {target} import {', '.join(names)}" if names else f"import {target}"
        extra = note.get(group[0], "") if note else ""
        lines.append(f"{where}:{line}: {what}" + (" (in a function)" if group[0].lazy else "")
                     + (f"  ({extra})" if extra else ""))
    return lines


def _in(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def cycles(edges: list[Import]) -> list[list[str]]:
    """The strongly connected components with more than one module (or a self-import),
    each as a sorted list (Tarjan's algorithm)."""
    graph: dict[str, set[str]] = {}
    for e in edges:
        graph.setdefault(e.importer, set()).add(e.target)
        graph.setdefault(e.target, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    found: list[list[str]] = []

    def strong(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strong(w)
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
            if len(comp) > 1 or v in graph[v]:
                found.append(sorted(comp))

    limit = sys.getrecursionlimit()
    sys.setrecursionlimit(max(limit, 10 * len(graph) + 100))
    try:
        for v in sorted(graph):
            if v not in index:
                strong(v)
    finally:
        sys.setrecursionlimit(limit)
    return found


def _cycle_report(edges: list[Import]) -> str:
    lines = []
    for comp in cycles(edges):
        members = set(comp)
        lines.append("cycle: " + " <-> ".join(comp))
        lines += ["    " + ln for ln in statements(
            [e for e in edges if e.importer in members and e.target in members])]
    return "\n".join(lines)


def _internal(lazy: bool) -> list[Import]:
    lib = modules(LIBRARY)
    return [e for e in library_imports() if e.target in lib and (lazy or not e.lazy)]


def test_the_import_walker_resolves_what_python_does():
    src = ("import a.b\nfrom . import c\nfrom .d import e\nfrom .. import f\n"
           "def g():\n    from x import _y\n"
           "if TYPE_CHECKING:\n    import hidden\n")
    got = parse_imports(ast.parse(src), "p.q.m", "m.py",
                        known=frozenset({"p.q.c", "p.q.d", "p.f"}))
    assert [(i.target, i.name, i.lazy) for i in got] == [
        ("a.b", None, False), ("p.q.c", None, False), ("p.q.d", "e", False),
        ("p.f", None, False), ("x", "_y", True)]
    # A package's relative import starts from the package itself.
    got = parse_imports(ast.parse("from .m import n\n"), "p.q", "p/q/__init__.py",
                        is_package=True)
    assert [(i.target, i.name) for i in got] == [("p.q.m", "n")]
    loop = [Import("a", "b", None, 1, False, "a.py"), Import("b", "a", None, 1, True, "b.py"),
            Import("b", "c", None, 2, False, "b.py")]
    assert cycles(loop) == [["a", "b"]]
    assert cycles(loop[:1] + loop[2:]) == []


def test_no_import_cycle_at_import_time():
    edges = _internal(lazy=False)
    assert len({e.importer for e in edges}) > 20  # the walker sees the library
    report = _cycle_report(edges)
    assert not report, "module-level import cycles in wmrjax:\n" + report


def test_no_import_cycle_with_the_imports_inside_functions():
    report = _cycle_report(_internal(lazy=True))
    assert not report, ("import cycles in wmrjax, counting imports inside functions (each "
                        "listed edge is one statement):\n" + report)


def _imports_tuning(found: list[Import]) -> list[str]:
    return statements([e for e in found if _in(e.target, "tuning")])


def test_the_library_never_imports_the_programs():
    bad = _imports_tuning(list(library_imports()))
    bad += statements([e for e in library_imports() if _in(e.target, "wmrjax.simulate")])
    assert not bad, "wmrjax imports a program (tuning, wmrjax.simulate):\n" + "\n".join(bad)


def _notebook_code() -> list[tuple[str, str]]:
    """(where, source) of every notebook code cell and every cell-source file."""
    out = []
    for path in sorted((ROOT / "notebooks" / "_cells").glob("*.py")):
        out.append((str(path.relative_to(ROOT)), path.read_text()))
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        cells = json.loads(path.read_text())["cells"]
        for i, cell in enumerate(cells):
            if cell.get("cell_type") == "code":
                src = cell["source"]
                out.append((f"{path.relative_to(ROOT)} cell {i}",
                            "".join(src) if isinstance(src, list) else src))
    return out


def _python_lines(source: str) -> str:
    # IPython magics and shell escapes are not Python: blank them, keep the line numbers.
    return "\n".join("" if ln.lstrip().startswith(("%", "!")) else ln
                     for ln in source.splitlines())


def test_the_notebooks_never_import_the_programs():
    sources = _notebook_code()
    assert len(sources) > 4
    bad = []
    for where, src in sources:
        bad += _imports_tuning(parse_imports(ast.parse(_python_lines(src)), "__notebook__",
                                             where))
    assert not bad, "notebooks import tuning (the programs):\n" + "\n".join(bad)


def test_argparse_only_in_the_command_line_part():
    bad = statements([e for e in library_imports() if _in(e.target, "argparse")
                      and not any(_in(e.importer, a) for a in ARGPARSE_ALLOWED)])
    assert not bad, ("argparse imported outside wmrjax/cli and wmrjax/simulate.py:\n"
                     + "\n".join(bad))


def _private(part: str) -> bool:
    return part.startswith("_") and not (part.startswith("__") and part.endswith("__"))


def _private_package(module: str) -> str | None:
    """``pkg`` for a module ``pkg._m`` or ``pkg._m.x`` (its first private part), else None."""
    parts = module.split(".")
    for i, part in enumerate(parts):
        if _private(part):
            return ".".join(parts[:i])
    return None


def test_no_private_name_crosses_a_module_boundary():
    lib = modules(LIBRARY)
    bad = []
    for e in library_imports():
        if e.target == "__future__":
            continue
        if e.name is not None and _private(e.name):
            bad.append(f"{e}  (the private name {e.name})")
        if e.target not in lib:  # third party: no reaching into its private modules
            owner = _private_package(e.target)
            if owner is not None and not any(
                    e.importer == imp and _in(e.target, mod)
                    for imp, mod in PRIVATE_THIRD_PARTY_ALLOWED):
                bad.append(f"{e}  (a private module of {owner or e.target})")
    assert not bad, "private names imported from another module:\n" + "\n".join(bad)


def test_a_private_module_is_imported_only_from_its_package():
    lib = modules(LIBRARY)
    private = [m for m in lib if _private_package(m) is not None]
    assert private, "no private module found: the check would see nothing"
    bad = []
    for e in library_imports():
        owner = _private_package(e.target) if e.target in lib else None
        if owner is not None and not _in(e.importer, owner):
            bad.append(f"{e}  ({e.target} is private to {owner})")
    assert not bad, "private modules imported from outside their package:\n" + "\n".join(bad)


@pytest.mark.parametrize("where", sorted(LANDMARKS))
def test_the_folders_hold_what_they_say(where):
    parts = where.split(".")
    folder, file = ROOT.joinpath(*parts), ROOT.joinpath(*parts[:-1], parts[-1] + ".py")
    assert (folder / "__init__.py").is_file() or file.is_file(), (
        f"{where}: neither {folder.relative_to(ROOT)}/ nor {file.relative_to(ROOT)} exists")
    module = importlib.import_module(where)
    missing = [n for n in LANDMARKS[where] if not hasattr(module, n)]
    assert not missing, f"{where} lacks {', '.join(missing)}"
    for name in LANDMARKS[where]:
        obj = getattr(module, name)
        home = getattr(obj, "__module__", None)
        if home is not None:  # functions and classes: defined in this folder
            assert _in(home, where), f"{where}.{name} is defined in {home}, not under {where}"


def test_the_flat_paths_of_before_still_import_with_a_warning():
    from wmrjax._moved import MOVED

    assert "wmrjax.dynamics" in MOVED
    package = importlib.import_module(LIBRARY)
    for old, new in MOVED.items():
        attr = old.rsplit(".", 1)[1]
        had_module, had_attr = old in sys.modules, hasattr(package, attr)
        saved_module, saved_attr = sys.modules.pop(old, None), getattr(package, attr, None)
        try:
            with pytest.warns(DeprecationWarning, match=f"{old} has moved to {new}"):
                got = importlib.import_module(old)
            assert got is importlib.import_module(new), old
            assert got.__spec__.name == new
        finally:
            sys.modules.pop(old, None)
            if had_module:
                sys.modules[old] = saved_module
            if had_attr:
                setattr(package, attr, saved_attr)
            elif hasattr(package, attr):
                delattr(package, attr)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        importlib.import_module("wmrjax.plant.dynamics")  # the new path is quiet


def _programs() -> dict[str, ast.Module]:
    """``tuning`` modules that are programs: a top-level ``main`` or a ``__main__`` block."""
    out = {}
    for name, path in modules("tuning").items():
        tree = ast.parse(path.read_text(), str(path))
        for node in tree.body:
            if isinstance(node, ast.FunctionDef) and node.name == "main":
                out[name] = tree
            elif isinstance(node, ast.If) and "__main__" in ast.unparse(node.test):
                out[name] = tree
    return out


def test_no_program_imports_another_program():
    programs = _programs()
    assert {"tuning.montecarlo", "tuning.optimise", "tuning.benchmark"} <= set(programs)
    assert "tuning.bench_peers" not in programs  # a helper of the benchmark
    known = frozenset(modules("tuning"))
    found: dict[Import, str] = {}
    for name, tree in sorted(programs.items()):
        path = modules("tuning")[name]
        for e in parse_imports(tree, name, str(path.relative_to(ROOT)), False, known):
            hits = [p for p in programs if p != name and _in(e.target, p)]
            if hits:
                found[e] = f"{hits[0]} is a program"
    bad = statements(list(found), found)
    assert not bad, "programs importing other programs:\n" + "\n".join(bad)

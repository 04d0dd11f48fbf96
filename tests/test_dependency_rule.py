"""The dependency rule of docs/architecture.md, checked on the source (ast, no imports run).

* Domain packages (``sim``, ``experts``, ``data``, ``policy``, ``settings``, ``train``,
  ``evaluate``, ``analysis``, ``report``) never import a platform package (``store``, ``runners``, ``plan``,
  ``cli``, ``tasks``, ``dashboard``, ``api``, ``recipe``, ``testing``); neutral modules (``errors``,
  ``registry``, ``domains``, ``workdir``, …) import no package at all.
* ``tasks`` never imports ``runners``; ``store`` never imports ``tasks``, ``runners`` or ``cli``.
* No import cycles between packages (a package is a sub-package or a top-level module).
* No module imports a private name (``_name``) of another module: a helper that other modules
  use gets a public name where it is defined.

Every import counts — at the top of a module or inside a function — except those under
``if TYPE_CHECKING:`` (they never run). The checker is tested on a small fake package too, so a
rule that silently stopped matching would fail here.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "cotrainctl"

DOMAIN = frozenset({"sim", "experts", "data", "policy", "settings", "train", "evaluate",
                    "analysis", "report"})
PLATFORM = frozenset({"store", "runners", "plan", "cli", "tasks", "dashboard", "api", "recipe",
                      "testing"})
#: (importer, imported) pairs that are forbidden besides domain → platform
FORBIDDEN = frozenset({("tasks", "runners"), ("store", "tasks"), ("store", "runners"),
                       ("store", "cli")})
#: known edges that break the rule, each with the file that makes it and why it is left
KNOWN_EXCEPTIONS: dict[tuple[str, str], str] = {}


@dataclass(frozen=True)
class Edge:
    importer: str  # package (sub-package or top-level module) that imports
    imported: str  # package it imports
    where: str  # file:line of the import


def _type_checking_lines(tree: ast.AST) -> set[int]:
    """Lines inside ``if TYPE_CHECKING:`` blocks."""
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If):
            test = node.test
            name = test.id if isinstance(test, ast.Name) else \
                test.attr if isinstance(test, ast.Attribute) else None
            if name == "TYPE_CHECKING":
                for child in node.body:
                    for sub in ast.walk(child):
                        if hasattr(sub, "lineno"):
                            lines.add(sub.lineno)
    return lines


def _imported_modules(node: ast.AST, module: str, is_package: bool) -> list[str]:
    """Absolute module names an import statement names (relative imports resolved)."""
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    if isinstance(node, ast.ImportFrom):
        if node.level:
            parts = module.split(".")
            base = parts if is_package else parts[:-1]
            base = base[: len(base) - (node.level - 1)]
            prefix = ".".join(base)
            target = f"{prefix}.{node.module}" if node.module else prefix
        else:
            target = node.module or ""
        # `from pkg import sub` may name a sub-module: count it as pkg.sub
        return [target] + [f"{target}.{alias.name}" for alias in node.names]
    return []


def package_edges(root: Path, name: str | None = None) -> list[Edge]:
    """Every import from one package of ``root`` (a package folder) into another."""
    name = name or root.name
    edges: list[Edge] = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root)
        parts = rel.with_suffix("").parts
        is_package = parts[-1] == "__init__"
        module = ".".join((name, *(parts[:-1] if is_package else parts)))
        owner = parts[0] if len(parts) > 1 else parts[0]
        if owner == "__init__":
            continue  # the root package's own __init__ re-exports lazily
        tree = ast.parse(path.read_text(), str(path))
        skipped = _type_checking_lines(tree)
        for node in ast.walk(tree):
            if not isinstance(node, (ast.Import, ast.ImportFrom)) or node.lineno in skipped:
                continue
            seen: set[str] = set()
            for target in _imported_modules(node, module, is_package):
                bits = target.split(".")
                if len(bits) < 2 or bits[0] != name or bits[1] == owner or bits[1] in seen:
                    continue
                if not ((root / bits[1]).is_dir() or (root / f"{bits[1]}.py").is_file()):
                    continue  # `from cotrainctl import x` where x is no package
                seen.add(bits[1])
                edges.append(Edge(owner, bits[1], f"{root.name}/{rel}:{node.lineno}"))
    return edges


def private_imports(root: Path, name: str | None = None) -> list[str]:
    """Every ``from <module> import _name`` in the package at ``root`` where ``<module>`` is
    another of its modules (dunder names such as ``__version__`` aside; under
    ``if TYPE_CHECKING:`` too), one line each."""
    name = name or root.name
    found: list[str] = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root)
        parts = rel.with_suffix("").parts
        is_package = parts[-1] == "__init__"
        module = ".".join((name, *(parts[:-1] if is_package else parts)))
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if not isinstance(node, ast.ImportFrom):
                continue
            target = _imported_modules(node, module, is_package)[0]
            inside = target == name or target.startswith(f"{name}.")
            if not inside or target == module:
                continue
            for alias in node.names:
                if alias.name.startswith("_") and not alias.name.startswith("__"):
                    found.append(f"{root.name}/{rel}:{node.lineno}: imports private "
                                 f"'{alias.name}' from {target}")
    return found


def packages(root: Path) -> set[str]:
    names = {p.name for p in root.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    return names | {p.stem for p in root.glob("*.py") if p.stem != "__init__"}


def cycles(edges: Iterable[Edge]) -> list[list[str]]:
    """Strongly connected groups of more than one package (Tarjan)."""
    graph: dict[str, set[str]] = {}
    for edge in edges:
        graph.setdefault(edge.importer, set()).add(edge.imported)
        graph.setdefault(edge.imported, set())
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups: list[list[str]] = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph[node]):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            group = []
            while True:
                top = stack.pop()
                on_stack.discard(top)
                group.append(top)
                if top == node:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return groups


def violations(root: Path, *, domain: frozenset[str] = DOMAIN,
               platform: frozenset[str] = PLATFORM,
               forbidden: frozenset[tuple[str, str]] = FORBIDDEN,
               allowed: Iterable[tuple[str, str]] = ()) -> list[str]:
    """Every break of the rule in the package at ``root``, one line each (file:line first)."""
    allowed = set(allowed)
    edges = [e for e in package_edges(root) if (e.importer, e.imported) not in allowed]
    problems: list[str] = []
    neutral = packages(root) - domain - platform
    for edge in edges:
        pair = (edge.importer, edge.imported)
        if edge.importer in domain and edge.imported in platform:
            problems.append(f"{edge.where}: domain package '{edge.importer}' imports platform "
                            f"package '{edge.imported}'")
        elif pair in forbidden:
            problems.append(f"{edge.where}: '{edge.importer}' must not import "
                            f"'{edge.imported}'")
        elif edge.importer in neutral and edge.imported not in neutral:
            problems.append(f"{edge.where}: neutral module '{edge.importer}' imports package "
                            f"'{edge.imported}'")
    for group in cycles(edges):
        members = set(group)
        where = [e.where for e in edges if e.importer in members and e.imported in members]
        problems.append(f"import cycle between {', '.join(group)}: " + "; ".join(where))
    return problems


# -- the project -------------------------------------------------------------------------------
def test_the_project_follows_the_dependency_rule() -> None:
    assert violations(ROOT, allowed=KNOWN_EXCEPTIONS) == []


def test_no_module_imports_another_modules_private_names() -> None:
    assert private_imports(ROOT) == []


def test_every_known_exception_is_still_needed() -> None:
    """An exception whose import is gone must leave the list (so the rule tightens)."""
    edges = {(e.importer, e.imported): e.where for e in package_edges(ROOT)}
    for pair, path in KNOWN_EXCEPTIONS.items():
        assert pair in edges, f"{pair} no longer imported: remove it from KNOWN_EXCEPTIONS"
        assert edges[pair].startswith(path), edges[pair]


def test_the_rule_names_every_package() -> None:
    """A new package must be placed: domain, platform or neutral on purpose."""
    neutral = packages(ROOT) - DOMAIN - PLATFORM
    assert neutral <= {"errors", "registry", "domains", "workdir", "fsutil", "version",
                       "rates", "roles", "__main__"}, neutral


# -- the checker itself, on a fake package -----------------------------------------------------
def _fake(tmp_path: Path, files: dict[str, str]) -> Path:
    root = tmp_path / "fakepkg"
    for name, text in {"__init__.py": "", **files}.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    for folder in [p for p in root.rglob("*") if p.is_dir()]:
        (folder / "__init__.py").touch()
    return root


CLEAN = {
    "sim/env.py": "from fakepkg.errors import Oops\n",
    "store/db.py": "import json\n",
    "tasks/run.py": "from fakepkg import sim\nfrom fakepkg.store import db\n",
    "runners/local.py": "from fakepkg.tasks.run import go\n",
    "cli/main.py": "from fakepkg.runners import local\n",
    "errors.py": "class Oops(Exception):\n    pass\n",
}


def test_a_clean_fake_package_passes(tmp_path: Path) -> None:
    assert violations(_fake(tmp_path, CLEAN)) == []


@pytest.mark.parametrize(("planted", "expected"), [
    ({"sim/bad.py": "from fakepkg.store.db import Store\n"},
     ["fakepkg/sim/bad.py:1: domain package 'sim' imports platform package 'store'"]),
    ({"sim/bad.py": "def f():\n    from fakepkg.store import db\n"},
     ["fakepkg/sim/bad.py:2: domain package 'sim' imports platform package 'store'"]),
    ({"store/bad.py": "import fakepkg.cli.main\n"},
     ["fakepkg/store/bad.py:1: 'store' must not import 'cli'",
      "import cycle between cli, runners, store, tasks: fakepkg/cli/main.py:1; "
      "fakepkg/runners/local.py:1; fakepkg/store/bad.py:1; fakepkg/tasks/run.py:2"]),
    ({"tasks/bad.py": "def f():\n    import fakepkg.runners.local\n"},
     ["fakepkg/tasks/bad.py:2: 'tasks' must not import 'runners'",
      "import cycle between runners, tasks: fakepkg/runners/local.py:1; fakepkg/tasks/bad.py:2"]),
    ({"store/bad.py": "from ..tasks.run import go\n"},
     ["fakepkg/store/bad.py:1: 'store' must not import 'tasks'",
      "import cycle between store, tasks: fakepkg/store/bad.py:1; fakepkg/tasks/run.py:2"]),
    ({"domains.py": "from fakepkg.sim.env import x\n"},
     ["fakepkg/domains.py:1: neutral module 'domains' imports package 'sim'"]),
    ({"data/a.py": "from fakepkg.policy.b import y\n",
      "policy/b.py": "from fakepkg.data import a\n"},
     ["import cycle between data, policy: fakepkg/data/a.py:1; fakepkg/policy/b.py:1"]),
])
def test_a_planted_violation_is_found(tmp_path: Path, planted: dict[str, str],
                                      expected: list[str]) -> None:
    assert violations(_fake(tmp_path, {**CLEAN, **planted})) == expected


def test_type_checking_imports_do_not_count(tmp_path: Path) -> None:
    root = _fake(tmp_path, {**CLEAN, "sim/typed.py": (
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
        "    from fakepkg.store.db import Store\n")})
    assert violations(root) == []


def test_a_planted_private_import_is_found(tmp_path: Path) -> None:
    root = _fake(tmp_path, {**CLEAN,
                            "sim/helpers.py": "def _helper():\n    pass\n",
                            "sim/env.py": "from fakepkg.sim.helpers import _helper\n",
                            "data/load.py": "from ..sim.helpers import _helper as h\n",
                            "data/own.py": "import fakepkg\nfrom fakepkg import __version__\n"})
    assert private_imports(root) == [
        "fakepkg/data/load.py:1: imports private '_helper' from fakepkg.sim.helpers",
        "fakepkg/sim/env.py:1: imports private '_helper' from fakepkg.sim.helpers"]
    assert private_imports(_fake(tmp_path / "clean", CLEAN)) == []


def test_an_allowed_edge_is_not_reported(tmp_path: Path) -> None:
    root = _fake(tmp_path, {**CLEAN, "tasks/old.py": "from fakepkg.runners import local\n"})
    assert violations(root) != []
    assert violations(root, allowed={("tasks", "runners")}) == []

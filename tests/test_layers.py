"""The layers: imports point down only (docs/ARCHITECTURE.md).

    models  <  ocp.problem  <  ocp.rigid_plan  <  ocp.contact_plan  <  ocp (sweep)
            <  studies._* (shared by the commands)  <  studies.<command>

A module may import from its own layer and from those below it, never from one above; a
command imports no other command; and no two modules import each other, directly or round a
longer circle. The imports are read with `ast` from the source, inside functions too; those
under `if TYPE_CHECKING:` are left out (they name a type for an annotation and never run).
"""

from __future__ import annotations

import ast
from pathlib import Path

from conftest import ROOT

PACKAGES = ("models", "ocp", "studies")
TYPE_ONLY = {"TYPE_CHECKING", "typing.TYPE_CHECKING"}


def layer(module: str) -> tuple[int, str]:
    """(rank, room) of a project module: lower ranks lie below."""
    parts = module.split(".")
    if parts[0] == "models":
        return 0, "models"
    if parts[0] == "ocp":
        ranks = {"problem": 1, "rigid_plan": 2, "contact_plan": 3}
        room = parts[1] if len(parts) > 1 and parts[1] in ranks else "ocp"
        return ranks.get(room, 4), f"ocp.{room}"
    if len(parts) > 1 and parts[1].startswith("_"):
        return 5, "studies._shared"
    return 6, module    # every command is a room of its own


def modules(root: Path) -> dict[str, Path]:
    out = {}
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            name = ".".join(path.relative_to(root).with_suffix("").parts)
            out[name.removesuffix(".__init__")] = path
    return out


def imports(path: Path, name: str, known: dict[str, Path]) -> set[str]:
    """The project modules a file imports (absolute and relative, at any depth): for
    `from package import module` the module, not the package."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and ast.unparse(node.test) in TYPE_ONLY:
            node.body = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            inner = {f"{target}.{a.name}" for a in node.names} & set(known)
            found |= inner or {target}
    return {m for m in found if m.split(".")[0] in PACKAGES}


def graph(root: Path) -> dict[str, set[str]]:
    """Module -> the project modules it imports (names resolved to existing modules)."""
    known = modules(root)
    edges = {}
    for name, path in known.items():
        edges[name] = {m for m in imports(path, name, known) if m in known and m != name}
    return edges


def upward_imports(root: Path) -> list[str]:
    """Every import that points up a layer or from one command into another."""
    bad = []
    for name, targets in graph(root).items():
        rank, room = layer(name)
        for target in sorted(targets):
            t_rank, t_room = layer(target)
            if t_rank > rank or (t_rank == rank == 6 and t_room != room):
                bad.append(f"{name} imports {target}")
    return bad


def circles(root: Path) -> list[list[str]]:
    """Import cycles among the project's modules (depth-first search)."""
    edges, found, state = graph(root), [], {}

    def visit(node: str, path: list[str]) -> None:
        state[node] = "open"
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == "open":
                found.append(path[path.index(nxt):] + [nxt] if nxt in path else [node, nxt])
            elif nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = "done"

    for node in sorted(edges):
        if node not in state:
            visit(node, [node])
    return found


def test_no_import_points_upward():
    assert upward_imports(ROOT) == []


def test_no_module_imports_itself_round_a_circle():
    assert circles(ROOT) == []


def test_the_rule_catches_a_physics_module_that_imports_the_problem(tmp_path):
    """A planted upward import and a planted circle are both found (the check can fail)."""
    for package in PACKAGES:
        (tmp_path / package).mkdir()
        (tmp_path / package / "__init__.py").write_text("")
    (tmp_path / "ocp" / "problem").mkdir()
    (tmp_path / "ocp" / "problem" / "__init__.py").write_text("")
    (tmp_path / "ocp" / "problem" / "cases.py").write_text("from models.contact import law\n")
    (tmp_path / "models" / "contact.py").write_text(
        "def law():\n    from ocp.problem.cases import Case\n    return Case\n")
    (tmp_path / "studies" / "a.py").write_text("import studies.b\n")
    (tmp_path / "studies" / "b.py").write_text("from studies import _cli\n")
    (tmp_path / "studies" / "_cli.py").write_text("")
    assert upward_imports(tmp_path) == ["models.contact imports ocp.problem.cases",
                                        "studies.a imports studies.b"]
    assert circles(tmp_path) == [["models.contact", "ocp.problem.cases", "models.contact"]]

"""The package's layers, read from its own import statements (every ``import``, at module level or inside a
function): no module reaches a package drawn above its own in docs/architecture.md, and no two modules import
each other, directly or round a loop."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "sceneadapt"

# top to bottom; a room may import only rooms on lower floors (docs/architecture.md draws the same)
FLOORS: list[set[str]] = [
    {"__main__"},
    {"commands"},
    {"__init__"},  # the package's API names, resolved lazily from the pipeline
    {"eval", "training", "pipeline"},
    {"export", "stages"},
    {"metrics", "datamodules", "diffusion", "adapters"},
    {"motion", "text", "scene", "backbones"},
    {"checks", "limits", "io", "precision", "config"},
    {"errors", "_version"},
]
FLOOR = {room: i for i, rooms in enumerate(FLOORS) for room in rooms}


def _modules() -> dict[str, Path]:
    out = {}
    for p in SRC.rglob("*.py"):
        parts = list(p.relative_to(SRC.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


def _imports(name: str, path: Path, modules: dict[str, Path]) -> set[str]:
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join(up + ([node.module] if node.module else []))
            targets = [f"{base}.{a.name}" for a in node.names] + [base]
        else:
            continue
        for t in targets:
            while t and t not in modules:
                t = t.rpartition(".")[0]
            if t.startswith("sceneadapt") and t != name:
                found.add(t)
                break  # the most specific module the statement names
    return found


def _room(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    return {m: _imports(m, p, modules) for m, p in modules.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components of more than one node (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v: str) -> None:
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_every_room_is_on_a_floor():
    rooms = {_room(m) for m in _modules()}
    assert rooms <= set(FLOOR), f"place these in FLOORS and docs/architecture.md: {sorted(rooms - set(FLOOR))}"


def test_no_import_runs_up_or_sideways_between_rooms():
    bad = [f"{m} -> {t}" for m, ts in _graph().items() for t in ts
           if _room(m) != _room(t) and FLOOR[_room(t)] <= FLOOR[_room(m)]]
    assert not bad, "\n".join(sorted(bad))


def test_no_module_import_circle():
    assert not _cycles(_graph())


def test_the_checker_sees_a_circle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []

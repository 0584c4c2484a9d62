"""The package layout: no import circles, and no runtime module imports the development tooling."""

from __future__ import annotations

import ast
from pathlib import Path

TRACKER = Path(__file__).resolve().parents[1] / "tracker"
APP = TRACKER.parent / "app"
TOOLING = "tracker.bench"
APP_TOOLING = ("app.bench", "app.soak", "app.wsclient")  # the server's own benchmark and soak run


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(TRACKER.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def import_graph(roots: list[Path]) -> dict[str, set[str]]:
    """Module -> the project modules it imports, at the top or inside functions alike."""
    paths = {_module_name(p): p for root in roots for p in root.rglob("*.py")}
    graph: dict[str, set[str]] = {}
    for name, path in paths.items():
        found: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            found |= {t for t in targets if t in paths and t != name}
        graph[name] = found
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle as a list of modules (first repeated at the end), or None."""
    state: dict[str, int] = {}  # 1 on the current path, 2 finished
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt)):
                return cycle
        path.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_packages_have_no_import_circle() -> None:
    assert find_cycle(import_graph([TRACKER, APP])) is None


def test_runtime_modules_never_import_the_tooling_or_the_app() -> None:
    graph = import_graph([TRACKER, APP])
    runtime = [m for m in graph if m.startswith("tracker") and not m.startswith(TOOLING)]
    bad = {m: sorted(t for t in graph[m] if t.startswith(TOOLING) or t.startswith("app"))
           for m in runtime}  # fmt: skip
    assert {m: t for m, t in bad.items() if t} == {}


def test_the_app_never_imports_its_own_benchmark_and_soak_tools() -> None:
    graph = import_graph([TRACKER, APP])
    runtime = [m for m in graph if m.startswith("app") and m not in APP_TOOLING]
    assert {m: sorted(graph[m] & set(APP_TOOLING)) for m in runtime if graph[m] & set(APP_TOOLING)} == {}


def test_the_check_finds_a_circle_and_the_package_parents() -> None:
    """The checks themselves: a circle is found, and `from pkg import module` counts as an import."""
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None
    graph = import_graph([TRACKER])
    assert "tracker.model.skeleton" in graph["tracker.model.mesh"]


def test_the_top_level_holds_only_the_pipeline_and_its_front_doors() -> None:
    top = sorted(p.name for p in TRACKER.glob("*.py"))
    assert len(top) <= 8, top

"""The packages depend one way and the semantics package has no import cycle (issue 18).

Every import counts, also those inside functions (they hid the old loader <-> scenario <->
semantic_map cycle). Layers: ``semnav_env`` <- ``controllers`` <- ``training`` /
``semnav_bench`` <- ``benchmarks``.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> set[str]:
    """Absolute module names imported anywhere in ``path`` (``from x import y``: x and x.y)."""
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{alias.name}" for alias in node.names)
    return out


def _module(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def test_the_semantics_modules_import_each_other_without_a_cycle():
    pkg = ROOT / "semnav_env" / "semantics"
    mods = {_module(p): p for p in pkg.glob("*.py") if p.name != "__init__.py"}
    graph = {m: {i for i in _imports(p) if i in mods and i != m} for m, p in mods.items()}
    state: dict[str, int] = {}  # 1 on the stack, 2 done

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                cycle = [*stack[stack.index(n) :], n]
                pytest.fail(f"import cycle: {' -> '.join(cycle)}")
            if n not in state:
                visit(n, [*stack, n])
        state[m] = 2

    assert "semnav_env.semantics.maps" in graph  # the glob found the modules
    for m in sorted(graph):
        if m not in state:
            visit(m, [m])


@pytest.mark.parametrize(
    ("package", "forbidden"),
    [
        ("semnav_env", ("controllers", "training", "semnav_bench", "benchmarks")),
        ("controllers", ("training", "semnav_bench", "benchmarks")),
    ],
)
def test_packages_import_only_downwards(package, forbidden):
    bad = sorted(
        f"{p.relative_to(ROOT)} imports {i}"
        for p in (ROOT / package).rglob("*.py")
        for i in _imports(p)
        if i.split(".")[0] in forbidden
    )
    assert bad == []

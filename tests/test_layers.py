"""The package's layers: lower layers never import higher ones (DEVELOPING.md)."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "tagvio"

RANK = {
    "errors": 0,
    "threads": 0,
    "geometry": 0,
    "io": 1,
    "sim": 2,
    "evaluation": 2,
    "interop": 2,
    "mapping": 3,
    "frontend": 4,
    "estimator": 5,
    "pipeline": 6,
    "cli": 7,
}


def _package_of(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "tagvio" or len(parts) < 2:
        return None
    return parts[1]


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text(), filename=str(path))
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.extend((node.lineno, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append((node.lineno, node.module))
    return found


def test_every_package_has_a_rank() -> None:
    packages = {p.name for p in SRC.iterdir() if p.is_dir() and (p / "__init__.py").exists()}
    assert packages <= set(RANK), f"packages without a layer rank: {packages - set(RANK)}"


def test_lower_layers_never_import_higher_ones() -> None:
    violations = []
    for path in SRC.rglob("*.py"):
        rel = path.relative_to(SRC)
        own = rel.parts[0].removesuffix(".py") if len(rel.parts) > 1 else rel.stem
        if own not in RANK:
            continue
        for lineno, module in _imports(path):
            other = _package_of(module)
            if other in RANK and RANK[other] > RANK[own]:
                violations.append(f"{rel}:{lineno} imports {module} (rank {RANK[other]} > {RANK[own]})")
    assert not violations, "\n".join(violations)

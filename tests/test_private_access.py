"""The estimator's and the pipeline's modules touch no other module's private attributes: no
``x._name`` (nor ``getattr(x, "_name")``) where ``x`` is not ``self``/``cls``, a class of the same
module or a third-party module (gtsam's, numpy's privates are theirs). Like tests/test_layers.py,
read from the source with ``ast``."""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src" / "tagvio"
PACKAGES = ("estimator", "pipeline")
_REFLECTION = {"getattr", "setattr", "hasattr", "delattr"}


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _root(node: ast.expr) -> ast.expr:
    while isinstance(node, ast.Attribute | ast.Subscript):
        node = node.value
    return node


def private_accesses(source: str) -> list[tuple[int, str]]:
    """``(line, expression)`` of every access to another object's private attribute in ``source``."""
    tree = ast.parse(source)
    own = {"self", "cls"} | {n.name for n in ast.walk(tree) if isinstance(n, ast.ClassDef)}
    foreign_modules: set[str] = set()  # third-party modules and their names (gtsam, np, ...)
    for n in ast.walk(tree):
        if isinstance(n, ast.Import):
            foreign_modules |= {(a.asname or a.name).split(".")[0] for a in n.names
                                if not a.name.startswith("tagvio")}
        elif (isinstance(n, ast.ImportFrom) and n.level == 0 and n.module
              and not n.module.startswith("tagvio")):
            foreign_modules |= {a.asname or a.name for a in n.names}
    found: list[tuple[int, str]] = []
    for n in ast.walk(tree):
        if isinstance(n, ast.Attribute) and _private(n.attr):
            owner = n.value
            if isinstance(owner, ast.Name) and owner.id in own:
                continue
            if isinstance(owner, ast.Call) and isinstance(owner.func, ast.Name) and owner.func.id == "super":
                continue
            root = _root(owner)
            if isinstance(root, ast.Name) and root.id in foreign_modules:
                continue
            found.append((n.lineno, ast.unparse(n)))
        elif (isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id in _REFLECTION
              and len(n.args) >= 2 and isinstance(n.args[1], ast.Constant)
              and isinstance(n.args[1].value, str) and _private(n.args[1].value)):
            owner = n.args[0]
            if isinstance(owner, ast.Name) and owner.id in own:
                continue
            found.append((n.lineno, ast.unparse(n)))
    return sorted(found)


def test_the_check_finds_foreign_private_access_and_allows_own() -> None:
    src = '''
import numpy as np
from gtsam import Values

class Local:
    _table = {}

    def f(self, est, other):
        self._a = 1
        Local._table.clear()
        super()._setup()
        np._NoValue
        Values._hidden
        est._slots.append(1)
        other.window._values
        getattr(est, "_deferred")
        getattr(self, "_mine")
        est.public.__class__
        return cls._x if False else est.__dict__
'''
    found = private_accesses(src)
    assert [e for _, e in found] == ["est._slots", "other.window._values", "getattr(est, '_deferred')"]
    assert [line for line, _ in found] == [14, 15, 16]


def test_estimator_and_pipeline_touch_no_foreign_private_attribute() -> None:
    violations = []
    for pkg in PACKAGES:
        for path in sorted((SRC / pkg).rglob("*.py")):
            rel = path.relative_to(SRC)
            violations += [f"{rel}:{line}: {expr}" for line, expr in private_accesses(path.read_text())]
    assert not violations, "private attributes of other objects:\n" + "\n".join(violations)

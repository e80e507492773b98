"""The package's layers: every import, lazy ones included, goes down the chain.

The order is the one in ``qpbench/__init__.py``'s docstring. A module may import
from its own subpackage and from any layer below it, never from one above.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "qpbench"

#: Bottom to top. Top-level modules of the package that are not layers
#: (``errors``, ``fileio``, ``noise``, ``procs``, ``progress``, ``versions``) sit below everything.
LAYERS = (
    "cluster",
    "solvers",
    "sessions",
    "model",
    "schemes",
    "loop",
    "instances",
    "export",
    "bench",
    "report",
    "pipeline",
    "cli",
    "__main__",
)
FOUNDATION = ("errors", "fileio", "noise", "procs", "progress", "versions", "__init__")


def _rank(layer: str) -> int:
    if layer in FOUNDATION:
        return -1
    return LAYERS.index(layer)


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module) of every qpbench import in the file."""
    tree = ast.parse(path.read_text(), filename=str(path))
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.startswith("qpbench")]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join([*base, *([node.module] if node.module else [])])
            else:
                module = node.module or ""
            if not module.startswith("qpbench"):
                continue
            if module == "qpbench":
                found += [(node.lineno, f"qpbench.{a.name}") for a in node.names]
            else:
                found.append((node.lineno, module))
    return found


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


MODULES = sorted(PACKAGE.rglob("*.py"))


def test_every_layer_is_known() -> None:
    for path in MODULES:
        layer = _layer(_module_name(path)) if path != PACKAGE / "__init__.py" else "__init__"
        assert layer in LAYERS or layer in FOUNDATION, f"{path}: layer {layer!r} not in LAYERS"


def _function_import_lines(path: Path) -> set[int]:
    """Lines of the imports made inside a function body (run on call, not on import)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    return {
        node.lineno
        for func in ast.walk(tree)
        if isinstance(func, ast.FunctionDef | ast.AsyncFunctionDef)
        for node in ast.walk(func)
        if isinstance(node, ast.Import | ast.ImportFrom)
    }


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(PACKAGE.parent)))
def test_imports_go_down(path: Path) -> None:
    """Each layer imports only below it; the package root's public entry points
    (``qpbench.register_solvers()``) import what they wrap when called."""
    own = _layer(_module_name(path)) if path != PACKAGE / "__init__.py" else "__init__"
    facade = _function_import_lines(path) if own == "__init__" else set()
    for line, module in _imports(path):
        if line in facade:
            continue
        target = _layer(module)
        if target == own:
            continue
        assert _rank(target) < _rank(own), (
            f"{path.name}:{line} imports {module} ({target}), above its own layer {own}"
        )


def test_model_loads_no_solver() -> None:
    code = (
        "import sys, qpbench.model.robot, qpbench.model.scenario, qpbench.model.trajectory\n"
        "heavy = [m for m in ('numba', 'qpsolvers', 'osqp', 'proxsuite', 'cvxpy', 'scipy')"
        " if m in sys.modules]\n"
        "print(','.join(heavy))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == ""

"""The package's layers (docs/architecture.md): every import runs downward.

An invariant of the source, read with ``ast``: a module imports only from its own layer
or one below it, so that a newcomer can read the tree from the bottom up, and a low
layer (the flight reader, the physics) never depends on what is built on it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "rascal_reduce"
#: bottom to top; ``rascal_reduce/__init__.py`` (the version) is below all of them
LAYERS = ("core", "physics", "flightlog", "estimation", "plots", "products", "sim",
          "campaign", "cli")


def _layer(module: str) -> int:
    """The layer of ``rascal_reduce.<part>...``: -1 for the package itself."""
    parts = module.split(".")
    if parts[0] != "rascal_reduce":
        raise ValueError(module)
    if len(parts) == 1 or parts[1] == "__main__":
        return -1 if len(parts) == 1 else len(LAYERS)
    if parts[1].startswith("__"):  # the package's own: __init__, __version__
        return -1
    return LAYERS.index(parts[1])


def _imports(path: Path) -> list[tuple[int, str]]:
    """The ``rascal_reduce`` modules that ``path`` imports, with their line numbers."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            if node.module.startswith("rascal_reduce"):
                if node.module == "rascal_reduce":  # from rascal_reduce import x
                    out += [(node.lineno, f"rascal_reduce.{a.name}") for a in node.names]
                else:
                    out.append((node.lineno, node.module))
        elif isinstance(node, ast.ImportFrom) and node.level:
            raise AssertionError(f"{path}:{node.lineno}: relative import (use absolute ones)")
        elif isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names
                    if a.name.startswith("rascal_reduce")]
    return out


MODULES = sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def _name(p: Path) -> str:
    rel = p.relative_to(PACKAGE.parent).with_suffix("")
    return ".".join(rel.parts)


def test_every_module_sits_in_a_layer() -> None:
    for p in MODULES:
        name = _name(p)
        if name in ("rascal_reduce.__init__", "rascal_reduce.__main__", "rascal_reduce.cli"):
            continue
        assert name.split(".")[1] in LAYERS, f"{name} is in no layer of docs/architecture.md"


@pytest.mark.parametrize("path", MODULES, ids=_name)
def test_imports_run_downward(path: Path) -> None:
    own = _layer(_name(path).removesuffix(".__init__"))
    for line, mod in _imports(path):
        assert _layer(mod) <= own, (f"{path.relative_to(PACKAGE.parent)}:{line} imports {mod}, "
                                    f"a layer above its own ({LAYERS[own]})")


def test_the_oracle_catches_an_upward_import(tmp_path: Path) -> None:
    """The check itself: an upward import is found."""
    bad = tmp_path / "x.py"
    bad.write_text("from rascal_reduce.products.folder import reduce_to_folder\n")
    assert _layer(_imports(bad)[0][1]) > LAYERS.index("flightlog")


#: a function's length beyond which its docstring says why (docs/architecture.md)
MAX_FUNCTION_LINES = 80


def _long_functions(tree: ast.AST) -> list[tuple[str, int, int]]:
    out = []
    for n in ast.walk(tree):
        if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef):
            length = (n.end_lineno or n.lineno) - n.lineno + 1
            doc = ast.get_docstring(n) or ""
            first = n.body[0]
            if doc and isinstance(first, ast.Expr):
                length -= (first.end_lineno or first.lineno) - first.lineno + 1
            if length > MAX_FUNCTION_LINES and "on purpose" not in doc:
                out.append((n.name, n.lineno, length))
    return out


def test_no_long_function_without_a_reason() -> None:
    """No function of the package exceeds about 80 lines (its docstring left out) unless
    its docstring says why ("on purpose: ...")."""
    long = [(p.relative_to(PACKAGE.parent), *f) for p in MODULES
            for f in _long_functions(ast.parse(p.read_text()))]
    assert not long, long
    # the check itself finds one
    src = "def f():\n    '''x'''\n" + "    a = 1\n" * (MAX_FUNCTION_LINES + 1)
    assert _long_functions(ast.parse(src)) == [("f", 1, MAX_FUNCTION_LINES + 2)]  # with def

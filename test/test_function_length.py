"""No function of the package is longer than a reader can hold: at most :data:`MAX_LINES`
lines (decorators, docstring and body), read from the source with :mod:`ast`.

The numba kernels are exempt (a kernel is one loop nest that compiles as a whole: splitting
it costs a call per ray), and so are the functions in :data:`NOT_YET_SPLIT`, each with its
length, so that one growing longer fails too.
"""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

#: The house limit (lines per function).
MAX_LINES = 80

#: function -> its length today: longer than the limit, to be split (none left).
NOT_YET_SPLIT: dict[str, int] = {}


def _is_kernel(node: ast.FunctionDef) -> bool:
    """Decorated with numba's ``njit`` / ``jit`` (bare, called, or through an alias)."""
    for d in node.decorator_list:
        target = d.func if isinstance(d, ast.Call) else d
        name = target.attr if isinstance(target, ast.Attribute) else getattr(target, "id", "")
        if "jit" in name:
            return True
    return False


def function_lengths(root: Path, package: str = "bathy_fix") -> dict[str, tuple[int, bool]]:
    """Dotted name -> (lines, is a numba kernel) of every function and method under
    ``root/package`` (nested ones named through their parents)."""
    out: dict[str, tuple[int, bool]] = {}
    for path in sorted((root / package).rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        tree = ast.parse(path.read_text(), filename=str(path))

        def visit(node: ast.AST, prefix: str) -> None:
            for child in ast.iter_child_nodes(node):
                if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    name = f"{prefix}.{child.name}"
                    first = min([child.lineno] + [d.lineno for d in child.decorator_list])
                    out[name] = (child.end_lineno - first + 1, _is_kernel(child))
                    visit(child, name)
                elif isinstance(child, ast.ClassDef):
                    visit(child, f"{prefix}.{child.name}")

        visit(tree, ".".join(parts))
    return out


def test_no_function_is_longer_than_the_limit():
    lengths = function_lengths(REPO)
    long = {name: n for name, (n, kernel) in lengths.items() if n > MAX_LINES and not kernel}
    new = {name: n for name, n in long.items()
           if name not in NOT_YET_SPLIT or n > NOT_YET_SPLIT[name]}
    assert not new, f"functions over {MAX_LINES} lines (split them): {new}"
    gone = sorted(set(NOT_YET_SPLIT) - set(long))
    assert not gone, f"split or shorter now: drop them from NOT_YET_SPLIT: {gone}"


def test_the_measure_counts_what_a_reader_sees(tmp_path):
    src = tmp_path / "bathy_fix"
    src.mkdir()
    body = "\n".join(f"    x{i} = {i}" for i in range(90))
    (src / "__init__.py").write_text("")
    (src / "m.py").write_text(
        "import numba\n\n\n@numba.njit(cache=True)\ndef kernel():\n" + body + "\n\n\n"
        "class C:\n    def method(self):\n        def inner():\n            return 1\n"
        "        return inner\n\n\ndef long():\n" + body + "\n")
    got = function_lengths(tmp_path)
    assert got["bathy_fix.m.kernel"] == (92, True)
    assert got["bathy_fix.m.long"] == (91, False)
    assert got["bathy_fix.m.C.method"] == (4, False)
    assert got["bathy_fix.m.C.method.inner"] == (2, False)

"""Size limits of the package's code: no file over 400 lines, no function over 60 lines (its
docstring not counted). Every offender is reported as `path:name` (path relative to the
package, name the function's dotted name inside its module)."""
import ast
import pathlib

import rbmtransfer

ROOT = pathlib.Path(rbmtransfer.__file__).parent
MAX_FILE_LINES = 400
MAX_FUNCTION_LINES = 60


def _docstring_lines(node) -> int:
    first = node.body[0]
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) \
            and isinstance(first.value.value, str):
        return first.end_lineno - first.lineno + 1
    return 0


def _functions(tree: ast.AST, prefix: str = ""):
    """Yields (dotted name, lines without the docstring) for every function, nested ones too."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            name = prefix + node.name
            yield name, node.end_lineno - node.lineno + 1 - _docstring_lines(node)
            yield from _functions(node, name + ".")
        elif isinstance(node, ast.ClassDef):
            yield from _functions(node, prefix + node.name + ".")
        else:
            yield from _functions(node, prefix)


def _offenders() -> dict[str, str]:
    """`path` or `path:name` -> what is over the limit, for the whole package."""
    out = {}
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        src = path.read_text()
        n = len(src.splitlines())
        if n > MAX_FILE_LINES:
            out[rel] = f"{n} lines (limit {MAX_FILE_LINES})"
        for name, length in _functions(ast.parse(src)):
            if length > MAX_FUNCTION_LINES:
                out[f"{rel}:{name}"] = f"{length} lines (limit {MAX_FUNCTION_LINES})"
    return out


def test_no_file_and_no_function_is_over_the_limits():
    over = _offenders()
    assert not over, "over the size limits:\n" + "\n".join(f"  {k}: {v}" for k, v in over.items())


def test_the_measure_counts_nested_functions_and_skips_docstrings():
    src = ('class A:\n    def f(self):\n        """Doc\n        string."""\n        return 1\n'
           'def g():\n    def h():\n        pass\n    return h\n')
    assert dict(_functions(ast.parse(src))) == {"A.f": 2, "g": 4, "g.h": 2}

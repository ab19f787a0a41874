"""Every numeric tolerance in a test says where its size comes from (issue 14: "timing-free,
noise-aware tolerances").

The rule, checked on the source of every test file with :mod:`ast` and :mod:`tokenize`: a tolerance
given as a bare number (``rtol=``, ``atol=``, ``rel=``, ``abs=``, ``tol=``, ``rel_tol=``,
``abs_tol=`` with only numeric literals in its expression), a ``pytest.approx`` without ``rel``/``abs``
(its default 1e-6 relative is a tolerance too), and an ``np.allclose``/``isclose``/``assert_allclose``
without ``rtol``/``atol`` (numpy's defaults) must have a comment on the statement's lines or in
the three lines above it, naming the source: machine epsilon times a condition, the Q-format LSB, a solver
tolerance, a standard's tolerance, the decimal digits of a quoted figure, or a measured noise floor
with how it was measured. An expression built from named quantities (``rtol=4 * EPS``,
``abs=lsb / 2``) says it by itself and needs no comment.
"""

from __future__ import annotations

import ast
import io
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TOLERANCE_KEYWORDS = {"rtol", "atol", "rel", "abs", "tol", "rel_tol", "abs_tol"}
DEFAULT_TOLERANCE_CALLS = {"allclose", "isclose", "assert_allclose"}
ABOVE = 3   # a comment this many lines above the statement still counts (a comment block over a few asserts)


def _test_files() -> list[Path]:
    return sorted([*ROOT.glob("tests/*.py"), *ROOT.glob("sil_tests/*.py")])


def _comment_lines(src: str) -> set[int]:
    return {t.start[0] for t in tokenize.generate_tokens(io.StringIO(src).readline) if t.type == tokenize.COMMENT}


def _bare_number(node: ast.expr) -> bool:
    """Only numeric literals (no name, attribute or call that would say where the size comes from),
    and not exactly zero (an exact comparison needs no explanation)."""
    if any(isinstance(n, (ast.Name, ast.Attribute, ast.Call)) for n in ast.walk(node)):
        return False
    nums = [n.value for n in ast.walk(node) if isinstance(n, ast.Constant)
            and isinstance(n.value, (int, float)) and not isinstance(n.value, bool)]
    return bool(nums) and any(v != 0 for v in nums)


def _innermost_statements(tree: ast.AST) -> dict[int, ast.stmt]:
    """id(node) -> the innermost statement holding it."""
    owner: dict[int, ast.stmt] = {}

    def visit(node: ast.AST, stmt: ast.stmt | None) -> None:
        if isinstance(node, ast.stmt):
            stmt = node
        if stmt is not None:
            owner[id(node)] = stmt
        for child in ast.iter_child_nodes(node):
            visit(child, stmt)
    visit(tree, None)
    return owner


def unexplained_tolerances(path: Path) -> list[str]:
    """``path:line: what`` for every tolerance of the file that has no comment (module docstring)."""
    src = path.read_text(encoding="utf-8")
    tree = ast.parse(src)
    comments = _comment_lines(src)
    owner = _innermost_statements(tree)
    out = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        name = node.func.attr if isinstance(node.func, ast.Attribute) else getattr(node.func, "id", "")
        kws = {kw.arg for kw in node.keywords}
        found = [f"{kw.arg}={ast.unparse(kw.value)}" for kw in node.keywords
                 if kw.arg in TOLERANCE_KEYWORDS and _bare_number(kw.value)]
        if name == "approx" and not kws & {"rel", "abs"}:
            found.append("pytest.approx with its default rel=1e-6")
        if name in DEFAULT_TOLERANCE_CALLS and not kws & {"rtol", "atol"} and len(node.args) <= 2:
            found.append(f"{name} with numpy's default tolerances")
        if not found:
            continue
        stmt = owner.get(id(node))
        first = stmt.lineno if stmt is not None else node.lineno
        last = (stmt.end_lineno if stmt is not None else node.end_lineno) or node.lineno
        if isinstance(stmt, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            first = last = node.lineno        # a decorator's call: its own lines only
        if not comments & set(range(first - ABOVE, last + 1)):
            shown = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
            out.extend(f"{shown}:{node.lineno}: {f}" for f in found)
    return out


def test_the_checker_finds_an_unexplained_tolerance_and_accepts_an_explained_one(tmp_path):
    f = tmp_path / "probe.py"
    f.write_text("import numpy as np\nimport pytest\n\n"
                 "def t(a, b):\n"
                 "    np.testing.assert_allclose(a, b, rtol=1e-9)\n"                    # 5: bare
                 "    assert a == pytest.approx(b)\n"                                   # 6: default
                 "    assert np.allclose(a, b)\n"                                       # 7: default
                 "    # one binary64 ulp of a value near 1\n"
                 "    np.testing.assert_allclose(a, b, atol=2.0**-52)\n"               # 9: explained
                 "    assert a == pytest.approx(b, abs=LSB / 2)\n"                     # 10: named
                 "    assert a == pytest.approx(b, rel=1e-3)  # the solver's 1e-3 gap\n"  # 11: explained
                 "    np.testing.assert_allclose(a, b, atol=0)\n")                     # 12: exact
    got = unexplained_tolerances(f)
    assert sorted(int(g.rsplit(":", 2)[1]) for g in got) == [5, 6, 7], got


@pytest.mark.parametrize("path", _test_files(), ids=lambda p: str(p.relative_to(ROOT)))
def test_every_tolerance_says_where_its_size_comes_from(path):
    bad = unexplained_tolerances(path)
    assert not bad, "tolerances without a comment naming their source:\n" + "\n".join(bad)

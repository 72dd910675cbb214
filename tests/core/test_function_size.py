"""Functions a reviewer can hold in their head: at most 80 lines and 12 parameters, with at
most three listed exceptions, each of which says why in its docstring."""

from __future__ import annotations

import ast
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("mrac_telemetry", "replay")
MAX_LINES = 80
MAX_PARAMETERS = 12
MAX_EXCEPTIONS = 3
REASON = "Exception to the size rule:"
# "path:qualified name" of the functions allowed past the limits (each explains itself)
EXCEPTIONS: frozenset[str] = frozenset()


def functions(tree: ast.AST, prefix: str = ""):
    """(qualified name, node) of every function and method, nested ones included."""
    for node in ast.iter_child_nodes(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield f"{prefix}{node.name}", node
            yield from functions(node, f"{prefix}{node.name}.")
        elif isinstance(node, ast.ClassDef):
            yield from functions(node, f"{prefix}{node.name}.")
        else:
            yield from functions(node, prefix)


def parameters(node: ast.FunctionDef) -> int:
    """Declared parameters, a method's self or cls not counted."""
    a = node.args
    names = [p.arg for p in a.posonlyargs + a.args]
    count = len(names) + len(a.kwonlyargs) + (a.vararg is not None) + (a.kwarg is not None)
    return count - (1 if names and names[0] in ("self", "cls") else 0)


def lines(node: ast.FunctionDef) -> int:
    """From the ``def`` line to the last line of the body (decorators not counted)."""
    return node.end_lineno - node.lineno + 1


def oversized(source: str, path: str) -> dict[str, str]:
    """Every function of ``source`` past a limit, with what is past it."""
    out = {}
    for name, node in functions(ast.parse(source)):
        over = []
        if lines(node) > MAX_LINES:
            over.append(f"{lines(node)} lines > {MAX_LINES}")
        if parameters(node) > MAX_PARAMETERS:
            over.append(f"{parameters(node)} parameters > {MAX_PARAMETERS}")
        if over:
            out[f"{path}:{name}"] = ", ".join(over)
    return out


def explains_itself(node: ast.FunctionDef) -> bool:
    """The docstring has a paragraph that starts with REASON and goes on to give one."""
    doc = ast.get_docstring(node) or ""
    paragraphs = [p.strip() for p in doc.split("\n\n")]
    return any(p.startswith(REASON) and len(p) > len(REASON) + 10 for p in paragraphs)


def project_sources():
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            yield path.relative_to(ROOT).as_posix(), path.read_text("utf-8")


def project_functions() -> dict[str, ast.FunctionDef]:
    return {f"{rel}:{name}": node for rel, src in project_sources() for name, node in functions(ast.parse(src))}


def test_no_function_past_the_limits():
    """No function in mrac_telemetry/ or replay/ has more than 80 lines or 12 parameters, but the listed exceptions."""
    found = {}
    for rel, src in project_sources():
        found.update(oversized(src, rel))
    assert {k: v for k, v in found.items() if k not in EXCEPTIONS} == {}


def test_exceptions_are_few_needed_and_explained():
    """At most three exceptions; each exists, is really past a limit, and says why in its docstring."""
    assert len(EXCEPTIONS) <= MAX_EXCEPTIONS
    known = project_functions()
    for name in EXCEPTIONS:
        node = known[name]
        assert lines(node) > MAX_LINES or parameters(node) > MAX_PARAMETERS, f"{name} is within the limits: unlist it"
        assert explains_itself(node), f"{name}: its docstring needs a paragraph starting {REASON!r}"


def test_the_walk_sees_the_whole_tree():
    """The scan covers both packages, methods and nested functions included."""
    names = project_functions()
    assert "mrac_telemetry/kernel/controller.py:_controller_step" in names
    assert "replay/shared_sweep.py:SharedSweep.run" in names
    assert any(name.count(".") >= 1 and "SharedSweep" not in name for name in names)  # other methods or nested


def _function_source(n_params: int, n_lines: int, method: bool = False) -> str:
    params = ", ".join(["self"] * method + [f"a{i}" for i in range(n_params)])
    body = "\n".join(f"    x{i} = {i}" for i in range(n_lines - 1))
    src = f"def f({params}):\n{body}\n"
    return f"class C:\n{textwrap.indent(src, '    ')}" if method else src


@pytest.mark.parametrize(
    ("n_params", "n_lines", "method", "flagged"),
    [
        (12, 80, False, False),
        (13, 2, False, True),
        (1, 81, False, True),
        (12, 5, True, False),  # self is not counted
        (13, 5, True, True),
    ],
)
def test_limits_are_enforced(n_params, n_lines, method, flagged):
    """The checker flags exactly the functions past 80 lines or 12 parameters."""
    assert bool(oversized(_function_source(n_params, n_lines, method), "x.py")) is flagged


def test_nested_function_is_checked():
    """A function defined inside another is checked too."""
    inner = textwrap.indent(_function_source(13, 2), "    ")
    assert "x.py:outer.f" in oversized(f"def outer():\n{inner}    return f\n", "x.py")


@pytest.mark.parametrize(
    ("doc", "explained"),
    [
        ("Does a thing.\n\nException to the size rule: one table of 90 cases reads best in one place.", True),
        ("Does a thing.", False),
        ("Does a thing.\n\nException to the size rule:", False),  # a reason must follow
        ("Exception to the size rule is mentioned mid-sentence.", False),
    ],
)
def test_exception_docstring_must_say_why(doc, explained):
    """Only a docstring paragraph that starts with the reason marker and gives a reason counts."""
    node = ast.parse(f'def f():\n    """{doc}"""\n').body[0]
    assert explains_itself(node) is explained

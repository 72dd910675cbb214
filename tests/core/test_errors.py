"""The project's deliberate errors come from one tree (mrac_telemetry/errors.py)."""

from __future__ import annotations

import ast
import builtins
import inspect
import sys
from pathlib import Path

import pytest

from mrac_telemetry import errors

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("mrac_telemetry", "replay")
BUILTIN_EXCEPTIONS = frozenset(
    name for name, value in vars(builtins).items() if isinstance(value, type) and issubclass(value, BaseException)
)

# (file relative to the root, built-in raised): each a protocol or an impossible branch, not a user-facing error.
ALLOWED_BUILTIN_RAISES = {
    # A module-level __getattr__ must raise AttributeError for `hasattr` and `from replay import x` to work.
    ("replay/__init__.py", "AttributeError"),
    # An unreachable branch after a loop that always returns: a bug if it ever runs, not a user's error.
    ("mrac_telemetry/resources.py", "AssertionError"),
    # A second SIGINT while stopping gracefully escalates to Python's own interrupt, as the user asked.
    ("mrac_telemetry/telemetry/stop.py", "KeyboardInterrupt"),
}


def _builtin_raises() -> list[tuple[str, int, str]]:
    found = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            tree = ast.parse(path.read_text(), filename=str(path))
            for node in ast.walk(tree):
                if not isinstance(node, ast.Raise) or node.exc is None:
                    continue
                target = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
                if isinstance(target, ast.Name) and target.id in BUILTIN_EXCEPTIONS:
                    found.append((path.relative_to(ROOT).as_posix(), node.lineno, target.id))
    return found


def test_no_builtin_exception_raised_outside_the_allow_list():
    """Every `raise <built-in>` in the packages is on the justified allow-list."""
    stray = [
        f"{file}:{line}: raise {name}"
        for file, line, name in _builtin_raises()
        if (file, name) not in ALLOWED_BUILTIN_RAISES
    ]
    assert stray == []


def test_allow_list_has_no_stale_entries():
    """Each allow-listed raise still exists, so the list cannot silently grow permissive."""
    present = {(file, name) for file, _, name in _builtin_raises()}
    assert ALLOWED_BUILTIN_RAISES <= present


def test_scanner_detects_a_builtin_raise(tmp_path, monkeypatch):
    """The AST walk finds a bare `raise ValueError(...)`, so the first test can fail."""
    package = tmp_path / "mrac_telemetry"
    package.mkdir()
    (package / "bad.py").write_text("def f():\n    raise ValueError('x')\n")
    monkeypatch.setattr(sys.modules[__name__], "ROOT", tmp_path)
    assert _builtin_raises() == [("mrac_telemetry/bad.py", 2, "ValueError")]


ERROR_CLASSES = [
    value for _, value in inspect.getmembers(errors, inspect.isclass) if value.__module__ == errors.__name__
]
UNREFINED = (errors.MracTelemetryError, errors.RunInterrupted)


@pytest.mark.parametrize("cls", ERROR_CLASSES, ids=lambda c: c.__name__)
def test_every_class_of_the_tree_derives_from_the_root(cls):
    """Every class in errors.py is a MracTelemetryError."""
    assert issubclass(cls, errors.MracTelemetryError)


@pytest.mark.parametrize("cls", [c for c in ERROR_CLASSES if c not in UNREFINED], ids=lambda c: c.__name__)
def test_every_leaf_also_refines_a_builtin(cls):
    """Apart from the root and RunInterrupted, each class subclasses a built-in so `except ValueError` still works."""
    assert any(issubclass(cls, b) for b in (ValueError, TypeError, KeyError, RuntimeError, IndexError))


@pytest.mark.parametrize(
    "module, name",
    [
        ("mrac_telemetry.sinks.mcap_format", "RecordError"),
        ("mrac_telemetry.sinks.mcap_format", "ChunkError"),
        ("replay.sweep", "SweepSpecError"),
        ("replay.audit.command", "AuditUsageError"),
    ],
)
def test_moved_classes_are_the_tree_classes(module, name):
    """The error classes once defined in other modules are now the ones of errors.py."""
    import importlib

    assert getattr(importlib.import_module(module), name) is getattr(errors, name)


def _bad_toml_config(tmp_path):
    from mrac_telemetry.config import Config

    Config.from_toml("[supervisor\n")


def _undecodable_config(tmp_path):
    from mrac_telemetry.config import load_config

    path = tmp_path / "bad.toml"
    path.write_bytes(b"\xff\xfe")
    load_config(str(path))


def _bad_toml_grid(tmp_path):
    from replay.sweep import read_grid

    path = tmp_path / "grid.toml"
    path.write_text("[grid\n")
    read_grid(path)


@pytest.mark.parametrize(
    ("trigger", "error", "cause"),
    [
        (_bad_toml_config, errors.ConfigError, "TOMLDecodeError"),
        (_undecodable_config, errors.ConfigError, "UnicodeDecodeError"),
        (_bad_toml_grid, errors.SweepSpecError, "TOMLDecodeError"),
    ],
    ids=lambda v: getattr(v, "__name__", None),
)
def test_error_keeps_the_cause_a_library_user_can_inspect(tmp_path, trigger, error, cause):
    """A wrapped parse or read failure is raised `from` the original exception."""
    with pytest.raises(error) as info:
        trigger(tmp_path)
    assert type(info.value.__cause__).__name__ == cause

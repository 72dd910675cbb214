"""Package structure: no import cycles, and the base package stands without the replay layer."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("mrac_telemetry", "replay")
BASE, LAYER = PACKAGES

BLOCK_REPLAY = "import runpy, sys; sys.modules['replay'] = None; sys.argv[0] = 'mrac-telemetry'; "
RUN_MAIN = "sys.argv[1:] = {args}; runpy.run_module('mrac_telemetry.cli', run_name='__main__')"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for pkg in PACKAGES for p in sorted((ROOT / pkg).rglob("*.py"))}


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """Project modules ``name`` imports anywhere in its body (functions included)."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module
            targets = [f"{source}.{a.name}" if f"{source}.{a.name}" in known else source for a in node.names]
        else:
            continue
        for target in targets:
            while target and target not in known:  # `import a.b.c` of a non-module attribute: its module
                target = target.rpartition(".")[0]
            if target and target != name:
                found.add(target)
    return found


def import_graph() -> dict[str, set[str]]:
    modules = _modules()
    return {name: _imports(name, path, set(modules)) for name, path in modules.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component of more than one module (Tarjan)."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_graph_sees_function_level_imports():
    """The graph holds imports made inside functions (the CLI's lazy ones), so the cycle check covers them."""
    assert "mrac_telemetry.telemetry.recorder" in import_graph()["mrac_telemetry.cli"]


def test_cycle_detector_finds_a_cycle():
    """The detector reports a two-module cycle (so an empty answer on the tree means something)."""
    assert cycles({"a": {"b"}, "b": {"a"}, "c": {"a"}}) == [["a", "b"]]


def test_no_import_cycles():
    """No cycle among the project's modules, counting imports inside functions."""
    assert cycles(import_graph()) == []


def test_base_package_never_imports_replay():
    """No module of mrac_telemetry imports the replay layer (it plugs in through an entry point)."""
    offenders = {
        name: sorted(t for t in targets if t.split(".")[0] == LAYER)
        for name, targets in import_graph().items()
        if name.split(".")[0] == BASE
    }
    assert {name: t for name, t in offenders.items() if t} == {}


def test_run_works_with_replay_unimportable():
    """With `replay` blocked in sys.modules, `python -m mrac_telemetry.cli run --json` still runs the seed."""
    code = BLOCK_REPLAY + RUN_MAIN.format(args="['run', '--json']")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["reset_times"] == pytest.approx([43.30, 58.40])
    assert "replay" in proc.stderr and "unavailable" in proc.stderr  # the missing layer is said, not hidden


def test_replay_subcommands_plug_in():
    """With replay importable, the base command lists the replay and sweep subcommands."""
    proc = subprocess.run([sys.executable, "-m", "mrac_telemetry.cli", "--help"], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "replay" in proc.stdout and "sweep" in proc.stdout


def test_sweep_decisions_are_the_recorded_decision_kinds():
    """The sweep kernel's compiled decision filter keeps exactly record_layout.DECISION_KINDS."""
    from mrac_telemetry.kernel.sweep import is_decision
    from mrac_telemetry.record_layout import DECISION_KINDS, EVENT_KIND_NAMES

    assert {kind for kind in EVENT_KIND_NAMES if is_decision(kind)} == DECISION_KINDS
    assert not is_decision(0) and not is_decision(-1) and not is_decision(64)


def test_one_drain_for_both_rings():
    """drain copies the records between tail and head across the wrap and moves the tail."""
    import numpy as np

    from mrac_telemetry.rings import RING_HEAD, RING_TAIL, drain

    ring, control = np.arange(8), np.zeros(5, np.int64)
    control[RING_TAIL], control[RING_HEAD] = 6, 11
    assert drain(ring, control).tolist() == [6, 7, 0, 1, 2]
    assert control[RING_TAIL] == 11 and drain(ring, control).size == 0

"""Every subcommand's --help: a description and examples; the sweep grid format in --help and docs (issue 14)."""

from __future__ import annotations

import tomllib

import pytest
from support import ROOT

from mrac_telemetry.cli import main
from mrac_telemetry.config import builtin

SUBCOMMANDS = [
    ["run"],
    ["scenarios"],
    ["config"],
    ["view"],
    ["convert"],
    ["events"],
    ["replay"],
    ["replay", "verify"],
    ["replay", "shadow"],
    ["replay", "resimulate"],
    ["sweep"],
]


def help_text(capsys, argv) -> str:
    with pytest.raises(SystemExit) as exit_:
        main([*argv, "--help"])
    assert exit_.value.code == 0
    return capsys.readouterr().out


@pytest.mark.parametrize("argv", SUBCOMMANDS, ids=" ".join)
def test_help_has_description_and_examples(capsys, argv):
    """--help has a description paragraph and an examples section with a command of its own."""
    text = help_text(capsys, argv)
    usage, description = text.split("\n\n")[:2]
    assert usage.startswith("usage: ") and len(description.split()) >= 8
    examples = text[text.index("\nexamples:\n") :].splitlines()[2:]
    assert examples and examples[0].startswith(f"  mrac-telemetry {argv[0]}")


def test_sweep_help_documents_the_grid_format(capsys):
    """sweep --help shows the grid file's format."""
    from replay.grid_format import GRID_FORMAT

    assert GRID_FORMAT in help_text(capsys, ["sweep"])


def test_docs_hold_the_same_grid_format():
    """docs/sweep-grid.md holds the grid format text exactly as --help shows it."""
    from replay.grid_format import GRID_FORMAT

    assert GRID_FORMAT.rstrip() in (ROOT / "docs" / "sweep-grid.md").read_text()


@pytest.mark.parametrize("table", ["[grid]", "[random]"])
def test_grid_format_examples_are_valid(table):
    """The format's own example tables parse into valid configurations."""
    from replay.grid_format import GRID_FORMAT
    from replay.sweep import candidates_from_spec

    text = "\n".join(line[2:] for line in GRID_FORMAT.splitlines() if line.startswith("  "))
    grid, random = text[: text.index("[random]")], text[text.index("[random]") :]
    spec = tomllib.loads(grid if table == "[grid]" else random)
    spec.pop("base", None)
    candidates = candidates_from_spec(spec, builtin("recommended"))
    assert candidates and all(c.config is not None for c in candidates)

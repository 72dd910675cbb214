"""config --explain: every key documented from the attrs field metadata (issue 14)."""

from __future__ import annotations

import json

import attrs
import pytest

from mrac_telemetry.cli import main
from mrac_telemetry.config import SECTIONS, Config, builtin, key_docs
from mrac_telemetry.errors import UnknownConfigKeyError


def _every_key() -> list[str]:
    keys = [f.name for f in attrs.fields(Config) if f.name not in SECTIONS]
    for section, klass in SECTIONS.items():
        keys += [f"{section}.{f.name}" for f in attrs.fields(klass)]
    return keys


@pytest.mark.parametrize("key", _every_key())
def test_every_key_has_meaning_unit_and_rule(key):
    """Each config field carries a meaning and a unit in its metadata, and a stated rule."""
    (doc,) = key_docs(key)
    assert doc.meaning and doc.unit and doc.rule


def test_key_docs_cover_every_key():
    """key_docs() lists exactly the keys --set accepts, in order."""
    assert [d.key for d in key_docs()] == _every_key()


def test_explain_one_key_prints_default_unit_and_rule(capsys):
    """config --explain KEY prints the key, default, unit, meaning and the cross-key rule."""
    assert main(["config", "--explain", "supervisor.score_off"]) == 0
    out = capsys.readouterr().out
    assert out.splitlines()[0] == f"supervisor.score_off = {Config().supervisor.score_off!r}  [dimensionless]"
    assert "rule: a finite number > 0; < supervisor.score_on" in out


def test_explain_shows_the_chosen_configs_value(capsys):
    """With --config, a key whose value differs from the default shows that config's value."""
    assert main(["config", "--explain", "supervisor.score_on", "--config", "recommended"]) == 0
    assert f"in recommended: {builtin('recommended').supervisor.score_on!r}" in capsys.readouterr().out


def test_explain_json_lists_every_key(capsys):
    """config --explain --json: one object per key."""
    assert main(["config", "--explain", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert [d["key"] for d in data] == _every_key()
    assert {"meaning", "unit", "default", "rule"} <= set(data[0])


def test_explain_unknown_key_suggests():
    """An unknown key names the closest known one."""
    with pytest.raises(UnknownConfigKeyError, match="did you mean 'supervisor.score_off'"):
        key_docs("supervisor.score_of")

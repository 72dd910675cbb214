"""Golden audit reports: the reports of sample_logs/{seed,bias,saturation} equal the committed files
after redacting volatile fields (regenerate with scripts/make_golden_audit.py), and validate."""

from __future__ import annotations

import json

import pytest
from audit.audit_logs import SAMPLE_LOGS, sample_report
from support import GOLDEN

from replay.audit.analysis import redacted


def first_difference(a, b, path="$"):
    """The JSON path of the first difference between two JSON values (None when equal)."""
    if type(a) is not type(b):
        return f"{path}: {type(a).__name__} vs {type(b).__name__}"
    if isinstance(a, dict):
        for key in list(a) + [k for k in b if k not in a]:
            if key not in a or key not in b:
                return f"{path}.{key}: missing on one side"
            found = first_difference(a[key], b[key], f"{path}.{key}")
            if found:
                return found
        return None
    if isinstance(a, list):
        if len(a) != len(b):
            return f"{path}: length {len(a)} vs {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            found = first_difference(x, y, f"{path}[{i}]")
            if found:
                return found
        return None
    return None if a == b else f"{path}: {a!r} vs {b!r}"


@pytest.mark.parametrize("name", SAMPLE_LOGS)
def test_report_equals_golden(name):
    """The fresh report, redacted and passed through JSON, equals tests/golden/audit/<name>.json."""
    fresh = json.loads(json.dumps(redacted(sample_report(name)), allow_nan=False))
    golden = json.loads((GOLDEN / "audit" / f"{name}.json").read_text("utf-8"))
    assert first_difference(fresh, golden) is None, first_difference(fresh, golden)


@pytest.mark.parametrize("name", SAMPLE_LOGS)
def test_golden_validates(name):
    """Each committed golden report validates against the JSON Schema."""
    from audit.test_analysis import validate

    validate(json.loads((GOLDEN / "audit" / f"{name}.json").read_text("utf-8")))


def test_redaction_covers_volatile_fields():
    """generated_at, tool_version and log.path are redacted; nothing else changes."""
    report = sample_report("seed")
    red = redacted(report)
    assert red["generated_at"] == red["tool_version"] == red["log"]["path"] == "<redacted>"
    red["generated_at"], red["tool_version"], red["log"]["path"] = (
        report["generated_at"],
        report["tool_version"],
        report["log"]["path"],
    )
    assert red == report

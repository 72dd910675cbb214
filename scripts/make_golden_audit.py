"""Regenerate tests/golden/audit/{seed,bias,saturation}.json: the audit reports of sample_logs/.

    python scripts/make_golden_audit.py

Volatile fields (generated_at, tool_version, log.path) are redacted the same way the golden test
redacts the fresh reports before comparing them (tests/audit/test_golden_reports.py).
"""

from __future__ import annotations

import json
import os
import re
import sys
from pathlib import Path

os.environ.setdefault("CI", "1")

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from replay.audit.analysis import audit, redacted  # noqa: E402 -- after the sys.path entry above
from replay.loader import load  # noqa: E402

SAMPLES = ("seed", "bias", "saturation")
OUT = ROOT / "tests" / "golden" / "audit"


def readable_json(report) -> str:
    """One key per line, each array of numbers or strings on one line: a diff shows which field moved."""
    text = json.dumps(report, indent=1, allow_nan=False, ensure_ascii=False)
    return re.sub(r"\[\s*\n[^\[\]{}]*?\]", lambda m: re.sub(r"\s*\n\s*", " ", m.group(0)), text)


def main() -> int:
    OUT.mkdir(parents=True, exist_ok=True)
    for name in SAMPLES:
        report = redacted(audit(load(ROOT / "sample_logs" / name / "run.mcap")))
        path = OUT / f"{name}.json"
        path.write_text(readable_json(report) + "\n", "utf-8")
        print(f"{path.relative_to(ROOT)}: {len(report['decisions'])} decisions, {path.stat().st_size / 1e3:.0f} kB")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Regenerate docs/audit.png: the saturation sample run's audit report in headless Chromium.

    python scripts/audit_screenshot.py                 # docs/audit.png (summary, timeline, first decision)
    python scripts/audit_screenshot.py --full out.png  # the whole page

The report is the tool's own: ``replay.audit.analysis.audit`` on sample_logs/saturation,
rendered by ``replay.audit.html.render_html``, loaded from a file:// URL by
tests/audit/browser.py (Debian's chromium over the DevTools pipe).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

os.environ.setdefault("CI", "1")
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from audit.browser import Chromium  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", nargs="?", default=str(ROOT / "docs" / "audit.png"))
    parser.add_argument(
        "--full", action="store_true", help="capture the whole page, not only down to the first decision"
    )
    parser.add_argument("--log", default="sample_logs/saturation/run.mcap", help="relative to the repository root")
    args = parser.parse_args(argv)

    import replay
    from replay.audit.analysis import audit
    from replay.audit.html import render_html

    out = Path(args.out).resolve()
    os.chdir(ROOT)  # the report names the log by the path given: keep it relative
    page = render_html(audit(replay.load(args.log)))
    with tempfile.TemporaryDirectory(prefix="audit-shot-") as tmp:
        path = Path(tmp) / "report.html"
        path.write_text(page, encoding="utf-8")
        with Chromium() as browser:
            visit = browser.visit(path, screenshot=True, clip_below=None if args.full else "#decision-1")
    problems = visit.console_errors + visit.exceptions + visit.requests
    if problems:
        print(f"the page was not clean: {problems}", file=sys.stderr)
        return 1
    out.write_bytes(visit.png)
    print(f"{out}: {visit.size[0]}x{visit.size[1]} px, {len(visit.png) / 1e3:.0f} kB")
    return 0


if __name__ == "__main__":
    sys.exit(main())

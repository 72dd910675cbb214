"""Write docs/foxglove-layout.json, the Foxglove layout of the MCAP logs (mrac_telemetry.sinks.foxglove_layout).

python scripts/make_foxglove_layout.py
"""

from __future__ import annotations

import sys
from pathlib import Path

from mrac_telemetry.sinks.foxglove_layout import layout_json

ROOT = Path(__file__).resolve().parents[1]
TARGET = ROOT / "docs" / "foxglove-layout.json"


def main() -> int:
    TARGET.write_text(layout_json(p=2), encoding="utf-8")
    print(f"wrote {TARGET.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Number formatting shared by the HTML and Markdown renderers.

Every value of the report passes through one of these before it is shown: a missing value
(``None``, NaN, an absent key) reads as an em dash, never as ``None`` or ``nan``; floats get
four significant digits unless a quantity asks for more (times to the log's resolution).
"""

from __future__ import annotations

import math
from numbers import Integral, Real
from typing import Any

MISSING = "—"


def is_number(v: Any) -> bool:
    """A finite real that is not a bool."""
    kind = type(v)
    if kind is float:
        return math.isfinite(v)
    if kind is int:
        return True
    return isinstance(v, Real) and not isinstance(v, bool) and math.isfinite(float(v))


def num(v: Any, sig: int = 4) -> str:
    """A value with ``sig`` significant digits; integers exact; missing as an em dash."""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, Integral):
        return f"{int(v):,}" if abs(int(v)) >= 100_000 else str(int(v))
    if not is_number(v):
        return MISSING if v is None or isinstance(v, Real) else str(v)
    v = float(v)
    if v == 0.0:
        return "0"
    a = abs(v)
    if 1e-3 <= a < 1e6:
        digits = max(0, sig - 1 - math.floor(math.log10(a)))
        text = f"{v:.{digits}f}"
        if "." in text:
            text = text.rstrip("0").rstrip(".")
        return "0" if text in ("-0", "") else text
    mantissa, exponent = f"{v:.{sig - 1}e}".split("e")
    mantissa = mantissa.rstrip("0").rstrip(".") if "." in mantissa else mantissa
    return f"{mantissa}e{int(exponent)}"


def signed(v: Any, sig: int = 4) -> str:
    """A signed change: always with its sign (``+0.12``, ``−0.3``)."""
    if not is_number(v):
        return MISSING
    text = num(v, sig)
    return text if text.startswith("-") else f"+{text}"


def time_s(v: Any, decimals: int = 2) -> str:
    """A time in seconds with the log's resolution: ``43.30 s``."""
    if not is_number(v):
        return MISSING
    return f"{float(v):.{decimals}f} s"


def time_decimals(dt: Any) -> int:
    """Decimals that resolve one step of ``dt`` (2 for 10 ms, 3 for 1 ms), at least 2."""
    if not is_number(dt) or dt <= 0:
        return 2
    return max(2, min(6, math.ceil(-math.log10(float(dt)) - 1e-9)))


def percent(v: Any) -> str:
    """A fraction as a percentage: ``0.978`` → ``97.8 %``."""
    if not is_number(v):
        return MISSING
    return f"{100.0 * float(v):.1f} %"


def vector(values: Any, sig: int = 4) -> str:
    """A parameter vector: ``[−0.293, 2.073]``."""
    if values is None:
        return MISSING
    try:
        items = list(values)
    except TypeError:
        return num(values, sig)
    return "[" + ", ".join(num(v, sig) for v in items) + "]"


def short_hash(h: Any, n: int = 12) -> str:
    """The first ``n`` hex digits of a config hash."""
    return h[:n] if isinstance(h, str) and h else MISSING

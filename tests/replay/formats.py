"""Float formatting of the seed's MATLAB and Mathematica programs, to synthesize CSV fixtures.

Neither MATLAB nor Mathematica runs here, so their CSVs are synthesized from the Python
golden file (tests/golden/seed_python.csv) with each program's documented formatting:

* MATLAB (section 12): the header by ``fprintf``, the rows by
  ``dlmwrite(file, logData, '-append', 'delimiter', ',', 'precision', '%.12g')``: C
  ``printf("%.12g")`` of every double (``0``, ``1``, ``-5.58022753124e-05``), ``\\n`` line ends;
* Mathematica (section 13): ``Export[file, Prepend[logData, header], "CSV"]``, which writes
  each machine real as ``ToString[x, InputForm]``: the shortest round-trip digits, a
  trailing ``.`` on integral values (``0.``, ``1.``), ``*^`` exponents outside
  [1e-5, 1e6) (``1.3479146407448482*^-9``), ``Boole`` flags as integers (``0``, ``1``), and
  the header strings quoted.

    python tests/replay/formats.py      # rewrites tests/golden/seed_*_synth.csv
"""

from __future__ import annotations

import csv
from decimal import Decimal
from pathlib import Path

GOLDEN = Path(__file__).resolve().parents[1] / "golden"
FLAG_COLUMNS = ("alarm", "frozen")


def matlab_g12(x: float) -> str:
    """MATLAB dlmwrite '%.12g' (C printf semantics)."""
    if x != x:
        return "NaN"
    if x in (float("inf"), float("-inf")):
        return "Inf" if x > 0 else "-Inf"
    return f"{x:.12g}"


def mathematica_inputform(x: float) -> str:
    """ToString[x, InputForm] for a machine real."""
    if x != x:
        return "Indeterminate"
    if x in (float("inf"), float("-inf")):
        return "Infinity" if x > 0 else "-Infinity"
    if x == 0.0:
        return "0."
    sign = "-" if x < 0 else ""
    d = Decimal(repr(abs(x))).normalize()  # the shortest round-trip digits
    digits = "".join(map(str, d.as_tuple().digits))
    exponent = len(digits) - 1 + d.as_tuple().exponent  # x = d1.d2d3... * 10^exponent
    if 1e-5 <= abs(x) < 1e6:
        text = format(d, "f")
        return sign + (text if "." in text else text + ".")
    return f"{sign}{digits[0]}.{digits[1:]}*^{exponent}"


def _rows():
    with open(GOLDEN / "seed_python.csv", newline="", encoding="utf-8") as fh:
        reader = csv.reader(fh)
        header = next(reader)
        return header, [[float(v) for v in row] for row in reader]


def write_matlab(path: Path) -> None:
    header, rows = _rows()
    with open(path, "w", newline="", encoding="utf-8") as fh:
        fh.write(",".join(header) + "\n")
        for row in rows:
            fh.write(",".join(matlab_g12(v) for v in row) + "\n")


def write_mathematica(path: Path) -> None:
    header, rows = _rows()
    flags = {header.index(name) for name in FLAG_COLUMNS}
    with open(path, "w", newline="", encoding="utf-8") as fh:
        fh.write(",".join(f'"{h}"' for h in header) + "\n")
        for row in rows:
            fh.write(
                ",".join(str(int(v)) if i in flags else mathematica_inputform(v) for i, v in enumerate(row)) + "\n"
            )


if __name__ == "__main__":
    write_matlab(GOLDEN / "seed_matlab_synth.csv")
    write_mathematica(GOLDEN / "seed_mathematica_synth.csv")
    print("wrote", GOLDEN / "seed_matlab_synth.csv", GOLDEN / "seed_mathematica_synth.csv")

"""Reads the seed lesson's 15-column CSV log: :func:`read_seed_csv` (header check, row parsing).

Accepts the log as written by any of the seed's five reference programs (same header,
different float formatting: Python ``repr``, C++ ``ostream`` and Java ``%.12g`` with 12
significant digits, MATLAB ``dlmwrite`` ``%.12g``, Mathematica ``Export`` of machine reals
with forms like ``0.`` and ``1.2*^-9``). What the file does not hold is reconstructed by
:mod:`replay.seed_csv_reconstruction`.
"""

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mrac_telemetry.config import Config, builtin
from mrac_telemetry.errors import LogFormatError, SeedCsvFieldError
from mrac_telemetry.scenarios import Label
from mrac_telemetry.sinks.seed_csv import SEED_CSV_COLUMNS
from mrac_telemetry.telemetry.decoded_log import Damage

from .run_log import RunLog
from .seed_csv_reconstruction import csv_run_log

_NUMBER_CHARS = frozenset("0123456789+-.eE")


def parse_number(text: str) -> float:
    """One CSV field of any of the seed's programs as a float; ValueError when it is not one.

    Accepts Python ``repr``, C/Java/MATLAB ``%g`` forms, Mathematica's ``0.`` and
    ``1.2*^-9`` exponent form, and the non-finite spellings nan/NaN, inf/Inf/Infinity.
    """
    s = text.strip()
    if "*^" in s:
        s = s.replace("*^", "e", 1)
    if not s:
        raise SeedCsvFieldError("empty field")
    if not _NUMBER_CHARS.issuperset(s):
        low = s.lstrip("+-").lower()
        if low not in ("nan", "inf", "infinity"):
            raise SeedCsvFieldError(s)
    return float(s)


def _split_lines(data: bytes) -> list[tuple[int, bytes, bool]]:
    """(byte offset, line without terminator, terminated?) for every line."""
    out = []
    pos = 0
    n = len(data)
    while pos < n:
        end = data.find(b"\n", pos)
        if end < 0:
            out.append((pos, data[pos:].rstrip(b"\r"), False))
            break
        out.append((pos, data[pos:end].rstrip(b"\r"), True))
        pos = end + 1
    return out


def _header_fields(line: str) -> list[str]:
    import csv

    try:
        return [f.strip() for f in next(csv.reader([line]))]
    except (csv.Error, StopIteration) as exc:
        raise SeedCsvFieldError(str(exc) or "empty header") from exc


def _seed_labels(steps: int, cfg: Config) -> tuple[Label, ...]:
    from mrac_telemetry.scenarios import make_scenario

    scenario = make_scenario("seed", cfg)
    return tuple(scenario.labels) if steps == scenario.steps else ()


def _line_text(offset: int, raw: bytes, line_no: int, src: str) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        message = f"line {line_no}: not UTF-8 text ({exc.reason})"
        raise LogFormatError(message, path=src, offset=offset + exc.start) from None


def _check_header(line: tuple[int, bytes, bool], src: str) -> None:
    """The first line must be the seed's header, field by field."""
    header_offset, header_raw, _ = line
    try:
        header = _header_fields(_line_text(header_offset, header_raw, 1, src))
    except ValueError as exc:
        message = f"line 1: the header does not parse as CSV ({exc})"
        raise LogFormatError(message, path=src, offset=header_offset) from None
    expected = list(SEED_CSV_COLUMNS)
    if header == expected:
        return
    for i, (got, want) in enumerate(zip(header, expected)):
        if got != want:
            raise LogFormatError(
                f"line 1, column {i + 1}: expected header field {want!r}, got {got!r} "
                f"(the seed's header is {','.join(expected)})",
                path=src,
                offset=header_offset,
            )
    raise LogFormatError(
        f"line 1: expected the seed's {len(expected)} header fields, got {len(header)} "
        f"(the seed's header is {','.join(expected)})",
        path=src,
        offset=header_offset,
    )


def _parse_rows(body: list[tuple[int, bytes, bool]], src: str) -> tuple[list[list[float]], Damage | None]:
    """Every data row as floats; a last row cut short without its line end is dropped as damage."""
    expected = SEED_CSV_COLUMNS
    ncol = len(expected)
    rows: list[list[float]] = []
    for index, (offset, raw, terminated) in enumerate(body):
        line_no = index + 2
        fields = _line_text(offset, raw, line_no, src).split(",")
        if len(fields) != ncol:
            last = index == len(body) - 1
            if last and not terminated and len(fields) < ncol:
                return rows, Damage(
                    statement=(
                        f"line {line_no} is cut short ({len(fields)} of {ncol} fields, no line end): "
                        f"an interrupted write; that 1 sample (step {index}) is lost, "
                        f"the {index} rows before it are intact"
                    ),
                    bytes_lost=len(raw),
                    samples_lost=1,
                    first_bad_offset=offset,
                )
            raise LogFormatError(f"line {line_no}: expected {ncol} fields, got {len(fields)}", path=src, offset=offset)
        values = []
        col_offset = offset
        for c, field in enumerate(fields):
            try:
                values.append(parse_number(field))
            except ValueError:
                raise LogFormatError(
                    f"line {line_no}, column {c + 1} ({expected[c]}): expected a number, got {field.strip()!r}",
                    path=src,
                    offset=col_offset,
                ) from None
            col_offset += len(field.encode("utf-8")) + 1
        rows.append(values)
    return rows, None


def read_seed_csv(
    path: str | Path,
    config: Config | None = None,
    labels: Sequence[Label] | None = None,
) -> RunLog:
    """Load a seed 15-column CSV (any of the five programs' float formats) as a RunLog.

    Raises LogFormatError naming the file, line and column for a wrong header, a field
    that is not a number, a row with the wrong number of fields, or a time column that
    is not k·dt. A last line cut short without its line terminator (an interrupted write)
    is dropped and reported in ``damage``; every complete row is kept.
    """
    path = Path(path)
    cfg = builtin("seed") if config is None else config
    src = str(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise LogFormatError(f"cannot read: {exc.strerror or exc}", path=src) from exc
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    if b"\n" not in data and b"\r" in data:  # classic Mac line ends (CR only): the same rows
        data = data.replace(b"\r", b"\n")
    lines = _split_lines(data)
    while lines and not lines[-1][1].strip():
        lines.pop()  # trailing blank lines
    if not lines:
        raise LogFormatError("empty file (expected the seed's 15-column header)", path=src, offset=0)
    _check_header(lines[0], src)
    body = lines[1:]
    rows, damage = _parse_rows(body, src)
    if not rows:
        raise LogFormatError("no data rows after the header", path=src, offset=len(data))

    table = np.array(rows, dtype=np.float64)
    cols = {name: table[:, i] for i, name in enumerate(SEED_CSV_COLUMNS)}
    _check_csv_columns(cols, cfg, src, body)
    return csv_run_log(src, cols, cfg, labels, damage)


def _check_csv_columns(cols: dict[str, np.ndarray], cfg: Config, src: str, body) -> None:
    n = len(cols["time"])
    expected_t = np.arange(n) * cfg.dt
    tol = 1e-9 * np.maximum(1.0, np.abs(expected_t))
    bad = np.flatnonzero(~(np.abs(cols["time"] - expected_t) <= tol))
    if len(bad):
        k = int(bad[0])
        raise LogFormatError(
            f"line {k + 2}, column 1 (time): expected {float(expected_t[k])!r} (step {k} at dt = {cfg.dt!r}), "
            f"got {float(cols['time'][k])!r}",
            path=src,
            offset=body[k][0],
        )
    for c, name in ((14, "alarm"), (15, "frozen")):
        bad = np.flatnonzero((cols[name] != 0.0) & (cols[name] != 1.0))
        if len(bad):
            k = int(bad[0])
            raise LogFormatError(
                f"line {k + 2}, column {c} ({name}): expected 0 or 1, got {float(cols[name][k])!r}",
                path=src,
                offset=body[k][0],
            )

"""Reads a recording written by :class:`~.rerun_sink.RerunSink` back into records: :func:`read_rrd`.

``mrac/samples`` (with the plot entities, in recordings of earlier writers) holds every field of every
sample, bit for bit;
``mrac/events`` every field of every event record; the recording properties hold the
config TOML and hash, the scenario and the run metadata. Event windows are re-cut from
the samples by step, exactly as the writer cut them (``mrac/windows`` has their counts).
"""

from __future__ import annotations

import json
import tempfile
import zlib
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from ..config import Config
from ..errors import ConfigError, LogFormatError
from ..record_layout import EV_TELEMETRY_GAP, EVENT_DTYPE, INPUT_DTYPE, SCHEMA_VERSIONS_READ, sample_dtype
from ..telemetry.decoded_log import Damage, DecodedLog
from ..telemetry.events import EventWindow, dt_ns
from ..telemetry.log_checks import (
    carries_window,
    checked_labels,
    declared_problems,
    metadata_problems,
    step_problems,
    window_kinds,
)
from ..telemetry.schema_upgrade import upgraded_samples
from ..telemetry.sink import LOG_FORMAT, interruption_statement
from .rerun_layout import (
    DIGESTS,
    EVENTS,
    INPUTS,
    RECORD,
    SAMPLES,
    TIMELINE,
    WINDOWS,
    block_digest,
    plot_component,
    plot_entities,
    plotted_fields,
)
from .rrd_screen import screen_file, write_kept


def _chunks(path: Path, problems: list[str], lost: dict[str, int]):
    """(chunks, bytes, footerless): every chunk of the recording; a file cut short gives the chunks of its
    complete messages, a damaged message is left out (loss stated in ``problems``, counted in ``lost``).

    ``footerless``: the file ends exactly after a complete message but has no End message and
    trailer. That is the reproducible form (``SOURCE_DATE_EPOCH``: :func:`.rrd_stream.canonicalize`
    drops the footer) or a writer stopped between two messages; the caller tells them apart by
    the run summary, which a closed recording always holds.
    """
    from rerun.chunk import RrdReader

    screened = screen_file(path)  # the Rust reader aborts the process on some malformed chunks
    buf, clean, closed, screen = screened.buf, screened.clean, screened.closed, screened.screen
    problems += screen.rejected
    footerless = not closed and clean == len(buf)
    cut = 0 if closed or footerless else len(buf) - clean
    lost.update(
        bytes=screen.rejected_bytes + cut,
        chunks=len(screen.rejected),
        first=min([start for start, _ in screen.rejected_spans] + ([clean] if cut else []), default=-1),
    )
    if cut:
        problems.append(
            f"the file is cut short: it ends inside a message or without its closing manifest at offset "
            f"{clean}; the {len(buf) - clean} bytes after the last complete message are not read"
        )
    prefix = path  # what Rust may not see is left out of a temporary copy of the rest
    try:
        if closed and not screen.rejected:
            return RrdReader(str(path)).store().stream().to_chunks(), buf, False
        import warnings

        with warnings.catch_warnings(), tempfile.TemporaryDirectory(prefix="mrac-rrd-prefix-") as tmp:
            warnings.simplefilter("ignore")  # "legacy format" warning: a stream without manifest
            if closed or not footerless or screen.rejected:
                prefix = write_kept(buf, screen, Path(tmp) / "prefix.rrd")
            return RrdReader(str(prefix)).stream().to_chunks(), buf, footerless
    except Exception as exc:  # the Rust reader names the problem; keep its words, of the user's file
        words = str(exc).replace(str(prefix), str(path))
        raise LogFormatError(f"not a readable .rrd file: {words}", path=str(path)) from None


def _tables(path: Path, problems: list[str]):
    """(static rows by entity, temporal tables by entity, the file's bytes, footerless, what was lost)."""
    lost: dict[str, int] = {}
    chunks, buf, footerless = _chunks(path, problems, lost)
    static: dict[str, dict[str, Any]] = {}
    temporal: dict[str, list] = {}
    for chunk in chunks:
        batch = chunk.to_record_batch()
        if chunk.is_static:
            row = static.setdefault(chunk.entity_path, {})
            for i, field in enumerate(batch.schema):
                if field.name != "rerun.controls.RowId":
                    row[field.name] = batch.column(i).to_pylist()[-1]
        else:
            batch = batch.drop_columns(["rerun.controls.RowId"])
            # timelines and components may share a name ("step"): prefix the timelines
            names = [
                f"index:{f.name}" if (f.metadata or {}).get(b"rerun:kind") == b"index" else f.name for f in batch.schema
            ]
            temporal.setdefault(chunk.entity_path, []).append(batch.rename_columns(names))
    try:
        tables = {entity: pa.Table.from_batches(batches) for entity, batches in temporal.items()}
    except (pa.ArrowException, ValueError) as exc:
        raise LogFormatError(f"the recording's chunks do not agree on their columns: {exc}", path=str(path)) from None
    return static, tables, buf, footerless, lost


def _with_steps(tables: dict, dt: int, path: Path) -> dict:
    """Every table with its ``index:step``: the step timeline of recordings that have one, else their time
    on the t timeline over ``dt`` ns (the writer's t is step * dt exactly; a remainder is damage)."""
    out = {}
    for entity, table in tables.items():
        if "index:step" not in table.column_names and f"index:{TIMELINE}" in table.column_names:
            times = table.column(f"index:{TIMELINE}").combine_chunks()
            if times.null_count:
                raise LogFormatError(f"entity {entity}: a row without a time on timeline {TIMELINE}", path=str(path))
            steps, rest = np.divmod(times.cast(pa.int64()).to_numpy(), dt)
            if rest.any():
                at = int(np.flatnonzero(rest)[0])
                raise LogFormatError(
                    f"entity {entity} row {at}: time {int(times[at].cast(pa.int64()).as_py())} ns on timeline "
                    f"{TIMELINE} is not a whole number of steps of {dt} ns",
                    path=str(path),
                )
            table = table.append_column("index:step", pa.array(steps, pa.int64()))
        out[entity] = table
    return out


def _sorted(table):
    """The table in step order (the writer's order already, so the sort is skipped: it copied every column)."""
    steps = table.column("index:step").to_numpy()
    if len(steps) < 2 or bool((steps[1:] >= steps[:-1]).all()):  # a stable sort of sorted rows is the identity
        return table
    return table.sort_by([("index:step", "ascending")])


def _records(table, dtype: np.dtype, path: Path, entity: str, skip: set[str] = frozenset()) -> np.ndarray:
    """Rebuild records from an archive table: one ``record`` column of one struct per row (the sample archive
    since 0.41's fast sink), or one column per field (one list value per scalar field, n per vector)."""
    if RECORD in table.column_names:
        return _struct_records(table, dtype, path, entity, skip)
    out = np.zeros(table.num_rows, dtype)
    for name in dtype.names:
        if name.startswith("_") or name in skip:
            continue
        if name not in table.column_names:
            raise LogFormatError(f"entity {entity} has no column {name!r}", path=str(path))
        column = table.column(name).combine_chunks()
        width = dtype.fields[name][0].shape[0] if dtype.fields[name][0].shape else 1
        offsets = column.offsets.to_numpy()
        if len(column.values) != width * table.num_rows or not (np.diff(offsets) == width).all():
            raise LogFormatError(f"entity {entity} column {name!r}: expected {width} value(s) per row", path=str(path))
        _place(out, name, column.values, entity, path)
    return out


def _place(out: np.ndarray, name: str, values: pa.Array, entity: str, path: Path) -> None:
    """``values`` (every row's, flat) into field ``name`` of ``out``, when they are of the field's own type
    and none is null (a null read as NaN, or a float cast to an integer field, would change a value)."""
    expected = pa.from_numpy_dtype(out.dtype.fields[name][0].base)
    if values.type != expected or values.null_count:
        found = f"{values.null_count} null value(s)" if values.type == expected else f"type {values.type}"
        raise LogFormatError(
            f"entity {entity} field {name!r}: expected {expected} values, found {found}", path=str(path)
        )
    out[name] = values.to_numpy(zero_copy_only=False).reshape(out[name].shape)


def _struct_records(table, dtype: np.dtype, path: Path, entity: str, skip: set[str]) -> np.ndarray:
    """Records from the ``record`` column: a list of one struct per row, a vector field a fixed-size list."""
    out = np.zeros(table.num_rows, dtype)
    column = table.column(RECORD).combine_chunks()
    if not pa.types.is_struct(column.type.value_type) or not (np.diff(column.offsets.to_numpy()) == 1).all():
        raise LogFormatError(f"entity {entity} column {RECORD!r}: expected one struct per row", path=str(path))
    records = column.flatten()
    for name in dtype.names:
        if name.startswith("_") or name in skip:
            continue
        if records.type.get_field_index(name) < 0:
            raise LogFormatError(f"entity {entity} has no field {name!r} in its {RECORD!r} column", path=str(path))
        field = records.field(name)
        shape = dtype.fields[name][0].shape
        if shape:
            if not pa.types.is_fixed_size_list(field.type) or field.type.list_size != shape[0]:
                raise LogFormatError(
                    f"entity {entity} field {name!r}: expected {shape[0]} value(s) per row", path=str(path)
                )
            field = field.flatten()
        _place(out, name, field, entity, path)
    return out


def _samples(tables, dtype: np.dtype, simulated: bool, path: Path, problems: list[str]) -> np.ndarray:
    """Sample records from the archive entity, whose chunks hold every plot's series too (one component per
    plot, :func:`.rerun_layout.plot_component`); recordings of earlier writers hold the series on the plot
    entities, as ``Scalars:scalars``.

    There, every entity holds each step once; a file cut short can hold a block's plot rows
    without its archive rows (or the reverse): only the steps every entity holds are returned,
    and the rest is stated.
    """
    if "/" + SAMPLES not in tables:
        return np.zeros(0, dtype)
    plots = plot_entities(dtype["theta"].shape[0], simulated)
    sorted_tables = {SAMPLES: _sorted(tables["/" + SAMPLES])}
    together = any(plot_component(entity) in sorted_tables[SAMPLES].column_names for entity in plots)
    if not together:
        for entity in plots:
            table = tables.get("/" + entity)
            sorted_tables[entity] = _sorted(table) if table is not None else None
    common = None
    for entity, table in sorted_tables.items():
        steps = np.zeros(0, np.int64) if table is None else table.column("index:step").to_numpy()
        if len(np.unique(steps)) != len(steps):
            raise LogFormatError(f"entity {entity} holds some step twice", path=str(path))
        common = steps if common is None else np.intersect1d(common, steps)
    for entity, table in sorted_tables.items():
        held = 0 if table is None else table.num_rows
        if held != len(common):
            problems.append(
                f"entity {entity} holds {held} rows, only {len(common)} steps are held by every sample entity "
                "(the others are not returned)"
            )
            if table is not None:
                keep = np.isin(table.column("index:step").to_numpy(), common)
                sorted_tables[entity] = table.filter(pa.array(keep))
    samples = _records(sorted_tables[SAMPLES], dtype, path, SAMPLES, skip=plotted_fields(plots))
    for entity, (fields, _, _) in plots.items():
        if len(samples) == 0:
            break
        holder, name = (SAMPLES, plot_component(entity)) if together else (entity, "Scalars:scalars")
        table = sorted_tables[holder]
        if name not in table.column_names:
            raise LogFormatError(f"entity {holder} has no column {name!r}", path=str(path))
        column = table.column(name).combine_chunks()
        if not (np.diff(column.offsets.to_numpy()) == len(fields)).all():
            expected = f"expected {len(fields)} scalars per row"
            raise LogFormatError(f"entity {holder} column {name!r}: {expected}", path=str(path))
        if column.values.type != pa.float64() or column.values.null_count:
            found = f"{column.values.null_count} null value(s)" if column.values.type == pa.float64() else column.type
            raise LogFormatError(
                f"entity {holder} column {name!r}: expected float64 scalars, found {found}", path=str(path)
            )
        values = column.values.to_numpy(zero_copy_only=False)
        values = values[column.offsets[0].as_py() :][: len(fields) * len(samples)].reshape(len(samples), len(fields))
        for j, field in enumerate(fields):
            if field.endswith("]"):
                name, i = field[:-1].split("[")
                samples[name][:, int(i)] = values[:, j]
            else:
                samples[field] = values[:, j]
    return samples


def _sample_schema(meta: dict[str, Any], path: Path) -> int:
    """The recording's sample schema version (schema 1 recordings lack ``elapsed``: read as NaN)."""
    schema = meta.get("sample_schema_version", 1)
    if isinstance(schema, bool) or schema not in SCHEMA_VERSIONS_READ:
        raise LogFormatError(
            f"the run record's sample_schema_version is {schema!r}: this version reads "
            f"{', '.join(map(str, SCHEMA_VERSIONS_READ))} (a newer mrac-telemetry wrote it?)",
            path=str(path),
        )
    return schema


def _first(value):
    return value[0] if isinstance(value, list) else value


def read_rrd(path: str | Path) -> DecodedLog:
    """Read a recording written by :class:`RerunSink` back into records (bit-identical values).

    A damaged recording yields what is intact plus a :class:`Damage` statement: a file cut
    short gives back the samples of its complete messages; a failed integrity crc, a run
    record with keys missing, or fewer samples than declared are stated. A file without
    footer that holds its run summary (the reproducible form) is complete. A message Rerun's
    Rust reader could abort the process on is left out and stated (:mod:`.rrd_screen`). What
    cannot be decoded at all raises LogFormatError.
    """
    path = Path(path)
    if not path.is_file():
        raise LogFormatError("no such file", path=str(path))
    problems: list[str] = []
    static, tables, buf, footerless, lost = _tables(path, problems)
    meta, scenario, config = _run_record(static, path)
    checks: dict[str, dict[str, Any]] = {}
    _check_integrity(static.get("/__properties/integrity"), buf, footerless, problems, checks)
    _check_source(static.get("/__properties/source_damage"), problems, checks)
    summary = _closing_summary(static.get("/__properties/summary"), footerless, problems)
    meta["summary"] = summary if isinstance(summary, dict) else {}
    meta["file"] = str(path)
    found = metadata_problems(meta, summary, config, scenario)
    if scenario:
        scenario["labels"], bad_labels = checked_labels(scenario)
        found += bad_labels
    detail = "; ".join(found) or "run record, summary, config agree"
    checks["metadata"] = {"ran": True, "passed": not found, "detail": detail}
    problems += found
    tables = _with_steps(tables, dt_ns(config.dt), path)
    schema = _sample_schema(meta, path)
    dtype = sample_dtype(config.adaptation.dimension, schema)
    samples = _samples(tables, dtype, bool(meta.get("simulated", False)), path, problems)
    samples = _check_digests(samples, tables.get("/" + DIGESTS), problems, checks)
    samples = upgraded_samples(samples, schema, config, str(path))  # the digests hold the recorded bytes
    events = _events(tables, path)
    gaps = [(int(ev["step"]), int(ev["count"])) for ev in events if ev["kind"] == EV_TELEMETRY_GAP]
    _check_counts(samples, gaps, meta, summary, problems, checks)
    windows = _windows(samples, events, tables.get("/" + WINDOWS), meta, path, problems)
    meta["checks"] = checks
    return DecodedLog(
        source=str(path),
        samples=samples,
        events=events,
        config=config,
        scenario=scenario,
        metadata=meta,
        windows=windows,
        gaps=gaps,
        damage=_damage(problems, lost, meta, samples, events),
        **_journal(tables.get("/" + INPUTS), meta, path),
    )


def _journal(table, meta: dict[str, Any], path: Path) -> dict[str, Any]:
    """A rig's input journal (``mrac/inputs``) and the inputs its full journal lost; none without the entity."""
    if table is None:
        return {}
    table = _sorted(table)
    journal = _records(table, INPUT_DTYPE, path, INPUTS)
    lost = _records(table, np.dtype([("inputs_lost", "<i8")]), path, INPUTS)["inputs_lost"]
    in_summary = ((meta.get("summary") or {}).get("rig") or {}).get("inputs_lost", 0)
    return {"journal": journal, "journal_lost": int(max(lost.max(initial=0), in_summary or 0))}


def _run_record(static, path: Path) -> tuple[dict[str, Any], dict[str, Any], Config]:
    """The run record, scenario and config of the ``mrac`` property (what cannot be decoded raises)."""
    props = static.get("/__properties/mrac")
    if props is None:
        raise LogFormatError("no mrac recording property: not a recording written by mrac-telemetry", path=str(path))
    try:
        meta = json.loads(_first(props["run_json"]))
        scenario = json.loads(_first(props["scenario_json"]))
        toml, recorded_hash = _first(props["config_toml"]), _first(props["config_sha256"])
    except (KeyError, ValueError, TypeError) as exc:
        raise LogFormatError(f"the mrac recording property is incomplete: {exc}", path=str(path)) from None
    if not isinstance(meta, dict) or not isinstance(scenario, dict) or not isinstance(toml, str):
        raise LogFormatError(
            "the mrac recording property does not hold the run record, scenario and config", path=str(path)
        )
    if meta.get("format") != LOG_FORMAT:
        raise LogFormatError(f"run metadata format is {meta.get('format')!r}, expected {LOG_FORMAT!r}", path=str(path))
    try:
        config = Config.from_toml(toml, source=f"{path}: property mrac")
    except ConfigError as exc:
        raise LogFormatError(f"property mrac: the recorded config is invalid: {exc}", path=str(path)) from None
    if config.hash != recorded_hash:
        raise LogFormatError(
            f"property mrac: the TOML hashes to {config.hash}, the recorded sha256 is {recorded_hash}", path=str(path)
        )
    return meta, scenario, config


def _check_source(source_damage, problems: list[str], checks: dict) -> None:
    """A recording converted from a damaged log (``convert --allow-damaged``) carries that damage."""
    if source_damage is not None:
        problems.append(
            f"converted from a damaged log ({_first(source_damage.get('source', ['?']))}): "
            f"{_first(source_damage.get('statement', ['(no statement)']))}"
        )
    checks["source"] = {
        "ran": True,
        "passed": source_damage is None,
        "detail": "converted from a damaged log" if source_damage else "no damaged source",
    }


def _closing_summary(summary_prop, footerless: bool, problems: list[str]) -> dict[str, Any] | None:
    """The run summary (None if absent or not JSON, stated), and the interruption it records."""
    summary = None
    if summary_prop:
        try:
            summary = json.loads(_first(summary_prop["summary_json"]))
        except (KeyError, ValueError, TypeError):
            problems.append("the summary property does not hold JSON")
    else:  # a reproducible recording has no footer by design, but always its summary
        problems.append(
            "the run summary was never written (the recording has no summary property"
            + (", the file has no footer" if footerless else "")
            + "): the writer did not close the run (killed, or its disk filled)"
        )
    if not isinstance(summary, dict):
        return None
    if isinstance(summary.get("interrupted"), dict):  # closed cleanly, but short of its planned steps
        problems.append(interruption_statement(summary["interrupted"]))
    return summary


def _events(tables, path: Path) -> np.ndarray:
    if "/" + EVENTS not in tables:
        return np.zeros(0, EVENT_DTYPE)
    table = tables["/" + EVENTS]
    order = np.argsort(table.column("index").combine_chunks().values.to_numpy(), kind="stable")
    return _records(table.take(order), EVENT_DTYPE, path, EVENTS)


def _check_counts(samples: np.ndarray, gaps, meta, summary, problems: list[str], checks: dict) -> None:
    """Steps unique and in order, and as many as the run record and the summary declare."""
    order_problems = step_problems(samples["step"], gaps)
    detail = "; ".join(order_problems) or "steps unique and in order"
    checks["step_continuity"] = {"ran": True, "passed": not order_problems, "detail": detail}
    problems += order_problems
    short = declared_problems(len(samples), sum(c for _, c in gaps), meta, summary)
    detail = "; ".join(short) or f"{len(samples)} samples as declared"
    checks["declared_counts"] = {"ran": True, "passed": not short, "detail": detail}
    problems += short


def _damage(problems: list[str], lost: dict[str, int], meta, samples: np.ndarray, events: np.ndarray) -> Damage | None:
    if not problems:
        return None
    written = meta["summary"].get("samples_written", meta.get("steps"))
    samples_lost = max(0, int(written) - len(samples)) if isinstance(written, int) else None
    held = f"{len(samples)} samples"
    if len(samples):
        held += f" (steps {int(samples['step'][0])}-{int(samples['step'][-1])})"
    return Damage(
        statement="; ".join(problems) + f"; the recording holds {held} and {len(events)} events",
        bytes_lost=lost["bytes"],
        chunks_lost=lost["chunks"],
        samples_lost=samples_lost,
        first_bad_offset=lost["first"] if lost["first"] >= 0 else None,
    )


def _check_digests(samples: np.ndarray, table, problems: list[str], checks: dict) -> np.ndarray:
    """Samples whose block crc32 matches the writer's; a block that differs is not returned (recordings of
    older writers carry no digests: the check does not run)."""
    if table is None:
        checks["sample_digests"] = {"ran": False, "passed": None, "detail": "the recording carries no sample digests"}
        return samples
    names = ("first_step", "last_step", "count", "crc32")
    columns = [table.column(name).combine_chunks().values.to_numpy() for name in names]
    steps = samples["step"]
    keep = np.zeros(len(samples), bool)
    bad = []
    for first, last, count, crc in zip(*columns):
        a, b = np.searchsorted(steps, [first, last], side="left")
        b = b + 1 if b < len(steps) and steps[b] == last else b
        if a == b:
            continue  # the block is not in the file (cut): counted by the declared counts
        if b - a != count or block_digest(samples[a:b]) != int(crc) & 0xFFFFFFFF:
            bad.append((int(first), int(last), b - a))
        else:
            keep[a:b] = True
    unverified = int((~keep).sum()) - sum(n for _, _, n in bad)
    if bad:
        problems.append(
            f"{len(bad)} block(s) of samples fail their crc32 (first: steps {bad[0][0]}-{bad[0][1]}): "
            f"their {sum(n for _, _, n in bad)} samples are not returned"
        )
    if unverified:
        problems.append(f"{unverified} samples have no digest (their block's digest is not in the file): not returned")
    checks["sample_digests"] = {
        "ran": True,
        "passed": not bad and not unverified,
        "detail": f"{len(columns[0])} blocks, {len(bad)} failed, {unverified} without digest",
    }
    return samples[keep]


def _check_integrity(prop, buf: bytes, footerless: bool, problems: list[str], checks: dict) -> None:
    """The writer's crc32 of the bytes before its last property (absent from recordings of older writers).

    A file without footer comes from a writer that has the property (the reproducible form
    ends with it) or from one that never finished: there, its absence is damage.
    """
    if prop is None and footerless:
        detail = "the file has neither footer nor integrity property: the writer did not finish"
        problems.append(detail)
        checks["integrity_crc"] = {"ran": True, "passed": False, "detail": detail}
        return
    if prop is None:
        detail = "the recording carries no integrity property"
        checks["integrity_crc"] = {"ran": False, "passed": None, "detail": detail}
        return
    try:
        length, crc = int(_first(prop["prefix_bytes"])), int(_first(prop["prefix_crc32"]))
    except (KeyError, TypeError, ValueError):
        problems.append("the integrity property is malformed")
        checks["integrity_crc"] = {"ran": True, "passed": False, "detail": "malformed"}
        return
    actual = zlib.crc32(buf[:length]) if 0 < length <= len(buf) else None
    ok = actual == crc
    if not ok:
        problems.append(
            f"the recording's integrity crc32 of its first {length} bytes is "
            + (
                f"0x{actual:08x}, the writer recorded 0x{crc:08x}: bytes were altered"
                if actual is not None
                else "past the end of the file"
            )
        )
    checks["integrity_crc"] = {"ran": True, "passed": ok, "detail": f"crc32 of the first {length} bytes"}


def _windows(
    samples: np.ndarray, events: np.ndarray, table, meta, path: Path, problems: list[str]
) -> list[tuple[np.ndarray, np.ndarray, bool] | None]:
    """Re-cut each event's windows from the samples, checked against the counts the writer recorded.

    The writer cut its windows from the same kept samples by the same step ranges, so the
    re-cut windows are the written ones; a count that differs means the file is inconsistent.
    An event whose kind the log records no windows for (``window_kinds``) has None, and a count
    recorded for one is an inconsistency too.
    """
    kinds, _ = window_kinds(meta)
    pre = int(meta.get("pre_window_samples", 0))
    post = int(meta.get("post_window_samples", 0))
    counts = {}
    if table is not None:
        columns = [
            table.column(name).combine_chunks().values.to_numpy() for name in ("event_index", "pre_count", "post_count")
        ]
        counts = {int(i): (int(a), int(b)) for i, a, b in zip(*columns)}
    steps = samples["step"]
    out = []
    for i, ev in enumerate(events):
        if not carries_window(kinds, ev["kind"]):
            if i in counts:
                problems.append(f"entity {WINDOWS}: event {i} (a kind the log records no windows for) has windows")
            out.append(None)
            continue
        k = int(ev["step"])
        a, b, c = np.searchsorted(steps, [k - pre, k, k + post], "left")
        window = EventWindow(samples[a:b].copy(), samples[b:c].copy(), pre, post)
        if i in counts and counts[i] != (len(window.pre), len(window.post)):
            problems.append(
                f"entity {WINDOWS}: event {i} had windows of {counts[i]} samples, "
                f"the recording holds {(len(window.pre), len(window.post))}"
            )
        out.append((window.pre, window.post, window.partial))
    return out

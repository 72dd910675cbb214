"""Reads a recording written by :class:`~.rerun_sink.RerunSink` back into records: :func:`read_rrd`.

The plot entities plus ``mrac/samples`` hold every field of every sample, bit for bit;
``mrac/events`` every field of every event record; the recording properties hold the
config TOML and hash, the scenario and the run metadata. Event windows are re-cut from
the samples by step, exactly as the writer cut them (``mrac/windows`` has their counts).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa

from ..config import Config
from ..errors import ConfigError, LogFormatError
from ..record_layout import EV_TELEMETRY_GAP, EVENT_DTYPE, sample_dtype
from ..telemetry.events import EventWindow
from ..telemetry.decoded_log import Damage, DecodedLog
from ..telemetry.sink import LOG_FORMAT, interruption_statement
from .rerun_layout import EVENTS, SAMPLES, WINDOWS, plot_entities, plotted_fields


def _chunks(path: Path):
    """(chunks, has_footer): through the footer's manifest, else (a writer that never closed) a scan."""
    import warnings

    from rerun.chunk import RrdReader

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "no footer/manifest": stated as damage below instead
        try:
            reader = RrdReader(str(path))
        except Exception as exc:  # the Rust reader names the problem; keep its words
            raise LogFormatError(f"not a readable .rrd file: {exc}", path=str(path)) from None
        try:
            return reader.store().stream().to_chunks(), True
        except Exception as exc:
            first = exc
        try:  # no footer: a reproducible file (complete), or the prefix a killed writer left
            return reader.stream().to_chunks(), False
        except Exception:
            pass
        return _complete_prefix(path, first), False


def _complete_prefix(path: Path, first: Exception):
    """The chunks of the file's complete messages, when a writer was stopped inside its last one."""
    import tempfile

    from rerun.chunk import RrdReader

    from .rrd_stream import complete_length

    with open(path, "rb") as f:
        buf = f.read()
    end = complete_length(buf)
    if not 0 < end < len(buf):
        raise LogFormatError(f"not a readable .rrd file: {first}", path=str(path))
    with tempfile.TemporaryDirectory(prefix="mrac-rrd-prefix-") as tmp:
        cut = Path(tmp) / "prefix.rrd"
        cut.write_bytes(buf[:end])
        try:
            return RrdReader(str(cut)).stream().to_chunks()
        except Exception:
            raise LogFormatError(f"not a readable .rrd file: {first}", path=str(path)) from None


def _tables(path: Path):
    chunks, has_footer = _chunks(path)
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
            names = [f"index:{f.name}" if (f.metadata or {}).get(b"rerun:kind") == b"index" else f.name for f in batch.schema]
            temporal.setdefault(chunk.entity_path, []).append(batch.rename_columns(names))
    tables = {entity: pa.Table.from_batches(batches) for entity, batches in temporal.items()}
    return static, tables, has_footer


def _sorted(table):
    return table.sort_by([("index:step", "ascending")])


def _records(table, dtype: np.dtype, path: Path, entity: str, skip: set[str] = frozenset()) -> np.ndarray:
    """Rebuild records from an archive table (one list value per scalar field, n per vector)."""
    out = np.zeros(table.num_rows, dtype)
    for name in dtype.names:
        if name.startswith("_") or name in skip:
            continue
        if name not in table.column_names:
            raise LogFormatError(f"entity {entity} has no column {name!r}", path=str(path))
        column = table.column(name).combine_chunks()
        values = column.values.to_numpy(zero_copy_only=False)
        width = dtype.fields[name][0].shape[0] if dtype.fields[name][0].shape else 1
        offsets = column.offsets.to_numpy()
        if len(values) != width * table.num_rows or not (np.diff(offsets) == width).all():
            raise LogFormatError(f"entity {entity} column {name!r}: expected {width} value(s) per row", path=str(path))
        out[name] = values.reshape(out[name].shape)
    return out


def _common_prefix(tables, entities: list[str]) -> None:
    """Cut every entity to the steps all of them hold (a killed writer stops between two entities' blocks)."""
    present = [tables.get("/" + e) for e in entities]
    if any(t is None for t in present):
        for e in entities:
            tables.pop("/" + e, None)
        return
    common = None
    for table in present:
        steps = table.column("index:step").to_numpy()
        common = steps if common is None else np.intersect1d(common, steps)
    for e, table in zip(entities, present):
        keep = np.isin(table.column("index:step").to_numpy(), common)
        tables["/" + e] = table.filter(pa.array(keep))


def _samples(tables, dtype: np.dtype, simulated: bool, path: Path, *, prefix: bool = False) -> np.ndarray:
    """Sample records from the archive entity plus the plot entities that hold the other fields.

    ``prefix``: the file has no footer; keep the samples every entity holds (see :func:`_common_prefix`).
    """
    plots = plot_entities(dtype["theta"].shape[0], simulated)
    if prefix:
        _common_prefix(tables, [SAMPLES, *plots])
    if "/" + SAMPLES not in tables:
        return np.zeros(0, dtype)
    samples = _records(_sorted(tables["/" + SAMPLES]), dtype, path, SAMPLES, skip=plotted_fields(plots))
    for entity, (fields, _, _) in plots.items():
        table = tables.get("/" + entity)
        if table is None or table.num_rows != len(samples):
            raise LogFormatError(f"entity {entity} holds {0 if table is None else table.num_rows} rows, {SAMPLES} holds {len(samples)}", path=str(path))
        table = _sorted(table)
        if not np.array_equal(table.column("index:step").to_numpy(), samples["step"]):
            raise LogFormatError(f"entity {entity} has rows at other steps than {SAMPLES}", path=str(path))
        column = table.column("Scalars:scalars").combine_chunks()
        values = column.values.to_numpy(zero_copy_only=False)
        if len(values) != len(fields) * len(samples):
            raise LogFormatError(f"entity {entity}: expected {len(fields)} scalars per row", path=str(path))
        values = values.reshape(len(samples), len(fields))
        for j, field in enumerate(fields):
            if field.endswith("]"):
                name, i = field[:-1].split("[")
                samples[name][:, int(i)] = values[:, j]
            else:
                samples[field] = values[:, j]
    return samples


def _first(value):
    return value[0] if isinstance(value, list) else value


def read_rrd(path: str | Path) -> DecodedLog:
    """Read a recording written by :class:`RerunSink` back into records (bit-identical values)."""
    path = Path(path)
    if not path.is_file():
        raise LogFormatError("no such file", path=str(path))
    static, tables, has_footer = _tables(path)
    props = static.get("/__properties/mrac")
    if props is None:
        raise LogFormatError("no mrac recording property: not a recording written by mrac-telemetry", path=str(path))
    try:
        meta = json.loads(_first(props["run_json"]))
        scenario = json.loads(_first(props["scenario_json"]))
        toml, recorded_hash = _first(props["config_toml"]), _first(props["config_sha256"])
    except (KeyError, ValueError) as exc:
        raise LogFormatError(f"the mrac recording property is incomplete: {exc}", path=str(path)) from None
    if meta.get("format") != LOG_FORMAT:
        raise LogFormatError(f"run metadata format is {meta.get('format')!r}, expected {LOG_FORMAT!r}", path=str(path))
    try:
        config = Config.from_toml(toml, source=f"{path}: property mrac")
    except ConfigError as exc:
        raise LogFormatError(f"property mrac: the recorded config is invalid: {exc}", path=str(path)) from None
    if config.hash != recorded_hash:
        raise LogFormatError(f"property mrac: the TOML hashes to {config.hash}, the recorded sha256 is {recorded_hash}", path=str(path))
    summary = static.get("/__properties/summary")
    meta["summary"] = json.loads(_first(summary["summary_json"])) if summary else {}
    meta["file"] = str(path)
    dtype = sample_dtype(config.adaptation.dimension)
    samples = _samples(tables, dtype, bool(meta.get("simulated", False)), path, prefix=not has_footer)
    if "/" + EVENTS in tables:
        table = tables["/" + EVENTS]
        order = np.argsort(table.column("index").combine_chunks().values.to_numpy(), kind="stable")
        events = _records(table.take(order), EVENT_DTYPE, path, EVENTS)
    else:
        events = np.zeros(0, EVENT_DTYPE)
    windows = _windows(samples, events, tables.get("/" + WINDOWS), meta, path, prefix=not has_footer)
    gaps = [(int(ev["step"]), int(ev["count"])) for ev in events if ev["kind"] == EV_TELEMETRY_GAP]
    return DecodedLog(
        source=str(path), samples=samples, events=events, config=config, scenario=scenario,
        metadata=meta, windows=windows, gaps=gaps, damage=_unfinished(has_footer, meta, samples, events),
    )


def _unfinished(has_footer: bool, meta, samples: np.ndarray, events: np.ndarray) -> Damage | None:
    """The loss of a recording whose writer never closed it (no footer, no summary) or that was interrupted."""
    summary = meta.get("summary") or {}
    problems = []
    if not summary:  # a reproducible recording has no footer by design, but always its summary
        problems.append(
            "the run summary was never written" + ("" if has_footer else " and the file has no footer")
            + ": the writer did not finish (killed, or its disk filled)"
        )
    if isinstance(summary.get("interrupted"), dict):
        problems.append(interruption_statement(summary["interrupted"]))
    if not problems:
        return None
    held = f"{len(samples)} samples"
    if len(samples):
        held += f" (steps {int(samples['step'][0])}-{int(samples['step'][-1])})"
    written, planned = summary.get("samples_written"), meta.get("steps")
    if written is not None:
        lost = max(0, int(written) - len(samples))
        tail = f"{lost} of the {written} samples written are not in the file"
    elif planned is not None:
        lost = max(0, int(planned) - len(samples))
        tail = f"{lost} of the {planned} planned steps are not in the file"
    else:
        lost, tail = None, "how many samples are missing is unknown"
    statement = "; ".join(problems) + f"; the recording holds {held} and {len(events)} events; {tail}"
    return Damage(statement=statement, samples_lost=lost)


def _windows(
    samples: np.ndarray, events: np.ndarray, table, meta, path: Path, *, prefix: bool = False
) -> list[tuple[np.ndarray, np.ndarray, bool]]:
    """Re-cut each event's windows from the samples, checked against the counts the writer recorded.

    The writer cut its windows from the same kept samples by the same step ranges, so the
    re-cut windows are the written ones; a count that differs means the file is inconsistent.
    """
    pre = int(meta.get("pre_window_samples", 0))
    post = int(meta.get("post_window_samples", 0))
    counts = {}
    if table is not None:
        columns = [table.column(name).combine_chunks().values.to_numpy() for name in ("event_index", "pre_count", "post_count")]
        counts = {int(i): (int(a), int(b)) for i, a, b in zip(*columns)}
    steps = samples["step"]
    out = []
    for i, ev in enumerate(events):
        k = int(ev["step"])
        a, b, c = np.searchsorted(steps, [k - pre, k, k + post], "left")
        window = EventWindow(samples[a:b].copy(), samples[b:c].copy(), pre, post)
        if i in counts and counts[i] != (len(window.pre), len(window.post)):
            if prefix:  # the samples of this window were cut off with the file's end
                out.append((window.pre, window.post, True))
                continue
            raise LogFormatError(
                f"entity {WINDOWS}: event {i} had windows of {counts[i]} samples, the recording holds {(len(window.pre), len(window.post))}",
                path=str(path),
            )
        out.append((window.pre, window.post, window.partial))
    return out

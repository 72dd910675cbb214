"""Telemetry throughput and memory: the MCAP and RRD sinks, the fast MCAP reader, and the
official ``mcap`` writer and reader on the same data beside them; then a one-hour run at
1 kHz (3.6 M samples) recorded to MCAP and RRD, with its memory over time.

Baselines: the official ``Writer`` writing the same payload bytes (encoded beforehand, one
``add_message`` per sample); the official reader iterating the same file's sample messages
without decoding their payloads; for the .rrd, the Rerun SDK alone (``rrd_sdk_write``): a
recording with the same blueprint, saved as the sink saves (no footer), fed the very
``send_columns`` and ``flush`` calls the sink made, their columns built beforehand, one after
the other (what the SDK costs; the sink builds a block while the SDK writes the previous one).
``mcap_read`` is :func:`read_mcap` (every sample decoded and gathered, every integrity check);
``mcap_block_read`` the chunk-by-chunk pass streaming verify reads with (samples handed out
per chunk, the same checks).

Data: the seed scenario at dt = 1 ms (120,000 samples of p = 2). Rates are samples per
second including file open, summary and close; the median of the repeats is reported. Each
repeat of an MCAP write writes a new file (the one before it deleted outside the timing), as a
recording does: rewritten over the same path, the file was truncated at open, and ext4 starts
writing back a file truncated and rewritten as soon as it is closed (``auto_da_alloc``), so the
next repeat's truncation waited for that write-back (measured here: 2 ms of CPU and up to 27 ms
of wall per truncation) and the reads after the writes ran beside it.
The files are written at the default ``telemetry.mcap_level`` (-1, a fast zstd level);
``*_zstd_1``: the same at level 1 (the default before; files about 1% smaller).
"""

from __future__ import annotations

import os
import resource
import statistics
import tempfile
import time
import tracemalloc
from pathlib import Path

import attrs
import numpy as np

FIGURES = [
    ("mcap_write_samples_per_s", "mcap_raw_write_samples_per_s", "samples/s", "higher"),
    ("mcap_read_samples_per_s", "mcap_raw_read_samples_per_s", "samples/s", "higher"),
    ("mcap_block_read_samples_per_s", "mcap_raw_read_samples_per_s", "samples/s", "higher"),
    ("mcap_write_samples_per_s_zstd_1", "mcap_raw_write_samples_per_s", "samples/s", "higher"),
    ("mcap_read_samples_per_s_zstd_1", "mcap_raw_read_samples_per_s", "samples/s", "higher"),
    ("rrd_write_samples_per_s", "rrd_sdk_write_samples_per_s", "samples/s", "higher"),
    ("rrd_sdk_write_samples_per_s", None, "samples/s", "higher"),
    ("mcap_raw_write_samples_per_s", None, "samples/s", "higher"),
    ("mcap_raw_read_samples_per_s", None, "samples/s", "higher"),
    ("mcap_zstd_1_size_ratio", None, "x", "lower"),
    ("hour_run_record_samples_per_s", None, "samples/s", "higher"),
    ("hour_run_rss_growth_mb", None, "MB", "lower"),
    ("hour_run_peak_rss_mb", None, "MB", "lower"),
    ("hour_run_traced_peak_mb", None, "MB", "lower"),
    ("hour_run_traced_growth_mb", None, "MB", "lower"),
]

SEGMENT_STEPS = 120_000  # the seed run at 1 kHz; an hour is 30 of them


def _data():
    from mrac_telemetry.config import builtin
    from mrac_telemetry.loop import simulate
    from mrac_telemetry.scenarios import make_scenario
    from mrac_telemetry.telemetry.sink import RunInfo

    cfg = builtin("seed").with_overrides({"dt": 0.001})
    scenario = make_scenario("seed", cfg)
    run = simulate(cfg, scenario)
    return cfg, scenario, run.samples, RunInfo(cfg, scenario.to_metadata(), scenario.steps, simulated=True)


def _median_rate(n: int, fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return n / statistics.median(times)


def _median_rates(n: int, fns: dict, repeats: int) -> dict[str, float]:
    """Like _median_rate for several functions, their repeats interleaved (same-minute figures)."""
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    return {name: n / statistics.median(t) for name, t in times.items()}


def _median_write_rate(n: int, write, folder: Path, name: str, repeats: int) -> tuple[float, Path]:
    """Like _median_rate for ``write(path)`` into a new file each repeat, the one before deleted outside the
    timing (see the module); the rate and the last file written."""
    times = []
    previous = None
    for i in range(repeats):
        path = folder / f"{name}-{i}.mcap"
        t0 = time.perf_counter()
        write(path)
        times.append(time.perf_counter() - t0)
        if previous is not None:
            previous.unlink()
        previous = path
    return n / statistics.median(times), previous


def _feed(sink, info, samples, block: int) -> None:
    from mrac_telemetry.telemetry.sink import RunSummary

    sink.open(info)
    for lo in range(0, len(samples), block):
        sink.write_samples(samples[lo : lo + block])
    sink.close(RunSummary(len(samples), 0, 0, 0, 0.0))


def _raw_write(path: Path, samples: np.ndarray, cfg) -> None:
    """The official mcap Writer, one add_message per sample, payloads encoded beforehand."""
    from mcap.writer import CompressionType, Writer

    from mrac_telemetry.sinks import protobuf as pb

    payloads = pb.sample_layout(cfg.adaptation.dimension).encode(samples)
    times = (samples["step"] * round(cfg.dt * 1e9)).tolist()
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=cfg.telemetry.mcap_chunk_size, compression=CompressionType.ZSTD)
        w.start()
        schema = w.register_schema(pb.SAMPLE_MESSAGE, "protobuf", pb.schema_data(pb.SAMPLE_MESSAGE))
        channel = w.register_channel("/mrac/sample", "protobuf", schema, {"p": str(cfg.adaptation.dimension)})
        add = w.add_message
        for i, row in enumerate(payloads):
            add(channel, times[i], row.tobytes(), times[i], i)
        w.finish()


def _raw_read(path: Path) -> int:
    """The official mcap reader iterating the file's sample messages, payloads not decoded: their count."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return sum(1 for _ in make_reader(f).iter_messages(topics=["/mrac/sample"]))


def _official_samples(path: Path, p: int) -> np.ndarray:
    """The sample records as the official mcap reader sees the file (the cross-check of both readers)."""
    from mcap.reader import make_reader

    from mrac_telemetry.sinks import protobuf as pb

    layout = pb.sample_layout(p)
    with open(path, "rb") as f:
        data = b"".join(m.data for _, _, m in make_reader(f).iter_messages(topics=["/mrac/sample"]))
    records, bad = layout.decode(np.frombuffer(data, np.uint8).reshape(-1, layout.size))
    if bad >= 0:
        raise RuntimeError(f"sample message {bad} is not in the fixed layout")
    return records


def _block_read(path: Path) -> int:
    from mrac_telemetry.sinks.mcap_blocks import open_mcap_blocks

    source = open_mcap_blocks(path)
    try:
        n = sum(len(block) for block in source.blocks())
        if source.damaged:
            raise RuntimeError(f"{path}: the block pass found the file damaged")
    finally:
        source.close()
    return n


def _sdk_calls(path: Path, info, samples, block: int) -> list:
    """The send_columns and flush calls a RerunSink makes for ``samples`` (their columns built)."""
    from mrac_telemetry.sinks.rerun_sink import RerunSink

    calls = []

    class Recorded:
        def __init__(self, rec):
            self._rec = rec

        def send_columns(self, *args, **kwargs):
            calls.append(("send_columns", args, kwargs))
            return self._rec.send_columns(*args, **kwargs)

        def flush(self, *args, **kwargs):
            calls.append(("flush", args, kwargs))
            return self._rec.flush(*args, **kwargs)

        def __getattr__(self, name):
            return getattr(self._rec, name)

    sink = RerunSink(path)
    opened = sink.open

    def open_recorded(run_info):
        opened(run_info)
        sink.rec = Recorded(sink.rec)

    sink.open = open_recorded
    _feed(sink, info, samples, block)
    return calls


def _sdk_write(path: Path, info, calls: list) -> None:
    """The Rerun SDK alone: a recording saved with the sink's blueprint, fed ``calls`` as they were made."""
    import rerun as rr

    from mrac_telemetry.sinks.rerun_layout import APP_ID, blueprint
    from mrac_telemetry.sinks.rerun_sink import FLUSH_TIMEOUT, _sdk_footer_warning_dropped

    rec = rr.RecordingStream(APP_ID, recording_id=info.recording_id, send_properties=False)
    with _sdk_footer_warning_dropped():  # saved as the sink saves
        rec.save(str(path), default_blueprint=blueprint(info), write_footer=False)
    for name, args, kwargs in calls:
        getattr(rec, name)(*args, **kwargs)
    rec.flush(timeout_sec=FLUSH_TIMEOUT)
    rec.disconnect()


def throughput(quick: bool) -> dict[str, float]:
    from mrac_telemetry.sinks.mcap_reader import read_mcap
    from mrac_telemetry.sinks.mcap_sink import McapSink
    from mrac_telemetry.sinks.rerun_sink import RerunSink

    cfg, _, samples, info = _data()
    block = cfg.telemetry.block_size
    repeats = 2 if quick else 5
    raw_n = 30_000 if quick else len(samples)
    with tempfile.TemporaryDirectory(prefix="bench-telemetry-") as tmp:
        tmp = Path(tmp)
        rate, fast = _median_write_rate(
            len(samples), lambda path: _feed(McapSink(path), info, samples, block), tmp, "fast", repeats
        )
        out = {
            "mcap_write_samples_per_s": rate,
            "mcap_read_samples_per_s": _median_rate(len(samples), lambda: read_mcap(fast), repeats),
            "mcap_block_read_samples_per_s": _median_rate(len(samples), lambda: _block_read(fast), repeats),
        }
        calls = _sdk_calls(tmp / "calls.rrd", info, samples, block)
        rrd = {
            "rrd_write_samples_per_s": lambda: _feed(RerunSink(tmp / "run.rrd"), info, samples, block),
            "rrd_sdk_write_samples_per_s": lambda: _sdk_write(tmp / "sdk.rrd", info, calls),
        }
        out.update(_median_rates(len(samples), rrd, repeats))
        level1_info = attrs.evolve(info, config=cfg.with_overrides({"telemetry.mcap_level": 1}))
        out["mcap_write_samples_per_s_zstd_1"], quick_file = _median_write_rate(
            len(samples), lambda path: _feed(McapSink(path), level1_info, samples, block), tmp, "zstd-1", repeats
        )
        out["mcap_read_samples_per_s_zstd_1"] = _median_rate(len(samples), lambda: read_mcap(quick_file), repeats)
        out["mcap_zstd_1_size_ratio"] = quick_file.stat().st_size / fast.stat().st_size
        out["mcap_raw_write_samples_per_s"], _ = _median_write_rate(
            raw_n, lambda path: _raw_write(path, samples[:raw_n], cfg), tmp, "raw", max(1, repeats // 2)
        )
        if _official_samples(fast, 2).tobytes() != samples.tobytes() or read_mcap(fast).samples.tobytes() != (
            samples.tobytes()
        ):  # both readers read the same bytes, or the figures compare nothing
            raise RuntimeError("the official reader and read_mcap disagree with the samples written")
        if _raw_read(fast) != len(samples):
            raise RuntimeError("the official reader does not count every sample message")
        out["mcap_raw_read_samples_per_s"] = _median_rate(len(samples), lambda: _raw_read(fast), max(1, repeats // 2))
    return out


def _rss_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def hour_run(segments: int) -> dict[str, float]:
    """Record ``segments`` x 120 s at 1 kHz through one loop and one writer (MCAP + RRD).

    The loop runs each 120 s segment at full speed, then idles until the writer has caught
    up, as a real-time loop would (a 1 kHz loop produces 1,000 samples per second). The ring
    holds a segment, so no sample is dropped. Memory is sampled after every segment: RSS
    (growth from the second segment to the last) and Python's traced allocations
    (tracemalloc from the second segment on: peak, and growth of what stays allocated).
    """
    from mrac_telemetry.config import builtin
    from mrac_telemetry.loop import ControlLoop
    from mrac_telemetry.scenarios import make_scenario
    from mrac_telemetry.sinks.mcap_sink import McapSink
    from mrac_telemetry.sinks.rerun_sink import RerunSink
    from mrac_telemetry.telemetry.sink import RunInfo
    from mrac_telemetry.telemetry.writer import TelemetryWriter

    cfg = builtin("seed").with_overrides({"dt": 0.001, "telemetry.ring_capacity": 1 << 17})
    scenario = make_scenario("seed", cfg)
    total = segments * scenario.steps
    rss = []
    traced = []
    with tempfile.TemporaryDirectory(prefix="bench-hour-") as tmp:
        loop = ControlLoop(cfg)
        writer = TelemetryWriter(cfg, [McapSink(Path(tmp) / "run.mcap"), RerunSink(Path(tmp) / "run.rrd")])
        writer.open(RunInfo(cfg, scenario.to_metadata(), total, simulated=True))
        t0 = time.perf_counter()
        for segment in range(segments):
            loop.run(scenario, writer)
            while writer.consumed() < writer.samples_published:
                time.sleep(0.005)
            rss.append(_rss_mb())
            if segment == 0:  # steady state from here: imports and first-use caches are done
                tracemalloc.start()
            traced.append(tracemalloc.get_traced_memory())
        rc = loop.ring_control
        writer.finish(int(rc[0]), int(rc[4]), rc, int(loop.state["mode"][0]), time.perf_counter() - t0)
        wall = time.perf_counter() - t0
        tracemalloc.stop()
        dropped = int(rc[4])
    if dropped:
        raise RuntimeError(f"the hour run dropped {dropped} samples; the ring should hold a segment")
    return {
        "hour_run_record_samples_per_s": total / wall,
        "hour_run_rss_growth_mb": rss[-1] - rss[min(1, len(rss) - 1)],
        "hour_run_peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "hour_run_traced_peak_mb": max(peak for _, peak in traced) / 1e6,
        "hour_run_traced_growth_mb": (traced[-1][0] - traced[min(1, len(traced) - 1)][0]) / 1e6,
        "hour_run_rss_min_mb": min(rss[1:] or rss),
        "hour_run_rss_max_mb": max(rss[1:] or rss),
        "hour_run_samples": float(total),
    }


def measure(quick: bool = False) -> dict[str, float]:
    os.environ.setdefault("CI", "1")
    out = throughput(quick)
    out.update(hour_run(3 if quick else 30))
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(measure(quick=bool(os.environ.get("QUICK"))), indent=2))

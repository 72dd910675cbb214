"""Where the telemetry paths' time goes, in CPU time: ``python -m bench.profile_telemetry [--repeats N]``.

On a shared machine wall clocks say little; CPU time (all threads of the process,
``getrusage``) is the work done. For the data of :mod:`bench.bench_telemetry` (the seed run
at 1 kHz) it prints each path's CPU time and rate beside its baseline measured the same way
in the same process: the fast MCAP writer and the official writer, ``read_mcap`` / the block
pass and the official reader, the RerunSink and the Rerun SDK alone (the sink's own calls).
``*_zstd_1``: written and read at ``telemetry.mcap_level = 1`` (the default is -1). Then the reader's parts
on one thread: decompressing every chunk, the compiled decode into place, the data-section
crc32; and zstd at other levels and lz4 on the same chunks (the compression figures behind
the default, see :class:`~mrac_telemetry.sinks.mcap_format.Compressor`).
Best of the repeats, in microseconds per sample.
"""

from __future__ import annotations

import argparse
import mmap
import resource
import tempfile
import time
from pathlib import Path


def _cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _best(fn, repeats: int, clock=_cpu) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = clock()
        fn()
        best = min(best, clock() - t0)
    return best


def paths(repeats: int) -> dict[str, float]:
    """CPU seconds of each path (best of ``repeats``), samples in ``n``."""
    import attrs

    from mrac_telemetry.sinks.mcap_reader import read_mcap
    from mrac_telemetry.sinks.mcap_sink import McapSink
    from mrac_telemetry.sinks.rerun_sink import RerunSink

    from . import bench_telemetry as bt

    cfg, _, samples, info = bt._data()
    block = cfg.telemetry.block_size
    with tempfile.TemporaryDirectory(prefix="profile-telemetry-") as tmp:
        tmp = Path(tmp)
        fast = tmp / "fast.mcap"
        calls = bt._sdk_calls(tmp / "calls.rrd", info, samples, block)
        quick = tmp / "zstd-1.mcap"
        level1_info = attrs.evolve(info, config=cfg.with_overrides({"telemetry.mcap_level": 1}))
        out = {
            "mcap_write": _best(lambda: bt._feed(McapSink(fast), info, samples, block), repeats),
            "mcap_write_zstd_1": _best(lambda: bt._feed(McapSink(quick), level1_info, samples, block), repeats),
            "mcap_read_zstd_1": _best(lambda: read_mcap(quick), repeats),
            "mcap_raw_write": _best(lambda: bt._raw_write(tmp / "raw.mcap", samples, cfg), 1),
            "mcap_read": _best(lambda: read_mcap(fast), repeats),
            "mcap_block_read": _best(lambda: bt._block_read(fast), repeats),
            "mcap_raw_read": _best(lambda: bt._raw_read(fast), 1),
            "rrd_write": _best(lambda: bt._feed(RerunSink(tmp / "run.rrd"), info, samples, block), repeats),
            "rrd_sdk_write": _best(lambda: bt._sdk_write(tmp / "sdk.rrd", info, calls), repeats),
        }
        out["parts"] = reader_parts(fast, repeats)
    out["n"] = len(samples)
    return out


def reader_parts(path: Path, repeats: int) -> dict[str, float]:
    """Thread CPU seconds of the reader's parts on one thread, and of other compressions of the same chunks."""
    import lz4.frame
    import numpy as np
    import zstandard
    from isal.isal_zlib import crc32

    from mrac_telemetry.sinks.mcap_format import chunk_payload
    from mrac_telemetry.sinks.mcap_reader import _Reader

    with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        reader = _Reader(path, buf)
        reader.scan()
        reader.close()
        decoder = reader._sample_decoder()
        dctx = zstandard.ZstdDecompressor()
        thread = time.thread_time
        raws = [chunk_payload(buf, head, dctx, check_crc=False) for head in reader.chunks]
        out_array = np.zeros(sum(decoder.capacity(len(raw)) for raw in raws), decoder.record.dtype)

        def decode_in_place():
            start = 0
            for raw in raws:
                capacity = decoder.capacity(len(raw))
                decoder.decode(raw, out_array[start : start + capacity])
                start += capacity

        parts = {
            "decompress zstd (the file)": _best(
                lambda: [chunk_payload(buf, h, dctx, check_crc=False) for h in reader.chunks], repeats, thread
            ),
            "decode in place": _best(decode_in_place, repeats, thread),
            "data crc32": _best(lambda: crc32(buf[: reader.data_end]), repeats, thread),
        }
    samples = [raw for raw in raws if len(raw) >= decoder.record.size * 1000]
    for name, compress, decompress in [
        *[
            (
                f"zstd {level}",
                zstandard.ZstdCompressor(level=level, write_checksum=True).compress,
                dctx.decompress,
            )
            for level in (1, -1, 3)
        ],
        ("lz4", lambda raw: lz4.frame.compress(raw, store_size=True), lz4.frame.decompress),
    ]:
        packed = [compress(raw) for raw in samples]
        share = sum(len(raw) for raw in samples) / sum(len(raw) for raw in raws)
        parts[f"{name}: compress"] = _best(lambda c=compress: [c(raw) for raw in samples], repeats, thread) / share
        parts[f"{name}: decompress"] = _best(lambda d=decompress, p=packed: [d(x) for x in p], repeats, thread) / share
        parts[f"{name}: MB"] = sum(map(len, packed)) / share / 1e6
    return parts


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m bench.profile_telemetry", description=__doc__)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    out = paths(args.repeats)
    n = out["n"]
    for name, base in [
        ("mcap_write", "mcap_raw_write"),
        ("mcap_read", "mcap_raw_read"),
        ("mcap_block_read", "mcap_raw_read"),
        ("mcap_write_zstd_1", "mcap_raw_write"),
        ("mcap_read_zstd_1", "mcap_raw_read"),
        ("rrd_write", "rrd_sdk_write"),
    ]:
        print(
            f"{name:16s} {out[name] * 1e3:7.1f} ms CPU {n / out[name]:9.3g} samples/CPU-s   "
            f"{base:15s} {out[base] * 1e3:7.1f} ms CPU   {out[base] / out[name]:5.2f}x"
        )
    for name, value in out["parts"].items():
        shown = f"{value:.2f} MB" if name.endswith("MB") else f"{value / n * 1e6:.3f} us/sample"
        print(f"  {name:28s} {shown}")


if __name__ == "__main__":
    main()

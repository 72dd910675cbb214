"""The floor of the streaming verify's rate on this machine: ``python -m bench.verify_floor LOG [--json]``.

Each step a verify of an intact MCAP log cannot skip is measured alone, in its tightest form, as
CPU time of the one thread doing it (``time.thread_time`` around each call, nothing else timed):

* ``read``: the file's bytes from the page cache, the cheaper of: copied into a preallocated buffer
  (``readinto``, 16 MB at a time), or mapped (every page of a fresh mapping faulted in, as the reader maps it);
* ``crc``: the data section's crc32 (ISA-L, what the reader uses) over the copied buffers;
* ``zstd``: every chunk decompressed on one thread into a preallocated buffer (``stream_reader.readinto``;
  the plain ``decompress``, which allocates, is reported beside it, and so is libzstd without the frame's content
  checksum where DataEnd states the data section's crc, which then proves the chunks the verify views: the
  fastest of them is counted);
* ``decode``: the compiled protobuf walk of each decompressed chunk into preallocated sample records;
* ``replay``: the kernel's controller replay (:func:`mrac_telemetry.kernel.loops.replay_block`) of the
  decoded records, state carried from chunk to chunk;
* ``plant``: the plant alone driven by the recorded controller outputs
  (:func:`~mrac_telemetry.kernel.loops.plant_block`, what :class:`replay.streaming_plant.PlantReplay` runs),
  :data:`replay.streaming_plant.STRIDE` records at a time. The closed loop's re-simulation
  (:func:`~mrac_telemetry.kernel.loops.simulate_block`, which the verify runs only on a log the plant replay
  does not decide) is reported beside it, not counted.

Every replayed and re-simulated block is compared with its recording afterwards (not timed): a floor made of
work that did not reproduce the log would prove nothing. Then the scaling of decompress + decode on two
threads against one (wall time, the same chunks, each thread with its own buffers; best of three each) says
what two cores give for the heaviest step (memory bandwidth: a core's share of it is not doubled); a control
(compiled arithmetic that touches no memory) says whether both cores were free while it ran.

The bound: decompress + decode on two threads take ``(zstd + decode) / S`` of wall time with both cores
busy, every other step is shared between the two cores perfectly, and no chain can be faster than its one
thread (the replay and the plant carry a state from sample to sample):
``wall >= max((zstd + decode) / S + (read + crc + replay + plant) / 2, replay, plant)``.
It leaves out what a verify does besides (comparisons, tallies, events, Python per chunk, start-up), so the
real rate is below it: a target above it cannot be met on this machine with this log.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import zstandard
from isal.isal_zlib import crc32

TARGET = 5e6  # issue 15: verify_samples_per_s
READ_BLOCK = 16 << 20


def _timed(calls: list[float], fn, *args):
    t0 = time.thread_time()
    result = fn(*args)
    calls.append(time.thread_time() - t0)
    return result


class _Log:
    """The chunk heads, sample decoder, config and scenario of an intact MCAP log (the reader's own scan)."""

    def __init__(self, path: Path):
        from mrac_telemetry.sinks.mcap_blocks import open_mcap_blocks

        self.path = path
        self.source = open_mcap_blocks(path)
        reader = self.source._reader
        self.buf = reader.buf
        self.chunks = list(reader.chunks)
        self.decoder = reader._sample_decoder()
        self.data_end = reader.data_end
        # DataEnd states the data section's crc32: the streamed verify's data crc then proves the chunks it views,
        # which are decompressed without their frame checksums (mcap_reader._viewed)
        self.data_crc_stated = getattr(reader._crc_pending, "stated", 0) != 0
        self.config = self.source.config
        self.scenario = self.source.scenario
        if self.decoder is None or any(h.compression not in ("zstd", "lz4", "") for h in self.chunks):
            raise SystemExit(f"{path}: not an mrac-telemetry MCAP log with a sample channel this bench reads")

    def compressed(self, head) -> bytes:
        return bytes(self.buf[head.data_offset : head.data_offset + head.data_length])

    def close(self) -> None:
        self.source.close()


def _decompressor(head, dctx):
    """(decompress into ``out``, decompress allocating) for the chunk's codec."""
    from mrac_telemetry.sinks.mcap_format import _lz4_payload

    if head.compression == "zstd":

        def into(data, out):
            with dctx.stream_reader(data) as reader:
                return reader.readinto(out)

        return into, lambda data: dctx.decompress(data, max_output_size=head.uncompressed_size)
    if head.compression == "lz4":  # lz4's binding has no decompress-into: the allocating call, then a copy

        def lz4_into(data, out):
            payload = _lz4_payload(data, head.uncompressed_size)
            out[: len(payload)] = payload
            return len(payload)

        return lz4_into, lambda data: _lz4_payload(data, head.uncompressed_size)
    return (lambda data, out: out.__setitem__(slice(0, len(data)), data) or len(data)), bytes


def map_pages(log: _Log) -> float:
    """CPU seconds of mapping every page of the file (page cache) into a fresh mapping, one byte read per page:
    what reading the file costs a reader that maps it instead of copying it (the verify's reader maps it)."""
    import mmap

    with open(log.path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mapped:
        pages = np.frombuffer(mapped, np.uint8)[:: mmap.PAGESIZE]
        t0 = time.thread_time()
        pages.sum(dtype=np.uint64)
        spent = time.thread_time() - t0
        del pages  # the mapping cannot close while a view of it is alive
    return spent


def read_and_crc(log: _Log) -> tuple[float, float, int]:
    """CPU seconds of reading the file into one reused buffer and of the data section's crc32 over it."""
    block = bytearray(READ_BLOCK)
    view = memoryview(block)
    reads, crcs = [], []
    crc, at = 0, 0
    with open(log.path, "rb", buffering=0) as f:
        while True:
            n = _timed(reads, f.readinto, view)
            if not n:
                break
            upto = min(n, max(0, log.data_end - at))
            if upto:
                crc = _timed(crcs, crc32, view[:upto], crc)
            at += n
    return sum(reads), sum(crcs), crc


def chunk_steps(log: _Log, heads=None) -> dict[str, float | int]:
    """CPU seconds of zstd, decode, replay and plant over ``heads`` (default every chunk), and the samples
    they covered."""
    from mrac_telemetry.kernel.loops import plant_block, replay_block, simulate_block
    from mrac_telemetry.record_layout import EXO_DTYPE
    from mrac_telemetry.rings import EVENT_HEAD, EVENT_TAIL, RING_HEAD, RING_TAIL
    from mrac_telemetry.sinks.zstd_into import decompressed_into
    from replay.block_compare import first_differing_row
    from replay.engine import CONTROLLER_FIELDS
    from replay.runner import _drain
    from replay.streaming import _BlockVerifier
    from replay.streaming_plant import PLANT_FIELDS, PLANT_REPLAY_FIELDS, STRIDE, PlantCarry, PlantReplay, copy_exo

    cfg = log.config
    verifier = _BlockVerifier(cfg)  # its parameters, state and event ring: the verify's own set-up
    plant = PlantCarry(
        cfg, 1 << 62, float(log.scenario.get("actuator_tau", 0.0)), float(log.scenario.get("sensor_tau", 0.0))
    )
    loop = plant.loop
    alone = PlantReplay(cfg, 1 << 62, float(plant.pp[0]["actuator_tau"]), float(plant.pp[0]["sensor_tau"]))
    dctx = zstandard.ZstdDecompressor()
    biggest = max(h.uncompressed_size for h in log.chunks)
    raw = bytearray(biggest)
    unchecked_out = np.zeros(biggest, np.uint8)
    records = np.empty(log.decoder.capacity(biggest), log.decoder.record.dtype)
    out = np.empty(len(records), records.dtype)
    exo = np.zeros(len(records), EXO_DTYPE)
    steps = ("zstd", "zstd_alloc", "zstd_unchecked", "decode", "replay", "exo_copy", "closed_loop", "plant")
    times: dict[str, list[float]] = {k: [] for k in steps}
    alone_out = np.zeros(STRIDE, records.dtype)
    samples = replayed_off = plant_off = 0
    for head in log.chunks if heads is None else heads:
        data = log.compressed(head)
        into, alloc = _decompressor(head, dctx)
        _timed(times["zstd_alloc"], alloc, data)
        if head.compression == "zstd" and log.data_crc_stated:  # the data crc proves the frames: no checksum
            _timed(times["zstd_unchecked"], decompressed_into, log.buf, head, unchecked_out, True)
        else:
            times["zstd_unchecked"].append(float("inf"))
        size = _timed(times["zstd"], into, data, memoryview(raw)[: head.uncompressed_size])
        if size != head.uncompressed_size:
            raise SystemExit(f"chunk at {head.offset}: {size} bytes decompressed, {head.uncompressed_size} stated")
        decoded = _timed(times["decode"], log.decoder.decode, memoryview(raw)[:size], records)
        if decoded is None:
            raise SystemExit(f"chunk at {head.offset} is not one the compiled walk decodes: not an intact log")
        rec = decoded[0]
        m = len(rec)
        if not m:
            continue
        i = 0
        while i < m:
            i = _timed(
                times["replay"],
                replay_block,
                verifier.prm,
                verifier.state,
                rec,
                i,
                m,
                out,
                verifier.events,
                verifier.ectl,
            )
            _drain(verifier.events, verifier.ectl, verifier.kept)
        verifier.kept.clear()
        replayed_off += first_differing_row(rec, out[:m], CONTROLLER_FIELDS) >= 0
        _timed(times["exo_copy"], copy_exo, rec, exo)
        i = 0
        while i < m:
            end = min(m, i + STRIDE)
            loop.ring_control[RING_TAIL] = loop.ring_control[RING_HEAD]
            loop.event_control[EVENT_TAIL] = loop.event_control[EVENT_HEAD]
            tail = int(loop.ring_control[RING_HEAD])
            reached = _timed(
                times["closed_loop"],
                simulate_block,
                loop.params,
                loop.state,
                plant.pp,
                plant.ps,
                exo,
                i,
                end,
                plant.ring,
                loop.ring_control,
                loop.events,
                loop.event_control,
                loop.scratch,
            )
            start = tail & (len(plant.ring) - 1)
            new = np.roll(plant.ring, -start)[: reached - i]  # the stride's records in order (the ring may wrap)
            plant_off += first_differing_row(rec[i:reached], new, PLANT_FIELDS) >= 0
            i = reached
        for i in range(0, m, STRIDE):
            end = min(m, i + STRIDE)
            _timed(times["plant"], plant_block, alone.pp, alone.ps, rec, i, end, alone_out)
            plant_off += first_differing_row(rec[i:end], alone_out[: end - i], PLANT_REPLAY_FIELDS) >= 0
        samples += m
    plant.close()
    result: dict[str, float | int] = {k: sum(v) for k, v in times.items()}
    result.update(samples=samples, replay_blocks_differing=replayed_off, plant_strides_differing=plant_off)
    return result


def _inflate_all(log: _Log, heads, raw_size: int, n_records: int) -> float:
    """Decompress and decode ``heads`` (one thread, its own buffers): the thread's CPU seconds."""
    t0 = time.thread_time()
    dctx = zstandard.ZstdDecompressor()
    raw = bytearray(raw_size)
    records = np.empty(n_records, log.decoder.record.dtype)
    view = memoryview(log.buf)
    total = 0
    try:
        for head in heads:
            data = view[head.data_offset : head.data_offset + head.data_length]
            into, _ = _decompressor(head, dctx)
            size = into(data, memoryview(raw)[: head.uncompressed_size])
            data.release()
            total += len(log.decoder.decode(memoryview(raw)[:size], records)[0])
    finally:
        view.release()
    return time.thread_time() - t0


def _spin(n: int) -> float:
    """Arithmetic only (one register), compiled, the GIL released: the control's work."""
    x = 0.0
    for _ in range(n):
        x = x * 0.999999 + 1.0
    return x


def _control_scaling(repeats: int, n: int = 100_000_000) -> float:
    """Two threads against one on work that touches no memory (:func:`_spin`): about 2 when both cores were free
    for this process, less when something else ran on one."""
    import numba

    spin = numba.njit(nogil=True)(_spin)
    spin(1)
    one, two = [], []
    with ThreadPoolExecutor(2) as pool:
        for _ in range(repeats):
            t0 = time.perf_counter()
            pool.submit(spin, 2 * n).result()
            one.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            list(pool.map(spin, (n, n)))
            two.append(time.perf_counter() - t0)
    return min(one) / min(two)


def scaling(log: _Log, repeats: int = 3) -> dict[str, float]:
    """Wall seconds of decompress + decode of every chunk on one thread and on two (best of ``repeats``),
    and the CPU seconds of the one thread and of the busier of the two (another process taking a core shows
    as wall time the threads did not run: their CPU time says what two threads cost each other)."""
    biggest = max(h.uncompressed_size for h in log.chunks)
    n_records = log.decoder.capacity(biggest)
    one, two, one_cpu, two_cpu = [], [], [], []
    with ThreadPoolExecutor(2) as pool:
        list(pool.map(lambda k: _inflate_all(log, log.chunks[k::2], biggest, n_records), (0, 1)))  # warm both
        for _ in range(repeats):  # alternated, so a neighbour's load falls on both alike
            t0 = time.perf_counter()
            one_cpu.append(pool.submit(_inflate_all, log, log.chunks, biggest, n_records).result())
            one.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            two_cpu.append(max(pool.map(lambda k: _inflate_all(log, log.chunks[k::2], biggest, n_records), (0, 1))))
            two.append(time.perf_counter() - t0)
    control = _control_scaling(repeats)
    return {
        "control_speedup": control,
        "one_thread_s": min(one),
        "two_threads_s": min(two),
        "speedup": min(one) / min(two),
        "one_thread_cpu_s": min(one_cpu),
        "two_threads_cpu_s": min(two_cpu),
    }


def floor(path: Path, repeats: int = 3) -> dict[str, float]:
    """Every figure of the module's doc for the log at ``path`` (per sample in ns, rates in samples/s)."""
    log = _Log(path)
    try:
        chunk_steps(log, log.chunks[:3])  # the compiled functions loaded (or compiled) before anything is timed
        passes = [chunk_steps(log) for _ in range(repeats)]
        steps = {k: min(p[k] for p in passes) for k in passes[0]}  # each step's best pass: a floor
        copies = [read_and_crc(log) for _ in range(repeats)]
        read_s, crc_s = min(c[0] for c in copies), min(c[1] for c in copies)
        map_s = min(map_pages(log) for _ in range(repeats))
        scale = scaling(log, repeats)
    finally:
        log.close()
    n = steps["samples"]
    ns = {
        "read": min(read_s, map_s),
        "crc": crc_s,
        "zstd": min(steps["zstd"], steps["zstd_alloc"], steps["zstd_unchecked"]),
        "decode": steps["decode"],
        "replay": steps["replay"],
        "plant": steps["plant"],
    }
    ns = {k: v / n * 1e9 for k, v in ns.items()}
    inflate = ns["zstd"] + ns["decode"]
    rest = ns["read"] + ns["crc"] + ns["replay"] + ns["plant"]
    wall = max(inflate / scale["speedup"] + rest / 2, ns["replay"], ns["plant"])
    out = {f"{k}_ns_per_sample": v for k, v in ns.items()}
    out.update(
        read_copy_ns_per_sample=read_s / n * 1e9,
        read_map_ns_per_sample=map_s / n * 1e9,
        zstd_into_ns_per_sample=steps["zstd"] / n * 1e9,
        zstd_alloc_ns_per_sample=steps["zstd_alloc"] / n * 1e9,
        zstd_unchecked_ns_per_sample=steps["zstd_unchecked"] / n * 1e9,
        exo_copy_ns_per_sample=steps["exo_copy"] / n * 1e9,
        closed_loop_ns_per_sample=steps["closed_loop"] / n * 1e9,
        cpu_ns_per_sample=sum(ns.values()),
        inflate_1thread_s=scale["one_thread_s"],
        inflate_2threads_s=scale["two_threads_s"],
        inflate_2thread_speedup=scale["speedup"],
        control_2thread_speedup=scale["control_speedup"],
        inflate_1thread_cpu_s=scale["one_thread_cpu_s"],
        inflate_2threads_busier_cpu_s=scale["two_threads_cpu_s"],
        floor_wall_ns_per_sample=wall,
        floor_samples_per_s=1e9 / wall,
        floor_samples_per_s_perfect_2_cores=2e9 / sum(ns.values()),
        target_samples_per_s=TARGET,
        samples=n,
        chunks=len(log.chunks),
        replay_blocks_differing=steps["replay_blocks_differing"],
        plant_strides_differing=steps["plant_strides_differing"],
    )
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.verify_floor", description=__doc__.split("\n")[0])
    parser.add_argument("log", type=Path, help="an intact mrac-telemetry MCAP log (a 1 kHz one for the target)")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    args = parser.parse_args(argv)
    figures = floor(args.log)
    if figures["replay_blocks_differing"] or figures["plant_strides_differing"]:
        print("the timed replay or re-simulation did not reproduce the log: no floor from it", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(figures, indent=2))
        return 0
    load = os.getloadavg()[0]
    print(f"{args.log}: {figures['samples']} samples in {figures['chunks']} chunks; load average {load:.2f} (1 min)")
    for key in ("read", "crc", "zstd", "decode", "replay", "plant"):
        print(f"  {key:8s} {figures[key + '_ns_per_sample']:8.1f} ns/sample CPU")
    print(
        f"  (read: copied {figures['read_copy_ns_per_sample']:.1f}, mapped {figures['read_map_ns_per_sample']:.1f};"
        f" zstd into a buffer {figures['zstd_into_ns_per_sample']:.1f}, allocating {figures['zstd_alloc_ns_per_sample']:.1f},"
        f" without the frame checksum {figures['zstd_unchecked_ns_per_sample']:.1f};"
        f" the closed loop {figures['closed_loop_ns_per_sample']:.1f} and its input copy"
        f" {figures['exo_copy_ns_per_sample']:.1f}, not counted)"
    )
    print(f"  sum      {figures['cpu_ns_per_sample']:8.1f} ns/sample CPU")
    print(
        f"  decompress+decode: 1 thread {figures['inflate_1thread_s']:.3f} s, 2 threads {figures['inflate_2threads_s']:.3f} s"
        f" (x{figures['inflate_2thread_speedup']:.2f}); CPU: 1 thread {figures['inflate_1thread_cpu_s']:.3f} s,"
        f" the busier of 2 {figures['inflate_2threads_busier_cpu_s']:.3f} s"
    )
    control = figures["control_2thread_speedup"]
    print(
        f"  control (arithmetic, no memory) on 2 threads: x{control:.2f}"
        + ("" if control >= 1.8 else "  -- a core was busy with other work: the scaling above is not this machine's")
    )
    print(
        f"  floor on 2 cores: {figures['floor_wall_ns_per_sample']:.1f} ns/sample wall = "
        f"{figures['floor_samples_per_s']:.3e} samples/s (perfect scaling: {figures['floor_samples_per_s_perfect_2_cores']:.3e})"
        f"  target {TARGET:.0e}: {'reachable' if figures['floor_samples_per_s'] >= TARGET else 'NOT reachable'}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""The MCAP reader's and writer's worker threads: started once per process, kept across files, started anew in a
forked child."""

from __future__ import annotations

import os
import select
import signal
import threading

from mrac_telemetry.sinks.mcap_blocks import open_mcap_blocks
from mrac_telemetry.sinks.mcap_reader import read_mcap
from mrac_telemetry.sinks.mcap_sink import McapSink
from mrac_telemetry.telemetry.sink import RunInfo, RunSummary


def _reader_threads() -> set[int]:
    return {t.ident for t in threading.enumerate() if t.name.startswith(("mcap-decode", "mcap-data-crc"))}


def test_a_second_read_runs_on_the_threads_of_the_first(seed_recording):
    """No read starts threads of its own: the workers and the crc thread of one read serve the next."""
    read_mcap(seed_recording.mcap)
    first = _reader_threads()
    again = read_mcap(seed_recording.mcap)
    assert first and _reader_threads() == first
    assert again.samples.tobytes() == seed_recording.reference.samples.tobytes()


def _compress_threads() -> set[int]:
    return {t.ident for t in threading.enumerate() if t.name.startswith("mcap-compress")}


def _write(path, recording) -> None:
    samples = recording.reference.samples
    sink = McapSink(path)
    sink.open(RunInfo(recording.cfg, recording.scenario.to_metadata(), len(samples), simulated=True))
    sink.write_samples(samples)
    sink.close(RunSummary(len(samples), 0, 0, 0, 0.0))


def test_a_second_file_is_compressed_on_the_threads_of_the_first(seed_recording, tmp_path):
    """A writer starts no threads of its own: the compressing threads of one file serve the next, which reads
    back whole."""
    _write(tmp_path / "first.mcap", seed_recording)
    first = _compress_threads()
    _write(tmp_path / "second.mcap", seed_recording)
    assert first and _compress_threads() == first
    assert read_mcap(tmp_path / "second.mcap").samples.tobytes() == seed_recording.reference.samples.tobytes()


def test_a_block_pass_left_early_does_not_stop_the_next_read(seed_recording):
    """A block pass closed after its first block leaves the workers free for a whole read after it."""
    source = open_mcap_blocks(seed_recording.mcap)
    try:
        next(iter(source.blocks()))
    finally:
        source.close()
    assert read_mcap(seed_recording.mcap).samples.tobytes() == seed_recording.reference.samples.tobytes()


def test_a_block_pass_abandoned_mid_way_closes_with_its_source(seed_recording):
    """A pass its consumer left without closing it (an error mid-way) is closed with the source: its workers
    stop and its view of the file's mapping is released, so the mapping closes."""
    source = open_mcap_blocks(seed_recording.mcap)
    blocks = source.blocks()
    next(blocks)
    source.close()
    assert read_mcap(seed_recording.mcap).samples.tobytes() == seed_recording.reference.samples.tobytes()


def test_a_forked_child_reads_with_threads_of_its_own(seed_recording):
    """After a read in the parent, a forked child (which has none of its threads) still reads a log."""
    read_mcap(seed_recording.mcap)
    read, write = os.pipe()
    child = os.fork()
    if child == 0:  # pragma: no cover - runs in the child
        try:
            os.write(write, str(len(read_mcap(seed_recording.mcap).samples)).encode())
        finally:
            os._exit(0)
    os.close(write)
    ready, _, _ = select.select([read], [], [], 60)
    if not ready:  # the child waits for workers that were never started in it
        os.kill(child, signal.SIGKILL)
    os.waitpid(child, 0)
    assert ready and os.read(read, 64) == str(len(seed_recording.reference.samples)).encode()

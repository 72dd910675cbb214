"""The pool the MCAP reader decodes samples into: memory is handed out again only once nothing refers to it."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest

from mrac_telemetry.record_layout import sample_dtype
from mrac_telemetry.sinks.mcap_blocks import open_mcap_blocks
from mrac_telemetry.sinks.mcap_reader import read_mcap
from mrac_telemetry.sinks.recycled import RecycledMemory

DTYPE = sample_dtype(2)
SAMPLE_LOG = Path(__file__).resolve().parents[2] / "sample_logs" / "bias" / "run.mcap"  # nine chunks


SIZES = pytest.mark.parametrize("n", [100, 20_000], ids=["small", "in 4 kB pages"])  # below, above SMALL_PAGES_FROM


@SIZES
def test_memory_in_use_is_not_handed_out_again(n):
    """While an array (or a view of it) is alive, a second request gets other memory."""
    pool = RecycledMemory(1 << 24)
    first = pool.records(n, DTYPE)
    view = first[10:20]["theta"]
    del first
    second = pool.records(n, DTYPE)
    assert not np.shares_memory(view, second)


@SIZES
def test_memory_no_longer_referred_to_is_handed_out_again(n):
    """Once its last array is gone, the same buffer serves the next request of a size it fits."""
    pool = RecycledMemory(1 << 24)
    first = pool.records(n, DTYPE)
    address = first.__array_interface__["data"][0]
    del first
    again = pool.records(n - 10, DTYPE)
    assert again.__array_interface__["data"][0] == address
    assert pool.held_bytes() == pool.unused_bytes() + again.base.nbytes


def test_a_request_beyond_the_kept_bytes_is_an_ordinary_array():
    """The pool keeps at most its bound: a larger array is not held once dropped."""
    pool = RecycledMemory(1 << 16)
    big = pool.records(1000, DTYPE)
    assert len(big) == 1000 and pool.held_bytes() == 0


def test_a_recycled_array_is_an_ordinary_writable_array():
    """Handed-out records are writable and pickle to their values alone."""
    pool = RecycledMemory(1 << 24)
    records = pool.records(5, DTYPE)
    records["step"] = np.arange(5)
    copy = pickle.loads(pickle.dumps(records))
    assert copy.tobytes() == records.tobytes() and copy.flags.writeable


def test_a_log_kept_is_not_overwritten_by_the_next_read(fault_recording, seed_recording):
    """Samples of a read still held keep their values while other logs are read (wholly and by blocks)."""
    kept = read_mcap(seed_recording.mcap).samples  # the larger log: the next one's samples would fit its memory
    before = kept.tobytes()
    for _ in range(2):
        read_mcap(fault_recording.mcap)
        source = open_mcap_blocks(fault_recording.mcap)
        try:
            blocks = list(source.blocks())
        finally:
            source.close()
        assert sum(len(b) for b in blocks) > 0
    assert kept.tobytes() == before


def test_a_block_pass_lets_go_of_the_blocks_it_handed_out():
    """A block the consumer dropped is freed while the pass goes on (nothing of the pass keeps it): memory
    stays a few chunks, however long the log."""
    import gc
    import weakref

    source = open_mcap_blocks(SAMPLE_LOG)
    try:
        blocks = source.blocks()
        first = weakref.ref(next(blocks))
        for _ in range(4):  # the workers decode up to five chunks ahead: past them, every chunk's future is done
            next(blocks)
        gc.collect()
        assert first() is None
        blocks.close()
    finally:
        source.close()


def test_a_log_read_again_reads_the_same_bytes(seed_recording):
    """A read into recycled memory returns exactly the samples of a read into fresh memory."""
    first = read_mcap(seed_recording.mcap).samples.tobytes()
    again = read_mcap(seed_recording.mcap).samples
    assert again.tobytes() == first
    assert again.tobytes() == seed_recording.reference.samples.tobytes()


def test_a_forked_child_starts_with_an_empty_pool():
    """After fork the child's pool holds nothing (its lock may have been held by a parent thread)."""
    import os

    pool = RecycledMemory(1 << 24)
    pool.records(10, DTYPE)  # a buffer the parent's pool holds, unused once dropped
    read, write = os.pipe()
    child = os.fork()
    if child == 0:  # pragma: no cover - runs in the child
        os.write(write, str(pool.held_bytes()).encode())
        os._exit(0)
    os.waitpid(child, 0)
    assert pool.held_bytes() > 0 and os.read(read, 64) == b"0"

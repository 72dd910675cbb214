"""Crash: a recording killed with SIGKILL mid-write still yields every completed chunk."""

from __future__ import annotations

import os
import signal
import struct
import subprocess
import sys
import time

import pytest
from mcap.exceptions import McapError
from mcap.records import Channel, Chunk, Message
from mcap.stream_reader import StreamReader
from telemetry.telemetry_support import same_bytes, truncated

from mrac_telemetry.config import builtin
from mrac_telemetry.loop import simulate
from mrac_telemetry.record_layout import EV_TELEMETRY_GAP
from mrac_telemetry.scenarios import make_scenario
from mrac_telemetry.sinks.mcap_reader import read_mcap
from mrac_telemetry.sinks.mcap_sink import SAMPLE_TOPIC
from mrac_telemetry.sinks.protobuf import SAMPLE_MESSAGE, message_class

REPEAT = 10  # the seed run at 1 kHz, ten times over: 1.2 M steps, seconds of writing
KILL_AT = 2_000_000  # bytes on disk when the writer is killed

CHILD = f"""
import sys
import attrs, numpy as np
from mrac_telemetry.config import builtin
from mrac_telemetry.scenarios import make_scenario
from mrac_telemetry.telemetry.recorder import record_run
cfg = builtin("seed").with_overrides({{"dt": 0.001}})
base = make_scenario("seed", cfg)
scenario = attrs.evolve(base, exo=np.tile(base.exo, {REPEAT}))
print("recording", flush=True)
record_run(cfg, scenario, sys.argv[1], rrd=False, keep_samples=False)
print("finished", flush=True)
"""


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """An MCAP whose writer was killed with SIGKILL while writing chunks."""
    folder = tmp_path_factory.mktemp("crash")
    path = folder / "run.mcap.partial"  # a run writes NAME.partial until it has closed NAME
    child = subprocess.Popen(
        [sys.executable, "-c", CHILD, str(folder)], stdout=subprocess.PIPE, text=True, env=dict(os.environ, CI="1")
    )
    assert child.stdout.readline().strip() == "recording"
    deadline = time.monotonic() + 120
    while (not path.exists() or path.stat().st_size < KILL_AT) and child.poll() is None and time.monotonic() < deadline:
        time.sleep(0.002)
    os.kill(child.pid, signal.SIGKILL)
    child.wait()
    assert child.returncode == -signal.SIGKILL, "the writer finished before it could be killed"
    return path


# how the official reader stops at a cut: an McapError, or struct.error when the cut falls inside a
# record's fixed-width field (its ReadDataStream unpacks the short read)
CUT = (McapError, struct.error)


def official_scan(path):
    """What the official non-seeking reader gets before it hits the cut: chunk count, sample payloads."""
    chunks, samples, channels = 0, [], {}
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, emit_chunks=True, validate_crcs=True).records:
                chunks += isinstance(record, Chunk)
        except CUT:
            pass  # the official reader stops at the end of the intact records
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message) and channels.get(record.channel_id) == SAMPLE_TOPIC:
                    samples.append(record.data)
        except CUT:
            pass
    return chunks, samples


def test_every_completed_chunk_is_read(killed):
    """The fast reader returns exactly the sample messages of the chunks the official reader completes."""
    chunks, payloads = official_scan(killed)
    run = read_mcap(killed)
    assert chunks >= 2 and len(run.samples) == len(payloads) > 0
    cls = message_class(SAMPLE_MESSAGE)
    assert [cls.FromString(p).step for p in payloads] == run.samples["step"].tolist()


def test_recovered_samples_are_the_runs_samples(killed):
    """Recovered samples and events are bit-identical to an undisturbed run at the same steps."""
    run = read_mcap(killed)
    cfg = builtin("seed").with_overrides({"dt": 0.001})
    base = make_scenario("seed", cfg)
    last = int(run.samples["step"][-1])
    assert last < len(base.exo)  # the first copy of the seed run is enough to compare
    reference = simulate(cfg, truncated(base, last + 1))
    assert same_bytes(run.samples, reference.samples[run.samples["step"]])
    kernel = run.events[run.events["kind"] != EV_TELEMETRY_GAP]
    assert same_bytes(kernel, reference.events[: len(kernel)])


def test_reader_states_what_was_lost(killed):
    """The damage says the writer did not finish, where the file breaks off, and how many samples are missing."""
    run = read_mcap(killed)
    damage = run.damage
    size = killed.stat().st_size
    planned = 120_000 * REPEAT
    dropped = sum(count for _, count in run.gaps)
    assert damage.first_bad_offset + damage.bytes_lost == size
    assert damage.samples_lost == planned - len(run.samples) - dropped
    assert "the writer did not finish" in damage.statement
    assert f"the log holds {len(run.samples)} samples (steps 0-{int(run.samples['step'][-1])})" in damage.statement
    assert (
        f"of the {planned} planned steps, {dropped} were dropped and counted in gap records and {damage.samples_lost} are not in the file"
        in damage.statement
    )

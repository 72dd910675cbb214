"""Block-wise verify: the whole-log verify's decision, block by block, on RunLogs and MCAP chunk by chunk."""

from __future__ import annotations

import shutil

import attrs
import numpy as np
import pytest
from support import ROOT, SNAPSHOT_SEED_STEPS

from mrac_telemetry.errors import ConfigError
from replay.engine import verify
from replay.loader import load
from replay.streaming import verify_mcap_streaming, verify_streaming

SAMPLE_LOGS = ROOT / "sample_logs"
SAMPLE_FILES = sorted(p for p in SAMPLE_LOGS.glob("**/*") if p.suffix in (".mcap", ".rrd"))
MCAP_FILES = [p for p in SAMPLE_FILES if p.suffix == ".mcap"]


@pytest.fixture(scope="module")
def sample_logs():
    return {p: load(p) for p in SAMPLE_FILES}


@pytest.mark.parametrize("path", SAMPLE_FILES, ids=lambda p: f"{p.parent.name}/{p.name}")
@pytest.mark.parametrize("block", [1000, 4096, 1 << 16])
def test_streaming_equals_whole_on_sample_logs(sample_logs, path, block):
    """verify_streaming's report is the whole-log verify's on every sample log, at every block size."""
    log = sample_logs[path]
    assert verify_streaming(log, block_size=block).to_dict() == verify(log).to_dict()


@pytest.mark.parametrize("path", MCAP_FILES, ids=lambda p: p.parent.name)
def test_mcap_chunk_by_chunk_equals_whole(path):
    """Reading and verifying an MCAP log chunk by chunk decides as the whole-log verify does."""
    whole = verify(load(path)).to_dict()
    assert whole["status"] == "reproduced"
    assert verify_mcap_streaming(path).to_dict() == whole


@pytest.mark.parametrize("field", ["J", "theta", "mode"])
def test_tampered_sample_diverges_at_the_same_step(sample_logs, field):
    """A changed sample makes both verifies name the same first divergence."""
    log = sample_logs[SAMPLE_LOGS / "bias" / "run.mcap"]
    samples = log.samples.copy()
    samples[field][6001] = samples[field][6001] + 1
    tampered = attrs.evolve(log, samples=samples)
    whole = verify(tampered).to_dict()
    assert whole["status"] == "diverged" and whole["first_divergence"]["step"] == 6001
    assert verify_streaming(tampered, block_size=4096).to_dict() == whole


def test_gap_is_incomplete_like_whole(sample_logs):
    """Samples missing mid-log stop both verifies at the same step with the same notes."""
    log = sample_logs[SAMPLE_LOGS / "seed" / "run.mcap"]
    cut = attrs.evolve(log, samples=np.concatenate([log.samples[:5000], log.samples[5100:]]))
    whole = verify(cut).to_dict()
    assert whole["status"] == "incomplete" and whole["steps_checked"] == 5000
    assert verify_streaming(cut, block_size=3000).to_dict() == whole


def test_damaged_mcap_falls_back_to_whole_reader(tmp_path):
    """A cut MCAP file is judged by the whole-log verify (whose reader says what was lost)."""
    src = SAMPLE_LOGS / "bias" / "run.mcap"
    cut = tmp_path / "run.mcap"
    shutil.copyfile(src, cut)
    with open(cut, "r+b") as f:
        f.truncate(src.stat().st_size * 2 // 3)
    whole = verify(load(cut)).to_dict()
    assert whole["status"] != "reproduced"
    assert verify_mcap_streaming(cut).to_dict() == whole


def test_iter_blocks_covers_samples(sample_logs):
    """RunLog.iter_blocks yields consecutive blocks that concatenate to the samples."""
    log = sample_logs[SAMPLE_LOGS / "seed" / "run.mcap"]
    block = 5000
    blocks = list(log.iter_blocks(block))
    assert [len(b) for b in blocks] == [block, block, SNAPSHOT_SEED_STEPS - 2 * block]
    assert np.concatenate(blocks).tobytes() == log.samples.tobytes()


@pytest.mark.parametrize("n", [0, -3, 2.5, True])
def test_iter_blocks_bad_size(sample_logs, n):
    """A block size that is not a positive integer is refused by name."""
    log = sample_logs[SAMPLE_LOGS / "seed" / "run.mcap"]
    with pytest.raises(ConfigError, match="block size"):
        next(log.iter_blocks(n))


def _cli(*args):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "mrac_telemetry.cli", *args], capture_output=True, text=True)


def test_cli_stream_matches_whole():
    """replay verify --stream (and its default on .mcap) prints the --whole verify's JSON, also under --set."""
    log = str(SAMPLE_LOGS / "bias" / "run.mcap")
    for extra in ([], ["--set", "supervisor.score_on=0.5"]):
        streamed = _cli("replay", "verify", "--stream", log, "--json", *extra)
        whole = _cli("replay", "verify", "--whole", log, "--json", *extra)
        assert streamed.returncode == whole.returncode
        assert streamed.stdout == whole.stdout


@pytest.mark.parametrize("target", ["bias/run.mcap", "bias"])
def test_cli_verify_streams_mcap_by_default(monkeypatch, capsys, target):
    """replay verify on an .mcap file or run folder never loads the log whole unless --whole is given."""
    import replay.loader
    from mrac_telemetry.cli import main

    def whole_load(*args, **kwargs):
        raise AssertionError("the log was loaded whole")

    monkeypatch.setattr(replay.loader, "load", whole_load)
    assert main(["replay", "verify", str(SAMPLE_LOGS / target)]) == 0
    assert "steps checked: 10000 of 10000" in capsys.readouterr().out
    with pytest.raises(AssertionError, match="loaded whole"):
        main(["replay", "verify", "--whole", str(SAMPLE_LOGS / target)])


def test_cli_stream_refuses_other_formats():
    """--stream on a non-MCAP log exits 2 naming the file."""
    proc = _cli("replay", "verify", "--stream", str(SAMPLE_LOGS / "bias" / "run.rrd"))
    assert proc.returncode == 2 and "run.rrd" in proc.stderr and "Traceback" not in proc.stderr


def _carried(log, block=4096, plant=True):
    """verify_blocks on ``log`` with the plant check carried block by block (as the MCAP pass does)."""
    from replay.engine import LogFacts
    from replay.streaming import verify_blocks
    from replay.streaming_plant import PlantCarry

    carry = PlantCarry(log.config, log.declared_steps, 0.0, 0.0) if plant else None
    try:
        return verify_blocks(
            log.iter_blocks(block), log.events, log.config, LogFacts.of(log), gaps=log.gaps, plant=carry
        )
    finally:
        if carry is not None:
            carry.close()


@pytest.mark.parametrize("field", ["x", "bias", "x_sensor"])
def test_carried_plant_check_finds_the_whole_verifys_divergence(sample_logs, field):
    """A changed plant field fails the block-by-block plant check at the step the whole verify names."""
    log = sample_logs[SAMPLE_LOGS / "bias" / "run.mcap"]
    samples = log.samples.copy()
    samples[field][7001] = samples[field][7001] + 1
    tampered = attrs.evolve(log, samples=samples)
    whole = verify(tampered).to_dict()
    assert whole["checks"]["plant_resimulation"]["passed"] is False
    assert _carried(tampered).to_dict() == whole


@pytest.mark.parametrize("field", [None, "J", "x"], ids=["intact", "controller field", "plant field"])
def test_records_not_in_one_piece_verify_as_whole(sample_logs, field):
    """Blocks whose records are strided in memory (no 32-bit lane view: the replay, compare and tally as separate
    passes) decide as the whole verify does, divergences included."""
    from replay.engine import LogFacts
    from replay.streaming import verify_blocks
    from replay.streaming_plant import PlantCarry

    log = sample_logs[SAMPLE_LOGS / "bias" / "run.mcap"]
    samples = log.samples.copy()
    if field is not None:
        samples[field][7001] += 1
    spread = np.zeros((len(samples), 2), samples.dtype)
    spread[:, 0] = samples
    blocks = (spread[i : i + 4096, 0] for i in range(0, len(samples), 4096))
    carry = PlantCarry(log.config, log.declared_steps, 0.0, 0.0)
    try:
        report = verify_blocks(blocks, log.events, log.config, LogFacts.of(log), gaps=log.gaps, plant=carry)
    finally:
        carry.close()
    whole = verify(attrs.evolve(log, samples=samples)).to_dict()
    assert whole["status"] == ("reproduced" if field is None else "diverged")
    assert report.to_dict() == whole


def test_plant_check_not_run_is_said_and_not_reproduced(sample_logs):
    """Without the plant check a streaming verify says it did not run and does not claim REPRODUCED."""
    log = sample_logs[SAMPLE_LOGS / "bias" / "run.mcap"]
    whole, stream = verify(log).to_dict(), _carried(log, plant=False).to_dict()
    assert whole["status"] == "reproduced" and whole["checks"]["plant_resimulation"]["ran"] is True
    assert stream["checks"]["plant_resimulation"]["ran"] is False
    assert stream["status"] != "reproduced"


@pytest.mark.parametrize(
    ("steps", "gaps"),
    [
        ([0, 1, 2, 3, 4, 5, 6, 7], []),
        ([0, 1, 2, 5, 6, 7, 8, 9], [(3, 2)]),
        ([0, 1, 2, 5, 6, 7, 8, 9], []),
        ([2, 3, 4, 5, 6, 7, 8, 9], []),
        ([0, 1, 2, 3, 9, 10, 11, 12], [(4, 2)]),
        ([0, 1, 2, 3, 2, 4, 5, 6], []),
    ],
)
@pytest.mark.parametrize("block", [1, 3, 8])
@pytest.mark.parametrize("spans", [False, True], ids=["steps read", "spans from the workers"])
def test_step_watch_says_what_step_problems_says(steps, gaps, block, spans):
    """StepWatch in blocks says what step_problems says, from the steps or from the spans the reader's workers
    found; out of order only its first sentence (the rest needs all)."""
    from mrac_telemetry.record_layout import sample_dtype
    from mrac_telemetry.sinks.mcap_reader import _step_span
    from mrac_telemetry.telemetry.log_checks import StepWatch, step_problems

    watch = StepWatch()
    for i in range(0, len(steps), block):
        records = np.zeros(len(steps[i : i + block]), sample_dtype(2))
        records["step"] = steps[i : i + block]
        watch.feed(records["step"], _step_span(records) if spans else None)
    expected = step_problems(np.array(steps), gaps)
    in_order = bool((np.diff(steps) > 0).all())
    assert watch.problems(gaps) == (expected if in_order else expected[:1])

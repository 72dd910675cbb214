"""The audit read in block passes: the same report chunk by chunk from the MCAP file, and from an in-memory
log cut into odd-sized blocks; numpy's pairwise sum fed block by block has np.sum's bits."""

from __future__ import annotations

import json

import numpy as np
import pytest
from audit.audit_logs import sample_log
from support import GOLDEN, ROOT

from replay.audit.analysis import audit, audit_file, redacted
from replay.audit.pairwise import PairwiseSum
from replay.audit.passes import AuditLog


def _golden(name: str) -> dict:
    return json.loads((GOLDEN / "audit" / f"{name}.json").read_text("utf-8"))


def _redacted(report: dict) -> dict:
    return json.loads(json.dumps(redacted(report), allow_nan=False))


def test_mcap_audit_read_chunk_by_chunk_equals_golden(monkeypatch):
    """audit_file on sample_logs/bias/run.mcap never loads the log whole and gives the golden report."""
    import replay.loader

    def whole(*args, **kwargs):
        raise AssertionError("the streamed audit loaded the log whole")

    monkeypatch.setattr(replay.loader, "load", whole)
    assert _redacted(audit_file(ROOT / "sample_logs" / "bias" / "run.mcap")) == _golden("bias")


def test_odd_blocks_give_the_same_report():
    """The saturation log cut into 97-sample blocks (buckets, windows and sums split across blocks), its margin
    replays' inputs on disk read back in 97-row segments, gives the golden report."""
    report = audit(AuditLog.of(sample_log("saturation"), block=97), store={"memory_rows": 0, "segment": 97})
    assert json.dumps(_redacted(report)) == json.dumps(_golden("saturation"))


@pytest.mark.parametrize("n", [0, 1, 7, 8, 9, 127, 128, 129, 1000, 4097, 100_003])
def test_pairwise_sum_in_blocks_equals_np_sum(n):
    """The pairwise sum fed in random blocks is np.sum's float, bit for bit."""
    rng = np.random.default_rng(n)
    values = np.abs(rng.standard_normal(n)) * 10.0 ** rng.uniform(-4, 4, n)
    total = PairwiseSum(n)
    cuts = np.sort(rng.integers(0, n + 1, 6))
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, n]):
        total.feed(values[a:b])
    assert total.value == float(np.sum(values))


def test_pairwise_sum_refuses_more_values_than_declared():
    """Feeding more values than the declared length is an error, not a silent wrong sum."""
    total = PairwiseSum(3)
    with pytest.raises(ValueError, match="4 values fed to a pairwise sum of 3"):
        total.feed(np.ones(4))


@pytest.mark.parametrize(
    "change, message", [("repeat", "step 99 follows step 99"), ("swap", "step 99 follows step 100")]
)
def test_steps_out_of_order_are_refused_by_name(change, message):
    """A log whose sample steps repeat or go back is refused with a LogFormatError naming the steps."""
    import attrs

    from mrac_telemetry.errors import LogFormatError

    log = sample_log("bias")
    samples = log.samples[:200].copy()
    if change == "repeat":
        samples["step"][100] = 99
    else:
        samples["step"][[99, 100]] = samples["step"][[100, 99]]
    with pytest.raises(LogFormatError, match=message):
        audit(attrs.evolve(log, samples=samples), margins=False)

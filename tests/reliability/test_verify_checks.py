"""What verify's verdict rests on: the named checks, the plant re-simulation, the per-column CSV tolerances."""

from __future__ import annotations

import json

import attrs
import numpy as np
import pytest
from reliability import corpus as c

MCAP_CHECKS = (
    "data_section_crc",
    "summary",
    "trailing_bytes",
    "attachment",
    "statistics",
    "step_continuity",
    "metadata",
    "declared_counts",
    "replay",
    "events",
    "declared_steps",
    "per_step_event_counts",
    "plant_resimulation",
)


def test_verify_json_names_every_check_it_ran_on_an_intact_log():
    """verify --json on an intact MCAP lists every integrity and replay check, each ran and passed."""
    proc = c.cli("replay", "verify", str(c.SAMPLE_LOGS / "bias" / "run.mcap"), "--json")
    report = json.loads(proc.stdout)
    assert proc.returncode == 0 and report["status"] == "reproduced"
    assert set(MCAP_CHECKS) <= set(report["checks"])
    assert {name for name, check in report["checks"].items() if not (check["ran"] and check["passed"])} == set()


def test_a_changed_plant_field_is_not_reproduced():
    """A simulated log whose true state x differs at one step (the controller never sees x) does not verify."""
    from replay.engine import verify

    log = c.loader()(c.SAMPLE_LOGS / "seed" / "run.mcap")
    samples = log.samples.copy()
    samples["x"][5000] = np.nextafter(samples["x"][5000], np.inf)
    report = verify(attrs.evolve(log, samples=samples))
    assert report.status == "diverged"
    assert report.first_divergence.signal == "x" and report.first_divergence.step == 5000
    assert report.checks["plant_resimulation"]["passed"] is False


def test_a_log_with_no_samples_is_not_reproduced():
    """A log holding no sample has nothing to check: INCOMPLETE, never REPRODUCED."""
    from replay.engine import verify

    log = c.loader()(c.SAMPLE_LOGS / "seed" / "run.mcap")
    report = verify(attrs.evolve(log, samples=log.samples[:0], events=log.events[:0], windows=[]))
    assert report.status == "incomplete"
    assert report.steps_checked == 0 and report.steps_recorded == 12000


def test_csv_criterion_states_each_columns_tolerance():
    """A seed CSV's criterion names every column the kernel reproduces with its own tolerance."""
    from replay.engine import verify
    from replay.seed_csv_check import COLUMN_TOLERANCES

    report = verify(c.loader()(c.GOLDEN / "seed_cpp.csv"))
    assert report.status == "reproduced"
    for name in c.CSV_TAMPERED_COLUMNS + ("x_model", "kx_hat", "kr_hat", "monitor_score", "alarm", "frozen"):
        assert name in COLUMN_TOLERANCES and f"{name} " in report.criterion
    columns = {col["column"]: col for col in report.checks["csv_columns"]["columns"]}
    assert all(col["checked"] and col["first_bad_step"] is None for col in columns.values())


@pytest.mark.parametrize("column", ["x_model", "kx_hat", "tracking_error"])
def test_csv_other_reproduced_columns_are_compared(column, tmp_path):
    """Columns beyond the issue's six (reference model, estimate, tracking error) are compared too."""
    from replay.engine import verify

    lines = (c.GOLDEN / "seed_python.csv").read_bytes().split(b"\n")
    header = lines[0].decode().strip().split(",")
    fields = lines[3001].split(b",")
    i = header.index(column)
    fields[i] = repr(float(fields[i]) * 1.001 + 1e-6).encode()
    lines[3001] = b",".join(fields)
    path = tmp_path / "tampered.csv"
    path.write_bytes(b"\n".join(lines))
    report = verify(c.loader()(path))
    assert report.status == "diverged" and report.first_divergence.step == 3000


def test_convert_of_an_intact_log_carries_no_damage(tmp_path):
    """convert of an intact MCAP gives an .rrd with its integrity checks run and passed, and no damage."""
    from mrac_telemetry.sinks.mcap_reader import read_mcap
    from mrac_telemetry.sinks.rerun_convert import write_rrd
    from mrac_telemetry.sinks.rerun_reader import read_rrd

    out = write_rrd(read_mcap(c.SAMPLE_LOGS / "seed" / "run.mcap"), tmp_path / "seed.rrd")
    run = read_rrd(out)
    assert run.damage is None
    assert run.metadata["checks"]["integrity_crc"]["passed"] and run.metadata["checks"]["sample_digests"]["passed"]


# ---------------------------------------------------------------------------- event records lost, samples intact


def _events_only_chunk_damaged(tmp_path):
    """The bias sample log with its first chunk of event records unreadable (its record length off by 2)."""
    from mcap.reader import make_reader

    src = c.SAMPLE_LOGS / "bias" / "run.mcap"
    with open(src, "rb") as f:
        summary = make_reader(f).get_summary()
    topics = {ch.id: ch.topic for ch in summary.channels.values()}
    start = next(
        ci.chunk_start_offset
        for ci in summary.chunk_indexes
        if "/mrac/event" in {topics[k] for k in ci.message_index_offsets}
        and "/mrac/sample" not in {topics[k] for k in ci.message_index_offsets}
    )
    data = bytearray(src.read_bytes())
    data[start + 1] ^= 0x02
    out = tmp_path / "run.mcap"
    out.write_bytes(bytes(data))
    return out


def test_lost_event_records_leave_verify_incomplete_not_diverged(tmp_path):
    """A log whose samples are intact but some event records are lost is INCOMPLETE, the lost ones stated."""
    from replay.engine import verify
    from replay.loader import load

    report = verify(load(_events_only_chunk_damaged(tmp_path)))
    assert report.status == "incomplete" and report.event_mismatch is None, report.event_mismatch
    assert any("have no record in the damaged log" in note for note in report.notes), report.notes
    assert report.checks["per_step_event_counts"]["passed"], report.checks["per_step_event_counts"]


def _events(steps):
    from mrac_telemetry.record_layout import EVENT_DTYPE

    ev = np.zeros(len(steps), EVENT_DTYPE)
    ev["step"] = steps
    ev["kind"] = 1
    return ev


@pytest.mark.parametrize(
    ("recorded", "replayed", "missing", "damaged", "expect_mismatch"),
    [
        ([5, 9], [1, 5, 9], 1, True, False),  # one lost before the records, the reader counted it
        ([1, 9], [1, 5, 9], 1, True, False),  # one lost between them
        ([1, 5], [1, 5, 9], 0, True, False),  # a cut tail: any number after the last record
        ([9], [1, 5, 9], 1, True, True),  # two skipped before the last record, one counted missing
        ([1, 5, 9], [1, 5, 9, 12], 0, False, True),  # an intact log: every replayed event needs its record
        ([1, 7], [1, 5, 9], 1, True, True),  # a record that matches no replayed event
        ([1, 5, 9, 12], [1, 5, 9], 0, True, True),  # more records than replayed events
    ],
)
def test_replayed_events_without_record_are_accepted_only_as_counted_losses(
    recorded, replayed, missing, damaged, expect_mismatch
):
    """Recorded events must be the replayed ones in order, with skips only where the damage lost records."""
    from mrac_telemetry.telemetry.decoded_log import Damage
    from replay.engine import own_log_event_mismatch

    damage = Damage("test damage", events_missing=missing) if damaged else None
    notes: list[str] = []
    mismatch = own_log_event_mismatch(_events(recorded), _events(replayed), 100, damage, None, notes)
    assert (mismatch is not None) == expect_mismatch, (mismatch, notes)
    assert bool(notes) == (not expect_mismatch and damaged)

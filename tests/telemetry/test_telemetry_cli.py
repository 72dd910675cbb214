"""The telemetry commands: run --out, convert, events, and which recording `view` opens."""

from __future__ import annotations

import shutil

import pytest
from telemetry.telemetry_support import rrd_verify, same_bytes

from mrac_telemetry.cli import main
from mrac_telemetry.sinks.mcap_reader import read_mcap
from mrac_telemetry.sinks.rerun_reader import read_rrd
from mrac_telemetry.telemetry.cli import recording_for


def test_run_out_writes_mcap_and_rrd(tmp_path):
    """`mrac-telemetry run --out DIR` records the run into both logs."""
    assert main(["run", "--out", str(tmp_path)]) == 0
    assert len(read_mcap(tmp_path / "run.mcap").events) == 2
    assert same_bytes(read_mcap(tmp_path / "run.mcap").samples, read_rrd(tmp_path / "run.rrd").samples)


def test_convert_writes_a_verified_recording(seed_recording, tmp_path, capsys):
    """`convert run.mcap out.rrd` writes a recording holding the log's samples, which rerun verifies."""
    out = tmp_path / "out.rrd"
    assert main(["convert", str(seed_recording.mcap), str(out)]) == 0
    assert capsys.readouterr().out == f"wrote {out}\n"
    assert same_bytes(read_rrd(out).samples, seed_recording.reference.samples)
    assert rrd_verify(out).returncode == 0


def test_convert_of_a_damaged_log_is_refused_without_allow_damaged(seed_recording, tmp_path, capsys):
    """A truncated MCAP is refused (exit 2, one line naming the damage, no output file) unless --allow-damaged."""
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(seed_recording.mcap.read_bytes()[: _inside_a_middle_chunk(seed_recording.mcap)])
    assert main(["convert", str(cut), str(tmp_path / "cut.rrd")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"mrac-telemetry: error: {cut}: the log is damaged, refusing to convert")
    assert err.count("\n") == 1
    assert not (tmp_path / "cut.rrd").exists()


def _inside_a_middle_chunk(path) -> int:
    """A byte offset halfway through the file's middle Chunk record (from the official reader's chunk index)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    middle = chunks[len(chunks) // 2]
    return middle.chunk_start_offset + middle.chunk_length // 2


def test_convert_allow_damaged_carries_the_damage(seed_recording, tmp_path, capsys):
    """With --allow-damaged a truncated MCAP converts what is intact, and the .rrd states the source's damage."""
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(seed_recording.mcap.read_bytes()[: _inside_a_middle_chunk(seed_recording.mcap)])
    assert main(["convert", str(cut), str(tmp_path / "cut.rrd"), "--allow-damaged"]) == 0
    err = capsys.readouterr().err
    # which record the cut lands in follows the log's byte layout (sample schema 2 moved it): any record
    assert err.startswith(f"mrac-telemetry: warning: {cut}: the file ends inside a ")
    converted = read_rrd(tmp_path / "cut.rrd")
    assert len(converted.samples) == len(read_mcap(cut).samples) > 0
    assert converted.damage is not None and "converted from a damaged log" in converted.damage.statement


def test_events_lists_reason_lines(fault_recording, capsys):
    """`events RUN` prints every event with its step, time and reason line."""
    assert main(["events", str(fault_recording.folder)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == len(fault_recording.reference.events)
    assert (
        lines[0]
        == "step     3245  t=    32.45 s  soft reset (NORMAL -> HOLD): error term 0.31 of J = 0.49 > score_on (J_on) = 0.45 for 0.70 s"
    )


def test_view_prefers_the_folders_rrd(seed_recording, tmp_path):
    """A run folder opens its run.rrd as it is."""
    assert recording_for(seed_recording.folder, tmp_path) == seed_recording.rrd


@pytest.mark.parametrize("layout", ["folder with only run.mcap", "an .mcap file"])
def test_view_converts_an_mcap_first(layout, seed_recording, tmp_path):
    """An MCAP (alone in its folder, or named directly) is converted to an .rrd in the work folder."""
    folder = tmp_path / "run"
    folder.mkdir()
    shutil.copy(seed_recording.mcap, folder / "run.mcap")
    target = folder if layout.startswith("folder") else folder / "run.mcap"
    rrd = recording_for(target, tmp_path)
    assert rrd == tmp_path / "run.rrd"
    assert same_bytes(read_rrd(rrd).samples, seed_recording.reference.samples)


BAD = [
    (["view", "{tmp}/absent"], "mrac-telemetry: error: {tmp}/absent: no such file or folder"),
    (["view", "{tmp}"], "mrac-telemetry: error: {tmp}: the folder holds neither run.rrd nor run.mcap"),
    (
        ["view", "{tmp}/notes.txt"],
        "mrac-telemetry: error: {tmp}/notes.txt: expected an .rrd or .mcap file, or a run folder",
    ),
    (
        ["convert", "{tmp}/notes.txt", "{tmp}/x.rrd"],
        "mrac-telemetry: error: {tmp}/notes.txt: convert reads an .mcap file",
    ),
    (["convert", "{tmp}/x.mcap", "{tmp}/x.csv"], "mrac-telemetry: error: {tmp}/x.csv: convert writes an .rrd file"),
    (
        ["convert", "{tmp}/notes.mcap", "{tmp}/x.rrd"],
        "mrac-telemetry: error: {tmp}/notes.mcap at offset 0: not an MCAP file (the first 8 bytes are not the MCAP magic)",
    ),
    (
        ["events", "{tmp}/notes.txt"],
        "mrac-telemetry: error: {tmp}/notes.txt: expected a .mcap or .rrd file, or a folder holding run.mcap / run.rrd",
    ),
]


@pytest.mark.parametrize("argv, message", BAD, ids=[" ".join(a[:1]) + f" {i}" for i, (a, _) in enumerate(BAD)])
def test_bad_arguments_exit_2_with_one_line(argv, message, tmp_path, capsys):
    """Wrong paths and file kinds give exit code 2 and one message naming the file, no traceback."""
    (tmp_path / "notes.txt").write_text("not a log")
    (tmp_path / "notes.mcap").write_text("not a log either")
    assert main([a.format(tmp=tmp_path) for a in argv]) == 2
    assert capsys.readouterr().err == message.format(tmp=tmp_path) + "\n"

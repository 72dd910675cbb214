"""Commands that must not destroy data or lose it (issue 11, classes 6-10), through the CLI in fresh processes.

Written as the commands SHOULD behave after the fix, with the flags the issue names:
``--force`` (replace an earlier run), ``--allow-damaged`` (convert), ``telemetry.overflow``
(``block`` | ``drop``) and ``SOURCE_DATE_EPOCH``.
"""

from __future__ import annotations

import hashlib
import json
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import pytest
from reliability import corpus as c
from reliability.contract import foreign_samples

MEMORY_LIMIT = 6 << 30  # a config that allocates what it claims must fail, not take the machine down


def _no_traceback(proc) -> None:
    assert "Traceback" not in proc.stderr, proc.stderr[-1500:]


def _digest(path: Path) -> str:
    """sha256 of a file (compared instead of the bytes: pytest would diff megabytes on failure)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _snapshot(folder: Path) -> dict[str, str]:
    return {p.name: _digest(p) for p in sorted(Path(folder).iterdir()) if p.is_file()}


# ---------------------------------------------------------------------------- class 6: configs that cannot run


@pytest.mark.parametrize("name", sorted(c.CONFIG_OVERRIDES))
def test_unrunnable_config_is_refused_before_any_file_is_touched(name, good_run):
    """A config that validates but cannot run exits 2 naming the field, and leaves an earlier run in --out intact."""
    before = _snapshot(good_run)
    args = ["run", "--out", str(good_run), "--force"]
    for item in c.CONFIG_OVERRIDES[name]:
        args += ["--set", item]
    proc = c.cli(*args, memory_limit=MEMORY_LIMIT, timeout=120)
    _no_traceback(proc)
    assert proc.returncode == 2, f"exit {proc.returncode}"
    key = c.CONFIG_OVERRIDES[name][0].split("=")[0]
    assert key in proc.stderr, f"the error does not name {key}: {proc.stderr[-400:]}"
    assert _snapshot(good_run) == before, "the earlier run's files were changed"


# ---------------------------------------------------------------------------- class 7: commands that destroy data


def test_run_into_folder_with_earlier_run_is_refused_without_force(good_run):
    """run --out into a folder holding a run exits 2 and leaves both files as they were."""
    before = _snapshot(good_run)
    proc = c.cli("run", "--out", str(good_run))
    _no_traceback(proc)
    assert proc.returncode == 2, f"exit {proc.returncode}: the earlier run was replaced silently"
    assert _snapshot(good_run) == before


def test_run_with_force_and_no_rrd_leaves_no_stale_rrd(good_run):
    """run --out --force --no-rrd over an earlier run leaves no .rrd of the old run beside the new .mcap."""
    old_rrd = _digest(good_run / "run.rrd")
    proc = c.cli("run", "--out", str(good_run), "--force", "--no-rrd", "--scenario", "bias", "--config", "recommended")
    _no_traceback(proc)
    assert proc.returncode == 0, proc.stderr[-400:]
    stale = (good_run / "run.rrd").exists() and _digest(good_run / "run.rrd") == old_rrd
    assert not stale, "the old run.rrd is still beside the new run.mcap (view and events show different runs)"


@pytest.mark.parametrize("alias", ["hardlink", "symlink"])
def test_convert_onto_an_alias_of_its_input_is_refused(alias, tmp_path):
    """convert IN OUT where OUT is a hard link or symlink of IN exits 2 and IN is unchanged."""
    src = tmp_path / "in.mcap"
    src.write_bytes((c.SAMPLE_LOGS / "seed" / "run.mcap").read_bytes())
    out = tmp_path / "out.rrd"
    (os.link if alias == "hardlink" else os.symlink)(src, out)
    before = _digest(src)
    proc = c.cli("convert", str(src), str(out))
    _no_traceback(proc)
    assert _digest(src) == before, "convert overwrote its own input"
    assert proc.returncode == 2, f"exit {proc.returncode}"


def test_csv_onto_the_runs_own_mcap_is_refused(tmp_path):
    """run --out D --csv D/run.mcap exits 2 before the run (the CSV would overwrite the run's MCAP)."""
    folder = tmp_path / "run"
    proc = c.cli("run", "--out", str(folder), "--csv", str(folder / "run.mcap"))
    _no_traceback(proc)
    assert proc.returncode == 2, f"exit {proc.returncode}"
    mcap = folder / "run.mcap"
    overwritten = mcap.exists() and mcap.read_bytes()[:8] != c.MAGIC
    assert not overwritten, "run.mcap was overwritten by the CSV"


def test_sweep_out_onto_its_input_log_is_refused(tmp_path):
    """sweep LOG --out LOG exits 2 and the input log is unchanged."""
    log = tmp_path / "run.mcap"
    log.write_bytes((c.SAMPLE_LOGS / "seed" / "run.mcap").read_bytes())
    grid = tmp_path / "grid.toml"
    grid.write_text('[grid]\n"supervisor.score_on" = [0.6, 0.7]\n')
    before = _digest(log)
    proc = c.cli("sweep", str(log), "--grid", str(grid), "--out", str(log), "--quiet")
    _no_traceback(proc)
    assert _digest(log) == before, "sweep overwrote its input log"
    assert proc.returncode == 2, f"exit {proc.returncode}"


def test_symlink_inside_out_is_not_followed(tmp_path):
    """run --out D --force where D/run.mcap is a symlink elsewhere does not write through the symlink."""
    victim = tmp_path / "elsewhere.bin"
    victim.write_bytes(b"precious data" * 100)
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "run.mcap").symlink_to(victim)
    proc = c.cli("run", "--out", str(folder), "--force", "--no-rrd")
    _no_traceback(proc)
    intact = victim.read_bytes() == b"precious data" * 100
    assert intact, "the run wrote through a symlink inside --out"
    assert proc.returncode == 2, f"exit {proc.returncode}: the symlink was not refused"


@pytest.mark.parametrize(
    "args",
    [
        ["run", "--csv", "/nonexistent-dir/out.csv"],
        ["run", "--out", "/proc/mrac-not-writable"],
        ["sweep", "scenario:seed", "--grid", "GRID", "--out", "/nonexistent-dir/results.parquet", "--quiet"],
    ],
    ids=["csv-dir-missing", "out-not-writable", "sweep-out-dir-missing"],
)
def test_output_path_mistake_is_a_clear_error_before_the_work(args, tmp_path):
    """An output path that cannot be written exits 2 with a message naming it, no traceback."""
    grid = tmp_path / "grid.toml"
    grid.write_text('[grid]\n"supervisor.score_on" = [0.6, 0.7]\n')
    args = [str(grid) if a == "GRID" else a for a in args]
    proc = c.cli(*args)
    _no_traceback(proc)
    assert proc.returncode == 2, f"exit {proc.returncode}"


# ---------------------------------------------------------------------------- class 8: interrupted runs

LONG_RUN = ("run", "--set", "dt=0.001")  # 120 000 steps, many chunks (simulated: block by default after the fix)


def _start_long_run(folder: Path) -> subprocess.Popen:
    env = dict(os.environ, CI="1")
    return subprocess.Popen(
        [sys.executable, "-m", "mrac_telemetry.cli", *LONG_RUN, "--out", str(folder)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def _wait_for_bytes(proc: subprocess.Popen, path: Path, size: int, timeout: float = 60) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end and proc.poll() is None:
        if path.exists() and path.stat().st_size >= size:
            return True
        time.sleep(0.02)
    return False


@pytest.fixture(scope="module")
def long_reference():
    """Every sample of the long run, simulated in process (what the interrupted files must be a prefix of)."""
    from mrac_telemetry.config import builtin
    from mrac_telemetry.loop import simulate
    from mrac_telemetry.scenarios import make_scenario
    from replay.run_log import RunLog

    cfg = builtin("seed").with_overrides({"dt": 0.001})
    return RunLog.from_result(simulate(cfg, make_scenario("seed", cfg)))


def test_sigint_finalizes_both_files(tmp_path, long_reference):
    """SIGINT mid-run: exit 130, the MCAP has summary and footer, both files read back their prefix with the loss stated."""
    folder = tmp_path / "run"
    proc = _start_long_run(folder)
    started = _wait_for_bytes(proc, folder / "run.mcap.partial", 3 << 20)  # renamed to run.mcap once closed
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert started, f"the run ended or stalled before it was interrupted: {err[-400:]}"
    assert "Traceback" not in err, err[-1500:]
    assert proc.returncode == 130, f"exit {proc.returncode}"
    buf = (folder / "run.mcap").read_bytes()
    assert buf.endswith(c.MAGIC) and c.records(buf)[-1].op == c.OP_FOOTER, "the interrupted MCAP has no footer"
    for name in ("run.mcap", "run.rrd"):
        log = c.loader()(folder / name)
        assert 0 < log.steps < long_reference.steps, f"{name}: {log.steps} samples"
        assert foreign_samples(log, long_reference) is None
        assert log.damage is not None and "interrupt" in log.damage.statement, f"{name}: {log.damage}"


@pytest.mark.parametrize("at_bytes", [2 << 20, 9 << 20])
def test_sigkill_leaves_readable_prefixes(at_bytes, tmp_path, long_reference):
    """SIGKILL mid-run: both files give back a prefix of what was written, the loss stated, never REPRODUCED."""
    from replay.engine import verify

    folder = tmp_path / "run"
    proc = _start_long_run(folder)
    started = _wait_for_bytes(proc, folder / "run.mcap.partial", at_bytes)
    proc.kill()
    proc.communicate(timeout=60)
    assert started, "the run ended or stalled before it was killed"
    assert not (folder / "run.mcap").exists(), "a killed run's file carries the name of a finished one"
    for name in ("run.mcap.partial", "run.rrd.partial"):  # a run writes NAME.partial until it has closed NAME
        log = c.loader()(folder / name)  # a LogFormatError here is the failure: the prefix must be readable
        assert foreign_samples(log, long_reference) is None
        assert log.damage is not None, f"{name}: no loss stated after SIGKILL ({log.steps} samples)"
        assert verify(log).status != "reproduced"


# ---------------------------------------------------------------------------- class 9: a simulated run drops samples


# 20 kHz for 20 s is 400,000 samples, six times the sample ring: under `drop` most would be
# lost (the full 120 s seed run at 20 kHz, 2.4 M samples, is in the closing note of issue 11).
@pytest.mark.parametrize("dt, duration", [("0.001", "120s"), ("0.00005", "20s")], ids=["1kHz", "20kHz"])
def test_simulated_run_with_overflow_block_records_every_sample(dt, duration, tmp_path):
    """A simulated run with telemetry.overflow=block loses nothing at 1 kHz and 20 kHz, and verifies REPRODUCED."""
    folder = tmp_path / "run"
    proc = c.cli(
        "run",
        "--set",
        f"dt={dt}",
        "--set",
        "telemetry.overflow=block",
        "--duration",
        duration,
        "--out",
        str(folder),
        "--no-rrd",
        "--json",
        timeout=600,
    )
    _no_traceback(proc)
    assert proc.returncode == 0, proc.stderr[-400:]
    summary = json.loads(proc.stdout)
    assert summary["samples_dropped"] == 0, f"{summary['samples_dropped']} of {summary['steps']} samples dropped"
    log = c.loader()(folder / "run.mcap")
    assert log.steps == summary["steps"] and log.damage is None
    verified = c.cli("replay", "verify", str(folder / "run.mcap"), timeout=600)
    assert verified.returncode == 0, verified.stdout[-400:]


def test_simulated_run_blocks_by_default(tmp_path):
    """Simulated runs default to overflow=block: a 1 kHz run drops no sample without any flag."""
    proc = c.cli("run", "--set", "dt=0.001", "--out", str(tmp_path / "run"), "--no-rrd", "--json")
    _no_traceback(proc)
    assert proc.returncode == 0, proc.stderr[-400:]
    summary = json.loads(proc.stdout)
    assert summary["samples_dropped"] == 0, f"{summary['samples_dropped']} of {summary['steps']} samples dropped"


# ---------------------------------------------------------------------------- class 10: byte-reproducible logs


def test_source_date_epoch_gives_byte_identical_logs(tmp_path):
    """Two runs in fresh processes with SOURCE_DATE_EPOCH set write identical run.mcap and run.rrd (cmp)."""
    env = {"SOURCE_DATE_EPOCH": "1700000000"}
    for name in ("a", "b"):
        proc = c.cli("run", "--out", str(tmp_path / name), env=env)
        assert proc.returncode == 0, proc.stderr[-400:]
    for file in ("run.mcap", "run.rrd"):
        cmp = subprocess.run(
            ["cmp", str(tmp_path / "a" / file), str(tmp_path / "b" / file)], capture_output=True, text=True, check=False
        )
        assert cmp.returncode == 0, f"{file} differs between two runs: {cmp.stdout.strip()}"


@pytest.fixture(scope="module")
def canonical_rrd(tmp_path_factory) -> Path:
    """The .rrd of a run with SOURCE_DATE_EPOCH set (rewritten canonically, without footer)."""
    out = tmp_path_factory.mktemp("canonical") / "run"
    proc = c.cli("run", "--out", str(out), env={"SOURCE_DATE_EPOCH": "1700000000"})
    assert proc.returncode == 0, proc.stderr[-400:]
    return out / "run.rrd"


def test_canonical_rrd_without_footer_reads_complete_with_integrity_checked(canonical_rrd):
    """A canonical .rrd (no footer, its run summary held) reads undamaged, its integrity crc run and passed."""
    from mrac_telemetry.sinks.rerun_reader import read_rrd

    assert b"RRF2FOOT" not in canonical_rrd.read_bytes()[-64:], "the canonical form has no footer"
    log = read_rrd(canonical_rrd)
    assert log.damage is None, log.damage.statement
    assert log.metadata["checks"]["integrity_crc"]["ran"] and log.metadata["checks"]["integrity_crc"]["passed"]


def test_canonical_rrd_integrity_covers_every_byte_before_its_own_message(canonical_rrd):
    """The recorded crc32 is of the canonical bytes up to the integrity message, which is the file's last."""
    import zlib

    from mrac_telemetry.sinks.rerun_reader import _tables
    from mrac_telemetry.sinks.rrd_screen import complete_messages

    buf = canonical_rrd.read_bytes()
    static = _tables(canonical_rrd, [])[0]
    prop = static["/__properties/integrity"]
    length, crc = int(prop["prefix_bytes"][0]), int(prop["prefix_crc32"][0])
    (_, last_length) = struct.unpack_from("<QQ", buf, length)
    assert length + 16 + last_length == len(buf), "the integrity message is not the last of the file"
    assert complete_messages(buf) == (len(buf), False)
    assert zlib.crc32(buf[:length]) == crc


@pytest.mark.parametrize("where", ["middle", "before-last"])
def test_canonical_rrd_cut_at_a_message_boundary_is_damaged(canonical_rrd, tmp_path, where):
    """A canonical .rrd cut at a message boundary (even just before its integrity message) is damaged."""
    from mrac_telemetry.sinks.rerun_reader import read_rrd

    buf = canonical_rrd.read_bytes()
    pos, ends = 12, []
    while pos < len(buf):
        ends.append(pos)
        pos += 16 + struct.unpack_from("<QQ", buf, pos)[1]
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(buf[: ends[3 * len(ends) // 4 if where == "middle" else -1]])
    log = read_rrd(cut)  # the recording store and its properties come first: the cut file still reads
    assert log.damage is not None, "a canonical .rrd cut at a message boundary read as complete"
    assert "neither footer nor integrity property" in log.damage.statement


@pytest.mark.parametrize("change", ["another-intact-log", "a-flipped-sample-byte"])
def test_convert_refuses_a_log_that_changes_between_its_passes(change, tmp_path):
    """convert reads an intact log in three passes: a file changed after the first is refused, not mixed."""
    from mrac_telemetry.errors import LogFormatError
    from mrac_telemetry.sinks.rerun_convert import intact_mcap, write_rrd_streamed

    log = tmp_path / "run.mcap"
    log.write_bytes((c.SAMPLE_LOGS / "bias" / "run.mcap").read_bytes())
    first = intact_mcap(log)
    assert first is not None
    if change == "another-intact-log":
        log.write_bytes((c.SAMPLE_LOGS / "seed" / "run.mcap").read_bytes())
    else:
        data = bytearray(log.read_bytes())
        data[len(data) // 3] ^= 0xFF
        log.write_bytes(bytes(data))
    with pytest.raises(LogFormatError, match="the log changed while it was converted"):
        write_rrd_streamed(first, tmp_path / "run.rrd")

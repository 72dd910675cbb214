"""The replay and sweep commands: exit codes, JSON summaries, overrides, errors without tracebacks."""

from __future__ import annotations

import json
import subprocess
import sys

import pandas as pd
import pytest
from support import GOLDEN, ROOT, SNAPSHOT_SEED_RESET_STEPS

from mrac_telemetry.cli import main
from mrac_telemetry.config import builtin

SEED_MCAP = ROOT / "sample_logs" / "seed" / "run.mcap"
SEED_SUPERVISOR = builtin("seed").supervisor


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_verify_golden_csv_json(capsys):
    """replay verify on the Python golden CSV exits 0; --json gives the reset steps and the deviation."""
    code, out, _ = run(capsys, "replay", "verify", GOLDEN / "seed_python.csv", "--json")
    data = json.loads(out)
    assert code == 0
    assert data["reset_steps"] == SNAPSHOT_SEED_RESET_STEPS
    assert data["max_score_deviation"] <= 1e-9
    assert data["status"] == "reproduced"


def test_verify_own_log_text(capsys):
    """replay verify on a sample MCAP log exits 0 and says so."""
    code, out, _ = run(capsys, "replay", "verify", SEED_MCAP)
    assert code == 0
    assert "REPRODUCED" in out and "bit-identical" in out


def test_verify_damaged_csv_exits_1(capsys, tmp_path):
    """A CSV whose score was altered does not verify: exit 1 naming the step."""
    lines = (GOLDEN / "seed_python.csv").read_text().splitlines()
    fields = lines[101].split(",")
    fields[8] = repr(float(fields[8]) + 1e-6)
    lines[101] = ",".join(fields)
    path = tmp_path / "damaged.csv"
    path.write_text("\n".join(lines) + "\n")
    code, out, _ = run(capsys, "replay", "verify", path, "--json")
    data = json.loads(out)
    assert code == 1
    assert data["first_divergence"]["step"] == 100 and data["first_divergence"]["signal"] == "monitor_score"


def test_verify_with_override_fails(capsys):
    """verify with a changed threshold is not the recording: exit 1."""
    code, _, _ = run(capsys, "replay", "verify", SEED_MCAP, "--set", "supervisor.score_on=0.7")
    assert code == 1


def test_shadow_set_removes_reset(capsys):
    """replay shadow --set supervisor.dwell_time=20 --json: the 58.40 s reset is removed."""
    code, out, _ = run(
        capsys, "replay", "shadow", GOLDEN / "seed_python.csv", "--set", "supervisor.dwell_time=20.0", "--json"
    )
    data = json.loads(out)
    assert code == 0
    assert [d["step"] for d in data["diff"]["removed"]] == [5840]
    assert data["diff"]["first_divergence_step"] == 5840
    assert any("only indicative" in n for n in data["notes"])


def test_resimulate_config_file(capsys, tmp_path, seed_config):
    """replay resimulate --config FILE uses that file's thresholds."""
    path = tmp_path / "long_dwell.toml"
    path.write_text(seed_config.with_overrides({"supervisor.dwell_time": 20.0}).to_toml())
    code, out, _ = run(capsys, "replay", "resimulate", SEED_MCAP, "--config", path, "--json")
    data = json.loads(out)
    assert code == 0
    assert data["reset_steps"] == [4330]
    assert data["method"].startswith("closed-loop resimulation")


def test_resimulate_csv_model_based(capsys):
    """A CSV is resimulated on an identified plant, and the text says MODEL-BASED."""
    code, out, _ = run(capsys, "replay", "resimulate", GOLDEN / "seed_cpp.csv")
    assert code == 0
    assert "MODEL-BASED" in out and "identified first-order plant" in out


ERRORS = [
    (["replay", "verify", "absent.csv"], "absent.csv: no such file"),
    (
        ["replay", "shadow", GOLDEN / "seed_python.csv", "--set", "supervisor.score_on=0.2"],
        f"supervisor.score_off must be < supervisor.score_on (got {SEED_SUPERVISOR.score_off!r} >= 0.2)",
    ),
    (
        ["replay", "shadow", GOLDEN / "seed_python.csv", "--set", "supervisor.score_onn=0.7"],
        "unknown key 'supervisor.score_onn' (did you mean 'score_on'?)",
    ),
    (["replay", "verify", GOLDEN / "SYNTHESIZED.md"], "unknown log type '.md' (expected .mcap, .rrd or .csv)"),
    (["sweep", "scenario:seed", "--grid", "absent.toml", "--out", "x.parquet"], "absent.toml: cannot read grid"),
    (["sweep", "scenario:nope", "--grid", GOLDEN / "SYNTHESIZED.md", "--out", "x.parquet"], "not valid TOML"),
]


@pytest.mark.parametrize("argv, message", ERRORS)
def test_errors_exit_2(capsys, argv, message):
    """Bad input: one line on stderr naming the problem, exit 2."""
    code, _, err = run(capsys, *argv)
    assert code == 2
    assert err.startswith("mrac-telemetry: error: ") and message in err
    assert "Traceback" not in err


def test_bad_csv_exit_2_subprocess(tmp_path):
    """From the shell: a malformed CSV gives file, line and column, exit 2, no traceback."""
    path = tmp_path / "bad.csv"
    path.write_text("time,x\n0,1\n")
    proc = subprocess.run(
        [sys.executable, "-m", "mrac_telemetry.cli", "replay", "verify", str(path)], capture_output=True, text=True
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == (
        f"mrac-telemetry: error: {path} at offset 0: line 1: expected the seed's 15 header fields, got 2 "
        "(the seed's header is time,x,x_model,reference,tracking_error,control,kx_hat,kr_hat,monitor_score,"
        "error_rms,parameter_ratio,lambda_min_gramian,saturation_ewma,alarm,frozen)"
    )


def test_sweep_writes_parquet(capsys, tmp_path):
    """sweep LOG... --grid --out: Parquet with one row per configuration plus the baselines."""
    grid = tmp_path / "grid.toml"
    on, dwell = SEED_SUPERVISOR.score_on, SEED_SUPERVISOR.dwell_time
    grid.write_text(
        f'[grid]\n"supervisor.score_on" = [0.6, {on!r}, 0.7]\n"supervisor.dwell_time" = [{dwell!r}, 20.0]\n'
    )
    out = tmp_path / "results.parquet"
    code, stdout, _ = run(
        capsys, "sweep", SEED_MCAP, "scenario:seed", "--grid", grid, "--out", out, "--json", "--quiet"
    )
    assert code == 0
    frame = pd.read_parquet(out)
    assert (frame["kind"] == "config").sum() == 6
    assert set(frame.loc[frame["kind"] == "baseline", "config"]) == {"always-fire", "never-fire"}
    summary = json.loads(stdout)
    assert summary["configurations"] == 6 and summary["pareto"]
    seed_row = frame[(frame["supervisor.score_on"] == on) & (frame["supervisor.dwell_time"] == dwell)].iloc[0]
    assert seed_row["resets"] == 4  # two logs of the seed run, two resets each


def test_sweep_reports_invalid_combinations(capsys, tmp_path):
    """Combinations the config rules reject are listed in the text output."""
    grid = tmp_path / "grid.toml"
    grid.write_text('[grid]\n"supervisor.score_off" = [0.3, 0.9]\n')
    code, stdout, _ = run(capsys, "sweep", "scenario:seed", "--grid", grid, "--out", tmp_path / "r.parquet", "--quiet")
    assert code == 0
    assert (
        "skipped configuration 1 {'supervisor.score_off': 0.9}: supervisor.score_off must be < supervisor.score_on"
        in stdout
    )


def test_sweep_progress_bar(capsys, tmp_path):
    """Without --quiet the sweep draws a progress bar on stderr."""
    grid = tmp_path / "grid.toml"
    grid.write_text('[grid]\n"supervisor.score_on" = [0.6, 0.7]\n')
    code, _, err = run(capsys, "sweep", "scenario:seed", "--grid", grid, "--out", tmp_path / "r.parquet")
    assert code == 0
    assert "sweep" in err and "cfg·step" in err

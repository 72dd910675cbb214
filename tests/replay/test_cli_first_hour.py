"""The replay and sweep commands as a newcomer meets them: defaults, run folders, output formats (issue 14)."""

from __future__ import annotations

import json

import pandas as pd
import pytest
from support import GOLDEN, ROOT

from mrac_telemetry.cli import main
from mrac_telemetry.config import builtin

BIAS_FOLDER = ROOT / "sample_logs" / "bias"
BIAS_MCAP = BIAS_FOLDER / "run.mcap"
DWELL_GRID = '[grid]\n"supervisor.dwell_time" = [8.0]\n'


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture
def dwell_grid(tmp_path):
    path = tmp_path / "grid.toml"
    path.write_text(DWELL_GRID)
    return path


def test_sweep_base_is_the_logs_recorded_config(capsys, tmp_path, dwell_grid):
    """sweep without --config builds on the log's recorded config (recommended): 2 justified resets."""
    code, out, _ = run(
        capsys, "sweep", BIAS_MCAP, "--grid", dwell_grid, "--out", tmp_path / "r.parquet", "--quiet", "--json"
    )
    row = json.loads(out)["pareto"][0]
    assert code == 0
    assert (row["resets"], row["justified"], row["missed_faults"]) == (2, 2, 0)


def test_sweep_text_names_its_base(capsys, tmp_path, dwell_grid):
    """The sweep's text summary names its base config and hash."""
    recommended = builtin("recommended")
    code, out, _ = run(capsys, "sweep", BIAS_MCAP, "--grid", dwell_grid, "--out", tmp_path / "r.parquet", "--quiet")
    assert code == 0
    assert f"base config: recommended ({recommended.hash[:12]})" in out


def test_sweep_json_names_its_base(capsys, tmp_path, dwell_grid):
    """The sweep's JSON summary carries the base config's name, hash and where it came from."""
    recommended = builtin("recommended")
    code, out, _ = run(
        capsys, "sweep", BIAS_MCAP, "--grid", dwell_grid, "--out", tmp_path / "r.parquet", "--quiet", "--json"
    )
    base = json.loads(out)["base"]
    assert code == 0
    assert (base["name"], base["hash"]) == ("recommended", recommended.hash)
    assert "recorded" in base["source"]


def test_sweep_explicit_config_wins_over_the_recorded_one(capsys, tmp_path, dwell_grid):
    """--config seed makes seed the base even over a log recorded with recommended."""
    code, out, _ = run(
        capsys,
        "sweep",
        BIAS_MCAP,
        "--grid",
        dwell_grid,
        "--out",
        tmp_path / "r.parquet",
        "--quiet",
        "--json",
        "--config",
        "seed",
    )
    data = json.loads(out)
    assert code == 0
    assert data["base"]["name"] == "seed" and data["pareto"][0]["missed_faults"] == 1


def test_shadow_report_names_its_config(capsys):
    """shadow's text names the config it ran (name and hash) and the recorded one."""
    recommended = builtin("recommended")
    code, out, _ = run(capsys, "replay", "shadow", BIAS_MCAP)
    assert code == 0
    assert f"config recommended ({recommended.hash[:12]})" in out


@pytest.mark.parametrize("action", ["verify", "shadow", "resimulate"])
def test_replay_help_says_the_default_is_the_recorded_config(capsys, action):
    """replay ACTION --help: --config defaults to the log's recorded config, not seed."""
    with pytest.raises(SystemExit):
        main(["replay", action, "--help"])
    text = " ".join(capsys.readouterr().out.split())
    config_help = text[text.index("--config CONFIG ") : text.index("--set KEY=VALUE ")]
    assert "default: the log's recorded config" in config_help
    assert "default: seed" not in config_help


@pytest.mark.parametrize(
    "argv",
    [
        ["replay", "verify", BIAS_FOLDER],
        ["replay", "shadow", BIAS_FOLDER],
        ["replay", "resimulate", BIAS_FOLDER],
    ],
)
def test_replay_takes_a_run_folder(capsys, argv):
    """Every replay command takes a run folder as well as a file."""
    code, _, err = run(capsys, *argv)
    assert code == 0, err


def test_sweep_takes_a_run_folder(capsys, tmp_path, dwell_grid):
    """sweep takes a run folder as well as a file."""
    code, out, err = run(
        capsys, "sweep", BIAS_FOLDER, "--grid", dwell_grid, "--out", tmp_path / "r.parquet", "--quiet", "--json"
    )
    assert code == 0, err
    assert json.loads(out)["pareto"][0]["justified"] == 2


def test_resimulate_csv_is_judged_with_a_stated_tolerance(capsys):
    """A model-based resimulation with the recorded config matches within its stated tolerance."""
    code, out, _ = run(capsys, "replay", "resimulate", GOLDEN / "seed_python.csv", "--json")
    data = json.loads(out)
    assert code == 0
    assert data["trajectory_divergence"] is None
    assert "1e-09" in data["trajectory_criterion"]


def test_resimulate_csv_text_states_the_criterion(capsys):
    """The text of a model-based resimulation states the tolerance it was judged with."""
    code, out, _ = run(capsys, "replay", "resimulate", GOLDEN / "seed_python.csv")
    assert code == 0
    assert "trajectory criterion: model-based" in out and "1e-09" in out
    assert "first divergence at step 1 " not in out


def test_sweep_out_csv_writes_csv(capsys, tmp_path, dwell_grid):
    """sweep --out r.csv writes CSV text, not Parquet."""
    out = tmp_path / "r.csv"
    code, _, _ = run(capsys, "sweep", "scenario:seed", "--grid", dwell_grid, "--out", out, "--quiet")
    assert code == 0
    assert not out.read_bytes().startswith(b"PAR1")
    assert (pd.read_csv(out)["kind"] == "config").sum() == 1


def test_sweep_out_parquet_writes_parquet(capsys, tmp_path, dwell_grid):
    """sweep --out r.parquet writes Parquet."""
    out = tmp_path / "r.parquet"
    code, _, _ = run(capsys, "sweep", "scenario:seed", "--grid", dwell_grid, "--out", out, "--quiet")
    assert code == 0
    assert out.read_bytes().startswith(b"PAR1")


@pytest.mark.parametrize("option, name", [("--out", "r.txt"), ("--out", "r"), ("--per-log", "p.json")])
def test_sweep_refuses_unknown_output_suffix_before_work(capsys, tmp_path, dwell_grid, option, name):
    """An output that is neither .csv nor .parquet is refused (exit 2) before any log is opened."""
    argv = ["sweep", tmp_path / "absent.mcap", "--grid", dwell_grid, "--quiet", option, tmp_path / name]
    if option != "--out":
        argv += ["--out", tmp_path / "r.parquet"]
    code, _, err = run(capsys, *argv)
    assert code == 2
    assert name in err and ".csv" in err and ".parquet" in err
    assert "absent.mcap" not in err


def test_verify_gives_reset_steps_in_seconds_too(capsys):
    """verify's reset steps come with their times in seconds."""
    code, out, _ = run(capsys, "replay", "verify", ROOT / "sample_logs" / "seed" / "run.mcap")
    assert code == 0
    assert "reset steps: replayed [4330, 5840] (t = 43.30, 58.40 s)" in out


def test_shadow_explains_the_ground_truth_words(capsys):
    """Where [intervene] first appears, the report says what intervene, tolerate and adapt mean."""
    code, out, _ = run(
        capsys, "replay", "shadow", ROOT / "sample_logs" / "seed" / "run.mcap", "--set", "supervisor.dwell_time=20"
    )
    lines = out.splitlines()
    legend = next(i for i, line in enumerate(lines) if "ground truth" in line)
    assert code == 0
    assert legend < next(i for i, line in enumerate(lines) if "[intervene]" in line)
    assert all(f"{word} = " in lines[legend] for word in ("intervene", "tolerate", "adapt"))

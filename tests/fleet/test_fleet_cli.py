"""campaign, fleet audit and fleet sweep: manifest, results index, checklist verdicts, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest
from fleet.fleet_support import CHEAP_SEEDS, run_cli, table

from mrac_telemetry.config import builtin


def test_manifest_lists_every_run(cheap_campaign):
    """The manifest has one ok row per scenario x seed with the files' real sizes and sample counts."""
    m = pd.read_parquet(cheap_campaign / "manifest.parquet")
    assert len(m) == 6 * CHEAP_SEEDS and (m["status"] == "ok").all()
    assert set(m["config_hash"]) == {builtin("recommended").hash}
    for r in m.itertuples():
        assert Path(r.mcap).stat().st_size == r.mcap_bytes and Path(r.rrd).stat().st_size == r.rrd_bytes
        assert r.samples_written == r.steps and r.samples_dropped == 0


def test_rows_carry_hashes(serial_results, cheap_campaign):
    """Every row carries the recorded config's hash and the sha256 of its log's bytes."""
    import hashlib

    runs = table(serial_results, "runs").set_index("run_id")
    path = cheap_campaign / "runs" / "nominal-s001" / "run.mcap"
    assert runs.loc["nominal-s001", "log_sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    decisions = table(serial_results, "decisions")
    assert set(decisions["config_hash"]) == {builtin("recommended").hash}
    assert (serial_results / "decisions" / "scenario=bias").is_dir()


def test_rerun_skips_unchanged_work(fleet_logs, serial_results, capsys):
    """A rerun reuses every stored result and runs only the failed task again."""
    capsys.readouterr()
    assert (
        run_cli(
            "fleet",
            "audit",
            *fleet_logs[0],
            "--out",
            str(serial_results),
            "--scheduler",
            "serial",
            "--no-reports",
            "--quiet",
        )
        == 1
    )
    out = capsys.readouterr().out
    assert "1 run on 1 worker(s), 49 unchanged (reused), 1 failed" in out


def test_checklist_not_run_where_a_log_is_damaged(serial_results):
    """A check covering a damaged run is NOT RUN with the reason, never PASS; coverage FAILs naming both."""
    checklist = json.loads((serial_results / "checklist.json").read_text())
    items = {i["key"]: i for i in checklist["items"]}
    assert items["coverage"]["verdict"] == "FAIL"
    assert set(items["coverage"]["runs"]) == {"damaged-truncated", "damaged-header"}
    assert items["faults-separate"]["verdict"] == "NOT RUN"
    assert "damaged-truncated" in items["faults-separate"]["reason"]
    assert checklist["overall"] != "PASS"


def _campaign_report(tmp_path, config, seeds, *extra, scenarios="all"):
    camp, res = tmp_path / "camp", tmp_path / "res"
    assert (
        run_cli(
            "campaign",
            "--config",
            config,
            "--seeds",
            str(seeds),
            "--out",
            str(camp),
            "--quiet",
            "--scenarios",
            scenarios,
        )
        == 0
    )
    assert run_cli("fleet", "audit", str(camp), "--out", str(res), "--quiet", *extra) == 0
    return res, json.loads((res / "checklist.json").read_text())


# The section-8 library; the 30-min ``drift`` scenario is left out for time (its fallbacks answer a
# bias that grows to the run's end: no recovery is expected, replay/audit/fault_response.py).
SECTION_8_SCENARIOS = ",".join(
    (
        "nominal",
        "bias",
        "dropout",
        "delay",
        "saturation",
        "weak-excitation",
        "plant-change",
        "unmodeled-dynamics",
        "combined",
        "combined-timing",
    )
)


def test_recommended_campaign_checklist_passes(tmp_path):
    """The section-8 scenarios x 2 seeds under recommended, on the embedded LocalCluster: every item PASS."""
    res, checklist = _campaign_report(tmp_path, "recommended", 2, scenarios=SECTION_8_SCENARIOS)
    failing = [
        (i["title"], i["verdict"], i["reason"], i["evidence"])
        for i in checklist["items"]
        if i["verdict"] not in ("PASS", "LISTING")
    ]
    assert checklist["overall"] == "PASS", failing
    html = (res / "campaign.html").read_text()
    md = (res / "campaign.md").read_text()
    assert "Campaign report: PASS" in html and "# Campaign report: PASS" in md
    link = "reports/combined-s001/report.html"
    assert link in html and (res / link).is_file() and (res / "reports" / "combined-s001" / "report.json").is_file()


def test_seed_config_campaign_shows_failures(tmp_path):
    """Under the seed config the checklist FAILs and names the failing checks with their evidence."""
    res, checklist = _campaign_report(tmp_path, "seed", 1, "--scheduler", "serial")
    items = {i["key"]: i for i in checklist["items"]}
    assert checklist["overall"] == "FAIL"
    failed = {k for k, i in items.items() if i["verdict"] == "FAIL"}
    assert failed, items
    for key in failed:
        assert items[key]["evidence"] and items[key]["runs"], key
    assert "FAIL" in (res / "campaign.md").read_text()


def test_fleet_sweep_equals_in_process_sweep(cheap_campaign, tmp_path):
    """fleet sweep in blocks of 2 configurations gives replay.sweep's per-log scores for every configuration."""
    from replay.loader import load
    from replay.sweep import load_grid, run_sweep

    grid = tmp_path / "grid.toml"
    grid.write_text('base = "recommended"\n[grid]\n"supervisor.score_on" = [0.4, 0.45, 0.5]\n')
    logs = [cheap_campaign / "runs" / f"{n}-s001" / "run.mcap" for n in ("bias", "delay")]
    out = tmp_path / "sweep"
    assert (
        run_cli(
            "fleet",
            "sweep",
            *map(str, logs),
            "--grid",
            str(grid),
            "--out",
            str(out),
            "--block",
            "2",
            "--scheduler",
            "serial",
            "--quiet",
        )
        == 0
    )
    got = table(out, "sweep").sort_values(["run_id", "config"]).reset_index(drop=True)
    _, cands = load_grid(grid)
    ref = run_sweep([load(p) for p in logs], cands).per_log
    assert len(got) == len(ref) == 6
    for col in ("resets", "justified", "false_resets", "missed_faults"):
        expect = ref.assign(run_id=ref["log"].map(lambda s: Path(s).parent.name)).sort_values(["run_id", "config"])
        assert got[col].tolist() == expect[col].tolist(), col


@pytest.mark.parametrize(
    "argv, message",
    [
        (["fleet", "audit", "/nonexistent/logs", "--out", "{tmp}/r"], "no such file, folder or matching path"),
        (["fleet", "audit", "{tmp}", "--out", "{tmp}/r"], "no .mcap or .rrd log found"),
        (["fleet", "audit", "{log}", "--out", "{tmp}/r", "--scheduler", "tcp://127.0.0.1:9"], "cannot connect"),
        (["campaign", "--scenarios", "nominal,bogus", "--out", "{tmp}/c"], "unknown scenario"),
        (["fleet", "sweep", "{log}", "--grid", "{tmp}/missing.toml", "--out", "{tmp}/s"], "cannot read grid"),
    ],
)
def test_bad_input_exits_2(argv, message, tmp_path, cheap_campaign, capsys):
    """Bad input: one error line naming what is wrong, exit 2, no traceback."""
    log = str(cheap_campaign / "runs" / "nominal-s001" / "run.mcap")
    code = run_cli(*[a.format(tmp=tmp_path, log=log) for a in argv])
    err = capsys.readouterr().err
    assert code == 2 and message in err and "Traceback" not in err


def test_sweep_feeds_the_margins_item(cheap_campaign, tmp_path, capsys):
    """fleet report --sweep: the margins item from a fleet sweep, its counts those of the audit's own scan."""
    logs = [str(cheap_campaign / "runs" / f"{n}-s001" / "run.mcap") for n in ("bias", "delay")]
    res, sw = tmp_path / "res", tmp_path / "sw"
    assert run_cli("fleet", "audit", *logs, "--out", str(res), "--scheduler", "serial", "--no-reports", "--quiet") == 0
    grid = tmp_path / "grid.toml"
    grid.write_text('base = "recommended"\n[grid]\n"supervisor.score_on" = [0.405, 0.45, 0.495, 0.54]\n')
    argv = ["fleet", "sweep", *logs, "--grid", str(grid), "--out", str(sw), "--scheduler", "serial", "--quiet"]
    assert run_cli(*argv) == 0
    capsys.readouterr()
    assert run_cli("fleet", "report", str(res), "--sweep", str(sw)) == 0
    assert "Threshold margins" in capsys.readouterr().out
    item = {i["key"]: i for i in json.loads((res / "checklist.json").read_text())["items"]}["margins"]
    assert item["evidence"][0] == "from the fleet sweep: 4 score_on value(s) x 2 log(s)"
    sweep = table(sw, "sweep").assign(on=lambda f: f["overrides"].map(lambda o: json.loads(o)["supervisor.score_on"]))
    scan = table(res, "scan")
    scan = scan[scan["scan_score_on"].isin(sweep["on"])]
    got = sweep.set_index(["run_id", "on"])[["checklist_false_resets", "checklist_missed_faults"]].sort_index()
    ref = scan.set_index(["run_id", "scan_score_on"])[["scan_false_resets", "scan_missed_faults"]].sort_index()
    assert len(got) == 8 and got.to_numpy().tolist() == ref.to_numpy().tolist()


def test_sweep_missing_logs_leaves_margins_not_run(serial_results, cheap_campaign, tmp_path):
    """A sweep that covers fewer logs than the audit leaves the margins item NOT RUN, naming the unswept runs."""
    from replay.fleet.checklist import build_checklist
    from replay.fleet.dataset import TABLES, read_table

    sw = tmp_path / "sw"
    grid = tmp_path / "grid.toml"
    grid.write_text('base = "recommended"\n[grid]\n"supervisor.score_on" = [0.45, 0.5]\n')
    log = str(cheap_campaign / "runs" / "bias-s001" / "run.mcap")
    argv = ["fleet", "sweep", log, "--grid", str(grid), "--out", str(sw), "--scheduler", "serial", "--quiet"]
    assert run_cli(*argv) == 0
    tables = {name: read_table(serial_results, name) for name in TABLES}
    checklist = build_checklist(*(tables[n] for n in TABLES), sweep=read_table(sw, "sweep"))
    item = {i["key"]: i for i in checklist["items"]}["margins"]
    assert item["verdict"] == "NOT RUN" and "bias-s002" in item["reason"]


def _readme_block(lang: str) -> str:
    text = (Path(__file__).parents[2] / "README.md").read_text()
    start = text.index(f"```{lang}\n", text.index("## Campaigns and fleet audits")) + len(lang) + 4
    return text[start : text.index("```", start)]


def test_readme_queries_run(serial_results, monkeypatch):
    """The README's pandas and DuckDB examples run on fleet results and agree on the detected faults."""
    import duckdb

    monkeypatch.chdir(serial_results.parent)
    (serial_results.parent / "results").symlink_to(serial_results, target_is_directory=True)
    exec(_readme_block("python"), {})
    got = duckdb.sql(_readme_block("sql")).df().set_index("label")
    labels = table(serial_results, "labels")
    faults = labels[labels["expectation"] == "intervene"]
    assert got["faults"].to_dict() == faults.groupby("label").size().to_dict()
    assert got["detected"].to_dict() == faults.groupby("label")["detected"].sum().to_dict()

"""``mrac-telemetry campaign`` and ``mrac-telemetry fleet audit|sweep``.

mrac-telemetry campaign --config recommended --seeds 5 --out camp/
mrac-telemetry fleet audit camp/ --out results/            # embedded LocalCluster, one worker per core
mrac-telemetry fleet audit 'camp/runs/*' --scheduler tcp://10.0.0.5:8786 --out results/
mrac-telemetry fleet sweep camp/ --grid grid.toml --out sweep/
mrac-telemetry fleet report results/ --sweep sweep/            # the checklist again, margins from the sweep
"""

from __future__ import annotations

import argparse
import os
import sys
import tomllib
from pathlib import Path

from mrac_telemetry.cli_support import EXIT_FAIL, EXIT_OK, add_config_options, add_start_time_option, config_from_args
from mrac_telemetry.errors import ConfigError


def _out_dir(path: str) -> Path:
    out = Path(path)
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as exc:
        raise ConfigError(f"--out {path}: cannot write there ({exc.strerror or exc})") from None
    return out


def _workers(value: str) -> int:
    try:
        n = int(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {value!r}")
    return n


def cmd_campaign(args: argparse.Namespace) -> int:
    from mrac_telemetry.telemetry.sink import parse_start_time

    from .campaign import run_campaign, scenario_names

    start = parse_start_time(args.start_time) if args.start_time is not None else None
    cfg = config_from_args(args)
    names = scenario_names(args.scenarios)
    out = _out_dir(args.out)
    manifest = run_campaign(
        cfg, names, args.seeds, out, workers=args.workers, progress=not args.quiet, start_time=start
    )
    failed = manifest[manifest["status"] != "ok"]
    print(
        f"recorded {len(manifest) - len(failed)} of {len(manifest)} run(s) ({len(names)} scenario(s) x "
        f"{args.seeds} seed(s), config {cfg.name} {cfg.hash[:12]}) into {out}; manifest {out / 'manifest.parquet'}"
    )
    for r in failed.itertuples():
        print(f"failed: {r.run_id}: {r.error}", file=sys.stderr)
    return EXIT_OK if failed.empty else EXIT_FAIL


def _specs_for_logs(logs: list[str]):
    from .logs import content_hash, expand, run_ids

    paths = expand(logs)
    return [(str(p.resolve()), rid, content_hash(p)) for p, rid in zip(paths, run_ids(paths), strict=True)]


def cmd_fleet_audit(args: argparse.Namespace) -> int:
    from .dataset import write_results
    from .execute import run_tasks
    from .tasks import audit_task, task_key

    new = config_from_args(args) if (args.config is not None or args.overrides) else None
    out = _out_dir(args.out)
    sweep = _sweep_rows(args.sweep)  # read before the work starts: a bad --sweep exits 2 at once
    options = {"scan": not args.no_scan, "reports": not args.no_reports}
    specs = []
    for path, rid, digest in _specs_for_logs(args.logs):
        specs.append(
            {
                "path": path,
                "run_id": rid,
                "log_hash": digest,
                "config_toml": None if new is None else new.to_toml(),
                "config_hash": None if new is None else new.hash,
                "reports": None if args.no_reports else str((out / "reports" / rid).resolve()),
                "scan": not args.no_scan,
                "key": task_key(
                    "audit", digest, None if new is None else new.hash, {**options, "path": path, "run": rid}
                ),
            }
        )
    results, summary = run_tasks(
        audit_task,
        specs,
        out,
        scheduler=args.scheduler,
        workers=args.workers,
        progress=not args.quiet,
        desc="fleet audit",
    )
    tables = write_results(results, out)
    print(
        f"audited {len(specs)} log(s): {summary['ran']} run on {summary['workers']} worker(s), "
        f"{summary['reused']} unchanged (reused), {summary['failed']} failed; results in {out}"
    )
    runs = tables["runs"]
    for r in runs[runs["status"] != "ok"].itertuples():
        print(f"{r.status}: {r.run_id} ({r.path}): {r.error}", file=sys.stderr)
    _write_checklist(tables, sweep, out)
    return EXIT_OK if summary["failed"] == 0 else EXIT_FAIL


def _sweep_rows(path: str | None):
    """The rows of a ``fleet sweep`` results folder (its ``sweep`` dataset), or None."""
    if path is None:
        return None
    from .dataset import read_table

    folder = Path(path)
    if not (folder / "sweep").is_dir():
        raise ConfigError(f"--sweep {path}: no fleet sweep results there (expected {folder / 'sweep'})")
    return read_table(folder, "sweep")


def _write_checklist(tables: dict, sweep, out: Path) -> dict:
    from .checklist import build_checklist
    from .report import write_campaign

    checklist = build_checklist(tables["runs"], tables["decisions"], tables["labels"], tables["scan"], sweep)
    write_campaign(checklist, tables["runs"], out)
    print(f"campaign checklist: {checklist['overall']} ({out / 'campaign.html'}, {out / 'campaign.md'})")
    for item in checklist["items"]:
        print(f"  {item['verdict']:8s} {item['title']}" + (f" -- {item['reason']}" if item["reason"] else ""))
    return checklist


def cmd_fleet_report(args: argparse.Namespace) -> int:
    """Rebuild the checklist and campaign report from stored audit results (and a sweep's rows)."""
    from .dataset import TABLES, read_table

    out = Path(args.results)
    if not (out / "index.parquet").is_file() or not (out / "runs").is_dir():
        raise ConfigError(f"{args.results}: no fleet audit results there (expected index.parquet and runs/)")
    tables = {name: read_table(out, name) for name in TABLES}
    _write_checklist(tables, _sweep_rows(args.sweep), out)
    return EXIT_OK


def cmd_fleet_sweep(args: argparse.Namespace) -> int:
    import pandas as pd

    from ..sweep import candidates_from_spec, load_grid
    from .dataset import write_table
    from .execute import run_tasks
    from .tasks import task_key

    base = config_from_args(args) if (args.config is not None or args.overrides) else None
    base, candidates = load_grid(args.grid, base)
    spec_table = tomllib.loads(Path(args.grid).read_text("utf-8"))
    spec_table.pop("base", None)
    valid = [c.index for c in candidates if c.config is not None]
    if not valid:
        raise ConfigError(f"{args.grid}: no valid configuration in the sweep")
    candidates_from_spec(spec_table, base)  # the workers rebuild the same candidates from the table
    out = _out_dir(args.out)
    blocks = [valid[i : i + args.block] for i in range(0, len(valid), args.block)]
    base_toml = base.to_toml()
    specs = []
    for path, rid, digest in _specs_for_logs(args.logs):
        for block in blocks:
            specs.append(
                {
                    "path": path,
                    "run_id": rid,
                    "log_hash": digest,
                    "grid": spec_table,
                    "base_toml": base_toml,
                    "indices": block,
                    "config_hash": base.hash,
                    "key": task_key(
                        "sweep", digest, base.hash, {"grid": spec_table, "block": block, "path": path, "run": rid}
                    ),
                }
            )
    from .tasks import sweep_task

    results, summary = run_tasks(
        sweep_task,
        specs,
        out,
        scheduler=args.scheduler,
        workers=args.workers,
        progress=not args.quiet,
        desc="fleet sweep",
    )
    rows = [row for r in results for row in r.get("sweep", [])]
    per = pd.DataFrame(rows)
    write_table(per, out / "sweep")
    failed = [r for r in results if r["status"] == "failed"]
    if len(per):
        agg = per.groupby(["config", "config_hash", "overrides"], as_index=False)[
            ["resets", "justified", "false_resets", "missed_faults", "faults"]
        ].sum()
        agg.to_parquet(out / "sweep_summary.parquet", index=False)
    print(
        f"swept {len(valid)} configuration(s) x {len(specs) // max(1, len(blocks))} log(s) in {len(specs)} task(s): "
        f"{summary['ran']} run on {summary['workers']} worker(s), {summary['reused']} reused, "
        f"{summary['failed']} failed; results in {out}"
    )
    for r in failed:
        print(f"failed: {r['run']['run_id']} ({r['run']['path']}): {r['run']['error']}", file=sys.stderr)
    return EXIT_OK if not failed else EXIT_FAIL


def _add_cluster_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="tcp://HOST:PORT",
        help="run on this Dask scheduler (default: an embedded LocalCluster; 'serial': in this process)",
    )
    p.add_argument(
        "--workers",
        type=_workers,
        default=None,
        metavar="N",
        help=f"LocalCluster worker processes (default: the machine's {os.cpu_count()} cores)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def register_fleet(sub) -> None:
    """Add ``campaign`` and ``fleet`` (audit, sweep) to the CLI."""
    c = sub.add_parser("campaign", help="record every scenario x N seeds (MCAP + RRD) with a Parquet manifest")
    add_config_options(c)
    c.add_argument("--scenarios", default="all", metavar="all|LIST", help="all, or a comma-separated list")
    c.add_argument("--seeds", type=_workers, default=5, metavar="N", help="seeds 1..N of each scenario (default 5)")
    c.add_argument("--out", required=True, metavar="DIR")
    c.add_argument("--workers", type=_workers, default=None, metavar="N", help="recording processes (default: cores)")
    c.add_argument("--quiet", action="store_true", help="no progress bar")
    add_start_time_option(c, "every run's")
    c.set_defaults(func=cmd_campaign)

    fleet = sub.add_parser("fleet", help="audit or sweep many logs on Dask distributed")
    fsub = fleet.add_subparsers(dest="fleet_command", metavar="ACTION", required=True)
    a = fsub.add_parser("audit", help="audit every log; Parquet rows, per-run reports and the campaign checklist")
    a.add_argument("logs", nargs="+", metavar="DIR|GLOB", help="log files, folders (searched for .mcap/.rrd) or globs")
    add_config_options(a)
    a.add_argument("--out", required=True, metavar="RESULTS")
    a.add_argument("--no-scan", action="store_true", help="skip the per-log score_on scan (the margins item)")
    a.add_argument("--no-reports", action="store_true", help="skip the per-run report.json/html/md")
    a.add_argument("--sweep", metavar="SWEEP", help="a fleet sweep's --out over the same logs: the margins item")
    _add_cluster_options(a)
    a.set_defaults(func=cmd_fleet_audit)

    rp = fsub.add_parser("report", help="rebuild the checklist and campaign report from fleet audit results")
    rp.add_argument("results", metavar="RESULTS", help="a fleet audit's --out")
    rp.add_argument("--sweep", metavar="SWEEP", help="a fleet sweep's --out over the same logs: the margins item")
    rp.set_defaults(func=cmd_fleet_report)

    w = fsub.add_parser("sweep", help="sweep a grid over every log: one task per log x block of configurations")
    w.add_argument("logs", nargs="+", metavar="DIR|GLOB")
    w.add_argument("--grid", required=True, metavar="GRID.toml")
    add_config_options(w)
    w.add_argument("--out", required=True, metavar="RESULTS")
    w.add_argument("--block", type=_workers, default=64, metavar="N", help="configurations per task (default 64)")
    _add_cluster_options(w)
    w.set_defaults(func=cmd_fleet_sweep)

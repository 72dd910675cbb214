"""Replay subcommands: ``replay verify|shadow|resimulate LOG`` and ``sweep LOG... --grid``.

Each command is a function of the parsed arguments returning the exit code; errors are
the project's exception classes (``mrac-telemetry: error: ...``, exit 2).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from mrac_telemetry.cli_support import EXIT_FAIL, EXIT_OK, add_config_options, config_from_args
from mrac_telemetry.config import load_config
from mrac_telemetry.errors import ConfigError

from .loader import CSV_SUFFIXES, load
from .run_log import RunLog

SCENARIO_PREFIX = "scenario:"


def _json_default(value):
    if hasattr(value, "item"):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


def _clean(value):
    """JSON has no NaN/inf: write them as null."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if hasattr(value, "item") and not hasattr(value, "__len__"):
        return _clean(value.item())
    return value


def print_json(data, out=None) -> None:
    out = out or sys.stdout
    print(json.dumps(_clean(data), indent=2, default=_json_default), file=out)


def _is_csv(path: str) -> bool:
    return Path(path).suffix.lower() in CSV_SUFFIXES


def open_log(spec: str, log_config=None, base=None) -> RunLog:
    """A log file, or ``scenario:NAME[:SEED]`` simulated under ``base`` (default: seed)."""
    if spec.startswith(SCENARIO_PREFIX):
        from mrac_telemetry.loop import simulate
        from mrac_telemetry.scenarios import make_scenario

        parts = spec[len(SCENARIO_PREFIX):].split(":")
        name = parts[0]
        seed = None
        if len(parts) > 1:
            try:
                seed = int(parts[1])
            except ValueError:
                raise ConfigError(f"{spec!r}: the scenario seed must be an integer (got {parts[1]!r})") from None
        cfg = base if base is not None else load_config(None)
        return RunLog.from_result(simulate(cfg, make_scenario(name, cfg, seed)), name=spec)
    return load(spec, config=log_config)


def _log_config(args):
    return load_config(args.log_config) if getattr(args, "log_config", None) else None


# ----------------------------------------------------------------------------- replay


def cmd_verify(args: argparse.Namespace) -> int:
    from .engine import verify

    log_cfg = _log_config(args)
    if _is_csv(args.log) and log_cfg is None and (args.config is not None or args.overrides):
        log_cfg = config_from_args(args)  # a CSV's config is the one given
    log = open_log(args.log, log_cfg)
    cfg = config_from_args(args, default=log.config)
    report = verify(log, cfg)
    if args.json:
        print_json(report.to_dict())
    else:
        print(report.text())
    return EXIT_OK if report.reproduced else EXIT_FAIL


def cmd_shadow(args: argparse.Namespace) -> int:
    from .engine import shadow

    log = open_log(args.log, _log_config(args))
    cfg = config_from_args(args, default=log.config)
    report = shadow(log, cfg)
    if args.json:
        print_json(report.to_dict())
    else:
        print(report.text())
    return EXIT_OK


def cmd_resimulate(args: argparse.Namespace) -> int:
    from .engine import resimulate

    log = open_log(args.log, _log_config(args))
    cfg = config_from_args(args, default=log.config)
    report = resimulate(log, cfg, residuals=not args.no_residuals)
    if args.json:
        print_json(report.to_dict())
    else:
        print(report.text())
    return EXIT_OK


# ----------------------------------------------------------------------------- sweep


def cmd_sweep(args: argparse.Namespace) -> int:
    from .sweep import load_grid, run_sweep

    base = config_from_args(args) if (args.config is not None or args.overrides) else None
    base, candidates = load_grid(args.grid, base)
    logs = [open_log(spec, _log_config(args), base) for spec in args.logs]
    result = run_sweep(logs, candidates, progress=not args.quiet)
    out = result.write_parquet(args.out)
    per_log = None
    if args.per_log:
        per_log = Path(args.per_log)
        result.per_log.to_parquet(per_log, index=False)
    frame = result.frame
    configs = frame[frame["kind"] == "config"]
    summary = {
        "command": "sweep",
        "logs": [log.source for log in logs],
        "configurations": int(len(configs)),
        "invalid": [{"index": c.index, "overrides": c.overrides, "error": c.error} for c in result.invalid],
        "out": str(out),
        "per_log": None if per_log is None else str(per_log),
        "pareto": result.pareto.drop(columns=["kind", "pareto"]).to_dict(orient="records"),
        "baselines": frame[frame["kind"] == "baseline"][
            ["config", "resets", "justified", "false_resets", "missed_faults", "detection_delay_censored"]
        ].to_dict(orient="records"),
    }
    if args.json:
        print_json(summary)
        return EXIT_OK
    print(f"swept {len(configs)} configurations over {len(logs)} log(s); results in {out}")
    for c in result.invalid:
        print(f"skipped configuration {c.index} {c.overrides}: {c.error}")
    cols = [c for c in configs.columns if c not in ("kind", "pareto", "config_hash", "decisions_not_stored")]
    print("Pareto front (false resets vs censored detection delay):")
    print(result.pareto[cols].to_string(index=False))
    print("baselines:")
    print(frame[frame["kind"] == "baseline"][["config", "resets", "false_resets", "missed_faults", "detection_delay_censored"]].to_string(index=False))
    return EXIT_OK


# ----------------------------------------------------------------------------- registration


def _add_log_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", metavar="LOG", help="a .mcap, .rrd or seed .csv log, or scenario:NAME[:SEED]")
    add_config_options(p)
    p.add_argument("--log-config", default=None, metavar="F",
                   help="the config a CSV log was recorded with (default: seed)")
    p.add_argument("--json", action="store_true", help="print one JSON summary")


def register(sub) -> None:
    """Add ``replay`` (verify, shadow, resimulate), ``sweep``, ``audit``, ``campaign`` and ``fleet`` to the CLI."""
    __import__("replay.audit.command", fromlist=["register_audit"]).register_audit(sub)
    __import__("replay.fleet.command", fromlist=["register_fleet"]).register_fleet(sub)
    replay = sub.add_parser("replay", help="re-run the monitors and supervisor over a recorded log")
    rsub = replay.add_subparsers(dest="replay_command", metavar="ACTION", required=True)

    v = rsub.add_parser("verify", help="reproduce every recorded decision with the recorded config (exit 1 if not)")
    _add_log_options(v)
    v.set_defaults(func=cmd_verify)

    s = rsub.add_parser("shadow", help="open-loop replay with new thresholds: the decision diff")
    _add_log_options(s)
    s.set_defaults(func=cmd_shadow)

    r = rsub.add_parser("resimulate", help="closed-loop counterfactual under a new config")
    _add_log_options(r)
    r.add_argument("--no-residuals", action="store_true",
                   help="model-based runs: drop the fit residuals (noise-free model)")
    r.set_defaults(func=cmd_resimulate)

    w = sub.add_parser("sweep", help="grid or random search of thresholds over logs")
    w.add_argument("logs", nargs="+", metavar="LOG", help="logs (.mcap, .rrd, .csv) or scenario:NAME[:SEED]")
    w.add_argument("--grid", required=True, metavar="GRID.toml", help="the search space (see replay.sweep)")
    w.add_argument("--out", required=True, metavar="RESULTS.parquet", help="where to write one row per configuration")
    w.add_argument("--per-log", default=None, metavar="FILE.parquet", help="also write one row per configuration and log")
    add_config_options(w)
    w.add_argument("--log-config", default=None, metavar="F", help="the config CSV logs were recorded with")
    w.add_argument("--json", action="store_true", help="print one JSON summary")
    w.add_argument("--quiet", action="store_true", help="no progress bar")
    w.set_defaults(func=cmd_sweep)

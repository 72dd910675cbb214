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

from mrac_telemetry.cli_support import EXIT_FAIL, EXIT_OK, add_config_options, config_from_args, described
from mrac_telemetry.config import load_config
from mrac_telemetry.errors import ConfigError, SerializationError
from mrac_telemetry.output_paths import check_output_file
from mrac_telemetry.sinks.read import log_suffix, resolve_log_path

from .grid_format import GRID_FORMAT
from .loader import CSV_SUFFIXES, SCENARIO_PREFIX, open_log


def _json_default(value):
    if hasattr(value, "item"):
        return value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    raise SerializationError(f"not JSON serializable: {type(value).__name__}")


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


def _log_config(args):
    return load_config(args.log_config) if getattr(args, "log_config", None) else None


# ----------------------------------------------------------------------------- replay


def _verify_stream(args: argparse.Namespace):
    """verify chunk by chunk: an .mcap file's samples are never all in memory."""
    from mrac_telemetry.sinks.mcap_blocks import open_mcap_blocks

    from .streaming import verify_mcap_streaming

    path = resolve_log_path(args.log)
    if path.suffix.lower() != ".mcap":
        raise ConfigError(f"--stream reads .mcap logs chunk by chunk (got {str(path)!r})")
    config = None
    if args.config is not None or args.overrides:
        blocks = open_mcap_blocks(path)
        blocks.close()
        config = config_from_args(args, default=blocks.config)
    return verify_mcap_streaming(path, config)


def cmd_verify(args: argparse.Namespace) -> int:
    from .engine import verify

    streamable = getattr(args, "log_config", None) is None and _streamed_mcap(args.log) is not None
    if args.stream or (streamable and not args.whole):
        report = _verify_stream(args)
        print_json(report.to_dict()) if args.json else print(report.text())
        return EXIT_OK if report.reproduced else EXIT_FAIL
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


def _streamed_mcap(spec: str) -> Path | None:
    """The MCAP file ``spec`` names (a file or run folder), which shadow and resimulate read chunk by chunk; else None."""
    if spec.startswith(SCENARIO_PREFIX):
        return None
    path = resolve_log_path(spec)
    return path if log_suffix(path) == ".mcap" else None


def _recorded_config(path: Path):
    from mrac_telemetry.sinks.mcap_blocks import open_mcap_blocks

    blocks = open_mcap_blocks(path)
    blocks.close()
    return blocks.config


def _print_report(args: argparse.Namespace, report) -> None:
    if args.json:
        print_json(report.to_dict())
    else:
        print(report.text())


def cmd_shadow(args: argparse.Namespace) -> int:
    from .engine import shadow
    from .streaming_counterfactual import shadow_mcap_streaming

    mcap = _streamed_mcap(args.log)
    if mcap is not None:  # chunk by chunk: the same report, memory flat in the log's length
        report = shadow_mcap_streaming(mcap, config_from_args(args, default=_recorded_config(mcap)))
    else:
        log = open_log(args.log, _log_config(args))
        report = shadow(log, config_from_args(args, default=log.config))
    _print_report(args, report)
    return EXIT_OK


def cmd_resimulate(args: argparse.Namespace) -> int:
    from .engine import resimulate
    from .streaming_counterfactual import resimulate_mcap_streaming

    mcap = _streamed_mcap(args.log)
    if mcap is not None:  # a simulated log's inputs chunk by chunk (others are resimulated whole)
        cfg = config_from_args(args, default=_recorded_config(mcap))
        report = resimulate_mcap_streaming(mcap, cfg, residuals=not args.no_residuals)
    else:
        log = open_log(args.log, _log_config(args))
        report = resimulate(log, config_from_args(args, default=log.config), residuals=not args.no_residuals)
    _print_report(args, report)
    return EXIT_OK


# ----------------------------------------------------------------------------- sweep


def cmd_sweep(args: argparse.Namespace) -> int:
    from .sweep import candidates_from_spec, check_table_path, choose_base, read_grid, run_sweep, write_table

    inputs = [spec for spec in args.logs if not spec.startswith(SCENARIO_PREFIX)]
    inputs += [p for p in (args.grid, args.config, args.log_config) if p is not None and Path(p).is_file()]
    out = check_table_path(args.out, "--out")  # refused before any work
    check_output_file(args.out, inputs=inputs, label="--out")
    per_log = None if args.per_log is None else check_table_path(args.per_log, "--per-log")
    if args.per_log:
        check_output_file(args.per_log, inputs=inputs + [args.out], label="--per-log")
    spec = read_grid(args.grid)
    log_cfg = _log_config(args)
    recorded = {i: open_log(s, log_cfg) for i, s in enumerate(args.logs) if not s.startswith(SCENARIO_PREFIX)}
    explicit = load_config(args.config) if args.config is not None else None
    base, base_source = choose_base(explicit, spec.get("base"), list(recorded.values()))
    base = config_from_args(args, default=base) if args.overrides else base
    logs = [recorded[i] if i in recorded else open_log(s, log_cfg, base) for i, s in enumerate(args.logs)]
    candidates = candidates_from_spec(spec, base, str(args.grid))
    result = run_sweep(logs, candidates, progress=not args.quiet)
    result.write(out)
    if per_log is not None:
        write_table(result.per_log, per_log)
    frame = result.frame
    configs = frame[frame["kind"] == "config"]
    summary = {
        "command": "sweep",
        "logs": [log.source for log in logs],
        "base": {"name": base.name, "hash": base.hash, "source": base_source, "overrides": list(args.overrides)},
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
    print(f"base config: {base.name} ({base.hash[:12]}), {base_source}" + (" with --set" if args.overrides else ""))
    print(f"swept {len(configs)} configurations over {len(logs)} log(s); results in {out}")
    for c in result.invalid:
        print(f"skipped configuration {c.index} {c.overrides}: {c.error}")
    cols = [c for c in configs.columns if c not in ("kind", "pareto", "config_hash", "decisions_not_stored")]
    print(
        "scores against the logs' ground truth: justified = inside an intervene (a fault) or tolerate "
        "interval; false_resets = outside them (an adapt interval is a genuine plant change); "
        "missed_faults = intervene intervals with no intervention"
    )
    print("Pareto front (false resets vs censored detection delay):")
    print(result.pareto[cols].to_string(index=False))
    print("baselines:")
    print(
        frame[frame["kind"] == "baseline"][
            ["config", "resets", "false_resets", "missed_faults", "detection_delay_censored"]
        ].to_string(index=False)
    )
    return EXIT_OK


# ----------------------------------------------------------------------------- registration


def _add_log_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "log", metavar="LOG", help="a run folder, a .mcap, .rrd or seed .csv log, or scenario:NAME[:SEED][:DURATION]"
    )
    add_config_options(p, default="the log's recorded config")
    p.add_argument(
        "--log-config", default=None, metavar="F", help="the config a CSV log was recorded with (default: seed)"
    )
    p.add_argument("--json", action="store_true", help="print one JSON summary")


def register(sub) -> None:
    """Add ``replay`` (verify, shadow, resimulate), ``sweep``, ``audit``, ``campaign`` and ``fleet`` to the CLI."""
    from .audit.command import register_audit
    from .fleet.command import register_fleet

    register_audit(sub)
    register_fleet(sub)
    replay = sub.add_parser(
        "replay",
        help="re-run the monitors and supervisor over a recorded log",
        **described(
            "Re-run the same compiled monitors and supervisor over a recorded log: reproduce it (verify), or ask "
            "what another config would have decided, open loop (shadow) or closed loop (resimulate). Without "
            "--config the log's recorded config applies.",
            "mrac-telemetry replay verify sample_logs/seed",
            "mrac-telemetry replay shadow sample_logs/bias --set supervisor.dwell_time=20",
        ),
    )
    rsub = replay.add_subparsers(dest="replay_command", metavar="ACTION", required=True)

    v = rsub.add_parser(
        "verify",
        help="reproduce every recorded decision with the recorded config (exit 1 if not)",
        **described(
            "Replay the log with its recorded config: exit 0 when every recorded decision (and, for the "
            "project's own logs, every monitor signal bit for bit) is reproduced, exit 1 naming the first "
            "divergence. A seed CSV is checked to a stated tolerance (see the report's criterion).",
            "mrac-telemetry replay verify sample_logs/seed",
            "mrac-telemetry replay verify tests/golden/seed_cpp.csv --json",
        ),
    )
    _add_log_options(v)
    reading = v.add_mutually_exclusive_group()
    reading.add_argument(
        "--stream",
        action="store_true",
        help="refuse a log that is not .mcap (an .mcap log or run folder is read and replayed chunk by chunk "
        "by default: memory flat in the log's length; the same report as reading it whole)",
    )
    reading.add_argument(
        "--whole",
        action="store_true",
        help="read the log whole before replaying it (the same report; memory grows with the log's length)",
    )
    v.set_defaults(func=cmd_verify)

    s = rsub.add_parser(
        "shadow",
        help="open-loop replay with new thresholds: the decision diff",
        **described(
            "Drive the controller with the recorded measurements and let it decide under another config: the "
            "decisions added, removed and moved against the recording. After the first different decision the "
            "result is only indicative (the recorded plant did not answer the new controller).",
            "mrac-telemetry replay shadow sample_logs/bias --set supervisor.dwell_time=20",
            "mrac-telemetry replay shadow run.mcap --config mine.toml --json",
        ),
    )
    _add_log_options(s)
    s.set_defaults(func=cmd_shadow)

    r = rsub.add_parser(
        "resimulate",
        help="closed-loop counterfactual under a new config",
        **described(
            "Closed-loop counterfactual: the plant answers the new controller. A simulated log re-drives its "
            "recorded exogenous inputs (exact); a CSV or rig log runs on an identified first-order plant "
            "(model-based, judged within a stated tolerance).",
            "mrac-telemetry replay resimulate sample_logs/seed --set supervisor.score_off=0.2",
            "mrac-telemetry replay resimulate tests/golden/seed_python.csv --no-residuals",
        ),
    )
    _add_log_options(r)
    r.add_argument(
        "--no-residuals", action="store_true", help="model-based runs: drop the fit residuals (noise-free model)"
    )
    r.set_defaults(func=cmd_resimulate)

    _register_sweep(sub)


def _register_sweep(sub) -> None:
    w = sub.add_parser(
        "sweep",
        help="grid or random search of thresholds over logs",
        **described(
            "Replay many configurations (a grid or random search around a base config) over logs and simulated "
            "scenarios, open loop; score each against the ground truth; print the Pareto front and two baselines.",
            "mrac-telemetry sweep sample_logs/bias --grid grid.toml --out results.csv",
            "mrac-telemetry sweep sample_logs/bias scenario:plant-change:1 --grid grid.toml --out r.parquet --json",
            more=GRID_FORMAT,
        ),
    )
    w.add_argument(
        "logs",
        nargs="+",
        metavar="LOG",
        help="logs (run folders, .mcap, .rrd, .csv) or scenario:NAME[:SEED][:DURATION]",
    )
    w.add_argument("--grid", required=True, metavar="GRID.toml", help="the search space (format below)")
    w.add_argument(
        "--out",
        required=True,
        metavar="RESULTS",
        help="one row per configuration: RESULTS.csv (CSV) or RESULTS.parquet (Parquet)",
    )
    w.add_argument(
        "--per-log", default=None, metavar="FILE", help="also one row per configuration and log (.csv or .parquet)"
    )
    add_config_options(w, default="the grid file's base, else the logs' recorded config, else seed")
    w.add_argument("--log-config", default=None, metavar="F", help="the config CSV logs were recorded with")
    w.add_argument("--json", action="store_true", help="print one JSON summary")
    w.add_argument("--quiet", action="store_true", help="no progress bar")
    w.set_defaults(func=cmd_sweep)

"""``mrac-telemetry`` command line: thin ``main()`` over reusable command functions.

Every command is a function taking parsed arguments and returning an exit code; errors the
project raises on purpose become one line on stderr and exit code 2, never a traceback.
Subcommands of other packages (``replay``) plug in through the ``mrac_telemetry.commands``
entry point group (``pyproject.toml``): each entry is a ``register(subparsers)`` function.
This package never imports them by name, so it works without them.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from . import __version__
from .cli_support import (
    EXIT_OK,
    Registrar,
    add_config_options,
    add_start_time_option,
    config_from_args,
    described,
    run_command,
)
from .errors import ConfigError, OutputPathError, ScenarioError
from .loop import RunResult, simulate
from .output_paths import atomic_output, check_output_file, check_run_folder, run_outputs
from .record_layout import EVENT_KIND_NAMES, RESET_KINDS
from .resources import KEEP_SAMPLES_BUDGET
from .scenarios import SCENARIOS, make_scenario

# ----------------------------------------------------------------------------- run


def run_summary(result: RunResult) -> dict:
    """The machine-readable summary printed by ``run --json``."""
    resets = result.reset_events
    return {
        "scenario": result.scenario.name,
        "seed": result.scenario.seed,
        "config_name": result.config.name,
        "config_hash": result.config.hash,
        "steps": result.stats.steps,
        "dt": result.config.dt,
        "reset_steps": [int(s) for s in resets["step"]],
        "reset_times": [float(t) for t in resets["t"]],
        "reset_kinds": [EVENT_KIND_NAMES[int(k)] for k in resets["kind"]],
        "events": [
            {"step": int(ev["step"]), "t": float(ev["t"]), "kind": EVENT_KIND_NAMES[int(ev["kind"])]}
            for ev in result.events
        ],
        "final_theta": [float(v) for v in result.final_theta],
        "parameter_names": list(result.config.adaptation.parameter_names),
        "samples_dropped": result.stats.samples_dropped,
    }


def print_run(result: RunResult, out=None) -> None:
    from .telemetry.events import describe

    out = sys.stdout if out is None else out

    cfg = result.config
    p = cfg.adaptation.dimension
    steps = result.stats.steps
    print(
        f"scenario {result.scenario.name!r} (random stream {result.scenario.seed}), config {cfg.name!r} "
        f"({cfg.hash[:12]}): {steps} steps of {cfg.dt} s = {steps * cfg.dt:.2f} s",
        file=out,
    )
    for ev in result.events:
        kind = int(ev["kind"])
        theta = ", ".join(f"{v:.4f}" for v in ev["theta_after"][:p])
        if kind in RESET_KINDS:
            print(f"Reset at t={ev['t']:6.2f} s, score={ev['score']:.3f}, theta=[{theta}]", file=out)
            print(f"    {describe(ev, cfg)}", file=out)
        else:
            print(f"Event at t={ev['t']:6.2f} s: {describe(ev, cfg)}", file=out)
    print(f"Number of reset events: {len(result.reset_events)}", file=out)
    names = cfg.adaptation.parameter_names
    print(
        "Final estimate: " + ", ".join(f"{names[i]} (theta[{i}]) = {v:.5f}" for i, v in enumerate(result.final_theta)),
        file=out,
    )
    if result.stats.samples_dropped:
        print(f"Telemetry: {result.stats.samples_dropped} samples dropped (recorded as gap events)", file=out)


def _keep_samples(args: argparse.Namespace, scenario) -> bool:
    """Whether ``run`` keeps every sample in memory: for ``--csv`` only (within KEEP_SAMPLES_BUDGET).

    The summary is the events and the last sample, and a run folder's samples stream to its sinks
    (a run of 2 M steps had held ~650 MB for nothing).
    """
    if args.csv and scenario.steps > KEEP_SAMPLES_BUDGET:
        raise ScenarioError(
            f"--csv keeps every sample in memory: {scenario.steps} steps exceed the budget of "
            f"{KEEP_SAMPLES_BUDGET}; record the run with --out and convert it, or shorten --duration"
        )
    return bool(args.csv)


def _run_outputs(args: argparse.Namespace) -> Path | None:
    """Check every output of ``run`` before the work starts; returns the run folder (created) or None."""
    inputs = [args.config] if args.config is not None and Path(args.config).is_file() else []
    if args.csv:
        check_output_file(args.csv, inputs=inputs, label="--csv")
    if args.out is None:
        return None
    if args.csv and run_outputs(Path(args.out), [args.csv]):
        raise OutputPathError(f"--csv {args.csv} is one of the run's own files in --out {args.out}")
    return check_run_folder(args.out, force=args.force, inputs=inputs)


def cmd_run(args: argparse.Namespace) -> int:
    for flag, given in (("--no-rrd", args.no_rrd), ("--no-mcap", args.no_mcap)):
        if given and args.out is None:
            raise ConfigError(f"{flag} only applies with --out DIR (without --out nothing is recorded)")
    if args.start_time is not None and args.out is None:
        raise ConfigError("--start-time only applies with --out DIR (it anchors the recorded log times)")
    from .telemetry.sink import parse_start_time

    start = parse_start_time(args.start_time) if args.start_time is not None else None
    cfg = config_from_args(args)
    scenario = make_scenario(args.scenario, cfg, args.seed, args.duration, materialize=False)
    keep = _keep_samples(args, scenario)
    out = _run_outputs(args)
    if out is not None:
        from .telemetry.recorder import record_run  # MCAP + RRD sinks

        result = record_run(
            cfg, scenario, out, rrd=not args.no_rrd, mcap=not args.no_mcap, keep_samples=keep, start_time=start
        )
    else:
        result = simulate(cfg, scenario, keep_samples=keep)
    if args.csv:
        from .sinks.seed_csv import write_seed_csv

        with atomic_output(args.csv) as partial:
            write_seed_csv(partial, result.samples)
    if args.json:
        print(json.dumps(run_summary(result), indent=2))
    else:
        print_run(result)
        if args.csv:
            print(f"Wrote {result.stats.steps} samples to {Path(args.csv).resolve()}")
    return EXIT_OK


def cmd_scenarios(args: argparse.Namespace) -> int:
    width = max(len(name) for name in SCENARIOS)
    for name, (_, seed, summary) in SCENARIOS.items():
        print(f"{name:<{width}}  (seed {seed})  {summary}")
    return EXIT_OK


def print_key_docs(docs, cfg=None, out=None) -> None:
    """``config --explain``: one block per key; with ``cfg``, its value where it differs from the default."""
    from .config import _fmt

    out = sys.stdout if out is None else out
    for d in docs:
        default = "unset" if d.default is None else _fmt(d.default)
        print(f"{d.key} = {default}  [{d.unit}]", file=out)
        print(f"    {d.meaning}", file=out)
        print(f"    rule: {d.rule}", file=out)
        if cfg is not None:
            section, _, name = d.key.rpartition(".")
            value = getattr(getattr(cfg, section) if section else cfg, name)
            if value != d.default:
                print(f"    in {cfg.name}: {'unset' if value is None else _fmt(value)}", file=out)


def cmd_config(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    if args.explain is not None:
        from .config import key_docs

        docs = key_docs(None if args.explain == EXPLAIN_ALL else args.explain)
        shown = cfg if (args.config is not None or args.overrides) else None
        if args.json:
            print(json.dumps([d.to_dict() for d in docs], indent=2))
        else:
            if args.explain == EXPLAIN_ALL:
                print(
                    f"{len(docs)} keys; shown as KEY = DEFAULT [UNIT] (the default applies when a config "
                    "file leaves the key out); change one with --set KEY=VALUE\n"
                )
            print_key_docs(docs, shown)
        return EXIT_OK
    if args.hash:
        print(cfg.hash)
    else:
        sys.stdout.write(cfg.to_toml())
    return EXIT_OK


# ----------------------------------------------------------------------------- parser

EXPLAIN_ALL = "*"


def _add_run_parser(sub) -> None:
    run = sub.add_parser(
        "run",
        help="simulate a scenario through the monitored loop",
        **described(
            "Simulate a scenario (exogenous inputs and ground-truth fault intervals) through the monitored MRAC "
            "and print every decision, the reset count and the final estimate; optionally record the run.",
            "mrac-telemetry run                       # the seed lesson's run: resets at 43.30 s and 58.40 s",
            "mrac-telemetry run --scenario bias --config recommended --out runs/bias",
        ),
    )
    run.add_argument("--scenario", default="seed", help="scenario name (see 'scenarios'; default: seed)")
    run.add_argument("--seed", type=int, default=None, help="random seed of the scenario's streams")
    run.add_argument(
        "--duration",
        default=None,
        help="run length: seconds or a number with s, min or h (e.g. 10h; default: the scenario's own)",
    )
    add_config_options(run)
    run.add_argument("--csv", default=None, help="write the seed's 15-column CSV here")
    run.add_argument("--json", action="store_true", help="print one JSON summary instead of text")
    run.add_argument("--out", default=None, help="write run.mcap and run.rrd into this folder")
    run.add_argument("--no-rrd", action="store_true", help="with --out: skip the .rrd")
    run.add_argument("--no-mcap", action="store_true", help="with --out: skip the .mcap")
    run.add_argument(
        "--force",
        action="store_true",
        help="with --out: replace the earlier run in the folder (both files; refused without it)",
    )
    add_start_time_option(run, "(with --out) the run's")
    run.set_defaults(func=cmd_run)


def build_parser(extra: Sequence[Registrar] = ()) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mrac-telemetry",
        description="Monitored MRAC: run, log to MCAP/Rerun, replay with new thresholds, audit resets.",
    )
    parser.add_argument("--version", action="version", version=f"mrac-telemetry {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    _add_run_parser(sub)

    scen = sub.add_parser(
        "scenarios",
        help="list the built-in scenarios",
        **described(
            "List the built-in scenarios with their default random seed and what happens in them.",
            "mrac-telemetry scenarios",
            "mrac-telemetry run --scenario saturation --seed 3",
        ),
    )
    scen.set_defaults(func=cmd_scenarios)

    conf = sub.add_parser(
        "config",
        help="print a config as TOML (after --set), its hash, or explain its keys",
        **described(
            "Print a config as TOML after every --set, or its sha256 (recorded with every run), or explain the keys.",
            "mrac-telemetry config --config recommended --set supervisor.score_on=0.5 > mine.toml",
            "mrac-telemetry config --explain supervisor      # every supervisor key: meaning, unit, default, rule",
        ),
    )
    add_config_options(conf)
    conf.add_argument("--hash", action="store_true", help="print only the sha256 of the config")
    conf.add_argument(
        "--explain",
        nargs="?",
        const=EXPLAIN_ALL,
        default=None,
        metavar="KEY",
        help="list every key (or KEY, or one section) with its meaning, unit, default and rule",
    )
    conf.add_argument("--json", action="store_true", help="with --explain: one JSON list")
    conf.set_defaults(func=cmd_config)

    for register in extra:
        register(sub)
    return parser


COMMAND_ENTRY_POINTS = "mrac_telemetry.commands"


def _registrars() -> list[Registrar]:
    """The telemetry subcommands, then every installed package's, in entry point name order."""
    from importlib.metadata import entry_points

    from .telemetry.cli import register as telemetry_commands

    registrars = [telemetry_commands]
    for ep in sorted(entry_points(group=COMMAND_ENTRY_POINTS), key=lambda ep: ep.name):
        try:
            registrars.append(ep.load())
        except ImportError as exc:  # an installed layer that cannot import must not take the base commands down
            print(f"mrac-telemetry: warning: the {ep.name!r} subcommands are unavailable: {exc}", file=sys.stderr)
    return registrars


def main(argv: Sequence[str] | None = None) -> int:
    from . import compile_notice

    parser = build_parser(_registrars())
    args = parser.parse_args(argv)
    compile_notice.enable()  # a first run compiles the kernel for tens of seconds: say so on stderr
    code = run_command(args)
    closing = compile_notice.summary()
    if closing is not None:
        print(closing, file=sys.stderr)
    return code


if __name__ == "__main__":
    sys.exit(main())

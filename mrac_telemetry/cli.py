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
from pathlib import Path
from typing import Sequence

from . import __version__
from .cli_support import EXIT_OK, Registrar, add_config_options, config_from_args, run_command
from .loop import RunResult, simulate
from .record_layout import EVENT_KIND_NAMES, RESET_KINDS
from .errors import ScenarioError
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
        "samples_dropped": result.stats.samples_dropped,
    }


def print_run(result: RunResult, out=None) -> None:
    from .telemetry.events import describe

    out = sys.stdout if out is None else out

    cfg = result.config
    p = cfg.adaptation.dimension
    print(
        f"scenario {result.scenario.name} (seed {result.scenario.seed}), config {cfg.name} "
        f"({cfg.hash[:12]}), {result.stats.steps} steps of {cfg.dt} s",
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
    print("Final estimate: " + ", ".join(f"theta[{i}]={v:.5f}" for i, v in enumerate(result.final_theta)), file=out)
    if result.stats.samples_dropped:
        print(f"Telemetry: {result.stats.samples_dropped} samples dropped (recorded as gap events)", file=out)


# Above this many steps a run keeps no samples in memory: ``run --out`` streams them to the
# sinks only, and ``run`` alone prints its summary from the events and the last sample
# (2 M samples of ~330 B are ~650 MB: the default scenarios have at most 180,000 steps).
KEEP_SAMPLES_BUDGET = 2_000_000


def cmd_run(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    scenario = make_scenario(args.scenario, cfg, args.seed, args.duration, materialize=False)
    keep = scenario.steps <= KEEP_SAMPLES_BUDGET
    if args.csv and not keep:
        raise ScenarioError(
            f"--csv keeps every sample in memory: {scenario.steps} steps exceed the budget of "
            f"{KEEP_SAMPLES_BUDGET}; record the run with --out and convert it, or shorten --duration"
        )
    if args.out is not None:
        from .telemetry.recorder import record_run  # MCAP + RRD sinks

        result = record_run(
            cfg, scenario, Path(args.out), rrd=not args.no_rrd, mcap=not args.no_mcap, keep_samples=keep
        )
    else:
        result = simulate(cfg, scenario, keep_samples=keep)
    if args.csv:
        from .sinks.seed_csv import write_seed_csv

        write_seed_csv(args.csv, result.samples)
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


def cmd_config(args: argparse.Namespace) -> int:
    cfg = config_from_args(args)
    if args.hash:
        print(cfg.hash)
    else:
        sys.stdout.write(cfg.to_toml())
    return EXIT_OK


# ----------------------------------------------------------------------------- parser

def build_parser(extra: Sequence[Registrar] = ()) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="mrac-telemetry",
        description="Monitored MRAC: run, log to MCAP/Rerun, replay with new thresholds, audit resets.",
    )
    parser.add_argument("--version", action="version", version=f"mrac-telemetry {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    run = sub.add_parser("run", help="simulate a scenario through the monitored loop")
    run.add_argument("--scenario", default="seed", help="scenario name (see 'scenarios'; default: seed)")
    run.add_argument("--seed", type=int, default=None, help="random seed of the scenario's streams")
    run.add_argument(
        "--duration", default=None,
        help="run length: seconds or a number with s, min or h (e.g. 10h; default: the scenario's own)",
    )
    add_config_options(run)
    run.add_argument("--csv", default=None, help="write the seed's 15-column CSV here")
    run.add_argument("--json", action="store_true", help="print one JSON summary instead of text")
    run.add_argument("--out", default=None, help="write run.mcap and run.rrd into this folder")
    run.add_argument("--no-rrd", action="store_true", help="with --out: skip the .rrd")
    run.add_argument("--no-mcap", action="store_true", help="with --out: skip the .mcap")
    run.set_defaults(func=cmd_run)

    scen = sub.add_parser("scenarios", help="list the built-in scenarios")
    scen.set_defaults(func=cmd_scenarios)

    conf = sub.add_parser("config", help="print a config as TOML (after --set), or its hash")
    add_config_options(conf)
    conf.add_argument("--hash", action="store_true", help="print only the sha256 of the config")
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
    parser = build_parser(_registrars())
    return run_command(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())

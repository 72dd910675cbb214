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
from .errors import OutputPathError
from .loop import RunResult, simulate
from .output_paths import atomic_output, check_output_file, check_run_folder, run_outputs
from .record_layout import EVENT_KIND_NAMES, RESET_KINDS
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
    cfg = config_from_args(args)
    out = _run_outputs(args)
    scenario = make_scenario(args.scenario, cfg, args.seed)
    if out is not None:
        from .telemetry.recorder import record_run  # MCAP + RRD sinks

        result = record_run(cfg, scenario, out, rrd=not args.no_rrd, mcap=not args.no_mcap)
    else:
        result = simulate(cfg, scenario)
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
    add_config_options(run)
    run.add_argument("--csv", default=None, help="write the seed's 15-column CSV here")
    run.add_argument("--json", action="store_true", help="print one JSON summary instead of text")
    run.add_argument("--out", default=None, help="write run.mcap and run.rrd into this folder")
    run.add_argument("--no-rrd", action="store_true", help="with --out: skip the .rrd")
    run.add_argument("--no-mcap", action="store_true", help="with --out: skip the .mcap")
    run.add_argument("--force", action="store_true",
                     help="with --out: replace the earlier run in the folder (both files; refused without it)")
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

"""What every ``mrac-telemetry`` subcommand shares: exit codes, config options, error handling.

A leaf of the command line: the base command (:mod:`mrac_telemetry.cli`) and the packages
that plug subcommands into it (``replay``, through the ``mrac_telemetry.commands`` entry
point group) both import it, and it imports neither.
"""

from __future__ import annotations

import argparse
import sys
import textwrap
from collections.abc import Callable

from .config import BUILTIN_CONFIGS, Config, load_config, parse_override
from .errors import MracTelemetryError, RunInterrupted

EXIT_OK = 0
EXIT_FAIL = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130

HELP_WIDTH = 88

#: Adds subcommands to the top-level parser's subparsers.
Registrar = Callable[[argparse._SubParsersAction], None]


def described(description: str, *examples: str, more: str = "") -> dict:
    """add_parser keywords: a description, an ``examples:`` epilog (and ``more`` text), layout kept as written."""
    epilog = "examples:\n" + "\n".join(f"  {line}" for line in examples)
    if more:
        epilog += "\n\n" + more
    return {
        "description": textwrap.fill(description, width=HELP_WIDTH),
        "epilog": epilog,
        "formatter_class": argparse.RawDescriptionHelpFormatter,
    }


def add_start_time_option(parser: argparse.ArgumentParser, what: str) -> None:
    """--start-time ISO8601|now: anchor the MCAP log times of ``what`` at a wall-clock start."""
    parser.add_argument(
        "--start-time",
        default=None,
        metavar="ISO8601|now",
        help=f"anchor {what} MCAP log times at this wall-clock start (e.g. 2026-12-15T06:00:00Z; recorded in the "
        "run metadata; default: log times start at 0, reproducible)",
    )


def add_config_options(parser: argparse.ArgumentParser, default: str = "seed") -> None:
    """--config and --set; ``default`` says in the help what applies without --config."""
    parser.add_argument(
        "--config",
        default=None,
        help=f"built-in config ({', '.join(BUILTIN_CONFIGS)}) or a TOML file (default: {default})",
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override one config value, e.g. supervisor.score_on=0.7 (repeatable; "
        "keys: mrac-telemetry config --explain)",
    )


def config_from_args(args: argparse.Namespace, default: Config | None = None) -> Config:
    """The config named by --config (or ``default``) with every --set applied and validated."""
    cfg = load_config(args.config) if (args.config is not None or default is None) else default
    if args.overrides:
        cfg = cfg.with_overrides(dict(parse_override(text) for text in args.overrides))
    return cfg


#: The exit code of the last command run (for exit-time hooks that must end the process with it).
last_exit_code: int | None = None


def run_command(args: argparse.Namespace) -> int:
    """Run the parsed command: the project's errors become one line on stderr and exit 2."""
    global last_exit_code
    last_exit_code = _run(args)
    return last_exit_code


def _run(args: argparse.Namespace) -> int:
    try:
        return args.func(args)
    except RunInterrupted as exc:  # the files are closed; say so on one line, exit 128 + signal
        print(f"mrac-telemetry: {exc}", file=sys.stderr)
        return exc.exit_code
    except MracTelemetryError as exc:
        print(f"mrac-telemetry: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        return EXIT_OK
    except KeyboardInterrupt:
        print("mrac-telemetry: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED

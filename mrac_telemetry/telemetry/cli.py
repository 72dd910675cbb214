"""Telemetry subcommands: ``view`` a run in Rerun, ``convert`` MCAP to RRD, list its ``events``."""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from ..cli_support import EXIT_FAIL, EXIT_OK, EXIT_USAGE
from ..errors import LogFormatError
from ..sinks.read import MCAP_NAME, RRD_NAME, read_log
from .events import describe


def convert(mcap_path: Path, rrd_path: Path, *, err=None, allow_damaged: bool = True) -> Path:
    """Write the Rerun recording of an MCAP log.

    A damaged log is refused (LogFormatError) unless ``allow_damaged``; then what is intact
    is converted and the recording carries the source's damage (it verifies INCOMPLETE).
    """
    from ..sinks.mcap_reader import read_mcap
    from ..sinks.rerun_convert import write_rrd

    if Path(mcap_path).suffix != ".mcap":
        raise LogFormatError("convert reads an .mcap file", path=str(mcap_path))
    if Path(rrd_path).suffix != ".rrd":
        raise LogFormatError("convert writes an .rrd file", path=str(rrd_path))
    run = read_mcap(mcap_path)
    if run.damage is not None:
        if not allow_damaged:
            raise LogFormatError(
                f"the log is damaged, refusing to convert (--allow-damaged converts what is intact and "
                f"records the damage in the .rrd): {run.damage.statement}",
                path=str(mcap_path),
            )
        warning = f"mrac-telemetry: warning: {mcap_path}: {run.damage.statement} (recorded in {rrd_path})"
        print(warning, file=err or sys.stderr)
    return write_rrd(run, rrd_path)


def recording_for(run: Path, workdir: Path) -> Path:
    """The .rrd to show for RUN: itself, the folder's run.rrd, or an MCAP converted into ``workdir``."""
    run = Path(run)
    if run.is_dir():
        if (run / RRD_NAME).is_file():
            return run / RRD_NAME
        if (run / MCAP_NAME).is_file():
            run = run / MCAP_NAME
        else:
            raise LogFormatError(f"the folder holds neither {RRD_NAME} nor {MCAP_NAME}", path=str(run))
    if not run.is_file():
        raise LogFormatError("no such file or folder", path=str(run))
    if run.suffix == ".rrd":
        return run
    if run.suffix == ".mcap":
        return convert(run, workdir / (run.stem + ".rrd"))
    raise LogFormatError("expected an .rrd or .mcap file, or a run folder", path=str(run))


def cmd_view(args: argparse.Namespace) -> int:
    from .viewer import open_viewer, screenshot

    with tempfile.TemporaryDirectory(prefix="mrac-telemetry-view-") as tmp:
        rrd = recording_for(Path(args.run), Path(tmp))
        if args.screenshot is None:
            return open_viewer(rrd)
        check = screenshot(rrd, Path(args.screenshot))
    print(f"saved {check.screenshot} ({len(check.views)} views)")
    for report in check.reports:
        print(f"view {report.view!r}: {report.severity}: {report.summary}")
    return EXIT_OK if check.ok else EXIT_FAIL


def cmd_convert(args: argparse.Namespace) -> int:
    out = convert(Path(args.mcap), Path(args.rrd), allow_damaged=args.allow_damaged)
    print(f"wrote {out}")
    return EXIT_OK


def cmd_events(args: argparse.Namespace) -> int:
    run = read_log(Path(args.run))
    for ev, (pre, post, partial) in zip(run.events, run.windows or [(None, None, False)] * len(run.events)):
        note = " [window partial]" if partial else ""
        print(f"step {int(ev['step']):>8}  t={float(ev['t']):9.2f} s  {describe(ev, run.config)}{note}")
    if run.damage is not None:  # the intact events are listed; the listing is not the whole run
        print(f"mrac-telemetry: {args.run}: damaged log: {run.damage.statement}", file=sys.stderr)
        return EXIT_USAGE
    return EXIT_OK


def register(sub) -> None:
    """Add the telemetry subcommands to the CLI."""
    view = sub.add_parser("view", help="open a recorded run in the Rerun viewer")
    view.add_argument("run", help="a run folder (run.rrd or run.mcap), an .rrd, or an .mcap (converted first)")
    view.add_argument("--screenshot", default=None, metavar="PNG", help="render headless into PNG instead, and check every view for errors")
    view.set_defaults(func=cmd_view)

    conv = sub.add_parser("convert", help="turn an MCAP log into the Rerun recording")
    conv.add_argument("mcap", help="input .mcap")
    conv.add_argument("rrd", help="output .rrd")
    conv.add_argument(
        "--allow-damaged", action="store_true",
        help="convert a damaged log's intact part; the .rrd records the damage (it verifies INCOMPLETE)",
    )
    conv.set_defaults(func=cmd_convert)

    events = sub.add_parser("events", help="list a recorded run's events with their reasons")
    events.add_argument("run", help="a run folder, an .mcap or an .rrd")
    events.set_defaults(func=cmd_events)

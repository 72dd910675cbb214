"""Telemetry subcommands: ``view`` a run in Rerun, ``convert`` MCAP to RRD, list its ``events``."""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

import attrs
import numpy as np

from ..cli_support import EXIT_FAIL, EXIT_OK, EXIT_USAGE, described
from ..config import Config
from ..errors import LogFormatError
from ..output_paths import atomic_output, check_output_file
from ..record_layout import EV_TELEMETRY_GAP
from ..sinks.read import MCAP_NAME, RRD_NAME, log_suffix, read_log, resolve_log_path
from .decoded_log import Damage
from .events import describe


def convert(mcap_path: Path, rrd_path: Path, *, err=None, allow_damaged: bool = True) -> Path:
    """Write the Rerun recording of an MCAP log.

    An intact log is read chunk by chunk (:func:`~..sinks.rerun_convert.write_rrd_streamed`). A damaged
    log is refused (LogFormatError) unless ``allow_damaged``; then what is intact is converted (read
    whole) and the recording carries the source's damage (it verifies INCOMPLETE).
    """
    from ..sinks.mcap_reader import read_mcap
    from ..sinks.rerun_convert import write_rrd

    if Path(rrd_path).suffix != ".rrd":
        raise LogFormatError("convert writes an .rrd file", path=str(rrd_path))
    mcap_path = resolve_log_path(mcap_path, prefer=(MCAP_NAME,))
    if mcap_path.suffix != ".mcap":
        raise LogFormatError("convert reads an .mcap file", path=str(mcap_path))
    from ..sinks.rerun_convert import intact_mcap, write_rrd_streamed

    intact = intact_mcap(mcap_path)
    if intact is not None:  # an intact log, chunk by chunk: memory flat in its length
        with atomic_output(rrd_path) as partial:
            write_rrd_streamed(intact, partial)
        return Path(rrd_path)
    run = read_mcap(mcap_path)  # damaged: read whole, its reader says what was lost
    if run.damage is not None:
        if not allow_damaged:
            raise LogFormatError(
                f"the log is damaged, refusing to convert (--allow-damaged converts what is intact and "
                f"records the damage in the .rrd): {run.damage.statement}",
                path=str(mcap_path),
            )
        warning = f"mrac-telemetry: warning: {mcap_path}: {run.damage.statement} (recorded in {rrd_path})"
        print(warning, file=err or sys.stderr)
    with atomic_output(rrd_path) as partial:  # an existing .rrd stays whole until the new one is
        write_rrd(run, partial)
    return Path(rrd_path)


def recording_for(run: Path, workdir: Path, *, err=None) -> Path:
    """The .rrd to show for RUN: itself, the folder's run.rrd, or an MCAP converted into ``workdir``.

    An .rrd with messages the viewer could crash on (:mod:`..sinks.rrd_screen`) is shown without
    them, from a copy in ``workdir``; what was left out is printed as a warning.
    """
    run = resolve_log_path(run, prefer=(RRD_NAME, MCAP_NAME))  # the viewer's own file first
    if run.suffix == ".rrd":
        return _screened_for_viewer(run, workdir, err or sys.stderr)
    if run.suffix == ".mcap":
        return convert(run, workdir / (run.stem + ".rrd"))
    raise LogFormatError("expected an .rrd or .mcap file, or a run folder", path=str(run))


def _screened_for_viewer(rrd: Path, workdir: Path, err) -> Path:
    from ..sinks.rrd_screen import screen_file, write_kept

    screened = screen_file(rrd)
    if not screened.screen.rejected:
        return rrd
    for statement in screened.screen.rejected:
        print(f"mrac-telemetry: warning: {rrd}: {statement}", file=err)
    return write_kept(screened.buf, screened.screen, workdir / rrd.name)


def cmd_view(args: argparse.Namespace) -> int:
    from .viewer import open_viewer, screenshot

    if args.screenshot is not None:
        check_output_file(args.screenshot, inputs=[args.run], label="--screenshot")
    with tempfile.TemporaryDirectory(prefix="mrac-telemetry-view-") as tmp:
        rrd = recording_for(Path(args.run), Path(tmp))
        if args.screenshot is None:
            return open_viewer(rrd, verbose=args.verbose)
        check = screenshot(rrd, Path(args.screenshot), verbose=args.verbose)
    print(f"saved {check.screenshot} ({len(check.views)} views)")
    for report in check.reports:
        print(f"view {report.view!r}: {report.severity}: {report.summary}")
    return EXIT_OK if check.ok else EXIT_FAIL


def cmd_convert(args: argparse.Namespace) -> int:
    check_output_file(args.rrd, inputs=[args.mcap], label="output")
    out = convert(Path(args.mcap), Path(args.rrd), allow_damaged=args.allow_damaged)
    print(f"wrote {out}")
    return EXIT_OK


@attrs.frozen(eq=False)
class EventListing:
    """What ``events`` shows of a log: its events, each window's partial flag (None for an event of a kind
    the log keeps no windows for), the samples held, the damage."""

    source: str
    config: Config
    events: np.ndarray
    window_partial: list[bool | None]
    steps: int
    damage: Damage | None


def event_listing(path) -> EventListing:
    """The events of the log at ``path``; an .mcap is read chunk by chunk (the samples are decoded for the
    reader's integrity checks, then dropped: memory flat in the log's length). A damaged .mcap, and
    an .rrd, are read whole (the whole reader says what was lost)."""
    path = resolve_log_path(path)
    if log_suffix(path) == ".mcap":
        from ..sinks.mcap_blocks import open_mcap_blocks

        source = open_mcap_blocks(path, window_flags=True)
        try:
            blocks = source.blocks()
            try:
                for _ in blocks:
                    pass
            finally:
                blocks.close()  # the reader's decode workers stop before its file is closed
            if not source.damaged:
                events = source.events
                return EventListing(str(path), source.config, events, source.window_partial, source.samples_read, None)
        finally:
            source.close()
    run = read_log(path)
    partial = [None if w is None else bool(w[2]) for w in run.windows] if run.windows else [False] * len(run.events)
    return EventListing(run.source, run.config, run.events, partial, len(run.samples), run.damage)


def event_rows(run) -> list[dict]:
    """One plain dict per event of a listing (``events --json``)."""
    from .events import typed_event

    rows = []
    for i, (ev, partial) in enumerate(zip(run.events, run.window_partial)):
        typed = typed_event(i, ev, run.config)
        rows.append(
            {
                "step": typed.step,
                "t": float(ev["t"]),
                "kind": typed.kind_name,
                "strategy": typed.strategy_name,
                "reasons": list(typed.reason_names),
                "score": float(ev["score"]),
                "contributions": typed.contributions,
                "crossed": list(typed.crossed),
                "theta_before": typed.theta_before.tolist(),
                "theta_after": typed.theta_after.tolist(),
                "persistence_s": typed.persistence_s,
                "dwell_s": None if math.isinf(typed.dwell_s) else typed.dwell_s,
                "description": typed.description,
                "window_partial": partial,  # None: the log keeps no window for this kind of event
            }
        )
    return rows


def cmd_events(args: argparse.Namespace) -> int:
    run = event_listing(Path(args.run))
    decisions = int((run.events["kind"] != EV_TELEMETRY_GAP).sum())
    if args.json:
        print(
            json.dumps(
                {
                    "source": run.source,
                    "config_name": run.config.name,
                    "config_hash": run.config.hash,
                    "decisions": decisions,
                    "events": event_rows(run),
                    "damage": None if run.damage is None else run.damage.statement,
                },
                indent=2,
            )
        )
        return EXIT_OK if run.damage is None else EXIT_USAGE  # as the listing: a damaged log's is not whole
    for ev, partial in zip(run.events, run.window_partial):
        note = " [window partial]" if partial else ""
        print(f"step {int(ev['step']):>8}  t={float(ev['t']):9.2f} s  {describe(ev, run.config)}{note}")
    if not decisions:
        steps = run.steps
        print(
            f"no decisions: the supervisor neither reset, froze nor changed mode in {steps} recorded steps "
            f"({steps * run.config.dt:.2f} s) under config {run.config.name} ({run.config.hash[:12]})"
        )
    if run.damage is not None:  # the intact events are listed; the listing is not the whole run
        print(f"mrac-telemetry: {args.run}: damaged log: {run.damage.statement}", file=sys.stderr)
        return EXIT_USAGE
    return EXIT_OK


def register(sub) -> None:
    """Add the telemetry subcommands to the CLI."""
    view = sub.add_parser(
        "view",
        help="open a recorded run in the Rerun viewer",
        **described(
            "Open a recorded run in the Rerun viewer with its layout (an MCAP is converted first), or render it "
            "headless into a PNG.",
            "mrac-telemetry view sample_logs/saturation",
            "mrac-telemetry view runs/bias/run.mcap --screenshot bias.png",
        ),
    )
    view.add_argument("run", help="a run folder (run.rrd or run.mcap), an .rrd, or an .mcap (converted first)")
    view.add_argument(
        "--screenshot",
        default=None,
        metavar="PNG",
        help="render headless into PNG instead (no display needed; needs Vulkan, e.g. Mesa's "
        "mesa-vulkan-drivers libvulkan1), and check every view for errors",
    )
    view.add_argument("-v", "--verbose", action="store_true", help="let the Rerun viewer's own log lines through")
    view.set_defaults(func=cmd_view)

    conv = sub.add_parser(
        "convert",
        help="turn an MCAP log into the Rerun recording",
        **described(
            "Write the Rerun recording (.rrd, layout embedded) of an MCAP log; a damaged log converts what is intact.",
            "mrac-telemetry convert runs/bias/run.mcap bias.rrd",
            "mrac-telemetry convert runs/bias bias.rrd        # a run folder: its run.mcap",
        ),
    )
    conv.add_argument("mcap", help="input .mcap")
    conv.add_argument("rrd", help="output .rrd")
    conv.add_argument(
        "--allow-damaged",
        action="store_true",
        help="convert a damaged log's intact part; the .rrd records the damage (it verifies INCOMPLETE)",
    )
    conv.set_defaults(func=cmd_convert)

    events = sub.add_parser(
        "events",
        help="list a recorded run's events with their reasons",
        **described(
            "List every event of a recorded run (resets, freezes, mode changes, fallbacks, gaps) with its step, "
            "time and reason line.",
            "mrac-telemetry events sample_logs/bias",
            "mrac-telemetry events runs/bias/run.mcap --json",
        ),
    )
    events.add_argument("run", help="a run folder, an .mcap or an .rrd")
    events.add_argument("--json", action="store_true", help="print the events as one JSON object")
    events.set_defaults(func=cmd_events)

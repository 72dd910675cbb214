"""Record a run: the control loop with the threaded writer feeding MCAP and Rerun sinks."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ..config import Config
from ..errors import RunInterrupted, TelemetryError
from ..loop import ControlLoop, RunResult
from ..output_paths import clear_partials, commit_run
from ..scenarios import Scenario
from ..sinks.read import MCAP_NAME, RRD_NAME, partial_path
from .sink import RunInfo, Sink, source_date_epoch
from .stop import StopSignals, signal_name
from .writer import TelemetryWriter


def _file_sinks(out_dir: Path, rrd: bool, mcap: bool, *, live: bool = False) -> tuple[list[str], list[Sink]]:
    """The run's file names and their sinks, each writing its ``.partial`` file (``live``: a rig's, whose
    Rerun sink sends events with its sample blocks)."""
    names: list[str] = []
    sinks: list[Sink] = []
    if mcap:
        from ..sinks.mcap_sink import McapSink

        names.append(MCAP_NAME)
        sinks.append(McapSink(partial_path(out_dir / MCAP_NAME)))
    if rrd:
        from ..sinks.rerun_sink import RerunSink  # imports the Rerun SDK only when needed

        names.append(RRD_NAME)
        sinks.append(RerunSink(partial_path(out_dir / RRD_NAME), defer_events=live))
    return names, sinks


def _run_info(cfg: Config, scenario: Scenario, start_time: tuple[int, str] | None) -> RunInfo:
    """The run's description; ``start_time`` (ns, ISO text) anchors its log times and is its recorded start."""
    if start_time is None:
        return RunInfo(cfg, scenario.to_metadata(), scenario.steps, simulated=True)
    origin_ns, started_at = start_time
    return RunInfo(
        cfg, scenario.to_metadata(), scenario.steps, simulated=True, started_at=started_at, log_time_origin_ns=origin_ns
    )


def record_run(
    cfg: Config,
    scenario: Scenario,
    out_dir: Path,
    rrd: bool = True,
    mcap: bool = True,
    *,
    keep_samples: bool = True,
    sinks: Sequence[Sink] = (),
    start_time: tuple[int, str] | None = None,
) -> RunResult:
    """Simulate ``scenario`` under ``cfg``, writing ``out_dir/run.mcap`` and ``out_dir/run.rrd``.

    The files are written as ``run.mcap.partial`` / ``run.rrd.partial`` and renamed once
    closed; an earlier run's files in ``out_dir`` are replaced then (both: without the
    .rrd, an old run.rrd is removed). The caller checks the folder first
    (:func:`mrac_telemetry.output_paths.check_run_folder`). With ``telemetry.overflow =
    block`` (the default) the loop waits for the sinks and nothing is lost; with ``drop``
    it never waits (see :mod:`.writer`). SIGINT or SIGTERM stop the loop at its next block:
    the files are closed with a summary saying so, renamed, and :class:`RunInterrupted` is
    raised. A sink that fails leaves its ``.partial`` file (readable, its loss stated) and
    raises TelemetryError after the loop has finished. With ``keep_samples`` the result
    holds every kept sample; without it memory stays bounded and ``result.samples`` holds
    only the most recent ones. ``sinks`` adds further sinks. ``start_time`` (ns since the
    epoch, ISO text; :func:`.sink.parse_start_time`) anchors the MCAP log times at that
    wall-clock start and is recorded as the run's ``started_at`` and ``log_time_origin_ns``;
    without it log times start at 0.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    clear_partials(out_dir)
    names, all_sinks = _file_sinks(out_dir, rrd, mcap)
    all_sinks.extend(sinks)
    loop = ControlLoop(cfg)
    writer = TelemetryWriter(cfg, all_sinks, keep=scenario.steps if keep_samples else 0)
    info = _run_info(cfg, scenario, start_time)
    with StopSignals() as stop:
        writer.open(info)
        try:
            stats = loop.run(scenario, writer, stop=stop)
        except BaseException:
            writer.abort()
            raise
        interrupted = None
        if stats.stopped_by is not None:
            interrupted = {
                "signal": signal_name(stats.stopped_by),
                "at_step": stats.steps,
                "steps_planned": scenario.steps,
            }
        try:
            samples, events = writer.finish(
                stats.samples_written,
                stats.samples_dropped,
                loop.ring_control,
                int(loop.state["mode"][0]),
                None if source_date_epoch() is not None else stats.wall_seconds,
                interrupted=interrupted,
            )
        except TelemetryError as exc:  # e.g. the disk filled: the loop ran to its end, the files keep a prefix
            left = ", ".join(partial_path(name).name for name in names) or "no file"
            raise TelemetryError(
                f"{exc}; the run went on to step {stats.steps} and its files were left unfinished in {out_dir}: "
                f"{left} (readable up to where writing stopped, the loss stated)"
            ) from exc
    commit_run(out_dir, names)
    if interrupted is not None:
        written = " and ".join(names) or "no file"
        raise RunInterrupted(
            f"interrupted by {interrupted['signal']} at step {stats.steps} of {scenario.steps}: "
            f"{written} in {out_dir} closed with the {stats.steps} steps run, the rest never simulated",
            signal_number=stats.stopped_by,
        )
    return RunResult(cfg, scenario, samples, events, stats)

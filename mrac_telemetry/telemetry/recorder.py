"""Record a run: the control loop with the threaded writer feeding MCAP and Rerun sinks."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from ..config import Config
from ..loop import ControlLoop, RunResult
from ..scenarios import Scenario
from ..sinks.read import MCAP_NAME, RRD_NAME
from .sink import RunInfo, Sink
from .writer import TelemetryWriter


def record_run(
    cfg: Config,
    scenario: Scenario,
    out_dir: Path,
    rrd: bool = True,
    mcap: bool = True,
    *,
    keep_samples: bool = True,
    sinks: Sequence[Sink] = (),
) -> RunResult:
    """Simulate ``scenario`` under ``cfg``, writing ``out_dir/run.mcap`` and ``out_dir/run.rrd``.

    The loop never waits for the sinks (see :mod:`.writer`). With ``keep_samples`` the
    result holds every kept sample; without it memory stays bounded and
    ``result.samples`` holds only the most recent ones. ``sinks`` adds further sinks.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    all_sinks: list[Sink] = []
    if mcap:
        from ..sinks.mcap_sink import McapSink

        all_sinks.append(McapSink(out_dir / MCAP_NAME))
    if rrd:
        from ..sinks.rerun_sink import RerunSink  # imports the Rerun SDK only when needed

        all_sinks.append(RerunSink(out_dir / RRD_NAME))
    all_sinks.extend(sinks)
    loop = ControlLoop(cfg)
    writer = TelemetryWriter(cfg, all_sinks, keep=scenario.steps if keep_samples else 0)
    writer.open(RunInfo(cfg, scenario.to_metadata(), scenario.steps, simulated=True))
    try:
        stats = loop.run(scenario, writer)
    except BaseException:
        writer.abort()
        raise
    samples, events = writer.finish(
        stats.samples_written, stats.samples_dropped, loop.ring_control, int(loop.state["mode"][0]), stats.wall_seconds
    )
    return RunResult(cfg, scenario, samples, events, stats)

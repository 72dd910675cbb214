"""Drive the compiled kernel over a log: open-loop replay (free-running or forced) and
closed-loop resimulation. No math here: every step is ``kernel.controller_step``."""

from __future__ import annotations

import attrs
import numpy as np

from mrac_telemetry.config import Config
from mrac_telemetry.kernel.buffers import aligned_zeros, place
from mrac_telemetry.kernel.forced import Forcing, forced_replay_block
from mrac_telemetry.kernel.layout import PARAM_DTYPE, build_params, initial_state
from mrac_telemetry.kernel.loops import replay_block
from mrac_telemetry.kernel.sweep import DECISION_FIELDS as SUPERVISOR_DECISION_FIELDS
from mrac_telemetry.kernel.sweep import SCORE_FIELDS as SUPERVISOR_SCORE_FIELDS
from mrac_telemetry.record_layout import EVENT_DTYPE
from mrac_telemetry.rings import EVENT_CONTROL_WORDS, RING_HEAD, RING_TAIL, drain

# parameter fields that change only what the monitors report and what the supervisor
# decides, never the estimate between decisions: a config that differs from the log's only
# in these still follows the recorded estimate until its first different decision
DECISION_FIELDS = frozenset(SUPERVISOR_DECISION_FIELDS)
# the score fields plus the monitors' own forgetting factors and the saturation tolerance
MONITOR_FIELDS = frozenset(SUPERVISOR_SCORE_FIELDS) | {"beta_e", "beta_r", "beta_s", "beta_g", "saturation_tolerance"}


@attrs.frozen(eq=False)
class ReplayOutput:
    """Samples and events of one kernel pass over a log."""

    samples: np.ndarray
    events: np.ndarray
    steps: int  # samples replayed (the log's contiguous prefix)
    forced_until: int | None = None  # forced replay: first step no longer forced (None: forced throughout)
    forced: bool = False


def same_law(a: Config, b: Config) -> bool:
    """True when the two configs drive the estimate identically between decisions."""
    pa, pb = build_params(a)[0], build_params(b)[0]
    for name in PARAM_DTYPE.names:
        if name in DECISION_FIELDS or name in MONITOR_FIELDS:
            continue
        if np.asarray(pa[name]).tobytes() != np.asarray(pb[name]).tobytes():
            return False
    return True


EVENT_RING = 1024  # drained after every block (the kernel returns early when it fills)


def _drain(events, ectl, keep: list) -> None:
    if ectl[RING_HEAD] == ectl[RING_TAIL]:  # the usual case: nothing to move (an empty drain costs ~27 us)
        return
    drained = drain(events, ectl)
    if len(drained):
        keep.append(drained)


def _concat(parts: list) -> np.ndarray:
    return np.concatenate(parts) if parts else np.zeros(0, EVENT_DTYPE)


def _replay_buffers(log, cfg: Config):
    """Fresh controller state, an output sample array and an event ring for one replay."""
    n = log.contiguous
    prm = build_params(cfg)
    # placed as the live loop places its arrays (mrac_telemetry/kernel/buffers.py)
    prm, st, events, ectl = place(
        prm, initial_state(cfg, prm), np.zeros(EVENT_RING, EVENT_DTYPE), np.zeros(EVENT_CONTROL_WORDS, np.int64)
    )
    return n, prm, st, aligned_zeros(n, log.samples.dtype), events, ectl


def open_replay(log, cfg: Config) -> ReplayOutput:
    """Free-running open-loop replay: the recorded y, r, u_limit, age, overrun drive the controller."""
    n, prm, st, out, events, ectl = _replay_buffers(log, cfg)
    kept: list = []
    k = 0
    while k < n:
        k = replay_block(prm, st, log.samples, k, n, out, events, ectl)
        _drain(events, ectl, kept)
    return ReplayOutput(out, _concat(kept), n)


def forced_replay(log, cfg: Config, stop_on_divergence: bool = False) -> ReplayOutput:
    """Replay with the recorded estimate and freeze counter injected before each step.

    With ``stop_on_divergence`` forcing ends after the first step whose alarm or frozen
    flag differs from the recording; the freeze counter is injected only under the seed
    supervisor (the hybrid supervisor's frozen flag also covers its modes).
    """
    n, prm, st, out, events, ectl = _replay_buffers(log, cfg)
    forcing = Forcing(
        theta=np.ascontiguousarray(log.theta_entering[:n]),
        freeze=np.ascontiguousarray(log.freeze_entering[:n]),
        force_freeze=cfg.supervisor.mode == "seed",
        alarm=np.ascontiguousarray(log.samples["alarm"][:n]),
        frozen=np.ascontiguousarray(log.samples["frozen"][:n]),
        stop_on_divergence=stop_on_divergence,
        ctl=np.array([1, -1], np.int64),
    )
    kept: list = []
    k = 0
    while k < n:
        k = forced_replay_block(prm, st, log.samples, forcing, k, n, out, events, ectl)
        _drain(events, ectl, kept)
    until = None if forcing.ctl[0] == 1 else int(forcing.ctl[1]) + 1
    return ReplayOutput(out, _concat(kept), n, forced_until=until, forced=True)


def replay(log, cfg: Config) -> ReplayOutput:
    """The open-loop replay of ``log`` under ``cfg``: forced while the log lacks controller state.

    A log with its full controller state (MCAP, RRD, memory) replays free-running. A seed
    CSV replays forced while ``cfg`` drives the estimate like the log's config and the
    decisions agree; with a different law it runs free from the start.
    """
    if not log.forced:
        return open_replay(log, cfg)
    if same_law(cfg, log.config):
        return forced_replay(log, cfg, stop_on_divergence=True)
    result = open_replay(log, cfg)
    return attrs.evolve(result, forced_until=0, forced=True)

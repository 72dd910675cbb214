"""A rig log's telemetry gaps bridged from its input journal, for verify to replay through them.

A rig step's kernel inputs are y, r and elapsed (u_limit = inf, age = 0, the overrun flag
``elapsed > overrun_budget * dt``, the kernel's rule in the same float64 arithmetic). The
recording journals them for every sample its ring dropped (``/mrac/inputs``). Where the journal
holds every dropped step, :func:`bridge` lays the recorded samples and the journalled inputs out
as one sample array in step order: the replay runs the kernel through the gaps on the journalled
inputs (the same ``replay_block`` as everywhere) and verify compares the recorded samples after
them. Where it lacks a step, there is no bridge and verify stops at the gap (INCOMPLETE).
"""

from __future__ import annotations

import attrs
import numpy as np

from mrac_telemetry.kernel.layout import build_params


@attrs.frozen(eq=False)
class Bridge:
    """Samples of every step 0..steps-1: recorded rows as read, journalled rows holding the inputs only."""

    samples: np.ndarray
    recorded: np.ndarray  # bool per step: the sample is in the log (else re-derived from the journal)
    gaps: tuple[tuple[int, int], ...]

    def statement(self) -> str:
        spans = "; ".join(f"gap at step {first}, length {count}" for first, count in self.gaps)
        lost = int((~self.recorded).sum())
        return (
            f"{lost} samples were not recorded ({spans}); their inputs were journalled and the replay re-derived them"
        )


def journal_shortfall(log) -> str | None:
    """Why ``log``'s gaps cannot be bridged (a sentence), or None when the journal covers every one."""
    if not log.gaps:
        return "the log has no telemetry gap"
    if log.journal is None:
        return "the log holds no input journal of its dropped samples"
    missing = _missing_steps(log)
    if len(missing):
        lost = f" (the rig's input journal was full: {log.journal_lost} inputs lost)" if log.journal_lost else ""
        return (
            f"the input journal lacks {len(missing)} dropped steps, the first {int(missing[0])}{lost}: "
            "those samples cannot be re-derived"
        )
    dropped = _gap_steps(log)
    if not np.array_equal(log.journal["step"], dropped):  # the writer journals each dropped step once, in order
        return (
            f"the input journal's {len(log.journal)} entries are not the {len(dropped)} dropped steps once each in "
            "step order (a damaged or foreign journal): those samples are not re-derived"
        )
    return None


def _gap_steps(log) -> np.ndarray:
    spans = [np.arange(first, first + count, dtype=np.int64) for first, count in log.gaps]
    return np.concatenate(spans) if spans else np.zeros(0, np.int64)


def _missing_steps(log) -> np.ndarray:
    return np.setdiff1d(_gap_steps(log), log.journal["step"])


def bridge(log) -> Bridge | None:
    """The bridged samples of a rig log whose journal covers every gap, else None (see the module doc)."""
    if not log.is_rig or log.forced or journal_shortfall(log) is not None:
        return None
    steps = log.samples["step"]
    dropped = _gap_steps(log)
    total = int(max(steps.max() + 1 if len(steps) else 0, dropped.max() + 1))
    recorded = np.zeros(total, bool)
    recorded[steps] = True
    if recorded[dropped].any() or int(recorded.sum()) + len(dropped) != total or len(np.unique(steps)) != len(steps):
        return None  # gaps and samples do not tile the run: nothing to bridge honestly
    out = np.zeros(total, log.samples.dtype)
    out[steps] = log.samples
    entries = log.journal  # exactly the dropped steps in order (journal_shortfall)
    q = build_params(log.config)[0]
    at = entries["step"]
    out["step"][at] = at
    out["y"][at] = entries["y"]
    out["r"][at] = entries["r"]
    out["elapsed"][at] = entries["elapsed"]
    out["u_limit"][at] = np.inf
    out["age"][at] = 0.0
    out["overrun"][at] = entries["elapsed"] > q["overrun_budget"] * q["dt"]
    return Bridge(out, recorded, tuple((int(f), int(c)) for f, c in log.gaps))

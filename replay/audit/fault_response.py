"""What each fault kind asks of the controller, and whether a recorded run gave it.

Every ``intervene`` label is a fault the controller must answer; what counts as the answer
depends on the fault's kind (``docs/fleet-results.md`` states the rules with the seed's text):

* most kinds (bias, delay, saturation, a bias drift beyond a bias fault's size): a supervisor
  intervention (reset, freeze, fallback) inside the fault interval, or one already in force at
  its onset (section 7's RESET / HOLD / FALLBACK);
* ``sensor_dropout`` (NaN measurements): section 5.5's implementation-condition monitor must flag
  every dropped sample (``sensor_invalid``) and the law must not run on it (section 6.1's freeze,
  theta_dot = 0, the current controller retained) -- checked on the samples themselves. A dropout
  lasting ``supervisor.max_invalid_time`` or longer must in addition send the supervisor to
  FALLBACK (section 7: "Signals valid ...? no -> FALLBACK"; section 6.5: the assumptions required
  for adaptation are no longer credible). A shorter one needs no supervisor switch: section 7's
  persistence principle (one bad sample must not switch the controller) is what
  ``max_invalid_time`` configures for invalid data.

A fallback's recovery (section 7: "Recovery test passed and dwell time satisfied? -> HOLD") is
expected only once the fault it answers is over: a fault whose labels (of one kind, contiguous,
one of them ``intervene``) last to the end of the run -- the drift scenario's growing bias -- keeps
the recovery test failing, and no recovery is expected then.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence

import attrs
import numpy as np

#: fault kinds answered at the sample level (flag and skip), a fallback only when they persist
SAMPLE_LEVEL_KINDS = frozenset({"sensor_dropout"})


def label_rows(steps: np.ndarray, start: float, end: float, dt: float) -> np.ndarray:
    """The sample rows whose step lies in the label interval [start, end) (the audit's step rule)."""
    first, last = label_steps(start, end, dt)
    return np.flatnonzero((steps >= first) & (steps <= last))


@attrs.frozen
class DropoutResponse:
    """The sample-level response to one dropout interval, read from the recorded samples."""

    dropped: int  # samples of the interval the plant simulation dropped (the samples' ``dropout``)
    flagged: int  # of them, flagged ``sensor_invalid`` by the implementation-condition monitor
    adapted: int  # of them, with a nonzero theta_dot (the law ran on an invalid sample)
    first_flag_t: float | None  # time of the first flagged dropped sample
    fallback_required: bool  # the dropout lasts at least max_invalid_time (its sample count)

    @property
    def samples_handled(self) -> bool:
        """Every dropped sample flagged and not used by the law (and there was one to check)."""
        return self.dropped > 0 and self.flagged == self.dropped and self.adapted == 0


def label_steps(start: float, end: float, dt: float) -> tuple[int, int]:
    """[first, last]: the steps of the label interval [start, end) (the audit's step rule)."""
    return int(math.ceil(start / dt - 1e-9)), int(math.ceil(end / dt - 1e-9)) - 1


class DropoutTally:
    """The sample-level response to one dropout interval, counted block by block (samples in step order)."""

    def __init__(self, start: float, end: float, dt: float):
        self.first, self.last = label_steps(start, end, dt)
        self.dropped = self.flagged = self.adapted = 0
        self.first_flag_t: float | None = None

    def feed(self, samples: np.ndarray) -> None:
        steps = np.asarray(samples["step"])
        part = samples[(steps >= self.first) & (steps <= self.last)]
        dropped = part[part["dropout"] != 0]
        flagged = dropped["sensor_invalid"] != 0
        theta_dot = np.asarray(dropped["theta_dot"]).reshape(len(dropped), -1)
        self.dropped += len(dropped)
        self.flagged += int(flagged.sum())
        self.adapted += int((~np.all(theta_dot == 0.0, axis=1)).sum())
        if self.first_flag_t is None and flagged.any():
            self.first_flag_t = float(dropped["t"][flagged][0])

    def response(self, n_invalid: int) -> DropoutResponse:
        return DropoutResponse(
            dropped=self.dropped,
            flagged=self.flagged,
            adapted=self.adapted,
            first_flag_t=self.first_flag_t,
            fallback_required=self.dropped >= n_invalid,
        )


def dropout_response(samples: np.ndarray, start: float, end: float, dt: float, n_invalid: int) -> DropoutResponse:
    """The response to the dropout [start, end) in ``samples`` (a run's structured sample array).

    ``n_invalid``: the supervisor's invalid-run length that forces FALLBACK (the kernel's
    ``max(1, ceil(max_invalid_time / dt))``)."""
    tally = DropoutTally(start, end, dt)
    tally.feed(samples)
    return tally.response(n_invalid)


def intervals_between(
    decisions: Sequence[tuple[float, str]], opens: Collection[str], closes: Collection[str]
) -> list[tuple[float, float]]:
    """[t0, t1) from a decision of a kind in ``opens`` to the next of a kind in ``closes`` (open: to inf)."""
    out, since = [], None
    for t, kind in sorted(decisions):
        if kind in opens and since is None:
            since = t
        elif kind in closes and since is not None:
            out.append((since, t))
            since = None
    if since is not None:
        out.append((since, math.inf))
    return out


def fallback_intervals(decisions: Sequence[tuple[float, str]]) -> list[tuple[float, float]]:
    """[t0, t1) in which FALLBACK is in force: from a ``fallback`` to the next ``recover``."""
    return intervals_between(decisions, ("fallback",), ("recover",))


def dropout_outcome(
    start: float, end: float, response: DropoutResponse, decisions: Sequence[tuple[float, str]]
) -> tuple[bool, str | None, float | None]:
    """(answered, by what, when) for a dropout: the samples handled (``"samples"``, at the first
    flagged sample), and when the dropout lasts max_invalid_time or longer a fallback inside it
    (``"intervention"``, at the fallback) or FALLBACK in force at its onset (``"in force"``)."""
    if not response.samples_handled:
        return False, None, None
    if not response.fallback_required:
        return True, "samples", response.first_flag_t
    inside = sorted(t for t, kind in decisions if kind == "fallback" and start <= t < end)
    if inside:
        return True, "intervention", inside[0]
    if any(a <= start < b for a, b in fallback_intervals(decisions)):
        return True, "in force", None
    return False, None, None


def fault_end(t: float, labels: Sequence) -> float:
    """When the fault a decision at ``t`` answers is over: the end of the chain of contiguous labels
    of one kind covering ``t`` that holds an ``intervene`` label (a condition only ever tolerated,
    weak excitation say, is one the loop must work under and does not excuse a failed recovery);
    ``t`` itself when no such fault covers it."""
    end = t
    by_kind: dict[str, list] = {}
    for label in sorted(labels, key=lambda x: x.start):
        if label.expect in ("intervene", "tolerate"):
            by_kind.setdefault(label.kind, []).append(label)
    for chain_labels in by_kind.values():
        chains: list[list] = []
        for label in chain_labels:
            if chains and label.start <= chains[-1][-1].end:
                chains[-1].append(label)
            else:
                chains.append([label])
        for chain in chains:
            a, b = chain[0].start, max(x.end for x in chain)
            if a <= t < b and any(x.expect == "intervene" for x in chain):
                end = max(end, b)
    return end

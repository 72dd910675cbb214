"""Decision margins: the smallest change of a threshold that removes a decision, found with the kernel.

For a recorded decision at step s of kind K, a candidate value v of one key (``score_on``,
``persistence_time``, ``dwell_time``) *removes* it when the open-loop replay under v has no
event of kind K within W of s (W = the recorded dwell time T_d, at least 1 s: the match window
of :func:`replay.decisions.diff` for the recorded config), counting only events nearer to s
than to the neighbouring recorded decisions of kind K: a decision that only shifts is not
removed, and a neighbour does not stand in for a removed one. For a missed
fault (an ``intervene`` interval without an intervention) a value *catches* it when the replay
has an intervention (reset, freeze, fallback) inside the interval.

Each evaluation is one kernel replay (:mod:`replay.audit._jobs`, the kernel's own step over the
recorded inputs), stopped as soon as its outcome is known (the decision's kind seen in the
window, or the window's end). It starts

* from step 0 (``basis = "global"``: exactly ``replay shadow`` with the changed key) when the
  window ends before ``global_horizon`` samples, else
* from the recorded run's controller state at a later step (``basis = "local"``: the change
  takes effect from there on): after the last *sync decision* before the window (a reset, a
  return to NORMAL or a recovery; the window: W around a decision, a fault's interval), where
  every supervisor counter restarts, or, later still, after the last step before the window at
  which the recorded persistence counter was 0 (for a raised value: a higher score_on can only
  count less, a longer persistence or dwell time leaves the counter alone, and a raised
  threshold adds no earlier decision; a lowered one replays from the sync decision). Either way
  a local result equals the full shadow whenever the changed value leaves every earlier event
  as recorded: the controller state and the supervisor's counters then agree where the replay
  starts.

Search, per key and direction: the change doubles from an initial step until the outcome flips
(or the key's range ends: no finite change then, ``null``), bisection brackets it to
``precision`` (relative), and 90 % of the reported change is evaluated: when it also flips the
outcome (non-monotone), the search continues below it (a few times; a direction that still does
not settle is ``unresolved``, its margin ``null``). Upward and downward changes are both
searched (the downward one only up to the upward one's size, by bisection from its end), and
the smaller one is reported with its sign. Missed faults are searched downward only.

Speed: every evaluation of one round (one per open search) runs in one parallel batch; the
decision windows bound each replay, so an hour at 1 kHz costs a few seconds, not a shadow per
bisection step.
"""

from __future__ import annotations

import math
from collections.abc import Generator, Iterable, Sequence
from typing import Any

import attrs
import numpy as np

from mrac_telemetry.config import Config
from mrac_telemetry.errors import UnknownNameError
from mrac_telemetry.kernel.layout import COUNT_CAP, build_params, initial_state, sample_count
from mrac_telemetry.record_layout import (
    EV_FALLBACK,
    EV_MODE_CHANGE,
    EV_RECOVER,
    EVENT_KIND_NAMES,
    R_OVERFLOW,
    R_SCORE,
    RESET_KINDS,
)

from ._jobs import ANY_INTERVENTION, run_batch

MARGIN_KEYS = ("score_on", "persistence_time", "dwell_time")
GLOBAL_HORIZON = 1 << 14  # samples: windows ending before this are searched from step 0
PRECISION = 0.01  # relative width of the final bracket
MAX_EXPANSIONS = 24
MAX_ROUNDS_BELOW = 4  # non-monotone restarts below 90 %
UNRESOLVED = ()  # a direction whose flips never settled below 90 % (MAX_ROUNDS_BELOW restarts)
GUESS_FACTOR = 1.25  # the first bracket around a guessed change
GUESS_CONTRACTIONS = 6
KIND_CODES = {name: code for code, name in EVENT_KIND_NAMES.items()}
NEVER = -99  # a target kind no event has: the run just advances the state


# ----------------------------------------------------------------------------- parameters


def threshold_params(base: np.ndarray, cfg: Config, keys: Sequence[str], values: Sequence[float]) -> np.ndarray:
    """One parameter row per (key, value): ``base`` (the log config's kernel parameters) with
    that threshold key set to that value.

    The same fields and derivations as ``layout.build_params`` (pinned by a test against
    ``build_params(cfg.with_overrides(...))``), without rebuilding a whole config per evaluation.
    """
    prm = np.repeat(base, len(values))
    keys = np.asarray(keys)
    values = np.asarray(values, np.float64)
    unknown = set(keys.tolist()) - set(MARGIN_KEYS)
    if unknown:
        raise UnknownNameError(sorted(unknown)[0])
    m = keys == "score_on"
    prm["score_on"][m] = values[m]
    prm["release_level"][m] = cfg.supervisor.persistence_release * values[m]
    for key, count in (("persistence_time", "n_persist"), ("dwell_time", "n_dwell")):
        m = keys == key
        prm[key][m] = values[m]
        prm[count][m] = [sample_count(float(v), cfg.dt) for v in values[m]]
    return prm


def key_range(cfg: Config, key: str, horizon: float) -> tuple[float, float]:
    """The values the search may try: what the config rules allow, up to a finite cap.

    ``horizon``: seconds from which on a larger persistence or dwell time changes nothing in the
    replay (the replay's length plus the time since the last reset at its start): the persistence
    counter cannot reach it and the dwell timer cannot pass it, so the outcome there is final."""
    s = cfg.supervisor
    if key == "score_on":
        # above score_off (a config rule); upward far beyond any score the run produced
        return math.nextafter(s.score_off, math.inf), max(10.0 * s.score_on, 4.0)
    return 0.0, max(horizon, getattr(s, key)) + cfg.dt


def initial_step(cfg: Config, key: str) -> float:
    """The first change tried (then doubled): about the size of a typical margin, so that few
    doublings precede the bisection (the result does not depend on it, only the cost)."""
    v0 = getattr(cfg.supervisor, key)
    if key == "score_on":
        return 0.05 * v0
    return max(cfg.dt, 0.25 * v0)


# ----------------------------------------------------------------------------- targets


@attrs.frozen
class Target:
    """What one search looks for: a decision that must vanish, or a fault that must be caught."""

    ident: str  # "decision:<index>" or "fault:<index>"
    kind: int  # event kind code, or ANY_INTERVENTION
    step: int  # the decision's step (faults: the interval's first step)
    lo: int  # the steps where an event of the kind keeps the decision / catches the fault
    hi: int
    fault: bool
    # the decision fires on its own persistence evidence (a score-driven reset or fallback),
    # so a raised value's replay may start at the counter's last zero before the decision itself
    own_evidence: bool = False


@attrs.frozen
class Margin:
    """The result of one key's search for one target."""

    change: float | None  # signed change of the key (None: no finite change in range)
    status: str  # found | none | not_reproduced | not_replayable
    direction: str | None  # up | down
    bracket: tuple[float, float] | None  # (last change that did not, first that did)
    up: float | None
    down: float | None
    basis: str  # global | local
    replayed_from_step: int
    evaluations: int
    searched: tuple[float, float]  # the range of values allowed

    def to_dict(self) -> dict[str, Any]:
        return {
            "change": self.change,
            "status": self.status,
            "direction": self.direction,
            "bracket": None if self.bracket is None else list(self.bracket),
            "up": self.up,
            "down": self.down,
            "basis": self.basis,
            "replayed_from_step": self.replayed_from_step,
            "evaluations": self.evaluations,
            "searched_values": list(self.searched),
        }


# ----------------------------------------------------------------------------- the searcher


def _bisect(lo: float, hi: float, precision: float, known_fail: list[float]):
    """Generator: bracket the flip between lo (no flip) and hi (flip), then the 90 % check.

    Each change to try is yielded; the driver sends back whether it flips. Returns (a, b, ok)."""
    a, b = lo, hi
    for _ in range(MAX_ROUNDS_BELOW + 1):
        while abs(b - a) > precision * abs(b) and abs(b - a) > 1e-15:
            mid = 0.5 * (a + b)
            if (yield mid):
                b = mid
            else:
                a = mid
                known_fail.append(mid)
        check = 0.9 * b
        if not (yield check):
            known_fail.append(check)
            return a, b, True
        # non-monotone: 90 % flips too; continue below it
        b = check
        below = [d for d in known_fail if abs(d) < abs(check)]
        a = max(below, key=abs) if below else 0.0
    return a, b, False


def _direction_search(
    sign: float, v0: float, bound: float, step0: float, precision: float, cap: float | None, guess: float | None = None
) -> Generator[float, bool, tuple | None]:
    """One direction: expansion, bisection, 90 % check. Yields changes (signed).

    Without a guess the change doubles from step0; with one (the size the recorded signals
    suggest) the search first brackets the guess within a factor 1.25, then doubles."""
    room = abs(bound - v0)
    if cap is not None:
        room = min(room, cap)
    if room <= 0:
        return None
    known_fail: list[float] = [0.0]
    if cap is not None:
        # bounded by the other direction's result: bisect only if the end flips
        end = sign * room
        if not (yield end):
            return None
        a, b, ok = yield from _bisect(0.0, end, precision, known_fail)
        return (a, b) if ok else UNRESOLVED
    prev = 0.0
    if guess is not None and 0 < guess < room:
        if (yield sign * guess):  # contract until it no longer flips
            hi = guess
            for _ in range(GUESS_CONTRACTIONS):
                d = hi / GUESS_FACTOR
                if not (yield sign * d):
                    known_fail.append(sign * d)
                    prev = d
                    break
                hi = d
            a, b, ok = yield from _bisect(sign * prev, sign * hi, precision, known_fail)
            return (a, b) if ok else UNRESOLVED
        known_fail.append(sign * guess)
        prev = guess
        d = guess * GUESS_FACTOR
    else:
        d = step0
    for i in range(MAX_EXPANSIONS):
        d = min(d, room)
        if (yield sign * d):
            a, b, ok = yield from _bisect(sign * prev, sign * d, precision, known_fail)
            return (a, b) if ok else UNRESOLVED
        known_fail.append(sign * d)
        if d >= room:
            return None
        prev = d
        d *= GUESS_FACTOR if (guess is not None and i < 1) else 2.0
    return None


def _target_search(
    v0: float, lo: float, hi: float, step0: float, precision: float, fault: bool, guess: float | None = None
):
    """Both directions for a decision (the smaller flip wins), downward only for a fault."""
    results: dict[str, tuple | None] = {}
    if not fault:
        results["up"] = yield from _direction_search(1.0, v0, hi, step0, precision, None, guess)
        cap = abs(results["up"][1]) if results["up"] else None
        results["down"] = yield from _direction_search(-1.0, v0, lo, step0, precision, cap)
    else:
        results["up"] = None
        results["down"] = yield from _direction_search(-1.0, v0, lo, step0, precision, None, guess)
    return results


class MarginSearch:
    """Margins of many targets of one log, evaluated in parallel rounds with the kernel."""

    def __init__(self, log, n: int, global_horizon: int = GLOBAL_HORIZON, precision: float = PRECISION):
        """``log``: the audited log's head (:class:`replay.audit.passes.AuditLog`: config, events);
        ``n``: its contiguous prefix. The samples come later: :meth:`plan` says what the search
        needs from them, :meth:`supply` hands it over (from :class:`replay.audit.passes.Evidence`),
        and ``snapshots(steps)`` replays the controller states (:func:`replay.audit.passes.snapshot_states`)."""
        self.log = log
        self.cfg = log.config
        self.n = n
        self.dt = log.dt
        self.precision = precision
        self.global_horizon = global_horizon
        self.base = build_params(self.cfg)
        self.state0 = initial_state(self.cfg, self.base)
        ev = log.events
        sync = np.isin(ev["kind"], list(RESET_KINDS | {EV_MODE_CHANGE, EV_RECOVER}))
        sync |= (ev["kind"] == EV_FALLBACK) & ((ev["reason"] & R_SCORE) != 0)  # the fallback strategy's reset
        sync &= (ev["reason"] & R_OVERFLOW) == 0
        sync &= ev["step"] < self.n
        self.sync_steps = np.unique(ev["step"][sync]).astype(np.int64)
        # k -> the last step <= k whose recorded persistence counter is 0, for the k the targets ask
        # (own logs: the kernel's own counter; a CSV's is reconstructed, so its replays start at
        # sync decisions only)
        self.last_zero: dict[int, int] | None = {} if (not log.forced and self.n) else None
        self.snap_rows: dict[int, int] = {}
        self.pool = self.state0.copy()
        self.evaluations = 0
        self.inputs = None  # a replay.audit.passes.InputStore
        self.score_levels: dict[str, float | None] = {}
        self.sample_dtype = None
        self.snapshots = None

    # ------------------------------------------------------------------ what the search reads

    def plan(self, targets: Iterable[Target]) -> dict[str, Any]:
        """What the search reads from the samples for ``targets``: ``input_ranges`` (merged [a, b) of
        steps the replays run over: from each target's sync start to its window's end), ``zero_at``
        (the steps k of :attr:`last_zero`), ``score_windows`` (ident -> the closed step range of
        the recorded score :meth:`guess` reads) and ``score_rank`` (it reads the N_p-th largest there)."""
        spans, zero_at, windows = [], [], {}
        for t in targets:
            if t.step >= self.n:
                continue
            a, b = self.sync_start(t) + 1, min(self.n, t.hi + 1)
            if a < b:
                spans.append((a, b))
            anchor = t.step if t.own_evidence else t.lo
            if self.last_zero is not None and anchor >= 1:
                zero_at.append(min(anchor, self.n) - 1)
            windows[t.ident] = (max(0, t.lo), min(self.n, t.hi + 1) - 1)
        merged: list[list[int]] = []
        for a, b in sorted(spans):
            if merged and a <= merged[-1][1]:
                merged[-1][1] = max(merged[-1][1], b)
            else:
                merged.append([a, b])
        return {
            "input_ranges": [tuple(r) for r in merged],
            "zero_at": zero_at,
            "score_windows": windows,
            "score_rank": max(1, sample_count(self.cfg.supervisor.persistence_time, self.dt)),
        }

    def supply(self, evidence, snapshots, sample_dtype) -> None:
        """The samples' part the plan asked for (an :class:`replay.audit.passes.Evidence` after its pass),
        and ``snapshots(steps)``: the recorded config's controller states after those steps."""
        self.inputs = evidence.inputs
        if self.last_zero is not None:
            self.last_zero.update(evidence.last_zero)
        self.score_levels = {k: top.kth_largest for k, top in evidence.levels.items()}
        self.snapshots = snapshots
        self.sample_dtype = sample_dtype

    # ------------------------------------------------------------------ where a replay starts

    def starts(self, target: Target) -> tuple[int, int]:
        """(sync start, quiet start): the step after which a replay for this target starts (-1: from
        step 0 with the initial state). Sync: the last sync decision before the target's window (a
        decision's W-neighbourhood, a fault's interval), so that a decision's cause (the reset
        before a return to NORMAL) is replayed too. Quiet: the last step before the window, not
        before the sync start, at which the recorded persistence counter is 0 (for a decision that
        fires on its own persistence evidence: the last such step before the decision, where that
        evidence starts; a raised threshold cannot fire earlier than the recording did)."""
        sync = self.sync_start(target)
        if target.hi < self.global_horizon:
            return -1, -1
        quiet_anchor = target.step if target.own_evidence else target.lo
        if self.last_zero is None or quiet_anchor < 1:
            return sync, sync
        return sync, max(sync, int(self.last_zero[min(quiet_anchor, self.n) - 1]))

    def sync_start(self, target: Target) -> int:
        """The step after which the target's replays start at the earliest (-1: step 0)."""
        if target.hi < self.global_horizon:
            return -1
        i = int(np.searchsorted(self.sync_steps, target.lo, side="left")) - 1
        return int(self.sync_steps[i]) if i >= 0 else -1

    def start_for(self, target: Target, key: str, value: float) -> int:
        """A raised value replays from the quiet start: the candidate's persistence counter there
        is the recording's 0 (a higher score_on can only count less, a longer persistence or dwell
        time leaves the counter alone), and a raised threshold adds no decision before it. A
        lowered value may decide earlier, so it replays from the sync start, where every
        supervisor counter restarts."""
        sync, quiet = self.starts(target)
        if value < getattr(self.cfg.supervisor, key) or quiet in self.bad_quiet:
            return sync
        return quiet

    def take_snapshots(self, steps: Iterable[int]) -> None:
        """The recorded config's controller state after each of ``steps`` (one sequential replay)."""
        steps = sorted({int(k) for k in steps if k >= 0})
        states = self.snapshots(steps) if steps else np.zeros(0, self.state0.dtype)
        self.pool = np.concatenate([self.state0, states])
        self.snap_rows = {step: i + 1 for i, step in enumerate(steps)}
        sync = set(self.sync_steps.tolist())
        # a quiet step whose replayed counter is not 0 (a log the replay does not reproduce): not a start
        self.bad_quiet = {
            step for step in steps if step not in sync and int(states[self.snap_rows[step] - 1]["exceed"])
        }

    def horizon(self, target: Target, start: int) -> float:
        """Seconds beyond which a persistence or dwell time changes nothing in this target's replay."""
        if start >= 0 and start not in self.snap_rows:  # not replayed (beyond the replayable samples)
            return self.n * self.dt
        since = 0 if start < 0 else int(self.pool[self.snap_rows[start]]["since_reset"])
        since = since if since < COUNT_CAP else 0  # never reset: no dwell blocks the first reset
        return (min(self.n, target.hi + 1) - (start + 1) + since) * self.dt

    # ------------------------------------------------------------------ evaluation

    def evaluate(self, jobs: list[tuple[Target, str, float]]) -> np.ndarray:
        """Outcome flipped per (target, key, value): decision removed / fault caught."""
        if not jobs:
            return np.zeros(0, bool)
        prms = threshold_params(self.base, self.cfg, [j[1] for j in jobs], [j[2] for j in jobs])
        start = np.array([self.start_for(*j) for j in jobs], np.int64)
        states = self.pool[[0 if k < 0 else self.snap_rows[int(k)] for k in start]]
        lo = np.array([j[0].lo for j in jobs], np.int64)
        hi = np.array([j[0].hi for j in jobs], np.int64)
        kinds = np.array([j[0].kind for j in jobs], np.int32)
        found = self._replay(prms, states, start + 1, np.minimum(self.n, hi + 1), kinds, lo, hi)
        self.evaluations += len(jobs)
        targets = [j[0] for j in jobs]
        return np.array([(f >= 0) if t.fault else (f < 0) for t, f in zip(targets, found)], bool)

    def _replay(self, prms, states, k0, k1, kinds, lo, hi) -> np.ndarray:
        """The jobs' replays over the stored inputs, segment by segment (each job's state carried
        from one segment to the next; a job that found its event stops): the found step per job."""
        found = np.full(len(prms), -1, np.int64)
        if not len(prms):
            return found
        for first, inputs in self.inputs.segments(int(k0.min()), int(k1.max())):
            end = first + len(inputs[0])
            idx = np.flatnonzero((found < 0) & (k0 < end) & (k1 > first))
            if not len(idx):
                continue
            sub = states[idx]
            found[idx] = run_batch(
                prms[idx],
                sub,
                inputs,
                np.maximum(k0[idx], first) - first,
                np.minimum(k1[idx], end) - first,
                kinds[idx],
                lo[idx],
                hi[idx],
                self.sample_dtype,
            )
            states[idx] = sub
        return found

    # ------------------------------------------------------------------ driving

    def run(self, targets: Iterable[Target], keys: Iterable[str] = MARGIN_KEYS) -> dict[str, dict[str, Margin]]:
        """Margins of every target for every key: {target.ident: {key: Margin}}."""
        targets = list(targets)
        keys = list(keys)
        out: dict[str, dict[str, Margin]] = {t.ident: {} for t in targets}
        replayable = [t for t in targets if t.step < self.n]
        self.bad_quiet: set[int] = set()
        self.take_snapshots(k for t in replayable for k in self.starts(t))
        for t in targets:
            if t.step >= self.n:
                for key in keys:
                    out[t.ident][key] = self._unsearched(t, key, "not_replayable", 0)
        # first: does the replay with the recorded value reproduce each target?
        base_flip = self.evaluate([(t, "score_on", self.cfg.supervisor.score_on) for t in replayable])
        searches = []
        for t, flipped in zip(replayable, base_flip):
            for key in keys:
                if flipped:  # decision absent from the replay / fault already caught: nothing to search
                    out[t.ident][key] = self._unsearched(t, key, "not_reproduced", 1)
                    continue
                v0 = float(getattr(self.cfg.supervisor, key))
                # the horizon of the earliest start: the searched range does not depend on where replays start
                lo, hi = key_range(self.cfg, key, self.horizon(t, self.starts(t)[0]))
                gen = _target_search(
                    v0, lo, hi, initial_step(self.cfg, key), self.precision, t.fault, self.guess(t, key)
                )
                searches.append(
                    {"target": t, "key": key, "v0": v0, "gen": gen, "probe": next(gen), "n": 1, "range": (lo, hi)}
                )
        active = searches
        while active:
            flips = self.evaluate([(s["target"], s["key"], s["v0"] + s["probe"]) for s in active])
            still = []
            for s, flip in zip(active, flips):
                s["n"] += 1
                try:
                    s["probe"] = s["gen"].send(bool(flip))
                    still.append(s)
                except StopIteration as stop:
                    out[s["target"].ident][s["key"]] = self._result(s, stop.value)
            active = still
        return out

    def guess(self, t: Target, key: str) -> float | None:
        """A first change to try (only the search's cost depends on it): for score_on, the level the
        recorded score held for the persistence time in the target's window (its N_p-th largest
        value there), minus J_on; a fault's is searched downward, so its size is J_on minus it."""
        if key != "score_on":
            return None
        level = self.score_levels.get(t.ident)
        if level is None:  # fewer finite scores in the window than N_p
            return None
        size = abs(level - self.cfg.supervisor.score_on)
        return size if size > 0 else None

    def _basis(self, t: Target, key: str, value: float) -> tuple[str, int]:
        start = self.start_for(t, key, value)
        return ("global", 0) if start < 0 else ("local", start + 1)

    def _unsearched(self, t: Target, key: str, status: str, evaluations: int) -> Margin:
        basis, k0 = self._basis(t, key, math.inf)
        return Margin(
            None,
            status,
            None,
            None,
            None,
            None,
            basis,
            k0,
            evaluations,
            key_range(self.cfg, key, self.horizon(t, k0 - 1)),
        )

    def _result(self, s: dict, results: dict) -> Margin:
        key = s["key"]
        up, down = results.get("up"), results.get("down")
        choice = None
        if up and down:
            choice = ("down", down) if abs(down[1]) < abs(up[1]) else ("up", up)
        elif up:
            choice = ("up", up)
        elif down:
            choice = ("down", down)
        if choice is None:
            basis, k0 = self._basis(s["target"], key, math.inf)
            status = "unresolved" if UNRESOLVED in (up, down) else "none"
            return Margin(None, status, None, None, None, None, basis, k0, s["n"], s["range"])
        direction, (a, b) = choice
        basis, k0 = self._basis(s["target"], key, s["v0"] + b)
        return Margin(
            float(b),
            "found",
            direction,
            (float(a), float(b)),
            None if not up else float(up[1]),
            None if not down else float(down[1]),
            basis,
            k0,
            s["n"],
            s["range"],
        )


def match_window(cfg: Config) -> int:
    """W in steps: the recorded dwell time T_d (at least 1 s), below which two decisions of one
    kind are one episode (the window of :func:`replay.decisions.diff` for the recorded config)."""
    return int(math.floor((max(1.0, cfg.supervisor.dwell_time) + 1e-9) / cfg.dt))


def decision_window(steps_of_kind: np.ndarray, step: int, w: int) -> tuple[int, int]:
    """[lo, hi]: within W of ``step`` and nearer to it than to the neighbouring recorded
    decisions of its kind (``steps_of_kind``, sorted), so that a neighbour never stands in for it."""
    lo, hi = step - w, step + w
    i = int(np.searchsorted(steps_of_kind, step))
    if i > 0:
        lo = max(lo, (int(steps_of_kind[i - 1]) + step) // 2 + 1)
    j = int(np.searchsorted(steps_of_kind, step, side="right"))
    if j < len(steps_of_kind):
        hi = min(hi, (step + int(steps_of_kind[j])) // 2)
    return lo, hi


def decision_targets(events: np.ndarray, indices: Iterable[int], cfg: Config) -> list[Target]:
    """One target per recorded decision (event index): its kind must vanish from its window."""
    w = match_window(cfg)
    out = []
    for i in indices:
        kind, step = int(events[i]["kind"]), int(events[i]["step"])
        same = np.sort(events["step"][events["kind"] == kind]).astype(np.int64)
        lo, hi = decision_window(same, step, w)
        scored = bool(events[i]["reason"] & R_SCORE) and not events[i]["reason"] & R_OVERFLOW
        own = scored and (kind in RESET_KINDS or kind == EV_FALLBACK)
        out.append(Target(f"decision:{i}", kind, step, lo, hi, False, own))
    return out


def fault_target(index: int, first_step: int, last_step: int) -> Target:
    """A missed fault: an intervention must appear in [first_step, last_step]."""
    return Target(f"fault:{index}", ANY_INTERVENTION, int(first_step), int(first_step), int(last_step), True)

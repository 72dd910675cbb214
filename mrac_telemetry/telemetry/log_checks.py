"""Checks every reader of the project's own logs applies to what it decoded: :func:`metadata_problems`,
:func:`step_problems`, :func:`declared_problems`.

Each returns sentences (empty when the check passes); a reader puts them into its
:class:`~mrac_telemetry.telemetry.decoded_log.Damage`. They run on decoded values, so the
MCAP and .rrd readers check the same facts the same way:

* the run record (``mrac.run``) carries every key the writer writes, with its type, and
  agrees with the config and scenario it travels with (a flipped byte that renames
  ``simulated`` must not silently turn an exact resimulation into a model-based one);
* the samples' steps are unique, in order, and every step missing is counted in a gap record;
* the samples held are as many as the log declares (run record steps, summary counts).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..kernel._jit import jit
from ..record_layout import EVENT_KIND_NAMES
from ..scenarios import EXPECTATIONS

#: Keys of the run record and the types their JSON values must have (bool is not an int here).
RUN_KEYS: dict[str, tuple[type, ...]] = {
    "format": (str,),
    "format_version": (int,),
    "sample_schema_version": (int,),
    "p": (int,),
    "dt": (float, int),
    "dt_ns": (int,),
    "steps": (int, type(None)),  # None: a rig recording (no plan; the summary counts what was written)
    "config_name": (str,),
    "config_hash": (str,),
    "scenario": (str, type(None)),
    "seed": (int, type(None)),
    "simulated": (bool,),
    "source": (str,),
    "pre_window_samples": (int,),
    "post_window_samples": (int,),
    "versions": (dict,),
}
#: Keys of the closing summary (``mrac.summary`` / the ``summary`` property).
SUMMARY_KEYS: dict[str, tuple[type, ...]] = {
    "samples_written": (int,),
    "samples_dropped": (int,),
    "events": (int,),
    "gaps": (int,),
}


def _typed(value: Any, types: tuple[type, ...]) -> bool:
    if isinstance(value, bool) and bool not in types:
        return False
    return isinstance(value, types)


def _keys_problems(record: dict[str, Any], keys: dict[str, tuple[type, ...]], where: str) -> list[str]:
    out = []
    missing = [k for k in keys if k not in record]
    if missing:
        unknown = sorted(set(record) - set(keys))
        out.append(
            f"{where} lacks {', '.join(repr(k) for k in missing)}"
            + (f" (it holds unknown keys {', '.join(repr(k) for k in unknown)}: damaged names?)" if unknown else "")
        )
    for key, types in keys.items():
        if key in record and not _typed(record[key], types):
            names = " or ".join(t.__name__ for t in types)
            out.append(f"{where} key {key!r} is {record[key]!r}, expected {names}")
        elif key in record and types == (int,) and record[key] < 0:
            out.append(f"{where} key {key!r} is negative ({record[key]})")
    return out


def window_kinds(run: dict[str, Any]) -> tuple[frozenset[int] | None, list[str]]:
    """The event kinds whose pre/post windows the log holds (the run record's ``window_kinds``), and
    sentences on a malformed value.

    None: every event's, as in every log written before the key (a simulated run's still). A rig
    records windows for the supervisor's decisions only (:mod:`.rig`).
    """
    if "window_kinds" not in run:
        return None, []
    names = run["window_kinds"]
    codes = {name: code for code, name in EVENT_KIND_NAMES.items()}
    if not isinstance(names, list) or not all(isinstance(name, str) and name in codes for name in names):
        return None, [
            f"the run record key 'window_kinds' is {names!r:.80}, expected a list of event kind names "
            "(every event's windows are expected)"
        ]
    return frozenset(codes[name] for name in names), []


def carries_window(kinds: frozenset[int] | None, kind: int) -> bool:
    """Whether an event of ``kind`` has windows in a log whose :func:`window_kinds` are ``kinds``."""
    return kinds is None or int(kind) in kinds


def metadata_problems(
    run: dict[str, Any], summary: dict[str, Any] | None, config, scenario: dict[str, Any]
) -> list[str]:
    """What is wrong with the run record and summary, and where they contradict config or scenario."""
    out = _keys_problems(run, RUN_KEYS, "the run record") + window_kinds(run)[1]
    if summary is not None:
        out += _keys_problems(summary, SUMMARY_KEYS, "the summary")
    expect = {
        "p": config.adaptation.dimension,
        "config_hash": config.hash,
        "config_name": config.name,
        "dt": config.dt,
    }
    if scenario:
        expect["scenario"] = scenario.get("name")
        expect["seed"] = scenario.get("seed")
        if "steps" in scenario:
            expect["steps"] = scenario.get("steps")
    for key, value in expect.items():
        if key in run and _typed(run[key], RUN_KEYS[key]) and run[key] != value:
            out.append(f"the run record says {key} = {run[key]!r}, the recorded config/scenario says {value!r}")
    return out


def checked_labels(scenario: dict[str, Any]) -> tuple[list[dict[str, Any]], list[str]]:
    """The scenario's ground-truth labels that have every field with its type, and sentences on the others."""
    labels = scenario.get("labels", [])
    if not isinstance(labels, list):
        return [], [f"the scenario's labels are {type(labels).__name__}, not a list: none is used"]
    kept, out = [], []
    for i, label in enumerate(labels):
        ok = (
            isinstance(label, dict)
            and all(_typed(label.get(k), (int, float)) for k in ("start", "end"))
            and all(isinstance(label.get(k), str) for k in ("kind", "expect"))
            and label["expect"] in EXPECTATIONS
        )
        if ok:
            kept.append(label)
        else:
            out.append(
                f"ground-truth label {i} lacks start/end/kind/expect with their types ({label!r:.80}): it is not used"
            )
    return kept, out


def step_problems(steps: np.ndarray, gaps: list[tuple[int, int]]) -> list[str]:
    """Sentences on steps out of order, repeated, or missing without a gap record (steps as read, in file order)."""
    out = []
    steps = np.asarray(steps, np.int64)
    if len(steps) == 0:
        return out
    back = np.flatnonzero(np.diff(steps) <= 0)
    if not len(back) and steps[0] == 0 and steps[-1] == len(steps) - 1:
        return out  # 0, 1, ..., n-1: nothing repeated, nothing missing (the sorts below are for the rest)
    if len(back):
        i = int(back[0])
        out.append(
            f"samples are out of file order: step {int(steps[i + 1])} follows step {int(steps[i])} "
            f"({len(back)} place(s); chunks reordered or repeated)"
        )
    unique, counts = np.unique(steps, return_counts=True)
    if (counts > 1).any():
        twice = unique[counts > 1]
        out.append(
            f"{int((counts - 1).sum())} samples repeat steps already read (first repeated step {int(twice[0])}, "
            f"last {int(twice[-1])}): a chunk written twice; each step is returned once"
        )
    covered = np.zeros(0, np.int64)
    if gaps:
        covered = np.concatenate([np.arange(first, first + count, dtype=np.int64) for first, count in gaps])
    expected = np.arange(int(unique[-1]) + 1, dtype=np.int64)
    missing = np.setdiff1d(np.setdiff1d(expected, unique, assume_unique=True), covered)
    if len(missing):
        out.append(
            f"{len(missing)} steps between 0 and {int(unique[-1])} are missing with no telemetry gap record "
            f"(first missing step {int(missing[0])}): samples removed from the file"
        )
    return out


def declared_steps(run: dict[str, Any], summary: dict[str, Any] | None) -> int | None:
    """Steps the log says it recorded: the summary's written + dropped, else the run record's plan."""
    if summary and _typed(summary.get("samples_written"), (int,)):
        dropped = summary.get("samples_dropped", 0)
        return int(summary["samples_written"]) + (int(dropped) if _typed(dropped, (int,)) else 0)
    if _typed(run.get("steps"), (int,)):
        return int(run["steps"])
    return None


def declared_problems(held: int, dropped: int, run: dict[str, Any], summary: dict[str, Any] | None) -> list[str]:
    """Sentences when the samples held (+ those counted in gap records) fall short of what the log declares."""
    out = []
    if summary and _typed(summary.get("samples_written"), (int,)) and held != summary["samples_written"]:
        out.append(f"the summary says {summary['samples_written']} samples were written, the log holds {held}")
    if summary and _typed(summary.get("samples_dropped"), (int,)) and dropped != summary["samples_dropped"]:
        out.append(f"the summary counts {summary['samples_dropped']} dropped samples, the gap records {dropped}")
    planned = run.get("steps")
    if _typed(planned, (int,)) and held + dropped != planned:
        out.append(
            f"the run record declares {planned} steps, the log holds {held} samples and {dropped} counted in gaps"
        )
    return out


class StepWatch:
    """:func:`step_problems` carried block by block: memory is the holes in the steps, not the steps.

    For steps in order it says what :func:`step_problems` says. Steps out of order are stated
    as it states them (first place, count of places), and nothing more: the repeated and missing
    steps of such a file need every step, so it is damaged and is to be read whole.
    """

    def __init__(self):
        self.last: int | None = None
        self.back: list[tuple[int, int]] = []  # (previous, next) of the first place out of order
        self.places = 0
        self.holes: list[tuple[int, int]] = []  # (first missing step, count)

    def feed(self, steps: np.ndarray, span: tuple[int, int] | None = None) -> bool:
        """The next block's steps; True when they are the steps that follow, in order (the usual block).

        ``span``: (first, last) of ``steps`` when the caller already knows they run one by one (a
        reader's worker checked them while they were in its cache): then they are not read again.
        """
        if not len(steps):
            return True
        follows = 0 if self.last is None else self.last + 1
        if span is not None and span[0] == follows and span[1] - span[0] == len(steps) - 1:
            self.last = span[1]
            return True
        if first_break(steps, follows) == len(steps):
            self.last = follows + len(steps) - 1  # the usual block: the next steps in order, nothing to note
            return True
        steps = np.asarray(steps, np.int64)
        joined = steps if self.last is None else np.concatenate(([self.last], steps))
        if self.last is None and steps[0] > 0:  # a hole before the first step of the log counts too
            self.holes.append((0, int(steps[0])))
        d = np.diff(joined)
        back = np.flatnonzero(d <= 0)
        if len(back) and not self.back:
            i = int(back[0])
            self.back.append((int(joined[i]), int(joined[i + 1])))
        self.places += len(back)
        for i in np.flatnonzero(d > 1):
            self.holes.append((int(joined[i]) + 1, int(d[i]) - 1))
        self.last = int(joined.max())
        return False

    def problems(self, gaps: list[tuple[int, int]]) -> list[str]:
        out = []
        if self.back:
            prev, nxt = self.back[0]
            out.append(
                f"samples are out of file order: step {nxt} follows step {prev} "
                f"({self.places} place(s); chunks reordered or repeated)"
            )
        if self.last is None or self.back:
            return out
        missing = np.setdiff1d(_expand(self.holes), _expand(gaps))
        if len(missing):
            out.append(
                f"{len(missing)} steps between 0 and {self.last} are missing with no telemetry gap record "
                f"(first missing step {int(missing[0])}): samples removed from the file"
            )
        return out


def first_break(steps: np.ndarray, first: int) -> int:
    """The first i where steps[i] != first + i, else len(steps): one compiled pass (any stride) for
    int64 steps, numpy for another integer type."""
    if steps.dtype == np.int64:
        return int(_first_break_int64(steps, first))
    bad = np.flatnonzero(steps != np.arange(first, first + len(steps)))
    return int(bad[0]) if len(bad) else len(steps)


@jit
def _first_break_int64(steps, first):
    for i in range(steps.shape[0]):
        if steps[i] != first + i:
            return i
    return steps.shape[0]


def _expand(ranges) -> np.ndarray:
    """(first, count) ranges as the steps they hold."""
    if not ranges:
        return np.zeros(0, np.int64)
    return np.concatenate([np.arange(first, first + count, dtype=np.int64) for first, count in ranges])

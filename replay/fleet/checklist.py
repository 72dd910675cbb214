"""Section 8 of the seed as a checklist over the fleet's rows: each item PASS, FAIL or NOT RUN.

A verdict is a promise. An item is PASS only when its whole check ran on every run it covers
and found nothing wrong; FAIL when it found a violation (named, with the runs behind it); NOT RUN
when it could not run on some run it covers (a failed or damaged log, a missing value) or
covers nothing, with the reason. Rows are the fleet's tables (:mod:`replay.fleet.dataset`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

PASS, FAIL, NOT_RUN, LISTING = "PASS", "FAIL", "NOT RUN", "LISTING"
SWITCH_KINDS = ("soft_reset", "hard_reset", "covariance_reset", "freeze", "fallback", "recover", "mode_change")
WORST_RUNS = 8


def _item(key, title, section, verdict, evidence, runs=(), reason=None) -> dict[str, Any]:
    return {
        "key": key,
        "title": title,
        "section": section,
        "verdict": verdict,
        "evidence": list(evidence),
        "runs": list(dict.fromkeys(runs)),
        "reason": reason,
    }


def _verdict(violations: list[str], unchecked: list[str], scope: int, empty_reason: str) -> tuple[str, str | None]:
    if violations:
        return FAIL, None
    if scope == 0:
        return NOT_RUN, empty_reason
    if unchecked:
        return NOT_RUN, f"could not run on {len(unchecked)} run(s): {', '.join(unchecked[:6])}" + (
            " ..." if len(unchecked) > 6 else ""
        )
    return PASS, None


def _dist(values) -> str:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    if not len(v):
        return "none"
    return (
        f"n={len(v)}, min {v.min():.2f} s, median {np.median(v):.2f} s, p90 {np.quantile(v, 0.9):.2f} s, "
        f"max {v.max():.2f} s"
    )


def _known(v) -> bool:
    return v is not None and v == v


def _unusable(runs) -> list[str]:
    return sorted(runs.loc[runs["status"] != "ok", "run_id"].tolist())


def build_checklist(runs, decisions, labels, scan, sweep=None) -> dict[str, Any]:
    """The checklist dict: items, the overall verdict, counts and the worst runs. ``sweep``: the rows
    of a ``fleet sweep`` over the same logs (``RESULTS/sweep``); when given, the margins item reads
    its score_on values instead of the audit's own scan."""
    ok_runs = runs[runs["status"] == "ok"] if len(runs) else runs
    kinds_per_run = labels.groupby("run_id")["label"].nunique() if len(labels) else None
    joint_runs = set(kinds_per_run[kinds_per_run > 1].index) if kinds_per_run is not None else set()
    items = [
        _coverage(runs),
        _nominal(runs, decisions),
        _false_resets(runs, decisions),
        _faults(runs, labels, joint_runs, joint=False),
        _faults(runs, labels, joint_runs, joint=True),
        _plant_change(runs, decisions, labels),
        _bumpless(runs, decisions),
        _dwell(runs, decisions),
        _logged(runs, decisions),
        _fallback(runs, decisions),
        _margins(runs, decisions, scan) if sweep is None else _margins_from_sweep(runs, decisions, sweep),
        _worst(ok_runs),
    ]
    verdicts = [i["verdict"] for i in items if i["verdict"] != LISTING]
    overall = PASS if all(v == PASS for v in verdicts) else (FAIL if FAIL in verdicts else NOT_RUN)
    return {
        "overall": overall,
        "items": items,
        "counts": {v: verdicts.count(v) for v in (PASS, FAIL, NOT_RUN)},
        "runs": int(len(runs)),
        "configs": sorted(set(runs.get("config_name", []).dropna()) if len(runs) else []),
    }


# ----------------------------------------------------------------------------- items


def _coverage(runs):
    bad = runs[runs["status"] != "ok"] if len(runs) else runs
    ev = [
        f"{len(runs)} log(s): {int((runs['status'] == 'ok').sum()) if len(runs) else 0} audited completely, "
        f"{int((runs['status'] == 'damaged').sum()) if len(runs) else 0} damaged, "
        f"{int((runs['status'] == 'failed').sum()) if len(runs) else 0} failed"
    ]
    ev += [f"{r.run_id}: {r.status}: {r.error}" for r in bad.itertuples()]
    verdict = PASS if len(runs) and bad.empty else (NOT_RUN if not len(runs) else FAIL)
    return _item(
        "coverage",
        "Every log of the campaign read and audited",
        "8",
        verdict,
        ev,
        bad["run_id"] if len(bad) else [],
        None if len(runs) else "no logs",
    )


def _nominal(runs, decisions):
    scope = runs[runs["scenario"] == "nominal"]
    unusable = _unusable(scope)
    ok = scope[scope["status"] == "ok"]
    bad = ok[ok["n_total"] > 0]
    hours = ok["duration_s"].sum() / 3600.0
    ev = [f"{len(scope)} nominal run(s), {int(ok['n_total'].sum()) if len(ok) else 0} intervention(s)"]
    if len(ok):
        ev.append(
            f"false-reset rate {ok['n_false'].sum() / hours:.2f} per hour over {hours * 60:.1f} min of nominal runs"
        )
        worst = ok.loc[ok["score_margin"].idxmin()] if ok["score_margin"].notna().any() else None
        if worst is not None:
            ev.append(
                f"worst score margin to score_on: {worst['score_margin']:.4f} (max J {worst['max_J_quiet']:.4f} "
                f"vs score_on {worst['score_on']:.4f}) in {worst['run_id']}"
            )
    if ok["score_margin"].isna().any() if len(ok) else False:
        unusable += ok.loc[ok["score_margin"].isna(), "run_id"].tolist()
    verdict, reason = _verdict(bad["run_id"].tolist(), unusable, len(scope), "no nominal run in the campaign")
    runs_behind = bad["run_id"].tolist() + ok.sort_values("score_margin")["run_id"].tolist()[:3]
    return _item("nominal", "Nominal runs: no intervention", "8.2", verdict, ev, runs_behind, reason)


def _false_resets(runs, decisions):
    ok = runs[runs["status"] == "ok"]
    hours = ok["duration_s"].sum() / 3600.0 if len(ok) else 0.0
    false = decisions[(decisions["verdict"] == "false") & decisions["intervention"]] if len(decisions) else decisions
    ev = [
        f"{len(false)} intervention(s) outside every labelled interval over {hours * 60:.1f} min of runs"
        + (f" ({len(false) / hours:.2f} per hour)" if hours else "")
    ]
    ev += [f"{d.run_id}: {d.kind} at t = {d.t:.2f} s: {d.reason}" for d in false.head(10).itertuples()]
    verdict, reason = _verdict(false["run_id"].tolist() if len(false) else [], _unusable(runs), len(runs), "no logs")
    return _item(
        "false-resets",
        "No false resets anywhere in the campaign",
        "8.2",
        verdict,
        ev,
        false["run_id"] if len(false) else [],
        reason,
    )


def _faults(runs, labels, joint_runs, joint: bool):
    key = "faults-joint" if joint else "faults-separate"
    title = (
        "Each fault kind detected jointly (several conditions in one run)"
        if joint
        else "Each fault kind detected separately (one fault per run)"
    )
    if not len(labels):
        return _item(key, title, "8.5", NOT_RUN, ["no labelled fault"], reason="no ground-truth labels")
    fl = labels[labels["expectation"] == "intervene"]
    fl = fl[fl["run_id"].isin(joint_runs)] if joint else fl[~fl["run_id"].isin(joint_runs)]
    status = runs.set_index("run_id")["status"]
    covered = sorted(set(fl["run_id"]))
    unusable = [r for r in covered if status.get(r) != "ok"]
    fl_ok = fl[fl["run_id"].map(status) == "ok"]
    ev, missed = [], []
    for kind, part in fl_ok.groupby("label", sort=True):
        det = part["detected"].astype(bool)
        by = part["detected_by"]
        by_force = int((by == "in force").sum())
        by_samples = int((by == "samples").sum())
        ev.append(
            f"{kind}: detected {int(det.sum())}/{len(part)} ({det.mean():.0%}) in {part['run_id'].nunique()} "
            f"run(s)"
            + (f" ({by_force} began while an earlier intervention was in force)" if by_force else "")
            + (
                f" ({by_samples} shorter than max_invalid_time: answered on the samples, every dropped sample "
                f"flagged sensor_invalid and not used by the law)"
                if by_samples
                else ""
            )
            + f"; detection delay {_dist(part.loc[by.isin(('intervention', 'samples')), 'detection_delay_s'])}"
        )
        for r in part[~det].itertuples():
            missed.append(r.run_id)
            ev.append(f"  missed: {r.run_id} {kind} {r.t_start:.2f}-{r.t_end:.2f} s{_miss_reason(r)}")
    verdict, reason = _verdict(
        missed, unusable, len(covered), "no run with several conditions" if joint else "no single-fault run"
    )
    return _item(key, title, "8.5", verdict, ev or ["no fault interval"], missed, reason)


def _miss_reason(r) -> str:
    """Why a fault counted as missed, in the terms of its kind's expected response."""
    dropped = getattr(r, "dropped_samples", None)
    if not _known(dropped):  # not a sample-level kind
        return " (no reset, freeze or fallback inside, none in force at its onset)"
    dropped, flagged, adapted = int(dropped), int(r.flagged_samples), int(r.adapted_samples)
    if dropped == 0:
        return " (no dropped sample recorded in the interval: the response cannot be checked)"
    parts = []
    if flagged < dropped:
        parts.append(f"{dropped - flagged} of {dropped} dropped sample(s) not flagged sensor_invalid")
    if adapted:
        parts.append(f"the law ran on {adapted} dropped sample(s)")
    if not parts:
        parts.append(
            f"{r.duration_s:.2f} s >= max_invalid_time {r.max_invalid_time:.2f} s and no fallback inside, "
            "none in force at its onset"
        )
    return " (" + "; ".join(parts) + ")"


def _plant_change(runs, decisions, labels):
    adapt = labels[labels["expectation"] == "adapt"] if len(labels) else labels
    covered = sorted(set(adapt["run_id"])) if len(adapt) else []
    status = runs.set_index("run_id")["status"]
    unusable = [r for r in covered if status.get(r) != "ok"]
    prem = decisions[(decisions["verdict"] == "premature") & decisions["intervention"]] if len(decisions) else decisions
    ev = [
        f"{len(adapt)} genuine plant change(s) (adapt labels) in {len(covered)} run(s); "
        f"{len(prem)} intervention(s) inside them"
    ]
    ev += [f"{d.run_id}: {d.kind} at t = {d.t:.2f} s ({d.label}): {d.reason}" for d in prem.head(10).itertuples()]
    verdict, reason = _verdict(
        prem["run_id"].tolist() if len(prem) else [], unusable, len(covered), "no run with a genuine plant change"
    )
    return _item(
        "problem-6",
        "Problem 6: genuine plant changes adapted to, not reset",
        "8.6",
        verdict,
        ev,
        prem["run_id"] if len(prem) else covered[:3],
        reason,
    )


def _switches(runs, decisions):
    if not len(decisions):
        return decisions
    return decisions[decisions["kind"].isin(SWITCH_KINDS)].merge(
        runs[["run_id", "control_rate_limit_per_sample", "status"]], on="run_id", how="left"
    )


def _bumpless(runs, decisions):
    sw = _switches(runs, decisions)
    covered = sorted(set(sw["run_id"])) if len(sw) else []
    unusable = _unusable(runs[runs["run_id"].isin(covered)]) if covered else []
    ev = []
    bad = []
    if len(sw):
        unusable += sw.loc[sw["control_jump"].isna(), "run_id"].tolist()
        known = sw[sw["control_jump"].notna()]
        ratio = known["control_jump"] / known["control_rate_limit_per_sample"]
        over = known[ratio > 1 + 1e-9]
        bad = over["run_id"].tolist()
        modes = ", ".join(sorted(set(sw["bumpless_mode"])))
        ev.append(
            f"{len(sw)} switch(es) (resets, freezes, fallbacks, recoveries, HOLD->NORMAL) in {len(covered)} "
            f"run(s); bumpless mode {modes}"
        )
        if len(known):
            i = ratio.idxmax()
            ev.append(
                f"largest applied control jump {known.loc[i, 'control_jump']:.4f} per sample = "
                f"{ratio.max():.2f} x the rate limit control_rate_limit*dt = "
                f"{known.loc[i, 'control_rate_limit_per_sample']:.4f} ({known.loc[i, 'run_id']}, "
                f"{known.loc[i, 'kind']} at t = {known.loc[i, 't']:.2f} s); largest controller jump without "
                f"transfer {known['controller_jump'].max():.4f}"
            )
        ev += [
            f"  over the limit: {r.run_id} {r.kind} at t = {r.t:.2f} s: jump {r.control_jump:.4f} > "
            f"{r.control_rate_limit_per_sample:.4f}"
            for r in over.head(10).itertuples()
        ]
    verdict, reason = _verdict(bad, sorted(set(unusable)), len(covered), "no switch in the campaign")
    return _item(
        "bumpless",
        "Bumpless transfer and control-rate limit at every switch",
        "8.7",
        verdict,
        ev or ["no switch"],
        bad,
        reason,
    )


def _dwell(runs, decisions):
    resets = decisions[decisions["reset"]] if len(decisions) else decisions
    covered = sorted(set(resets["run_id"])) if len(resets) else []
    unusable = _unusable(runs[runs["run_id"].isin(covered)]) if covered else []
    bad, gaps = [], []
    for run_id, part in resets.groupby("run_id") if len(resets) else []:
        steps = np.sort(part["step"].to_numpy())
        n_d = int(part["N_d"].iloc[0])
        if len(steps) > 1:
            d = np.diff(steps)
            gaps.append((int(d.min()), n_d, run_id))
            if (d < n_d).any():
                bad.append(run_id)
    blocked = int(decisions["kind"].eq("dwell_blocked").sum()) if len(decisions) else 0
    ev = [f"{len(resets)} reset(s) in {len(covered)} run(s); {blocked} reset(s) withheld by the dwell time"]
    if gaps:
        g = min(gaps, key=lambda x: x[0] - x[1])
        ev.append(f"closest consecutive resets: {g[0]} samples apart (N_d = {g[1]}) in {g[2]}")
    else:
        ev.append("no run has two resets: every spacing trivially respects N_d")
    ev += [f"  dwell violated in {r}" for r in bad]
    verdict, reason = _verdict(bad, unusable, len(covered), "no reset in the campaign")
    return _item(
        "dwell",
        "Dwell time respected between resets",
        "7 / 8.7",
        verdict,
        ev,
        bad or [g[2] for g in sorted(gaps)[:3]],
        reason,
    )


def _logged(runs, decisions):
    ok = runs[runs["status"] == "ok"]
    unusable = _unusable(runs)
    not_repro = ok[~ok["replay_reproduced"].astype(bool)]["run_id"].tolist() if len(ok) else []
    iv = decisions[decisions["intervention"]] if len(decisions) else decisions
    no_window = iv[~iv["window_logged"].astype(bool)] if len(iv) else iv
    no_theta = iv[~iv["theta_logged"].astype(bool)] if len(iv) else iv
    ev = [
        f"{int(ok['logged_resets'].sum()) if len(ok) else 0} reset(s) logged, "
        f"{int(ok['replayed_resets'].sum()) if len(ok) else 0} counted by the kernel's replay with the recorded "
        f"config; {len(not_repro)} run(s) where the replay's decisions differ from the log",
        f"{len(iv)} intervention(s): {len(iv) - len(no_window)} with their recorded signal windows, "
        f"{len(iv) - len(no_theta)} with theta before and after; every one carries reason, score and thresholds",
    ]
    ev += [f"  not reproduced: {r}" for r in not_repro[:10]]
    ev += [f"  window missing: {r.run_id} {r.kind} at t = {r.t:.2f} s" for r in no_window.head(10).itertuples()]
    bad = (
        not_repro
        + (no_window["run_id"].tolist() if len(no_window) else [])
        + (no_theta["run_id"].tolist() if len(no_theta) else [])
    )
    verdict, reason = _verdict(bad, unusable, len(runs), "no logs")
    return _item(
        "logged",
        "Every reset counted and logged with reason, thresholds, theta and windows",
        "8.7 / 8.8",
        verdict,
        ev,
        bad,
        reason,
    )


def _fallback(runs, decisions):
    fb = decisions[decisions["kind"] == "fallback"] if len(decisions) else decisions
    expected = fb[fb["recovery_expected"].astype(bool)] if len(fb) else fb
    covered = sorted(set(expected["run_id"])) if len(expected) else []
    unusable = _unusable(runs[runs["run_id"].isin(covered)]) if covered else []
    stuck = expected[expected["recovered_t"].isna()] if len(expected) else expected
    times = (expected["recovered_t"] - expected["t"]).tolist() if len(expected) else []
    ev = [
        f"{len(fb)} fallback(s); {len(expected)} with time to recover before the run ends (fault end + "
        f"max(dwell, recovery time) + 10 s); {len(expected) - len(stuck)} recovered; time to recovery {_dist(times)}"
    ]
    ev += [f"  not recovered: {r.run_id} fallback at t = {r.t:.2f} s" for r in stuck.head(10).itertuples()]
    unexpected = fb[~fb["recovery_expected"].astype(bool)] if len(fb) else fb
    if len(unexpected):
        persists = unexpected[unexpected["fault_until_t"].notna()] if "fault_until_t" in unexpected else unexpected
        ev.append(
            f"{len(unexpected)} fallback(s) with no recovery expected, {len(persists)} of them because the fault "
            "they answer lasts (within the slack) to the run's end: the recovery test cannot pass while it acts"
        )
        ev += [
            f"  no recovery expected: {r.run_id} fallback at t = {r.t:.2f} s, fault until {r.fault_until_t:.2f} s"
            + (f", recovered at {r.recovered_t:.2f} s" if _known(r.recovered_t) else ", not recovered")
            for r in persists.head(10).itertuples()
        ]
    verdict, reason = _verdict(
        stuck["run_id"].tolist() if len(stuck) else [],
        unusable,
        len(covered),
        "no fallback with time to recover occurred in the campaign",
    )
    return _item(
        "fallback",
        "Fallback recovered where expected",
        "7 / 8.7",
        verdict,
        ev,
        stuck["run_id"] if len(stuck) else covered[:3],
        reason,
    )


MARGINS_TITLE = "Threshold margins: the range of score_on over which no check of the scan fails"


def sweep_as_scan(sweep):
    """The rows of a ``fleet sweep`` that vary supervisor.score_on alone, as scan rows
    (run_id, log_sha256, scan_score_on, scan_false_resets, scan_missed_faults), and the number of
    rows left out because they change other keys."""
    import json

    import pandas as pd

    keys = sweep["overrides"].map(lambda text: tuple(sorted(json.loads(text))))
    only_on = sweep[keys == ("supervisor.score_on",)]
    scan = pd.DataFrame(
        {
            "run_id": only_on["run_id"],
            "log_sha256": only_on["log_sha256"],
            "base_config_hash": only_on["base_config_hash"],
            "scan_score_on": only_on["overrides"].map(lambda text: float(json.loads(text)["supervisor.score_on"])),
            "scan_false_resets": only_on["checklist_false_resets"],
            "scan_missed_faults": only_on["checklist_missed_faults"],
        }
    )
    return scan.reset_index(drop=True), int(len(sweep) - len(only_on))


def _margins_from_sweep(runs, decisions, sweep):
    """The margins item from a fleet sweep: the sweep must cover the audited logs (same bytes) from
    the recorded config, varying score_on alone."""
    if sweep is None or not len(sweep):
        return _item("margins", MARGINS_TITLE, "8.3 / 5.6", NOT_RUN, ["the sweep has no rows"], reason="empty sweep")
    needed = {"overrides", "checklist_false_resets", "checklist_missed_faults", "base_config_hash"}
    if not needed <= set(sweep.columns):
        missing = ", ".join(sorted(needed - set(sweep.columns)))
        return _item(
            "margins",
            MARGINS_TITLE,
            "8.3 / 5.6",
            NOT_RUN,
            [f"the sweep rows lack {missing}"],
            reason="a sweep from an older fleet sweep: run it again",
        )
    scan, other = sweep_as_scan(sweep)
    ok = runs[runs["status"] == "ok"]
    ev = [
        f"from the fleet sweep: {scan['scan_score_on'].nunique()} score_on value(s) x {scan['run_id'].nunique()} "
        f"log(s)" + (f"; {other} row(s) that change other keys left out" if other else "")
    ]
    hashes = dict(zip(ok["run_id"], ok["log_sha256"], strict=True))
    stale = sorted({r for r, h in zip(scan["run_id"], scan["log_sha256"], strict=True) if hashes.get(r, h) != h})
    base = sorted(set(scan["base_config_hash"]) - set(ok["config_hash"]))
    per_value = scan.groupby("scan_score_on")["run_id"].nunique()
    partial = per_value[per_value < scan["run_id"].nunique()]
    if stale or base or len(partial):
        why = []
        if stale:
            why.append(f"{len(stale)} log(s) swept with other bytes than audited: {', '.join(stale[:6])}")
        if len(partial):
            why.append(f"{len(partial)} score_on value(s) not swept over every log (a failed sweep task?)")
        if base:
            why.append("the sweep's base config is not the recorded config (" + ", ".join(h[:12] for h in base) + ")")
        return _item("margins", MARGINS_TITLE, "8.3 / 5.6", NOT_RUN, ev + why, reason="; ".join(why))
    item = _margins(runs, decisions, scan)
    item["evidence"] = ev + item["evidence"]
    return item


def _passing_range(passing, values, at: int, on: float) -> tuple[list[str], list[str], bool]:
    """(evidence, failing marker, at the scan's edge) of the run of passing values around ``at``."""
    lo = hi = at
    while lo > 0 and passing.iloc[lo - 1]:
        lo -= 1
    while hi < len(values) - 1 and passing.iloc[hi + 1]:
        hi += 1
    ev = [
        f"every scanned check passes for score_on in [{values[lo]:.4g}, {values[hi]:.4g}]: margin "
        f"{values[lo] - on:+.4g} / {values[hi] - on:+.4g} around {on:.4g}"
        + (" (the lower end is the scan's lowest value)" if lo == 0 else "")
        + (" (the upper end is the scan's highest value)" if hi == len(values) - 1 else "")
    ]
    if (lo == at and at > 0) or (hi == at and at < len(values) - 1):
        ev.append("the recorded score_on passes but a neighbouring scanned value fails: no margin on one side")
        return ev, ["(no neighbour)"], False
    if at in (0, len(values) - 1):
        ev.append("the scan has no value on one side of the recorded score_on: that side's margin is unknown")
        return ev, [], True
    return ev, [], False


def _audit_margin_line(decisions) -> list[str]:
    if not len(decisions):
        return []
    just = decisions[(decisions["verdict"] == "justified") & decisions["margin_score_on_up"].notna()]
    if not len(just):
        return []
    r = just.loc[just["margin_score_on_up"].idxmin()]
    return [
        f"audit margins: the smallest score_on raise that removes a justified intervention is "
        f"{r['margin_score_on_up']:+.4g} ({r['run_id']}, {r['kind']} at t = {r['t']:.2f} s)"
    ]


def _margins(runs, decisions, scan):
    title = MARGINS_TITLE
    if not len(scan):
        return _item(
            "margins",
            title,
            "8.3 / 5.6",
            NOT_RUN,
            ["no score_on scan in the results"],
            reason="the audit ran without the score_on scan (--no-scan)",
        )
    unusable = _unusable(runs)
    on_values = sorted(set(runs.loc[runs["status"] == "ok", "score_on"]))
    if len(on_values) != 1:
        return _item(
            "margins",
            title,
            "8.3 / 5.6",
            NOT_RUN,
            [f"score_on differs between runs: {on_values}"],
            reason="the campaign mixes configurations",
        )
    on = on_values[0]
    scanned_runs = set(scan["run_id"])
    unusable += sorted(set(runs.loc[runs["status"] == "ok", "run_id"]) - scanned_runs)
    agg = scan.groupby("scan_score_on")[["scan_false_resets", "scan_missed_faults"]].sum().sort_index()
    passing = (agg["scan_false_resets"] == 0) & (agg["scan_missed_faults"] == 0)
    values = agg.index.to_numpy(float)
    at = int(np.argmin(np.abs(values - on)))
    ev = [
        f"open-loop replays of {len(scanned_runs)} log(s) at {len(values)} score_on values "
        f"{values[0]:.4g}-{values[-1]:.4g} "
        f"(score_off = {runs['score_off'].iloc[0]:.4g} bounds it below; the recorded score_on is {on:.4g})"
    ]
    table = ", ".join(
        f"{v:.4g}: {int(r.scan_false_resets)} false/{int(r.scan_missed_faults)} missed"
        for v, r in zip(values, agg.itertuples(), strict=True)
    )
    ev.append("campaign totals per score_on: " + table)
    if not math.isclose(values[at], on, rel_tol=1e-9):
        ev.append(
            f"the recorded score_on {on:.4g} is not among the scanned values: the nearest, {values[at]:.4g}, stands for it"
        )
    bad, edge = [], False
    if not passing.iloc[at]:
        worst = scan[
            (scan["scan_score_on"] == values[at]) & ((scan["scan_false_resets"] > 0) | (scan["scan_missed_faults"] > 0))
        ]
        bad = worst["run_id"].tolist()
        ev.append(
            f"at the recorded score_on the scan has {int(agg.iloc[at].scan_false_resets)} false reset(s) and "
            f"{int(agg.iloc[at].scan_missed_faults)} missed fault(s)"
        )
    else:
        lines, bad, edge = _passing_range(passing, values, at, on)
        ev += lines
    ev += _audit_margin_line(decisions)
    verdict, reason = _verdict(bad, unusable, len(scanned_runs), "no scan rows")
    if verdict == PASS and edge:
        verdict, reason = NOT_RUN, "the recorded score_on is at the scan's edge: one side's margin is unknown"
    return _item("margins", title, "8.3 / 5.6", verdict, ev, [b for b in bad if not b.startswith("(")], reason)


def _worst(ok_runs):
    if not len(ok_runs):
        return _item("worst", "The worst runs", "8", LISTING, ["no audited run"])
    score = ok_runs["n_false"] + ok_runs["n_premature"] + ok_runs["missed_faults"]
    ranked = (
        ok_runs.assign(_bad=score, _margin=ok_runs["score_margin"].fillna(np.inf))
        .sort_values(["_bad", "_margin"], ascending=[False, True])
        .head(WORST_RUNS)
    )
    ev = [
        f"{r.run_id}: {int(r.n_false)} false, {int(r.n_premature)} premature, {int(r.missed_faults)} missed of "
        f"{int(r.faults)} fault(s), {int(r.n_total)} intervention(s), score margin "
        + ("n/a" if r.score_margin is None or not math.isfinite(r.score_margin) else f"{r.score_margin:+.4f}")
        for r in ranked.itertuples()
    ]
    return _item(
        "worst",
        "The worst runs (false + premature + missed, then the smallest score margin)",
        "8",
        LISTING,
        ev,
        ranked["run_id"],
    )

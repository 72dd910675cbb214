"""Threshold sweep: the compiled kernel's decisions equal shadow replay, shared trajectories
equal the per-configuration reference, grid files, scoring, Pareto front, baselines, Parquet."""

from __future__ import annotations

import ast
import os
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mrac_telemetry.errors import ConfigError
from mrac_telemetry.kernel import sweep as K
from mrac_telemetry.kernel.layout import PARAM_DTYPE, STATE_DTYPE
from mrac_telemetry.record_layout import sample_dtype
from mrac_telemetry.scenarios import Label
from replay import shared_sweep
from replay.engine import shadow
from replay.sweep import (
    DECISION_CAPACITY,
    SweepDecisions,
    baselines,
    candidates_from_spec,
    load_grid,
    parameter_records,
    pareto_mask,
    run_kernel,
    run_sweep,
    score_decisions,
    sweep_log,
)


def threshold_grid(cfg, n_on=5, n_pt=4):
    out = []
    for on in np.linspace(0.5, 0.8, n_on):
        for pt in np.linspace(0.2, 1.4, n_pt):
            for dw in (4.0, 8.0, 20.0):
                out.append(
                    cfg.with_overrides(
                        {
                            "supervisor.score_on": float(on),
                            "supervisor.persistence_time": float(pt),
                            "supervisor.dwell_time": dw,
                        }
                    )
                )
    return out


def random_configs(cfg, n, seed, hybrid=False):
    """Thresholds, weights, normalizers, memories and reset actions drawn at random."""
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        on = float(rng.uniform(0.35, 0.9))
        over = {
            "supervisor.score_on": on,
            "supervisor.score_off": float(on * rng.uniform(0.4, 0.95)),
            "supervisor.persistence_time": float(rng.uniform(0.0, 1.5)),
            "supervisor.dwell_time": float(rng.choice([0.0, 2.0, 8.0, 15.0])),
            "supervisor.reset_fraction": float(rng.choice([0.3, 0.55, 0.9])),
            "supervisor.freeze_time": float(rng.choice([0.5, 2.0])),
            "monitor.weight_error": float(rng.choice([0.4, rng.uniform(0.1, 1.0)])),
            "monitor.error_scale": float(rng.choice([0.2, rng.uniform(0.1, 0.4)])),
            "monitor.near_bound_ratio": float(rng.choice([0.9, 0.8])),
        }
        if hybrid:
            over["supervisor.reset_strategy"] = str(rng.choice(["soft", "hard", "freeze", "fallback"]))
            over["supervisor.recovery_time"] = float(rng.choice([0.5, 1.0]))
            over["monitor.error_time_constant"] = float(rng.choice([1.0, 0.5]))
        out.append(cfg.with_overrides(over))
    return out


def same_decisions(a: SweepDecisions, b: SweepDecisions) -> bool:
    return (
        np.array_equal(a.steps, b.steps)
        and np.array_equal(a.kinds, b.kinds)
        and np.array_equal(a.reasons, b.reasons)
        and np.array_equal(a.counts, b.counts)
    )


# --------------------------------------------------------------------- kernel equivalence


def test_sweep_equals_shadow_per_config(seed_log, seed_config):
    """Each configuration's swept reset steps are exactly shadow replay's."""
    configs = random_configs(seed_config, 6, seed=3)
    dec = sweep_log(seed_log, configs)
    for i, cfg in enumerate(configs):
        assert dec.reset_steps(i) == shadow(seed_log, cfg).reset_steps


def test_shared_equals_bruteforce_threshold_grid(seed_log, seed_config):
    """Shared trajectories give the per-configuration reference's decisions bit for bit (grid)."""
    configs = threshold_grid(seed_config)
    shared = sweep_log(seed_log, configs, method="shared")
    brute = sweep_log(seed_log, configs, method="bruteforce")
    assert same_decisions(shared, brute)
    assert shared.stats["light_steps"] > 0  # the sharing really happened


def benchmark_grid(cfg):
    """The benchmark's 1,000 configurations: J_on x J_off x T_p x T_d = 10 x 2 x 10 x 5."""
    return [
        cfg.with_overrides(
            {
                "supervisor.score_on": float(on),
                "supervisor.score_off": off,
                "supervisor.persistence_time": float(tp),
                "supervisor.dwell_time": td,
            }
        )
        for on in np.linspace(0.45, 0.8, 10)
        for off in (0.3, 0.36)
        for tp in np.linspace(0.2, 1.6, 10)
        for td in (4.0, 8.0, 12.0, 20.0, 30.0)
    ]


def test_shared_equals_bruteforce_benchmark_grid(seed_log, seed_config):
    """The benchmark's grid (hundreds of members per group, classes, snapshot rebuilds): identical decisions."""
    configs = benchmark_grid(seed_config)
    shared = sweep_log(seed_log, configs)
    brute = sweep_log(seed_log, configs, method="bruteforce")
    assert same_decisions(shared, brute)
    assert shared.stats["class_steps"] > 0 and shared.stats["rebuild_steps"] > 0


class _Progress:
    """Counts the configuration-samples reported; the report number ``fail_at`` raises (once)."""

    def __init__(self, fail_at=None):
        self.done = 0
        self.calls = 0
        self.fail_at = fail_at

    def update(self, n):
        self.calls += 1
        if self.calls == self.fail_at:
            raise RuntimeError("progress failed")
        self.done += n


def _seed_inputs(log):
    return tuple(np.ascontiguousarray(log.samples[n]) for n in ("y", "r", "u_limit", "age", "overrun"))


def test_shards_give_the_reference_decisions(seed_log, seed_config, monkeypatch):
    """Independent shards of the configurations on their own threads, each run in several
    compiled calls (its state carried between them), give the reference's decisions bit for bit."""
    monkeypatch.setattr(shared_sweep, "CHUNK_STEPS", 4 * shared_sweep.BLOCK)
    configs = threshold_grid(seed_config)
    prms, states = parameter_records(configs)
    inputs, dtype = _seed_inputs(seed_log), seed_log.samples.dtype
    brute = run_kernel(prms, states.copy(), inputs, dtype, method="bruteforce")
    one = run_kernel(prms, states.copy(), inputs, dtype, shards=1)
    progress = _Progress()
    three = run_kernel(prms, states.copy(), inputs, dtype, progress=progress, shards=3)
    assert same_decisions(one, brute) and same_decisions(three, brute)
    assert three.stats != one.stats  # three shards really ran apart (other groups, other work)
    # 12 chunks a shard, more when a shard is split for an idle thread (its halted call reports too)
    assert progress.done == len(configs) * len(inputs[0]) and progress.calls >= 3 * 12


def test_a_pinned_call_runs_on_its_cpu_and_restores_the_mask():
    """_on_cpu runs its work on the one CPU given and gives the calling thread its CPU mask back."""
    before = os.sched_getaffinity(0)
    seen = []
    shared_sweep._on_cpu(max(before), lambda: seen.append(os.sched_getaffinity(0)))
    assert seen == [{max(before)}] and os.sched_getaffinity(0) == before


def test_sweep_threads_get_a_cpu_each_only_when_they_match_the_cpus(monkeypatch):
    """One CPU per thread when there are as many threads as allowed CPUs; none otherwise or with MRAC_SWEEP_PIN=0."""
    allowed = sorted(os.sched_getaffinity(0))
    assert shared_sweep.thread_cpus(len(allowed)) == (allowed if len(allowed) > 1 else None)
    assert shared_sweep.thread_cpus(len(allowed) + 1) is None
    monkeypatch.setenv(shared_sweep.PIN_ENV, "0")
    assert shared_sweep.thread_cpus(len(allowed)) is None


def test_sharded_sweep_threads_run_on_cpus_of_their_own(seed_log, seed_config, monkeypatch):
    """In a threaded sweep each thread's shards run on the CPU thread_cpus gives it; the caller's mask comes back."""
    import numba

    work = shared_sweep.ShardQueue.work
    masks = {}

    def recording(queue, *args):
        masks[threading.get_native_id()] = frozenset(os.sched_getaffinity(0))
        return work(queue, *args)

    monkeypatch.setattr(shared_sweep.ShardQueue, "work", recording)
    before = os.sched_getaffinity(0)
    prms, states = parameter_records(threshold_grid(seed_config))
    run_kernel(prms, states, _seed_inputs(seed_log), seed_log.samples.dtype, shards=3)
    cpus = shared_sweep.thread_cpus(numba.get_num_threads())
    expected = {frozenset({c}) for c in cpus} if cpus else {frozenset(before)}
    assert set(masks.values()) == expected and os.sched_getaffinity(0) == before, masks


def test_a_failing_shard_stops_every_shard(seed_log, seed_config, monkeypatch):
    """An error in one shard's thread reaches the caller, and the other shards stop at their next chunk."""
    monkeypatch.setattr(shared_sweep, "CHUNK_STEPS", shared_sweep.BLOCK)
    prms, states = parameter_records(threshold_grid(seed_config))
    progress = _Progress(fail_at=3)
    with pytest.raises(RuntimeError, match="progress failed"):
        run_kernel(prms, states, _seed_inputs(seed_log), seed_log.samples.dtype, progress=progress, shards=3)
    assert progress.calls < 47  # a shard has 47 chunks: no other shard went on to its end


def _split_mid_sweep(prms, states, inputs, dtype, at_block):
    """One shard run to block ``at_block``, where a second thread asking for work halts it and
    takes its second half (ShardQueue, step by step); both halves then run to the end.
    Returns (decisions, the stolen shard, whether members of the stolen half were attached
    to a group at the split, so that its settled states came from group bases)."""
    n, k = len(prms), at_block * shared_sweep.BLOCK
    dec, build = shared_sweep.shard_builder(prms, states, dtype, DECISION_CAPACITY)
    queue = shared_sweep.ShardQueue(build, [(0, n)], len(inputs.y), shared_sweep.BLOCK)
    mine = queue.take()
    assert mine.sweep.run(K.Inputs(*(a[:k] for a in inputs)))
    cut = shared_sweep.split_point(mine.sweep.work.sharing.group_of)
    attached = bool((mine.sweep.work.sharing.group_of[cut:] >= 0).any())
    taken = []
    thief = threading.Thread(target=lambda: taken.append(queue.take()))
    thief.start()
    deadline = time.monotonic() + 30
    while mine.sweep.control[0] == 0 and time.monotonic() < deadline:
        time.sleep(0.001)
    assert not mine.sweep.run(inputs)  # halted where it stood
    mine = queue.split(mine)
    thief.join(30)
    assert (mine.lo, mine.hi, taken[0].hi) == (0, taken[0].lo, n) and n // 3 <= mine.hi <= n - n // 3
    assert taken[0].sweep.run(inputs) and mine.sweep.run(inputs)
    decisions = SweepDecisions(dec.step, dec.kind, dec.reason, dec.count, len(inputs.y), {})
    return decisions, taken[0], attached


@pytest.mark.parametrize("case", ["seed grid", "hybrid"])
def test_a_shard_split_mid_sweep_gives_the_reference_decisions(seed_log, seed_config, fault_logs, recommended, case):
    """A running shard halted at a block start and cut in two (the stolen half's states settled
    from its group bases, the kept half going on with its groups) gives the reference's decisions."""
    if case == "seed grid":
        log, configs = seed_log, threshold_grid(seed_config)
    else:
        log, configs = fault_logs["dropout"], random_configs(recommended, 48, seed=5, hybrid=True)
    prms, states = parameter_records(configs)
    inputs, dtype = K.Inputs(*_seed_inputs(log)), log.samples.dtype
    brute = run_kernel(prms, states.copy(), inputs, dtype, method="bruteforce")
    split, stolen, attached = _split_mid_sweep(prms, states.copy(), inputs, dtype, at_block=20)
    assert (stolen.hi, stolen.start) == (len(configs), 20 * shared_sweep.BLOCK)
    assert attached
    assert same_decisions(split, brute)


@pytest.mark.parametrize(
    "group_of, cut",
    [
        ([0, 0, 1, 1, 2, 2, 3, 3, -1], 4),  # the one cut in the middle third that breaks no group
        ([5, 5, 5, 7, 7, 7, 7, 7, 7], 3),  # off the middle, to keep both groups whole
        ([0, 1, 0, 1, 0, 1], 3),  # every cut breaks both: the middle
        ([-1] * 9, 4),  # no groups: the middle
        ([0, 0], 1),  # two configurations: one each
    ],
)
def test_split_point_breaks_the_fewest_groups(group_of, cut):
    """A shard is cut in its middle third where the fewest groups of two or more have members on both sides."""
    assert shared_sweep.split_point(np.array(group_of, np.int64)) == cut


def test_a_shard_cut_down_drops_the_groups_it_left(seed_log, seed_config):
    """A sweep cut down to its first configuration stops running the bases of groups only the
    others were in (a regroup at its next block), and that configuration keeps its decisions."""
    prms, states = parameter_records(threshold_grid(seed_config))
    inputs, dtype = K.Inputs(*_seed_inputs(seed_log)), seed_log.samples.dtype
    brute = run_kernel(prms[:1], states[:1].copy(), inputs, dtype, method="bruteforce")
    sweep = shared_sweep.SharedSweep(prms, states.copy(), dtype, DECISION_CAPACITY)
    k = 20 * shared_sweep.BLOCK
    sweep.run(K.Inputs(*(a[:k] for a in inputs)))
    assert sweep.work.sharing.state[K.LIVE] > 1
    sweep.keep(1)
    sweep.run(K.Inputs(*(a[: k + shared_sweep.BLOCK] for a in inputs)))
    assert sweep.work.sharing.state[K.LIVE] <= 1
    assert sweep.run(inputs)
    kept = SweepDecisions(*sweep.dec, len(inputs.y), {})
    assert same_decisions(kept, brute)


def _sweep_of(configs, theta):
    """A SharedSweep of ``configs`` before its first block, configuration c's theta[0] set to theta[c]."""
    prms, states = parameter_records(configs)
    states["theta"][:, 0] = theta
    return shared_sweep.SharedSweep(prms, states, sample_dtype(2), 4)


def _regroup(sweep) -> list[int]:
    K.regroup(sweep.work.sharing, sweep.cfg, sweep.work.groups)
    return sweep.work.sharing.group_of.tolist()


def test_regroup_forms_groups_and_merges_groups_on_one_key(seed_config):
    """Detached configurations with one state form a group (free groups in order); live groups
    whose bases come to one state merge into the first."""
    sweep = _sweep_of([seed_config] * 6, [0.5, 0.5, 0.5, 0.7, 0.7, 0.7])
    assert _regroup(sweep) == [0, 0, 0, 1, 1, 1]
    groups = sweep.work.groups
    groups.st_words[1] = groups.st_words[0]
    assert _regroup(sweep) == [0] * 6
    assert sweep.work.sharing.state[K.LIVE] == 1 and sweep.stats["groups_formed"] == 2


def test_regroup_rejoins_and_keeps_actions_apart(seed_config):
    """A detached configuration joins the group of its state, two detached ones on a new state
    form a group, and one whose action parameters differ never shares, whatever its state."""
    other = seed_config.with_overrides({"adaptation.gamma": [3.0, 3.0]})
    sweep = _sweep_of([seed_config] * 5 + [other], [0.5] * 6)
    assert _regroup(sweep) == [0] * 5 + [-1]
    sharing, states = sweep.work.sharing, sweep.cfg.states
    sharing.group_of[2:5] = -1
    states["theta"][3:5, 0] = 0.9
    assert _regroup(sweep) == [0, 0, 0, 1, 1, -1]


def test_regroup_forms_no_group_without_a_free_one(seed_config):
    """Two groups of two use up four configurations' groups: a pair that leaves them for a new
    common state stays detached."""
    sweep = _sweep_of([seed_config] * 4, [0.5, 0.5, 0.7, 0.7])
    assert _regroup(sweep) == [0, 0, 1, 1]
    sweep.work.sharing.group_of[[1, 3]] = -1
    sweep.cfg.states["theta"][[1, 3], 0] = 0.9
    assert _regroup(sweep) == [0, -1, 1, -1]


def test_sweep_through_overflow(seed_log, seed_config):
    """An absurd but in-range measurement overflows theta in every configuration: every member
    rebuilds and takes its own overflow reset, and the decisions stay the reference's."""
    base = seed_config.with_overrides({"monitor.sensor_limit": 1e308, "monitor.plausibility_limit": 1e308})
    configs = threshold_grid(base)
    y, r, u_limit, age, overrun = (np.array(seed_log.samples[n]) for n in ("y", "r", "u_limit", "age", "overrun"))
    y[3000:3002] = 1e300
    prms, states = parameter_records(configs)
    inputs = (y, r, u_limit, age, overrun)
    shared = run_kernel(prms, states.copy(), inputs, seed_log.samples.dtype)
    brute = run_kernel(prms, states.copy(), inputs, seed_log.samples.dtype, method="bruteforce")
    assert same_decisions(shared, brute)
    assert all(3000 in [s for s, _ in brute.of(c)] for c in range(len(configs)))


def test_shared_equals_bruteforce_random_seed(seed_log, seed_config):
    """Same with random weights, normalizers, reset fractions and freeze times."""
    configs = random_configs(seed_config, 60, seed=11)
    assert same_decisions(sweep_log(seed_log, configs), sweep_log(seed_log, configs, method="bruteforce"))


@pytest.mark.parametrize("scenario", ["combined", "dropout", "saturation"])
def test_shared_equals_bruteforce_hybrid(fault_logs, recommended, scenario):
    """Hybrid supervisor (hold, fallback, recovery, sensor-invalid) on fault scenarios: identical decisions."""
    configs = random_configs(recommended, 48, seed=5, hybrid=True)
    log = fault_logs[scenario]
    shared = sweep_log(log, configs)
    brute = sweep_log(log, configs, method="bruteforce")
    assert same_decisions(shared, brute)
    assert set(np.unique(brute.kinds[brute.steps >= 0])) - {0} >= {5}  # fallbacks were exercised


@pytest.mark.parametrize("family", ["bias-regressor", "rls"])
def test_shared_equals_bruteforce_off_the_seed_path(recommended, family):
    """p = 3 (bias regressor) and the RLS law take the kernel's general path: identical
    decisions, and each configuration's resets are shadow replay's."""
    from mrac_telemetry.loop import simulate
    from mrac_telemetry.scenarios import make_scenario
    from replay.run_log import RunLog

    extra = {
        "bias-regressor": {
            "adaptation.regressor": "state_reference_bias",
            "adaptation.gamma": [10.0, 8.0, 2.0],
            "adaptation.lower": [-3.0, 0.2, -1.0],
            "adaptation.upper": [1.0, 3.0, 1.0],
        },
        "rls": {"adaptation.law": "rls"},
    }[family]
    cfg = recommended.with_overrides(extra)
    configs = random_configs(cfg, 24, seed=9, hybrid=True)
    log = RunLog.from_result(simulate(cfg, make_scenario("combined", cfg)))
    shared = sweep_log(log, configs)
    assert same_decisions(shared, sweep_log(log, configs, method="bruteforce"))
    assert shared.stats["light_steps"] > 0
    assert sum(len(shared.reset_steps(i)) for i in range(len(configs))) > 0
    for i in (0, 7, 23):
        assert shared.reset_steps(i) == shadow(log, configs[i]).reset_steps


@given(st.lists(st.lists(st.integers(0, 2), min_size=3, max_size=3), min_size=1, max_size=40), st.booleans())
@settings(max_examples=60, deadline=None)
def test_canonical_rows_exact_under_hash_collisions(rows, collide):
    """Each row's canonical row is the first row equal to it, even when every hash collides."""
    words = np.array(rows, np.uint64)
    hashes = np.zeros(len(words), np.uint64)
    if not collide:
        K.row_hashes(words, hashes)
    canon = np.empty(len(words), np.int64)
    K.canonical_rows(words, hashes, np.argsort(hashes, kind="stable"), canon)
    expected = [next(j for j in range(len(rows)) if rows[j] == rows[i]) for i in range(len(rows))]
    assert canon.tolist() == expected


def test_field_partitions_cover_the_layouts():
    """Every state field is shared, private or scratch, and every parameter is classified."""
    state = set(K.SHARED_FIELDS) | set(K.PRIVATE_FIELDS) | set(K.SCRATCH_FIELDS)
    assert state == set(STATE_DTYPE.names)
    assert not set(K.SHARED_FIELDS) & set(K.PRIVATE_FIELDS)
    classified = set(K.ACTION_FIELDS) | set(K.DECISION_FIELDS) | set(K.SCORE_FIELDS) | set(K.EVENT_ONLY_FIELDS)
    assert classified == set(PARAM_DTYPE.names)
    assert set(K.SEED_GATE_FIELDS) <= set(K.DECISION_FIELDS)
    assert set(K.SEED_COUNTERS) <= set(K.PRIVATE_FIELDS)
    assert set(K.SEED_ALARM_FIELDS) <= set(K.DECISION_FIELDS) - set(K.SEED_GATE_FIELDS)


# the calls with which a supervisor acts: what follows them in their block happens only in
# the member's own full step (its light step is abandoned at the event), so it is not a read
# of a light step
_ACTING_CALLS = {"begin_event", "reset_action", "enter_fallback", "_recover"}


def _function(module, name):
    tree = ast.parse(Path(module.__file__).read_text("utf-8"))
    return next(n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef) and n.name == name)


def _acts(stmt) -> bool:
    return any(isinstance(n, ast.Call) and getattr(n.func, "id", None) in _ACTING_CALLS for n in ast.walk(stmt))


def _light_reads(node, record: str) -> set[str]:
    """Fields of ``record`` used by a supervisor outside the blocks in which it acts."""
    fields: set[str] = set()

    def visit(stmts):
        if any(_acts(s) and not isinstance(s, ast.If) for s in stmts):
            return  # an acting block
        for stmt in stmts:
            if isinstance(stmt, ast.If):
                fields.update(_subscripts(stmt.test, record))
                visit(stmt.body)
                visit(stmt.orelse)
            else:
                fields.update(_subscripts(stmt, record))

    visit(node.body)
    return fields


def _subscripts(node, record: str) -> set[str]:
    return {
        n.slice.value
        for n in ast.walk(node)
        if isinstance(n, ast.Subscript) and getattr(n.value, "id", None) == record and isinstance(n.slice, ast.Constant)
    }


@pytest.mark.parametrize("supervisor", ["_supervise_seed", "_supervise_hybrid"])
def test_supervisors_read_only_private_or_traced_state(supervisor):
    """Before it acts, a supervisor touches only private state, state carried in the base's
    trace, and decision parameters: what a member's light step provides."""
    from mrac_telemetry.kernel import controller

    node = _function(controller, supervisor)
    assert _light_reads(node, "st") <= set(K.PRIVATE_FIELDS) | set(K.SUPERVISOR_SHARED_READS)
    assert _light_reads(node, "q") <= set(K.DECISION_FIELDS) | {"dt"}
    assert _light_reads(node, "st") & set(K.SUPERVISOR_SHARED_READS)  # the walk saw the reads


def test_light_step_copies_the_traced_state():
    """The light step copies exactly SUPERVISOR_SHARED_READS from the trace, which carries
    them, and they are shared state."""
    node = _function(K, "_light_step")
    copied = {
        n.targets[0].slice.value
        for n in ast.walk(node)
        if isinstance(n, ast.Assign) and isinstance(n.targets[0], ast.Subscript) and _subscripts(n.value, "t")
    }
    assert copied == set(K.SUPERVISOR_SHARED_READS)
    assert set(K.SUPERVISOR_SHARED_READS) <= set(K.TRACE_DTYPE.names) & set(K.SHARED_FIELDS)


@pytest.mark.parametrize(
    "dtype",
    [
        np.dtype([("a", "<i4"), ("b", "<i4")]),  # not 64-bit words
        np.dtype({"names": ["a"], "formats": ["<f8"], "offsets": [4], "itemsize": 16}),  # not aligned
    ],
)
def test_word_index_refuses_fields_that_are_not_words(dtype):
    """Rows compare word by word, so a field that is not made of aligned 64-bit words is refused."""
    with pytest.raises(TypeError, match="'a' is not made of aligned 64-bit words"):
        shared_sweep._word_index(dtype, ["a"])


def test_decision_overflow_counted(seed_log, seed_config):
    """Decisions beyond the capacity are counted, not stored."""
    cfg = seed_config.with_overrides(
        {
            "supervisor.score_on": 0.3,
            "supervisor.score_off": 0.29,
            "supervisor.persistence_time": 0.0,
            "supervisor.dwell_time": 0.0,
            "supervisor.freeze_time": 0.0,
        }
    )
    dec = sweep_log(seed_log, [cfg], capacity=4)
    assert dec.counts[0] > 4
    assert (dec.steps[0] >= 0).sum() == 4


# --------------------------------------------------------------------- grid files

GRID_ERRORS = [
    ({}, "grid: expected exactly one of the tables [grid] and [random]"),
    ({"grid": {}, "random": {}}, "grid: expected exactly one of the tables [grid] and [random]"),
    ({"grids": {}}, "grid: unknown key(s) ['grids'] (expected base, grid or random)"),
    ({"grid": {}}, "grid: [grid] lists no parameters"),
    ({"grid": {"supervisor.score_on": []}}, "grid: grid.supervisor.score_on is an empty list"),
    (
        {"grid": {"supervisor.score_on": {"start": 0.5, "stop": 0.7}}},
        "grid: grid.supervisor.score_on needs num or step",
    ),
    ({"grid": {"supervisor.score_on": {"start": 0.5, "num": 3}}}, "grid: grid.supervisor.score_on needs 'stop'"),
    (
        {"grid": {"supervisor.score_on": {"start": 0.5, "stop": 0.7, "num": 0}}},
        "grid: grid.supervisor.score_on.num must be a positive integer (got 0)",
    ),
    (
        {"grid": {"supervisor.score_on": {"start": 0.5, "stop": 0.7, "step": -1}}},
        "grid: grid.supervisor.score_on.step must be > 0 (got -1.0)",
    ),
    (
        {"random": {"seed": 1, "parameters": {"supervisor.score_on": {"low": 0.5, "high": 0.7}}}},
        "grid: random.samples must be a positive integer (got None)",
    ),
    ({"random": {"samples": 3}}, "grid: [random.parameters] lists no parameters"),
    (
        {"random": {"samples": 3, "parameters": {"supervisor.score_on": {"low": 0.7, "high": 0.5}}}},
        "grid: random.parameters.supervisor.score_on: low must be < high (got 0.7, 0.5)",
    ),
    (
        {"random": {"samples": 3, "parameters": {"monitor.weight_error": {"low": 0.0, "high": 1.0, "log": True}}}},
        "grid: random.parameters.monitor.weight_error: log sampling needs low > 0 (got 0.0)",
    ),
    (
        {"random": {"samples": 3, "draws": 2, "parameters": {"supervisor.score_on": [0.6]}}},
        "grid: [random] has unknown key(s) ['draws'] (expected samples, seed, parameters)",
    ),
]


@pytest.mark.parametrize("spec, message", GRID_ERRORS)
def test_grid_errors(seed_config, spec, message):
    """A malformed grid names the table and key."""
    with pytest.raises(ConfigError) as info:
        candidates_from_spec(spec, seed_config)
    assert str(info.value) == message


def test_grid_full_factorial(seed_config):
    """[grid] is the full factorial; range forms expand like linspace/arange, tidied."""
    spec = {
        "grid": {
            "supervisor": {"score_on": {"start": 0.55, "stop": 0.65, "num": 3}},
            "supervisor.dwell_time": {"start": 4.0, "stop": 8.0, "step": 2.0},
        }
    }
    cands = candidates_from_spec(spec, seed_config)
    assert [(c.overrides["supervisor.score_on"], c.overrides["supervisor.dwell_time"]) for c in cands] == [
        (0.55, 4.0),
        (0.55, 6.0),
        (0.55, 8.0),
        (0.6, 4.0),
        (0.6, 6.0),
        (0.6, 8.0),
        (0.65, 4.0),
        (0.65, 6.0),
        (0.65, 8.0),
    ]
    assert cands[4].config.supervisor.score_on == 0.6 and cands[4].config.supervisor.dwell_time == 6.0


def test_grid_invalid_combination_reported(seed_config):
    """A combination the config rules reject is kept with its error, not run."""
    cands = candidates_from_spec({"grid": {"supervisor.score_off": [0.3, 0.7]}}, seed_config)
    assert cands[0].error is None
    assert cands[1].config is None
    on = seed_config.supervisor.score_on
    assert cands[1].error == f"supervisor.score_off must be < supervisor.score_on (got 0.7 >= {on!r})"


def test_grid_unknown_key_reported(seed_config):
    """A misspelled key is a validation error of the candidate, with the suggestion."""
    cands = candidates_from_spec({"grid": {"supervisor.score_onn": [0.7]}}, seed_config)
    assert "unknown key 'supervisor.score_onn'" in cands[0].error


def test_random_search_reproducible(seed_config):
    """[random] draws the same configurations for the same seed, within the bounds."""
    spec = {
        "random": {
            "samples": 20,
            "seed": 9,
            "parameters": {
                "supervisor.score_on": {"low": 0.5, "high": 0.9},
                "monitor.weight_error": {"low": 0.1, "high": 1.0, "log": True},
                "supervisor.reset_strategy": ["soft"],
            },
        }
    }
    a = candidates_from_spec(spec, seed_config)
    b = candidates_from_spec(spec, seed_config)
    assert [c.overrides for c in a] == [c.overrides for c in b]
    vals = [c.overrides["supervisor.score_on"] for c in a]
    assert min(vals) >= 0.5 and max(vals) < 0.9 and len(set(vals)) == 20


def test_load_grid_file(tmp_path):
    """A grid file names its base config; bad TOML is an error naming the file."""
    path = tmp_path / "g.toml"
    path.write_text('base = "recommended"\n[grid]\n"supervisor.score_on" = [0.5, 0.6]\n')
    base, cands = load_grid(path)
    assert base.name == "recommended" and len(cands) == 2
    path.write_text("[grid\n")
    with pytest.raises(ConfigError, match=rf"^{path}: not valid TOML"):
        load_grid(path)


# --------------------------------------------------------------------- scoring


class FakeLog:
    def __init__(self, labels, n=1000, dt=0.01):
        self.labels = tuple(labels)
        self.dt = dt
        self.contiguous = n


def decisions_of(rows, cap=8):
    n = len(rows)
    steps = np.full((n, cap), -1, np.int64)
    kinds = np.zeros((n, cap), np.int32)
    for c, row in enumerate(rows):
        for j, (k, kind) in enumerate(row):
            steps[c, j], kinds[c, j] = k, kind
    counts = np.array([len(r) for r in rows], np.int64)
    return SweepDecisions(steps, kinds, np.zeros_like(kinds, dtype=np.uint32), counts, 1000)


def test_scoring_counts():
    """Justified inside intervene/tolerate, false elsewhere (adapt included), missed and delay."""
    log = FakeLog(
        [
            Label(2.0, 4.0, "bias", "intervene"),
            Label(6.0, 8.0, "weak", "tolerate"),
            Label(8.0, 10.0, "plant", "adapt"),
            Label(5.0, 5.5, "bias2", "intervene"),
        ]
    )
    rows = [
        [(250, 1), (650, 1), (900, 1)],  # in bias (delay 0.5), in tolerate, in adapt (false)
        [(100, 1)],  # before any fault: false, both faults missed
        [(510, 4), (520, 7), (300, 1)],  # freeze in bias2 (delay 0.1), mode change ignored, reset in bias (1.0)
        [],
    ]
    sc = score_decisions(log, decisions_of(rows))
    assert sc["resets"].tolist() == [3, 1, 2, 0]
    assert sc["justified"].tolist() == [2, 0, 2, 0]
    assert sc["false_resets"].tolist() == [1, 1, 0, 0]
    assert sc["missed_faults"].tolist() == [1, 2, 0, 2]
    assert np.allclose(sc["delay_sum"], [0.5, 0.0, 1.1, 0.0])
    assert np.allclose(sc["censored_sum"], [0.5 + 0.5, 2.5, 1.1, 2.5])


def test_unlabelled_log_counts_resets_only():
    """A log without ground truth adds resets but no false/justified counts."""
    sc = score_decisions(FakeLog([]), decisions_of([[(10, 1), (20, 2)]]))
    assert sc["resets"].tolist() == [2]
    assert sc["false_resets"].tolist() == [0] and sc["justified"].tolist() == [0]


def test_baselines():
    """always-fire fires every step; never-fire misses every fault."""
    log = FakeLog([Label(2.0, 4.0, "bias", "intervene"), Label(6.0, 7.0, "weak", "tolerate")])
    always, never = baselines([log])
    assert (always["resets"], always["justified"], always["false_resets"], always["missed_faults"]) == (
        1000,
        300,
        700,
        0,
    )
    assert always["detection_delay_censored"] == 0.0
    assert (never["resets"], never["missed_faults"], never["detection_delay_censored"]) == (0, 1, 2.0)


def test_pareto_small():
    """The front of (false, delay): dominated points are off it, ties with a front point on it."""
    x = np.array([0, 1, 1, 2, 0, 3], float)
    y = np.array([5, 2, 3, 1, 5, 1], float)
    assert pareto_mask(x, y).tolist() == [True, True, False, True, True, False]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 6), st.integers(0, 6)), min_size=1, max_size=30))
def test_pareto_property(points):
    """No front point is dominated; every other point is dominated by a front point."""
    x = np.array([p[0] for p in points], float)
    y = np.array([p[1] for p in points], float)
    mask = pareto_mask(x, y)

    def dominates(i, j):
        return x[i] <= x[j] and y[i] <= y[j] and (x[i] < x[j] or y[i] < y[j])

    n = len(points)
    for j in range(n):
        dominated = any(dominates(i, j) for i in range(n))
        assert mask[j] == (not dominated)


# --------------------------------------------------------------------- end to end


def test_run_sweep_frame_and_parquet(seed_log, python_csv, seed_config, tmp_path):
    """Two logs, a grid: one row per configuration plus baselines; Parquet round trip."""
    on, off = seed_config.supervisor.score_on, seed_config.supervisor.score_off
    grid = {"supervisor.score_on": [0.6, on, 0.7], "supervisor.score_off": [off, 0.68]}
    cands = candidates_from_spec({"grid": grid}, seed_config)
    result = run_sweep([seed_log, python_csv], cands)
    frame = result.frame
    configs = frame[frame["kind"] == "config"]
    assert len(configs) == 4 and len(result.invalid) == 2  # score_off 0.68 >= score_on 0.6 and the seed's
    row = configs[(configs["supervisor.score_on"] == on) & (configs["supervisor.score_off"] == off)].iloc[0]
    assert (row["resets"], row["justified"], row["false_resets"], row["missed_faults"]) == (4, 4, 0, 0)
    assert row["detection_delay"] == pytest.approx(43.30 - 35.0)
    assert set(frame[frame["kind"] == "baseline"]["config"]) == {"always-fire", "never-fire"}
    assert frame["pareto"].any()
    path = result.write_parquet(tmp_path / "r.parquet")
    back = pd.read_parquet(path)
    assert back["resets"].tolist() == frame["resets"].tolist()
    assert len(result.per_log) == 8


def test_run_sweep_no_valid_config(seed_log, seed_config):
    """A sweep whose every combination is invalid is an error naming the first reason."""
    cands = candidates_from_spec({"grid": {"supervisor.score_off": [0.9]}}, seed_config)
    with pytest.raises(ConfigError, match="no valid configuration in the sweep"):
        run_sweep([seed_log], cands)


def test_incompatible_dt(seed_log, seed_config):
    """Configurations must run at the log's dt."""
    with pytest.raises(ConfigError, match="dt = 0.02, the log"):
        sweep_log(seed_log, [seed_config.with_overrides({"dt": 0.02})])

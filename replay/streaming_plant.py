"""The whole verify's plant re-simulation check, carried block by block.

:func:`replay.engine.verify` re-runs the recorded config's closed loop on the recorded
exogenous inputs and compares every plant field bit for bit. Here the same compiled loop
(:func:`mrac_telemetry.kernel.loops.simulate_block`) runs as the recorded blocks arrive: each
block's inputs are copied (one compiled pass, :func:`copy_exo`) into a buffer of one block,
reused, the loop runs over it, and the block's plant fields are compared. A fixed-stride view of
sample messages (:mod:`mrac_telemetry.sinks.mcap_views`) holds those fields with their types, so
the loop reads its rows in place, without the copy. Memory is one block, however long the log.

The loop is driven over the buffer's own indices (0..m), not the log's steps: the kernel reads
``exo[k]`` and writes ``k`` only into the ring record's step and time and into a telemetry-gap
event, none of them compared here (the ring never fills: it holds :data:`STRIDE` records
and is read back after every call of that many steps). The inputs copied field by field in
numpy into a mapping as long as the log, indexed by step and faulted in page by page, cost
0.11 us of the carry's 0.25 per sample (1 kHz log, measured); copy_exo into this buffer costs
a few hundredths.

When the controller replay is known to reproduce every controller field, the closed loop need not run
again: :class:`PlantReplay` runs the plant alone (:func:`mrac_telemetry.kernel.loops.plant_block`) on the
recorded ``u_act`` and compares what it measures (y) and its state, a fifth of the closed loop's cost. Both
halves reproducing their fields is the closed loop reproducing its own (the loop's docstring says why); where
either half differs, that proves nothing about the closed loop's wording, and the caller runs
:class:`PlantCarry` instead (:attr:`PlantReplay.conclusive`).
"""

from __future__ import annotations

from collections import deque
from concurrent.futures import ThreadPoolExecutor, wait
from typing import Any

import numpy as np

from mrac_telemetry.config import Config
from mrac_telemetry.errors import TelemetryError
from mrac_telemetry.kernel._jit import jit
from mrac_telemetry.kernel.buffers import aligned_zeros, place
from mrac_telemetry.kernel.layout import build_plant
from mrac_telemetry.kernel.loops import plant_block, simulate_block
from mrac_telemetry.loop import ControlLoop
from mrac_telemetry.record_layout import EXO_DTYPE
from mrac_telemetry.rings import EVENT_HEAD, EVENT_TAIL, RING_HEAD, RING_TAIL
from mrac_telemetry.sinks.mcap_views import views_of

from .block_compare import as_lanes, compared_span, comparison, first_differing_row, row_differs, view_compared
from .engine import Divergence, _check, first_sample_divergence
from .run_log import PADDING_FIELDS, SIMULATION_FIELDS

PLANT_FIELDS = tuple(f for f in SIMULATION_FIELDS if f not in PADDING_FIELDS)
# what plant_block writes: the measurement and the state (the closed loop's other plant fields are its inputs,
# copied from the very records they are compared with)
PLANT_REPLAY_FIELDS = ("y", "x", "x_actuator", "x_sensor")
STRIDE = 1024  # steps per loop call: the ring of that many records (340 kB) stays in the core's cache
AHEAD = 4  # blocks the caller may run ahead of the carry's own thread (bounded memory)


class _CarriedPlantCheck:
    """What both carried plant checks keep: the simulated plant, the samples the log declares, the step reached,
    the first divergence."""

    def __init__(self, cfg: Config, steps: int, actuator_tau: float, sensor_tau: float):
        self.cfg = cfg
        self.pp, self.ps = place(*build_plant(cfg, actuator_tau, sensor_tau))
        self.steps = max(steps, 1)  # the samples the log declares: more are not re-simulated
        self.k = 0
        self.divergence: Divergence | None = None
        self.too_long = False
        self._stride = np.zeros(2, np.int64)  # the compiled pass's stride where it stopped

    @property
    def open(self) -> bool:
        return not self.too_long and self.divergence is None

    def _admits(self, m: int) -> bool:
        """Whether the next ``m`` samples are checked: the check is open and they are within the declared count."""
        if not self.open or self.k + m > self.steps:
            self.too_long = self.too_long or self.divergence is None
            return False
        return True

    def _diverged(self, recorded: np.ndarray, new: np.ndarray, fields: tuple[str, ...], k0: int) -> bool:
        """Whether ``fields`` of ``new`` differ from ``recorded`` (whose first sample is step ``k0``); the first
        difference becomes :attr:`divergence`."""
        if first_differing_row(recorded, new, fields) < 0:
            return False
        d = first_sample_divergence(recorded, new, fields, len(new), self.cfg.dt)
        k = d.step + k0
        self.divergence = Divergence(k, k * self.cfg.dt, d.signal, d.recorded, d.replayed)
        return True


class PlantCarry(_CarriedPlantCheck):
    """The closed loop of ``cfg`` driven by the recorded inputs, compared block by block."""

    def __init__(self, cfg: Config, steps: int, actuator_tau: float, sensor_tau: float):
        super().__init__(cfg, steps, actuator_tau, sensor_tau)
        self.loop = ControlLoop(cfg)
        # the loop's own ring (telemetry.ring_capacity, 22 MB by default) would be written through
        # from end to end; this one is read back right after each call, while it is still in cache
        self.ring = aligned_zeros(STRIDE, self.loop.sample_dtype)
        self.exo = np.zeros(0, EXO_DTYPE)
        self._pool: ThreadPoolExecutor | None = None
        self._pending: deque = deque()

    def feed(self, rec: np.ndarray) -> None:
        """The next contiguous recorded samples (steps k, k+1, ...)."""
        k0, m = self.k, len(rec)
        if not self._admits(m):
            return
        views = views_of(rec)
        if views is not None:  # a fixed-stride view of sample messages: its rows are the loop's inputs and compared
            self._feed_compiled(rec, rec, view_compared(views, rec, self.ring, PLANT_FIELDS), k0, views)
            self.k += m
            return
        if len(self.exo) < m:
            self.exo = np.zeros(m, EXO_DTYPE)
        copy_exo(rec, self.exo)
        loop = self.loop
        a, b = as_lanes(rec), as_lanes(self.ring)
        if a is not None and b is not None:
            self._feed_compiled(rec, self.exo, (a, b, *compared_span(rec.dtype, PLANT_FIELDS)), k0)
            self.k += m
            return
        i = 0
        while i < m:
            end = min(m, i + STRIDE)
            loop.ring_control[RING_TAIL] = loop.ring_control[RING_HEAD]
            loop.event_control[EVENT_TAIL] = loop.event_control[EVENT_HEAD]  # events are verify's, not this check's
            reached = simulate_block(
                loop.params,
                loop.state,
                self.pp,
                self.ps,
                self.exo,
                i,
                end,
                self.ring,
                loop.ring_control,
                loop.events,
                loop.event_control,
                loop.scratch,
            )
            self._compare(rec, i, reached, k0)
            i = reached
        self.k += m

    def _feed_compiled(self, rec: np.ndarray, exo: np.ndarray, compared: tuple, k0: int, views=None) -> None:
        """The loop on the inputs ``exo`` (rows with the fields of EXO_DTYPE: its own layout, or a view's) and the
        comparison of every stride in one compiled call (:func:`_simulate_compared`; ``compared``:
        :func:`replay.block_compare.row_differs`'s); the stride where a plant field differs is compared again by
        :meth:`_compare`, which says how (on ``rec`` decoded when it is a view of ``views``)."""
        loop = self.loop
        stride = self._stride
        reached = _simulate_compared(
            loop.params,
            loop.state,
            self.pp,
            self.ps,
            exo,
            len(rec),
            self.ring,
            loop.ring_control,
            loop.events,
            loop.event_control,
            loop.scratch,
            (compared, stride),
        )
        if reached < len(rec):  # a stride whose samples the ring does not hold, or that differs
            self._compare(rec if views is None else views.decoded(rec), int(stride[0]), int(stride[1]), k0)

    def submit(self, rec: np.ndarray) -> None:
        """:meth:`feed` on the carry's own thread, at most ``AHEAD`` blocks behind the caller.

        The compiled loop and comparison release the GIL, so the plant re-simulation runs beside
        the controller replay; ``rec`` must not change until :meth:`settle`.
        """
        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="verify-plant")
        self._pending.append(self._pool.submit(self.feed, rec))
        while len(self._pending) > AHEAD:
            self._pending.popleft().result()

    def settle(self) -> None:
        """Wait for every submitted block (raising what the carry raised)."""
        while self._pending:
            self._pending.popleft().result()

    def _compare(self, rec: np.ndarray, i: int, reached: int, k0: int) -> None:
        """The plant fields of rec[i:reached] against what the loop just wrote into its ring (read in place)."""
        ring, control = self.ring, self.loop.ring_control
        tail, head = int(control[RING_TAIL]), int(control[RING_HEAD])
        control[RING_TAIL] = head
        if self.divergence is not None:
            return
        if head - tail != reached - i:
            raise TelemetryError("the plant check's ring dropped samples")  # more steps a call than it holds: a bug
        start = tail & (len(ring) - 1)
        cut = min(head - tail, len(ring) - start)  # the ring wraps after this many
        for lo, new in ((0, ring[start : start + cut]), (cut, ring[: head - tail - cut])):
            if not len(new):
                continue
            if self._diverged(rec[i + lo : i + lo + len(new)], new, PLANT_FIELDS, k0 + i + lo):
                return

    def check(self) -> tuple[Divergence | None, dict[str, Any]]:
        self.settle()
        if self.too_long and self.divergence is None:
            detail = f"not run: the log holds more samples than the {self.steps} it declares"
            return None, {"plant_resimulation": _check(False, None, detail)}
        detail = "every plant field bit-identical" if self.divergence is None else self.divergence.text()
        return self.divergence, {"plant_resimulation": _check(True, self.divergence is None, detail)}

    def close(self) -> None:
        wait(self._pending)  # nothing may still write into the mapping (an error was raised already, or settled)
        self._pending.clear()
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        self.exo = np.zeros(0, EXO_DTYPE)


class PlantReplay(_CarriedPlantCheck):
    """The simulated plant of ``cfg`` driven by the recorded controller outputs, compared block by block.

    The plant half of :class:`PlantCarry`'s check (see the module docstring): its verdict stands for the closed
    loop's only beside a controller replay that reproduced every controller field (:meth:`check`), and it is
    :attr:`conclusive` only then and when it reproduced its own fields, or did not run for the same reason the
    closed loop would not have. Fed in the caller's thread (:meth:`submit` is :meth:`feed`): a fraction of the
    replay's cost, less than a hand-off to another thread.
    """

    def __init__(self, cfg: Config, steps: int, actuator_tau: float, sensor_tau: float):
        super().__init__(cfg, steps, actuator_tau, sensor_tau)
        self.conclusive = True
        self._out: np.ndarray | None = None
        self._fused_control = np.zeros(2, np.int64)

    def feed(self, rec: np.ndarray) -> None:
        """The next contiguous recorded samples (steps k, k+1, ...)."""
        k0, m = self.k, len(rec)
        if not self._admits(m):
            return
        views = views_of(rec)
        out = self._rows(rec.dtype if views is None else views.sample_dtype)
        compared = comparison(rec, views, out, PLANT_REPLAY_FIELDS)
        if compared is None:  # records strided in memory: a stride at a time, compared in numpy
            for i in range(0, m, STRIDE):
                end = min(m, i + STRIDE)
                plant_block(self.pp, self.ps, rec, i, end, out)
                if self._differs(rec, i, end, k0):
                    break
        elif _plant_replayed(self.pp, self.ps, rec, m, out, (compared, self._stride)) < m:
            self._differs(rec if views is None else views.decoded(rec), *(int(v) for v in self._stride), k0)
        self.k += m

    submit = feed

    def fused(self, rec: np.ndarray, views) -> tuple | None:
        """The check of ``rec`` (the next contiguous samples; ``views``: its :class:`WireViews`, None for records)
        in the controller replay's own compiled pass over them (:func:`replay.streaming._replay_compared`): (plant
        parameters, plant state, a record the step writes, how its fields are compared with a recorded row,
        control words [on, the first row that differs or -1]); None when the samples are not checked (the count
        the log declares passed, a divergence found) or are no whole lanes: then :meth:`feed` checks them. After the
        pass, :meth:`fused_done`."""
        if not self._admits(len(rec)):
            return None
        out = self._rows(rec.dtype if views is None else views.sample_dtype)[:1]
        compared = comparison(rec, views, out, PLANT_REPLAY_FIELDS)
        if compared is None:
            return None
        self._fused_control[:] = (1, -1)
        return self.pp, self.ps, out, compared, self._fused_control

    def fused_done(self, rec: np.ndarray, views) -> None:
        """:meth:`fused`'s samples checked: the row that differed (its values still in the step's record) worded."""
        i = int(self._fused_control[1])
        if i >= 0:
            row = rec[i : i + 1] if views is None else views.decoded(rec[i : i + 1])
            if not self._diverged(row, self._out[:1], PLANT_REPLAY_FIELDS, self.k + i):
                raise TelemetryError("the fused plant check saw a difference its wording does not find")  # a bug
        self.k += len(rec)

    def _rows(self, dtype: np.dtype) -> np.ndarray:
        """The records plant_block writes, of ``dtype``."""
        if self._out is None or self._out.dtype != dtype:
            self._out = aligned_zeros(STRIDE, dtype)
        return self._out

    def _differs(self, rec: np.ndarray, i: int, end: int, k0: int) -> bool:
        """Whether the fields plant_block wrote for rec[i:end] (out[:end - i]) differ from the recorded ones."""
        return self._diverged(rec[i:end], self._out[: end - i], PLANT_REPLAY_FIELDS, k0 + i)

    def settle(self) -> None:
        """Nothing runs elsewhere (for the caller's protocol, as :meth:`PlantCarry.settle`)."""

    def check(self, controller: Divergence | None) -> tuple[Divergence | None, dict[str, Any]]:
        """The closed loop's plant check, given the controller replay's first divergence (None: every controller
        field reproduced over every sample); :attr:`conclusive` says whether it is that check's verdict."""
        self.conclusive = controller is None and self.divergence is None
        if not self.conclusive:  # a ran=False check: no report built from it can say REPRODUCED
            return None, {"plant_resimulation": _check(False, None, "undecided: the closed loop must run")}
        if self.too_long:
            detail = f"not run: the log holds more samples than the {self.steps} it declares"
            return None, {"plant_resimulation": _check(False, None, detail)}
        return None, {"plant_resimulation": _check(True, True, "every plant field bit-identical")}

    def close(self) -> None:
        self._out = None


@jit
def _plant_replayed(pp, ps, rec, m, out, compared):
    """:meth:`PlantReplay.feed`'s loop over rec[0:m]: :func:`~mrac_telemetry.kernel.loops.plant_block` a stride
    at a time into ``out``, each stride compared with the recorded rows right after (``compared``: (how a
    recorded row and a row of ``out`` are compared, :func:`replay.block_compare.row_differs`'s; stride)).

    Returns m when every stride matched; else the start of the stride that did not, with stride[:] = (its start,
    its end), for :meth:`PlantReplay._differs` to word.
    """
    rows, stride = compared
    i = 0
    while i < m:
        end = min(m, i + STRIDE)
        plant_block(pp, ps, rec, i, end, out)
        for t in range(end - i):
            if row_differs(rows, i + t, t):
                stride[0] = i
                stride[1] = end
                return i
        i = end
    return m


@jit
def _simulate_compared(params, state, pp, ps, exo, m, ring, rctl, events, ectl, scratch, compared):
    """:meth:`PlantCarry.feed`'s loop over exo[0:m]: :func:`~mrac_telemetry.kernel.loops.simulate_block` a
    stride at a time into ``ring``, each stride's records compared with the recorded rows right after
    (``compared``: (how a recorded row and a ring record are compared, :func:`replay.block_compare.row_differs`'s:
    as 32-bit lanes under masks, or a fixed-stride view's bytes against the ring's; stride), as
    :func:`replay.block_compare.first_differing_row` compares them).

    Returns m when every stride matched; else the start of the stride that did not (the ring holds fewer
    records than steps run, or a record differs), with stride[:] = (its start, the step it reached) and the
    ring's tail left before its records, for :meth:`PlantCarry._compare` to judge and word.
    """
    rows, stride = compared
    size = ring.shape[0]
    i = 0
    while i < m:
        end = min(m, i + STRIDE)
        rctl[RING_TAIL] = rctl[RING_HEAD]
        ectl[EVENT_TAIL] = ectl[EVENT_HEAD]  # events are verify's, not this check's
        reached = simulate_block(params, state, pp, ps, exo, i, end, ring, rctl, events, ectl, scratch)
        tail = rctl[RING_TAIL]
        held = rctl[RING_HEAD] - tail
        same = held == reached - i
        t = 0
        while same and t < held:
            same = not row_differs(rows, i + t, (tail + t) & (size - 1))
            t += 1
        if not same:
            stride[0] = i
            stride[1] = reached
            return i
        rctl[RING_TAIL] = rctl[RING_HEAD]
        i = reached
    return m


@jit
def copy_exo(rec, exo):
    """exo[i]'s fields (:data:`replay.run_log.EXO_FIELDS`, named here: numba needs the names as literals) from rec[i],
    for every row of ``rec``: one compiled pass (tests/replay/test_streaming_passes.py holds it to EXO_FIELDS)."""
    for i in range(rec.shape[0]):
        src, dst = rec[i], exo[i]
        dst["r"] = src["r"]
        dst["bias"] = src["bias"]
        dst["noise"] = src["noise"]
        dst["disturbance"] = src["disturbance"]
        dst["a_p"] = src["a_p"]
        dst["b_p"] = src["b_p"]
        dst["u_limit"] = src["u_limit"]
        dst["age"] = src["age"]
        dst["dropout"] = src["dropout"]
        dst["overrun"] = src["overrun"]
        dst["delay"] = src["delay"]

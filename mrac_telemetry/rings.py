"""The bounded rings between the compiled loop and its consumers: control words and the drain.

A ring is a power-of-two array of records plus an int64 control array; the kernel writes at
the head, a consumer reads up to the head and then moves the tail. Sequence numbers only
grow: record ``seq`` sits in slot ``seq & (capacity - 1)``.
"""

from __future__ import annotations

import numpy as np

# sample ring control words
RING_HEAD = 0  # samples written so far
RING_TAIL = 1  # samples the consumer has released (slots below it may be reused)
RING_GAP_START = 2  # step of the first sample of the gap being counted
RING_GAP_COUNT = 3  # samples dropped in that gap so far (0: no gap open)
RING_DROPPED = 4  # samples dropped in the whole run
RING_CONTROL_WORDS = 5

# input journal control words (a rig's kernel inputs of dropped samples, record_layout.INPUT_DTYPE)
INPUT_HEAD = 0  # inputs journalled so far
INPUT_TAIL = 1  # inputs the writer has taken
INPUT_LOST = 2  # inputs of dropped samples the full journal had no room for (those gaps are unrecoverable)
INPUT_CONTROL_WORDS = 3
#: default journal depth of a recording StepController: 2^20 inputs, 32 MiB, about 2.9 hours of
#: dropped samples at dt = 0.01 (the sample ring's default 65,536 holds 11 minutes)
INPUT_JOURNAL_CAPACITY = 1 << 20

# event ring control words
EVENT_HEAD = 0  # events written so far
EVENT_TAIL = 1  # events drained
EVENT_CONTROL_WORDS = 2


# both rings keep head and tail in the same words, so one drain serves both
assert (EVENT_HEAD, EVENT_TAIL) == (RING_HEAD, RING_TAIL)


def drain(ring: np.ndarray, control: np.ndarray) -> np.ndarray:
    """A copy of the records between the tail and the head (maybe none); the tail moves to the head."""
    tail, head = int(control[RING_TAIL]), int(control[RING_HEAD])
    records = ring[np.arange(tail, head) & (len(ring) - 1)].copy()
    control[RING_TAIL] = head
    return records

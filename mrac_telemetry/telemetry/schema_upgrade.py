"""Samples of an older sample schema version in the current meaning: :func:`upgraded_samples`.

Version 1 had no ``elapsed`` field (widened: NaN, as in every simulated run) and recorded ``dwell`` as the steps since the last reset (COUNT_CAP before the first);
version 2 records the dwell steps still blocking a reset, ``max(0, N_d - since)``, which is
what the kernel computes from the same count. The conversion is exact, so a version 1 log
replays (verify) bit for bit against today's kernel. Every other field means what it meant.
"""

from __future__ import annotations

import numpy as np

from ..config import Config
from ..kernel.layout import sample_count
from ..record_layout import SAMPLE_SCHEMA_VERSION, check_schema_version, widened_samples


def upgraded_samples(samples: np.ndarray, version, config: Config, path: str | None = None) -> np.ndarray:
    """``samples`` read from a log of sample schema ``version`` as the current version holds them.

    LogFormatError (naming ``path``) for a version no reader knows.
    """
    check_schema_version(version, path)
    if version == SAMPLE_SCHEMA_VERSION:
        return samples
    out = widened_samples(samples, version)
    out = out.copy() if out is samples else out
    since = out["dwell"].astype(np.int64)
    n_dwell = sample_count(config.supervisor.dwell_time, config.dt)
    out["dwell"] = np.maximum(0, n_dwell - since)
    return out

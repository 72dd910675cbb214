"""The sample records as columns: :func:`columns_of`, the one naming of :attr:`replay.run_log.RunLog.columns`
and :func:`replay.log_blocks.iter_column_blocks`' blocks."""

from __future__ import annotations

import numpy as np

from mrac_telemetry.errors import ConfigError

PADDING_FIELDS = ("_pad", "_pad2")


def columns_of(samples: np.ndarray) -> dict[str, np.ndarray]:
    """Dict-of-columns view of sample records: one 1-D array per scalar field, vectors split as theta_0, ..."""
    out: dict[str, np.ndarray] = {}
    for name in samples.dtype.names:
        if name in PADDING_FIELDS:
            continue
        col = samples[name]
        if col.ndim == 1:
            out[name] = col
        else:
            for i in range(col.shape[1]):
                out[f"{name}_{i}"] = col[:, i]
    return out


def check_block_size(n) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ConfigError(f"block size must be a positive integer (got {n!r})")
    return int(n)

"""A log file as consecutive blocks of columns, without holding it whole: :func:`iter_column_blocks`.

Each block is a dict of 1-D numpy columns named and typed as :attr:`replay.run_log.RunLog.columns`
(vectors split as ``theta_0``, ``theta_1``, ...). An ``.mcap`` log is read chunk by chunk
(:func:`mrac_telemetry.sinks.mcap_blocks.open_mcap_blocks`): memory is one block and one chunk,
however long the log. Other formats (``.rrd``, seed ``.csv``) are read whole by their reader and
handed out in the same blocks. A damaged log yields its intact samples, and after the pass
:attr:`ColumnBlocks.damage` is the loss statement.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from mrac_telemetry.config import Config
from mrac_telemetry.errors import LogFormatError
from mrac_telemetry.sinks.mcap_blocks import reblock
from mrac_telemetry.sinks.read import log_suffix, resolve_log_path
from mrac_telemetry.telemetry.decoded_log import Damage

from .columns import check_block_size, columns_of
from .loader import load

DEFAULT_BLOCK_SAMPLES = 1 << 16


class ColumnBlocks:
    """One pass over a log's samples as column blocks; ``config``, ``metadata`` known at once;
    ``events``, ``damage`` and ``samples`` (the count) after the pass."""

    def __init__(self, path: str | Path, block_samples: int = DEFAULT_BLOCK_SAMPLES):
        self.block_samples = check_block_size(block_samples)
        self.path = resolve_log_path(path)
        self.samples = 0
        self._done = False
        self._out_of_order = 0
        if log_suffix(self.path) == ".mcap":
            from mrac_telemetry.sinks.mcap_blocks import open_mcap_blocks

            self._source = open_mcap_blocks(self.path)
            self._log = None
            self.config: Config = self._source.config
            self.metadata = self._source.metadata
        else:
            self._source = None
            self._log = load(self.path)
            self.config = self._log.config
            self.metadata = self._log.metadata

    def __iter__(self) -> Iterator[dict[str, np.ndarray]]:
        if self._done:
            raise LogFormatError("the column blocks of this log have been read already", path=str(self.path))
        if self._log is not None:
            chain = [self._log.iter_blocks(self.block_samples)]
        else:
            chain = [self._source.blocks()]
            chain.append(self._in_step_order(chain[-1]))
            chain.append(reblock(chain[-1], self.block_samples))
        try:
            for block in chain[-1]:
                self.samples += len(block)
                yield columns_of(block)
        finally:
            for gen in reversed(chain):  # the reader's decode workers stop before its file is closed
                gen.close()
            self._done = True
            if self._source is not None:
                self._finish()

    def _in_step_order(self, blocks: Iterable[np.ndarray]) -> Iterator[np.ndarray]:
        """Only samples after the last one handed out: a chunk read twice or out of place is left out
        (the reader's step check states it as damage)."""
        last = -1
        for block in blocks:
            steps = block["step"]
            keep = steps > np.maximum.accumulate(np.concatenate(([last], steps[:-1])))
            if not keep.all():
                self._out_of_order += int((~keep).sum())
                block = block[keep]
            if len(block):
                last = int(block["step"][-1])
                yield block

    def _finish(self) -> None:
        source = self._source
        try:
            if source.checks is None:  # the pass stopped early: nothing is known of the rest
                self._events = None
                self._damage = None
                return
            self._events = source.events
            damage = source.damage
            if damage is not None and self._out_of_order:
                damage = Damage(
                    statement=damage.statement
                    + f"; {self._out_of_order} samples out of step order were left out of the blocks "
                    "(read the log whole to have them sorted into place)",
                    bytes_lost=damage.bytes_lost,
                    chunks_lost=damage.chunks_lost,
                    samples_lost=damage.samples_lost,
                    first_bad_offset=damage.first_bad_offset,
                )
            self._damage = damage
        finally:
            source.close()

    def _require_done(self) -> None:
        if not self._done or (self._source is not None and self._events is None):
            raise LogFormatError("the column blocks have not all been read yet", path=str(self.path))

    @property
    def events(self) -> np.ndarray:
        """The recorded events (``record_layout.EVENT_DTYPE``), after the pass."""
        self._require_done()
        return self._log.events if self._log is not None else self._events

    @property
    def damage(self) -> Damage | None:
        """What was lost (None for an intact log), after the pass."""
        self._require_done()
        return self._log.damage if self._log is not None else self._damage

    def close(self) -> None:
        if self._source is not None and not self._done:
            self._source.close()
            self._done = True
            self._events = None


def iter_column_blocks(path: str | Path, block_samples: int = DEFAULT_BLOCK_SAMPLES) -> ColumnBlocks:
    """The samples of the log at ``path`` (a file or run folder) as dicts of numpy columns, ``block_samples``
    rows each (the last may be shorter), in step order; iterate it once. Names and dtypes are
    :attr:`RunLog.columns`'; after the pass, ``.events`` and ``.damage`` (the loss statement of a damaged log).
    """
    return ColumnBlocks(path, block_samples)

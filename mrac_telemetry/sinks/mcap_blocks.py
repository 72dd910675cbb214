"""An mrac-telemetry MCAP log as consecutive sample blocks, chunk by chunk: memory is one
chunk (plus the events), however long the log. :func:`open_mcap_blocks`.

The scan of the data section, the records' meaning, the config and the integrity checks are
the reader's (:mod:`.mcap_reader`), through its block iteration
(:meth:`~.mcap_reader._Reader.iter_sample_blocks`, then
:meth:`~.mcap_reader._Reader.streamed_checks`): samples are handed out per chunk instead of
gathered, event windows are counted, not decoded (verify does not need them). The file's
pages behind the pass are given back as it goes. A file any check finds damaged is not for
this pass (``damaged``): read it whole with :func:`.mcap_reader.read_mcap`, which says what
was lost.
"""

from __future__ import annotations

import contextlib
import json
import mmap
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from ..errors import LogFormatError
from ..record_layout import EV_TELEMETRY_GAP, EVENT_DTYPE
from ..telemetry.log_checks import StepWatch, carries_window, window_kinds
from ..telemetry.schema_upgrade import upgraded_samples
from .mcap_reader import _Reader

RELEASE_BYTES = 16 << 20


def release_pages(buf: mmap.mmap, released: int, upto: int, at_least: int = RELEASE_BYTES) -> int:
    """Give back the mapped pages of ``buf`` in [released, upto) once they span ``at_least`` bytes."""
    end = upto // mmap.PAGESIZE * mmap.PAGESIZE
    if end - released > at_least or (at_least == 0 and end > released):
        buf.madvise(mmap.MADV_DONTNEED, released, end - released)
        return end
    return released


class McapBlocks:
    """``blocks()`` yields sample arrays in file order; after it, ``events``, ``gaps``, ``checks``
    (the reader's integrity checks, run on what went by) and ``damaged``. During it, ``in_sequence``
    says whether every block so far held the steps 0, 1, 2, ... in order (a consumer need not check
    them again)."""

    def __init__(self, path: str | Path, *, window_flags: bool = False, views: bool = False):
        self.path = Path(path)
        try:
            self._file = open(self.path, "rb")
        except OSError as exc:
            raise LogFormatError(f"cannot open: {exc.strerror}", path=str(self.path)) from exc
        if self.path.stat().st_size == 0:
            self._file.close()
            raise LogFormatError("the file is empty", path=str(self.path))
        self._buf = mmap.mmap(self._file.fileno(), 0, access=mmap.ACCESS_READ)
        self._pass: Iterator[np.ndarray] | None = None  # the running blocks() pass
        self._released = 0
        self._reader = _Reader(self.path, self._buf)
        if window_flags:  # each event window's partial flag is kept (the events listing shows it)
            self._reader.window_flags = {}
        self.views = views
        self._reader.crc_by_parts = views  # the decode workers read every chunk's pages: they take the crc's parts
        try:
            with self._unexpected_as_damage():
                self._open()
        except BaseException:
            self.close()  # the reader's crc thread may be reading the mapping
            raise
        self._steps = StepWatch()
        self._span: tuple[int, int] | None = None  # the first and last step read
        self.in_sequence = True  # every block yielded so far held the steps 0, 1, 2, ... one after the other
        self.checks: dict | None = None

    def _open(self) -> None:
        # Each record header read maps the pages around it (the kernel's fault-around): over a
        # long log that is about 90 kB per chunk resident, 1.5 GB for 10 h, unless released.
        self._reader.scanned = self._release
        self._reader.scan()
        self._reader.scanned = None
        self._released = release_pages(self._buf, self._released, self._reader.data_end or 0, 0)
        self._released = 0
        self.metadata = self._reader._run_metadata()
        self.config = self._reader._config(self.metadata)

    def _release(self, offset: int) -> None:
        self._released = release_pages(self._buf, self._released, offset)

    @contextlib.contextmanager
    def _unexpected_as_damage(self):
        """A damage no check anticipated is still the project's error, never a traceback (as read_mcap says it)."""
        try:
            yield
        except LogFormatError:
            raise
        except Exception as exc:
            first_bad = self._reader.first_bad
            where = f" (first damage seen at offset {first_bad})" if first_bad is not None else ""
            raise LogFormatError(
                f"the file is damaged in a way the reader cannot recover from{where}: {type(exc).__name__}: {exc}",
                path=str(self.path),
            ) from exc

    def blocks(self, views: bool | None = None) -> Iterator[np.ndarray]:
        """Samples chunk by chunk (the reader's :meth:`~.mcap_reader._Reader.iter_sample_blocks`); with ``views``
        (default: as opened), a chunk of sample messages only as a view of its bytes (:mod:`.mcap_views`), not
        decoded."""
        self._pass = self._blocks(self.views if views is None else views)
        return self._pass

    def _blocks(self, views: bool) -> Iterator[np.ndarray]:
        with self._unexpected_as_damage():
            version = self._reader.version()
            chunks = self._reader.iter_sample_blocks(lambda head: self._release(head.offset), views)
            try:
                for block, span in chunks:
                    self.in_sequence = self._steps.feed(block["step"], span) and self.in_sequence
                    if len(block):
                        if span is None:
                            span = (int(block["step"][0]), int(block["step"][-1]))
                        self._span = (span[0] if self._span is None else self._span[0], span[1])
                    yield upgraded_samples(block, version, self.config, str(self.path))
            finally:
                chunks.close()  # its workers done and its view of the mapping released, whatever happened
            self.checks = self._reader.streamed_checks(self.metadata, self.config, self._steps)

    @property
    def scenario(self) -> dict:
        """The recorded scenario record, {} when absent or not an object (the integrity checks say why)."""
        try:
            scenario = json.loads(self._reader.metadata.get("mrac.scenario", {}).get("json", "{}"))
        except ValueError:
            return {}
        return scenario if isinstance(scenario, dict) else {}

    @property
    def declared_summary(self) -> dict:
        """The run's summary record as the file states it, before the pass (its values not checked yet)."""
        out = {}
        for key, value in (self._reader.metadata.get("mrac.summary") or {}).items():
            try:
                out[key] = json.loads(value)
            except ValueError:  # the pass's checks state it
                continue
        return out

    @property
    def recorded_scenario(self) -> dict:
        """After the pass: the scenario as the whole-file reader returns it (its labels checked)."""
        self._require_done()
        return self._reader.checked_scenario or {}

    @property
    def window_partial(self) -> list[bool | None]:
        """After a pass opened with ``window_flags``: per event (in index order), its window's partial
        flag (True for a window that was not written, as the whole reader returns it; None for an
        event of a kind the log keeps no windows for, :func:`~..telemetry.log_checks.window_kinds`)."""
        self._require_done()
        flags = self._reader.window_flags or {}
        kinds, _ = window_kinds(self.metadata)
        return [
            flags.get(i, True) if carries_window(kinds, self._reader.events[i]["kind"][0]) else None
            for i in sorted(self._reader.events)
        ]

    @property
    def damage(self):
        """After the pass: the reader's loss statement (:class:`~..telemetry.decoded_log.Damage`), None when intact.

        From the same checks as the whole-file reader's; where they differ, the whole reader
        (which sorts steps out of file order back into place) says more.
        """
        self._require_done()
        meta = self.metadata
        return self._reader.damage(self.samples_read, self._span, self.gaps, meta, meta.get("summary") or {})

    @property
    def samples_read(self) -> int:
        return self._reader.samples_streamed

    @property
    def events(self) -> np.ndarray:
        self._require_done()
        indices = sorted(self._reader.events)
        return np.concatenate([self._reader.events[i] for i in indices]) if indices else np.zeros(0, EVENT_DTYPE)

    @property
    def gaps(self) -> list[tuple[int, int]]:
        return [(int(ev["step"]), int(ev["count"])) for ev in self.events if ev["kind"] == EV_TELEMETRY_GAP]

    @property
    def journalled(self) -> bool:
        """True when the log holds a rig's input journal (``/mrac/inputs``): some samples were dropped."""
        return self._reader.journal is not None

    @property
    def damaged(self) -> bool:
        """True when any integrity check or the scan found a problem (the whole-file reader must judge it)."""
        self._require_done()
        return bool(self._reader.problems) or not self._reader.complete

    def _require_done(self) -> None:
        if self.checks is None:
            raise LogFormatError("the samples have not all been read yet", path=str(self.path))

    def close(self) -> None:
        if self._pass is not None:  # a pass left early (an error in its consumer): its view of the mapping goes first
            self._pass.close()
            self._pass = None
        self._reader.close()
        self._buf.close()
        self._file.close()


def reblock(blocks: Iterable[np.ndarray], n: int) -> Iterator[np.ndarray]:
    """Record arrays of any lengths regrouped into consecutive arrays of exactly ``n`` (the last may be
    shorter); each yielded array is new (the caller may keep it)."""
    buf: np.ndarray | None = None
    fill = 0
    for block in blocks:
        i = 0
        while i < len(block):
            if buf is None:
                buf = np.empty(n, block.dtype)
            take = min(n - fill, len(block) - i)
            buf[fill : fill + take] = block[i : i + take]
            fill += take
            i += take
            if fill == n:
                yield buf
                buf, fill = None, 0
    if buf is not None and fill:
        yield buf[:fill]


def open_mcap_blocks(path: str | Path, *, window_flags: bool = False, views: bool = False) -> McapBlocks:
    """The log at ``path`` ready for one pass of :meth:`McapBlocks.blocks` (``window_flags``: keep
    each event window's partial flag, :attr:`McapBlocks.window_partial`; ``views``: the recorder's chunks
    handed out as views of their bytes, :mod:`.mcap_views`, and the data crc taken by the decode workers,
    :mod:`.data_crc`, which then proves the viewed chunks: their frames' checksums are not computed, so what a
    pass hands out counts only once :attr:`McapBlocks.damaged` is False after it)."""
    return McapBlocks(path, window_flags=window_flags, views=views)

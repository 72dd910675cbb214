"""A clean zstd chunk decompressed into memory its thread keeps: :func:`decompressed_into_scratch`.

``zstandard``'s ``decompress`` returns a new bytes object per chunk: 1 MB of memory the
allocator hands out anew each time, written by zstd and read once by the decoder. Decompressed
by the system's libzstd (through ctypes, without the GIL) into a buffer each thread keeps, the
chunk lands in memory that is still in this core's cache, and the decoder reads it from there.
Measured on the bench's 120k-sample log, one thread, zstd and the compiled decode of every
chunk: 30-35 ms of CPU against 38-45 ms.

This is only a fast path for chunks that prove themselves: data that starts with a zstd frame
(not a skippable one) that states its content size (the chunk header's) and carries its
checksum (libzstd checks it). Anything else -- no libzstd, another compression, a frame
without size or checksum, any error, a size that differs -- gives None, and the reader takes :func:`~.mcap_format.chunk_payload`, which says
what is wrong. Whenever this path succeeds that one returns the same bytes: it decompresses the
first frame only, and libzstd fails on anything after that frame but empty or skippable frames.

The frame's content checksum (xxHash64 of the uncompressed bytes) is a fifth of zstd's time here
(measured on the bench's 56 chunks, one thread: 20.3 ms with it, 16.5 ms without). Once the
data section's crc32 has matched, the compressed bytes are the ones written, and zstd makes the
written content of them: the reader then asks for frames ``proven`` and the checksum is not
computed (libzstd's ZSTD_d_forceIgnoreChecksum). Before that crc is known, or when it failed or
there is none, every frame is checked as before; a proven frame that fails still goes the
ordinary way, which says what is wrong. The streamed pass whose decode workers take that crc in
parts (:mod:`.data_crc`) knows it only at its end: it asks for its viewed chunks unchecked, since
the log counts as intact only once that crc matched (:func:`~.mcap_reader._viewed`). Measured on
the 1 h log (1,653 chunks of 1 MB, one thread): 490 us a chunk with the checksum, 404 without.
"""

from __future__ import annotations

import ctypes
import threading

import numpy as np
import zstandard

from .mcap_format import ChunkHead

_FRAME_MAGIC = b"\x28\xb5\x2f\xfd"
SCRATCH_KEPT = 16 << 20  # a larger chunk (another writer's) goes the ordinary way: a thread keeps at most this
_LIBRARY = "libzstd.so.1"
_UNLOADED = object()
_lib = _UNLOADED
_LOCK = threading.Lock()
_THREAD = threading.local()


def _library():
    """The system's libzstd with the two calls this module makes declared, or None where there is none."""
    global _lib
    if _lib is _UNLOADED:
        with _LOCK:
            if _lib is _UNLOADED:
                try:
                    lib = ctypes.CDLL(_LIBRARY)  # a CDLL call releases the GIL
                    lib.ZSTD_createDCtx.restype = ctypes.c_void_p
                    lib.ZSTD_createDCtx.argtypes = []
                    lib.ZSTD_freeDCtx.restype = ctypes.c_size_t
                    lib.ZSTD_freeDCtx.argtypes = [ctypes.c_void_p]
                    lib.ZSTD_decompressDCtx.restype = ctypes.c_size_t
                    lib.ZSTD_decompressDCtx.argtypes = [
                        ctypes.c_void_p,
                        ctypes.c_void_p,
                        ctypes.c_size_t,
                        ctypes.c_void_p,
                        ctypes.c_size_t,
                    ]
                    lib.ZSTD_DCtx_setParameter.restype = ctypes.c_size_t
                    lib.ZSTD_DCtx_setParameter.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int]
                    lib.ZSTD_isError.restype = ctypes.c_uint
                    lib.ZSTD_isError.argtypes = [ctypes.c_size_t]
                except (OSError, AttributeError):
                    lib = None
                _lib = lib
    return _lib


_IGNORE_CHECKSUM = 1002  # ZSTD_d_forceIgnoreChecksum (ZSTD_d_experimentalParam3, libzstd 1.4.7 on): 1 ignores it


class _Context:
    """This thread's libzstd decompression contexts (one checking each frame's content checksum, one not, when
    libzstd has that parameter) and scratch buffer (freed with the thread)."""

    def __init__(self, lib):
        self.lib = lib
        self.dctx = lib.ZSTD_createDCtx()
        self.unchecked = lib.ZSTD_createDCtx()
        if self.unchecked and lib.ZSTD_isError(lib.ZSTD_DCtx_setParameter(self.unchecked, _IGNORE_CHECKSUM, 1)):
            lib.ZSTD_freeDCtx(self.unchecked)
            self.unchecked = None
        self.scratch = np.empty(0, np.uint8)

    def room(self, size: int) -> np.ndarray:
        if len(self.scratch) < size:
            self.scratch = np.empty(size, np.uint8)
        return self.scratch

    def __del__(self):
        for dctx in (self.dctx, self.unchecked):
            if dctx:
                self.lib.ZSTD_freeDCtx(dctx)


def _context() -> _Context | None:
    context = getattr(_THREAD, "context", None)
    if context is None:
        lib = _library()
        if lib is None:
            return None
        context = _THREAD.context = _Context(lib)
        if not context.dctx:
            return None
    return context


def decompressed_into_scratch(buf, head: ChunkHead, proven: bool = False) -> np.ndarray | None:
    """The uncompressed records of a clean, self-checked zstd chunk as a view of this thread's scratch (valid
    until this thread's next call), or None when this path does not apply or fails (see the module).

    ``proven``: the caller has proved the chunk's compressed bytes are the ones written (the data section's
    crc32 matched): the frame's content checksum is then not computed again (see the module).
    """
    if head.uncompressed_size > SCRATCH_KEPT:
        return None
    return decompressed_into(buf, head, None, proven)


def decompressed_into(buf, head: ChunkHead, out: np.ndarray | None, proven: bool = False) -> np.ndarray | None:
    """:func:`decompressed_into_scratch` into ``out`` (uint8, at least the chunk's uncompressed size; None: this
    thread's scratch): out[:size] when the fast path applies and succeeds, else None (the same conditions)."""
    size, start, length = head.uncompressed_size, head.data_offset, head.data_length
    if head.compression != "zstd" or length < 18 or start + length > len(buf):
        return None
    if out is not None and len(out) < size:
        return None
    if bytes(buf[start : start + 4]) != _FRAME_MAGIC:  # a skippable frame first, or no frame at all
        return None
    if not buf[start + 4] & 0x04:  # no content checksum: the chunk's crc32 proves the bytes, on the ordinary way
        return None
    try:
        stated = zstandard.frame_content_size(bytes(buf[start : start + 18]))
    except zstandard.ZstdError:
        return None
    context = _context() if stated == size else None
    if context is None:
        return None
    out = context.room(size) if out is None else out
    src = np.frombuffer(buf, np.uint8, count=length, offset=start)
    dctx = context.unchecked if proven and context.unchecked else context.dctx
    try:
        got = context.lib.ZSTD_decompressDCtx(dctx, out.ctypes.data, size, src.ctypes.data, length)
    finally:
        del src  # no view of the file may outlive the call: the reader releases its view after the pass
    return out[:size] if got == size else None

"""Software prefetch of the recorded rows a compiled pass is about to read: :func:`prefetch_bytes`.

The streamed verify replays each chunk right after another thread decompressed it, often on the other core: its
lines are in that core's cache, and each row's first read waited for them (the hardware prefetcher does not run far
enough ahead of a pass whose rows each take ~50 ns of arithmetic). Asked a few rows ahead, the lines arrive while the
rows before are replayed: ~10 ns a sample less of the main thread's replay of the 1 h log (D = 2..8 rows measured
alike; 4 kept). A prefetch changes no value: the pass reads what it read.
"""

from __future__ import annotations

import numba
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from mrac_telemetry.kernel._jit import inline_jit

ROWS_AHEAD = 4  # rows prefetched ahead of the one being read
_LINE = 64


@intrinsic
def _prefetch(typingctx, array, start, stop):
    """A read prefetch of every cache line of bytes start .. stop - 1 of ``array``'s data (a line at a time)."""

    def codegen(context, builder, signature, args):
        array_v, start_v, stop_v = args
        data = context.make_array(signature.args[0])(context, builder, array_v).data
        base = builder.bitcast(data, ir.IntType(8).as_pointer())
        i32 = ir.IntType(32)
        fetch = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(ir.VoidType(), [base.type, i32, i32, i32]), "llvm.prefetch.p0"
        )
        with cgutils.for_range_slice(builder, start_v, stop_v, start_v.type(_LINE)) as (at, _):
            builder.call(fetch, [builder.gep(base, [at]), i32(0), i32(3), i32(1)])  # read, keep in all levels, data
        return context.get_dummy_value()

    return types.void(array, types.intp, types.intp), codegen


if numba.config.DISABLE_JIT:

    def prefetch_bytes(rows, fetched: int, row: int) -> int:
        """Plain Python: nothing to prefetch."""
        return fetched

else:

    @inline_jit
    def prefetch_bytes(rows, fetched, row):
        """Prefetch the bytes of ``rows`` (contiguous records) up to the end of row ``row`` + ROWS_AHEAD that are
        not yet (``fetched``: the bytes asked for so far); the new count of bytes asked for."""
        stride = rows.strides[0]
        upto = min(rows.shape[0], row + 1 + ROWS_AHEAD) * stride
        if fetched < upto:
            _prefetch(rows, fetched, upto)
            return upto
        return fetched

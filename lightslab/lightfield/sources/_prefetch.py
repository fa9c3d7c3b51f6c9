"""``prefetch(a, i)``: a software prefetch of ``a[i]`` into every cache level, for numba
kernels (LLVM's ``llvm.prefetch``: read, high locality, data cache).

The batch fetch loops (:mod:`._batch`) run in chunks of passes: addresses, then one random
gather per pass. Without a hint the core starts the next pass's DRAM loads only when that
pass reaches them, at most its fill buffers' worth at a time; prefetching each address as
soon as a pass computes it overlaps those loads with the rest of the pass, so the next
pass mostly hits the cache. A prefetch is a hint: it never faults, and an index outside
``a`` (a sample the bounds test will refuse) only fetches a useless line.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


@intrinsic
def _prefetch(typingctx: Any, arr: Any, idx: Any) -> Any:
    if not isinstance(arr, types.Array) or not isinstance(idx, types.Integer):
        return None
    sig = types.void(arr, idx)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        ary = context.make_array(signature.args[0])(context, builder, args[0])
        ptr = builder.gep(ary.data, [args[1]])
        i8p = ir.IntType(8).as_pointer()
        i32 = ir.IntType(32)
        fnty = ir.FunctionType(ir.VoidType(), [i8p, i32, i32, i32])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "llvm.prefetch.p0")
        # rw = 0 (read), locality = 3 (keep in all levels), cache type = 1 (data)
        builder.call(fn, [builder.bitcast(ptr, i8p), i32(0), i32(3), i32(1)])
        return context.get_dummy_value()

    return sig, codegen


if TYPE_CHECKING:
    def prefetch(arr: Any, idx: Any) -> None:
        """Prefetch element ``idx`` of the array ``arr`` (no bounds test, no effect on the
        program's values); callable in numba kernels only."""
else:
    prefetch = _prefetch

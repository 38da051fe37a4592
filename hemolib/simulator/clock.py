"""A cycle counter readable from numba kernels, for the solver's profile.

:func:`tick` compiles to LLVM's ``readcyclecounter`` (the time-stamp counter on
x86-64, a few nanoseconds per read and a constant rate on current processors;
0 where the target has none). It lets :func:`hemolib.simulator.kernels.run_cycle`
split its own time between the parts of a time step without calling back into
Python; :mod:`hemolib.simulator.profiling` turns the counts into seconds.
"""

from __future__ import annotations

from llvmlite import ir
from numba import types
from numba.extending import intrinsic


@intrinsic
def tick(typingctx):
    """Current value of the processor's cycle counter (int64, arbitrary origin)."""
    def codegen(context, builder, signature, args):
        function = builder.module.declare_intrinsic(
            "llvm.readcyclecounter", fnty=ir.FunctionType(ir.IntType(64), []))
        return builder.call(function, [])

    return types.int64(), codegen

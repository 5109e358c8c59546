"""The MuJoCo control callback ``mjcb_control`` as a cached numba ``cfunc`` (see ``qsim.plant._kernels``; installed
by ``qsim.plant.mujoco_plant.install_callback``).

On import it registers the address of the callback's table (``_kernels._REGISTRY``) under the external
symbol the code below reads, then compiles or loads the callback. Nothing in the machine code depends on
the process (no addresses are baked in), so numba's on-disk cache serves every later process.
"""

from __future__ import annotations

import llvmlite.binding as ll
from llvmlite import ir
from numba import carray, cfunc, types
from numba.extending import intrinsic

from qsim.plant._kernels import _REGISTRY, _ROWS, _SYMBOL, forces

# this process's table, under the name the compiled code reads (before the cfunc below is compiled or loaded)
ll.add_symbol(_SYMBOL, int(_REGISTRY.ctypes.data))

_F64P, _I64P = types.CPointer(types.float64), types.CPointer(types.int64)


@intrinsic
def _registry(typingctx):
    """``int64*`` to the registry: the address of the external symbol ``_SYMBOL`` (resolved at link time)."""

    def codegen(context, builder, signature, args):
        mod = builder.module
        gv = mod.globals.get(_SYMBOL)
        if gv is None:
            gv = ir.GlobalVariable(mod, ir.IntType(64), name=_SYMBOL)
            gv.linkage = "external"
        return builder.bitcast(gv, context.get_value_type(_I64P))

    return _I64P(), codegen


@intrinsic
def _as_f64p(typingctx, addr):
    """An int64 address as ``double*`` (for ``carray``)."""

    def codegen(context, builder, signature, args):
        return builder.inttoptr(args[0], context.get_value_type(_F64P))

    return _F64P(types.int64), codegen


@intrinsic
def _address(typingctx, ptr):
    """A ``void*`` as int64."""

    def codegen(context, builder, signature, args):
        return builder.ptrtoint(args[0], context.get_value_type(types.int64))

    return types.int64(types.voidptr), codegen


@cfunc(types.void(types.voidptr, types.voidptr), error_model="numpy", cache=True)
def control(m, d):
    """``mjcb_control(m, d)``: if (m, d) is a registered plant, write its forces (``_kernels.forces``)."""
    reg = carray(_registry(), (_ROWS, 8))
    ma, da = _address(m), _address(d)
    for i in range(1, reg[0, 0] + 1):
        if reg[i, 1] == da and reg[i, 0] == ma:
            forces(carray(_as_f64p(reg[i, 2]), (11,)), carray(_as_f64p(reg[i, 3]), (10,)),
                   carray(_as_f64p(reg[i, 6]), (4,)), carray(_as_f64p(reg[i, 7]), (14,)),
                   carray(_as_f64p(reg[i, 4]), (10,)), carray(_as_f64p(reg[i, 5]), (4,)))
            return

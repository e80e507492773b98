"""Borrowed array views for compiled kernels: the same memory, no reference count.

Inside numba-compiled code every array is a struct with a pointer to its
*meminfo*, the reference count of the memory it views. Every pass of an array
to another compiled function, every unpacking of a tuple of arrays and every
view taken of it increments and later decrements that count, each an atomic
read-modify-write (``NRT_incref`` / ``NRT_decref``, about 20 cycles here). A
kernel whose Newton step calls a dozen helpers with the factor cache (17
arrays) and the problem data (6) does several hundred of them a step: on a
2×2 QP that was half of a solve's time.

:func:`borrowed` returns a view of the same data, shape and strides whose
meminfo is null, for which both operations are a null test. It is safe for
memory that outlives every use of the view: arrays owned by the Python caller
of the kernel (its arguments) for the duration of the call. A borrowed view
must never be returned to Python or stored beyond the call.
"""

from __future__ import annotations

from typing import Any

from numba.core import cgutils, types
from numba.extending import intrinsic


def _borrow_value(context: Any, builder: Any, ty: types.Type, value: Any) -> Any:
    """LLVM value of ``ty`` equal to ``value`` with every array's meminfo and parent null."""
    if isinstance(ty, types.Array):
        src = context.make_array(ty)(context, builder, value)
        out = context.make_array(ty)(context, builder)
        out.meminfo = cgutils.get_null_value(out.meminfo.type)
        out.parent = cgutils.get_null_value(out.parent.type)
        out.nitems = src.nitems
        out.itemsize = src.itemsize
        out.data = src.data
        out.shape = src.shape
        out.strides = src.strides
        return out._getvalue()
    if isinstance(ty, types.BaseTuple):
        items = [
            _borrow_value(context, builder, t, builder.extract_value(value, i))
            for i, t in enumerate(ty.types)
        ]
        return context.make_tuple(builder, ty, items)
    return value  # a scalar: no reference count


@intrinsic
def borrowed(typingctx: Any, value: types.Type) -> Any:
    """An array, or a (nested) tuple of arrays and scalars, as borrowed views.

    The result has the type of the argument; see the module docstring for
    when it is safe.
    """

    def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
        return _borrow_value(context, builder, sig.args[0], args[0])

    return value(value), codegen

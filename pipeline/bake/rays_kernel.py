"""The compiled packet kernels of :mod:`pipeline.bake.rays` (numba): pack a batch of rays into
``RTCRayHit16`` packets, call ``rtcIntersect16`` on each and unpack the hits, without returning to
Python in between and without the GIL.

Called from Python once per packet through ``ctypes``, the interpreter's part was as long as
Embree's traversal and held the GIL, so two threads traced at about 1.2 threads' rate
(docs/PERFORMANCE.md). Embree's function address is an argument (not a constant of the compiled
code), so the code caches across processes; it is called with four 64-bit integers, which is how
the 64-bit ABIs Embree ships for pass pointers. Imported only by the ray backend; compiled once
and cached next to this file.
"""

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic


@intrinsic
def _call_ptr4(typingctx, fn, a, b, c, d):
    """``((void (*)(void *, void *, void *, void *)) fn)(a, b, c, d)``; addresses as int64."""
    sig = types.void(types.int64, types.int64, types.int64, types.int64, types.int64)

    def codegen(context, builder, signature, args):
        word = ir.IntType(64)
        fnty = ir.FunctionType(ir.VoidType(), [word, word, word, word])
        builder.call(builder.inttoptr(args[0], fnty.as_pointer()), list(args[1:]))
        return context.get_dummy_value()

    return sig, codegen


@numba.njit(cache=True, nogil=True)
def intersect_packets(fn, valid, scene, base, count, stride):
    """Call ``fn(valid, scene, base + i * stride, NULL)`` for packets ``0 <= i < count`` (int64 addresses)."""
    for i in range(count):
        _call_ptr4(fn, valid, scene, base + i * stride, numba.int64(0))


_INVALID = np.uint32(0xFFFFFFFF)  # RTC_INVALID_GEOMETRY_ID


@numba.njit(cache=True, nogil=True)
def trace_slots(fn, valid, scene, packet, o, d, tfar, slots, s0, s1, t_out, prim_out, uv_out):
    """Trace the packets of lane slots ``s0 <= s < s1`` (multiples of 16) through one reused
    ``RTCRayHit16`` buffer, and write each ray's answer.

    ``slots[s]`` is the ray in lane slot ``s`` (-1: an empty lane, traced at the origin along +z
    with ``tfar = -1``, hitting nothing): exactly the packets ``rays._DirectScene.trace`` builds
    from lanes laid out that way, so the answers are the same to the bit. An empty ``slots``
    means ray ``s`` in slot ``s`` (rays in order, the last packet padded).

    Parameters
    ----------
    fn, valid, scene : int
        Addresses of ``rtcIntersect16``, of the 16 valid flags (all -1) and of the scene.
    packet : (21, 16) float32, 64-byte aligned
        Work buffer, rows as ``rays._ORG_X`` ...
    o, d : (3, k) float32
    tfar : (k,) float32
    slots : (n,) int64, or (0,): in order
    t_out : (k,) float32
        Hit distance, inf where missed (written).
    prim_out : (k,) int64
        Hit face, -1 where missed (written).
    uv_out : (2, k) float32
        Barycentrics of the hit, 0 where missed (written).
    """
    ints = packet.view(np.uint32)
    addr = packet.ctypes.data
    k = len(tfar)
    ordered = len(slots) == 0
    for j in range(16):  # the ray fields Embree never writes
        packet[3, j] = 0.0  # tnear
        packet[7, j] = 0.0  # time
        ints[9, j] = _INVALID  # mask: every bit
        ints[10, j] = 0  # id
        ints[11, j] = 0  # flags
    for base in range(s0, s1, 16):
        for j in range(16):
            r = (base + j if base + j < k else -1) if ordered else slots[base + j]
            if r >= 0:
                packet[0, j] = o[0, r]
                packet[1, j] = o[1, r]
                packet[2, j] = o[2, r]
                packet[4, j] = d[0, r]
                packet[5, j] = d[1, r]
                packet[6, j] = d[2, r]
                packet[8, j] = tfar[r]
            else:
                packet[0, j] = 0.0
                packet[1, j] = 0.0
                packet[2, j] = 0.0
                packet[4, j] = 0.0
                packet[5, j] = 0.0
                packet[6, j] = 1.0
                packet[8, j] = -1.0
            ints[18, j] = _INVALID  # geomID
            ints[19, j] = _INVALID  # instID
        _call_ptr4(fn, valid, scene, addr, numba.int64(0))
        for j in range(16):
            r = (base + j if base + j < k else -1) if ordered else slots[base + j]
            if r < 0:
                continue
            if ints[18, j] == _INVALID:
                t_out[r] = np.inf
                prim_out[r] = -1
                uv_out[0, r] = 0.0
                uv_out[1, r] = 0.0
            else:
                t_out[r] = packet[8, j]
                prim_out[r] = ints[17, j]
                uv_out[0, r] = packet[15, j]
                uv_out[1, r] = packet[16, j]

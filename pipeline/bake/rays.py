"""Ray casting backend: Embree 4, called directly in 16-ray packets, on every core.

Two ways in, same answers:

* **direct** (default): Embree's C API through ``ctypes``, using the ``libembree4`` that the
  ``embreex`` wheel ships. The high-poly's arrays are shared with Embree (no copy), the BVH is
  built by Embree's own threads, and rays go in coherent 16-ray packets (``rtcIntersect16``).
  A compiled loop (``trace_slots`` of :mod:`pipeline.bake._kernels`, Cython) calls Embree on every
  packet of a batch without the GIL (``trace_legs``: the bake's outward and inward legs, each
  packet's two in a row), so one Python thread per core traces at Embree's own rate (the
  interpreter, calling packet by packet through ``ctypes``, halved it and held the GIL between
  calls: ``PARALLAX_RAYS=ctypes`` still does that, and does where the extension was not built). The
  library's major version and the packet layout are checked once per process on a one-triangle
  scene before the backend is used.
* **embreex**: the ``embreex`` extension's ``EmbreeScene.run`` (one ray at a time), used when
  the library cannot be found or fails the check (e.g. a future layout change).

Both build the scene ROBUST (Embree's watertight traversal and triangle test: without it, packet
rays slipped between the triangles of the bumped icosphere) and return, per ray, the nearest hit
with ``0 <= t <= tfar``. Hit distances of the two agree to float32 rounding (packets and single
rays take different code paths), hit faces exactly.
"""

from __future__ import annotations

import ctypes
import glob
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from itertools import repeat
from types import ModuleType

import numpy as np

from pipeline.errors import UserError

BATCH = 1 << 16  # rays per work item: bounds the packet buffer (1344 B / 16 rays), feeds every thread

_INVALID = 0xFFFFFFFF  # RTC_INVALID_GEOMETRY_ID
# RTCRayHit16 (rtcore_ray.h, Embree 4): 64-byte rows of 16 lanes; hit rows after the 12 ray rows.
# instID (and instPrimID where compiled in) take the last rows: 21 rows cover both layouts.
_ORG_X, _ORG_Y, _ORG_Z, _TNEAR, _DIR_X, _DIR_Y, _DIR_Z, _TIME, _TFAR, _MASK, _ID, _FLAGS = range(12)
_NG_X, _NG_Y, _NG_Z, _U, _V, _PRIM, _GEOM, _INST = range(12, 20)
_ROWS = 21
_PACKET_BYTES = _ROWS * 64
_RTC_FORMAT_UINT3, _RTC_FORMAT_FLOAT3 = 0x5003, 0x9003
_RTC_BUFFER_TYPE_INDEX, _RTC_BUFFER_TYPE_VERTEX = 0, 1
_RTC_GEOMETRY_TYPE_TRIANGLE = 0
_RTC_BUILD_QUALITY_MEDIUM = 1
_RTC_SCENE_FLAG_ROBUST = 1 << 2
_RTC_DEVICE_PROPERTY_VERSION_MAJOR = 1

_library = None  # the checked ctypes library, False once it failed
_INIT_LOCK = threading.RLock()
_KERNEL_LOCK = threading.Lock()
_kernel = None  # the compiled packet kernels (pipeline.bake._kernels), False where not built


THREADS_ENV = "PARALLAX_THREADS"
"""Environment variable capping the bake's threads (``parallax batch`` sets it on its workers so
that several bakes share the cores without oversubscribing them)."""


def available_cpus() -> int:
    """Cores this process may run on (its CPU affinity where the OS tells, else all), capped by
    ``$PARALLAX_THREADS`` when that is a positive integer.
    """
    try:
        cores = max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    cap = os.environ.get(THREADS_ENV, "").strip()
    return min(cores, int(cap)) if cap.isdigit() and int(cap) > 0 else cores


class RayScene:
    """A static triangle scene for nearest-hit queries.

    Parameters
    ----------
    positions : (n, 3) float
    faces : (m, 3) int
    threads : int, optional
        Parallel tracing threads (default: :func:`available_cpus`).
    batch : int
        Rays per work item.
    backend : {None, 'direct', 'embreex'}
        None: 'direct' when the Embree library passes its check, else 'embreex'.
    """

    def __init__(
        self,
        positions: np.ndarray,
        faces: np.ndarray,
        threads: int | None = None,
        batch: int = BATCH,
        backend: str | None = None,
    ) -> None:
        self.threads = threads or available_cpus()
        self.batch = int(batch)
        self.n_faces = len(faces)
        self.rays_cast = 0
        self._lock = threading.Lock()
        lib = _direct_library() if backend in (None, "direct") else None
        if backend == "direct" and lib is None:
            raise UserError("the Embree 4 library of the embreex wheel could not be loaded")
        self._impl = _DirectScene(lib, positions, faces) if lib is not None else _EmbreexScene(positions, faces)
        self.backend = "direct" if lib is not None else "embreex"

    def intersect(
        self,
        origins: np.ndarray,
        directions: np.ndarray,
        tfar: np.ndarray | float,
        groups: np.ndarray | None = None,
        threads: int | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest hit of each ray with ``0 <= t <= tfar``.

        Parameters
        ----------
        origins, directions : (k, 3) float
            Directions need not be unit; ``t`` is in units of their length.
        tfar : (k,) float or float
            A ray with ``tfar < 0`` is an empty segment: it hits nothing and is not counted in
            ``rays_cast`` (the bake pads its packets with such rays).
        groups : (k,) int, optional
            Non-decreasing group labels (the bake passes each ray's sample row): every group
            starts a new packet, so a ray's packet neighbours, and with them its answer in the
            rare exact ties between triangles, do not depend on how the caller splits its rays
            into calls (tiles).
        threads : int, optional
            Tracing threads for this call (default ``self.threads``; 1 when the caller is one
            of several threads itself).

        Returns
        -------
        t : (k,) float32
            Hit distance, ``inf`` where the ray missed.
        face : (k,) int64
            Hit face, -1 where missed.
        uv : (k, 2) float32
            Embree barycentrics: hit = (1 - u - v) * p0 + u * p1 + v * p2.
        """
        k = len(origins)
        o = np.asarray(origins, dtype=np.float32).T  # (3, k) planes: views of planar callers' data
        d = np.asarray(directions, dtype=np.float32).T
        tf = np.broadcast_to(np.asarray(tfar, dtype=np.float32), (k,))
        threads = self.threads if threads is None else threads
        kernel = _compiled_kernel() if self.backend == "direct" else None
        if kernel is not None:
            t, prim, uv = self._intersect_compiled(kernel, o, d, tf, groups, threads)
        else:
            t, prim, uv = self._intersect_python(o, d, tf, groups, threads)
        cast = int(np.count_nonzero(tf >= 0))
        with self._lock:
            self.rays_cast += cast  # rays with tfar < 0 are empty segments (packet padding)
        return t, prim, uv.T

    def intersect_legs(
        self,
        origins: np.ndarray,
        directions: np.ndarray,
        tfar: np.ndarray,
        keep: np.ndarray,
        back: np.float32,
        out: tuple[np.ndarray, ...] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The bake's two legs of each sample's ray, on the calling thread: out along ``d`` up to
        ``tfar``, then in along ``-d`` up to ``min(back, t_out)`` where ``keep`` (an empty segment
        elsewhere); the answers of :meth:`intersect` on each leg, rays in order, to the bit.

        Parameters
        ----------
        origins, directions : (3, k) float32
            Planes (C-contiguous rows avoid a copy).
        tfar : (k,) float32
            The outward leg's ends (< 0: an empty segment).
        keep : (k,) bool
            Samples whose inward leg is traced.
        back : float32
        out : tuple, optional
            Arrays to write the answers into (a caller's buffers, reused from call to call: no
            fresh pages to fault in): ``ta``, ``fa``, ``uva`` (2, k) with contiguous rows, ``tb``,
            ``fb``, ``uvb``, of the dtypes returned.

        Returns
        -------
        ta, fa, uva, tb, fb, uvb
            :meth:`intersect`'s ``t`` (k,) float32, ``face`` (k,) int64 and ``uv`` (k, 2) float32
            of the outward leg, then of the inward one (views of ``out`` where given).
        """
        k = len(tfar)
        if out is None:
            out = (
                np.empty(k, dtype=np.float32),
                np.empty(k, dtype=np.int64),
                np.empty((2, k), dtype=np.float32),
                np.empty(k, dtype=np.float32),
                np.empty(k, dtype=np.int64),
                np.empty((2, k), dtype=np.float32),
            )
        ta, fa, uva, tb, fb, uvb = out
        kernel = _compiled_kernel() if self.backend == "direct" else None
        if kernel is None:  # while the kernel loads, or without it: two calls, the same answers
            o, d = np.asarray(origins).T, np.asarray(directions).T
            for dst, src in zip((ta, fa, uva.T), self.intersect(o, d, tfar, threads=1)):
                dst[...] = src
            tf_in = np.where(keep, np.minimum(back, ta), -1.0)
            for dst, src in zip((tb, fb, uvb.T), self.intersect(o, -d, tf_in, threads=1)):
                dst[...] = src
            return ta, fa, uva.T, tb, fb, uvb.T
        impl = self._impl
        cast = kernel.trace_legs(
            impl.lib.intersect16_address,
            impl._valid.ctypes.data,
            impl.scene,
            _thread_packet(),
            np.ascontiguousarray(origins, dtype=np.float32),
            np.ascontiguousarray(directions, dtype=np.float32),
            np.ascontiguousarray(tfar, dtype=np.float32),
            np.ascontiguousarray(keep, dtype=bool).view(np.uint8),
            np.float32(back),
            ta,
            fa,
            uva,
            tb,
            fb,
            uvb,
        )
        with self._lock:
            self.rays_cast += cast  # rays with tfar < 0 are empty segments (packet padding)
        return ta, fa, uva.T, tb, fb, uvb.T

    def _intersect_compiled(self, kernel, o, d, tf, groups, threads):
        """Packing, tracing and unpacking in compiled code (pipeline.bake._kernels), no GIL."""
        k = len(tf)
        if groups is None:  # rays in order, 16 a packet
            n = (k + 15) // 16 * 16
            slots = np.zeros(0, dtype=np.int64)
        else:
            lane = packet_lanes(groups, k)
            n = (int(lane[-1]) + 16) // 16 * 16 if k else 0
            slots = np.full(n, -1, dtype=np.int64)  # the ray in each lane slot (-1: an empty lane)
            slots[lane] = np.arange(k)
        t = np.empty(k, dtype=np.float32)
        prim = np.empty(k, dtype=np.int64)
        uv = np.empty((2, k), dtype=np.float32)
        impl = self._impl
        step = max(16, self.batch - self.batch % 16)

        def run(s):
            packet = _aligned(_PACKET_BYTES).view(np.float32).reshape(_ROWS, 16)
            kernel.trace_slots(
                impl.lib.intersect16_address,
                impl._valid.ctypes.data,
                impl.scene,
                packet,
                o,
                d,
                tf,
                slots,
                s,
                min(n, s + step),
                t,
                prim,
                uv,
            )

        starts = range(0, n, step)
        if threads > 1 and n > step:
            with ThreadPoolExecutor(threads) as pool:
                list(pool.map(run, starts))
        else:
            for s in starts:
                run(s)
        return t, prim, uv

    def _intersect_python(self, o, d, tf, groups, threads):
        """Packets packed by numpy and called one by one through ctypes (or embreex's own loop)."""
        k = len(tf)
        lane = None
        if groups is not None:
            # every group starts a packet: rays into padded lane order (empty lanes: tfar -1 < tnear)
            lane = packet_lanes(groups, k)
            n_lanes = (int(lane[-1]) + 16) // 16 * 16 if k else 0
            lanes = np.zeros((7, n_lanes), dtype=np.float32)
            lanes[5] = 1.0
            lanes[6] = -1.0
            lanes[0:3, lane], lanes[3:6, lane], lanes[6, lane] = o, d, tf
            o, d, tf = lanes[0:3], lanes[3:6], lanes[6]
        n = o.shape[1]
        t = np.empty(n, dtype=np.float32)
        prim = np.empty(n, dtype=np.int32)
        uv = np.empty((2, n), dtype=np.float32)
        step = max(16, self.batch - self.batch % 16)

        def run(s):
            e = min(n, s + step)
            self._impl.trace(o[:, s:e], d[:, s:e], tf[s:e], t[s:e], prim[s:e], uv[:, s:e])

        starts = range(0, n, step)
        if threads > 1 and n > step:
            with ThreadPoolExecutor(threads) as pool:  # the tracing calls release the GIL
                list(pool.map(run, starts))
        else:
            for s in starts:
                run(s)
        if lane is not None:
            t, prim, uv = t[lane], prim[lane], uv[:, lane]
        prim = prim.astype(np.int64)
        miss = prim < 0
        t[miss] = np.inf
        uv[:, miss] = 0.0
        return t, prim, uv


def packet_lanes(groups: np.ndarray | None, k: int) -> np.ndarray:
    """Lane of each ray when every group starts on a 16-lane packet boundary.

    Parameters
    ----------
    groups : (k,) int, non-decreasing, or None (one group)

    Returns
    -------
    (k,) int64
    """
    if groups is None or k == 0:
        return np.arange(k, dtype=np.int64)
    groups = np.asarray(groups)
    start = np.flatnonzero(np.r_[True, groups[1:] != groups[:-1]])
    count = np.diff(np.r_[start, k])
    padded = count + (-count) % 16
    base = np.cumsum(padded) - padded
    return np.arange(k, dtype=np.int64) + np.repeat(base - start, count)


# ------------------------------------------------------------------------------------- direct


_PACKETS = threading.local()


def _thread_packet():
    """The calling thread's (21, 16) float32 packet buffer, 64-byte aligned, made once and reused."""
    packet = getattr(_PACKETS, "packet", None)
    if packet is None:
        packet = _PACKETS.packet = _aligned(_PACKET_BYTES).view(np.float32).reshape(_ROWS, 16)
    return packet


def _aligned(nbytes, align=64):
    raw = np.empty(nbytes + align, dtype=np.uint8)
    off = (-raw.ctypes.data) % align
    return raw[off : off + nbytes]


class _DirectScene:
    def __init__(self, lib, positions, faces):
        self.lib = lib
        n = len(positions)
        # Embree reads vertices with 16-byte loads: one spare vertex after the last
        self._vertices = np.zeros((n + 1, 3), dtype=np.float32)
        self._vertices[:n] = positions
        self._faces = np.ascontiguousarray(faces, dtype=np.uint32)
        self.scene = _build_scene(lib, self._vertices, n, self._faces)
        self.scene_ptr = ctypes.c_void_p(self.scene)
        self._valid = _aligned(64).view(np.int32)
        self._valid[:] = -1
        self._valid_ptr = ctypes.c_void_p(self._valid.ctypes.data)

    def trace(self, o, d, tfar, t_out, prim_out, uv_out):
        """Trace rays given as planes: ``o``, ``d`` (3, k), ``tfar`` (k,); into the outputs."""
        k = len(tfar)
        npk = (k + 15) // 16
        full = k // 16
        buf = _aligned(npk * _PACKET_BYTES).view(np.float32).reshape(npk, _ROWS, 16)
        ints = buf.view(np.uint32)
        rows = buf.transpose(1, 0, 2)  # (row, packet, lane) views
        rows[_ORG_X : _ORG_Z + 1, :full] = o[:, : 16 * full].reshape(3, full, 16)
        rows[_DIR_X : _DIR_Z + 1, :full] = d[:, : 16 * full].reshape(3, full, 16)
        rows[_TFAR, :full] = tfar[: 16 * full].reshape(full, 16)
        if full < npk:  # a partial last packet: its empty lanes trace tfar -1 < tnear, hitting nothing
            rest = k - 16 * full
            rows[_ORG_X : _ORG_Z + 1, full] = 0.0
            rows[_DIR_X : _DIR_Z + 1, full] = np.array([[0.0], [0.0], [1.0]], np.float32)
            rows[_TFAR, full] = -1.0
            rows[_ORG_X : _ORG_Z + 1, full, :rest] = o[:, 16 * full :]
            rows[_DIR_X : _DIR_Z + 1, full, :rest] = d[:, 16 * full :]
            rows[_TFAR, full, :rest] = tfar[16 * full :]
        rows[_TNEAR] = 0.0
        rows[_TIME] = 0.0
        ints[:, _MASK, :] = _INVALID
        ints[:, _ID : _FLAGS + 1, :] = 0
        ints[:, _GEOM, :] = _INVALID
        ints[:, _INST, :] = _INVALID
        # one ctypes call per packet; map() over prebuilt pointer objects keeps the Python cost per
        # call at ~0.3 us (about the 16 rays' traversal), under the GIL
        base = buf.ctypes.data
        packets = map(ctypes.c_void_p, range(base, base + npk * _PACKET_BYTES, _PACKET_BYTES))
        for _ in map(
            self.lib.intersect16, repeat(self._valid_ptr, npk), repeat(self.scene_ptr, npk), packets, repeat(None, npk)
        ):
            pass
        t_out[:] = rows[_TFAR].reshape(-1)[:k]
        prim_out[:] = ints[:, _PRIM, :].reshape(-1)[:k]
        prim_out[ints[:, _GEOM, :].reshape(-1)[:k] == _INVALID] = -1
        uv_out[0] = rows[_U].reshape(-1)[:k]
        uv_out[1] = rows[_V].reshape(-1)[:k]

    def __del__(self):
        scene, self.scene = getattr(self, "scene", None), None
        if scene:
            self.lib.rtcReleaseScene(scene)


def _build_scene(lib, vertices, n_vertices, faces):
    scene = lib.rtcNewScene(lib.device)
    # robust traversal and intersection: without it, packet rays slip through edges between
    # triangles that single rays hit (seen on the bumped icosphere)
    lib.rtcSetSceneFlags(scene, _RTC_SCENE_FLAG_ROBUST)
    lib.rtcSetSceneBuildQuality(scene, _RTC_BUILD_QUALITY_MEDIUM)
    geom = lib.rtcNewGeometry(lib.device, _RTC_GEOMETRY_TYPE_TRIANGLE)
    lib.rtcSetSharedGeometryBuffer(
        geom, _RTC_BUFFER_TYPE_VERTEX, 0, _RTC_FORMAT_FLOAT3, vertices.ctypes.data, 0, 12, n_vertices
    )
    lib.rtcSetSharedGeometryBuffer(
        geom, _RTC_BUFFER_TYPE_INDEX, 0, _RTC_FORMAT_UINT3, faces.ctypes.data, 0, 12, len(faces)
    )
    lib.rtcCommitGeometry(geom)
    lib.rtcAttachGeometry(scene, geom)
    lib.rtcReleaseGeometry(geom)
    lib.rtcCommitScene(scene)
    return scene


def _library_candidates():
    try:
        import embreex
    except ImportError:
        return []
    pkg = os.path.dirname(os.path.abspath(embreex.__file__))
    site = os.path.dirname(pkg)
    found = []
    for pattern in (
        os.path.join(site, "embreex.libs", "libembree4*"),
        os.path.join(pkg, ".dylibs", "libembree4*"),
        os.path.join(site, "embreex.libs", "embree4*.dll"),
        os.path.join(pkg, "embree4*.dll"),
    ):
        found += sorted(glob.glob(pattern))
    return found


def _load(path):
    lib = ctypes.CDLL(path)
    vp, ci, cu, sz = ctypes.c_void_p, ctypes.c_int, ctypes.c_uint, ctypes.c_size_t
    sigs = {
        "rtcNewDevice": (vp, [ctypes.c_char_p]),
        "rtcGetDeviceProperty": (ctypes.c_ssize_t, [vp, ci]),
        "rtcNewScene": (vp, [vp]),
        "rtcSetSceneBuildQuality": (None, [vp, ci]),
        "rtcSetSceneFlags": (None, [vp, ci]),
        "rtcNewGeometry": (vp, [vp, ci]),
        "rtcSetSharedGeometryBuffer": (None, [vp, ci, cu, ci, vp, sz, sz, sz]),
        "rtcCommitGeometry": (None, [vp]),
        "rtcAttachGeometry": (cu, [vp, vp]),
        "rtcReleaseGeometry": (None, [vp]),
        "rtcCommitScene": (None, [vp]),
        "rtcReleaseScene": (None, [vp]),
        "rtcIntersect16": (None, [vp, vp, vp, vp]),
    }
    for name, (res, args) in sigs.items():
        fn = getattr(lib, name)
        fn.restype, fn.argtypes = res, args
    # the per-packet call without argument conversion: every argument is a c_void_p or None
    lib.intersect16 = lib["rtcIntersect16"]
    lib.intersect16.restype = None
    lib.intersect16_address = ctypes.cast(lib["rtcIntersect16"], ctypes.c_void_p).value
    lib.device = lib.rtcNewDevice(None)
    if not lib.device or lib.rtcGetDeviceProperty(lib.device, _RTC_DEVICE_PROPERTY_VERSION_MAJOR) != 4:
        return None
    return lib


def _test_scene(lib):
    """One triangle and 20 rays (a full packet and a partial one), traced the ctypes way.

    Returns the scene, the rays' planes ``o``, ``d``, ``tfar``, their x, and the answers."""
    scene = _DirectScene(lib, np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32), np.array([[0, 1, 2]]))
    k = 20
    x = np.linspace(0.05, 0.6, k, dtype=np.float32)
    o = np.stack([x, np.full(k, 0.2, np.float32), np.full(k, 2.0, np.float32)])
    d = np.zeros((3, k), np.float32)
    d[2] = -0.5
    tfar = np.full(k, 10.0, np.float32)
    tfar[3] = 1.0  # too short to reach the plane (t = 4)
    t, prim, uv = np.empty(k, np.float32), np.empty(k, np.int32), np.empty((2, k), np.float32)
    scene.trace(o, d, tfar, t, prim, uv)
    return scene, (o, d, tfar), x, (t, prim, uv)


def _self_test(lib):
    """One triangle, a packet of rays with known answers: the layout assumptions hold."""
    _, _, x, (t, prim, uv) = _test_scene(lib)
    inside = x + 0.2 <= 1.0
    inside[3] = False
    ok = (
        np.array_equal(prim >= 0, inside)
        and np.allclose(t[inside], 4.0, atol=1e-5)
        and np.allclose(uv[0, inside], x[inside], atol=1e-5)
        and np.allclose(uv[1, inside], 0.2, atol=1e-5)
        and (prim[inside] == 0).all()
    )
    return ok


def _self_test_kernel(lib, kernel):
    """The compiled kernel gives the ctypes path's answers to the bit on the self-test's rays."""
    scene, (o, d, tfar), _, (t, prim, uv) = _test_scene(lib)
    k = len(tfar)
    slots = np.full((k + 15) // 16 * 16, -1, dtype=np.int64)
    slots[:k] = np.arange(k)
    t2, prim2, uv2 = np.empty(k, np.float32), np.empty(k, np.int64), np.empty((2, k), np.float32)
    packet = _aligned(_PACKET_BYTES).view(np.float32).reshape(_ROWS, 16)
    kernel.trace_slots(
        scene.lib.intersect16_address,
        scene._valid.ctypes.data,
        scene.scene,
        packet,
        o,
        d,
        tfar,
        slots,
        0,
        len(slots),
        t2,
        prim2,
        uv2,
    )
    hit = prim >= 0
    return bool(
        hit.any()
        and np.array_equal(prim2, np.where(hit, prim, -1))
        and np.array_equal(t2[hit], t[hit])
        and np.isinf(t2[~hit]).all()
        and np.array_equal(uv2[:, hit], uv[:, hit])
    )


def load_kernel() -> ModuleType | None:
    """Import and check the compiled packet kernel (once per process); the module, or None where the
    extension was not built, the check fails or ``PARALLAX_RAYS=ctypes``."""
    global _kernel
    with _KERNEL_LOCK:
        if _kernel is None:
            found = False
            lib = _direct_library()
            if lib is not None and os.environ.get("PARALLAX_RAYS", "") != "ctypes":
                try:
                    from pipeline.bake import _kernels
                except ImportError:
                    pass
                else:
                    found = _kernels if _self_test_kernel(lib, _kernels) else False
            _kernel = found
    return _kernel or None


def _compiled_kernel():
    """The checked compiled packet kernel (loaded by the first caller), else None: then packets are
    packed by numpy and called one by one through ctypes, with the same answers to the bit. No lock
    once it is known."""
    kernel = _kernel
    if kernel is None:
        return load_kernel()
    return kernel or None


def _direct_library():
    """The checked Embree 4 library, or None (then embreex's own binding is used)."""
    global _library
    with _INIT_LOCK:  # the kernels may be loading on a background thread (pipeline.bake.kernels)
        if _library is None:
            found = False
            if os.environ.get("PARALLAX_RAYS", "") != "embreex":
                for path in _library_candidates():
                    try:
                        lib = _load(path)
                        if lib is not None and _self_test(lib):
                            found = lib
                            break
                    except (OSError, AttributeError, ValueError):
                        continue
            _library = found
    return _library or None


# ------------------------------------------------------------------------------------ embreex


class _EmbreexScene:
    def __init__(self, positions, faces):
        try:
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh
        except ImportError as exc:  # pragma: no cover - required dependency
            raise UserError("embreex (Embree) is not installed: pip install embreex") from exc
        self._scene = rtcore_scene.EmbreeScene(robust=True)
        self._mesh = TriangleMesh(
            self._scene, np.ascontiguousarray(positions, dtype=np.float32), np.ascontiguousarray(faces, dtype=np.int32)
        )

    def trace(self, o, d, tfar, t_out, prim_out, uv_out):
        dists = np.array(tfar, dtype=np.float32)  # run() writes hit distances into it
        res = self._scene.run(np.ascontiguousarray(o.T), np.ascontiguousarray(d.T), dists=dists, output=1)
        t_out[:] = res["tfar"]
        prim_out[:] = np.where(res["geomID"] >= 0, res["primID"], -1)
        uv_out[0] = res["u"]
        uv_out[1] = res["v"]

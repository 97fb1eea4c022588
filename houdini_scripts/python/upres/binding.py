"""ctypes binding over libupres.so (the C ABI of include/upres.h), numpy arrays in and out.

No compiled Python extension: any CPython 3 with numpy (Houdini's own included) can load it.

Where the library is found, in this order:
  1. the environment variable ``UPRES_LIBRARY`` (a path to libupres.so);
  2. ``lib/libupres.so`` beside this file (where the install step copies it).

Errors raise :class:`UpresError` subclasses carrying the C status code and the library's
last-error message.
"""

import ctypes
import json
import os
import threading
from ctypes import (
    POINTER,
    Structure,
    c_char,
    c_char_p,
    c_double,
    c_float,
    c_int32,
    c_size_t,
    c_uint32,
    c_uint64,
    c_void_p,
)

import numpy as np

#: The C ABI version this binding is written for (``UPRES_ABI_VERSION`` of include/upres.h).
ABI_VERSION = 3

# upres_status values (include/upres.h).
OK = 0
NULL_ARGUMENT = 1
INVALID_INPUT = 2
INVALID_PARAMETER = 3
BUFFER_TOO_SMALL = 4
IO = 5
STATE = 6
PANIC = 7

# upres_attribute values.
ATTRIBUTES = {
    "position": (0, 3),
    "rest": (1, 3),
    "normal": (2, 3),
    "wave": (3, 1),
    "curvature": (4, 1),
    "amp": (5, 1),
}


class UpresError(Exception):
    """A libupres call failed: ``status`` (int), ``status_name`` and ``message``."""

    def __init__(self, status, message, call=""):
        self.status = status
        self.status_name = _STATUS_NAMES.get(status, "UPRES_UNKNOWN_STATUS")
        self.message = message
        self.call = call
        super().__init__(status, message)

    def __str__(self):
        where = f" in {self.call}" if self.call else ""
        return f"{self.message} ({self.status_name}{where})"


class NullArgumentError(UpresError, ValueError):
    """A required pointer was NULL (a bug in the caller of the C ABI)."""


class InvalidInputError(UpresError, ValueError):
    """The particles, colliders, buffers or other data passed in are unusable."""


class InvalidParameterError(UpresError, ValueError):
    """A parameter is out of range or inconsistent (the message names it)."""


class BufferTooSmallError(UpresError):
    """An output buffer was too small (the binding sizes its buffers, so a bug if seen)."""


class UpresIOError(UpresError, OSError):
    """A file could not be read or written."""


class StateError(UpresError):
    """A checkpoint is not an upres checkpoint, is damaged or of an unsupported version."""


class EnginePanic(UpresError):
    """An internal error inside libupres, caught at the C boundary; the engine was reset."""


_STATUS_NAMES = {
    OK: "UPRES_OK",
    NULL_ARGUMENT: "UPRES_NULL_ARGUMENT",
    INVALID_INPUT: "UPRES_INVALID_INPUT",
    INVALID_PARAMETER: "UPRES_INVALID_PARAMETER",
    BUFFER_TOO_SMALL: "UPRES_BUFFER_TOO_SMALL",
    IO: "UPRES_IO",
    STATE: "UPRES_STATE",
    PANIC: "UPRES_PANIC",
}

_ERRORS = {
    NULL_ARGUMENT: NullArgumentError,
    INVALID_INPUT: InvalidInputError,
    INVALID_PARAMETER: InvalidParameterError,
    BUFFER_TOO_SMALL: BufferTooSmallError,
    IO: UpresIOError,
    STATE: StateError,
    PANIC: EnginePanic,
}


# ------------------------------------------------------------------------------------------
# C structs (layouts of include/upres.h)


class Params(Structure):
    """``upres_params``: the main knobs. Use :func:`default_params` for a filled dict."""

    _fields_ = [
        ("lambda_c", c_float),
        ("lambda_f", c_float),
        ("upres_factor", c_float),
        ("wave_speed", c_float),
        ("wave_damping", c_float),
        ("seed_amplitude", c_float),
        ("max_wave", c_float),
        ("seed_wavelength", c_float),
        ("octaves", c_uint32),
        ("iterations", c_uint32),
        ("iterations_first", c_uint32),
        ("fps", c_float),
        ("max_surface_points", c_uint64),
    ]


#: Parameter names that the ``upres_params`` struct carries.
PARAM_FIELDS = tuple(name for name, _ in Params._fields_)


class _Plane(Structure):
    _fields_ = [("point", c_float * 3), ("normal", c_float * 3)]


class _Sphere(Structure):
    _fields_ = [("center", c_float * 3), ("radius", c_float)]


class _Box(Structure):
    _fields_ = [("min", c_float * 3), ("max", c_float * 3)]


class _SdfGrid(Structure):
    _fields_ = [
        ("origin", c_float * 3),
        ("voxel_size", c_float),
        ("dims", c_size_t * 3),
        ("values", c_void_p),
    ]


class _Stats(Structure):
    _fields_ = [
        ("frames_done", c_uint64),
        ("time", c_double),
        ("surface_points", c_uint64),
        ("coarse_particles", c_uint64),
        ("initialized", c_uint32),
        ("iterations", c_uint32),
        ("substeps", c_uint32),
        ("seconds", c_double),
    ]


class _Percentiles(Structure):
    _fields_ = [(name, c_float) for name in ("p1", "p10", "p50", "p90", "p99", "max", "mean")]


class _Qa(Structure):
    _fields_ = [
        ("points", c_uint64),
        ("births", c_uint64),
        ("deletions", c_uint64),
        ("coarse_distance", _Percentiles),
        ("closer_than_0_4", c_double),
        ("farther_than_1_5", c_double),
        ("phi", _Percentiles),
        ("spacing_mean_lf", c_float),
        ("spacing_cv", c_float),
        ("wave_rms", c_float),
        ("wave_p99", c_float),
        ("at_wave_clamp", c_double),
        ("above_half_clamp", c_double),
        ("at_velocity_clamp", c_double),
        ("seeded", c_double),
        ("patch_offset", c_float),
    ]


# ------------------------------------------------------------------------------------------
# Loading the library

_lock = threading.Lock()
_lib = None


def library_path():
    """The path of the libupres.so this binding loads (``UPRES_LIBRARY`` or ``lib/``)."""
    env = os.environ.get("UPRES_LIBRARY")
    if env:
        return env
    return os.path.join(os.path.dirname(os.path.abspath(__file__)), "lib", "libupres.so")


def _declare(lib):
    status = c_int32
    p = c_void_p
    sigs = {
        "upres_version": ([], c_char_p),
        "upres_abi_version": ([], c_uint32),
        "upres_status_name": ([c_int32], c_char_p),
        "upres_last_error_length": ([], c_size_t),
        "upres_last_error_message": ([p, c_size_t], status),
        "upres_params_default": ([POINTER(Params)], status),
        "upres_engine_new": ([POINTER(Params), POINTER(p)], status),
        "upres_engine_new_from_json": ([c_char_p, POINTER(p)], status),
        "upres_engine_free": ([p], None),
        "upres_engine_set_colliders": (
            [p, p, c_size_t, p, c_size_t, p, c_size_t, POINTER(_SdfGrid)],
            status,
        ),
        "upres_engine_step": ([p, p, p, p, p, c_size_t, c_float], status),
        "upres_engine_point_count": ([p, POINTER(c_size_t)], status),
        "upres_attribute_components": ([c_uint32], c_size_t),
        "upres_engine_copy_attribute": ([p, c_uint32, p, c_size_t], status),
        "upres_engine_copy_ids": ([p, p, c_size_t], status),
        "upres_engine_stats": ([p, POINTER(_Stats)], status),
        "upres_engine_qa": ([p, p, c_size_t, POINTER(_Qa)], status),
        "upres_engine_save_file": ([p, c_char_p], status),
        "upres_engine_state_size": ([p, POINTER(c_size_t)], status),
        "upres_engine_save_bytes": ([p, p, c_size_t, POINTER(c_size_t)], status),
        "upres_engine_load_file": ([c_char_p, POINTER(p)], status),
        "upres_engine_load_bytes": ([p, c_size_t, POINTER(p)], status),
    }
    for name, (args, res) in sigs.items():
        fn = getattr(lib, name)
        fn.argtypes = args
        fn.restype = res


def lib():
    """The loaded library (loaded on first use; raises OSError with the reason if it cannot)."""
    global _lib
    with _lock:
        if _lib is None:
            path = library_path()
            if not os.path.isfile(path):
                raise OSError(
                    f"libupres.so not found at {path}: set UPRES_LIBRARY to the library "
                    "built by `cargo build --release` (target/release/libupres.so), or copy "
                    "it there (see docs/houdini.md)"
                )
            cdll = ctypes.CDLL(path)
            try:
                _declare(cdll)
            except AttributeError as e:
                raise OSError(f"{path} is not a compatible libupres.so: {e}") from None
            abi = cdll.upres_abi_version()
            if abi != ABI_VERSION:
                raise OSError(
                    f"{path} has C ABI version {abi}; this binding needs {ABI_VERSION} "
                    "(install the matching houdini_scripts and library together)"
                )
            _lib = cdll
        return _lib


def version():
    """The library's version string."""
    return lib().upres_version().decode()


def abi_version():
    """The library's C ABI version."""
    return int(lib().upres_abi_version())


def _last_error():
    n = lib().upres_last_error_length()
    if n == 0:
        return "(no message)"
    buf = ctypes.create_string_buffer(n)
    if lib().upres_last_error_message(ctypes.addressof(buf), n) != OK:
        return "(the message could not be read)"
    return buf.value.decode("utf-8", "replace")


def _check(status, call):
    if status != OK:
        raise _ERRORS.get(status, UpresError)(status, _last_error(), call)


def default_params():
    """The default values of the ``upres_params`` knobs as a dict (``lambda_c`` is 0)."""
    p = Params()
    _check(lib().upres_params_default(ctypes.byref(p)), "upres_params_default")
    return {name: getattr(p, name) for name in PARAM_FIELDS}


# ------------------------------------------------------------------------------------------
# Arrays


def _ptr(a):
    return None if a is None else a.ctypes.data


def _vectors(a, name, n=None):
    a = np.ascontiguousarray(a, dtype=np.float32)
    if a.ndim == 1 and a.size % 3 == 0:
        a = a.reshape(-1, 3)
    if a.ndim != 2 or a.shape[1] != 3:
        raise InvalidInputError(INVALID_INPUT, f"{name} must have shape (n, 3), got {a.shape}")
    if n is not None and len(a) != n:
        raise InvalidInputError(INVALID_INPUT, f"{len(a)} {name} for {n} particles")
    return a


def _scalars(a, name, n, dtype):
    a = np.ascontiguousarray(a, dtype=dtype).reshape(-1)
    if len(a) != n:
        raise InvalidInputError(INVALID_INPUT, f"{len(a)} {name} for {n} particles")
    return a


class Surface:
    """The surface points of one frame (numpy arrays of equal length)."""

    __slots__ = ("positions", "rest", "normals", "wave", "curvature", "amp", "ids")

    def __init__(self, positions, rest, normals, wave, curvature, amp, ids):
        self.positions = positions  # (n, 3) float32: rest + wave * normals
        self.rest = rest  # (n, 3) float32
        self.normals = normals  # (n, 3) float32
        self.wave = wave  # (n,) float32
        self.curvature = curvature  # (n,) float32
        self.amp = amp  # (n,) float32
        self.ids = ids  # (n,) uint64, stable across frames

    def __len__(self):
        return len(self.positions)


class Engine:
    """An up-res engine (one per particle sequence).

    ``Engine(lambda_c=0.1, upres_factor=4, ...)`` takes the ``upres_params`` knobs
    (:data:`PARAM_FIELDS`); any other engine parameter (``tangent_strength``, ``obstacles``,
    ...) switches to the JSON route, which accepts everything a parameter file does.
    """

    def __init__(self, params=None, **knobs):
        merged = dict(params or {})
        merged.update(knobs)
        handle = c_void_p()
        if set(merged) <= set(PARAM_FIELDS):
            p = Params()
            _check(lib().upres_params_default(ctypes.byref(p)), "upres_params_default")
            for k, v in merged.items():
                setattr(p, k, v)
            _check(lib().upres_engine_new(ctypes.byref(p), ctypes.byref(handle)),
                   "upres_engine_new")
        else:
            text = json.dumps(merged).encode()
            _check(lib().upres_engine_new_from_json(text, ctypes.byref(handle)),
                   "upres_engine_new_from_json")
        self._h = handle

    @classmethod
    def from_json(cls, text):
        """An engine from a JSON parameter object (str)."""
        return cls._wrap("upres_engine_new_from_json", text.encode())

    @classmethod
    def load(cls, path):
        """An engine continuing from a checkpoint file (its own parameters and state)."""
        return cls._wrap("upres_engine_load_file", os.fsencode(path))

    @classmethod
    def from_bytes(cls, data):
        """An engine continuing from a checkpoint in memory (see :meth:`to_bytes`)."""
        buf = np.frombuffer(bytes(data), dtype=np.uint8)
        return cls._wrap("upres_engine_load_bytes", _ptr(buf), len(buf))

    @classmethod
    def _wrap(cls, fn, *args):
        handle = c_void_p()
        _check(getattr(lib(), fn)(*args, ctypes.byref(handle)), fn)
        e = cls.__new__(cls)
        e._h = handle
        return e

    def close(self):
        """Frees the engine now (also done when it is garbage-collected)."""
        h, self._h = getattr(self, "_h", None), None
        if h and _lib is not None:
            _lib.upres_engine_free(h)

    def __del__(self):
        self.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _handle(self):
        if not self._h:
            raise ValueError("the engine was closed")
        return self._h

    def set_colliders(self, planes=(), spheres=(), boxes=(), sdf=None):
        """Colliders for the next steps (replacing earlier ones).

        planes: ``(point, normal)`` pairs (normal towards the liquid); spheres:
        ``(center, radius)``; boxes: ``(min, max)``; sdf: ``(origin, voxel_size, values)``
        with ``values`` a 3-D array indexed ``[z, y, x]``, positive in the liquid.
        """
        pl = (_Plane * max(len(planes), 1))()
        for i, (pt, n) in enumerate(planes):
            pl[i].point[:] = [float(v) for v in pt]
            pl[i].normal[:] = [float(v) for v in n]
        sp = (_Sphere * max(len(spheres), 1))()
        for i, (c, r) in enumerate(spheres):
            sp[i].center[:] = [float(v) for v in c]
            sp[i].radius = float(r)
        bx = (_Box * max(len(boxes), 1))()
        for i, (lo, hi) in enumerate(boxes):
            bx[i].min[:] = [float(v) for v in lo]
            bx[i].max[:] = [float(v) for v in hi]
        grid = None
        keep = None
        if sdf is not None:
            origin, voxel, values = sdf
            keep = np.ascontiguousarray(values, dtype=np.float32)
            if keep.ndim != 3:
                raise InvalidInputError(INVALID_INPUT,
                                        f"SDF values must be 3-D [z, y, x], got {keep.shape}")
            nz, ny, nx = keep.shape
            grid = _SdfGrid()
            grid.origin[:] = [float(v) for v in origin]
            grid.voxel_size = float(voxel)
            grid.dims[:] = [nx, ny, nz]
            grid.values = _ptr(keep)
        _check(
            lib().upres_engine_set_colliders(
                self._handle(), ctypes.addressof(pl), len(planes), ctypes.addressof(sp),
                len(spheres), ctypes.addressof(bx), len(boxes),
                None if grid is None else ctypes.byref(grid)),
            "upres_engine_set_colliders",
        )
        del keep

    def step(self, positions, velocities=None, ids=None, mask=None, dt=0.0):
        """Processes one coarse frame and returns its :class:`Surface`.

        positions: (n, 3) floats; velocities: (n, 3) or None; ids: n integers (stable
        particle ids) or None; mask: n floats scaling the wave seeding or None; dt: seconds
        since the previous frame (0 = 1/fps).
        """
        pos = _vectors(positions, "positions")
        n = len(pos)
        vel = None if velocities is None else _vectors(velocities, "velocities", n)
        idv = None if ids is None else _scalars(ids, "ids", n, np.int64)
        msk = None if mask is None else _scalars(mask, "mask values", n, np.float32)
        _check(
            lib().upres_engine_step(self._handle(), _ptr(pos), _ptr(vel), _ptr(idv), _ptr(msk),
                                    n, float(dt)),
            "upres_engine_step",
        )
        return self.surface()

    @property
    def point_count(self):
        """Surface points of the last frame."""
        n = c_size_t()
        _check(lib().upres_engine_point_count(self._handle(), ctypes.byref(n)),
               "upres_engine_point_count")
        return n.value

    def attribute(self, name):
        """One attribute of the last frame's surface: position, rest, normal (n, 3) or wave,
        curvature, amp (n,), float32."""
        if name not in ATTRIBUTES:
            raise KeyError(f"unknown attribute {name!r} (one of {', '.join(ATTRIBUTES)})")
        code, comps = ATTRIBUTES[name]
        n = self.point_count
        out = np.empty((n, 3) if comps == 3 else (n,), dtype=np.float32)
        _check(lib().upres_engine_copy_attribute(self._handle(), code, _ptr(out), out.size),
               "upres_engine_copy_attribute")
        return out

    def ids(self):
        """Stable ids of the last frame's surface points (uint64)."""
        out = np.empty(self.point_count, dtype=np.uint64)
        _check(lib().upres_engine_copy_ids(self._handle(), _ptr(out), out.size),
               "upres_engine_copy_ids")
        return out

    def surface(self):
        """The last frame's surface with every attribute."""
        return Surface(
            self.attribute("position"), self.attribute("rest"), self.attribute("normal"),
            self.attribute("wave"), self.attribute("curvature"), self.attribute("amp"),
            self.ids())

    def stats(self):
        """What the last step did (dict: frames_done, time, surface_points, ...)."""
        s = _Stats()
        _check(lib().upres_engine_stats(self._handle(), ctypes.byref(s)), "upres_engine_stats")
        d = {name: getattr(s, name) for name, _ in _Stats._fields_}
        d["initialized"] = bool(d["initialized"])
        return d

    def qa(self, positions):
        """The quality measures of the last frame (dict, the fields of ``upres run --report``,
        docs/qa.md), against that frame's coarse particle ``positions`` ((n, 3) floats, the
        ones given to the last :meth:`step`)."""
        pos = _vectors(positions, "positions")
        q = _Qa()
        _check(lib().upres_engine_qa(self._handle(), _ptr(pos), len(pos), ctypes.byref(q)),
               "upres_engine_qa")
        d = {}
        for name, kind in _Qa._fields_:
            v = getattr(q, name)
            d[name] = ({k: getattr(v, k) for k, _ in _Percentiles._fields_}
                       if kind is _Percentiles else v)
        return d

    def save(self, path):
        """Writes a checkpoint file (atomically)."""
        _check(lib().upres_engine_save_file(self._handle(), os.fsencode(path)),
               "upres_engine_save_file")

    def to_bytes(self):
        """The checkpoint as bytes (see :meth:`from_bytes`)."""
        n = c_size_t()
        _check(lib().upres_engine_state_size(self._handle(), ctypes.byref(n)),
               "upres_engine_state_size")
        buf = (c_char * max(n.value, 1))()
        written = c_size_t()
        _check(lib().upres_engine_save_bytes(self._handle(), ctypes.addressof(buf), n.value,
                                             ctypes.byref(written)),
               "upres_engine_save_bytes")
        return bytes(buf[: written.value])

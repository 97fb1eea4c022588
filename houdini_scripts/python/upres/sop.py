"""The Python SOP: FLIP particles in, up-resed surface points out (runs inside Houdini).

Inputs
  0  coarse particles: ``P`` (required), ``v`` (3 floats, used when present), ``id``
     (integer, used when present: stable ids give the best frame-to-frame matching), and an
     optional float mask attribute (parameter ``mask_attrib``) scaling the wave seeding.
  1  optional colliders, either or both of
     - Houdini SDF volume primitives (negative inside the solid, e.g. IsoOffset, or VDB from
       Polygons followed by Convert VDB to "Volume"), axis-aligned with cubic voxels; one
       volume becomes the engine's dense SDF grid;
     - points with a string attribute ``collider``: ``plane`` (``P`` on the plane, ``N``
       towards the liquid), ``sphere`` (``P`` the centre, ``pscale`` the radius) or ``box``
       (``P`` the centre, vector ``size`` the full extent).
     Polygons and packed primitives are not converted here: turn them into an SDF volume.

Output: one point per surface point with ``P`` (displaced), ``N``, ``rest``, ``wave``,
``curvature``, ``amp`` (floats) and ``id`` (integer, stable across frames).

The engine state lives in a per-node cache across cooks. Stepping to the next frame advances
it; re-cooking the same frame with the same input returns the cached surface. The surface is
started anew (and the node says why in a warning) when the frame goes backwards, a parameter
changes, the input changes at the same frame, or the previous cook failed.
"""

import hashlib

import hou
import numpy as np

from . import binding

#: The node parameters: (name, label, default, help). ``make_hda.py`` builds the HDA's
#: interface from this list; ``cook`` reads the same names.
PARMS = (
    ("lambda_c", "Coarse Length", 0.1,
     "λc: the FLIP particle separation × 2 (the cell size), in world units"),
    ("upres_factor", "Up-res Factor", 4.0, "λc/λf: how much finer the surface is (1 < f ≤ 64)"),
    ("wave_speed", "Wave Speed", 8.0, "in λc per second"),
    ("seed_amplitude", "Amplitude", 0.125, "maximum seeding amplitude, × λc"),
    ("max_wave", "Max Wave Height", 0.25, "displayed waves are clamped to ± this, × λc"),
    ("wave_damping", "Wave Damping", 1.0, "1/s"),
    ("octaves", "Octaves", 2, "seeding octaves (1-8)"),
    ("iterations", "Iterations", 5, "surface maintenance iterations per frame"),
    ("iterations_first", "First-frame Iterations", 30, "iterations when a surface starts"),
    ("mask_attrib", "Mask Attribute", "", "float point attribute scaling the seeding (0 = none)"),
)

#: Parameters passed to the engine (all but the attribute name).
ENGINE_PARMS = tuple(p[0] for p in PARMS if p[0] != "mask_attrib")

_CACHE = {}


class _NodeState:
    def __init__(self, engine, params, frame):
        self.engine = engine
        self.params = params
        self.frame = frame
        self.signature = None
        self.colliders = None


def reset(node):
    """Drops the cached engine of ``node`` (the HDA's Reset button)."""
    state = _CACHE.pop(node.sessionId(), None)
    if state is not None:
        state.engine.close()


def _params(parm_node):
    p = {}
    for name, _label, default, _help in PARMS:
        if name == "mask_attrib":
            continue
        v = parm_node.evalParm(name)
        p[name] = int(v) if isinstance(default, int) else float(v)
    p["fps"] = float(hou.fps())
    return p


def _point_attrib(geo, name, data, size):
    a = geo.findPointAttrib(name)
    if a is None or a.dataType() != data or a.size() != size:
        return None
    return a


def _read_particles(geo, mask_name):
    n = geo.intrinsicValue("pointcount")
    pos = np.frombuffer(geo.pointFloatAttribValuesAsString("P"), dtype=np.float32)
    pos = pos.reshape(n, 3)
    vel = ids = mask = None
    if _point_attrib(geo, "v", hou.attribData.Float, 3) is not None:
        vel = np.frombuffer(geo.pointFloatAttribValuesAsString("v"), dtype=np.float32)
        vel = vel.reshape(n, 3)
    if _point_attrib(geo, "id", hou.attribData.Int, 1) is not None:
        raw = geo.pointIntAttribValuesAsString("id", int_type=hou.numericData.Int64)
        ids = np.frombuffer(raw, dtype=np.int64)
    if mask_name:
        if _point_attrib(geo, mask_name, hou.attribData.Float, 1) is None:
            raise hou.NodeError(
                f"mask attribute '{mask_name}' is not a float point attribute of input 1")
        mask = np.frombuffer(geo.pointFloatAttribValuesAsString(mask_name), dtype=np.float32)
    return pos, vel, ids, mask


def _signature(*arrays):
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        h.update(b"-" if a is None else a.tobytes())
    return h.digest()


def _volume_grid(vol):
    """A Houdini volume primitive as (origin, voxel size, values[z, y, x])."""
    nx, ny, nz = (int(v) for v in vol.resolution())
    if min(nx, ny, nz) < 2:
        raise hou.NodeError("collider volume needs at least 2 voxels per axis")
    origin = np.array(vol.indexToPos((0, 0, 0)), dtype=np.float64)
    steps = [np.array(vol.indexToPos(e), dtype=np.float64) - origin
             for e in ((1, 0, 0), (0, 1, 0), (0, 0, 1))]
    h = float(steps[0][0])
    for k, s in enumerate(steps):
        expect = np.zeros(3)
        expect[k] = h
        if not (h > 0 and np.allclose(s, expect, rtol=1e-4, atol=1e-6 * abs(h))):
            raise hou.NodeError(
                "collider volume must be axis-aligned with cubic voxels (use a Volume "
                "Resample or rebuild it with IsoOffset / VDB from Polygons)")
    flat = np.frombuffer(vol.allVoxelsAsString(), dtype=np.float32)
    if flat.size != nx * ny * nz:
        raise hou.NodeError(f"collider volume has {flat.size} voxels, expected {nx * ny * nz}")
    # Learn the voxel order from samples rather than assuming it.
    probes = [(nx - 1, 0, 0), (0, ny - 1, 0), (0, 0, nz - 1)]
    r = 12345
    for _ in range(13):
        r = (r * 1103515245 + 12345) % 2**31
        probes.append((r % nx, (r // nx) % ny, (r // (nx * ny)) % nz))
    layouts = {
        "x fastest": (flat.reshape(nz, ny, nx), lambda i, j, k: (k, j, i)),
        "z fastest": (flat.reshape(nx, ny, nz).transpose(2, 1, 0), lambda i, j, k: (k, j, i)),
    }
    for values, order in layouts.values():
        if all(values[order(*p)] == np.float32(vol.voxel(p)) for p in probes):
            return origin.tolist(), h, np.ascontiguousarray(values)
    raise hou.NodeError("cannot tell the voxel order of the collider volume")


def _read_colliders(geo):
    """(planes, spheres, boxes, sdf, notes) from the collider input."""
    planes, spheres, boxes, notes = [], [], [], []
    sdf = None
    volumes = [p for p in geo.prims() if p.type() == hou.primType.Volume]
    if len(volumes) > 1:
        raise hou.NodeError(f"{len(volumes)} collider volumes: merge them into one SDF first")
    if volumes:
        sdf = _volume_grid(volumes[0])
    if any(p.type() == hou.primType.VDB for p in geo.prims()):
        raise hou.NodeError("collider VDBs: convert them to a Houdini volume first "
                            "(Convert VDB, Convert To: Volume)")
    others = [p for p in geo.prims() if p.type() not in (hou.primType.Volume,)]
    if others:
        notes.append(f"collider input: {len(others)} non-volume primitives ignored "
                     "(turn polygons into an SDF volume)")
    kind_attr = geo.findPointAttrib("collider")
    n = geo.intrinsicValue("pointcount")
    if kind_attr is not None and n:
        kinds = geo.pointStringAttribValues("collider")
        pos = np.frombuffer(geo.pointFloatAttribValuesAsString("P"), dtype=np.float32)
        pos = pos.reshape(n, 3)

        def attr(name, size):
            if _point_attrib(geo, name, hou.attribData.Float, size) is None:
                raise hou.NodeError(f"collider points need a float{size if size > 1 else ''} "
                                    f"point attribute '{name}'")
            v = np.frombuffer(geo.pointFloatAttribValuesAsString(name), dtype=np.float32)
            return v.reshape(n, size)

        normals = attr("N", 3) if "plane" in kinds else None
        radii = attr("pscale", 1) if "sphere" in kinds else None
        sizes = attr("size", 3) if "box" in kinds else None
        for i, kind in enumerate(kinds):
            p = pos[i].tolist()
            if kind == "plane":
                planes.append((p, normals[i].tolist()))
            elif kind == "sphere":
                spheres.append((p, float(radii[i, 0])))
            elif kind == "box":
                half = sizes[i] * 0.5
                boxes.append(((pos[i] - half).tolist(), (pos[i] + half).tolist()))
            elif kind:
                raise hou.NodeError(f"collider point {i}: unknown collider '{kind}' "
                                    "(plane, sphere or box)")
    if not (planes or spheres or boxes or sdf is not None):
        notes.append("collider input has no colliders (SDF volume or points with a "
                     "'collider' attribute)")
    return planes, spheres, boxes, sdf, notes


def _clear(geo):
    """Empties the output (the SOP's geometry starts as a copy of input 0)."""
    geo.clear()
    for a in geo.pointAttribs():
        if a.name() not in ("P", "Pw"):
            a.destroy()


def _add(geo, name, default, **kw):
    a = geo.findPointAttrib(name)
    if a is not None:
        a.destroy()
    geo.addAttrib(hou.attribType.Point, name, default, **kw)


def _write_surface(geo, s):
    _clear(geo)
    n = len(s)
    if int(s.ids.max(initial=0)) > np.iinfo(np.int32).max:
        raise hou.NodeError("surface point ids exceed the 32-bit range of Houdini's id")
    if n:
        geo.createPoints([(0.0, 0.0, 0.0)] * n)
    geo.setPointFloatAttribValuesFromString("P", s.positions.tobytes())
    _add(geo, "N", (0.0, 0.0, 0.0))
    geo.setPointFloatAttribValuesFromString("N", s.normals.tobytes())
    _add(geo, "rest", (0.0, 0.0, 0.0), transform_as_normal=False)
    geo.setPointFloatAttribValuesFromString("rest", s.rest.tobytes())
    for name in ("wave", "curvature", "amp"):
        _add(geo, name, 0.0)
        geo.setPointFloatAttribValuesFromString(name, getattr(s, name).tobytes())
    _add(geo, "id", 0)
    geo.setPointIntAttribValuesFromString("id", s.ids.astype(np.int32).tobytes(),
                                          int_type=hou.numericData.Int32)


def cook(node, parm_node=None):
    """Cooks the Python SOP ``node``; parameters are read from ``parm_node`` (the HDA that
    contains the SOP; default ``node`` itself)."""
    parm_node = parm_node or node
    key = parm_node.sessionId()
    geo = node.geometry()
    # The HDA has a hidden `cook_frame` parameter (expression $FF): evaluating it makes the
    # node time-dependent, so Houdini recooks it on every frame.
    frame = float(parm_node.evalParm("cook_frame") if parm_node.parm("cook_frame") is not None
                  else hou.frame())
    params = _params(parm_node)
    mask_name = str(parm_node.evalParm("mask_attrib")).strip()
    pos, vel, ids, mask = _read_particles(geo, mask_name)
    # Input 1 of the HDA itself (the inner Python SOP is wired to input 0 only).
    inputs = parm_node.inputs()
    collider_geo = inputs[1].geometry() if len(inputs) > 1 and inputs[1] is not None else None
    notes = []
    colliders = ((), (), (), None)
    if collider_geo is not None:
        *colliders, c_notes = _read_colliders(collider_geo)
        notes += c_notes
    signature = _signature(pos, vel, ids, mask)

    state = _CACHE.get(key)
    reason = None
    if state is not None:
        if state.params != params:
            reason = f"parameters changed: started a new surface at frame {frame:g}"
        elif frame < state.frame:
            reason = (f"frame went backwards ({state.frame:g} to {frame:g}): started a new "
                      "surface")
        elif frame == state.frame and state.signature != signature:
            reason = f"the input changed at frame {frame:g}: started a new surface"
        elif frame == state.frame:
            _write_surface(geo, state.engine.surface())
            if notes:
                raise hou.NodeWarning("; ".join(notes))
            return
    if reason is not None or state is None:
        reset(parm_node)
        if len(pos) == 0:
            _clear(geo)
            raise hou.NodeWarning("the input has no particles")
        try:
            state = _NodeState(binding.Engine(params), params, frame)
        except binding.UpresError as e:
            raise hou.NodeError(str(e)) from None
        _CACHE[key] = state
        dt = 0.0
    else:
        if len(pos) == 0:
            reset(parm_node)
            _clear(geo)
            raise hou.NodeWarning("the input has no particles: the surface starts anew "
                                  "when particles come back")
        steps = frame - state.frame
        dt = 0.0 if abs(steps - 1.0) < 1e-9 else steps / params["fps"]
        if steps > 1.0 + 1e-9:
            notes.append(f"skipped {steps - 1:g} frame(s) since frame {state.frame:g}: cook "
                         "every frame for the best surface")
    try:
        col_sig = (repr(colliders[:3]), None if colliders[3] is None else
                   (colliders[3][0], colliders[3][1], _signature(colliders[3][2])))
        if state.colliders != col_sig:
            planes, spheres, boxes, sdf = colliders
            state.engine.set_colliders(planes, spheres, boxes, sdf)
            state.colliders = col_sig
        surface = state.engine.step(pos, velocities=vel, ids=ids, mask=mask, dt=dt)
    except binding.UpresError as e:
        reset(parm_node)  # the next cook starts over
        raise hou.NodeError(str(e)) from None
    state.frame = frame
    state.signature = signature
    _write_surface(geo, surface)
    if reason is not None:
        notes.insert(0, reason)
    if notes:
        raise hou.NodeWarning("; ".join(notes))

"""The Python SOP glue (houdini_scripts/python/upres/sop.py) against fake_hou, a labelled
STAND-IN for the few ``hou`` calls it makes. Below the glue everything is real: libupres.so,
the ctypes package, numpy. Every surface the SOP outputs is compared with the binding driven
directly on the same data.

usage: test_sop.py
"""

import sys

import numpy as np

import fake_hou

sys.modules["hou"] = fake_hou  # the glue does `import hou`
hou = fake_hou

import upres  # noqa: E402
import upres.sop as sop  # noqa: E402

PARMS = {name: default for name, _label, default, _help in sop.PARMS}
PARMS.update(lambda_c=0.1, upres_factor=3.0, iterations_first=10)


def particles(frame, n_side=0.3):
    """A falling, drifting ball of particles at `frame` (positions, velocities, int ids)."""
    s = 0.05
    g = np.arange(-n_side, n_side + 1e-6, s)
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    p = p[np.linalg.norm(p, axis=1) <= n_side]
    rng = np.random.default_rng(3)
    p = p + rng.uniform(-0.01, 0.01, p.shape)
    v = np.tile([0.2, -1.0, 0.0], (len(p), 1))
    p = p + v * (frame - 1) / 24.0
    return p.astype(np.float32), v.astype(np.float32), np.arange(len(p)) * 2 + 1


def input_geo(frame, with_ids=True, with_v=True):
    p, v, ids = particles(frame)
    g = hou.Geometry()
    g._set_points(p)
    if with_v:
        g._set("v", v, hou.attribData.Float)
    if with_ids:
        g._set("id", ids, hou.attribData.Int)
    g._set("pscale", np.full(len(p), 0.025), hou.attribData.Float)  # ignored
    return g


def cook(node, frame, geo, colliders=None):
    """One cook at `frame`: Houdini copies input 0 into the node's geometry first."""
    hou.setFrame(frame)
    node._geo = geo
    node._inputs = [hou.InputNode(geo)] + ([hou.InputNode(colliders)] if colliders else [])
    try:
        sop.cook(node)
        return None
    except hou.NodeWarning as w:
        return str(w)


def output(node):
    g = node.geometry()
    n = g.intrinsicValue("pointcount")
    f = {name: np.frombuffer(g.pointFloatAttribValuesAsString(name), dtype=np.float32)
         for name in ("P", "N", "rest", "wave", "curvature", "amp")}
    ids = np.frombuffer(g.pointIntAttribValuesAsString("id"), dtype=np.int32)
    assert {a.name() for a in g.pointAttribs()} == {"P", "N", "rest", "wave", "curvature",
                                                    "amp", "id"}, g.pointAttribs()
    return n, f, ids


def direct(frames, colliders=None, params=None):
    """The binding driven directly: the surface after the last of `frames`."""
    p = {k: PARMS[k] for k in sop.ENGINE_PARMS}
    p.update(params or {})
    p["fps"] = hou.fps()
    e = upres.Engine(p)
    if colliders:
        e.set_colliders(**colliders)
    last = frames[0]
    for k, f in enumerate(frames):
        pos, vel, ids = particles(f)
        dt = 0.0 if k == 0 or f - last == 1 else (f - last) / hou.fps()
        s = e.step(pos, velocities=vel, ids=ids, dt=dt)
        last = f
    e.close()
    return s


def same(node, s):
    n, f, ids = output(node)
    assert n == len(s) > 100, (n, len(s))
    assert np.array_equal(f["P"], s.positions.reshape(-1)), "P"
    assert np.array_equal(f["N"], s.normals.reshape(-1)), "N"
    assert np.array_equal(f["rest"], s.rest.reshape(-1)), "rest"
    for name in ("wave", "curvature", "amp"):
        assert np.array_equal(f[name], getattr(s, name)), name
    assert np.array_equal(ids, s.ids.astype(np.int32)), "id"


def main():
    # The node's defaults are the engine's (but λc, which the engine needs to be given).
    d = upres.default_params()
    for name, _label, default, _help in sop.PARMS:
        if name in sop.ENGINE_PARMS and name != "lambda_c":
            assert abs(d[name] - default) <= 1e-6 * abs(default), (name, default, d[name])

    hou.setFps(24.0)
    node = hou.Node(PARMS)

    # Frames 1..4: no warnings, each output equal to the binding's.
    for f in range(1, 5):
        w = cook(node, f, input_geo(f))
        assert w is None, w
        same(node, direct(list(range(1, f + 1))))
    state = sop._CACHE[node.sessionId()]
    assert state.engine.stats()["frames_done"] == 4

    # Re-cooking frame 4 with the same input: no step, same output.
    assert cook(node, 4, input_geo(4)) is None
    assert state.engine.stats()["frames_done"] == 4
    same(node, direct([1, 2, 3, 4]))

    # The same frame with a different input: a new surface, said so.
    w = cook(node, 4, input_geo(5))
    assert w and "input changed" in w, w

    # Backwards: a new surface from that frame on.
    w = cook(node, 2, input_geo(2))
    assert w and "backwards" in w, w
    same(node, direct([2]))
    assert cook(node, 3, input_geo(3)) is None
    same(node, direct([2, 3]))

    # A parameter change.
    node.setParm("wave_speed", 5.0)
    w = cook(node, 4, input_geo(4))
    assert w and "parameters changed" in w, w
    same(node, direct([4], params={"wave_speed": 5.0}))

    # Skipping frames forward: a larger step, and a note.
    w = cook(node, 6, input_geo(6))
    assert w and "skipped 1 frame" in w, w
    same(node, direct([4, 6], params={"wave_speed": 5.0}))
    node.setParm("wave_speed", PARMS["wave_speed"])

    # Colliders from input 1: points with a `collider` attribute and an SDF volume.
    cg = hou.Geometry()
    cg._set_points([[0, -0.45, 0], [0.5, 0, 0], [-0.6, 0, 0]])
    cg._set("collider", np.array(["plane", "sphere", "box"], dtype=object),
            hou.attribData.String)
    cg._set("N", [[0, 1, 0], [0, 0, 0], [0, 0, 0]], hou.attribData.Float)
    cg._set("pscale", [0, 0.15, 0], hou.attribData.Float)
    cg._set("size", [[0, 0, 0], [0, 0, 0], [0.4, 0.4, 0.4]], hou.attribData.Float)
    nx, ny, nz = 11, 8, 10
    origin, voxel = (-0.5, -0.7, -0.45), 0.1
    ys = origin[1] + voxel * np.arange(ny)
    values = np.broadcast_to((ys + 0.6)[None, :, None], (nz, ny, nx)).astype(np.float32)
    values = values + 0.001 * np.arange(nx)[None, None, :]  # no symmetry between axes
    expect = dict(planes=[((0, -0.45, 0), (0, 1, 0))], spheres=[((0.5, 0, 0), 0.15)],
                  # centre ± size/2, in float32 as Houdini stores P and size
                  boxes=[(np.float32([-0.6, 0, 0]) - np.float32(0.4) * np.float32(0.5),
                          np.float32([-0.6, 0, 0]) + np.float32(0.4) * np.float32(0.5))],
                  sdf=(origin, voxel, values))
    for order in ("x fastest", "z fastest"):
        cg._prims = [hou.Volume(values, origin, voxel, order=order)]
        cnode = hou.Node(PARMS)
        for f in (1, 2, 3):
            w = cook(cnode, f, input_geo(f), colliders=cg)
            assert w is None, w
        same(cnode, direct([1, 2, 3], colliders=expect))
        # The colliders matter: without them the surface differs.
        n, fl, _ = output(cnode)
        plain = direct([1, 2, 3])
        assert n != len(plain) or not np.array_equal(fl["P"], plain.positions.reshape(-1))
    print("ok colliders")

    # Bad colliders: a clear node error from the library, then a fresh start.
    cg._set("pscale", [0, -1.0, 0], hou.attribData.Float)
    try:
        cook(cnode, 4, input_geo(4), colliders=cg)
        raise AssertionError("no error for a negative sphere radius")
    except hou.NodeError as e:
        assert "radius" in str(e) and "UPRES_INVALID_INPUT" in str(e), e
    assert cnode.sessionId() not in sop._CACHE
    cg._set("pscale", [0, 0.15, 0], hou.attribData.Float)
    cg._set("collider", np.array(["plane", "cone", "box"], dtype=object),
            hou.attribData.String)
    try:
        cook(cnode, 4, input_geo(4), colliders=cg)
        raise AssertionError("no error for an unknown collider")
    except hou.NodeError as e:
        assert "cone" in str(e), e
    poly = hou.Geometry()
    poly._add_prim(hou.Prim(hou.primType.Polygon))
    w = cook(cnode, 1, input_geo(1), colliders=poly)
    assert w and "non-volume" in w and "no colliders" in w, w
    vdb = hou.Geometry()
    vdb._add_prim(hou.Prim(hou.primType.VDB))
    try:
        cook(cnode, 2, input_geo(2), colliders=vdb)
        raise AssertionError("no error for a VDB")
    except hou.NodeError as e:
        assert "Convert VDB" in str(e), e

    # Bad parameters and bad particles: node errors carrying the library's message.
    bad = hou.Node(dict(PARMS, octaves=0))
    try:
        cook(bad, 1, input_geo(1))
        raise AssertionError("no error for octaves = 0")
    except hou.NodeError as e:
        assert "octaves" in str(e), e
    g = input_geo(1)
    g._values["P"][5, 0] = np.nan
    node2 = hou.Node(PARMS)
    try:
        cook(node2, 1, g)
        raise AssertionError("no error for a NaN position")
    except hou.NodeError as e:
        assert "particle 5" in str(e), e

    # Without ids and velocities: still a surface (matched without correspondence).
    node3 = hou.Node(PARMS)
    for f in (1, 2):
        cook(node3, f, input_geo(f, with_ids=False, with_v=False))
    assert output(node3)[0] > 100

    # A mask attribute; a missing one is an error.
    node4 = hou.Node(dict(PARMS, mask_attrib="foam"))
    g = input_geo(1)
    try:
        cook(node4, 1, g)
        raise AssertionError("no error for a missing mask attribute")
    except hou.NodeError as e:
        assert "foam" in str(e), e
    g._set("foam", np.zeros(g.intrinsicValue("pointcount")), hou.attribData.Float)
    assert cook(node4, 1, g) is None
    assert np.all(output(node4)[1]["amp"] == 0.0)

    # An empty input: empty output, a warning, and the surface restarts afterwards.
    empty = hou.Geometry()
    w = cook(node, 7, empty)
    assert w and "no particles" in w, w
    assert node.geometry().intrinsicValue("pointcount") == 0
    assert node.sessionId() not in sop._CACHE
    assert cook(node, 8, input_geo(8)) is None
    same(node, direct([8]))

    # The HDA's hidden cook_frame parameter ($FF) is the frame when present.
    node5 = hou.Node(dict(PARMS, cook_frame=10.0))
    hou.setFrame(3)
    node5._geo = input_geo(10)
    node5._inputs = [hou.InputNode(node5._geo)]
    sop.cook(node5)
    assert sop._CACHE[node5.sessionId()].frame == 10.0
    same(node5, direct([10]))

    # The Reset button.
    sop.reset(node)
    assert node.sessionId() not in sop._CACHE
    print("ok sop")


if __name__ == "__main__":
    main()

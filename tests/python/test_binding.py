"""The ctypes package against the real libupres.so: errors become Python exceptions with the
library's message and status, checkpoints round-trip, and the test-only panic hook comes back
as EnginePanic while the process keeps running.

usage: test_binding.py TMP_DIR EXPECTED_VERSION
"""

import os
import sys

import numpy as np

import upres

PANIC_ENV = "UPRES_TEST_PANIC_IN_STEP"


def ball(lc=0.1, r=0.3, y=0.0):
    s = lc * 0.5
    g = np.arange(-r, r + 1e-6, s, dtype=np.float32)
    p = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    p = p[np.linalg.norm(p, axis=1) <= r]
    rng = np.random.default_rng(7)
    p = p + rng.uniform(-0.1 * s, 0.1 * s, p.shape).astype(np.float32)
    p[:, 1] += y
    return p.astype(np.float32), np.arange(len(p), dtype=np.int64) * 3 + 5


def expect(exc, fn, *needles, status=None):
    try:
        fn()
    except exc as e:
        text = str(e)
        for n in needles:
            assert n in text, f"{n!r} not in {text!r}"
        if status is not None:
            assert e.status == status and e.status_name, (e.status, e.status_name)
        return e
    raise AssertionError(f"{fn} did not raise {exc.__name__}")


def main(tmp, expected_version):
    assert upres.version() == expected_version, upres.version()
    assert upres.abi_version() == upres.ABI_VERSION
    d = upres.default_params()
    assert d["upres_factor"] == 4.0 and d["lambda_c"] == 0.0, d

    # Parameters: both routes name the bad one.
    e = expect(upres.InvalidParameterError, lambda: upres.Engine(lambda_c=0.1, octaves=0),
               "octaves", status=upres.binding.INVALID_PARAMETER)
    assert isinstance(e, ValueError) and "upres_engine_new" in str(e)
    expect(upres.InvalidParameterError, lambda: upres.Engine(lambda_c=0.1, no_such_knob=1),
           "no_such_knob")
    expect(upres.InvalidParameterError, lambda: upres.Engine.from_json("{broken"), "JSON")
    # The JSON route reaches every engine parameter.
    upres.Engine(lambda_c=0.1, tangent_strength=0.3,
                 obstacles=[{"type": "plane", "point": [0, -1, 0], "normal": [0, 1, 0]}]).close()

    pos, ids = ball()
    eng = upres.Engine(lambda_c=0.1, upres_factor=3, iterations_first=10)
    bad = pos.copy()
    bad[3, 0] = np.nan
    expect(upres.InvalidInputError, lambda: eng.step(bad), "particle 3",
           status=upres.binding.INVALID_INPUT)
    dup = ids.copy()
    dup[4] = dup[1]
    expect(upres.InvalidInputError, lambda: eng.step(pos, ids=dup), "duplicate particle id")
    expect(upres.InvalidInputError, lambda: eng.step(pos, velocities=pos[:-1]), "velocities")
    expect(upres.InvalidInputError, lambda: eng.step(pos, ids=ids[:-1]), "ids")
    expect(upres.InvalidInputError, lambda: eng.step(pos[:, :2]), "shape")
    expect(upres.InvalidInputError, lambda: eng.step(np.zeros((0, 3))), "no particles")
    expect(upres.InvalidInputError, lambda: eng.step(pos, dt=-1.0), "frame time")
    expect(upres.InvalidInputError, lambda: eng.set_colliders(spheres=[((0, 0, 0), -1)]),
           "radius")
    expect(upres.InvalidInputError,
           lambda: eng.set_colliders(sdf=((0, 0, 0), 0.1, np.zeros((2, 2)))), "3-D")
    assert eng.point_count == 0

    # A few frames, then a checkpoint through a file and through bytes.
    vel = np.zeros_like(pos)
    vel[:, 1] = -0.5
    eng.set_colliders(planes=[((0, -0.5, 0), (0, 1, 0))])
    for k in range(3):
        s = eng.step(pos + vel * (k / 24.0), velocities=vel, ids=ids)
        st = eng.stats()
        assert st["frames_done"] == k + 1 and st["initialized"] == (k == 0), st
        assert st["surface_points"] == len(s) > 100
        assert np.allclose(s.positions, s.rest + s.wave[:, None] * s.normals, atol=1e-6)
        assert len(np.unique(s.ids)) == len(s)
        # The quality measures through the C ABI: the ball's points sit in the band.
        q = eng.qa(pos + vel * (k / 24.0))
        assert q["points"] == len(s), q
        assert 0.4 < q["coarse_distance"]["p50"] < 1.5 and q["farther_than_1_5"] == 0.0, q
        assert 0.0 <= q["patch_offset"] < 0.25, q
    expect(upres.InvalidInputError, lambda: eng.qa(bad), "non-finite")
    path = os.path.join(tmp, "py.upst")
    eng.save(path)
    blob = eng.to_bytes()
    a = upres.Engine.load(path)
    b = upres.Engine.from_bytes(blob)
    nxt = pos + vel * (3 / 24.0)
    outs = []
    for e in (eng, a, b):
        e.set_colliders(planes=[((0, -0.5, 0), (0, 1, 0))])
        outs.append(e.step(nxt, velocities=vel, ids=ids))
    for o in outs[1:]:
        for name in upres.Surface.__slots__:
            assert np.array_equal(getattr(o, name), getattr(outs[0], name)), name
    e = expect(upres.UpresIOError, lambda: upres.Engine.load(os.path.join(tmp, "none.upst")),
               "none.upst", status=upres.binding.IO)
    assert isinstance(e, OSError)
    expect(upres.StateError, lambda: upres.Engine.from_bytes(b"not a checkpoint at all"),
           "not an upres checkpoint")
    expect(upres.StateError, lambda: upres.Engine.from_bytes(blob[:-3]))
    expect(upres.UpresIOError, lambda: eng.save(tmp), "directory")
    expect(KeyError, lambda: eng.attribute("colour"), "colour")
    a.close()
    b.close()

    # The test-only panic hook: EnginePanic with the message, the engine reset, the process
    # and the other engines unaffected.
    other = upres.Engine(lambda_c=0.1, upres_factor=3, iterations_first=10)
    other.step(pos, ids=ids)
    os.environ[PANIC_ENV] = "1"
    try:
        e = expect(upres.EnginePanic, lambda: eng.step(nxt, velocities=vel, ids=ids),
                   "internal error (panic)", "test-only panic hook",
                   status=upres.binding.PANIC)
        print("panic:", e)
    finally:
        del os.environ[PANIC_ENV]
    assert eng.point_count == 0
    s = eng.step(nxt, velocities=vel, ids=ids)
    assert eng.stats()["initialized"] and len(s) > 100
    s2 = other.step(pos, ids=ids)
    assert other.stats()["frames_done"] == 2 and len(s2) > 100
    eng.close()
    eng.close()  # twice is harmless
    expect(ValueError, lambda: eng.step(pos), "closed")
    other.close()
    print("ok binding")


if __name__ == "__main__":
    main(*sys.argv[1:])

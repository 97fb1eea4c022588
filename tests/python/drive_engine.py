"""Drives libupres.so through the ctypes package over the frames that tests/python.rs wrote, and
writes every surface attribute of every frame to one file (compared byte for byte with the
Rust API's output of the same frames).

usage: drive_engine.py DATA_DIR OUT_FILE json|struct
  json    parameters through upres_engine_new_from_json, and a checkpoint round trip in the
          middle of the sequence (to_bytes / from_bytes, then the colliders set again)
  struct  parameters through the upres_params struct
"""

import json
import os
import sys

import numpy as np

import upres


def colliders(engine, data):
    c = json.load(open(os.path.join(data, "colliders.json")))
    nx, ny, nz = c["sdf"]["dims"]
    values = np.fromfile(os.path.join(data, c["sdf"]["file"]), dtype="<f4").reshape(nz, ny, nx)
    engine.set_colliders(
        planes=[(p["point"], p["normal"]) for p in c["planes"]],
        spheres=[(s["center"], s["radius"]) for s in c["spheres"]],
        boxes=[(b["min"], b["max"]) for b in c["boxes"]],
        sdf=(c["sdf"]["origin"], c["sdf"]["voxel"], values),
    )


def main(data, out_path, mode):
    meta = json.load(open(os.path.join(data, "meta.json")))
    text = open(os.path.join(data, "params.json")).read()
    if mode == "json":
        engine = upres.Engine.from_json(text)
    else:
        params = json.loads(text)
        assert set(params) <= set(upres.PARAM_FIELDS), params
        engine = upres.Engine(**params)
    colliders(engine, data)
    chunks = []
    for k in range(meta["frames"]):
        pos = np.fromfile(os.path.join(data, f"pos_{k}.f32"), dtype="<f4").reshape(-1, 3)
        vel = np.fromfile(os.path.join(data, f"vel_{k}.f32"), dtype="<f4").reshape(-1, 3)
        ids = np.fromfile(os.path.join(data, f"ids_{k}.i64"), dtype="<i8")
        if mode == "json" and k == meta["frames"] // 2:
            engine = upres.Engine.from_bytes(engine.to_bytes())
            colliders(engine, data)
        s = engine.step(pos, velocities=vel, ids=ids)
        assert len(s) == engine.point_count > 0
        for a in (s.positions, s.rest, s.normals, s.wave, s.curvature, s.amp):
            assert a.dtype == np.float32 and np.isfinite(a).all()
        chunks.append(np.array([len(s)], dtype="<u8").tobytes())
        for a in (s.positions, s.rest, s.normals, s.wave, s.curvature, s.amp):
            chunks.append(a.astype("<f4").tobytes())
        chunks.append(s.ids.astype("<u8").tobytes())
        print(f"frame {k}: {len(s)} points")
    engine.close()
    with open(out_path, "wb") as f:
        f.write(b"".join(chunks))


if __name__ == "__main__":
    main(*sys.argv[1:])

"""Reading the binary PLY meshes ``upres run --mesh-out x.ply`` writes (no bpy here).

Element ``vertex`` with float ``x y z`` (other vertex properties, e.g. normals, are read past),
element ``face`` with ``list uchar int vertex_indices`` (triangles and quads).
"""

import numpy as np

_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "<i2", "int16": "<i2",
    "ushort": "<u2", "uint16": "<u2", "int": "<i4", "int32": "<i4", "uint": "<u4",
    "uint32": "<u4", "float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8",
}


class PlyError(Exception):
    pass


def read(path):
    """(vertices (n, 3) float32, loop vertex indices, loop starts, loop counts)."""
    with open(path, "rb") as f:
        data = f.read()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise PlyError("%s: not a PLY file" % path)
    header = data[:end].decode("ascii", "replace").splitlines()
    body = end + len("end_header\n")
    if "format binary_little_endian 1.0" not in header:
        raise PlyError("%s: not a binary little-endian PLY" % path)
    elements, cur = [], None
    for line in header:
        w = line.split()
        if w[:1] == ["element"]:
            cur = {"name": w[1], "count": int(w[2]), "props": []}
            elements.append(cur)
        elif w[:1] == ["property"] and cur is not None:
            cur["props"].append(w[1:])
    verts = faces = None
    at = body
    for el in elements:
        if el["name"] == "vertex":
            if any(p[0] == "list" for p in el["props"]):
                raise PlyError("%s: list properties on vertices" % path)
            dt = np.dtype([(p[1], _TYPES[p[0]]) for p in el["props"]])
            v = np.frombuffer(data, dtype=dt, count=el["count"], offset=at)
            at += dt.itemsize * el["count"]
            verts = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float32)
        elif el["name"] == "face":
            if el["props"] != [["list", "uchar", "int", "vertex_indices"]]:
                raise PlyError("%s: faces must be 'list uchar int vertex_indices'" % path)
            faces, at = _faces(data, at, el["count"], path)
        else:
            raise PlyError("%s: unexpected element '%s'" % (path, el["name"]))
    if verts is None or faces is None:
        raise PlyError("%s: no vertex or face element" % path)
    idx, starts, counts = faces
    if len(idx) and (idx.min() < 0 or idx.max() >= len(verts)):
        raise PlyError("%s: a face refers to a missing vertex" % path)
    return verts, idx, starts, counts


def _faces(data, at, n, path):
    """Faces in runs of equal vertex counts (upres writes the triangles, then the quads)."""
    idx, counts = [], []
    left = n
    raw = np.frombuffer(data, dtype=np.uint8)
    while left:
        if at >= len(data):
            raise PlyError("%s: truncated faces" % path)
        c = int(raw[at])
        if c < 3:
            raise PlyError("%s: a face with %d vertices" % (path, c))
        rec = 1 + 4 * c
        fit = min(left, (len(data) - at) // rec)
        if fit == 0:
            raise PlyError("%s: truncated faces" % path)
        same = raw[at:at + fit * rec:rec] == c
        k = fit if same.all() else int(np.argmin(same))
        dt = np.dtype([("n", "u1"), ("i", "<i4", (c,))])
        block = np.frombuffer(data, dtype=dt, count=k, offset=at)
        idx.append(block["i"].reshape(-1))
        counts.append(np.full(k, c, dtype=np.int32))
        at += k * rec
        left -= k
    idx = np.concatenate(idx) if idx else np.zeros(0, np.int32)
    counts = np.concatenate(counts) if counts else np.zeros(0, np.int32)
    starts = np.zeros(len(counts), dtype=np.int32)
    if len(counts):
        starts[1:] = np.cumsum(counts)[:-1]
    return (idx.astype(np.int32), starts, counts), at

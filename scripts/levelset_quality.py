#!/usr/bin/python3
"""Smoothness of a level set at its zero crossing, read back with pyopenvdb.

For every zero-crossing voxel (an active voxel with a 6-neighbour of the other sign) the
gradient g = ∇φ is taken by central differences (in voxel units: a distance field has
|g| = 1). The normal turn is half the angle between the gradients one voxel inside and one
voxel outside along n = g/|g| (trilinear samples of the central-difference gradient): a
distance field keeps its gradient along normal lines, so a turn is a kink or a terrace.

Prints the count, the mean / p50 / p90 / p99 turn in degrees and the share of voxels with
|g| in [0.9, 1.1]; `--json` prints the same as JSON. It also prints them over the voxels
away from thin features: where φ one and two voxels inside and outside along n is not
within 0.3 voxel of a distance's (φ ∓ 1, φ ∓ 2), a sheet, a gap or a rim closer than two
voxels puts another face in the stencil, and the turn is that of the other face, not a
kink (an exact distance field of a sheet 3 voxels thick gives a mean of 22°, 4 voxels 3.4°,
6 voxels 0.03°). Their share is printed as `thin`. With `--max-mean`, `--max-p90` or
`--min-unit` it exits with status 1 when a limit is not met (for tests). `--box` restricts
the measure to zero-crossing voxels inside a world box. `--params FILE` (upres's parameter file)
leaves out the voxels within `--solid-margin` voxels (default 4) of its obstacles: there the
surface is cut by the solid on purpose (inside the solid, hidden by it). With `--near A,B`
it measures only the voxels between A and B voxels from the obstacles instead: e.g. the
closure next to a solid, `--near 2,12`. `--obstacle I` takes the distance to the parameter
file's I-th obstacle only (from 0), for the voxels nearer to it than to any other: e.g. the
sphere of a pool, apart from the tank's walls.

    /usr/bin/python3 scripts/levelset_quality.py demo/levelset/levelset.0040.vdb --grid surface
"""

import argparse
import json
import sys

import numpy as np
import pyopenvdb as vdb


def read_dense(path, grid):
    """The grid's active bounding box (plus 3 voxels) as a dense array, its origin index and
    the grid (voxel size, background)."""
    g = vdb.read(path, grid) if grid else vdb.readAll(path)[0][0]
    lo, hi = g.evalActiveVoxelBoundingBox()
    pad = 3
    lo = tuple(int(v) - pad for v in lo)
    hi = tuple(int(v) + pad for v in hi)
    dims = tuple(h - l + 1 for l, h in zip(lo, hi))
    a = np.empty(dims, dtype=np.float32)
    g.copyToArray(a, ijk=lo)
    return g, a, np.array(lo)


def trilinear(field, p):
    """Trilinear samples of `field` (shape X×Y×Z×C) at index positions p (N×3)."""
    b = np.floor(p).astype(np.int64)
    t = p - b
    out = np.zeros((p.shape[0], field.shape[-1]), dtype=np.float64)
    for c in range(8):
        o = np.array([(c >> 2) & 1, (c >> 1) & 1, c & 1])
        w = np.prod(np.where(o == 1, t, 1.0 - t), axis=1)
        i = b + o
        out += w[:, None] * field[i[:, 0], i[:, 1], i[:, 2]]
    return out


def solid_distance(obstacles, w):
    """Smallest signed distance (positive in free space) of world points w (N×3) to the
    obstacles of a parameter file (plane, sphere, box, domain)."""
    s = np.full(len(w), np.inf)
    for o in obstacles:
        t = o["type"]
        if t == "plane":
            n = np.array(o["normal"], dtype=float)
            n /= np.linalg.norm(n)
            d = (w - np.array(o["point"])) @ n
        elif t == "sphere":
            d = np.linalg.norm(w - np.array(o["center"]), axis=1) - o["radius"]
        elif t in ("box", "domain"):
            lo, hi = np.array(o["min"]), np.array(o["max"])
            if t == "domain":
                d = np.min(np.minimum(w - lo, hi - w), axis=1)
            else:
                q = np.maximum(lo - w, w - hi)
                outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
                d = np.where(np.all(q <= 0.0, axis=1), np.max(q, axis=1), outside)
        else:
            raise ValueError(f"unknown obstacle type {t}")
        s = np.minimum(s, d)
    return s


def measure(a, background, box_index=None, keep_fn=None):
    """Returns the measures of the dense level set `a` (world-unit values, voxel size 1 after
    scaling by the caller)."""
    active = np.abs(a) < background * (1.0 - 1e-6)
    neg = a < 0.0
    cross = np.zeros_like(active)
    for axis in range(3):
        for s in (1, -1):
            nb_neg = np.roll(neg, s, axis=axis)
            nb_act = np.roll(active, s, axis=axis)
            cross |= active & nb_act & (nb_neg != neg)
    # Keep away from the array's border (the samples reach 2.5 voxels).
    border = 3
    cross[:border, :, :] = cross[-border:, :, :] = False
    cross[:, :border, :] = cross[:, -border:, :] = False
    cross[:, :, :border] = cross[:, :, -border:] = False
    idx = np.argwhere(cross)
    if box_index is not None:
        lo, hi = box_index
        keep = np.all((idx >= lo) & (idx <= hi), axis=1)
        idx = idx[keep]
    if keep_fn is not None:
        idx = idx[keep_fn(idx)]
    if len(idx) == 0:
        return {"crossing_voxels": 0}
    grad = np.stack(np.gradient(a.astype(np.float64)), axis=-1)
    g0 = grad[idx[:, 0], idx[:, 1], idx[:, 2]]
    mag = np.linalg.norm(g0, axis=1)
    ok = mag > 1e-6
    n = np.zeros_like(g0)
    n[ok] = g0[ok] / mag[ok, None]
    p = idx.astype(np.float64)
    g_in = trilinear(grad, p - n)
    g_out = trilinear(grad, p + n)
    cos = np.sum(g_in * g_out, axis=1) / np.maximum(
        np.linalg.norm(g_in, axis=1) * np.linalg.norm(g_out, axis=1), 1e-30
    )
    turn = 0.5 * np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    phi = a.astype(np.float64)[..., None]
    p0 = phi[idx[:, 0], idx[:, 1], idx[:, 2], 0]
    thin = np.zeros(len(idx), dtype=bool)
    for step in (1.0, 2.0):
        for s in (-1.0, 1.0):
            got = trilinear(phi, p + s * step * n)[:, 0]
            thin |= np.abs(got - (p0 + s * step)) > 0.3
    unit = (mag >= 0.9) & (mag <= 1.1)
    r = {"crossing_voxels": int(len(idx))}
    r.update(stats(turn[ok], unit))
    r["thin_percent"] = float(100.0 * np.mean(thin))
    r.update({"smooth_" + k: v for k, v in stats(turn[ok & ~thin], unit[~thin]).items()})
    r["gradient_p1"] = float(np.percentile(mag, 1))
    r["gradient_p99"] = float(np.percentile(mag, 99))
    return r


def stats(turn, unit):
    """The turn's mean and percentiles and the unit-gradient share (zeros when empty)."""
    if len(turn) == 0:
        return {k: 0.0 for k in ("turn_mean_deg", "turn_p50_deg", "turn_p90_deg",
                                 "turn_p99_deg", "unit_gradient_percent")}
    return {
        "turn_mean_deg": float(np.mean(turn)),
        "turn_p50_deg": float(np.percentile(turn, 50)),
        "turn_p90_deg": float(np.percentile(turn, 90)),
        "turn_p99_deg": float(np.percentile(turn, 99)),
        "unit_gradient_percent": float(100.0 * np.mean(unit)),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("file")
    ap.add_argument("--grid", default=None, help="grid name (default: the first grid)")
    ap.add_argument("--box", default=None, help="world box x0,y0,z0,x1,y1,z1 to measure in")
    ap.add_argument("--params", default=None, help="upres parameter file (its obstacles)")
    ap.add_argument("--solid-margin", type=float, default=4.0, help="voxels (with --params)")
    ap.add_argument("--near", default=None,
                    help="A,B: only the voxels A to B voxels from the obstacles (with --params)")
    ap.add_argument("--obstacle", type=int, default=None,
                    help="I: with --params, only the voxels nearest to obstacle I (from 0)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--max-mean", type=float, default=None)
    ap.add_argument("--max-p90", type=float, default=None)
    ap.add_argument("--min-unit", type=float, default=None, help="percent")
    args = ap.parse_args()
    try:
        g, a, lo = read_dense(args.file, args.grid)
    except Exception as e:  # pyopenvdb raises plain errors (missing file, grid, bad file)
        print(f"levelset_quality: {args.file}: {e}", file=sys.stderr)
        return 2
    h = g.transform.voxelSize()[0]
    box = None
    if args.box:
        v = [float(x) for x in args.box.split(",")]
        if len(v) != 6:
            print("levelset_quality: --box needs six numbers", file=sys.stderr)
            return 2
        # Voxel (i, j, k) is centred at (i, j, k)·h (upres's cell-centred transform).
        box = (np.floor(np.array(v[:3]) / h) - lo, np.ceil(np.array(v[3:]) / h) - lo)
    keep_fn = None
    if (args.near or args.obstacle is not None) and not args.params:
        print("levelset_quality: --near and --obstacle need --params", file=sys.stderr)
        return 2
    if args.params:
        try:
            with open(args.params) as f:
                obstacles = json.load(f).get("obstacles", [])
        except (OSError, ValueError) as e:
            print(f"levelset_quality: {args.params}: {e}", file=sys.stderr)
            return 2
        margin = args.solid_margin * h
        near = None
        if args.near:
            near = [float(x) * h for x in args.near.split(",")]
            if len(near) != 2:
                print("levelset_quality: --near needs two numbers", file=sys.stderr)
                return 2

        one = None
        if args.obstacle is not None:
            if not 0 <= args.obstacle < len(obstacles):
                print(f"levelset_quality: --obstacle {args.obstacle}: the parameter file has "
                      f"{len(obstacles)} obstacles", file=sys.stderr)
                return 2
            one = obstacles[args.obstacle]

        def keep_fn(idx):
            w = (idx + lo) * h
            s = solid_distance(obstacles, w)
            keep = np.ones(len(idx), dtype=bool)
            if one is not None:
                own = solid_distance([one], w)
                keep = own <= s
                s = own
            if near is not None:
                return keep & (s >= near[0]) & (s <= near[1])
            return keep & (s > margin)

    r = measure(a / h, g.background / h, box, keep_fn)
    r["file"] = args.file
    r["grid"] = g.name
    r["voxel_size"] = h
    if args.json:
        print(json.dumps(r))
    elif r["crossing_voxels"] == 0:
        print(f"{args.file} [{g.name}]: no zero-crossing voxels")
    else:
        print(
            f"{args.file} [{g.name}]: {r['crossing_voxels']} zero-crossing voxels, normal turn "
            f"mean {r['turn_mean_deg']:.3f}° p50 {r['turn_p50_deg']:.3f}° "
            f"p90 {r['turn_p90_deg']:.3f}° p99 {r['turn_p99_deg']:.3f}°, "
            f"|∇φ| in [0.9, 1.1]: {r['unit_gradient_percent']:.2f}%; away from thin features "
            f"({r['thin_percent']:.1f}% thin): mean {r['smooth_turn_mean_deg']:.3f}° "
            f"p90 {r['smooth_turn_p90_deg']:.3f}°, |∇φ| in range "
            f"{r['smooth_unit_gradient_percent']:.2f}%"
        )
    fails = []
    if r["crossing_voxels"] == 0 and any(
        x is not None for x in (args.max_mean, args.max_p90, args.min_unit)
    ):
        fails.append("no zero crossing")
    elif r["crossing_voxels"] > 0:
        if args.max_mean is not None and r["turn_mean_deg"] > args.max_mean:
            fails.append(f"mean turn {r['turn_mean_deg']:.3f}° > {args.max_mean}°")
        if args.max_p90 is not None and r["turn_p90_deg"] > args.max_p90:
            fails.append(f"p90 turn {r['turn_p90_deg']:.3f}° > {args.max_p90}°")
        if args.min_unit is not None and r["unit_gradient_percent"] < args.min_unit:
            fails.append(f"unit gradient {r['unit_gradient_percent']:.2f}% < {args.min_unit}%")
    for f in fails:
        print(f"levelset_quality: FAIL: {f}", file=sys.stderr)
    return 1 if fails else 0


if __name__ == "__main__":
    sys.exit(main())

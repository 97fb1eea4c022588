#!/usr/bin/env python3
"""Signed offset of the up-resed surface from the coarse particles' surface, per frame.

For each level-set file written by `upres demo` or `upres run --levelset-out` (grids `surface`
and `coarse`), samples the `coarse` grid where `surface` crosses zero and prints the mean and
percentiles in units of λc. A surface that sinks into the liquid over a shot shows as a
falling mean.

usage: scripts/surface-offset.py LAMBDA_C FILE.vdb [FILE.vdb ...]
Needs python3-openvdb and numpy (scripts/setup-debian.sh installs both).
"""
import sys

import numpy as np
import pyopenvdb as vdb


def offsets(path, lc):
    s = vdb.read(path, "surface")
    c = vdb.read(path, "coarse")
    half = 0.5 * s.transform.voxelSize()[0]
    acc = c.getConstAccessor()
    vals = []
    for it in s.citerOnValues():
        if it.count != 1 or abs(it.value) > half:
            continue
        ijk = c.transform.worldToIndexCellCentered(s.transform.indexToWorld(it.min))
        vals.append(acc.probeValue(ijk)[0])
    return np.array(vals) / lc


def main():
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    lc = float(sys.argv[1])
    for path in sys.argv[2:]:
        v = offsets(path, lc)
        if v.size == 0:
            print(f"{path}: no zero crossing")
            continue
        p10, p50, p90 = np.percentile(v, [10, 50, 90])
        print(f"{path}: mean {v.mean():+.3f} p10 {p10:+.3f} p50 {p50:+.3f} p90 {p90:+.3f} λc "
              f"({v.size} voxels)")


if __name__ == "__main__":
    main()

#!/usr/bin/env python3
"""A long `upres run` through the whole command-line path: checkpoints, level sets, meshes.

    scripts/soak.py [--frames 1000] [--loop 48] [--upres target/release/upres] [--dir DIR]

The built-in solver's double drop (`upres demo`, 24 cells) gives `--loop` coarse frames as
VDB points (each is then read by a reader process); they are linked in a loop to `--frames`
frames (each pass jumps back to the drops' start, which the engine sees as liquid teleporting, as a looped cache does). The run writes
surface points, a level set and a mesh per frame and a checkpoint per frame (the newest 3
kept). While it runs, the upres process is sampled at frames 1, 100, 500 and 1,000 (and every
--every frames): resident memory (VmRSS) and its peak (VmHWM), open file descriptors and live
VDB reader processes. At the end it reports the per-frame time trend (mean seconds per block
of 100 frames and the slope of a straight-line fit), the file descriptors and reader
processes left, and the temporary files left in the output folders. Exit status 1 when the
peak memory grows by more than 5% between frame 100 and the last frame, more descriptors are
open in each of the last three samples than at frame 100, or anything is left.
"""

import argparse
import os
import re
import subprocess
import sys
import tempfile

FRAME_LINE = re.compile(r"frame (-?\d+): \d+ coarse -> \d+ surface points in ([0-9.]+) s")


def status_kb(pid, key):
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1])
    return 0


def readers(parent=None, needle=None):
    """VDB reader processes (`upres __vdb-worker`), children of `parent` or naming `needle`."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/cmdline", "rb") as f:
                cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
            with open(f"/proc/{pid}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        except OSError:
            continue
        if "__vdb-worker" not in cmd:
            continue
        if (parent is not None and ppid == parent) or (needle and needle in cmd):
            found.append(int(pid))
    return found


def sample(pid):
    return {
        "rss_mb": status_kb(pid, "VmRSS") / 1024,
        "hwm_mb": status_kb(pid, "VmHWM") / 1024,
        "fds": len(os.listdir(f"/proc/{pid}/fd")),
        "readers": len(readers(parent=pid)),
    }


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--loop", type=int, default=48)
    ap.add_argument("--every", type=int, default=100)
    ap.add_argument("--upres", default="target/release/upres")
    ap.add_argument("--dir", help="work folder (default: a temporary one, removed after)")
    a = ap.parse_args()

    tmp = None if a.dir else tempfile.TemporaryDirectory(prefix="upres-soak-")
    work = a.dir or tmp.name
    scene = os.path.join(work, "scene")
    subprocess.run([a.upres, "-q", "demo", "--out", scene, "--frames", str(a.loop),
                    "--resolution", "24"], check=True)
    looped = os.path.join(work, "looped")
    os.makedirs(looped, exist_ok=True)
    for f in range(1, a.frames + 1):
        src = os.path.join(scene, "coarse", f"coarse.{(f - 1) % a.loop + 1:04d}.vdb")
        dst = os.path.join(looped, f"coarse.{f:04d}.vdb")
        if not os.path.lexists(dst):
            os.symlink(os.path.abspath(src), dst)
    out = os.path.join(work, "out")
    cmd = [a.upres, "-v", "run", os.path.join(looped, "coarse.$F4.vdb"),
           "--params", os.path.join(scene, "params.json"),
           "--points-out", os.path.join(out, "surf", "s.$F4.ply"),
           "--levelset-out", os.path.join(out, "ls", "l.$F4.vdb"),
           "--mesh-out", os.path.join(out, "mesh", "m.$F4.obj"),
           "--state", os.path.join(out, "state"), "--keep-checkpoints", "3"]
    print("$", " ".join(cmd), flush=True)
    p = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    marks = {1, 100, 500, 1000, a.frames}
    times, samples, last_sample = [], {}, None
    for line in p.stderr:
        m = FRAME_LINE.search(line)
        if not m:
            if "ERROR" in line or "error" in line or line.startswith("upres:"):
                print(line, end="", file=sys.stderr)
            continue
        k = len(times) + 1
        times.append(float(m.group(2)))
        if k in marks or k % a.every == 0:
            try:
                s = sample(p.pid)
            except OSError:
                continue
            samples[k] = s
            last_sample = s
            print(f"frame {k:5d}: {times[-1]:.3f} s, RSS {s['rss_mb']:.1f} MiB, peak "
                  f"{s['hwm_mb']:.1f} MiB, {s['fds']} fds, {s['readers']} readers", flush=True)
    code = p.wait()
    print(f"upres exited {code} after {len(times)} frames")

    bad = []
    if code != 0 or len(times) != a.frames:
        bad.append(f"the run ended with {code} after {len(times)} of {a.frames} frames")
    left_readers = readers(needle=looped)
    temporaries = [os.path.join(d, n) for d, _, names in os.walk(out) for n in names
                   if n.startswith(".") and ".tmp." in n]
    print(f"left at the end: {len(left_readers)} reader processes, {len(temporaries)} "
          f"temporary files")
    if left_readers or temporaries:
        bad.append("reader processes or temporary files left")
    first = min((k for k in samples if k >= 100), default=None)
    if first is not None and last_sample is not None:
        ref = samples[first]
        growth = last_sample["hwm_mb"] / ref["hwm_mb"] - 1
        # A descriptor open for the file being written shows in single samples: a leak shows
        # in all of the last three.
        late = [samples[k]["fds"] for k in sorted(samples)[-3:]]
        fd_growth = min(late) - ref["fds"]
        print(f"peak memory frame {first} -> last: {ref['hwm_mb']:.1f} -> "
              f"{last_sample['hwm_mb']:.1f} MiB ({100 * growth:+.1f}%); fds {ref['fds']} -> "
              f"{last_sample['fds']}")
        if growth > 0.05:
            bad.append(f"peak memory grew {100 * growth:.1f}%")
        if fd_growth > 0:
            bad.append(f"{fd_growth} more file descriptors open")
    block = 100 if len(times) >= 200 else max(1, len(times) // 4)
    means = [sum(times[i:i + block]) / len(times[i:i + block])
             for i in range(0, len(times), block)]
    print(f"seconds per frame, mean per {block} frames: " + " ".join(f"{m:.3f}" for m in means))
    if len(times) > 2:
        n = len(times)
        xm, ym = (n - 1) / 2, sum(times) / n
        slope = sum((i - xm) * (t - ym) for i, t in enumerate(times)) / sum(
            (i - xm) ** 2 for i in range(n))
        print(f"trend: {1000 * slope:+.3f} ms per frame per frame (mean {ym:.3f} s)")
    for b in bad:
        print("FAIL:", b)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())

"""Running the ``upres`` program over a Blender liquid bake (no bpy here: plain Python).

The add-on runs upres as a subprocess rather than loading ``libupres.so`` into Blender:
- the VDB caches are read by the ``upres`` program's OpenVDB bridge (libupres.so has no
  OpenVDB, by design, so it could not read the bake), in reader processes with memory and
  time limits: a damaged cache is an error message, never a crash of Blender;
- the level set and mesh outputs come from the same program, with its atomic writes;
- Blender's UI stays responsive (a modal operator polls the process) and cancelling is a
  signal: upres stops at a safe point and every frame it wrote is complete.
"""

import json
import os
import queue
import re
import shutil
import signal
import subprocess
import threading

#: Blender's liquid cache file of one frame, relative to the cache directory.
CACHE_PATTERN = os.path.join("data", "fluid_data_$F4.vdb")
#: What ``upres run -v`` logs after each frame.
FRAME_LINE = re.compile(r"frame (-?\d+): (\d+) coarse -> (\d+) surface points in ([0-9.]+) s")


class UpresError(Exception):
    """A problem to report to the user (one line, no traceback)."""


def cache_file(cache_dir, frame):
    return os.path.join(cache_dir, CACHE_PATTERN.replace("$F4", "%04d" % frame))


def find_program(configured):
    """The upres executable: the configured path, else ``upres`` on the PATH."""
    if configured:
        p = os.path.expanduser(configured)
        if os.path.isfile(p) and os.access(p, os.X_OK):
            return p
        raise UpresError(
            "upres program not found at '%s': set its path in the add-on preferences "
            "(Edit > Preferences > Add-ons > upres)" % configured
        )
    p = shutil.which("upres")
    if not p:
        raise UpresError(
            "upres program not found on the PATH: install it (cargo install --path .) or set "
            "its path in the add-on preferences (Edit > Preferences > Add-ons > upres)"
        )
    return p


def check_bake(cache_dir, first, last):
    """Raises UpresError unless every frame first..last has its cache file."""
    if last < first:
        raise UpresError("empty frame range %d-%d" % (first, last))
    missing = [f for f in range(first, last + 1) if not os.path.isfile(cache_file(cache_dir, f))]
    if len(missing) == last - first + 1:
        raise UpresError(
            "no bake: no cache file for frames %d-%d in %s (e.g. %s): bake the liquid first "
            "(Physics > Fluid > Cache: Bake All, or Bake Data)"
            % (first, last, os.path.join(cache_dir, "data"), os.path.basename(cache_file(cache_dir, first)))
        )
    if missing:
        raise UpresError(
            "the bake is incomplete: frame %d has no cache file %s (bake frames %d-%d, or "
            "narrow the frame range)" % (missing[0], cache_file(cache_dir, missing[0]), first, last)
        )


def outputs(out_dir):
    """Output patterns of one up-res run."""
    return {
        "points": os.path.join(out_dir, "points.$F4.ply"),
        "levelset": os.path.join(out_dir, "surface.$F4.vdb"),
        "mesh": os.path.join(out_dir, "mesh.$F4.ply"),
    }


def command(program, cache_dir, out_dir, first, last, lambda_c, upres_factor, amplitude,
            wave_speed, fps, time_scale, obstacles=()):
    """The ``upres run`` command line; `obstacles` are upres obstacle objects (the domain's
    walls), in the cache's frame."""
    o = outputs(out_dir)
    extra = ["--set", "obstacles=" + json.dumps(list(obstacles))] if obstacles else []
    return [
        program, "run", os.path.join(cache_dir, CACHE_PATTERN), *extra,
        "--frames", "%d-%d" % (first, last),
        "--lambda-c", repr(float(lambda_c)),
        "--upres-factor", repr(float(upres_factor)),
        "--amplitude", repr(float(amplitude)),
        "--wave-speed", repr(float(wave_speed)),
        "--fps", repr(float(fps)),
        "--velocity-scale", repr(float(time_scale)),
        "--points-out", o["points"],
        "--levelset-out", o["levelset"],
        "--mesh-out", o["mesh"],
        "-v",
    ]


class Job:
    """One ``upres run`` in the background: progress from its log, cancel by SIGTERM."""

    def __init__(self, cmd, first, last):
        self.cmd = cmd
        self.first, self.last = first, last
        self.total = last - first + 1
        self.done = []
        self.seconds = []
        self.lines = []
        self._queue = queue.Queue()
        self.proc = None
        self.returncode = None

    def start(self):
        try:
            self.proc = subprocess.Popen(
                self.cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE, env=dict(os.environ, RUST_LOG="info"),
            )
        except OSError as e:
            raise UpresError("cannot start %s: %s" % (self.cmd[0], e))
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for raw in self.proc.stderr:
            self._queue.put(raw.decode("utf-8", "replace").rstrip("\n"))
        self._queue.put(None)

    def poll(self):
        """Takes in what the process logged; True while it runs."""
        ended = False
        while True:
            try:
                line = self._queue.get_nowait()
            except queue.Empty:
                break
            if line is None:
                ended = True
                continue
            self.lines.append(line)
            m = FRAME_LINE.search(line)
            if m:
                self.done.append(int(m.group(1)))
                self.seconds.append(float(m.group(4)))
        if ended or self.proc.poll() is not None:
            if self.proc.poll() is None:
                return True
            if not ended:
                return True  # the log is still draining
            self.returncode = self.proc.returncode
            return False
        return True

    def cancel(self):
        """Asks upres to stop (it finishes the file it writes) and waits for it."""
        if self.proc and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()

    def error(self):
        """The failure to report, from upres' own message."""
        for line in reversed(self.lines):
            if line.startswith("error:"):
                return "upres: " + line[len("error:"):].strip()
        tail = [l for l in self.lines if l.strip()][-1:] or ["no message"]
        return "upres exited with code %s: %s" % (self.returncode, tail[0])

"""The add-on end to end in a headless Blender, on a scene baked by bake_liquid.py:

    blender -b --factory-startup SCENE.blend --python-exit-code 1 \
        --python tests/blender/addon_test.py -- ADDON.zip UPRES_BINARY RENDER.png

Installs and enables the add-on from its zip, checks its error reports (missing program, no
bake), up-reses the bake with the operator, checks that the result object's geometry changes
from frame to frame and lies on the liquid (Blender's own liquid mesh, baked too), renders a
frame with Cycles on the CPU and with EEVEE, and prints one line `UPRES_ADDON_RESULT {json}`. Any failed
check raises (exit code 1).
"""

import json
import os
import sys
import time

import bpy
from mathutils import Vector
from mathutils.bvhtree import BVHTree

ZIP, UPRES, PNG = sys.argv[sys.argv.index("--") + 1:][:3]
FIRST, LAST = 1, 5


def check(cond, what):
    if not cond:
        raise AssertionError(what)


def domain():
    return bpy.data.objects["Domain"]


def run_operator():
    with bpy.context.temp_override(object=domain(), active_object=domain()):
        return bpy.ops.upres.upres()


def expect_error(text):
    try:
        run_operator()
    except RuntimeError as e:  # an operator's ERROR report, in background mode
        check(text in str(e), "expected '%s' in: %s" % (text, e))
        return str(e).strip()
    raise AssertionError("the operator succeeded; expected an error with '%s'" % text)


result = {}

# Install and enable.
bpy.ops.preferences.addon_install(filepath=ZIP, overwrite=True)
bpy.ops.preferences.addon_enable(module="upres_blender")
prefs = bpy.context.preferences.addons["upres_blender"].preferences
s = domain().upres
s.upres_factor = 3.0
s.use_cache_range = False
s.frame_start, s.frame_end = FIRST, LAST

# Errors are reports, not tracebacks.
prefs.program = "/nonexistent/upres"
result["error_program"] = expect_error("upres program not found")
prefs.program = UPRES
s.frame_start, s.frame_end = 100, 102
result["error_no_bake"] = expect_error("no bake")
s.frame_start, s.frame_end = FIRST, LAST

# Up-res.
t = time.time()
check(run_operator() == {"FINISHED"}, "operator did not finish")
result["operator_s"] = time.time() - t
result["status"] = s.status
ob = bpy.data.objects.get("Domain_upres")
check(ob is not None and ob.type == "MESH", "no result object Domain_upres")
out = os.path.join(bpy.path.abspath(domain().modifiers["Fluid"].domain_settings.cache_directory),
                   "upres")
for f in range(FIRST, LAST + 1):
    for name in ("points.%04d.ply", "surface.%04d.vdb", "mesh.%04d.ply"):
        check(os.path.isfile(os.path.join(out, name % f)), "missing output " + name % f)

# Cancelling (what Esc does in the UI): upres stops at a safe point, the frames done are
# complete and kept.
import upres_blender  # noqa: E402  (the installed add-on)

runner = upres_blender.runner
cdir = os.path.dirname(out)
cancel_dir = os.path.join(cdir, "upres_cancelled")
cmd = runner.command(UPRES, cdir, cancel_dir, FIRST, LAST, lam_c := upres_blender.lambda_c(
    domain(), domain().modifiers["Fluid"].domain_settings), 3.0, 0.125, 8.0, 24.0, 1.0)
job = runner.Job(cmd, FIRST, LAST)
job.start()
while job.poll() and not job.done:
    time.sleep(0.02)
job.cancel()
while job.poll():
    time.sleep(0.02)
check(job.returncode == 143, "cancelled upres exited with %s: %s" % (job.returncode, job.lines[-3:]))
check(len(job.done) < LAST - FIRST + 1, "the job ended before it was cancelled")
for f in job.done:
    check(os.path.isfile(os.path.join(cancel_dir, "mesh.%04d.ply" % f)), "frame %d lost" % f)
left = [n for n in os.listdir(cancel_dir) if "tmp" in n.lower()]
check(not left, "temporary files left: %s" % left)
result["cancel"] = {"frames_done": job.done, "returncode": job.returncode,
                    "message": [l for l in job.lines if "stopped" in l][-1:]}

# The geometry follows the timeline and lies on the liquid.
scene = bpy.context.scene
# The domain's world size: its original mesh (2 m cube) times its scale.
lam = 2.0 * domain().matrix_world.to_scale()[0] / domain().modifiers["Fluid"].domain_settings.resolution_max
frames = {}
for f in (2, 4):
    scene.frame_set(f)
    dg = bpy.context.evaluated_depsgraph_get()
    m = ob.matrix_world
    verts = [m @ v.co for v in ob.data.vertices]
    check(len(verts) > 1000, "frame %d: %d vertices" % (f, len(verts)))
    # Blender's own liquid mesh of this frame, world space.
    dom = domain().evaluated_get(dg)
    dm = dom.matrix_world
    tris = dom.to_mesh()
    check(len(tris.vertices) > 0, "frame %d: Blender baked no liquid mesh" % f)
    bvh = BVHTree.FromPolygons([dm @ v.co for v in tris.vertices],
                               [tuple(p.vertices) for p in tris.polygons])
    dom.to_mesh_clear()
    step = max(1, len(verts) // 2000)
    dist = sorted(bvh.find_nearest(v)[3] for v in verts[::step])
    lo = Vector([min(v[k] for v in verts) for k in range(3)])
    hi = Vector([max(v[k] for v in verts) for k in range(3)])
    frames[f] = {
        "vertices": len(verts),
        "faces": len(ob.data.polygons),
        "bbox": [list(lo), list(hi)],
        "dist_median_lc": dist[len(dist) // 2] / lam,
        "dist_p95_lc": dist[int(0.95 * (len(dist) - 1))] / lam,
    }
    check(frames[f]["dist_median_lc"] < 0.5, "frame %d: off the liquid: %s" % (f, frames[f]))
    check(frames[f]["dist_p95_lc"] < 1.5, "frame %d: off the liquid: %s" % (f, frames[f]))
check(frames[2]["bbox"] != frames[4]["bbox"] and frames[2]["vertices"] != frames[4]["vertices"],
      "the geometry does not change between frames 2 and 4")
result["frames"] = frames
result["lambda_c"] = lam

# Render frame 4 with Cycles on the CPU (Debian's Blender has no OpenImageDenoise) and EEVEE.
scene.frame_set(4)
for o in scene.objects:
    if o.name in ("Domain", "Liquid"):
        o.hide_render = True
cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
scene.collection.objects.link(cam)
target = domain().matrix_world.translation
cam.location = target + Vector((3.5, -4.5, 2.5)) * domain().matrix_world.to_scale()[0]
cam.rotation_euler = (target - cam.location).to_track_quat("-Z", "Y").to_euler()
scene.camera = cam
sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
sun.rotation_euler = (0.7, 0.2, 0.5)
scene.collection.objects.link(sun)
scene.cycles.device = "CPU"
scene.cycles.samples = 8
scene.cycles.use_denoising = False
scene.render.resolution_x, scene.render.resolution_y = 160, 120
scene.render.resolution_percentage = 100
scene.render.image_settings.file_format = "PNG"


def render(engine, path):
    scene.render.engine = engine
    scene.render.filepath = path
    t = time.time()
    bpy.ops.render.render(write_still=True)
    check(os.path.isfile(path), "no %s render written" % engine)
    return list(bpy.data.images.load(path).pixels), time.time() - t


# Each renderer with and without the up-resed object: the object is what changes the picture.
for engine, path in (("CYCLES", PNG), ("BLENDER_EEVEE", PNG + ".eevee.png")):
    ob.hide_render = False
    px, secs = render(engine, path)
    lum = [0.3 * px[i] + 0.6 * px[i + 1] + 0.1 * px[i + 2] for i in range(0, len(px), 4)]
    check(max(lum) - min(lum) > 0.1, "the %s render is flat" % engine)
    ob.hide_render = True
    other, _ = render(engine, path + ".without.png")
    changed = sum(1 for i in range(0, len(px), 4) if abs(px[i] - other[i]) > 0.05) / (len(px) // 4)
    check(changed > 0.02, "the up-resed object does not show in the %s render (%.3f)"
          % (engine, changed))
    result[engine.lower() + "_render_s"] = secs
    result[engine.lower() + "_pixels_changed_by_object"] = changed
ob.hide_render = False

# The wrong cache format is a report too (last: it changes the domain).
domain().modifiers["Fluid"].domain_settings.cache_data_format = "UNI"
result["error_format"] = expect_error("upres reads OpenVDB caches")

print("UPRES_ADDON_RESULT " + json.dumps(result))

"""The README's Blender picture: a liquid baked by Blender, its own mesh (left) and the surface
upres makes of the same bake with the add-on (right), rendered by Cycles on the CPU.

    blender -b --factory-startup --python scripts/blender_before_after.py -- \
        OUT.png WORK_DIR [--upres target/release/upres] [--resolution 32] [--frame 24]
        [--camera X Y Z] [--target X Y Z] [--size W H] [--samples N]

WORK_DIR receives the bake and the up-res (reused if present: delete it to start over).
"""

import argparse
import os
import runpy
import sys

import bpy
import numpy as np
from mathutils import Vector

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
p = argparse.ArgumentParser(prog="blender_before_after.py")
p.add_argument("out")
p.add_argument("work")
p.add_argument("--upres", default=os.path.join(REPO, "target", "release", "upres"))
p.add_argument("--resolution", type=int, default=32)
p.add_argument("--frame", type=int, default=24)
p.add_argument("--size", type=int, nargs=2, default=(400, 300))
p.add_argument("--samples", type=int, default=48)
p.add_argument("--camera", type=float, nargs=3, default=(3.3, -4.3, 3.0))
p.add_argument("--target", type=float, nargs=3, default=(0.0, 0.0, 0.7))
a = p.parse_args(argv)
work = os.path.abspath(a.work)
blend = os.path.join(work, "scene.blend")

# Bake (tests/blender/bake_liquid.py: a dam break against an obstacle, Blender's mesh too).
if not os.path.isfile(blend):
    sys.argv = ["bake_liquid.py", "--", work, "--resolution", str(a.resolution), "--frames", "1",
                str(a.frame), "--obstacle", "--mesh", "--blend", blend]
    runpy.run_path(os.path.join(REPO, "tests", "blender", "bake_liquid.py"), run_name="__main__")
bpy.ops.wm.open_mainfile(filepath=blend)

# The add-on from the repository, and the up-res.
sys.path.insert(0, os.path.join(REPO, "blender_addon"))
import addon_utils  # noqa: E402

addon_utils.enable("upres_blender", default_set=True)
import upres_blender  # noqa: E402

bpy.context.preferences.addons["upres_blender"].preferences.program = os.path.abspath(a.upres)
scene = bpy.context.scene
domain = bpy.data.objects["Domain"]
s = domain.upres
s.use_cache_range = False
s.frame_start, s.frame_end = 1, a.frame
if not os.path.isfile(os.path.join(work, "cache", "upres", "mesh.%04d.ply" % a.frame)):
    with bpy.context.temp_override(object=domain, active_object=domain):
        bpy.ops.upres.upres()
else:
    upres_blender.result_object(bpy.context, domain, 1, a.frame)
ob = bpy.data.objects["Domain_upres"]
mat = ob.data.materials[0]
domain.data.materials.clear()
domain.data.materials.append(mat)

# Stage: floor, sun, sky, camera.
scene.frame_set(a.frame)
bpy.data.objects["Liquid"].hide_render = True
bpy.ops.mesh.primitive_plane_add(size=8.0, location=(0.0, 0.0, -0.01))
floor = bpy.context.active_object
fm = bpy.data.materials.new("floor")
fm.diffuse_color = (0.5, 0.5, 0.5, 1.0)
fm.use_nodes = True
fm.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (0.45, 0.45, 0.42, 1)
floor.data.materials.append(fm)
sun = bpy.data.objects.new("Sun", bpy.data.lights.new("Sun", "SUN"))
sun.data.energy = 3.0
sun.rotation_euler = (0.6, 0.25, 0.9)
scene.collection.objects.link(sun)
world = bpy.data.worlds.new("sky")
world.use_nodes = True
world.node_tree.nodes["Background"].inputs["Color"].default_value = (0.55, 0.65, 0.8, 1.0)
scene.world = world
cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
scene.collection.objects.link(cam)
cam.location = Vector(a.camera)
cam.rotation_euler = (Vector(a.target) - cam.location).to_track_quat("-Z", "Y").to_euler()
scene.camera = cam

scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = a.samples
scene.cycles.use_denoising = False
scene.render.resolution_x, scene.render.resolution_y = a.size
scene.render.resolution_percentage = 100
scene.render.image_settings.file_format = "PNG"


def render(show_upres):
    ob.hide_render = not show_upres
    domain.hide_render = show_upres
    path = os.path.join(work, "upres.png" if show_upres else "blender.png")
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    img = bpy.data.images.load(path)
    px = np.array(img.pixels[:], dtype=np.float32).reshape(a.size[1], a.size[0], 4)
    bpy.data.images.remove(img)
    return px


left, right = render(False), render(True)
both = np.concatenate([left, np.ones((a.size[1], 4, 4), np.float32), right], axis=1)
img = bpy.data.images.new("before_after", both.shape[1], both.shape[0])
img.pixels = both.ravel()
img.filepath_raw = os.path.abspath(a.out)
img.file_format = "PNG"
img.save()
print("wrote", a.out, "frame", a.frame)

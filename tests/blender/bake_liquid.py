"""Bakes a tiny Blender liquid headless, cache format OpenVDB.

    blender -b --factory-startup --python tests/blender/bake_liquid.py -- OUT_DIR \
        [--resolution 24] [--frames 1 6] [--scene dam|drop] [--obstacle] [--mesh]
        [--domain-scale S] [--blend OUT.blend]

OUT_DIR/cache receives the bake (cache/data/fluid_data_NNNN.vdb per frame). The scene is a
2 m cube domain (times --domain-scale, left unapplied on the object, which also stands
rotated and moved) with a block of liquid collapsing in it (dam: a dam break) or falling
freely from its middle (drop); with --obstacle a box stands in its way. --mesh also bakes
Blender's own liquid mesh (for comparisons). --blend saves the scene with the bake.
"""

import argparse
import os
import sys

import bpy


def args():
    argv = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
    p = argparse.ArgumentParser(prog="bake_liquid.py")
    p.add_argument("out")
    p.add_argument("--resolution", type=int, default=24)
    p.add_argument("--frames", type=int, nargs=2, default=(1, 6))
    p.add_argument("--scene", choices=("dam", "drop"), default="dam")
    p.add_argument("--obstacle", action="store_true")
    p.add_argument("--mesh", action="store_true")
    p.add_argument("--domain-scale", type=float, default=0.0)
    p.add_argument("--blend")
    return p.parse_args(argv)


def cube(name, location, scale):
    bpy.ops.mesh.primitive_cube_add(size=2.0, location=location)
    ob = bpy.context.active_object
    ob.name = name
    ob.scale = scale
    bpy.ops.object.transform_apply(location=False, rotation=False, scale=True)
    return ob


def main():
    a = args()
    out = os.path.abspath(a.out)
    cache = os.path.join(out, "cache")
    os.makedirs(cache, exist_ok=True)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.frame_start, scene.frame_end = a.frames

    domain = cube("Domain", (0.0, 0.0, 1.0), (1.0, 1.0, 1.0))
    mod = domain.modifiers.new("Fluid", "FLUID")
    mod.fluid_type = "DOMAIN"
    d = mod.domain_settings
    d.domain_type = "LIQUID"
    d.resolution_max = a.resolution
    d.cache_directory = cache
    d.cache_type = "ALL"
    d.cache_frame_start, d.cache_frame_end = a.frames
    d.cache_data_format = "OPENVDB"
    d.use_mesh = a.mesh
    # FLIP particles in the whole liquid, not only near its surface (Blender's default band
    # of 3 cells leaves the inside of thick liquid empty: upres would see a hollow shell).
    d.particle_band_width = 1000.0

    if a.scene == "dam":
        flow = cube("Liquid", (-0.55, 0.0, 0.9), (0.4, 0.9, 0.85))
    else:
        flow = cube("Liquid", (0.0, 0.0, 1.5), (0.3, 0.3, 0.3))
    fm = flow.modifiers.new("Fluid", "FLUID")
    fm.fluid_type = "FLOW"
    fm.flow_settings.flow_type = "LIQUID"
    fm.flow_settings.flow_behavior = "GEOMETRY"
    flow.hide_render = True

    if a.obstacle:
        obstacle = cube("Obstacle", (0.45, 0.0, 0.3), (0.2, 0.35, 0.3))
        om = obstacle.modifiers.new("Fluid", "FLUID")
        om.fluid_type = "EFFECTOR"

    if a.domain_scale > 0.0:
        # Move, rotate and scale the domain (left unapplied) with everything in it: the
        # cache is in the domain's own frame.
        for ob in bpy.context.scene.objects:
            if ob is not domain:
                ob.parent = domain
                ob.matrix_parent_inverse = domain.matrix_world.inverted()
        domain.scale = (a.domain_scale,) * 3
        domain.rotation_euler = (0.0, 0.0, 0.5)
        domain.location = (1.5, -0.5, a.domain_scale)
        bpy.context.view_layer.update()

    with bpy.context.temp_override(object=domain, active_object=domain):
        bpy.ops.fluid.bake_all()
    if a.blend:
        bpy.ops.wm.save_as_mainfile(filepath=os.path.abspath(a.blend))
    print("baked", cache)


main()

"""upres for Blender: surface turbulence on a baked liquid.

A panel in Physics properties of a liquid domain runs the ``upres`` program over the bake
(OpenVDB cache) and shows the up-resed surface as a mesh object that follows the timeline.
See docs/blender.md in the upres repository.
"""

bl_info = {
    "name": "upres Surface Turbulence",
    "author": "upres contributors",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "Properties > Physics > upres Surface Turbulence (liquid domain)",
    "description": "Up-res a baked liquid with surface turbulence (Mercier et al. 2015)",
    "category": "Physics",
}

import os
import time

import bpy
from bpy.app.handlers import persistent
from mathutils import Matrix, Vector

from . import plymesh, runner

MESH_KEY = "upres_mesh"  # object property: the mesh pattern ("...mesh.$F4.ply")
RANGE_KEY = "upres_frames"
LOADED_KEY = "upres_loaded"  # "frame:mtime" of the geometry shown

# ---------------------------------------------------------------------------------------------
# The domain


def liquid_domain(ob):
    """The fluid domain settings of a liquid domain object, else None."""
    if ob is None or ob.type != "MESH":
        return None
    for m in ob.modifiers:
        if m.type == "FLUID" and m.fluid_type == "DOMAIN":
            d = m.domain_settings
            return d if d.domain_type == "LIQUID" else None
    return None


def domain_box(ob):
    """The domain's box in its local frame: (min corner, world-scaled size). From the
    original mesh: the object's bounds and dimensions are those of the baked liquid."""
    n = len(ob.data.vertices)
    if n == 0:
        return Vector((0.0, 0.0, 0.0)), Vector((0.0, 0.0, 0.0))
    co = [0.0] * (3 * n)
    ob.data.vertices.foreach_get("co", co)
    lo = Vector([min(co[k::3]) for k in range(3)])
    hi = Vector([max(co[k::3]) for k in range(3)])
    s = ob.matrix_world.to_scale()
    return lo, Vector([(hi[k] - lo[k]) * abs(s[k]) for k in range(3)])


def lambda_c(ob, d):
    """The coarse length λc: the domain's largest side (world units) over its resolution."""
    return max(domain_box(ob)[1]) / d.resolution_max


def hollow_warning(d):
    """A warning when Blender keeps FLIP particles only near the surface (its narrow band):
    liquid thicker than twice the band is hollow for upres, which then sees inner surfaces."""
    if d.particle_band_width * 2.0 < d.resolution_max:
        return ("Narrow Band Width %g: thick liquid has no particles inside; set Physics > "
                "Fluid > Liquid > Narrow Band Width to %d or more and bake again"
                % (d.particle_band_width, (d.resolution_max + 1) // 2))
    return None


def cache_dir(d):
    return os.path.normpath(bpy.path.abspath(d.cache_directory))


def out_dir(d):
    return os.path.join(cache_dir(d), "upres")


def cache_to_domain(ob):
    """Matrix from the cache's frame to the domain object's local frame.

    Blender's liquid cache holds positions in world units (the domain's scale applied)
    from the corner of the domain's bounding box, in the domain's own axes."""
    lo = domain_box(ob)[0]
    s = ob.matrix_world.to_scale()
    return Matrix.Translation(lo) @ Matrix.Diagonal((1.0 / s[0], 1.0 / s[1], 1.0 / s[2], 1.0))


#: Blender's domain borders: (setting, axis, side) in the domain's own axes.
BORDERS = (
    ("use_collision_border_left", 0, 0), ("use_collision_border_right", 0, 1),
    ("use_collision_border_front", 1, 0), ("use_collision_border_back", 1, 1),
    ("use_collision_border_bottom", 2, 0), ("use_collision_border_top", 2, 1),
)


def border_walls(ob, d):
    """upres obstacles for the domain's closed borders, in the cache's frame: planes one cell
    inside the box (mantaflow's outer cells are the walls), normals into the liquid."""
    size = domain_box(ob)[1]
    dx = lambda_c(ob, d)
    walls = []
    for prop, axis, side in BORDERS:
        if getattr(d, prop):
            point = [0.0, 0.0, 0.0]
            normal = [0.0, 0.0, 0.0]
            point[axis] = size[axis] - dx if side else dx
            normal[axis] = -1.0 if side else 1.0
            walls.append({"type": "plane", "point": point, "normal": normal})
    return walls


def frame_range(ob, d):
    s = ob.upres
    if s.use_cache_range:
        return d.cache_frame_start, d.cache_frame_end
    return s.frame_start, s.frame_end


# ---------------------------------------------------------------------------------------------
# The result object


def load_frame(ob, frame):
    """Shows frame `frame` of the up-resed mesh on `ob` (nothing outside the range)."""
    pattern = ob.get(MESH_KEY)
    if not pattern:
        return
    path = pattern.replace("$F4", "%04d" % frame)
    first, last = ob.get(RANGE_KEY, (frame, frame))
    ok = first <= frame <= last and os.path.isfile(path)
    key = "%d:%s" % (frame, os.path.getmtime(path) if ok else "none")
    if ob.get(LOADED_KEY) == key:
        return
    me = ob.data
    me.clear_geometry()
    if ok:
        verts, idx, starts, counts = plymesh.read(path)
        me.vertices.add(len(verts))
        me.vertices.foreach_set("co", verts.ravel())
        me.loops.add(len(idx))
        me.loops.foreach_set("vertex_index", idx)
        me.polygons.add(len(counts))
        me.polygons.foreach_set("loop_start", starts)
        try:
            me.polygons.foreach_set("loop_total", counts)
        except (AttributeError, RuntimeError, TypeError):
            pass  # Blender 4+: derived from loop_start
        me.update(calc_edges=True)
        # Normals are Blender's, smooth-shaded.
        if hasattr(me, "shade_smooth"):
            me.shade_smooth()
        else:
            me.polygons.foreach_set("use_smooth", [True] * len(counts))
    me.update()
    ob[LOADED_KEY] = key


@persistent
def on_frame_change(scene, depsgraph=None):
    for ob in scene.objects:
        if MESH_KEY in ob:
            try:
                load_frame(ob, scene.frame_current)
            except (OSError, plymesh.PlyError) as e:
                print("upres: %s: frame %d: %s" % (ob.name, scene.frame_current, e))


def result_object(context, domain, first, last):
    """The mesh object that shows the up-resed surface of `domain` (created once)."""
    name = domain.name + "_upres"
    ob = bpy.data.objects.get(name)
    if ob is None or ob.type != "MESH":
        ob = bpy.data.objects.new(name, bpy.data.meshes.new(name))
        for coll in domain.users_collection or [context.scene.collection]:
            coll.objects.link(ob)
    mat = bpy.data.materials.get("upres liquid")
    if mat is None:
        mat = bpy.data.materials.new("upres liquid")
        mat.use_nodes = True
        bsdf = mat.node_tree.nodes.get("Principled BSDF")
        if bsdf is not None:
            bsdf.inputs["Base Color"].default_value = (0.35, 0.6, 0.9, 1.0)
            bsdf.inputs["Roughness"].default_value = 0.1
        mat.diffuse_color = (0.35, 0.6, 0.9, 1.0)
    if not ob.data.materials:
        ob.data.materials.append(mat)
    # In the domain's frame, following it.
    ob.parent = domain
    ob.matrix_parent_inverse = Matrix.Identity(4)
    ob.matrix_basis = cache_to_domain(domain)
    ob[MESH_KEY] = runner.outputs(out_dir(liquid_domain(domain)))["mesh"]
    ob[RANGE_KEY] = (first, last)
    if LOADED_KEY in ob:
        del ob[LOADED_KEY]
    # Rendering an animation changes the mesh from the frame handler.
    context.scene.render.use_lock_interface = True
    load_frame(ob, context.scene.frame_current)
    return ob


# ---------------------------------------------------------------------------------------------
# Settings, preferences, panel


class UpresPreferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    program: bpy.props.StringProperty(
        name="upres program",
        description="Path of the upres executable (empty: 'upres' on the PATH)",
        subtype="FILE_PATH",
    )

    def draw(self, context):
        self.layout.prop(self, "program")


class UpresSettings(bpy.types.PropertyGroup):
    upres_factor: bpy.props.FloatProperty(
        name="Up-res factor", description="λc/λf: how much finer the surface is than the bake",
        default=4.0, min=1.5, max=16.0)
    amplitude: bpy.props.FloatProperty(
        name="Wave amplitude", description="Largest wave amplitude, in units of λc",
        default=0.125, min=0.0, max=1.0)
    wave_speed: bpy.props.FloatProperty(
        name="Wave speed", description="Wave speed, in λc per second", default=8.0, min=0.0,
        max=100.0)
    use_cache_range: bpy.props.BoolProperty(
        name="Cache frame range", description="Up-res the frames of the cache", default=True)
    frame_start: bpy.props.IntProperty(name="Start", default=1)
    frame_end: bpy.props.IntProperty(name="End", default=50)
    status: bpy.props.StringProperty(name="Status", default="")


def program_path(context):
    prefs = context.preferences.addons.get(__package__)
    return prefs.preferences.program if prefs else ""


class UPRES_PT_domain(bpy.types.Panel):
    bl_label = "upres Surface Turbulence"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "physics"

    @classmethod
    def poll(cls, context):
        return liquid_domain(context.object) is not None

    def draw(self, context):
        ob = context.object
        d = liquid_domain(ob)
        s = ob.upres
        col = self.layout.column()
        col.label(text="λc = %.4g (domain %.3g / resolution %d)"
                  % (lambda_c(ob, d), max(domain_box(ob)[1]), d.resolution_max))
        col.prop(s, "upres_factor")
        col.label(text="λf = %.4g" % (lambda_c(ob, d) / s.upres_factor))
        col.prop(s, "amplitude")
        col.prop(s, "wave_speed")
        col.prop(s, "use_cache_range")
        row = col.row(align=True)
        if s.use_cache_range:
            row.label(text="Frames %d-%d" % (d.cache_frame_start, d.cache_frame_end))
        else:
            row.prop(s, "frame_start")
            row.prop(s, "frame_end")
        if d.cache_data_format != "OPENVDB":
            col.label(text="upres reads OpenVDB caches: set Cache > Format Volumes",
                      icon="ERROR")
        if hollow_warning(d):
            col.label(text="Narrow Band Width %g: the inside of thick liquid is empty"
                      % d.particle_band_width, icon="ERROR")
        if UPRES_OT_upres.running:
            col.operator("upres.cancel", icon="CANCEL")
        else:
            col.operator("upres.upres", icon="MOD_OCEAN")
        if s.status:
            col.label(text=s.status)
        col.label(text="Output: " + out_dir(d))


# ---------------------------------------------------------------------------------------------
# Operators


class UPRES_OT_cancel(bpy.types.Operator):
    bl_idname = "upres.cancel"
    bl_label = "Cancel up-res"
    bl_description = "Stop the running up-res (the frames done are kept)"

    def execute(self, context):
        UPRES_OT_upres.cancel_requested = True
        return {"FINISHED"}


class UPRES_OT_upres(bpy.types.Operator):
    """Up-res the liquid bake with upres; show the result as a mesh following the timeline"""

    bl_idname = "upres.upres"
    bl_label = "Up-res Bake"
    bl_options = {"REGISTER"}

    running = False
    cancel_requested = False

    @classmethod
    def poll(cls, context):
        return liquid_domain(context.object) is not None and not cls.running

    def prepare(self, context):
        """Checks the bake and builds the job; UpresError on a problem."""
        ob = context.object
        d = liquid_domain(ob)
        if d is None:
            raise runner.UpresError("the active object is not a liquid fluid domain")
        if d.cache_data_format != "OPENVDB":
            raise runner.UpresError(
                "the bake's cache format is %s: upres reads OpenVDB caches (Physics > Fluid > "
                "Cache > Format Volumes: OpenVDB, then bake again)" % d.cache_data_format)
        if d.use_adaptive_domain:
            raise runner.UpresError(
                "adaptive domains are not supported (the cache's frame moves): turn off "
                "Adaptive Domain and bake again")
        first, last = frame_range(ob, d)
        cdir = cache_dir(d)
        runner.check_bake(cdir, first, last)
        program = runner.find_program(program_path(context))
        s = ob.upres
        fps = context.scene.render.fps / context.scene.render.fps_base
        cmd = runner.command(program, cdir, out_dir(d), first, last, lambda_c(ob, d),
                             s.upres_factor, s.amplitude, s.wave_speed, fps, d.time_scale,
                             border_walls(ob, d))
        os.makedirs(out_dir(d), exist_ok=True)
        warning = hollow_warning(d)
        if warning:
            self.report({"WARNING"}, warning)
        self.domain_name = ob.name
        self.job = runner.Job(cmd, first, last)

    def finish(self, context, cancelled=False):
        job = self.job
        UPRES_OT_upres.running = False
        ob = bpy.data.objects.get(self.domain_name)
        s = ob.upres
        if job.done:
            result_object(context, ob, job.first, max(job.done))
        per = sum(job.seconds) / len(job.seconds) if job.seconds else 0.0
        if cancelled:
            s.status = "Cancelled after %d of %d frames" % (len(job.done), job.total)
            self.report({"WARNING"}, "upres: " + s.status + " (the frames done are kept)")
            return {"CANCELLED"}
        if job.returncode != 0:
            s.status = "Failed"
            self.report({"ERROR"}, job.error())
            return {"CANCELLED"}
        s.status = "%d frames, %.2f s per frame" % (len(job.done), per)
        self.report({"INFO"}, "upres: " + s.status)
        return {"FINISHED"}

    def start(self, context):
        """Prepares and starts the job; False (with the error reported) when it cannot."""
        try:
            self.prepare(context)
            self.job.start()
        except runner.UpresError as e:
            self.report({"ERROR"}, str(e))
            return False
        UPRES_OT_upres.running = True
        return True

    # Background / scripts: run to the end.
    def execute(self, context):
        if not self.start(context):
            return {"CANCELLED"}
        shown = 0
        while self.job.poll():
            if len(self.job.done) > shown:
                shown = len(self.job.done)
                print("upres: frame %d (%d of %d)" % (self.job.done[-1], shown, self.job.total))
            time.sleep(0.05)
        return self.finish(context)

    # The UI: a modal operator polls the process; Esc cancels.
    def invoke(self, context, event):
        if not self.start(context):
            return {"CANCELLED"}
        UPRES_OT_upres.cancel_requested = False
        wm = context.window_manager
        self.timer = wm.event_timer_add(0.25, window=context.window)
        wm.progress_begin(0, self.job.total)
        wm.modal_handler_add(self)
        context.object.upres.status = "Up-res: starting"
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC" or UPRES_OT_upres.cancel_requested:
            self.job.cancel()
            self.job.poll()
            return self.end_modal(context, cancelled=True)
        if event.type != "TIMER":
            return {"PASS_THROUGH"}
        running = self.job.poll()
        n = len(self.job.done)
        context.window_manager.progress_update(n)
        ob = bpy.data.objects.get(self.domain_name)
        if ob is not None:
            ob.upres.status = "Up-res: %d of %d frames (Esc cancels)" % (n, self.job.total)
        for area in context.screen.areas:
            if area.type == "PROPERTIES":
                area.tag_redraw()
        if running:
            return {"PASS_THROUGH"}
        return self.end_modal(context)

    def end_modal(self, context, cancelled=False):
        wm = context.window_manager
        wm.event_timer_remove(self.timer)
        wm.progress_end()
        UPRES_OT_upres.cancel_requested = False
        return self.finish(context, cancelled)


# ---------------------------------------------------------------------------------------------

CLASSES = (UpresPreferences, UpresSettings, UPRES_PT_domain, UPRES_OT_cancel, UPRES_OT_upres)


@persistent
def on_load(_):
    UPRES_OT_upres.running = False


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)
    bpy.types.Object.upres = bpy.props.PointerProperty(type=UpresSettings)
    bpy.app.handlers.frame_change_post.append(on_frame_change)
    bpy.app.handlers.load_post.append(on_load)


def unregister():
    for h, f in ((bpy.app.handlers.frame_change_post, on_frame_change),
                 (bpy.app.handlers.load_post, on_load)):
        if f in h:
            h.remove(f)
    del bpy.types.Object.upres
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)

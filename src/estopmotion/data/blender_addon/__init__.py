"""E-StopMotion animation importer for Blender 4.2+ (an extension; built by ``estopmotion blender-addon``).

File > Import > E-StopMotion animation reads a GLB written by E-StopMotion, or its output
folder (the ``<name>.glb`` beside ``manifest.json``), and leaves nothing to do by hand:

* the scene plays at the file's fps (``scenes[0].extras.fps``, set *before* the glTF importer
  runs, so key times in seconds land on whole scene frames), frame ``i`` of the animation on
  scene frame ``frame_start + i * hold``, and the frame range covers every frame;
* the UV-seam copies glTF needs are merged back (the importer's ``merge_vertices``; a
  distance merge as a fallback), the object is shaded smooth and named after the character;
* the 3D view's sidebar (N) > E-StopMotion switches the timing: on ones, on twos (each
  frame held one or two scene frames, constant) or smooth (cross-fades between frames),
  retiming the shape-key action in place.

The sidebar's *Reconstruct...* runs ``estopmotion reconstruct`` on a ``character.toml``
(the command is set in the add-on's preferences; Blender waits while it runs) and imports
its output folder.

A ``.usd`` file goes through Blender's USD importer (a Mesh Sequence Cache: one time code
per scene frame, its frame range set by the importer); Blender ignores the stage's
``timeCodesPerSecond``, so the scene's rate comes from the
``userProperties:estopmotion_time_codes_per_second`` the exporter authors on the root prim
(a custom property of the object after import; 24 for projects whose fps divides 24, the
rate at which a plain USD import already plays at the right speed).

Pure Blender Python (``bpy``): it does not import the estopmotion package.
"""
from __future__ import annotations

import json
import os
import shlex
import struct
import subprocess

import bpy
from bpy.props import EnumProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

TIMINGS = (("ONES", "On ones", "Every frame held one scene frame (stepped)"),
           ("TWOS", "On twos", "Every frame held two scene frames (stepped)"),
           ("SMOOTH", "Smooth", "Cross-fade between frames (linear shape-key weights)"))
HOLD_OF = {"ONES": 1, "TWOS": 2}


def glb_extras(path: str) -> dict:
    """``scenes[0].extras`` (or ``asset.extras``) of a GLB, read from its JSON chunk."""
    with open(path, "rb") as f:
        head = f.read(20)
        if len(head) < 20 or head[:4] != b"glTF":
            raise ValueError(f"{path} is not a GLB file")
        length, kind = struct.unpack("<II", head[12:20])
        if kind != 0x4E4F534A:  # "JSON"
            raise ValueError(f"{path}: the first GLB chunk is not JSON")
        doc = json.loads(f.read(length).decode("utf-8"))
    scenes = doc.get("scenes") or [{}]
    extras = dict(doc.get("asset", {}).get("extras") or {})
    extras.update(scenes[doc.get("scene", 0)].get("extras") or {})
    return extras


def find_glb(path: str) -> str:
    """The GLB to import: ``path`` itself, or the one GLB of an output folder (manifest first)."""
    if os.path.isfile(path):
        return path
    folder = path if os.path.isdir(path) else os.path.dirname(path)
    manifest = os.path.join(folder, "manifest.json")
    names = []
    if os.path.isfile(manifest):
        try:
            with open(manifest, encoding="utf-8") as f:
                text = f.read()
            names = [n for n in json.loads(text).get("files", {}) if str(n).endswith(".glb")] if text else []
        except (ValueError, AttributeError):
            names = []
    names = names or sorted(n for n in os.listdir(folder) if n.lower().endswith(".glb"))
    if not names:
        raise ValueError(f"no .glb file in {folder}")
    return os.path.join(folder, names[0])


def action_fcurves(action) -> list:
    """Every F-curve of an action: layered actions (Blender 4.4+) keep them in channelbags."""
    curves = []
    for layer in getattr(action, "layers", []):
        for strip in layer.strips:
            for bag in getattr(strip, "channelbags", []):
                curves += list(bag.fcurves)
    if not curves and hasattr(action, "fcurves"):
        curves = list(action.fcurves)
    return curves


def open_edges(mesh) -> int:
    """Edges with a single face: UV seams the merge did not close."""
    count = {}
    for p in mesh.polygons:
        for key in p.edge_keys:
            count[key] = count.get(key, 0) + 1
    return sum(1 for c in count.values() if c == 1)


def _merge_seams(obj) -> None:
    """Fallback when the importer left seams: merge coincident vertices (1e-6 of the size)."""
    import bmesh

    size = max(obj.dimensions) or 1.0
    bm = bmesh.new()
    bm.from_mesh(obj.data)
    bmesh.ops.remove_doubles(bm, verts=bm.verts, dist=1e-6 * size)
    bm.to_mesh(obj.data)
    bm.free()


def retime(obj, scene, timing: str) -> None:
    """Respace the shape-key keys of ``obj`` for ``timing`` and set the scene's frame range.

    The keys of animation frame ``i`` move to ``frame_start + i * hold``; ``SMOOTH`` keeps the
    current spacing and makes the weights cross-fade (LINEAR), the others are CONSTANT.
    """
    keys = obj.data.shape_keys
    if keys is None or keys.animation_data is None or keys.animation_data.action is None:
        return
    start = int(scene.get("estopmotion_frame_start", scene.frame_start))
    old = int(scene.get("estopmotion_current_hold", scene.get("hold", 1)))
    new = HOLD_OF.get(timing, old)
    interp = "LINEAR" if timing == "SMOOTH" else "CONSTANT"
    last = start
    for fc in action_fcurves(keys.animation_data.action):
        for kp in fc.keyframe_points:
            i = round((kp.co[0] - start) / old)
            x = start + i * new
            kp.co[0] = kp.handle_left[0] = kp.handle_right[0] = x
            kp.interpolation = interp
            last = max(last, x)
        fc.update()
    scene["estopmotion_current_hold"] = new
    scene.frame_start = start
    scene.frame_end = max(start, int(last) - 1)  # the closing key repeats the last frame


USD_SUFFIXES = (".usd", ".usda", ".usdc")


def set_fps(scene, fps: float) -> None:
    """Scene frame rate ``fps`` (Blender: an integer ``fps`` over ``fps_base``)."""
    scene.render.fps = max(1, round(fps))
    scene.render.fps_base = scene.render.fps / fps


def import_usd(context, path: str) -> "bpy.types.Object":
    """Import an E-StopMotion USD: Blender's importer, then the rate it ignores and the object's name.

    One time code is one scene frame, so the scene plays at the file's time codes per second
    (files from before that property: one code per project frame, at ``estopmotion_fps``)."""
    scene = context.scene
    before = set(bpy.data.objects)
    bpy.ops.wm.usd_import(filepath=path, set_frame_range=True)
    meshes = [o for o in bpy.data.objects if o not in before and o.type == "MESH"]
    if not meshes:
        raise ValueError(f"{path} holds no mesh")
    obj = meshes[0]
    rate = obj.get("estopmotion_time_codes_per_second", obj.get("estopmotion_fps"))
    if rate is not None:
        set_fps(scene, float(rate))
        scene.frame_start = int(obj.get("estopmotion_frame_start", scene.frame_start))
        scene.frame_end = int(obj.get("estopmotion_frame_end", scene.frame_end))
    name = str(obj.get("estopmotion_character") or os.path.splitext(os.path.basename(path))[0])
    obj.name = obj.data.name = name
    scene.frame_set(scene.frame_start)
    return obj


def import_animation(context, path: str) -> "bpy.types.Object":
    """Import an E-StopMotion GLB, USD or output folder into the current scene (module docstring)."""
    if os.path.isfile(path) and path.lower().endswith(USD_SUFFIXES):
        return import_usd(context, path)
    glb = find_glb(path)
    extras = glb_extras(glb)
    scene = context.scene
    set_fps(scene, float(extras.get("fps", scene.render.fps / scene.render.fps_base)))
    before = set(bpy.data.objects)
    bpy.ops.import_scene.gltf(filepath=glb, merge_vertices=True, import_shading="SMOOTH")
    meshes = [o for o in bpy.data.objects if o not in before and o.type == "MESH"]
    if not meshes:
        raise ValueError(f"{glb} holds no mesh")
    obj = meshes[0]
    if open_edges(obj.data):
        _merge_seams(obj)
    obj.data.shade_smooth()
    name = str(extras.get("character") or os.path.splitext(os.path.basename(glb))[0])
    obj.name = obj.data.name = name
    hold = int(extras.get("hold", 1))
    frames = int(extras.get("frames", len(obj.data.shape_keys.key_blocks) - 1 if obj.data.shape_keys else 1))
    start = int(extras.get("frame_start", 0))
    scene["estopmotion_frame_start"] = start
    scene["estopmotion_current_hold"] = hold
    scene["estopmotion_frames"] = frames
    scene["estopmotion_object"] = obj.name
    scene.frame_start = start
    scene.frame_end = start + frames * hold - 1
    smooth = extras.get("interpolation") == "LINEAR"
    timing = "SMOOTH" if smooth else ("TWOS" if hold == 2 else "ONES")
    if hold in (1, 2) or smooth:
        scene.estopmotion_timing = timing  # (runs retime: a no-op on the file's own timing)
    scene.frame_set(start)
    return obj


class IMPORT_SCENE_OT_estopmotion(bpy.types.Operator, ImportHelper):
    """Import an E-StopMotion animation (GLB or output folder) at its own frame rate and timing"""

    bl_idname = "import_scene.estopmotion"
    bl_label = "Import E-StopMotion animation"
    bl_options = {"REGISTER", "UNDO"}
    filename_ext = ".glb"
    filter_glob: StringProperty(default="*.glb;*.usd;*.usda;*.usdc", options={"HIDDEN"})

    def execute(self, context):
        try:
            obj = import_animation(context, self.filepath)
        except (OSError, ValueError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"{obj.name}: frames {context.scene.frame_start}-{context.scene.frame_end} "
                              f"at {context.scene.render.fps / context.scene.render.fps_base:g} fps")
        return {"FINISHED"}


def reconstruct(command: str, project: str, out: str) -> None:
    """Run ``<command> reconstruct PROJECT --out OUT -q``; ValueError with its error line on failure."""
    args = shlex.split(command) + ["reconstruct", project, "--out", out, "-q"]
    try:
        r = subprocess.run(args, capture_output=True, text=True)
    except OSError as exc:
        raise ValueError(f"cannot run {args[0]!r} ({exc.strerror or exc}): set the estopmotion command in the "
                         "add-on's preferences") from None
    if r.returncode != 0:
        lines = (r.stderr.strip() or r.stdout.strip() or f"exit code {r.returncode}").splitlines()
        raise ValueError(lines[-1])


class ESTOPMOTION_OT_reconstruct(bpy.types.Operator, ImportHelper):
    """Run 'estopmotion reconstruct' on a character.toml, then import the result"""

    bl_idname = "estopmotion.reconstruct"
    bl_label = "Reconstruct and import"
    bl_options = {"REGISTER", "UNDO"}
    filename_ext = ".toml"
    filter_glob: StringProperty(default="*.toml", options={"HIDDEN"})
    out_dir: StringProperty(name="Output folder", description="Default: 'out' next to the character.toml",
                            subtype="DIR_PATH", default="")
    command: StringProperty(name="estopmotion command", description="Default: the add-on's preferences",
                            default="")

    def execute(self, context):
        prefs = context.preferences.addons[__package__].preferences if __package__ in context.preferences.addons \
            else None
        command = self.command or (prefs.command if prefs else "estopmotion")
        out = self.out_dir or os.path.join(os.path.dirname(self.filepath), "out")
        try:
            reconstruct(command, self.filepath, out)
            obj = import_animation(context, out)
        except (OSError, ValueError) as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, f"{obj.name}: reconstructed into {out}")
        return {"FINISHED"}


class EStopMotionPreferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    command: StringProperty(name="estopmotion command", default="estopmotion",
                            description="How to run E-StopMotion, e.g. /path/to/.venv/bin/estopmotion")

    def draw(self, context):
        self.layout.prop(self, "command")


def _timing_changed(scene, context):
    obj = bpy.data.objects.get(scene.get("estopmotion_object", ""))
    if obj is not None:
        retime(obj, scene, scene.estopmotion_timing)


class VIEW3D_PT_estopmotion(bpy.types.Panel):
    bl_label = "E-StopMotion"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "E-StopMotion"

    def draw(self, context):
        scene = context.scene
        col = self.layout.column()
        col.operator(IMPORT_SCENE_OT_estopmotion.bl_idname, text="Import animation...")
        col.operator(ESTOPMOTION_OT_reconstruct.bl_idname, text="Reconstruct character.toml...")
        if "estopmotion_object" in scene:
            col.label(text=f"{scene['estopmotion_object']}: {scene.get('estopmotion_frames', '?')} frames")
            col.prop(scene, "estopmotion_timing", expand=True)


def menu_import(self, context):
    self.layout.operator(IMPORT_SCENE_OT_estopmotion.bl_idname, text="E-StopMotion animation (.glb, .usd)")


CLASSES = (IMPORT_SCENE_OT_estopmotion, ESTOPMOTION_OT_reconstruct, EStopMotionPreferences, VIEW3D_PT_estopmotion)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.estopmotion_timing = EnumProperty(name="Timing", items=TIMINGS, default="ONES",
                                                      update=_timing_changed)
    bpy.types.TOPBAR_MT_file_import.append(menu_import)


def unregister():
    bpy.types.TOPBAR_MT_file_import.remove(menu_import)
    del bpy.types.Scene.estopmotion_timing
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)

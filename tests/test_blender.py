"""Blender imports the stop-motion GLB and USD; the add-on sets everything up.

Needs Blender as a Python module (``bpy==5.0.1``, ~400 MB download, Python 3.11, numpy < 2) in
its OWN virtual environment, never the project's.  ``ESTOPMOTION_BPY_PYTHON`` may name such an
interpreter; otherwise the first test runs ``tests/tools/blender/install.sh``, which makes
``<repo>/.venv-bpy`` (and, as root on apt systems, installs the X/GL libraries bpy loads), so
CI on a fresh machine runs these tests.  They are skipped, with the installer's reason, only
where it cannot install (no Python 3.11, no network); ``ESTOPMOTION_NO_BLENDER=1`` skips them
on purpose.  Files are written here
(project venv) and imported there (Blender's venv) in a subprocess that prints JSON; the
add-on is installed into a temporary Blender user folder (``BLENDER_USER_RESOURCES``).
``ESTOPMOTION_KEEP_RENDER=docs/img/blender_import.png`` keeps the add-on test's Cycles render.
"""
from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

import numpy as np
from PIL import Image
from test_export import squash_frames, uv_sphere

from estopmotion.export.gltf import write_glb
from estopmotion.mesh import split_at_seams

pytestmark = pytest.mark.blender

REPO = Path(__file__).resolve().parents[1]
BPY_PYTHON = os.environ.get("ESTOPMOTION_BPY_PYTHON")
_INSTALL: dict = {}


def _install_bpy() -> tuple[str | None, str]:
    """``(interpreter, reason)``: the bpy venv made by tests/tools/blender/install.sh, once per session."""
    if "result" not in _INSTALL:
        try:
            r = subprocess.run(["bash", str(REPO / "tests" / "tools" / "blender" / "install.sh"),
                                str(REPO / ".venv-bpy")], capture_output=True, text=True, timeout=1800)
            last = (r.stdout.strip().splitlines() or [""])[-1]
            ok = r.returncode == 0 and Path(last).exists()
            tail = (r.stderr.strip().splitlines() or ["no output"])[-1]
            _INSTALL["result"] = (last, "") if ok else (None, f"bpy 5.0.1 could not be installed ({tail})")
        except (OSError, subprocess.TimeoutExpired) as exc:
            _INSTALL["result"] = (None, f"bpy 5.0.1 could not be installed ({type(exc).__name__})")
    return _INSTALL["result"]


@pytest.fixture(autouse=True)
def _bpy_python():
    """Every test here needs a bpy interpreter: the given one, or one installed for the tests."""
    global BPY_PYTHON
    if os.environ.get("ESTOPMOTION_NO_BLENDER"):
        pytest.skip("ESTOPMOTION_NO_BLENDER is set")
    if not BPY_PYTHON:
        BPY_PYTHON, reason = _install_bpy()
        if not BPY_PYTHON:
            pytest.skip(reason)

SCRIPT = r"""
import json, sys
import bpy
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.import_scene.gltf(filepath=sys.argv[1])
objs = [o for o in bpy.data.objects if o.type == "MESH"]
o = objs[0]
keys = o.data.shape_keys
blocks = [kb.name for kb in keys.key_blocks] if keys else []
frames = []
if keys and keys.animation_data and keys.animation_data.action:
    act = keys.animation_data.action
    curves = []
    # Blender 4.4+ stores F-curves in layered actions (channelbags); older ones on action.fcurves
    if hasattr(act, "fcurves") and len(getattr(act, "fcurves", [])):
        curves = list(act.fcurves)
    else:
        for layer in getattr(act, "layers", []):
            for strip in layer.strips:
                for bag in getattr(strip, "channelbags", []):
                    curves += list(bag.fcurves)
    for fc in curves:
        frames += [kp.co[0] for kp in fc.keyframe_points]
    interps = sorted({kp.interpolation for fc in curves for kp in fc.keyframe_points})
else:
    interps = []
# the evaluated (shape-keyed) mesh at every key frame: its bounding-box extents
scene = bpy.context.scene
extents = []
for f in sorted(set(frames)):
    scene.frame_set(int(round(f)))
    ev = o.evaluated_get(bpy.context.evaluated_depsgraph_get())
    me = ev.to_mesh()
    co = [v.co[:] for v in me.vertices]
    extents.append([max(c[i] for c in co) - min(c[i] for c in co) for i in range(3)])
    ev.to_mesh_clear()
render = None
if len(sys.argv) > 2:  # render one frame with Cycles on the CPU
    import mathutils
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    scene.collection.objects.link(cam)
    scene.camera = cam
    c = sum((o.matrix_world @ mathutils.Vector(b) for b in o.bound_box), mathutils.Vector()) / 8
    cam.location = c + mathutils.Vector((0, -3.0, 0.5)) * max(o.dimensions)
    cam.rotation_euler = (c - cam.location).to_track_quat("-Z", "Y").to_euler()
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    scene.collection.objects.link(sun)
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 2
    scene.render.resolution_x = scene.render.resolution_y = 48
    scene.frame_set(0)
    scene.render.filepath = sys.argv[2]
    bpy.ops.render.render(write_still=True)
    render = sys.argv[2]
print("JSON" + json.dumps({"meshes": len(objs), "vertices": len(o.data.vertices), "shape_keys": blocks,
                           "key_frames": sorted(set(frames)), "interpolations": interps,
                           "fps": scene.render.fps, "extents": extents, "render": render}))
"""


def _probe(tmp_path: Path, glb: Path, render: Path | None = None) -> dict:
    script = tmp_path / "probe.py"
    script.write_text(SCRIPT)
    args = [BPY_PYTHON, str(script), str(glb)] + ([str(render)] if render else [])
    res = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    line = next(x for x in res.stdout.splitlines() if x.startswith("JSON"))
    return json.loads(line[4:])


def test_blender_imports_morph_targets_as_shape_keys(tmp_path):
    m = uv_sphere()
    k, fps, hold = 5, 12, 2
    frames = squash_frames(m.V, k)
    glb = tmp_path / "anim.glb"
    write_glb(m, frames, glb, fps=fps, hold=hold)
    info = _probe(tmp_path, glb, tmp_path / "render.png")
    assert info["meshes"] == 1
    assert info["vertices"] == len(split_at_seams(m)[3])  # glTF's vertices, split at UV seams
    # the basis plus one shape key per frame, named after the frames
    assert info["shape_keys"] == ["Basis"] + [f"frame_{i:04d}" for i in range(k)]
    # a key every hold/fps seconds at the scene's frame rate (Blender's default 24 fps: every 4 frames),
    # plus the closing key at frames * hold / fps
    step = hold / fps * info["fps"]
    assert info["key_frames"] == pytest.approx([i * step for i in range(k + 1)], abs=1e-3)
    assert info["interpolations"] == ["CONSTANT"]  # STEP imports as constant: stop motion
    # at key frame i the shape-keyed mesh is frame i: glTF z (stretched by s_i) is Blender's y
    s = np.linspace(1.0, 1.6, k)
    ext = np.array(info["extents"])[:k]
    np.testing.assert_allclose(ext[:, 1], 2 * s, rtol=1e-4)
    np.testing.assert_allclose(ext[:, 0], 2 / np.sqrt(s), rtol=2e-2)  # the sphere's equator is a 24-gon
    # Cycles rendered the textured character (not an empty image)
    img = np.asarray(Image.open(info["render"]).convert("RGB"), dtype=float)
    assert img.std() > 5


USD_SCRIPT = r"""
import json, sys
import bpy
bpy.ops.wm.read_factory_settings(use_empty=True)
bpy.ops.wm.usd_import(filepath=sys.argv[1])
o = [o for o in bpy.data.objects if o.type == "MESH"][0]
scene = bpy.context.scene
ext = []
for f in range(scene.frame_start, scene.frame_end + 1):
    scene.frame_set(f)
    ev = o.evaluated_get(bpy.context.evaluated_depsgraph_get())
    me = ev.to_mesh()
    co = [v.co[:] for v in me.vertices]
    ext.append([max(c[i] for c in co) - min(c[i] for c in co) for i in range(3)])
    ev.to_mesh_clear()
print("JSON" + json.dumps({"vertices": len(o.data.vertices), "modifiers": [m.type for m in o.modifiers],
                           "uv_layers": len(o.data.uv_layers), "extents": ext,
                           "fps": scene.render.fps / scene.render.fps_base,
                           "range": [scene.frame_start, scene.frame_end]}))
"""


def test_blender_plain_usd_import_plays_at_the_project_speed(tmp_path):
    """Blender's own USD importer (no add-on), default 24 fps scene: scene frame f, at f / 24 s,
    shows the animation frame of that time (12 fps on twos: a new frame every 1/6 s)."""
    pytest.importorskip("pxr")
    from estopmotion.export.usd import write_usd

    m = uv_sphere()
    k, fps, hold = 3, 12, 2
    write_usd(m, squash_frames(m.V, k), tmp_path / "c.usd", fps=fps, hold=hold)
    script = tmp_path / "usd_probe.py"
    script.write_text(USD_SCRIPT)
    res = subprocess.run([BPY_PYTHON, str(script), str(tmp_path / "c.usd")],
                         capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    info = json.loads(next(x for x in res.stdout.splitlines() if x.startswith("JSON"))[4:])
    assert info["vertices"] == m.n_vertices  # USD keeps the template's own vertices (faceVarying UVs)
    assert info["uv_layers"] == 1 and "MESH_SEQUENCE_CACHE" in info["modifiers"]
    assert info["fps"] == 24  # the importer leaves the scene's rate alone ...
    seconds = k * hold / fps
    assert info["range"] == [0, round(seconds * 24) - 1]  # ... and the frame range spans the animation's length
    s = np.linspace(1.0, 1.6, k)
    tall = np.array(info["extents"]).max(axis=1)  # the stretched axis, whatever Blender's up is
    on_screen = (np.arange(len(tall)) / 24 * fps / hold + 1e-9).astype(int)
    np.testing.assert_allclose(tall, 2 * s[on_screen], rtol=1e-4)


ADDON_SCRIPT = r"""
import json, sys
import bpy, mathutils
zip_path, folder, render_path = sys.argv[1:4]
bpy.ops.wm.read_factory_settings(use_empty=True)
assert bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                enable_on_install=True) == {"FINISHED"}
assert bpy.ops.import_scene.estopmotion(filepath=folder) == {"FINISHED"}  # the output folder, as a user picks it
scene = bpy.context.scene
o = [o for o in bpy.data.objects if o.type == "MESH"][0]
me = o.data
count = {}
for p in me.polygons:
    for k in p.edge_keys:
        count[k] = count.get(k, 0) + 1


def pose(frame, subframe=0.0):
    scene.frame_set(frame, subframe=subframe)
    ev = o.evaluated_get(bpy.context.evaluated_depsgraph_get())
    m = ev.to_mesh()
    co = [list(v.co) for v in m.vertices]
    ev.to_mesh_clear()
    return co


start, end = scene.frame_start, scene.frame_end
hold = int(scene["estopmotion_current_hold"])
frames = int(scene["estopmotion_frames"])
info = {"fps": scene.render.fps / scene.render.fps_base, "start": start, "end": end, "hold": hold,
        "frames": frames, "name": o.name, "vertices": len(me.vertices),
        "open_edges": sum(1 for c in count.values() if c == 1), "smooth": all(p.use_smooth for p in me.polygons),
        "poses": [pose(start + i * hold) for i in range(frames)],
        "held": pose(start + 1)}  # on twos: scene frame 1 still shows frame 0
scene.estopmotion_timing = "ONES"
info["ones"] = {"end": scene.frame_end, "pose_3": pose(start + 3)}
scene.estopmotion_timing = "TWOS"
scene.estopmotion_timing = "SMOOTH"
info["smooth"] = {"end": scene.frame_end, "between_0_1": pose(start + 1)}
scene.estopmotion_timing = "TWOS"
# the USD through the add-on, in a fresh file: the fps Blender's USD importer ignores
usd = {}
if len(sys.argv) > 4:
    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.ops.import_scene.estopmotion(filepath=sys.argv[4]) == {"FINISHED"}
    s2 = bpy.context.scene
    u = [x for x in bpy.data.objects if x.type == "MESH"][0]
    usd = {"fps": s2.render.fps / s2.render.fps_base, "start": s2.frame_start, "end": s2.frame_end, "name": u.name,
           "modifiers": [m.type for m in u.modifiers]}
    for key, f in (("pose_3", 3), ("pose_end", s2.frame_end)):
        s2.frame_set(f)
        ev = u.evaluated_get(bpy.context.evaluated_depsgraph_get())
        m3 = ev.to_mesh()
        usd[key] = [list(v.co) for v in m3.vertices]
        ev.to_mesh_clear()
    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.ops.import_scene.estopmotion(filepath=folder) == {"FINISHED"}
    scene = bpy.context.scene
    o = [x for x in bpy.data.objects if x.type == "MESH"][0]
info["usd"] = usd
# one frame rendered with Cycles on the CPU (small, few samples): the textured fish at its first key
cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
scene.collection.objects.link(cam)
scene.camera = cam
scene.frame_set(start + 7 * hold)
c = sum((o.matrix_world @ mathutils.Vector(b) for b in o.bound_box), mathutils.Vector()) / 8
cam.location = c + mathutils.Vector((-1.9, -1.3, 0.8)) * max(o.dimensions)
cam.rotation_euler = (c - cam.location).to_track_quat("-Z", "Y").to_euler()
sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
sun.data.energy = 3.0
sun.rotation_euler = (0.7, 0.2, 0.6)
scene.collection.objects.link(sun)
world = bpy.data.worlds.new("world")
world.color = (0.35, 0.37, 0.4)
scene.world = world
scene.render.engine = "CYCLES"
scene.cycles.device = "CPU"
scene.cycles.samples = 16
scene.render.resolution_x, scene.render.resolution_y = 480, 320
scene.render.filepath = render_path
bpy.ops.render.render(write_still=True)
print("JSON" + json.dumps(info))
"""


def test_blender_addon_imports_the_demo_at_its_own_timing(tmp_path):
    """The add-on zip installed into Blender, File > Import on the demo's output folder: nothing by hand."""
    from scipy.spatial import cKDTree

    from estopmotion import pipeline
    from estopmotion.blender import build_addon
    from estopmotion.demo import demo_project
    from estopmotion.project import load_project

    out = tmp_path / "demo-out"
    anim, _ = pipeline.run(demo_project(), out)
    settings = load_project(demo_project()).export
    zip_path = build_addon(tmp_path / "addon")
    render = tmp_path / "blender_import.png"
    script = tmp_path / "addon_probe.py"
    script.write_text(ADDON_SCRIPT)
    env = {**os.environ, "BLENDER_USER_RESOURCES": str(tmp_path / "blender-user")}  # never the user's own config
    res = subprocess.run([BPY_PYTHON, str(script), str(zip_path), str(out), str(render),
                          str(out / f"{anim.safe_name}.usd")], capture_output=True,
                         text=True, timeout=900, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    info = json.loads(next(x for x in res.stdout.splitlines() if x.startswith("JSON"))[4:])
    k, hold = len(anim.frames), settings.hold
    assert info["fps"] == pytest.approx(settings.fps)  # the scene plays at the project's rate
    assert (info["frames"], info["hold"]) == (k, hold)
    assert info["start"] == 0 and info["end"] == k * hold - 1  # every frame held `hold` scene frames, all in range
    assert info["name"] == anim.name and info["smooth"]
    assert info["vertices"] == anim.template.n_vertices and info["open_edges"] == 0  # UV seams merged back

    # key i shows frame i at scene frame i * hold: glTF's (x, y, z) is Blender's (x, -z, y)
    def blender(V):
        return np.stack([V[:, 0], -V[:, 2], V[:, 1]], axis=1)

    got0 = np.array(info["poses"][0])
    d, order = cKDTree(blender(anim.frames[0])).query(got0)
    assert d.max() < 1e-6 and len(set(order.tolist())) == len(order)  # one Blender vertex per template vertex
    for i in range(k):
        np.testing.assert_allclose(np.array(info["poses"][i]), blender(anim.frames[i])[order], atol=1e-6)
    np.testing.assert_allclose(np.array(info["held"]), blender(anim.frames[0])[order], atol=1e-6)
    # on ones: frame i at scene frame i; smooth: half-way between keys the mean of the two frames
    assert info["ones"]["end"] == k - 1
    np.testing.assert_allclose(np.array(info["ones"]["pose_3"]), blender(anim.frames[3])[order], atol=1e-6)
    assert info["smooth"]["end"] == k * hold - 1
    mid = blender((anim.frames[0] + anim.frames[1]) / 2)[order]
    np.testing.assert_allclose(np.array(info["smooth"]["between_0_1"]), mid, atol=1e-5)
    # the USD through the add-on: the scene at the file's time codes per second (one code per
    # scene frame), scene frame c at c / rate seconds showing the frame of that time
    from estopmotion.export.usd import time_code_rate

    usd = info["usd"]
    rate, per_frame = time_code_rate(settings.fps)
    assert usd["fps"] == pytest.approx(rate) and (usd["start"], usd["end"]) == (0, k * hold * per_frame - 1)
    assert usd["name"] == anim.name and "MESH_SEQUENCE_CACHE" in usd["modifiers"]
    # (local coordinates: the USD's own; the importer turns Y-up to Z-up by the object's rotation)
    np.testing.assert_allclose(np.array(usd["pose_3"]), anim.frames[3 // (hold * per_frame)], atol=1e-5)
    np.testing.assert_allclose(np.array(usd["pose_end"]), anim.frames[-1], atol=1e-5)
    img = np.asarray(Image.open(render).convert("RGB"), dtype=float)
    assert img.std() > 10  # the textured fish, not an empty frame
    keep = os.environ.get("ESTOPMOTION_KEEP_RENDER")  # docs/img/blender_import.png is made this way
    if keep:
        Image.open(render).save(keep)


def test_blend_export_saves_the_scene_the_addon_sets_up(tmp_path):
    from estopmotion import pipeline
    from estopmotion.blender import write_blend
    from estopmotion.demo import demo_project

    out = tmp_path / "demo-out"
    anim, _ = pipeline.run(demo_project(), out)
    blend = write_blend(out / f"{anim.safe_name}.glb", tmp_path / "blub.blend", python=BPY_PYTHON)
    probe = tmp_path / "open.py"
    probe.write_text("import bpy, json, sys\nbpy.ops.wm.open_mainfile(filepath=sys.argv[-1])\ns = bpy.context.scene\n"
                     "o = [x for x in bpy.data.objects if x.type == 'MESH'][0]\n"
                     "print('JSON' + json.dumps({'fps': s.render.fps / s.render.fps_base, 'end': s.frame_end, "
                     "'name': o.name, 'keys': len(o.data.shape_keys.key_blocks)}))\n")
    r = subprocess.run([BPY_PYTHON, str(probe), str(blend)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    info = json.loads(next(x for x in r.stdout.splitlines() if x.startswith("JSON"))[4:])
    from estopmotion.project import load_project

    ex = load_project(demo_project()).export
    assert info == {"fps": ex.fps, "end": len(anim.frames) * ex.hold - 1, "name": anim.name,
                    "keys": len(anim.frames) + 1}  # the basis and one shape key per frame


RECONSTRUCT_SCRIPT = r"""
import json, sys
import bpy
zip_path, toml, out, command = sys.argv[-4:]
bpy.ops.wm.read_factory_settings(use_empty=True)
assert bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default",
                                                enable_on_install=True) == {"FINISHED"}
r = bpy.ops.estopmotion.reconstruct(filepath=toml, out_dir=out, command=command)
s = bpy.context.scene
o = [x for x in bpy.data.objects if x.type == "MESH"]
print("JSON" + json.dumps({"result": sorted(r), "objects": [x.name for x in o],
                           "fps": s.render.fps / s.render.fps_base, "end": s.frame_end}))
"""


def test_addon_reconstructs_a_character_toml_and_imports_it(tmp_path):
    """The sidebar's Reconstruct: the project's own CLI (this interpreter) run from Blender, then imported."""
    import shlex
    import sys

    from estopmotion.blender import build_addon
    from estopmotion.demo import demo_project
    from estopmotion.project import load_project

    script = tmp_path / "rec.py"
    script.write_text(RECONSTRUCT_SCRIPT)
    out = tmp_path / "out"
    command = f"{shlex.quote(sys.executable)} -m estopmotion.cli"
    env = {**os.environ, "BLENDER_USER_RESOURCES": str(tmp_path / "blender-user"),
           "PYTHONPATH": os.pathsep.join(p for p in sys.path if p.endswith("src"))}
    res = subprocess.run([BPY_PYTHON, str(script), str(build_addon(tmp_path)), str(demo_project()), str(out), command],
                         capture_output=True, text=True, timeout=900, env=env)
    assert res.returncode == 0, res.stderr[-3000:]
    info = json.loads(next(x for x in res.stdout.splitlines() if x.startswith("JSON"))[4:])
    proj = load_project(demo_project())
    frames = len(proj.poses) + (len(proj.poses) - 1) * proj.interpolate.frames  # keys + in-betweens
    assert info["result"] == ["FINISHED"] and info["objects"] == [proj.name] and info["fps"] == proj.export.fps
    assert (out / f"{proj.name}.glb").is_file() and info["end"] == frames * proj.export.hold - 1

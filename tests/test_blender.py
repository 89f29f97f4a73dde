"""Opt-in: Blender imports the stop-motion GLB with one shape key per frame and keyframes.

Needs Blender as a Python module (``bpy==5.0.1``, ~870 MB, Python 3.11, numpy < 2) in its OWN
virtual environment, never the project's::

    python3.11 -m venv /tmp/bpyvenv && /tmp/bpyvenv/bin/pip install bpy==5.0.1
    ESTOPMOTION_BPY_PYTHON=/tmp/bpyvenv/bin/python pytest tests/test_blender.py

Skipped unless ``ESTOPMOTION_BPY_PYTHON`` names that interpreter.  The GLB is written here
(project venv) and imported there (Blender's venv) in a subprocess that prints JSON.
"""
from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

from test_export import squash_frames, uv_sphere

from estopmotion.export.gltf import write_glb

pytestmark = pytest.mark.blender

BPY_PYTHON = os.environ.get("ESTOPMOTION_BPY_PYTHON")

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
print("JSON" + json.dumps({"meshes": len(objs), "vertices": len(o.data.vertices), "shape_keys": blocks,
                           "key_frames": sorted(set(frames)), "interpolations": interps,
                           "fps": bpy.context.scene.render.fps}))
"""


@pytest.mark.skipif(not BPY_PYTHON, reason="set ESTOPMOTION_BPY_PYTHON to a python with bpy==5.0.1 (opt-in)")
def test_blender_imports_morph_targets_as_shape_keys(tmp_path):
    m = uv_sphere()
    k = 5
    glb = tmp_path / "anim.glb"
    write_glb(m, squash_frames(m.V, k), glb, fps=12, hold=2)
    script = tmp_path / "probe.py"
    script.write_text(SCRIPT)
    res = subprocess.run([BPY_PYTHON, str(script), str(glb)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    line = next(x for x in res.stdout.splitlines() if x.startswith("JSON"))
    info = json.loads(line[4:])
    assert info["meshes"] == 1
    # Blender merges the seam-split vertices back? It keeps glTF's vertices (split at seams)
    assert info["vertices"] >= m.n_vertices
    # the basis plus one shape key per frame, named after the frames
    assert len(info["shape_keys"]) == k + 1
    assert info["shape_keys"][1:] == [f"frame_{i:04d}" for i in range(k)]
    # keys every hold/fps seconds -> every `hold` scene frames at the scene's fps
    step = 2 * info["fps"] / 12
    kf = info["key_frames"]
    assert len(kf) >= k
    assert all(abs((b - a) - step) < 1e-3 or abs(b - a) < 1e-3 for a, b in zip(kf, kf[1:]))
    assert "CONSTANT" in info["interpolations"]  # STEP imports as constant interpolation

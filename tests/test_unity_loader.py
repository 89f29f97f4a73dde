"""The GLB in three.js's GLTFLoader under Node: what a game engine's glTF importer reads.

Unity itself cannot run here; its glTF packages (glTFast, UniGLTF) read the same glTF 2.0
structures this checks -- one mesh, one morph target per frame (blend shapes), a weights
animation with STEP sampling (constant keys), and the timing in the scene's extras -- in the
vendored three.js 0.187.0 (picker/static/vendor, copied into a temporary node_modules/three).
Skipped when node is not installed.  See docs/unity.md.
"""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from test_export import squash_frames, uv_sphere

from estopmotion.export.gltf import frame_times, write_glb
from estopmotion.io import split_at_seams

HERE = Path(__file__).resolve().parent
VENDOR = HERE.parent / "src" / "estopmotion" / "picker" / "static" / "vendor"
SCRIPT = HERE / "tools" / "three-loader" / "load.mjs"


def _three_sandbox(tmp: Path) -> Path:
    """``tmp/node_modules/three``: the vendored files as an ES-module package (``three``, ``three/addons/*``)."""
    pkg = tmp / "node_modules" / "three"
    shutil.copytree(VENDOR, pkg)
    (pkg / "package.json").write_text(json.dumps({
        "name": "three", "version": "0.187.0", "type": "module",
        "exports": {".": "./three.module.js", "./addons/*": "./addons/*"}}))
    shutil.copy(SCRIPT, tmp / "load.mjs")
    return tmp / "load.mjs"


@pytest.mark.parametrize("smooth,hold", [(False, 2), (True, 1)])
def test_glb_opens_in_threejs_gltfloader_with_morph_targets_and_step_sampler(tmp_path, smooth, hold):
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed: cannot run three.js's GLTFLoader")
    m = uv_sphere()
    k, fps = 5, 12
    frames = squash_frames(m.V, k)
    glb = tmp_path / "ball.glb"
    write_glb(m, frames, glb, fps=fps, hold=hold, smooth=smooth, name="ball")
    vmap = split_at_seams(m)[3]
    probe = int(np.argmax(frames[-1][vmap][:, 2]))
    script = _three_sandbox(tmp_path / "js")
    r = subprocess.run([node, str(script), str(glb), str(probe)], capture_output=True, text=True, timeout=120,
                       cwd=script.parent)
    assert r.returncode == 0, r.stderr[-2000:]
    info = json.loads(r.stdout.strip().splitlines()[-1])
    assert info["revision"] == "187" and info["meshes"] == 1 and info["vertices"] == len(vmap)
    assert info["morphTargets"] == info["influences"] == k and info["morphTargetsRelative"]
    assert info["targetNames"] == [f"frame_{i:04d}" for i in range(k)]
    assert info["clips"] == 1 and info["clipName"] == "ball_stopmotion"
    assert info["tracks"] == [info["tracks"][0]] and info["tracks"][0].endswith(".morphTargetInfluences")
    assert info["discrete"] is (not smooth) and info["linear"] is smooth  # STEP -> discrete: stop motion
    np.testing.assert_allclose(info["times"], frame_times(k, fps, hold), rtol=1e-6)
    assert info["duration"] == pytest.approx(k * hold / fps)
    assert info["sceneExtras"]["fps"] == fps and info["sceneExtras"]["hold"] == hold  # scene extras -> userData
    # base + the last target's displacement is the last frame (morphTargetsRelative)
    np.testing.assert_allclose(np.add(info["base"], info["lastDelta"]), frames[-1][vmap[probe]], atol=1e-5)

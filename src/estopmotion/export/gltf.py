"""GLB with one morph target per animation frame, played like stop motion.

The file holds the template mesh (its rest positions are the base geometry), one morph target
per frame (``POSITION`` and ``NORMAL`` displacements from the base), and one animation on the
node's morph ``weights``: frame ``i`` has weight 1 and all others 0 from time ``i*hold/fps``
to ``(i+1)*hold/fps``.  With ``STEP`` interpolation the character jumps from frame to frame
exactly like stop motion shot "on ones" (``hold=1``) or "on twos" (``hold=2``); ``smooth``
uses ``LINEAR`` interpolation instead, so the weights cross-fade between frames.

The animation lasts ``frames * hold / fps`` seconds: a last key at that time repeats the
last frame's weights (glTF has no other way to say how long the last frame is held).

Textures: glTF needs one UV per vertex, so the template is split at UV seams
(:func:`estopmotion.io.split_at_seams`) and every morph target is mapped through the same
``vmap``; normals are computed on the unsplit mesh so seams stay invisible.

Coordinates are written as they are, in the scan's units (glTF readers assume metres; the
unit is recorded in ``asset.extras.units`` when known).  Thesis section 3.3.3 (games, Unity).
"""
from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..animation import Animation, ExportSettings
from ..errors import OptionError
from ..fileio import atomic_path
from ..geometry import vertex_normals
from ..io import split_at_seams, texture_image
from ..mesh import Mesh

# glTF constants
_FLOAT = 5126
_UINT = 5125
_ARRAY_BUFFER = 34962
_ELEMENT_ARRAY_BUFFER = 34963
_TRIANGLES = 4


@dataclass(frozen=True)
class GlbSummary:
    """What was written: counts a reader can check against the file."""

    path: Path
    frames: int
    morph_targets: int
    vertices: int  # vertices in the file (after splitting at UV seams)
    template_vertices: int
    duration: float  # seconds = frames * hold / fps
    fps: float
    hold: int
    interpolation: str
    textured: bool
    bytes: int


def check_timing(fps: float, hold: int, where: str | None = None) -> None:
    """Raise :class:`OptionError` unless ``fps > 0`` and ``hold`` is a positive integer."""
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not np.isfinite(fps) or fps <= 0:
        raise OptionError(f"fps must be a positive number, got {fps!r}", where)
    if isinstance(hold, bool) or not isinstance(hold, (int, np.integer)) or hold < 1:
        raise OptionError(f"hold must be a positive whole number of frames (1 = on ones, 2 = on twos), got {hold!r}", where)


def frame_times(n_frames: int, fps: float, hold: int) -> np.ndarray:
    """Key times in seconds: ``i * hold / fps`` for ``i = 0..n_frames`` (the last closes the hold)."""
    return np.arange(n_frames + 1, dtype=np.float64) * (hold / float(fps))


def frame_weights(n_frames: int) -> np.ndarray:
    """``(n_frames + 1, n_frames)`` one-hot weights per key; the closing key repeats the last frame."""
    W = np.zeros((n_frames + 1, n_frames), dtype=np.float32)
    W[np.arange(n_frames), np.arange(n_frames)] = 1.0
    W[n_frames, n_frames - 1] = 1.0
    return W


def timing_extras(n_frames: int, fps: float, hold: int, smooth: bool, name: str) -> dict:
    """What a player needs to play the file as made: ``fps``, ``hold``, ``frames``, ``interpolation``,
    and the scene frame range ``frame_start = 0``, ``frame_end = frames * hold - 1`` at ``fps``
    (key ``i`` at time ``i * hold / fps``, i.e. scene frame ``i * hold``), plus the character's name."""
    return {"generator": "estopmotion", "character": name, "fps": float(fps), "hold": int(hold),
            "frames": int(n_frames), "interpolation": "LINEAR" if smooth else "STEP",
            "frame_start": 0, "frame_end": int(n_frames * hold - 1)}


def png_bytes(img) -> bytes:
    """The texture as a plain PNG: 8-bit RGB(A) pixels only, no colour-space or metadata chunks.

    PIL copies a source PNG's ``iCCP``/``cHRM``/``pHYs`` into what it saves (``img.info``);
    the Khronos validator flags those as IMAGE_FEATURES_UNSUPPORTED (glTF textures are sRGB
    by definition), so the pixels are copied into a fresh image with no ``info``.
    """
    from PIL import Image

    mode = "RGBA" if img.mode in ("RGBA", "LA", "P", "PA") else "RGB"
    px = img.convert(mode)
    clean = Image.frombytes(mode, px.size, px.tobytes())
    out = io.BytesIO()
    clean.save(out, format="PNG")
    return out.getvalue()


def _check_frames(template: Mesh, frames) -> np.ndarray:
    frames = np.asarray(frames, dtype=np.float64)
    if frames.ndim == 2:
        frames = frames[None]
    if frames.ndim != 3 or frames.shape[1:] != template.V.shape:
        raise OptionError(
            f"frames have shape {frames.shape}, expected (k, {template.n_vertices}, 3) to match the template",
            template.path,
        )
    if len(frames) == 0:
        raise OptionError("no frames to export", template.path)
    if not np.isfinite(frames).all():
        raise OptionError("frames contain NaN or infinite coordinates", template.path)
    return frames


class _Buffer:
    """Accumulates binary chunks (4-byte aligned) and their bufferViews/accessors."""

    def __init__(self, gl):
        self.gl = gl
        self.data = bytearray()

    def view(self, raw: bytes, target: int | None = None) -> int:
        import pygltflib as g

        while len(self.data) % 4:
            self.data.append(0)
        offset = len(self.data)
        self.data.extend(raw)
        bv = g.BufferView(buffer=0, byteOffset=offset, byteLength=len(raw))
        if target is not None:
            bv.target = target
        self.gl.bufferViews.append(bv)
        return len(self.gl.bufferViews) - 1

    def accessor(self, arr: np.ndarray, kind: str, *, target: int | None = None, minmax: bool = False) -> int:
        import pygltflib as g

        arr = np.ascontiguousarray(arr)
        ctype = _UINT if arr.dtype == np.uint32 else _FLOAT
        bv = self.view(arr.tobytes(), target)
        acc = g.Accessor(bufferView=bv, componentType=ctype, count=int(arr.shape[0]), type=kind)
        if minmax:
            a2 = arr.reshape(arr.shape[0], -1)
            acc.min = [float(x) for x in a2.min(axis=0)]
            acc.max = [float(x) for x in a2.max(axis=0)]
        self.gl.accessors.append(acc)
        return len(self.gl.accessors) - 1


def glb_bytes(
    template: Mesh,
    frames,
    *,
    fps: float = 12.0,
    hold: int = 1,
    smooth: bool = False,
    normals: bool = True,
    frame_names: list[str] | None = None,
    name: str = "character",
) -> tuple[bytes, dict]:
    """Build the GLB in memory; returns ``(bytes, counts)``.  See :func:`write_glb`."""
    import pygltflib as g

    check_timing(fps, hold, template.path)
    frames = _check_frames(template, frames)
    k = len(frames)
    if frame_names is not None and len(frame_names) != k:
        raise OptionError(f"{len(frame_names)} frame names for {k} frames", template.path)

    V2, F2, UV2, vmap = split_at_seams(template)
    base = template.V[vmap].astype(np.float32)
    gl = g.GLTF2()
    gl.asset = g.Asset(version="2.0", generator="estopmotion")
    extras = timing_extras(k, fps, hold, smooth, name)
    extras["template_vertices"] = template.n_vertices
    if template.units:
        extras["units"] = template.units
    gl.asset.extras = extras
    buf = _Buffer(gl)

    attrs = g.Attributes(POSITION=buf.accessor(base, "VEC3", target=_ARRAY_BUFFER, minmax=True))
    if normals:
        N0 = vertex_normals(template.V, template.F)
        attrs.NORMAL = buf.accessor(N0[vmap].astype(np.float32), "VEC3", target=_ARRAY_BUFFER)
    if UV2 is not None:
        uv = UV2.astype(np.float32).copy()
        uv[:, 1] = 1.0 - uv[:, 1]  # OBJ/trimesh v goes up, glTF's goes down
        attrs.TEXCOORD_0 = buf.accessor(uv, "VEC2", target=_ARRAY_BUFFER)
    indices = buf.accessor(F2.astype(np.uint32).ravel(), "SCALAR", target=_ELEMENT_ARRAY_BUFFER, minmax=True)

    targets = []
    for i in range(k):
        d = (frames[i][vmap] - template.V[vmap]).astype(np.float32)
        t = {"POSITION": buf.accessor(d, "VEC3", target=_ARRAY_BUFFER, minmax=True)}
        if normals:
            Ni = vertex_normals(frames[i], template.F)[vmap]
            t["NORMAL"] = buf.accessor((Ni - N0[vmap]).astype(np.float32), "VEC3", target=_ARRAY_BUFFER)
        targets.append(t)

    material = _material(gl, buf, template, UV2 is not None)
    prim = g.Primitive(attributes=attrs, indices=indices, mode=_TRIANGLES, targets=targets, material=material)
    names = frame_names or [f"frame_{i:04d}" for i in range(k)]
    gl.meshes.append(g.Mesh(name=name, primitives=[prim], weights=[0.0] * k, extras={"targetNames": names}))
    gl.nodes.append(g.Node(name=name, mesh=0))
    # Blender imports scene extras as custom properties of its scene (import_scene_extras, on by
    # default): the add-on and a user find fps/hold/frames there; asset.extras keeps them for others
    gl.scenes.append(g.Scene(name=name, nodes=[0], extras=dict(extras)))
    gl.scene = 0

    times = frame_times(k, fps, hold).astype(np.float32)
    W = frame_weights(k)
    t_acc = buf.accessor(times, "SCALAR", minmax=True)
    w_acc = buf.accessor(W.ravel(), "SCALAR")
    interp = "LINEAR" if smooth else "STEP"
    gl.animations.append(
        g.Animation(
            name=f"{name}_stopmotion",
            samplers=[g.AnimationSampler(input=t_acc, output=w_acc, interpolation=interp)],
            channels=[g.AnimationChannel(sampler=0, target=g.AnimationChannelTarget(node=0, path="weights"))],
        )
    )
    gl.buffers.append(g.Buffer(byteLength=len(buf.data)))
    gl.set_binary_blob(bytes(buf.data))
    out = b"".join(gl.save_to_bytes())
    counts = {
        "frames": k, "morph_targets": k, "vertices": int(len(base)), "template_vertices": template.n_vertices,
        "duration": float(k * hold / fps), "interpolation": interp, "textured": UV2 is not None,
    }
    return out, counts


def _material(gl, buf: _Buffer, template: Mesh, has_uv: bool) -> int:
    import pygltflib as g

    mat = template.material
    diffuse = list(mat.diffuse) if mat is not None else [0.8, 0.8, 0.8]
    pbr = g.PbrMetallicRoughness(baseColorFactor=[*map(float, diffuse), 1.0], metallicFactor=0.0, roughnessFactor=1.0)
    img = texture_image(template) if has_uv else None
    if img is not None:
        bv = buf.view(png_bytes(img))
        gl.images.append(g.Image(bufferView=bv, mimeType="image/png", name="texture"))
        gl.samplers.append(g.Sampler(magFilter=9729, minFilter=9987, wrapS=10497, wrapT=10497))
        gl.textures.append(g.Texture(sampler=0, source=0))
        pbr.baseColorTexture = g.TextureInfo(index=0)
        pbr.baseColorFactor = [1.0, 1.0, 1.0, 1.0]
    gl.materials.append(g.Material(name=(mat.name if mat else "material0"), pbrMetallicRoughness=pbr, doubleSided=False))
    return len(gl.materials) - 1


def write_glb(
    template: Mesh,
    frames,
    path: str | Path,
    *,
    fps: float = 12.0,
    hold: int = 1,
    smooth: bool = False,
    normals: bool = True,
    frame_names: list[str] | None = None,
    name: str = "character",
) -> GlbSummary:
    """Write the stop-motion GLB atomically and return what it holds.

    Args:
        template: the mesh whose connectivity, UVs and texture every frame shares; its
            positions are the base geometry.
        frames: ``(k, n, 3)`` vertex positions per frame, same vertex order as the template.
        fps: playback rate of the animation (frames per second, default 12).
        hold: how many playback frames each pose is held (1 = on ones, 2 = on twos).
        smooth: LINEAR weight interpolation (cross-fade) instead of STEP.
        normals: also store per-target normal displacements (smooth shading while playing).
    """
    path = Path(path)
    data, counts = glb_bytes(
        template, frames, fps=fps, hold=hold, smooth=smooth, normals=normals, frame_names=frame_names, name=name
    )
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return GlbSummary(path=path, fps=float(fps), hold=int(hold), bytes=len(data), **counts)


def read_glb_animation(path: str | Path) -> dict:
    """Read back the counts of a GLB written by :func:`write_glb` (for tests and ``info``).

    Returns ``vertices`` (of the first primitive), ``morph_targets``, ``keys`` (animation
    key count), ``duration`` (last key time, s), ``interpolation``, ``textured``, ``extras``.
    """
    import pygltflib as g

    gl = g.GLTF2().load(str(path))
    prim = gl.meshes[0].primitives[0]
    pos = gl.accessors[prim.attributes.POSITION]
    anim = gl.animations[0] if gl.animations else None
    duration = None
    keys = 0
    interp = None
    if anim is not None:
        s = anim.samplers[0]
        inp = gl.accessors[s.input]
        keys = inp.count
        duration = float(inp.max[0])
        interp = s.interpolation
    return {
        "vertices": pos.count,
        "morph_targets": len(prim.targets or []),
        "keys": keys,
        "duration": duration,
        "interpolation": interp,
        "textured": prim.attributes.TEXCOORD_0 is not None and bool(gl.textures),
        "extras": gl.asset.extras or {},
    }


def planned(name: str, template: Mesh, settings: ExportSettings) -> list[str]:
    """What :func:`write` writes into OUT (see :class:`estopmotion.export.ExportFormat`)."""
    return [f"{name}.glb"]


def write(animation: Animation, out_dir: str | Path, settings: ExportSettings) -> list[Path]:
    """Export step ``glb``: ``OUT/<name>.glb`` (the uniform writer of :mod:`estopmotion.export`)."""
    name = animation.safe_name
    s = write_glb(animation.template, animation.frames, Path(out_dir) / f"{name}.glb", fps=settings.fps,
                  hold=settings.hold, smooth=settings.smooth, frame_names=animation.frame_names(), name=name)
    return [s.path]

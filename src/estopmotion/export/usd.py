"""USD with time-sampled points, for film pipelines (Houdini, Maya, Blender, Omniverse).

One ``UsdGeom.Mesh`` with the template's faces, UVs as the ``st`` primvar (``faceVarying``,
indexed by the template's per-corner UV indices, so seams are kept without splitting
vertices) and ``points``, ``normals`` (per vertex, smooth) and ``extent`` sampled over time.
Time codes run at :data:`USD_TIME_CODES_PER_SECOND` (24, film rate) whenever the project's
fps divides 24, and at the project's fps otherwise (:func:`time_code_rate`); the stage's
``timeCodesPerSecond`` and ``framesPerSecond`` both say that rate, and each animation frame
is held for ``hold x 24 / fps`` time codes.  A sample is written at every integer time code,
so players that interpolate between samples still show stop motion.  Why 24 and not the
project's fps: Blender's USD importer (5.0.1, measured) maps one time code to one scene
frame and ignores ``timeCodesPerSecond``, so a 12-code-per-second file played twice too fast
in a default 24 fps scene; at 24 codes per second the same file plays at the project's speed
in Blender's plain import, in usdview and in a 24 fps film pipeline.
A texture is copied next to the file and bound
through a ``UsdPreviewSurface`` material.

Needs ``usd-core`` (``pip install estopmotion[usd]``); :func:`usd_available` tells whether it
is installed, and :func:`write_usd` raises :class:`OptionError` when it is not.
"""
from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..animation import Animation, ExportSettings
from ..errors import OptionError
from ..fileio import atomic_path
from ..io import texture_file_name, texture_image
from ..mesh import Mesh
from .gltf import check_timing


@dataclass(frozen=True)
class UsdSummary:
    path: Path
    frames: int
    time_codes: int
    fps: float
    hold: int
    textured: bool
    time_codes_per_second: float = 0.0  # the stage's timeCodesPerSecond (time_code_rate)
    texture: Path | None = None  # the texture file written next to the USD file


#: Time codes per second of a USD file whose project fps divides it (module docstring: why).
USD_TIME_CODES_PER_SECOND = 24.0


def time_code_rate(fps: float) -> tuple[float, int]:
    """The USD time-code rate for a project at ``fps`` scene frames per second.

    Returns ``(time codes per second, time codes per scene frame)``: ``(24, 24 / fps)`` when
    ``24 / fps`` is a whole number (fps 1, 2, 3, 4, 6, 8, 12, 24), else ``(fps, 1)`` (25, 30,
    48 ... keep their own rate: a non-integer hold cannot be sampled at whole time codes).
    """
    ratio = USD_TIME_CODES_PER_SECOND / float(fps)
    if ratio >= 1 and abs(ratio - round(ratio)) < 1e-9:
        return USD_TIME_CODES_PER_SECOND, int(round(ratio))
    return float(fps), 1


def usd_available() -> bool:
    try:
        import pxr  # noqa: F401
    except ImportError:
        return False
    return True


def write_usd(
    template: Mesh,
    frames,
    path: str | Path,
    *,
    fps: float = 12.0,
    hold: int = 1,
    name: str = "character",
    meters_per_unit: float | None = None,
) -> UsdSummary:
    """Write ``path`` (``.usd``/``.usdc`` binary or ``.usda`` text) atomically.

    ``meters_per_unit`` declares the scan unit (USD requires one); by default 1.0, the
    same convention as the GLB (glTF readers take coordinates as metres), unless the
    template declares centimetres or millimetres.  Coordinates are never rescaled.
    """
    if not usd_available():
        raise OptionError("USD export needs usd-core: pip install 'estopmotion[usd]'", str(path))
    from pxr import Sdf, Usd, UsdGeom, UsdShade, Vt

    check_timing(fps, hold, template.path)
    frames = np.asarray(frames, dtype=np.float64)
    if frames.ndim != 3 or frames.shape[1:] != template.V.shape:
        raise OptionError(f"frames have shape {frames.shape}, expected (k, {template.n_vertices}, 3)", template.path)
    path = Path(path)
    if path.suffix.lower() not in (".usd", ".usdc", ".usda"):
        raise OptionError(f"USD file must end in .usd, .usdc or .usda, got '{path.suffix}'", str(path))
    k = len(frames)
    rate, per_frame = time_code_rate(fps)
    codes_per_pose = hold * per_frame
    n_codes = k * codes_per_pose

    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    if meters_per_unit is None:
        meters_per_unit = {"m": 1.0, "cm": 0.01, "mm": 0.001}.get(template.units or "m", 1.0)
    UsdGeom.SetStageMetersPerUnit(stage, float(meters_per_unit))
    stage.SetTimeCodesPerSecond(rate)
    stage.SetFramesPerSecond(rate)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(max(n_codes - 1, 0))
    safe = "".join(c if c.isalnum() or c == "_" else "_" for c in name) or "character"
    if safe[0].isdigit():
        safe = "_" + safe
    root = UsdGeom.Xform.Define(stage, f"/{safe}")
    stage.SetDefaultPrim(root.GetPrim())
    _author_timing(stage, root.GetPrim(), fps, hold, k, name, rate, per_frame)
    mesh = UsdGeom.Mesh.Define(stage, f"/{safe}/mesh")
    mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(template.n_faces, 3, dtype=np.int32)))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(template.F.astype(np.int32).ravel()))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
    mesh.CreateOrientationAttr(UsdGeom.Tokens.rightHanded)
    _author_samples(mesh, template, frames, codes_per_pose)
    textured = template.has_uv
    if textured:
        pv = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray, UsdGeom.Tokens.faceVarying)
        pv.Set(Vt.Vec2fArray.FromNumpy(template.UV.astype(np.float32)))
        pv.SetIndices(Vt.IntArray.FromNumpy(template.FUV.astype(np.int32).ravel()))

    tex_name = _texture_file(template, path)
    mat = UsdShade.Material.Define(stage, f"/{safe}/material")
    shader = UsdShade.Shader.Define(stage, f"/{safe}/material/surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(1.0)
    shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(0.0)
    diffuse = shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f)
    if tex_name and textured:
        reader = UsdShade.Shader.Define(stage, f"/{safe}/material/st_reader")
        reader.CreateIdAttr("UsdPrimvarReader_float2")
        reader.CreateInput("varname", Sdf.ValueTypeNames.String).Set("st")
        tex = UsdShade.Shader.Define(stage, f"/{safe}/material/texture")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(f"./{tex_name}")
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(reader.ConnectableAPI(), "result")
        tex.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
        diffuse.ConnectToSource(tex.ConnectableAPI(), "rgb")
    else:
        from pxr import Gf

        d = template.material.diffuse if template.material else (0.8, 0.8, 0.8)
        diffuse.Set(Gf.Vec3f(*map(float, d)))
    mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(mat)

    with atomic_path(path) as tmp:
        if not stage.GetRootLayer().Export(str(tmp)):
            raise OptionError("USD export failed", str(path))
    return UsdSummary(path=path, frames=k, time_codes=n_codes, fps=float(fps), hold=int(hold), textured=textured,
                      texture=path.parent / tex_name if tex_name else None, time_codes_per_second=rate)


def _author_timing(stage, prim, fps: float, hold: int, k: int, name: str, rate: float, per_frame: int) -> None:
    """The playback timing where readers look: the layer's ``customLayerData`` and, on the root
    prim, ``userProperties:estopmotion_*`` attributes (Blender's USD importer turns
    ``userProperties:`` into custom properties of the object: the add-on reads the rate there,
    since Blender ignores the stage's ``timeCodesPerSecond``).  ``fps`` and ``hold`` are the
    project's; ``frame_start``/``frame_end`` are time codes."""
    from pxr import Sdf

    timing = {"fps": float(fps), "hold": int(hold), "frames": int(k), "time_codes_per_second": float(rate),
              "codes_per_frame": int(per_frame), "frame_start": 0, "frame_end": int(k * hold * per_frame - 1)}
    stage.GetRootLayer().customLayerData = {"estopmotion": {**timing, "character": name}}
    for key, value in timing.items():
        kind = Sdf.ValueTypeNames.Double if isinstance(value, float) else Sdf.ValueTypeNames.Int
        prim.CreateAttribute(f"userProperties:estopmotion_{key}", kind, custom=True).Set(value)
    prim.CreateAttribute("userProperties:estopmotion_character", Sdf.ValueTypeNames.String, custom=True).Set(name)


def _author_samples(mesh, template: Mesh, frames: np.ndarray, hold: int) -> None:
    """Points, vertex normals and extent at every time code ``c`` (frame ``c // hold``; here
    ``hold`` counts time codes: the project's hold x time codes per scene frame).

    The default (untimed) values are the template's own, so a reader that ignores time still
    gets a consistent mesh; normals are area-weighted unit vertex normals of each frame
    (``vertex`` interpolation: one per point, smooth shading), the extent is each frame's
    axis-aligned bounding box (UsdGeom requires it to hold every point at every time).
    """
    from pxr import Usd, UsdGeom, Vt

    from ..geometry import vertex_normals

    def box(V):
        return Vt.Vec3fArray.FromNumpy(np.stack([V.min(axis=0), V.max(axis=0)]).astype(np.float32))

    pts = mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(template.V.astype(np.float32)))
    nrm = mesh.CreateNormalsAttr(Vt.Vec3fArray.FromNumpy(vertex_normals(template.V, template.F).astype(np.float32)))
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    ext = mesh.CreateExtentAttr(box(template.V))
    for i, Vi in enumerate(frames):
        P = Vt.Vec3fArray.FromNumpy(Vi.astype(np.float32))
        N = Vt.Vec3fArray.FromNumpy(vertex_normals(Vi, template.F).astype(np.float32))
        E = box(Vi)
        for c in range(i * hold, (i + 1) * hold):
            t = Usd.TimeCode(c)
            pts.Set(P, t)
            nrm.Set(N, t)
            ext.Set(E, t)


def _texture_file(template: Mesh, usd_path: Path) -> str | None:
    """Copy (or save) the template's texture next to the USD file; its file name or None."""
    mat = template.material
    name = texture_file_name(template, usd_path.stem)
    if name is None:
        return None
    if mat.texture is not None and Path(mat.texture).exists():
        dest = usd_path.parent / name
        if not dest.exists() or not dest.samefile(mat.texture):  # the template's own texture is used in place
            with atomic_path(dest) as tmp:
                shutil.copyfile(mat.texture, tmp)
        return name
    img = texture_image(template)
    if img is None:
        return None
    with atomic_path(usd_path.parent / name) as tmp:
        img.save(tmp, format="PNG")
    return name


def validate_usd(path: str | Path) -> list[str]:
    """Errors of every validator registered with usd-core (``UsdValidation``), as strings."""
    from pxr import Usd, UsdValidation

    reg = UsdValidation.ValidationRegistry()
    validators = [reg.GetOrLoadValidatorByName(m.name) for m in reg.GetAllValidatorMetadata()]
    ctx = UsdValidation.ValidationContext(validators)
    errors = ctx.Validate(Usd.Stage.Open(str(path)))
    return [f"{e.GetValidator().GetMetadata().name if e.GetValidator() else '?'}: {e.GetMessage()}"
            for e in errors if e.GetType() == UsdValidation.ValidationErrorType.Error]


def read_usd_summary(path: str | Path) -> dict:
    """Time codes and points of every sample, fps, face count and the ``st`` primvar (for tests)."""
    from pxr import Usd, UsdGeom

    stage = Usd.Stage.Open(str(path))
    mesh = next(UsdGeom.Mesh(p) for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    pts = mesh.GetPointsAttr()
    times = pts.GetTimeSamples()
    st = UsdGeom.PrimvarsAPI(mesh).GetPrimvar("st")
    samples = [np.array(pts.Get(Usd.TimeCode(t)), dtype=np.float64) for t in times]
    nrm, ext = mesh.GetNormalsAttr(), mesh.GetExtentAttr()
    return {
        "custom_layer_data": dict(stage.GetRootLayer().customLayerData),
        "frames_per_second": stage.GetFramesPerSecond(),
        "time_range": (stage.GetStartTimeCode(), stage.GetEndTimeCode()),
        "normals": [np.array(nrm.Get(Usd.TimeCode(t)), dtype=np.float64) for t in times] if nrm.HasValue() else [],
        "normals_interpolation": mesh.GetNormalsInterpolation(),
        "extent": [np.array(ext.Get(Usd.TimeCode(t)), dtype=np.float64) for t in times] if ext.HasValue() else [],
        "time_samples": [float(t) for t in times],
        "points": samples,
        "fps": stage.GetTimeCodesPerSecond(),
        "faces": len(mesh.GetFaceVertexCountsAttr().Get()),
        "has_st": bool(st and st.HasValue()),
        "st_interpolation": st.GetInterpolation() if st else None,
    }


def planned(name: str, template: Mesh, settings: ExportSettings) -> list[str]:
    """What :func:`write` writes into OUT: the USD and its texture beside it."""
    tex = texture_file_name(template, name)
    return [f"{name}.usd"] + ([tex] if tex else [])


def write(animation: Animation, out_dir: str | Path, settings: ExportSettings) -> list[Path]:
    """Export step ``usd``: ``OUT/<name>.usd`` and its texture (needs ``usd-core``)."""
    name = animation.safe_name
    u = write_usd(animation.template, animation.frames, Path(out_dir) / f"{name}.usd", fps=settings.fps,
                  hold=settings.hold, name=name)
    return [u.path] + ([u.texture] if u.texture else [])

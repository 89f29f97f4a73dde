"""Previews rendered headless: a PNG contact sheet and a GIF/MP4 playback (or turntable).

Rendering is a painter's algorithm drawn with PIL (no display, no OpenGL): faces are
projected by a fixed orthographic camera, sorted back to front and filled with two-sided
Lambert shading, at twice the size and downsampled for antialiasing (matplotlib's Agg
polygons did the same about 20x slower).  The camera frames the bounding box of ALL frames so
the character does not jitter between frames.  Large meshes are drawn from a random (seeded)
subset of the front-facing faces above ``max_faces`` so a preview stays a few tenths of a
second per frame; the exports themselves are never decimated.

Playback holds each frame ``hold`` video frames at ``fps`` (stop motion "on twos" with
``hold=2``), exactly like the GLB animation.
"""
from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ..animation import Animation, ExportSettings
from ..fileio import atomic_path
from ..geometry import face_normals

CLAY = np.array([0.86, 0.62, 0.45])  # plasticine orange-brown
BACKGROUND = (246, 244, 240)
KEY_BORDER = (200, 60, 40)


def view_matrix(elev_deg: float, azim_deg: float) -> np.ndarray:
    """Rotation whose rows are the camera's right, up and backward axes (y is up, z toward the viewer)."""
    a, e = np.radians(azim_deg), np.radians(elev_deg)
    Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(e), -np.sin(e)], [0, np.sin(e), np.cos(e)]])
    return Rx @ Ry


def render(
    V: np.ndarray,
    F: np.ndarray,
    *,
    size: int = 320,
    elev: float = 55.0,
    azim: float = 25.0,
    bounds: tuple[np.ndarray, float] | None = None,
    color: np.ndarray = CLAY,
    face_colors: np.ndarray | None = None,
    max_faces: int = 40000,
    seed: int = 0,
) -> np.ndarray:
    """Render one mesh to an ``(size, size, 3) uint8`` image.

    ``bounds = (centre, radius)`` fixes the camera (shared by all frames of an animation);
    ``face_colors`` ``(m, 3)`` in [0, 1] (e.g. from :func:`texture_face_colors`) replaces the
    plain clay colour.
    """
    R = view_matrix(elev, azim)
    if bounds is None:
        lo, hi = V.min(0), V.max(0)
        bounds = ((lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2)
    centre, radius = bounds
    P = (V - centre) @ R.T  # camera coordinates: x right, y up, z toward the viewer
    N = face_normals(V, F) @ R.T
    faces = np.arange(len(F))
    if len(F) > max_faces:
        front = faces[N[:, 2] > 0]
        rng = np.random.default_rng(seed)
        faces = np.sort(rng.choice(front, size=min(max_faces, len(front)), replace=False))
    depth = P[F[faces], 2].mean(1)
    faces = faces[np.argsort(depth, kind="stable")]  # far (small z) first
    light = np.array([0.35, 0.55, 0.75])
    light /= np.linalg.norm(light)
    lam = np.abs(N[faces] @ light)
    shade = 0.25 + 0.75 * lam
    base = face_colors[faces] if face_colors is not None else color[None, :]
    rgb = np.clip(base * shade[:, None], 0, 1)
    tri = P[F[faces]][:, :, :2]

    # painter's algorithm with PIL at twice the size, downsampled (antialiasing)
    from PIL import Image, ImageDraw

    ss = 2
    W = size * ss
    half = radius * 0.9
    px = (tri[:, :, 0] + half) / (2 * half) * W
    py = (half - tri[:, :, 1]) / (2 * half) * W  # image rows go down
    img = Image.new("RGB", (W, W), BACKGROUND)
    draw = ImageDraw.Draw(img)
    cols = (rgb * 255 + 0.5).astype(np.uint8)
    pts = np.stack([px, py], axis=2).round(2).tolist()
    for poly, c in zip(pts, map(tuple, cols.tolist())):
        draw.polygon([tuple(q) for q in poly], fill=c, outline=c)
    return np.asarray(img.resize((size, size), Image.Resampling.LANCZOS))


def texture_face_colors(mesh) -> np.ndarray | None:
    """Per-face colour sampled from the texture at the face's mean UV, or None without one."""
    from ..io import texture_image

    if not mesh.has_uv:
        return None
    img = texture_image(mesh)
    if img is None:
        return None
    a = np.asarray(img.convert("RGB"), dtype=np.float64) / 255.0
    h, w = a.shape[:2]
    uv = mesh.UV[mesh.FUV].mean(axis=1) % 1.0
    x = np.clip((uv[:, 0] * w).astype(int), 0, w - 1)
    y = np.clip(((1.0 - uv[:, 1]) * h).astype(int), 0, h - 1)  # image rows go down, v goes up
    return a[y, x]


def frame_bounds(frames: np.ndarray) -> tuple[np.ndarray, float]:
    lo = frames.min(axis=(0, 1))
    hi = frames.max(axis=(0, 1))
    return (lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2


def render_frames(
    F: np.ndarray,
    frames: np.ndarray,
    *,
    size: int = 320,
    turntable: bool = False,
    elev: float = 55.0,
    azim: float = 25.0,
    face_colors: np.ndarray | None = None,
) -> list[np.ndarray]:
    """One image per frame with a shared camera; ``turntable`` turns it once over the animation."""
    bounds = frame_bounds(frames)
    k = len(frames)
    out = []
    for i in range(k):
        a = azim + (360.0 * i / k if turntable else 0.0)
        out.append(render(frames[i], F, size=size, elev=elev, azim=a, bounds=bounds, face_colors=face_colors))
    return out


def contact_sheet(
    images: list[np.ndarray],
    key_index,
    labels: list[str] | None = None,
    *,
    columns: int | None = None,
    max_tiles: int = 48,
):
    """A PIL image tiling the frames; key poses get a red border and their name."""
    from PIL import Image, ImageDraw, ImageFont

    k = len(images)
    keys = set(int(i) for i in key_index)
    idx = list(range(k))
    if k > max_tiles:  # keep every key pose, thin the in-betweens evenly
        step = int(np.ceil(k / max_tiles))
        idx = sorted(set(range(0, k, step)) | keys)
    n = len(idx)
    cols = columns or int(np.ceil(np.sqrt(n * 1.5)))
    rows = int(np.ceil(n / cols))
    h, w = images[0].shape[:2]
    pad, lab = 6, 20
    try:
        font = ImageFont.load_default(size=14)
    except TypeError:  # Pillow < 10.1: fixed-size bitmap font
        font = ImageFont.load_default()
    sheet = Image.new("RGB", (cols * (w + pad) + pad, rows * (h + pad + lab) + pad), (255, 255, 255))
    draw = ImageDraw.Draw(sheet)
    for t, i in enumerate(idx):
        r, c = divmod(t, cols)
        x, y = pad + c * (w + pad), pad + r * (h + pad + lab)
        sheet.paste(Image.fromarray(images[i]), (x, y + lab))
        text = labels[i] if labels else f"{i:04d}"
        if i in keys:
            draw.rectangle((x - 3, y + lab - 3, x + w + 2, y + lab + h + 2), outline=KEY_BORDER, width=3)
            text = f"key {text}"
        draw.text((x + 2, y + 1), text, fill=KEY_BORDER if i in keys else (60, 60, 60), font=font)
    return sheet


def _png_bytes(img) -> bytes:
    buf = io.BytesIO()
    img.save(buf, format="PNG", optimize=True)
    return buf.getvalue()


def write_gif(images: list[np.ndarray], path: Path, *, fps: float, hold: int) -> Path:
    """Animated GIF, each image shown ``hold / fps`` seconds, looping."""
    from PIL import Image

    frames = [Image.fromarray(im).convert("P", palette=Image.Palette.ADAPTIVE, colors=128) for im in images]
    ms = int(round(1000.0 * hold / fps))
    with atomic_path(path) as tmp:
        frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:], duration=ms, loop=0, disposal=1)
    return path


def write_mp4(images: list[np.ndarray], path: Path, *, fps: float, hold: int) -> Path | None:
    """H.264 MP4 through imageio-ffmpeg (each image repeated ``hold`` times); None without ffmpeg."""
    try:
        import imageio.v2 as iio
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        return None
    with atomic_path(path) as tmp:
        w = iio.get_writer(str(tmp), format="FFMPEG", fps=float(fps), codec="libx264", quality=7,
                           macro_block_size=16, pixelformat="yuv420p",
                           ffmpeg_params=["-threads", "1", "-fflags", "+bitexact", "-flags:v", "+bitexact"],
                           ffmpeg_log_level="error")
        try:
            for im in images:
                for _ in range(hold):
                    w.append_data(im)
        finally:
            w.close()
    return path


def write_previews(
    F: np.ndarray,
    frames: np.ndarray,
    key_index,
    out_dir: str | Path,
    *,
    fps: float = 12.0,
    hold: int = 1,
    turntable: bool = False,
    labels: list[str] | None = None,
    size: int = 320,
    mp4: bool = True,
    face_colors: np.ndarray | None = None,
) -> dict[str, Path]:
    """Write ``contact_sheet.png``, ``playback.gif`` and ``playback.mp4`` into ``out_dir``."""
    out = Path(out_dir)
    frames = np.asarray(frames, dtype=np.float64)
    imgs = render_frames(F, frames, size=size, face_colors=face_colors)
    sheet = contact_sheet(imgs, key_index, labels)
    paths: dict[str, Path] = {}
    with atomic_path(out / "contact_sheet.png") as tmp:
        tmp.write_bytes(_png_bytes(sheet))
    paths["contact_sheet"] = out / "contact_sheet.png"
    play = render_frames(F, frames, size=size, turntable=True, face_colors=face_colors) if turntable else imgs
    paths["playback_gif"] = write_gif(play, out / "playback.gif", fps=fps, hold=hold)
    if mp4:
        p = write_mp4(play, out / "playback.mp4", fps=fps, hold=hold)
        if p is not None:
            paths["playback_mp4"] = p
    return paths


#: what :func:`write_previews` writes, by key (the report embeds the first two)
PREVIEW_FILES = {"contact_sheet": "contact_sheet.png", "playback_gif": "playback.gif", "playback_mp4": "playback.mp4"}


def planned(name: str, template, settings: ExportSettings) -> list[str]:
    """What :func:`write` writes into OUT."""
    return list(PREVIEW_FILES.values())


def write(animation: Animation, out_dir: str | Path, settings: ExportSettings) -> list[Path]:
    """Export step ``preview``: contact sheet, playback GIF and (with ffmpeg) MP4."""
    pv = write_previews(animation.template.F, animation.frames, animation.key_index, out_dir, fps=settings.fps,
                        hold=settings.hold, turntable=settings.turntable, labels=animation.frame_names(),
                        face_colors=texture_face_colors(animation.template))
    return list(pv.values())

"""Previews rendered headless: a PNG contact sheet and a GIF/MP4 playback (or turntable).

Rendering is a z-buffer rasteriser in numpy (no display, no OpenGL; :func:`rasterize`): a
fixed orthographic camera, per pixel the nearest face, its barycentric coordinates, and from
them the interpolated vertex normal (smooth, two-sided Lambert shading) and the interpolated
UV, at which the texture is sampled bilinearly -- eyes and fins keep their painted edges --
at twice the size and downsampled for antialiasing.  (The first renderer, :func:`render_flat`,
a painter's algorithm with PIL and one colour per face, is kept as the benchmark's baseline:
bench/previews.py, docs/benchmarks.md.)  The camera frames the bounding box of ALL frames so
the character does not jitter between frames.

Playback holds each frame ``hold`` video frames at ``fps`` (stop motion "on twos" with
``hold=2``), exactly like the GLB animation.
"""
from __future__ import annotations

import io
from dataclasses import dataclass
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


@dataclass(frozen=True)
class Texture:
    """What per-pixel texturing needs: per-corner UVs and the image as ``(h, w, 3)`` floats in [0, 1]."""

    UV: np.ndarray  # (k, 2), v up (OBJ convention)
    FUV: np.ndarray  # (m, 3) index into UV per face corner
    image: np.ndarray  # (h, w, 3) float

    @classmethod
    def of(cls, mesh) -> "Texture | None":
        """The mesh's texture, or None without UVs or image."""
        from ..io import texture_image

        if not mesh.has_uv:
            return None
        img = texture_image(mesh)
        if img is None:
            return None
        return cls(mesh.UV, mesh.FUV, np.asarray(img.convert("RGB"), dtype=np.float32) / 255.0)

    def sample(self, uv: np.ndarray) -> np.ndarray:
        """Bilinear lookup (wrapping, as glTF's REPEAT) at ``(p, 2)`` UVs; ``(p, 3)`` colours."""
        h, w = self.image.shape[:2]
        x = (uv[:, 0] % 1.0) * w - 0.5
        y = (1.0 - uv[:, 1] % 1.0) * h - 0.5  # image rows go down, v goes up
        x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
        fx, fy = (x - x0)[:, None], (y - y0)[:, None]
        im = self.image

        def px(yy, xx):
            return im[yy % h, xx % w]

        top = px(y0, x0) * (1 - fx) + px(y0, x0 + 1) * fx
        bot = px(y0 + 1, x0) * (1 - fx) + px(y0 + 1, x0 + 1) * fx
        return top * (1 - fy) + bot * fy


def rasterize(P2: np.ndarray, depth: np.ndarray, F: np.ndarray, W: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Z-buffer coverage of triangles on a ``W x W`` pixel grid, vectorised over faces.

    ``P2`` ``(n, 2)`` vertex positions in pixels (x right, y down), ``depth`` ``(n,)`` (larger =
    nearer).  Every pixel centre ``(x + 0.5, y + 0.5)`` inside a triangle's bounding box is a
    candidate; its barycentric coordinates (per face, planes ``w = A x + B y + C`` evaluated in
    float32) decide if it is inside (edges are inclusive, so shared edges leave no pinholes) and
    the nearest candidate per pixel wins.
    Returns ``(pixel, face, bary)``: flat pixel indices, the face drawn there and its
    ``(p, 3)`` barycentric weights.
    """
    T = P2[F].astype(np.float64)  # (m, 3, 2)
    a, b, c = T[:, 0], T[:, 1], T[:, 2]
    d = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    lo = np.clip(np.floor(T.min(axis=1) - 0.5).astype(np.int64) + 1, 0, W)
    hi = np.clip(np.floor(T.max(axis=1) - 0.5).astype(np.int64) + 1, 0, W)  # exclusive
    wx, wy = hi[:, 0] - lo[:, 0], hi[:, 1] - lo[:, 1]
    area = wx * wy
    keep = np.flatnonzero((area > 0) & (np.abs(d) > 1e-12))
    if len(keep) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
    # per face, the barycentric weights as planes over the pixel grid: w = A x + B y + C
    a, b, c, d = a[keep], b[keep], c[keep], d[keep]
    A1, B1 = (c[:, 1] - a[:, 1]) / d, -(c[:, 0] - a[:, 0]) / d
    A2, B2 = -(b[:, 1] - a[:, 1]) / d, (b[:, 0] - a[:, 0]) / d
    C1 = -(A1 * a[:, 0] + B1 * a[:, 1])
    C2 = -(A2 * a[:, 0] + B2 * a[:, 1])
    coef = np.stack([A1, B1, C1, A2, B2, C2], axis=1).astype(np.float32)
    n = area[keep]
    rep = np.repeat(np.arange(len(keep)), n)  # candidate -> kept face
    local = np.arange(int(n.sum()), dtype=np.int64) - np.repeat(np.cumsum(n) - n, n)
    wxr = wx[keep][rep]
    x = lo[keep, 0][rep] + local % wxr
    y = lo[keep, 1][rep] + local // wxr
    cx, cy = (x + 0.5).astype(np.float32), (y + 0.5).astype(np.float32)
    k = coef[rep]
    w1 = k[:, 0] * cx + k[:, 1] * cy + k[:, 2]
    w2 = k[:, 3] * cx + k[:, 4] * cy + k[:, 5]
    eps = np.float32(-1e-6)
    inside = (w1 >= eps) & (w2 >= eps) & (w1 + w2 <= 1 - eps)
    rep, x, y, w1, w2 = rep[inside], x[inside], y[inside], w1[inside], w2[inside]
    face = keep[rep]
    bary = np.stack([1.0 - w1 - w2, w1, w2], axis=1).astype(np.float64)
    z = np.einsum("pk,pk->p", bary, depth[F[face]])
    pix = y * W + x
    # one sort on pixel + (0..0.5 by depth, nearest first): per pixel the winner comes first
    zr = (z.max() - z) / max(float(np.ptp(z)), 1e-300) * 0.5 if len(z) else z
    order = np.argsort(pix + zr, kind="stable")
    ps = pix[order]
    first = np.ones(len(ps), dtype=bool)
    first[1:] = ps[1:] != ps[:-1]
    win = order[first]
    return ps[first], face[win], bary[win]


def _closed(F: np.ndarray) -> bool:
    """Every edge shared by exactly two faces (then back faces are never visible)."""
    e = np.sort(F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    _, counts = np.unique(e[:, 0] * (int(F.max()) + 1) + e[:, 1], return_counts=True)
    return bool((counts == 2).all())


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
    texture: "Texture | None" = None,
    smooth: bool = True,
) -> np.ndarray:
    """Render one mesh to an ``(size, size, 3) uint8`` image (per-pixel z-buffer, :func:`rasterize`).

    ``bounds = (centre, radius)`` fixes the camera (shared by all frames of an animation);
    ``texture`` (:class:`Texture`) colours every pixel from the texture at its interpolated
    UV; else ``face_colors`` ``(m, 3)`` in [0, 1], else the plain clay ``color``.  ``smooth``
    shades with interpolated vertex normals (else per face).
    """
    from PIL import Image

    from ..geometry import vertex_normals

    R = view_matrix(elev, azim)
    if bounds is None:
        lo, hi = V.min(0), V.max(0)
        bounds = ((lo + hi) / 2, float(np.linalg.norm(hi - lo)) / 2)
    centre, radius = bounds
    ss = 2
    W = size * ss
    half = radius * 0.9
    P = (V - centre) @ R.T  # camera coordinates: x right, y up, z toward the viewer
    P2 = np.stack([(P[:, 0] + half) / (2 * half) * W, (half - P[:, 1]) / (2 * half) * W], axis=1)
    FN = face_normals(V, F) @ R.T
    # a closed surface hides its back faces: not rasterising them halves the work
    drawn = np.flatnonzero(FN[:, 2] > 0) if _closed(F) else np.arange(len(F))
    pix, face, bary = rasterize(P2, P[:, 2], F[drawn], W)
    face = drawn[face]
    if smooth:
        N = np.einsum("pk,pkj->pj", bary, (vertex_normals(V, F) @ R.T)[F[face]])
        N /= np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-12)
    else:
        N = FN[face]
    light = np.array([0.35, 0.55, 0.75])
    light /= np.linalg.norm(light)
    shade = 0.25 + 0.75 * np.abs(N @ light)
    if texture is not None:
        uv = np.einsum("pk,pkj->pj", bary, texture.UV[texture.FUV[face]])
        base = texture.sample(uv)
    elif face_colors is not None:
        base = np.asarray(face_colors)[face]
    else:
        base = np.broadcast_to(np.asarray(color, dtype=np.float64), (len(face), 3))
    img = np.empty((W * W, 3), dtype=np.uint8)
    img[:] = BACKGROUND
    img[pix] = (np.clip(base * shade[:, None], 0, 1) * 255 + 0.5).astype(np.uint8)
    return np.asarray(Image.fromarray(img.reshape(W, W, 3)).resize((size, size), Image.Resampling.LANCZOS))


def render_flat(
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
    """The first renderer (benchmark baseline): painter's algorithm with PIL, one colour per face.

    Faces sorted back to front and filled with flat two-sided Lambert shading; above
    ``max_faces`` a seeded random subset of the front-facing faces is drawn.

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
    texture: Texture | None = None,
) -> list[np.ndarray]:
    """One image per frame with a shared camera; ``turntable`` turns it once over the animation."""
    bounds = frame_bounds(frames)
    k = len(frames)
    out = []
    for i in range(k):
        a = azim + (360.0 * i / k if turntable else 0.0)
        out.append(render(frames[i], F, size=size, elev=elev, azim=a, bounds=bounds, face_colors=face_colors,
                          texture=texture))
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
    texture: Texture | None = None,
) -> dict[str, Path]:
    """Write ``contact_sheet.png``, ``playback.gif`` and ``playback.mp4`` into ``out_dir``."""
    out = Path(out_dir)
    frames = np.asarray(frames, dtype=np.float64)
    imgs = render_frames(F, frames, size=size, face_colors=face_colors, texture=texture)
    sheet = contact_sheet(imgs, key_index, labels)
    paths: dict[str, Path] = {}
    with atomic_path(out / "contact_sheet.png") as tmp:
        tmp.write_bytes(_png_bytes(sheet))
    paths["contact_sheet"] = out / "contact_sheet.png"
    play = render_frames(F, frames, size=size, turntable=True, face_colors=face_colors,
                         texture=texture) if turntable else imgs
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
                        texture=Texture.of(animation.template))
    return list(pv.values())

#!/usr/bin/env python3
"""Make the bundled demo character: Keenan Crane's public-domain fish "blub" in three key poses.

What a clay animator would do with a plasticine fish, and what a scanner would return:

* **template** - blub decimated from 14 208 to 4 000 triangles with pymeshlab's quadric edge
  collapse *with texture*, so it keeps valid per-corner UVs and the original texture.
* **three key poses** - smooth, (nearly) volume-preserving deformations of the fish in its own
  frame (x = the fish's left, y = up, z = forward; the tail points to -z):

  0. ``tail_left``  - the tail swung 40 degrees to the fish's left (+x),
  1. ``straight``   - the rest shape,
  2. ``tail_right_squash`` - the tail swung 40 degrees to the right and the body squashed to
     0.85 of its height (widened by 1/sqrt(0.85) in x and z), pressed down onto the table.

  Each deformation is applied to the *original* 14k-triangle surface (the "physical" clay), the
  result is isotropically remeshed with its own target edge length (so every scan has its own
  vertex count and triangles, like separate scans), and the scan is placed with its own mild
  turntable motion (yaw 10-20 degrees, a few degrees of tilt, a translation).
* **ground truth** - the same deformation and rigid motion applied to the template vertices:
  ``pose_k.gt.npy`` is where every template vertex belongs on scan k (template vertex order).
* **landmarks** - 14 template vertices at distinctive places found by fixed rules (nose, eyes
  from the texture, fin tips, tail tips, ...), each paired with the scan vertex nearest to its
  ground-truth position (as an artist clicking vertices would), in ``estopmotion.landmarks/1``.

Run from the repository root (deterministic; re-running reproduces the files)::

    .venv/bin/python examples/make_demo_character.py            # writes src/estopmotion/data/demo
    .venv/bin/python examples/make_demo_character.py --out /tmp/demo --source /path/to/blub

The source folder must hold ``blub_triangulated.obj``, ``blub_texture.png`` and ``README.txt``
(default: ``<repo>/../shared/data/compute_rasterizer/blub``).  The output folder is replaced
atomically, only once everything has been made and checked.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "src"))  # run from a checkout without installing

from estopmotion import geometry as g  # noqa: E402
from estopmotion.closest import SurfaceIndex  # noqa: E402
from estopmotion.fileio import atomic_dir, atomic_path, write_json_atomic, write_text_atomic  # noqa: E402
from estopmotion.landmarks import load_landmarks, save_landmarks  # noqa: E402
from estopmotion.io import load_mesh, save_mesh  # noqa: E402
from estopmotion.mesh import Material, Mesh  # noqa: E402
from estopmotion.validate import require  # noqa: E402

DEFAULT_SOURCE = REPO.parent / "shared" / "data" / "compute_rasterizer" / "blub"
DEFAULT_OUT = REPO / "src" / "estopmotion" / "data" / "demo"

TEMPLATE_FACES = 4000
# Bend: the tail bends about the vertical (y) axis starting at z = BEND_START (just inside the
# back of the body) and reaches the full angle at the tail tip.
BEND_START = -0.55
BEND_ANGLE_DEG = 40.0
# Squash (pose 2): height x SQUASH, width and length x 1/sqrt(SQUASH); full on the body, fading
# out smoothly along the tail between SQUASH_FADE[0] (none) and SQUASH_FADE[1] (full).
SQUASH = 0.85
SQUASH_FADE = (-1.3, -0.6)


@dataclass(frozen=True)
class PoseSpec:
    name: str
    bend_deg: float  # + swings the tail to the fish's left (+x)
    squash: float  # 1 = none
    target_faces: int  # face budget of the isotropic remesh (edge length derived from it)
    yaw_deg: float  # turntable rotation about +y
    tilt_deg: float  # small tilt about +x (the plate is not level)
    translation: tuple[float, float, float]


POSES = (
    PoseSpec("tail_left", +BEND_ANGLE_DEG, 1.0, 3600, +15.0, 2.0, (0.20, 0.00, -0.10)),
    PoseSpec("straight", 0.0, 1.0, 4800, -12.0, 0.0, (-0.15, 0.02, 0.12)),
    PoseSpec("tail_right_squash", -BEND_ANGLE_DEG, SQUASH, 4200, +20.0, -3.0, (0.10, -0.05, 0.25)),
)


# ----------------------------------------------------------------------------------------
# the deformations (pure functions of points; applied identically to template and scan)


def smoothstep(t: np.ndarray) -> np.ndarray:
    """C2 "smootherstep" 6t^5 - 15t^4 + 10t^3 clamped to [0, 1]."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * t * (t * (6.0 * t - 15.0) + 10.0)


def bend_tail(P: np.ndarray, angle_deg: float, z_start: float, z_tip: float) -> np.ndarray:
    """Bend everything behind ``z_start`` about the vertical axis like a bent clay rod.

    The body axis (the line x = 0 in the xz plane, running from ``z_start`` to ``z_tip``) is
    bent into a planar curve of the same length whose direction angle grows smoothly from 0 to
    ``angle_deg`` (smootherstep in arc length); every point keeps its height ``y``, its arc
    length along the axis and its signed distance ``x`` from it.  The map is the identity in
    front of ``z_start`` and C2 across it; volume changes only by the factor (1 - x*kappa),
    which is first-order zero over the fish's left/right symmetric cross-sections.
    """
    if angle_deg == 0.0:
        return P.copy()
    theta = np.deg2rad(angle_deg)
    length = z_start - z_tip
    s_grid = np.linspace(0.0, 1.5 * length, 6001)  # beyond the tip the angle stays constant
    phi = theta * smoothstep(s_grid / length)
    # unit direction of the bent axis in (x, z): starts as (0, -1) (towards the tail)
    dx, dz = np.sin(phi), -np.cos(phi)
    ds = np.diff(s_grid)
    cx = np.concatenate([[0.0], np.cumsum(0.5 * (dx[1:] + dx[:-1]) * ds)])
    cz = np.concatenate([[0.0], np.cumsum(0.5 * (dz[1:] + dz[:-1]) * ds)])
    s = np.maximum(z_start - P[:, 2], 0.0)
    ph = theta * smoothstep(s / length)
    x = P[:, 0]
    Q = P.copy()
    # the offset direction is the axis direction turned by +90 degrees: (cos phi, sin phi)
    Q[:, 0] = np.interp(s, s_grid, cx) + x * np.cos(ph)
    Q[:, 2] = z_start + np.interp(s, s_grid, cz) + x * np.sin(ph)
    behind = P[:, 2] < z_start
    Q[~behind] = P[~behind]
    return Q


def squash_body(P: np.ndarray, factor: float, y_floor: float, z_centre: float,
                fade: tuple[float, float]) -> np.ndarray:
    """Press the body down onto the table at ``y = y_floor``, keeping volume exactly.

    With ``b(z) = 1 - (1 - factor) w(z)`` (``w`` a smootherstep from 0 at ``fade[0]`` to 1 at
    ``fade[1]``) and ``a = 1/sqrt(b)`` the map is ``x' = a(z) x``, ``y' = y_floor + b(z) (y -
    y_floor)``, ``z' = z_centre + integral_{z_centre}^{z} a``.  Its Jacobian is triangular
    with determinant ``a * b * a = 1``: the continuous map preserves volume exactly.
    """
    if factor == 1.0:
        return P.copy()
    z = P[:, 2]
    lo = min(z.min(), z_centre) - 1.0
    hi = max(z.max(), z_centre) + 1.0
    z_grid = np.linspace(lo, hi, 8001)

    def b_of(zz):
        return 1.0 - (1.0 - factor) * smoothstep((zz - fade[0]) / (fade[1] - fade[0]))

    a_grid = 1.0 / np.sqrt(b_of(z_grid))
    A = np.concatenate([[0.0], np.cumsum(0.5 * (a_grid[1:] + a_grid[:-1]) * np.diff(z_grid))])
    A -= np.interp(z_centre, z_grid, A)
    b = b_of(z)
    Q = np.empty_like(P)
    Q[:, 0] = P[:, 0] / np.sqrt(b)
    Q[:, 1] = y_floor + b * (P[:, 1] - y_floor)
    Q[:, 2] = z_centre + np.interp(z, z_grid, A)
    return Q


def squash_z(z: float, factor: float, z_centre: float, fade: tuple[float, float]) -> float:
    """Where :func:`squash_body` moves the axial coordinate ``z``."""
    P = np.array([[0.0, 0.0, z]])
    return float(squash_body(P, factor, 0.0, z_centre, fade)[0, 2])


def rigid_motion(spec: PoseSpec) -> np.ndarray:
    """4x4 turntable placement: tilt about x, then yaw about y, then translate."""
    a, t = np.deg2rad(spec.yaw_deg), np.deg2rad(spec.tilt_deg)
    Ry = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
    Rx = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    T = np.eye(4)
    T[:3, :3] = Ry @ Rx
    T[:3, 3] = spec.translation
    return T


def apply_rigid(T: np.ndarray, P: np.ndarray) -> np.ndarray:
    return P @ T[:3, :3].T + T[:3, 3]


@dataclass(frozen=True)
class Frame:
    """Fixed reference values of the rest shape the deformations are defined in."""

    y_floor: float
    z_centre: float
    z_tip: float


def deform(P: np.ndarray, spec: PoseSpec, frame: Frame) -> np.ndarray:
    """The pose's shape change (squash first, then the tail bend), in the fish's own frame."""
    Q = squash_body(P, spec.squash, frame.y_floor, frame.z_centre, SQUASH_FADE)
    z_start = squash_z(BEND_START, spec.squash, frame.z_centre, SQUASH_FADE) if spec.squash != 1.0 else BEND_START
    z_tip = squash_z(frame.z_tip, spec.squash, frame.z_centre, SQUASH_FADE) if spec.squash != 1.0 else frame.z_tip
    return bend_tail(Q, spec.bend_deg, z_start, z_tip)


# ----------------------------------------------------------------------------------------
# meshing (pymeshlab)


def decimate_with_texture(obj_path: Path, texture: Path, faces: int, work: Path) -> Mesh:
    """Quadric edge collapse keeping per-corner UVs (pymeshlab needs the texture via an MTL)."""
    import pymeshlab

    src = work / "source.obj"
    shutil.copyfile(texture, work / texture.name)
    (work / "source.mtl").write_text(f"newmtl blub\nKd 1 1 1\nmap_Kd {texture.name}\n")
    src.write_text("mtllib source.mtl\nusemtl blub\n" + obj_path.read_text())
    ms = pymeshlab.MeshSet()
    ms.load_new_mesh(str(src))
    ms.meshing_decimation_quadric_edge_collapse_with_texture(
        targetfacenum=faces, qualitythr=0.5, extratcoordw=1.0, preserveboundary=True,
        optimalplacement=True, preservenormal=True, planarquadric=True)
    m = ms.current_mesh()
    V = m.vertex_matrix().astype(np.float64)
    F = m.face_matrix().astype(np.int64)
    W = m.wedge_tex_coord_matrix().astype(np.float64)  # (3m, 2), corner order of F
    UV, inv = np.unique(W, axis=0, return_inverse=True)
    FUV = inv.reshape(-1, 3).astype(np.int64)
    return Mesh(V, F, UV, FUV, Material(name="blub", diffuse=(1.0, 1.0, 1.0), texture=texture.resolve()))


def isotropic_remesh(V: np.ndarray, F: np.ndarray, target_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """Explicit isotropic remeshing to about ``target_faces`` triangles (edge length from area)."""
    import pymeshlab

    area = float(g.face_areas(V, F).sum())
    edge = float(np.sqrt(area / (target_faces * np.sqrt(3.0) / 4.0)))
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
    ms.meshing_isotropic_explicit_remeshing(
        iterations=12, targetlen=pymeshlab.PureValue(edge), featuredeg=30.0,
        checksurfdist=True, maxsurfdist=pymeshlab.PureValue(0.25 * edge))
    ms.meshing_remove_unreferenced_vertices()
    m = ms.current_mesh()
    return m.vertex_matrix().astype(np.float64), m.face_matrix().astype(np.int64)


# ----------------------------------------------------------------------------------------
# landmarks


def texture_luminance_at_vertices(mesh: Mesh) -> np.ndarray:
    """Mean texture luminance over each vertex's corners (nearest texel)."""
    from PIL import Image

    img = np.asarray(Image.open(mesh.material.texture).convert("L"), dtype=np.float64) / 255.0
    h, w = img.shape
    uv = mesh.UV[mesh.FUV.ravel()]
    col = np.clip(np.rint(uv[:, 0] * (w - 1)), 0, w - 1).astype(np.int64)
    row = np.clip(np.rint((1.0 - uv[:, 1]) * (h - 1)), 0, h - 1).astype(np.int64)
    lum = img[row, col]
    total = np.bincount(mesh.F.ravel(), weights=lum, minlength=mesh.n_vertices)
    count = np.bincount(mesh.F.ravel(), minlength=mesh.n_vertices)
    return total / np.maximum(count, 1)


def choose_landmarks(template: Mesh) -> dict[str, int]:
    """Template vertices at distinctive places, by fixed rules (deterministic: first argmax).

    Frame: x = the fish's left, y = up, z = forward (nose at +z, tail at -z).
    """
    V = template.V
    x, y, z = V[:, 0], V[:, 1], V[:, 2]
    lum = texture_luminance_at_vertices(template)

    def extreme(direction, mask):
        score = V @ np.asarray(direction, dtype=np.float64)
        score = np.where(mask, score, -np.inf)
        return int(np.argmax(score))

    head = z > 0.5
    tail = z < -1.2
    marks = {
        "nose": extreme((0, 0, 1), np.ones(len(V), bool)),
        "eye_left": int(np.argmin(np.where(head & (x > 0), lum, np.inf))),
        "eye_right": int(np.argmin(np.where(head & (x < 0), lum, np.inf))),
        "chin": extreme((0, -1, 0), head),
        "cheek_left": extreme((1, 0, 0), head),
        "cheek_right": extreme((-1, 0, 0), head),
        "dorsal_fin_tip": extreme((0, 1, 0), np.ones(len(V), bool)),
        "dorsal_fin_back": extreme((0, 1, -1), (y > 0.4) & (z > -1.0)),
        "belly": extreme((0, -1, 0), (np.abs(x) < 0.2) & (z > -0.3) & (z < 0.5)),
        "fin_left_tip": extreme((1, -1, 0), x > 0.3),
        "fin_right_tip": extreme((-1, -1, 0), x < -0.3),
        "tail_top_tip": extreme((0, 1, -1), tail),
        "tail_bottom_tip": extreme((0, -1, -1), tail),
        "tail_end": extreme((0, 0, -1), tail),
    }
    if len(set(marks.values())) != len(marks):
        raise RuntimeError(f"landmark rules picked the same vertex twice: {marks}")
    return marks


# ----------------------------------------------------------------------------------------
# the whole recipe


def volume(V, F) -> float:
    return float(g.signed_volume(V, F))


DEMO_FILE_PATTERNS = ("*.obj", "*.mtl", "*.png", "*.json", "*.npy", "*.toml", "*.txt", "*.md")


def build(source: Path, out: Path) -> dict:
    obj, tex, readme = source / "blub_triangulated.obj", source / "blub_texture.png", source / "README.txt"
    for f in (obj, tex, readme):
        if not f.exists():
            raise SystemExit(f"error: {f}: file not found (pass --source with the blub folder)")
    original = load_mesh(obj)
    require(original, closed=True, manifold=True, single_component=True)
    with tempfile.TemporaryDirectory() as tmp:
        template = decimate_with_texture(obj, tex, TEMPLATE_FACES, Path(tmp))
    require(template, closed=True, manifold=True, non_degenerate=True, single_component=True)
    frame = Frame(y_floor=float(template.V[:, 1].min()), z_centre=0.0, z_tip=float(original.V[:, 2].min()))
    diag = g.bounding_box_diagonal(template.V)
    vol_template = volume(template.V, template.F)
    marks = choose_landmarks(template)
    src_ids = np.array(list(marks.values()), dtype=np.int64)

    info = {
        "format": "estopmotion.demo-ground-truth/1",
        "source": "Keenan Crane's blub (public domain), blub_triangulated.obj",
        "frame": {"x": "fish's left", "y": "up", "z": "forward (nose +z, tail -z)"},
        "template": {"file": "template.obj", "vertices": template.n_vertices, "faces": template.n_faces,
                     "volume": vol_template, "bbox_diagonal": diag,
                     "hausdorff_to_source_over_diag": None},
        "landmark_names": list(marks),
        "landmark_template_vertices": src_ids.tolist(),
        "poses": [],
    }
    # template vs original surface (decimation error), both directions, at vertices
    d1 = SurfaceIndex(original.V, original.F).query(template.V).distances.max()
    d2 = SurfaceIndex(template.V, template.F).query(original.V).distances.max()
    info["template"]["hausdorff_to_source_over_diag"] = float(max(d1, d2) / diag)

    # the package's own data folder: no output marker; it may hold only the files written here
    with atomic_dir(out, mark=False, patterns=DEMO_FILE_PATTERNS) as stage:
        save_mesh(template, stage / "template.obj")
        shutil.copyfile(readme, stage / "BLUB_README.txt")
        for k, spec in enumerate(POSES):
            T = rigid_motion(spec)
            # the physical clay: the original surface, deformed; the scanner remeshes it
            scan_V, scan_F = isotropic_remesh(deform(original.V, spec, frame), original.F, spec.target_faces)
            scan_V = apply_rigid(T, scan_V)
            scan = Mesh(scan_V, scan_F, path=f"pose_{k}.obj")
            require(scan, closed=True, manifold=True, non_degenerate=True, single_component=True)
            gt = apply_rigid(T, deform(template.V, spec, frame))
            save_mesh(scan, stage / f"pose_{k}.obj")
            with atomic_path(stage / f"pose_{k}.gt.npy") as p:
                with open(p, "wb") as fh:
                    np.save(fh, gt)
            # landmarks: the scan vertex nearest to each landmark's ground truth
            gt_marks = gt[src_ids]
            d2 = ((scan_V[None, :, :] - gt_marks[:, None, :]) ** 2).sum(-1)
            tgt_ids = np.argmin(d2, axis=1)
            lm_path = stage / f"template_to_pose_{k}.landmarks.json"
            save_landmarks(lm_path, src_ids, target_vertex=tgt_ids)
            load_landmarks(lm_path, template.n_vertices, scan_V)  # validates
            gt_on_scan = SurfaceIndex(scan_V, scan_F).query(gt).distances
            scan_on_gt = SurfaceIndex(gt, template.F).query(scan_V).distances
            info["poses"].append({
                "name": spec.name, "scan": f"pose_{k}.obj", "ground_truth": f"pose_{k}.gt.npy",
                "landmarks": lm_path.name, "vertices": scan.n_vertices, "faces": scan.n_faces,
                "bend_deg": spec.bend_deg, "squash": spec.squash,
                "rigid": {"yaw_deg": spec.yaw_deg, "tilt_deg": spec.tilt_deg,
                          "translation": list(spec.translation), "matrix": T.tolist()},
                "volume_scan": volume(scan_V, scan_F),
                "volume_change_scan": volume(scan_V, scan_F) / vol_template - 1.0,
                "volume_change_ground_truth": volume(gt, template.F) / vol_template - 1.0,
                "gt_to_scan_max_over_diag": float(gt_on_scan.max() / diag),
                "gt_to_scan_mean_over_diag": float(gt_on_scan.mean() / diag),
                "scan_to_gt_max_over_diag": float(scan_on_gt.max() / diag),
                "landmark_snap_max_over_diag": float(np.sqrt(d2[np.arange(len(src_ids)), tgt_ids]).max() / diag),
            })
        write_json_atomic(stage / "ground_truth.json", info)
        write_text_atomic(stage / "character.toml", CHARACTER_TOML)
        readme_text = README_MD.replace("{MEASURED}", measured_table(info)).replace("{DIAG}", f"{diag:.4f}")
        write_text_atomic(stage / "README.md", readme_text.replace("{BLUB_README}", readme.read_text().strip()))
        for f in stage.iterdir():  # temp files are private (0600); package data is readable
            f.chmod(0o644)
        stage.chmod(0o755)
    return info


def measured_table(info: dict) -> str:
    """Markdown table of what :func:`build` measured (sizes, volumes, ground-truth accuracy)."""
    t = info["template"]
    rows = [
        "| mesh | vertices | faces | volume change | ground truth -> scan, max / mean (% diag) | landmark snap, max (% diag) |",
        "|---|---|---|---|---|---|",
        f"| template | {t['vertices']} | {t['faces']} | (volume {t['volume']:.4f}) | "
        f"Hausdorff to blub {100 * t['hausdorff_to_source_over_diag']:.2f} | - |",
    ]
    for k, p in enumerate(info["poses"]):
        rows.append(
            f"| pose_{k} `{p['name']}` | {p['vertices']} | {p['faces']} | scan {100 * p['volume_change_scan']:+.2f} %, "
            f"deformation {100 * p['volume_change_ground_truth']:+.3f} % | {100 * p['gt_to_scan_max_over_diag']:.2f} / "
            f"{100 * p['gt_to_scan_mean_over_diag']:.3f} | {100 * p['landmark_snap_max_over_diag']:.2f} |")
    return "\n".join(rows)


CHARACTER_TOML = """\
# E-StopMotion character project: the bundled demo fish (see README.md in this folder).
# Paths are relative to this file.
[character]
name = "blub"
template = "template.obj"

# Key poses in animation order.
[[poses]]
# 0: tail swung 40 degrees to the fish's left
name = "tail_left"
scan = "pose_0.obj"
landmarks = "template_to_pose_0.landmarks.json"

[[poses]]
# 1: straight (the rest shape, scanned again)
name = "straight"
scan = "pose_1.obj"
landmarks = "template_to_pose_1.landmarks.json"

[[poses]]
# 2: tail swung 40 degrees to the right, body squashed to 0.85 of its height
name = "tail_right_squash"
scan = "pose_2.obj"
landmarks = "template_to_pose_2.landmarks.json"

[register]
# options of the registration stage (defaults if omitted)
init = "deform"     # deform the template like clay toward the landmarks first (thesis Alg. 3)

[interpolate]
method = "arap"
frames = 6          # in-betweens between consecutive key poses

[export]
fps = 12
hold = 2            # "on twos"
formats = ["glb", "obj", "usd"]
"""

README_MD = """\
# The demo character: blub in three key poses

Generated by `examples/make_demo_character.py` (deterministic; re-run it to regenerate this
folder). Do not edit by hand.

Blub is a fish by Keenan Crane, released into the public domain (his README is reproduced
below and kept as `BLUB_README.txt`). The texture `blub_texture.png` is his, unchanged.

## Files

| file | what |
|---|---|
| `character.toml` | the character project: template, key poses in order, landmarks, options |
| `template.obj`, `template.mtl`, `blub_texture.png` | the template: blub decimated to 4 000 triangles with quadric edge collapse preserving texture coordinates (per-corner UVs, textured) |
| `pose_0.obj`, `pose_1.obj`, `pose_2.obj` | the key-pose "scans": closed 2-manifold, untextured, each isotropically remeshed on its own (own vertex count and triangles) and placed with its own turntable motion |
| `template_to_pose_k.landmarks.json` | 14 landmark pairs template -> scan k (`estopmotion.landmarks/1`, 0-based vertex indices) |
| `pose_k.gt.npy` | ground truth: `(n_template, 3) float64`, where each template vertex belongs on scan k, in scan k's coordinates (template vertex order) |
| `ground_truth.json` | how each pose was made (bend angle, squash, rigid motion as a 4x4 matrix), landmark names, volumes and the measured accuracy of the ground truth |

## Poses

Frame of the fish: x = its left, y = up, z = forward (nose at +z, tail at -z).

0. `tail_left`: the tail bent 40 degrees to the fish's left about the vertical axis, starting
   just inside the back of the body and growing smoothly (C2) to the tail tip; the bend keeps
   arc length and the distance from the body axis (a bent clay rod).
1. `straight`: the rest shape.
2. `tail_right_squash`: the body pressed down onto the table to 0.85 of its height and widened
   by 1/sqrt(0.85) in both other directions (exactly volume-preserving map, fading out along
   the tail), then the tail bent 40 degrees to the right.

Each deformation is applied to the original 14 208-triangle blub (the "physical clay") and the
result is remeshed isotropically (pymeshlab `meshing_isotropic_explicit_remeshing`, target
about 3 600 / 4 800 / 4 200 triangles) and rotated/translated like a scan on a turntable
(yaw +15 / -12 / +20 degrees, tilt 2 / 0 / -3 degrees, translations of 0.1-0.3 units). The
ground truth applies the same maps to the template vertices; it lies on the scan up to the
decimation and remeshing error (see `ground_truth.json`, `gt_to_scan_max_over_diag`).

Landmarks are picked by fixed rules on the template (nose, both eyes from the dark texture
pixels, chin, cheeks, dorsal fin tip and back, belly, both pectoral fin tips, tail tips and
end); each target vertex is the scan vertex nearest to the landmark's ground-truth position.

## Measured (by the generator)

Volume changes are relative to the template; "deformation" is the template moved by the
pose's exact map, "scan" includes the remeshing (which shrinks slightly). The bounding-box
diagonal of the template is {DIAG}.

{MEASURED}

## `character.toml` schema

The full schema (more optional sections: `[clean]`, `[deform]`, stage options) is read by
`estopmotion.project.load_project`; the demo uses this part of it:

```toml
[character]
name = "blub"                 # used for output names
template = "template.obj"     # path relative to the toml file
[[poses]]                     # key poses in animation order, one table each
name = "tail_left"            # optional display/output name (default: the scan's stem)
scan = "pose_0.obj"           # the key-pose scan (any readable mesh format)
landmarks = "template_to_pose_0.landmarks.json"   # optional: template -> scan pairs
[register]                    # options of the registration stage (defaults if omitted)
init = "deform"               # virtual clay toward the landmarks before NRICP (thesis Alg. 3)
[interpolate]
method = "arap"               # or "linear"
frames = 6                    # in-betweens between consecutive key poses
[export]
fps = 12
hold = 2                      # each frame shown twice ("on twos")
formats = ["glb", "obj", "usd"]
```

## Licence of blub (Keenan Crane's README.txt)

```
{BLUB_README}
```
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", type=Path, default=DEFAULT_SOURCE, help="folder with blub_triangulated.obj")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder (replaced atomically)")
    args = ap.parse_args(argv)
    info = build(args.source, args.out)
    t = info["template"]
    print(f"template: {t['vertices']} V, {t['faces']} F, volume {t['volume']:.5f}, "
          f"Hausdorff to source {100 * t['hausdorff_to_source_over_diag']:.3f} % diag")
    for k, p in enumerate(info["poses"]):
        print(f"pose {k} {p['name']:18s}: {p['vertices']:5d} V {p['faces']:5d} F  "
              f"volume change scan {100 * p['volume_change_scan']:+.2f} %  gt {100 * p['volume_change_ground_truth']:+.2f} %  "
              f"gt->scan max {100 * p['gt_to_scan_max_over_diag']:.3f} % mean {100 * p['gt_to_scan_mean_over_diag']:.3f} %  "
              f"landmark snap max {100 * p['landmark_snap_max_over_diag']:.3f} % diag")
    total = sum(f.stat().st_size for f in args.out.iterdir() if f.is_file())
    print(f"wrote {args.out} ({total / 1e6:.2f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

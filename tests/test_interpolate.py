"""ARAP and linear in-betweens (thesis 3.2.7, eqs. 3.1-3.5; Alexa et al. 2000).

Geometric facts checked: a rigid rotation (up to 170 degrees) is interpolated by rigid copies at
the intermediate angles; keys are reproduced exactly; a limb twisted past 180 degrees keeps
turning the same way; the rigged-limb experiment of Tables 3.1/3.2 on a real mesh (ARAP keeps
area and volume, linear shrinks the limb); the result does not depend on vertex order (no
pinned vertex); bad input gives one clear error line and no output.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import icosphere, open_cylinder
from estopmotion.errors import MeshError, OptionError
from estopmotion.geometry import bounding_box_diagonal, signed_volume
from estopmotion.interpolate import (
    ArapInterpolator,
    consistent_rotation_vectors,
    ease,
    face_adjacency_graph,
    interpolate_pair,
    interpolate_sequence,
    polar_decomposition,
    rig_rotate,
    smooth_weights,
)
from estopmotion.metrics import distortion_stats


def _ellipsoid():
    V, F = icosphere(3)
    return V * [1.0, 0.6, 0.35] + [2.0, -1.0, 0.5], F


# ----------------------------------------------------------------------------------------
# kernels


def test_polar_decomposition_matches_svd_and_keeps_proper_rotations():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(200, 3, 3))
    M[:100] += 3 * np.eye(3)            # mostly well-conditioned, some reflections among the rest
    R, S = polar_decomposition(M)
    assert np.allclose(R @ S, M, atol=1e-10)
    assert np.allclose(np.transpose(R, (0, 2, 1)) @ R, np.eye(3), atol=1e-10)
    assert np.allclose(np.linalg.det(R), 1.0)
    assert np.allclose(S, np.transpose(S, (0, 2, 1)))
    pos = np.linalg.det(M) > 0
    assert pos.sum() > 100 and (~pos).sum() > 10
    # where M preserves orientation, S is the SPD factor: R equals U V^T of the SVD
    U, _, Vt = np.linalg.svd(M[pos])
    assert np.allclose(R[pos], U @ Vt, atol=1e-9)


def test_rotation_branches_follow_neighbours_past_pi():
    """Faces along a strip whose rotation angle grows to 300 degrees get a continuous angle."""
    V, F = open_cylinder(sections=12, rings=30)
    z = V[F].mean(axis=1)[:, 2]
    true = np.deg2rad(300.0) * z / z.max()               # smooth field of angles about z
    axis = np.array([0.0, 0.0, 1.0])
    principal = Rotation.from_rotvec(true[:, None] * axis).as_rotvec()   # wrapped to [0, pi]
    assert np.abs(np.linalg.norm(principal, axis=1) - true).max() > 1.0  # wrapping happened
    r = consistent_rotation_vectors(principal, face_adjacency_graph(F))
    assert np.allclose(r, true[:, None] * axis, atol=1e-9)


# ----------------------------------------------------------------------------------------
# rigid motion, keys, translation


@pytest.mark.parametrize("deg", [40.0, 120.0, 170.0])
def test_rigid_rotation_gives_rigid_copies_at_intermediate_angles(deg):
    V0, F = _ellipsoid()
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    R = Rotation.from_rotvec(np.deg2rad(deg) * axis).as_matrix()
    V1 = (V0 - [1.0, 2.0, 0.0]) @ R.T + [4.0, 0.5, -1.0]
    interp = ArapInterpolator(V0, F)
    path = interp.path(V1)
    diag = bounding_box_diagonal(V0)
    c0, c1 = interp.centroid0[0], path.centroid1[0]
    for t in (0.2, 0.5, 0.8):
        Rt = Rotation.from_rotvec(t * np.deg2rad(deg) * axis).as_matrix()
        expected = (V0 - c0) @ Rt.T + (1 - t) * c0 + t * c1
        assert np.abs(path.at(t) - expected).max() < 1e-6 * diag
    # the solver itself reproduces both keys (the public path snaps to them bit for bit)
    assert np.abs(path.at(0.0, snap_keys=False) - V0).max() < 1e-9 * diag
    assert np.abs(path.at(1.0, snap_keys=False) - V1).max() < 1e-9 * diag
    assert np.array_equal(path.at(0.0), V0) and np.array_equal(path.at(1.0), V1)


def test_linear_shrinks_a_rotation_that_arap_keeps():
    V0, F = _ellipsoid()
    V1 = V0 @ Rotation.from_euler("z", 150, degrees=True).as_matrix().T
    vol = signed_volume(V0, F)
    arap = interpolate_pair(V0, V1, F, [0.5], "arap")[0]
    lin = interpolate_pair(V0, V1, F, [0.5], "linear")[0]
    assert abs(signed_volume(arap, F) / vol - 1) < 1e-9
    # linear: the chord midpoint of a 150 degree turn is at cos(75 deg) of the radius in-plane
    assert signed_volume(lin, F) / vol < 0.5


def test_result_does_not_depend_on_vertex_order():
    """No vertex is pinned: permuting the vertices permutes the frames, nothing else."""
    V0, F = icosphere(2)
    w = smooth_weights(V0[:, 2], -0.3, 0.6)
    V1 = rig_rotate(V0, [0, 0, 0], [1, 0, 0], w, 130.0)
    perm = np.random.default_rng(3).permutation(len(V0))
    inv = np.argsort(perm)
    A = interpolate_pair(V0, V1, F, [0.3, 0.7], "arap")
    B = interpolate_pair(V0[perm], V1[perm], inv[F], [0.3, 0.7], "arap")
    assert np.abs(B[:, inv] - A).max() < 1e-10


def test_limb_twisted_past_180_degrees_does_not_flip():
    """A tube twisted by 270 degrees along its length: half-way its top has turned 135, not -45."""
    V0, F = open_cylinder(sections=32, rings=25, radius=0.3, height=4.0)
    w = smooth_weights(V0[:, 2], 0.0, 4.0)
    V1 = rig_rotate(V0, [0, 0, 0], [0, 0, 1], w, 270.0)
    mid = interpolate_pair(V0, V1, F, [0.5], "arap")[0]
    top = np.flatnonzero(np.isclose(V0[:, 2], 4.0))
    turn = np.rad2deg(np.arctan2(mid[top, 1], mid[top, 0]) - np.arctan2(V0[top, 1], V0[top, 0]))
    turn = (turn + 180.0) % 360.0 - 180.0
    assert np.abs(turn - 135.0).max() < 5.0
    # the tube keeps its radius within 10 % (linear cuts through it: |cos 135| = 0.71 at the
    # top).  The residual ~7 % at the free end is inherent to per-element log-rotation
    # blending when the elements are also sheared (the shear's own rotation tilts the axes).
    r = np.linalg.norm(mid[:, :2], axis=1)
    assert np.abs(r / 0.3 - 1).max() < 0.10
    lin = interpolate_pair(V0, V1, F, [0.5], "linear")[0]
    assert np.linalg.norm(lin[top, :2], axis=1).max() < 0.75 * 0.3


# ----------------------------------------------------------------------------------------
# sequences


def test_sequence_layout_keys_verbatim_and_easing():
    V0, F = _ellipsoid()
    keys = [V0, V0 @ Rotation.from_euler("x", 60, degrees=True).as_matrix().T, V0 * 1.1]
    res = interpolate_sequence(keys, F, 4, method="arap")
    assert res.frames.shape == (3 + 2 * 4, len(V0), 3)
    assert res.key_index.tolist() == [0, 5, 10]
    for k, i in enumerate(res.key_index):
        assert np.array_equal(res.frames[i], keys[k])
        assert res.times[i] == k
    assert np.all(np.diff(res.times) > 0)
    assert len(res.stats) == len(res.frames) and res.stats[0]["area_mean"] == 0.0
    # first pair is a rigid rotation: volume is kept; the last key is 1.1x: volume 1.331x
    assert all(abs(s["volume"] / res.stats[0]["volume"] - 1) < 1e-9 for s in res.stats[:6])
    assert abs(res.stats[-1]["volume"] / res.stats[0]["volume"] - 1.331) < 1e-9
    # ease: the first in-between uses smoothstep(1/5) of the way (linear makes it checkable)
    lin = interpolate_sequence(keys, F, 4, method="linear", easing="ease")
    s = ease(np.array([0.2]))[0]
    assert np.allclose(lin.frames[1], (1 - s) * keys[0] + s * keys[1])
    assert np.allclose(lin.times, res.times)


def test_sequence_rejects_bad_input():
    V0, F = _ellipsoid()
    with pytest.raises(OptionError, match="at least two key poses"):
        interpolate_sequence([V0], F, 3)
    with pytest.raises(MeshError, match="share connectivity"):
        interpolate_sequence([V0, V0[:-1]], F, 3)
    with pytest.raises(OptionError, match="unknown interpolation method"):
        interpolate_sequence([V0, V0], F, 3, method="cubic")
    with pytest.raises(OptionError, match="non-negative integer"):
        interpolate_sequence([V0, V0], F, -1)
    bad = V0.copy()
    bad[5, 1] = np.nan
    with pytest.raises(MeshError, match="NaN"):
        interpolate_sequence([V0, bad], F, 2)


# ----------------------------------------------------------------------------------------
# the rigged-limb experiment (thesis Tables 3.1/3.2, "Party Onion Rigged")


@pytest.fixture(scope="module")
def human(shared_data):
    """SMPL-derived human (T-pose), decimated to 3600 faces like the thesis' Party Onion."""
    import igl

    from estopmotion.mesh import load_mesh, require

    m = load_mesh(shared_data / "odedstein-meshes" / "human" / "human_man.obj")
    V, F = igl.decimate(m.V, m.F, 3600)[:2]
    V, F = np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64)
    from estopmotion.mesh import Mesh

    require(Mesh(V, F), closed=True)
    return V, F


def _left_arm(V):
    return (V[:, 0] > 0.25) & (V[:, 1] > 1.2)


def _run(V0, V1, F, frames=10):
    out = {}
    for method in ("arap", "linear"):
        res = interpolate_sequence([V0, V1], F, frames, method=method)
        out[method] = res
    return out


def test_rigged_forearm_twist_arap_keeps_area_and_volume(human):
    """Forearm rotated 120 degrees about its own axis with smooth weights (the rig of 3.3.2)."""
    V0, F = human
    arm = _left_arm(V0)
    w = np.where(arm, smooth_weights(V0[:, 0], 0.3, 0.7), 0.0)
    V1 = rig_rotate(V0, [0.5, 1.442, -0.037], [1, 0, 0], w, 120.0)
    res = _run(V0, V1, F)
    vol0 = signed_volume(V0, F)
    arap, lin = res["arap"].stats, res["linear"].stats
    for s in arap:
        assert abs(s["area_mean"]) < 1e-3 and s["area_abs_mean"] < 1e-3
        assert abs(s["volume"] / vol0 - 1) < 0.005
    worst_arap = max(abs(s["area_mean"]) for s in arap)
    worst_lin = max(abs(s["area_mean"]) for s in lin)
    assert worst_lin >= 10 * worst_arap
    # linear shrinks the limb: area and enclosed volume go down half-way
    mid = len(lin) // 2
    assert lin[mid]["area_mean"] < -5e-3 and lin[mid]["volume"] < vol0


def test_rigged_elbow_bend_arap_adds_no_distortion(human):
    """Forearm bent 120 degrees at the elbow: the rig itself stretches the joint (the key's own
    distortion); ARAP in-betweens stay within it and keep the volume, linear is far worse."""
    V0, F = human
    arm = _left_arm(V0)
    w = np.where(arm, smooth_weights(V0[:, 0], 0.35, 0.55), 0.0)
    V1 = rig_rotate(V0, [0.45, 1.45, 0.0], [0, 0, 1], w, 120.0)
    res = _run(V0, V1, F)
    vol0 = signed_volume(V0, F)
    key = distortion_stats(V0, V1, F)["area_abs_mean"]
    for s_arap, s_lin in zip(res["arap"].stats[1:-1], res["linear"].stats[1:-1]):
        assert s_arap["area_abs_mean"] <= 1.05 * key
        assert abs(s_arap["volume"] / vol0 - 1) < 0.005
    mid = len(res["arap"].stats) // 2
    assert res["linear"].stats[mid]["area_abs_mean"] >= 3 * res["arap"].stats[mid]["area_abs_mean"]


# ----------------------------------------------------------------------------------------
# CLI


def _textured_keys(tmp_path, n_keys=3):
    from PIL import Image

    from estopmotion.mesh import Material, Mesh, save_mesh

    V, F = _ellipsoid()
    UV = np.c_[0.5 + 0.5 * np.arctan2(V[:, 1], V[:, 0]) / np.pi, V[:, 2] - V[:, 2].min()]
    tex = tmp_path / "skin.png"
    Image.new("RGB", (8, 8), (200, 90, 40)).save(tex)
    base = Mesh(V, F, UV, F.copy(), Material(name="clay", texture=tex))
    paths = []
    for k in range(n_keys):
        Vk = V @ Rotation.from_euler("y", 70 * k, degrees=True).as_matrix().T
        p = tmp_path / f"key{k}.obj"
        save_mesh(base.with_vertices(Vk), p)
        paths.append(p)
    return paths, V, F


def test_cli_writes_textured_frames_and_metrics(tmp_path, capsys):
    from estopmotion.cli import main
    from estopmotion.mesh import load_mesh

    paths, V, F = _textured_keys(tmp_path)
    out = tmp_path / "anim"
    code = main(["interpolate", *map(str, paths), "--frames", "3", "--method", "arap", "--easing", "ease",
                 "--out", str(out), "--quiet"])
    assert code == 0
    objs = sorted(out.glob("frame_*.obj"))
    assert [p.name for p in objs] == [f"frame_{i:04d}.obj" for i in range(9)]
    assert (out / "frames.mtl").exists() and (out / "skin.png").exists()
    frames = np.load(out / "frames.npy")
    assert frames.shape == (9, len(V), 3)
    k1 = load_mesh(paths[1])
    f4 = load_mesh(objs[4])
    assert f4.has_uv and f4.material is not None and f4.material.texture is not None
    assert np.array_equal(f4.F, F) and np.allclose(f4.V, k1.V, atol=1e-8)
    meta = json.loads((out / "metrics.json").read_text())
    assert meta["key_frames"] == [0, 4, 8] and len(meta["frames"]) == 9
    vol0 = meta["frames"][0]["volume"]
    for rec in meta["frames"]:  # rigid rotations between keys: nothing is distorted
        assert abs(rec["area_mean"]) < 1e-6 and rec["area_std"] < 1e-6
        assert abs(rec["volume"] / vol0 - 1) < 1e-6
        assert {"volume_mean", "volume_std"} <= rec.keys()


def _one_error_line(capsys):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


def test_cli_rejects_mismatched_connectivity_naming_the_file(tmp_path, capsys):
    from estopmotion.cli import main
    from estopmotion.mesh import Mesh, save_mesh

    paths, V, F = _textured_keys(tmp_path, 2)
    other = tmp_path / "other.obj"
    V2, F2 = icosphere(2)
    save_mesh(Mesh(V2, F2), other)
    flipped = tmp_path / "flipped.obj"
    save_mesh(Mesh(V, F[:, [0, 2, 1]]), flipped)
    out = tmp_path / "anim"
    for bad in (other, flipped):
        assert main(["interpolate", str(paths[0]), str(bad), "--out", str(out)]) == 2
        line = _one_error_line(capsys)
        assert str(bad) in line and "connectivity differs" in line
        assert not out.exists()


def test_cli_rejects_single_key_and_bad_options(tmp_path, capsys):
    from estopmotion.cli import main

    paths, _, _ = _textured_keys(tmp_path, 2)
    out = tmp_path / "anim"
    assert main(["interpolate", str(paths[0]), "--out", str(out)]) == 2
    assert "at least two key poses" in _one_error_line(capsys)
    assert main(["interpolate", *map(str, paths), "--frames", "-2", "--out", str(out)]) == 2
    assert "--frames" in _one_error_line(capsys)
    assert main(["interpolate", *map(str, paths), "--method", "spline", "--out", str(out)]) == 2
    _one_error_line(capsys)
    missing = tmp_path / "nope.obj"
    assert main(["interpolate", str(paths[0]), str(missing), "--out", str(out)]) == 2
    assert str(missing) in _one_error_line(capsys)
    assert not out.exists()


def test_separate_components_each_follow_their_own_rigid_motion():
    """Two disjoint parts (a character and a prop): each is a rigid copy at the in-between."""
    Va, Fa = _ellipsoid()
    Vb, Fb = icosphere(2)
    Vb = Vb * 0.5 + [-3.0, 0.0, 0.0]
    V0 = np.vstack([Va, Vb])
    F = np.vstack([Fa, Fb + len(Va)])
    Ra = Rotation.from_euler("z", 100, degrees=True)
    Rb = Rotation.from_euler("x", -60, degrees=True)
    V1 = np.vstack([Ra.apply(Va) + [0, 1, 0], Rb.apply(Vb) + [0, 0, 2]])
    mid = interpolate_pair(V0, V1, F, [0.5], "arap")[0]
    diag = bounding_box_diagonal(V0)
    for part, R in ((slice(0, len(Va)), Ra), (slice(len(Va), None), Rb)):
        X, P0 = mid[part], V0[part]
        half = Rotation.from_rotvec(0.5 * R.as_rotvec())
        # rigid: the mid shape equals the half rotation of the part about its centroid
        E = half.apply(P0 - P0.mean(0)) - (X - X.mean(0))
        assert np.abs(E).max() < 1e-6 * diag


def test_degenerate_face_does_not_break_the_solve():
    V0, F = _ellipsoid()
    V0 = V0.copy()
    V0[F[0, 1]] = V0[F[0, 0]]          # collapse one edge: faces around it become degenerate
    V1 = V0 @ Rotation.from_euler("y", 45, degrees=True).as_matrix().T
    mid = interpolate_pair(V0, V1, F, [0.5], "arap")[0]
    assert np.isfinite(mid).all()
    assert abs(signed_volume(mid, F) / signed_volume(V0, F) - 1) < 1e-6


def test_keep_volume_puts_every_in_between_on_the_line_between_its_keys():
    """A closed bar twisted 150 degrees with smooth weights: ARAP alone drifts ~0.8 % in volume
    half-way; with keep_volume every in-between encloses the linear blend of its keys' volumes
    (to 1e-9), the keys are untouched, and the correction is a small uniform normal offset."""
    import trimesh

    from estopmotion.interpolate import match_volume

    m = trimesh.creation.box(extents=[4, 1, 1])
    for _ in range(4):
        m = m.subdivide()
    V0, F = np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)
    V1 = rig_rotate(V0, [0, 0, 0], [1, 0, 0], smooth_weights(V0[:, 0], -1.0, 1.0), 150.0)
    v0, v1 = signed_volume(V0, F), signed_volume(V1, F)
    free = interpolate_sequence([V0, V1], F, 9, method="arap")
    kept = interpolate_sequence([V0, V1], F, 9, method="arap", keep_volume=True)
    line = [(1 - t) * v0 + t * v1 for t in kept.times]
    drift = max(abs(signed_volume(X, F) / v - 1) for X, v in zip(free.frames, line))
    assert drift > 3e-3  # the problem is real
    assert max(abs(signed_volume(X, F) / v - 1) for X, v in zip(kept.frames, line)) < 1e-9
    assert np.array_equal(kept.frames[0], V0) and np.array_equal(kept.frames[-1], V1)
    # the change is an offset of at most ~drift x size / 3 per vertex, far below an edge
    assert np.abs(kept.frames - free.frames).max() < 0.01
    # closed form: a unit sphere brought to twice its volume by an offset of 2^(1/3) - 1
    S, FS = icosphere(4)
    Y = match_volume(S, FS, 2 * signed_volume(S, FS))
    r = np.linalg.norm(Y, axis=1)
    assert np.allclose(r, r.mean(), rtol=1e-3) and abs(r.mean() - 2 ** (1 / 3)) < 2e-3

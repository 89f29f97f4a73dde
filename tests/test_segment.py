"""Segmentation (issue 12): closed forms on surfaces of revolution and synthetic motions.

A dumbbell (two unit spheres joined by a thin neck) has strongly negative Gaussian curvature
only at its neck, so the curvature split is the plane z = 0; a plane through three vertices
splits exactly by the sign of the distance; a part of the dumbbell turned rigidly (with a
smooth transition) is recovered by motion from the known displacement.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from estopmotion.errors import EStopMotionError, OptionError
from estopmotion.segment import (Parts, PartsError, load_parts, make_parts, save_parts, scale_free_curvature,
                                 segment_curvature, segment_motion, segment_plane)


def revolution(profile, nz=60, nt=48, zmax=2.1):
    """Closed surface of revolution about z with poles at +-zmax, outward faces."""
    s = np.linspace(0, np.pi, nz + 1)[1:-1]
    z = -zmax * np.cos(s)
    r = profile(z)
    t = np.linspace(0, 2 * np.pi, nt, endpoint=False)
    ring = np.stack([np.outer(r, np.cos(t)).ravel(), np.outer(r, np.sin(t)).ravel(), np.repeat(z, nt)], 1)
    V = np.vstack([[0, 0, -zmax], ring, [0, 0, zmax]])
    m = len(z)

    def vid(i, j):
        return 1 + i * nt + (j % nt)

    F = [[0, vid(0, j + 1), vid(0, j)] for j in range(nt)]
    F += [[len(V) - 1, vid(m - 1, j), vid(m - 1, j + 1)] for j in range(nt)]
    for i in range(m - 1):
        for j in range(nt):
            a, b, c, d = vid(i, j), vid(i, j + 1), vid(i + 1, j), vid(i + 1, j + 1)
            F += [[a, b, d], [a, d, c]]
    return V, np.array(F)


def dumbbell(nz=60, nt=48):
    """Unit spheres centred at z = +-1.1 joined by a neck of radius 0.3 at z = 0."""
    def prof(z):
        rs = np.sqrt(np.clip(1 - (np.abs(z) - 1.1) ** 2, 0, None))
        return (rs ** 4 + (0.3 * np.exp(-(z / 0.5) ** 2)) ** 4) ** 0.25
    return revolution(prof, nz, nt)


def turn_part(V, angle_deg, axis=(1.0, 0, 0), pivot=(0, 0, 0.4), z0=0.2, z1=0.6):
    """Turn the vertices above z1 by ``angle_deg`` about ``axis`` through ``pivot``, blending
    the angle smoothly (smoothstep) from z0 to z1; returns the positions and the blend weight."""
    t = np.clip((V[:, 2] - z0) / (z1 - z0), 0, 1)
    w = t * t * (3 - 2 * t)
    R = Rotation.from_rotvec(np.outer(w * np.radians(angle_deg), axis)).as_matrix()
    p = np.asarray(pivot, float)
    return np.einsum("nij,nj->ni", R, V - p) + p, w


def test_a_sphere_has_scale_free_curvature_one():
    import trimesh

    m = trimesh.creation.icosphere(4, radius=3.7)
    K = scale_free_curvature(m.vertices, m.faces, smooth=0)
    from estopmotion.geometry import face_areas

    A = np.bincount(m.faces.ravel(), weights=np.repeat(face_areas(m.vertices, m.faces) / 3, 3))
    assert (K * A).sum() / A.sum() == pytest.approx(1.0, rel=1e-9)  # Gauss-Bonnet: 4 pi over the area
    assert np.median(K) == pytest.approx(1.0, abs=0.01)  # the 12 valence-5 vertices carry a bit more


def test_the_dumbbell_splits_at_its_neck():
    V, F = dumbbell()
    p = segment_curvature(V, F)
    assert p.count == 2
    top, bottom = V[:, 2] > 0.3, V[:, 2] < -0.3  # the neck band (|z| < 0.3) may go either way
    assert len(np.unique(p.labels[top])) == 1 and len(np.unique(p.labels[bottom])) == 1
    assert p.labels[top][0] != p.labels[bottom][0]


def test_one_sphere_is_one_part():
    import trimesh

    m = trimesh.creation.icosphere(3)
    assert segment_curvature(m.vertices, m.faces).count == 1


def test_plane_split_is_exact_and_bad_planes_are_refused():
    from conftest import cube, grid

    V, F = dumbbell(30, 24)
    ids = [int(np.argmin(np.abs(V[:, 2] - 1.0) + np.abs(V[:, 1]))), 0, len(V) - 1]  # a plane containing the z axis
    p = segment_plane(V, ids)
    a, b, c = V[ids]
    n = np.cross(b - a, c - a)
    assert np.array_equal(p.labels == 1, (V - a) @ n > 0) and p.names == ("below", "above")
    assert 0.4 < p.labels.mean() < 0.6  # the axis plane halves the dumbbell
    Vg, _ = grid(5)
    with pytest.raises(OptionError, match="collinear"):
        segment_plane(Vg, [0, 1, 3])  # three vertices of one grid row
    with pytest.raises(OptionError, match="three different"):
        segment_plane(V, [1, 1, 2])
    with pytest.raises(OptionError, match="out of range"):
        segment_plane(V, [1, 2, len(V)])
    Vc, Fc = cube()
    bottom = np.flatnonzero(Vc[:, 2] == 0)[:3]
    with pytest.raises(OptionError, match="every vertex on one side"):
        segment_plane(Vc, bottom)


@pytest.mark.parametrize("angle", [60, 90, 150])
def test_motion_recovers_a_turned_part(angle):
    V, F = dumbbell()
    V2, w = turn_part(V, angle)
    p = segment_motion(V, 2.5 * V2 + np.array([1.0, -2, 3]), F)  # other units and offset: a similarity
    assert p.count == 2
    assert len(np.unique(p.labels[w == 1])) == 1 and len(np.unique(p.labels[w == 0])) == 1
    assert p.labels[w == 1][0] != p.labels[w == 0][0]


def test_no_motion_is_one_part():
    V, F = dumbbell(30, 24)
    R = Rotation.from_euler("xyz", [20, 140, -30], degrees=True).as_matrix()
    assert segment_motion(V, V @ R.T * 3.0, F).count == 1


def test_parts_file_round_trip_and_its_errors(tmp_path):
    V, F = dumbbell(20, 12)
    parts = make_parts((V[:, 2] > 0).astype(int), ["bottom", "top"])
    path = save_parts(tmp_path / "p.json", parts, F)
    back = load_parts(path, len(V), F)
    assert np.array_equal(back.labels, parts.labels) and back.names == parts.names
    with pytest.raises(PartsError, match="another mesh"):
        load_parts(path, len(V) + 1, F)
    with pytest.raises(PartsError, match="same vertex count"):
        load_parts(path, len(V), F[:, [0, 2, 1]])
    data = json.loads(path.read_text())
    data["labels"][3] = 7
    (tmp_path / "bad.json").write_text(json.dumps(data))
    with pytest.raises(PartsError, match=r"unknown part ids .* vertices \[3\]"):
        load_parts(tmp_path / "bad.json", len(V), F)
    data["labels"] = [0] * len(V)
    (tmp_path / "empty.json").write_text(json.dumps(data))
    with pytest.raises(PartsError, match="part 'top' has no vertex"):
        load_parts(tmp_path / "empty.json", len(V), F)
    with pytest.raises(PartsError, match="not found"):
        load_parts(tmp_path / "nope.json", len(V), F)
    assert isinstance(PartsError("x"), EStopMotionError)


def test_face_labels_take_the_majority():
    p = Parts(np.array([0, 0, 1, 1]), ("a", "b"))
    assert p.face_labels(np.array([[0, 1, 2], [1, 2, 3], [0, 2, 3]])).tolist() == [0, 1, 1]


def test_cli_segment_writes_parts_and_a_picture_and_refuses_bad_input(tmp_path, capsys):
    from PIL import Image

    from conftest import grid
    from estopmotion.cli import main
    from estopmotion.io import save_mesh
    from estopmotion.mesh import Mesh

    V, F = dumbbell(30, 24)
    save_mesh(Mesh(V, F), tmp_path / "d.obj")
    out, pic = tmp_path / "p.json", tmp_path / "p.png"
    assert main(["segment", str(tmp_path / "d.obj"), "--out", str(out), "--picture", str(pic), "-q"]) == 0
    assert load_parts(out, len(V), F).count == 2 and Image.open(pic).size[0] > 400
    Vg, Fg = grid(5)
    save_mesh(Mesh(Vg, Fg), tmp_path / "g.obj")
    bad = tmp_path / "bad.json"
    assert main(["segment", str(tmp_path / "g.obj"), "--out", str(bad), "--method", "plane", "--vertices", "0,1,3"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "collinear" in err and err.count("\n") == 1 and not bad.exists()
    assert main(["segment", str(tmp_path / "d.obj"), "--out", str(bad), "--method", "motion",
                 "--registered", str(tmp_path / "g.obj")]) == 2
    assert "registered onto a scan" in capsys.readouterr().err and not bad.exists()
    assert main(["segment", str(tmp_path / "d.obj"), "--out", str(bad), "--method", "motion"]) == 2
    assert "--registered" in capsys.readouterr().err

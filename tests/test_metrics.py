"""Metrics: (3.6) distortion, point-to-surface distances, correspondence error."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import cube, grid, icosphere
from estopmotion import metrics as M
from estopmotion.geometry import UnitBox


def rot(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


# ----------------------------------------------------------------------------------------
# distortion (3.6)


@pytest.mark.parametrize("s", [0.5, 1.0, 1.3, 2.0])
def test_uniform_scale_gives_s2_minus_1_and_s3_minus_1(s):
    V, F = icosphere(2)
    dA = M.area_distortion(V, s * V, F)
    dV = M.volume_distortion(V, s * V, F)
    assert dA.shape == dV.shape == (len(F),)
    assert np.allclose(dA, s**2 - 1)
    assert np.allclose(dV, s**3 - 1)
    st = M.distortion_stats(V, s * V, F)
    assert set(st) == {"area_mean", "area_std", "area_abs_mean", "volume_mean", "volume_std", "volume_abs_mean"}
    assert st["area_mean"] == pytest.approx(s**2 - 1, abs=1e-12)
    assert st["volume_mean"] == pytest.approx(s**3 - 1, abs=1e-12)
    assert st["area_abs_mean"] == pytest.approx(abs(s**2 - 1), abs=1e-12)
    assert st["area_std"] < 1e-12 and st["volume_std"] < 1e-12


def test_rigid_motion_has_no_distortion():
    V, F = icosphere(2)
    W = V @ rot(0.8).T + [4.0, -2.0, 1.0]
    st = M.distortion_stats(V, W, F)
    assert max(abs(v) for v in st.values()) < 1e-12


def test_anisotropic_stretch_of_flat_grid():
    # stretching x by 2 doubles every area; the (3.1) tetra volume goes with area^1.5
    V, F = grid(5)
    W = V * [2.0, 1.0, 1.0]
    assert np.allclose(M.area_distortion(V, W, F), 1.0)
    assert np.allclose(M.volume_distortion(V, W, F), 2.0**1.5 - 1)


def test_mixed_distortion_statistics_and_signs():
    # two disconnected copies of a square: one stretched by 1.2 in x, the other squeezed by
    # 0.8, so the area distortions are +0.2 and -0.2: the mean cancels, the abs mean does not
    V, F = grid(5)
    V2 = np.concatenate([V, V + [5.0, 0, 0]])
    F2 = np.concatenate([F, F + len(V)])
    W2 = V2.copy()
    W2[: len(V), 0] *= 1.2
    W2[len(V):, 0] = (W2[len(V):, 0] - 5.0) * 0.8 + 5.0
    st = M.distortion_stats(V2, W2, F2)
    assert st["area_mean"] == pytest.approx(0.0, abs=1e-12)
    assert st["area_abs_mean"] == pytest.approx(0.2)
    assert st["area_std"] == pytest.approx(0.2)
    assert st["volume_mean"] == pytest.approx(0.5 * (1.2**1.5 + 0.8**1.5) - 1)
    d = M.area_distortion(V2, W2, F2)
    assert (d[: len(F)] > 0).all() and (d[len(F):] < 0).all()  # growing > 0, shrinking < 0


def test_degenerate_reference_faces_are_nan_and_ignored_in_stats():
    V, F = grid(3)
    V0 = V.copy()
    F = np.concatenate([F, [[0, 1, 2]]])  # collinear triangle along y = 0: zero area
    d = M.area_distortion(V0, 1.5 * V0, F)
    assert np.isnan(d[-1]) and np.allclose(d[:-1], 1.25)
    st = M.distortion_stats(V0, 1.5 * V0, F)
    assert st["area_mean"] == pytest.approx(1.25)
    assert st["volume_mean"] == pytest.approx(1.5**3 - 1)


def test_distortion_rejects_mismatched_shapes():
    V, F = icosphere(1)
    with pytest.raises(ValueError, match="shape"):
        M.area_distortion(V, V[:-1], F)
    with pytest.raises(ValueError, match="out of range"):
        M.volume_distortion(V, V, F + len(V))


# ----------------------------------------------------------------------------------------
# surface distances


@pytest.mark.parametrize("t", [0.05, 0.3])
def test_hausdorff_of_translated_cube_equals_translation(t):
    V, F = cube(1.0)
    W = V + [t, 0.0, 0.0]
    d = M.surface_distances(V, F, W, F, samples=5000, seed=0)
    # the face x = 0 of A is at distance t from B everywhere, and no point is farther
    assert d["hausdorff"] == pytest.approx(t, rel=1e-9)
    assert d["a_to_b_max"] == pytest.approx(t, rel=1e-9)
    assert d["b_to_a_max"] == pytest.approx(t, rel=1e-9)
    assert M.hausdorff(V, F, W, F, samples=5000) == pytest.approx(t, rel=1e-9)
    # chamfer: points on 4 side faces of the shifted region are at distance <= t; it is
    # strictly between 0 and t, and symmetric by symmetry of the configuration
    assert 0 < d["chamfer"] < t
    assert d["a_to_b_mean"] == pytest.approx(d["b_to_a_mean"], rel=0.05)
    assert d["chamfer"] == pytest.approx(0.5 * (d["a_to_b_mean"] + d["b_to_a_mean"]))


def test_hausdorff_of_translated_sphere_is_translation_and_point_to_surface():
    V, F = icosphere(3)
    t = np.array([0.0, 0.1, 0.0])
    # the point of A farthest from B is the pole opposite to t: distance |t| exactly on the
    # true spheres; the polyhedra differ from them by < 0.2 % of the radius
    h = M.hausdorff(V, F, V + t, F, samples=20000)
    assert h == pytest.approx(0.1, abs=2e-3)


def test_same_surface_different_tessellation_is_close():
    # point-to-surface, not vertex-to-vertex: a finer tessellation of the same cube is at 0
    import trimesh

    V, F = cube(1.0)
    Vs, Fs = trimesh.remesh.subdivide(V, F)
    Vs, Fs = trimesh.remesh.subdivide(Vs, Fs)
    d = M.surface_distances(V, F, Vs, Fs, samples=3000)
    assert d["hausdorff"] < 1e-12 and d["chamfer"] < 1e-12


def test_offset_sphere_chamfer_equals_offset():
    V, F = icosphere(3, radius=1.0)
    d = M.surface_distances(V, F, 1.2 * V, F, samples=10000)
    # each point of the small sphere is ~0.2 from the large one and vice versa
    assert d["chamfer"] == pytest.approx(0.2, rel=0.02)
    assert d["hausdorff"] == pytest.approx(0.2, rel=0.03)


def test_distances_are_seeded_and_deterministic():
    V, F = icosphere(2)
    W = V @ rot(0.3).T * 1.1
    a = M.surface_distances(V, F, W, F, samples=2000, seed=7)
    b = M.surface_distances(V, F, W, F, samples=2000, seed=7)
    assert a == b
    P = M.sample_surface(V, F, 50000, seed=1)
    # area-uniform: the samples' centroid of a centred sphere is at the origin and they lie
    # on the surface (within the chord sagitta)
    assert np.abs(P.mean(0)).max() < 0.01
    assert np.linalg.norm(P, axis=1).min() > 0.97


def test_sampling_is_area_uniform():
    # two unit squares side by side, one triangulated finely: each gets half the samples
    Va, Fa = grid(2)
    Vb, Fb = grid(9)
    V = np.concatenate([Va, Vb + [1.0, 0, 0]])
    F = np.concatenate([Fa, Fb + len(Va)])
    P = M.sample_surface(V, F, 40000, seed=0)
    assert (P[:, 0] < 1.0).mean() == pytest.approx(0.5, abs=0.01)


def test_surface_distance_report_units_and_unit_box():
    V, F = cube(1.0)
    s = 40.0  # e.g. a scan in millimetres
    A, B = s * V, s * (V + [0.1, 0, 0])
    r = M.surface_distance_report(A, F, B, F, samples=3000)
    assert r["hausdorff_units"] == pytest.approx(0.1 * s)
    assert r["hausdorff"] == pytest.approx(0.1)  # unit box of B: its side is 40
    assert r["chamfer"] == pytest.approx(r["chamfer_units"] / s)
    assert r["unit_scale"] == pytest.approx(1 / s)
    box = UnitBox.of(np.concatenate([A, 2 * B]))
    r2 = M.surface_distance_report(A, F, B, F, unit=box, samples=3000)
    assert r2["hausdorff"] == pytest.approx(r["hausdorff_units"] * box.scale)
    assert r2["hausdorff_units"] == pytest.approx(r["hausdorff_units"])


def test_chamfer_function_matches_dict():
    V, F = icosphere(1)
    W = V + [0.02, 0, 0]
    assert M.chamfer(V, F, W, F, samples=1000) == pytest.approx(
        M.surface_distances(V, F, W, F, samples=1000)["chamfer"])


# ----------------------------------------------------------------------------------------
# correspondence error


def test_correspondence_error_fractions_of_diagonal():
    V, F = cube(2.0)  # diagonal 2 sqrt(3)
    diag = 2 * np.sqrt(3)
    err = np.zeros_like(V)
    err[:, 0] = np.arange(len(V)) * 0.01 * diag  # vertex i is off by i % of the diagonal
    r = M.correspondence_error(V + err, V)
    e = np.arange(len(V)) * 0.01
    assert r["mean"] == pytest.approx(e.mean())
    assert r["median"] == pytest.approx(np.median(e))
    assert r["p95"] == pytest.approx(np.percentile(e, 95))
    assert r["max"] == pytest.approx(0.07)
    assert r["diagonal"] == pytest.approx(diag)
    assert M.correspondence_error(V, V)["max"] == 0.0


def test_correspondence_error_rejects_mismatch():
    V, _ = cube()
    with pytest.raises(ValueError):
        M.correspondence_error(V, V[:-1])
    with pytest.raises(ValueError):
        M.correspondence_error(np.zeros((3, 3)), np.zeros((3, 3)))

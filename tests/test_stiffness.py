"""Local stiffness (thesis 4.51, 4.56-4.59, Algorithm 1): facts the formulas imply."""
import numpy as np
import pytest
import trimesh

from estopmotion.errors import OptionError
from estopmotion.stiffness import (PLASTICINE, THESIS, Material, StiffnessOptions, edge_stiffness, landmark_distances,
                                   landmark_stiffness, ludwik_stiffness, map_to_range, plastic_stiffness, propagate,
                                   vertex_stiffness)


def test_plastic_stiffness_falls_with_strain_as_power_gamma():
    eps = np.array([0.01, 0.04, 0.16])
    for mat in (THESIS, PLASTICINE):
        k = plastic_stiffness(eps, mat)
        assert np.all(np.diff(k) < 0)
        # (4.56): k ~ eps^-gamma, so quadrupling the strain divides k by 4^gamma
        assert np.allclose(k[:-1] / k[1:], 4.0 ** mat.gamma)


def test_ludwik_stiffness_is_proportional_to_area_and_falls_with_elongation():
    d = np.array([0.02, 0.08])
    k1 = ludwik_stiffness(d, np.array([1.0, 1.0]))
    k2 = ludwik_stiffness(d, np.array([2.0, 2.0]))
    assert np.allclose(k2, 2 * k1)
    assert k1[0] > k1[1]  # n = 1/m < 1: larger elongation, smaller stiffness


def test_landmark_stiffness_maps_to_range_and_fixed_landmarks_get_max():
    d = np.array([0.0, 1e-5, 0.05, 0.1, 0.2])
    k = landmark_stiffness(d, k_min=1.0, k_max=100.0)
    assert k[0] == k[1] == 100.0  # (nearly) fixed landmarks: maximum stiffness
    assert k.min() == pytest.approx(1.0) and k[-1] == pytest.approx(1.0)  # the largest pull is the softest
    assert np.all(np.diff(k[2:]) < 0)
    assert np.all(landmark_stiffness(np.zeros(4)) == 100.0)  # nothing moves: all stiff
    assert np.allclose(map_to_range(np.array([3.0, 3.0])), 1.0)
    with pytest.raises(OptionError):
        landmark_stiffness(d, version=3)
    with pytest.raises(OptionError):
        Material(m=0.5)


def test_constants_other_than_m_cancel_after_the_range_map():
    d = np.array([0.01, 0.03, 0.1])
    a = landmark_stiffness(d, material=Material(E=1.0, sigma0=1.0, alpha=1.0, m=3.0))
    b = landmark_stiffness(d, material=Material(E=2e6, sigma0=5e4, alpha=0.4, m=3.0))
    assert np.allclose(a, b)


def _line(n=101):
    x = np.linspace(0.0, 1.0, n)
    return x


def test_shepard_propagation_interpolates_and_keeps_landmark_values():
    x = _line()
    lv = np.array([0, 100])
    D = np.abs(x[:, None] - x[lv][None, :])
    kl = np.array([1.0, 100.0])
    for w in ("idw", "gauss"):
        k = propagate(D, kl, lv, weights=w, mode="global")
        assert k[0] == 1.0 and k[100] == 100.0
        assert np.all((k >= 1.0 - 1e-12) & (k <= 100.0 + 1e-12))
        assert np.all(np.diff(k) >= -1e-9)  # monotone between two landmarks
        assert k[50] == pytest.approx(50.5, rel=1e-6)  # symmetric midpoint


def test_radial_propagation_gives_far_vertices_max_stiffness_and_is_continuous():
    x = np.linspace(0.0, 1.0, 2001)
    lv = np.array([0, 1000, 2000])  # x = 0, 0.5, 1
    D = np.abs(x[:, None] - x[lv][None, :])
    kl = np.array([1.0, 1.0, 1.0])  # all landmarks soft
    k = propagate(D, kl, lv, weights="idw", mode="radial", k_max=100.0)
    assert k[lv].tolist() == [1.0, 1.0, 1.0]
    # next to a landmark its normalised weight is ~1 (>= 0.4): the landmark value
    assert k[1] < 1.5 and k[999] < 1.5
    # midway between two landmarks (weights 0.5/0.5 minus the far one) still soft-ish, and the
    # map never exceeds k_max and has no jumps (continuous thresholds)
    assert np.all((k >= 1.0 - 1e-9) & (k <= 100.0 + 1e-9))
    assert np.abs(np.diff(k)).max() < 1.0
    # with many landmarks a vertex far from all of them sees only small weights: k_max
    lv2 = np.arange(0, 2001, 100)
    D2 = np.abs(x[:, None] - x[lv2][None, :]) + 0.3
    k2 = propagate(D2, np.ones(len(lv2)), lv2, weights="idw", mode="radial", k_max=100.0)
    others = np.setdiff1d(np.arange(len(x)), lv2)
    assert k2[others].min() > 95.0 and np.allclose(k2[lv2], 1.0)


def test_geodesic_distances_on_a_sphere_follow_great_circles():
    m = trimesh.creation.icosphere(4)
    V, F = m.vertices, m.faces
    src = np.array([int(np.argmax(V[:, 2]))])
    D = landmark_distances(V, F, src, "geodesic")[:, 0]
    exact = np.arccos(np.clip(V @ V[src[0]], -1, 1))
    assert D[src[0]] == 0.0
    assert np.abs(D - exact).max() < 0.05 * np.pi  # heat method: within 5 % of the half circumference
    De = landmark_distances(V, F, src, "euclidean")[:, 0]
    assert np.allclose(De, np.linalg.norm(V - V[src[0]], axis=1))
    assert np.all(De <= D + 0.05)  # a chord is never longer than the arc


def test_vertex_stiffness_is_low_near_moving_and_high_near_fixed_landmarks():
    m = trimesh.creation.icosphere(3)
    V, F = 0.5 * m.vertices, m.faces  # unit-box sized
    top, bot = int(np.argmax(V[:, 2])), int(np.argmin(V[:, 2]))
    k = vertex_stiffness(V, F, np.array([top, bot]), np.array([0.2, 0.0]), StiffnessOptions(weights="gauss", gauss_scale=0.2))
    assert k[top] == pytest.approx(1.0) and k[bot] == pytest.approx(100.0)
    upper, lower = V[:, 2] > 0.25, V[:, 2] < -0.25
    assert k[upper].mean() < 30 < 70 < k[lower].mean()
    ke = edge_stiffness(k, np.array([[top, bot]]))
    assert ke[0] == pytest.approx(50.5)
    with pytest.raises(OptionError):
        StiffnessOptions(weights="cubic")
    with pytest.raises(OptionError):
        StiffnessOptions(propagation="local")

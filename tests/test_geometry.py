"""Geometry kernels against closed-form values."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import bowtie, cube, fin, grid, icosphere, open_cylinder, tetrahedron
from estopmotion import geometry as G


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def vertex_area_share(V, F):
    """One third of the incident face areas: the area (5.8) divides the angle defect by."""
    return np.bincount(F.ravel(), weights=np.repeat(G.face_areas(V, F), 3), minlength=len(V)) / 3


# ----------------------------------------------------------------------------------------
# areas, normals, volumes


def test_unit_cube_area_volume_and_normals():
    V, F = cube(1.0)
    assert G.face_areas(V, F).sum() == pytest.approx(6.0, abs=1e-12)
    assert G.signed_volume(V, F) == pytest.approx(1.0, abs=1e-12)
    # outward unit normals: each points from the cube centre through the face centroid
    N = G.face_normals(V, F)
    out = G.face_centroids(V, F) - 0.5
    assert np.allclose(np.linalg.norm(N, axis=1), 1.0)
    assert (np.einsum("ij,ij->i", N, out) > 0.49).all()
    # vertex normals of a cube corner: area-weighted mean of the incident face normals,
    # which points into the corner's octant
    VN = G.vertex_normals(V, F)
    assert np.allclose(np.linalg.norm(VN, axis=1), 1.0)
    assert (np.sign(VN) == np.sign(V - 0.5)).all()


def test_scaled_cube_volume_scales_cubically():
    V, F = cube(2.5)
    assert G.signed_volume(V, F) == pytest.approx(2.5**3, rel=1e-12)
    assert G.face_areas(V, F).sum() == pytest.approx(6 * 2.5**2, rel=1e-12)
    # reversing the orientation flips the sign
    assert G.signed_volume(V, F[:, ::-1]) == pytest.approx(-(2.5**3), rel=1e-12)


def test_tetrahedron_closed_form():
    V, F = tetrahedron()
    assert G.signed_volume(V, F) == pytest.approx(1 / 6, abs=1e-15)
    assert G.face_areas(V, F).sum() == pytest.approx(1.5 + np.sqrt(3) / 2, abs=1e-12)


@pytest.mark.parametrize("sub", [3, 4])
def test_sphere_area_volume_converge(sub):
    r = 2.0
    V, F = icosphere(sub, radius=r)
    area, vol = G.face_areas(V, F).sum(), G.signed_volume(V, F)
    # an inscribed polyhedron is slightly smaller than the sphere; the gap is O(h^2)
    h = G.edge_lengths(V, G.unique_edges(F)).max()
    assert 0 < 4 * np.pi * r**2 - area < 4 * np.pi * r**2 * (h / r) ** 2
    assert 0 < 4 / 3 * np.pi * r**3 - vol < 4 / 3 * np.pi * r**3 * (h / r) ** 2
    if sub == 4:
        assert area == pytest.approx(4 * np.pi * r**2, rel=2e-3)
        assert vol == pytest.approx(4 / 3 * np.pi * r**3, rel=3e-3)


def test_face_tet_volumes_sum_to_volume_for_any_origin():
    V, F = icosphere(2)
    vol = G.signed_volume(V, F)
    for o in (None, [0, 0, 0], [5.0, -3.0, 2.0]):
        assert G.face_tet_volumes(V, F, origin=o).sum() == pytest.approx(vol, rel=1e-12)


def test_internal_angles_sum_to_pi_and_right_angles_of_cube():
    V, F = icosphere(2)
    A = G.internal_angles(V, F)
    assert np.allclose(A.sum(axis=1), np.pi)
    V, F = cube()
    A = G.internal_angles(V, F)
    # each cube triangle is a right isosceles triangle: angles {pi/2, pi/4, pi/4}
    assert np.allclose(np.sort(A, axis=1), [np.pi / 4, np.pi / 4, np.pi / 2])


# ----------------------------------------------------------------------------------------
# surface tetrahedra (3.1)


def test_surface_tetrahedron_height_is_sqrt_two_area():
    rng = np.random.default_rng(1)
    V = rng.normal(size=(30, 3))
    F = np.arange(30).reshape(10, 3)
    T = G.surface_tetrahedra(V, F)
    A = G.face_areas(V, F)
    N = G.face_normals(V, F)
    apex = T[:, 3] - G.face_centroids(V, F)
    # apex straight above the centroid along the outward normal ...
    assert np.allclose(np.cross(apex, N), 0.0, atol=1e-12)
    assert (np.einsum("ij,ij->i", apex, N) > 0).all()
    # ... at height sqrt(2 A)
    assert np.allclose(np.linalg.norm(apex, axis=1), np.sqrt(2 * A))
    # so its volume is A * h / 3
    assert np.allclose(G.surface_tet_volumes(V, F), A * np.sqrt(2 * A) / 3)
    assert np.array_equal(T[:, :3], V[F])


def test_surface_tetrahedron_equilateral_triangle():
    # equilateral triangle of side 1: area sqrt(3)/4, height sqrt(sqrt(3)/2)
    V = np.array([[0, 0, 0], [1, 0, 0], [0.5, np.sqrt(3) / 2, 0]], float)
    T = G.surface_tetrahedra(V, np.array([[0, 1, 2]]))
    assert T[0, 3] == pytest.approx([0.5, np.sqrt(3) / 6, np.sqrt(np.sqrt(3) / 2)])


def test_surface_tetrahedra_scale_like_the_triangle():
    V, F = icosphere(1)
    s = 1.7
    v0 = G.surface_tet_volumes(V, F)
    v1 = G.surface_tet_volumes(s * V, F)
    assert np.allclose(v1 / v0, s**3)
    # rigid motions leave them unchanged
    R = rotation([1, 2, 3], 0.7)
    assert np.allclose(G.surface_tet_volumes(V @ R.T + [3, 1, 2], F), v0)


# ----------------------------------------------------------------------------------------
# edges, adjacency, boundaries


def test_edge_topology_of_closed_and_open_meshes():
    V, F = icosphere(2)
    topo = G.edge_topology(F)
    assert len(topo.edges) == 3 * len(F) // 2
    assert (topo.edge_face_count == 2).all()
    assert (topo.edges[:, 0] < topo.edges[:, 1]).all()
    # face_edges agree with the slot convention F[f, k] -> F[f, k + 1]
    for k in range(3):
        e = topo.edges[topo.face_edges[:, k]]
        assert np.array_equal(e, np.sort(np.stack([F[:, k], F[:, (k + 1) % 3]], 1), axis=1))
    # edge_faces really contain the edge
    for j in range(2):
        f = topo.edge_faces[:, j]
        has = (F[f] == topo.edges[:, :1]).any(1) & (F[f] == topo.edges[:, 1:]).any(1)
        assert has.all()
    assert (topo.edge_faces[:, 0] != topo.edge_faces[:, 1]).all()
    # Euler characteristic 2
    assert len(V) - len(topo.edges) + len(F) == 2

    V, F = grid(5)
    topo = G.edge_topology(F)
    assert len(topo.boundary) == 4 * 4
    assert (topo.edge_faces[topo.boundary, 1] == -1).all()


def test_fin_edge_is_nonmanifold():
    _, F = fin()
    topo = G.edge_topology(F)
    j = np.flatnonzero((topo.edges == [0, 1]).all(1))
    assert topo.edge_face_count[j] == 3


def test_bowtie_nonmanifold_vertex():
    V, F = bowtie()
    assert G.nonmanifold_vertices(F, len(V)).tolist() == [0]
    # manifold meshes, open or closed, have none
    for V, F in (icosphere(1), grid(4), open_cylinder()):
        assert len(G.nonmanifold_vertices(F, len(V))) == 0


def test_boundary_loops_of_open_cylinder():
    sections, rings = 24, 6
    V, F = open_cylinder(sections, rings)
    loops = G.boundary_loops(F)
    assert len(loops) == 2
    assert all(len(lp) == sections for lp in loops)
    zs = sorted(float(V[lp, 2].mean()) for lp in loops)
    assert zs == pytest.approx([0.0, 2.0])
    for lp in loops:
        # each loop is one ring, visited in order around the axis (consecutive neighbours)
        assert np.ptp(V[lp, 2]) == pytest.approx(0.0)
        steps = np.linalg.norm(V[np.roll(lp, -1)] - V[lp], axis=1)
        assert np.allclose(steps, 2 * np.sin(np.pi / sections))
    # a closed mesh has none
    assert G.boundary_loops(icosphere(1)[1]) == []


def test_boundary_loop_follows_face_orientation():
    V, F = grid(4)
    (lp,) = G.boundary_loops(F)
    assert len(lp) == 12
    # faces are counter-clockwise seen from +z, so the boundary walk is counter-clockwise too
    P = V[lp, :2]
    signed_area = 0.5 * np.sum(P[:, 0] * np.roll(P[:, 1], -1) - np.roll(P[:, 0], -1) * P[:, 1])
    assert signed_area == pytest.approx(1.0)


def test_boundary_loops_at_a_pinched_vertex():
    # bow-tie: two triangles touching at vertex 0 have two boundary loops, both through 0
    _, F = bowtie()
    loops = G.boundary_loops(F)
    assert sorted(sorted(lp.tolist()) for lp in loops) == [[0, 1, 2], [0, 3, 4]]
    # two squares sharing one corner: two loops of 8, the shared corner in both
    V, F = grid(3)
    F2 = np.concatenate([F, F + len(V)])
    F2[F2 == len(V)] = 8  # glue corner 0 of the second copy onto corner 8 of the first
    loops = G.boundary_loops(F2)
    assert [len(lp) for lp in loops] == [8, 8]
    assert all(8 in lp for lp in loops)


def test_adjacency_and_components():
    V, F = icosphere(1)
    A = G.vertex_adjacency(F, len(V))
    assert (A != A.T).nnz == 0
    assert A.nnz == 2 * len(G.unique_edges(F))
    V2 = np.concatenate([V, V + 5, [[100.0, 0, 0]]])  # two copies and an unreferenced vertex
    F2 = np.concatenate([F, F + len(V)])
    n, lab = G.connected_components(F2, len(V2))
    assert n == 2
    assert lab[-1] == -1
    assert set(lab[: len(V)]) == {lab[0]} and set(lab[len(V): 2 * len(V)]) == {lab[len(V)]}
    assert lab[0] != lab[len(V)]


# ----------------------------------------------------------------------------------------
# dihedral angles


@pytest.mark.parametrize("fold", [0.0, np.pi / 6, np.pi / 2, 2.0, -np.pi / 3])
def test_dihedral_angle_of_known_fold(fold):
    # two triangles sharing the x-axis edge; the second is rotated about it by `fold`
    # (positive = folded downwards, away from the common +z normal: a convex ridge)
    V = np.array([[0, 0, 0], [1, 0, 0], [0.5, -1, 0], [0.5, 1, 0]], float)
    R = rotation([1, 0, 0], -fold)
    V[3] = R @ V[3]
    F = np.array([[0, 1, 3], [1, 0, 2]])
    topo = G.edge_topology(F)
    d = G.dihedral_angles(V, F, topo)
    assert len(d) == 1
    assert d[0] == pytest.approx(fold, abs=1e-12)
    # independent of the face order and of a rigid motion
    d2 = G.dihedral_angles(V @ rotation([1, 1, 0], 0.4).T, F[::-1])
    assert d2[0] == pytest.approx(fold, abs=1e-12)


def test_dihedral_angles_of_cube_and_flat_grid():
    V, F = cube()
    topo = G.edge_topology(F)
    d = G.dihedral_angles(V, F, topo)
    # 12 cube edges are convex right angles, the 6 face diagonals are flat
    assert np.sum(np.isclose(d, np.pi / 2)) == 12
    assert np.sum(np.isclose(d, 0.0, atol=1e-12)) == 6
    V, F = grid(5)
    assert np.allclose(G.dihedral_angles(V, F), 0.0)


# ----------------------------------------------------------------------------------------
# curvature and operators


def test_gauss_bonnet_on_sphere_and_cube():
    for V, F in (icosphere(3, radius=3.0), cube(2.0), tetrahedron()):
        K = G.gaussian_curvature(V, F)
        assert (K * vertex_area_share(V, F)).sum() == pytest.approx(4 * np.pi, rel=1e-10)


def test_gaussian_curvature_of_sphere_is_one_over_r_squared():
    r = 2.0
    V, F = icosphere(4, radius=r)
    K = G.gaussian_curvature(V, F)
    assert np.median(K) == pytest.approx(1 / r**2, rel=0.02)


def test_gaussian_curvature_zero_on_flat_disk_and_cylinder_interior():
    # boundary vertices use the geodesic-curvature convention pi - sum(angles): zero along a
    # straight boundary, non-zero only at the square's four corners; with it Gauss-Bonnet
    # holds for surfaces with boundary (disk: 2 pi, cylinder: 0)
    V, F = grid(6)
    K = G.gaussian_curvature(V, F)
    corner = np.isin(V[:, 0], [0.0, 1.0]) & np.isin(V[:, 1], [0.0, 1.0])
    assert np.allclose(K[~corner], 0.0, atol=1e-9)
    assert (np.abs(K[corner]) > 1).all()
    assert (K * vertex_area_share(V, F)).sum() == pytest.approx(2 * np.pi)
    V, F = open_cylinder(24, 6)
    K = G.gaussian_curvature(V, F)
    inner = (V[:, 2] > 1e-9) & (V[:, 2] < 2.0 - 1e-9)
    assert np.allclose(K[inner], 0.0, atol=1e-9)
    assert abs((K * vertex_area_share(V, F)).sum()) < 1e-9


def test_cotan_laplacian_of_linear_function_vanishes_in_interior():
    n = 9
    V, F = grid(n)
    rng = np.random.default_rng(3)
    interior = (V[:, 0] > 1e-9) & (V[:, 0] < 1 - 1e-9) & (V[:, 1] > 1e-9) & (V[:, 1] < 1 - 1e-9)
    V[interior, :2] += rng.uniform(-0.2, 0.2, size=(interior.sum(), 2)) / n  # irregular planar mesh
    L = G.cotangent_laplacian(V, F)
    u = 2.0 * V[:, 0] - 3.0 * V[:, 1] + 0.5
    assert np.abs(L @ u)[interior].max() < 1e-12
    assert np.abs(L @ u)[~interior].max() > 1e-3  # boundary rows are not zero
    # constants are in the kernel everywhere, L is symmetric negative semi-definite
    assert np.abs(L @ np.ones(len(V))).max() < 1e-12
    assert abs(L - L.T).max() < 1e-12
    assert (L.diagonal() < 0).all()


def test_cotan_laplacian_of_rotated_plane_and_mass_matrix_area():
    V, F = grid(7)
    R = rotation([1, 2, 3], 0.9)
    V = V @ R.T + [1.0, 2.0, 3.0]  # plane in general position: linear functions still harmonic
    L = G.cotangent_laplacian(V, F)
    interior = np.setdiff1d(np.arange(len(V)), np.unique(G.edge_topology(F).edges[G.edge_topology(F).boundary]))
    assert np.abs((L @ V)[interior]).max() < 1e-12
    M = G.mass_matrix(V, F)
    assert M.diagonal().sum() == pytest.approx(1.0, rel=1e-12)  # total area of the unit square
    V, F = icosphere(3)
    assert G.mass_matrix(V, F).diagonal().sum() == pytest.approx(G.face_areas(V, F).sum(), rel=1e-12)


# ----------------------------------------------------------------------------------------
# normalisation


def test_unit_box_round_trip_and_extent():
    rng = np.random.default_rng(0)
    V = rng.normal(size=(200, 3)) * [30.0, 5.0, 2.0] + [100.0, -40.0, 7.0]
    box = G.UnitBox.of(V)
    U = box.to_unit(V)
    ext = U.max(0) - U.min(0)
    assert ext.max() == pytest.approx(1.0)
    assert np.allclose((U.max(0) + U.min(0)) / 2, 0.0)
    assert np.allclose(box.from_unit(U), V)
    d = G.bounding_box_diagonal(V)
    assert float(box.length_to_unit(d)) == pytest.approx(G.bounding_box_diagonal(U))
    assert float(box.length_from_unit(box.length_to_unit(3.5))) == pytest.approx(3.5)
    # a single point does not divide by zero
    one = G.UnitBox.of(np.array([[1.0, 2.0, 3.0]]))
    assert np.allclose(one.to_unit([[1.0, 2.0, 3.0]]), 0.0)


def test_scaled_index_answers_like_an_index_built_in_the_scaled_coordinates():
    """Closest points commute with a translation and a uniform scale: the AABB of the original
    coordinates, queried through ScaledIndex, gives the points, faces, distances and barycentric
    coordinates of an index built on the scaled mesh."""
    import trimesh

    from estopmotion.closest import SurfaceIndex

    m = trimesh.creation.icosphere(subdivisions=2)
    V, F = np.asarray(m.vertices) * 3.0 + [5.0, -2.0, 1.0], np.asarray(m.faces)
    center, scale = np.array([5.0, -2.0, 1.0]), 0.25
    P = np.random.default_rng(0).normal(size=(200, 3))  # in the scaled coordinates
    got = SurfaceIndex(V, F).scaled(center, scale).query(P)
    ref = SurfaceIndex((V - center) * scale, F).query(P)
    np.testing.assert_allclose(got.points, ref.points, atol=1e-12)
    np.testing.assert_allclose(got.distances, ref.distances, atol=1e-12)
    # a point on a shared edge or vertex may name either face: the named face and its
    # barycentric coordinates must give the point back, in the scaled coordinates
    Vs = (V - center) * scale
    back = (Vs[F[got.faces]] * got.barycentric[:, :, None]).sum(axis=1)
    np.testing.assert_allclose(back, got.points, atol=1e-9)
    # the scaled sphere has radius 0.75: a point's distance is | |p| - 0.75 | up to the tessellation
    assert np.abs(got.distances - np.abs(np.linalg.norm(P, axis=1) - 0.75)).max() < 0.05


def test_vertex_areas_sum_to_the_surface_area():
    """Barycentric vertex areas: a third of each face, so they add up to the mesh's area; on the
    unit corner tetrahedron the corner gets (3 x 1/2) / 3 and the others (1/2 + 1/2 + sqrt(3)/2) / 3."""
    V, F = icosphere(2)
    assert np.isclose(G.vertex_areas(V, F).sum(), G.face_areas(V, F).sum(), rtol=1e-12)
    T, FT = tetrahedron()
    a = G.vertex_areas(T, FT)
    corner = int(np.flatnonzero((T == 0).all(axis=1))[0])
    assert np.isclose(a[corner], 0.5) and np.allclose(np.delete(a, corner), (1 + np.sqrt(3) / 2) / 3)


def test_suppress_nearby_keeps_the_best_of_each_cluster():
    from estopmotion.landmarks import suppress_nearby

    V = np.array([[0.0, 0, 0], [0.05, 0, 0], [1, 0, 0], [1.04, 0, 0], [3, 0, 0]])
    assert suppress_nearby(V, [1, 0, 3, 2, 4], 0.1) == [1, 3, 4]
    assert suppress_nearby(V, [2, 4], 0.1, kept=[3]) == [3, 4]


def test_pinched_closed_fans_are_nonmanifold():
    # two closed spheres glued at one vertex: every edge has two faces, the vertex two closed fans
    V1, F1 = icosphere(1)
    F2 = np.where(F1 == 0, 0, F1 + len(V1) - 1)[:, ::-1]  # the copy's vertex 0 is the first's
    V = np.concatenate([V1, 2 * V1[0] - V1[1:]])  # the copy mirrored through that vertex
    F = np.concatenate([F1, F2])
    assert (G.edge_topology(F).edge_face_count == 2).all()
    assert G.nonmanifold_vertices(F, len(V)).tolist() == [0]


def test_component_roots_partition_equals_scipy():
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    rng = np.random.default_rng(3)
    for n, m in ((1, 0), (50, 20), (2000, 1900)):
        a, b = rng.integers(0, n, m), rng.integers(0, n, m)
        lab = G.component_roots(n, a, b)
        count, ref = connected_components(sp.coo_matrix((np.ones(m), (a, b)), shape=(n, n)), directed=False)
        assert len(np.unique(lab)) == count
        assert len(np.unique(np.stack([lab, ref], 1), axis=0)) == count  # one label of ours per component
        assert (lab == np.minimum.reduceat(np.arange(n)[np.argsort(ref, kind="stable")],
                                           np.flatnonzero(np.r_[True, np.diff(np.sort(ref)) > 0]))[ref]).all()
    # a long path given in shuffled order: one component labelled by its smallest node
    order = rng.permutation(5000)
    assert (G.component_roots(5000, order[:-1], order[1:]) == 0).all()


def test_edge_graph_weights_each_edge_by_its_length_both_ways():
    """A right triangle with legs 3 and 4: the graph holds every edge once each way with its
    length, and Dijkstra over it gives the shorter path along the edges."""
    from scipy.sparse.csgraph import dijkstra

    from estopmotion.geometry import edge_graph

    V = np.array([[0.0, 0, 0], [3, 0, 0], [0, 4, 0]])
    G = edge_graph(V, np.array([[0, 1, 2]]))
    assert G.shape == (3, 3) and G.nnz == 6
    want = np.array([[0, 3, 4], [3, 0, 5], [4, 5, 0]], dtype=float)
    assert np.array_equal(G.toarray(), want)
    assert np.array_equal(dijkstra(G, indices=[0]), [[0.0, 3.0, 4.0]])

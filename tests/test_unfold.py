"""The fold fix (issue 12): estopmotion.register.unfold and NricpOptions.unfold."""
import numpy as np
import pytest

from estopmotion.errors import OptionError

from estopmotion.metrics import flipped_faces
from estopmotion.register import NricpOptions, register
from estopmotion.register.unfold import unfold


def _grid(k: int = 16):
    """A flat ``k x k`` grid on the unit square (z = 0), two triangles per cell."""
    x, y = np.meshgrid(np.linspace(0, 1, k), np.linspace(0, 1, k), indexing="ij")
    V = np.stack([x.ravel(), y.ravel(), np.zeros(k * k)], 1)
    i, j = np.meshgrid(np.arange(k - 1), np.arange(k - 1), indexing="ij")
    a = (i * k + j).ravel()
    F = np.r_[np.c_[a, a + k, a + k + 1], np.c_[a, a + k + 1, a + 1]]
    return V, F


def _folded_plate(k: int = 16):
    """A 16 x 16 plate whose centre landmark is dragged two cells across its neighbours: the
    plate, its landmarks and targets, and NRICP options (low final stiffness) that fold it."""
    V, F = _grid(k)
    c = 8 * k + 8
    src = np.array([0, k - 1, k * k - 1, k * k - k, c])
    tgt = V[src].copy()
    tgt[-1] = V[c] + [2.0 / (k - 1), 0, 0]
    return V, F, src, tgt, dict(stiffness=(1.0, 0.1, 0.02), reverse_weight=0.0, coarse_faces=None)


def test_registration_fold_opened_on_the_plane():
    """A landmark dragged two cells across its neighbours at low stiffness folds the plate
    (target = the plate itself); with unfold no face is flipped, every vertex stays on the
    plane z = 0 (the scan), the landmarks keep their residual, and vertices away from the
    fold are bit-identical."""
    V, F, src, tgt, base = _folded_plate()
    c = src[-1]  # the dragged centre vertex
    plain = register(V, F, V, F, src, tgt, options=NricpOptions(**base))
    fixed = register(V, F, V, F, src, tgt, options=NricpOptions(**base, unfold=True))
    assert plain.guard["flipped_faces"] > 0
    assert fixed.guard["flipped_faces"] == 0
    assert np.abs(fixed.V[:, 2]).max() < 1e-9
    assert np.array_equal(fixed.V[src], plain.V[src])
    far = np.linalg.norm(V[:, :2] - V[c, :2], axis=1) > 0.4
    assert np.array_equal(fixed.V[far], plain.V[far])
    assert fixed.solver["unfold"]["flipped_before"] == plain.guard["flipped_faces"]


def test_poisson_opens_a_pushed_vertex_without_a_scan():
    """A vertex pushed through its neighbour (no scan given): the Poisson solve toward the
    template's edges opens it; a mesh without folds comes back as the same array."""
    V, F = _grid(8)
    W = V.copy()
    W[3 * 8 + 3, 0] += 2.2 / 7  # past the next vertex in x
    assert flipped_faces(V, W, F).any()
    out, info = unfold(V, W, F)
    assert not flipped_faces(V, out, F).any()
    assert info["flipped_after"] == 0 and info["poisson_regions"] >= 1
    same, info0 = unfold(V, V * 2.0, F)
    assert info0["moved_vertices"] == 0 and np.array_equal(same, V * 2.0)


def test_unfold_option_must_be_a_bool():
    """character.toml's ``unfold = "yes"`` is refused with a typed error, not read as true."""
    with pytest.raises(OptionError, match="unfold"):
        NricpOptions(unfold="yes").validate()


def test_a_relaxation_that_costs_the_fit_is_discarded(monkeypatch):
    """``NricpOptions.unfold`` keeps the relaxed mesh only when the surface Hausdorff distance
    grows by at most ``UNFOLD_MAX_FIT_LOSS``; with no growth allowed at all (0: any positive
    distance is "worse") the folded registration comes back exactly, and the info says why."""
    import sys

    reg = sys.modules[register.__module__]  # the package estopmotion.register (its name is also a function)
    V, F, src, tgt, base = _folded_plate()
    plain = register(V, F, V, F, src, tgt, options=NricpOptions(**base))
    monkeypatch.setattr(reg, "UNFOLD_MAX_FIT_LOSS", 0.0)
    kept = register(V, F, V, F, src, tgt, options=NricpOptions(**base, unfold=True))
    assert np.array_equal(kept.V, plain.V) and kept.guard["flipped_faces"] == plain.guard["flipped_faces"] > 0
    assert "rejected" in kept.solver["unfold"] and kept.solver["unfold"]["moved_vertices"] == 0


def _pushed(V, F, v, d):
    """``V`` with vertex ``v`` moved by ``d`` (and its fold checked)."""
    W = V.copy()
    W[v] += d
    assert flipped_faces(V, W, F).any()
    return W


def test_untangle_opens_an_in_plane_fold_and_stays_on_the_plane():
    """A vertex pushed 2.2 cells across its neighbours within the plane (the scan is the plate
    itself): the barrier untangling leaves no flipped face, every vertex on z = 0, the pinned
    landmark where it was, and the vertices beyond the region's rings bit-identical."""
    from estopmotion.register.unfold import untangle

    V, F = _grid(16)
    c = 8 * 16 + 8
    W = _pushed(V, F, c, [2.2 / 15, 0, 0])
    lm = np.array([0, 15, 255, 240, 4 * 16 + 4])
    out, info = untangle(V, W, F, (V, F), fixed=lm)
    assert not flipped_faces(V, out, F).any() and info["flipped_after"] == 0 < info["flipped_before"]
    assert np.abs(out[:, 2]).max() < 1e-12
    assert np.array_equal(out[lm], W[lm])
    far = np.linalg.norm(V[:, :2] - V[c, :2], axis=1) > 0.5
    assert np.array_equal(out[far], W[far])


def test_untangle_opens_a_fold_on_a_sphere_and_stays_on_it():
    """On a sphere (scan: a finer sphere of the same radius), a vertex slid along the surface
    past its ring is untangled: no flipped face, and every moved vertex lies on the scan (its
    distance to the scan's surface at rounding level)."""
    import trimesh

    from estopmotion.closest import SurfaceIndex
    from estopmotion.register.unfold import untangle

    S = trimesh.creation.icosphere(subdivisions=3)
    scan = trimesh.creation.icosphere(subdivisions=5)
    V, F = np.asarray(S.vertices, dtype=float), np.asarray(S.faces)
    index = SurfaceIndex(np.asarray(scan.vertices), np.asarray(scan.faces))
    V = index.query(V).points  # the template on the scan
    v = 0
    nb = np.unique(F[(F == v).any(axis=1)])
    t = V[nb[nb != v][0]] - V[v]
    t -= (t @ V[v]) * V[v] / (V[v] @ V[v])
    W = V.copy()
    W[v] = index.query((V[v] + 1.8 * t)[None]).points[0]
    assert flipped_faces(V, W, F).any()
    out, info = untangle(V, W, F, (scan.vertices, scan.faces), index=index)
    assert not flipped_faces(V, out, F).any() and info["moved_vertices"] > 0
    assert index.query(out).distances.max() < 1e-9


def test_untangle_without_folds_returns_the_same_array():
    """Nothing flipped: the registration comes back as the same array (bit-identical rows)."""
    from estopmotion.register.unfold import untangle

    V, F = _grid(8)
    W = V * 2.0
    out, info = untangle(V, W, F, (W, F))
    assert out is W and info["moved_vertices"] == 0


def test_untangle_result_opens_the_plate_and_updates_its_metrics():
    """:func:`estopmotion.register.untangle_result` on the folded plate's registration: no flipped
    face left, its guard recomputed (zero flips), the landmarks where NRICP put them, every
    vertex on the plane; a result without folds comes back as the same object."""
    from estopmotion.register import untangle_result

    V, F, src, tgt, base = _folded_plate()
    plain = register(V, F, V, F, src, tgt, options=NricpOptions(**base))
    assert plain.guard["flipped_faces"] > 0
    out = untangle_result(plain, V, F, V, F, src)
    assert out.guard["flipped_faces"] == 0 and not flipped_faces(V, out.V, F).any()
    assert out.solver["untangle"]["flipped_before"] == plain.guard["flipped_faces"]
    assert np.array_equal(out.V[src], plain.V[src]) and np.abs(out.V[:, 2]).max() < 1e-9
    assert untangle_result(out, V, F, V, F, src) is out


def _box_scan(h: float = 1.0):
    """A closed box ``[0, 1]^2 x [0, h]`` as a scan (trimesh, normals out)."""
    import trimesh

    S = trimesh.creation.box(extents=(1.0, 1.0, h))
    S.apply_translation((0.5, 0.5, h / 2))
    return np.asarray(S.vertices, dtype=float), np.asarray(S.faces)


def test_face_planes_mean_the_corners_normals_across_a_scan_edge():
    """The plane a face is flattened to (issue 12, seventh round): a face with its three corners
    on the top of a box gets the top's normal; a face with two corners on the top and one on
    a side face gets the normalised sum 2 n_top + n_side (the centroid's normal alone would be
    the top's); ``sign`` -1 turns the normal; the basis is orthonormal with t1 x t2 = n."""
    from estopmotion.closest import SurfaceIndex
    from estopmotion.register.unfold import _face_planes

    Vt, Ft = _box_scan()
    index = SurfaceIndex(Vt, Ft)
    X = np.array([[0.4, 0.4, 1.0], [0.6, 0.4, 1.0], [0.5, 0.6, 1.0],  # on the top
                  [0.9, 0.5, 1.0], [0.95, 0.6, 1.0], [1.0, 0.55, 0.9]])  # the last on the side x = 1
    faces = np.array([[0, 1, 2], [3, 4, 5]])
    B = _face_planes(index, X, faces, 1.0)
    n = np.cross(B[:, 0], B[:, 1])
    assert np.allclose(np.einsum("fij,fkj->fik", B, B), np.eye(2)[None], atol=1e-12)
    assert np.allclose(n[0], [0, 0, 1], atol=1e-12)
    assert np.allclose(n[1], np.array([1.0, 0, 2.0]) / np.sqrt(5.0), atol=1e-12)
    assert np.allclose(np.cross(*_face_planes(index, X, faces, -1.0)[1]), -n[1], atol=1e-12)


def test_face_planes_fall_back_to_the_centroid_on_a_thin_prism():
    """A thin tail with three scan faces around (a triangular prism along x) and a face with one
    corner on each side wall: the three wall normals cancel (their sum is 0), so the plane is the
    scan's at the face's centroid, a unit normal (never the zero vector of the sum)."""
    from estopmotion.closest import SurfaceIndex
    from estopmotion.register.unfold import _face_planes, _scan_normals

    r = 0.02
    ang = np.pi / 2 + 2 * np.pi * np.arange(3) / 3
    ring = np.c_[r * np.cos(ang), r * np.sin(ang)]
    Vt = np.r_[np.c_[np.zeros(3), ring], np.c_[np.ones(3), ring]]
    Ft = np.array([[0, 2, 1], [3, 4, 5]] + [[i, (i + 1) % 3, 3 + (i + 1) % 3] for i in range(3)]
                  + [[i, 3 + (i + 1) % 3, 3 + i] for i in range(3)])
    index = SurfaceIndex(Vt, Ft)
    mids = 0.5 * (ring + np.roll(ring, -1, axis=0))  # the middle of each side wall's cross-section
    X = np.c_[[0.5, 0.5, 0.5], mids] + [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 1e-3, 0.0]]
    n = np.cross(*_face_planes(index, X, np.array([[0, 1, 2]]), 1.0)[0])
    assert abs(np.linalg.norm(n) - 1) < 1e-12
    assert np.allclose(n, _scan_normals(index, X.mean(axis=0)[None])[1][0], atol=1e-12)


def test_fixed_face_planes_sum_the_registration_and_the_scan_normals():
    """The fixed plane of issue 12's eighth round: a patch tilted by ``z = 1 + 0.1 (x - 0.5)`` over
    the top of a box (scan normal +z) gets, on every face, the normalised sum of its own unit
    normal (-0.1, 0, 1)/|.| and +z.  A face marked flipped, and one turned against the scan but
    not marked, are left out of the registration's normal: both get their neighbours' (the
    flat patch's +z, summed with the scan's +z: +z).  With ``sign`` -1 no face points along the
    scan's turned normal, and every plane is the scan's corners' mean alone, -z."""
    from estopmotion.closest import SurfaceIndex
    from estopmotion.register.unfold import _fixed_face_planes

    Vt, Ft = _box_scan()
    index = SurfaceIndex(Vt, Ft)
    V, F = _grid(5)
    X = np.c_[0.3 + 0.4 * V[:, :2], np.ones(len(V))]
    T = X.copy()
    T[:, 2] += 0.1 * (T[:, 0] - 0.5)
    B = _fixed_face_planes(index, T, F, 1.0, np.zeros(len(F), dtype=bool))
    nm = np.array([-0.1, 0.0, 1.0]) / np.hypot(0.1, 1.0)
    want = (nm + [0, 0, 1]) / np.linalg.norm(nm + [0, 0, 1])
    assert np.allclose(np.cross(B[:, 0], B[:, 1]), want[None], atol=1e-12)
    assert np.allclose(np.einsum("fij,fkj->fik", B, B), np.eye(2)[None], atol=1e-12)
    G = F.copy()
    G[5] = G[5, ::-1]  # turned against the scan, not marked
    marked = np.zeros(len(F), dtype=bool)
    marked[20] = True
    G[20] = G[20, ::-1]  # turned and marked flipped
    B = _fixed_face_planes(index, X, G, 1.0, marked)
    assert np.allclose(np.cross(B[:, 0], B[:, 1]), [[0, 0, 1]], atol=1e-12)
    B = _fixed_face_planes(index, T, F, -1.0, np.zeros(len(F), dtype=bool))  # no face along the turned scan
    assert np.allclose(np.cross(B[:, 0], B[:, 1]), [[0, 0, -1]], atol=1e-12)


def test_untangle_region_with_fixed_planes_opens_the_in_plane_fold():
    """``planes="fixed"`` (one plane per face for the whole region) opens the pushed vertex of the
    in-plane test too, every vertex stays on z = 0; an unknown ``planes`` is refused."""
    from estopmotion.closest import SurfaceIndex
    from estopmotion.register.unfold import grow_rings, untangle_region

    V, F = _grid(16)
    c = 8 * 16 + 8
    W = _pushed(V, F, c, [2.2 / 15, 0, 0])
    from estopmotion.geometry import vertex_adjacency

    seed = np.zeros(len(V), dtype=bool)
    seed[F[flipped_faces(V, W, F)].ravel()] = True
    free = grow_rings(seed, vertex_adjacency(F, len(V)), 2)
    index = SurfaceIndex(V, F)
    out = untangle_region(V, W, F, free, index, planes="fixed")
    assert not flipped_faces(V, out, F).any() and np.abs(out[:, 2]).max() < 1e-12
    assert np.array_equal(out[~free], W[~free])
    with pytest.raises(ValueError):
        untangle_region(V, W, F, free, index, planes="template")

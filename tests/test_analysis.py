"""Character analysis (thesis 2.2): heuristic, overlap, motion, salient points, analyse()."""
from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest

from estopmotion.analysis import heuristic as H
from estopmotion.analysis.heuristic import AnimationClass, Part, Scale, ShapeMapping
from estopmotion.errors import OptionError

# ----------------------------------------------------------------------------------------
# heuristic (Table 2.2, equation 2.1, Table 2.5)


def _rounded_like_thesis(x: float, printed: float) -> bool:
    """Table 2.5 prints one or two decimals: equal after rounding to the printed precision."""
    decimals = len(repr(printed).split(".")[1]) if "." in repr(printed) else 0
    return round(x, decimals) == pytest.approx(printed)


def test_party_onion_reproduces_table_2_5():
    """Party Onion (Tables 2.3/2.4 -> Table 2.5: 4.92 / 6.5 / 6.2 / 6.3).

    Inputs: body 0.6 squash and stretch (3 small, 2 intermediate of 5 transitions),
    tentacle 0.3 furl/unfurl (2 intermediate, 3 large), eyes 0.1 translate (3 small,
    1 intermediate, 1 large).  Choices (module docstring of ``heuristic``): uniform covers
    small only, extrinsic small + intermediate, nonuniform/intrinsic all; K_features applies
    to every class; K = -1 for body and tentacle but +1 for the eyes: the text says -1 on every
    part, yet with -1 on all three no coverage reaches 6.5 / 6.3 and ours gives exactly 0.2
    less in every column (checked in the next test).  Everything then matches exactly.
    """
    cs = H.score_character(H.party_onion(), "Party Onion")
    for got, want in zip(cs.row(), H.TABLE_2_5["Party Onion"]):
        assert got == pytest.approx(want, abs=1e-9)
    assert cs.best_two == (ShapeMapping.NONUNIFORM, ShapeMapping.INTRINSIC)
    assert cs.dominant is AnimationClass.SQUASH_STRETCH
    assert cs.category == "C1"
    d = cs.to_dict()
    assert d["category"] == "C1" and d["scores"]["uniform"] == pytest.approx(4.92)
    assert any("C1" in line for line in d["explanation"])


def test_party_onion_literal_reading_is_0_2_below():
    """The text's literal reading (K = -1 on each part) gives 4.72 / 6.3 / 6.0 / 6.1."""
    cs = H.score_character(H.party_onion(literal=True), "Party Onion")
    want = np.array(H.TABLE_2_5["Party Onion"]) - 0.2
    assert np.allclose(cs.row(), want, atol=1e-9)


def test_coverage_is_the_only_one_reproducing_party_onion():
    """Search: per-class coverage (8 subsets of scales each) x K in {-1,0,1} per part, K alike
    for all classes: exactly one combination reproduces all four printed Party Onion values,
    and it is :data:`heuristic.COVERS` with K = (-1, -1, +1)."""
    parts = H.party_onion()
    subsets = [frozenset(c) for r in range(4) for c in itertools.combinations(H.SCALES, r)]
    target = H.TABLE_2_5["Party Onion"]
    found = []
    for K in itertools.product((-1, 0, 1), repeat=3):
        per_class = []
        for j, m in enumerate(H.MAPPINGS):
            ok = []
            for cov in subsets:
                s = sum(p.volume_ratio * (H.generic_score(p.animation_class, m)
                                          - sum(r for sc, r in p.sodef_ratios().items() if sc not in cov) + k)
                        for p, k in zip(parts, K))
                if _rounded_like_thesis(s, target[j]):
                    ok.append(cov)
            per_class.append(ok)
        if all(per_class):
            found.append((K, per_class))
    assert len(found) == 1
    K, per_class = found[0]
    assert K == (-1, -1, 1)
    assert [c for c in per_class] == [[H.COVERS[m]] for m in H.MAPPINGS]


def test_hellidropter_inferred_inputs_match_its_row():
    """Hellidropter's row (9.75 / 8 / 10 / 9): the thesis gives no inputs; one almost-rigid
    part with > 3 salient points and 1 intermediate of 4 transitions gives it exactly under
    the same choices (a consistency check, not a reproduction).  Plipa, Tick and Blob Fish
    cannot be reproduced: the thesis gives neither their parts nor their transitions."""
    cs = H.score_character(H.hellidropter_inferred(), "Hellidropter")
    assert np.allclose(cs.row(), H.TABLE_2_5["Hellidropter"], atol=1e-9)
    assert cs.best_two == (ShapeMapping.EXTRINSIC, ShapeMapping.UNIFORM)
    assert cs.category == "C2" and cs.dominant is AnimationClass.ROTATE


def test_table_2_2_and_taxonomy():
    assert len(H.GENERIC_SCORES) == 11 and set(H.GENERIC_SCORES) == set(AnimationClass)
    assert H.generic_score(AnimationClass.SQUASH_STRETCH, ShapeMapping.UNIFORM) == 6
    assert H.generic_score(AnimationClass.INFLATE_DEFLATE, ShapeMapping.INTRINSIC) == 8
    assert AnimationClass.FURL_UNFURL.group == "skeleton" and AnimationClass.FURL_UNFURL.family == "spline skeleton"
    assert AnimationClass.parse("squash and stretch") is AnimationClass.SQUASH_STRETCH
    assert AnimationClass.parse("furl_unfurl") is AnimationClass.FURL_UNFURL
    with pytest.raises(OptionError, match="unknown animation class"):
        AnimationClass.parse("wobble")


def test_scale_of_deformation_boundaries():
    assert H.scale_of_deformation(1.0) is Scale.SMALL
    assert H.scale_of_deformation(0.8) is Scale.SMALL
    assert H.scale_of_deformation(0.7999) is Scale.INTERMEDIATE
    assert H.scale_of_deformation(0.4) is Scale.INTERMEDIATE
    assert H.scale_of_deformation(0.39) is Scale.LARGE
    assert H.scale_of_deformation(0.0) is Scale.LARGE
    with pytest.raises(OptionError):
        H.scale_of_deformation(1.5)
    with pytest.raises(OptionError):
        H.scale_of_deformation(float("nan"))


def test_k_features_and_sodef():
    assert [H.k_features(n) for n in (0, 2, 3, 4, 10)] == [-1, -1, 0, 1, 1]
    p = Part.from_overlaps("x", 1.0, "rotate", [0.9, 0.5, 0.2, 0.95], salient_points=5)
    assert p.scales == (Scale.SMALL, Scale.INTERMEDIATE, Scale.LARGE, Scale.SMALL)
    assert p.w_sodef(ShapeMapping.UNIFORM) == pytest.approx(0.5)  # intermediate + large
    assert p.w_sodef(ShapeMapping.EXTRINSIC) == pytest.approx(0.25)  # large only
    assert p.w_sodef(ShapeMapping.INTRINSIC) == 0.0


def test_score_character_rejects_bad_volumes_and_reports_no_category():
    with pytest.raises(OptionError, match="add up to"):
        H.score_character([Part.from_counts("a", 0.5, "rotate", small=1)])
    with pytest.raises(OptionError, match="volume ratio"):
        Part.from_counts("a", 0.0, "rotate", small=1)
    with pytest.raises(OptionError, match="no frame transitions"):
        Part("a", 1.0, AnimationClass.ROTATE, ())
    # a small-bend skeleton with few features: best two nonuniform / intrinsic tie at 8-1 -> C1
    cs = H.score_character([Part.from_counts("arm", 1.0, "small bend", small=2, large=1, salient_points=1)])
    assert cs.best_two == (ShapeMapping.NONUNIFORM, ShapeMapping.INTRINSIC) and cs.category == "C1"
    assert any("tie" in line and "column order" in line for line in cs.explanation) is False
    # squash and stretch with only small transitions: nonuniform = extrinsic = intrinsic = 6;
    # the tie is broken by column order -> nonuniform + extrinsic, a pair with no category
    cs = H.score_character([Part.from_counts("blob", 1.0, "squash and stretch", small=3)])
    assert cs.best_two == (ShapeMapping.NONUNIFORM, ShapeMapping.EXTRINSIC) and cs.category is None
    assert any("tie" in line for line in cs.explanation) and any("no thesis category" in line for line in cs.explanation)
    # no dominant part: two halves
    cs = H.score_character([Part.from_counts("a", 0.5, "rotate", small=1), Part.from_counts("b", 0.5, "rotate", small=1)])
    assert cs.dominant is None and any("no dominant" in line for line in cs.explanation)


# ----------------------------------------------------------------------------------------
# overlap (thesis 2.2.1)

from conftest import as_mesh, cube, icosphere  # noqa: E402

from estopmotion.analysis import overlap as O  # noqa: E402
from estopmotion.errors import MeshError  # noqa: E402


def _lens_fraction(d: float) -> float:
    """Intersection of two unit balls at distance d over one ball: pi (4+d)(2-d)^2/12 / (4 pi/3)."""
    return (4 + d) * (2 - d) ** 2 / 16.0


def test_overlap_of_two_unit_spheres_is_the_lens():
    """Two unit icospheres (5 subdivisions, 20480 faces) at offset d = 0.5 and 1.2, no
    alignment: overlap = lens / ball = (4 + d)(2 - d)^2 / 16, within the polyhedral error."""
    V, F = icosphere(5)
    for d in (0.5, 1.2):
        r = O.measure_overlap(as_mesh(V, F, path="a.obj"), as_mesh(V + [d, 0, 0], F, path="b.obj"), align="none")
        assert r.overlap == pytest.approx(_lens_fraction(d), rel=2e-3)
        assert r.intersection_volume == pytest.approx(np.pi * (4 + d) * (2 - d) ** 2 / 12, rel=3e-3)
    assert r.scale_class is Scale.LARGE  # d = 1.2: 0.208


def test_overlap_of_a_box_and_its_translate_is_exact():
    V, F = cube(2.0)
    r = O.measure_overlap(as_mesh(V, F), as_mesh(V + [0.5, 0.3, 0.0], F), align="none")
    assert r.overlap == pytest.approx(1.5 * 1.7 * 2.0 / 8.0, abs=1e-12)
    assert r.source_volume == pytest.approx(8.0, abs=1e-12)
    assert r.scale_class is Scale.INTERMEDIATE  # 0.6375


def test_overlap_of_identical_meshes_is_one_and_icp_undoes_a_motion():
    from scipy.spatial.transform import Rotation

    V, F = icosphere(3)
    V = V * [1.5, 1.0, 0.6]  # an ellipsoid, so the principal axes are defined
    r = O.measure_overlap(as_mesh(V, F), as_mesh(V, F), align="none")
    assert r.overlap == pytest.approx(1.0, abs=1e-12) and r.scale_class is Scale.SMALL
    R = Rotation.from_euler("xyz", [30, -50, 110], degrees=True).as_matrix()
    W = 2.0 * V @ R.T + [3.0, -1.0, 0.5]
    r = O.measure_overlap(as_mesh(V, F), as_mesh(W, F))  # no landmarks: principal axes + ICP
    assert r.alignment.method == "principal axes + ICP"
    assert r.alignment.scale == pytest.approx(2.0, rel=1e-6)
    assert r.overlap == pytest.approx(1.0, abs=1e-6)
    # rigid alignment of a scaled copy: the source (in target units) is 1/8 of the target
    r = O.measure_overlap(as_mesh(2.0 * V, F), as_mesh(V, F), align="icp", scale=False)
    assert r.alignment.scale == pytest.approx(1.0) and r.overlap == pytest.approx(1 / 8, rel=1e-6)


def test_overlap_with_landmarks_uses_their_similarity():
    from estopmotion.landmarks import resolve_landmarks

    V, F = icosphere(3)
    V = V * [1.5, 1.0, 0.6]
    W = V + [10.0, 0.0, 0.0]
    idx = [0, 5, 40, 77]
    pairs = resolve_landmarks([{"source_vertex": i, "target_vertex": i} for i in idx], len(V), W)
    r = O.measure_overlap(as_mesh(V, F), as_mesh(W, F), pairs)
    assert r.alignment.method.startswith("landmarks") and r.overlap == pytest.approx(1.0, abs=1e-9)


def test_overlap_rejects_open_and_non_manifold_meshes(meshes):
    V, F = icosphere(2)
    with pytest.raises(MeshError, match=r"scan_open\.obj.*not closed.*estopmotion clean"):
        O.measure_overlap(as_mesh(V, F[:-3], path="scan_open.obj"), as_mesh(V, F), align="none")
    Vf, Ff = meshes.fin()
    with pytest.raises(MeshError, match=r"fin\.obj.*non-manifold.*estopmotion clean"):
        O.measure_overlap(as_mesh(V, F), as_mesh(Vf, Ff, path="fin.obj"), align="none")
    with pytest.raises(OptionError, match="align="):
        O.measure_overlap(as_mesh(V, F), as_mesh(V, F), align="sideways")


def test_solid_moments_of_a_box():
    """A 2 x 4 x 6 box: volume 48, centroid its centre, second moments V a^2 / 12 per axis."""
    V, F = cube(1.0)
    V = V * [2.0, 4.0, 6.0] + [1.0, 1.0, 1.0]
    vol, c, M = O.solid_moments(V, F)
    assert vol == pytest.approx(48.0)
    assert np.allclose(c, [2.0, 3.0, 4.0])
    assert np.allclose(M, np.diag([48 * 4 / 12, 48 * 16 / 12, 48 * 36 / 12]))


# ----------------------------------------------------------------------------------------
# motion: measurements -> animation class

from estopmotion.analysis import motion as Mo  # noqa: E402


def _bar(n_len: int = 16, n_round: int = 12, length: float = 8.0, radius: float = 0.5):
    """A closed capsule-free bar: a tube along x (length 8, radius 0.5) with fan caps."""
    import trimesh

    m = trimesh.creation.cylinder(radius=radius, height=length, sections=n_round)
    m = m.subdivide_to_size(length / n_len)
    V = np.asarray(m.vertices)[:, [2, 1, 0]]  # axis along x
    F = np.asarray(m.faces)[:, [0, 2, 1]]  # the axis swap mirrors: keep outward orientation
    return V, F


def test_motion_rigid_rotation_is_rotate():
    from scipy.spatial.transform import Rotation

    V, F = icosphere(3)
    V = V * [1.4, 1.0, 0.8]
    R = Rotation.from_euler("zyx", [40, 10, -20], degrees=True).as_matrix()
    (pm,) = Mo.measure_motion(V, V @ R.T + [0.3, 0, 0], F)
    assert pm.animation_class is AnimationClass.ROTATE
    assert pm.rigid_residual < 1e-9 and pm.closed and pm.volume_ratio == pytest.approx(1.0)
    assert pm.rotation_deg == pytest.approx(np.degrees(Rotation.from_matrix(R).magnitude()))
    assert pm.bend_deg < 1e-6


def test_motion_translation_and_scale():
    V, F = icosphere(3)
    parts = (V[:, 0] > 0).astype(int)
    W = V.copy()
    W[parts == 1] += [0.5, 0.2, 0.0]  # the right half slides; the left half stays
    pms = Mo.measure_motion(V, W, F, parts, names={0: "left", 1: "right"})
    assert [p.name for p in pms] == ["left", "right"]
    assert all(p.animation_class is AnimationClass.TRANSLATE for p in pms)
    assert pms[0].travel == 0.0 and pms[1].travel > 0.1 and not pms[1].closed
    (pm,) = Mo.measure_motion(V, 1.3 * V, F)
    assert pm.animation_class is AnimationClass.SCALE
    assert pm.scale == pytest.approx(1.3) and pm.volume_ratio == pytest.approx(1.3 ** 3)
    assert np.allclose(pm.stretches, 1.3)


def test_motion_volume_preserving_squash_is_squash_and_stretch():
    """z scaled by 0.7, x and y by 1/sqrt(0.7): det = 1, so the polyhedral volume is kept
    exactly; stretches 1/sqrt(0.7) (twice) and 0.7; an affine map, so no bending."""
    V, F = icosphere(3)
    A = np.diag([1 / np.sqrt(0.7), 1 / np.sqrt(0.7), 0.7])
    (pm,) = Mo.measure_motion(V, V @ A.T, F)
    assert pm.animation_class is AnimationClass.SQUASH_STRETCH
    assert pm.volume_ratio == pytest.approx(1.0, abs=1e-12)
    assert np.allclose(pm.stretches, [1 / np.sqrt(0.7), 1 / np.sqrt(0.7), 0.7])
    assert pm.affine_residual < 1e-12  # affine: not a bend, although the faces tilt
    # inflate: isotropic would be a scale; inflating one half more is not affine-exact
    (pm,) = Mo.measure_motion(V, V @ np.diag([1.25, 1.25, 1.0]).T, F)
    assert pm.animation_class is AnimationClass.INFLATE_DEFLATE
    (pm,) = Mo.measure_motion(V, V @ np.diag([1.0, 1.0, 1.4]).T, F)
    assert pm.animation_class is AnimationClass.PROTRACT_RETRACT


def test_motion_bent_bar_is_a_skeleton_bend():
    """A bar bent 90 degrees about z, smooth weights over its middle (rig_rotate): the
    non-affine rotation range is about the bend angle, about z; 25 degrees is a small bend."""
    from estopmotion.interpolate import rig_rotate, smooth_weights

    V, F = _bar()
    w = smooth_weights(V[:, 0], -1.5, 1.5)
    (pm,) = Mo.measure_motion(V, rig_rotate(V, [0, 0, 0], [0, 0, 1], w, 90.0), F)
    assert pm.animation_class.group == "skeleton"
    assert pm.animation_class is AnimationClass.LARGE_BEND
    assert pm.net_bend_deg == pytest.approx(90.0, abs=3.0)  # end to end
    assert pm.bend_deg >= 88.0  # faces in the joint shear past the end's 90 degrees
    assert pm.bend_axis[2] > 0.95 and pm.bend_turns == 0
    (pm,) = Mo.measure_motion(V, rig_rotate(V, [0, 0, 0], [0, 0, 1], w, 25.0), F)
    assert pm.animation_class is AnimationClass.SMALL_BEND and pm.net_bend_deg == pytest.approx(25.0, abs=1.0)
    (pm,) = Mo.measure_motion(V, rig_rotate(V, [0, 0, 0], [0, 0, 1], w, 200.0), F)
    assert pm.animation_class is AnimationClass.FURL_UNFURL


def test_motion_sine_wave_is_harmonic():
    """The bar displaced sideways by 0.6 sin(3 pi x / 8): 1.5 periods, the face rotations go
    back and forth along the bar (3 turning points), end to end it does not turn."""
    V, F = _bar()
    W = V.copy()
    W[:, 1] += 0.6 * np.sin(2 * np.pi * V[:, 0] / 8 * 1.5)
    (pm,) = Mo.measure_motion(V, W, F)
    assert pm.animation_class is AnimationClass.HARMONIC and pm.bend_turns >= 2


def test_motion_faces_turning_about_every_axis_are_not_a_skeleton_bend():
    """A sphere under a smooth swirl ``(sin 3y, sin 3z, sin 3x) / 10``: faces turn 25 degrees
    about every axis (axis share ~1/3, below 2/3) with the volume kept within 0.2 %: a shape
    deformation (squash and stretch), although its rotation range and affine residual would
    pass as a bend; the bar bent about z alone has share ~1 and stays a skeleton bend."""
    from estopmotion.interpolate import rig_rotate, smooth_weights

    V, F = icosphere(3)
    W = V + 0.1 * np.c_[np.sin(3 * V[:, 1]), np.sin(3 * V[:, 2]), np.sin(3 * V[:, 0])]
    (pm,) = Mo.measure_motion(V, W, F)
    assert pm.bend_deg > Mo.BEND_DEG and pm.affine_residual > Mo.AFFINE_TOL
    assert pm.volume_ratio == pytest.approx(1.0, abs=0.005)
    assert pm.bend_axis_share < 0.45
    assert pm.animation_class is AnimationClass.SQUASH_STRETCH and "every axis" in " ".join(pm.reasons)
    Vb, Fb = _bar()
    (pm,) = Mo.measure_motion(Vb, rig_rotate(Vb, [0, 0, 0], [0, 0, 1], smooth_weights(Vb[:, 0], -1.5, 1.5), 60.0), Fb)
    assert pm.bend_axis_share > 0.95 and pm.animation_class.group == "skeleton"
    assert Mo.axis_share((1.0, 1.0, 1.0)) == pytest.approx(1 / 3) and Mo.axis_share((0.0, 0.0, 5.0)) == 1.0
    assert Mo.axis_share((2.0, 2.0, 3.0), noise_var=2.0) == 1.0  # only one axis above the noise


def _slid(V, F, W, rms, seed=1):
    """``W`` with every vertex slid along the surface (tangential Gaussian offsets of RMS ``rms``):
    what a registration's correspondence does on a coarse scan."""
    from estopmotion.geometry import vertex_normals

    N = vertex_normals(W, F)
    g = np.random.default_rng(seed).normal(size=W.shape)
    g -= (g * N).sum(1)[:, None] * N
    return W + g * rms / np.sqrt((g ** 2).sum(1).mean())


def test_motion_correspondence_noise_raises_the_tolerances():
    """A rigid turn seen through correspondences that slide by 4 % of the size is not rigid
    under the exact-correspondence tolerances, and is *rotate* once that noise is given; a
    volume-keeping squash seen through the same noise stays a squash."""
    from scipy.spatial.transform import Rotation

    V, F = icosphere(3)
    R = Rotation.from_euler("zyx", [30, 10, 0], degrees=True).as_matrix()
    W = _slid(V, F, V @ R.T, 0.04)
    (exact,) = Mo.measure_motion(V, W, F)
    assert exact.rigid_residual > Mo.RIGID_TOL and exact.animation_class is not AnimationClass.ROTATE
    (noisy,) = Mo.measure_motion(V, W, F, noise=0.04)
    assert noisy.animation_class is AnimationClass.ROTATE and noisy.tolerances["rigid"] > noisy.rigid_residual
    assert noisy.rotation_deg == pytest.approx(np.degrees(Rotation.from_matrix(R).magnitude()), abs=1.0)
    assert noisy.to_dict()["noise"] == 0.04 and "correspondence noise" in noisy.reasons[0]
    A = np.diag([1 / np.sqrt(0.7), 1 / np.sqrt(0.7), 0.7])
    (sq,) = Mo.measure_motion(V, _slid(V, F, V @ A.T, 0.04), F, noise=0.04)
    assert sq.animation_class is AnimationClass.SQUASH_STRETCH


def test_sampling_resolution_of_an_equilateral_grid():
    """sqrt(area / (2 pi n)): 0.371 of the edge on a regular triangle grid (every vertex an
    equal disk of the surface)."""
    h, k = 0.1, 60
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    V = np.c_[(i + 0.5 * (j % 2)).ravel() * h, j.ravel() * h * np.sqrt(3) / 2, np.zeros(k * k)]
    F = []
    for a in range(k - 1):
        for b in range(k - 1):
            p, q, r, s = a * k + b, (a + 1) * k + b, a * k + b + 1, (a + 1) * k + b + 1
            F += [[p, q, r], [q, s, r]] if b % 2 == 0 else [[p, q, s], [p, s, r]]
    assert Mo.sampling_resolution(V, np.array(F)) == pytest.approx(np.sqrt(np.sqrt(3) / (4 * np.pi)) * h, rel=0.04)


def test_motion_rejects_mismatched_poses():
    V, F = icosphere(1)
    with pytest.raises(MeshError, match="same vertices"):
        Mo.measure_motion(V, V[:-1], F)
    with pytest.raises(OptionError, match="one id per vertex"):
        Mo.measure_motion(V, V, F, np.zeros(3))


# ----------------------------------------------------------------------------------------
# salient points

from estopmotion.analysis import salient as Sa  # noqa: E402


def _subdivided(mesh, size):
    m = mesh.subdivide_to_size(size)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def test_salient_points_of_cube_sphere_capsule():
    """A cube has 8 corners (angle defect pi/2 each), a sphere none (its defect spreads
    thin), a long capsule (length 6, radius 0.5) two extremities (AGD ratio ~1.6)."""
    import trimesh

    V, F = _subdivided(trimesh.creation.box(), 0.1)
    sp_ = Sa.salient_points(V, F)
    assert sp_.count == 8 and set(sp_.kinds) <= {"curvature", "extremity"}
    assert np.allclose(np.abs(V[sp_.vertices]), 0.5)  # exactly the corners
    assert np.allclose(Sa.angle_defects(V, F)[sp_.vertices], np.pi / 2)
    V, F = icosphere(4)
    assert Sa.salient_points(V, F).count == 0
    V, F = _subdivided(trimesh.creation.capsule(height=5, radius=0.5, count=[24, 24]), 0.3)
    sp_ = Sa.salient_points(V, F)
    assert sp_.count == 2 and sp_.kinds == ("extremity", "extremity")
    assert np.allclose(np.sort(np.abs(V[sp_.vertices, 2])), [3.0, 3.0], atol=0.3)  # the tips
    parts = (V[:, 2] > 0).astype(int)
    assert Sa.salient_points(V, F, parts).per_part == {0: 1, 1: 1}


def test_angle_defects_sum_to_gauss_bonnet():
    V, F = icosphere(3)
    assert Sa.angle_defects(V, F).sum() == pytest.approx(4 * np.pi)


def test_curvature_points_ball_sums():
    """A cube corner's ball holds its pi/2 once (the centre is in its own ball); the sums
    are the same when formed in chunks."""
    import trimesh

    V, F = _subdivided(trimesh.creation.box(), 0.1)
    cand, sums = Sa.curvature_points(V, F, 0.05)
    assert len(cand) == 8 and np.allclose(sums, np.pi / 2)
    old = Sa.BALL_CHUNK
    try:
        Sa.BALL_CHUNK = 7
        cand2, sums2 = Sa.curvature_points(V, F, 0.05)
    finally:
        Sa.BALL_CHUNK = old
    assert np.array_equal(np.sort(cand), np.sort(cand2)) and np.allclose(np.sort(sums), np.sort(sums2))


def test_average_geodesic_distance_on_a_sphere():
    """Mean great-circle distance on the unit sphere is pi / 2 from every point; edge-graph
    paths are a little longer (zig-zag), within 8 %, and the spread over vertices is small."""
    V, F = icosphere(4)
    a = Sa.average_geodesic_distance(V, F)
    assert np.median(a) == pytest.approx(np.pi / 2, rel=0.08) and a.max() / a.min() < 1.1


# ----------------------------------------------------------------------------------------
# analyse(): everything together

import json  # noqa: E402

from estopmotion.analysis import analyse  # noqa: E402


def test_analyse_body_and_a_moving_eye():
    """A body (unit ball) and an eye (ball of radius 0.4 above it, a separate closed
    component); in the third pose the eye slides 0.6 sideways.  Aligned by landmarks on the
    body: the body's overlap stays 1 and the eye's is the lens of two balls of radius 0.4 at
    distance 0.6, (4 + 1.5)(2 - 1.5)^2 / 16 = 0.086 (d / r = 1.5) -> large.  Volume ratios:
    0.4^3 / (1 + 0.4^3) = 0.060 for the eye (grid estimate)."""
    from estopmotion.landmarks import resolve_landmarks

    Vb, Fb = icosphere(3)
    Ve, Fe = icosphere(3, radius=0.4)
    V = np.vstack([Vb, Ve + [0.0, 0.0, 1.6]])
    F = np.vstack([Fb, Fe + len(Vb)])
    parts = {"body": np.arange(len(Vb)), "eye": np.arange(len(Vb), len(V))}
    W = V.copy()
    W[len(Vb):] += [0.6, 0.0, 0.0]
    lm = resolve_landmarks([{"source_vertex": i, "target_vertex": i} for i in (0, 7, 50, 200, 400)], len(V), V)
    poses = [as_mesh(V, F, path="p0.obj"), as_mesh(V, F, path="p1.obj"), as_mesh(W, F, path="p2.obj")]
    a = analyse(poses, pairs=[(0, 1, lm), (1, 2, lm)], parts=parts, name="eyeball")
    assert a.volume_ratios[1] == pytest.approx(0.4 ** 3 / (1 + 0.4 ** 3), abs=0.01)
    t01, t12 = a.transitions
    assert t01.overlap.overlap == pytest.approx(1.0, abs=1e-9) and t01.part_overlaps == {0: 1.0, 1: 1.0}
    assert t12.part_overlaps[0] == pytest.approx(1.0)
    assert t12.part_overlaps[1] == pytest.approx((4 + 1.5) * 0.5 ** 2 / 16, abs=0.03)
    mot = {m.name: m for m in t12.motions}
    assert mot["eye"].animation_class is AnimationClass.TRANSLATE and mot["body"].travel == 0.0
    eye = next(p for p in a.parts if p.name == "eye")
    assert eye.scales == (Scale.SMALL, Scale.LARGE) and eye.animation_class is AnimationClass.TRANSLATE
    assert a.score is not None and a.score.dominant is AnimationClass.TRANSLATE and a.score.category == "C2"
    d = a.to_dict()
    json.dumps(d)  # JSON-ready
    assert d["transitions"][1]["part_overlaps"]["eye"] < 0.4 and d["parts"]["eye"]["volume_ratio"] < 0.1


def test_analyse_without_shared_connectivity_needs_classes():
    V, F = icosphere(3)
    V2, F2 = icosphere(2)
    a = analyse([as_mesh(V, F), as_mesh(V2 * 1.02, F2)])
    assert a.score is None and any("classes=" in n for n in a.notes)
    assert a.transitions[0].motions is None and a.transitions[0].overlap.overlap > 0.95
    a = analyse([as_mesh(V, F), as_mesh(V2 * 1.02, F2)], classes={"whole": "rotate"})
    assert a.score.category == "C2" and a.parts[0].scales == (Scale.SMALL,)
    with pytest.raises(OptionError, match="at least two"):
        analyse([as_mesh(V, F)])


def test_analyse_noise_per_pose_reaches_the_motions():
    """A pose registered onto a coarse scan (``noise``) and the template itself (0): the
    transition's motion uses their hypot; a wrong count is refused before any work."""
    from scipy.spatial.transform import Rotation

    V, F = icosphere(3)
    R = Rotation.from_euler("z", 25, degrees=True).as_matrix()
    W = _slid(V, F, V @ R.T, 0.04)
    plain = analyse([as_mesh(V, F), as_mesh(W, F)], grid=12)  # coarse grid: the motion is what is tested
    given = analyse([as_mesh(V, F), as_mesh(W, F)], noise=[0.0, 0.04], grid=12)
    assert plain.transitions[0].motions[0].animation_class is not AnimationClass.ROTATE
    (m,) = given.transitions[0].motions
    assert m.animation_class is AnimationClass.ROTATE and m.noise == pytest.approx(0.04)
    with pytest.raises(OptionError, match="one finite length"):
        analyse([as_mesh(V, F), as_mesh(W, F)], noise=[0.0, 0.01, 0.02])


# ----------------------------------------------------------------------------------------
# measured on real poses (numbers recorded in docs/benchmarks.md, "Character analysis")

DEMO = Path(__file__).resolve().parents[1] / "src" / "estopmotion" / "data" / "demo"


def test_overlap_demo_template_to_straight_pose_through_landmarks():
    """The demo's template vs its re-scanned rest pose (pose_1) through the shipped landmark
    file: the same shape remeshed and moved, so the overlap is nearly 1 (measured 0.9918)."""
    from estopmotion.io import load_mesh

    r = O.measure_overlap(load_mesh(DEMO / "template.obj"), load_mesh(DEMO / "pose_1.obj"),
                          DEMO / "template_to_pose_1.landmarks.json")
    assert r.alignment.method == "landmarks (14 pairs)"
    assert r.overlap == pytest.approx(0.9918, abs=0.002) and r.scale_class is Scale.SMALL


def test_overlap_hellidropter_scans(thesis_scans):
    """The thesis' own Hellidropter scans (closed as shipped), no landmarks: 0.887, small."""
    from estopmotion.io import load_mesh

    r = O.measure_overlap(load_mesh(thesis_scans / "Hellidropter1.obj"), load_mesh(thesis_scans / "Hellidropter2.obj"))
    assert r.overlap == pytest.approx(0.887, abs=0.01) and r.scale_class is Scale.SMALL


def test_overlap_refuses_the_raw_rob_scan(thesis_scans):
    from estopmotion.io import load_mesh

    rob = load_mesh(thesis_scans / "Rob_Obj_Frame2_LowRes.obj")
    with pytest.raises(MeshError, match=r"Rob_Obj_Frame2_LowRes\.obj.*estopmotion clean"):
        O.measure_overlap(rob, rob)


def test_motion_bend_that_grows_the_volume_is_not_a_skeleton():
    """A bent bar that also inflates by 20 % (radius x sqrt(1.2)) is non-rigid, not a bend:
    bending about joints keeps the volume (ISOMETRY_TOL)."""
    from estopmotion.interpolate import rig_rotate, smooth_weights

    V, F = _bar()
    W = V * [1.0, np.sqrt(1.2), np.sqrt(1.2)]
    W = rig_rotate(W, [0, 0, 0], [0, 0, 1], smooth_weights(V[:, 0], -1.5, 1.5), 60.0)
    (pm,) = Mo.measure_motion(V, W, F)
    assert pm.volume_ratio == pytest.approx(1.2, abs=0.02) and pm.bend_deg >= Mo.BEND_DEG
    assert pm.animation_class is AnimationClass.INFLATE_DEFLATE


def test_registration_noise_is_each_scans_resolution_in_the_aligned_frame():
    """The analyse stage's noise per pose: the scan's sampling resolution times the align
    scale, and 0 for a pose that is the template itself (kept identity pose)."""
    from estopmotion.analysis.motion import sampling_resolution
    from estopmotion.pipeline.analyse import registration_noise

    V, F = icosphere(3)
    V2, F2 = icosphere(1)
    tpl = as_mesh(V, F)
    products = {"template": tpl, "scans": [tpl, as_mesh(2.0 * V2, F2)],
                "registered": [{"V": V.copy()}, {"V": 2.0 * V}],
                "fits": [{"scale": 1.0}, {"scale": 0.5}]}
    noise = registration_noise(products)
    assert noise[0] == 0.0
    assert noise[1] == pytest.approx(0.5 * sampling_resolution(2.0 * V2, F2))
    assert noise[1] == pytest.approx(sampling_resolution(V2, F2))  # a length: scales with the mesh

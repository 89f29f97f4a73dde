"""Suggested pairs, dense correspondences and their NRICP term: closed-form facts.

The shape is the bundled demo fish (2k vertices; asymmetric enough along its length, mirror
symmetric left/right, which the suggestions must not confuse), rotated, scaled, moved and
isotropically remeshed, so that the truth of every pair is known: the rotated template vertex.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from estopmotion.cli import main
from estopmotion.io import load_mesh

DEMO = Path(__file__).resolve().parents[1] / "src" / "estopmotion" / "data" / "demo"
ROT = Rotation.from_euler("xyz", [35, -60, 20], degrees=True).as_matrix()
SCALE, SHIFT = 1.7, np.array([3.0, -1.0, 0.5])


@pytest.fixture(scope="module")
def moved_pair():
    """(template, scan, truth): the scan is the template rotated/scaled/moved and remeshed (own triangles)."""
    pymeshlab = pytest.importorskip("pymeshlab")
    t = load_mesh(DEMO / "template.obj")
    Vm = SCALE * t.V @ ROT.T + SHIFT
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(Vm, t.F))
    ms.meshing_isotropic_explicit_remeshing(iterations=4, targetlen=pymeshlab.PercentageValue(1.2))
    m = ms.current_mesh()
    return t, (np.asarray(m.vertex_matrix(), float), np.asarray(m.face_matrix(), np.int64)), Vm


def test_suggestions_follow_the_known_rotation(moved_pair):
    from estopmotion.correspond import suggest_pairs
    from estopmotion.transforms import decompose_similarity

    t, (Vs, Fs), Vm = moved_pair
    sg = suggest_pairs(t.V, t.F, Vs, Fs)
    assert len(sg) >= 10
    diag = np.linalg.norm(Vs.max(0) - Vs.min(0))
    err = np.linalg.norm(sg.target_point - Vm[sg.source_vertex], axis=1) / diag
    assert np.median(err) < 0.02  # on the scan within 2 % of the diagonal from the truth
    s, R, _ = decompose_similarity(sg.transform)
    angle = np.degrees(np.arccos(np.clip((np.trace(R.T @ ROT) - 1) / 2, -1, 1)))
    assert angle < 3.0 and abs(s / SCALE - 1) < 0.03  # not the mirror image: the known rotation
    assert ((sg.confidence >= 0) & (sg.confidence <= 1)).all()
    assert (np.diff(sg.confidence[np.array(sg.kind) == "salient"]) <= 1e-12).all()  # most confident first


def test_dense_correspondence_of_a_moved_copy_is_near_the_truth(moved_pair):
    from estopmotion.dense import dense_correspondence
    from estopmotion.landmarks import farthest_point_sample

    t, (Vs, Fs), Vm = moved_pair
    li = farthest_point_sample(t.V, 12)
    dc = dense_correspondence(t.V, t.F, Vs, Fs, li, Vm[li])
    diag = np.linalg.norm(Vs.max(0) - Vs.min(0))
    err = np.linalg.norm(dc.points - Vm, axis=1) / diag
    # an isometry: every vertex's geodesic coordinates are kept, up to the remeshing (edge 1.2 %)
    assert np.median(err) < 0.015 and np.mean(err < 0.03) > 0.9
    assert dc.confidence.shape == (len(t.V),) and ((dc.confidence >= 0) & (dc.confidence <= 1)).all()


def test_dense_term_with_exact_matches_lowers_the_error(monkeypatch):
    """Demo pose 2 (tail bent 40 degrees, squashed) from only 4 landmarks: with exact dense
    matches as the extra term the ground-truth error drops; with dense_weight 0 nothing changes."""
    from estopmotion.dense import DenseCorrespondence
    from estopmotion.register import NricpOptions, register
    from estopmotion.register import dense_term

    t = load_mesh(DEMO / "template.obj")
    s = load_mesh(DEMO / "pose_2.obj")
    gt = np.load(DEMO / "pose_2.gt.npy")
    li = np.array([0, 500, 1000, 1500])
    captured = {}

    def exact(V0, F, Vt, Ft, src, tgt):
        # the truth in the unit box the term works in: the target's box maps scan units linearly
        lo, hi = s.V.min(0), s.V.max(0)
        c, sc = (lo + hi) / 2, 1.0 / float((hi - lo).max())
        captured["n"] = len(V0)
        return DenseCorrespondence((gt - c) * sc, np.zeros(len(gt), np.int64), np.ones(len(gt)))

    monkeypatch.setattr(dense_term, "correspondences", exact)
    diag = np.linalg.norm(s.V.max(0) - s.V.min(0))
    errs = {}
    for w in (0.0, 1.0):
        r = register(t.V, t.F, s.V, s.F, li, gt[li], options=NricpOptions(dense_weight=w), compute_metrics=False)
        errs[w] = np.linalg.norm(r.V - gt, axis=1).mean() / diag
    assert captured["n"] == len(t.V)
    assert errs[1.0] < 0.75 * errs[0.0]


def test_default_options_never_build_the_dense_term(monkeypatch):
    from estopmotion.register import NricpOptions
    from estopmotion.register import nricp

    state = type("S", (), {"options": NricpOptions()})()
    assert nricp.EXTRA_TERMS["dense"](state) is None


def test_cli_suggest_writes_pairs_with_confidence(tmp_path, moved_pair):
    from estopmotion.io import save_mesh
    from estopmotion.landmarks import load_landmarks
    from estopmotion.mesh import Mesh

    t, (Vs, Fs), _ = moved_pair
    scan = tmp_path / "scan.obj"
    save_mesh(Mesh(Vs, Fs), scan)
    out = tmp_path / "s.json"
    assert main(["landmarks", "suggest", str(DEMO / "template.obj"), str(scan), "--out", str(out), "--count", "8"]) == 0
    data = json.loads(out.read_text())
    assert len(data["pairs"]) == 8 and all(0 <= p["confidence"] <= 1 for p in data["pairs"])
    lp = load_landmarks(out, t.n_vertices, Vs)  # the confidence field is accepted and ignored
    assert len(lp) == 8


@pytest.mark.parametrize("args, needle", [
    (["--count", "-3"], "count must be"),
    (["--count", "x"], "is not a valid integer"),
    (["--stability", "2"], "stability must be"),
])
def test_cli_suggest_bad_input_is_one_error_line(tmp_path, capsys, args, needle):
    out = tmp_path / "s.json"
    code = main(["landmarks", "suggest", str(DEMO / "template.obj"), str(DEMO / "pose_1.obj"), "--out", str(out),
                 *args])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("error:") and needle in err[0]
    assert not out.exists()


def test_cli_suggest_missing_scan_and_bad_out(tmp_path, capsys):
    code = main(["landmarks", "suggest", str(DEMO / "template.obj"), str(tmp_path / "none.obj"),
                 "--out", str(tmp_path / "s.json")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "none.obj" in err[0]
    code = main(["landmarks", "suggest", str(DEMO / "template.obj"), str(DEMO / "pose_1.obj"),
                 "--out", str(DEMO / "pose_1.obj")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("error:")
    assert not (tmp_path / "s.json").exists()


def test_cli_suggest_on_a_too_small_scan_names_it(tmp_path, capsys):
    from conftest import icosphere

    from estopmotion.io import save_mesh
    from estopmotion.mesh import Mesh

    small = tmp_path / "small.obj"
    save_mesh(Mesh(*icosphere(1)), small)  # 42 vertices
    out = tmp_path / "s.json"
    code = main(["landmarks", "suggest", str(DEMO / "template.obj"), str(small), "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "small.obj" in err[0] and "too few" in err[0]
    assert not out.exists()


def test_functional_map_of_the_identity_is_the_identity():
    """On one mesh, the identity point map pulls every eigenfunction back to itself: C = I, and
    C = I maps every vertex to itself (both directions)."""
    from estopmotion.dense import functional_map, inverse_point_map, laplacian_eigenpairs, point_map

    t = load_mesh(DEMO / "template.obj")
    _, phi, mass = laplacian_eigenpairs(t.V, t.F, 20)
    assert np.allclose(phi.T @ (mass[:, None] * phi), np.eye(20), atol=1e-6)  # mass-orthonormal
    C = functional_map(phi, phi, np.arange(len(t.V)))
    assert np.allclose(C, np.eye(20), atol=1e-8)
    T, r = point_map(phi, phi, C)
    assert (T == np.arange(len(t.V))).all() and r.max() < 1e-3 * np.linalg.norm(phi, axis=1).mean()  # float32 round-off
    assert (inverse_point_map(phi, phi, C) == np.arange(len(t.V))).all()


def test_zoomout_repairs_a_coarse_seed_on_a_moved_copy(moved_pair):
    """A remeshed, rotated copy from 4 pairs: the geodesic-coordinate seed is loose far from
    them; ZoomOut makes the map closer to the truth, and its confident matches closer still."""
    from estopmotion.dense import dense_correspondence
    from estopmotion.landmarks import farthest_point_sample

    t, (Vs, Fs), Vm = moved_pair
    diag = np.linalg.norm(Vs.max(0) - Vs.min(0))
    li = farthest_point_sample(t.V, 4)
    seed = dense_correspondence(t.V, t.F, Vs, Fs, li, Vm[li], method="geodesic")
    dc = dense_correspondence(t.V, t.F, Vs, Fs, li, Vm[li], method="zoomout")
    e_seed = np.linalg.norm(seed.points - Vm, axis=1) / diag
    e_map = np.linalg.norm(dc.points - Vm, axis=1) / diag
    assert e_map.mean() < 0.9 * e_seed.mean() and np.mean(e_map < 0.02) > 0.9
    good = dc.confidence > 0.5
    assert good.mean() > 0.3 and e_map[good].mean() <= e_map.mean()
    assert ((dc.confidence >= 0) & (dc.confidence <= 1)).all()
    assert np.allclose(dc.points, Vs[dc.target_vertex])


def test_suggestions_fill_with_the_map_and_validate_the_method(moved_pair):
    from estopmotion.correspond import SuggestOptions, suggest_pairs
    from estopmotion.errors import OptionError

    t, (Vs, Fs), Vm = moved_pair
    diag = np.linalg.norm(Vs.max(0) - Vs.min(0))
    sg = suggest_pairs(t.V, t.F, Vs, Fs, SuggestOptions(count=15, fill_method="zoomout"))
    dense = np.array(sg.kind) == "dense"
    assert len(sg) == 15 and dense.any()
    err = np.linalg.norm(sg.target_point - Vm[sg.source_vertex], axis=1) / diag
    assert np.mean(err[dense] < 0.02) >= 0.8  # map matches land on the true spot
    assert len(set(sg.source_vertex.tolist())) == 15 and len(set(sg.target_vertex.tolist())) == 15
    assert sg.confidence[dense].max() <= sg.confidence[~dense].min() + 1e-12  # listed after the salient ones
    with pytest.raises(OptionError, match="fill_method"):
        SuggestOptions(fill_method="magic").validate()


def test_leave_one_out_maps_move_the_matches_a_wrong_pair_decides(moved_pair):
    """Seed pairs all right: leaving any one out barely moves the map's matches (they are
    decided by the whole seed), and the matches that stay put are at least as accurate as the
    rest.  One pair wrong: the map follows it near its end, and leaving it out moves those
    matches, so the spread grows.  The functional map read on a subset of rows gives those
    rows of ZoomOut's point map."""
    from estopmotion.dense import (leave_one_out_maps, point_map, seed_spread, spectral_shape, zoomout,
                                   zoomout_functional_map, zoomout_matches)
    from estopmotion.landmarks import farthest_point_sample

    t, (Vs, Fs), Vm = moved_pair
    SA, SB = spectral_shape(t.V, t.F), spectral_shape(Vs, Fs)
    li = farthest_point_sample(t.V, 6)
    tv = np.argmin(np.linalg.norm(Vs[None] - Vm[li][:, None], axis=2), axis=1)
    rows = np.arange(0, len(t.V), 7)

    mm = zoomout_matches(SA, SB, li, tv)
    good = seed_spread(SA, SB, leave_one_out_maps(SA, SB, li, tv), mm.target_vertex, rows)
    err = np.linalg.norm(Vs[mm.target_vertex[rows]] - Vm[rows], axis=1) / SB.diag
    assert np.median(good) < 0.01 and err[good < 0.015].mean() <= err.mean() + 1e-12

    bad = tv.copy()
    bad[0] = int(np.argmax(np.linalg.norm(Vs - Vs[tv[0]], axis=1)))  # the far end of the scan
    mb = zoomout_matches(SA, SB, li, bad)
    moved = seed_spread(SA, SB, leave_one_out_maps(SA, SB, li, bad), mb.target_vertex, rows)
    assert np.mean(moved) > 2 * np.mean(good)

    T0 = mm.target_vertex
    C = zoomout_functional_map(SA.phi, SB.phi, T0, samples_a=SA.samples, samples_b=SB.samples)
    T, _, _ = zoomout(SA.phi, SB.phi, T0, samples_a=SA.samples, samples_b=SB.samples)
    assert (point_map(SA.phi[rows], SB.phi, C)[0] == T[rows]).all()


def test_suggestion_stability_option(moved_pair):
    """The leave-one-out test only drops fill-up pairs (never adds a salient one), and the option validates."""
    from estopmotion.correspond import SuggestOptions, suggest_pairs
    from estopmotion.errors import OptionError

    t, (Vs, Fs), Vm = moved_pair
    off = suggest_pairs(t.V, t.F, Vs, Fs, SuggestOptions(count=15))
    on = suggest_pairs(t.V, t.F, Vs, Fs, SuggestOptions(count=15, stability=0.015))
    sal = np.array(on.kind) == "salient"
    assert (on.source_vertex[sal] == off.source_vertex[np.array(off.kind) == "salient"]).all()
    diag = np.linalg.norm(Vs.max(0) - Vs.min(0))
    err = np.linalg.norm(on.target_point - Vm[on.source_vertex], axis=1) / diag
    assert np.mean(err[~sal] < 0.02) >= 0.8
    for bad in (0.0, 1.0, float("nan")):
        with pytest.raises(OptionError, match="stability"):
            SuggestOptions(stability=bad).validate()


def _salient_set(P, Q):
    """Stand-ins for two meshes' salient points ``P``, ``Q`` (what ``suggest._readmit`` reads)."""
    from types import SimpleNamespace

    diag = float(np.linalg.norm(np.vstack([P, Q]).max(0) - np.vstack([P, Q]).min(0)))
    return (SimpleNamespace(V=P, salient=np.arange(len(P)), diag=diag),
            SimpleNamespace(V=Q, salient=np.arange(len(Q)), diag=diag))


def test_readmission_refits_the_similarity_with_each_candidate():
    """Four kept pairs on a 'tail', the 'head' bent by 45 degrees about the middle: the tail's
    own similarity misplaces the head by more than extrinsic_tol, the similarity refitted with
    the head places all five well, so the (geodesically exact) head pair is admitted.  A
    mirror-imaged candidate of a well-spread set is still refused."""
    from scipy.spatial.distance import cdist

    from estopmotion.correspond.suggest import SuggestOptions, _readmit
    from estopmotion.transforms import apply_transform, similarity_transform

    opts = SuggestOptions()
    P = np.array([[0, 0, 0], [0.3, 0, 0], [0.1, 0.3, 0], [0.1, 0.1, 0.3], [1.6, 0.1, 0.4]])
    R, c = Rotation.from_euler("z", 45, degrees=True).as_matrix(), np.array([0.8, 0, 0])
    Q = P.copy()
    Q[4] = (P[4] - c) @ R.T + c
    A, B = _salient_set(P, Q)
    G = cdist(P, P)  # bending keeps geodesic distances
    T = similarity_transform(P[:4], Q[:4], scale=True)
    assert np.linalg.norm(apply_transform(T, P[4:])[0] - Q[4]) / B.diag > opts.extrinsic_tol
    ids = np.arange(5)
    assert list(_readmit(ids[:4], ids, ids, np.zeros(5), G, G, A, B, opts)) == [0, 1, 2, 3, 4]
    P = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [0.5, 0.5, 0.6]])
    Q = P * np.array([1, 1, -1.0])  # the fifth point mirrored through the others' plane
    A, B = _salient_set(P, Q)
    G = cdist(P, P)  # the mirror is an isometry: only the similarity can refuse it
    assert list(_readmit(ids[:4], ids, ids, np.zeros(5), G, G, A, B, opts)) == [0, 1, 2, 3]

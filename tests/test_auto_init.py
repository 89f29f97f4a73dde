"""[register] init = "auto" (inits/auto.py): the initialisation the measured deformation calls for."""
from __future__ import annotations

import dataclasses
import json
import sys
import types

import numpy as np
import pytest
from conftest import icosphere

from estopmotion.inits import INITS, Init, auto
from estopmotion.landmarks import LandmarkPairs
from estopmotion.mesh import Mesh


def _pairs(src_ids, points):
    return LandmarkPairs(np.asarray(src_ids), np.asarray(points, dtype=float), np.full(len(src_ids), -1), None)


def _rot_z(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def test_rigidly_moved_sphere_is_small_and_picks_rigid():
    V, F = icosphere(3)
    W = 2.0 * V @ _rot_z(30).T + [5, 1, 0]  # a similarity: no deformation at all
    ids = np.arange(0, len(V), 37)
    m = auto.measure(Mesh(V, F), Mesh(W, F), _pairs(ids, W[ids]))
    assert m["similarity_residual"] == pytest.approx(0, abs=1e-9) and m["similarity_scale"] == pytest.approx(2.0)
    assert m["overlap"] == pytest.approx(1.0, abs=0.02)  # grid sampling of the same solid
    assert auto.choose(m, ("rigid", "deform"))[0] == "rigid"


def test_volume_keeping_squash_picks_clay_with_local_stiffness():
    V, F = icosphere(3)
    a = 1.3
    W = V * [a, a ** -0.5, a ** -0.5]
    ids = np.arange(0, len(V), 23)
    m = auto.measure(Mesh(V, F), Mesh(W, F), _pairs(ids, W[ids]))
    # the affine fit of the landmarks is exact; its singular values are the stretches
    assert m["affine_residual"] == pytest.approx(0, abs=1e-9)
    assert sorted(m["stretches"]) == pytest.approx(sorted([a, a ** -0.5, a ** -0.5]), rel=1e-9)
    name, changes, why = auto.choose(m, ("rigid", "deform"))
    assert name == "deform" and changes == {"stiffness": "idw"} and any("squash" in w for w in why)
    assert auto.choose(m, ("rigid", "deform"), deform_stiffness="gauss")[1] == {}  # the user's choice is kept


def _bent_bar(turn_deg=50.0):
    """A box bar along x in [-2, 2]; the half x > 0 turned about z through the joint at the origin."""
    import trimesh

    m = trimesh.creation.box(extents=[4, 0.6, 0.6]).subdivide().subdivide().subdivide()
    V, F = np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)
    W = V.copy()
    right = V[:, 0] > 0
    W[right] = V[right] @ _rot_z(turn_deg).T
    return V, F, W


def test_a_turning_rigid_part_picks_parts_when_the_table_has_it(monkeypatch):
    V, F, W = _bent_bar()
    from estopmotion.landmarks import farthest_point_sample

    ids = farthest_point_sample(V, 16, 0)
    m = auto.measure(Mesh(V, F), Mesh(W, F), _pairs(ids, W[ids]))
    assert m["similarity_residual"] > auto.SMALL_RESIDUAL and m["turning_parts"]
    assert max(p["turn_deg"] for p in m["turning_parts"]) >= auto.PART_TURN_DEG
    assert all(p["rigid_residual"] <= auto.PART_RIGID_TOL for p in m["turning_parts"])
    assert auto.choose(m, ("rigid", "deform"))[0] == "deform"  # no parts init: clay, and it says so
    assert auto.choose(m, ("rigid", "deform", "parts"))[0] == "parts"

    @dataclasses.dataclass(frozen=True)
    class Result:
        solver: dict

    calls = []
    mod = types.ModuleType("estopmotion_test_parts_init")
    mod.run = lambda s, t, p, o, prog: (calls.append(o) or s, Result({"backend": "test"}))
    monkeypatch.setitem(sys.modules, mod.__name__, mod)
    monkeypatch.setitem(INITS, "parts", Init("parts", f"{mod.__name__}:run", "test"))
    _, res = auto.run(Mesh(V, F), Mesh(W, F), _pairs(ids, W[ids]), {}, None)
    assert calls and res.solver["auto"]["picked"] == "parts" and res.solver["backend"] == "test"
    assert "turn" in " ".join(res.solver["auto"]["why"])


def test_polish_never_returns_a_worse_fit_and_says_what_it_did():
    """auto.polish: one more NRICP over the softest levels from a registration; on a squashed
    sphere the polished Hausdorff is not higher, the history grows, and a start that is already
    on the scan comes back no worse."""
    from estopmotion.register import NricpOptions, register_meshes

    V, F = icosphere(3)
    a = 1.3
    W = V * [a, a ** -0.5, a ** -0.5]
    ids = np.arange(0, len(V), 23)
    pairs = _pairs(ids, W[ids])
    opt = NricpOptions(stiffness=(50.0, 8.0, 1.2), max_inner=1)  # stopped early on purpose
    mesh, res = register_meshes(Mesh(V, F), Mesh(W, F), pairs, options=opt)
    m2, r2, info = auto.polish(Mesh(V, F), Mesh(W, F), pairs, mesh, res, opt)
    assert info["levels"] == [8.0, 1.2] and info["hausdorff_before"] == res.hausdorff
    assert r2.hausdorff <= res.hausdorff and m2.V.shape == V.shape
    if info["kept"]:
        assert len(r2.history) > len(res.history) and r2.solver["polish"]["kept"]
    else:
        assert r2 is res


def test_register_cli_init_auto_reports_the_choice(tmp_path):
    from estopmotion.cli import main
    from estopmotion.io import save_mesh
    from estopmotion.landmarks import save_landmarks

    V, F = icosphere(2)
    save_mesh(Mesh(V, F), tmp_path / "t.obj")
    save_mesh(Mesh(V * 1.02 + [0.1, 0, 0], F), tmp_path / "s.obj")
    ids = np.arange(0, len(V), 11)
    save_landmarks(tmp_path / "l.json", ids, target_vertex=ids)
    assert main(["register", str(tmp_path / "t.obj"), str(tmp_path / "s.obj"), "--landmarks", str(tmp_path / "l.json"),
                 "--out", str(tmp_path / "r.obj"), "--report", str(tmp_path / "r.json"), "--init", "auto", "-q"]) == 0
    rep = json.loads((tmp_path / "r.json").read_text())
    assert rep["init"] == "auto" and rep["solver"]["auto"]["picked"] == "rigid"
    assert rep["hausdorff"] < 0.01 and rep["solver"]["auto"]["measurements"]["overlap"] > 0.95


def test_after_the_clay_a_clearly_better_plain_registration_is_kept(monkeypatch):
    """CHECK_MARGIN: the clay result is replaced by the plain one only when that one's Hausdorff
    is lower by more than the margin."""
    from estopmotion.inits import deform as deform_init

    @dataclasses.dataclass(frozen=True)
    class Result:
        hausdorff: float
        solver: dict

    V, F = icosphere(3)
    a = 1.3
    W = V * [a, a ** -0.5, a ** -0.5]  # a squash: auto picks the clay
    ids = np.arange(0, len(V), 23)
    monkeypatch.setattr(auto, "polish", lambda s, t, p, m, r, o=None: (m, r, {  # the margin alone, unpolished
        "levels": [], "seconds": 0.0, "hausdorff_before": r.hausdorff, "hausdorff_after": r.hausdorff, "kept": False}))
    for h_clay, h_plain, kept in ((0.04, 0.02, "rigid"), (0.04, 0.035, "deform")):
        monkeypatch.setattr(deform_init, "deform_then_register",
                            lambda *a_, **k: (Mesh(V, F), Result(h_clay, {"clay": {}})))
        mod = types.ModuleType("estopmotion_test_plain")
        mod.run = lambda *a_, **k: (Mesh(V, F), Result(h_plain, {}))
        monkeypatch.setitem(sys.modules, mod.__name__, mod)
        monkeypatch.setitem(INITS, "rigid", Init("rigid", f"{mod.__name__}:run", "test"))
        _, res = auto.run(Mesh(V, F), Mesh(W, F), _pairs(ids, W[ids]), {}, None)
        assert res.solver["auto"]["picked"] == kept
        assert res.hausdorff == (h_plain if kept == "rigid" else h_clay)
        assert any("checked" in w for w in res.solver["auto"]["why"])


def _result(V0, V, F, Vt, Ft):
    from estopmotion.register import RegistrationResult, fit_metrics

    return RegistrationResult(V=V, history=[], energies=[], iterations=0, seconds=0.0, landmark_residual=0.0,
                              alignment=np.eye(4), **fit_metrics(V0, V, F, Vt, Ft))


def test_merge_takes_the_other_registration_only_where_the_kept_one_is_off_the_scan():
    """auto.merge: the kept registration lies on the scan except a bulge near one pole (pushed
    out by 0.15 of the radius), the other one lies on it everywhere: the merge takes the
    other's positions on the bulge, blends them in smoothly, leaves every vertex beyond the
    blend exactly where the kept one had it, and brings the Hausdorff distance to the other's
    without a flipped face."""
    V, F = icosphere(3)
    bump = np.clip(1 - np.linalg.norm(V - [0, 0, 1], axis=1) / 0.5, 0, 1) ** 2  # 0 beyond 0.5 of the pole
    kept_V = V * (1 + 0.15 * bump)[:, None]
    ids = np.flatnonzero(V[:, 2] < 0)[::15]
    pairs = _pairs(ids, V[ids])
    kept = (Mesh(V, F).with_vertices(kept_V), _result(V, kept_V, F, V, F))
    other = (Mesh(V, F), _result(V, V.copy(), F, V, F))
    mesh, res, info = auto.merge(Mesh(V, F), Mesh(V, F), pairs, kept, other)
    assert info["kept"] and info["vertices"] > 0
    # what is left off the scan is below the noise the merge ignores (the scan's sampling resolution)
    assert kept[1].hausdorff > 0.05 and res.hausdorff < min(0.25 * kept[1].hausdorff, info["noise"])
    assert res.guard["flipped_faces"] == 0 and res.guard["collapsed_faces"] == 0 and res.solver["merge"]["kept"]
    far = np.linalg.norm(V - [0, 0, 1], axis=1) > 0.5 + info["ramp"] + 0.2  # beyond the bulge, its ramp and a ring
    assert far.sum() > len(V) // 2 and np.array_equal(mesh.V[far], kept_V[far])
    # the blend weights: 1 on the selection, within [0, 1], 0 beyond the ramp
    sel = bump > 0.2
    w = auto.blend_weights(V, F, sel, 0.3)
    assert np.all(w[sel] == 1) and w.min() >= 0 and w.max() <= 1
    r = np.linalg.norm(V - [0, 0, 1], axis=1)  # a path along edges is at least as long as the chord
    assert np.all(w[r > r[sel].max() + 0.3] == 0)


def test_merge_keeps_the_kept_registration_when_the_other_is_nowhere_closer():
    V, F = icosphere(3)
    W = V * 1.01  # both on the scan within its sampling resolution
    ids = np.arange(0, len(V), 23)
    kept = (Mesh(V, F), _result(V, V.copy(), F, V, F))
    other = (Mesh(V, F).with_vertices(W), _result(V, W, F, V, F))
    mesh, res, info = auto.merge(Mesh(V, F), Mesh(V, F), _pairs(ids, V[ids]), kept, other)
    assert not info["kept"] and info["vertices"] == 0 and res is kept[1] and mesh is kept[0]


def test_open_blend_folds_opens_a_fold_without_collapsing_faces_and_leaves_the_rest():
    """auto.open_blend_folds: a vertex of a sphere pushed tangentially past its 1-ring folds
    faces; the repair re-solves that region to the template's shape: no flipped or collapsed
    face, the vertices beyond its rings bit-identical."""
    from estopmotion.metrics import collapsed_faces, flipped_faces

    V0, F = icosphere(3)
    i = int(np.argmax(V0[:, 2]))  # the pole
    nb = np.unique(F[(F == i).any(axis=1)])
    V = V0.copy()
    V[i] = V0[i] + 2.5 * (V0[nb[nb != i][0]] - V0[i])  # past a neighbour: its faces flip
    before = flipped_faces(V0, V, F)
    assert before.any()
    out = auto.open_blend_folds(V0, V, F, np.zeros(len(F), dtype=bool))
    assert not flipped_faces(V0, out, F).any() and not collapsed_faces(V0, out, F).any()
    far = np.linalg.norm(V0 - V0[i], axis=1) > 1.0  # beyond the rings of the repair (edge ~0.16)
    assert far.sum() > len(V0) // 2 and np.array_equal(out[far], V[far])

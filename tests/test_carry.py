"""Landmarks carried along a sequence ([register] landmarks = "carry"): closed-form facts."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from estopmotion.cli import main
from estopmotion.io import load_mesh
from estopmotion.mesh import Mesh

DEMO = Path(__file__).resolve().parents[1] / "src" / "estopmotion" / "data" / "demo"


def _moved(V, F, angles, shift):
    """``(V, F)`` rotated by ``angles`` (degrees, xyz), moved by ``shift`` and isotropically remeshed."""
    pymeshlab = pytest.importorskip("pymeshlab")
    R = Rotation.from_euler("xyz", angles, degrees=True).as_matrix()
    Vm = V @ R.T + shift
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(Vm, F))
    ms.meshing_isotropic_explicit_remeshing(iterations=4, targetlen=pymeshlab.PercentageValue(1.2))
    m = ms.current_mesh()
    return Vm, Mesh(np.asarray(m.vertex_matrix(), float), np.asarray(m.face_matrix(), np.int64))


def test_carried_landmarks_on_a_rigid_sequence_land_on_the_truth():
    """The previous pose is the template itself; the next scan is it turned by 70 degrees and
    remeshed: every carried landmark lies within 1 % of the diagonal of the turned vertex."""
    from estopmotion.landmarks import farthest_point_sample
    from estopmotion.pipeline.carry import carry_landmarks

    t = load_mesh(DEMO / "template.obj")
    truth, scan = _moved(t.V, t.F, [10, 70, -15], np.array([0.5, 0.2, -1.0]))
    li = farthest_point_sample(t.V, 12)
    lp, rep = carry_landmarks(t, scan, li)
    diag = np.linalg.norm(scan.V.max(0) - scan.V.min(0))
    err = np.linalg.norm(lp.target_point - truth[li], axis=1) / diag
    assert err.max() < 0.01, err
    assert rep.max_projection < 0.005 and rep.layout_correlation > 0.999 and not rep.unreliable
    assert (lp.source_vertex == li).all() and (lp.target_vertex == -1).all()


def _project(tmp_path, extra_register: str, keep_landmarks=(0,)) -> Path:
    import shutil

    d = tmp_path / "p"
    shutil.copytree(DEMO, d)
    text = (d / "character.toml").read_text()
    for k in range(3):
        if k not in keep_landmarks:
            text = text.replace(f'landmarks = "template_to_pose_{k}.landmarks.json"\n', "")
    text = text.replace('init = "deform"', 'init = "rigid"\n' + extra_register)
    (d / "character.toml").write_text(text)
    return d / "character.toml"


def test_carry_mode_is_validated(tmp_path, capsys):
    from estopmotion.errors import ProjectError
    from estopmotion.pipeline import prepare
    from estopmotion.project import load_project

    p = _project(tmp_path, 'landmarks = "carry"')
    assert load_project(p).register_landmarks == "carry"
    inputs = prepare(p)  # poses 1 and 2 have no file: carried
    assert inputs.pairs[0] is not None and inputs.pairs[1] is None and inputs.pairs[2] is None
    none = _project(tmp_path / "b", 'landmarks = "carry"', keep_landmarks=())
    with pytest.raises(ProjectError, match="at least one pose"):
        prepare(none)
    bad = _project(tmp_path / "c", 'landmarks = "carried"')
    code = main(["reconstruct", str(bad), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "landmarks" in err[0] and "carry" in err[0]
    given = _project(tmp_path / "d", "")  # without carry a missing file is still an error
    with pytest.raises(ProjectError, match="has no landmarks"):
        prepare(given)


def test_order_carries_forward_then_backward():
    from estopmotion.pipeline.register import _order

    prods = {"pairs": [None, None, object(), None], "scan_keys": ["a", "b", "c", "d"], "template_key": "t"}
    assert _order(prods, True) == [(2, None), (3, 2), (1, 2), (0, 1)]
    assert _order(prods, False) == [(0, None), (1, None), (2, None), (3, None)]


def test_a_flagged_carry_is_retried_with_more_pairs_and_kept_only_when_better(monkeypatch):
    """Reliable: one carry.  Flagged: a second one with RETRY_GUIDE_PAIRS pairs, kept only when
    its layout correlation is higher without a larger projection; a carry without suggested
    pairs (identity start) is not retried."""
    import estopmotion.pipeline.carry as carry
    from estopmotion.landmarks import LandmarkPairs

    calls = []

    def fake(reports):
        def _carry(previous, scan, src, options, guide_pairs):
            calls.append(guide_pairs)
            proj, layout, how = reports[guide_pairs]
            lp = LandmarkPairs(src, np.full((len(src), 3), float(guide_pairs)), np.full(len(src), -1))
            return lp, carry.CarryReport(proj, proj, layout, how)
        return _carry

    src = np.arange(4)
    G, R = carry.GUIDE_PAIRS, carry.RETRY_GUIDE_PAIRS
    cases = [  # (first, retry) -> pairs whose carry is returned, carries made
        (((0.001, 0.99, "suggested, free"), (0.001, 1.0, "suggested, free")), G, [G]),  # reliable
        (((0.001, 0.90, "suggested, free"), (0.001, 0.93, "suggested, guided")), R, [G, R]),  # better layout
        (((0.001, 0.90, "suggested, free"), (0.001, 0.85, "suggested, guided")), G, [G, R]),  # worse layout
        (((0.001, 0.90, "suggested, free"), (0.030, 0.93, "suggested, guided")), G, [G, R]),  # projects farther
        (((0.030, 0.99, "suggested, free"), (0.010, 0.995, "suggested, free")), R, [G, R]),  # nearer and better
        (((0.001, 0.90, "identity, free"), (0.001, 0.99, "identity, free")), G, [G]),  # no pairs: no retry
    ]
    for (first, retry), kept, made in cases:
        calls.clear()
        monkeypatch.setattr(carry, "_carry", fake({G: first, R: retry}))
        lp, _ = carry.carry_landmarks(None, None, src)
        assert lp.target_point[0, 0] == kept and calls == made


def test_reconstruct_carries_and_names_unreliable_poses(tmp_path, monkeypatch):
    """reconstruct with one labelled pose: the others are carried (their meta says from where) and
    a carry judged unreliable is named in the animation's warnings (report.html shows them)."""
    import estopmotion.pipeline.carry as carry
    from estopmotion.pipeline import reconstruct

    real = carry.carry_landmarks

    def doubtful(previous, scan, source_vertex, options=None):
        lp, rep = real(previous, scan, source_vertex, options)
        if scan.n_vertices == load_mesh(DEMO / "pose_2.obj").n_vertices:  # pose 2 only: a low layout correlation
            rep = carry.CarryReport(rep.max_projection, rep.mean_projection, 0.5, rep.alignment)
        return lp, rep

    monkeypatch.setattr(carry, "carry_landmarks", doubtful)
    p = _project(tmp_path, 'landmarks = "carry"')
    p.write_text(p.read_text().replace("frames = 6", "frames = 0"))
    anim = reconstruct(p, tmp_path / "out")
    gts = [np.load(DEMO / f"pose_{k}.gt.npy") for k in range(3)]
    for k, pose in enumerate(anim.poses):
        diag = np.linalg.norm(gts[k].max(0) - gts[k].min(0))
        assert np.linalg.norm(pose.V - gts[k], axis=1).mean() / diag < 0.015  # carried poses still fit
    warned = [w for w in anim.warnings if "carried" in w]
    assert len(warned) == 1 and "tail_right_squash" in warned[0] and "straight" in warned[0]

"""Landmark files: format, validation against both meshes, round trip."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import icosphere
from estopmotion.errors import LandmarkError
from estopmotion.landmarks import FORMAT, load_landmarks, resolve_landmarks, save_landmarks


@pytest.fixture(scope="module")
def target():
    return icosphere(1)[0]  # 42 vertices


def write(tmp_path, data, name="lm.json"):
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else json.dumps(data))
    return p


def pairs_file(tmp_path, pairs):
    return write(tmp_path, {"format": FORMAT, "pairs": pairs})


def expect(path, n_source, target, *words):
    with pytest.raises(LandmarkError) as ei:
        load_landmarks(path, n_source, target)
    assert ei.value.path == str(path)
    for w in words:
        assert w in ei.value.problem, ei.value.problem
    return ei.value


def test_valid_file_resolves_vertices_and_points(tmp_path, target):
    pts = [0.1, 0.2, 0.3]
    p = pairs_file(tmp_path, [
        {"source_vertex": 0, "target_vertex": 5},
        {"source_vertex": 7, "target_vertex": 11},
        {"source_vertex": 3, "target_point": pts},
        {"source_vertex": 9, "target_vertex": 30},
    ])
    lm = load_landmarks(p, 20, target)
    assert len(lm) == 4
    assert lm.source_vertex.tolist() == [0, 7, 3, 9]
    assert lm.target_vertex.tolist() == [5, 11, -1, 30]
    assert np.array_equal(lm.target_point[[0, 1, 3]], target[[5, 11, 30]])
    assert np.array_equal(lm.target_point[2], pts)
    assert lm.path == str(p)


def test_save_then_load_round_trip(tmp_path, target):
    src = np.array([4, 8, 15, 16])
    tv = np.array([1, -1, 23, 40])
    tp = np.zeros((4, 3))
    tp[1] = [0.5, -0.25, 0.125]
    p = tmp_path / "out.json"
    save_landmarks(p, src, target_vertex=tv, target_point=tp)
    assert json.loads(p.read_text())["format"] == FORMAT
    lm = load_landmarks(p, 42, target)
    assert lm.source_vertex.tolist() == src.tolist()
    assert lm.target_vertex.tolist() == tv.tolist()
    assert np.array_equal(lm.target_point[1], tp[1])
    assert np.array_equal(lm.target_point[[0, 2, 3]], target[[1, 23, 40]])


def test_fewer_than_three_pairs(tmp_path, target):
    p = pairs_file(tmp_path, [{"source_vertex": 0, "target_vertex": 1}, {"source_vertex": 1, "target_vertex": 2}])
    expect(p, 10, target, "2 landmark pairs", "at least 3")
    expect(pairs_file(tmp_path, []), 10, target, "0 landmark pairs")


def test_collinear_and_coincident_targets(tmp_path, target):
    line = [{"source_vertex": i, "target_point": [float(i), 2.0 * i, -1.0 * i]} for i in range(5)]
    expect(pairs_file(tmp_path, line), 10, target, "collinear")
    same = [{"source_vertex": i, "target_vertex": 3} for i in range(4)]
    expect(pairs_file(tmp_path, same), 10, target, "collinear")
    # nearly collinear (1e-9 off the line) is still rejected
    near = [{"source_vertex": i, "target_point": [float(i), 0.0, 1e-9 * (i % 2)]} for i in range(4)]
    expect(pairs_file(tmp_path, near), 10, target, "collinear")


def test_source_index_out_of_range(tmp_path, target):
    p = pairs_file(tmp_path, [{"source_vertex": s, "target_vertex": t} for s, t in ((0, 1), (12, 20), (-1, 30), (3, 7))])
    e = expect(p, 10, target, "2 source_vertex indices out of range 0..9", "another mesh")
    assert "[12, -1]" in e.problem


def test_target_index_out_of_range(tmp_path, target):
    p = pairs_file(tmp_path, [{"source_vertex": 0, "target_vertex": 1}, {"source_vertex": 1, "target_vertex": 42},
                              {"source_vertex": 2, "target_vertex": 3}])
    expect(p, 10, target, "pair 1", "target_vertex 42 out of range 0..41")


def test_duplicate_source_vertex(tmp_path, target):
    p = pairs_file(tmp_path, [{"source_vertex": 4, "target_vertex": 1}, {"source_vertex": 2, "target_vertex": 9},
                              {"source_vertex": 4, "target_vertex": 20}])
    expect(p, 10, target, "more than one pair", "[4]")


def test_bad_json_and_structure(tmp_path, target):
    expect(write(tmp_path, '{"format": "estopmotion.landmarks/1", "pairs": [}'), 10, target, "not valid JSON", "line 1")
    expect(write(tmp_path, ""), 10, target, "not valid JSON")
    expect(write(tmp_path, "[1, 2, 3]"), 10, target, "JSON object")
    expect(write(tmp_path, {"format": "other/2", "pairs": []}), 10, target, "unknown format")
    expect(write(tmp_path, {"pairs": []}), 10, target, "unknown format")
    expect(write(tmp_path, {"format": FORMAT, "pairs": {"a": 1}}), 10, target, "'pairs' must be a list")
    expect(pairs_file(tmp_path, [{"target_vertex": 1}] * 3), 10, target, "pair 0", "source_vertex")
    expect(pairs_file(tmp_path, [{"source_vertex": 1}] * 3), 10, target, "exactly one of")
    expect(pairs_file(tmp_path, [{"source_vertex": 1, "target_vertex": 2, "target_point": [0, 0, 0]}] * 3),
           10, target, "exactly one of")
    expect(pairs_file(tmp_path, [{"source_vertex": 1.5, "target_vertex": 2}] * 3), 10, target, "integer")
    expect(pairs_file(tmp_path, [{"source_vertex": "a", "target_vertex": 2}] * 3), 10, target, "integer")
    expect(pairs_file(tmp_path, [{"source_vertex": i, "target_point": [0, 1]} for i in range(3)]),
           10, target, "three finite numbers")
    expect(pairs_file(tmp_path, [{"source_vertex": i, "target_point": [0, float("nan"), 1]} for i in range(3)]),
           10, target, "finite")
    expect(tmp_path / "missing.json", 10, target, "not found")
    (tmp_path / "bin.json").write_bytes(b"\xff\xfe\x00garbage")
    expect(tmp_path / "bin.json", 10, target, "cannot read")


@pytest.mark.parametrize("bad", [True, 3.7, "2", None])
def test_non_integer_target_vertex_is_rejected(bad):
    """Booleans and non-integral numbers must not be silently truncated to an index."""
    V = np.random.default_rng(0).random((10, 3))
    pairs = [{"source_vertex": 0, "target_vertex": bad}, {"source_vertex": 1, "target_vertex": 1},
             {"source_vertex": 2, "target_vertex": 5}]
    with pytest.raises(LandmarkError, match="target_vertex must be an integer"):
        resolve_landmarks(pairs, 10, V, "x.json")


def test_farthest_point_sample_spreads_and_is_deterministic():
    """Every sample after the first is a vertex farthest from the samples before it, so the
    chosen points are spread (the greedy 2-approximation of the k-centre cover)."""
    from estopmotion.landmarks import farthest_point_sample

    V = icosphere(3)[0]
    for seed in range(3):
        idx = farthest_point_sample(V, 12, seed)
        assert len(set(idx.tolist())) == 12
        assert np.array_equal(idx, farthest_point_sample(V, 12, seed))
        for j in range(1, 12):
            d = np.linalg.norm(V[:, None, :] - V[idx[:j]][None], axis=2).min(axis=1)
            assert d[idx[j]] == pytest.approx(d.max(), abs=1e-12)

"""docs/api.md runs as written, and the top-level API converts and rejects its inputs.

The page's ``python`` code blocks are executed top to bottom in one namespace inside a
fresh folder, so every example a user copies works; the functions' own checks follow.
"""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import estopmotion as esm

DOC = Path(__file__).resolve().parents[1] / "docs" / "api.md"


def code_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


def test_api_md_examples_run(tmp_path, monkeypatch, capsys):
    blocks = code_blocks(DOC.read_text())
    assert len(blocks) >= 6
    monkeypatch.chdir(tmp_path)
    ns: dict = {"__name__": "__api_md__"}
    for i, code in enumerate(blocks):
        exec(compile(code, f"{DOC.name} block {i + 1}", "exec"), ns)  # noqa: S102 - the page's own examples
    out = capsys.readouterr().out
    assert "LandmarkError:" in out and "MeshError:" in out
    assert ns["film"].V.shape[0] == len(ns["film"].report["key_index"]) + 2 * 6  # 3 keys, 6 in-betweens each gap


def test_import_estopmotion_is_light_and_lists_the_api():
    code = "import sys, estopmotion as e; print(sorted(m for m in ('estopmotion.api', 'estopmotion.register', " \
           "'estopmotion.pipeline') if m in sys.modules)); print(sorted(e.__all__))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.splitlines()
    assert out[0] == "[]"  # the API and the stages are imported on first use
    for name in ("register", "deform", "interpolate", "reconstruct", "clean", "load_mesh"):
        assert name in out[1] and callable(getattr(esm, name))


def _tet():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return V, F


def test_as_mesh_keeps_trimesh_vertices_and_arrays_as_given():
    import trimesh

    V, F = _tet()
    tm = trimesh.Trimesh(np.vstack([V, V[:1]]), F, process=False)  # an unreferenced duplicate: kept, not merged
    m = esm.as_mesh(tm)
    assert m.n_vertices == 5 and np.array_equal(m.F, F)
    np.testing.assert_array_equal(esm.as_mesh((V, F)).V, V)


@pytest.mark.parametrize("bad,words", [
    ("a string that is no file.obj", "file not found"),
    ((np.zeros((4, 2)), _tet()[1]), "(n, 3)"),
    ((_tet()[0], np.array([[0, 1, 7]])), "out of range"),
    ((_tet()[0], np.array([[0.0, 1, 2]])), "integer"),
    (42, "Mesh, a trimesh.Trimesh"),
])
def test_as_mesh_rejects_with_a_mesh_error_naming_the_problem(bad, words):
    with pytest.raises(esm.MeshError) as e:
        esm.as_mesh(bad, "template")
    assert words in str(e.value)


def test_landmark_pairs_vertices_and_points_resolve_like_the_file_format():
    V, F = _tet()
    m = esm.as_mesh((V, F))
    target = V * 2.0 + 1.0
    pairs = esm.as_landmarks([(0, 0), (1, [3.0, 1.0, 1.0]), (2, 2)], m, target)
    np.testing.assert_array_equal(pairs.source_vertex, [0, 1, 2])
    np.testing.assert_array_equal(pairs.target_vertex, [0, -1, 2])
    np.testing.assert_allclose(pairs.target_point, target[[0, 1, 2]])
    for bad, words in (([(0, 0), (1, 1)], "at least 3"), ([(0, 0), (0, 1), (2, 2)], "more than one pair"),
                       ([(0, 9), (1, 1), (2, 2)], "out of range"), ([(0,), (1, 1), (2, 2)], "pair 0"),
                       ("nope.json", "not found")):
        with pytest.raises(esm.LandmarkError) as e:
            esm.as_landmarks(bad, m, target)
        assert words in str(e.value)


def test_unknown_option_is_an_option_error_listing_the_options():
    V, F = _tet()
    with pytest.raises(esm.OptionError, match="unknown option.*stifness.*NricpOptions"):
        esm.register((V, F), (V, F), [(0, 0), (1, 1), (2, 2)], stifness=3)


def test_interpolate_linear_midpoint_is_the_mean_of_the_keys():
    V, F = _tet()
    res = esm.interpolate([(V, F), V * 3.0], frames=1, method="linear", keep_volume=False)
    assert res.V.shape == (3, 4, 3) and res.report["key_index"] == [0, 2]
    np.testing.assert_allclose(res.V[1], V * 2.0)


def test_stage_subpackages_stay_importable_beside_the_functions():
    code = ("import importlib, sys, estopmotion as e; f = e.register; from estopmotion.register import NricpOptions; "
            "from estopmotion.deform import DeformOptions; import estopmotion.interpolate; "
            "print(callable(e.register) and e.register is f, callable(e.deform), callable(e.interpolate), "
            "type(sys.modules['estopmotion.register']).__name__, "
            "importlib.import_module('estopmotion.register').NricpOptions is NricpOptions)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["True", "True", "True", "module", "True"]

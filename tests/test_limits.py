"""Limits up front (issue 17): a size no run can finish is one error line before any work."""
from __future__ import annotations

import time

import numpy as np
import pytest

from conftest import icosphere, one_error
from estopmotion import limits
from estopmotion.cli import main
from estopmotion.errors import OptionError
from estopmotion.mesh import Mesh, save_mesh


def test_interpolate_a_million_frames_is_refused_before_allocating(tmp_path, capsys):
    V, F = icosphere(2)
    a, b = tmp_path / "a.obj", tmp_path / "b.obj"
    save_mesh(Mesh(V, F), a)
    save_mesh(Mesh(V * 1.1, F), b)
    t0 = time.perf_counter()
    code = main(["interpolate", str(a), str(b), "--frames", "1000000", "--out", str(tmp_path / "out"), "-q"])
    assert code == 2 and time.perf_counter() - t0 < 10
    one_error(capsys, "frames", "at most")
    assert not (tmp_path / "out").exists()


def test_frames_that_do_not_fit_in_memory_say_how_many_fit(monkeypatch):
    monkeypatch.setattr(limits, "available_memory", lambda: 10 * 2**20)  # 10 MB
    with pytest.raises(OptionError, match=r"at most \d+ frames fit"):
        limits.check_frames(5000, 100_000)
    limits.check_frames(2, 1000)  # 144 kB: fine


def test_clean_to_a_billion_faces_is_refused(tmp_path, capsys):
    V, F = icosphere(2)
    p = tmp_path / "s.obj"
    save_mesh(Mesh(V, F), p)
    code = main(["clean", str(p), "--out", str(tmp_path / "c.obj"), "--faces", "1000000000"])
    assert code == 2
    one_error(capsys, "faces", str(limits.MAX_CLEAN_FACES))
    assert not (tmp_path / "c.obj").exists()


def test_registration_size_limits_name_the_fix(monkeypatch):
    with pytest.raises(OptionError, match="estopmotion clean TEMPLATE"):
        limits.check_registration_size(1_310_000, 10_000, template="t.obj")
    with pytest.raises(OptionError, match="estopmotion clean SCAN"):
        limits.check_registration_size(4000, 3_000_000, scan="s.obj")
    limits.check_registration_size(100_000, 1_000_000)  # issue 16's sizes pass on this 24 GB machine
    # the memory budget scales the template limit: 1 GB available -> 0.7 GB / 15 kB = ~50k faces
    monkeypatch.setattr(limits, "available_memory", lambda: 2**30)
    with pytest.raises(OptionError, match="needs about"):
        limits.check_registration_size(60_000, 10_000)
    limits.check_registration_size(40_000, 10_000)


def test_deform_steps_limit():
    with pytest.raises(OptionError, match="steps"):
        limits.check_deform_steps(1_000_000)
    limits.check_deform_steps(5)


def test_available_memory_is_plausible():
    m = limits.available_memory()
    assert 2**26 < m < 2**44 and limits.memory_budget() == int(limits.MEMORY_SHARE * m)
    assert np.isfinite(m)


def test_deform_a_million_steps_is_refused_at_once(tmp_path, capsys):
    """Audit: `deform --steps 1000000` would have run for 16 hours."""
    from estopmotion.landmarks import farthest_point_sample, save_landmarks

    V, F = icosphere(2)
    src = tmp_path / "s.obj"
    save_mesh(Mesh(V, F), src)
    idx = farthest_point_sample(V, 6)
    lm = tmp_path / "l.json"
    save_landmarks(lm, idx, target_point=V[idx] * 1.1)
    t0 = time.perf_counter()
    code = main(["deform", str(src), "--landmarks", str(lm), "--out", str(tmp_path / "o.obj"), "--steps", "1000000"])
    assert code == 2 and time.perf_counter() - t0 < 10
    one_error(capsys, "steps", str(limits.MAX_DEFORM_STEPS))
    assert not (tmp_path / "o.obj").exists()


def test_a_template_the_solver_cannot_hold_is_refused_before_any_allocation():
    """Audit: a 1.31M-face template segfaulted inside CHOLMOD after 75 s at 8.5 GB."""
    import trimesh

    from estopmotion.register import register

    m = trimesh.creation.icosphere(8)  # 1,310,720 faces, like the audit's
    V, F = np.asarray(m.vertices), np.asarray(m.faces, dtype=np.int64)
    t0 = time.perf_counter()
    with pytest.raises(OptionError, match="estopmotion clean TEMPLATE"):
        register(V, F, V[:4], np.array([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]]), [0, 1, 2], V[[0, 1, 2]])
    assert time.perf_counter() - t0 < 5


def test_a_face_bomb_scan_is_refused_before_any_query():
    """Audit: a 3M-face scan took 150 s per NRICP iteration."""
    from estopmotion.register import register

    n = 1226  # a (n x n) grid of quads: 2 (n-1)^2 ~ 3.0M triangles, made in a fraction of a second
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    F = np.concatenate([np.c_[a, a + 1, a + n], np.c_[a + 1, a + n + 1, a + n]]).astype(np.int64)
    g = np.linspace(0, 1, n)
    V = np.c_[np.repeat(g, n), np.tile(g, n), np.zeros(n * n)]
    S, FS = icosphere(2)
    with pytest.raises(OptionError, match="estopmotion clean SCAN"):
        register(S, FS, V, F, [0, 1, 2], S[[0, 1, 2]])


def test_project_frames_that_no_machine_can_play_are_refused(tmp_path):
    """Audit: [interpolate] frames = 100000 ran on."""
    import shutil

    from estopmotion import pipeline
    from estopmotion.demo import demo_dir

    shutil.copytree(demo_dir(), tmp_path / "p")
    toml = tmp_path / "p" / "character.toml"
    toml.write_text(toml.read_text().replace("frames = 6", "frames = 100000"))
    with pytest.raises(OptionError, match="frames"):
        pipeline.prepare(toml)

"""Shared pytest fixtures: the shared data folder and small closed-form test meshes.

Mesh makers return ``(V, F)`` numpy arrays (``float64``/``int64``, outward-oriented where
closed) so tests can compare against closed-form values:

* ``icosphere(subdivisions=3, radius=1.0)``: closed sphere (trimesh.creation.icosphere).
* ``cube(size=1.0)``: closed axis-aligned cube ``[0, size]^3``, 8 vertices, 12 faces.
* ``tetrahedron()``: closed regular-ish tetrahedron (4 vertices).
* ``grid(n=8, size=1.0)``: flat open square ``[0, size]^2`` at z = 0, n x n vertices.
* ``open_cylinder(sections=24, rings=6, radius=1.0, height=2.0)``: tube without caps
  (two boundary loops of ``sections`` vertices).
* ``bowtie()``: two triangles sharing only a vertex (non-manifold vertex).
* ``fin()``: three triangles on one edge (non-manifold edge).
* ``as_mesh(V, F, **kw)``: wrap arrays in :class:`estopmotion.mesh.Mesh`.

Use them through the ``meshes`` fixture (``meshes.icosphere(2)``) or import this module's
functions directly (``from conftest import icosphere``; pytest puts ``tests/`` on the path).

``shared_data`` is ``<repo>/../shared/data``; tests that use it are skipped when the folder
is absent.  ``thesis_scans`` is its ``thesis-scans`` subfolder.

``chromium_path`` and ``browser`` (session): Debian's chromium driven by playwright, installed
by ``tests/tools/browser/install.sh`` when missing, or every test using them skipped with the
reason (the picker's and report.html's browser tests share one browser).
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(__file__).resolve().parents[2] / "shared" / "data"

# vertex counts of the thesis scans (``v`` lines of each OBJ); see shared/data/SOURCES.md
THESIS_SCAN_VERTICES = {
    "Hellidropter1.obj": 457,
    "Hellidropter2.obj": 297,
    "Rob_Obj_TPose_LowRes.obj": 335,
    "Rob_Obj_Frame2_LowRes.obj": 492,
}


# ----------------------------------------------------------------------------------------
# mesh makers (plain functions, also exposed through the ``meshes`` fixture)


def _vf(V, F):
    return np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64)


def icosphere(subdivisions: int = 3, radius: float = 1.0):
    """Closed icosphere around the origin (vertices exactly on the sphere)."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return _vf(m.vertices, m.faces)


def cube(size: float = 1.0):
    """Closed cube ``[0, size]^3``, 8 vertices and 12 outward triangles."""
    import trimesh

    m = trimesh.creation.box(extents=(size, size, size))
    V, F = _vf(m.vertices, m.faces)
    V = V + size / 2.0
    return V, F


def tetrahedron():
    """Closed tetrahedron with outward faces, volume 1/6 (unit right-corner tetrahedron)."""
    V = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
    F = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]
    return _vf(V, F)


def grid(n: int = 8, size: float = 1.0):
    """Flat open square ``[0, size]^2`` at z = 0 triangulated from an ``n x n`` vertex grid."""
    t = np.linspace(0.0, size, n)
    X, Y = np.meshgrid(t, t, indexing="xy")
    V = np.stack([X.ravel(), Y.ravel(), np.zeros(n * n)], axis=1)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="xy")
    a = (j * n + i).ravel()
    b, c, d = a + 1, a + n, a + n + 1
    F = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    return _vf(V, F)


def open_cylinder(sections: int = 24, rings: int = 6, radius: float = 1.0, height: float = 2.0):
    """Tube along z without caps, outward normals; boundary loops at z = 0 and z = height."""
    th = np.linspace(0.0, 2 * np.pi, sections, endpoint=False)
    z = np.linspace(0.0, height, rings)
    T, Z = np.meshgrid(th, z, indexing="xy")
    V = np.stack([radius * np.cos(T).ravel(), radius * np.sin(T).ravel(), Z.ravel()], axis=1)
    i, j = np.meshgrid(np.arange(sections), np.arange(rings - 1), indexing="xy")
    a = (j * sections + i).ravel()
    b = (j * sections + (i + 1) % sections).ravel()
    c, d = a + sections, b + sections
    F = np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])
    return _vf(V, F)


def bowtie():
    """Two triangles that share only vertex 0: a non-manifold (bow-tie) vertex."""
    V = [[0, 0, 0], [1, 0.5, 0], [1, -0.5, 0], [-1, 0.5, 0], [-1, -0.5, 0]]
    F = [[0, 2, 1], [0, 3, 4]]
    return _vf(V, F)


def fin():
    """Three triangles on the edge (0, 1): a non-manifold edge."""
    V = [[0, 0, 0], [1, 0, 0], [0.5, 1, 0], [0.5, -1, 0], [0.5, 0, 1]]
    F = [[0, 1, 2], [1, 0, 3], [0, 1, 4]]
    return _vf(V, F)


def as_mesh(V, F, **kw):
    """Wrap arrays in an :class:`estopmotion.mesh.Mesh`."""
    from estopmotion.mesh import Mesh

    return Mesh(V=V, F=F, **kw)


@pytest.fixture(scope="session")
def meshes():
    """Namespace of the mesh makers above (``meshes.icosphere(2)``, ``meshes.cube()`` ...)."""
    return types.SimpleNamespace(
        icosphere=icosphere, cube=cube, tetrahedron=tetrahedron, grid=grid,
        open_cylinder=open_cylinder, bowtie=bowtie, fin=fin, as_mesh=as_mesh,
    )


# ----------------------------------------------------------------------------------------
# data folders


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """``<repo>/../shared/data``; skips the test when the folder is absent."""
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared test data not found at {SHARED_DATA}")
    return SHARED_DATA


@pytest.fixture(scope="session")
def thesis_scans(shared_data) -> Path:
    """The thesis' own scans (four OBJ files); skips when absent."""
    p = shared_data / "thesis-scans"
    if not p.is_dir():
        pytest.skip(f"thesis scans not found at {p}")
    return p


@pytest.fixture
def write_text(tmp_path):
    """``write_text(name, text_or_bytes) -> Path`` inside the test's tmp directory."""

    def _write(name: str, content) -> Path:
        p = tmp_path / name
        p.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, bytes):
            p.write_bytes(content)
        else:
            p.write_text(content)
        return p

    return _write


BROWSER_INSTALL = REPO / "tests" / "tools" / "browser" / "install.sh"


@pytest.fixture(scope="session")
def chromium_path() -> str:
    if shutil.which("bash") is None:
        pytest.skip("browser tests: no bash to run tests/tools/browser/install.sh")
    try:
        r = subprocess.run(["bash", str(BROWSER_INSTALL), sys.executable], capture_output=True, text=True, timeout=1200)
    except subprocess.TimeoutExpired:
        pytest.skip("browser tests: installing chromium/playwright took more than 20 minutes")
    if r.returncode != 0:
        reason = (r.stderr.strip().splitlines() or [f"install.sh exited {r.returncode}"])[-1]
        pytest.skip(reason)
    return r.stdout.strip().splitlines()[-1]


@pytest.fixture(scope="session")
def browser(chromium_path):
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as exc:
        pytest.skip(f"browser tests: playwright cannot be imported ({exc})")
    pw = sync_playwright().start()
    try:
        b = pw.chromium.launch(executable_path=chromium_path,
                               args=["--use-angle=swiftshader", "--enable-unsafe-swiftshader"])
    except Exception as exc:  # noqa: BLE001 - any launch failure means: cannot test here
        pw.stop()
        pytest.skip(f"browser tests: chromium does not start here ({str(exc).splitlines()[0]})")
    yield b
    b.close()
    pw.stop()


def one_error(capsys, *words) -> str:
    """The one ``error:`` line a command printed (no traceback, no internal error), containing ``words``."""
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), cap.err
    assert "Traceback" not in cap.err and "internal error" not in cap.err
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]

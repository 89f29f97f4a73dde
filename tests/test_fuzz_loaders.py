"""Seeded byte mutations of small real files through every loader and through the CLI.

A loader given any bytes either returns a valid result or raises an ``EStopMotionError``
naming the file; never another exception (that would be an "internal error", exit 1).  The
mutations are deterministic (one seed per format), so a failure prints the mutation that
produced it and reproduces with the same seed.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from conftest import icosphere, tetrahedron
from estopmotion.errors import EStopMotionError
from estopmotion.io import load_mesh, save_mesh
from estopmotion.landmarks import FORMAT, load_landmarks
from estopmotion.mesh import Material, Mesh

DEMO_OBJ = Path(__file__).resolve().parents[1] / "src" / "estopmotion" / "data" / "demo" / "pose_0.obj"


# ----------------------------------------------------------------------------------------
# seed files


def demo_obj_head(faces: int = 150) -> bytes:
    """The demo scan cut to its first ``faces`` faces and the vertices they use (in file
    order, renumbered): the real file's number formatting in a few hundred lines."""
    lines = DEMO_OBJ.read_text().splitlines()
    v = [ln for ln in lines if ln.startswith("v ")]
    f = [[int(t.split("/")[0]) for t in ln.split()[1:]] for ln in lines if ln.startswith("f ")][:faces]
    used = sorted({i for face in f for i in face})
    new = {old: k + 1 for k, old in enumerate(used)}
    out = [v[i - 1] for i in used] + ["f " + " ".join(str(new[i]) for i in face) for face in f]
    return ("\n".join(out) + "\n").encode()


def seed_files(folder: Path) -> dict[str, bytes]:
    """Small valid files of every readable format (name -> bytes)."""
    import trimesh

    V, F = icosphere(1)
    tm = trimesh.Trimesh(V, F, process=False)
    Vt, Ft = tetrahedron()
    uv_mesh = Mesh(Vt, Ft, UV=Vt[:, :2], FUV=Ft, material=Material(name="clay", diffuse=(0.5, 0.25, 1.0)))
    save_mesh(uv_mesh, folder / "tex.obj")
    save_mesh(Mesh(V, F), folder / "bin.ply")
    off = "OFF\n%d %d 0\n" % (len(Vt), len(Ft)) + "".join("%r %r %r\n" % tuple(v) for v in Vt.tolist()) \
        + "".join("3 %d %d %d\n" % tuple(f) for f in Ft.tolist())
    return {
        "tex.obj": (folder / "tex.obj").read_bytes(),
        "tex.mtl": (folder / "tex.mtl").read_bytes(),
        "demo.obj": demo_obj_head(),
        "bin.ply": (folder / "bin.ply").read_bytes(),
        "ascii.ply": trimesh.exchange.ply.export_ply(tm, encoding="ascii"),
        "shape.off": off.encode(),
        "ascii.stl": trimesh.exchange.stl.export_stl_ascii(trimesh.Trimesh(Vt, Ft, process=False)).encode(),
        "bin.stl": trimesh.exchange.stl.export_stl(trimesh.Trimesh(Vt, Ft, process=False)),
        "shape.glb": trimesh.Scene(trimesh.Trimesh(Vt, Ft, process=False)).export(file_type="glb"),
    }


def landmark_seed() -> bytes:
    pairs = [{"source_vertex": i, "target_vertex": 3 * i + 1} for i in range(4)]
    pairs.append({"source_vertex": 9, "target_point": [0.25, -0.5, 0.125]})
    return json.dumps({"format": FORMAT, "pairs": pairs}, indent=2).encode()


# ----------------------------------------------------------------------------------------
# mutations: each takes (bytes, rng) and returns (bytes, description)

HUGE = [b"1e400", b"-1e400", b"99999999999999999999999", b"nan", b"inf", b"-0", b"0", b"-1", b"1e-400",
        b"4294967296", b"2147483648", b"18446744073709551616", b"-99999999999"]


def _pos(data: bytes, rng) -> int:
    return int(rng.integers(0, len(data) + 1))


def flip(data, rng):
    if not data:
        return data, "flip (empty)"
    i = int(rng.integers(len(data)))
    b = bytearray(data)
    b[i] ^= 1 << int(rng.integers(8))
    return bytes(b), f"flip bit at {i}"


def set_byte(data, rng):
    if not data:
        return data, "set (empty)"
    i, v = int(rng.integers(len(data))), int(rng.integers(256))
    return data[:i] + bytes([v]) + data[i + 1:], f"byte {i} := {v}"


def insert(data, rng):
    i, n = _pos(data, rng), int(rng.integers(1, 9))
    junk = rng.integers(0, 256, n).astype(np.uint8).tobytes()
    return data[:i] + junk + data[i:], f"insert {junk!r} at {i}"


def delete(data, rng):
    i = _pos(data, rng)
    n = int(rng.integers(1, 40))
    return data[:i] + data[i + n:], f"delete {n} bytes at {i}"


def truncate(data, rng):
    i = _pos(data, rng)
    return data[:i], f"truncate at {i}"


def nul(data, rng):
    i = _pos(data, rng)
    return data[:i] + b"\0" + data[i:], f"NUL at {i}"


def _lines(data):
    return data.split(b"\n")


def duplicate_line(data, rng):
    ls = _lines(data)
    k = int(rng.integers(len(ls)))
    return b"\n".join(ls[: k + 1] + [ls[k]] + ls[k + 1:]), f"duplicate line {k + 1}"


def drop_line(data, rng):
    ls = _lines(data)
    k = int(rng.integers(len(ls)))
    return b"\n".join(ls[:k] + ls[k + 1:]), f"drop line {k + 1}"


def swap_lines(data, rng):
    ls = _lines(data)
    i, j = (int(x) for x in rng.integers(len(ls), size=2))
    ls[i], ls[j] = ls[j], ls[i]
    return b"\n".join(ls), f"swap lines {i + 1} and {j + 1}"


def huge_number(data, rng):
    """Replace one run of digits with an extreme or invalid number."""
    runs = [(m.start(), m.end()) for m in __import__("re").finditer(rb"[0-9]+(\.[0-9]+)?", data)]
    if not runs:
        return insert(data, rng)
    s, e = runs[int(rng.integers(len(runs)))]
    h = HUGE[int(rng.integers(len(HUGE)))]
    return data[:s] + h + data[e:], f"number at {s} := {h.decode()}"


def bom(data, rng):
    return b"\xef\xbb\xbf" + data, "UTF-8 BOM"


def crlf(data, rng):
    return data.replace(b"\n", b"\r\n"), "CRLF"


def binary_junk(data, rng):
    junk = rng.integers(0, 256, int(rng.integers(16, 600))).astype(np.uint8).tobytes()
    return (junk if rng.random() < 0.5 else data[: len(data) // 2] + junk), "binary junk"


def deep_nesting(data, rng):
    n = int(rng.choice([100, 5000, 100000]))
    return b"[" * n + (b"]" * n if rng.random() < 0.5 else b""), f"{n} nested ["


MUTATIONS = [flip, set_byte, insert, delete, truncate, nul, duplicate_line, drop_line, swap_lines,
             huge_number, huge_number, bom, crlf, binary_junk]


def mutate(data: bytes, rng, mutations=MUTATIONS) -> tuple[bytes, str]:
    """One to three random mutations in sequence."""
    steps = []
    for _ in range(int(rng.integers(1, 4))):
        m = mutations[int(rng.integers(len(mutations)))]
        data, what = m(data, rng)
        steps.append(what)
    return data, "; ".join(steps)


# ----------------------------------------------------------------------------------------
# the loaders

CASES_PER_FILE = 400  # 9 seed files -> ~3000 mesh cases; plus the landmark cases


def _check_result(exc: BaseException | None, path: Path) -> str | None:
    """None if the outcome is allowed, else what went wrong."""
    if exc is None:
        return None
    if not isinstance(exc, EStopMotionError):
        return f"{type(exc).__name__}: {exc}"
    if exc.path != str(path):
        return f"error does not name the file: {exc}"
    return None


@pytest.fixture(scope="module")
def seeds(tmp_path_factory):
    return seed_files(tmp_path_factory.mktemp("seeds"))


@pytest.mark.parametrize("name", ["tex.obj", "tex.mtl", "demo.obj", "bin.ply", "ascii.ply", "shape.off",
                                  "ascii.stl", "bin.stl", "shape.glb"])
def test_mutated_mesh_files_load_or_raise_a_user_error(seeds, tmp_path, name):
    rng = np.random.default_rng(sum(name.encode()))
    target = tmp_path / ("tex.obj" if name == "tex.mtl" else name)
    if name == "tex.mtl":  # the material file is fuzzed beneath an intact OBJ
        target.write_bytes(seeds["tex.obj"])
    elif name == "tex.obj":
        (tmp_path / "tex.mtl").write_bytes(seeds["tex.mtl"])
    failures = []
    for case in range(CASES_PER_FILE):
        data, what = mutate(seeds[name], rng)
        (tmp_path / name).write_bytes(data)
        exc = None
        try:
            mesh = load_mesh(target)
        except Exception as e:  # noqa: BLE001  (what is being tested)
            exc = e
        else:
            assert mesh.F.shape[1] == 3 and mesh.F.min() >= 0 and mesh.F.max() < mesh.n_vertices
            assert np.isfinite(mesh.V).all()
        problem = _check_result(exc, target)
        if problem:
            failures.append(f"case {case} ({what}): {problem}")
    assert not failures, f"{len(failures)} of {CASES_PER_FILE} cases:\n" + "\n".join(failures[:10])


def test_mutated_landmark_files_load_or_raise_a_user_error(tmp_path):
    rng = np.random.default_rng(7)
    target_V = icosphere(1)[0]
    seed = landmark_seed()
    p = tmp_path / "pose.landmarks.json"
    failures = []
    for case in range(600):
        data, what = mutate(seed, rng, MUTATIONS + [deep_nesting])
        p.write_bytes(data)
        try:
            lm = load_landmarks(p, 20, target_V)
        except Exception as e:  # noqa: BLE001
            problem = _check_result(e, p)
            if problem:
                failures.append(f"case {case} ({what}): {problem}")
        else:
            assert len(lm) >= 3 and np.isfinite(lm.target_point).all()
    assert not failures, f"{len(failures)} cases:\n" + "\n".join(failures[:10])


# ----------------------------------------------------------------------------------------
# through the CLI: exit 0 or 2 (never 1, an internal error), one error line on stderr


@pytest.mark.parametrize("name", ["tex.obj", "demo.obj", "bin.ply", "ascii.ply", "shape.off", "ascii.stl",
                                  "bin.stl", "shape.glb"])
def test_mutated_files_through_the_cli(seeds, tmp_path, capsys, name):
    from estopmotion.cli import main

    rng = np.random.default_rng(1000 + sum(name.encode()))
    if name == "tex.obj":
        (tmp_path / "tex.mtl").write_bytes(seeds["tex.mtl"])
    p = tmp_path / name
    failures = []
    for case in range(12):
        data, what = mutate(seeds[name], rng)
        p.write_bytes(data)
        code = main(["info", str(p)])
        cap = capsys.readouterr()
        lines = cap.err.strip().splitlines()
        if code == 0 and not cap.err:
            continue
        if code != 2 or len(lines) != 1 or not lines[0].startswith(f"error: {p}: "):
            failures.append(f"case {case} ({what}): exit {code}, stderr {cap.err!r}")
    assert not failures, "\n".join(failures[:10])

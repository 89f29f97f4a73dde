"""The landmark picker's server without a browser: endpoints, Save validation, safety, CLI.

A real :func:`estopmotion.picker.serve` on port 0 in a thread, spoken to with http.client,
for the bundled demo template and its first pose.
"""
from __future__ import annotations

import http.client
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from estopmotion.cli import main
from estopmotion.landmarks import FORMAT
from estopmotion.io import load_mesh
from estopmotion.picker import MAX_BODY, PickerSession, serve

DEMO = Path(__file__).resolve().parents[1] / "src" / "estopmotion" / "data" / "demo"
TEMPLATE, SCAN = DEMO / "template.obj", DEMO / "pose_0.obj"
GOOD = [{"source_vertex": 1263, "target_vertex": 1142}, {"source_vertex": 25, "target_vertex": 464},
        {"source_vertex": 38, "target_vertex": 1107}, {"source_vertex": 22, "target_vertex": 1638}]


@pytest.fixture(scope="module")
def meshes():
    return load_mesh(TEMPLATE), load_mesh(SCAN)


class Client:
    """A running picker server and a few helpers to talk to it."""

    def __init__(self, session: PickerSession, server):
        self.session, self.server = session, server
        self.port = server.server_address[1]

    def request(self, method: str, path: str, body: bytes | None = None, headers: dict | None = None):
        conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=10)
        try:
            conn.request(method, path, body=body, headers=headers or {})
            res = conn.getresponse()
            return res.status, res.getheader("Content-Type", ""), res.read()
        finally:
            conn.close()

    def save(self, body, *, token: str | None = None, ctype: str = "application/json"):
        raw = body if isinstance(body, bytes) else json.dumps(body).encode()
        status, _, data = self.request("POST", "/api/save", raw, {
            "Content-Type": ctype, "X-Picker-Token": self.session.token if token is None else token})
        return status, json.loads(data)


@pytest.fixture
def picker(meshes, tmp_path):
    session = PickerSession(meshes[0], meshes[1], tmp_path / "picked.json")
    server = serve(session, 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield Client(session, server)
    server.shutdown()
    server.server_close()


def test_binds_to_loopback_only(picker):
    host, port = picker.server.socket.getsockname()[:2]
    assert host == "127.0.0.1" and port > 0
    assert picker.server.server_address[0] == "127.0.0.1"


def test_page_static_and_session(picker, meshes):
    conn = http.client.HTTPConnection("127.0.0.1", picker.port, timeout=10)
    conn.request("GET", "/")
    res = conn.getresponse()
    status, ctype, page, csp = res.status, res.getheader("Content-Type"), res.read(), res.getheader("Content-Security-Policy")
    conn.close()
    assert status == 200 and ctype.startswith("text/html")
    assert "frame-ancestors 'none'" in csp and "script-src 'self' 'sha256-" in csp
    assert picker.session.token.encode() in page and b"template.obj" in page and b"pose_0.obj" in page
    for path, kind in [("/static/picker.js", "javascript"), ("/static/picker.css", "css"),
                       ("/static/vendor/three.module.js", "javascript"), ("/static/vendor/three.core.js", "javascript"),
                       ("/static/vendor/addons/controls/OrbitControls.js", "javascript")]:
        status, ctype, _ = picker.request("GET", path)
        assert status == 200 and kind in ctype, path
    for path in ["/static/../__init__.py", "/static/%2e%2e/__init__.py", "/static/index.html", "/etc/passwd", "/api/mesh/other"]:
        assert picker.request("GET", path)[0] == 404, path
    status, _, data = picker.request("GET", "/api/session")
    info = json.loads(data)
    assert status == 200 and info["out"] == "picked.json" and info["pairs"] == []
    assert info["template"] == {"name": "template.obj", "n_vertices": meshes[0].n_vertices,
                                "n_faces": meshes[0].n_faces, "has_uv": True, "has_texture": True}
    assert info["scan"]["n_faces"] == meshes[1].n_faces and info["scan"]["has_texture"] is False
    assert str(TEMPLATE.parent) not in data.decode()  # file names only, never full paths


def test_mesh_endpoints_are_compact_binary(picker, meshes):
    for side, mesh in zip(("template", "scan"), meshes):
        status, ctype, data = picker.request("GET", f"/api/mesh/{side}")
        assert status == 200 and ctype == "application/octet-stream"
        assert data[:4] == b"ESMP"
        version, nv, nf, nuv = np.frombuffer(data, "<u4", 4, 4)
        assert (version, nv, nf) == (1, mesh.n_vertices, mesh.n_faces)
        o = 20
        V = np.frombuffer(data, "<f4", nv * 3, o).reshape(-1, 3); o += V.nbytes
        F = np.frombuffer(data, "<u4", nf * 3, o).reshape(-1, 3); o += F.nbytes
        np.testing.assert_allclose(V, mesh.V, rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(F, mesh.F)
        if nuv:
            UV = np.frombuffer(data, "<f4", nuv * 2, o).reshape(-1, 2); o += UV.nbytes
            FUV = np.frombuffer(data, "<u4", nf * 3, o).reshape(-1, 3); o += FUV.nbytes
            np.testing.assert_allclose(UV, mesh.UV, atol=1e-6)
            np.testing.assert_array_equal(FUV, mesh.FUV)
        assert o == len(data)
    status, ctype, png = picker.request("GET", "/api/texture/template")
    assert status == 200 and ctype == "image/png" and png[:8] == b"\x89PNG\r\n\x1a\n"
    assert picker.request("GET", "/api/texture/scan")[0] == 404


def test_save_writes_exactly_the_pairs(picker):
    pairs = GOOD + [{"source_vertex": 7, "target_point": [0.01, 0.02, 0.03]}]
    status, reply = picker.save({"format": FORMAT, "pairs": pairs})
    assert status == 200 and reply["ok"] and reply["n_pairs"] == 5
    doc = json.loads(picker.session.out.read_text())
    assert doc == {"format": FORMAT, "pairs": pairs}
    # the written file is valid for the package's own loader
    from estopmotion.landmarks import load_landmarks
    assert len(load_landmarks(picker.session.out, picker.session.template.n_vertices, picker.session.scan.V)) == 5


BAD_BODIES = {
    "source id out of range": {"format": FORMAT, "pairs": GOOD[:3] + [{"source_vertex": 999999, "target_vertex": 1}]},
    "target id out of range": {"format": FORMAT, "pairs": GOOD[:3] + [{"source_vertex": 5, "target_vertex": -1}]},
    "two pairs": {"format": FORMAT, "pairs": GOOD[:2]},
    "collinear": {"format": FORMAT, "pairs": [{"source_vertex": i, "target_point": [0.01 * i, 0, 0]} for i in range(4)]},
    "duplicate source": {"format": FORMAT, "pairs": GOOD + [{"source_vertex": 25, "target_vertex": 3}]},
    "string id": {"format": FORMAT, "pairs": GOOD[:3] + [{"source_vertex": "12", "target_vertex": 3}]},
    "bool id": {"format": FORMAT, "pairs": GOOD[:3] + [{"source_vertex": True, "target_vertex": 3}]},
    "fractional id": {"format": FORMAT, "pairs": GOOD[:3] + [{"source_vertex": 3.5, "target_vertex": 3}]},
    "point of strings": {"format": FORMAT, "pairs": GOOD[:3] + [{"source_vertex": 5, "target_point": ["a", "b", "c"]}]},
    "point of two": {"format": FORMAT, "pairs": GOOD[:3] + [{"source_vertex": 5, "target_point": [0, 0]}]},
    "point far away": {"format": FORMAT, "pairs": GOOD[:3] + [{"source_vertex": 5, "target_point": [1e6, 0, 0]}]},
    "both targets": {"format": FORMAT, "pairs": GOOD[:3] + [{"source_vertex": 5, "target_vertex": 1, "target_point": [0, 0, 0]}]},
    "pairs not a list": {"format": FORMAT, "pairs": {"0": GOOD[0]}},
    "not an object": GOOD,
    "wrong format": {"format": "estopmotion.landmarks/9", "pairs": GOOD},
    "path field": {"format": FORMAT, "pairs": GOOD, "path": "/tmp/elsewhere.json"},
    "out field": {"format": FORMAT, "pairs": GOOD, "out": "../../evil.json"},
    "path in a pair": {"format": FORMAT, "pairs": GOOD[:3] + [dict(GOOD[3], path="/etc/passwd")]},
    "bad JSON": b'{"format": "estopmotion.landmarks/1", "pairs": [',
    "not UTF-8": b"\xff\xfe{}",
}


@pytest.mark.parametrize("name", list(BAD_BODIES))
def test_bad_save_is_400_and_leaves_the_file(picker, name):
    out = picker.session.out
    assert picker.save({"format": FORMAT, "pairs": GOOD})[0] == 200
    before = out.read_bytes()
    status, reply = picker.save(BAD_BODIES[name])
    assert status == 400 and reply["ok"] is False
    assert reply["error"].startswith("not saved: ") and "\n" not in reply["error"]
    assert out.read_bytes() == before
    assert sorted(p.name for p in out.parent.iterdir()) == ["picked.json"]  # nothing else written


def test_bad_save_without_a_file_writes_nothing(picker):
    assert picker.save(BAD_BODIES["two pairs"])[0] == 400
    assert not picker.session.out.exists() and list(picker.session.out.parent.iterdir()) == []


def test_oversized_body_is_refused(picker):
    body = json.dumps({"format": FORMAT, "pairs": GOOD, "pad": "x" * MAX_BODY}).encode()
    status, reply = picker.save(body)
    assert status == 400 and "more than" in reply["error"]
    assert not picker.session.out.exists()


def test_posts_need_the_token_json_and_the_loopback_host(picker):
    assert picker.save({"format": FORMAT, "pairs": GOOD}, token="")[0] == 403
    assert picker.save({"format": FORMAT, "pairs": GOOD}, token="guess")[0] == 403
    assert picker.save({"format": FORMAT, "pairs": GOOD}, ctype="text/plain")[0] == 400
    status, _, _ = picker.request("GET", "/api/session", headers={"Host": "evil.example:80"})
    assert status == 403
    status, _, _ = picker.request("POST", "/api/save", json.dumps({"format": FORMAT, "pairs": GOOD}).encode(),
                                  {"Host": "evil.example", "Content-Type": "application/json",
                                   "X-Picker-Token": picker.session.token})
    assert status == 403
    assert not picker.session.out.exists()


def test_concurrent_saves_never_tear_the_file(picker):
    a = {"format": FORMAT, "pairs": GOOD}
    b = {"format": FORMAT, "pairs": [dict(p, source_vertex=p["source_vertex"] + 1) for p in GOOD[::-1]]}
    seen, errors, stop = [], [], threading.Event()

    def reader():
        while not stop.is_set():
            try:
                text = picker.session.out.read_text()
            except FileNotFoundError:
                continue
            try:
                seen.append(json.loads(text))
            except json.JSONDecodeError as exc:  # a torn file
                errors.append(str(exc))

    def writer(body):
        for _ in range(10):
            assert picker.save(body)[0] == 200

    threads = [threading.Thread(target=writer, args=(body,)) for body in (a, b)]
    r = threading.Thread(target=reader)
    r.start()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    stop.set()
    r.join()
    assert not errors
    assert json.loads(picker.session.out.read_text()) in (a, b)
    assert all(doc in (a, b) for doc in seen)
    assert [p.name for p in picker.session.out.parent.iterdir()] == ["picked.json"]  # no .part left


def test_done_sets_the_event(picker):
    status, _, _ = picker.request("POST", "/api/done", b"{}", {"Content-Type": "application/json",
                                                               "X-Picker-Token": picker.session.token})
    assert status == 200 and picker.session.done.wait(5)


def test_user_file_names_are_html_escaped(meshes, tmp_path):
    folder = tmp_path / "x"
    folder.mkdir()
    for f in ("template.mtl", "blub_texture.png"):
        shutil.copy(DEMO / f, folder / f)
    weird = folder / "<img src=x onerror=alert(1)>&.obj"
    shutil.copy(TEMPLATE, weird)
    session = PickerSession(load_mesh(weird), meshes[1], tmp_path / "o.json")
    server = serve(session, 0)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        page = Client(session, server).request("GET", "/")[2].decode()
    finally:
        server.shutdown()
        server.server_close()
    assert "<img src=x" not in page
    assert "&lt;img src=x onerror=alert(1)&gt;&amp;.obj" in page


def test_port_in_use_is_an_option_error(picker, meshes, tmp_path):
    from estopmotion.errors import OptionError

    with pytest.raises(OptionError, match="choose another --port"):
        serve(PickerSession(meshes[0], meshes[1], tmp_path / "o.json"), picker.port)


# ---------------------------------------------------------------------------------------
# the command line


def _run(argv, capsys):
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


@pytest.mark.parametrize("case", ["missing template", "garbage scan", "out not json", "out is an input",
                                  "out is a folder", "bad landmarks", "landmarks missing", "bad port"])
def test_cli_bad_inputs_are_one_error_line(case, tmp_path, capsys):
    out = tmp_path / "l.json"
    garbage = tmp_path / "garbage.obj"
    garbage.write_text("this is not a mesh\n")
    bad_lm = tmp_path / "bad.landmarks.json"
    bad_lm.write_text(json.dumps({"format": FORMAT, "pairs": GOOD[:3] + [{"source_vertex": 10**7, "target_vertex": 0}]}))
    folder = tmp_path / "folder.json"
    folder.mkdir()
    argv = {
        "missing template": [str(tmp_path / "nope.obj"), str(SCAN), "--out", str(out)],
        "garbage scan": [str(TEMPLATE), str(garbage), "--out", str(out)],
        "out not json": [str(TEMPLATE), str(SCAN), "--out", str(tmp_path / "l.txt")],
        "out is an input": [str(TEMPLATE), str(garbage), "--out", str(garbage)],
        "out is a folder": [str(TEMPLATE), str(SCAN), "--out", str(folder)],
        "bad landmarks": [str(TEMPLATE), str(SCAN), "--landmarks", str(bad_lm), "--out", str(out)],
        "landmarks missing": [str(TEMPLATE), str(SCAN), "--landmarks", str(tmp_path / "no.json"), "--out", str(out)],
        "bad port": [str(TEMPLATE), str(SCAN), "--out", str(out), "--port", "70000"],
    }[case]
    before = sorted(p.name for p in tmp_path.iterdir())
    code, err = _run(["pick", *argv, "--no-browser"], capsys)
    assert code == 2
    assert len(err) == 1 and err[0].startswith("error: "), err
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written
    if case == "out is an input":
        assert garbage.read_text() == "this is not a mesh\n"


def test_cli_serves_until_done(tmp_path):
    """The real command: prints the URL, serves the pairs of --landmarks, stops on Done, exit 0."""
    lm = DEMO / "template_to_pose_0.landmarks.json"
    out = tmp_path / "edited.json"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"))
    proc = subprocess.Popen(
        [sys.executable, "-c", "import sys; from estopmotion.cli import main; sys.exit(main(sys.argv[1:]))",
         "pick", str(TEMPLATE), str(SCAN), "--landmarks", str(lm), "--out", str(out), "--no-browser"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        line = proc.stdout.readline()
        m = re.search(r"http://127\.0\.0\.1:(\d+)/", line)
        assert m, line
        port = int(m.group(1))
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        conn.request("GET", "/api/session")
        info = json.loads(conn.getresponse().read())
        assert info["pairs"] == json.loads(lm.read_text())["pairs"]
        conn.request("GET", "/")
        token = re.search(rb'name="picker-token" content="([^"]+)"', conn.getresponse().read()).group(1).decode()
        hdr = {"Content-Type": "application/json", "X-Picker-Token": token}
        conn.request("POST", "/api/save", json.dumps({"format": FORMAT, "pairs": info["pairs"][:5]}), hdr)
        assert conn.getresponse().status == 200
        conn.request("POST", "/api/done", "{}", hdr)
        assert conn.getresponse().status == 200
        conn.close()
        assert proc.wait(timeout=20) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert json.loads(out.read_text())["pairs"] == info["pairs"][:5]


def test_cli_ctrl_c_stops_cleanly(tmp_path):
    out = tmp_path / "l.json"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1] / "src"))
    proc = subprocess.Popen(
        [sys.executable, "-c", "import sys; from estopmotion.cli import main; sys.exit(main(sys.argv[1:]))",
         "pick", str(TEMPLATE), str(SCAN), "--out", str(out), "--no-browser"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        assert "http://127.0.0.1:" in proc.stdout.readline()
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr
    assert "picker: stopped" in stdout and "not written" in stdout
    assert not out.exists()


def test_suggestions_endpoint_serves_the_sessions_suggestions(meshes, tmp_path):
    """GET /api/suggestions: the session's suggested pairs (empty without); never a write."""
    tpl, scn = meshes
    sug = ({"source_vertex": 1263, "target_vertex": 1142, "confidence": 0.9},)
    for given, expect in (((), []), (sug, list(sug))):
        session = PickerSession(tpl, scn, tmp_path / "out.json", suggested=given)
        server = serve(session)
        threading.Thread(target=server.serve_forever, daemon=True).start()
        try:
            c = Client(session, server)
            status, _, body = c.request("GET", "/api/suggestions", headers={"Host": f"127.0.0.1:{c.port}"})
            assert status == 200 and json.loads(body)["pairs"] == expect
            _, _, info = c.request("GET", "/api/session", headers={"Host": f"127.0.0.1:{c.port}"})
            assert json.loads(info)["n_suggested"] == len(expect)
        finally:
            server.shutdown()
            server.server_close()
        assert not (tmp_path / "out.json").exists()

"""The landmark picker: a local web page for clicking template -> scan point pairs.

:func:`serve` starts a :class:`http.server.ThreadingHTTPServer` bound to ``127.0.0.1`` only.
The page (``static/``, three.js vendored in ``static/vendor/``) fetches both meshes as
compact binary, lets the user click pairs and POSTs them to ``/api/save``; the server
validates them with :func:`estopmotion.landmarks.resolve_landmarks` and writes the one
output file of the :class:`PickerSession` atomically.  No path ever comes from the page.

Endpoints (all but ``/`` and ``/static/...`` are under ``/api``)::

    GET  /                      the page (file names HTML-escaped, session token in a meta tag)
    GET  /static/<file>         picker.js, picker.css, vendor/... (a fixed list, nothing else)
    GET  /api/session           JSON: both meshes' names and sizes, the pairs to start from
    GET  /api/mesh/<side>       binary mesh, see :func:`encode_mesh` (side: template | scan)
    GET  /api/texture/<side>    the texture image, 404 when the mesh has none
    GET  /api/suggestions       JSON {"pairs": [...]}: suggested pairs with a "confidence" each
                                (``pick --suggest``; empty without), for the page to accept or reject
    POST /api/save              body {"format": ..., "pairs": [...]}: validate, write, 200/400
    POST /api/done              the user is finished: :attr:`PickerSession.done` is set

POSTs need the header ``X-Picker-Token`` (from the page's meta tag) and a JSON content type,
so another web site open in the same browser cannot save through the picker.
"""
from __future__ import annotations

import base64
import hashlib
import html
import io
import json
import re
import secrets
import struct
import threading
from dataclasses import dataclass, field
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path

import numpy as np

from ..errors import EStopMotionError, OptionError
from ..fileio import write_json_atomic
from ..landmarks import FORMAT, LandmarkPairs, parse_landmarks, resolve_landmarks
from ..io import texture_image
from ..mesh import Mesh

HOST = "127.0.0.1"
MAX_BODY = 1 << 20  # bytes: a Save body larger than this is refused unread
MESH_MAGIC = b"ESMP"
MESH_VERSION = 1
SIDES = ("template", "scan")
STATIC = Path(__file__).resolve().parent / "static"
_PAIR_KEYS = {"source_vertex", "target_vertex", "target_point"}
_BODY_KEYS = {"format", "pairs"}
_CONTENT_TYPES = {".js": "text/javascript; charset=utf-8", ".css": "text/css; charset=utf-8",
                  ".html": "text/html; charset=utf-8", ".md": "text/plain; charset=utf-8", "": "text/plain; charset=utf-8"}


class SaveError(EStopMotionError):
    """A Save body the picker refuses (answered with HTTP 400 and this one-line message)."""


def encode_mesh(mesh: Mesh) -> bytes:
    """The binary the page reads: little-endian header, then four packed arrays.

    Layout: ``b"ESMP"``, then uint32 ``version, n_vertices, n_faces, n_uv``, then float32
    positions ``(n_vertices, 3)``, uint32 faces ``(n_faces, 3)``, float32 UVs ``(n_uv, 2)``
    and uint32 face-corner UV indices ``(n_faces, 3)`` (the last two absent when
    ``n_uv == 0``).  Every array starts on a 4-byte boundary.
    """
    n_uv = len(mesh.UV) if mesh.has_uv else 0
    parts = [MESH_MAGIC, struct.pack("<4I", MESH_VERSION, mesh.n_vertices, mesh.n_faces, n_uv),
             mesh.V.astype("<f4").tobytes(), mesh.F.astype("<u4").tobytes()]
    if n_uv:
        parts += [mesh.UV.astype("<f4").tobytes(), mesh.FUV.astype("<u4").tobytes()]
    return b"".join(parts)


def _texture_bytes(mesh: Mesh) -> tuple[bytes, str] | None:
    """The mesh's texture as (image bytes, content type), or None (no UVs or no image)."""
    if not mesh.has_uv or mesh.material is None:
        return None
    tex = mesh.material.texture
    if tex is not None and Path(tex).suffix.lower() in (".png", ".jpg", ".jpeg") and Path(tex).is_file():
        kind = "image/png" if Path(tex).suffix.lower() == ".png" else "image/jpeg"
        return Path(tex).read_bytes(), kind
    img = texture_image(mesh)
    if img is None:
        return None
    buf = io.BytesIO()
    img.convert("RGBA").save(buf, format="PNG")
    return buf.getvalue(), "image/png"


def pairs_for_page(pairs: LandmarkPairs | None) -> list[dict]:
    """Validated pairs as the page (and the file format) spell them."""
    if pairs is None:
        return []
    out = []
    for s, tv, tp in zip(pairs.source_vertex.tolist(), pairs.target_vertex.tolist(), pairs.target_point.tolist()):
        out.append({"source_vertex": s, "target_vertex": tv} if tv >= 0 else {"source_vertex": s, "target_point": tp})
    return out


@dataclass(frozen=True, eq=False)
class PickerSession:
    """What one picker run serves: the two meshes, the pairs to start from and the one output.

    Attributes:
        template: the source mesh (pairs' ``source_vertex``).
        scan: the target mesh (pairs' ``target_vertex`` / ``target_point``).
        out: the only file the server ever writes (``.json``).
        initial: validated pairs to start editing from (``--landmarks``), or None.
        token: secret the page sends with every POST.
        done: set when the page says Done.
        lock: serialises Saves, so the last complete write wins and none is torn.
        suggested: suggested pairs (``{"source_vertex", "target_vertex", "confidence"}`` each,
            from :func:`estopmotion.correspond.suggest_pairs`) the page offers; empty: none.
    """

    template: Mesh
    scan: Mesh
    out: Path
    initial: LandmarkPairs | None = None
    token: str = field(default_factory=lambda: secrets.token_urlsafe(24))
    done: threading.Event = field(default_factory=threading.Event, repr=False)
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)
    suggested: tuple = ()
    _cache: dict = field(default_factory=dict, repr=False)

    def mesh(self, side: str) -> Mesh:
        return self.template if side == "template" else self.scan

    def mesh_bytes(self, side: str) -> bytes:
        """:func:`encode_mesh` of one side, computed once."""
        key = ("mesh", side)
        if key not in self._cache:
            self._cache[key] = encode_mesh(self.mesh(side))
        return self._cache[key]

    def texture(self, side: str) -> tuple[bytes, str] | None:
        key = ("tex", side)
        if key not in self._cache:
            self._cache[key] = _texture_bytes(self.mesh(side))
        return self._cache[key]

    def info(self) -> dict:
        """The session as the page sees it (file names only, never full paths)."""
        def one(side):
            m = self.mesh(side)
            return {"name": Path(m.name).name, "n_vertices": m.n_vertices, "n_faces": m.n_faces,
                    "has_uv": m.has_uv, "has_texture": self.texture(side) is not None}
        return {"format": FORMAT, "template": one("template"), "scan": one("scan"), "out": self.out.name,
                "pairs": pairs_for_page(self.initial), "n_suggested": len(self.suggested)}

    def validate(self, body: bytes) -> dict:
        """Check a Save body and return the landmark document to write (raises :class:`SaveError`)."""
        try:
            data = json.loads(body.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise SaveError(f"not saved: the body is not valid JSON ({exc})") from None
        if not isinstance(data, dict):
            raise SaveError("not saved: expected a JSON object with 'pairs'")
        extra = sorted(set(data) - _BODY_KEYS)
        if extra:
            raise SaveError(f"not saved: unknown field {extra[0]!r}; the picker writes only {self.out.name} "
                            "(chosen with --out), the page cannot name files")
        data.setdefault("format", FORMAT)
        try:
            raw = parse_landmarks(data)
            for i, p in enumerate(raw):
                bad = sorted(set(p) - _PAIR_KEYS)
                if bad:
                    raise SaveError(f"not saved: pair {i} has an unknown field {bad[0]!r}")
                if "target_point" in p and not _three_numbers(p["target_point"]):
                    raise SaveError(f"not saved: pair {i}: target_point must be three finite numbers")
            pairs = resolve_landmarks(raw, self.template.n_vertices, self.scan.V)
        except SaveError:
            raise
        except EStopMotionError as exc:
            raise SaveError(f"not saved: {exc.problem}") from None
        self._check_points_near_scan(pairs)
        return {"format": FORMAT, "pairs": pairs_for_page(pairs)}

    def _check_points_near_scan(self, pairs: LandmarkPairs) -> None:
        """A free ``target_point`` must lie in the scan's bounding box (with a 5 % margin)."""
        free = pairs.target_vertex < 0
        if not free.any():
            return
        lo, hi = self.scan.V.min(axis=0), self.scan.V.max(axis=0)
        pad = 0.05 * float(np.linalg.norm(hi - lo))
        P = pairs.target_point[free]
        far = np.flatnonzero(((P < lo - pad) | (P > hi + pad)).any(axis=1))
        if len(far):
            i = int(np.flatnonzero(free)[far[0]])
            raise SaveError(f"not saved: pair {i}: target_point is far outside the scan")

    def save(self, body: bytes) -> dict:
        """Validate and write the body to :attr:`out` atomically; returns the written document."""
        doc = self.validate(body)
        with self.lock:
            write_json_atomic(self.out, doc)
        return doc


def suggestions_for_page(suggestions) -> tuple:
    """:class:`estopmotion.correspond.Suggestions` as the page's pair dicts (with ``confidence``)."""
    return tuple({"source_vertex": int(s), "target_vertex": int(t), "confidence": round(float(c), 4)}
                 for s, t, c in zip(suggestions.source_vertex, suggestions.target_vertex, suggestions.confidence))


def _three_numbers(value) -> bool:
    return (isinstance(value, list) and len(value) == 3
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value)
            and bool(np.isfinite(np.asarray(value, dtype=np.float64)).all()))


def _static_files() -> dict[str, Path]:
    """URL path -> file, for every file shipped under ``static/`` (fixed when the server starts)."""
    files = {}
    for p in sorted(STATIC.rglob("*")):
        if p.is_file() and p.name != "index.html":
            files["/static/" + p.relative_to(STATIC).as_posix()] = p
    return files


class _Handler(BaseHTTPRequestHandler):
    server_version = "estopmotion-picker"
    session: PickerSession  # set on the subclass made by serve()
    static: dict[str, Path]
    quiet: bool = True

    # -- plumbing ---------------------------------------------------------------------------

    def log_message(self, format, *args):  # noqa: A002 - http.server's signature
        if not self.quiet:
            super().log_message(format, *args)

    def _send(self, status: int, body: bytes, ctype: str, cache: bool = False, extra=None) -> None:
        self.send_response(status)
        if extra is not None:
            extra(body)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "max-age=3600" if cache else "no-store")
        self.send_header("X-Content-Type-Options", "nosniff")
        self.send_header("Referrer-Policy", "no-referrer")
        self.end_headers()
        if self.command != "HEAD":
            self.wfile.write(body)

    def _json(self, status: int, obj) -> None:
        self._send(status, json.dumps(obj).encode("utf-8"), "application/json")

    def _error(self, status: int, message: str) -> None:
        self._json(status, {"ok": False, "error": message})

    def _host_ok(self) -> bool:
        """Only requests addressed to this server by its loopback name (no DNS rebinding)."""
        port = self.server.server_address[1]
        return self.headers.get("Host", "") in (f"{HOST}:{port}", f"localhost:{port}")

    # -- GET --------------------------------------------------------------------------------

    def do_GET(self):  # noqa: N802 - http.server's naming
        if not self._host_ok():
            return self._error(HTTPStatus.FORBIDDEN, "wrong Host header")
        path = self.path.split("?", 1)[0]
        if path in ("/", "/index.html"):
            page = self._page()
            return self._send(200, page, "text/html; charset=utf-8", extra=self._page_headers)
        if path in self.static:
            f = self.static[path]
            return self._send(200, f.read_bytes(), _CONTENT_TYPES.get(f.suffix, "application/octet-stream"),
                              cache="/vendor/" in path)
        if path == "/favicon.ico":
            return self._send(HTTPStatus.NO_CONTENT, b"", "image/x-icon", cache=True)
        if path == "/api/session":
            return self._json(200, self.session.info())
        if path == "/api/suggestions":
            return self._json(200, {"pairs": [dict(p) for p in self.session.suggested]})
        for side in SIDES:
            if path == f"/api/mesh/{side}":
                return self._send(200, self.session.mesh_bytes(side), "application/octet-stream")
            if path == f"/api/texture/{side}":
                tex = self.session.texture(side)
                if tex is None:
                    return self._error(HTTPStatus.NOT_FOUND, f"the {side} has no texture")
                return self._send(200, tex[0], tex[1], cache=True)
        return self._error(HTTPStatus.NOT_FOUND, "no such page")

    do_HEAD = do_GET

    def _page_headers(self, page: bytes) -> None:
        """A content security policy: only this server's scripts (and the inline import map,
        by hash), no framing, no forms, no other hosts."""
        m = re.search(rb'<script type="importmap">(.*?)</script>', page, re.S)
        digest = base64.b64encode(hashlib.sha256(m.group(1) if m else b"").digest()).decode()
        self.send_header("Content-Security-Policy",
                         f"default-src 'self'; script-src 'self' 'sha256-{digest}'; style-src 'self'; "
                         "img-src 'self' data: blob:; connect-src 'self'; frame-ancestors 'none'; "
                         "base-uri 'none'; form-action 'none'")

    def _page(self) -> bytes:
        s = self.session
        text = (STATIC / "index.html").read_text(encoding="utf-8")
        names = {"{{TEMPLATE}}": Path(s.template.name).name, "{{SCAN}}": Path(s.scan.name).name,
                 "{{OUT}}": s.out.name, "{{TOKEN}}": s.token}
        for k, v in names.items():
            text = text.replace(k, html.escape(v, quote=True))
        return text.encode("utf-8")

    # -- POST -------------------------------------------------------------------------------

    def do_POST(self):  # noqa: N802
        if not self._host_ok():
            return self._error(HTTPStatus.FORBIDDEN, "wrong Host header")
        body = self._read_body()
        if body is None:
            return
        if self.path == "/api/save":
            try:
                doc = self.session.save(body)
            except SaveError as exc:
                return self._error(HTTPStatus.BAD_REQUEST, str(exc))
            except EStopMotionError as exc:  # the output location went away or filled up
                return self._error(HTTPStatus.INTERNAL_SERVER_ERROR, f"not saved: {exc}")
            return self._json(200, {"ok": True, "n_pairs": len(doc["pairs"]),
                                    "message": f"saved {len(doc['pairs'])} pairs to {self.session.out.name}"})
        if self.path == "/api/done":
            self._json(200, {"ok": True})
            self.session.done.set()
            return None
        return self._error(HTTPStatus.NOT_FOUND, "no such endpoint")

    def _read_body(self) -> bytes | None:
        """The request body after the token, content-type and size checks (None: answered)."""
        if not secrets.compare_digest(self.headers.get("X-Picker-Token", ""), self.session.token):
            self._error(HTTPStatus.FORBIDDEN, "not saved: missing or wrong session token (reload the page)")
            return None
        if self.headers.get("Content-Type", "").split(";")[0].strip().lower() != "application/json":
            self._error(HTTPStatus.BAD_REQUEST, "not saved: the body must be application/json")
            return None
        try:
            n = int(self.headers.get("Content-Length", ""))
        except ValueError:
            n = -1
        if n < 0:
            self._error(HTTPStatus.BAD_REQUEST, "not saved: a Content-Length header is needed")
            return None
        if n > MAX_BODY:
            self._discard(n)
            self._error(HTTPStatus.BAD_REQUEST, f"not saved: the body is {n} bytes, more than {MAX_BODY} allowed")
            return None
        return self.rfile.read(n)


    def _discard(self, n: int) -> None:
        """Drop an oversized body without keeping it: drained in chunks when it is moderately
        large (so the client reads our answer instead of a connection reset), else the
        connection is closed after the answer."""
        self.close_connection = True
        if n > 8 * MAX_BODY:
            return
        while n > 0:
            chunk = self.rfile.read(min(n, 1 << 16))
            if not chunk:
                return
            n -= len(chunk)


def serve(session: PickerSession, port: int = 0, *, quiet: bool = True) -> ThreadingHTTPServer:
    """Bind the picker's HTTP server to ``127.0.0.1:port`` (0: a free port) and return it.

    The caller runs ``server.serve_forever()`` (in a thread for tests) and
    ``server.shutdown()`` / ``server.server_close()`` when done.  A port in use is an
    :class:`~estopmotion.errors.OptionError`.
    """
    if not 0 <= int(port) <= 65535:
        raise OptionError(f"--port must be 0..65535, got {port}")
    handler = type("PickerHandler", (_Handler,), {"session": session, "static": _static_files(), "quiet": quiet})
    try:
        server = ThreadingHTTPServer((HOST, int(port)), handler)
    except OSError as exc:
        raise OptionError(f"cannot listen on {HOST}:{port}: {exc.strerror or exc}; choose another --port "
                          "or leave it out for a free one") from None
    server.daemon_threads = True
    return server


def url_of(server: ThreadingHTTPServer) -> str:
    host, port = server.server_address[:2]
    return f"http://{host}:{port}/"

"""The stage cache under ``OUT/.cache/``, its keys, and the lock that keeps one run per OUT.

Keys: :func:`stage_key` hashes the stage name, :func:`source_digest` (every ``.py`` file of the
installed ``estopmotion`` package and ``__version__``, hashed once per process), the stage's
options and the digests of its inputs.  Any edit anywhere in the package therefore changes
every key: a changed kernel can never reuse a result computed by the old one.

Entries: ``OUT/.cache/<stage>-<key>.<sha256>.npz``; the name carries the SHA-256 of the
file's bytes, checked on every read.  A damaged entry (zeroed, truncated, rewritten) is
deleted and reported through :attr:`Cache.notes`, and the stage recomputes it.

Lock: :func:`out_lock` creates ``OUT/.estopmotion.lock`` (``O_EXCL``, holding the PID) for
the duration of a run; a second run into the same OUT fails with an :class:`OptionError`,
a lock left by a dead process is taken over, and the leftovers of a killed run (hidden
``.*.part*`` files of :mod:`estopmotion.fileio`'s atomic writers) are removed once the lock
is held.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import json
import os
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import OptionError
from ..fileio import atomic_path
from ..fileio import remove_leftovers as fileio_remove_leftovers

CACHE_DIR = ".cache"
LOCK_FILE = ".estopmotion.lock"

_PACKAGE_ROOT = Path(__file__).resolve().parent.parent
_SOURCE_DIGEST: dict[str, str] = {}


def sha256_bytes(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def file_digest(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    return sha256_bytes(Path(path).read_bytes())


def source_digest(root: Path | None = None) -> str:
    """SHA-256 over every ``.py`` and ``.js`` file under the package (relative path and bytes) and
    ``__version__`` (the ``.js`` files are code too: report.html's viewer and the three.js it embeds).

    Computed once per process (per ``root``; default the installed package).
    """
    root = Path(root) if root is not None else _PACKAGE_ROOT
    k = str(root)
    if k not in _SOURCE_DIGEST:
        h = hashlib.sha256(__version__.encode())
        for f in sorted(p for p in root.rglob("*") if p.suffix in (".py", ".js")):
            if "__pycache__" in f.parts:
                continue
            h.update(f.relative_to(root).as_posix().encode() + b"\0")
            h.update(f.read_bytes())
            h.update(b"\0")
        _SOURCE_DIGEST[k] = h.hexdigest()
    return _SOURCE_DIGEST[k]


def jsonable(o):
    """``o`` as plain JSON values (dataclasses, arrays, paths; non-finite floats -> None)."""
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return {f.name: jsonable(getattr(o, f.name)) for f in dataclasses.fields(o)}
    if isinstance(o, dict):
        return {str(k): jsonable(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [jsonable(v) for v in o]
    if isinstance(o, np.ndarray):
        return jsonable(o.tolist())
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, float) and not np.isfinite(o):
        return None
    if isinstance(o, (str, int, float, bool)) or o is None:
        return o
    if isinstance(o, Path):
        return str(o)
    return repr(o)


def stage_key(stage: str, *parts) -> str:
    """24 hex digits from the stage name, :func:`source_digest` and ``parts`` (options, input digests)."""
    h = hashlib.sha256(stage.encode())
    h.update(source_digest().encode())
    h.update(json.dumps(jsonable(parts), sort_keys=True).encode())
    return h.hexdigest()[:24]


class Cache:
    """``OUT/.cache/<stage>-<key>.<sha256>.npz`` entries, written atomically, verified on read.

    :attr:`notes` collects one line per damaged entry found (the run reports them as
    warnings).
    """

    def __init__(self, out_dir: str | Path):
        self.dir = Path(out_dir) / CACHE_DIR
        self.notes: list[str] = []

    def _entries(self, stage: str, key: str) -> list[Path]:
        if not self.dir.is_dir():
            return []
        return sorted(self.dir.glob(f"{stage}-{key}.*.npz"))

    def load(self, stage: str, key: str) -> dict | None:
        """The entry's arrays and ``meta`` dict, or None when missing or damaged (then deleted)."""
        for p in self._entries(stage, key):
            want = p.name[len(f"{stage}-{key}."):-len(".npz")]
            try:
                data = p.read_bytes()
                if sha256_bytes(data) != want:
                    raise ValueError("content does not match its SHA-256")
                return _parse(data)
            except Exception:  # noqa: BLE001 - any damage means: recompute
                self.notes.append(f"cache entry {p.name} was damaged; recomputed")
                with contextlib.suppress(OSError):
                    p.unlink()
        return None

    def save(self, stage: str, key: str, arrays: dict, meta: dict) -> dict:
        """Write an entry (replacing older ones of the same key); returns it as :meth:`load` would."""
        buf = io.BytesIO()
        np.savez(buf, meta=np.array(json.dumps(jsonable(meta))), **arrays)
        data = buf.getvalue()
        dest = self.dir / f"{stage}-{key}.{sha256_bytes(data)}.npz"
        for old in self._entries(stage, key):
            if old != dest:
                with contextlib.suppress(OSError):
                    old.unlink()
        with atomic_path(dest) as tmp:
            tmp.write_bytes(data)
        return _parse(data)


def _parse(data: bytes) -> dict:
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        out = {k: z[k] for k in z.files}
    out["meta"] = json.loads(str(out["meta"]))
    return out


# ----------------------------------------------------------------------------------------
# one run per OUT


_HELD: dict[str, int] = {}  # lock path -> nesting depth in this process


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    except OSError:
        return False
    return True


def _read_pid(path: Path) -> int:
    try:
        return int(path.read_text().split()[0])
    except (OSError, ValueError, IndexError):
        return -1


def _create(lock: Path) -> bool:
    """Create ``lock`` holding our PID; False when it exists."""
    try:
        fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        return False
    with os.fdopen(fd, "w") as f:
        f.write(f"{os.getpid()}\n")
    return True


def _take_over_stale(lock: Path, dead_pid: int) -> None:
    """Remove ``lock`` if it still holds ``dead_pid``, under a takeover guard (one process at a time).

    Without the guard two runs could both see the dead PID, and the second would delete the
    lock the first had just created.
    """
    guard = lock.with_name(lock.name + ".takeover")
    if not _create(guard):
        with contextlib.suppress(OSError):  # a guard older than 10 s belongs to a killed run
            if time.time() - guard.stat().st_mtime > 10:
                guard.unlink()
        time.sleep(0.05)
        return
    try:
        if _read_pid(lock) == dead_pid:
            with contextlib.suppress(OSError):
                lock.unlink()
    finally:
        with contextlib.suppress(OSError):
            guard.unlink()


def _acquire(out: Path) -> Path:
    lock = out / LOCK_FILE
    out.mkdir(parents=True, exist_ok=True)
    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        if _create(lock):
            return lock
        pid = _read_pid(lock)
        if pid == -1:  # just created, PID not written yet -- or left empty by a run killed right then
            with contextlib.suppress(OSError):
                if time.time() - lock.stat().st_mtime > 2:
                    _take_over_stale(lock, -1)
            time.sleep(0.02)
            continue
        if _pid_alive(pid):
            raise OptionError(f"{out} is in use by PID {pid} (another estopmotion run); "
                              "wait for it or choose another --out")
        _take_over_stale(lock, pid)
    raise OptionError(f"cannot take the lock {lock}: remove it if no estopmotion run uses {out}")


def remove_leftovers(out: Path) -> list[Path]:
    """Delete what killed runs left in OUT and OUT/.cache (:func:`estopmotion.fileio.remove_leftovers`)."""
    return fileio_remove_leftovers(out) + fileio_remove_leftovers(Path(out) / CACHE_DIR)


@contextlib.contextmanager
def out_lock(out_dir: str | Path) -> Iterator[Path]:
    """Hold ``OUT/.estopmotion.lock`` while the block runs (re-entrant within one process).

    Raises :class:`OptionError` when another live process holds it.  On first entry the
    leftovers of killed runs are removed (:func:`remove_leftovers`).
    """
    out = Path(out_dir)
    k = str(out.resolve() / LOCK_FILE)
    if _HELD.get(k):
        _HELD[k] += 1
        try:
            yield out / LOCK_FILE
        finally:
            _HELD[k] -= 1
        return
    lock = _acquire(out)
    _HELD[k] = 1
    try:
        remove_leftovers(out)
        yield lock
    finally:
        _HELD.pop(k, None)
        if _read_pid(lock) == os.getpid():
            with contextlib.suppress(OSError):
                lock.unlink()

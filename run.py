#!/usr/bin/env python3
"""One entry point for a fresh machine: `python3 run.py demo` or `python3 run.py test`.

Creates `.venv` in the repository root on first use (and again whenever pyproject.toml
changes), installs E-StopMotion into it in editable mode with its test and USD extras, then runs
the demo reconstruction or the test suite inside it.  Needs nothing but Python >= 3.11.
"""
from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / ("python.exe" if os.name == "nt" else "python")
STAMP = VENV / ".estopmotion-installed"


def _say(msg: str) -> None:
    print(f"[run.py] {msg}", flush=True)


EXTRAS = "test,usd"


def _wanted_stamp() -> str:
    # reinstall whenever the pinned dependencies or the extras we ask for change
    return hashlib.sha256((ROOT / "pyproject.toml").read_bytes() + EXTRAS.encode()).hexdigest()


def ensure_venv() -> None:
    if sys.version_info < (3, 11):
        sys.exit(f"error: Python >= 3.11 is needed, this is {sys.version.split()[0]}")
    if not PY.exists():
        _say(f"creating virtual environment {VENV}")
        venv.EnvBuilder(with_pip=True, clear=True).create(VENV)
    if STAMP.exists() and STAMP.read_text().strip() == _wanted_stamp():
        return
    _say("installing estopmotion and its pinned dependencies (first run takes a minute or two)")
    subprocess.check_call([str(PY), "-m", "pip", "install", "-q", "--upgrade", "pip"])
    subprocess.check_call([str(PY), "-m", "pip", "install", "-q", "-e", f"{ROOT}[{EXTRAS}]"])
    _try_fast_solver()
    STAMP.write_text(_wanted_stamp())


def _try_fast_solver() -> None:
    """Best effort: CHOLMOD supernodal (scikit-sparse, the `fast` extra) for faster solves.

    It builds only against Debian's libsuitesparse-dev, which we install when we are root on
    an apt system.  Any failure leaves the pure-wheel setup (cholespy) in place, which every
    stage supports; set ESTOPMOTION_NO_FAST=1 to skip this step.
    """
    if os.environ.get("ESTOPMOTION_NO_FAST"):
        return
    try:
        if subprocess.call([str(PY), "-c", "import sksparse.cholmod"], stderr=subprocess.DEVNULL) == 0:
            return
        have_dev = shutil.which("dpkg") and subprocess.call(
            ["dpkg", "-s", "libsuitesparse-dev"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) == 0
        if not have_dev:
            if not (hasattr(os, "geteuid") and os.geteuid() == 0 and shutil.which("apt-get")):
                _say("optional fast solver skipped (needs libsuitesparse-dev); using cholespy")
                return
            _say("installing libsuitesparse-dev for the optional fast sparse solver")
            env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
            subprocess.run(["apt-get", "update", "-qq"], check=True, env=env, timeout=600,
                           stdout=subprocess.DEVNULL)
            subprocess.run(["apt-get", "install", "-y", "-qq", "libsuitesparse-dev", "libopenblas0-pthread"],
                           check=True, env=env, timeout=900, stdout=subprocess.DEVNULL)
        _say("building scikit-sparse (optional fast sparse solver)")
        subprocess.run([str(PY), "-m", "pip", "install", "-q", "-e", f"{ROOT}[{EXTRAS},fast]"],
                       check=True, timeout=900)
    except (subprocess.SubprocessError, OSError) as exc:
        _say(f"optional fast solver not installed ({type(exc).__name__}); using cholespy")


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in {"demo", "test", "setup"}:
        print(__doc__.strip())
        print("\nusage: python3 run.py demo [--out DIR] | test [pytest args] | setup")
        return 2
    cmd, rest = argv[0], argv[1:]
    try:
        ensure_venv()
    except subprocess.CalledProcessError as exc:
        print(f"error: installing the environment failed ({exc})", file=sys.stderr)
        return 1
    if cmd == "setup":
        return 0
    if cmd == "demo":
        if "--out" not in rest:
            rest = ["--out", str(ROOT / "demo-out"), *rest]
        return subprocess.call([str(BIN / "estopmotion"), "demo", *rest])
    # test
    code = subprocess.call([str(PY), "-m", "pytest", *rest], cwd=ROOT)
    if code == 5:
        # pytest exits 5 when it collected nothing.  With a user filter that is a legitimate
        # answer; for the whole suite it means the tests vanished, which must fail CI.
        print("run.py: pytest collected no tests", file=sys.stderr)
        return 0 if rest else 1
    return code


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

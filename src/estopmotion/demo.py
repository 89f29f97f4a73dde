"""The bundled demo character: Keenan Crane's public-domain fish blub in three key poses.

The data live in the package (``estopmotion/data/demo``) and are made by
``examples/make_demo_character.py``: a textured 4 000-triangle template, three independently
remeshed key-pose "scans" (tail left; straight; tail right with the body squashed), 14
landmark pairs template -> scan per pose and the exact ground-truth position of every
template vertex on every scan.  :func:`load_demo` reads and validates all of it; tests of
every stage use it as a small, known answer.
"""
from __future__ import annotations

import copy
import functools
import json
import tomllib
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path

import numpy as np

from .errors import ProjectError
from .landmarks import LandmarkPairs, load_landmarks
from .io import load_mesh
from .mesh import Mesh
from .validate import require

PROJECT_FILE = "character.toml"
GROUND_TRUTH_FILE = "ground_truth.json"


def demo_dir() -> Path:
    """The folder holding the demo character (``character.toml`` and its files)."""
    d = Path(str(files("estopmotion") / "data" / "demo"))
    if not (d / PROJECT_FILE).is_file():
        raise ProjectError("the bundled demo character is missing (reinstall estopmotion)", d / PROJECT_FILE)
    return d


def demo_project() -> Path:
    """Path of the demo's ``character.toml`` (what ``estopmotion reconstruct`` would take)."""
    return demo_dir() / PROJECT_FILE


@dataclass(frozen=True, eq=False)
class DemoCharacter:
    """The demo character, loaded and validated.

    Attributes:
        directory: the data folder.
        config: ``character.toml`` as a dict.
        template: the textured template (closed, manifold, one component, per-corner UVs).
        poses: the key-pose scans in animation order (each with its own connectivity).
        pose_names: ``("tail_left", "straight", "tail_right_squash")``.
        landmarks: template -> scan pairs per pose (validated against both meshes).
        ground_truth: per pose, ``(n_template, 3)`` positions of every template vertex on
            that scan, in the scan's coordinates.
        rigid: per pose, the ``4x4`` rigid motion that placed the deformed fish on the
            turntable (ground truth = rigid applied to the deformed template).
        landmark_names: what each landmark marks (nose, eye_left, ...), in pair order.
        info: the whole ``ground_truth.json`` (how the poses were made, measured accuracy).
    """

    directory: Path
    config: dict
    template: Mesh
    poses: tuple[Mesh, ...]
    pose_names: tuple[str, ...]
    landmarks: tuple[LandmarkPairs, ...]
    ground_truth: tuple[np.ndarray, ...]
    rigid: tuple[np.ndarray, ...]
    landmark_names: tuple[str, ...]
    info: dict

    @property
    def project_file(self) -> Path:
        return self.directory / PROJECT_FILE

    def __len__(self) -> int:
        return len(self.poses)


def load_demo(*, validate: bool = True) -> DemoCharacter:
    """Read the bundled character; with ``validate`` check what the pipeline relies on.

    Checks: template closed, manifold, single component and textured (per-corner UVs, texture
    file present); every scan closed and manifold; landmark indices in range of both meshes;
    ground truth of the template's shape.  Raises :class:`ProjectError` / ``MeshError`` /
    ``LandmarkError`` naming the file.

    The files are read once per process; every call returns a fresh deep copy, so a caller
    may modify the arrays it gets without affecting anyone else.
    """
    return copy.deepcopy(_load_cached(validate))


@functools.lru_cache(maxsize=2)
def _load_cached(validate: bool) -> DemoCharacter:
    d = demo_dir()
    config = _read_toml(d / PROJECT_FILE)
    info = json.loads((d / GROUND_TRUTH_FILE).read_text(encoding="utf-8"))
    template = load_mesh(d / config["character"]["template"])
    if validate:
        require(template, closed=True, manifold=True, single_component=True)
        tex = template.material.texture if template.material else None
        if not template.has_uv or tex is None or not Path(tex).is_file():
            raise ProjectError("the demo template has lost its texture or UVs", template.path)
    poses, lms, gts, rigid, names = [], [], [], [], []
    for k, entry in enumerate(config["poses"]):
        scan = load_mesh(d / entry["scan"])
        if validate:
            require(scan, closed=True, manifold=True)
        lms.append(load_landmarks(d / entry["landmarks"], template.n_vertices, scan.V))
        meta = info["poses"][k]
        gt = np.load(d / meta["ground_truth"])
        if gt.shape != template.V.shape or not np.isfinite(gt).all():
            raise ProjectError(f"ground truth has shape {gt.shape}, expected {template.V.shape}", d / meta["ground_truth"])
        poses.append(scan)
        gts.append(gt)
        rigid.append(np.asarray(meta["rigid"]["matrix"], dtype=np.float64))
        names.append(entry.get("name", meta["name"]))
    return DemoCharacter(
        directory=d, config=config, template=template, poses=tuple(poses), pose_names=tuple(names),
        landmarks=tuple(lms), ground_truth=tuple(gts), rigid=tuple(rigid),
        landmark_names=tuple(info["landmark_names"]), info=info,
    )


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as fh:
            cfg = tomllib.load(fh)
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ProjectError(f"cannot read character project: {exc}", path) from None
    if "character" not in cfg or "template" not in cfg["character"] or not cfg.get("poses"):
        raise ProjectError("needs [character] template = ... and at least one [[poses]] table", path)
    return cfg

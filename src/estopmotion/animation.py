"""What the pipeline hands to the exporters: :class:`Animation`, :class:`PoseResult`, :class:`ExportSettings`.

Foundation layer (imports only numpy and :mod:`estopmotion.mesh`): every writer in
:mod:`estopmotion.export` and the report name these types instead of guessing attributes;
:mod:`estopmotion.pipeline` builds them and :mod:`estopmotion.project` reads
:class:`ExportSettings` from ``[export]``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # annotations only: the foundation's mesh type
    from .mesh import Mesh


#: Longest file stem made from a character name: outputs are ``<stem>_0000.obj``,
#: ``<stem>_texture.png``..., and file systems allow 255 bytes per name.
MAX_STEM_BYTES = 200


def file_stem(name: str) -> str:
    """A character name as a file stem: letters, digits, ``-`` and ``_`` (others become ``_``)."""
    s = "".join(c if c.isalnum() or c in "-_" else "_" for c in name)
    return s or "character"


@dataclass(frozen=True)
class ExportSettings:
    """``[export]`` of ``character.toml``: what every writer gets besides the animation."""

    fps: float = 12.0
    hold: int = 1  # 1 = on ones, 2 = on twos
    smooth: bool = False
    formats: tuple[str, ...] = ("glb", "obj", "usd")
    preview: bool = True
    turntable: bool = False  # playback turns the camera once around the character


@dataclass(frozen=True)
class PoseResult:
    """The template registered onto one key pose, and how well it fits."""

    name: str
    scan: str
    V: np.ndarray  # (n, 3) registered template, in the pose scan's coordinates
    V_aligned: np.ndarray  # (n, 3) the same in the first pose's frame (what is animated)
    alignment: dict  # {"scale", "R", "t", "rms"} of the Procrustes fit onto the first pose
    hausdorff: float | None
    chamfer: float | None
    landmark_residual: float | None
    energies: list  # per iteration (thesis Figures 5-5/5-6)
    iterations: int | None
    seconds: float
    scan_vertices: int
    scan_faces: int
    landmarks: str | None = None  # the landmark file of this pose
    landmark_pairs: int | None = None  # how many pairs it holds
    fit: dict = field(default_factory=dict)  # metrics.fit_report of the registration (scan unit box)
    guard: dict = field(default_factory=dict)  # metrics.fold_guard: flipped / collapsed faces
    face_distance: np.ndarray | None = None  # (m,) each registered face's distance to the scan (unit box)


@dataclass(frozen=True)
class Animation:
    """A reconstructed character: every frame has the template's connectivity."""

    name: str
    template: Mesh
    frames: np.ndarray  # (k, n, 3)
    key_index: np.ndarray  # frame index of each key pose
    times: np.ndarray  # (k,) animation parameter of each frame
    poses: tuple[PoseResult, ...]
    stats: list  # per-frame distortion statistics from the interpolation stage
    method: str
    timings: dict  # stage -> seconds (as measured when the stage ran; cached entries keep theirs)
    cached: dict  # stage -> True when reused from the cache in this run
    align: str
    clean_reports: dict = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    template_path: str | None = None  # the template file the animation was made from
    extras: dict = field(default_factory=dict)  # products of stages that declare them (Stage.extras)

    @property
    def safe_name(self) -> str:
        """The name as a file stem (letters, digits, ``-`` and ``_``)."""
        return file_stem(self.name)

    def frame_names(self) -> list[str]:
        """``0000_<pose>`` for key frames, ``0001`` for in-betweens."""
        keys = {int(k): p.name for k, p in zip(self.key_index, self.poses)}
        return [f"{i:04d}_{keys[i]}" if i in keys else f"{i:04d}" for i in range(len(self.frames))]

"""Character -> Animation: the E-StopMotion pipeline (thesis Figure 3-3, section 3.2-3.3).

Modules (this package only wires the stages, caches their results and never prints):

- :mod:`.validate`: :func:`prepare` reads and checks every input first (nothing written).
- :mod:`.cache`: :class:`Cache` (SHA-256-verified entries under ``OUT/.cache``), the keys
  (covering the whole package's source), the per-OUT lock.
- :mod:`.run`: the ordered :data:`STAGES` table and :func:`reconstruct`,
  :func:`write_outputs`, :func:`run`.
- stage files, one per table entry: :mod:`.clean`, :mod:`.register` (through the
  :mod:`estopmotion.inits` table), :mod:`.align`, :mod:`.interpolate`, :mod:`.export`
  (through the :mod:`estopmotion.export` table).

A re-run with the same inputs reuses the cache; the export stage records the SHA-256 of
every file it wrote and skips a step whose files are all still there unchanged, so a re-run
gives byte-identical files.  Cache entries and outputs are written atomically
(:mod:`estopmotion.fileio`): an interrupted run leaves finished entries and no half-written
file, and re-running finishes the job.
"""
from __future__ import annotations

from ..animation import Animation, ExportSettings, PoseResult
from ..transforms import similarity_fit
from .align import align_poses
from .cache import CACHE_DIR, LOCK_FILE, Cache, file_digest, out_lock, source_digest, stage_key
from .export import MANIFEST
from .run import STAGES, add_stage, reconstruct, run, write_outputs
from .stage import RunContext, Stage, StageProgress
from .validate import Inputs, check_out_dir, check_outputs, planned_outputs, prepare

__all__ = [
    "Animation", "CACHE_DIR", "Cache", "ExportSettings", "Inputs", "LOCK_FILE", "MANIFEST", "PoseResult",
    "RunContext", "STAGES", "Stage", "StageProgress", "add_stage", "align_poses", "check_out_dir", "check_outputs", "planned_outputs", "file_digest",
    "out_lock", "prepare", "reconstruct", "run", "similarity_fit", "source_digest", "stage_key", "write_outputs",
]

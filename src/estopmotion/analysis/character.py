"""One call from poses to the thesis' classification: overlap, motion, salient points, (2.1).

:func:`analyse` takes a character's poses in order (closed meshes), measures every
transition's overlap exactly (:mod:`.overlap`); when the poses share one connectivity
(the template registered onto each scan) it also measures every part's motion
(:mod:`.motion`) and each part's own overlap; it counts salient points per part on the first
pose (:mod:`.salient`) and scores the character by equation (2.1) (:mod:`.heuristic`).  The
result's :meth:`Analysis.to_dict` is JSON-ready, numbers next to every verdict.

Per-part quantities (thesis Tables 2.3/2.4), measured rather than estimated by eye:

* **volume ratio** of a part: the share of the first pose's solid nearest to the part's
  vertices (a regular grid of :data:`GRID` cells along the longest side, inside points by
  the generalized winding number, each given to the part of its nearest vertex; for a cap
  of a ball that is the cone from the centre);
* **part overlap** of a transition: the fraction of those inside points of the part that,
  moved by the transition's global alignment, fall inside the next pose -- the thesis'
  overlap restricted to the part (the whole-mesh sampled value is reported next to the
  exact boolean one as a check);
* **animation class**: the class :mod:`.motion` gives most often over the transitions,
  counting only the deforming (skeleton or non-rigid) verdicts when there are any -- a
  body that is squashed in one transition and only turned in another is a squash-and-
  stretch part, as Party Onion's body with its small and intermediate transitions is
  (ties: the earliest transition's class).

Without shared connectivity there is no correspondence: the whole character is one part,
its overlaps are measured, and the animation class must be given (``classes``), as the
thesis did by eye; otherwise the score is left out and the notes say why.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from ..errors import OptionError
from ..io import load_mesh
from ..mesh import Mesh
from ..transforms import apply_transform
from .heuristic import AnimationClass, CharacterScore, Part, score_character
from .motion import PartMotion, measure_motion
from .overlap import OverlapResult, measure_overlap
from .salient import SalientPoints, salient_points

#: Grid cells along the longest bounding-box side for per-part volumes and overlaps.
GRID = 48


@dataclass(frozen=True)
class Transition:
    """One measured pose pair: the exact overlap, per-part overlaps and motions."""

    source: int
    target: int
    overlap: OverlapResult
    part_overlaps: dict
    sampled_overlap: float | None
    motions: tuple[PartMotion, ...] | None

    def to_dict(self, names: dict) -> dict:
        return {
            "source": self.source, "target": self.target,
            "overlap": self.overlap.to_dict(),
            "sampled_overlap": self.sampled_overlap,
            "part_overlaps": {names.get(k, str(k)): float(v) for k, v in self.part_overlaps.items()},
            "motions": None if self.motions is None else [m.to_dict() for m in self.motions],
        }


@dataclass(frozen=True)
class Analysis:
    """Everything :func:`analyse` measured and concluded; :meth:`to_dict` for JSON."""

    meshes: tuple[str, ...]
    part_names: dict
    volume_ratios: dict
    transitions: tuple[Transition, ...]
    salient: SalientPoints
    parts: tuple[Part, ...]
    score: CharacterScore | None
    notes: tuple[str, ...] = field(default=())

    def to_dict(self) -> dict:
        n = self.part_names
        return {
            "format": "estopmotion.analysis/1",
            "meshes": list(self.meshes),
            "parts": {n[k]: {"volume_ratio": float(self.volume_ratios[k]),
                             "salient_points": int(self.salient.per_part.get(k, 0))} for k in n},
            "transitions": [t.to_dict(n) for t in self.transitions],
            "salient_points": self.salient.to_dict(),
            "heuristic_parts": [p.to_dict() for p in self.parts],
            "score": None if self.score is None else self.score.to_dict(),
            "notes": list(self.notes),
        }


def _as_mesh(m) -> Mesh:
    return m if isinstance(m, Mesh) else load_mesh(m)


def _part_ids(parts, n: int) -> tuple[np.ndarray, dict]:
    if parts is None:
        return np.zeros(n, dtype=np.int64), {0: "whole"}
    if isinstance(parts, dict):
        ids = np.full(n, -1, dtype=np.int64)
        names = {}
        for k, (name, idx) in enumerate(parts.items()):
            idx = np.asarray(idx, dtype=np.int64)
            if len(idx) and (idx.min() < 0 or idx.max() >= n):
                raise OptionError(f"part {name!r}: vertex indices outside 0..{n - 1}")
            ids[idx] = k
            names[k] = str(name)
        if (ids < 0).any():
            raise OptionError(f"{int((ids < 0).sum())} vertices belong to no part; every vertex needs one")
        return ids, names
    ids = np.asarray(parts)
    if ids.shape != (n,):
        raise OptionError(f"part ids have shape {ids.shape}, expected ({n},): one id per vertex")
    return ids.astype(np.int64), {int(k): f"part {int(k)}" for k in np.unique(ids)}


def _noise_per_pose(noise, n: int) -> list[float]:
    if noise is None:
        return [0.0] * n
    vals = [float(noise)] * n if np.ndim(noise) == 0 else [float(x) for x in noise]
    if len(vals) != n or not all(np.isfinite(v) and v >= 0 for v in vals):
        raise OptionError(f"noise: one finite length >= 0 per pose ({n}) or one for all, got {noise!r}")
    return vals


def _inside(mesh: Mesh, Q: np.ndarray) -> np.ndarray:
    """Points inside a closed mesh: generalized winding number >= 0.5 (libigl's fast
    Barnes-Hut evaluation, error ~1e-3: it can only misjudge points within a hair of the
    surface)."""
    import igl

    if len(Q) == 0:
        return np.zeros(0, dtype=bool)
    return igl.fast_winding_number(mesh.V, mesh.F, np.ascontiguousarray(Q, dtype=np.float64)) >= 0.5


def _grid_inside(mesh: Mesh, cells: int) -> np.ndarray:
    """Centres of a regular grid's cells (``cells`` along the longest side) inside ``mesh``."""
    lo, hi = mesh.V.min(axis=0), mesh.V.max(axis=0)
    h = float((hi - lo).max()) / cells
    axes = [np.arange(lo[i] + h / 2, hi[i], h) for i in range(3)]
    Q = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return Q[_inside(mesh, Q)]


def analyse(meshes, pairs=None, parts=None, *, classes: dict | None = None, scale: bool = True,
            grid: int = GRID, name: str = "character", noise=None) -> Analysis:
    """Analyse a character's poses (thesis 2.2): overlaps, motions, salient points, score.

    Parameters
    ----------
    meshes : sequence of Mesh or paths
        The poses in animation order; closed 2-manifold (run ``estopmotion clean`` first).
    pairs : sequence of (i, j) or (i, j, landmarks), optional
        Transitions to measure (default: consecutive poses); ``landmarks`` (a path or
        :class:`~estopmotion.landmarks.LandmarkPairs`, mesh i -> mesh j) fixes the global
        alignment, else principal axes + ICP.
    parts : (n,) int array or dict name -> vertex indices, optional
        Segmentation by motion of the shared connectivity; ``None``: the whole mesh.
    classes : dict part name -> AnimationClass (or its name), optional
        Animation classes given by hand (they override the measured ones; needed when the
        poses do not share connectivity).
    scale : bool
        Global alignment by similarity (default, for scans in arbitrary units) or rigid.
    grid : int
        Cells along the longest side for the per-part volumes and overlaps (default 48).
    name : str
        The character's name in the score.
    noise : float or sequence of float, optional
        Per pose (or one for all), how finely its vertices are known along the surface, in
        mesh units: :func:`~estopmotion.analysis.motion.sampling_resolution` of the scan the
        template was registered onto, 0 for the template itself or exact correspondence
        (default).  A transition uses ``hypot`` of its two poses' values; it raises the
        motion tolerances to what that noise alone produces (:mod:`.motion`).

    Returns
    -------
    Analysis
    """
    if int(grid) < 4:
        raise OptionError(f"grid={grid}: need at least 4 cells along the longest side (recommended {GRID})")
    ms = [_as_mesh(m) for m in meshes]
    if len(ms) < 2:
        raise OptionError(f"{len(ms)} pose given; the analysis needs at least two to compare")
    if pairs is None:
        pairs = [(i, i + 1) for i in range(len(ms) - 1)]
    norm = []
    for p in pairs:
        i, j = int(p[0]), int(p[1])
        if not (0 <= i < len(ms) and 0 <= j < len(ms)) or i == j:
            raise OptionError(f"pose pair {tuple(p[:2])} is not two different poses of 0..{len(ms) - 1}")
        norm.append((i, j, p[2] if len(p) > 2 else None))
    shared = all(m.same_connectivity(ms[0]) for m in ms[1:])
    noise = _noise_per_pose(noise, len(ms))
    notes = []
    ids, names = _part_ids(parts if shared else None, ms[0].n_vertices)
    if parts is not None and not shared:
        notes.append("poses do not share connectivity: parts ignored, the whole mesh is one part "
                     "(register the template onto every scan to analyse parts)")
    from scipy.spatial import cKDTree

    inside0 = _grid_inside(ms[0], grid)
    owner = ids[cKDTree(ms[0].V).query(inside0)[1]] if len(inside0) else np.zeros(0, dtype=np.int64)
    counts = {k: int(np.sum(owner == k)) for k in names}
    total = max(sum(counts.values()), 1)
    vol_ratio = {k: counts[k] / total for k in names}
    transitions = []
    for i, j, lm in norm:
        ov = measure_overlap(ms[i], ms[j], lm, scale=scale)
        Q = inside0 if i == 0 else _grid_inside(ms[i], grid)
        if i == 0:
            own = owner
        elif shared:
            own = ids[cKDTree(ms[i].V).query(Q)[1]]
        else:  # another connectivity: the whole mesh is part 0 (ids index pose 0's vertices only)
            own = np.zeros(len(Q), dtype=np.int64)
        hit = _inside(ms[j], apply_transform(ov.alignment.T, Q))
        part_ov = {k: float(hit[own == k].mean()) if np.any(own == k) else float("nan") for k in names}
        motions = measure_motion(ms[i].V, ms[j].V, ms[i].F, ids, names,
                                 float(np.hypot(noise[i], noise[j]))) if shared else None
        transitions.append(Transition(i, j, ov, part_ov, float(hit.mean()) if len(hit) else None, motions))
    sal = salient_points(ms[0].V, ms[0].F, ids)
    given = {str(k): AnimationClass.parse(v) for k, v in (classes or {}).items()}
    hparts, missing = [], []
    for k, pname in names.items():
        if vol_ratio[k] <= 0:
            notes.append(f"part {pname!r} holds no grid cell of the solid (too thin for grid={grid}): not scored")
            continue
        if pname in given:
            cls = given[pname]
        elif shared:
            seen = [next(m for m in t.motions if m.name == pname).animation_class for t in transitions]
            deforming = [c for c in seen if c.family != "almost rigid"]
            cls = Counter(deforming or seen).most_common(1)[0][0]
        else:
            missing.append(pname)
            continue
        ovs = [t.part_overlaps[k] for t in transitions]
        hparts.append(Part.from_overlaps(pname, vol_ratio[k], cls, [min(max(x, 0.0), 1.0) for x in ovs],
                                         sal.per_part.get(k, 0)))
    score = None
    if missing:
        notes.append(f"no animation class for {', '.join(missing)}: the poses share no connectivity to measure "
                     "motion; give classes={name: class} (as the thesis did by eye)")
    elif hparts:
        ssum = sum(p.volume_ratio for p in hparts)
        hparts = [Part(p.name, p.volume_ratio / ssum, p.animation_class, p.scales, p.salient_points, p.overlaps)
                  for p in hparts]
        score = score_character(hparts, name)
    return Analysis(tuple(m.name for m in ms), names, vol_ratio, tuple(transitions), sal, tuple(hparts), score,
                    tuple(notes))

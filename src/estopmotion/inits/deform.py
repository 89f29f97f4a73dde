"""Init ``deform``: virtual clay before non-rigid ICP (thesis Algorithm 3, "Enhancement 1").

The template is first deformed like clay toward the landmark targets
(:func:`estopmotion.deform.deform`, thesis 4.4) until its Hausdorff distance to the target falls
below a threshold or the steps run out ("close enough" in Figure 5-4); NRICP
(:func:`estopmotion.register.register`) then starts from that pose ("really close").  All
in-between poses of both phases are kept for the animation.  :func:`run` is the entry of the
:mod:`estopmotion.inits` table; :func:`deform_then_register` the function with keywords
(also importable as ``estopmotion.clayreg.deform_then_register``).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..deform import DeformOptions, deform
from ..landmarks import LandmarkPairs, check_pairs
from ..mesh import Mesh
from ..progress import ProgressFn, report

#: The thesis' Hausdorff threshold (section 4.4.2: "a large Hausdorff distance threshold of
#: 0.09"), in the target's unit box.
HAUSDORFF_THRESHOLD = 0.09


class StepHausdorff:
    """Algorithm 3's per-step test: the symmetric Hausdorff distance of a pose to the target,
    in the target's unit box ``box`` -- the number :func:`estopmotion.metrics.surface_distance_report`
    gives (the same probes: ``samples`` area-uniform points plus the vertices, seeds 0 for the
    pose and 1 for the target) with the target's probes and AABB made once instead of at every
    step (the 14.4k-face cat onto its 15.7k-face target: 0.23 -> 0.18 s per test, load 4.4)."""

    def __init__(self, VT: np.ndarray, FT: np.ndarray, box, samples: int):
        from ..closest import SurfaceIndex
        from ..metrics import sample_surface

        VT = np.asarray(VT, dtype=np.float64)
        FT = np.asarray(FT, dtype=np.int64)
        self.index = SurfaceIndex(VT, FT)
        self.probes = np.concatenate([sample_surface(VT, FT, samples, 1), VT[np.unique(FT.ravel())]], axis=0)
        self.scale, self.samples = float(box.scale), int(samples)

    def __call__(self, V: np.ndarray, F: np.ndarray) -> float:
        from ..closest import SurfaceIndex
        from ..metrics import sample_surface

        V = np.asarray(V, dtype=np.float64)
        F = np.asarray(F, dtype=np.int64)
        probes = np.concatenate([sample_surface(V, F, self.samples, 0), V[np.unique(F.ravel())]], axis=0)
        to_target = float(self.index.query(probes).distances.max())
        to_pose = float(SurfaceIndex(V, F).query(self.probes).distances.max())
        return max(to_target, to_pose) * self.scale


def deform_then_register(source: Mesh, target: Mesh, pairs: LandmarkPairs, *,
                         deform_options: DeformOptions | None = None, register_options=None,
                         hausdorff_threshold: float = HAUSDORFF_THRESHOLD, hausdorff_samples: int = 5000,
                         progress: ProgressFn | None = None):
    """Algorithm 3: clay deformation toward the landmarks, then NRICP from the deformed pose.

    The target landmark points are mapped into the source's frame by the similarity of the
    landmark pairs (Umeyama); the clay deformation runs there, and after each step the pose
    is mapped back into the target's frame and its symmetric Hausdorff distance to the target
    (unit box of the target, ``hausdorff_samples`` surface samples per side) is compared with
    ``hausdorff_threshold``.  Returns ``(mesh, result)`` like
    :func:`estopmotion.register.register_meshes`; ``result.history`` holds the deformation
    steps (target coordinates) followed by the NRICP outer steps, ``result.seconds`` both
    phases, and ``result.solver["clay"]`` the deformation's per-step Hausdorff distances,
    volume changes and time.
    """
    from ..geometry import UnitBox
    from ..register import NricpOptions, register
    from ..transforms import apply_transform, landmark_frame

    check_pairs(pairs.source_vertex, pairs.target_point, source.n_vertices, pairs.path)
    dopt = deform_options or DeformOptions()
    ropt = register_options or NricpOptions()
    src = np.asarray(pairs.source_vertex, dtype=np.int64)
    frame = landmark_frame(source.V[src], pairs.target_point)
    T, targets_src = frame.T, frame.targets
    hausdorff = StepHausdorff(target.V, target.F, UnitBox.of(target.V), hausdorff_samples)
    hd_steps: list[float] = []

    def close_enough(step: int, V_step: np.ndarray) -> bool:
        hd_steps.append(hausdorff(apply_transform(T, V_step), source.F))
        return hd_steps[-1] < hausdorff_threshold

    K = dopt.steps

    def dprog(done, total, msg):
        report(progress, done, 2 * total, f"clay {msg}")

    d = deform(source.V, source.F, src, targets_src, options=dopt, progress=dprog, stop=close_enough)
    if len(hd_steps) < len(d.history):  # the last step is not tested inside deform
        close_enough(len(d.history), d.history[-1])
    V_init = apply_transform(T, d.V)

    def rprog(done, total, msg):
        report(progress, K + int(round(K * done / max(total, 1))), 2 * K, f"nricp {msg}")

    res = register(source.V, source.F, target.V, target.F, src, pairs.target_point, options=ropt, V_init=V_init,
                   progress=rprog)
    history = [apply_transform(T, h) for h in d.history] + list(res.history)
    clay = {"steps": d.steps_done, "hausdorff": hd_steps, "volume_change": [float(v) for v in d.volume_change],
            "folded_edges": [s.folded_edges for s in d.steps], "collapsed_faces": [s.collapsed_faces for s in d.steps],
            "seconds": d.seconds, "stopped_early": d.stopped_early, "threshold": hausdorff_threshold}
    res = dataclasses.replace(res, history=history, seconds=res.seconds + d.seconds,
                              alignment=T, solver={**res.solver, "clay": clay})
    return source.with_vertices(res.V), res


def run(source: Mesh, target: Mesh, pairs: LandmarkPairs, options: dict, progress: ProgressFn | None = None):
    """The table's signature: :func:`deform_then_register` with ``options["deform"]`` and ``["register"]``."""
    return deform_then_register(source, target, pairs, deform_options=options.get("deform"),
                                register_options=options.get("register"), progress=progress)

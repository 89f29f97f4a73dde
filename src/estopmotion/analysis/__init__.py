"""Character analysis (thesis section 2.2): classify a character by how its parts move.

* :mod:`.heuristic`: Table 2.2, the individual character rules, equation (2.1), C1/C2/C3.
* :mod:`.overlap`: scale of deformation between two poses, volume(source & target) / volume(source).
* :mod:`.motion`: per-part rigid / similarity / affine fits of a transition -> animation class.
* :mod:`.salient`: salient points per part (curvature extrema and extremities) -> K_features.
* :mod:`.character`: :func:`analyse` ties them into one JSON-ready :class:`Analysis`.

A stage: imports only foundation modules (``mesh``, ``geometry``, ``transforms``,
``landmarks``, ``closest``, ``errors``).
"""
from .character import Analysis, Transition, analyse
from .heuristic import (AnimationClass, CharacterScore, Part, Scale, ShapeMapping, scale_of_deformation,
                        score_character)
from .motion import PartMotion, measure_motion
from .overlap import Alignment, OverlapResult, measure_overlap
from .salient import SalientPoints, salient_points

__all__ = ["Alignment", "Analysis", "AnimationClass", "CharacterScore", "OverlapResult", "Part", "PartMotion",
           "SalientPoints", "Scale", "ShapeMapping", "Transition", "analyse", "measure_motion", "measure_overlap",
           "scale_of_deformation", "salient_points", "score_character"]

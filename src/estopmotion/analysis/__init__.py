"""Character analysis (thesis section 2.2): classify a character by how its parts move.

* :mod:`.heuristic`: Table 2.2, the individual character rules, equation (2.1), C1/C2/C3.
* :mod:`.overlap`: scale of deformation between two poses, volume(source & target) / volume(source).
* :mod:`.motion`: per-part rigid / similarity / affine fits of a transition -> animation class.
* :mod:`.salient`: salient points per part (curvature extrema and extremities) -> K_features.
* :mod:`.analyse`: :func:`analyse` ties them into one JSON-ready :class:`Analysis`.

A stage: imports only foundation modules (``mesh``, ``geometry``, ``transforms``,
``landmarks``, ``closest``, ``errors``).
"""
from .heuristic import (AnimationClass, CharacterScore, Part, Scale, ShapeMapping, scale_of_deformation,
                        score_character)

__all__ = ["AnimationClass", "CharacterScore", "Part", "Scale", "ShapeMapping", "scale_of_deformation",
           "score_character"]

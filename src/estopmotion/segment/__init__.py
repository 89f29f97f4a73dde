"""Segmentation of a template into parts (thesis 5.2.1 "Enhancement 4", chapter 2).

Three methods, one result (:class:`Parts`, per-vertex part ids plus names, saved as
``estopmotion.parts/1`` by :func:`save_parts`):

* :func:`segment_curvature`: bands of negative Gaussian curvature (5.8) cut, regions grown
  from the rest (Zhang et al. 2002);
* :func:`segment_plane`: the two sides of a plane through three picked vertices;
* :func:`segment_motion`: parts that a first registration moved by their own similarity
  (clustered per-vertex rotations, refined by a Potts model).

:data:`METHODS` maps the CLI's ``--method`` names to them.
"""
from __future__ import annotations

from .curvature import grow_labels, scale_free_curvature, segment_curvature
from .motion import one_piece, segment_motion, vertex_rotations
from .parts import FORMAT, Parts, PartsError, load_parts, make_parts, parse_parts, save_parts
from .plane import segment_plane

METHODS = ("curvature", "plane", "motion")

__all__ = ["FORMAT", "METHODS", "Parts", "PartsError", "grow_labels", "load_parts", "make_parts", "one_piece",
           "parse_parts", "save_parts", "scale_free_curvature", "segment_curvature", "segment_motion",
           "segment_plane", "vertex_rotations"]

"""The character-classification heuristic of thesis section 2.2 as data and one equation.

Source: A. M. Ciucanu, *E-StopMotion: Digitizing Stop Motion for Enhanced Animation and
Games*, PhD thesis, section 2.2 "Classification of Clay Jam Characters": the animation
classes (figure 2-6), the scale of deformation from the overlap of two poses (2.2.1), the
generic mesh rules and their scores (Table 2.2), the individual character rules and
equation (2.1), the worked example Party Onion (Tables 2.3-2.5) and the categories C1-C3
(figures 2-13/2-14, section 2.2.2).

Equation (2.1), per shape-mapping class ``c``::

    S_char(c) = sum over parts p of  w_vol(p) * (S_generic(class(p), c) - w_SODef(p, c) + K_features(p))

* ``S_generic`` is Table 2.2 (:data:`GENERIC_SCORES`).
* ``w_SODef(p, c)`` is the fraction of the part's frame transitions whose scale of
  deformation (small / intermediate / large, from the overlap) is *not covered* by ``c``
  (the thesis' example: "intermediate appears 2 out of 9 frame transitions and is not
  covered => -2/9").  Which scales each class covers is not tabulated in the thesis; see
  :data:`COVERS` for what we use and why.
* ``K_features`` is -1 for a part with fewer than 3 salient points, +1 for more than 3, 0 for
  exactly 3 (the thesis' two rules, literally).

Choices where the thesis is ambiguous (each repeated where it is coded):

1. **Coverage** (:data:`COVERS`): uniform covers small deformations only, extrinsic small and
   intermediate, nonuniform and intrinsic all three.  This agrees with the prose ("uniform
   methods do not cover large deformations", "a small, constant number of global
   transformations"; extrinsic methods "thrive with small, physically plausible
   deformations"; intrinsic "delves into larger deformations") and it is the *only*
   per-class coverage that reproduces all four Party Onion scores of Table 2.5 (we searched
   all 8 subsets of scales per class against all 27 assignments of K in {-1, 0, +1} to the
   three parts, applied alike to all four classes: exactly one combination matches).
2. **Which classes "benefit from salient feature constraints"**: all four.  The thesis' own
   numbers need it: Hellidropter's 9.75 / 8 / 10 / 9 is 1 point above Table 2.2's almost-rigid
   row in the nonuniform, extrinsic and intrinsic columns, which only K = +1 can give.
3. **Party Onion's eyes have K = +1**, although the text says "-1 per segment, since there
   are less than 3 salient points on each one".  With K = -1 on all three parts no coverage
   whatsoever reaches the thesis' nonuniform 6.5 (at most 7.3 - 1.0 = 6.3) or intrinsic 6.3
   (at most 6.1); with the coverage above every column comes out exactly 0.2 below Table 2.5
   (4.72 / 6.3 / 6.0 / 6.1).  0.2 = 0.1 x (+1 - (-1)): the table was computed with the eyes
   (two features, a pupil each) scoring +1.  :func:`party_onion` builds the parts this way
   and says so; :func:`party_onion` with ``literal=True`` gives the text's reading.
4. **Scale boundaries**: 80 % and 40 % belong to the larger-overlap class (small 80-100 %,
   intermediate 40-80 %, large 0-40 %, as the thesis lists them, read as half-open).
5. **Dominant class**: the animation class of a part whose volume ratio is strictly above
   0.5 (the thesis' "higher than 0.5"); no dominant class otherwise.
6. **Category**: the two highest-scoring classes: {nonuniform, intrinsic} -> C1, {uniform,
   extrinsic} -> C2, {extrinsic, intrinsic} -> C3.  The other three pairs did not occur in
   the thesis and give no category (reported as such).  Ties are broken by Table 2.2's
   column order and said in the explanation.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from ..errors import OptionError

THESIS = "Ciucanu, E-StopMotion PhD thesis, section 2.2"


# ----------------------------------------------------------------------------------------
# taxonomy


class ShapeMapping(Enum):
    """Shape-mapping (registration) classes of Li & Iyengar (2014), Table 2.2's columns."""

    UNIFORM = "globally uniform"
    NONUNIFORM = "globally nonuniform"
    EXTRINSIC = "extrinsic metric"
    INTRINSIC = "intrinsic metric"

    @property
    def short(self) -> str:
        return self.name.lower()


MAPPINGS: tuple[ShapeMapping, ...] = tuple(ShapeMapping)  # Table 2.2's column order


class AnimationClass(Enum):
    """Animation classes of thesis figure 2-6 (Table 2.2's rows): ``(group, family, motion)``."""

    SMALL_BEND = ("skeleton", "discrete skeleton", "small bend")
    SPRING = ("skeleton", "spline skeleton", "spring")
    HARMONIC = ("skeleton", "spline skeleton", "harmonic")
    FURL_UNFURL = ("skeleton", "spline skeleton", "furl/unfurl")
    LARGE_BEND = ("skeleton", "spline skeleton", "large bend")
    ROTATE = ("shape", "almost rigid", "rotate")
    TRANSLATE = ("shape", "almost rigid", "translate")
    SCALE = ("shape", "almost rigid", "scale")
    SQUASH_STRETCH = ("shape", "non-rigid", "squash and stretch")
    INFLATE_DEFLATE = ("shape", "non-rigid", "inflate/deflate")
    PROTRACT_RETRACT = ("shape", "non-rigid", "protract/retract")

    @property
    def group(self) -> str:
        """``"skeleton"`` (Animation by Skeleton) or ``"shape"`` (Animation by Shape)."""
        return self.value[0]

    @property
    def family(self) -> str:
        """discrete skeleton, spline skeleton, almost rigid or non-rigid."""
        return self.value[1]

    @property
    def motion(self) -> str:
        return self.value[2]

    @property
    def label(self) -> str:
        """The thesis' path, e.g. ``"by shape -> non-rigid -> squash and stretch"``."""
        return f"by {self.group} -> {self.family} -> {self.motion}"

    @classmethod
    def parse(cls, text: "str | AnimationClass") -> "AnimationClass":
        """An enum member from its name (``"SQUASH_STRETCH"``, ``"squash_stretch"``) or motion
        (``"squash and stretch"``); :class:`OptionError` listing the valid names otherwise."""
        if isinstance(text, cls):
            return text
        key = str(text).strip()
        for m in cls:
            if key.upper().replace(" ", "_").replace("/", "_").replace("-", "_") == m.name or key.lower() == m.motion:
                return m
        raise OptionError(f"unknown animation class {text!r}; expected one of "
                          f"{', '.join(m.motion for m in cls)}")


ANIMATION_CLASSES: tuple[AnimationClass, ...] = tuple(AnimationClass)  # Table 2.2's row order


class Scale(Enum):
    """Scale of deformation of one frame transition, from the overlap (thesis 2.2.1)."""

    SMALL = "small"
    INTERMEDIATE = "intermediate"
    LARGE = "large"


SCALES: tuple[Scale, ...] = tuple(Scale)

#: Overlap at and above which a transition is a small deformation (thesis: 80-100 %).
SMALL_OVERLAP = 0.8
#: Overlap at and above which (and below :data:`SMALL_OVERLAP`) it is intermediate (40-80 %).
INTERMEDIATE_OVERLAP = 0.4


def scale_of_deformation(overlap: float) -> Scale:
    """Scale of deformation from an overlap ``volume(source & target) / volume(source)``.

    ``overlap`` is a fraction in [0, 1] (thesis 2.2.1: small 80-100 %, intermediate
    40-80 %, large 0-40 %).  A boundary value belongs to the larger-overlap class (choice 4
    of the module docstring).  :class:`OptionError` for a value outside [0, 1] or NaN.
    """
    x = float(overlap)
    if not (0.0 <= x <= 1.0 + 1e-9):
        raise OptionError(f"overlap {overlap!r} is not a fraction in [0, 1]")
    if x >= SMALL_OVERLAP:
        return Scale.SMALL
    if x >= INTERMEDIATE_OVERLAP:
        return Scale.INTERMEDIATE
    return Scale.LARGE


# ----------------------------------------------------------------------------------------
# Table 2.2 and the rules

#: Thesis Table 2.2: generic mesh scores (start 10, generic mesh rules applied) per animation
#: class, in column order uniform, nonuniform, extrinsic, intrinsic.
GENERIC_SCORES: dict[AnimationClass, tuple[int, int, int, int]] = {
    AnimationClass.SMALL_BEND: (7, 8, 7, 8),
    AnimationClass.SPRING: (6, 8, 7, 8),
    AnimationClass.HARMONIC: (6, 8, 7, 8),
    AnimationClass.FURL_UNFURL: (6, 8, 7, 7),
    AnimationClass.LARGE_BEND: (6, 8, 7, 7),
    AnimationClass.ROTATE: (9, 7, 9, 8),
    AnimationClass.TRANSLATE: (9, 7, 9, 8),
    AnimationClass.SCALE: (9, 7, 9, 8),
    AnimationClass.SQUASH_STRETCH: (6, 7, 7, 7),
    AnimationClass.INFLATE_DEFLATE: (7, 7, 7, 8),
    AnimationClass.PROTRACT_RETRACT: (6, 7, 7, 7),
}

#: Scales of deformation each shape-mapping class covers (choice 1 of the module docstring:
#: not tabulated in the thesis; the only per-class reading that reproduces Table 2.5).
COVERS: dict[ShapeMapping, frozenset[Scale]] = {
    ShapeMapping.UNIFORM: frozenset({Scale.SMALL}),
    ShapeMapping.NONUNIFORM: frozenset(SCALES),
    ShapeMapping.EXTRINSIC: frozenset({Scale.SMALL, Scale.INTERMEDIATE}),
    ShapeMapping.INTRINSIC: frozenset(SCALES),
}

#: Shape-mapping classes that "can benefit from salient feature constraints" (choice 2): all.
BENEFITS_FROM_SALIENT: frozenset[ShapeMapping] = frozenset(MAPPINGS)

#: Salient points a part needs to avoid the -1 (fewer than this) ...
MIN_SALIENT = 3
#: ... and strictly more than this earns +1 (thesis: "> 3 salient points => +1").
PLENTY_SALIENT = 3

#: Volume ratio above which a part's animation class is the character's dominant class.
DOMINANT_RATIO = 0.5

#: Thesis categories (2.2.2): the two best shape-mapping classes -> name.
CATEGORIES: dict[frozenset[ShapeMapping], str] = {
    frozenset({ShapeMapping.NONUNIFORM, ShapeMapping.INTRINSIC}): "C1",
    frozenset({ShapeMapping.UNIFORM, ShapeMapping.EXTRINSIC}): "C2",
    frozenset({ShapeMapping.EXTRINSIC, ShapeMapping.INTRINSIC}): "C3",
}
CATEGORY_NAMES = {
    "C1": "globally nonuniform - intrinsic metric",
    "C2": "globally uniform - extrinsic metric",
    "C3": "extrinsic metric - intrinsic metric",
}
#: Animation families the thesis lists under each category (figures 2-13/2-14).
CATEGORY_FAMILIES = {
    "C1": frozenset({"non-rigid", "discrete skeleton", "spline skeleton"}),
    "C2": frozenset({"almost rigid"}),
    "C3": frozenset({"almost rigid", "non-rigid", "discrete skeleton", "spline skeleton"}),
}
#: What the thesis' discussion (2.2.3) recommends as registration helpers per category.
CATEGORY_HELPERS = {
    "C1": "large deformations: guide registration with a skeleton and feature points",
    "C2": "almost rigid: a sparse set of landmarks should suffice",
    "C3": "mixed large and small deformations: segment the parts first",
}

VOLUME_SUM_TOL = 0.01  # volume ratios of a character must add up to 1 within this


def generic_score(animation: AnimationClass, mapping: ShapeMapping) -> int:
    """Table 2.2: the generic mesh score (points out of 10) of an animation class."""
    return GENERIC_SCORES[animation][MAPPINGS.index(mapping)]


def k_features(salient_points: int, mapping: ShapeMapping | None = None) -> int:
    """Individual character rule on salient features: -1 for fewer than 3, +1 for more than 3.

    Exactly 3 gives 0 (the thesis' two rules leave it untouched).  ``mapping`` classes outside
    :data:`BENEFITS_FROM_SALIENT` get 0 (none, with our choice 2).
    """
    if mapping is not None and mapping not in BENEFITS_FROM_SALIENT:
        return 0
    n = int(salient_points)
    if n < MIN_SALIENT:
        return -1
    if n > PLENTY_SALIENT:
        return 1
    return 0


# ----------------------------------------------------------------------------------------
# parts and scores


@dataclass(frozen=True)
class Part:
    """One motion segment of a character (thesis Tables 2.3/2.4).

    Attributes:
        name: e.g. ``"body"``.
        volume_ratio: the part's share of the character's volume, in (0, 1].
        animation_class: its Table 2.2 row.
        scales: the scale of deformation of each frame transition (a sequence of
            :class:`Scale`), i.e. Table 2.4's counts.
        salient_points: number of salient points on the part (feeds ``K_features``).
        overlaps: the measured overlaps behind ``scales``, when they were measured.
    """

    name: str
    volume_ratio: float
    animation_class: AnimationClass
    scales: tuple[Scale, ...]
    salient_points: int = 0
    overlaps: tuple[float, ...] | None = None

    def __post_init__(self):
        object.__setattr__(self, "animation_class", AnimationClass.parse(self.animation_class))
        object.__setattr__(self, "scales", tuple(Scale(s) if not isinstance(s, Scale) else s for s in self.scales))
        if not (0.0 < float(self.volume_ratio) <= 1.0):
            raise OptionError(f"part {self.name!r}: volume ratio {self.volume_ratio!r} is not in (0, 1]")
        if not self.scales:
            raise OptionError(f"part {self.name!r}: no frame transitions given (need at least one scale of deformation)")
        if int(self.salient_points) < 0:
            raise OptionError(f"part {self.name!r}: negative salient point count {self.salient_points}")

    @classmethod
    def from_overlaps(cls, name: str, volume_ratio: float, animation_class, overlaps, salient_points: int = 0) -> "Part":
        """A part whose scales come from measured overlaps (one per transition, fractions)."""
        ov = tuple(float(x) for x in overlaps)
        return cls(name, volume_ratio, animation_class, tuple(scale_of_deformation(x) for x in ov), salient_points, ov)

    @classmethod
    def from_counts(cls, name: str, volume_ratio: float, animation_class, small: int = 0, intermediate: int = 0,
                    large: int = 0, salient_points: int = 0) -> "Part":
        """A part from Table 2.4-style counts of small / intermediate / large transitions."""
        scales = (Scale.SMALL,) * small + (Scale.INTERMEDIATE,) * intermediate + (Scale.LARGE,) * large
        return cls(name, volume_ratio, animation_class, scales, salient_points)

    @property
    def transitions(self) -> int:
        return len(self.scales)

    def sodef_ratios(self) -> dict[Scale, float]:
        """Table 2.4: fraction of transitions at each scale of deformation."""
        n = len(self.scales)
        return {s: sum(x is s for x in self.scales) / n for s in SCALES}

    def w_sodef(self, mapping: ShapeMapping) -> float:
        """Fraction of transitions whose scale ``mapping`` does not cover (the thesis' ``w_SODef``)."""
        r = self.sodef_ratios()
        return float(sum(r[s] for s in SCALES if s not in COVERS[mapping]))

    def score(self, mapping: ShapeMapping) -> float:
        """``S_generic - w_SODef + K_features`` for this part (before the volume weight)."""
        return generic_score(self.animation_class, mapping) - self.w_sodef(mapping) + k_features(self.salient_points, mapping)

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "volume_ratio": float(self.volume_ratio),
            "animation_class": self.animation_class.name,
            "animation_label": self.animation_class.label,
            "transitions": self.transitions,
            "scales": [s.value for s in self.scales],
            "sodef_ratios": {s.value: v for s, v in self.sodef_ratios().items()},
            "overlaps": None if self.overlaps is None else list(self.overlaps),
            "salient_points": int(self.salient_points),
            "k_features": k_features(self.salient_points),
        }


@dataclass(frozen=True)
class CharacterScore:
    """Equation (2.1) for one character and what follows from it (section 2.2.2).

    Attributes:
        name: the character.
        parts: its motion segments.
        scores: ``S_char`` per shape-mapping class (points, at most about 11).
        best_two: the two highest-scoring classes, best first (ties: Table 2.2's order).
        dominant: the animation class of the part with volume ratio above 0.5, or None.
        category: ``"C1"``, ``"C2"``, ``"C3"``, or None when the best two are another pair.
        explanation: human-readable lines: each term of (2.1), the choice of the best two, the
            category and how it squares with the dominant class.
    """

    name: str
    parts: tuple[Part, ...]
    scores: dict[ShapeMapping, float]
    best_two: tuple[ShapeMapping, ShapeMapping]
    dominant: AnimationClass | None
    category: str | None
    explanation: tuple[str, ...] = field(default=())

    def score(self, mapping: ShapeMapping | str) -> float:
        m = mapping if isinstance(mapping, ShapeMapping) else ShapeMapping[str(mapping).upper()]
        return self.scores[m]

    def row(self) -> tuple[float, float, float, float]:
        """Table 2.5's row: uniform, nonuniform, extrinsic, intrinsic."""
        return tuple(self.scores[m] for m in MAPPINGS)

    def to_dict(self) -> dict:
        return {
            "name": self.name,
            "source": THESIS + ", equation (2.1), Tables 2.2-2.5",
            "scores": {m.short: round(float(self.scores[m]), 6) for m in MAPPINGS},
            "best_two": [m.short for m in self.best_two],
            "dominant_class": None if self.dominant is None else self.dominant.name,
            "dominant_label": None if self.dominant is None else self.dominant.label,
            "category": self.category,
            "category_name": CATEGORY_NAMES.get(self.category) if self.category else None,
            "helpers": CATEGORY_HELPERS.get(self.category) if self.category else None,
            "parts": [p.to_dict() for p in self.parts],
            "explanation": list(self.explanation),
        }


def _fmt(x: float) -> str:
    return f"{x:.4g}"


def score_character(parts, name: str = "character") -> CharacterScore:
    """Score a character by equation (2.1) and classify it into C1 / C2 / C3.

    Parameters
    ----------
    parts : sequence of :class:`Part`
        The character's motion segments; their volume ratios must add up to 1 (within
        :data:`VOLUME_SUM_TOL`; the thesis' weights are visual estimates in tenths).
    name : str
        For the explanation and ``to_dict``.

    Returns
    -------
    CharacterScore
        ``S_char`` per shape-mapping class (Table 2.5's row), the best two classes, the
        dominant animation class (volume ratio > 0.5) and the category.

    Raises
    ------
    OptionError
        No parts, or volume ratios that do not add up to 1 (the message gives the sum).
    """
    parts = tuple(parts)
    if not parts:
        raise OptionError(f"{name}: no parts to score")
    total = sum(float(p.volume_ratio) for p in parts)
    if abs(total - 1.0) > VOLUME_SUM_TOL:
        raise OptionError(f"{name}: part volume ratios add up to {total:.4g}, not 1; "
                          "give each part's share of the whole character's volume")
    lines: list[str] = []
    scores: dict[ShapeMapping, float] = {}
    for m in MAPPINGS:
        s = 0.0
        terms = []
        for p in parts:
            g, w, k = generic_score(p.animation_class, m), p.w_sodef(m), k_features(p.salient_points, m)
            s += float(p.volume_ratio) * (g - w + k)
            terms.append(f"{_fmt(p.volume_ratio)}*({g} - {w:.3g} {'+' if k >= 0 else '-'} {abs(k)})")
        scores[m] = s
        uncovered = ", ".join(x.value for x in SCALES if x not in COVERS[m]) or "none"
        lines.append(f"{m.value}: {' + '.join(terms)} = {s:.4g}  (uncovered scales: {uncovered})")
    order = sorted(MAPPINGS, key=lambda m: (-round(scores[m], 9), MAPPINGS.index(m)))
    best = (order[0], order[1])
    if math.isclose(scores[order[1]], scores[order[2]], abs_tol=1e-9):
        lines.append(f"tie between {order[1].value} and {order[2].value} at {scores[order[1]]:.4g}: "
                     "broken by Table 2.2's column order")
    lines.append(f"best two: {best[0].value} ({scores[best[0]]:.4g}), {best[1].value} ({scores[best[1]]:.4g})")
    dom_parts = [p for p in parts if float(p.volume_ratio) > DOMINANT_RATIO]
    dominant = dom_parts[0].animation_class if dom_parts else None
    if dominant is None:
        lines.append(f"no dominant animation class (no part above {DOMINANT_RATIO} of the volume)")
    else:
        lines.append(f"dominant animation class: {dominant.label} ({dom_parts[0].name}, "
                     f"{_fmt(dom_parts[0].volume_ratio)} of the volume)")
    category = CATEGORIES.get(frozenset(best))
    if category is None:
        lines.append(f"no thesis category for the pair {best[0].value} + {best[1].value} "
                     "(C1 = nonuniform + intrinsic, C2 = uniform + extrinsic, C3 = extrinsic + intrinsic)")
    else:
        lines.append(f"category {category}: {CATEGORY_NAMES[category]} -- {CATEGORY_HELPERS[category]}")
        if dominant is not None and dominant.family not in CATEGORY_FAMILIES[category]:
            lines.append(f"note: the thesis lists no {dominant.family} characters under {category}")
    return CharacterScore(name, parts, scores, best, dominant, category, tuple(lines))


# ----------------------------------------------------------------------------------------
# the thesis' worked example


def party_onion(literal: bool = False) -> tuple[Part, ...]:
    """Party Onion's parts from thesis Tables 2.3 and 2.4 (6 frames, 5 transitions).

    Body 0.6 squash and stretch (3 small, 2 intermediate), tentacle 0.3 furl/unfurl
    (2 intermediate, 3 large), eyes 0.1 translate (3 small, 1 intermediate, 1 large).
    Salient points: 2 on the body and the tentacle (K = -1).  The eyes get 4 (K = +1), which
    is what Table 2.5's numbers imply (choice 3 of the module docstring); ``literal=True``
    gives them 2 as the text says, and the scores then come out 0.2 below Table 2.5.
    """
    return (
        Part.from_counts("body", 0.6, AnimationClass.SQUASH_STRETCH, small=3, intermediate=2, salient_points=2),
        Part.from_counts("tentacle", 0.3, AnimationClass.FURL_UNFURL, intermediate=2, large=3, salient_points=2),
        Part.from_counts("eyes", 0.1, AnimationClass.TRANSLATE, small=3, intermediate=1, large=1,
                         salient_points=2 if literal else 4),
    )


#: Thesis Table 2.5 (uniform, nonuniform, extrinsic, intrinsic), as printed.
TABLE_2_5: dict[str, tuple[float, float, float, float]] = {
    "Party Onion": (4.92, 6.5, 6.2, 6.3),
    "Plipa": (6.33, 7.3, 6.51, 6.9),
    "Tick": (5.72, 6.4, 7.0, 6.7),
    "Blob Fish": (7.1, 7.6, 7.52, 8.6),
    "Hellidropter": (9.75, 8.0, 10.0, 9.0),
}


def hellidropter_inferred() -> tuple[Part, ...]:
    """Inputs *inferred* for Hellidropter's Table 2.5 row (the thesis does not give them).

    One almost-rigid part (rotate), more than 3 salient points, 4 transitions of which one is
    intermediate: 9 - 0.25 + 1, 7 + 1, 9 + 1, 8 + 1 = 9.75 / 8 / 10 / 9, exactly the row.  It
    is a consistency check of the coverage and K choices, not a reproduction from given data.
    """
    return (Part.from_counts("whole", 1.0, AnimationClass.ROTATE, small=3, intermediate=1, salient_points=4),)

"""Local stiffness of virtual clay (thesis section 4.4.1, equations 4.49-4.59, Algorithm 1).

A stiffness is computed at every landmark from how far it still has to travel (the thesis
approximates the strain by the elongation), mapped to ``[k_min, k_max]`` (thesis: 1 and 100)
and propagated to every vertex with inverse-distance (4.57, 4.58) or Gaussian (4.59) weights
over geodesic (heat method) or Euclidean distances, either globally (Shepard 1968) or radially
(Algorithm 1).  Per-edge stretch/bend stiffnesses are the mean of the two end vertices.

Everything works on unit-box coordinates (see :class:`estopmotion.geometry.UnitBox`): the
strains and the Gaussian's length scale are fractions of the longest bounding-box side.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import OptionError
from .geometry import vertex_areas

WEIGHTS = ("idw", "gauss")
PROPAGATIONS = ("global", "radial")
DISTANCES = ("geodesic", "euclidean")


@dataclass(frozen=True)
class Material:
    """Ludwik / Ramberg-Osgood material constants (thesis 4.21-4.24, 4.51, 4.56).

    Attributes:
        E: Young's modulus.
        sigma0: initial yield stress.
        alpha: Ramberg-Osgood yield offset constant.
        m: hardening exponent; ``n = 1 / m`` is the Ludwik exponent of (4.24, 4.50).

    The thesis gives no numbers for these constants (only the shape of the curves, figure
    4-4), so the default is the dimensionless material ``E = sigma0 = alpha = 1, m = 2``
    (``n = 0.5``).  Because the landmark stiffnesses are afterwards mapped linearly to
    ``[k_min, k_max]`` (as the thesis does), ``E``, ``sigma0`` and ``alpha`` only scale every
    landmark alike and cancel: the *shape* of the map is set by ``m`` alone (and, in version
    1, by the local area).
    """

    E: float = 1.0
    sigma0: float = 1.0
    alpha: float = 1.0
    m: float = 2.0

    def __post_init__(self):
        for name in ("E", "sigma0", "alpha", "m"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise OptionError(f"material constant {name} must be a positive number, got {v!r}")
        if self.m < 1:
            raise OptionError(f"material constant m must be >= 1 (n = 1/m <= 1), got {self.m!r}")

    @property
    def n(self) -> float:
        return 1.0 / self.m

    @property
    def gamma(self) -> float:
        """Exponent ``(m - 1) / m`` of the plastic strain in (4.56)."""
        return (self.m - 1.0) / self.m


#: Typical modelling clay: E ~ 1.5 MPa, yield ~ 60 kPa, Ramberg-Osgood alpha = 3/7 and a
#: strain-hardening exponent n = 0.2 (m = 5), in the range reported for plasticine used as a
#: model material for metal forming (Ludwik exponents 0.1-0.3).
PLASTICINE = Material(E=1.5e6, sigma0=6.0e4, alpha=3.0 / 7.0, m=5.0)
THESIS = Material()
MATERIALS = {"thesis": THESIS, "plasticine": PLASTICINE}


def material_preset(name: str) -> Material:
    try:
        return MATERIALS[name]
    except KeyError:
        raise OptionError(f"unknown material preset {name!r} (use one of {', '.join(MATERIALS)})") from None


# ----------------------------------------------------------------------------------------
# stiffness at the landmarks


def ludwik_stiffness(elongation: np.ndarray, area: np.ndarray, material: Material = THESIS) -> np.ndarray:
    """Version 1, equation (4.51): ``k = sigma0 (E eps / sigma0)^n A / dd``.

    The strain ``eps`` is approximated by the elongation ``dd`` (as in the thesis'
    experiments); ``A`` is the area of the application region (the vertex's barycentric area).
    """
    d = np.asarray(elongation, dtype=np.float64)
    s0, E, n = material.sigma0, material.E, material.n
    return s0 * (E * d / s0) ** n * np.asarray(area, dtype=np.float64) / d


def plastic_stiffness(strain: np.ndarray, material: Material = THESIS) -> np.ndarray:
    """Version 2, equation (4.56): ``k = E^(1/m) / m * sigma0^g * alpha^g / eps_p^g``, ``g = (m-1)/m``."""
    eps = np.asarray(strain, dtype=np.float64)
    g = material.gamma
    return material.E ** (1.0 / material.m) / material.m * material.sigma0 ** g * material.alpha ** g / eps ** g


def map_to_range(k: np.ndarray, k_min: float = 1.0, k_max: float = 100.0) -> np.ndarray:
    """Linear map of landmark stiffnesses onto ``[k_min, k_max]`` (the thesis' amendment).

    Infinite values (landmarks that do not have to move) become ``k_max``.  When all finite
    values are equal the map is undetermined; they then all get ``k_min`` (they all move).
    """
    k = np.asarray(k, dtype=np.float64)
    out = np.full(k.shape, float(k_max))
    fin = np.isfinite(k)
    if fin.any():
        lo, hi = k[fin].min(), k[fin].max()
        if hi > lo:
            out[fin] = k_min + (k[fin] - lo) / (hi - lo) * (k_max - k_min)
        else:
            out[fin] = k_min
    return out


def landmark_stiffness(
    elongation: np.ndarray,
    *,
    version: int = 2,
    material: Material = THESIS,
    area: np.ndarray | None = None,
    k_min: float = 1.0,
    k_max: float = 100.0,
    strain_floor: float = 1e-3,
    relative_floor: float = 0.05,
) -> np.ndarray:
    """Stiffness per landmark from its remaining displacement, mapped to ``[k_min, k_max]``.

    ``elongation`` is the distance each landmark still has to travel in this step (unit-box
    units).  Displacements below ``max(strain_floor, relative_floor * max elongation)`` are
    raised to that floor, so every (nearly) fixed landmark gets exactly ``k_max``: the thesis
    notes that "if the displacement value is close to zero, a high stiffness should keep the
    desired vertices in place", and (4.51)/(4.56) diverge there.  Without the floor, the tiny
    residuals of soft landmarks that should stay put would decide the whole map.
    """
    d = np.asarray(elongation, dtype=np.float64)
    if version not in (1, 2):
        raise OptionError(f"stiffness version must be 1 (eq. 4.51) or 2 (eq. 4.56), got {version!r}")
    if not 0 < k_min <= k_max:
        raise OptionError(f"need 0 < k_min <= k_max, got {k_min!r}, {k_max!r}")
    if len(d) == 0 or float(d.max()) <= strain_floor:
        return np.full(d.shape, float(k_max))  # nothing has to move: all stiff
    d = np.maximum(d, max(strain_floor, relative_floor * float(d.max())))
    if version == 1:
        if area is None:
            raise OptionError("stiffness version 1 (eq. 4.51) needs the landmark areas")
        k = ludwik_stiffness(d, np.asarray(area, dtype=np.float64), material)
    else:
        k = plastic_stiffness(d, material)
    return map_to_range(k, k_min, k_max)


# ----------------------------------------------------------------------------------------
# distances and propagation


def landmark_distances(V: np.ndarray, F: np.ndarray, sources: np.ndarray, metric: str = "geodesic") -> np.ndarray:
    """Distances ``(n, k)`` from every vertex to each source vertex.

    ``geodesic`` uses the heat method (potpourri3d, Crane et al. 2013), built once per call
    and queried once per source; vertices unreachable from a source (another component) get
    the largest finite distance found times two.  ``euclidean`` is the straight-line distance.
    """
    sources = np.asarray(sources, dtype=np.int64)
    if metric not in DISTANCES:
        raise OptionError(f"unknown distance {metric!r} (use one of {', '.join(DISTANCES)})")
    if metric == "euclidean":
        return np.linalg.norm(V[:, None, :] - V[sources][None, :, :], axis=2)
    import potpourri3d as pp3d

    solver = pp3d.MeshHeatMethodDistanceSolver(np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64))
    D = np.stack([solver.compute_distance(int(s)) for s in sources], axis=1)
    bad = ~np.isfinite(D)
    if bad.any():
        D[bad] = 2.0 * (D[~bad].max() if (~bad).any() else 1.0)
    D[sources, np.arange(len(sources))] = 0.0  # the heat method is approximate at the source
    return np.maximum(D, 0.0)


def propagation_weights(D: np.ndarray, kind: str = "idw", q: float = 2.0, gauss_scale: float = 1.0) -> np.ndarray:
    """Unnormalised weights ``(n, k)``: IDW ``1 / d^q`` (4.58) or Gauss ``1 / exp((d/s)^q)`` (4.59).

    The thesis writes the Gaussian without a length scale (``s = 1`` unit-box side, which is
    the default here); IDW weights are infinite at ``d = 0`` and handled by the caller.
    """
    if kind == "idw":
        with np.errstate(divide="ignore"):
            return 1.0 / D ** q
    if kind == "gauss":
        return np.exp(-((D / gauss_scale) ** q))
    raise OptionError(f"unknown stiffness weights {kind!r} (use one of {', '.join(WEIGHTS)})")


def propagate(
    D: np.ndarray,
    k_landmark: np.ndarray,
    landmark_vertex: np.ndarray,
    *,
    weights: str = "idw",
    mode: str = "global",
    q: float = 2.0,
    gauss_scale: float = 1.0,
    k_max: float = 100.0,
    threshold_in: float = 0.4,
    threshold_out: float = 0.1,
    radial_exponent: float = 2.0,
) -> np.ndarray:
    """Vertex stiffnesses ``(n,)`` from landmark stiffnesses.

    ``global``: Shepard interpolation (4.57) with all landmarks.  ``radial``: Algorithm 1 --
    the normalised weight ``w`` of each landmark decides whether its share goes to the landmark
    stiffness (``w >= threshold_in``), to ``k_max`` (``w <= threshold_out``, landmark far away)
    or is split between them.  The thesis' pseudocode splits with
    ``t = ((in - w) / (in - out))^p w``, which jumps at both thresholds (all ``k_max`` just
    below ``in``, all landmark just above ``out``); we use ``t = ((w - out) / (in - out))^p w``,
    which blends continuously from the landmark value at ``in`` to ``k_max`` at ``out`` -- the
    behaviour the text describes.  A landmark vertex keeps its own stiffness in both modes.
    """
    D = np.asarray(D, dtype=np.float64)
    kl = np.asarray(k_landmark, dtype=np.float64)
    lv = np.asarray(landmark_vertex, dtype=np.int64)
    if mode not in PROPAGATIONS:
        raise OptionError(f"unknown stiffness propagation {mode!r} (use one of {', '.join(PROPAGATIONS)})")
    W = propagation_weights(D, weights, q, gauss_scale)
    at = D <= 0.0  # a vertex on a landmark takes its stiffness (second case of 4.57)
    if weights == "idw":
        W = np.where(at, 0.0, W)
    Wn = W / np.maximum(W.sum(axis=1, keepdims=True), np.finfo(float).tiny)
    if mode == "global":
        k = Wn @ kl
    else:
        full = Wn >= threshold_in
        far = Wn <= threshold_out
        mid = ~full & ~far
        t = np.where(mid, ((Wn - threshold_out) / (threshold_in - threshold_out)) ** radial_exponent * Wn, 0.0)
        share_landmark = np.where(full, Wn, 0.0) + t
        share_max = np.where(far, Wn, 0.0) + np.where(mid, Wn - t, 0.0)
        k = share_landmark @ kl + share_max.sum(axis=1) * k_max
    hit = at.any(axis=1)
    if hit.any():
        k[hit] = kl[np.argmax(at[hit], axis=1)]
    k[lv] = kl
    return k


def edge_stiffness(k_vertex: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Per-edge stiffness: mean of the two end vertices (thesis: "averaged out per edge")."""
    return 0.5 * (k_vertex[edges[:, 0]] + k_vertex[edges[:, 1]])


@dataclass(frozen=True)
class StiffnessOptions:
    """How vertex stiffnesses are made (thesis 4.4.1); lengths in the unit box.

    The one declaration of these knobs: virtual clay holds one as ``DeformOptions.local``.

    Attributes:
        weights: "idw" (4.58) or "gauss" (4.59) propagation weights (``DeformOptions``
            sets it from its ``stiffness``).
        propagation: "global" (Shepard, 4.57; recommended) or "radial" (Algorithm 1).
        distance: "geodesic" (heat method; recommended) or "euclidean".
        version: landmark stiffness law: 1 (Ludwik, 4.51) or 2 (plastic strain, 4.56;
            recommended).
        material: Ludwik / Ramberg-Osgood constants (:class:`Material`), a preset name
            ("thesis", "plasticine") or a dict of the four; default "thesis".
        k_min, k_max: range the landmark stiffnesses are mapped onto (dimensionless, as
            lambda and mu); thesis 1 and 100.
        q: exponent of the IDW / Gauss weights (4.58, 4.59); thesis 2.
        gauss_scale: length of the Gaussian (4.59), unit box; 0.2 (the thesis' implicit 1
            makes Gauss stiffness almost global: docs/benchmarks.md#deformoptions-measurements-behind-the-defaults).
        threshold_in, threshold_out, radial_exponent: Algorithm 1's 0.4, 0.1 and 2.
        strain_floor, relative_floor: a landmark still to travel less than
            ``max(strain_floor, relative_floor * largest)`` (unit box) counts as fixed
            (gets ``k_max``); 1e-3 and 0.05.
    """

    weights: str = "idw"
    propagation: str = "global"
    distance: str = "geodesic"
    version: int = 2
    material: Material = THESIS
    k_min: float = 1.0
    k_max: float = 100.0
    q: float = 2.0
    gauss_scale: float = 0.2
    threshold_in: float = 0.4
    threshold_out: float = 0.1
    radial_exponent: float = 2.0
    strain_floor: float = 1e-3
    relative_floor: float = 0.05

    def __post_init__(self):
        # a preset name ("thesis", "plasticine") or a table of constants (character.toml)
        if isinstance(self.material, str):
            object.__setattr__(self, "material", material_preset(self.material))
        elif isinstance(self.material, dict):
            try:
                object.__setattr__(self, "material", Material(**self.material))
            except TypeError:
                raise OptionError(f"material needs the constants E, sigma0, alpha, m, got {sorted(self.material)}") from None
        elif not isinstance(self.material, Material):
            raise OptionError(f"material must be a preset name or Material, got {self.material!r}")
        if self.weights not in WEIGHTS:
            raise OptionError(f"unknown stiffness weights {self.weights!r} (use one of {', '.join(WEIGHTS)})")
        if self.propagation not in PROPAGATIONS:
            raise OptionError(f"unknown stiffness propagation {self.propagation!r} (use one of {', '.join(PROPAGATIONS)})")
        if self.distance not in DISTANCES:
            raise OptionError(f"unknown distance {self.distance!r} (use one of {', '.join(DISTANCES)})")
        if self.version not in (1, 2):
            raise OptionError(f"stiffness version must be 1 or 2, got {self.version!r}")
        if not 0 < self.k_min <= self.k_max:
            raise OptionError(f"need 0 < k_min <= k_max, got {self.k_min!r}, {self.k_max!r}")
        if not 0 <= self.threshold_out < self.threshold_in <= 1:
            raise OptionError("need 0 <= threshold_out < threshold_in <= 1")
        if not (self.q > 0 and self.gauss_scale > 0):
            raise OptionError("q and gauss_scale must be positive")


def vertex_stiffness(
    V: np.ndarray,
    F: np.ndarray,
    landmark_vertex: np.ndarray,
    elongation: np.ndarray,
    options: StiffnessOptions = StiffnessOptions(),
    D: np.ndarray | None = None,
) -> np.ndarray:
    """Stiffness per vertex ``(n,)`` for landmarks that still have to move ``elongation``.

    ``V`` should be in unit-box coordinates; ``D`` (distances ``(n, k)``) may be passed to
    reuse them.
    """
    lv = np.asarray(landmark_vertex, dtype=np.int64)
    area = vertex_areas(V, F)[lv] if options.version == 1 else None
    kl = landmark_stiffness(elongation, version=options.version, material=options.material, area=area,
                            k_min=options.k_min, k_max=options.k_max, strain_floor=options.strain_floor,
                            relative_floor=options.relative_floor)
    if D is None:
        D = landmark_distances(V, F, lv, options.distance)
    return propagate(D, kl, lv, weights=options.weights, mode=options.propagation, q=options.q,
                     gauss_scale=options.gauss_scale, k_max=options.k_max, threshold_in=options.threshold_in,
                     threshold_out=options.threshold_out, radial_exponent=options.radial_exponent)

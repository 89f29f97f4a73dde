"""What kind of motion a part makes between two poses: measurements and the class they imply.

Thesis 2.2 classifies each motion segment of a character by its animation class (figure
2-6, Table 2.2's rows) from visual inspection.  Here the class is measured from two poses
with one connectivity (a template and its registration onto a scan, or two registered
frames), part by part:

* **rigid fit** (Kabsch) and **similarity fit** (Umeyama), residuals as RMS distance over
  the part's size (its RMS radius about the centroid in the first pose); the rigid fit's
  rotation angle and the centroid's travel (over the size); the similarity's scale.
* **affine fit** ``x1 ~ A x0 + t`` (least squares): its singular values are the principal
  stretches, ``det A`` the affine volume ratio; its residual says how far the motion is from
  any global linear map.
* **volume change** of a closed part (the whole closed mesh), else **area change**.
* **bending**: per-face deformation gradients (the (3.1) surface tetrahedra of
  :func:`estopmotion.geometry.surface_tetrahedra`) and their rotations by polar
  decomposition, relative to the rigid fit's rotation; their dominant axis and the range of
  the angle about it (area-weighted 2nd-98th percentile) are the bend axis and angle (``bend_deg``; a bend that shears the limb turns its faces further than
  its end: a 90 degree one-joint rig turns the middle by ~115); the angle's profile along the
  part's long axis gives the end-to-end turn (``net_bend_deg``) and its turning points tell
  a wave (harmonic) from a single bend.  A stretch tilts faces too (a squash by 0.7 turns
  them by up to ~15 degrees), so bending is only considered when the affine fit fails.

**Correspondence noise** (``noise``, mesh units).  Between a template and its registration
onto a scan, a vertex's place along the scan's surface is only known to about the scan's
sample spacing: NRICP's data term pulls it onto the surface, and nothing fixes it more finely
along it.  :func:`sampling_resolution` gives that spacing as an RMS distance (a point of the
surface to its nearest scan vertex).  With ``noise > 0`` the part is also measured under pure
noise -- :data:`NOISE_DRAWS` seeded draws of tangential Gaussian offsets on the part itself,
no motion -- and each tolerance below is raised to ``hypot(tolerance, what noise alone
gives)``: the part-level fits (rigid, similarity, affine residuals, rotation) against noise of
RMS ``noise`` (a registration can slide a whole region smoothly by that much), the per-face
rotation ranges (bend) against the *rough* part of it actually present in this motion (a
smooth slide turns no face).  A part is called deformed only where its measurement exceeds
what the correspondence's own uncertainty produces.  Measured on Hellidropter1 registered
onto Hellidropter2 (297 vertices, resolution 0.060): noise alone gives the propeller a rigid
residual of 0.131 of its size, the registration's propeller residual is 0.104 (rotate,
33 degrees); the body's 0.184 is 1.9 times its floor of 0.096 (not rigid).  Exact correspondence (shared connectivity as shipped, a synthetic
pose) has ``noise = 0`` and the plain tolerances.

Verdict (thresholds are the module constants, raised by the noise floor; every number is kept
next to it in :class:`PartMotion`):

1. rigid residual <= :data:`RIGID_TOL`: almost rigid -- *rotate* if the rotation is at
   least :data:`ROTATE_DEG`, else *translate* (also for no measurable motion at all: the
   three almost-rigid rows of Table 2.2 score alike);
2. similarity residual <= :data:`SIMILARITY_TOL` and ``|s - 1| > SCALE_TOL``: *scale*;
3. affine residual > :data:`AFFINE_TOL`, bend angle >= :data:`BEND_DEG`, the volume (area
   of an open part) kept within :data:`ISOMETRY_TOL` and the faces turning about one axis
   (:data:`SKELETON_AXIS_SHARE` of their rotation spread): skeleton -- *furl/unfurl* above :data:`FURL_DEG`,
   *harmonic* if the angle profile turns, *large bend* when the end-to-end turn exceeds
   :data:`LARGE_BEND_DEG`, else *small bend* (discrete skeleton).  Single-face rotation
   angles are known modulo a full turn (at most 180 degrees each), so a curl past a half
   turn shows in the range, not in the end-to-end turn.  *Spring* (coil compression) is not told apart from
   two poses;
4. otherwise non-rigid: volume (or affine volume) change above :data:`VOLUME_TOL` ->
   *protract/retract* when one principal stretch carries it (the other two within
   :data:`STRETCH_TOL` of 1), else *inflate/deflate*; volume kept -> *squash and stretch*.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import MeshError, OptionError
from ..geometry import edge_topology, face_areas, signed_volume, surface_tetrahedra
from ..transforms import apply_transform, decompose_similarity, nearest_rotations, similarity_transform
from .heuristic import AnimationClass

#: Rigid-fit RMS residual over the part size at or below which the part is almost rigid.
RIGID_TOL = 0.02
#: Similarity-fit residual (over the size) at or below which a scale change is a pure scale.
SIMILARITY_TOL = 0.02
#: Scale change ``|s - 1|`` above which a similarity motion counts as *scale*.
SCALE_TOL = 0.03
#: Rigid rotation (degrees) from which an almost-rigid part *rotates* rather than translates.
ROTATE_DEG = 2.0
#: Centroid travel (over the size) below which, with less than ROTATE_DEG, nothing moved.
STILL_TRAVEL = 0.01
#: Affine-fit residual (over the size) above which the motion is not one global linear map.
AFFINE_TOL = 0.02
#: Range of per-face rotation angles (degrees) from which a non-affine part bends about a skeleton.
BEND_DEG = 10.0
#: End-to-end turn (degrees) above which a bend is a *large bend* (spline skeleton).
LARGE_BEND_DEG = 45.0
#: Rotation range (degrees) above which the part furls/unfurls (curls past a half turn).
FURL_DEG = 180.0
#: Relative volume change above which a non-rigid part inflates/deflates or protracts.
VOLUME_TOL = 0.03
#: Principal stretches within this of 1 count as unstretched (protract/retract test).
STRETCH_TOL = 0.03
#: Relative volume change (area change for an open part) up to which a bend counts as a
#: skeleton motion: bending about joints keeps the volume (a skinned gallop: -0.6 %; a 200
#: degree blended bend of a bar: -1 %, although it stretches the area by 14 %), an elastic
#: blob that bends while it grows (pcow 1 -> 50: volume +13 %) is non-rigid.
ISOMETRY_TOL = 0.1
#: Share of the per-face rotation spread (area-weighted covariance of the rotation vectors,
#: above what the correspondence noise alone spreads) carried by its principal axis, from
#: which a bend is about a skeleton.  A joint turns its faces about the joint's axis (a bar
#: bent 25 / 90 / 200 degrees: 0.99-1.00; a sine wave along it 0.92; the demo fish's tail
#: 0.91-1.00; the cragl gallop 1 -> 9, legs and neck bending in one plane: 0.90), while a
#: free-form (shape) deformation turns them about every axis (evenly spread: 1/3;
#: Hellidropter's body registered with the thesis' 23 landmarks: 0.56, 0.60 above its noise;
#: pcow 1 -> 50: 0.54).  Two thirds: the principal axis carries at least twice the other two
#: together.  Two joints of one part about orthogonal axes (a bar bent 60-90 degrees in the
#: middle and twisted as much at one end) still give 0.79-0.87: a skeleton.  Measurements:
#: docs/benchmarks.md, "A bend turns faces about one axis".
SKELETON_AXIS_SHARE = 2.0 / 3.0
#: Bins along the long axis for the bend-angle profile (turning points -> harmonic).
PROFILE_BINS = 10
#: Seeded draws of tangential noise for the noise floor (median of the draws; three give the
#: Hellidropter propeller's rigid floor 0.129 / 0.130 / 0.129 and its body's 0.094 each).
NOISE_DRAWS = 3


@dataclass(frozen=True)
class PartMotion:
    """Measurements of one part's transition and the animation class they imply.

    Lengths are relative to ``size`` (the part's RMS radius in the first pose, in mesh
    units); angles in degrees; ratios are pose 1 over pose 0.
    """

    name: str
    vertices: int
    size: float
    rigid_residual: float
    rotation_deg: float
    travel: float
    similarity_residual: float
    scale: float
    affine_residual: float
    stretches: tuple[float, float, float]
    affine_volume_ratio: float
    closed: bool
    volume_ratio: float | None
    area_ratio: float
    bend_deg: float
    bend_axis: tuple[float, float, float]
    bend_axis_share: float
    rotation_spread: tuple[float, float, float]
    bend_turns: int
    net_bend_deg: float
    animation_class: AnimationClass
    reasons: tuple[str, ...] = field(default=())
    noise: float = 0.0
    tolerances: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = {k: getattr(self, k) for k in (
            "name", "vertices", "size", "rigid_residual", "rotation_deg", "travel", "similarity_residual", "scale",
            "affine_residual", "affine_volume_ratio", "closed", "volume_ratio", "area_ratio", "bend_deg",
            "bend_axis_share", "bend_turns", "net_bend_deg")}
        d = {k: (float(v) if isinstance(v, (float, np.floating)) else v) for k, v in d.items()}
        d["stretches"] = [float(x) for x in self.stretches]
        d["bend_axis"] = [float(x) for x in self.bend_axis]
        d["rotation_spread"] = [float(x) for x in self.rotation_spread]
        d["animation_class"] = self.animation_class.name
        d["animation_label"] = self.animation_class.label
        d["reasons"] = list(self.reasons)
        d["noise"] = float(self.noise)
        d["tolerances"] = {k: float(v) for k, v in self.tolerances.items()}
        return d


def _wpercentile(x: np.ndarray, w: np.ndarray, q: float) -> float:
    o = np.argsort(x)
    c = np.cumsum(w[o])
    return float(np.interp(q / 100.0 * c[-1], c, x[o]))


def _rotvecs(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_rotvec()


def _profile(pos: np.ndarray, ang: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Area-weighted mean angle in :data:`PROFILE_BINS` bins along ``pos`` (empty bins dropped)."""
    edges = np.linspace(pos.min(), pos.max(), PROFILE_BINS + 1)
    b = np.clip(np.searchsorted(edges, pos, side="right") - 1, 0, PROFILE_BINS - 1)
    ws = np.bincount(b, weights=w, minlength=PROFILE_BINS)
    return np.bincount(b, weights=w * ang, minlength=PROFILE_BINS)[ws > 0] / ws[ws > 0]


def _turning_points(prof: np.ndarray, tol: float) -> int:
    """Changes of direction of a profile, each counted once it has gone back by ``tol``."""
    turns, direction = 0, 0
    lo = hi = ext = float(prof[0])
    for y in map(float, prof[1:]):
        if direction == 0:
            lo, hi = min(lo, y), max(hi, y)
            if y - lo > tol:
                direction, ext = 1, y
            elif hi - y > tol:
                direction, ext = -1, y
        elif direction * (y - ext) > 0:
            ext = y
        elif direction * (ext - y) > tol:
            turns, direction, ext = turns + 1, -direction, y
    return turns


#: The plain tolerances (exact correspondence), keyed as in :attr:`PartMotion.tolerances`.
TOLERANCES = {"rigid": RIGID_TOL, "similarity": SIMILARITY_TOL, "rotate": ROTATE_DEG, "affine": AFFINE_TOL,
              "bend": BEND_DEG, "large_bend": LARGE_BEND_DEG, "furl": FURL_DEG}
#: The measurement (key of the measurement dict) whose noise-only value raises each tolerance.
_FLOOR_OF = {"rigid": "rigid_residual", "similarity": "similarity_residual", "rotate": "rotation_deg",
             "affine": "affine_residual", "bend": "bend_deg", "large_bend": "net_bend_deg", "furl": "bend_deg"}


def _classify(m: dict, tol: dict) -> tuple[AnimationClass, list[str]]:
    why = []
    t = {k: float(f"{v:.3g}") for k, v in tol.items()}  # as printed
    if m["rigid_residual"] <= tol["rigid"]:
        why.append(f"rigid fit residual {m['rigid_residual']:.3g} <= {t['rigid']}: almost rigid")
        if m["rotation_deg"] >= tol["rotate"]:
            why.append(f"rotation {m['rotation_deg']:.3g} deg >= {t['rotate']}: rotate")
            return AnimationClass.ROTATE, why
        if m["travel"] < STILL_TRAVEL:
            why.append(f"rotation {m['rotation_deg']:.3g} deg and travel {m['travel']:.3g} below "
                       f"{t['rotate']} / {STILL_TRAVEL}: no measurable motion (scored as translate; "
                       "all almost-rigid rows of Table 2.2 are equal)")
        else:
            why.append(f"rotation {m['rotation_deg']:.3g} deg < {t['rotate']}, travel {m['travel']:.3g}: translate")
        return AnimationClass.TRANSLATE, why
    why.append(f"rigid fit residual {m['rigid_residual']:.3g} > {t['rigid']}: not rigid")
    if m["similarity_residual"] <= tol["similarity"] and abs(m["scale"] - 1) > SCALE_TOL:
        why.append(f"similarity residual {m['similarity_residual']:.3g} <= {t['similarity']}, "
                   f"scale {m['scale']:.4g}: scale")
        return AnimationClass.SCALE, why
    iso = abs((m["volume_ratio"] if m["volume_ratio"] is not None else m["area_ratio"]) - 1)
    bends = m["affine_residual"] > tol["affine"] and m["bend_deg"] >= tol["bend"]
    share = m["bend_axis_share"]  # above the noise (measure_part)
    if bends and share < SKELETON_AXIS_SHARE:
        why.append(f"rotation range {m['bend_deg']:.3g} deg, but only {share:.2f} of the faces' rotation spread "
                   f"about one axis (< {SKELETON_AXIS_SHARE:.2f}): turning about every axis, not a bend about a "
                   "skeleton")
    elif bends and iso > ISOMETRY_TOL:
        what = "volume" if m["volume_ratio"] is not None else "area"
        why.append(f"rotation range {m['bend_deg']:.3g} deg, but {what} change {iso:.3g} > {ISOMETRY_TOL}: "
                   "not a bend about a skeleton")
    elif bends:
        why.append(f"affine fit residual {m['affine_residual']:.3g} > {t['affine']} and rotation range "
                   f"{m['bend_deg']:.3g} deg >= {t['bend']}: skeleton")
        if m["bend_deg"] > tol["furl"]:
            why.append(f"> {t['furl']} deg: furl/unfurl")
            return AnimationClass.FURL_UNFURL, why
        if m["bend_turns"] > 0:
            why.append(f"bend angle turns {m['bend_turns']} time(s) along the part: harmonic")
            return AnimationClass.HARMONIC, why
        if m["net_bend_deg"] > tol["large_bend"]:
            why.append(f"end-to-end turn {m['net_bend_deg']:.3g} deg > {t['large_bend']}: large bend (spline skeleton)")
            return AnimationClass.LARGE_BEND, why
        why.append(f"end-to-end turn {m['net_bend_deg']:.3g} deg <= {t['large_bend']}: small bend (discrete skeleton)")
        return AnimationClass.SMALL_BEND, why
    why.append(f"affine fit residual {m['affine_residual']:.3g} (tolerance {t['affine']}), rotation range "
               f"{m['bend_deg']:.3g} deg (skeleton from {t['bend']}): shape, non-rigid")
    vr = m["volume_ratio"] if m["volume_ratio"] is not None else m["affine_volume_ratio"]
    what = "volume" if m["volume_ratio"] is not None else "affine volume"
    if abs(vr - 1) > VOLUME_TOL:
        s = np.sort(np.asarray(m["stretches"]))
        near = np.abs(s - 1) <= STRETCH_TOL
        if near.sum() == 2:
            why.append(f"{what} ratio {vr:.4g}, one principal stretch off 1 ({', '.join(f'{x:.3g}' for x in s)}): "
                       "protract/retract")
            return AnimationClass.PROTRACT_RETRACT, why
        why.append(f"{what} ratio {vr:.4g} off 1 by more than {VOLUME_TOL}: inflate/deflate")
        return AnimationClass.INFLATE_DEFLATE, why
    why.append(f"{what} ratio {vr:.4g} within {VOLUME_TOL} of 1, stretches "
               f"{', '.join(f'{x:.3g}' for x in m['stretches'])}: squash and stretch")
    return AnimationClass.SQUASH_STRETCH, why


def sampling_resolution(V: np.ndarray, F: np.ndarray) -> float:
    """How finely a scan fixes a registered vertex along its surface (mesh units).

    The RMS distance of a point of the surface to its nearest sample, every vertex standing for
    an equal disk of the surface: ``sqrt(area / (2 pi n))`` (for an equilateral mesh of edge
    ``h``: 0.37 h).  Pass it (of the scan a pose was registered onto) as ``noise`` to
    :func:`measure_motion`.  Hellidropter2 (297 vertices, diagonal 2.7): 0.060; pcow pose 1
    (2 904 vertices, diagonal 2.3): 0.014.
    """
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if len(V) == 0 or len(F) == 0:
        return 0.0
    return float(np.sqrt(face_areas(V, F).sum() / (2 * np.pi * len(V))))


def _measure(V0: np.ndarray, V1: np.ndarray, F: np.ndarray, size: float) -> dict:
    """Every measurement of the module docstring for ``V0 -> V1`` (lengths over ``size``)."""
    n = len(V0)
    c0, c1 = V0.mean(axis=0), V1.mean(axis=0)

    def resid(T):
        return float(np.sqrt(np.mean(np.sum((apply_transform(T, V0) - V1) ** 2, axis=1)))) / size

    Tr = similarity_transform(V0, V1, scale=False)
    Ts = similarity_transform(V0, V1, scale=True)
    R = Tr[:3, :3]
    rot = float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))))
    X = np.hstack([V0 - c0, np.ones((n, 1))])
    M = np.linalg.lstsq(X, V1, rcond=None)[0]
    A = M[:3].T
    aff_res = float(np.sqrt(np.mean(np.sum((X @ M - V1) ** 2, axis=1)))) / size
    sv = np.linalg.svd(A, compute_uv=False)
    m = {
        "rigid_residual": resid(Tr), "rotation_deg": rot, "travel": float(np.linalg.norm(c1 - c0)) / size,
        "similarity_residual": resid(Ts), "scale": decompose_similarity(Ts)[0],
        "affine_residual": aff_res, "stretches": tuple(float(x) for x in sv),
        "affine_volume_ratio": float(np.linalg.det(A)),
    }
    closed = bool(len(F)) and bool((edge_topology(F).edge_face_count == 2).all())  # every edge on two faces
    a0 = face_areas(V0, F) if len(F) else np.zeros(0)
    a1 = face_areas(V1, F) if len(F) else np.zeros(0)
    m["closed"] = closed
    m["area_ratio"] = float(a1.sum() / a0.sum()) if a0.sum() > 0 else 1.0
    m["volume_ratio"] = float(signed_volume(V1, F) / signed_volume(V0, F)) if closed and signed_volume(V0, F) != 0 else None
    bend, axis, turns, net, spread = 0.0, (0.0, 0.0, 0.0), 0, 0.0, (0.0, 0.0, 0.0)
    good = a0 > 1e-12 * size * size
    if good.sum() >= 3:
        D0 = surface_tetrahedra(V0, F[good])
        D1 = surface_tetrahedra(V1, F[good])
        E0 = D0[:, :3] - D0[:, 3:4]
        E1 = D1[:, :3] - D1[:, 3:4]
        G = np.transpose(np.linalg.solve(E0, E1), (0, 2, 1))  # per-face gradient, column convention
        G = R.T @ G  # relative to the best rigid rotation: angles stay far from the 180 degree wrap
        r = np.degrees(_rotvecs(nearest_rotations(G)))
        w = a0[good]
        rc = r - (w[:, None] * r).sum(0) / w.sum()
        ev, evec = np.linalg.eigh((w[:, None] * rc).T @ rc / w.sum())
        # the spread without the 4 % of the area that turns most (slivers whose polar
        # decomposition swings far under shear), as the bend range drops its 2 % tails
        rn = np.linalg.norm(rc, axis=1)
        k = rn <= _wpercentile(rn, w, 96)
        spread = tuple(float(x) for x in np.maximum(np.linalg.eigvalsh((w[k, None] * rc[k]).T @ rc[k] / w[k].sum()), 0))
        ax = evec[:, -1]
        theta = r @ ax
        bend = _wpercentile(theta, w, 98) - _wpercentile(theta, w, 2)
        P = V0 - c0
        long_axis = np.linalg.eigh(P.T @ P)[1][:, -1]
        cen = V0[F[good]].mean(axis=1) - c0
        prof = _profile(cen @ long_axis, theta, w)
        net = float(prof[-1] - prof[0])
        if net < 0:  # orient the axis so that the far end turns positively
            ax, prof, net = -ax, -prof, -net
        axis = tuple(float(x) for x in ax)
        turns = _turning_points(prof, max(BEND_DEG / 2, 0.15 * bend))
    m["bend_deg"], m["bend_axis"], m["bend_turns"], m["net_bend_deg"] = float(bend), axis, int(turns), net
    m["rotation_spread"] = spread
    return m


def axis_share(spread, noise_var: float = 0.0) -> float:
    """Share of a rotation spread carried by its principal axis, above isotropic noise.

    ``spread`` are the eigenvalues (deg^2) of the area-weighted covariance of the per-face
    rotation vectors; ``noise_var`` the per-axis variance that correspondence noise alone
    gives (isotropic, so subtracted from each).  ``(l_max - n) / (sum l - 3 n)``: 1 for faces
    turning about one axis, 1/3 for rotations spread evenly; 1 when nothing is left above
    the noise (no bend to call non-skeletal; the bend test decides then).
    """
    ev = np.sort(np.asarray(spread, dtype=np.float64))
    rest = float(ev.sum() - 3 * noise_var)
    if rest <= 1e-12 * max(float(ev.sum()), 1e-300):
        return 1.0
    return float(np.clip((ev[-1] - noise_var) / rest, 1.0 / 3.0, 1.0))


def _rough_fraction(V0: np.ndarray, F: np.ndarray, D: np.ndarray) -> float:
    """RMS of ``D`` minus its 1-ring average, over what that leaves of white noise: the level
    of vertex-to-vertex (uncorrelated) noise in the displacement field ``D``."""
    import scipy.sparse as sp

    from ..geometry import vertex_adjacency

    Adj = vertex_adjacency(F, len(V0))
    deg = np.asarray(Adj.sum(axis=1)).ravel()
    P = sp.diags(1.0 / np.maximum(deg, 1)) @ Adj
    g = np.random.default_rng(0).normal(size=V0.shape)
    white = float(np.sqrt(((g - P @ g) ** 2).sum(axis=1).mean() / (g ** 2).sum(axis=1).mean()))
    return float(np.sqrt(((D - P @ D) ** 2).sum(axis=1).mean())) / max(white, 1e-300)


def _noise_floor(V0: np.ndarray, F: np.ndarray, size: float, noise: float, seed: int = 0) -> dict:
    """Median of :data:`NOISE_DRAWS` measurements of the part under tangential noise of RMS ``noise`` alone."""
    from ..geometry import vertex_normals

    N = vertex_normals(V0, F) if len(F) else np.zeros_like(V0)
    rng = np.random.default_rng(seed)
    draws = []
    for _ in range(NOISE_DRAWS):
        g = rng.normal(size=V0.shape)
        g -= (g * N).sum(axis=1)[:, None] * N  # along the surface: the direction a registration slides
        g *= noise / max(float(np.sqrt((g ** 2).sum(axis=1).mean())), 1e-300)
        draws.append(_measure(V0, V0 + g, F, size))
    out = {k: float(np.median([d[k] for d in draws])) for k in set(_FLOOR_OF.values())}
    out["rotation_var"] = float(np.median([np.mean(d["rotation_spread"]) for d in draws]))
    return out


def _tolerances(V0: np.ndarray, V1: np.ndarray, F: np.ndarray, size: float, noise: float) -> dict:
    """:data:`TOLERANCES` raised by the correspondence noise (module docstring).

    The part-level fits (rigid, similarity, affine, rotation) take the floor of the whole
    ``noise``: a registration may slide a whole region smoothly by up to the scan's spacing.
    The per-face rotation ranges (bend, large bend, furl) take the floor of the *rough* part
    of the noise only -- the vertex-to-vertex noise actually present in this motion's
    displacement (:func:`_rough_fraction` of the rigid fit's residual field, at most
    ``noise``): a smooth slide turns no face, so the full ``noise`` as white noise would hide
    every bend (the demo fish's 35 degree tail, resolution 0.025 on a 0.071-edge template).
    """
    if noise <= 0:
        return {**TOLERANCES, "rotation_noise_var": 0.0}
    whole = _noise_floor(V0, F, size, noise)
    D = V1 - apply_transform(similarity_transform(V0, V1, scale=False), V0)
    rough_noise = min(noise, _rough_fraction(V0, F, D)) if len(F) else noise
    rough = _noise_floor(V0, F, size, rough_noise) if rough_noise > 0 else dict.fromkeys(whole, 0.0)
    per_face = {"bend", "large_bend", "furl"}
    tol = {k: float(np.hypot(v, (rough if k in per_face else whole)[_FLOOR_OF[k]])) for k, v in TOLERANCES.items()}
    tol["rotation_noise_var"] = float(rough.get("rotation_var", 0.0))  # deg^2 per axis, for the axis share
    return tol


def measure_part(V0: np.ndarray, V1: np.ndarray, F: np.ndarray, name: str = "whole",
                 noise: float = 0.0) -> PartMotion:
    """Measure one part's transition ``V0 -> V1`` (same vertices, faces ``F`` of the part).

    Parameters
    ----------
    V0, V1 : (n, 3) arrays
        The part's vertex positions in the two poses (mesh units), corresponding row by row.
    F : (m, 3) int array
        The part's faces, indexing ``V0``/``V1``; may be empty (then no bending, area 1).
    name : str
        The part's name in the result.
    noise : float
        RMS uncertainty of the correspondence along the surface (mesh units): 0 for exact
        correspondence, :func:`sampling_resolution` of the scan for a registration onto it
        (both poses registered: the two combined by ``hypot``).  It raises every tolerance to
        what noise alone gives on this part (module docstring).

    Returns
    -------
    PartMotion
        The measurements and the animation class they imply (module docstring).
    """
    V0 = np.asarray(V0, dtype=np.float64)
    V1 = np.asarray(V1, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64).reshape(-1, 3)
    n = len(V0)
    if n < 4:
        raise OptionError(f"part {name!r} has {n} vertices; at least 4 are needed to fit an affine motion")
    if not (np.isfinite(noise) and noise >= 0):
        raise OptionError(f"noise must be a finite length >= 0 (mesh units), got {noise!r}")
    c0 = V0.mean(axis=0)
    size = float(np.sqrt(np.mean(np.sum((V0 - c0) ** 2, axis=1))))
    if size == 0:
        raise OptionError(f"part {name!r} has all its vertices at one point")
    m = _measure(V0, V1, F, size)
    tol = _tolerances(V0, V1, F, size, float(noise))
    m["bend_axis_share"] = axis_share(m["rotation_spread"], tol["rotation_noise_var"])  # above the noise
    cls, why = _classify(m, tol)
    if noise > 0:
        why.insert(0, f"correspondence noise {noise:.3g} ({noise / size:.3g} of the part's size): tolerances raised "
                      "to what that noise alone gives")
    return PartMotion(name=name, vertices=n, size=size, animation_class=cls, reasons=tuple(why),
                      noise=float(noise), tolerances=tol, **m)


def measure_motion(V0: np.ndarray, V1: np.ndarray, F: np.ndarray, parts: np.ndarray | None = None,
                   names: dict | None = None, noise: float = 0.0) -> tuple[PartMotion, ...]:
    """Per-part measurements of a transition between two poses with one connectivity.

    Parameters
    ----------
    V0, V1 : (n, 3) arrays
        Vertex positions of the two poses (e.g. the template registered onto two scans).
    F : (m, 3) int array
        The shared faces.
    parts : (n,) int array or None
        A part id per vertex (segmentation by motion, thesis 2.2.1); ``None``: the whole mesh
        is one part.  A part's faces are the faces whose three vertices all belong to it.
    names : dict, optional
        Part id -> name (default ``"part <id>"``, or ``"whole"``).
    noise : float
        Correspondence uncertainty (mesh units) of :func:`measure_part`; 0 (default) for
        exact correspondence.

    Returns
    -------
    tuple of PartMotion
        One per part id, in increasing id order.
    """
    V0 = np.asarray(V0, dtype=np.float64)
    V1 = np.asarray(V1, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if V0.shape != V1.shape or V0.ndim != 2 or V0.shape[1] != 3:
        raise MeshError(f"the two poses must have the same vertices (shapes {V0.shape} and {V1.shape}); "
                        "register the template onto both scans first")
    if len(F) and (F.min() < 0 or F.max() >= len(V0)):
        raise MeshError(f"faces index vertices outside 0..{len(V0) - 1}")
    if parts is None:
        return (measure_part(V0, V1, F, (names or {}).get(0, "whole"), noise),)
    parts = np.asarray(parts)
    if parts.shape != (len(V0),):
        raise OptionError(f"part ids have shape {parts.shape}, expected ({len(V0)},): one id per vertex")
    out = []
    for pid in np.unique(parts):
        sel = parts == pid
        idx = np.flatnonzero(sel)
        remap = np.full(len(V0), -1, dtype=np.int64)
        remap[idx] = np.arange(len(idx))
        Fp = remap[F[sel[F].all(axis=1)]] if len(F) else np.zeros((0, 3), dtype=np.int64)
        key = pid.item() if hasattr(pid, "item") else pid
        out.append(measure_part(V0[idx], V1[idx], Fp, (names or {}).get(key, f"part {key}"), noise))
    return tuple(out)

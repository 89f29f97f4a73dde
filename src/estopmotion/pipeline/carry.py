"""Landmarks carried along a sequence: pose k+1's pairs from pose k's registration (``[register] landmarks = "carry"``).

The artist labels one pose; for the next one :func:`carry_landmarks`

1. places pose k's registered template (template connectivity, on scan k) onto scan k+1 by a
   similarity: the suggested pairs between the two (:func:`estopmotion.correspond.suggest_pairs`,
   salient pairs topped up from a ZoomOut functional map; robust to the scans' own turntable
   placement) refined by similarity ICP
   (:func:`estopmotion.register.initial_alignment`);
2. lets it bend onto scan k+1 by NRICP from that start, guided by those suggested pairs
   (consecutive key poses differ by one pose change);
3. projects the landmark vertices of the result onto scan k+1 (closest surface points).

Reliability (:class:`CarryReport`): the largest projection distance (the non-rigid start did
not reach the scan there) and the correlation of the pairwise landmark distances on pose k
with those of the carried points (the measure of :func:`estopmotion.landmarks.check_fit`;
bending keeps it near 1).  A pose is flagged when the projection exceeds
:data:`MAX_PROJECTION` of the scan diagonal or the correlation is below
:data:`MIN_LAYOUT_CORRELATION`.  A flagged pose is carried once more with
:data:`RETRY_GUIDE_PAIRS` suggested pairs, and that second carry is kept when its layout is
kept better without a larger projection (:func:`carry_landmarks`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import LandmarkError
from ..landmarks import LandmarkPairs
from ..mesh import Mesh

#: projection distance (fraction of the scan diagonal) above which a carried pair is doubtful
MAX_PROJECTION = 0.02
#: landmark-layout correlation (pose k vs carried) below which the carried set is doubtful
MIN_LAYOUT_CORRELATION = 0.95


@dataclass(frozen=True)
class CarryReport:
    """How far the carried landmarks had to be projected and how well their layout was kept."""

    max_projection: float  # fraction of the scan's bbox diagonal
    mean_projection: float
    layout_correlation: float
    alignment: str  # "suggested" (or "suggested (40 pairs)": the retry) or "identity" start, then "free" or "guided"

    @property
    def unreliable(self) -> bool:
        return self.max_projection > MAX_PROJECTION or self.layout_correlation < MIN_LAYOUT_CORRELATION

    def to_dict(self) -> dict:
        return {"max_projection": self.max_projection, "mean_projection": self.mean_projection,
                "layout_correlation": self.layout_correlation, "alignment": self.alignment,
                "unreliable": self.unreliable}

    def describe(self) -> str:
        return (f"projected up to {100 * self.max_projection:.1f} % of the scan diagonal, layout correlation "
                f"{self.layout_correlation:.3f}")


#: suggested pairs between consecutive poses that place and guide the non-rigid start: the
#: consistent salient pairs, topped up by the ZoomOut map's confident matches (a pair count as
#: an artist's, thesis 5.2: 10-15).  Measured against salient pairs only (count 0, no fill-up):
#: final GT error pcow 9.76 / 8.04 -> 7.69 / 6.63 %, demo 0.32 / 0.84 -> 0.26 / 0.75 %, cheburashka
#: unchanged (3.21 / 3.44 -> 3.18 / 3.43 %) on poses 1 / 2.
GUIDE_PAIRS = 15
#: geodesic tolerance of those suggested pairs (``SuggestOptions.geo_tol``): consecutive key poses
#: differ by less than a template and a scan, and the looser default 0.2 let wrong pairs in here:
#: measured with 0.2, cheburashka pose 5 went 4.66 -> 28.95 % and pcow pose 3 10.29 -> 19.76 %
#: (docs/benchmarks.md "Suggested pairs, third round"); 0.15 is the earlier default.
GUIDE_GEO_TOL = 0.15
#: weight of a third non-rigid start with the suggested pairs' ZoomOut map as the NRICP dense
#: term (0: not tried).  Off: measured at 3, the least-stretched choice picks it on the demo
#: (final 0.26 -> 0.17 % on pose 1 but 0.75 -> 0.84 % on pose 2) and never on pcow, at 1.5x the time.
DENSE_WEIGHT = 0.0


#: suggested pairs of the second carry of a pose flagged unreliable (:func:`carry_landmarks`).
#: Measured (docs/benchmarks.md "Suggested pairs, fourth round"): 40 guide pairs for every pose
#: carry cheburashka better (poses 4-5: 5.12 / 4.66 -> 2.83 / 3.03 %) but break pcow's poses
#: 3-4 and the demo's pose 2; as the retry of flagged poses only, kept when the layout is kept
#: better, it changes cheburashka pose 4 (5.12 -> 2.98 %, then pose 5 4.66 -> 3.06 %) and pcow
#: poses 3-4 (7.61 / 6.78 -> 6.94 / 4.06 %) and leaves every other pose as it was.  25 for every
#: pose was worse than 40 on cheburashka (3.4-4.2 % against 2.8-3.3 %); as the retry, 25 left
#: pcow pose 4 worse than before (6.78 -> 7.95 %; its retry kept on a layout gain of 0.002): a
#: barely better layout is weak evidence, and 40 is what measured safe on the 11 benchmark poses.
RETRY_GUIDE_PAIRS = 40


def _start_similarity(previous: Mesh, scan: Mesh, guide_pairs: int = GUIDE_PAIRS):
    """Similarity placing ``previous`` on ``scan`` (suggested pairs + similarity ICP, else ICP alone), and the pairs."""
    from ..correspond import SuggestOptions, suggest_pairs
    from ..register import initial_alignment

    try:  # salient pairs topped up to guide_pairs by the ZoomOut map (measured: docs/benchmarks.md)
        sg = suggest_pairs(previous.V, previous.F, scan.V, scan.F,
                           SuggestOptions(count=guide_pairs, geo_tol=GUIDE_GEO_TOL))
        src, tgt, how = sg.source_vertex, sg.target_point, "suggested"
    except LandmarkError:  # no consistent salient pairs: assume the scans share a frame
        src = np.arange(0, previous.n_vertices, max(1, previous.n_vertices // 8))[:8]
        tgt, how = previous.V[src], "identity"
    T = initial_alignment(previous.V, scan.V, scan.F, src, tgt, rigid_icp_refine=True, source_F=previous.F)
    return T, how, (src, tgt)


#: share of the stiffness levels (the stiff first ones) in which the suggested pairs pull
GUIDED_SHARE = 0.5


def _released(opts):
    """``opts`` with the landmark pull on for the first :data:`GUIDED_SHARE` of the levels, then off.

    The suggested pairs are off by about 1 % of the diagonal: they should decide where each
    part goes (stiff levels), not pin the fine fit (soft levels), which the surface decides.
    """
    import dataclasses

    a = np.asarray(opts.stiffness, dtype=float)
    beta = opts.landmark_schedule()
    k = max(1, int(round(GUIDED_SHARE * len(a))))
    lw = tuple(float(b) if i < k else 0.0 for i, b in enumerate(beta))
    return dataclasses.replace(opts, landmark_weight=lw, final_landmark_weight=0.0)


def stretch(V0: np.ndarray, V: np.ndarray, F: np.ndarray) -> float:
    """Mean relative edge-length change from ``V0`` to ``V`` after the median scale (0: only bent)."""
    from ..geometry import edge_lengths, unique_edges

    E = unique_edges(F)
    r = edge_lengths(V, E) / np.maximum(edge_lengths(V0, E), 1e-300)
    return float(np.abs(r / np.median(r) - 1).mean())


def layout_correlation(A: np.ndarray, B: np.ndarray) -> float:
    """Correlation of the pairwise distances of point sets ``A`` and ``B`` (``(k, 3)`` each; 1: same layout)."""
    from scipy.spatial.distance import pdist

    da, db = pdist(A), pdist(B)
    if len(da) < 2 or da.std() == 0 or db.std() == 0:
        return 1.0
    return float(np.corrcoef(da, db)[0, 1])


def carry_landmarks(previous: Mesh, scan: Mesh, source_vertex, options=None) -> tuple[LandmarkPairs, CarryReport]:
    """Pairs for ``scan`` from ``previous`` (the template registered onto the previous pose).

    Parameters
    ----------
    previous : Mesh
        The template's connectivity placed on the previous key pose (its registration).
    scan : Mesh
        The next key-pose scan.
    source_vertex : (k,) int
        Template landmark vertices to carry (k >= 3).
    options : NricpOptions, optional
        Options of the non-rigid start (the suggested pairs between the two poses are its landmarks).

    Returns
    -------
    (LandmarkPairs, CarryReport)
        Target points on ``scan`` (``target_vertex`` -1) and the reliability measures.

    Notes
    -----
    When the carry is flagged (:attr:`CarryReport.unreliable`), it is done once more with
    :data:`RETRY_GUIDE_PAIRS` suggested pairs guiding the non-rigid start, and the second one
    is kept when its layout correlation is higher and its largest projection no larger than
    the first's (or :data:`MAX_PROJECTION`).  More pairs pin more of a bend that the 15 left
    free, but on other poses they pin a wrong one (measured), so only a pose already in
    doubt tries them and only a better-kept layout keeps them.  Not in the thesis (5.2 names
    10-15 pairs per pose); the rule and the count are ours.
    """
    src = np.asarray(source_vertex, dtype=np.int64)
    lp, rep = _carry(previous, scan, src, options, GUIDE_PAIRS)
    if not rep.unreliable or not rep.alignment.startswith("suggested"):  # no pairs: a retry would repeat it
        return lp, rep
    lp2, rep2 = _carry(previous, scan, src, options, RETRY_GUIDE_PAIRS)
    if (rep2.layout_correlation > rep.layout_correlation
            and rep2.max_projection <= max(rep.max_projection, MAX_PROJECTION)):
        return lp2, rep2
    return lp, rep


def _carry(previous: Mesh, scan: Mesh, src: np.ndarray, options, guide_pairs: int) -> tuple[LandmarkPairs, CarryReport]:
    """One carry of ``src`` from ``previous`` onto ``scan`` with ``guide_pairs`` suggested pairs (steps 1-3 above)."""
    from ..closest import SurfaceIndex
    from ..register import NricpOptions, register
    from ..transforms import apply_transform

    T, how, (ps, pt) = _start_similarity(previous, scan, guide_pairs)
    V0 = apply_transform(T, previous.V)
    opts = options if options is not None else NricpOptions()
    none = (np.zeros(0, np.int64), np.zeros((0, 3)))
    # two non-rigid starts: free (surface only) and guided by the suggested pairs in the stiff
    # levels; clay bends without stretching, so the less stretched one is kept.  Measured:
    # a rigidly moved remesh is matched to 0.08 % of the diagonal free but 0.44 % guided (the
    # pairs are off by ~1 %), the demo's 40-degree tail swings better guided (docs/benchmarks.md)
    runs = [("free", opts, none)]
    if how == "suggested":
        runs.append(("guided", _released(opts), (ps, pt)))
        if DENSE_WEIGHT > 0:  # the pairs' ZoomOut map as the NRICP dense term
            import dataclasses

            runs.append(("dense", dataclasses.replace(_released(opts), dense_weight=DENSE_WEIGHT), (ps, pt)))
    best = None
    for name, o, (a, b) in runs:
        r = register(previous.V, previous.F, scan.V, scan.F, a, b, options=o, V_init=V0, compute_metrics=False)
        st = stretch(previous.V, r.V, previous.F)
        if best is None or st < best[0]:
            best = (st, name, r)
    _, start, res = best
    cp = SurfaceIndex(scan.V, scan.F).query(res.V[src])
    diag = float(np.linalg.norm(scan.V.max(0) - scan.V.min(0)))
    d = cp.distances / diag
    how = how if guide_pairs == GUIDE_PAIRS or how != "suggested" else f"{how} ({guide_pairs} pairs)"
    rep = CarryReport(float(d.max()), float(d.mean()), layout_correlation(previous.V[src], cp.points),
                      f"{how}, {start}")
    return LandmarkPairs(src, cp.points.copy(), np.full(len(src), -1, np.int64)), rep

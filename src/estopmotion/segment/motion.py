"""Segmentation by motion: parts of the template that moved rigidly on their own (thesis ch. 2).

Given the template ``V0`` and a first registration ``V`` of it (same connectivity, e.g. the
whole-body NRICP), vertices are grouped by the similarity that carries them:

1. a rotation per vertex: Kabsch on the edges of its ``rings``-ring (the covariance of ARAP's
   local step, uniform weights, aggregated over the neighbourhood);
2. k-means (k-means++, seeded) of the rotation vectors gives ``k`` starting groups;
3. alternate: fit one similarity per group (Umeyama on its vertices), then relabel each vertex
   by the cost ``(residual / sigma)**2 + smoothness * (neighbours with another label)`` (a Potts
   model minimised by synchronous iterated conditional modes; ``sigma`` the median residual,
   at least 0.2 % of the unit box); groups whose similarities agree within ``merge`` (mean
   displacement, unit box of ``V``) are merged, so ``k`` is an upper bound;
4. every part is made one connected piece (smaller pieces join their neighbours); parts under
   ``min_area`` of the area, and bands (90 % of their vertices next to another part: the
   transition between two parts that turned at an angle in between) dissolve.

This is "cluster per-patch rigid transforms with graph smoothness" of the issue; we chose
ICM on a Potts energy over graph cuts because it needs no extra dependency and the data term
(rigid residual) is already sharp wherever a part turned.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..errors import OptionError
from ..geometry import UnitBox, unique_edges, vertex_adjacency, vertex_areas
from ..transforms import apply_transform, nearest_rotations, similarity_transform
from .curvature import grow_labels
from .parts import Parts, make_parts


def vertex_rotations(V0: np.ndarray, V: np.ndarray, F: np.ndarray, rings: int = 2) -> np.ndarray:
    """``(n, 3, 3)`` best proper rotation of each vertex's ``rings``-ring from ``V0`` onto ``V``."""
    E = unique_edges(F)
    e0 = V0[E[:, 1]] - V0[E[:, 0]]
    e = V[E[:, 1]] - V[E[:, 0]]
    outer = np.einsum("ei,ej->eij", e0, e).reshape(-1, 9)
    n = len(V0)
    H = np.zeros((n, 9))
    np.add.at(H, E[:, 0], outer)
    np.add.at(H, E[:, 1], outer)
    Adj = vertex_adjacency(F, n) + sp.identity(n, format="csr")
    for _ in range(max(rings - 1, 0)):
        H = Adj @ H
    # H = sum e0 e^T; the rotation taking e0 to e is the one nearest to H^T
    return nearest_rotations(np.transpose(H.reshape(n, 3, 3), (0, 2, 1)))


def _fit(V0, V, labels, k):
    Ts = []
    for lab in range(k):
        idx = np.flatnonzero(labels == lab)
        if len(idx) < 4:
            Ts.append(None)
            continue
        try:
            Ts.append(similarity_transform(V0[idx], V[idx], scale=True))
        except Exception:  # noqa: BLE001 - a degenerate group (collinear): drop it
            Ts.append(None)
    return Ts


def one_piece(F: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Keep the largest connected piece of every label; the other pieces join their neighbours."""
    n = len(labels)
    Adj = vertex_adjacency(F, n).tocoo()
    same = labels[Adj.row] == labels[Adj.col]
    G = sp.csr_matrix((np.ones(same.sum()), (Adj.row[same], Adj.col[same])), shape=(n, n))
    _, comp = sp.csgraph.connected_components(G, directed=False)
    out = labels.copy()
    for lab in np.unique(labels):
        pieces = np.unique(comp[labels == lab])
        if len(pieces) > 1:
            sizes = np.bincount(comp[labels == lab])
            big = sizes.argmax()
            out[(labels == lab) & (comp != big)] = -1
    if (out < 0).all():
        return labels
    _, out[out >= 0] = np.unique(out[out >= 0], return_inverse=True)
    return grow_labels(np.asarray(F), out)


def segment_motion(V0: np.ndarray, V: np.ndarray, F: np.ndarray, *, k: int = 4, smoothness: float = 2.0,
                   merge: float = 0.01, iterations: int = 15, min_area: float = 0.02, rings: int = 2,
                   seed: int = 0) -> Parts:
    """Parts of the template ``(V0, F)`` that moved by their own similarity in the registration ``V``.

    ``k``: at most this many parts (recommended 4); ``smoothness``: Potts weight per disagreeing
    neighbour (recommended 2); ``merge``: two parts whose similarities move their vertices less
    than this apart on average (unit box of ``V``; recommended 0.01) are one part.
    """
    from scipy.cluster.vq import kmeans2
    from scipy.spatial.transform import Rotation

    V0 = np.asarray(V0, dtype=np.float64)
    V = np.asarray(V, dtype=np.float64)
    F = np.asarray(F, dtype=np.int64)
    if V0.shape != V.shape:
        raise OptionError(f"the registered mesh has {len(V)} vertices, the template {len(V0)}: "
                          "motion segmentation needs a registration of this template")
    if k < 1 or smoothness < 0 or merge < 0 or iterations < 1:
        raise OptionError("motion segmentation needs k >= 1, smoothness >= 0, merge >= 0, iterations >= 1")
    n = len(V0)
    box = UnitBox.of(V)
    R = vertex_rotations(V0, V, F, rings)
    feat = Rotation.from_matrix(R).as_rotvec()
    rng = np.random.default_rng(seed)
    if k == 1 or np.ptp(feat, axis=0).max() < 1e-6:
        labels = np.zeros(n, dtype=np.int64)
    else:
        _, labels = kmeans2(feat, k, seed=rng, minit="++", missing="warn")
    Adj = vertex_adjacency(F, n).tocsr()
    deg = np.asarray(Adj.sum(1)).ravel()
    for _ in range(iterations):
        _, labels = np.unique(labels, return_inverse=True)
        kk = int(labels.max()) + 1
        Ts = _fit(V0, V, labels, kk)
        alive = [i for i, T in enumerate(Ts) if T is not None]
        if not alive:
            break
        res = np.stack([np.linalg.norm(apply_transform(Ts[i], V0) - V, axis=1) * box.scale for i in alive], axis=1)
        # merge groups whose similarities agree
        merged = True
        while merged and res.shape[1] > 1:
            merged = False
            for a in range(res.shape[1]):
                for b in range(a + 1, res.shape[1]):
                    Ta, Tb = Ts[alive[a]], Ts[alive[b]]
                    sel = (labels == alive[a]) | (labels == alive[b])
                    gap = np.linalg.norm(apply_transform(Ta, V0[sel]) - apply_transform(Tb, V0[sel]), axis=1).mean()
                    if gap * box.scale < merge:
                        labels[labels == alive[b]] = alive[a]
                        del alive[b]
                        res = np.delete(res, b, axis=1)
                        merged = True
                        break
                if merged:
                    break
        sigma = max(float(np.median(res.min(1))), 2e-3)
        onehot = sp.csr_matrix((np.ones(n), (np.arange(n), np.searchsorted(alive, labels).clip(0, len(alive) - 1))),
                               shape=(n, len(alive)))
        same = (Adj @ onehot).toarray()
        cost = (res / sigma) ** 2 + smoothness * (deg[:, None] - same)
        new = np.asarray(alive)[cost.argmin(1)]
        if np.array_equal(new, labels):
            break
        labels = new
    _, labels = np.unique(labels, return_inverse=True)
    labels = one_piece(F, labels)
    va = vertex_areas(V0, F)
    share = np.bincount(labels, weights=va) / max(va.sum(), 1e-300)
    # a band of the transition between two parts (every vertex touching another part) is no part
    Adj = vertex_adjacency(F, n).tocoo()
    touches = np.zeros(n, dtype=bool)
    touches[Adj.row[labels[Adj.row] != labels[Adj.col]]] = True
    band = np.bincount(labels, weights=touches) >= 0.9 * np.bincount(labels)
    small = (share[labels] < min_area) | band[labels]
    if small.any() and not small.all():
        labels = labels.copy()
        labels[small] = -1
        _, labels[labels >= 0] = np.unique(labels[labels >= 0], return_inverse=True)
        labels = grow_labels(F, labels)
    return make_parts(labels)

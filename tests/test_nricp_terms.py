"""NRICP energy terms (issue 11): each term function's blocks, right-hand side and energy.

Closed-form facts: the data term's energy is the weighted sum of squared distances, the
landmark term's the beta-weighted one, the stiffness term vanishes for one common affine, the
reverse term vanishes when the template lies on the target, the proximal term is
``eps |X - X_prev|^2``; every term's blocks and right-hand side are the normal equations of its
energy (quadratic form check); and the energy ``nricp`` reports is the sum of all terms.
"""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from estopmotion.geometry import unique_edges
from estopmotion.register import nricp as nr


@pytest.fixture(scope="module")
def mesh():
    m = trimesh.creation.icosphere(2)
    V = np.asarray(m.vertices) * 0.5
    F = np.asarray(m.faces, dtype=np.int64)
    E = unique_edges(F)
    ke = np.linspace(0.5, 1.5, len(E))
    Dh = np.concatenate([V, np.ones((len(V), 1))], axis=1)
    pat = nr._Pattern(len(V), E, ke, 1.0, full_edges=True)
    pat.L = 0.1 * pat.L + 0.9 * pat.embedded_laplacian(E, ke, Dh)
    outer = (Dh[:, :, None] * Dh[:, None, :]).reshape(len(V), 16)
    return V, F, Dh, pat, outer


def _identity(n):
    return np.tile(np.vstack([np.eye(3), np.zeros((1, 3))]), (n, 1))


def _positions(Dh, X):
    return np.einsum("ni,nij->nj", Dh, X.reshape(len(Dh), 4, 3))


def _normal_equations(pat, term):
    data = np.zeros(pat.nnz)
    nr._add_matrix(data, term)
    B = np.zeros((pat.n, 4, 3))
    if term.rhs is not None:
        nr._add_rhs(B, term)
    return pat.matrix(data), B.reshape(-1, 3)


def _assert_normal_equations_match_energy(pat, Dh, term, seed=0):
    """``E(X) - E(0) = tr(X^T K X) - 2 tr(X^T B)`` for random ``X``: blocks, rhs and energy agree."""
    K, B = _normal_equations(pat, term)
    rng = np.random.default_rng(seed)
    X0 = np.zeros((4 * pat.n, 3))
    e0 = term.energy(X0, _positions(Dh, X0))
    for _ in range(3):
        X = _identity(pat.n) + 0.1 * rng.standard_normal((4 * pat.n, 3))
        quad = float(np.einsum("ij,ij->", X, K @ X)) - 2.0 * float(np.einsum("ij,ij->", X, B))
        e = term.energy(X, _positions(Dh, X))
        assert e - e0 == pytest.approx(quad, rel=1e-9, abs=1e-9 * max(abs(e), 1.0))


def test_data_term_energy_is_the_weighted_sum_of_squared_distances(mesh):
    V, F, Dh, pat, outer = mesh
    rng = np.random.default_rng(1)
    U = V + 0.05 * rng.standard_normal(V.shape)
    wf = (rng.random(len(V)) > 0.3).astype(float)
    t = nr._data_term(pat, outer, Dh, wf, U)
    X = _identity(len(V))
    assert t.energy(X, V) == pytest.approx(float((wf * ((V - U) ** 2).sum(axis=1)).sum()), rel=1e-12)
    assert t.energy(X, U) == 0.0
    _assert_normal_equations_match_energy(pat, Dh, t)


def test_landmark_term_energy_is_beta_squared_times_the_landmark_distances(mesh):
    V, F, Dh, pat, outer = mesh
    idx = np.array([0, 7, 20])
    goal = V[idx] + [0.1, 0.0, -0.2]
    t = nr._landmark_term(pat, outer, Dh, idx, goal, beta=3.0)
    X = _identity(len(V))
    assert t.energy(X, V) == pytest.approx(9.0 * 3 * 0.05, rel=1e-12)
    _assert_normal_equations_match_energy(pat, Dh, t)


def test_stiffness_term_vanishes_for_one_common_affine(mesh):
    V, F, Dh, pat, outer = mesh
    t = nr._stiffness_term(pat, pat.matrix(pat.L), alpha=2.0)
    A = np.array([[1.1, 0.2, 0.0], [0.0, 0.9, 0.3], [0.1, 0.0, 1.2], [0.5, -0.2, 0.1]])
    X = np.tile(A, (len(V), 1))
    assert abs(t.energy(X, _positions(Dh, X))) < 1e-10
    Xb = X.copy()
    Xb[:4] += 0.1  # one vertex's affine differs: positive energy
    assert t.energy(Xb, _positions(Dh, Xb)) > 1e-4
    _assert_normal_equations_match_energy(pat, Dh, t)


def test_proximal_term_is_eps_times_the_change(mesh):
    V, F, Dh, pat, outer = mesh
    X_prev = _identity(len(V))
    t = nr._proximal_term(pat, X_prev)
    assert t.energy(X_prev, V) == 0.0
    X = X_prev + 0.5
    assert t.energy(X, _positions(Dh, X)) == pytest.approx(nr._EPS * 0.25 * X.size, rel=1e-12)
    _assert_normal_equations_match_energy(pat, Dh, t)


def test_reverse_term_vanishes_when_the_template_equals_the_target(mesh):
    V, F, Dh, pat, outer = mesh
    target = nr._TargetSurface(V, F)
    t = nr._reverse_term(pat, V, F, Dh, target, weight=1.0, cos_t=0.0)
    X = _identity(len(V))
    assert abs(t.energy(X, V)) < 1e-20
    # on a shrunk template every target vertex pulls: positive energy, consistent normal equations
    Ps = 0.9 * V
    Dhs = np.concatenate([Ps, np.ones((len(V), 1))], axis=1)
    ts = nr._reverse_term(pat, Ps, F, Dhs, target, weight=1.0, cos_t=0.0)
    assert ts.energy(X, Ps) > 0
    _assert_normal_equations_match_energy(pat, Dhs, ts)


def test_reported_energy_is_the_sum_of_every_term(mesh, monkeypatch):
    V, F, Dh, pat, outer = mesh
    Vt = V * [1.1, 1.0, 0.9]
    seen = []
    total = nr._total_energy

    def spy(terms, X, P):
        seen.append({t.name: t.energy(X, P) for t in terms})
        return total(terms, X, P)

    monkeypatch.setattr(nr, "_total_energy", spy)
    idx = np.array([0, 11, 30, 41])
    opts = nr.NricpOptions(stiffness=(5.0, 2.0), max_inner=2, coarse_faces=None)
    tr = nr.nricp(V, F, Vt, F, idx, Vt[idx], opts)
    assert len(seen) == len(tr.energies) == tr.iterations
    for e, parts in zip(tr.energies, seen):
        assert e == pytest.approx(sum(parts.values()), rel=1e-12)
    assert {"stiffness", "data", "landmarks", "proximal"} <= set(seen[0])
    assert "reverse" in seen[-1] and seen[-1]["reverse"] > 0  # alpha 2 <= REVERSE_MAX_STIFFNESS


def test_a_new_term_is_one_function_plus_one_table_entry(mesh, monkeypatch):
    """'Where does my change go: a new energy term' (docs/architecture.md), tried: an anchor term
    pulling every vertex to its start with weight w, entered in EXTRA_TERMS, holds the template
    in place (a target 0.2 away is not reached) and is part of the reported energy."""
    V, F, *_ = mesh
    Vt = V + [0.2, 0.0, 0.0]
    opts = nr.NricpOptions(stiffness=(10.0, 1.0), max_inner=3, reverse_weight=0.0)
    free = nr.nricp(V, F, Vt, F, np.zeros(0, dtype=np.int64), np.zeros((0, 3)), opts)
    everyone = np.arange(len(V))

    def anchor(state):
        return nr._landmark_term(state.pat, state.outer, state.Dh, everyone, V, beta=30.0)

    monkeypatch.setitem(nr.EXTRA_TERMS, "anchor", anchor)
    held = nr.nricp(V, F, Vt, F, np.zeros(0, dtype=np.int64), np.zeros((0, 3)), opts)
    moved_free = np.linalg.norm(free.V - V, axis=1).mean()
    moved_held = np.linalg.norm(held.V - V, axis=1).mean()
    assert moved_free > 0.08 and moved_held < 0.1 * moved_free
    # the reported energy includes the anchor: at least its value at the result
    assert held.energies[-1] >= 900.0 * float(((held.V - V) ** 2).sum()) - 1e-9


def test_graph_normal_equations_are_the_vertex_terms_through_the_blend(mesh):
    """The embedded graph (``NricpOptions.graph_fraction``): a per-vertex term moved onto the
    graph (:meth:`_Graph.restrict`) is the normal equations of that term's energy at the blended
    per-vertex affines ``X(Y)``, and identity node affines blend to identity vertex affines."""
    V, F, Dh, pat, outer = mesh
    n = len(V)
    graph = nr._Graph.build(V, F, None, nr.NricpOptions(), len(F) // 4)
    m = graph.pat.n
    assert m < n / 2 and np.allclose(graph.bary.sum(axis=1), 1.0)
    assert np.allclose(graph.vertex_affines(_identity(m)), _identity(n))
    rng = np.random.default_rng(5)
    fv = nr._VertexBlocks(n)
    term = nr._data_term(fv, outer, Dh, rng.random(n), V + 0.05 * rng.standard_normal(V.shape))
    fine, Bf = np.zeros(16 * n), np.zeros((n, 4, 3))
    nr._add_matrix(fine, term)
    nr._add_rhs(Bf, term)
    data, B = graph.restrict(fine, Bf)
    K = graph.pat.matrix(data)
    e0 = term.energy(np.zeros((4 * n, 3)), np.zeros((n, 3)))
    for _ in range(3):
        Y = _identity(m) + 0.1 * rng.standard_normal((4 * m, 3))
        X = graph.vertex_affines(Y)
        quad = float(np.einsum("ij,ij->", Y, K @ Y)) - 2.0 * float(np.einsum("ij,ij->", Y, B))
        e = term.energy(X, _positions(Dh, X))
        assert e - e0 == pytest.approx(quad, rel=1e-9, abs=1e-9 * max(abs(e), 1.0))


def test_block_pattern_is_the_vertex_adjacency_in_4x4_blocks():
    """The directly written pattern (``_block_pattern``): one dense 4x4 block per vertex and per
    edge direction, and every block's slots land where the block belongs, also for the
    self-loop edge of a degenerate face."""
    m = trimesh.creation.icosphere(1)
    V = np.asarray(m.vertices)
    F = np.vstack([np.asarray(m.faces, dtype=np.int64), [[0, 0, 5]]])  # a degenerate face
    E = unique_edges(F)
    n = len(V)
    pat = nr._Pattern(n, E, np.ones(len(E)), 1.0, full_edges=True)
    A = np.eye(n, dtype=bool)
    A[E[:, 0], E[:, 1]] = A[E[:, 1], E[:, 0]] = True
    K = pat.matrix(np.ones(pat.nnz)).toarray()
    assert np.array_equal(K != 0, np.kron(A, np.ones((4, 4))) != 0)
    vals = np.arange(1.0, 17.0)
    for slots, (i, j) in [(pat.block[3], (3, 3)), (pat.eblock_ij[7], tuple(E[7])), (pat.eblock_ji[7], tuple(E[7][::-1]))]:
        data = np.zeros(pat.nnz)
        data[slots] = vals
        K = pat.matrix(data).toarray()
        assert np.array_equal(K[4 * i:4 * i + 4, 4 * j:4 * j + 4], vals.reshape(4, 4)) and K.sum() == vals.sum()

"""The shared factor-reuse solver and DeformOptions' local stiffness (issue 11)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from estopmotion.deform import OLD_SPELLING, DeformOptions
from estopmotion.errors import OptionError
from estopmotion.sparse import ReusedFactorSolver, available_backends
from estopmotion.stiffness import PLASTICINE, StiffnessOptions


def _spd(n=200, seed=1):
    A = sp.random(n, n, density=0.03, random_state=seed)
    return (A @ A.T + sp.eye(n)).tocsr()


@pytest.mark.parametrize("backend", available_backends())
def test_explicit_factor_and_pcg_solve_the_rank_one_system(backend):
    """factorise / apply / pcg (the thin shell's use) solve ``(K + c c^T) x = b``."""
    rng = np.random.default_rng(0)
    K = _spd()
    n = K.shape[0]
    c, b = rng.standard_normal(n), rng.standard_normal(n)
    exact = sla.spsolve((K + sp.csr_matrix(np.outer(c, c))).tocsc(), b)
    s = ReusedFactorSolver(backend)
    s.factorise(K)
    assert np.allclose(s.apply(b, c), exact, atol=1e-9)
    K2 = (K * 1.3 + sp.diags(rng.random(n))).tocsr()  # a later matrix, old factor as preconditioner
    x = s.pcg(K2, b, c=c, rtol=1e-10, max_iter=200)
    assert x is not None and np.allclose(x, sla.spsolve((K2 + sp.csr_matrix(np.outer(c, c))).tocsc(), b), atol=1e-7)
    assert s.factorizations == 1 and s.pcg_iterations > 0
    assert s.pcg(K2 * 50.0, b, rtol=1e-12, max_iter=1) is None  # does not pay: the caller refactors


def test_register_solve_reexports_the_shared_solver():
    from estopmotion.register import solve

    assert solve.ReusedFactorSolver is ReusedFactorSolver


def test_old_flat_keys_map_onto_local():
    o = DeformOptions(stiffness="idw", propagation="radial", distance="euclidean", stiffness_version=1,
                      material="plasticine", k_min=2.0, k_max=50.0, weight_exponent=3.0, gauss_scale=0.3)
    assert o.local == StiffnessOptions(weights="idw", propagation="radial", distance="euclidean", version=1,
                                       material=PLASTICINE, k_min=2.0, k_max=50.0, q=3.0, gauss_scale=0.3)
    assert o.material is PLASTICINE and o.max_stiffness == 50.0
    assert set(OLD_SPELLING) <= {f.name for f in dataclasses.fields(DeformOptions)}  # TOML keys stay valid


def test_local_is_the_one_declaration_and_accepts_a_table():
    d = DeformOptions()
    assert d.local == StiffnessOptions() and d.stiffness_options() is d.local
    assert all(getattr(d, k) is None for k in OLD_SPELLING)  # no second default
    o = DeformOptions(stiffness="gauss", local={"propagation": "radial", "material": "plasticine"})
    assert o.local.weights == "gauss" and o.local.propagation == "radial" and o.local.material is PLASTICINE
    r = dataclasses.replace(o, local=StiffnessOptions(k_max=80.0))
    assert r.local.k_max == 80.0 and r.local.weights == "gauss"
    assert DeformOptions(local=StiffnessOptions(k_max=80.0), k_max=60.0).local.k_max == 60.0  # old key wins
    with pytest.raises(OptionError):
        DeformOptions(local={"qq": 1})
    with pytest.raises(OptionError):
        DeformOptions(k_min=5.0, k_max=1.0)

"""The sparse path's factorisations (issue 12, COPS speed): CHOLMOD's Cholesky test against
SuperLU's, the equality QP's regularised LDL^T against SuperLU's LU, the inertia correction's
kept pattern, and the default sparse QP backend."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

import sqpkit
import sqpkit.sparse as S
from sqpkit.qp.base import QPData, acceptable
from sqpkit.qp.kkt_ import EqualityKKT
from sqpkit.qp.registry import DEFAULT_SPARSE_BACKEND, SPARSE_FALLBACK_ORDER, available_backends

needs_cholmod = pytest.mark.skipif(not S.Cholmod.available(), reason="CVXOPT not installed")


def _superlu_pd(M: sp.csc_matrix, scale: float) -> bool:
    """The SuperLU test of sqpkit.sparse._positive_definite (without CHOLMOD)."""
    lu = spla.splu(M, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                   options={"SymmetricMode": True})
    piv = lu.U.diagonal()
    return bool(np.array_equal(lu.perm_r, lu.perm_c)
                and np.all(piv > max(S.PIVOT_TOL * scale, S.PIVOT_ABS)))


def _banded(n: int, shift: float, seed: int) -> sp.csc_matrix:
    rng = np.random.default_rng(seed)
    off = rng.standard_normal(n - 1)
    far = rng.standard_normal(n - 5)
    M = sp.diags([off, far], [1, 5], shape=(n, n))
    M = M + M.T + sp.diags(np.full(n, shift))
    M = sp.csc_matrix(M)
    M.sort_indices()
    return M


@needs_cholmod
@pytest.mark.parametrize("shift", [-1.0, 0.5, 2.5, 6.0])
def test_cholmod_test_agrees_with_superlu_and_with_the_eigenvalues(shift):
    chol = S.Cholmod()
    for seed in range(4):
        M = _banded(200, shift, seed)
        scale = float(np.abs(M.diagonal()).max())
        pd = chol.positive_definite(M, scale)
        assert pd == _superlu_pd(M, scale)
        assert pd == bool(np.linalg.eigvalsh(M.toarray()).min() > 0.0)
    # one symbolic analysis for the one pattern, a numeric factorisation per matrix
    assert chol.n_symbolic == 1 and chol.n_numeric == 4


@needs_cholmod
def test_cholmod_leaves_cvxopts_options_as_they_were():
    from cvxopt import cholmod

    before = dict(cholmod.options)
    S.Cholmod(ldl=True).factor(_banded(30, 6.0, 0))
    S.Cholmod().positive_definite(_banded(30, 6.0, 0), 6.0)
    assert cholmod.options == before


def _equality_qp(n: int, m: int, seed: int) -> QPData:
    rng = np.random.default_rng(seed)
    G = sp.random(n, n, 0.05, random_state=seed)
    P = sp.csc_matrix(G @ G.T + sp.identity(n))
    C = sp.csr_matrix(sp.random(m, n, 0.2, random_state=seed + 1) + sp.eye(m, n))
    b = rng.standard_normal(m)
    return QPData(P, rng.standard_normal(n), C, b, b.copy(), np.full(n, -np.inf),
                  np.full(n, np.inf))


@needs_cholmod
def test_equality_qp_ldl_matches_the_lu_solution_and_passes_the_check():
    for seed in range(3):
        qp = _equality_qp(60, 25, seed)
        kkt = EqualityKKT()
        ans = kkt.solve(qp)
        assert ans.found and kkt.n_ldl == 1 and kkt.n_lu == 0
        assert acceptable(qp, ans, 1e-10)
        K = sp.bmat([[qp.P, qp.C.T], [qp.C, None]], format="csc")
        ref = spla.splu(K).solve(np.concatenate((-qp.q, qp.l)))
        assert np.allclose(ans.x, ref[:qp.n], rtol=1e-9, atol=1e-9)
        assert np.allclose(ans.lam, -ref[qp.n:], rtol=1e-9, atol=1e-9)


@needs_cholmod
def test_equality_qp_with_a_dependent_row_goes_to_superlu():
    qp = _equality_qp(40, 10, 0)
    C = sp.vstack([qp.C, qp.C[:1]], format="csr")  # a repeated row: the KKT matrix is singular
    b = np.concatenate((qp.l, qp.l[:1]))
    kkt = EqualityKKT()
    kkt.solve(QPData(qp.P, qp.q, C, b, b.copy(), qp.lb, qp.ub))
    assert kkt.n_ldl == 0 and kkt.n_lu == 1  # (the pivots showed the dependent row)


@needs_cholmod
def test_equality_qp_without_rows_is_one_cholesky():
    n = 50
    P = sp.csc_matrix(sp.diags(np.linspace(1.0, 3.0, n)))
    q = np.ones(n)
    kkt = EqualityKKT()
    ans = kkt.solve(QPData(P, q, sp.csr_matrix((0, n)), np.zeros(0), np.zeros(0),
                           np.full(n, -np.inf), np.full(n, np.inf)))
    assert ans.found and kkt.n_ldl == 1
    assert np.allclose(P @ ans.x, -q, rtol=1e-13, atol=1e-13)


def _corrected(ic: S.InertiaCorrection, H: sp.csc_matrix, A: sp.csr_matrix) -> sp.csc_matrix:
    M = ic(H, A, np.zeros(A.shape[0]))
    assert M is not None
    return M


def test_inertia_correction_keeps_its_pattern_and_matches_scipys_sums():
    n = 80
    H = _banded(n, -0.5, 3)  # indefinite
    A = sp.csr_matrix(sp.eye(20, n, k=3) + sp.eye(20, n, k=4))
    ic = S.InertiaCorrection()
    M1 = _corrected(ic, H, A)
    pattern = ic._pattern
    M2 = _corrected(ic, 1.01 * H, A)
    assert ic._pattern is pattern  # (same patterns: the kept one, one symbolic analysis)
    assert np.array_equal(M1.indptr, M2.indptr) and np.array_equal(M1.indices, M2.indices)
    # the values are SciPy's H + rho A^T A + delta I, entry by entry
    ref = S.InertiaCorrection()
    ref._chol = None  # (the SuperLU test)
    R1 = _corrected(ref, H, A)
    assert (M1 != R1).nnz == 0
    assert np.linalg.eigvalsh(M1.toarray()).min() > 0.0
    # a row active for the first time grows the pattern
    row = sp.csr_matrix(([1.0, 1.0], ([0, 0], [0, n - 1])), shape=(1, n))
    _corrected(ic, H, sp.vstack([A, row], format="csr"))
    assert ic._pattern is not pattern and ic._pattern.key.size > pattern.key.size


def test_piqp_is_the_sparse_default_when_installed():
    assert SPARSE_FALLBACK_ORDER[0] == "piqp"
    assert DEFAULT_SPARSE_BACKEND == ("piqp" if "piqp" in available_backends() else "clarabel")


def test_sparse_solve_uses_the_default_sparse_backend():
    from sqpkit.testing import cops

    p = cops.build("steering", 10)
    res = sqpkit.SQP(hessian=sqpkit.Exact(correction="inertia"), sparse=True).solve(
        p.sqpkit_problem(), np.array(p.x0))
    assert res.success and set(res.qp_solvers) <= {DEFAULT_SPARSE_BACKEND, "kkt"}


def test_a_failed_augmentation_is_retried_from_its_largest_rho_with_the_same_matrix():
    n = 30
    H = sp.csc_matrix(sp.diags(np.r_[-1.0, np.ones(n - 1)]))  # indefinite on A's null space
    A = sp.csr_matrix(sp.eye(5, n, k=2))  # (rows without variable 0: no rho can help)
    ic = S.InertiaCorrection()
    M1 = _corrected(ic, H, A)
    first = ic.n_factorisations
    M2 = _corrected(ic, H, A)
    # the second call: the largest rho (fails), then the shifts, not the whole schedule again
    assert ic.n_factorisations - first < first
    ref = S.InertiaCorrection()
    assert (_corrected(ref, H, A) != M1).nnz == 0
    ref._schedule_failed = False  # (forget the failure: the whole schedule in order)
    R2 = _corrected(ref, H, A)
    assert (M2 != R2).nnz == 0 and ref.last_shift == ic.last_shift
    assert np.linalg.eigvalsh(M2.toarray()).min() > 0.0


def test_piqp_retries_a_max_iter_solve_with_refinement_unless_the_options_set_it():
    pytest.importorskip("piqp")
    from sqpkit.qp.piqp_ import PiqpBackend

    qp = _equality_qp(30, 10, 1)
    lo = qp.lo.copy()
    lo[qp.n:] -= 1.0  # (inequality rows: PIQP's interior point)
    qp = QPData.stacked(qp.P, qp.q, qp.C, lo, qp.up)
    be = PiqpBackend({"max_iter": 1})
    assert not be.solve(qp).found and be.n_retry == 1
    be = PiqpBackend({"max_iter": 1, "iterative_refinement_always_enabled": False})
    assert not be.solve(qp).found and be.n_retry == 0
    be = PiqpBackend()
    ans = be.solve(qp)
    assert ans.found and be.n_retry == 0 and acceptable(qp, ans, 1e-8)


def test_without_cvxopt_superlu_serves(monkeypatch):
    monkeypatch.setattr(S, "_cholmod", None)
    qp = _equality_qp(40, 12, 2)
    kkt = EqualityKKT()
    ans = kkt.solve(qp)
    assert ans.found and kkt.n_lu == 1 and kkt.n_ldl == 0 and acceptable(qp, ans, 1e-10)
    ic = S.InertiaCorrection()
    assert ic._chol is None
    H = _banded(60, -0.5, 1)
    M = _corrected(ic, H, sp.csr_matrix(sp.eye(10, 60)))
    assert np.linalg.eigvalsh(M.toarray()).min() > 0.0
    assert S._positive_definite(_banded(60, 6.0, 1), 6.0)
    assert not S._positive_definite(_banded(60, -1.0, 1), 1.0)

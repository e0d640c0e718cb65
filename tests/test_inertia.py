"""The sparse path's inertia correction of the exact Hessian (sqpkit.sparse.InertiaCorrection,
active_rows) and the least-squares first multipliers (sqpkit.multipliers.first_multipliers)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from sqpkit import sparse as S
from sqpkit.multipliers import first_multipliers


def _kkt_solve(P, q, A, t):
    """The equality-constrained QP min q^T d + 1/2 d^T P d s.t. A d = t: (d, lam) with
    P d + q = A^T lam (sqpkit's sign convention)."""
    n, m = P.shape[0], A.shape[0]
    K = np.block([[P, -A.T], [A, np.zeros((m, m))]])
    sol = np.linalg.solve(K, np.concatenate([-q, t]))
    return sol[:n], sol[n:]


def _indefinite_on_range():
    """H indefinite (one eigenvalue -3), positive definite on the null space of A."""
    rng = np.random.default_rng(0)
    n, m = 6, 2
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    A = Q[:, :m].T * np.array([[3.0], [0.5]])  # rows of different norms
    H = Q @ np.diag([-3.0, 1.0, 2.0, 1.5, 0.7, 4.0]) @ Q.T  # the -3 lies in A's row space
    return H, A, rng.standard_normal(n), rng.standard_normal(m)


def test_augmented_matrix_with_its_linear_term_gives_the_newton_step_and_multipliers():
    H, A, g, t = _indefinite_on_range()
    ic = S.InertiaCorrection()
    M = ic(sp.csc_matrix(H), sp.csr_matrix(A), t)
    assert M is not None and ic.n_augmented == 1 and ic.last_shift == 0.0
    assert np.linalg.eigvalsh(M.toarray()).min() > 0
    lin = getattr(M, S.LINEAR_TERM)
    d0, lam0 = _kkt_solve(H, g, A, t)  # the QP with the true Hessian
    d1, lam1 = _kkt_solve(M.toarray(), g + lin, A, t)
    np.testing.assert_allclose(d1, d0, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(lam1, lam0, rtol=1e-8, atol=1e-9)
    # without the linear term the step is the same but the multipliers are off by rho (A d)
    _, lam2 = _kkt_solve(M.toarray(), g, A, t)
    assert np.max(np.abs(lam2 - lam0)) > 1.0


def test_shift_is_small_and_follows_the_ipopt_like_schedule():
    # indefinite on the null space of A: the reduced Hessian has eigenvalue -0.01
    H = sp.diags([100.0, -0.01, 5.0], format="csc")
    A = sp.csr_matrix(np.array([[1.0, 0.0, 0.0]]))
    ic = S.InertiaCorrection()
    M = ic(H, A, np.zeros(1))
    assert M is not None and np.linalg.eigvalsh(M.toarray()).min() > 0
    # the schedule: SHIFT_FIRST * scale (1e-2, just too small), then SHIFT_GROWTH_FIRST times it;
    # far below the ~2 max|diag| = 200 of a shift by the diagonal
    scale = 100.0  # ||H||_inf
    assert ic.last_shift == S.SHIFT_FIRST * scale * S.SHIFT_GROWTH_FIRST
    first = ic.last_shift
    M2 = ic(H, A, np.zeros(1))  # the next iterate starts from a third of the last shift
    assert M2 is not None and ic.last_shift == first * S.SHIFT_DECREASE
    # a positive definite Hessian is returned unchanged
    P = sp.diags([1.0, 2.0, 3.0], format="csc")
    assert (S.InertiaCorrection()(P, A, np.zeros(1)) != P).nnz == 0


def test_short_steps_raise_a_floor_of_the_shift_and_full_steps_lower_it():
    ic = S.InertiaCorrection()
    P = sp.diags([1.0, 2.0, 3.0], format="csc")
    ic(P)
    ic.note_step(0.01)
    assert ic.floor == S.FLOOR_FIRST
    M = ic(P)
    assert M is not None and np.allclose(M.diagonal() - P.diagonal(), S.FLOOR_FIRST * 3.0 * 1.0)
    ic.note_step(0.01)
    assert ic.floor == S.FLOOR_GROWTH * S.FLOOR_FIRST
    ic.note_step(1.0)
    ic.note_step(1.0)
    assert ic.floor == 0.0
    assert (ic(P) != P).nnz == 0


def test_zero_hessian_gets_a_small_multiple_of_the_identity():
    M = S.InertiaCorrection()(sp.csc_matrix((3, 3)))
    assert M is not None and np.allclose(M.toarray(), S.ZERO_SHIFT * np.eye(3))


def test_active_rows_takes_equalities_active_sides_multipliers_and_bounds_with_targets():
    n = 3
    J = sp.csr_matrix(np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 1.0], [1.0, 0.0, 1.0],
                                [2.0, 0.0, 0.0]]))
    # rows: 0 equality (cl = cu, residual 0.5), 1 inactive, 2 at its upper side, 3 inactive with
    # a positive multiplier; bounds: x0 at its lower bound, x1 free, x2 unbounded
    dlo = np.array([0.0, -1.0, -np.inf, 0.5, -2.0, -np.inf, -1.0])
    dup = np.array([np.inf, 1.0, np.inf, 0.5, 2.0, 0.0, np.inf])
    lam = np.array([0.0, 0.0, 0.0, 0.3])
    A, t = S.active_rows(J, dlo, dup, lam)
    expect = np.vstack([J.toarray()[[0, 2, 3]], np.eye(n)[[0]]])
    np.testing.assert_array_equal(A.toarray(), expect)
    np.testing.assert_array_equal(t, [0.5, 0.0, -1.0, 0.0])


def test_first_multipliers_are_the_exact_ones_at_a_kkt_point():
    # min x0 + 2 x1 + 0.5 x2^2  s.t.  x0 + x1 + x2 = 1, x1 - x2 = 0; x0 >= 0 (inactive)
    J = sp.csr_matrix(np.array([[1.0, 1.0, 1.0], [0.0, 1.0, -1.0]]))
    x = np.array([0.5, 0.25, 0.25])
    g = np.array([1.0, 2.0, x[2]])
    lam_true = np.linalg.lstsq(J.toarray().T, g, rcond=None)[0]
    dlo = np.concatenate([[0.0 - x[0]], [-np.inf, -np.inf], [0.0, 0.0]])
    dup = np.concatenate([[np.inf, np.inf, np.inf], [0.0, 0.0]])
    lam = first_multipliers(g, J, dlo, dup)
    np.testing.assert_allclose(lam, lam_true, rtol=1e-8)
    # too large multipliers are not trusted: zeros
    lam = first_multipliers(1e6 * g, J, dlo, dup)
    assert not lam.any()

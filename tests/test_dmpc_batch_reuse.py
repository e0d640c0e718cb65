"""solver.batch: what the batched solve reuses from step to step (the QP matrices' buffers, the
warm-start blocks, the block layout of the QP) gives what building them afresh gives."""

from __future__ import annotations

import numpy as np
import pytest

import dmpc
import sqpkit
from dmpc.batch import BatchProblem, BatchSolver, BlockQuasiNewton, _StackedBFGS


def _warm_blocks(rng, R, b, cold=(1,)):
    """(R, b, b) positive definite blocks, zero for the robots in ``cold`` (no warm matrix)."""
    W = np.zeros((R, b, b))
    for r in range(R):
        if r not in cold:
            A = rng.standard_normal((b, b))
            W[r] = A @ A.T + b * np.eye(b)
    return W


def _block_diag(W):
    R, b = W.shape[0], W.shape[1]
    B = np.zeros((R * b, R * b))
    for r in range(R):
        B[r * b:(r + 1) * b, r * b:(r + 1) * b] = W[r]
    return B


def test_warm_blocks_handed_over_equal_blocks_cut_out():
    """The stacked BFGS started from the blocks handed over (BatchSolver.warm_start) is the one
    started from the stacked matrix: same blocks, same identity starts, same updates."""
    rng = np.random.default_rng(7)
    R, b = 3, 5
    W = _warm_blocks(rng, R, b)
    B0 = _block_diag(W)
    cut, given = _StackedBFGS(R, b, B0), _StackedBFGS(R, b, B0, W.copy())
    np.testing.assert_array_equal(cut.B, given.B)
    np.testing.assert_array_equal(cut.first, [False, True, False])
    np.testing.assert_array_equal(given.first, cut.first)
    for _ in range(4):
        s, y = rng.standard_normal(R * b), rng.standard_normal(R * b)
        cut.update(s, y)
        given.update(s, y)
    np.testing.assert_array_equal(cut.B, given.B)


def test_qp_matrices_reuse_two_buffers_and_stay_block_diagonal():
    """Two matrices in turn: the last two are distinct arrays; a buffer used again holds the
    new blocks and zeros off them; a buffer pool shared between solves (BlockQuasiNewton's
    copies) is the same arrays; warm_matrix is a new array each time."""
    rng = np.random.default_rng(8)
    R, b = 4, 3
    hq = BlockQuasiNewton([b] * R)
    hq.initialize(R * b, _block_diag(_warm_blocks(rng, R, b, cold=())))
    P1 = hq.matrix(None, None, np.zeros(0))
    P2 = hq.matrix(None, None, np.zeros(0))
    assert not np.shares_memory(P1, P2)
    hq.update_from(_It(np.zeros(R * b), np.zeros(R * b)),
                   _It(rng.standard_normal(R * b), rng.standard_normal(R * b)), np.zeros(0))
    P3 = hq.matrix(None, None, np.zeros(0))
    assert np.shares_memory(P3, P1)
    np.testing.assert_array_equal(P3, _block_diag(hq.blocks[0].B))
    W1, W2 = hq.warm_matrix(), hq.warm_matrix()
    np.testing.assert_array_equal(W1, P3)
    assert not np.shares_memory(W1, W2) and not np.shares_memory(W1, P3)
    import copy

    solve_copy = copy.deepcopy(hq)
    solve_copy.initialize(R * b)
    P4 = solve_copy.matrix(None, None, np.zeros(0))
    assert np.shares_memory(P4, P1) or np.shares_memory(P4, P2)
    np.testing.assert_array_equal(P4, np.eye(R * b))


class _It:
    def __init__(self, x, g, m=0):
        self.x, self.g, self.J = x, g, np.zeros((m, x.size))


def _one_batch(collision="penalty"):
    cfg = dmpc.load_scenario("circle", duration=1.0, **{"controller.collision": collision})
    sim = dmpc.Simulation(cfg)
    seen = []
    orig = sim.batch.solve

    def rec(lps, prev):
        seen.append((list(lps), list(prev)))
        return orig(lps, prev)

    sim.batch.solve = rec
    sim.run()
    del sim.batch.solve  # (the recorded solves are replayed with the solver's own)
    return cfg, sim.batch, seen


def test_warm_start_is_the_robots_previous_states_stacked():
    """BatchSolver.warm_start: each robot's block of B, its multipliers, bound multipliers and
    step, in variable order, zeros off the blocks (and the blocks handed over are B's)."""
    cfg, bs, seen = _one_batch()
    lps, prev = seen[-1]
    w = bs.warm_start(lps, prev)
    o = 0
    for lp, p in zip(lps, prev):
        sl = slice(o, o + lp.n)
        o += lp.n
        np.testing.assert_array_equal(w.B[sl, sl], p.state.B)
        np.testing.assert_array_equal(w.z[sl], p.state.z)
        np.testing.assert_array_equal(w.d[sl], p.state.d)
        off = w.B[sl].copy()
        off[:, sl] = 0.0
        assert not off.any()
    blocks = bs.hessian.handoff.warm_blocks_of(w.B)
    assert blocks is not None
    for r, p in enumerate(prev):
        np.testing.assert_array_equal(blocks[r], p.state.B)


def test_warm_start_with_a_non_finite_part_raises_as_sqpkit_does():
    cfg, bs, seen = _one_batch()
    lps, prev = seen[-1]
    bad = prev[2].state
    z = bad.z.copy()
    bad.z = np.full_like(z, np.nan)
    try:
        with pytest.raises(sqpkit.InvalidOptionError, match="WarmStart.z"):
            bs.warm_start(lps, prev)
    finally:
        bad.z = z


@pytest.mark.parametrize("collision", ["constraint", "penalty"])
def test_replayed_batches_give_the_same_parts(collision):
    """The layout cached from one batch to the next (BlockQP.set_blocks) and the reused
    buffers do not leak between solves: solving the recorded batches again, in another order,
    gives bit for bit the same parts, each passing its robot's KKT test."""
    cfg, bs, seen = _one_batch(collision)
    first = [bs.solve(lps, prev)[0] for lps, prev in seen]
    again = [bs.solve(lps, prev)[0] for lps, prev in reversed(seen)][::-1]
    for a, b in zip(first, again):
        for pa, pb in zip(a, b):
            assert pa is not None and pb is not None and pa.success
            np.testing.assert_array_equal(pa.x, pb.x)
            np.testing.assert_array_equal(pa.state.B, pb.state.B)
    lps, _ = seen[-1]
    assert BatchProblem(lps).n == sum(lp.n for lp in lps)
    assert isinstance(bs, BatchSolver)


def test_a_layout_kept_between_batches_is_the_one_built_afresh():
    """BatchProblem(layouts=...): the second problem of the same sizes, rows and bounds takes
    the kept layout (read-only), and evaluates and tests its robots as one built afresh."""
    cfg, bs, seen = _one_batch("constraint")
    kept: dict = {}
    for lps, _prev in seen[-3:]:
        a = BatchProblem(lps, layouts=kept)
        b = BatchProblem(lps)
        assert a.slices == b.slices and a.row_slices == b.row_slices
        for name in ("lb", "ub", "_lb_scale", "_ub_scale", "_row_owner", "_starts"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
            assert not getattr(a, name).flags.writeable
        x = a.x0 + 0.01
        lam = np.linspace(0.0, 1.0, a.m)
        z = np.zeros(a.n)
        assert a.robot_kkts(x, lam, z) == b.robot_kkts(x, lam, z)
    again = BatchProblem(seen[-1][0], layouts=kept)
    assert again.slices is a.slices

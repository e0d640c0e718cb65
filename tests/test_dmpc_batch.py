"""solver.batch: the robots' local problems of one step solved as one batched sqpkit problem."""

from __future__ import annotations

import numpy as np
import pytest

import dmpc
import sqpkit
from dmpc.batch import BatchProblem, BatchSolver, BlockQP, BlockQuasiNewton
from dmpc.errors import ConfigError


def _rms(res) -> float:
    return float(np.mean(list(res.metrics["formation_rms"].values())))


def _step0_problems(cfg):
    """Every robot's local problem of step 0 (as the simulation builds them)."""
    sim = dmpc.Simulation(cfg)
    x = sim.initial_states
    L, refs = sim.references_at(0.0)
    preds = [c.predict(x[i]) for i, c in enumerate(sim.controllers)]
    from dmpc.transport.base import exchange_data

    lps = []
    for i, c in enumerate(sim.controllers):
        views = [(preds[j], 0) if j != i else None for j in range(cfg.n_robots)]
        data, extra, _ = exchange_data(i, views, sim._pairs[i], c.avoid, sim.formation,
                                       L[:, 2], sim.comms)
        lps.append(c.build(x[i], refs[i], extra_margin=extra, **data))
    return sim, lps


@pytest.mark.parametrize("collision", ["constraint", "penalty"])
def test_batched_closed_loop_matches_per_robot(collision):
    cfg = dmpc.load_scenario("circle", duration=6.0, metrics_skip=1.0,
                             **{"controller.collision": collision})
    per_robot = dmpc.run(cfg.replace(**{"solver.batch": False}))
    batched = dmpc.run(cfg)  # (the default: batched)
    assert batched.metrics["failures"] == per_robot.metrics["failures"] == 0
    assert abs(_rms(batched) / _rms(per_robot) - 1.0) < 0.03
    assert batched.metrics["min_distance"] > cfg.d_safe
    b = batched.metrics["batch"]
    assert b["robot_steps"] == batched.fallback.size
    assert batched.batch_fallback is not None and batched.batch_fallback.shape == (
        batched.steps, cfg.n_robots)
    assert b["solved_again"] == int(batched.batch_fallback.sum())
    assert "batch" not in per_robot.metrics and per_robot.batch_fallback is None


def test_every_robot_part_passes_its_own_kkt_test():
    cfg = dmpc.load_scenario("circle", **{"solver.batch": True})
    sim, lps = _step0_problems(cfg)
    solver = BatchSolver(cfg, [lp.n for lp in lps])
    parts, error, seconds = solver.solve(lps, [None] * len(lps))
    assert error is None and seconds > 0.0
    bp = BatchProblem(lps)
    for i, (lp, part) in enumerate(zip(lps, parts)):
        assert part is not None and part.success
        lam = part.state.lam
        kkt = bp.robot_kkt(i, part.x, lam, part.state.z)
        assert kkt.scaled_stationarity <= cfg.solver.tol
        assert kkt.scaled_complementarity <= cfg.solver.tol
        assert kkt.feasibility_scaled <= 1e-8
        # the same minimiser as the robot's own solve (to the KKT tolerance)
        own = dmpc.make_local_solver(cfg).solve(lp)
        assert own.success
        assert np.max(np.abs(own.x - part.x)) < 1e-3
        assert abs(lp.cost.fun(own.x) - lp.cost.fun(part.x)) <= 1e-6 * max(
            1.0, abs(lp.cost.fun(own.x)))


def test_a_part_failing_its_kkt_test_is_solved_again_and_counted(monkeypatch):
    cfg = dmpc.load_scenario("circle", duration=1.0, **{"solver.batch": True})
    real = BatchProblem.robot_kkts

    def strict(self, x, lam, z):
        k = real(self, x, lam, z)
        k[2] = k[2]._replace(scaled_stationarity=1.0)  # robot 3 "fails" its own test
        return k

    monkeypatch.setattr(BatchProblem, "robot_kkts", strict)
    res = dmpc.run(cfg)
    assert res.batch_fallback[:, 2].all() and not res.batch_fallback[:, [0, 1, 3, 4]].any()
    assert res.metrics["batch"]["solved_again_by_robot"]["3"] == res.steps
    assert res.metrics["failures"] == 0  # its own solve converged
    assert any("BATCH FALLBACK" in line for line in dmpc.metrics.run_health(res.metrics))


def test_a_batch_that_raises_falls_back_per_robot(monkeypatch):
    cfg = dmpc.load_scenario("circle", duration=0.5, **{"solver.batch": True})
    sim = dmpc.Simulation(cfg)
    assert sim.batch is not None

    def broken(*a, **k):
        raise RuntimeError("batch broke")

    monkeypatch.setattr(sim.batch.sqp, "solve", broken)
    res = sim.run()
    assert res.batch_fallback.all()
    assert res.metrics["failures"] == 0
    assert sim.batch.batch_failures == sim.batch.batches == res.steps


def test_block_quasi_newton_updates_each_block_as_its_own_bfgs():
    rng = np.random.default_rng(np.random.SeedSequence(15))
    sizes = (4, 3, 5)
    hq = BlockQuasiNewton(sizes)
    n = sum(sizes)
    A = rng.standard_normal((n, n))
    B0 = np.zeros((n, n))
    own = []
    for sl in hq.slices:
        b = sl.stop - sl.start
        M = A[sl, sl] @ A[sl, sl].T + b * np.eye(b)
        B0[sl, sl] = M
        q = sqpkit.BFGS()
        q.initialize(b, M)
        own.append(q)
    B0[hq.slices[1], hq.slices[1]] = 0.0  # a zero block: the scaled identity start
    own[1].initialize(3)
    hq.initialize(n, B0)

    class It:
        def __init__(self, x, g):
            self.x, self.g, self.J = x, g, np.zeros((0, n))

    old = It(rng.standard_normal(n), rng.standard_normal(n))
    new = It(rng.standard_normal(n), rng.standard_normal(n))
    hq.update_from(old, new, np.zeros(0))
    B = hq.matrix(None, None, np.zeros(0))
    for sl, q in zip(hq.slices, own):
        q.update((new.x - old.x)[sl], (new.g - old.g)[sl])
        np.testing.assert_allclose(B[sl, sl], q.B, rtol=1e-12, atol=1e-12)
    assert not B[hq.slices[0], hq.slices[1]].any()
    np.testing.assert_array_equal(hq.warm_matrix(), B)


def test_block_qp_solves_a_separable_qp_like_the_whole_qp():
    from sqpkit.qp import QPData, make_backend

    rng = np.random.default_rng(np.random.SeedSequence(150))
    sizes, rows = (3, 4), (2, 0)
    n, m = sum(sizes), sum(rows)
    P = np.zeros((n, n))
    C = np.zeros((m, n))
    sl = [slice(0, 3), slice(3, 7)]
    rs = [slice(0, 2), slice(2, 2)]
    for s in sl:
        b = s.stop - s.start
        A = rng.standard_normal((b, b))
        P[s, s] = A @ A.T + np.eye(b)
    C[rs[0], sl[0]] = rng.standard_normal((2, 3))
    qp = QPData(P, rng.standard_normal(n), C, np.full(m, -0.1), np.full(m, 0.1),
                np.full(n, -1.0), np.full(n, 1.0))
    blocks = BlockQP("daqp")
    blocks.set_blocks(sl, rs)
    a = blocks.solve(qp)
    b = make_backend("daqp").solve(qp)
    assert a.found and b.found
    np.testing.assert_allclose(a.x, b.x, atol=1e-9)
    np.testing.assert_allclose(a.lam, b.lam, atol=1e-8)
    np.testing.assert_allclose(a.z, b.z, atol=1e-8)
    elastic = QPData(np.eye(n + 1), np.zeros(n + 1), np.zeros((0, n + 1)), np.zeros(0),
                     np.zeros(0), np.full(n + 1, -1.0), np.full(n + 1, 1.0))
    assert blocks.solve(elastic).found and blocks.whole == 1  # another shape: solved whole


def test_batch_default_auto_and_options_checked():
    cfg = dmpc.load_scenario("circle")
    # the default: the simulation batches where it can, a robot solves alone where it cannot
    assert cfg.solver.batch is None and dmpc.Simulation(cfg).batch is not None
    assert cfg.replace(**{"solver.batch": "auto"}).solver.batch is None
    assert dmpc.Simulation(cfg.replace(**{"solver.batch": False})).batch is None
    for change in ({"controller.exchange": "gauss-seidel"}, {"solver.gradient": "fd"},
                   {"solver.max_time": 0.01}):
        assert dmpc.Simulation(cfg.replace(**change)).batch is None, change
    # (the user's own local solvers are what they asked for: solved per robot)
    sim = dmpc.Simulation(cfg, solver_factory=lambda i, c: dmpc.make_local_solver(c))
    assert sim.batch is None
    with pytest.raises(ConfigError, match=r"solver\.batch = true needs controller\.exchange = "
                       r"'synchronous'.*Set solver\.batch = false, or controller\.exchange"):
        cfg.replace(**{"solver.batch": True, "controller.exchange": "gauss-seidel"})
    with pytest.raises(ConfigError, match=r"solver\.batch must be true, false or 'auto'"):
        cfg.replace(**{"solver.batch": "yes"})
    with pytest.raises(ConfigError, match=r"solver\.formulation = 'condensed'"):
        cfg.replace(**{"solver.batch": True, "solver.formulation": "shooting",
                       "solver.hessian": "exact"})
    with pytest.raises(ConfigError, match=r"solver\.gradient = 'analytic'"):
        cfg.replace(**{"solver.batch": True, "solver.gradient": "fd"})
    with pytest.raises(ConfigError, match=r"solver\.max_time"):
        cfg.replace(**{"solver.batch": True, "solver.max_time": 0.01})
    for hess in ("sr1", "gauss-newton", "exact"):
        ok = cfg.replace(**{"solver.batch": True, "solver.hessian": hess})
        assert ok.solver.batch and dmpc.Simulation(ok).batch is not None


def _crowded_problems(collision):
    """Three robots' problems with other robots' predictions close to their paths (rows and
    penalty terms active), different numbers of consensus terms."""
    cfg = dmpc.load_scenario("circle")
    rng = np.random.default_rng(np.random.SeedSequence(7))
    Np, Ts = cfg.horizon, cfg.Ts
    w = cfg.weights.matrices()
    lps = []
    for r in range(3):
        x_init = np.array([r * 0.2, -r * 0.1, 0.3 * r])
        U0 = np.tile([0.5, 0.1, 0.05], (Np, 1)) + 0.05 * rng.standard_normal((Np, 3))
        X = dmpc.model.rollout(x_init, U0, Ts)
        ref = X + 0.1
        others = X[None] + np.array([0.25, -0.2, 0.0]) + 0.05 * rng.standard_normal((2, Np + 1, 3))
        nb = tuple(range(r))
        lps.append(dmpc.build_local_problem(
            r, x_init, U0, ref, Ts=Ts, weights=w, lower=cfg.bounds.lower,
            upper=cfg.bounds.upper, neighbours=nb,
            neighbour_predictions=np.stack([X + 0.2] * len(nb)) if nb else None,
            consensus_offsets=np.zeros((len(nb), Np + 1, 3)) if nb else None,
            others=others, d_safe=0.55, collision=collision))
    return lps


@pytest.mark.parametrize("collision", ["constraint", "penalty"])
def test_stacked_evaluation_equals_the_robots_own_functions(collision):
    lps = _crowded_problems(collision)
    fast, slow = BatchProblem(lps), BatchProblem(lps, stacked=False)
    assert fast.stacked is not None and slow.stacked is None
    rng = np.random.default_rng(np.random.SeedSequence(8))
    for _ in range(3):
        x = np.clip(fast.x0 + 0.1 * rng.standard_normal(fast.n), fast.lb, fast.ub)
        assert fast.fun(x) == pytest.approx(slow.fun(x), rel=1e-12)
        np.testing.assert_allclose(fast.jac(x), slow.jac(x), rtol=1e-10, atol=1e-10)
        if collision == "constraint":
            assert fast.m > 0 and np.any(fast.cons(x) < 0)  # active rows
            np.testing.assert_allclose(fast.cons(x), slow.cons(x), rtol=1e-12, atol=1e-12)
            np.testing.assert_allclose(fast.cons_jac(x), slow.cons_jac(x), rtol=1e-10,
                                       atol=1e-10)
        else:
            assert fast.stacked.pr.size > 0


def test_cli_batch_flag_and_its_errors(capsys):
    from dmpc import cli

    args = cli.build_parser().parse_args(["run", "--scenario", "circle", "--batch"])
    (cfg,) = cli.configs_from_args(args)
    assert cfg.solver.batch is True
    args = cli.build_parser().parse_args(["run", "--scenario", "circle", "--no-batch"])
    assert cli.configs_from_args(args)[0].solver.batch is False
    args = cli.build_parser().parse_args(["run", "--scenario", "circle"])
    assert cli.configs_from_args(args)[0].solver.batch in (None, "auto")
    code = cli.main(["run", "--scenario", "circle", "--batch", "--exchange", "gauss-seidel",
                     "--no-plots", "--no-progress", "--duration", "0.2"])
    assert code == 2
    err = capsys.readouterr().err
    assert "solver.batch = true needs controller.exchange = 'synchronous'" in err


def test_zenoh_transport_refuses_batch():
    from dmpc.fleet import run_fleet
    from dmpc.impairments import Impairments
    from dmpc.transport.base import CommsOptions
    from dmpc.transport.zenoh_transport import zenoh_available

    if not zenoh_available():
        pytest.skip("eclipse-zenoh not installed")
    cfg = dmpc.load_scenario("circle", duration=0.2, **{"solver.batch": True})
    with pytest.raises(ConfigError, match=r"--transport zenoh .*solver\.batch"):
        run_fleet(cfg, None, CommsOptions(), Impairments())


@pytest.mark.parametrize("noise", [False, True])
def test_batched_crossing_keeps_d_safe_and_converges(noise):
    """Robots 2 and 3 start on each other's slot (active collision rows in the batch)."""
    cfg = dmpc.load_scenario("circle", duration=6.0, **{"noise.enabled": noise})
    cfg = cfg.replace(**{"formation.offsets": [[0, 0], [-1, 1], [-1, -1]],
                         "formation.initial_offsets": [[0, 0, 0], [0.1, -2, 0], [-0.1, 2, 0]],
                         "graph.edges": [[2, 1], [3, 1]], "solver.batch": True})
    r = dmpc.run(cfg)
    assert r.collision_rows.max() > 0
    assert r.metrics["min_distance"] >= cfg.d_safe
    assert r.metrics["failures"] == 0
    assert r.formation_error[-1].max() < (0.1 if noise else 1e-3)


class _It:
    def __init__(self, x, g, m=0):
        self.x, self.g, self.J = x, g, np.zeros((m, x.size))


def test_stacked_block_bfgs_is_each_robots_own_bfgs():
    """Blocks of one size (the robots'): one (R, b, b) array updated together, with every rule
    of sqpkit.BFGS per block (warm start, identity start and its first-step scaling, Powell
    damping, skipping), over several updates."""
    rng = np.random.default_rng(np.random.SeedSequence(151))
    R, b = 4, 6
    n = R * b
    hq = BlockQuasiNewton([b] * R)
    assert hq.stacked
    B0 = np.zeros((n, n))
    own = []
    for r, sl in enumerate(hq.slices):
        q = sqpkit.BFGS()
        if r != 1:  # robot 2: no warm matrix (the scaled identity start)
            A = rng.standard_normal((b, b))
            B0[sl, sl] = A @ A.T + b * np.eye(b)
            q.initialize(b, B0[sl, sl])
        else:
            q.initialize(b)
        own.append(q)
    hq.initialize(n, B0)
    what = set()
    x, g = rng.standard_normal(n), rng.standard_normal(n)
    for k in range(6):
        s = 0.3 * rng.standard_normal(n)
        y = rng.standard_normal(n)
        y[hq.slices[2]] *= -1.0 if k % 2 else 1.0  # negative curvature now and then: damped
        y[hq.slices[3]] = 0.0 if k == 3 else y[hq.slices[3]]
        s[hq.slices[3]] = 0.0 if k == 3 else s[hq.slices[3]]  # a zero step: skipped
        hq.update_from(_It(x, g), _It(x + s, g + y), np.zeros(0))
        x, g = x + s, g + y
        for sl, q in zip(hq.slices, own):
            what.add(q.update(s[sl], y[sl]))
    assert {"updated", "damped", "skipped"} <= what
    B = hq.matrix(None, None, np.zeros(0))
    for sl, q in zip(hq.slices, own):
        np.testing.assert_allclose(B[sl, sl], q.B, rtol=1e-10, atol=1e-10)
    assert not B[hq.slices[0], hq.slices[1]].any()
    np.testing.assert_array_equal(hq.warm_matrix(), B)
    # the restarts of the line search reset every block to its floored diagonal
    assert hq.restart_after_failed_search(False)
    B = hq.matrix(None, None, np.zeros(0))
    for sl, q in zip(hq.slices, own):
        q.reset()
        np.testing.assert_allclose(B[sl, sl], q.B, rtol=1e-12)
    # a diverged block starts again from the identity, the others are kept
    hq.blocks[0].B[2] *= 1e30
    B2 = hq.matrix(None, None, np.zeros(0))
    np.testing.assert_array_equal(B2[hq.slices[2], hq.slices[2]], np.eye(b))
    np.testing.assert_array_equal(B2[hq.slices[0], hq.slices[0]], B[hq.slices[0], hq.slices[0]])
    # sqpkit copies the strategy per solve: a fresh one, the previous blocks not copied
    import copy

    fresh = copy.deepcopy(hq)
    assert fresh.blocks == [] and fresh.sizes == hq.sizes


@pytest.mark.parametrize("collision", ["constraint", "penalty"])
def test_robot_kkts_are_sqpkits_test_of_each_robot(collision):
    """The per-robot KKT test vectorised over the robots equals sqpkit.kkt_residuals of each
    robot's own part, infeasible points, rows and multipliers of both signs included."""
    bp = BatchProblem(_crowded_problems(collision))
    rng = np.random.default_rng(np.random.SeedSequence(152))
    holds = set()
    for trial in range(6):
        x = np.clip(bp.x0 + 0.2 * rng.standard_normal(bp.n), bp.lb, bp.ub)
        if trial % 2:  # bounds violated, by every robot but the first
            x[bp.slices[1].start:] = bp.lb[bp.slices[1].start:] - 0.3
        lam = rng.standard_normal(bp.m) * (rng.random(bp.m) < 0.5) * 10.0 ** -trial
        z = rng.standard_normal(bp.n) * (rng.random(bp.n) < 0.3) * 10.0 ** -trial
        if trial == 5:
            x, lam, z = np.clip(bp.x0, bp.lb, bp.ub), np.zeros(bp.m), np.zeros(bp.n)
        fast, each = bp.robot_kkts(x, lam, z), bp.robot_kkts_each(x, lam, z)
        for a, b in zip(fast, each):
            np.testing.assert_allclose(np.array(a), np.array(b), rtol=1e-12, atol=1e-15)
            assert a.holds(1e-6, 1e-8) == b.holds(1e-6, 1e-8)
            holds.add(a.feasibility > 0)
    assert True in holds  # (infeasible points tested)


@pytest.mark.parametrize("collision", ["constraint", "penalty"])
def test_stacked_hessians_are_the_robots_own(collision):
    """hess_blocks: each robot's exact Hessian of its Lagrangian (LocalCost.hess minus the
    rows' curvature weighted by its multipliers) and its Gauss-Newton matrix."""
    lps = _crowded_problems(collision)
    bp = BatchProblem(lps)
    rng = np.random.default_rng(np.random.SeedSequence(153))
    for _ in range(3):
        x = np.clip(bp.x0 + 0.1 * rng.standard_normal(bp.n), bp.lb, bp.ub)
        lam = np.abs(rng.standard_normal(bp.m))
        exact, gn = bp.stacked.hess_blocks(x, lam), bp.stacked.hess_blocks(x, lam, exact=False)
        for i, (lp, sl, rs) in enumerate(zip(lps, bp.slices, bp.row_slices)):
            H = lp.cost.hess(x[sl])
            if lp.collision is not None:
                H = H - lp.collision.hess(x[sl], lam[rs])
            np.testing.assert_allclose(exact[i], H, rtol=1e-10, atol=1e-10)
            np.testing.assert_allclose(gn[i], lp.cost.hess_gn(x[sl]), rtol=1e-10, atol=1e-10)
        if collision == "penalty":
            assert bp.stacked._pen is not None  # active penalty terms (their curvature)


def test_block_hessian_convexifies_each_block_as_sqpkit_does():
    from dmpc.batch import BlockHessian
    from sqpkit.hessian import convexify

    lps = _crowded_problems("constraint")
    bp = BatchProblem(lps)

    class Holder:
        problem = bp

    h = BlockHessian(Holder())
    x = bp.x0.copy()
    lam = np.zeros(bp.m)
    raw = h.blocks(x, lam)
    raw[1] -= 2.0 * np.abs(np.linalg.eigvalsh(raw[1])).max() * np.eye(raw.shape[1])  # indefinite
    h.blocks = lambda x, lam: raw  # type: ignore[method-assign]
    B = h.matrix(None, _It(x, np.zeros(bp.n)), lam)
    for i, sl in enumerate(bp.slices):
        np.testing.assert_allclose(B[sl, sl], convexify(raw[i]), rtol=1e-12, atol=1e-12)
        assert np.linalg.eigvalsh(B[sl, sl]).min() > 0
    assert not B[bp.slices[0], bp.slices[1]].any()


@pytest.mark.parametrize("hessian", ["exact", "gauss-newton"])
def test_batched_newton_and_gauss_newton_match_per_robot(hessian):
    cfg = dmpc.load_scenario("circle", duration=6.0, metrics_skip=1.0,
                             **{"solver.hessian": hessian})
    per_robot = dmpc.run(cfg.replace(**{"solver.batch": False}))
    batched = dmpc.run(cfg)
    assert batched.batch_fallback is not None and not batched.batch_fallback.any()
    assert batched.metrics["failures"] == per_robot.metrics["failures"] == 0
    assert abs(_rms(batched) / _rms(per_robot) - 1.0) < 0.03


def test_solver_figure_draws_a_batched_run_once():
    import matplotlib

    matplotlib.use("Agg")
    from dmpc import plots

    for batch, lines in ((None, 1), (False, 5)):
        cfg = dmpc.load_scenario("circle", duration=0.5, **{"solver.batch": batch})
        fig = plots.plot_solver(dmpc.run(cfg))
        ax1, ax2 = fig.axes[:2]
        assert len(ax1.get_lines()) == lines + 1  # (+ the median's dashed line)
        assert len(ax2.get_lines()) == lines
        assert ("batched" in ax1.get_title()) is (batch is None)

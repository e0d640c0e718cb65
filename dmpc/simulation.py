"""The closed-loop DMPC simulation: the paper's algorithm, steps 1-12, for all robots.

Per control step k (time ``t = k Ts``):

5. every robot reads its current state ``x_i(k)``;
6. predicts its states with its current (shifted) input sequence;
7. sends the prediction to the robots that listen to it along the graph (and broadcasts it for
   collision avoidance: every robot keeps away from the predictions of *all* other robots sent at
   this step, not only its graph neighbours, for safety);
8. receives its neighbours' predictions;
9. solves its local SQP (:class:`~dmpc.controller.RobotController`);
10. applies the first input (plus actuator noise);
11. its state is updated by the discrete model eq. (14) (plus a state disturbance);
and the plan is shifted as the next warm start.

Exchange order: ``'synchronous'`` (default) - all robots use what their neighbours sent at this
step; ``'gauss-seidel'`` - robots solve one after the other in graph order (leader first) and a
robot's fresh optimised prediction replaces what it sent, for the robots solving after it.

Noise: the applied input is ``u + w_u`` and the state update is ``f(x, u + w_u) + w_x`` with
Gaussian ``w_u``, ``w_x`` of the configured standard deviations per component. All randomness
comes from one ``numpy.random.SeedSequence(seed)`` spawned per robot and per source (state,
input), so the same seed gives an identical run.

Exchange goes through a transport (:mod:`dmpc.transport`): every robot publishes its prediction
and reads the newest one of every other robot from its mailbox, with its age. The in-process
transport delivers at once, so without impairments every prediction is of the current step and
the run is the synchronous algorithm above; with ``impairments=`` (:mod:`dmpc.impairments`,
seeded, separate from the noise streams) predictions arrive late or not at all and are
age-shifted or treated as stale by the rule of :func:`dmpc.transport.base.exchange_data`.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from .config import ScenarioConfig
from .batch import BatchSolver, batch_obstacle
from .controller import LocalSolver, RobotController, make_local_solver
from .formation import Formation
from .impairments import ImpairmentModel, Impairments
from .model import discrete_step
from .reference import body_velocity
from .transport.base import CommsOptions, InProcessTransport, exchange_data
from .transport.messages import PREDICTION, Message

__all__ = ["Simulation", "SimulationResult", "run", "make_rngs"]


def make_rngs(seed: Optional[int], n_robots: int) -> tuple[list, list, int]:
    """Per-robot generators for the state and input noise from one SeedSequence.

    Returns
    -------
    state_rngs, input_rngs : list of numpy.random.Generator
        One per robot.
    entropy : int
        The SeedSequence's entropy (equals ``seed`` when given), to reproduce the run.
    """
    ss = np.random.SeedSequence(seed)
    per_robot = ss.spawn(n_robots)
    state, inp = [], []
    for child in per_robot:
        s_state, s_input = child.spawn(2)
        state.append(np.random.default_rng(s_state))
        inp.append(np.random.default_rng(s_input))
    return state, inp, int(ss.entropy)  # type: ignore[arg-type]


@dataclass
class SimulationResult:
    """Arrays of a run (robots 0-based along axis 1), its configuration and metrics.

    Attributes
    ----------
    config : ScenarioConfig
    time : ndarray, shape (T + 1,)
        Sample times in [s].
    states : ndarray, shape (T + 1, M, 3)
        True states ``[m, m, rad]`` (heading continuous).
    inputs : ndarray, shape (T, M, 3)
        Commanded inputs (first element of each plan) ``[m/s, m/s, rad/s]``.
    applied_inputs : ndarray, shape (T, M, 3)
        Inputs including actuator noise.
    references : ndarray, shape (T + 1, M, 3)
        Each robot's reference pose (the formation slot of the leader's reference).
    formation_error : ndarray, shape (T + 1, M)
        ``||p_i - (p_L + R2(theta_L,ref)(d_i - d_L))||`` in [m]: the distance of robot i from
        its slot in the V placed at the *actual* leader position and oriented by the leader's
        *reference* heading (the frame the controller builds the V in, see
        :mod:`dmpc.formation`).
    formation_error_actual_heading : ndarray, shape (T + 1, M)
        The same with the V oriented by the leader's *actual* heading (it also contains the
        leader's heading error times the offset length).
    tracking_error : ndarray, shape (T + 1, M)
        Position error w.r.t. the robot's reference, in [m].
    min_distance : ndarray, shape (T + 1,)
        Smallest distance over all pairs at each sample, in [m].
    solve_time, build_time : ndarray, shape (T, M)
        Seconds in the local SQP solve and in building the local problem.
    sqp_iterations, nfev, collision_rows : ndarray of int, shape (T, M)
    status : ndarray of str, shape (T, M)
        Solver status per robot-step.
    fallback : ndarray of bool, shape (T, M)
        True where the shifted previous plan was used (failure policy).
    predictions : ndarray, shape (T, M, Np + 1, 3), optional
        Predicted states of each plan (kept when ``keep_predictions``).
    plans : ndarray, shape (T, M, Np, 3), optional
        The input sequence each robot used at each step (kept when ``keep_predictions``).
    qp_solvers : dict
        How many QP subproblems each sqpkit backend served over the run.
    message_age : ndarray, shape (T, M, M), optional
        Age [s] of the prediction robot i used from robot j at step k (NaN: none used); set
        when the exchange is impaired or runs over a real transport (then in ``log.npz`` too).
    comms : dict, optional
        Transport, impairments, ages, stale uses, dropped messages, lost robots, missed
        deadlines (then under ``"comms"`` in the metrics).
    batch_fallback : ndarray of bool, shape (T, M), optional
        With ``solver.batch``: True where robot i's part of the batched solve of step k failed
        its own KKT test (or the batch failed) and it was solved again on its own (then
        under ``"batch"`` in the metrics and in ``log.npz``).
    messages : list of dict
        Time, robot, status and message of the first 100 failed local solves.
    wall_time : float
        Seconds of the whole run.
    seed_entropy : int
        Entropy of the run's SeedSequence.
    """

    config: ScenarioConfig
    time: np.ndarray
    states: np.ndarray
    inputs: np.ndarray
    applied_inputs: np.ndarray
    references: np.ndarray
    formation_error: np.ndarray
    formation_error_actual_heading: np.ndarray
    tracking_error: np.ndarray
    min_distance: np.ndarray
    solve_time: np.ndarray
    build_time: np.ndarray
    sqp_iterations: np.ndarray
    nfev: np.ndarray
    collision_rows: np.ndarray
    status: np.ndarray
    fallback: np.ndarray
    wall_time: float
    seed_entropy: int
    leader: int = 0
    messages: list = field(default_factory=list)
    predictions: Optional[np.ndarray] = None
    plans: Optional[np.ndarray] = None
    qp_solvers: dict = field(default_factory=dict)
    message_age: Optional[np.ndarray] = None
    comms: Optional[dict] = None
    batch_fallback: Optional[np.ndarray] = None
    _metrics: Optional[dict] = field(default=None, repr=False)

    @property
    def n_robots(self) -> int:
        return self.states.shape[1]

    @property
    def steps(self) -> int:
        return self.inputs.shape[0]

    @property
    def metrics(self) -> dict:
        """The metrics dict (see :func:`dmpc.metrics.compute_metrics`)."""
        if self._metrics is None:
            from .metrics import compute_metrics

            self._metrics = compute_metrics(self)
            if self.comms is not None:
                self._metrics["comms"] = self.comms
        return self._metrics

    # ------------------------------------------------------------------ output
    def log_arrays(self) -> dict[str, np.ndarray]:
        """The per-step log as named arrays (what ``log.npz`` holds)."""
        out = {
            "time": self.time,
            "states": self.states,
            "inputs": self.inputs,
            "applied_inputs": self.applied_inputs,
            "references": self.references,
            "formation_error": self.formation_error,
            "formation_error_actual_heading": self.formation_error_actual_heading,
            "tracking_error": self.tracking_error,
            "min_distance": self.min_distance,
            "solve_time": self.solve_time,
            "build_time": self.build_time,
            "sqp_iterations": self.sqp_iterations,
            "nfev": self.nfev,
            "collision_rows": self.collision_rows,
            "status": self.status.astype("U32"),
            "fallback": self.fallback,
        }
        if self.message_age is not None:
            out["message_age"] = self.message_age
        if self.batch_fallback is not None:
            out["batch_fallback"] = self.batch_fallback
        return out

    def write_csv(self, path) -> None:
        """Per robot-step log as CSV (one row per control step and robot, robots 1-based)."""
        T, M = self.steps, self.n_robots
        cols = ["time_s", "robot", "x_m", "y_m", "theta_rad", "vx_mps", "vy_mps", "omega_radps",
                "x_ref_m", "y_ref_m", "theta_ref_rad", "formation_error_m", "tracking_error_m",
                "solve_time_ms", "sqp_iterations", "status", "fallback"]
        lines = [",".join(cols)]
        for k in range(T):
            for i in range(M):
                s, u, r = self.states[k, i], self.inputs[k, i], self.references[k, i]
                lines.append(
                    f"{self.time[k]:.4f},{i + 1},{s[0]:.9g},{s[1]:.9g},{s[2]:.9g},"
                    f"{u[0]:.9g},{u[1]:.9g},{u[2]:.9g},{r[0]:.9g},{r[1]:.9g},{r[2]:.9g},"
                    f"{self.formation_error[k, i]:.9g},{self.tracking_error[k, i]:.9g},"
                    f"{1e3 * self.solve_time[k, i]:.4f},{self.sqp_iterations[k, i]},"
                    f"{self.status[k, i]},{int(self.fallback[k, i])}"
                )
        Path(path).write_text("\n".join(lines) + "\n")

    def plot(self, kind: str = "trajectories", **kwargs):
        """A figure of the run: ``kind`` one of :data:`dmpc.plots.FIGURES` (needs matplotlib)."""
        from . import plots as _plots

        if kind not in _plots.FIGURES:
            raise ValueError(f"kind={kind!r}; choose one of {list(_plots.FIGURES)}.")
        return getattr(_plots, f"plot_{kind}")(self, **kwargs)

    def save(self, out_dir, plots: bool = True, gif: bool = False) -> Path:
        """Write ``metrics.json``, ``config.json``, ``log.npz``, ``log.csv`` (and the figures).

        Parameters
        ----------
        out_dir : path
            Folder (created if needed).
        plots : bool
            Also write the PNG figures (needs matplotlib).
        gif : bool
            Also write ``animation.gif``.
        """
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        # strict JSON: compute_metrics writes non-finite values as null
        text = json.dumps(self.metrics, indent=2, allow_nan=False)
        (out / "metrics.json").write_text(text + "\n")
        (out / "config.json").write_text(json.dumps(self.config.to_dict(), indent=2) + "\n")
        arrays: dict[str, Any] = self.log_arrays()  # (numpy's stub types **kwds as bool)
        np.savez_compressed(out / "log.npz", **arrays)
        self.write_csv(out / "log.csv")
        if plots:
            from . import plots as _plots

            _plots.save_figures(self, out, gif=gif)
        return out


class Simulation:
    """A closed-loop run of the leader-follower DMPC.

    Parameters
    ----------
    cfg : ScenarioConfig
        The scenario.
    solver_factory : callable, optional
        ``solver_factory(robot, cfg) -> LocalSolver``, called once per robot (0-based) on every
        :meth:`reset`; the object's ``solve(local_problem, warm_start)`` must return a result
        with ``x, success, status, message, nit, nfev`` (see :mod:`dmpc.controller`). Default: a
        persistent ``sqpkit.SQP`` per robot (:class:`~dmpc.controller.SqpkitLocalSolver`). A
        solve that raises is a failed step (status ``EXCEPTION``, shifted plan applied),
        counted in ``metrics['health']['solver_exceptions']`` and reported by ``dmpc run``
        (exit status 4); a factory that raises, or returns an object without ``solve``, is an
        error at construction.
    keep_predictions : bool
        Store every robot's predicted states at every step in the result.
    impairments : Impairments, optional
        Seeded delays, losses and link-down intervals of the in-process exchange (default none:
        the synchronous algorithm, unchanged).
    comms : CommsOptions, optional
        ``max_age`` and ``stale_margin`` of the stale rule.
    """

    def __init__(self, cfg: ScenarioConfig,
                 solver_factory: Optional[Callable[[int, ScenarioConfig], LocalSolver]] = None,
                 keep_predictions: bool = False, impairments: Optional[Impairments] = None,
                 comms: Optional[CommsOptions] = None):
        self.cfg = cfg
        self.impairments = impairments if impairments is not None else Impairments()
        self.comms = comms if comms is not None else CommsOptions()
        self.graph = cfg.build_graph()
        self.formation: Formation = cfg.formation.build()
        self.reference = cfg.reference.build()
        self.keep_predictions = keep_predictions
        self._factory = solver_factory or (lambda i, c: make_local_solver(c))
        self._own_solvers = solver_factory is None
        self.leader = self.graph.leader
        M, Np, Ts = cfg.n_robots, cfg.horizon, cfg.Ts
        self.initial_states = self._initial_states()
        self.controllers: list[RobotController] = []
        self.reset()  # builds the controllers now, so a bad solver option raises here
        self._k = np.arange(Np + 1) * Ts
        # consensus offsets depend only on (i, j); the leader heading changes with time
        self._pairs = {i: self.graph.neighbours(i) for i in range(M)}

    # ------------------------------------------------------------------ set-up
    def reset(self) -> None:
        """Fresh controllers (initial guesses, new local solvers): algorithm steps 1-3."""
        cfg = self.cfg
        self.controllers = []
        for i in range(cfg.n_robots):
            U0 = self._initial_guess(i)
            avoid = i != self.leader or cfg.controller.leader_avoids
            solver = self._factory(i, cfg)
            if not callable(getattr(solver, "solve", None)):
                raise TypeError(
                    f"solver_factory({i}, cfg) returned {type(solver).__name__}, which has no "
                    "solve(local_problem, warm_start) method (see dmpc.controller.LocalSolver).")
            self.controllers.append(RobotController(i, cfg, solver, U0, avoid=avoid))
        self.batch: Optional[BatchSolver] = None
        if self.batched:  # one batched solve per step (the robots' solvers: fallback)
            self.batch = BatchSolver(cfg, [3 * cfg.horizon] * cfg.n_robots)
        self._ran = False

    @property
    def batched(self) -> bool:
        """Whether the local problems of a step are solved as one batch (``solver.batch``:
        true; or None, the default, when the settings allow a batch
        (:func:`dmpc.batch.batch_obstacle`), there is more than one robot and the local
        solvers are dmpc's own)."""
        cfg = self.cfg
        if cfg.solver.batch is not None:
            return bool(cfg.solver.batch)
        return (self._own_solvers and cfg.n_robots > 1
                and batch_obstacle(cfg.solver, cfg.controller.exchange) is None)

    def _initial_states(self) -> np.ndarray:
        cfg = self.cfg
        lead_pose = self.reference.pose(0.0)
        des = self.formation.desired_poses(lead_pose, self.leader)
        return des + np.array(cfg.formation.initial_offsets)

    def _initial_guess(self, i: int) -> np.ndarray:
        """Algorithm step 3: the feed-forward of robot i's reference (or zeros)."""
        cfg = self.cfg
        if cfg.controller.initial_guess == "zeros":
            return np.zeros((cfg.horizon, 3))
        t = np.arange(cfg.horizon) * cfg.Ts
        L = self.reference.pose(t)
        Lv = self.reference.velocity(t)
        pose = self.formation.desired_poses(L, self.leader)[:, i]
        rate = self.formation.desired_rates(L, Lv, self.leader)[:, i]
        return body_velocity(pose, rate)

    def references_at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Leader reference (Np + 1, 3) over the horizon from time ``t`` [s], and every robot's
        reference (M, Np + 1, 3)."""
        L = self.reference.pose(t + self._k)
        refs = self.formation.desired_poses(L, self.leader).transpose(1, 0, 2)
        return L, refs

    # ------------------------------------------------------------------ the loop
    def run(self, progress: bool | Any = False) -> SimulationResult:
        """Run the closed loop for ``cfg.duration`` seconds.

        Parameters
        ----------
        progress : bool or str
            Show a tqdm progress bar (a string is used as its description).
        """
        cfg = self.cfg
        if self._ran:
            self.reset()
        self._ran = True
        M, Np, Ts, T = cfg.n_robots, cfg.horizon, cfg.Ts, cfg.steps
        noise = cfg.noise
        s_rng, u_rng, entropy = make_rngs(cfg.seed, M)
        s_std = np.array(noise.state_std) if noise.enabled else np.zeros(3)
        u_std = np.array(noise.input_std) if noise.enabled else np.zeros(3)
        gauss_seidel = cfg.controller.exchange == "gauss-seidel"
        order = self.graph.order() if gauss_seidel else tuple(range(M))

        times = np.arange(T + 1) * Ts
        X = np.empty((T + 1, M, 3))
        X[0] = self.initial_states
        log = _StepLog(T, M, Np, self.keep_predictions, self.batch is not None)
        impaired = self.impairments.active
        model = ImpairmentModel(self.impairments, M, Ts, cfg.seed, T + 1) if impaired else None
        transport = InProcessTransport(M, model)
        ages = np.full((T, M, M), np.nan) if impaired else None
        stale_uses = 0

        bar = _progress_bar(progress, T, cfg.name)
        wall0 = time.perf_counter()
        for k in range(T):
            t = times[k]
            x = X[k]
            L, refs = self.references_at(t)
            # steps 6-8: predict with the current plans and exchange (unimpaired, the exchange
            # delivers every prediction of this step at once: a plain array, no mailbox)
            preds: list = []
            if impaired:
                if k % 64 == 0:
                    for i in range(M):
                        transport.mailbox(i).discard_before(k)
                for i, c in enumerate(self.controllers):
                    transport.publish(_prediction_message(i, k, t, x[i], c.predict(x[i])))
            else:
                preds = [c.predict(x[i]) for i, c in enumerate(self.controllers)]
            batched: list = []
            for i in order:
                ctrl = self.controllers[i]
                views: list = [None] * M
                if impaired:
                    box = transport.mailbox(i)
                    for j in range(M):
                        got = box.view_step(j, k) if j != i else None
                        if got is not None:
                            views[j] = (got[0].trajectory, got[1])
                else:
                    views = [(preds[j], 0) if j != i else None for j in range(M)]
                data, extra, used = exchange_data(i, views, self._pairs[i], ctrl.avoid,
                                                  self.formation, L[:, 2], self.comms)
                if ages is not None:
                    ages[k, i] = used * Ts
                    stale_uses += int(np.sum(used > self.comms.max_age))
                if self.batch is not None:  # solved below, all together
                    batched.append((i, data, extra))
                    continue
                out = ctrl.step(x[i], refs[i], extra_margin=extra, **data)
                if gauss_seidel:
                    if impaired:
                        transport.publish(_prediction_message(i, k, t, x[i], out.prediction))
                    else:
                        preds[i] = out.prediction
                log.record(k, i, t, out)
            if self.batch is not None:
                for i, out, refit in self._batch_step(x, refs, batched):
                    log.record(k, i, t, out, refit)
            # steps 10-11: apply the first inputs with actuator noise, update the states
            for i in range(M):
                log.Uap[k, i] = log.U[k, i] + u_std * u_rng[i].standard_normal(3)
                X[k + 1, i] = discrete_step(x[i], log.Uap[k, i], Ts) \
                    + s_std * s_rng[i].standard_normal(3)
            if bar is not None:
                bar.update(1)
                if k % 20 == 0:
                    fe = self.formation.errors(X[k + 1], self.leader, heading=L[1, 2])
                    bar.set_postfix(form_err=f"{fe.max():.3f}m", fails=int(log.fallback.sum()))
        wall = time.perf_counter() - wall0
        if bar is not None:
            bar.close()
        comms = None
        if ages is not None:
            comms = {"transport": "in-process", "impairments": self.impairments.to_dict(),
                     "max_age_steps": self.comms.max_age, "stale_uses": stale_uses,
                     **age_stats(ages)}
        return self.result_from_arrays(
            X, log.U, log.Uap, log.solve_t, log.build_t, log.nit, log.nfev, log.nrows,
            log.status, log.fallback, wall, entropy, messages=log.messages,
            predictions=log.preds, plans=log.plans, qp_solvers=dict(log.qp_served),
            message_age=ages, comms=comms, batch_fallback=log.refit)

    def _batch_step(self, x: np.ndarray, refs: np.ndarray, batched: list) -> list:
        """Build every robot's problem, solve them as one batch (:mod:`dmpc.batch`), solve a
        robot again on its own where its part failed its own KKT test, and apply each answer
        (the controller's failure policy). Returns ``(robot, StepOutcome, solved again)``."""
        assert self.batch is not None
        lps, builds = [], []
        for i, data, extra in batched:
            t0 = time.perf_counter()
            lps.append(self.controllers[i].build(x[i], refs[i], extra_margin=extra, **data))
            builds.append(time.perf_counter() - t0)
        prev = [self.controllers[i].prev_result for i, _, _ in batched]
        parts, error, seconds = self.batch.solve(lps, prev)
        share = seconds / len(lps)
        outs = []
        for (i, _, _), lp, part, tb in zip(batched, lps, parts, builds):
            ctrl = self.controllers[i]
            res: Any = part
            err: Optional[BaseException] = None
            t_own = 0.0
            if part is None:  # honest fallback: the robot's own solve, counted
                t0 = time.perf_counter()
                warm = getattr(ctrl.prev_result, "state", None)
                try:
                    res = ctrl.solver.solve(lp, warm_start=warm)
                except Exception as exc:  # the run never crashes: count it, fall back
                    err = exc
                t_own = time.perf_counter() - t0
            outs.append((i, ctrl.finish(x[i], lp, res, err, tb, share + t_own), part is None))
        return outs

    def result_from_arrays(self, X, U, Uap, solve_t, build_t, nit, nfev, nrows, status,
                           fallback, wall, entropy, **extra: Any) -> SimulationResult:
        """A :class:`SimulationResult` from the per-step arrays of a run (the references and
        the error metrics are computed here); ``extra`` are further result fields."""
        cfg = self.cfg
        M, Ts = cfg.n_robots, cfg.Ts
        T = U.shape[0]
        times = np.arange(T + 1) * Ts
        REF = np.empty((T + 1, M, 3))
        for k in range(T + 1):
            REF[k] = self.references_at(times[k])[1][:, 0]
        form_err = self.formation.errors(X, self.leader, heading=REF[:, self.leader, 2])
        form_err_act = self.formation.errors(X, self.leader)
        track_err = np.linalg.norm(X[..., :2] - REF[..., :2], axis=-1)
        iu, ju = np.triu_indices(M, 1)
        dmin = np.linalg.norm(X[:, iu, :2] - X[:, ju, :2], axis=-1).min(axis=1) if M > 1 \
            else np.full(T + 1, np.inf)
        return SimulationResult(
            config=cfg, time=times, states=X, inputs=U, applied_inputs=Uap, references=REF,
            formation_error=form_err, formation_error_actual_heading=form_err_act,
            tracking_error=track_err, min_distance=dmin,
            solve_time=solve_t, build_time=build_t, sqp_iterations=nit, nfev=nfev,
            collision_rows=nrows, status=status.astype(str), fallback=fallback, wall_time=wall,
            seed_entropy=entropy, leader=self.leader, **extra,
        )


def _progress_bar(progress: Any, T: int, name: str) -> Any:
    """A tqdm bar of ``T`` steps when ``progress`` asks for one (a string: its description),
    else None (also without tqdm, a dmpc extra)."""
    if not progress:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dmpc extra
        return None
    return tqdm(total=T, desc=progress if isinstance(progress, str) else name, unit="step",
                leave=True)


class _StepLog:
    """The per-step arrays of a run, filled robot by robot (:meth:`record`)."""

    def __init__(self, T: int, M: int, Np: int, keep_predictions: bool, batch: bool):
        self.U = np.zeros((T, M, 3))
        self.Uap = np.zeros((T, M, 3))
        self.solve_t = np.zeros((T, M))
        self.build_t = np.zeros((T, M))
        self.nit = np.zeros((T, M), dtype=int)
        self.nfev = np.zeros((T, M), dtype=int)
        self.nrows = np.zeros((T, M), dtype=int)
        self.status = np.empty((T, M), dtype=object)
        self.fallback = np.zeros((T, M), dtype=bool)
        self.refit = np.zeros((T, M), dtype=bool) if batch else None
        self.preds = np.empty((T, M, Np + 1, 3)) if keep_predictions else None
        self.plans = np.empty((T, M, Np, 3)) if keep_predictions else None
        self.messages: list = []
        self.qp_served: Counter = Counter()

    def record(self, k: int, i: int, t: float, out: Any, refit: bool = False) -> None:
        """Robot ``i``'s outcome at step ``k`` (time ``t`` [s]); ``refit``: a batched run
        solved it again on its own."""
        self.U[k, i] = out.u
        self.solve_t[k, i] = out.solve_time
        self.build_t[k, i] = out.build_time
        self.nit[k, i] = out.nit
        self.nfev[k, i] = out.nfev
        self.nrows[k, i] = out.n_collision_rows
        self.status[k, i] = out.status
        self.fallback[k, i] = out.fallback
        if self.refit is not None:
            self.refit[k, i] = refit
        if out.qp_solvers:
            self.qp_served.update(out.qp_solvers)
        if out.fallback and len(self.messages) < 100:
            self.messages.append({"time": float(t), "robot": i + 1, "status": out.status,
                                  "message": out.message[:300]})
        if self.preds is not None:
            self.preds[k, i] = out.prediction
            self.plans[k, i] = out.plan  # type: ignore[index]  # (set with preds)


def _prediction_message(i: int, k: int, t: float, x: np.ndarray, traj: np.ndarray) -> Message:
    return Message(PREDICTION, i, k, float(t), np.concatenate([x, traj.ravel()]),
                   rows=traj.shape[0])


def age_stats(ages: np.ndarray) -> dict:
    """Summary of used-message ages [s] (NaN entries: not used)."""
    a = np.asarray(ages, dtype=float)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"message_age_s": {"median": None, "p95": None, "max": None}, "messages_used": 0}
    return {"message_age_s": {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
                              "max": float(a.max())}, "messages_used": int(a.size)}


def run(cfg: ScenarioConfig, progress: bool | Any = False,
        solver_factory: Optional[Callable[[int, ScenarioConfig], LocalSolver]] = None,
        keep_predictions: bool = False, impairments: Optional[Impairments] = None,
        comms: Optional[CommsOptions] = None) -> SimulationResult:
    """Build a :class:`Simulation` for ``cfg`` and run it (see :meth:`Simulation.run`)."""
    return Simulation(cfg, solver_factory=solver_factory, keep_predictions=keep_predictions,
                      impairments=impairments, comms=comms).run(progress=progress)


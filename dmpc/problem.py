"""Builder of the local optimisation problem of one robot (paper eqs. 13, 16, 22, 23).

:func:`build_local_problem` returns a :class:`LocalProblem`: the ``sqpkit.Problem`` (built on
first access of :attr:`LocalProblem.problem`) together with every piece of data it was built
from, so a test or a user can inspect, evaluate or re-solve it.

Decision variables: the ``Np`` inputs ``U = [u(0), ..., u(Np-1)]`` flattened row-major
(``x[3k:3k+3] = [vx [m/s], vy [m/s], omega [rad/s]]`` of step k).

Collision avoidance
-------------------
The paper names collision avoidance but its cost omits it. Here robot i keeps at least
``d_safe`` from the *predicted* positions ``p_hat_j(k)`` of the other robots over the horizon:
with ``collision='constraint'`` (default) as sqpkit inequality rows
``||p_i(k) - p_hat_j(k)||^2 - d_safe^2 >= 0``, one row per (other robot j, step k) with an
analytic Jacobian through the rollout; with ``collision='penalty'`` as the soft cost
``w * max(0, d_safe - ||p_i(k) - p_hat_j(k)||)^2``.

To keep the QP small only rows that could become active are included (the *activation
radius*): row (j, k) is kept when ``||p_i(0) - p_hat_j(k)|| < d_safe + k Ts v_reach + margin``,
where ``v_reach`` is the largest planar speed the input bounds allow. In k steps robot i cannot
move farther than ``k Ts v_reach``, so a row left out cannot be violated by any input sequence
inside the bounds: the selection is exact, not a heuristic, and ``margin`` (default 0.5 m) only
adds slack.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Optional, Sequence

import numpy as np
from numpy.typing import ArrayLike

from .config import _choice, _number
from .cost import CollisionConstraint, LocalCost, Rollout, WeightStructure
from .errors import ConfigError

__all__ = ["LocalProblem", "build_local_problem", "collision_rows"]


@dataclass
class LocalProblem:
    """One robot's local problem at one control step, and the data it was built from.

    Attributes
    ----------
    robot : int
        0-based robot index.
    x_init : ndarray, shape (3,)
        Current state ``[m, m, rad]`` (the rollout's initial condition).
    x0 : ndarray, shape (3 Np,)
        Initial guess of the SQP (the shifted previous plan), clipped to the bounds.
    Ts : float
        Sampling time in [s].
    horizon : int
        Np, in steps.
    reference : ndarray, shape (Np + 1, 3)
        The robot's own reference ``x_ref,i(k)``.
    neighbours : tuple of int
        0-based indices j of the robots whose predictions enter the consensus term.
    neighbour_predictions : ndarray, shape (len(neighbours), Np + 1, 3)
        Their predicted states ``x_hat_j(k)``.
    consensus_offsets : ndarray, shape (len(neighbours), Np + 1, 3)
        Desired ``x_i(k) - x_j(k)``: ``d_i - d_j`` rotated by the leader reference heading.
    weights : dict of ndarray (3, 3)
        ``Q``, ``Qc``, ``R``, ``Qf``.
    lb, ub : ndarray, shape (3 Np,)
        Input bounds (eq. 23) per decision variable.
    collision_mode : str
        ``'constraint'``, ``'penalty'`` or ``'off'``.
    collision_robots, collision_steps : ndarray of int, shape (m,)
        Other robot (0-based) and horizon step (1..Np) of each collision row kept.
    collision_positions : ndarray, shape (m, 2)
        The other robot's predicted position of each row, in [m].
    d_safe : float
        Safety distance in [m].
    gradient, hessian : str
        Derivative options (see :func:`build_local_problem`).
    rollout : Rollout
        The cached rollout shared by cost and constraints.
    cost : LocalCost
        Objective with ``fun``, ``jac`` (adjoint), ``hess_gn`` (Gauss-Newton) and ``hess``
        (exact).
    collision : CollisionConstraint or None
        The constraint block (``collision_mode == 'constraint'`` and at least one row).
    """

    robot: int
    x_init: np.ndarray
    x0: np.ndarray
    Ts: float
    horizon: int
    reference: np.ndarray
    neighbours: tuple
    neighbour_predictions: np.ndarray
    consensus_offsets: np.ndarray
    weights: dict
    lb: np.ndarray
    ub: np.ndarray
    collision_mode: str
    collision_robots: np.ndarray
    collision_steps: np.ndarray
    collision_positions: np.ndarray
    d_safe: float
    gradient: str
    hessian: str
    rollout: Rollout
    cost: LocalCost
    collision: Optional[CollisionConstraint]
    _problem: Any = field(default=None, repr=False)

    # ------------------------------------------------------------------ pieces
    @property
    def n(self) -> int:
        """Number of decision variables, ``3 Np``."""
        return 3 * self.horizon

    @property
    def jac(self):
        """Objective gradient spec: the adjoint callable or ``'2-point'``."""
        return self.cost.jac if self.gradient == "analytic" else "2-point"

    @property
    def hess(self):
        """Objective Hessian callable (exact or Gauss-Newton) or None (quasi-Newton in the SQP)."""
        if self.hessian == "exact":
            return self.cost.hess
        return self.cost.hess_gn if self.hessian == "gauss-newton" else None

    @property
    def bounds(self) -> list[tuple[float, float]]:
        """The input bounds as ``(lo, hi)`` pairs, one per variable."""
        return list(zip(self.lb.tolist(), self.ub.tolist()))

    @property
    def box(self):
        """The input bounds as ``scipy.optimize.Bounds``, shared by the local problems with the
        same bounds (what both sqpkit and SLSQP are given: neither then converts pairs)."""
        return _box(self.lb, self.ub)

    @property
    def constraints(self) -> list[dict]:
        """scipy-style constraint dicts (``'ineq'``: ``fun(x) >= 0``)."""
        if self.collision is None:
            return []
        con: dict[str, Any] = {
            "type": "ineq",
            "fun": self.collision.fun,
            "jac": self.collision.jac if self.gradient == "analytic" else "2-point",
        }
        if self.hessian == "gauss-newton":
            con["hess"] = self.collision.hess_zero  # Gauss-Newton ignores constraint curvature
        elif self.hessian == "exact":
            con["hess"] = self.collision.hess
        return [con]

    @property
    def problem(self):
        """The ``sqpkit.Problem`` (built on first access; needs sqpkit)."""
        if self._problem is None:
            import sqpkit

            self._problem = sqpkit.Problem(
                self.cost.fun,
                self.n,
                jac=self.jac,
                hess=self.hess,
                bounds=self.box,
                constraints=self.constraints,
            )
        return self._problem

    # ------------------------------------------------------------------ evaluation helpers
    def inputs(self, x) -> np.ndarray:
        """Input sequence of a decision vector, shape (Np, 3)."""
        return np.asarray(x, dtype=float).reshape(self.horizon, 3)

    def predict(self, x) -> np.ndarray:
        """Predicted states under the decision vector ``x``, shape (Np + 1, 3)."""
        return self.rollout.states(x).copy()

    def min_predicted_distance(self, x) -> float:
        """Smallest predicted distance in [m] over the collision rows kept (inf if none)."""
        if self.collision_steps.size == 0:
            return float("inf")
        X = self.rollout.states(x)
        d = X[self.collision_steps, :2] - self.collision_positions
        return float(np.sqrt(np.min(np.sum(d * d, axis=1))))

    def scipy_kwargs(self) -> dict:
        """Arguments for ``scipy.optimize.minimize(method='SLSQP', **kwargs)`` (same problem)."""
        cons = []
        for c in self.constraints:
            c = dict(c)
            c.pop("hess", None)
            if c["jac"] == "2-point":
                c.pop("jac")
            cons.append(c)
        return {
            "fun": self.cost.fun,
            "x0": self.x0.copy(),
            "jac": self.cost.jac if self.gradient == "analytic" else None,
            "bounds": self.box,
            "constraints": cons,
        }


_BOXES: dict = {}


def _box(lb: np.ndarray, ub: np.ndarray):
    """``Bounds(lb, ub)``, one object per distinct pair (the solvers copy what they keep)."""
    key = (lb.tobytes(), ub.tobytes())
    box = _BOXES.get(key)
    if box is None:
        from scipy.optimize import Bounds

        lo, hi = lb.copy(), ub.copy()
        lo.setflags(write=False)
        hi.setflags(write=False)
        box = Bounds(lo, hi)
        box.keep_feasible = np.zeros(lo.size, dtype=bool)  # (read-only too: it is shared)
        box.keep_feasible.setflags(write=False)
        if len(_BOXES) > 64:
            _BOXES.clear()
        _BOXES[key] = box
    return box


def collision_rows(
    p0: np.ndarray,
    others: np.ndarray,
    Ts: float,
    v_reach: float,
    d_safe: float,
    margin: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Select the (other robot, step) rows that can become active (the activation radius).

    Parameters
    ----------
    p0 : ndarray, shape (2,)
        Current position of the robot in [m].
    others : ndarray, shape (n_o, Np + 1, >= 2)
        Predicted states (or positions) of the other robots.
    Ts : float
        Sampling time in [s].
    v_reach : float
        Largest planar speed allowed by the input bounds in [m/s].
    d_safe, margin : float
        Safety distance and extra slack in [m].

    Returns
    -------
    idx : ndarray of int, shape (m,)
        Row index into ``others``.
    steps : ndarray of int, shape (m,)
        Horizon step 1..Np.
    """
    P = np.asarray(others, dtype=float)[:, 1:, :2]
    if P.size == 0:
        return np.zeros(0, dtype=int), np.zeros(0, dtype=int)
    Np = P.shape[1]
    k = np.arange(1, Np + 1)
    dist = np.sqrt(np.sum((P - p0) ** 2, axis=2))  # (n_o, Np)
    active = dist < d_safe + k * Ts * v_reach + margin
    idx, kk = np.nonzero(active)
    return idx, kk + 1


def _array(name: str, v: Any, shape: Optional[tuple]) -> np.ndarray:
    """``v`` as a finite float array (of ``shape`` if given), or a ConfigError naming it."""
    try:
        a = np.array(v, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be an array of numbers; got {type(v).__name__}.") from None
    if shape is not None and a.shape != shape:
        raise ConfigError(f"{name} must have shape {shape}; got {a.shape}.")
    if not np.all(np.isfinite(a)):
        raise ConfigError(f"{name} has non-finite entries.")
    return a


def _validate(robot, x_init, U0, reference, Ts, weights, lower, upper, neighbours,
              neighbour_predictions, consensus_offsets, others, other_robots, d_safe,
              collision, penalty_weight, activation_margin, gradient, hessian) -> None:
    """The input checks of :func:`build_local_problem` (ConfigError naming the argument)."""
    _array("x_init", x_init, (3,))
    reference = _array("reference", reference, None)
    if reference.ndim != 2 or reference.shape[1] != 3 or reference.shape[0] < 2:
        raise ConfigError(
            f"reference must have shape (Np + 1, 3) with Np >= 1; got {reference.shape}.")
    Np = reference.shape[0] - 1
    U0 = _array("U0", U0, None)
    if U0.size != 3 * Np:
        raise ConfigError(f"U0 must have shape ({Np}, 3) (Np from reference); got {U0.shape}.")
    lower = _array("lower", lower, (3,))
    upper = _array("upper", upper, (3,))
    if np.any(lower > upper):
        raise ConfigError(f"lower must be <= upper componentwise; got {lower} and {upper}.")
    _number("Ts", Ts, positive=True)
    for name, v in (("d_safe", d_safe), ("penalty_weight", penalty_weight),
                    ("activation_margin", activation_margin)):
        _number(name, v, nonneg=True)
    _choice("collision", collision, ("constraint", "penalty", "off"))
    _choice("gradient", gradient, ("analytic", "fd"))
    _choice("hessian", hessian, ("bfgs", "sr1", "gauss-newton", "exact"))
    if not isinstance(weights, dict) or any(k not in weights for k in ("Q", "Qc", "R", "Qf")):
        raise ConfigError("weights must be a dict with Q, Qc, R and Qf (3x3 arrays).")
    for k in ("Q", "Qc", "R", "Qf"):
        _array(f"weights[{k!r}]", weights[k], (3, 3))
    if isinstance(robot, bool) or not isinstance(robot, (int, np.integer)) or robot < 0:
        raise ConfigError(f"robot must be a 0-based index (int >= 0); got {robot!r}.")
    if not isinstance(neighbours, (list, tuple, np.ndarray)):
        raise ConfigError(f"neighbours must be a sequence of robot indices; got {neighbours!r}.")
    if len(neighbours):
        for name, v in (("neighbour_predictions", neighbour_predictions),
                        ("consensus_offsets", consensus_offsets)):
            if v is None:
                raise ConfigError(f"{name} is required with neighbours={list(neighbours)}.")
            _array(name, v, (len(neighbours), Np + 1, 3))
    if others is not None and len(others):
        o = _array("others", others, None)
        if o.ndim != 3 or o.shape[1] != Np + 1 or o.shape[2] < 2:
            raise ConfigError(
                f"others must have shape (n_o, {Np + 1}, >= 2) (Np from reference); got "
                f"{o.shape}.")
        if other_robots is not None and len(other_robots) != o.shape[0]:
            raise ConfigError(
                f"other_robots has {len(other_robots)} entries but others has {o.shape[0]} rows.")


def build_local_problem(
    robot: int,
    x_init: ArrayLike,
    U0: np.ndarray,
    reference: np.ndarray,
    *,
    Ts: float,
    weights: dict,
    lower: ArrayLike,
    upper: ArrayLike,
    neighbours: Sequence[int] = (),
    neighbour_predictions: Optional[np.ndarray] = None,
    consensus_offsets: Optional[np.ndarray] = None,
    others: Optional[np.ndarray] = None,
    other_robots: Optional[ArrayLike] = None,
    d_safe: float = 0.5,
    collision: str = "constraint",
    penalty_weight: float = 1000.0,
    activation_margin: float = 0.5,
    gradient: str = "analytic",
    hessian: str = "bfgs",
    validate: bool = True,
) -> LocalProblem:
    """Build robot ``robot``'s local problem (eq. 22 subject to eq. 23 and collision avoidance).

    Parameters
    ----------
    robot : int
        0-based index of the robot.
    x_init : array_like, shape (3,)
        Current state ``[x [m], y [m], theta [rad]]``.
    U0 : ndarray, shape (Np, 3)
        Initial guess (the shifted previous plan); clipped to the bounds.
    reference : ndarray, shape (Np + 1, 3)
        The robot's reference ``x_ref,i(k)`` at steps 0..Np.
    Ts : float
        Sampling time in [s].
    weights : dict
        ``Q``, ``Qc``, ``R``, ``Qf`` as (3, 3) arrays.
    lower, upper : array_like, shape (3,)
        Input bounds ``[vx [m/s], vy [m/s], omega [rad/s]]``.
    neighbours : sequence of int
        0-based indices of the robots robot i receives from (``a_ij = 1``).
    neighbour_predictions : ndarray, shape (len(neighbours), Np + 1, 3)
        Predicted states ``x_hat_j`` they sent.
    consensus_offsets : ndarray, shape (len(neighbours), Np + 1, 3)
        Desired ``x_i - x_j`` per step (``d_i - d_j`` rotated by the leader reference heading).
    others : ndarray, shape (n_o, Np + 1, >= 2), optional
        Predicted states of the robots to keep away from (collision avoidance).
    other_robots : sequence of int, optional
        0-based indices of the rows of ``others``.
    d_safe : float
        Safety distance in [m].
    collision : {'constraint', 'penalty', 'off'}
        How collision avoidance enters (see the module docstring).
    penalty_weight : float
        Weight of the collision penalty in [1/m^2].
    activation_margin : float
        Slack in [m] of the activation radius.
    gradient : {'analytic', 'fd'}
        Adjoint gradient (default) or sqpkit's forward differences (the paper's eq. 25).
    hessian : {'bfgs', 'sr1', 'gauss-newton', 'exact'}
        ``'gauss-newton'`` gives the objective Hessian ``2 J_r^T J_r`` and zero constraint
        curvature, ``'exact'`` the exact Hessians of the objective and of the collision rows;
        otherwise no Hessian is given and the SQP's quasi-Newton update is used.
    validate : bool
        Check every input (default). :class:`~dmpc.controller.RobotController` passes False:
        its inputs come from a validated configuration and its own predictions, and the
        checks would cost a few per cent of each step.

    Returns
    -------
    LocalProblem

    Raises
    ------
    ConfigError
        On any input of the wrong shape, a non-finite value, an unknown choice or inconsistent
        neighbour data (the message names the argument), as the CLI's configuration checks do.
    """
    if validate:
        _validate(robot, x_init, U0, reference, Ts, weights, lower, upper, neighbours,
                  neighbour_predictions, consensus_offsets, others, other_robots, d_safe,
                  collision, penalty_weight, activation_margin, gradient, hessian)
    x_init = np.array(x_init, dtype=float)
    reference = np.asarray(reference, dtype=float)
    Np = reference.shape[0] - 1
    U0 = np.asarray(U0, dtype=float).reshape(Np, 3)
    lower = np.asarray(lower, dtype=float)
    upper = np.asarray(upper, dtype=float)
    lb = np.tile(lower, Np)
    ub = np.tile(upper, Np)
    x0 = np.clip(U0.ravel(), lb, ub)

    neighbours = tuple(int(j) for j in neighbours)
    nj = len(neighbours)
    K = Np + 1
    if nj:
        preds = np.asarray(neighbour_predictions, dtype=float).reshape(nj, K, 3)
        offs = np.asarray(consensus_offsets, dtype=float).reshape(nj, K, 3)
    else:
        preds = np.zeros((0, K, 3))
        offs = np.zeros((0, K, 3))

    Q, Qc, R, Qf = (np.asarray(weights[k], dtype=float) for k in ("Q", "Qc", "R", "Qf"))
    targets = np.empty((1 + nj, K, 3))
    targets[0] = reference
    targets[1:] = preds + offs
    W = WeightStructure.tracking_consensus(Q, Qc, R, Qf, Np, nj)

    # collision rows inside the activation radius
    if others is not None and collision != "off" and len(others):
        others = np.asarray(others, dtype=float)
        other_robots = np.arange(len(others)) if other_robots is None else np.asarray(other_robots)
        v_reach = float(np.hypot(max(abs(lower[0]), abs(upper[0])),
                                 max(abs(lower[1]), abs(upper[1]))))
        idx, steps = collision_rows(x_init[:2], others, Ts, v_reach, d_safe, activation_margin)
        pos = others[idx, steps, :2]
        robots = np.asarray(other_robots, dtype=int)[idx]
    else:
        steps = np.zeros(0, dtype=int)
        pos = np.zeros((0, 2))
        robots = np.zeros(0, dtype=int)

    ro = Rollout(x_init, Ts, Np, sensitivity="analytic" if gradient == "analytic" else "fd")
    if collision == "penalty" and steps.size:
        cost = LocalCost(ro, targets, W, R, others=pos, other_steps=steps, d_safe=d_safe,
                         penalty_weight=penalty_weight)
    else:
        cost = LocalCost(ro, targets, W, R)
    con = None
    if collision == "constraint" and steps.size:
        con = CollisionConstraint(ro, pos, steps, d_safe, robots=robots)

    return LocalProblem(
        robot=int(robot),
        x_init=x_init,
        x0=x0,
        Ts=float(Ts),
        horizon=Np,
        reference=reference,
        neighbours=neighbours,
        neighbour_predictions=preds,
        consensus_offsets=offs,
        weights={"Q": Q, "Qc": Qc, "R": R, "Qf": Qf},
        lb=lb,
        ub=ub,
        collision_mode=collision,
        collision_robots=robots,
        collision_steps=steps,
        collision_positions=pos,
        d_safe=float(d_safe),
        gradient=gradient,
        hessian=hessian,
        rollout=ro,
        cost=cost,
        collision=con,
    )

"""Scenario configuration: frozen dataclasses validated on construction, loadable from TOML.

A scenario is a :class:`ScenarioConfig` with nested sections (``reference``, ``formation``,
``graph``, ``weights``, ``bounds``, ``noise``, ``controller``, ``solver``). The built-in
scenarios live in ``dmpc/scenarios/*.toml``; :func:`load_scenario` reads one, a user's TOML file
is merged on top of it with :func:`load_config`, and :meth:`ScenarioConfig.replace` changes fields
by dotted name (``cfg.replace(horizon=20, **{"solver.hessian": "gauss-newton"})``). Every
constructor validates its values and raises :class:`~dmpc.errors.ConfigError` with a message
naming the setting; unknown keys raise naming the key.

Units: times in [s], lengths in [m], angles in [rad], linear velocities in [m/s], angular rates in
[rad/s]. Weights are dimensionless multipliers of the squared errors in those units.
"""

from __future__ import annotations

import dataclasses
import math
import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Optional

import numpy as np

from .errors import ConfigError, GraphError
from .formation import V_OFFSETS, Formation
from .graph import PAPER_EDGES, Graph
from .reference import Reference, make_reference

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    try:
        import tomli as tomllib  # type: ignore[no-redef]
    except ModuleNotFoundError:
        tomllib = None  # type: ignore[assignment]

__all__ = [
    "ReferenceConfig",
    "FormationConfig",
    "GraphConfig",
    "WeightsConfig",
    "BoundsConfig",
    "NoiseConfig",
    "ControllerConfig",
    "SolverConfig",
    "ScenarioConfig",
    "SCENARIOS",
    "load_scenario",
    "load_config",
    "config_from_dict",
]

SCENARIO_DIR = Path(__file__).with_name("scenarios")
SCENARIOS: tuple[str, ...] = ("sine", "circle")
"""Names of the built-in scenarios (``dmpc/scenarios/<name>.toml``)."""

HESSIANS = ("bfgs", "gauss-newton", "exact", "sr1")
#: A scenario name is an output sub-folder name: no separators, no leading dot.
_SAFE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]*")
GRADIENTS = ("analytic", "fd")
COLLISION_MODES = ("constraint", "penalty", "off")
EXCHANGES = ("synchronous", "gauss-seidel")
INITIAL_GUESSES = ("feedforward", "zeros")


# ---------------------------------------------------------------------------- helpers
def _number(
    name: str, v: Any, *, positive=False, nonneg=False, allow_none=False
) -> Optional[float]:
    if v is None and allow_none:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise ConfigError(f"{name} must be a number; got {v!r}.")
    v = float(v)
    if not math.isfinite(v):
        raise ConfigError(f"{name} must be finite; got {v!r}.")
    if positive and not v > 0:
        raise ConfigError(f"{name} must be > 0; got {v!r}.")
    if nonneg and not v >= 0:
        raise ConfigError(f"{name} must be >= 0; got {v!r}.")
    return v


def _integer(name: str, v: Any, *, minimum: int = 1) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        if isinstance(v, float) and v.is_integer():
            v = int(v)
        else:
            raise ConfigError(f"{name} must be an integer; got {v!r}.")
    if v < minimum:
        raise ConfigError(f"{name} must be >= {minimum}; got {v!r}.")
    return int(v)


def _choice(name: str, v: Any, choices: tuple[str, ...]) -> str:
    if v not in choices:
        raise ConfigError(f"{name}={v!r} is not valid; choose one of {list(choices)}.")
    return v


def _vector(name: str, v: Any, size: int, *, nonneg=False) -> tuple[float, ...]:
    try:
        a = np.array(v, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a list of {size} numbers; got {v!r}.") from None
    if a.size == 1 and size > 1:
        a = np.full(size, a[0])
    if a.size != size or not np.all(np.isfinite(a)):
        raise ConfigError(f"{name} must be a list of {size} finite numbers; got {v!r}.")
    if nonneg and np.any(a < 0):
        raise ConfigError(f"{name} must be >= 0 componentwise; got {v!r}.")
    return tuple(float(x) for x in a)


def _weight(name: str, v: Any) -> tuple:
    """A 3x3 weight given as a diagonal (3 numbers) or a full symmetric PSD matrix."""
    try:
        a = np.array(v, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(
            f"{name} must be 3 diagonal entries or a 3x3 matrix; got {v!r}."
        ) from None
    if a.shape == (3,):
        a = np.diag(a)
    if a.shape != (3, 3) or not np.all(np.isfinite(a)):
        raise ConfigError(f"{name} must be 3 diagonal entries or a 3x3 matrix; got {v!r}.")
    if not np.allclose(a, a.T):
        raise ConfigError(f"{name} must be symmetric; got {a.tolist()}.")
    if np.linalg.eigvalsh(a).min() < -1e-12:
        raise ConfigError(f"{name} must be positive semi-definite; got {a.tolist()}.")
    return tuple(tuple(float(x) for x in row) for row in a)


def _matrix(rows: tuple) -> np.ndarray:
    return np.array(rows, dtype=float)


def _plain(v: Any) -> Any:
    """Convert tuples (and nested tuples) to lists for JSON/TOML-like dumps."""
    if isinstance(v, (tuple, list)):
        return [_plain(x) for x in v]
    if isinstance(v, Mapping):
        return {k: _plain(x) for k, x in v.items()}
    return v


class _Section:
    """Mixin: dotted-name errors and dict conversion for the config dataclasses."""

    _section = ""

    @classmethod
    def keys(cls) -> list[str]:
        return [f.name for f in dataclasses.fields(cls)]  # type: ignore[arg-type]

    def to_dict(self) -> dict:
        out = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            out[f.name] = v.to_dict() if isinstance(v, _Section) else _plain(v)
        return out


# ---------------------------------------------------------------------------- sections
@dataclass(frozen=True)
class ReferenceConfig(_Section):
    """Leader path (section 4).

    Attributes
    ----------
    kind : str
        ``'sine'`` or ``'circle'``.
    params : dict
        Parameters of the path (see :class:`dmpc.reference.SineReference` /
        :class:`dmpc.reference.CircleReference`), e.g. ``radius`` [m], ``speed`` [m/s].
    """

    kind: str = "circle"
    params: Mapping[str, Any] = field(default_factory=dict)
    _section = "reference"

    def __post_init__(self) -> None:
        if not isinstance(self.params, Mapping):
            raise ConfigError(f"reference params must be a table; got {self.params!r}.")
        object.__setattr__(self, "params", dict(self.params))
        self.build()  # validates kind and parameters

    def build(self) -> Reference:
        """The :class:`~dmpc.reference.Reference` object."""
        params = dict(self.params)
        if "start" in params:
            params["start"] = tuple(params["start"])
        try:
            return make_reference(self.kind, **params)
        except TypeError as exc:  # wrong parameter types
            raise ConfigError(f"reference: {exc}") from None

    def to_dict(self) -> dict:
        return {"kind": self.kind, **_plain(self.params)}


#: Local problem formulations a scenario can choose (``solver.formulation``; dmpc/shooting.py).
FORMULATIONS = ("condensed", "shooting")

@dataclass(frozen=True)
class FormationConfig(_Section):
    """Desired formation and initial placement.

    Attributes
    ----------
    offsets : tuple of (forward, left)
        Desired offset of each robot from the leader in [m], leader heading frame.
    initial_offsets : tuple of (dx, dy, dtheta)
        How far each robot starts from its desired pose at t = 0, in [m, m, rad], world frame.
    """

    offsets: tuple = V_OFFSETS
    initial_offsets: tuple = (
        (0.0, 0.0, 0.0),
        (0.4, -0.3, 0.2),
        (-0.3, 0.4, -0.2),
        (0.5, 0.2, 0.3),
        (-0.2, -0.5, -0.3),
    )
    _section = "formation"

    def __post_init__(self) -> None:
        d = np.array(self.offsets, dtype=float) if len(self.offsets) else np.zeros((0, 2))
        if d.ndim != 2 or d.shape[1] != 2 or d.shape[0] < 1:
            raise ConfigError(
                "formation.offsets must be a list of [forward, left] pairs in [m]; "
                f"got {self.offsets!r}."
            )
        try:
            p = np.array(self.initial_offsets, dtype=float)
        except (TypeError, ValueError):
            raise ConfigError(
                "formation.initial_offsets must be a list of [dx, dy, dtheta]."
            ) from None
        if p.shape != (d.shape[0], 3) or not np.all(np.isfinite(p)):
            raise ConfigError(
                f"formation.initial_offsets must have one [dx, dy, dtheta] row per robot "
                f"({d.shape[0]} robots); got shape {p.shape}."
            )
        object.__setattr__(self, "offsets", tuple(tuple(map(float, r)) for r in d))
        object.__setattr__(self, "initial_offsets", tuple(tuple(map(float, r)) for r in p))

    @property
    def n_robots(self) -> int:
        return len(self.offsets)

    def build(self) -> Formation:
        return Formation(self.offsets)


@dataclass(frozen=True)
class GraphConfig(_Section):
    """Communication graph, eq. (1).

    Attributes
    ----------
    edges : tuple of (receiver, sender), optional
        1-based pairs with ``a_receiver,sender = 1`` (default the paper's a21, a31, a42, a53).
    adjacency : tuple of tuples, optional
        The full 0/1 matrix instead of ``edges`` (give one or the other).
    leader : int
        1-based number of the leader.
    """

    edges: Optional[tuple] = PAPER_EDGES
    adjacency: Optional[tuple] = None
    leader: int = 1
    _section = "graph"

    def __post_init__(self) -> None:
        if self.adjacency is not None and self.edges is not None and self.edges != PAPER_EDGES:
            raise ConfigError("graph: give either graph.edges or graph.adjacency, not both.")
        if self.adjacency is not None:
            object.__setattr__(self, "edges", None)
            adj = tuple(tuple(int(v) for v in r) for r in self.adjacency)
            object.__setattr__(self, "adjacency", adj)
        elif self.edges is not None:
            try:
                edges = tuple(tuple(int(v) for v in e) for e in self.edges)
            except (TypeError, ValueError):
                raise GraphError(
                    f"graph.edges must be [receiver, sender] pairs; got {self.edges!r}."
                ) from None
            if any(len(e) != 2 for e in edges):
                raise GraphError(
                    f"graph.edges must be [receiver, sender] pairs; got {self.edges!r}."
                )
            object.__setattr__(self, "edges", edges)
        else:
            raise ConfigError("graph: give graph.edges or graph.adjacency.")
        _integer("graph.leader", self.leader)

    def build(self, n_robots: int) -> Graph:
        """The validated :class:`~dmpc.graph.Graph` for ``n_robots`` robots."""
        if self.adjacency is not None:
            g = Graph(self.adjacency, leader=self.leader)
            if g.n_robots != n_robots:
                raise GraphError(
                    f"graph.adjacency is {g.n_robots}x{g.n_robots} but the formation has "
                    f"{n_robots} robots."
                )
            return g
        try:
            return Graph.from_edges(self.edges or (), n_robots, leader=self.leader)
        except GraphError as exc:
            raise GraphError(f"graph.edges: {exc}") from None


@dataclass(frozen=True)
class WeightsConfig(_Section):
    """Cost weights of eq. (13): diagonals (3 numbers) or full symmetric PSD 3x3 matrices.

    Attributes
    ----------
    Q : tracking weight on ``[x, y, theta]`` errors (default diag(10, 10, 1)).
    Qc : consensus weight (default diag(1, 1, 0.1)).
    R : effort weight on ``[vx, vy, omega]`` (default diag(0.1, 0.1, 0.1)).
    Qf : terminal weight (default ``10 Q``).
    """

    Q: tuple = (10.0, 10.0, 1.0)
    Qc: tuple = (1.0, 1.0, 0.1)
    R: tuple = (0.1, 0.1, 0.1)
    Qf: Optional[tuple] = None
    _section = "weights"

    def __post_init__(self) -> None:
        for name in ("Q", "Qc", "R"):
            object.__setattr__(self, name, _weight(f"weights.{name}", getattr(self, name)))
        if self.Qf is None:
            object.__setattr__(self, "Qf", tuple(tuple(10.0 * v for v in r) for r in self.Q))
        else:
            object.__setattr__(self, "Qf", _weight("weights.Qf", self.Qf))

    def matrices(self) -> dict[str, np.ndarray]:
        return {k: _matrix(getattr(self, k)) for k in ("Q", "Qc", "R", "Qf")}

    def to_dict(self) -> dict:
        out = {}
        for k in ("Q", "Qc", "R", "Qf"):
            M = _matrix(getattr(self, k))
            out[k] = np.diag(M).tolist() if np.allclose(M, np.diag(np.diag(M))) else M.tolist()
        return out


@dataclass(frozen=True)
class BoundsConfig(_Section):
    """Input box, eq. (23): ``[lo, hi]`` per input.

    Attributes
    ----------
    vx, vy : (lo, hi) in [m/s] (default (-1.5, 1.5)).
    omega : (lo, hi) in [rad/s] (default (-2, 2)).
    """

    vx: tuple = (-1.5, 1.5)
    vy: tuple = (-1.5, 1.5)
    omega: tuple = (-2.0, 2.0)
    _section = "bounds"

    def __post_init__(self) -> None:
        for name in ("vx", "vy", "omega"):
            lo, hi = _vector(f"bounds.{name}", getattr(self, name), 2)
            if lo > hi:
                raise ConfigError(
                    f"bounds.{name}: lo={lo} > hi={hi}; give [lo, hi] with lo <= hi."
                )
            object.__setattr__(self, name, (lo, hi))

    @property
    def lower(self) -> np.ndarray:
        """``[vx_min, vy_min, omega_min]``."""
        return np.array([self.vx[0], self.vy[0], self.omega[0]])

    @property
    def upper(self) -> np.ndarray:
        """``[vx_max, vy_max, omega_max]``."""
        return np.array([self.vx[1], self.vy[1], self.omega[1]])


@dataclass(frozen=True)
class NoiseConfig(_Section):
    """Gaussian noise of the simulation.

    Attributes
    ----------
    enabled : bool
        Switch all noise on or off.
    state_std : (sx [m], sy [m], stheta [rad])
        Standard deviation of the additive state disturbance per step (default 0.01 each).
    input_std : (svx [m/s], svy [m/s], somega [rad/s])
        Standard deviation of the noise on the applied input (default 0.02 each).
    """

    enabled: bool = True
    state_std: tuple = (0.01, 0.01, 0.01)
    input_std: tuple = (0.02, 0.02, 0.02)
    _section = "noise"

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ConfigError(f"noise.enabled must be true or false; got {self.enabled!r}.")
        for name in ("state_std", "input_std"):
            v = _vector(f"noise.{name}", getattr(self, name), 3, nonneg=True)
            object.__setattr__(self, name, v)


@dataclass(frozen=True)
class ControllerConfig(_Section):
    """DMPC options beyond the paper's numbers.

    Attributes
    ----------
    collision : str
        ``'constraint'`` (default: sqpkit inequality rows), ``'penalty'`` (a soft cost term) or
        ``'off'``.
    penalty_weight : float
        Weight of the collision penalty ``w * max(0, d_safe - d)^2`` in [1/m^2].
    activation_margin : float
        Extra distance in [m] added to the reachability radius that selects collision rows.
    safety_margin : float
        Buffer in [m] added to ``d_safe`` in the collision rows (default 0.05): the constraint
        holds on the *predicted* positions, so the buffer absorbs the state and input noise
        between two predictions and the true distance stays above ``d_safe``.
    leader_avoids : bool
        Whether the leader also keeps away from the others (default False: the followers do).
    exchange : str
        ``'synchronous'`` (default: every robot uses what its neighbours sent at this step) or
        ``'gauss-seidel'`` (robots solve in graph order, each using the fresh plans of those
        before it).
    initial_guess : str
        First input sequence: ``'feedforward'`` (the reference's body velocity) or ``'zeros'``.
    """

    collision: str = "constraint"
    penalty_weight: float = 1000.0
    activation_margin: float = 0.5
    safety_margin: float = 0.05
    leader_avoids: bool = False
    exchange: str = "synchronous"
    initial_guess: str = "feedforward"
    _section = "controller"

    def __post_init__(self) -> None:
        _choice("controller.collision", self.collision, COLLISION_MODES)
        for name in ("penalty_weight", "activation_margin", "safety_margin"):
            v = _number(f"controller.{name}", getattr(self, name), nonneg=True)
            object.__setattr__(self, name, v)
        if not isinstance(self.leader_avoids, bool):
            raise ConfigError(
                f"controller.leader_avoids must be true or false; got {self.leader_avoids!r}."
            )
        _choice("controller.exchange", self.exchange, EXCHANGES)
        _choice("controller.initial_guess", self.initial_guess, INITIAL_GUESSES)


@dataclass(frozen=True)
class SolverConfig(_Section):
    """Local SQP settings (passed to ``sqpkit.SQP``).

    Attributes
    ----------
    qp_solver : str or None
        QP backend name (None: sqpkit's default).
    hessian : str
        ``'bfgs'`` (the paper), ``'gauss-newton'`` (exact for the sum of squares up to the
        rollout curvature), ``'exact'`` (the exact Hessian of the Lagrangian, rollout and
        collision curvature included: Newton's method) or ``'sr1'``.
    gradient : str
        ``'analytic'`` (adjoint, default) or ``'fd'`` (forward differences, eq. 25).
    tol : float
        KKT tolerance of the SQP.
    max_iter : int
        SQP iteration limit per local solve.
    max_time : float or None
        Time limit per local solve in [s] (None: no limit; a limit makes runs timing-dependent).
    quasi_newton_init : str
        Initial BFGS/SR1 matrix when no previous result exists (first step, after a failure):
        ``'gauss-newton'`` (default, the Gauss-Newton Hessian at the initial guess) or
        ``'identity'`` (sqpkit's scaled identity).
    real_time : bool
        Real-time mode (in the spirit of the real-time iteration): a solve that ends on its
        iteration or time budget (``max_iter``, ``max_time``) at a feasible point is applied, not
        treated as a failure; with ``max_iter = 1`` each step takes one SQP iteration from the
        shifted plan. Default False: only converged solves are applied.
    formulation : str
        ``'condensed'`` (default: the inputs are the variables, states by the rollout) or
        ``'shooting'`` (multiple shooting, :mod:`dmpc.shooting`: states as variables, eq. (14)
        as sparse equality constraints; needs ``hessian='exact'`` and ``gradient='analytic'``).
    batch : bool or None
        Solve the robots' local problems of one step together as one batched NLP
        (:mod:`dmpc.batch`: stacked variables, summed objective, block-diagonal Jacobian and
        Hessian, each robot's part checked by its own KKT test and solved again on its own
        when it fails it, counted). It needs ``controller.exchange = 'synchronous'`` (the
        problems of one step are independent only then), ``formulation = 'condensed'``,
        ``hessian`` one of ``'bfgs'``, ``'sr1'``, ``'gauss-newton'``, ``'exact'``,
        ``gradient = 'analytic'`` and no ``max_time``. ``None`` (default, also written
        ``'auto'``): the in-process simulation (:class:`dmpc.Simulation`, ``dmpc run``)
        batches whenever these hold, it has more than one robot and its local solvers are
        dmpc's own (no ``solver_factory``); otherwise, and in a robot process of the
        distributed mode, each robot solves alone. ``True``: batch (an error where it cannot);
        ``False``: one solve per robot.
    """

    qp_solver: Optional[str] = None
    hessian: str = "bfgs"
    gradient: str = "analytic"
    tol: float = 1e-6
    max_iter: int = 100
    max_time: Optional[float] = None
    quasi_newton_init: str = "gauss-newton"
    real_time: bool = False
    formulation: str = "condensed"
    batch: Optional[bool] = None
    _section = "solver"

    def __post_init__(self) -> None:
        if self.qp_solver is not None and not isinstance(self.qp_solver, str):
            raise ConfigError(f"solver.qp_solver must be a backend name; got {self.qp_solver!r}.")
        _choice("solver.hessian", self.hessian, HESSIANS)
        _choice("solver.gradient", self.gradient, GRADIENTS)
        object.__setattr__(self, "tol", _number("solver.tol", self.tol, positive=True))
        object.__setattr__(self, "max_iter", _integer("solver.max_iter", self.max_iter))
        max_time = _number("solver.max_time", self.max_time, positive=True, allow_none=True)
        object.__setattr__(self, "max_time", max_time)
        _choice("solver.quasi_newton_init", self.quasi_newton_init, ("gauss-newton", "identity"))
        if not isinstance(self.real_time, bool):
            raise ConfigError(f"solver.real_time must be true or false; got {self.real_time!r}.")
        _choice("solver.formulation", self.formulation, FORMULATIONS)
        shooting_ok = (self.hessian, self.gradient) == ("exact", "analytic")
        if self.formulation == "shooting" and not shooting_ok:
            raise ConfigError(
                "solver.formulation='shooting' runs the exact sparse Hessian with analytic "
                f"derivatives; set solver.hessian='exact' and solver.gradient='analytic' (got "
                f"hessian={self.hessian!r}, gradient={self.gradient!r}).")
        if self.batch == "auto":
            object.__setattr__(self, "batch", None)
        if self.batch is not None and not isinstance(self.batch, bool):
            raise ConfigError(f"solver.batch must be true, false or 'auto'; got "
                              f"{self.batch!r}.")


_SECTIONS: dict[str, type] = {
    "reference": ReferenceConfig,
    "formation": FormationConfig,
    "graph": GraphConfig,
    "weights": WeightsConfig,
    "bounds": BoundsConfig,
    "noise": NoiseConfig,
    "controller": ControllerConfig,
    "solver": SolverConfig,
}


@dataclass(frozen=True)
class ScenarioConfig(_Section):
    """A full scenario (defaults: the paper's numbers with the circular path).

    Attributes
    ----------
    name : str
        Scenario name (used for the output sub-folder).
    Ts : float
        Sampling time in [s] (default 0.1).
    horizon : int
        Prediction horizon Np in steps (default 10).
    duration : float
        Simulated time in [s] (default 63).
    d_safe : float
        Minimum distance between any two robots in [m] (default 0.5).
    seed : int or None
        Seed of the run's ``numpy.random.SeedSequence`` (None: fresh entropy, recorded).
    metrics_skip : float
        Transient in [s] left out of the formation and tracking metrics (default 5).
    reference, formation, graph, weights, bounds, noise, controller, solver
        The sections (see their classes).
    """

    name: str = "circle"
    Ts: float = 0.1
    horizon: int = 10
    duration: float = 63.0
    d_safe: float = 0.5
    seed: Optional[int] = 0
    metrics_skip: float = 5.0
    reference: ReferenceConfig = field(default_factory=ReferenceConfig)
    formation: FormationConfig = field(default_factory=FormationConfig)
    graph: GraphConfig = field(default_factory=GraphConfig)
    weights: WeightsConfig = field(default_factory=WeightsConfig)
    bounds: BoundsConfig = field(default_factory=BoundsConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    solver: SolverConfig = field(default_factory=SolverConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"name must be a non-empty string; got {self.name!r}.")
        if not _SAFE_NAME.fullmatch(self.name):
            raise ConfigError(
                f"name={self.name!r} is used as the output sub-folder OUT/<name>/: use letters, "
                "digits, '_', '-' and '.', not starting with '.' (no path separators), so that "
                "every output stays inside --out.")
        object.__setattr__(self, "Ts", _number("Ts", self.Ts, positive=True))
        object.__setattr__(self, "horizon", _integer("horizon", self.horizon))
        object.__setattr__(self, "duration", _number("duration", self.duration, positive=True))
        object.__setattr__(self, "d_safe", _number("d_safe", self.d_safe, nonneg=True))
        skip = _number("metrics_skip", self.metrics_skip, nonneg=True)
        object.__setattr__(self, "metrics_skip", skip)
        if self.seed is not None:
            object.__setattr__(self, "seed", _integer("seed", self.seed, minimum=0))
        for key, cls in _SECTIONS.items():
            if not isinstance(getattr(self, key), cls):
                got = type(getattr(self, key)).__name__
                raise ConfigError(f"{key} must be a {cls.__name__}; got {got}.")
        if self.duration < self.Ts:
            raise ConfigError(
                f"duration={self.duration} [s] is shorter than one step Ts={self.Ts} [s]."
            )
        self.graph.build(self.formation.n_robots)  # validates the graph against the formation
        self._check_formation_safety()
        if self.solver.batch:
            from .batch import check_batch_options

            check_batch_options(self.solver, self.controller.exchange)

    def _check_formation_safety(self) -> None:
        """Two formation slots closer than ``d_safe``, or robots starting closer than it, are
        errors; slots closer than ``d_safe + controller.safety_margin`` (what the collision
        rows keep) cannot be held exactly: a warning."""
        M = self.formation.n_robots
        if M < 2 or self.d_safe == 0.0 or self.controller.collision == "off":
            return
        d = np.array(self.formation.offsets)
        iu, ju = np.triu_indices(M, 1)
        dist = np.linalg.norm(d[iu] - d[ju], axis=1)
        k = int(np.argmin(dist))
        pair = (int(iu[k]) + 1, int(ju[k]) + 1)
        if dist[k] < self.d_safe:
            raise ConfigError(
                f"formation.offsets: the slots of robots {pair[0]} and {pair[1]} are "
                f"{dist[k]:.3f} m apart, closer than d_safe = {self.d_safe} m: the formation "
                "cannot be held safely. Spread the offsets or lower d_safe.")
        keep = self.d_safe + self.controller.safety_margin
        if dist[k] < keep:
            warnings.warn(
                f"formation.offsets: the slots of robots {pair[0]} and {pair[1]} are "
                f"{dist[k]:.3f} m apart, closer than d_safe + controller.safety_margin = "
                f"{keep:.3f} m that the collision rows keep: the formation cannot be held "
                "exactly (the controller keeps the robots further apart).", UserWarning,
                stacklevel=3)
        lead = self.graph.leader - 1
        ref = self.reference.build()
        start = self.formation.build().desired_poses(ref.pose(0.0), lead)
        start = start + np.array(self.formation.initial_offsets)
        dist0 = np.linalg.norm(start[iu, :2] - start[ju, :2], axis=1)
        k = int(np.argmin(dist0))
        if dist0[k] < self.d_safe:
            raise ConfigError(
                f"formation.initial_offsets: robots {int(iu[k]) + 1} and {int(ju[k]) + 1} start "
                f"{dist0[k]:.3f} m apart, closer than d_safe = {self.d_safe} m; move them apart.")

    # ------------------------------------------------------------------ derived objects
    @property
    def n_robots(self) -> int:
        return self.formation.n_robots

    @property
    def steps(self) -> int:
        """Number of control steps, ``round(duration / Ts)``."""
        return int(round(self.duration / self.Ts))

    def build_graph(self) -> Graph:
        return self.graph.build(self.n_robots)

    # ------------------------------------------------------------------ conversions
    def to_dict(self) -> dict:
        out = super().to_dict()
        return out

    def replace(self, **changes: Any) -> "ScenarioConfig":
        """A copy with fields changed, by top-level name or dotted ``'section.key'`` name.

        ``cfg.replace(horizon=20, **{"solver.hessian": "gauss-newton", "noise.enabled": False})``
        """
        return config_from_dict(_nest(changes), base=self)


def _nest(flat: Mapping[str, Any]) -> dict:
    out: dict = {}
    for key, v in flat.items():
        parts = key.split(".")
        d = out
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = v
    return out


def _merge_section(name: str, cls: Any, base: Any, data: Any) -> Any:
    if isinstance(data, cls):
        return data
    if not isinstance(data, Mapping):
        raise ConfigError(f"[{name}] must be a table; got {data!r}.")
    if cls is ReferenceConfig:
        data = dict(data)
        kind = data.pop("kind", None)
        if kind is None or kind == base.kind:
            return ReferenceConfig(kind=base.kind, params={**base.params, **data})
        return ReferenceConfig(kind=kind, params=data)
    valid = [k for k in cls.keys()]
    unknown = sorted(set(data) - set(valid))
    if unknown:
        raise ConfigError(
            f"unknown key '{name}.{unknown[0]}' in the configuration; valid keys in [{name}]: "
            f"{', '.join(valid)}."
        )
    kwargs = {k: getattr(base, k) for k in valid}
    if cls is GraphConfig and "adjacency" in data and "edges" not in data:
        kwargs["edges"] = None
    if cls is GraphConfig and "edges" in data and "adjacency" not in data:
        kwargs["adjacency"] = None
    if cls is WeightsConfig and "Q" in data and "Qf" not in data:
        kwargs["Qf"] = None  # keep "Qf = 10 Q" when only Q changes
    kwargs.update(data)
    try:
        return cls(**kwargs)
    except TypeError as exc:  # pragma: no cover - defensive
        raise ConfigError(f"[{name}]: {exc}") from None


def config_from_dict(
    data: Mapping[str, Any], base: Optional[ScenarioConfig] = None
) -> ScenarioConfig:
    """Build a :class:`ScenarioConfig` from a nested dict merged on top of ``base``.

    Parameters
    ----------
    data : mapping
        Top-level keys (``name``, ``Ts``, ``horizon`` ...) and section tables. A key
        ``scenario = "sine"`` selects the built-in scenario used as base (when ``base`` is None).
    base : ScenarioConfig, optional
        Defaults for everything not in ``data`` (default: the paper's defaults).

    Raises
    ------
    ConfigError
        On unknown keys (the message names the key) or invalid values.
    """
    data = dict(data)
    scen = data.pop("scenario", None)
    if base is None:
        base = load_scenario(scen) if scen is not None else ScenarioConfig()
    elif scen is not None and scen != base.name:
        base = load_scenario(scen)
    top = [f.name for f in dataclasses.fields(ScenarioConfig)]
    unknown = sorted(set(data) - set(top))
    if unknown:
        raise ConfigError(
            f"unknown key {unknown[0]!r} in the configuration; valid top-level keys: "
            f"{', '.join(top + ['scenario'])}."
        )
    kwargs = {k: getattr(base, k) for k in top}
    for key, v in data.items():
        if key in _SECTIONS:
            kwargs[key] = _merge_section(key, _SECTIONS[key], getattr(base, key), v)
        else:
            kwargs[key] = v
    return ScenarioConfig(**kwargs)


def _read_toml(path: Path) -> dict:
    if tomllib is None:  # pragma: no cover
        raise ConfigError("reading TOML needs Python >= 3.11 (tomllib) or the tomli package.")
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"config file {str(path)!r} does not exist.") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"config file {str(path)!r} is not valid TOML: {exc}") from None


def load_scenario(name: str, **changes: Any) -> ScenarioConfig:
    """Load a built-in scenario by name (``'sine'`` or ``'circle'``), optionally changed.

    Parameters
    ----------
    name : str
        Scenario name, one of :data:`SCENARIOS`.
    **changes
        Passed to :meth:`ScenarioConfig.replace` (dotted names allowed via ``**{...}``).

    Raises
    ------
    ConfigError
        If ``name`` is not a built-in scenario (the message lists them).
    """
    if name not in SCENARIOS:
        raise ConfigError(f"scenario={name!r} is unknown; choose one of {list(SCENARIOS)}.")
    data = _read_toml(SCENARIO_DIR / f"{name}.toml")
    data.pop("scenario", None)
    cfg = config_from_dict(data, base=ScenarioConfig(name=name))
    return cfg.replace(**changes) if changes else cfg


def load_config(path: str | Path, base: Optional[ScenarioConfig] = None) -> ScenarioConfig:
    """Load a TOML file and merge it on top of ``base`` (or of the scenario it names).

    The file has the same layout as ``dmpc/scenarios/circle.toml``; every key is optional.
    """
    return config_from_dict(_read_toml(Path(path)), base=base)

"""dmpc: the leader-follower distributed MPC of omnidirectional robots, solved with SQP.

A reproduction of "Application of the SQP algorithm in leader-follower formation control",
built on sqpkit's public API only. Quick start::

    import dmpc

    cfg = dmpc.load_scenario("circle", horizon=10)        # or dmpc.ScenarioConfig(...)
    res = dmpc.run(cfg, progress=True)                     # a SimulationResult
    res.metrics["formation_rms"]                           # per follower, [m]
    res.states.shape                                       # (T + 1, M, 3)
    dmpc.plots.plot_trajectories(res).savefig("traj.png")  # needs matplotlib
    res.save("results/circle")                             # metrics.json, logs, figures

Units everywhere: [s], [m], [rad], [m/s], [rad/s].
"""

from __future__ import annotations

from .config import (
    SCENARIOS,
    BoundsConfig,
    ControllerConfig,
    FormationConfig,
    GraphConfig,
    NoiseConfig,
    ReferenceConfig,
    ScenarioConfig,
    SolverConfig,
    WeightsConfig,
    config_from_dict,
    load_config,
    load_scenario,
)
from .controller import RobotController, SlsqpLocalSolver, SqpkitLocalSolver, make_local_solver
from .cost import CollisionConstraint, LocalCost, Rollout
from .errors import ConfigError, DMPCError, GraphError
from .formation import Formation
from .graph import Graph
from .metrics import compute_metrics
from .model import continuous_dynamics, discrete_step, jacobians, rollout, wrap_angle
from .problem import LocalProblem, build_local_problem
from .reference import CircleReference, SineReference
from .simulation import Simulation, SimulationResult, run

__version__ = "0.1.0"

__all__ = [
    "__version__",
    # configuration
    "SCENARIOS",
    "ScenarioConfig",
    "ReferenceConfig",
    "FormationConfig",
    "GraphConfig",
    "WeightsConfig",
    "BoundsConfig",
    "NoiseConfig",
    "ControllerConfig",
    "SolverConfig",
    "load_scenario",
    "load_config",
    "config_from_dict",
    # errors
    "DMPCError",
    "ConfigError",
    "GraphError",
    # building blocks
    "Graph",
    "Formation",
    "SineReference",
    "CircleReference",
    "continuous_dynamics",
    "discrete_step",
    "jacobians",
    "rollout",
    "wrap_angle",
    "Rollout",
    "LocalCost",
    "CollisionConstraint",
    "LocalProblem",
    "build_local_problem",
    "RobotController",
    "SqpkitLocalSolver",
    "SlsqpLocalSolver",
    "make_local_solver",
    # running
    "Simulation",
    "SimulationResult",
    "run",
    "compute_metrics",
    "plots",
]


def __getattr__(name: str):
    if name == "plots":  # lazy: matplotlib only when figures are asked for
        import importlib

        return importlib.import_module(".plots", __name__)
    raise AttributeError(f"module 'dmpc' has no attribute {name!r}")

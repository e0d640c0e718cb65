"""Profiles (quick, medium, full) and the plan of a run: which problems x which solvers.

A profile fixes, per problem set, the problems and the solver configurations (glob patterns over
:func:`bench.solvers.all_specs` names); ``--solvers`` narrows every set further.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Optional

from .runner import WorkItem, cache_path, load_cached
from .solvers import Settings, SolverSpec, all_specs, select_specs

__all__ = ["Profile", "PROFILES", "SETS", "record_items", "measure_items", "recording_name"]

SETS = ("hs", "dmpc", "scaled", "closed-loop")

_HS_FULL = ["sqpkit-*-an-bfgs", "sqpkit-*-fd-bfgs", "sqpkit-*-an-exact", "slsqp-*",
            "trust-constr-*", "ipopt-exact", "ipopt-lbfgs", "sqpmethod-exact", "sqpmethod-lbfgs"]
#: Every DMPC configuration: each QP backend cold and warm, the derivative variants, the others.
_DMPC_ALL = ["sqpkit-*-an-bfgs-warm", "sqpkit-*-an-bfgs", "sqpkit-daqp-fd-bfgs-warm",
             "sqpkit-daqp-an-gn-warm", "sqpkit-daqp-an-gn", "slsqp-an", "slsqp-fd",
             "trust-constr-an-bfgs", "ipopt-exact", "ipopt-exact-warm", "sqpmethod-gn",
             "sqpmethod-gn-warm"]
#: The configurations that stay affordable at long horizons.
_DMPC_CORE = ["sqpkit-daqp-an-bfgs-warm", "sqpkit-daqp-an-bfgs", "sqpkit-daqp-an-gn-warm",
              "sqpkit-daqp-an-gn", "slsqp-an", "slsqp-fd", "ipopt-exact", "ipopt-exact-warm",
              "sqpmethod-gn", "sqpmethod-gn-warm"]
_SCALED = ["sqpkit-daqp-an-bfgs-warm", "sqpkit-daqp-an-gn-warm", "slsqp-an", "ipopt-exact-warm",
           "sqpmethod-gn-warm"]
_CLOSED_KEY = ["sqpkit-daqp-an-bfgs-warm", "sqpkit-daqp-an-bfgs", "sqpkit-daqp-an-gn-warm",
               "sqpkit-daqp-an-exact-warm",
               "sqpkit-daqp-fd-bfgs-warm", "slsqp-fd", "slsqp-an", "ipopt-exact-warm",
               "sqpmethod-gn-warm"]


@dataclass(frozen=True)
class Profile:
    """What a run measures.

    Attributes
    ----------
    hs_problems : tuple of str or None
        Hock-Schittkowski problems (None: all of the catalogue).
    dmpc_horizons : tuple of int
        Horizons of the recorded default-scenario runs.
    dmpc_steps : int
        Control steps recorded and replayed per horizon (all robots).
    scaled : tuple of (n_robots, horizon)
    scaled_steps : int
    closed_loop_duration : float or None
        Simulated time [s] of the closed-loop comparison (None: the scenario's, 63 s).
    solvers : dict
        Per set, a list of glob patterns over configuration names; for ``dmpc`` also a dict
        horizon -> patterns.
    repeats : int
        Solves per timing of a single problem (median).
    sequence_repeats : int
        Replays of each recorded sequence (per-step median); one replay already gives a
        median over every robot and step.
    settings : Settings
    """

    name: str
    hs_problems: Optional[tuple] = None
    dmpc_horizons: tuple = (5, 10, 20, 40)
    dmpc_steps: int = 60
    scaled: tuple = ((10, 10), (20, 10), (50, 10), (5, 5), (5, 10), (5, 20), (5, 40), (5, 80))
    scaled_steps: int = 10
    closed_loop_duration: Optional[float] = None
    solvers: dict = field(default_factory=dict)
    repeats: int = 3
    sequence_repeats: int = 1
    settings: Settings = field(default_factory=Settings)


PROFILES: dict[str, Profile] = {
    "quick": Profile(
        name="quick",
        hs_problems=("hs006", "hs007", "hs014", "hs028", "hs035", "hs043", "hs071", "hs076"),
        dmpc_horizons=(5, 10), dmpc_steps=6,
        scaled=((5, 10), (10, 10)), scaled_steps=2,
        closed_loop_duration=1.0,
        solvers={
            "hs": ["sqpkit-daqp-an-bfgs", "sqpkit-daqp-fd-bfgs", "slsqp-an", "slsqp-fd",
                   "ipopt-exact"],
            "dmpc": ["sqpkit-daqp-an-bfgs-warm", "sqpkit-daqp-an-bfgs", "slsqp-an",
                     "sqpmethod-gn-warm"],
            "scaled": ["sqpkit-daqp-an-bfgs-warm", "slsqp-an"],
            "closed-loop": ["sqpkit-daqp-an-bfgs-warm", "slsqp-fd", "slsqp-an"],
        },
        repeats=1, settings=Settings(max_iter=200, time_limit=5.0),
    ),
    "medium": Profile(
        name="medium", dmpc_steps=30, scaled_steps=10,
        solvers={"hs": _HS_FULL,
                 "dmpc": {5: _DMPC_ALL, 10: _DMPC_ALL, 20: _DMPC_ALL, 40: _DMPC_CORE},
                 "scaled": _SCALED, "closed-loop": _CLOSED_KEY + ["sqpkit-*-an-bfgs-warm"]},
        repeats=3,
    ),
    "full": Profile(
        name="full", dmpc_steps=60, scaled_steps=20,
        solvers={"hs": _HS_FULL, "dmpc": _DMPC_ALL, "scaled": _SCALED,
                 "closed-loop": _CLOSED_KEY + ["sqpkit-*-an-bfgs-warm"]},
        repeats=3, sequence_repeats=3,
    ),
}


def _specs(profile: Profile, set_name: str, patterns: Optional[str],
           horizon: Optional[int] = None) -> list[SolverSpec]:
    """The profile's configurations for a set (and horizon), narrowed by ``patterns``."""
    pats = profile.solvers.get(set_name, [])
    if isinstance(pats, dict):
        pats = pats.get(horizon, []) if horizon is not None else sorted(
            {p for v in pats.values() for p in v})
    specs = select_specs(pats, list(all_specs().values()))
    return select_specs(patterns, specs) if patterns else specs


def recording_name(set_name: str, n_robots: int, horizon: int) -> str:
    return f"dmpc-h{horizon}" if set_name == "dmpc" else f"scaled-m{n_robots}-h{horizon}"


def _scenarios(profile: Profile, sets: tuple) -> list[tuple[str, str, Any]]:
    """(set, recording name, ScenarioConfig) of every recording the run needs."""
    from .problems import default_scenario, scaled_config

    out = []
    if "dmpc" in sets:
        for H in profile.dmpc_horizons:
            cfg = default_scenario(horizon=H)
            cfg = cfg.replace(duration=profile.dmpc_steps * cfg.Ts)
            out.append(("dmpc", recording_name("dmpc", cfg.n_robots, H), cfg))
    if "scaled" in sets:
        for M, H in profile.scaled:
            cfg = scaled_config(M, H, duration=1.0)
            cfg = cfg.replace(duration=profile.scaled_steps * cfg.Ts)
            out.append(("scaled", recording_name("scaled", M, H), cfg))
    return out


def _digest(cfg: Any, source: str) -> str:
    blob = json.dumps({"config": cfg.to_dict(), "source": source}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def record_items(profile: Profile, sets: tuple, cache_dir: Path, source: str
                 ) -> tuple[list[WorkItem], dict[str, Any], dict[str, Path]]:
    """Recording work items still to run, the recordings found in the cache, and the cache
    file of every recording (by recording name)."""
    items, cached, paths = [], {}, {}
    for _set_name, name, cfg in _scenarios(profile, sets):
        path = cache_path(cache_dir, name, _digest(cfg, source))
        paths[name] = path
        rec = load_cached(path)
        if rec is not None:
            cached[name] = rec
            continue
        cost = cfg.n_robots * cfg.horizon ** 2 * profile.dmpc_steps
        items.append(WorkItem(key=f"record|{name}", kind="record", set="record", problem=name,
                              solver=None, payload=cfg.to_dict(), cost=float(cost)))
    return items, cached, paths


def measure_items(profile: Profile, sets: tuple, patterns: Optional[str],
                  recordings: dict[str, Any], repeats: Optional[int] = None,
                  settings: Optional[Settings] = None) -> list[WorkItem]:
    """Every measurement work item of the run."""
    from .problems import default_scenario, hs_names

    reps = profile.repeats if repeats is None else repeats
    seq_reps = profile.sequence_repeats if repeats is None else repeats
    st = settings or profile.settings
    items: list[WorkItem] = []
    if "hs" in sets:
        names = list(profile.hs_problems) if profile.hs_problems else hs_names()
        for spec in _specs(profile, "hs", patterns):
            if not spec.applies("exact", sequence=False):
                continue
            for name in names:
                items.append(WorkItem(key=f"hs|{name}|{spec.name}", kind="single", set="hs",
                                      problem=name, solver=spec, settings=st, repeats=reps,
                                      cost=1.0))
    for set_name in ("dmpc", "scaled"):
        if set_name not in sets:
            continue
        for _, name, _cfg in _scenarios(profile, (set_name,)):
            rec = recordings[name]
            sc = rec.scenario
            specs = [s for s in _specs(profile, set_name, patterns, sc["horizon"])
                     if s.applies("gn", True)]
            steps = sum(len(seq) for seq in rec.steps)
            for spec in specs:
                items.append(WorkItem(
                    key=f"{set_name}|{name}|{spec.name}", kind="sequence", set=set_name,
                    problem=name, solver=spec, settings=st, repeats=seq_reps,
                    payload=(sc, rec.steps), cost=steps * sc["horizon"] ** 2 / 10.0))
    if "closed-loop" in sets:
        cfg = default_scenario()
        if profile.closed_loop_duration is not None:
            cfg = cfg.replace(duration=profile.closed_loop_duration)
        for spec in _specs(profile, "closed-loop", patterns):
            items.append(WorkItem(key=f"closed-loop|{cfg.name}|{spec.name}", kind="closed_loop",
                                  set="closed-loop", problem=cfg.name, solver=spec, settings=st,
                                  repeats=1, payload={"config": cfg.to_dict()},
                                  cost=1e4 * cfg.steps / 630.0))
    return items


def with_overrides(profile: Profile, **changes: Any) -> Profile:
    return replace(profile, **changes)

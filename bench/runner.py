"""Work items, their execution, the executors, and the run file.

A run is a list of independent :class:`WorkItem` objects: one (problem, solver) pair of the
``hs`` set, one (robot sequence, solver) pair of the ``dmpc`` / ``scaled`` sets, one closed-loop
simulation per solver, and, first, one closed-loop *recording* per scenario (cached on disk).
:func:`execute` runs one item anywhere - in this process, in a process pool, on a Dask worker -
and returns plain data; results are sorted by item key and step, so they are identical whichever
executor ran them (timings aside).

The run file is JSON Lines: a ``header`` line (environment, profile, solvers, tolerances), then
one ``item`` line per finished work item holding its records, then a ``footer`` line. A run is
resumable: ``--resume`` skips the items already in the file (a line cut short by an interruption
is ignored).
"""

from __future__ import annotations

import gzip
import json
import math
import os
import pickle
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any, Callable, Iterable, Optional

from .environment import pin_threads, worker_info
from .solvers import Settings, SolverSpec, make_runner, measure

__all__ = [
    "WorkItem",
    "execute",
    "run_items",
    "RunFile",
    "read_run",
    "comparable",
    "EXECUTORS",
    "LONG_RUN_S",
]

EXECUTORS = ("process", "dask", "serial")

#: A solve that takes longer than this [s] is not repeated (its timing noise is negligible).
LONG_RUN_S = 0.5


@dataclass
class WorkItem:
    """One independent unit of work.

    Attributes
    ----------
    key : str
        Unique within a run: ``'<set>|<problem>|<solver>'``.
    kind : str
        ``'single'`` (one problem), ``'sequence'`` (a robot's recorded local problems, in step
        order), ``'closed_loop'`` (a DMPC simulation), ``'record'`` (record a closed loop).
    set : str
        ``'hs'``, ``'dmpc'``, ``'scaled'``, ``'closed-loop'`` (or ``'record'``).
    problem : str
        Problem, sequence or scenario name.
    solver : SolverSpec or None
    settings : Settings
    repeats : int
        Solves (sequences: replays) whose median time is recorded.
    payload : Any
        Kind-specific data (sequences carry their recorded steps, so that remote workers need
        no shared file system).
    cost : float
        Rough relative cost, used only to submit expensive items first.
    """

    key: str
    kind: str
    set: str
    problem: str
    solver: Optional[SolverSpec]
    settings: Settings = field(default_factory=Settings)
    repeats: int = 1
    payload: Any = None
    cost: float = 1.0


# ---------------------------------------------------------------------- execution
def _median(values: list) -> Optional[float]:
    vals = [v for v in values if v is not None]
    return float(statistics.median(vals)) if vals else None


def _combine(runs: list[dict]) -> dict:
    """One record from repeated solves: non-timing fields of the first, median timings."""
    rec = dict(runs[0])
    for k in ("t_total", "t_eval", "t_qp"):
        rec[k] = _median([r.get(k) for r in runs])
    if len(runs) > 1:
        rec["t_runs"] = [r["t_total"] for r in runs]
    rec["repeats"] = len(runs)
    first = comparable(runs[0])
    rec["repeat_mismatch"] = any(comparable(r) != first for r in runs[1:])
    return rec


def _single(item: WorkItem) -> list[dict]:
    from .problems import hs_nlp

    nlp = hs_nlp(item.problem)
    runner = make_runner(item.solver, item.settings)
    runs = []
    for _ in range(max(1, item.repeats)):
        runs.append(measure(runner, nlp))
        if runs[0]["t_total"] > LONG_RUN_S:
            break
    rec = _combine(runs)
    rec.update({"set": item.set, "problem": item.problem, "group": item.problem, "step": 0,
                "t_build": runner.t_build, **{f"meta_{k}": v for k, v in nlp.meta.items()}})
    return [rec]


def _sequence(item: WorkItem) -> list[dict]:
    """Every robot's recorded sequence, each in step order (warm starts along it); the
    solver is shared by the robots (CasADi: one parametric solver per problem structure)."""
    from .casadi_dmpc import slots_needed
    from .problems import dmpc_nlp

    scenario, sequences = item.payload
    runner = make_runner(item.solver, item.settings)
    # CasADi forms: as many collision-row slots per step as the recording ever needs
    slots = max((slots_needed(s["collision_steps"]) for seq in sequences for s in seq), default=0)
    out = []
    for robot, steps in enumerate(sequences):
        group = f"{item.problem}-r{robot}"
        nlps = [dmpc_nlp(f"{group}/k{k:03d}", scenario, robot, s, slots=slots)
                for k, s in enumerate(steps)]
        build0 = runner.t_build
        replays: list[list[dict]] = []
        for r in range(max(1, item.repeats)):
            runner.reset()
            t0 = time.perf_counter()
            replays.append([measure(runner, nlp) for nlp in nlps])
            if r == 0 and (time.perf_counter() - t0) / max(1, len(nlps)) > LONG_RUN_S:
                break
        for k, nlp in enumerate(nlps):
            rec = _combine([rep[k] for rep in replays])
            rec.update({"set": item.set, "problem": nlp.name, "group": group, "step": k,
                        "t_build": (runner.t_build - build0) if k == 0 else 0.0,
                        **{f"meta_{key}": v for key, v in nlp.meta.items()}})
            out.append(rec)
    return out


def _closed_loop(item: WorkItem) -> list[dict]:
    from .closed_loop import run_closed_loop

    rec = run_closed_loop(item.solver, item.payload)
    rec.update({"set": item.set, "problem": item.problem, "group": item.problem, "step": 0,
                "solver": item.solver.name, "family": item.solver.family, "qp": item.solver.qp,
                "gradient": item.solver.gradient, "hessian": item.solver.hessian,
                "warm": item.solver.warm})
    return [rec]


def _record(item: WorkItem) -> Any:
    import dmpc

    from .problems import record_closed_loop

    cfg = dmpc.config_from_dict(item.payload)
    return record_closed_loop(item.problem, cfg)


def execute(item: WorkItem) -> dict[str, Any]:
    """Run one work item; returns ``{'key', 'records'}`` (``'recording'`` for record items)."""
    pin_threads()
    t0 = time.perf_counter()
    if item.kind == "record":
        return {"key": item.key, "recording": _record(item),
                "t_item": time.perf_counter() - t0}
    fn = {"single": _single, "sequence": _sequence, "closed_loop": _closed_loop}[item.kind]
    records = fn(item)
    return {"key": item.key, "records": records, "t_item": time.perf_counter() - t0,
            "worker": worker_info()}


def _worker_init() -> None:
    pin_threads()
    import warnings

    warnings.simplefilter("ignore")


def run_items(items: list[WorkItem], executor: str = "process", jobs: Optional[int] = None,
              scheduler: Optional[str] = None,
              on_result: Optional[Callable[[dict], None]] = None,
              progress: bool = False, desc: str = "bench") -> list[dict]:
    """Execute ``items`` and return their results sorted by key.

    Parameters
    ----------
    executor : {'process', 'dask', 'serial'}
        A process pool (spawned workers, BLAS threads pinned), a Dask cluster (``scheduler``
        address, or an embedded local cluster), or this process.
    jobs : int, optional
        Worker processes (default: the number of CPUs).
    on_result : callable, optional
        Called with each result as it arrives (to append it to the run file).
    """
    if executor not in EXECUTORS:
        raise ValueError(f"executor={executor!r}; choose one of {EXECUTORS}")
    jobs = jobs or os.cpu_count() or 1
    order = sorted(items, key=lambda it: (-it.cost, it.key))
    results: list[dict] = []
    bar = _bar(len(order), desc, progress)

    def done(res: dict) -> None:
        results.append(res)
        if on_result is not None:
            on_result(res)
        if bar is not None:
            bar.update(1)
            bar.set_postfix_str(res["key"][-40:], refresh=False)

    try:
        if not order:
            pass
        elif executor == "serial" or (executor == "process" and jobs == 1):
            for it in order:
                done(execute(it))
        elif executor == "process":
            with ProcessPoolExecutor(max_workers=min(jobs, len(order)),
                                     mp_context=get_context("spawn"),
                                     initializer=_worker_init) as pool:
                futures = [pool.submit(execute, it) for it in order]
                for fut in as_completed(futures):
                    done(fut.result())
        else:
            _run_dask(order, jobs, scheduler, done)
    finally:
        if bar is not None:
            bar.close()
    return sorted(results, key=lambda r: r["key"])


def _run_dask(order: list[WorkItem], jobs: int, scheduler: Optional[str],
              done: Callable[[dict], None]) -> None:
    try:
        from distributed import Client, LocalCluster
        from distributed import as_completed as dask_completed
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise RuntimeError("--executor dask needs dask.distributed: pip install "
                           "'dask[distributed]' (or sqpkit[bench])") from exc
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    try:
        futures = client.map(execute, order, key=[f"bench-{i}" for i in range(len(order))],
                             pure=False)
        for fut in dask_completed(futures):
            done(fut.result())
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def _bar(total: int, desc: str, progress: bool) -> Any:
    if not progress:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        return None
    return tqdm(total=total, desc=desc, unit="item", file=sys.stderr, dynamic_ncols=True)


# ---------------------------------------------------------------------- comparisons
def comparable(record: dict) -> dict:
    """A record without its timing and placement fields (``t_*``, ``worker``, ``repeats``,
    ``repeat_mismatch``): what must be identical whichever executor ran it."""
    return {k: v for k, v in record.items()
            if not k.startswith("t_") and k not in ("worker", "repeats", "repeat_mismatch")}


# ---------------------------------------------------------------------- run file
def _clean(v: Any) -> Any:
    """JSON-safe: non-finite floats become None, numpy scalars Python numbers."""
    if isinstance(v, dict):
        return {str(k): _clean(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    if hasattr(v, "item") and not isinstance(v, (str, bytes)):
        try:
            v = v.item()
        except (TypeError, ValueError):
            return str(v)
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


class RunFile:
    """Append-only JSON Lines run file (header, item lines, footer)."""

    def __init__(self, path: Path):
        self.path = Path(path)

    def start(self, header: dict) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with open(self.path, "w") as fh:
            fh.write(json.dumps(_clean({"type": "header", **header})) + "\n")

    def append(self, result: dict) -> None:
        line = json.dumps(_clean({"type": "item", "key": result["key"],
                                  "t_item": result.get("t_item"),
                                  "worker": result.get("worker"),
                                  "records": result["records"]}), separators=(",", ":"))
        with open(self.path, "a") as fh:
            fh.write(line + "\n")
            fh.flush()

    def finish(self, footer: dict) -> None:
        with open(self.path, "a") as fh:
            fh.write(json.dumps(_clean({"type": "footer", **footer})) + "\n")

    def done_keys(self) -> set[str]:
        return {it["key"] for it in read_run(self.path)["items"]}


def read_run(path: Path | str) -> dict[str, Any]:
    """``{'header', 'items', 'records', 'footers'}`` of a run file, plain or gzipped (records
    sorted by ``(key, group, step)``); a truncated last line is skipped."""
    header: dict = {}
    items: dict[str, dict] = {}
    footers: list[dict] = []
    opener = gzip.open if str(path).endswith(".gz") else open
    with opener(path, "rt") as fh:
        for line in fh:
            line = line.strip()
            if not line:
                continue
            try:
                obj = json.loads(line)
            except json.JSONDecodeError:
                continue  # cut short by an interruption
            kind = obj.get("type")
            if kind == "header":
                header = obj
            elif kind == "item":
                items[obj["key"]] = obj
            elif kind == "footer":
                footers.append(obj)
    records = []
    for key in sorted(items):
        for r in items[key]["records"]:
            records.append(dict(r, key=key))
    records.sort(key=lambda r: (r["key"], r.get("group", ""), r.get("step", 0)))
    return {"header": header, "items": [items[k] for k in sorted(items)], "records": records,
            "footers": footers}


# ---------------------------------------------------------------------- recording cache
def cache_path(cache_dir: Path, name: str, digest: str) -> Path:
    return Path(cache_dir) / f"{name}-{digest}.pkl"


def load_cached(path: Path) -> Any:
    try:
        with open(path, "rb") as fh:
            return pickle.load(fh)
    except (OSError, pickle.PickleError, EOFError, AttributeError):
        return None


def save_cached(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    with open(tmp, "wb") as fh:
        pickle.dump(obj, fh, protocol=pickle.HIGHEST_PROTOCOL)
    os.replace(tmp, path)


def spec_dicts(specs: Iterable[SolverSpec]) -> list[dict]:
    return [asdict(s) for s in specs]

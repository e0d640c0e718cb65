"""Named studies of the bench (``python -m bench study NAME``) and the parts they share.

A study is a focused measurement that does not fit the problem-set x configuration grid of
``python -m bench run``: the real-time targets against every peer, the real-time mode, sqpkit's
own overhead, memory over long runs, the QP-backend table, ... Each lives in one module
``bench/study_<name>.py`` with a ``main(argv=None) -> int`` and is registered in
:data:`STUDIES` (one line). Every study uses the helpers below, so that all of them share:

* the command line (:func:`parser`: ``--rounds``, ``--quick``, ``--out``);
* configuration lists run in interleaved rounds (:func:`interleaved`: A, B, C, then A, B, C
  again, so that a busy spell of this shared machine hits every configuration alike), with the
  median over the rounds reported (:func:`median`, :func:`p95`);
* thread pinning: BLAS/OpenMP pools pinned to one thread by ``bench`` on import
  (:func:`bench.environment.pin_threads`: environment variables for child processes and
  threadpoolctl for the pools already loaded), the only way any study pins threads;
* the header of every result file (:func:`header`: command, date, duration, machine, CPU,
  versions, git commit and whether the tree was modified, load averages before and after);
* markdown and figure output (:func:`write`, :func:`bar_figure`), plus the raw per-round
  records as JSON next to the markdown.

Adding a study: write ``bench/study_<name>.py`` with ``main(argv=None) -> int`` that builds its
parser with :func:`parser` (so it accepts ``--quick``: a tiny run of a few seconds, which the
test suite runs) and ends with :func:`write`; then add ``"<name>": "bench.study_<name>"`` to
:data:`STUDIES`.
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
import json
import math
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Callable, Iterable, Optional, Sequence

from .environment import REPO_ROOT, describe, git_revision, load_average

__all__ = ["STUDIES", "available", "run_study", "parser", "interleaved", "median", "p95",
           "worker_main", "run_worker",
           "header", "write", "bar_figure", "Clock", "RESULTS"]

#: Study name -> module (with ``main(argv=None) -> int``). One line per study.
STUDIES: dict[str, str] = {
    "targets": "bench.study_targets",
    "realtime": "bench.study_realtime",
    "overhead": "bench.study_overhead",
    "memory": "bench.study_memory",
    "backends": "bench.study_backends",
    "comms": "bench.study_comms",
    "quadratics": "bench.study_quadratics",
    "large": "bench.study_large",
    "midsize": "bench.study_midsize",
}

#: Where the studies write their results by default.
RESULTS = REPO_ROOT / "bench" / "results"


def available() -> dict[str, bool]:
    """Study name -> whether its module is present in this tree."""
    return {name: importlib.util.find_spec(mod) is not None for name, mod in STUDIES.items()}


def run_study(name: str, argv: Sequence[str] = ()) -> int:
    """Run study ``name`` with its own arguments ``argv``; returns its exit status."""
    if name not in STUDIES:
        print(f"error: unknown study {name!r}; choose among {', '.join(STUDIES)}",
              file=sys.stderr)
        return 2
    if not available()[name]:
        print(f"error: study {name!r} ({STUDIES[name]}) is not in this tree", file=sys.stderr)
        return 2
    code = importlib.import_module(STUDIES[name]).main(list(argv))
    return int(code or 0)


# ---------------------------------------------------------------------- command line
def parser(name: str, doc: Optional[str], rounds: int = 3,
           out: Optional[str] = None) -> argparse.ArgumentParser:
    """The argument parser of study ``name`` with the shared options: ``--rounds`` (interleaved
    rounds, median reported), ``--quick`` (a tiny run of seconds, for the test suite) and
    ``--out`` (the markdown file; the raw records go next to it as ``.json``)."""
    first = (doc or name).strip().splitlines()[0]
    p = argparse.ArgumentParser(prog=f"python -m bench study {name}", description=first,
                                epilog=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rounds", type=int, default=rounds, metavar="N",
                   help=f"interleaved rounds over all configurations (default {rounds}); "
                   "medians over the rounds are reported")
    p.add_argument("--quick", action="store_true",
                   help="a tiny run (seconds) that exercises every code path: for tests")
    p.add_argument("--out", type=Path, default=RESULTS / (out or f"{name}.md"), metavar="FILE",
                   help="markdown result file (default: bench/results/%(default)s)".replace(
                       "%(default)s", out or f"{name}.md"))
    return p


def check_rounds(ap: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """Reject ``--rounds`` below one with a usage error naming the option."""
    if args.rounds < 1:
        ap.error(f"--rounds must be >= 1; got {args.rounds}")


# ---------------------------------------------------------------------- measuring
class Clock:
    """Wall time and load averages of a study, from construction to :meth:`stop`, and the
    repository's state when it started (the code the study ran, even if the checkout moves on
    while it runs)."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()
        self.load_start = load_average()
        self.git = git_revision()
        self.load_end: Optional[list[float]] = None
        self.wall = 0.0

    def stop(self) -> "Clock":
        self.wall = time.perf_counter() - self.t0
        self.load_end = load_average()
        return self


def run_worker(module: str, spec: dict[str, Any], timeout: float) -> dict[str, Any]:
    """One run of a subprocess study: ``python -m <module> --worker SPEC`` in a fresh process
    with a time-out; its JSON record merged into ``spec`` (with ``elapsed``), or a failed
    record (``status`` TIMEOUT or ERROR with the last error line) when it did not finish."""
    import os
    import subprocess

    cmd = [sys.executable, "-m", module, "--worker", json.dumps(spec)]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO_ROOT),
                                                      os.environ.get("PYTHONPATH", "")]))
    t0 = time.perf_counter()
    try:
        cp = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    except subprocess.TimeoutExpired:
        return {**spec, "status": f"TIMEOUT ({timeout:.0f} s)", "success": False,
                "time": None, "elapsed": time.perf_counter() - t0}
    lines = [ln for ln in cp.stdout.splitlines() if ln.startswith("{")]
    if cp.returncode != 0 or not lines:
        err = cp.stderr.strip().splitlines() or ["(no output)"]
        msg = next((ln for ln in reversed(err) if "Error" in ln or "Assertion" in ln), err[-1])
        return {**spec, "status": f"ERROR: {msg.strip()[:160]}", "success": False,
                "time": None, "elapsed": time.perf_counter() - t0}
    return {**spec, **json.loads(lines[-1]), "elapsed": time.perf_counter() - t0}


def worker_main(name: str, worker: Callable[[dict[str, Any]], dict[str, Any]],
                argv: Sequence[str]) -> int:
    """``python -m bench.study_<name> --worker SPEC``: one run of a study that runs each solve
    in a fresh process, its record as JSON on stdout (the study's driver starts it)."""
    if len(argv) != 2 or argv[0] != "--worker":
        print(f"usage: python -m bench study {name} [options] (--worker is internal)",
              file=sys.stderr)
        return 2
    print(json.dumps(worker(json.loads(argv[1])), default=float))
    return 0


def interleaved(configs: Sequence[tuple[str, Any]], rounds: int,
                run: Callable[[Any], dict], show: Optional[Callable[[dict], str]] = None
                ) -> dict[str, list[dict]]:
    """Run every ``(label, config)`` once per round, rounds interleaved (A, B, C, A, B, C, ...).

    Returns ``label -> [record of round 1, round 2, ...]``; ``show(record)`` is printed after
    each run (progress)."""
    runs: dict[str, list[dict]] = {label: [] for label, _ in configs}
    for r in range(rounds):
        for label, cfg in configs:
            rec = run(cfg)
            runs[label].append(rec)
            print(f"round {r + 1}/{rounds}: {label}" + (f": {show(rec)}" if show else ""),
                  flush=True)
    return runs


def median(values: Iterable[float]) -> float:
    """Median of finite values (nan when there are none)."""
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    return statistics.median(v) if v else float("nan")


def p95(values: Iterable[float]) -> float:
    """95th percentile (linear interpolation, as numpy's default)."""
    import numpy as np

    v = np.asarray([float(x) for x in values], dtype=float)
    return float(np.percentile(v, 95)) if v.size else float("nan")


# ---------------------------------------------------------------------- output
def _short(commit: Optional[str]) -> str:
    return (commit or "?")[:12]


def header(title: str, name: str, argv: Sequence[str], clock: Clock,
           notes: Sequence[str] = ()) -> list[str]:
    """The first lines of every study's result file: title, command, machine and versions."""
    env = describe()
    mach, vers = env["machine"], env["packages"]
    git = getattr(clock, "git", None) or env["git"] or {}  # (the state at the study's start)
    shown = ("sqpkit", "numpy", "scipy", "daqp", "osqp", "casadi", "threadpoolctl")
    pools = env["threads"].get("threadpools")
    pinned = ("threadpoolctl: " + ", ".join(f"{p['internal_api']} {p['num_threads']}"
                                            for p in pools)
              if isinstance(pools, list) and pools else "environment variables only")
    # changed files other than results (a study writes its own into bench/results)
    changed = git.get("changed")
    dirty = (any(not c.startswith("bench/results/") for c in changed)
             if isinstance(changed, list) else git.get("dirty"))
    lines = [
        f"# {title}",
        "",
        f"* **Command:** `python -m bench study {name}{' ' if argv else ''}"
        f"{' '.join(argv)}` ({env['created'][:10]}, {clock.wall / 60:.1f} min)",
        f"* **Commit:** `{_short(git.get('commit'))}`"
        + (" (with uncommitted changes)" if dirty else "" if dirty is not None else
           " (not a git checkout)"),
        f"* **Machine:** {mach['cpu']} ({mach['cpu_logical']} logical CPUs, "
        f"{mach['memory_gb']} GB), {mach['platform']}; Python {env['python']['version']}; "
        f"BLAS/OpenMP threads pinned to 1 ({pinned})",
        f"* **Load:** 1/5/15-min load averages {clock.load_start} at the start, "
        f"{clock.load_end} at the end (the machine is shared: timings are medians of "
        "interleaved rounds)",
        "* **Versions:** " + ", ".join(f"{k} {vers[k]}" for k in shown if vers.get(k)),
    ]
    lines += [f"* {n}" for n in notes]
    return lines + [""]


def write(out: Path, lines: list[str], records: Any = None) -> str:
    """Write the markdown ``lines`` to ``out`` (and print them); ``records`` (JSON-able: the
    raw per-round measurements) go to ``out`` with the suffix ``.json``."""
    from .summary import write_markdown

    out = Path(out)
    if records is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.with_suffix(".json").write_text(json.dumps(records, indent=1, default=float) + "\n")
    return write_markdown(str(out), lines)


def bar_figure(path: Path, panels: Sequence[tuple[str, Sequence[tuple[str, float, float]]]],
               xlabel: str, reference: Optional[str] = None) -> Path:
    """One horizontal bar chart per panel (stacked vertically): ``(title, [(label, median, p95),
    ...])``, bars at the median with a line to the p95; the bar of ``reference`` (a label) is
    drawn darker and a dashed line marks its median."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    height = sum(len(rows) * 0.32 + 1.0 for _, rows in panels)
    fig, axes = plt.subplots(len(panels), 1, figsize=(9.0, height), squeeze=False)
    for ax, (title, rows) in zip(axes[:, 0], panels):
        labels = [r[0] for r in rows][::-1]
        med = [r[1] for r in rows][::-1]
        hi = [max(r[2] - r[1], 0.0) for r in rows][::-1]
        colors = ["#1f4e79" if lab == reference else "#7fa7cf" for lab in labels]
        y = range(len(rows))
        ax.barh(list(y), med, xerr=[[0.0] * len(hi), hi], color=colors, capsize=2)
        ref = [r[1] for r in rows if r[0] == reference]
        if ref:
            ax.axvline(ref[0], color="#1f4e79", ls="--", lw=0.8)
        ax.set_yticks(list(y))
        ax.set_yticklabels(labels, fontsize=7)
        ax.set_xscale("log")
        ax.set_xlabel(xlabel)
        ax.set_title(title, fontsize=9)
        ax.grid(axis="x", which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path

"""Figures of a run (the only dmpc module that imports matplotlib, and only when called).

* :func:`plot_trajectories` - paths with the V drawn at several instants (paper Figs. 2 and 3);
* :func:`plot_formation_error` - formation deviation of each follower over time (Fig. 4);
* :func:`plot_distances` - smallest inter-robot distance against ``d_safe``;
* :func:`plot_inputs` - commanded inputs against their bounds;
* :func:`plot_solver` - local solve time and SQP iterations;
* :func:`save_animation` - an animated GIF;
* :func:`save_figures` - all of the above into a folder.

Every function takes a :class:`~dmpc.simulation.SimulationResult` and returns a
``matplotlib.figure.Figure`` (created without pyplot, so no GUI backend is needed).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

__all__ = [
    "plot_trajectories",
    "plot_formation_error",
    "plot_distances",
    "plot_inputs",
    "plot_solver",
    "save_animation",
    "save_figures",
    "FIGURES",
]

FIGURES = ("trajectories", "formation_error", "distances", "inputs", "solver")
"""Names of the PNG files :func:`save_figures` writes (``<name>.png``)."""

_LEADER_COLOR = "#222222"
_COLORS = ["#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2",
           "#17becf", "#bcbd22", "#7f7f7f"]


def _figure(figsize=(7.0, 5.0)):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, dpi=150, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _color(result, i: int) -> str:
    if i == result.leader:
        return _LEADER_COLOR
    k = sum(1 for j in range(i) if j != result.leader)
    return _COLORS[k % len(_COLORS)]


def _label(result, i: int) -> str:
    return f"robot {i + 1} (leader)" if i == result.leader else f"robot {i + 1}"


def _robot_shape(x, y, theta, size):
    """Corners of an arrow-head triangle at (x, y) pointing along theta; size in [m]."""
    pts = np.array([[1.0, 0.0], [-0.6, 0.55], [-0.3, 0.0], [-0.6, -0.55]]) * size
    c, s = np.cos(theta), np.sin(theta)
    R = np.array([[c, -s], [s, c]])
    return pts @ R.T + np.array([x, y])


def _draw_robots(ax, result, k: int, size: float, alpha=1.0, zorder=5):
    from matplotlib.patches import Polygon

    X = result.states[k]
    for i in range(result.n_robots):
        poly = Polygon(_robot_shape(X[i, 0], X[i, 1], X[i, 2], size), closed=True,
                       facecolor=_color(result, i), edgecolor="white", linewidth=0.6,
                       alpha=alpha, zorder=zorder)
        ax.add_patch(poly)


def _draw_formation(ax, result, k: int, edges, **kw):
    X = result.states[k]
    for (i, j) in edges:
        ax.plot([X[i, 0], X[j, 0]], [X[i, 1], X[j, 1]], **kw)


def _graph_edges(result) -> list[tuple[int, int]]:
    g = result.config.build_graph()
    return [(r - 1, s - 1) for r, s in g.edges()]


def _snapshot_steps(result, n: int, min_gap: float = 2.0) -> list[int]:
    """About ``n`` evenly spaced samples, skipping any whose leader position is within
    ``min_gap`` [m] of an earlier snapshot (a closed path would draw the V twice)."""
    T = result.steps
    P = result.states[:, result.leader, :2]
    chosen: list[int] = []
    for k in sorted(set(int(round(v)) for v in np.linspace(0, T, n))):
        if all(np.hypot(*(P[k] - P[j])) >= min_gap for j in chosen):
            chosen.append(k)
    return chosen


def _reference_path(result) -> np.ndarray:
    ref = result.config.reference.build()
    t = np.linspace(0.0, result.time[-1], 600)
    return ref.pose(t)


def plot_trajectories(result, snapshots: int = 7, ax: Any = None):
    """Paths of all robots with the V drawn at ``snapshots`` instants (paper Figs. 2 and 3).

    The V is drawn along the communication graph's edges (leader-2-4, leader-3-5 in the paper's
    graph); robots are arrow heads oriented by their heading.
    """
    from matplotlib.lines import Line2D

    fig = ax.figure if ax is not None else _figure((7.5, 6.0) if result.config.reference.kind
                                                    == "circle" else (10.0, 5.0))
    ax = ax if ax is not None else fig.add_subplot()
    X = result.states
    ref = _reference_path(result)
    ax.plot(ref[:, 0], ref[:, 1], linestyle="--", color="0.55", linewidth=1.2, zorder=1)
    for i in range(result.n_robots):
        ax.plot(X[:, i, 0], X[:, i, 1], color=_color(result, i), linewidth=1.4 if i ==
                result.leader else 1.1, zorder=3)
    span = float(np.ptp(X[..., :2].reshape(-1, 2), axis=0).max())
    size = float(np.clip(0.02 * span, 0.1, 0.35))
    edges = _graph_edges(result)
    ks = _snapshot_steps(result, snapshots)
    for k in ks:
        _draw_formation(ax, result, k, edges, color="0.35", linewidth=0.9, alpha=0.8, zorder=4)
        _draw_robots(ax, result, k, size)
        lead = X[k, result.leader]
        ax.annotate(f"t = {result.time[k]:.0f} s", (lead[0], lead[1]), xytext=(6, 8),
                    textcoords="offset points", fontsize=7.5, color="0.25", zorder=6)
    handles = [Line2D([], [], color=_color(result, i), marker=(3, 0, -90), markersize=7,
                      linewidth=1.3, label=_label(result, i)) for i in range(result.n_robots)]
    handles.append(Line2D([], [], color="0.55", linestyle="--", label="leader reference"))
    handles.append(Line2D([], [], color="0.35", linewidth=0.9, label="V (graph edges)"))
    ax.legend(handles=handles, fontsize=8, loc="best", framealpha=0.9)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    cfg = result.config
    ax.set_title(f"{cfg.name}: leader-follower DMPC (Np = {cfg.horizon}, "
                 f"{'with' if cfg.noise.enabled else 'no'} noise)")
    ax.grid(True, linewidth=0.4, alpha=0.5)
    return fig


def _moving_rms(y: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return np.abs(y)
    c = np.cumsum(np.concatenate(([0.0], y * y)))
    out = np.empty_like(y)
    for k in range(y.size):
        j = max(0, k - n + 1)
        out[k] = np.sqrt((c[k + 1] - c[j]) / (k + 1 - j))
    return out


def plot_formation_error(result, window: float = 2.0):
    """Formation deviation of each follower over time (paper Fig. 4).

    Top: the whole run. Bottom: without noise, the same on a log scale (convergence); with
    noise, the steady state after the transient with a moving RMS over ``window`` [s] (thick).
    """
    fig = _figure((8.0, 5.8))
    ax1, ax2 = fig.subplots(2, 1)
    t = result.time
    cfg = result.config
    skip = cfg.metrics_skip
    noisy = cfg.noise.enabled
    followers = [i for i in range(result.n_robots) if i != result.leader]
    for i in followers:
        e = result.formation_error[:, i]
        ax1.plot(t, e, color=_color(result, i), linewidth=1.0, label=_label(result, i))
        if noisy:
            after = t >= skip
            ax2.plot(t[after], e[after], color=_color(result, i), linewidth=0.5, alpha=0.35)
            n = max(1, int(round(window / cfg.Ts)))
            ax2.plot(t[after], _moving_rms(e[after], n), color=_color(result, i), linewidth=1.6,
                     label=_label(result, i))
        else:
            ax2.plot(t, e, color=_color(result, i), linewidth=1.0, label=_label(result, i))
    ax1.axvspan(0.0, skip, color="0.9", zorder=0)
    ax1.set_xlim(t[0], t[-1])
    ax1.set_ylim(0.0, None)
    ax1.set_ylabel("formation error [m]")
    ax1.legend(fontsize=8, ncols=2, loc="upper right", title=f"shaded: first {skip:g} s "
               "(left out of the metrics)", title_fontsize=7.5)
    ax1.set_title(f"{cfg.name}: distance of each follower from its slot in the V")
    if noisy:
        ax2.set_xlim(skip, t[-1])
        ax2.set_ylim(0.0, None)
        ax2.set_ylabel("formation error [m]")
        ax2.set_title(f"after the transient: raw (thin) and {window:g} s moving RMS (thick)",
                      fontsize=9)
    else:
        ax2.axvspan(0.0, skip, color="0.9", zorder=0)
        ax2.set_yscale("log")
        ax2.set_xlim(t[0], t[-1])
        ax2.set_ylabel("formation error [m] (log)")
        ax2.set_title("log scale (no noise)", fontsize=9)
    ax2.set_xlabel("time [s]")
    for ax in (ax1, ax2):
        ax.grid(True, linewidth=0.4, alpha=0.5)
    return fig


def plot_distances(result):
    """Smallest distance over all pairs at each sample, and the safety distance."""
    fig = _figure((8.0, 3.4))
    ax = fig.add_subplot()
    t = result.time
    X = result.states
    M = result.n_robots
    iu, ju = np.triu_indices(M, 1)
    D = np.linalg.norm(X[:, iu, :2] - X[:, ju, :2], axis=-1)
    for p in range(D.shape[1]):
        ax.plot(t, D[:, p], color="0.75", linewidth=0.6, zorder=1,
                label="each pair" if p == 0 else None)
    ax.plot(t, result.min_distance, color="#1f77b4", linewidth=1.3, label="minimum over pairs")
    ax.axhline(result.config.d_safe, color="#d62728", linestyle="--", linewidth=1.2,
               label=f"d_safe = {result.config.d_safe:g} m")
    ax.set_xlim(t[0], t[-1])
    ax.set_ylim(0.0, None)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("inter-robot distance [m]")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(True, linewidth=0.4, alpha=0.5)
    ax.set_title(f"{result.config.name}: collision avoidance "
                 f"(min {result.min_distance.min():.3f} m)")
    return fig


def plot_inputs(result):
    """Commanded inputs of every robot with the bounds of eq. (23)."""
    fig = _figure((8.0, 6.4))
    axes = fig.subplots(3, 1, sharex=True)
    t = result.time[:-1]
    b = result.config.bounds
    names = [("v_x [m/s]", b.vx), ("v_y [m/s]", b.vy), ("omega [rad/s]", b.omega)]
    for a, (ax, (name, (lo, hi))) in enumerate(zip(axes, names)):
        for i in range(result.n_robots):
            ax.plot(t, result.inputs[:, i, a], color=_color(result, i), linewidth=0.9,
                    label=_label(result, i))
        for v in (lo, hi):
            ax.axhline(v, color="0.4", linestyle=":", linewidth=1.0)
        ax.set_ylabel(name)
        ax.grid(True, linewidth=0.4, alpha=0.5)
    axes[0].legend(fontsize=7.5, ncols=3, loc="upper right")
    axes[0].set_title(f"{result.config.name}: commanded inputs (robot frame); dotted: bounds")
    axes[-1].set_xlabel("time [s]")
    axes[-1].set_xlim(t[0], t[-1])
    return fig


def plot_solver(result):
    """Local SQP solve time per robot-step and SQP iterations."""
    fig = _figure((8.0, 5.0))
    ax1, ax2 = fig.subplots(2, 1, sharex=True)
    t = result.time[:-1]
    M = result.n_robots
    batched = getattr(result, "batch_fallback", None) is not None
    if batched:  # one solve per step for all robots: one line (its time shared out equally)
        ax1.plot(t, 1e3 * result.solve_time.mean(axis=1), color="C0", linewidth=0.6,
                 label=f"batch of the {M} robots' problems (its time / {M})")
        ax2.plot(t, result.sqp_iterations.max(axis=1), color="C0", linewidth=0.6)
    for i in range(0 if batched else M):
        ax1.plot(t, 1e3 * result.solve_time[:, i], color=_color(result, i), linewidth=0.6,
                 alpha=0.8, label=_label(result, i))
        ax2.plot(t, result.sqp_iterations[:, i], color=_color(result, i), linewidth=0.6, alpha=0.8)
    fb = np.argwhere(result.fallback)
    if fb.size:
        ax2.plot(t[fb[:, 0]], result.sqp_iterations[fb[:, 0], fb[:, 1]], "kx", markersize=5,
                 label="fallback (failed solve)")
        ax2.legend(fontsize=8)
    med = float(np.median(1e3 * result.solve_time))
    ax1.axhline(med, color="k", linestyle="--", linewidth=0.9)
    ax1.set_ylim(0.0, 1.15 * float(np.percentile(1e3 * result.solve_time, 99.5)))
    ax1.set_ylabel("solve time [ms]\n(99.5th percentile range)")
    ax1.legend(fontsize=7.5, ncols=3, loc="upper right")
    ax1.set_title(f"{result.config.name}: local SQP ({result.config.solver.hessian}"
                  f"{', batched' if batched else ''}), median {med:.2f} ms per robot-step "
                  "(dashed)")
    ax2.set_ylabel("SQP iterations")
    ax2.set_xlabel("time [s]")
    ax2.set_xlim(t[0], t[-1])
    for ax in (ax1, ax2):
        ax.grid(True, linewidth=0.4, alpha=0.5)
    return fig


def save_animation(result, path, fps: int = 15, stride: Optional[int] = None,
                   trail: float = 8.0) -> Path:
    """Write an animated GIF of the run.

    Parameters
    ----------
    result : SimulationResult
    path : path
        Output file (``.gif``).
    fps : int
        Frames per second.
    stride : int, optional
        Control steps per frame (default: about 150 frames in total).
    trail : float
        Length of the trail behind each robot in [s].
    """
    from PIL import Image

    T = result.steps
    stride = stride or max(1, T // 150)
    X = result.states
    pad = 1.5
    lo = X[..., :2].reshape(-1, 2).min(axis=0) - pad
    hi = X[..., :2].reshape(-1, 2).max(axis=0) + pad
    ref = _reference_path(result)
    edges = _graph_edges(result)
    span = float((hi - lo).max())
    size = float(np.clip(0.02 * span, 0.1, 0.35))
    ntrail = int(round(trail / result.config.Ts))
    frames = []
    for k in range(0, T + 1, stride):
        fig = _figure((6.4, 6.4 * min(1.0, (hi[1] - lo[1]) / (hi[0] - lo[0])) + 0.6))
        ax = fig.add_subplot()
        ax.plot(ref[:, 0], ref[:, 1], "--", color="0.7", linewidth=1.0)
        k0 = max(0, k - ntrail)
        for i in range(result.n_robots):
            ax.plot(X[k0:k + 1, i, 0], X[k0:k + 1, i, 1], color=_color(result, i), linewidth=1.0)
        _draw_formation(ax, result, k, edges, color="0.35", linewidth=0.9)
        _draw_robots(ax, result, k, size)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(f"{result.config.name}  t = {result.time[k]:5.1f} s   max formation error "
                     f"{result.formation_error[k].max():.3f} m", fontsize=9)
        ax.grid(True, linewidth=0.4, alpha=0.5)
        fig.set_dpi(80)
        fig.canvas.draw()
        buf = np.asarray(fig.canvas.buffer_rgba())[..., :3]
        frames.append(Image.fromarray(buf.copy()).quantize(colors=64))
    path = Path(path)
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(1000 / fps),
                   loop=0, optimize=True)
    return path


def save_figures(result, out_dir, gif: bool = False, names: Sequence[str] = FIGURES) -> list[Path]:
    """Write the PNG figures (and ``animation.gif`` if ``gif``) into ``out_dir``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    makers: dict[str, Any] = {
        "trajectories": plot_trajectories,
        "formation_error": plot_formation_error,
        "distances": plot_distances,
        "inputs": plot_inputs,
        "solver": plot_solver,
    }
    paths = []
    for name in names:
        fig = makers[name](result)
        p = out / f"{name}.png"
        fig.savefig(p)
        paths.append(p)
    if gif:
        paths.append(save_animation(result, out / "animation.gif"))
    return paths

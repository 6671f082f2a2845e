"""Matplotlib drawings of formations and simulation runs (2D; 3D through mplot3d).

- `formation(f)`: the directed graph, arrows i -> j (agent i measures j), agents labelled
  1..n as in the paper (`label_base=0` for the API's 0-based indices);
- `trajectory(traj)`: agent paths from the initial to the final formation;
- `convergence(traj)`: ||pdot(t)|| = ||L_B p(t)|| and the bearing error against t (Figs. 6/7 (c), (d));
- `animate(traj, path)`: an animated GIF of a run (matplotlib's Pillow writer).

>>> import matplotlib
>>> matplotlib.use("Agg")
>>> import bearingrs as br
>>> from bearingrs import plot
>>> ax = plot.formation(br.examples.paper("fig4a"))
>>> len(ax.texts), len(ax.patches)   # four agent labels, five arrows
(4, 5)
"""

from __future__ import annotations

import numpy as np

from ._core import FormationError

__all__ = ["animate", "convergence", "formation", "trajectory"]


def _plt():
    import matplotlib.pyplot as plt

    return plt


def _graph_of(f, positions):
    """(positions (n, d), edges (m, 2)) from a Formation, a Trajectory's target or raw arrays."""
    if hasattr(f, "target_positions"):  # a Trajectory: its target formation
        base = f.target_positions
    elif hasattr(f, "positions") and hasattr(f, "edges"):
        base = f.positions() if callable(f.positions) else f.positions  # Formation or CoreFormation
    else:
        raise FormationError(f"expected a Formation or a Trajectory, got {type(f).__name__}")
    edges = np.asarray(f.edges() if callable(f.edges) else f.edges).reshape(-1, 2)
    p = np.asarray(base if positions is None else positions, dtype=float)
    if p.shape != np.shape(base):
        raise FormationError(f"positions must have shape {np.shape(base)} like the formation; got {p.shape}")
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise FormationError(f"plotting needs positions of shape (n, 2) or (n, 3); got {p.shape}")
    return p, edges


def _new_axes(d: int, ax):
    if ax is not None:
        is3d = getattr(ax, "name", "") == "3d"
        if (d == 3) != is3d:
            raise FormationError(f"a {d}-D formation needs {'a 3d' if d == 3 else 'a 2d'} Axes")
        return ax
    plt = _plt()
    fig = plt.figure(figsize=(4, 4))
    return fig.add_subplot(projection="3d") if d == 3 else fig.add_subplot()


def formation(
    f,
    ax=None,
    *,
    positions=None,
    labels: bool = True,
    label_base: int = 1,
    color: str = "black",
    linestyle: str = "-",
    node_size: float = 16.0,
    title: str | None = None,
):
    """Draws formation `f` (a `Formation`, or a `Trajectory` for its target) as a directed graph:
    one arrow per edge (i, j) from agent i to agent j, a circle per agent with its label.
    `positions` (n, d) draws the same graph at other positions (e.g. a simulated final
    formation). Returns the Axes.

    >>> import matplotlib; matplotlib.use("Agg")
    >>> import bearingrs as br
    >>> from bearingrs import plot
    >>> ax = plot.formation(br.examples.paper("fig5a"), label_base=0)
    >>> sorted(t.get_text() for t in ax.texts)
    ['0', '1', '2', '3']
    """
    p, edges = _graph_of(f, positions)
    n, d = p.shape
    ax = _new_axes(d, ax)
    span = float(np.ptp(p, axis=0).max()) or 1.0
    if d == 2:
        from matplotlib.patches import FancyArrowPatch

        for i, j in edges:
            ax.add_patch(
                FancyArrowPatch(
                    tuple(p[i]),
                    tuple(p[j]),
                    arrowstyle="-|>",
                    color=color,
                    lw=1.3,
                    linestyle=linestyle,
                    shrinkA=node_size * 0.6,
                    shrinkB=node_size * 0.6,
                    mutation_scale=14,
                    zorder=2,
                )
            )
        ax.scatter(p[:, 0], p[:, 1], s=node_size**2, facecolors="white", edgecolors=color, zorder=3, linewidths=1.2)
        if labels:
            for k in range(n):
                ax.text(
                    p[k, 0], p[k, 1], str(k + label_base), ha="center", va="center", fontsize=9, zorder=4, color=color
                )
        ax.set_aspect("equal", adjustable="box")
        pad = 0.15 * span
        ax.set_xlim(p[:, 0].min() - pad, p[:, 0].max() + pad)
        ax.set_ylim(p[:, 1].min() - pad, p[:, 1].max() + pad)
    else:
        for i, j in edges:
            v = p[j] - p[i]
            ax.quiver(
                p[i, 0],
                p[i, 1],
                p[i, 2],
                v[0],
                v[1],
                v[2],
                color=color,
                arrow_length_ratio=0.12,
                linestyle=linestyle,
                linewidth=1.2,
            )
        ax.scatter(p[:, 0], p[:, 1], p[:, 2], s=node_size**2 / 2, c="white", edgecolors=color, depthshade=False)
        if labels:
            for k in range(n):
                ax.text(p[k, 0], p[k, 1], p[k, 2], str(k + label_base), fontsize=9, color=color)
    if title:
        ax.set_title(title)
    return ax


def _require_positions(traj):
    if getattr(traj, "positions", None) is None:
        raise FormationError("this plot needs recorded positions: simulate with record_positions=True")
    return np.asarray(traj.positions)


LEADER_COLOR = "crimson"


def _leaders_of(traj) -> np.ndarray:
    """The trajectory's leader indices (empty without leaders)."""
    leaders = getattr(traj, "leaders", None)
    return np.zeros(0, dtype=int) if leaders is None else np.asarray(leaders, dtype=int)


def _mark_leaders(ax, positions: np.ndarray, leaders: np.ndarray, *, label: str | None = "leaders"):
    """Leaders as red stars over the agent circles (with a legend entry)."""
    if leaders.size == 0:
        return
    q = positions[leaders]
    kw = dict(marker="*", s=220, c=LEADER_COLOR, edgecolors="black", linewidths=0.6, zorder=5, label=label)
    if q.shape[1] == 3:
        ax.scatter(q[:, 0], q[:, 1], q[:, 2], depthshade=False, **kw)
    else:
        ax.scatter(q[:, 0], q[:, 1], **kw)


def trajectory(traj, ax=None, *, show_initial: bool = True, show_final: bool = True, label_base: int = 1):
    """Agent paths of a simulated `Trajectory` (needs recorded positions), with the initial
    formation dashed grey and the final one solid, both drawn with the target's edges.

    >>> import matplotlib; matplotlib.use("Agg")
    >>> import bearingrs as br
    >>> from bearingrs import plot
    >>> from bearingrs.simulation import simulate
    >>> traj = simulate(br.examples.paper("fig4a"), [[-1.5, 0.5], [0.5, 1.5], [1.8, -0.4], [-0.6, -1.6]], 5.0)
    >>> ax = plot.trajectory(traj)
    >>> len(ax.lines) >= 4   # one path per agent
    True

    Leaders (a run with ``leaders=``) are drawn distinctly: thick red paths and red stars, with a
    legend entry.

    >>> led = simulate(br.examples.paper("fig4a"), traj.positions[0], 3.0, leaders=[0],
    ...                leader_positions=br.maneuver.translate([0.5, 0.0]))
    >>> [t.get_text() for t in plot.trajectory(led).get_legend().get_texts()]
    ['leader paths', 'leaders']
    """
    pos = _require_positions(traj)
    d = pos.shape[2]
    ax = _new_axes(d, ax)
    colors = _plt().rcParams["axes.prop_cycle"].by_key()["color"]
    leaders = _leaders_of(traj)
    first_leader = True
    for k in range(pos.shape[1]):
        path = pos[:, k, :]
        c = colors[k % len(colors)]
        style = dict(color=c, lw=1.0)
        if k in leaders:
            style = dict(color=LEADER_COLOR, lw=2.2, label="leader paths" if first_leader else None)
            first_leader = False
        if d == 2:
            ax.plot(path[:, 0], path[:, 1], **style)
        else:
            ax.plot(path[:, 0], path[:, 1], path[:, 2], **style)
    if show_initial:
        formation(traj, ax, positions=pos[0], color="0.55", linestyle="--", label_base=label_base)
    if show_final:
        formation(traj, ax, positions=pos[-1], color="black", label_base=label_base)
    if leaders.size:
        _mark_leaders(ax, pos[-1] if show_final else pos[0], leaders)
        ax.legend(loc="best", fontsize=8)
    both = pos[[0, -1]].reshape(-1, d)
    if d == 2:
        span = float(np.ptp(both, axis=0).max()) or 1.0
        ax.set_xlim(both[:, 0].min() - 0.15 * span, both[:, 0].max() + 0.15 * span)
        ax.set_ylim(both[:, 1].min() - 0.15 * span, both[:, 1].max() + 0.15 * span)
    return ax


def convergence(traj, axes=None, *, log: bool = True):
    """||pdot(t)|| = ||L_B p(t)|| and the bearing error sum ||P_{g*_ij}(p_i - p_j)|| against t,
    on two Axes (created side by side unless `axes` = (ax1, ax2) is given). `log` uses a
    logarithmic y axis where the values are positive. Returns the two Axes.

    >>> import matplotlib; matplotlib.use("Agg")
    >>> import bearingrs as br
    >>> from bearingrs import plot
    >>> from bearingrs.simulation import simulate
    >>> traj = simulate(br.examples.paper("fig4a"), [[-1.5, 0.5], [0.5, 1.5], [1.8, -0.4], [-0.6, -1.6]], 5.0)
    >>> a, b = plot.convergence(traj)
    >>> a.get_yscale(), b.get_ylabel()
    ('log', 'bearing error')
    """
    if axes is None:
        fig, axes = _plt().subplots(1, 2, figsize=(8, 3.2), layout="constrained")
    ax1, ax2 = axes
    velocity = r"$\|\dot p(t)\| = \|L_B\,p(t)\|$"
    if getattr(traj, "law", "linear") != "linear":
        velocity = r"$\|\dot p(t)\|$"
    if _leaders_of(traj).size:
        velocity = r"$\|\dot p_f(t)\|$ (followers)"
    for ax, y, label in (
        (ax1, traj.control_norm, velocity),
        (ax2, traj.bearing_error, "bearing error"),
    ):
        ax.plot(traj.t, y, color="C0", lw=1.5)
        ax.set_xlabel("t")
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
        if log and np.all(np.asarray(y) > 0):
            ax.set_yscale("log")
    return ax1, ax2


def animate(traj, path, *, fps: int = 20, max_frames: int = 200, label_base: int = 1):
    """Writes an animated GIF of a run (needs recorded positions; at most `max_frames` frames,
    evenly spaced over the records) with matplotlib's Pillow writer. Returns the path.

    >>> import matplotlib; matplotlib.use("Agg")
    >>> import bearingrs as br, os, tempfile
    >>> from bearingrs import plot
    >>> from bearingrs.simulation import simulate
    >>> traj = simulate(br.examples.paper("fig4a"), [[-1.5, 0.5], [0.5, 1.5], [1.8, -0.4], [-0.6, -1.6]], 3.0)
    >>> with tempfile.TemporaryDirectory() as d:
    ...     out = plot.animate(traj, os.path.join(d, "run.gif"), max_frames=10)
    ...     os.path.getsize(out) > 1000
    True
    """
    from matplotlib.animation import FuncAnimation, PillowWriter

    pos = _require_positions(traj)
    if not (isinstance(max_frames, int) and max_frames >= 2):
        raise FormationError(f"max_frames must be an integer >= 2, got {max_frames!r}")
    frames = np.unique(np.linspace(0, len(pos) - 1, min(max_frames, len(pos))).round().astype(int))
    d = pos.shape[2]
    plt = _plt()
    fig = plt.figure(figsize=(4.5, 4.5))
    ax = fig.add_subplot(projection="3d") if d == 3 else fig.add_subplot()
    allp = pos.reshape(-1, d)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    pad = 0.1 * float((hi - lo).max() or 1.0)

    leaders = _leaders_of(traj)

    def draw(k):
        ax.clear()
        formation(traj, ax, positions=pos[k], label_base=label_base)
        if leaders.size:
            _mark_leaders(ax, pos[k], leaders)
            ax.legend(loc="upper right", fontsize=8)
        if d == 2:
            ax.set_xlim(lo[0] - pad, hi[0] + pad)
            ax.set_ylim(lo[1] - pad, hi[1] + pad)
        ax.set_title(f"t = {traj.t[k]:.3g}, bearing error {traj.bearing_error[k]:.2e}", fontsize=9)
        return []

    anim = FuncAnimation(fig, draw, frames=frames, blit=False)
    anim.save(str(path), writer=PillowWriter(fps=fps))
    plt.close(fig)
    return path

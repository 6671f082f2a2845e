"""Matplotlib drawings of formations and simulation runs (2D; 3D through mplot3d).

- `formation(f)`: the graph, arrows i -> j for directed edges (agent i measures j), plain lines
  for undirected pairs, agents labelled 0..n-1 like the API (``one_based=True`` gives the
  paper's 1..n, as the paper's figures use);
- `trajectory(traj)`: agent paths from the initial to the final formation;
- `convergence(traj)`: ||pdot(t)|| = ||L_B p(t)|| and the bearing error against t (Figs. 6/7 (c), (d));
- `animate(traj, path)`: an animated GIF of a run (frames rendered by blitting and written by
  Pillow directly, with a progress bar).

Every plot has axis labels, a title and a legend. Above `LARGE_N` agents (or `LARGE_M`
edges) the drawings switch to a large-n mode: no labels, small markers, thin edges in one
`LineCollection` and no arrow heads (2000 agents draw in a fraction of a second).

>>> import matplotlib
>>> matplotlib.use("Agg")
>>> import bearingrs as br
>>> from bearingrs import plot
>>> ax = plot.formation(br.examples.paper("fig4a"))
>>> sorted(t.get_text() for t in ax.texts), len(ax.patches)   # four 0-based labels, five arrows
(['0', '1', '2', '3'], 5)
"""

from __future__ import annotations

import numpy as np

from ._core import FormationError, ParameterError

__all__ = ["LARGE_M", "LARGE_N", "animate", "convergence", "formation", "trajectory"]

#: Above this many agents `formation` draws in large-n mode (unless `large=False`).
LARGE_N: int = 150
#: ... or above this many directed edges.
LARGE_M: int = 600


def _plt():
    import matplotlib.pyplot as plt

    return plt


def _graph_of(f, positions):
    """(positions (n, d), edges (m, 2), undirected) from a Formation, a Trajectory's target or a
    CoreFormation."""
    if hasattr(f, "target_positions"):  # a Trajectory: its target formation
        base = f.target_positions
        undirected = bool(getattr(f, "undirected", False))
    elif hasattr(f, "positions") and hasattr(f, "edges"):
        base = f.positions() if callable(f.positions) else f.positions  # Formation or CoreFormation
        undirected = bool(getattr(f, "is_undirected", False))
    else:
        raise FormationError(f"expected a Formation or a Trajectory, got {type(f).__name__}")
    edges = np.asarray(f.edges() if callable(f.edges) else f.edges).reshape(-1, 2)
    p = np.asarray(base if positions is None else positions, dtype=float)
    if p.shape != np.shape(base):
        raise FormationError(f"positions must have shape {np.shape(base)} like the formation; got {p.shape}")
    if p.ndim != 2 or p.shape[1] not in (2, 3):
        raise FormationError(f"plotting needs positions of shape (n, 2) or (n, 3); got {p.shape}")
    if undirected:  # stored as (i, j), (j, i): draw each pair once
        edges = edges[::2]
    return p, edges, undirected


def _new_axes(d: int, ax):
    if ax is not None:
        is3d = getattr(ax, "name", "") == "3d"
        if (d == 3) != is3d:
            raise FormationError(f"a {d}-D formation needs {'a 3d' if d == 3 else 'a 2d'} Axes")
        return ax
    plt = _plt()
    fig = plt.figure(figsize=(4.5, 4.5) if d == 3 else (4, 4), layout="constrained")
    if d != 3:
        return fig.add_subplot()
    return _fit_3d(fig.add_subplot(projection="3d"))


# mplot3d draws the z-axis label outside the axes' box, where the layout engine does not see it:
# at zoom 1 it falls off the right edge of the figure. Shrinking the box keeps it in view.
ZOOM_3D = 0.85


def _fit_3d(ax):
    ax.set_box_aspect(None, zoom=ZOOM_3D)
    return ax


def _base(one_based: bool, label_base: int | None) -> int:
    if label_base is None:
        return 1 if one_based else 0
    if isinstance(label_base, bool) or not isinstance(label_base, (int, np.integer)):
        raise ParameterError(f"label_base must be an integer, got {label_base!r}")
    return int(label_base)


def _axis_labels(ax, d: int) -> None:
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    if d == 3:
        ax.set_zlabel("z")


def _segments(p: np.ndarray, edges: np.ndarray) -> np.ndarray:
    return np.stack([p[edges[:, 0]], p[edges[:, 1]]], axis=1) if len(edges) else np.zeros((0, 2, p.shape[1]))


def _line_collection(ax, segs, d: int, **kw):
    if d == 3:
        from mpl_toolkits.mplot3d.art3d import Line3DCollection

        coll = Line3DCollection(segs, **kw)
        ax.add_collection3d(coll)
    else:
        from matplotlib.collections import LineCollection

        coll = LineCollection(segs, **kw)
        ax.add_collection(coll)
    return coll


def _limits(ax, pts: np.ndarray, pad_fraction: float = 0.15) -> None:
    d = pts.shape[1]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    pad = pad_fraction * (float((hi - lo).max()) or 1.0)
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    if d == 3:
        ax.set_zlim(lo[2] - pad, hi[2] + pad)
    else:
        ax.set_aspect("equal", adjustable="box")


def formation(
    f,
    ax=None,
    *,
    positions=None,
    labels: bool | None = None,
    one_based: bool = False,
    label_base: int | None = None,
    color: str = "black",
    linestyle: str = "-",
    node_size: float | None = None,
    title: str | bool | None = None,
    legend: bool = True,
    large: bool | None = None,
    label: str | None = None,
):
    """Draws formation `f` (a `Formation`, or a `Trajectory` for its target): one arrow per
    directed edge (i, j) from agent i to agent j, one plain line per undirected pair, a circle
    per agent with its label (0-based; ``one_based=True`` for the paper's numbering, or any
    `label_base`). `positions` (n, d) draws the same graph at other positions (e.g. a simulated
    final formation). Returns the Axes.

    `large` (default: n > `LARGE_N` or m > `LARGE_M`) draws without labels or arrow heads, with
    thin edges in one `LineCollection`; `labels` (default: not `large`) forces labels on or off.
    `title` None gives "n agents, m edges" (False: none); `legend` adds one entry describing the
    edges (text `label`, default "i -> j: i measures j" or "undirected pair").

    >>> import matplotlib; matplotlib.use("Agg")
    >>> import bearingrs as br
    >>> from bearingrs import plot
    >>> ax = plot.formation(br.examples.paper("fig5a"), one_based=True)
    >>> sorted(t.get_text() for t in ax.texts), ax.get_xlabel(), ax.get_title()
    (['1', '2', '3', '4'], 'x', '4 agents, 5 edges')
    >>> g = br.Formation.undirected([[0, 0], [1, 0], [0, 1]], [(0, 1), (1, 2), (2, 0)])
    >>> ax = plot.formation(g); len(ax.patches), len(ax.collections[0].get_segments())  # no arrows
    (0, 3)
    """
    from matplotlib.lines import Line2D

    p, edges, undirected = _graph_of(f, positions)
    n, d = p.shape
    base = _base(one_based, label_base)
    if large is None:
        large = n > LARGE_N or len(edges) > LARGE_M
    if labels is None:
        labels = not large
    if node_size is None:
        node_size = 2.0 if large else 16.0
    ax = _new_axes(d, ax)
    if d == 3:
        ax.computed_zorder = False  # keep labels above markers and edges
    lw = 0.4 if large else 1.3
    alpha = 0.6 if large else 1.0
    if undirected or large:
        _line_collection(ax, _segments(p, edges), d, colors=color, linewidths=lw, linestyles=linestyle, alpha=alpha)
    elif d == 2:
        from matplotlib.patches import FancyArrowPatch

        for i, j in edges:
            ax.add_patch(
                FancyArrowPatch(
                    tuple(p[i]),
                    tuple(p[j]),
                    arrowstyle="-|>",
                    color=color,
                    lw=lw,
                    linestyle=linestyle,
                    shrinkA=node_size * 0.6,
                    shrinkB=node_size * 0.6,
                    mutation_scale=14,
                    zorder=2,
                )
            )
    elif len(edges):
        v = p[edges[:, 1]] - p[edges[:, 0]]
        ax.quiver(
            *p[edges[:, 0]].T,
            *v.T,
            color=color,
            arrow_length_ratio=0.12,
            linestyle=linestyle,
            linewidth=1.2,
            zorder=2,
        )
    if large:
        kw = dict(s=node_size**2, c=color, linewidths=0, zorder=3)
    else:
        kw = dict(s=node_size**2 if d == 2 else node_size**2 / 2, facecolors="white", edgecolors=color, zorder=3)
        kw["linewidths"] = 1.2
    if d == 3:
        ax.scatter(*p.T, depthshade=False, **kw)
    else:
        ax.scatter(p[:, 0], p[:, 1], **kw)
    if labels:
        if d == 2:
            for k in range(n):
                ax.text(p[k, 0], p[k, 1], str(k + base), ha="center", va="center", fontsize=9, zorder=4, color=color)
        else:
            span = float(np.ptp(p, axis=0).max()) or 1.0
            box = dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8)
            for k in range(n):
                q = p[k] + 0.04 * span
                ax.text(*q, str(k + base), fontsize=9, color=color, zorder=10, bbox=box)
    _limits(ax, p)
    _axis_labels(ax, d)
    m_drawn = len(edges)
    if title is None:
        title = f"{n} agents, {m_drawn} {'pairs' if undirected else 'edges'}" + (" (large-n mode)" if large else "")
    if title:
        ax.set_title(title, fontsize=10)
    if legend:
        text = label or ("undirected pair" if undirected else ("i -> j: i measures j" if not large else "edge"))
        handle = Line2D(
            [], [], color=color, lw=max(lw, 1.0), linestyle=linestyle, marker=">" if not (undirected or large) else ""
        )
        ax.legend(handles=[handle], labels=[text], loc="best", fontsize=7)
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
        return None
    q = positions[leaders]
    kw = dict(marker="*", s=220, c=LEADER_COLOR, edgecolors="black", linewidths=0.6, zorder=5, label=label)
    if q.shape[1] == 3:
        return ax.scatter(q[:, 0], q[:, 1], q[:, 2], depthshade=False, **kw)
    return ax.scatter(q[:, 0], q[:, 1], **kw)


def trajectory(
    traj,
    ax=None,
    *,
    show_initial: bool = True,
    show_final: bool = True,
    one_based: bool = False,
    label_base: int | None = None,
    large: bool | None = None,
    title: str | bool | None = None,
):
    """Agent paths of a simulated `Trajectory` (needs recorded positions), with the initial
    formation dashed grey and the final one solid, both drawn with the target's edges; a legend
    (paths, initial, final, leaders) and a title (n, t_end, stop reason). Labels 0-based unless
    ``one_based=True``; `large` as in `formation` (paths then thin, in one collection).

    >>> import matplotlib; matplotlib.use("Agg")
    >>> import bearingrs as br
    >>> from bearingrs import plot
    >>> from bearingrs.simulation import simulate
    >>> traj = simulate(br.examples.paper("fig4a"), [[-1.5, 0.5], [0.5, 1.5], [1.8, -0.4], [-0.6, -1.6]], 5.0)
    >>> ax = plot.trajectory(traj)
    >>> len(ax.lines), [t.get_text() for t in ax.get_legend().get_texts()]   # one path per agent
    (4, ['agent paths', 'initial formation', 'final formation'])

    Leaders (a run with ``leaders=``) are drawn distinctly: thick red paths and red stars, with
    legend entries.

    >>> led = simulate(br.examples.paper("fig4a"), traj.positions[0], 3.0, leaders=[0],
    ...                leader_positions=br.maneuver.translate([0.5, 0.0]))
    >>> [t.get_text() for t in plot.trajectory(led).get_legend().get_texts()]
    ['agent paths', 'leader paths', 'initial formation', 'final formation', 'leaders']
    """
    from matplotlib.lines import Line2D

    pos = _require_positions(traj)
    k_rec, n, d = pos.shape
    if large is None:
        large = n > LARGE_N
    ax = _new_axes(d, ax)
    colors = _plt().rcParams["axes.prop_cycle"].by_key()["color"]
    leaders = _leaders_of(traj)
    handles, names = [Line2D([], [], color=colors[0], lw=1.0)], ["agent paths"]
    if large:
        followers = np.setdiff1d(np.arange(n), leaders)
        segs = np.concatenate([pos[:-1, followers], pos[1:, followers]], axis=-1).reshape(-1, 2, d)
        _line_collection(ax, segs, d, colors=colors[0], linewidths=0.3, alpha=0.5)
    first_leader = True
    for k in range(n):
        if large and k not in leaders:
            continue
        path = pos[:, k, :]
        style = dict(color=colors[k % len(colors)], lw=1.0)
        if k in leaders:
            style = dict(color=LEADER_COLOR, lw=2.2)
            if first_leader:
                handles.append(Line2D([], [], **style))
                names.append("leader paths")
            first_leader = False
        ax.plot(*path.T, **style)
    common = dict(one_based=one_based, label_base=label_base, large=large, title=False, legend=False)
    if show_initial:
        formation(traj, ax, positions=pos[0], color="0.55", linestyle="--", **common)
        handles.append(Line2D([], [], color="0.55", lw=1.3, linestyle="--", marker="o", mfc="white"))
        names.append("initial formation")
    if show_final:
        formation(traj, ax, positions=pos[-1], color="black", **common)
        handles.append(Line2D([], [], color="black", lw=1.3, marker="o", mfc="white"))
        names.append("final formation")
    star = _mark_leaders(ax, pos[-1] if show_final else pos[0], leaders)
    if star is not None:
        handles.append(star)
        names.append("leaders")
    ax.legend(handles=handles, labels=names, loc="best", fontsize=7)
    _limits(ax, pos[[0, -1]].reshape(-1, d))
    _axis_labels(ax, d)
    if title is None:
        t = np.asarray(traj.t)
        title = f"{n} agents, t = {t[0]:.3g} .. {t[-1]:.3g} ({traj.stop_reason})"
    if title:
        ax.set_title(title, fontsize=10)
    return ax


def convergence(traj, axes=None, *, log: bool = True):
    """||pdot(t)|| = ||L_B p(t)|| and the bearing error sum ||P_{g*_ij}(p_i - p_j)|| against t,
    on two Axes (created side by side unless `axes` = (ax1, ax2) is given), with titles, axis
    labels and legends. `log` uses a logarithmic y axis where the values are positive. Returns
    the two Axes.

    >>> import matplotlib; matplotlib.use("Agg")
    >>> import bearingrs as br
    >>> from bearingrs import plot
    >>> from bearingrs.simulation import simulate
    >>> traj = simulate(br.examples.paper("fig4a"), [[-1.5, 0.5], [0.5, 1.5], [1.8, -0.4], [-0.6, -1.6]], 5.0)
    >>> a, b = plot.convergence(traj)
    >>> a.get_yscale(), b.get_ylabel(), b.get_title()
    ('log', 'bearing error', 'bearing error')
    """
    if axes is None:
        fig, axes = _plt().subplots(1, 2, figsize=(8, 3.2), layout="constrained")
    ax1, ax2 = axes
    velocity = r"$\|\dot p(t)\| = \|L_B\,p(t)\|$"
    title1 = "velocity of the control law"
    if getattr(traj, "law", "linear") != "linear":
        velocity = r"$\|\dot p(t)\|$"
    if _leaders_of(traj).size:
        velocity = r"$\|\dot p_f(t)\|$ (followers)"
        title1 = "velocity of the followers"
    run = f"{getattr(traj, 'method', '')} run".strip()
    for ax, y, label, title in (
        (ax1, traj.control_norm, velocity, title1),
        (ax2, traj.bearing_error, "bearing error", "bearing error"),
    ):
        ax.plot(traj.t, y, color="C0", lw=1.5, label=run)
        ax.set_xlabel("t")
        ax.set_ylabel(label)
        ax.set_title(title, fontsize=10)
        ax.grid(True, alpha=0.3)
        if log and np.all(np.asarray(y) > 0):
            ax.set_yscale("log")
        ax.legend(loc="best", fontsize=7)
    return ax1, ax2


def _pil_font(size: int):
    """Matplotlib's default sans-serif font for Pillow (Pillow's own default if unavailable)."""
    from PIL import ImageFont

    try:
        from matplotlib import font_manager

        return ImageFont.truetype(font_manager.findfont("DejaVu Sans"), size)
    except (OSError, ValueError, ImportError):  # pragma: no cover - a font-less system
        return ImageFont.load_default()


def animate(
    traj,
    path,
    *,
    fps: int = 20,
    max_frames: int = 200,
    one_based: bool = False,
    label_base: int | None = None,
    large: bool | None = None,
    progress: bool = True,
    dpi: int = 80,
):
    """Writes an animated GIF of a run (needs recorded positions; at most `max_frames` frames,
    evenly spaced over the records). The figure is laid out once; each frame only moves the
    edges, agents and labels (blitted over the cached background in 2D) and the RGB buffer goes
    to Pillow directly, with a tqdm progress bar (`progress`). Returns the path.

    >>> import matplotlib; matplotlib.use("Agg")
    >>> import bearingrs as br, os, tempfile
    >>> from bearingrs import plot
    >>> from bearingrs.simulation import simulate
    >>> traj = simulate(br.examples.paper("fig4a"), [[-1.5, 0.5], [0.5, 1.5], [1.8, -0.4], [-0.6, -1.6]], 3.0)
    >>> with tempfile.TemporaryDirectory() as d:
    ...     out = plot.animate(traj, os.path.join(d, "run.gif"), max_frames=10, progress=False)
    ...     os.path.getsize(out) > 1000
    True
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from PIL import Image, ImageDraw

    pos = _require_positions(traj)
    if not (isinstance(max_frames, int) and not isinstance(max_frames, bool) and max_frames >= 2):
        raise FormationError(f"max_frames must be an integer >= 2, got {max_frames!r}")
    if not (isinstance(fps, int) and fps >= 1):
        raise ParameterError(f"fps must be a positive integer, got {fps!r}")
    frames = np.unique(np.linspace(0, len(pos) - 1, min(max_frames, len(pos))).round().astype(int))
    _, n, d = pos.shape
    _, edges, undirected = _graph_of(traj, pos[0])
    base = _base(one_based, label_base)
    if large is None:
        large = n > LARGE_N or len(edges) > LARGE_M
    fig = Figure(figsize=(4.5, 4.5), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = _fit_3d(fig.add_subplot(projection="3d")) if d == 3 else fig.add_subplot()
    if d == 2:
        fig.subplots_adjust(left=0.17, bottom=0.12, right=0.96, top=0.92)
    _limits(ax, pos.reshape(-1, d), 0.1)
    _axis_labels(ax, d)
    ax.set_title(f"{n} agents ({traj.stop_reason} at t = {traj.t[-1]:.3g})", fontsize=9)
    lw = 0.4 if large else 1.3
    edge_coll = _line_collection(ax, _segments(pos[0], edges), d, colors="black", linewidths=lw, zorder=2)
    heads = None
    if not undirected and not large and d == 2:  # arrow heads: one PolyCollection of triangles
        from matplotlib.collections import PolyCollection

        heads = PolyCollection([], facecolors="black", edgecolors="none", zorder=2)
        ax.add_collection(heads)
    leaders = _leaders_of(traj)
    if d == 3:
        nodes = ax.scatter(*pos[0].T, s=9 if large else 60, c="white", edgecolors="black", depthshade=False, zorder=3)
    else:
        nodes = ax.scatter(*pos[0].T, s=9 if large else 200, c="white", edgecolors="black", zorder=3)
    star = _mark_leaders(ax, pos[0], leaders)
    # Labels and the time stamp are drawn by Pillow onto each frame (no text layout in matplotlib).
    labels = [] if large else [str(k + base) for k in range(n)]
    font = _pil_font(round(8 * dpi / 72))
    handles = [edge_coll] + ([star] if star is not None else [])
    ax.legend(handles, ["undirected pair" if undirected else "edge i -> j"] + (["leaders"] if star is not None else []),
              loc="lower right", fontsize=7)  # fmt: skip
    moving = [edge_coll, *([heads] if heads is not None else []), nodes, *([star] if star is not None else [])]
    for a in moving:
        a.set_animated(True)
    canvas.draw()
    background = canvas.copy_from_bbox(fig.bbox) if d == 2 else None
    # Data units per point (equal aspect in 2D): the node radius (~7 pt) and arrow-head size.
    unit = 1.0
    if d == 2:
        (x0, _), (x1, _) = ax.transData.transform([[0.0, 0.0], [1.0, 0.0]])
        unit = (dpi / 72.0) / max(abs(x1 - x0), 1e-300)

    bar = None
    if progress:
        from tqdm.auto import tqdm

        bar = tqdm(total=len(frames), unit="frame", desc="animate", leave=False)
    images = []
    palette = None
    try:
        for k in frames:
            p = pos[k]
            edge_coll.set_segments(_segments(p, edges))
            if heads is not None and len(edges):
                v = p[edges[:, 1]] - p[edges[:, 0]]
                u = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-300)
                w = np.column_stack([-u[:, 1], u[:, 0]])
                tip = p[edges[:, 1]] - 8.0 * unit * u
                back = tip - 9.0 * unit * u
                heads.set_verts(np.stack([tip, back + 3.5 * unit * w, back - 3.5 * unit * w], axis=1))
            if d == 3:
                nodes._offsets3d = tuple(p.T)
                if star is not None:
                    star._offsets3d = tuple(p[leaders].T)
            else:
                nodes.set_offsets(p)
                if star is not None:
                    star.set_offsets(p[leaders])
            if d == 2:
                canvas.restore_region(background)
                for a in moving:
                    ax.draw_artist(a)
            else:
                for a in moving:
                    a.set_animated(False)
                canvas.draw()
            rgb = Image.fromarray(np.asarray(canvas.buffer_rgba())[..., :3].copy())
            pen = ImageDraw.Draw(rgb)
            if labels:
                if d == 3:
                    from mpl_toolkits.mplot3d import proj3d

                    xs, ys, _ = proj3d.proj_transform(*p.T, ax.get_proj())
                    xy = ax.transData.transform(np.column_stack([xs, ys]))
                else:
                    xy = ax.transData.transform(p)
                height = rgb.size[1]
                for text, (x, y) in zip(labels, xy):
                    pen.text((x, height - y), text, fill=(0, 0, 0), font=font, anchor="mm")
            x0, y1 = ax.transAxes.transform([0.02, 0.98])
            stamp = f"t = {traj.t[k]:.3g}, bearing error {traj.bearing_error[k]:.2e}"
            pen.text((x0, rgb.size[1] - y1), stamp, fill=(0, 0, 0), font=font, anchor="la")
            if palette is None:
                palette = rgb.quantize(colors=128)
                images.append(palette)
            else:
                images.append(rgb.quantize(palette=palette, dither=Image.Dither.NONE))
            if bar is not None:
                bar.update(1)
    finally:
        if bar is not None:
            bar.close()
    from ._files import atomic_write

    atomic_write(
        path,
        lambda fh: images[0].save(
            fh, format="GIF", save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0
        ),
    )
    return path

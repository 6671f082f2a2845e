"""The paper's figures, reproduced with matplotlib (Zhao & Zelazo, CDC 2015).

- fig1.png: the two bearing-equivalent triangles with opposite bearings (Fig. 1);
- fig4.png, fig5.png: the example formations (a) and (b) as directed graphs (Figs. 4, 5);
- fig6.png, fig7.png: simulations of the control law (3) for the persistent target Fig. 4(a) and
  the non-persistent target Fig. 5(a): (a) initial formation, (b) final formation,
  (c) ||pdot(t)|| = ||L_B p(t)||, (d) the bearing error sum ||P_{g*_ij}(p_i(t) - p_j(t))||.

The paper does not state the initial condition of Figs. 6 and 7. Both runs here start from the
same `PAPER_INITIAL_CONDITION`, a fixed hand-chosen perturbation of the target square (every
agent moved by about 0.5-0.8), so that the contrast is visible: ||pdot|| -> 0 in both runs, the
bearing error -> 0 for Fig. 4(a) and stays away from 0 for Fig. 5(a). `PAPER_T_END` = 60 is
long enough for the slowest mode of Fig. 4(a) (eigenvalue 1 - 1/sqrt(2) ~ 0.293) to decay below
1e-7 of its initial size.

>>> import matplotlib; matplotlib.use("Agg")
>>> import tempfile
>>> from bearingrs.figures import write_paper_figures
>>> with tempfile.TemporaryDirectory() as d:
...     result = write_paper_figures(d)
...     [p.name for p in result.paths]
['fig1.png', 'fig4.png', 'fig5.png', 'fig6.png', 'fig7.png']
>>> result.final_bearing_error["fig4a"] < 1e-6 < 0.1 < result.final_bearing_error["fig5a"]
True
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import examples, plot
from .simulation import Trajectory, simulate

__all__ = ["PAPER_INITIAL_CONDITION", "PAPER_T_END", "PaperFigures", "paper_simulations", "write_paper_figures"]

PAPER_INITIAL_CONDITION = np.array([[-1.5, 0.5], [0.5, 1.5], [1.8, -0.4], [-0.6, -1.6]])
PAPER_T_END = 60.0


@dataclass(frozen=True)
class PaperFigures:
    """Files written by `write_paper_figures` and the numbers behind Figs. 6 and 7."""

    paths: list[Path]
    trajectories: dict[str, Trajectory]
    final_bearing_error: dict[str, float]
    final_control_norm: dict[str, float]

    def summary(self) -> str:
        lines = [f"initial condition (Figs. 6, 7): {PAPER_INITIAL_CONDITION.tolist()}, t_end = {PAPER_T_END:g}"]
        for name, fig in (("fig4a", "Fig. 6 (persistent Fig. 4(a))"), ("fig5a", "Fig. 7 (non-persistent Fig. 5(a))")):
            lines.append(
                f"{fig}: final ||pdot|| = {self.final_control_norm[name]:.3e}, "
                f"final bearing error = {self.final_bearing_error[name]:.3e}"
            )
        lines += [f"wrote {p}" for p in self.paths]
        return "\n".join(lines)


def paper_simulations(t_end: float = PAPER_T_END, p0=PAPER_INITIAL_CONDITION) -> dict[str, Trajectory]:
    """The runs behind Figs. 6 and 7: the control law for targets Fig. 4(a) and Fig. 5(a) from
    the same initial condition (default step size, rtol 1e-6)."""
    return {name: simulate(examples.paper(name), p0, t_end, record_every=5) for name in ("fig4a", "fig5a")}


def _save(fig, path: Path) -> Path:
    from ._files import save_figure

    save_figure(fig, path, dpi=150)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def _pair(names, titles, suptitle, path):
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(7, 3.6), layout="constrained")
    for ax, name, title in zip(axes, names, titles):
        plot.formation(examples.paper(name), ax, title=title, one_based=True, legend=False)
        ax.set_axis_off()
    fig.suptitle(suptitle, fontsize=10)
    return _save(fig, path)


def _simulation_figure(traj: Trajectory, number: int, description: str, path: Path) -> Path:
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(14, 3.6), layout="constrained")
    grid = fig.add_gridspec(1, 4, width_ratios=[1, 1, 1.3, 1.3])
    ax_a, ax_b = fig.add_subplot(grid[0]), fig.add_subplot(grid[1])
    pos = traj.positions
    plot.formation(traj, ax_a, positions=pos[0], title="(a) Initial formation", one_based=True, legend=False)
    plot.formation(traj, ax_b, positions=pos[-1], title="(b) Final formation", one_based=True, legend=False)
    ax_c, ax_d = fig.add_subplot(grid[2]), fig.add_subplot(grid[3])
    plot.convergence(traj, (ax_c, ax_d))
    ax_c.set_title(r"(c) $\|\dot p(t)\|=\|L_B\,p(t)\|$")
    ax_d.set_title(r"(d) $\sum_{(i,j)\in E}\|P_{g^*_{ij}}(p_i(t)-p_j(t))\|$")
    fig.suptitle(
        f"Fig. {number}: the control law for the {description} target formation. "
        f"Final ||pdot|| = {traj.final_control_norm:.2e}, final bearing error = {traj.final_bearing_error:.2e} "
        f"(t = {traj.t[-1]:g}).",
        fontsize=10,
    )
    return _save(fig, path)


def write_paper_figures(out_dir) -> PaperFigures:
    """Writes fig1.png, fig4.png, fig5.png, fig6.png and fig7.png into `out_dir` (created if
    needed) and returns the paths with the final bearing errors and control norms of the runs
    behind Figs. 6 and 7 (see the module docs for the initial condition)."""
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "cairo"):
        matplotlib.use("Agg")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [
        _pair(
            ("fig1a", "fig1b"),
            ("(a) bearings $g^*$", "(b) bearings $-g^*$"),
            "Fig. 1: two bearing-equivalent formations with opposite bearings",
            out / "fig1.png",
        ),
        _pair(
            ("fig4a", "fig4b"),
            ("(a) persistent, inf. rigid", "(b) persistent, not rigid"),
            "Fig. 4: bearing persistent formations",
            out / "fig4.png",
        ),
        _pair(
            ("fig5a", "fig5b"),
            ("(a) not persistent, inf. rigid", "(b) neither"),
            "Fig. 5: bearing non-persistent formations",
            out / "fig5.png",
        ),
    ]
    runs = paper_simulations()
    paths.append(_simulation_figure(runs["fig4a"], 6, "bearing persistent Fig. 4(a)", out / "fig6.png"))
    paths.append(_simulation_figure(runs["fig5a"], 7, "bearing non-persistent Fig. 5(a)", out / "fig7.png"))
    return PaperFigures(
        paths=paths,
        trajectories=runs,
        final_bearing_error={k: t.final_bearing_error for k, t in runs.items()},
        final_control_norm={k: t.final_control_norm for k, t in runs.items()},
    )

"""mkdocs hook: the guide's figures are drawn by bearingrs itself at build time, so the repository
keeps no PNG and the pictures cannot drift from the code. `python docs/hooks.py DIR` writes them
alone (about 20 s of CPU).

Figures: the paper's Figs. 1, 4, 5, 6, 7 (`bearingrs.figures.write_paper_figures`, as
`bearingrs paper --out`), three of `bearingrs examples` (leaders, laws, a 400-node localization),
the divergence of the conjecture's counterexample, a 3-D run, and a 2000-agent drawing.
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

FIGURES = "figures"


def write_guide_figures(out) -> list[Path]:
    """Writes every figure of the guide into `out` (created) and returns the paths."""
    import matplotlib

    matplotlib.use("Agg")
    import bearingrs as br
    import matplotlib.pyplot as plt
    import numpy as np
    from bearingrs.cli_examples import law_comparison, leader_maneuver, noisy_localization
    from bearingrs.figures import write_paper_figures

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = list(write_paper_figures(out).paths)
    for result in (
        leader_maneuver(out, 2),
        law_comparison(out),
        noisy_localization(out, 400, noise_levels=(0.0, 0.01, 0.03, 0.1)),
    ):
        paths.append(result.path)

    # The conjecture's counterexample: pdot = -L_B p diverges from next to the target.
    case = br.Formation([[-6, 7], [0, 10], [-1, 6], [7, -4]], [(0, 1), (1, 0), (1, 2), (2, 0), (2, 3), (3, 1)])
    try:
        p0 = case.positions + 0.01 * np.random.default_rng(0).normal(size=(4, 2))
        run = br.simulate(case, p0, 120.0, method="rk45", t_eval=np.linspace(0, 120, 241))
    except br.SimulationDiverged as e:
        run = e.trajectory
    dist = np.linalg.norm((run.positions - case.positions).reshape(len(run.t), -1), axis=1)
    fig, ax = plt.subplots(figsize=(5, 3.2), layout="constrained")
    ax.semilogy(run.t, dist, label="||p(t) - p*||")
    ax.semilogy(
        run.t, dist[0] * np.exp(0.1146 * run.t), "--", color="0.5", label="slope of exp(0.1146 t): the unstable mode"
    )
    ax.set_xlabel("t")
    ax.set_ylabel("distance to the target")
    ax.set_title("rigid, persistent, Prop. 1 — and unstable", fontsize=10)
    ax.legend(fontsize=8)
    paths.append(out / "conjecture.png")
    fig.savefig(paths[-1], dpi=90)
    plt.close(fig)

    cube = br.generate.platonic("cube")
    p0 = cube.positions + 0.25 * np.random.default_rng(0).normal(size=cube.positions.shape)
    ax = br.simulate(cube, p0, 3.0, method="rk45").plot()
    paths.append(out / "trajectory-3d.png")
    ax.figure.savefig(paths[-1], dpi=90)
    plt.close(ax.figure)

    ax = br.generate.knn(2000, 3, seed=0, directed=False).plot()
    paths.append(out / "knn-2000.png")
    ax.figure.savefig(paths[-1], dpi=90)
    plt.close(ax.figure)
    return paths


def on_files(files, config):
    """Adds the freshly drawn figures to the site as docs/figures/*.png."""
    from mkdocs.structure.files import File

    root = Path(tempfile.mkdtemp(prefix="bearingrs-guide-"))
    for path in write_guide_figures(root / FIGURES):
        files.append(
            File(
                f"{FIGURES}/{path.name}",
                src_dir=str(root),
                dest_dir=config["site_dir"],
                use_directory_urls=config["use_directory_urls"],
            )
        )
    return files


if __name__ == "__main__":
    for p in write_guide_figures(sys.argv[1] if len(sys.argv) > 1 else "guide-figures"):
        print(f"wrote {p}")
